//! `qolo calibrate` against the running sim mesh. The sim's user stands relaxed through every
//! posture, so the calibration must be refused, naming what to do, with the old file kept;
//! without sensors running it must say so.

mod common;
use common::*;
use std::process::{Command, Stdio};

fn calibrate(inst: &str, out: &std::path::Path) -> std::process::Output {
    output_within(
        Command::new(bin_dir().join("qolo"))
            .args([
                "calibrate",
                "--config",
                "deploy/config/vm.toml",
                "--yes",
                "--hold-s",
                "1",
            ])
            .args(["--instance", inst, "--out"])
            .arg(out)
            .current_dir(root())
            .stdin(Stdio::null()),
        RUN_LIMIT,
    )
}

#[test]
fn calibration_without_leaning_is_refused_and_the_old_file_stays() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let inst = instance("calib");
    let dir = std::env::temp_dir().join(&inst);
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("calibration.toml");
    std::fs::write(&out, "old\n").unwrap();

    // No mesh runs this instance yet: its services are not there, and it says what to start.
    let r = calibrate(&inst, &out);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("`qolo up --instance {inst}`")),
        "{stderr}"
    );

    let mut up = Command::new(bin_dir().join("qolo"));
    qolo_mesh::die_with_parent(&mut up);
    let mut up = up
        .args([
            "up",
            "--config",
            "deploy/config/vm.toml",
            "--duration-s",
            "25",
        ])
        .args(["--status-every-s", "0", "--instance", &inst, "--log-dir"])
        .arg(&dir)
        .current_dir(root())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_secs(4));
    let r = calibrate(&inst, &out);
    let _ = Command::new("kill")
        .arg("-INT")
        .arg(up.id().to_string())
        .status();
    let _ = up.wait();
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(r.status.code(), Some(1), "{stderr}");
    // Every posture was held and counted before the verdict.
    assert_eq!(stderr.matches("held 1.0 s").count(), 5, "{stderr}");
    assert!(stderr.contains("rose only"), "{stderr}");
    assert!(stderr.contains("nothing written"), "{stderr}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "old\n");
    let _ = std::fs::remove_dir_all(&dir);
    forget_instance(&inst);
}
