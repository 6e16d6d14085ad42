//! The control path's wake-up: one futex word per topic, in a small file of the instance's
//! private folder that the owner makes. iceoryx2 still carries the data (loaned samples written
//! in place); only how a consumer sleeps and how a producer wakes it is ours.
//!
//! Why: iceoryx2 0.10's `ipc` event is a Unix datagram (notify = `sendto`, wait = `ppoll`
//! then `recvfrom`), so every hop paid a socket peer's kernel path on top of the shared-memory
//! bookkeeping (BENCHMARKS.md). Here a producer that nobody waits for makes no system call, one
//! that somebody waits for makes one `FUTEX_WAKE`, and a consumer sleeps in `FUTEX_WAIT_BITSET`
//! to an exact absolute CLOCK_MONOTONIC deadline (a datagram's receive timeout is rounded up to
//! whole jiffies).
//!
//! The word holds one bit that matters, [`SLEEPING`]: a consumer sets it (an atomic or), looks
//! once more for data, and sleeps only while the word still reads as it left it; a producer,
//! after each send, swaps in 0 and calls the kernel only if the bit was set. Either the
//! producer's swap comes first in the word's order, and the consumer's or then sees the sample
//! (the swap releases it, the or acquires it), or the or comes first and the producer sees the
//! bit. So no wake-up is lost, without a waiter count:
//! - a consumer killed after setting the bit leaves it set until the next send clears it (one
//!   needless `FUTEX_WAKE`): nothing is left wrong for longer than one cycle;
//! - a producer killed between its send and its swap leaves the consumer asleep until its own
//!   deadline (the fill-in cycle), which it finds the sample at: as with the datagram;
//! - a rogue writing the word can wake a loop early (it looks for data, finds none and sleeps
//!   again) but never past its deadline, which the kernel keeps, and what a loop acts on is
//!   still only what its subscriber admits.
// The unsafe calls of this module: mapping the word's file, and the two futex system calls.
#![allow(unsafe_code)]

use std::os::fd::AsRawFd;
use std::path::Path;
use std::ptr::NonNull;
use std::sync::atomic::{AtomicU32, Ordering};

/// Set by a consumer about to sleep; cleared by the producer's next send.
pub const SLEEPING: u32 = 1;

/// The size of a word's file [bytes]: one cache line, the word at its start.
const FILE_BYTES: u64 = 64;

/// A topic's wake-up word, mapped from its file (shared with every process of the instance
/// that maps the same file).
#[derive(Debug)]
pub struct WakeWord {
    word: NonNull<AtomicU32>,
    /// How long to look for data before sleeping [ns] (`mesh.wake_spin_us`; 0: not at all).
    spin_ns: u64,
}

// SAFETY: the mapping is only reached through the AtomicU32, which may be used from any
// thread; it lives until drop, which unmaps it once.
unsafe impl Send for WakeWord {}
// SAFETY: as above: every access is atomic.
unsafe impl Sync for WakeWord {}

/// Why a [`WakeWord::sleep`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slept {
    /// Woken, or the word was not as the sleeper left it: look again.
    Woken,
    /// The deadline passed.
    Deadline,
    /// A signal arrived: the caller looks at its shutdown flag.
    Interrupted,
}

impl WakeWord {
    /// Makes the word's file if it is missing (only the instance's owner does), and maps it.
    /// An existing file is kept as it is: processes that still map it keep being woken.
    pub fn create(path: &Path) -> std::io::Result<WakeWord> {
        use std::os::unix::fs::OpenOptionsExt;
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .mode(0o660)
            .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
            .open(path)?;
        if file.metadata()?.len() < FILE_BYTES {
            file.set_len(FILE_BYTES)?;
        }
        // every process of the instance's group writes it, whatever the owner's umask
        use std::os::unix::fs::PermissionsExt;
        file.set_permissions(std::fs::Permissions::from_mode(0o660))?;
        WakeWord::map(&file, path)
    }

    /// Maps the word's file the owner made; `NotFound` until it has.
    pub fn open(path: &Path) -> std::io::Result<WakeWord> {
        use std::os::unix::fs::OpenOptionsExt;
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
            .open(path)?;
        WakeWord::map(&file, path)
    }

    fn map(file: &std::fs::File, path: &Path) -> std::io::Result<WakeWord> {
        let meta = file.metadata()?;
        // a word beyond the end of the file would fault (SIGBUS) when touched
        if !meta.is_file() || meta.len() < 4 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!(
                    "{}: not a wake-up word ({} bytes): stop the instance and `qolo clean` it",
                    path.display(),
                    meta.len()
                ),
            ));
        }
        // SAFETY: a fresh shared mapping of 4 bytes (a page) of a file we hold open: the kernel
        // picks the address; we check the result before using it.
        let p = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                4,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        if p == libc::MAP_FAILED {
            return Err(std::io::Error::last_os_error());
        }
        let word = NonNull::new(p.cast::<AtomicU32>())
            .ok_or_else(|| std::io::Error::other("mmap returned a null mapping"))?;
        Ok(WakeWord { word, spin_ns: 0 })
    }

    /// Looks for data this long before sleeping [ns] (0: sleeps at once).
    pub fn with_spin_ns(mut self, spin_ns: u64) -> WakeWord {
        self.spin_ns = spin_ns;
        self
    }

    fn word(&self) -> &AtomicU32 {
        // SAFETY: the mapping is page-aligned, at least 4 bytes long and lives as long as self.
        unsafe { self.word.as_ref() }
    }

    /// The producer's half, after each send: clears [`SLEEPING`] and wakes the sleepers if it
    /// was set. True if it called the kernel.
    pub fn notify(&self) -> bool {
        if self.word().swap(0, Ordering::AcqRel) & SLEEPING == 0 {
            return false;
        }
        // SAFETY: FUTEX_WAKE on a word of a live shared mapping; it reads no other memory.
        unsafe {
            libc::syscall(
                libc::SYS_futex,
                self.word.as_ptr(),
                libc::FUTEX_WAKE,
                i32::MAX,
                std::ptr::null::<libc::timespec>(),
                std::ptr::null::<u32>(),
                0u32,
            );
        }
        true
    }

    /// The consumer's half: returns true as soon as `ready()` does (data to read), false once
    /// `deadline_ns` (CLOCK_MONOTONIC) passed or a signal arrived with nothing to read. Never
    /// sleeps past the deadline, whatever the word holds.
    pub fn wait_until(&self, deadline_ns: u64, mut ready: impl FnMut() -> bool) -> bool {
        if self.spin_ns > 0 {
            let until = crate::clock::now_ns()
                .saturating_add(self.spin_ns)
                .min(deadline_ns);
            while crate::clock::now_ns() < until {
                if ready() {
                    return true;
                }
                std::hint::spin_loop();
            }
        }
        loop {
            if ready() {
                return true;
            }
            // (a deadline already gone: no registration, so no needless wake for the producer)
            if crate::clock::now_ns() >= deadline_ns {
                return false;
            }
            let seen = self.register();
            // a send between the first look and the registration saw no sleeper: look again
            if ready() {
                return true;
            }
            match self.sleep(seen, deadline_ns) {
                Slept::Woken => {}
                Slept::Deadline | Slept::Interrupted => return ready(),
            }
        }
    }

    /// Says that a consumer is about to sleep; returns the word as it then is (what
    /// [`WakeWord::sleep`] waits on). Public for the tests that kill a consumer right here.
    #[doc(hidden)]
    pub fn register(&self) -> u32 {
        self.word().fetch_or(SLEEPING, Ordering::AcqRel) | SLEEPING
    }

    /// Sleeps while the word reads `seen`, until woken or `deadline_ns` (CLOCK_MONOTONIC).
    #[doc(hidden)]
    pub fn sleep(&self, seen: u32, deadline_ns: u64) -> Slept {
        let ts = libc::timespec {
            tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: FUTEX_WAIT_BITSET on a word of a live shared mapping, with a timespec on our
        // stack that outlives the call; without FUTEX_CLOCK_REALTIME the time is an absolute
        // CLOCK_MONOTONIC one.
        let r = unsafe {
            libc::syscall(
                libc::SYS_futex,
                self.word.as_ptr(),
                libc::FUTEX_WAIT_BITSET,
                seen,
                &ts as *const libc::timespec,
                std::ptr::null::<u32>(),
                libc::FUTEX_BITSET_MATCH_ANY,
            )
        };
        if r == 0 {
            return Slept::Woken;
        }
        match std::io::Error::last_os_error().raw_os_error() {
            Some(libc::EAGAIN) => Slept::Woken,
            Some(libc::ETIMEDOUT) => Slept::Deadline,
            Some(libc::EINTR) => Slept::Interrupted,
            // anything else (a kernel without futexes): sleep to the deadline, never spin
            _ => {
                crate::clock::sleep_until(deadline_ns);
                Slept::Deadline
            }
        }
    }

    /// The word as it is (for tests and diagnostics).
    pub fn load(&self) -> u32 {
        self.word().load(Ordering::Acquire)
    }
}

impl Drop for WakeWord {
    fn drop(&mut self) {
        // SAFETY: the mapping made in `map`, unmapped once; nothing refers to it after drop.
        unsafe {
            libc::munmap(self.word.as_ptr().cast(), 4);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::now_ns;
    use std::sync::atomic::AtomicBool;
    use std::sync::Arc;

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("qolo-wake-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir.join("word")
    }

    #[test]
    fn a_send_nobody_waits_for_calls_no_kernel_and_a_sleeper_is_woken_by_the_next() {
        let path = scratch("wake");
        let producer = WakeWord::create(&path).unwrap();
        let consumer = WakeWord::open(&path).unwrap();
        assert!(!producer.notify(), "nobody sleeps: no system call");
        let data = Arc::new(AtomicBool::new(false));
        let d = data.clone();
        let t0 = now_ns();
        // a lost wake-up would sleep the whole 30 s
        let waiter = std::thread::spawn(move || {
            consumer.wait_until(t0 + 30_000_000_000, || d.load(Ordering::Acquire))
        });
        while producer.load() & SLEEPING == 0 {
            std::thread::yield_now();
        }
        data.store(true, Ordering::Release);
        assert!(producer.notify(), "a sleeper: one FUTEX_WAKE");
        assert!(waiter.join().unwrap(), "woken with data");
        assert!(now_ns() - t0 < 25_000_000_000, "woken, not timed out");
        assert_eq!(producer.load(), 0, "the bit is cleared by the send");
    }

    #[test]
    fn a_wait_without_data_ends_at_its_deadline_not_before() {
        let path = scratch("deadline");
        let w = WakeWord::create(&path).unwrap();
        let deadline = now_ns() + 20_000_000;
        assert!(!w.wait_until(deadline, || false));
        assert!(now_ns() >= deadline, "not before the deadline");
    }

    #[test]
    fn a_consumer_gone_after_registering_leaves_the_bit_for_one_send_only() {
        let path = scratch("gone");
        let producer = WakeWord::create(&path).unwrap();
        {
            let consumer = WakeWord::open(&path).unwrap();
            consumer.register();
            // dropped here without sleeping, as a consumer killed between the two
        }
        assert!(
            producer.notify(),
            "the first send finds the bit and wakes nobody"
        );
        assert!(
            !producer.notify(),
            "the next makes no system call: nothing left wrong"
        );
    }

    #[test]
    fn a_rogue_writing_the_word_wakes_a_loop_early_but_never_past_its_deadline_nor_with_data() {
        let path = scratch("rogue");
        let w = WakeWord::create(&path).unwrap();
        let rogue_word = WakeWord::open(&path).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let rogue = std::thread::spawn(move || {
            let mut x: u32 = 0x9E37_79B9;
            while !s.load(Ordering::Relaxed) {
                x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                rogue_word.word().store(x, Ordering::Relaxed);
                if x & 3 == 0 {
                    rogue_word.notify();
                }
            }
        });
        for _ in 0..20 {
            let deadline = now_ns() + 5_000_000;
            assert!(
                !w.wait_until(deadline, || false),
                "no data, whatever the word says"
            );
            assert!(now_ns() >= deadline);
        }
        stop.store(true, Ordering::Relaxed);
        rogue.join().unwrap();
    }

    #[test]
    fn a_file_that_is_no_word_is_refused_with_what_to_do() {
        let path = scratch("short");
        std::fs::write(&path, b"ab").unwrap();
        let e = WakeWord::open(&path).unwrap_err().to_string();
        assert!(
            e.contains("not a wake-up word") && e.contains("qolo clean"),
            "{e}"
        );
        let link = path.with_file_name("link");
        std::os::unix::fs::symlink(&path, &link).unwrap();
        assert!(WakeWord::open(&link).is_err(), "a link is not followed");
        assert_eq!(
            WakeWord::open(&path.with_file_name("none"))
                .unwrap_err()
                .kind(),
            std::io::ErrorKind::NotFound
        );
    }
}
