//! Config loading and the command-line options every Qolo process shares.

use qolo_config::Config;
use std::path::{Path, PathBuf};

/// Options shared by every process.
#[derive(Debug, Clone, clap::Args)]
pub struct CommonArgs {
    /// Config file. Without it, /etc/qolo/qolo.toml if present, else built-in defaults (sim).
    #[arg(long, env = "QOLO_CONFIG")]
    pub config: Option<PathBuf>,
    /// Mesh instance: processes only see others of the same instance (1 to 32 letters, digits
    /// or '-').
    #[arg(long, env = "QOLO_INSTANCE", default_value = "qolo", value_parser = parse_instance)]
    pub instance: String,
    /// Real-time scheduling from [realtime]: locked memory, the chain's CPUs, SCHED_FIFO (the
    /// device's units pass it). What the kernel refuses is said once; the process runs on.
    #[arg(long, env = "QOLO_REALTIME")]
    pub realtime: bool,
}

/// The instance name is checked when the command line is read, before anything is created.
fn parse_instance(s: &str) -> Result<String, String> {
    crate::mesh::validate_instance(s).map(|()| s.to_string())
}

/// Where the device's config lives when none is named.
pub const SYSTEM_CONFIG: &str = "/etc/qolo/qolo.toml";

/// Reads and validates the config. The error names every broken rule of the file, one line
/// each (`config FILE:LINE:COL: KEY = VALUE: RULE`), the first nearest the top of the file; a
/// file with one error gives one line.
pub fn load_config(path: Option<&Path>) -> Result<Config, String> {
    let path = match path {
        Some(p) => p.to_path_buf(),
        None if Path::new(SYSTEM_CONFIG).exists() => PathBuf::from(SYSTEM_CONFIG),
        None => return with_user_calibration(Config::default()),
    };
    let text = std::fs::read_to_string(&path)
        .map_err(|e| format!("config {}: cannot read: {e}", path.display()))?;
    let file = path.display().to_string();
    let cfg = Config::parse_toml(&text).map_err(|errors| {
        errors
            .iter()
            .map(|e| format!("config {}", e.in_file(&file)))
            .collect::<Vec<_>>()
            .join("\n")
    })?;
    with_user_calibration(cfg)
}

/// Applies `calibration.file` when it exists. A file that exists but does not parse or
/// breaks a rule is an error: better stopped than driving on someone else's calibration.
pub fn with_user_calibration(cfg: Config) -> Result<Config, String> {
    let path = PathBuf::from(&cfg.calibration.file);
    if cfg.calibration.file.is_empty() || !path.exists() {
        return Ok(cfg);
    }
    let text = std::fs::read_to_string(&path)
        .map_err(|e| format!("calibration {}: cannot read: {e}", path.display()))?;
    cfg.with_user_calibration(&text).map_err(|e| {
        format!(
            "calibration {} (run qolo calibrate again, or move the file away)",
            e.in_file(&path.display().to_string())
        )
    })
}

/// Loads the config or ends the process with exit status 2 and one line per error on stderr.
pub fn load_or_exit(args: &CommonArgs, program: &str) -> Config {
    match load_config(args.config.as_deref()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{program}: {e}");
            std::process::exit(2);
        }
    }
}

/// The `main` of every service: load the config (one line per error and exit 2 if it is bad), set up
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

/// Applies `[realtime]` to this process, saying once what was refused and what was granted;
/// an error if something was refused and `realtime.required`.
pub fn realtime(node: &str, cfg: &Config) -> Result<(), String> {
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
        return Err(format!(
            "realtime.required: {} of what [realtime] asks was refused (see above); \
             stopping rather than running the control chain without it",
            refused.len()
        ));
    }
    Ok(())
}
