//! `qolo calibrate` end to end on the sim: the command says which posture it asks for
//! (`qolo/calibrate/prompt`), the sim's user takes it on the band, and what is written must
//! match the band's truth. The test's band differs from the one the shipped [calibration] was
//! made for, so a calibration that echoed the config would fail. Without a running mesh the
//! command says what to start.

mod common;
use common::*;
use qolo_config::{Config, CHANNELS};
use qolo_msg::CalibrationPosture;
use qolo_sim::band::{calibration_gesture, Band, Contact, Load, DEFAULT_PEAK_TWIST_RAD};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The test band's offsets [mV]: 100-170 mV away from the shipped zeros.
const OFFSET_MV: [f64; CHANNELS] = [
    560.0, 1050.0, 950.0, 420.0, 760.0, 1100.0, 880.0, 330.0, 120.0, 300.0,
];
/// The test band's half-span pressures [N/cm^2]: sensitivities 0.4x to 1.4x the shipped band's.
const HALF_NCM2: [f64; CHANNELS] = [0.3, 0.14, 0.32, 0.18, 0.27, 0.15, 0.3, 0.22, 0.5, 0.2];
/// A zero may be this far from the band's true relaxed voltage [mV] (noise +/- 4 mV, median
/// of about 400 samples).
const ZERO_TOL_MV: f64 = 3.0;
/// gain x true secant sensitivity may spread this much over the used channels (max/min - 1).
const GAIN_TOL: f64 = 0.03;

/// vm.toml with the test band, and the study's mean user (whose postures the truth below
/// assumes).
fn test_config(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(root().join("deploy/config/vm.toml")).unwrap();
    assert!(text.contains("\n[sim]\n"), "vm.toml has a [sim] table");
    let band = format!(
        "\n[sim]\nuser_seed = 0\nband_offset_mv = {OFFSET_MV:?}\nband_half_ncm2 = {HALF_NCM2:?}\n"
    );
    let path = dir.join("qolo.toml");
    std::fs::write(&path, text.replacen("\n[sim]\n", &band, 1)).unwrap();
    path
}

fn calibrate(inst: &str, config: &Path, out: &Path) -> std::process::Output {
    output_within(
        Command::new(bin_dir().join("qolo"))
            .args(["calibrate", "--yes", "--hold-s", "1", "--config"])
            .arg(config)
            .args(["--instance", inst, "--out"])
            .arg(out)
            .current_dir(root())
            .stdin(Stdio::null()),
        RUN_LIMIT,
    )
}

/// The band's true pressure on each cell in a prompted posture [N/cm^2].
fn truth(band: &Band, posture: CalibrationPosture) -> [f64; CHANNELS] {
    let g = calibration_gesture(posture).unwrap_or_default();
    band.pressures_ncm2(&Load::from_gesture(
        Contact::Resting,
        &g,
        DEFAULT_PEAK_TWIST_RAD,
        0.0,
    ))
}

fn spread(v: &[f64]) -> f64 {
    let lo = v.iter().copied().fold(f64::MAX, f64::min);
    let hi = v.iter().copied().fold(f64::MIN, f64::max);
    hi / lo - 1.0
}

/// Centre of pressure of what `cfg` reads off the band in `posture`.
fn rho(cfg: &Config, band: &Band, posture: CalibrationPosture) -> f64 {
    let p = truth(band, posture);
    let x: Vec<f64> = (0..CHANNELS)
        .map(|i| cfg.calibration.pressure(i, band.cell_mv(i, p[i])))
        .collect();
    let sum: f64 = x.iter().sum();
    x.iter()
        .zip(cfg.intent.positions)
        .map(|(x, r)| x * r)
        .sum::<f64>()
        / sum
}

#[test]
fn calibration_on_the_sim_finds_the_bands_truth() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let inst = instance("calib");
    let dir = std::env::temp_dir().join(&inst);
    std::fs::create_dir_all(&dir).unwrap();
    let config = test_config(&dir);
    let out = dir.join("calibration.toml");
    std::fs::write(&out, "old\n").unwrap();

    // No mesh runs this instance yet: its services are not there, and it says what to start.
    let r = calibrate(&inst, &config, &out);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("`qolo up --instance {inst}`")),
        "{stderr}"
    );
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "old\n");

    let mut up = Command::new(bin_dir().join("qolo"));
    qolo_mesh::die_with_parent(&mut up);
    let mut up = up
        .args(["up", "--duration-s", "30", "--config"])
        .arg(&config)
        .args(["--status-every-s", "0", "--instance", &inst, "--log-dir"])
        .arg(&dir)
        .current_dir(root())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_secs(4));
    let r = calibrate(&inst, &config, &out);
    let _ = Command::new("kill")
        .arg("-INT")
        .arg(up.id().to_string())
        .status();
    let _ = up.wait();
    let stderr = String::from_utf8_lossy(&r.stderr);
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(r.status.code(), Some(0), "{stderr}\n{stdout}");
    assert_eq!(stderr.matches("held 1.0 s").count(), 5, "{stderr}");
    assert!(stdout.contains("written to"), "{stdout}");

    let cfg = qolo_mesh::load_config(Some(config.as_path())).unwrap();
    let text = std::fs::read_to_string(&out).unwrap();
    let cal = cfg.clone().with_user_calibration(&text).unwrap();
    let band = Band::new(&cfg.sim);
    let used: Vec<usize> = (0..CHANNELS)
        .filter(|&i| cfg.calibration.gain[i] > 0.0)
        .collect();
    assert_eq!(used, (1..9).collect::<Vec<_>>());

    // Zeros: the band's true relaxed voltage, where the shipped zeros are far from it.
    let relaxed_mv = band.relaxed_mv();
    let zero_err: Vec<f64> = (0..CHANNELS)
        .map(|i| cal.calibration.zero_mv[i] - relaxed_mv[i])
        .collect();
    println!("zero - true relaxed [mV]: {zero_err:.2?}");
    for (i, e) in zero_err.iter().enumerate() {
        assert!(e.abs() < ZERO_TOL_MV, "channel {i}: {zero_err:?}");
    }
    let echo_zero = (0..CHANNELS)
        .map(|i| (cfg.calibration.zero_mv[i] - relaxed_mv[i]).abs())
        .fold(0.0, f64::max);
    assert!(
        echo_zero > 50.0,
        "the test band must differ from the shipped zeros"
    );

    // Gains: gain x the cell's true secant sensitivity, relaxed to its strongest posture, is
    // the same on every used cell (each strongest posture presses its cells equally).
    let relaxed = band.relaxed_ncm2();
    let held = [
        CalibrationPosture::Forward,
        CalibrationPosture::Left,
        CalibrationPosture::Right,
        CalibrationPosture::BothEnds,
    ]
    .map(|p| truth(&band, p));
    let secant: Vec<f64> = used
        .iter()
        .map(|&i| {
            let strongest = held.iter().map(|p| p[i]).fold(0.0, f64::max);
            band.secant_mv_per_ncm2(i, relaxed[i], strongest)
        })
        .collect();
    let k: Vec<f64> = used
        .iter()
        .zip(&secant)
        .map(|(&i, s)| cal.calibration.gain[i] * s)
        .collect();
    let echo: Vec<f64> = used
        .iter()
        .zip(&secant)
        .map(|(&i, s)| cfg.calibration.gain[i] * s)
        .collect();
    println!(
        "gain x secant [1/(N/cm^2)]: {k:.0?}, spread {:.2} %; the shipped gains would spread {:.0} %",
        spread(&k) * 100.0,
        spread(&echo) * 100.0
    );
    assert!(spread(&k) < GAIN_TOL, "{k:?}");
    assert!(
        spread(&echo) > 0.2,
        "the test band must differ from the shipped gains"
    );

    // Bounds ordered, and the user's own lean left and right inside the curve bands.
    let [a, b, c, d] = cal.intent.bounds;
    assert!(a < b && b < c && c < d, "{:?}", cal.intent.bounds);
    let (l, f, r) = (
        rho(&cal, &band, CalibrationPosture::Left),
        rho(&cal, &band, CalibrationPosture::Forward),
        rho(&cal, &band, CalibrationPosture::Right),
    );
    println!(
        "bounds {:?}; lean left {l:.2}, forward {f:.2}, right {r:.2}",
        cal.intent.bounds
    );
    assert!(a <= l && l <= b, "lean left {l} outside [{a}, {b}]");
    assert!(b < f && f < c, "forward {f} outside ({b}, {c})");
    assert!(c <= r && r <= d, "lean right {r} outside [{c}, {d}]");

    let _ = std::fs::remove_dir_all(&dir);
    forget_instance(&inst);
}
