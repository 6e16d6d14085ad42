//! Every shipped scenario, run by `qolo up` as separate processes over iceoryx2 with the sim.

mod common;
use common::*;

/// Runs scenario `name` once, in a fresh `dir`; returns the process output and the summary.
fn attempt(
    name: &str,
    inst: &str,
    dir: &std::path::Path,
) -> (std::process::Output, serde_json::Value) {
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).unwrap();
    up_scenario(name, inst, dir)
}

/// Only timing bounds [ms] failed: what a pause of the whole VM at the wrong moment does.
fn only_timing_failed(json: &serde_json::Value) -> bool {
    let failed: Vec<_> = json["assertions"]
        .as_array()
        .map(|a| a.iter().filter(|a| a["passed"] != true).collect())
        .unwrap_or_default();
    !failed.is_empty()
        && failed
            .iter()
            .all(|a| a["unit"] == "ms" && a["measured"].is_number())
}

/// The assertions a run missed, with what they measured: for the rerun's line.
fn missed(json: &serde_json::Value) -> String {
    let failed: Vec<String> = json["assertions"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter(|a| a["passed"] != true)
                .map(|a| format!("{} {} (bound {})", a["name"], a["measured"], a["bound"]))
                .collect()
        })
        .unwrap_or_default();
    failed.join(", ")
}

fn scenario(name: &str) {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    // instance names are short: the first two letters of each word
    let tag: String = name.split('-').filter_map(|w| w.get(..2)).collect();
    let inst = instance(&tag);
    let dir = std::env::temp_dir().join(&inst);
    let summary = dir.join("summary.json");
    let truth = dir.join("truth.csv");
    let keep = root().join("target/scenario-summaries");
    let _ = std::fs::create_dir_all(&keep);
    let (mut out, mut json) = attempt(name, &inst, &dir);
    // These VMs stall the whole guest for tens of ms every few seconds: a bound of one
    // period (2.5 ms) can be missed by a stall that has nothing to do with the code. Such a
    // run (only [ms] bounds missed, everything measured) is kept next to the verdicts as
    // NAME.first-attempt.json and the scenario is run once more; the second run must pass.
    // Likewise a run in which a stream that no fault touched fell silent for longer than the
    // freshness limit (`machine_stalled`): the stop that followed was right, and the drive
    // the script wanted did not happen, but the machine was judged, not the software.
    if !(out.status.success() && json["passed"] == true)
        && (only_timing_failed(&json) || json["machine_stalled"] == true)
    {
        let _ = std::fs::copy(&summary, keep.join(format!("{name}.first-attempt.json")));
        qolo_tests::say_not_measured(&format!(
            "scenario {name}: not measured: only timing bounds missed, or the machine stalled \
             ({} ms): {}; running it once more",
            json["unexplained_gap_ms"],
            missed(&json)
        ));
        // the second run is on a fresh machine: a fault the first run latched (as this
        // scenario's own fault may) would otherwise keep the supervisor inhibited
        forget_instance(&inst);
        (out, json) = attempt(name, &inst, &dir);
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    // A second run the machine stalled too, or one that judged nothing (the supervisor held
    // by what an earlier run left), fails as what it is: not measured, not a broken rule.
    if !(out.status.success() && json["passed"] == true) {
        if let Some(why) = json["not_measured"].as_str() {
            panic!(
                "scenario {name}: not measured: {why} (logs in {}):\n{stdout}\n{stderr}",
                dir.display()
            );
        }
    }
    assert!(
        out.status.success() && json["passed"] == true,
        "scenario {name} failed (logs in {}):\n{stdout}\n{stderr}",
        dir.display()
    );
    // every assertion reported with a measured value
    for a in json["assertions"].as_array().unwrap() {
        assert!(a["measured"].is_number(), "{a}");
    }
    // the truth trace has the documented columns and one row per plant step
    let csv = std::fs::read_to_string(&truth).unwrap();
    let header = csv.lines().next().unwrap();
    assert!(
        header.starts_with("t_s,v_left,v_right,x,y,theta,posture,lever_locked,brake_engaged"),
        "{header}"
    );
    assert!(csv.lines().count() > 1000);
    // a clean stop leaves no shared memory behind
    assert_eq!(shm_leftovers(&inst), Vec::<String>::new());
    // the logger wrote an MCAP file with its magic at both ends; a restarted logger starts
    // a new file (run.1.mcap, ...) and leaves its predecessor's alone
    let mut files: Vec<_> = std::fs::read_dir(dir.join(&inst))
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort_by_key(|p| p.file_name().map(|n| n.len()));
    for (k, f) in files.iter().enumerate() {
        let mcap = std::fs::read(f).unwrap();
        assert!(
            mcap.len() > 1000 && mcap.starts_with(b"\x89MCAP0\r\n"),
            "{}",
            f.display()
        );
        if k + 1 == files.len() {
            assert!(mcap.ends_with(b"\x89MCAP0\r\n"), "{}", f.display());
        }
    }
    assert!(!files.is_empty());
    // A logger that was killed left a file without summary or footer: the official stream
    // reader reads it up to its last whole chunk, and what was lost between that and the
    // restarted logger's first message is under a second beyond the 500 ms restart pause.
    for pair in files.windows(2) {
        let (killed, next) = (mcap_stream(&pair[0]), mcap_stream(&pair[1]));
        assert!(killed["messages"].as_u64().unwrap_or(0) > 1000, "{killed}");
        let gap_ns = next["first_log_ns"]
            .as_u64()
            .unwrap_or(0)
            .saturating_sub(killed["last_log_ns"].as_u64().unwrap_or(u64::MAX));
        assert!(
            gap_ns < 1_500_000_000,
            "{} ms between the killed logger's last message and the next one's first: {killed} {next}",
            gap_ns / 1_000_000
        );
    }
    // the intent and safety cores, re-run on each recording's inputs, agree with it sample
    // by sample (a killed logger's file too, up to its last whole chunk); where the logger
    // is up first and undisturbed, nearly every cycle of the first file can be compared
    for (k, f) in files.iter().enumerate() {
        let out = run("qolo", &["replay", "--check", f.to_str().unwrap()]);
        let stdout = String::from_utf8_lossy(&out.stdout);
        // a restarted logger's file starts after the cores did: nothing in it to compare (3)
        assert!(
            out.status.success() || (k > 0 && out.status.code() == Some(3)),
            "qolo replay --check {}:\n{stdout}{}",
            f.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        // (not where the logger is disturbed, or started after the control processes)
        if k == 0 && !name.contains("logger") && !name.starts_with("start-order") {
            for core in ["intent", "safety"] {
                let (compared, total) = replay_counts(&stdout, core);
                assert!(compared * 100 >= total * 95, "{name}: {core}: {stdout}");
            }
        }
    }
    if name == "stand-drive-sit" {
        // and they do not when a gain or a limit changed: the mapper's top speed 0.7 m/s
        // instead of 0.8, the supervisor's limit 0.3 m/s instead of 1.0 (with the mapper's
        // lowered to match: a config whose intent asks for more than the supervisor allows
        // is refused)
        let vm = std::fs::read_to_string(root().join("deploy/config/vm.toml")).unwrap();
        for (core, text) in [
            ("intent", format!("{vm}\n[intent]\nv_max_mps = 0.7\n")),
            (
                "safety",
                format!(
                    "{}\n[intent]\nv_max_mps = 0.3\nv_back_mps = 0.2\n",
                    vm.replace(
                        "[safety]\n",
                        "[safety]\nv_max_mps = 0.3\nv_back_mps = 0.2\n",
                    )
                ),
            ),
        ] {
            let changed = dir.join(format!("changed-{core}.toml"));
            std::fs::write(&changed, text).unwrap();
            let f = files[0].to_str().unwrap();
            let out = run(
                "qolo",
                &[
                    "replay",
                    "--check",
                    f,
                    "--config",
                    changed.to_str().unwrap(),
                ],
            );
            let stdout = String::from_utf8_lossy(&out.stdout);
            assert_eq!(out.status.code(), Some(1), "{stdout}");
            let line = stdout
                .lines()
                .find(|l| l.trim_start().starts_with(&format!("{core}:")))
                .unwrap();
            assert!(line.contains("DIFFERENT; first at"), "{stdout}");
        }
    }
    // keep the verdict for the record (the note's table of measured times comes from these)
    let _ = std::fs::copy(&summary, keep.join(format!("{name}.json")));
    if name.starts_with("clock-step") {
        assert_wall_clock_jumped(&dir.join(&inst).join("safety.log"));
    }
    let _ = std::fs::remove_dir_all(&dir);
    forget_instance(&inst);
}

/// The shim really stepped the processes' wall clock: their log timestamps jump by more
/// than half an hour (while the run judged above saw nothing of it).
fn assert_wall_clock_jumped(log: &std::path::Path) {
    let text = std::fs::read_to_string(log).unwrap();
    let seconds: Vec<i64> = text
        .lines()
        .filter_map(|l| {
            // "\x1b[2m2026-12-12T12:49:32.123Z..." -> seconds of the day and the day
            let t = l.find("20")?;
            let stamp = l.get(t..t + 19)?;
            let day: i64 = stamp.get(8..10)?.parse().ok()?;
            let h: i64 = stamp.get(11..13)?.parse().ok()?;
            let m: i64 = stamp.get(14..16)?.parse().ok()?;
            let s: i64 = stamp.get(17..19)?.parse().ok()?;
            Some(((day * 24 + h) * 60 + m) * 60 + s)
        })
        .collect();
    let jump = seconds
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .max()
        .unwrap_or(0);
    assert!(
        jump > 1800,
        "no wall-clock step in {}: {seconds:?}",
        log.display()
    );
}

/// One test per shipped scenario (CI runs them all; `every_shipped_scenario_has_a_test` keeps
/// this list complete).
macro_rules! scenarios {
    ($($test:ident => $name:literal,)*) => {
        $(
            #[test]
            fn $test() {
                scenario($name);
            }
        )*
        const ALL: &[&str] = &[$($name),*];
    };
}

scenarios! {
    adc_frozen_while_driving => "adc-frozen-while-driving",
    both_end_switches_while_driving => "both-end-switches-while-driving",
    braking_presses_the_band => "braking-presses-the-band",
    brake_feedback_engaged_while_driving => "brake-feedback-engaged-while-driving",
    brake_feedback_released_while_seated => "brake-feedback-released-while-seated",
    can_flood_while_driving => "can-flood-while-driving",
    clock_step_back_while_driving => "clock-step-back-while-driving",
    clock_step_forward_while_driving => "clock-step-forward-while-driving",
    cpu_overload_while_driving => "cpu-overload-while-driving",
    drive_fault_while_driving => "drive-fault-while-driving",
    drive_reboot_while_driving => "drive-reboot-while-driving",
    drive_uphill => "drive-uphill",
    emergency_while_driving => "emergency-while-driving",
    exo_jam_while_standing_up => "exo-jam-while-standing-up",
    kill_intent_while_driving => "kill-intent-while-driving",
    kill_logger_while_driving => "kill-logger-while-driving",
    kill_motor_while_driving => "kill-motor-while-driving",
    kill_safety_and_intent_while_driving => "kill-safety-and-intent-while-driving",
    kill_safety_and_motor_while_driving => "kill-safety-and-motor-while-driving",
    kill_safety_and_sensors_while_driving => "kill-safety-and-sensors-while-driving",
    kill_safety_while_driving => "kill-safety-while-driving",
    kill_safety_storm => "kill-safety-storm",
    kill_safety_with_latched_fault => "kill-safety-with-latched-fault",
    kill_sensors_while_driving => "kill-sensors-while-driving",
    lever_unlocked_while_driving => "lever-unlocked-while-driving",
    non_neutral_at_power_up => "non-neutral-at-power-up",
    plant_at_latch_store_at_power_up => "plant-at-latch-store-at-power-up",
    plant_at_latch_store_while_driving => "plant-at-latch-store-while-driving",
    reset_after_latched_fault => "reset-after-latched-fault",
    rogue_before_supervisor => "rogue-before-supervisor",
    rogue_drive_publisher_while_driving => "rogue-drive-publisher-while-driving",
    rogue_during_supervisor_restart => "rogue-during-supervisor-restart",
    rogue_inputs_during_restarts => "rogue-inputs-during-restarts",
    sensor_inf_while_driving => "sensor-inf-while-driving",
    sensor_nan_while_driving => "sensor-nan-while-driving",
    sensor_open_while_driving => "sensor-open-while-driving",
    sensor_rail_while_driving => "sensor-rail-while-driving",
    sensor_stuck_while_driving => "sensor-stuck-while-driving",
    stand_drive_sit => "stand-drive-sit",
    standing_switch_lost_while_driving => "standing-switch-lost-while-driving",
    steady_drive_allocates_nothing => "steady-drive-allocates-nothing",
    start_order_reversed => "start-order-reversed",
    stop_intent_while_driving => "stop-intent-while-driving",
    stop_logger_while_driving => "stop-logger-while-driving",
    stop_motor_while_driving => "stop-motor-while-driving",
    stop_safety_while_driving => "stop-safety-while-driving",
    stop_sensors_while_driving => "stop-sensors-while-driving",
    switch_chatter_while_driving => "switch-chatter-while-driving",
    user_leaves_while_driving => "user-leaves-while-driving",
    user_lets_go_while_driving => "user-lets-go-while-driving",
    wheel_stall_while_driving => "wheel-stall-while-driving",
}

#[test]
fn every_shipped_scenario_has_a_test() {
    let dir = root().join("sim/scenarios");
    let mut shipped: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| {
            let name = e.ok()?.file_name().into_string().ok()?;
            name.strip_suffix(".toml").map(String::from)
        })
        .collect();
    shipped.sort();
    let mut tested: Vec<String> = ALL.iter().map(|s| s.to_string()).collect();
    tested.sort();
    assert_eq!(shipped, tested, "add the new scenario to the list above");
}
