//! Bad config and bad command lines: one clear line per error, exit status 2, nothing starts.

mod common;
use common::*;

fn bad_config(text: &str, expect: &str) {
    bad_config_lines(text, &[expect]);
}

/// `text` stops every process with one line per error, in file order, each naming the file and
/// containing its `expect`.
fn bad_config_lines(text: &str, expect: &[&str]) {
    // tests run in parallel: each gets its own file
    static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
    let dir = std::env::temp_dir().join(instance(&format!("cfg{n}")));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(&path, text).unwrap();
    for bin in [
        "qolo-sensors",
        "qolo-intent",
        "qolo-safety",
        "qolo-motor",
        "qolo-sim",
        "qolo-logger",
    ] {
        let out = run(
            bin,
            &[
                "--config",
                path.to_str().unwrap(),
                "--instance",
                &instance("cfg"),
            ],
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bin}: {err}");
        let lines: Vec<&str> = err.trim_end().lines().collect();
        assert_eq!(
            lines.len(),
            expect.len(),
            "{bin}: one line per error, got {err:?}"
        );
        for (line, expect) in lines.iter().zip(expect) {
            assert!(
                line.contains("bad.toml") && line.contains(expect),
                "{bin}: {line:?} should say {expect:?}: {err}"
            );
        }
    }
    let out = run(
        "qolo",
        &["check-config", "--config", path.to_str().unwrap()],
    );
    assert_eq!(out.status.code(), Some(2));
    let inst = instance("cfgup");
    let out = run(
        "qolo",
        &[
            "up",
            "--config",
            path.to_str().unwrap(),
            "--instance",
            &inst,
        ],
    );
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(expect.iter().all(|e| err.contains(e)), "{err}");
    assert!(shm_leftovers(&inst).is_empty(), "nothing may start");
}

#[test]
fn missing_file() {
    let out = run("qolo-safety", &["--config", "/nonexistent/qolo.toml"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot read"));
}

#[test]
fn syntax_error() {
    bad_config("[safety\n", "bad.toml");
}

#[test]
fn unknown_key() {
    bad_config(
        "[safety]\na_stopp_mps2 = 1.0\n",
        "unknown field `a_stopp_mps2`",
    );
}

#[test]
fn nan_value() {
    bad_config("[intent]\nv_max_mps = nan\n", "intent.v_max_mps");
}

#[test]
fn out_of_range() {
    bad_config("[safety]\na_stop_mps2 = 2.0\n", "safety.a_stop_mps2");
}

#[test]
fn inconsistent_pair() {
    bad_config(
        "[intent]\nv_max_mps = 0.3\nv_back_mps = 0.35\n",
        "intent.v_back_mps",
    );
    // 0.7 is also above the supervisor's backward limit: both said
    bad_config_lines(
        "[intent]\nv_max_mps = 0.5\nv_back_mps = 0.7\n",
        &[
            "bad.toml:3:14: intent.v_back_mps = 0.7: must not exceed intent.v_max_mps = 0.5",
            "bad.toml:3:14: intent.v_back_mps = 0.7: must not exceed the supervisor's safety.v_back_mps = 0.4",
        ],
    );
}

#[test]
fn every_error_of_a_file_is_reported_at_once_with_line_and_column() {
    bad_config_lines(
        "[mesh]\nheartbeat_hz = 10.0\n\n[safety]\na_stop_mps2 = 2.0\nstale_ms = nan\n\n[motor]\nnode_left = 200\n",
        &[
            "bad.toml:5:15: safety.a_stop_mps2 = 2.0: must be within [0.1, 1.5] m/s^2",
            "bad.toml:6:12: safety.stale_ms = nan: must be a finite number",
            "bad.toml:9:13: motor.node_left = 200: must be within [1, 127]",
        ],
    );
}

#[test]
fn the_shipped_configs_are_valid() {
    for f in ["deploy/config/qolo.toml", "deploy/config/vm.toml"] {
        let out = run("qolo", &["check-config", "--config", f]);
        assert!(
            out.status.success(),
            "{f}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

#[test]
fn bad_scenario_is_refused_before_anything_starts() {
    let dir = std::env::temp_dir().join(instance("scn"));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(&path, "name='x'\nduration_s=5\n[[step]]\naction='fly'\n").unwrap();
    let inst = instance("scnup");
    let out = run(
        "qolo",
        &[
            "up",
            "--scenario",
            path.to_str().unwrap(),
            "--instance",
            &inst,
        ],
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown variant `fly`"));
    assert!(shm_leftovers(&inst).is_empty());
    let out = run(
        "qolo",
        &["up", "--scenario", "no-such-scenario", "--instance", &inst],
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("stand-drive-sit"));
}

#[test]
fn a_broken_user_calibration_file_stops_every_process_with_its_name() {
    let dir = std::env::temp_dir().join(instance("badcal"));
    std::fs::create_dir_all(&dir).unwrap();
    let cal = dir.join("calibration.toml");
    std::fs::write(&cal, "zero_mv = [1.0, 2.0]\n").unwrap();
    let cfg = dir.join("qolo.toml");
    std::fs::write(
        &cfg,
        format!("[calibration]\nfile = {:?}\n", cal.to_str().unwrap()),
    )
    .unwrap();
    for bin in ["qolo-sensors", "qolo-intent"] {
        let out = run(
            bin,
            &[
                "--config",
                cfg.to_str().unwrap(),
                "--instance",
                &instance("badcal"),
            ],
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bin}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{bin}: {err:?}");
        assert!(
            err.contains("calibration.toml") && err.contains("qolo calibrate"),
            "{bin}: {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_hardware_sensor_backend_without_its_board_says_what_to_check_and_publishes_nothing() {
    let dir = std::env::temp_dir().join(instance("nohw"));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("qolo.toml");
    std::fs::write(
        &cfg,
        "[sensors]\nbackend = \"hardware\"\n[sensors.adc]\ngpiochip = \"/dev/gpiochip-none\"\n",
    )
    .unwrap();
    let inst = instance("nohw");
    let out = run(
        "qolo-sensors",
        &["--config", cfg.to_str().unwrap(), "--instance", &inst],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err:?}");
    assert!(
        err.contains("/dev/gpiochip-none") && err.contains("deploy/udev"),
        "{err}"
    );
    assert!(shm_leftovers(&inst).is_empty(), "nothing may start");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The one line on stderr of a refused run (exit status 2), shorter than `limit` characters.
fn one_line_within(what: &str, out: &std::process::Output, limit: usize) -> String {
    let err = String::from_utf8_lossy(&out.stderr);
    let head = &err[..err.len().min(1000)];
    assert_eq!(out.status.code(), Some(2), "{what}: {head}");
    let lines: Vec<&str> = err.trim_end().lines().collect();
    assert_eq!(lines.len(), 1, "{what}: {} lines: {head}", lines.len());
    let n = lines[0].chars().count();
    assert!(n < limit, "{what}: {n} characters: {head}");
    lines[0].to_string()
}

#[test]
fn a_1_mb_config_value_or_key_gives_one_short_line_naming_it_and_its_length() {
    let big = "a".repeat(1 << 20);
    let dir = std::env::temp_dir().join(instance("bigcfg"));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("big.toml");
    let file = path.to_str().unwrap();
    for (text, expect) in [
        (
            format!("[mesh]\nrate_hz = \"{big}\"\n"),
            "mesh.rate_hz = \"aaaa",
        ),
        (format!("[intent]\n{big} = 1.0\n"), "unknown field `aaaa"),
    ] {
        std::fs::write(&path, text).unwrap();
        for (bin, args) in [
            ("qolo-safety", vec!["--config", file]),
            ("qolo-sim", vec!["--config", file]),
            ("qolo", vec!["check-config", "--config", file]),
        ] {
            let line = one_line_within(bin, &run(bin, &args), 400);
            assert!(
                line.contains("big.toml:2:")
                    && line.contains(expect)
                    && line.contains("(1048576 characters)"),
                "{bin}: {line}"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_1_mb_scenario_value_gives_one_short_line_naming_it_and_its_length() {
    let big = "a".repeat(1 << 20);
    let dir = std::env::temp_dir().join(instance("bigscn"));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("big.toml");
    std::fs::write(
        &path,
        format!("name='x'\nduration_s=5\n[[step]]\naction='wait'\nhold_s='{big}'\n"),
    )
    .unwrap();
    let inst = instance("bigscn");
    let out = run(
        "qolo",
        &[
            "up",
            "--scenario",
            path.to_str().unwrap(),
            "--instance",
            &inst,
        ],
    );
    let line = one_line_within("qolo up", &out, 400 + path.to_str().unwrap().len());
    assert!(
        line.contains("step[0] (action = \"wait\"): invalid type: string \"aaaa")
            && line.contains("(1048576 characters)"),
        "{line}"
    );
    assert!(shm_leftovers(&inst).is_empty(), "nothing may start");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_long_instance_or_scenario_name_on_the_command_line_gives_one_short_line() {
    // the longest argument Linux passes (MAX_ARG_STRLEN: 128 KiB with its NUL); the 1 MB
    // cases are the unit tests of qolo-mesh (CommonArgs) and qolo-sim (Scenario::load)
    let big = "a".repeat(131_000);
    let length = "(131000 characters)";
    for (bin, args) in [
        ("qolo", vec!["clean", "--instance", &big]),
        ("qolo", vec!["up", "--instance", &big]),
        ("qolo-safety", vec!["--instance", &big]),
        ("qolo-sim", vec!["--instance", &big]),
    ] {
        let line = one_line_within(bin, &run(bin, &args), 400);
        assert!(
            line.contains("--instance: instance name \"aaaa") && line.contains(length),
            "{bin}: {line}"
        );
    }
    // not found: the line lists the shipped scenarios after the name
    let inst = instance("bigname");
    let shipped = qolo_sim::scenario::shipped().join(", ").len();
    for (bin, args) in [
        ("qolo", vec!["up", "--scenario", &big, "--instance", &inst]),
        ("qolo-sim", vec!["--scenario", &big, "--instance", &inst]),
    ] {
        let line = one_line_within(bin, &run(bin, &args), 400 + shipped);
        assert!(
            line.contains("scenario \"aaaa") && line.contains(length),
            "{bin}: {line}"
        );
    }
    assert!(shm_leftovers(&inst).is_empty(), "nothing may start");
}
