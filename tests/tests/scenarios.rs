//! Every shipped scenario, run by `qolo up` as separate processes over iceoryx2 with the sim.

mod common;
use common::*;

fn scenario(name: &str) {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let inst = instance(name.trim_end_matches("-while-driving"));
    let dir = std::env::temp_dir().join(&inst);
    std::fs::create_dir_all(&dir).unwrap();
    let summary = dir.join("summary.json");
    let truth = dir.join("truth.csv");
    let out = run(
        "qolo",
        &[
            "up",
            "--config",
            "deploy/config/vm.toml",
            "--instance",
            &inst,
            "--scenario",
            name,
            "--json-summary",
            summary.to_str().unwrap(),
            "--truth",
            truth.to_str().unwrap(),
            "--log-dir",
            dir.to_str().unwrap(),
            "--status-every-s",
            "0",
        ],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let text = std::fs::read_to_string(&summary).unwrap_or_default();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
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
    // the logger wrote an MCAP file with its magic at both ends
    let mcap = std::fs::read(dir.join(&inst).join("run.mcap")).unwrap();
    assert!(
        mcap.len() > 1000 && mcap.starts_with(b"\x89MCAP0\r\n") && mcap.ends_with(b"\x89MCAP0\r\n")
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn stand_drive_sit() {
    scenario("stand-drive-sit");
}

#[test]
fn kill_intent_while_driving() {
    scenario("kill-intent-while-driving");
}

#[test]
fn kill_sensors_while_driving() {
    scenario("kill-sensors-while-driving");
}

#[test]
fn kill_safety_while_driving() {
    scenario("kill-safety-while-driving");
}

#[test]
fn kill_motor_while_driving() {
    scenario("kill-motor-while-driving");
}
