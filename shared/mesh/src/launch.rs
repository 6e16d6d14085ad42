//! What a launcher needs: one launcher per instance at a time, children that die with it,
//! and the places it keeps an instance's lock and credentials.

use std::fs::File;
use std::io::{Read, Seek, Write};
use std::path::PathBuf;
use std::process::Command;

/// The lock that makes a launcher the one owner of an instance (tmpfs: gone with a reboot).
pub fn lock_path(instance: &str) -> PathBuf {
    PathBuf::from(format!("/dev/shm/qolo_{instance}.lock"))
}

/// Held for as long as a launcher owns its instance. The kernel releases it when the holder
/// dies, however it dies, so a crash never leaves an instance locked.
pub struct InstanceLock {
    _file: nix::fcntl::Flock<File>,
}

impl InstanceLock {
    /// Takes the instance, or says who holds it (touching nothing of theirs).
    pub fn acquire(instance: &str) -> Result<InstanceLock, String> {
        crate::mesh::validate_instance(instance)?;
        let path = lock_path(instance);
        let what = |e: &dyn std::fmt::Display| format!("lock {}: {e}", path.display());
        use std::os::unix::fs::OpenOptionsExt;
        let file = File::options()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .mode(0o660)
            .open(&path)
            .map_err(|e| what(&e))?;
        let mut file =
            match nix::fcntl::Flock::lock(file, nix::fcntl::FlockArg::LockExclusiveNonblock) {
                Ok(f) => f,
                Err((mut f, nix::errno::Errno::EWOULDBLOCK)) => {
                    let mut holder = String::new();
                    let _ = f.read_to_string(&mut holder);
                    let holder = holder.trim();
                    return Err(format!(
                        "instance {instance:?} is already run by {} (lock {}): stop it first, \
                         or use another --instance",
                        if holder.is_empty() {
                            "another launcher".to_string()
                        } else {
                            format!("pid {holder}")
                        },
                        path.display()
                    ));
                }
                Err((_, e)) => return Err(what(&e)),
            };
        // Ours now: say who holds it, for the next one who asks.
        file.set_len(0).map_err(|e| what(&e))?;
        file.rewind().map_err(|e| what(&e))?;
        writeln!(file, "{}", std::process::id()).map_err(|e| what(&e))?;
        Ok(InstanceLock { _file: file })
    }
}

/// The pid of the `qolo` launcher that holds `instance`, if one runs. Read from the lock file
/// without touching the lock (a monitor must never make a starting launcher fail).
pub fn launcher_of(instance: &str) -> Option<u32> {
    let pid: u32 = std::fs::read_to_string(lock_path(instance))
        .ok()?
        .trim()
        .parse()
        .ok()?;
    let comm = std::fs::read_to_string(format!("/proc/{pid}/comm")).ok()?;
    (comm.trim() == "qolo").then_some(pid)
}

/// Makes the child started by `cmd` die when this process dies, even by SIGKILL: the kernel
/// sends it SIGKILL when its parent goes (PR_SET_PDEATHSIG). A launcher that vanishes then
/// takes its children with it instead of leaving them running unsupervised; for the device
/// that is the same as a kill of every process, which the design handles.
///
/// The signal follows the thread that spawned the child: spawn from a thread that lives as
/// long as the children (the main thread).
#[allow(unsafe_code)]
pub fn die_with_parent(cmd: &mut Command) {
    use std::os::unix::process::CommandExt;
    let parent = nix::unistd::getpid();
    // SAFETY: the closure runs in the child between fork and exec. It calls prctl and getppid
    // only (both async-signal-safe), allocates nothing and touches no lock of the parent.
    unsafe {
        cmd.pre_exec(move || {
            nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGKILL)
                .map_err(std::io::Error::from)?;
            // The parent may have died before the line above: then nobody would signal us.
            if nix::unistd::getppid() != parent {
                return Err(std::io::Error::other("the launcher is gone"));
            }
            Ok(())
        });
    }
}

/// Removes the instance's shared-memory segments that stay of size zero.
///
/// iceoryx2 0.10 opens a segment of size zero by waiting for it to be sized, with no time
/// limit (`iceoryx2-cal` `dynamic_storage/posix_shared_memory.rs`: `MappingSizeIsZero` loops
/// on). A process killed between creating a segment and sizing it leaves exactly that, and the
/// next process to open it (a subscriber connecting to the dead publisher, the launcher
/// among them) hangs for good: seen in CI after a restart storm of the supervisor. A live
/// creator sizes its segment in the same breath, so one seen empty for `min_age` is a dead
/// creator's; once it is gone, the waiting open fails with "does not exist" and the opener
/// goes on (the dead node's cleanup removes the rest of what it held). Ages are kept on the
/// monotonic clock from when a sweep first saw the segment empty: a wall-clock step (NTP at
/// boot) cannot make a fresh segment look old.
#[derive(Debug, Default)]
pub struct UnsizedSweeper {
    seen: std::collections::HashMap<String, std::time::Instant>,
}

impl UnsizedSweeper {
    /// One sweep: returns the names removed.
    pub fn sweep(&mut self, instance: &str, min_age: std::time::Duration) -> Vec<String> {
        let prefix = format!("iox2_{instance}_");
        let Ok(entries) = std::fs::read_dir("/dev/shm") else {
            return Vec::new();
        };
        let now = std::time::Instant::now();
        let mut empty = std::collections::HashMap::new();
        let mut removed = Vec::new();
        for e in entries.filter_map(|e| e.ok()) {
            let name = e.file_name().to_string_lossy().into_owned();
            if !name.starts_with(&prefix) {
                continue;
            }
            let Ok(meta) = e.metadata() else { continue };
            if !meta.is_file() || meta.len() != 0 {
                continue;
            }
            let first = self.seen.get(&name).copied().unwrap_or(now);
            if now.duration_since(first) >= min_age {
                if std::fs::remove_file(e.path()).is_ok() {
                    removed.push(name);
                }
            } else {
                empty.insert(name, first);
            }
        }
        // forget what was sized or removed meanwhile
        self.seen = empty;
        removed
    }
}

/// How often the owner looks for segments a dead process never sized.
pub const SWEEP_EVERY: std::time::Duration = std::time::Duration::from_millis(100);
/// How long a segment must stay empty to be a dead creator's (a live one sizes it at once;
/// a stalled VM pauses for up to ~150 ms).
pub const SWEEP_MIN_AGE: std::time::Duration = std::time::Duration::from_millis(500);

/// Runs an [`UnsizedSweeper`] every [`SWEEP_EVERY`] on a thread of its own (the thread that
/// would hang in the open is the one that cannot do it), reporting each removal on stderr.
pub fn spawn_unsized_segment_sweeper(instance: &str) -> std::io::Result<()> {
    let (every, min_age) = (SWEEP_EVERY, SWEEP_MIN_AGE);
    let instance = instance.to_string();
    std::thread::Builder::new()
        .name("qolo-shm-sweep".into())
        .spawn(move || {
            let mut sweeper = UnsizedSweeper::default();
            loop {
                std::thread::sleep(every);
                for name in sweeper.sweep(&instance, min_age) {
                    eprintln!(
                        "\nqolo: removed /dev/shm/{name}: a process died while creating it, and \
                         whoever opened it next would have waited for ever"
                    );
                }
            }
        })
        .map(|_| ())
}

/// What every owner of an instance (`qolo up`, `qolo mesh`) does first: take the instance's
/// lock (or say who holds it) and read its iceoryx2 config.
pub fn claim_instance(instance: &str) -> Result<(InstanceLock, iceoryx2::config::Config), String> {
    let lock = InstanceLock::acquire(instance)?;
    let config = crate::mesh::instance_config(instance).map_err(|e| e.to_string())?;
    Ok((lock, config))
}
