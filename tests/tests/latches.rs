//! What an instance keeps and what it leaves (issue 22): a scenario starts as a fresh device,
//! latches kept on purpose are reported as such, `qolo clean` after `kill -9` of a launcher
//! leaves nothing, a folder somebody else made is refused, and a full subscriber table names
//! who holds it.

mod common;
use common::*;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// A store saying: drive_fault and wheel_feedback_stale latched, at rest (the format of
/// `qolo_safety::store`, written here by hand).
const LATCHED_AT_REST: &str = "qolo-latch-store 1\nlatched 192\nengaged 0\n";

/// A short drive: stand, drive 0.3 m, stop; `extra` goes at the top.
fn short_drive(dir: &Path, extra: &str) -> std::path::PathBuf {
    let path = dir.join("short-drive.toml");
    std::fs::write(
        &path,
        format!(
            "name = \"short-drive\"\nduration_s = 30.0\nstart_standing = true\n{extra}\n\
             [[step]]\naction = \"wait\"\nhold_s = 1.0\n\n\
             [[step]]\naction = \"drive\"\ndistance_m = 0.3\nlean = 0.8\n\n\
             [[step]]\naction = \"wait\"\nhold_s = 0.5\n\n\
             [[assert]]\nkind = \"script_done\"\n"
        ),
    )
    .unwrap();
    path
}

fn up(inst: &str, dir: &Path, scenario: &Path) -> (std::process::Output, serde_json::Value) {
    up_scenario(scenario.to_str().unwrap(), inst, dir)
}

/// A fresh instance for `tag` and an empty folder for its files.
fn fresh(tag: &str) -> (String, std::path::PathBuf) {
    let inst = instance(tag);
    let dir = std::env::temp_dir().join(&inst);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    forget_instance(&inst);
    (inst, dir)
}

fn plant_latches(inst: &str) {
    qolo_mesh::ensure_instance_dir(inst).unwrap();
    std::fs::write(qolo_mesh::latch_file(inst), LATCHED_AT_REST).unwrap();
}

/// Before: the README's main job failed on a machine where fault scenarios had run on the
/// same instance (odometer 0, `Inhibited`), with five failed assertions and no word why.
#[test]
fn a_scenario_starts_as_a_fresh_device_and_says_what_it_forgot() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let (inst, dir) = fresh("fresh");
    plant_latches(&inst);
    let (out, json) = up(&inst, &dir, &short_drive(&dir, ""));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && json["passed"] == true,
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains(
            "a scenario starts as a fresh device: latched faults [drive_fault, \
             wheel_feedback_stale] of an earlier run forgotten"
        ),
        "{stdout}"
    );
    // and a clean end leaves nothing of the instance behind
    assert_eq!(instance_leftovers(&inst), Vec::<String>::new());
    let _ = std::fs::remove_dir_all(&dir);
    forget_instance(&inst);
}

/// A scenario that keeps an earlier run's latches and so never arms judged nothing: it says
/// so on its first line, with the command that clears them, and no assertion is reported as
/// broken by it.
#[test]
fn inherited_latches_that_keep_a_run_from_arming_are_not_measured_and_say_how_to_clear() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let (inst, dir) = fresh("kept");
    plant_latches(&inst);
    let (out, json) = up(&inst, &dir, &short_drive(&dir, "keep_latches = true"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(!out.status.success(), "{stdout}");
    let verdict = stdout
        .lines()
        .find(|l| l.starts_with("scenario short-drive:"))
        .unwrap_or_else(|| panic!("no verdict line: {stdout}"));
    assert!(
        verdict.starts_with("scenario short-drive: NOT MEASURED: the supervisor never armed")
            && verdict.contains(
                "latched faults [drive_fault, wheel_feedback_stale] kept from an earlier run"
            )
            && verdict.contains(&format!("`qolo clean --instance {inst} --latched-faults`")),
        "{verdict}"
    );
    assert!(json["not_measured"].is_string(), "{json}");
    // the store is kept for the next run, as asked
    assert_eq!(
        std::fs::read_to_string(qolo_mesh::latch_file(&inst)).unwrap(),
        LATCHED_AT_REST
    );
    // and the command it names does what it says
    let out = run("qolo", &["clean", "--instance", &inst, "--latched-faults"]);
    assert!(out.status.success(), "{out:?}");
    assert_eq!(instance_leftovers(&inst), Vec::<String>::new());
    let _ = std::fs::remove_dir_all(&dir);
    forget_instance(&inst);
}

/// Before: after `kill -9` of the launcher and `qolo clean`, the command key
/// (/dev/shm/qolo_<instance>.credentials, 0400) stayed, and such files piled up.
#[test]
fn kill_9_of_the_launcher_and_qolo_clean_leave_nothing_of_the_instance() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let (inst, dir) = fresh("k9");
    let (mut child, _lines) = launch_until_ready(&inst, &dir, "60");
    assert!(
        qolo_mesh::credentials_dir(&inst).exists(),
        "the key is where it is handed out"
    );
    child.kill().unwrap();
    child.wait().unwrap();
    // the children die with it (PR_SET_PDEATHSIG)
    let until = Instant::now() + Duration::from_secs(10);
    while ["sim", "sensors", "intent", "safety", "motor", "logger"]
        .iter()
        .any(|n| pid_of(n, &inst).is_some())
    {
        assert!(Instant::now() < until, "children outlived the launcher");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        !instance_leftovers(&inst).is_empty(),
        "nothing to clean: not measured"
    );
    let out = run("qolo", &["clean", "--instance", &inst]);
    assert!(out.status.success(), "{out:?}");
    assert_eq!(instance_leftovers(&inst), Vec::<String>::new());
    let _ = std::fs::remove_dir_all(&dir);
}

/// A folder at the instance's private path that others may write (or that somebody else
/// owns) could hold a planted store: the launcher refuses it in one line. (An empty one it
/// removes and makes anew.)
#[test]
fn an_instance_folder_open_to_others_is_refused() {
    use std::os::unix::fs::PermissionsExt;
    let inst = instance("open");
    forget_instance(&inst);
    let dir = qolo_mesh::instance_dir(&inst);
    std::fs::create_dir_all(&dir).unwrap();
    // a store in it that says nothing is latched: anybody could have written it
    std::fs::write(
        qolo_mesh::latch_file(&inst),
        "qolo-latch-store 1\nlatched 0\nengaged 0\n",
    )
    .unwrap();
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
    let out = run(
        "qolo",
        &[
            "up",
            "--config",
            "deploy/config/vm.toml",
            "--instance",
            &inst,
            "--duration-s",
            "2",
        ],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("is open to other users (mode 777)") && stderr.contains("remove it"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
    forget_instance(&inst);
}

/// Before: a restarted motor whose drive-command subscriber table a rogue had filled said only
/// "not open after 3.0 s (ExceedsMaxSupportedSubscribers)". Now it names the holders.
#[test]
fn a_full_subscriber_table_names_its_holders() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let (inst, dir) = fresh("full");
    let (mut child, _lines) = launch_until_ready(&inst, &dir, "25");
    let cfg = qolo_config::Config::default();
    let rogue = qolo_mesh::Mesh::join("rogue", &inst, &cfg.mesh).unwrap();
    let mut held = Vec::new();
    // every free slot of the drive command's subscriber table
    while let Ok(s) = rogue.subscriber::<qolo_msg::DriveCommand>(1, false) {
        held.push(s);
        if held.len() > 20 {
            break;
        }
    }
    assert!(!held.is_empty(), "the rogue got no slot: not measured");
    // the motor dies; its slot goes to the rogue (which cleans up dead nodes as it retries)
    let motor = pid_of("motor", &inst).expect("motor running");
    let _ = Command::new("kill")
        .args(["-9", &motor.to_string()])
        .status();
    let until = Instant::now() + Duration::from_secs(3);
    while Instant::now() < until {
        if let Ok(s) = rogue.subscriber::<qolo_msg::DriveCommand>(1, false) {
            held.push(s);
            break;
        }
    }
    let log = dir.join(&inst).join("motor.log");
    let until = Instant::now() + Duration::from_secs(15);
    let said = loop {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        if let Some(l) = text
            .lines()
            .find(|l| l.contains("ExceedsMaxSupportedSubscribers"))
        {
            break l.to_string();
        }
        assert!(
            Instant::now() < until,
            "the restarted motor never reported the full table: not measured\n{text}"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(
        said.contains("subscriber(s), held by")
            && said.contains(&format!("pid {} (rogue)", std::process::id())),
        "{said}"
    );
    drop(held);
    drop(rogue);
    let _ = child.kill();
    let _ = child.wait();
    let _ = run("qolo", &["clean", "--instance", &inst]);
    let _ = std::fs::remove_dir_all(&dir);
    forget_instance(&inst);
}
