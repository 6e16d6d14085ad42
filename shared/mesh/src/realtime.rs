//! What `--realtime` asks of the kernel: locked memory, the control chain's CPUs, and a
//! SCHED_FIFO priority. Each refusal is said once, with what grants it, and the process
//! runs on: a laptop, CI or a container without the rights still runs the mesh.

use qolo_config::RealtimeConfig;

/// Applies `cfg` to the calling thread, and so to the process when called before any other
/// thread is started (threads inherit it), as the services do; one line per refusal.
pub fn apply(node: &str, cfg: &RealtimeConfig) -> Vec<String> {
    let mut refused = Vec::new();
    if cfg.lock_memory {
        use nix::sys::mman::{mlockall, MlockAllFlags};
        if let Err(e) = mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            refused.push(format!(
                "mlockall: {e}: memory stays pageable (LimitMEMLOCK=infinity in the unit grants it)"
            ));
        }
    }
    let Some(priority) = cfg.priority_of(node) else {
        return refused; // not on the control chain: normal scheduling, any CPU
    };
    if !cfg.cpus.is_empty() {
        let mut set = nix::sched::CpuSet::new();
        let mut bad = None;
        for cpu in &cfg.cpus {
            if set.set(*cpu).is_err() {
                bad = Some(*cpu);
            }
        }
        let pinned = match bad {
            Some(cpu) => Err(format!("CPU {cpu} is beyond what the kernel supports")),
            None => nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &set)
                .map_err(|e| e.to_string()),
        };
        if let Err(e) = pinned {
            refused.push(format!(
                "CPU affinity {:?}: {e}: runs on any CPU (does the board have them?)",
                cfg.cpus
            ));
        }
    }
    if let Err(e) = set_fifo(priority) {
        refused.push(format!(
            "SCHED_FIFO priority {priority}: {e}: runs at normal priority \
             (LimitRTPRIO={priority} or more in the unit grants it)"
        ));
    }
    refused
}

/// Makes the calling thread SCHED_FIFO at `priority` (threads it starts later inherit it).
#[allow(unsafe_code)]
fn set_fifo(priority: i32) -> Result<(), std::io::Error> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: sched_setscheduler reads the one sched_param we pass by reference for the
    // duration of the call; pid 0 is this process. No memory is handed over.
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The scheduling policy and priority of this process, as the kernel reports them.
pub fn current() -> (i32, i32) {
    // SAFETY: both calls take a pid (0: us) and return plain integers.
    #[allow(unsafe_code)]
    let policy = unsafe { libc::sched_getscheduler(0) };
    let mut param = libc::sched_param { sched_priority: 0 };
    #[allow(unsafe_code)]
    // SAFETY: writes one sched_param we own.
    let _ = unsafe { libc::sched_getparam(0, &mut param) };
    (policy, param.sched_priority)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_process_outside_the_chain_is_left_at_normal_priority() {
        let cfg = RealtimeConfig {
            lock_memory: false,
            ..RealtimeConfig::default()
        };
        assert!(apply("logger", &cfg).is_empty());
        assert_eq!(current().0, libc::SCHED_OTHER);
    }

    #[test]
    fn a_refusal_is_a_line_naming_what_grants_it() {
        // CPU 1023 exists on no machine here: refused, said, and the process runs on
        let cfg = RealtimeConfig {
            lock_memory: false,
            cpus: vec![1023],
            sensors_priority: 1,
            ..RealtimeConfig::default()
        };
        let child = std::thread::spawn(move || apply("sensors", &cfg));
        let lines = child.join().unwrap();
        assert!(
            lines.iter().any(|l| l.contains("CPU affinity [1023]")),
            "{lines:?}"
        );
    }
}
