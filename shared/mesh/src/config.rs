//! Config loading and the command-line options every Qolo process shares.

use qolo_config::clip::clip;
use qolo_config::{Config, ConfigError};
use std::fmt;
use std::path::{Path, PathBuf};

/// Options shared by every process.
#[derive(Debug, Clone, clap::Args)]
pub struct CommonArgs {
    /// Config file. Without it, /etc/qolo/qolo.toml if present, else built-in defaults (sim).
    #[arg(long, env = "QOLO_CONFIG")]
    pub config: Option<PathBuf>,
    /// Mesh instance: processes only see others of the same instance (1 to 32 letters, digits
    /// or '-').
    #[arg(long, env = "QOLO_INSTANCE", default_value = "qolo", value_parser = InstanceParser)]
    pub instance: String,
    /// Real-time scheduling from [realtime]: locked memory, the chain's CPUs, SCHED_FIFO (the
    /// device's units pass it). What the kernel refuses is said once; the process runs on.
    #[arg(long, env = "QOLO_REALTIME")]
    pub realtime: bool,
}

/// The instance name is checked when the command line is read, before anything is created.
/// Its error is one line quoting at most 80 characters of the name (clap's own error for a
/// refused value quotes it whole, and adds a usage hint).
#[derive(Debug, Clone, Copy)]
struct InstanceParser;

impl clap::builder::TypedValueParser for InstanceParser {
    type Value = String;

    fn parse_ref(
        &self,
        _cmd: &clap::Command,
        arg: Option<&clap::Arg>,
        value: &std::ffi::OsStr,
    ) -> Result<String, clap::Error> {
        let s = value.to_string_lossy();
        crate::mesh::validate_instance(&s)
            .map(|()| s.into_owned())
            .map_err(|e| {
                let arg = arg.and_then(clap::Arg::get_long).unwrap_or("instance");
                clap::Error::raw(
                    clap::error::ErrorKind::ValueValidation,
                    format!("--{arg}: {e}\n"),
                )
            })
    }
}

/// `T::parse()`, except that an error quotes at most 80 characters of the value or argument
/// it refuses, and says how long it was ([`qolo_config::clip`]): clap quotes it whole.
pub fn parse_args<T: clap::Parser>() -> T {
    match T::try_parse() {
        Ok(t) => t,
        Err(e) => match bounded_clap_error(&e) {
            Some(text) => {
                eprint!("{text}");
                std::process::exit(e.exit_code())
            }
            None => e.exit(),
        },
    }
}

/// A clap error's text with the value or argument it quotes cut to 80 characters, when it
/// is longer (`None`: the error as clap says it).
pub fn bounded_clap_error(e: &clap::Error) -> Option<String> {
    use clap::error::{ContextKind, ContextValue};
    let long: Vec<&String> = [ContextKind::InvalidValue, ContextKind::InvalidArg]
        .into_iter()
        .filter_map(|k| match e.get(k) {
            Some(ContextValue::String(v)) => Some(v),
            _ => None,
        })
        .filter(|v| v.chars().count() > qolo_config::clip::MAX_CHARS)
        .collect();
    if long.is_empty() || !e.use_stderr() {
        return None;
    }
    let mut text = e.render().to_string();
    for v in long {
        text = text.replace(v.as_str(), &qolo_config::clip::clip(v));
    }
    Some(text)
}

/// Where the device's config lives when none is named.
pub const SYSTEM_CONFIG: &str = "/etc/qolo/qolo.toml";

/// Why the config, or the user's calibration it names, could not be loaded. Its message is
/// line per broken rule, each naming the file, the key and the rule.
#[derive(Debug)]
pub enum LoadError {
    /// The config file could not be read.
    ReadConfig {
        /// The config file.
        path: PathBuf,
        /// What reading it said.
        source: std::io::Error,
    },
    /// The config file does not parse, or breaks rules: every one of them, in file order.
    Config {
        /// The config file.
        path: PathBuf,
        /// Each broken rule with its line and column (never empty).
        errors: Vec<ConfigError>,
    },
    /// The calibration file exists but could not be read.
    ReadCalibration {
        /// The calibration file (`calibration.file`).
        path: PathBuf,
        /// What reading it said.
        source: std::io::Error,
    },
    /// The calibration file does not parse, or breaks a rule.
    Calibration {
        /// The calibration file (`calibration.file`).
        path: PathBuf,
        /// The key and the rule.
        source: ConfigError,
    },
}

impl LoadError {
    /// The first rule broken, when the file was read but is wrong.
    pub fn config_error(&self) -> Option<&ConfigError> {
        match self {
            LoadError::Config { errors, .. } => errors.first(),
            LoadError::Calibration { source, .. } => Some(source),
            LoadError::ReadConfig { .. } | LoadError::ReadCalibration { .. } => None,
        }
    }
}

impl fmt::Display for LoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LoadError::ReadConfig { path, source } => {
                let path = path.display().to_string();
                write!(f, "config {}: cannot read: {source}", clip(&path))
            }
            // one line per error: `config FILE:LINE:COL: KEY = VALUE: RULE`
            LoadError::Config { path, errors } => {
                let file = clip(&path.display().to_string()).into_owned();
                let lines: Vec<String> = errors
                    .iter()
                    .map(|e| format!("config {}", e.in_file(&file)))
                    .collect();
                f.write_str(&lines.join("\n"))
            }
            LoadError::ReadCalibration { path, source } => {
                let path = path.display().to_string();
                write!(f, "calibration {}: cannot read: {source}", clip(&path))
            }
            LoadError::Calibration { path, source } => write!(
                f,
                "calibration {} (run qolo calibrate again, or move the file away)",
                source.in_file(&clip(&path.display().to_string()))
            ),
        }
    }
}

impl std::error::Error for LoadError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            LoadError::ReadConfig { source, .. } | LoadError::ReadCalibration { source, .. } => {
                Some(source)
            }
            LoadError::Config { errors, .. } => errors
                .first()
                .map(|e| e as &(dyn std::error::Error + 'static)),
            LoadError::Calibration { source, .. } => Some(source),
        }
    }
}

impl From<LoadError> for String {
    fn from(e: LoadError) -> String {
        e.to_string()
    }
}

/// Reads and validates the config. The error names every broken rule of the file, one line
/// each (`config FILE:LINE:COL: KEY = VALUE: RULE`), the first nearest the top of the file; a
/// file with one error gives one line.
pub fn load_config(path: Option<&Path>) -> Result<Config, LoadError> {
    let path = match path {
        Some(p) => p.to_path_buf(),
        None if Path::new(SYSTEM_CONFIG).exists() => PathBuf::from(SYSTEM_CONFIG),
        None => return with_user_calibration(Config::default()),
    };
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(source) => return Err(LoadError::ReadConfig { path, source }),
    };
    let cfg = match Config::parse_toml(&text) {
        Ok(c) => c,
        Err(errors) => return Err(LoadError::Config { path, errors }),
    };
    with_user_calibration(cfg)
}

/// Applies `calibration.file` when it exists. A file that exists but does not parse or
/// breaks a rule is an error: better stopped than driving on someone else's calibration.
pub fn with_user_calibration(cfg: Config) -> Result<Config, LoadError> {
    let path = PathBuf::from(&cfg.calibration.file);
    if cfg.calibration.file.is_empty() || !path.exists() {
        return Ok(cfg);
    }
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(source) => return Err(LoadError::ReadCalibration { path, source }),
    };
    cfg.with_user_calibration(&text)
        .map_err(|source| LoadError::Calibration { path, source })
}

/// Loads the config or ends the process with exit status 2 and one line on stderr.
pub fn load_or_exit(args: &CommonArgs, program: &str) -> Config {
    match load_config(args.config.as_deref()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{program}: {e}");
            std::process::exit(2);
        }
    }
}

/// The `main` of every service: load the config (one line and exit 2 if it is bad), set up
/// tracing, run, and turn a failure into one logged line and exit status 1.
pub fn service_main(
    program: &str,
    node: &str,
    args: &CommonArgs,
    run: impl FnOnce(&Config, &str) -> Result<(), Box<dyn std::error::Error>>,
) -> std::process::ExitCode {
    let cfg = load_or_exit(args, program);
    crate::init_tracing(node);
    if args.realtime {
        if let Err(e) = realtime(node, &cfg) {
            tracing::error!("{e}");
            return std::process::ExitCode::FAILURE;
        }
    }
    match run(&cfg, &args.instance) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// `realtime.required` and the kernel refused some of what `[realtime]` asks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RealtimeError {
    /// How many of the asked settings were refused (each said in the log).
    pub refused: usize,
}

impl fmt::Display for RealtimeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "realtime.required: {} of what [realtime] asks was refused (see above); \
             stopping rather than running the control chain without it",
            self.refused
        )
    }
}

impl std::error::Error for RealtimeError {}

/// Applies `[realtime]` to this process, saying once what was refused and what was granted;
/// an error if something was refused and `realtime.required`.
pub fn realtime(node: &str, cfg: &Config) -> Result<(), RealtimeError> {
    let refused = crate::realtime::apply(node, &cfg.realtime);
    for line in &refused {
        tracing::warn!("realtime: {line}");
    }
    let (policy, priority) = crate::realtime::current();
    let policy = if policy == libc::SCHED_FIFO {
        "SCHED_FIFO"
    } else {
        "normal"
    };
    tracing::info!("scheduling: {policy} priority {priority}");
    if cfg.realtime.required && !refused.is_empty() {
        return Err(RealtimeError {
            refused: refused.len(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser as _;

    #[derive(Debug, clap::Parser)]
    struct Args {
        #[command(flatten)]
        common: CommonArgs,
        #[arg(long)]
        rate_hz: Option<f64>,
    }

    #[test]
    fn a_1_mb_instance_name_is_refused_in_one_line_quoting_80_characters() {
        let big = "a".repeat(1 << 20);
        let e = Args::try_parse_from(["qolo-x", "--instance", &big]).unwrap_err();
        let text = bounded_clap_error(&e).unwrap_or_else(|| e.render().to_string());
        let quoted = format!("\"{}…\" (1048576 characters)", &big[..80]);
        assert_eq!(
            text,
            format!(
                "error: --instance: instance name {quoted} must be 1 to 32 letters, digits or '-' \
                 (not first)\n"
            )
        );
        assert!(Args::try_parse_from(["qolo-x", "--instance", "ok-1"]).is_ok());
    }

    #[test]
    fn clap_errors_quote_at_most_80_characters_of_what_they_refuse() {
        let big = "9".repeat(1 << 20);
        for args in [
            vec!["qolo-x".to_string(), "--rate-hz".into(), format!("x{big}")],
            vec!["qolo-x".to_string(), format!("--{big}")],
        ] {
            let e = Args::try_parse_from(args).unwrap_err();
            let text = bounded_clap_error(&e).unwrap_or_else(|| e.render().to_string());
            assert!(
                text.len() < 400 && text.contains("characters)"),
                "{}",
                &text[..text.len().min(1000)]
            );
        }
    }

    #[test]
    fn load_errors_name_the_file_and_keep_their_words() {
        let dir = std::env::temp_dir().join(format!("qolo-load-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let missing = dir.join("missing.toml");
        let e = load_config(Some(&missing)).unwrap_err();
        assert!(matches!(e, LoadError::ReadConfig { .. }), "{e:?}");
        assert!(
            e.to_string()
                .starts_with(&format!("config {}: cannot read: ", missing.display())),
            "{e}"
        );
        let bad = dir.join("bad.toml");
        std::fs::write(&bad, "[mesh]\nno_such_key = 1\n").unwrap();
        let e = load_config(Some(&bad)).unwrap_err();
        let rule = e.config_error().expect("a broken rule");
        let file = bad.display().to_string();
        assert_eq!(e.to_string(), format!("config {}", rule.in_file(&file)));
        assert!(
            e.to_string().starts_with(&format!("config {file}:2:1: ")),
            "{e}"
        );
        let s: String = e.into();
        assert!(s.starts_with("config "), "{s}");
        assert_eq!(
            RealtimeError { refused: 2 }.to_string(),
            "realtime.required: 2 of what [realtime] asks was refused (see above); stopping \
             rather than running the control chain without it"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
