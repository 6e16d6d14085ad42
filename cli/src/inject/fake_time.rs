//! `clock_step`: the children's wall clock stepped by a preloaded shim.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The wall-clock shim (cli/shim/wallclock_step.c), built by build.rs.
const WALLCLOCK_SHIM: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/libqolo_wallclock.so"));

/// The wall-clock shim, preloaded into every child: its offset file steps their
/// CLOCK_REALTIME and nothing else.
pub(crate) struct FakeTime {
    lib: PathBuf,
    file: PathBuf,
    /// Interior: the spawner holds a shared borrow for the whole run.
    offset_s: std::cell::Cell<f64>,
}

impl FakeTime {
    pub(crate) fn new(run_dir: &Path) -> Result<FakeTime, String> {
        let lib = std::path::absolute(run_dir.join("libqolo_wallclock.so"))
            .map_err(|e| format!("{}: {e}", run_dir.display()))?;
        std::fs::write(&lib, WALLCLOCK_SHIM).map_err(|e| format!("{}: {e}", lib.display()))?;
        let file = std::path::absolute(run_dir.join("wallclock_offset_s"))
            .map_err(|e| format!("{}: {e}", run_dir.display()))?;
        std::fs::write(&file, "0\n").map_err(|e| format!("{}: {e}", file.display()))?;
        Ok(FakeTime {
            lib,
            file,
            offset_s: std::cell::Cell::new(0.0),
        })
    }

    pub(crate) fn apply(&self, cmd: &mut Command) {
        cmd.env("LD_PRELOAD", &self.lib)
            .env("QOLO_WALLCLOCK_OFFSET_FILE", &self.file);
    }

    /// Steps the children's wall clock by `step_s`; returns the total offset [s].
    pub(crate) fn step(&self, step_s: f64) -> Result<f64, String> {
        let total = self.offset_s.get() + step_s;
        self.offset_s.set(total);
        std::fs::write(&self.file, offset_text(total))
            .map_err(|e| format!("{}: {e}", self.file.display()))?;
        Ok(total)
    }
}

/// What the shim reads: the offset in whole seconds.
fn offset_text(total_s: f64) -> String {
    format!("{}\n", total_s.round() as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_offset_is_written_in_whole_seconds() {
        assert_eq!(offset_text(0.0), "0\n");
        assert_eq!(offset_text(-3600.0), "-3600\n");
        assert_eq!(offset_text(2.5), "3\n");
        assert_eq!(offset_text(-0.4), "0\n");
    }

    #[test]
    fn steps_add_up_in_the_offset_file() {
        let dir = super::super::scratch("faketime");
        let ft = FakeTime::new(&dir).unwrap();
        let read = || std::fs::read_to_string(dir.join("wallclock_offset_s")).unwrap();
        assert_eq!(read(), "0\n");
        assert!(dir.join("libqolo_wallclock.so").metadata().unwrap().len() > 0);
        assert_eq!(ft.step(-3600.0).unwrap(), -3600.0);
        assert_eq!(read(), "-3600\n");
        assert!((ft.step(7200.4).unwrap() - 3600.4).abs() < 1e-9);
        assert_eq!(read(), "3600\n");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_child_gets_the_shim_and_its_offset_file() {
        let dir = super::super::scratch("faketime-env");
        let ft = FakeTime::new(&dir).unwrap();
        let mut cmd = Command::new("true");
        ft.apply(&mut cmd);
        let envs: Vec<_> = cmd.get_envs().collect();
        let lib = dir.join("libqolo_wallclock.so");
        let file = dir.join("wallclock_offset_s");
        assert!(envs.contains(&("LD_PRELOAD".as_ref(), Some(lib.as_os_str()))));
        assert!(envs.contains(&(
            "QOLO_WALLCLOCK_OFFSET_FILE".as_ref(),
            Some(file.as_os_str())
        )));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
