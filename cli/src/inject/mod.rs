//! The fault injectors `qolo up` drives: the process and mesh faults of a scenario (the plant
//! faults are the sim's). Each is started by the launcher's supervise loop when its fault is
//! due and pumped by it on every pass; what they decide without a process is unit-tested here.

mod cpu_load;
mod fake_time;
mod flood;
mod latch_store;
mod rogue;
mod storm;

pub(crate) use cpu_load::load_cpus;
pub(crate) use fake_time::FakeTime;
pub(crate) use flood::Flood;
pub(crate) use latch_store::{plant_folder, plant_path};
pub(crate) use rogue::Rogue;
pub(crate) use storm::Storm;

/// A scratch directory for a test, empty, unique to the test and this process.
#[cfg(test)]
fn scratch(test: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("qolo-inject-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a scratch directory");
    dir
}
