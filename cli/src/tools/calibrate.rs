//! `qolo calibrate`: one user's zero offsets, gains and region bounds from five postures.
//!
//! The pure part ([`compute`]) takes the torso voltages held in each posture and either
//! returns a calibration or says which posture to repeat and why. The command around it reads
//! `qolo/sensors/torso` from the running mesh, guides the user, shows the result and writes
//! it atomically: on any error the old file stays as it was. While it guides it says which
//! posture it asks for on `qolo/calibrate/prompt` (the sim's user follows it).

use qolo_config::{Config, IntentConfig, UserCalibration, CHANNELS};
use qolo_mesh::{Mesh, Pub, Sub};
use qolo_msg::{CalibrationPosture, CalibrationPrompt, TorsoSample};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The postures, in the order the user takes them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Posture {
    /// Standing relaxed, not leaning.
    Relaxed,
    /// Leaning forward as to drive.
    Forward,
    /// Leaning left as to curve left.
    Left,
    /// Leaning right as to curve right.
    Right,
    /// Pressing both ends of the band, centre released (the backward gesture).
    BothEnds,
}

impl Posture {
    /// All of them, in order.
    pub const ALL: [Posture; 5] = [
        Posture::Relaxed,
        Posture::Forward,
        Posture::Left,
        Posture::Right,
        Posture::BothEnds,
    ];

    /// What the user is asked to do.
    pub fn instruction(self) -> &'static str {
        match self {
            Posture::Relaxed => "stand relaxed, upright, without leaning into the band",
            Posture::Forward => "lean forward into the band as you would to drive",
            Posture::Left => "lean left as you would to curve left",
            Posture::Right => "lean right as you would to curve right",
            Posture::BothEnds => "press both ends of the band, centre released (backward)",
        }
    }

    /// Its code on `qolo/calibrate/prompt`.
    pub fn prompt(self) -> CalibrationPosture {
        match self {
            Posture::Relaxed => CalibrationPosture::Relaxed,
            Posture::Forward => CalibrationPosture::Forward,
            Posture::Left => CalibrationPosture::Left,
            Posture::Right => CalibrationPosture::Right,
            Posture::BothEnds => CalibrationPosture::BothEnds,
        }
    }

    /// Short name.
    pub fn name(self) -> &'static str {
        match self {
            Posture::Relaxed => "relaxed",
            Posture::Forward => "lean forward",
            Posture::Left => "lean left",
            Posture::Right => "lean right",
            Posture::BothEnds => "both ends",
        }
    }
}

/// Pressure the user's own posture gives on each channel's strongest posture: 80 % of the
/// intent's full-speed pressure, so the user reaches full speed by leaning a little harder.
const POSTURE_SHARE_OF_FULL: f64 = 0.8;
/// A used channel must rise at least this much in some posture [mV].
pub const MIN_RESPONSE_MV: f64 = 30.0;
/// Relaxed voltages may wander at most this much (robust spread) [mV].
pub const MAX_RELAXED_SPREAD_MV: f64 = 25.0;
/// The lean left/right centre of pressure must move at least this far from forward's.
pub const MIN_LEAN_SHIFT: f64 = 0.3;
/// Samples needed per posture.
pub const MIN_SAMPLES: usize = 50;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v.get(n / 2).copied().unwrap_or(f64::NAN),
        n => {
            (v.get(n / 2 - 1).copied().unwrap_or(f64::NAN)
                + v.get(n / 2).copied().unwrap_or(f64::NAN))
                / 2.0
        }
    }
}

/// Per-channel median of the samples (each channel over the samples where it was valid).
fn medians(samples: &[[f64; CHANNELS]]) -> [f64; CHANNELS] {
    std::array::from_fn(|i| {
        let mut v: Vec<f64> = samples
            .iter()
            .filter_map(|s| s.get(i).copied())
            .filter(|x| x.is_finite())
            .collect();
        median(&mut v)
    })
}

/// The calibration from the voltages [mV] held in each posture (in [`Posture::ALL`] order).
/// `cfg` gives the used channels (gain > 0 now), their positions and the thresholds the
/// result must work with.
pub fn compute(
    cfg: &Config,
    postures: &[Vec<[f64; CHANNELS]>; 5],
) -> Result<UserCalibration, String> {
    for (p, s) in Posture::ALL.iter().zip(postures) {
        if s.len() < MIN_SAMPLES {
            return Err(format!(
                "{}: {} valid samples, need {MIN_SAMPLES}: hold the posture for the whole count",
                p.name(),
                s.len()
            ));
        }
    }
    let [relaxed, forward, left, right, ends] = postures;
    let used: [bool; CHANNELS] =
        std::array::from_fn(|i| cfg.calibration.gain.get(i).is_some_and(|g| *g > 0.0));
    let zero = medians(relaxed);
    for i in (0..CHANNELS).filter(|&i| used.get(i) == Some(&true)) {
        let mut dev: Vec<f64> = relaxed
            .iter()
            .filter_map(|s| s.get(i).copied())
            .map(|x| (x - zero.get(i).copied().unwrap_or(0.0)).abs())
            .collect();
        let spread = median(&mut dev);
        if spread.is_nan() || spread > MAX_RELAXED_SPREAD_MV {
            return Err(format!(
                "relaxed: channel {i} wandered by {spread:.1} mV (at most {MAX_RELAXED_SPREAD_MV}): stand still and calibrate again"
            ));
        }
    }
    let held: [[f64; CHANNELS]; 4] = [forward, left, right, ends].map(|s| medians(s));
    let mut gain = [0.0; CHANNELS];
    let full = cfg.intent.pressure_full * POSTURE_SHARE_OF_FULL;
    for (i, g) in gain.iter_mut().enumerate() {
        if used.get(i) != Some(&true) {
            continue;
        }
        let z = zero.get(i).copied().unwrap_or(f64::NAN);
        let response = held
            .iter()
            .map(|m| m.get(i).copied().unwrap_or(f64::NAN) - z)
            .fold(f64::NEG_INFINITY, f64::max);
        if response.is_nan() || response < MIN_RESPONSE_MV {
            return Err(format!(
                "channel {i} rose only {response:.0} mV in any posture (need {MIN_RESPONSE_MV}): check that sensor, or lean more firmly"
            ));
        }
        *g = full / response;
    }
    let pressure = |m: &[f64; CHANNELS]| -> [f64; CHANNELS] {
        std::array::from_fn(|i| {
            let (Some(g), Some(v), Some(z)) = (gain.get(i), m.get(i), zero.get(i)) else {
                return 0.0;
            };
            (g * (v - z)).max(0.0)
        })
    };
    let cop = |x: &[f64; CHANNELS], n: &IntentConfig| -> f64 {
        let sum: f64 = x.iter().sum();
        let moment: f64 = x.iter().zip(&n.positions).map(|(x, r)| x * r).sum();
        if sum > 0.0 {
            moment / sum
        } else {
            0.0
        }
    };
    let [f, l, r, e] = held.map(|m| pressure(&m));
    let n = &cfg.intent;
    let strongest = f.iter().copied().fold(0.0, f64::max);
    if strongest < n.threshold_on {
        return Err(format!(
            "lean forward: strongest sensor at {strongest:.0}, below the activation threshold {}: lean further forward",
            n.threshold_on
        ));
    }
    let (rho_f, rho_l, rho_r) = (cop(&f, n), cop(&l, n), cop(&r, n));
    if rho_l > rho_f - MIN_LEAN_SHIFT {
        return Err(format!(
            "lean left: centre of pressure {rho_l:.2}, forward {rho_f:.2}: lean further left"
        ));
    }
    if rho_r < rho_f + MIN_LEAN_SHIFT {
        return Err(format!(
            "lean right: centre of pressure {rho_r:.2}, forward {rho_f:.2}: lean further right"
        ));
    }
    // Intent's a..h are channels 1..=8: the ends are 1 and 8, the centre 4 and 5.
    let (a, h, d, ee) = (
        e.get(1).copied().unwrap_or(0.0),
        e.get(8).copied().unwrap_or(0.0),
        e.get(4).copied().unwrap_or(0.0),
        e.get(5).copied().unwrap_or(0.0),
    );
    if a < n.threshold_on || h < n.threshold_on {
        return Err(format!(
            "both ends: ends at {a:.0} and {h:.0}, both need {}: press both ends harder",
            n.threshold_on
        ));
    }
    if d >= n.backward_release || ee >= n.backward_release {
        return Err(format!(
            "both ends: centre at {d:.0} and {ee:.0}, must stay below {}: keep off the centre",
            n.backward_release
        ));
    }
    // Curves where the user's own lean lands; spins beyond one and a half times it.
    let bounds = [
        rho_f + 1.5 * (rho_l - rho_f),
        rho_f + 0.5 * (rho_l - rho_f),
        rho_f + 0.5 * (rho_r - rho_f),
        rho_f + 1.5 * (rho_r - rho_f),
    ];
    Ok(UserCalibration {
        zero_mv: zero.map(|z| if z.is_finite() { z } else { 0.0 }),
        gain,
        bounds,
    })
}

/// Writes `text` to `path` atomically: a temporary file beside it, synced, then renamed over.
pub fn write_atomic(path: &Path, text: &str) -> Result<(), String> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let tmp = dir.join(format!(
        ".{}.tmp",
        path.file_name()
            .map(|n| n.to_string_lossy())
            .unwrap_or_default()
    ));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        format!(
            "{}: {e} (the previous file, if any, is unchanged)",
            path.display()
        )
    })
}

/// Options of `qolo calibrate`.
#[derive(Debug, Clone, clap::Args)]
pub struct CalibrateArgs {
    #[command(flatten)]
    pub common: qolo_mesh::CommonArgs,
    /// Where to write (default: the config's calibration.file).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// How long to hold each posture [s].
    #[arg(long, default_value_t = 3.0)]
    pub hold_s: f64,
    /// Do not wait for Enter before each posture: count down 1 s instead.
    #[arg(long)]
    pub yes: bool,
}

/// The command. Exit status 0 written, 1 calibration refused (old file kept), 2 usage or
/// environment errors.
pub fn run(args: CalibrateArgs) -> std::process::ExitCode {
    use std::process::ExitCode;
    qolo_mesh::init_tracing("calibrate");
    let cfg = match qolo_mesh::load_config(args.common.config.as_deref()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("qolo calibrate: {e}");
            return ExitCode::from(2);
        }
    };
    if !(args.hold_s.is_finite() && (1.0..=30.0).contains(&args.hold_s)) {
        eprintln!(
            "qolo calibrate: --hold-s {}: must be within [1, 30] s",
            args.hold_s
        );
        return ExitCode::from(2);
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(&cfg.calibration.file));
    if out.as_os_str().is_empty() {
        eprintln!(
            "qolo calibrate: calibration.file is empty in the config: name a file with --out"
        );
        return ExitCode::from(2);
    }
    match collect_and_compute(&cfg, &args) {
        Ok(cal) => {
            show(&cal);
            let text = match toml::to_string(&cal) {
                Ok(t) => format!(
                    "# Written by qolo calibrate; loaded by qolo-sensors and qolo-intent.\n{t}"
                ),
                Err(e) => {
                    eprintln!("qolo calibrate: {e}");
                    return ExitCode::from(1);
                }
            };
            if let Err(e) = cfg.clone().with_user_calibration(&text) {
                eprintln!("qolo calibrate: the result breaks a config rule ({e}): nothing written");
                return ExitCode::from(1);
            }
            match write_atomic(&out, &text) {
                Ok(()) => {
                    println!(
                        "qolo calibrate: written to {}; restart the services to use it",
                        out.display()
                    );
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("qolo calibrate: {e}");
                    ExitCode::from(2)
                }
            }
        }
        Err((code, e)) => {
            eprintln!("qolo calibrate: {e}");
            eprintln!(
                "qolo calibrate: nothing written; {} is unchanged",
                out.display()
            );
            ExitCode::from(code)
        }
    }
}

/// How often the prompt is repeated while a posture is asked for.
const PROMPT_EVERY: Duration = Duration::from_millis(20);

/// Says which posture is asked for now (`none` when done).
fn say(prompt: &mut Pub<CalibrationPrompt>, posture: CalibrationPosture) {
    let msg = CalibrationPrompt {
        posture: posture as u8,
        ..CalibrationPrompt::default()
    };
    // A lost prompt is repeated 20 ms later; nothing to do about one that fails.
    let _ = prompt.publish_quiet(msg, qolo_mesh::now_ns());
}

fn collect_and_compute(
    cfg: &Config,
    args: &CalibrateArgs,
) -> Result<UserCalibration, (u8, String)> {
    let mesh = Mesh::join("calibrate", &args.common.instance, &cfg.mesh)
        .map_err(|e| (2, e.to_string()))?;
    let mut torso = mesh
        .subscriber::<TorsoSample>(64, false)
        .map_err(|e| (2, e.to_string()))?;
    let mut prompt = mesh.publisher::<CalibrationPrompt>().map_err(|e| {
        (
            2,
            format!("{e} (is another qolo calibrate running on this instance?)"),
        )
    })?;
    let held = collect(args, &mesh, &mut torso, &mut prompt);
    say(&mut prompt, CalibrationPosture::None);
    compute(cfg, &held?).map_err(|e| (1, e))
}

/// Lines typed on stdin, read on a thread so that the prompt keeps going out while the user
/// gets into position; None once stdin is closed.
fn stdin_lines() -> std::sync::mpsc::Receiver<Option<String>> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let stdin = std::io::stdin();
        loop {
            let mut line = String::new();
            let got = match stdin.lock().read_line(&mut line) {
                Ok(0) | Err(_) => None,
                Ok(_) => Some(line),
            };
            let end = got.is_none();
            if tx.send(got).is_err() || end {
                return;
            }
        }
    });
    rx
}

/// Guides the user through the postures and returns the torso voltages held in each.
fn collect(
    args: &CalibrateArgs,
    mesh: &Mesh,
    torso: &mut Sub<TorsoSample>,
    prompt: &mut Pub<CalibrationPrompt>,
) -> Result<[Vec<[f64; CHANNELS]>; 5], (u8, String)> {
    // Wait for the band to speak at all.
    let start = Instant::now();
    while torso.latest().is_none() {
        if start.elapsed() > Duration::from_secs(3) || !mesh.running() {
            return Err((2, "no torso samples on qolo/sensors/torso within 3 s: is qolo-sensors running (qolo up, or systemctl status qolo-sensors)?".into()));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut held: [Vec<[f64; CHANNELS]>; 5] = Default::default();
    let lines = (!args.yes).then(stdin_lines);
    for (k, (p, slot)) in Posture::ALL.iter().zip(held.iter_mut()).enumerate() {
        eprintln!("\n[{}/5] {}: {}", k + 1, p.name(), p.instruction());
        say(prompt, p.prompt());
        if let Some(lines) = &lines {
            eprint!("      press Enter when in position ");
            loop {
                match lines.recv_timeout(PROMPT_EVERY) {
                    Ok(Some(_)) => break,
                    Ok(None) | Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                        return Err((
                            2,
                            "stdin closed: run with --yes to calibrate without prompts".into(),
                        ));
                    }
                    Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                }
                if !mesh.running() {
                    return Err((2, "interrupted".into()));
                }
                say(prompt, p.prompt());
            }
        } else {
            eprintln!("      starting in 1 s");
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(1) {
                if !mesh.running() {
                    return Err((2, "interrupted".into()));
                }
                std::thread::sleep(PROMPT_EVERY);
                say(prompt, p.prompt());
            }
        }
        // Drop what arrived while waiting.
        torso.drain(|_| {});
        let t0 = Instant::now();
        let hold = Duration::from_secs_f64(args.hold_s);
        let (mut seen, mut invalid) = (0usize, 0usize);
        let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
        let mut drawn = usize::MAX;
        while t0.elapsed() < hold {
            if !mesh.running() {
                return Err((2, "interrupted".into()));
            }
            say(prompt, p.prompt());
            torso.drain(|t| {
                seen += 1;
                if t.valid_mask == (1 << CHANNELS) - 1 {
                    slot.push(t.voltage_mv);
                } else {
                    invalid += 1;
                }
            });
            let share = (t0.elapsed().as_secs_f64() / args.hold_s).min(1.0);
            let bar = (share * 30.0) as usize;
            if tty && bar != drawn {
                drawn = bar;
                eprint!(
                    "\r      [{}{}] {:3.0}%  {seen} samples, {invalid} invalid ",
                    "#".repeat(bar),
                    "-".repeat(30 - bar),
                    share * 100.0,
                );
            }
            std::thread::sleep(PROMPT_EVERY);
        }
        if tty {
            eprintln!();
        }
        eprintln!(
            "      held {:.1} s: {seen} samples, {invalid} invalid",
            args.hold_s
        );
        if seen == 0 {
            return Err((
                2,
                format!(
                    "{}: no torso samples arrived: is qolo-sensors still running?",
                    p.name()
                ),
            ));
        }
        if invalid * 5 > seen {
            return Err((1, format!(
                "{}: {invalid} of {seen} samples had invalid channels: check the band's sensors (qolo up shows which)",
                p.name()
            )));
        }
    }
    Ok(held)
}

fn show(c: &UserCalibration) {
    println!("channel   zero [mV]   gain");
    for (i, (z, g)) in c.zero_mv.iter().zip(&c.gain).enumerate() {
        println!("{i:>7}   {z:>9.1}   {g:>6.3}");
    }
    let [a, b, cc, d] = c.bounds;
    println!("bounds: spin left < {a:.2} <= curve left <= {b:.2} < forward < {cc:.2} <= curve right <= {d:.2} < spin right");
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Voltages of a user who presses `press[i]` mV above zero on channel i, with a little
    /// wander sample to sample.
    fn hold(zero: &[f64; CHANNELS], press: &[f64; CHANNELS]) -> Vec<[f64; CHANNELS]> {
        (0..100)
            .map(|k| std::array::from_fn(|i| zero[i] + press[i] + ((k * 7 + i) % 5) as f64 - 2.0))
            .collect()
    }

    fn user() -> [Vec<[f64; CHANNELS]>; 5] {
        let zero = Config::default().calibration.zero_mv;
        let none = [0.0; CHANNELS];
        let forward = [
            0.0, 100.0, 200.0, 600.0, 1500.0, 1500.0, 600.0, 200.0, 100.0, 0.0,
        ];
        let left = [0.0, 800.0, 1400.0, 900.0, 300.0, 100.0, 0.0, 0.0, 0.0, 0.0];
        let right = [0.0, 0.0, 0.0, 0.0, 100.0, 300.0, 900.0, 1400.0, 800.0, 0.0];
        let ends = [0.0, 1500.0, 400.0, 0.0, 0.0, 0.0, 0.0, 400.0, 1500.0, 0.0];
        [
            hold(&zero, &none),
            hold(&zero, &forward),
            hold(&zero, &left),
            hold(&zero, &right),
            hold(&zero, &ends),
        ]
    }

    #[test]
    fn a_clean_session_gives_zeros_gains_and_ordered_bounds_the_config_accepts() {
        let cfg = Config::default();
        let cal = compute(&cfg, &user()).unwrap();
        for i in 0..CHANNELS {
            assert!(
                (cal.zero_mv[i] - cfg.calibration.zero_mv[i]).abs() < 2.5,
                "zero {i}"
            );
        }
        // Channels out of the mapping stay out; the strongest posture maps to 80 % of full.
        assert_eq!(cal.gain[0], 0.0);
        assert_eq!(cal.gain[9], 0.0);
        assert!(
            (cal.gain[4] * 1500.0 - 2000.0).abs() < 5.0,
            "{}",
            cal.gain[4]
        );
        let [a, b, c, d] = cal.bounds;
        assert!(a < b && b < 0.0 && 0.0 < c && c < d, "{:?}", cal.bounds);
        let text = toml::to_string(&cal).unwrap();
        cfg.with_user_calibration(&text).unwrap();
    }

    #[test]
    fn each_bad_posture_is_named_with_what_to_do() {
        let cfg = Config::default();
        let zero = cfg.calibration.zero_mv;
        let mut u = user();
        u[2] = u[1].clone(); // "lean left" held like forward
        assert!(compute(&cfg, &u).unwrap_err().starts_with("lean left"));
        let mut u = user();
        u[4] = hold(
            &zero,
            &[0.0, 1500.0, 400.0, 0.0, 800.0, 0.0, 0.0, 400.0, 1500.0, 0.0],
        );
        let e = compute(&cfg, &u).unwrap_err();
        assert!(e.starts_with("both ends") && e.contains("centre"), "{e}");
        let mut u = user();
        for s in u.iter_mut().skip(1) {
            for v in s.iter_mut() {
                v[3] = zero[3];
            }
        }
        assert!(compute(&cfg, &u)
            .unwrap_err()
            .starts_with("channel 3 rose only"));
        let mut u = user();
        u[0].truncate(10);
        assert!(compute(&cfg, &u)
            .unwrap_err()
            .starts_with("relaxed: 10 valid samples"));
        let mut u = user();
        for (k, s) in u[0].iter_mut().enumerate() {
            s[5] += if k % 2 == 0 { 60.0 } else { -60.0 };
        }
        assert!(compute(&cfg, &u)
            .unwrap_err()
            .starts_with("relaxed: channel 5 wandered"));
    }

    #[test]
    fn a_failed_write_leaves_the_old_file_as_it_was() {
        let dir = std::env::temp_dir().join(format!("qolo-cal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("calibration.toml");
        write_atomic(&path, "old = 1\n").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "old = 1\n");
        write_atomic(&path, "new = 2\n").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "new = 2\n");
        // A directory where the temporary file must go: the write fails, the file stays.
        std::fs::create_dir_all(dir.join(".calibration.toml.tmp")).unwrap();
        assert!(write_atomic(&path, "newer = 3\n").is_err());
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "new = 2\n");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
