//! What a process tells systemd: READY once its ports are open and its first cycle ran, and
//! a watchdog kick from its own loop while that loop keeps its deadlines. A hung loop stops
//! kicking by itself; a loop that runs but is chronically late stops kicking by this rule.
//!
//! The sd_notify protocol itself (a datagram of `KEY=VALUE` lines to `$NOTIFY_SOCKET`,
//! sd_notify(3)) written out here rather than taken from a crate: the socket is opened once
//! at start and each kick is one `send` of a constant, so the control loops allocate nothing.

use std::os::unix::net::UnixDatagram;

/// The link to the service manager, or nothing when none started us (laptops, CI, `qolo up`).
#[derive(Debug)]
pub struct ServiceManager {
    socket: Option<UnixDatagram>,
    /// `WatchdogSec=` as systemd passed it [ns]; none when the unit has no watchdog.
    watchdog_ns: Option<u64>,
    ready_sent: bool,
    misses_before: u64,
    /// A loop is healthy over a heartbeat window when at most this share of its cycles were
    /// late (`mesh.watchdog_late_share`).
    max_late_share: f64,
}

/// [`ServiceManager`]'s share of late cycles until told otherwise (the config's default).
const MAX_LATE_SHARE: f64 = 0.1;

impl ServiceManager {
    /// From the environment systemd gives a `Type=notify` service.
    pub fn from_env() -> ServiceManager {
        let var = |k: &str| std::env::var(k).ok();
        ServiceManager::from_vars(
            var("NOTIFY_SOCKET").as_deref(),
            var("WATCHDOG_USEC").as_deref(),
            var("WATCHDOG_PID").as_deref(),
            std::process::id(),
        )
    }

    /// From the variables themselves (`pid` is ours: a watchdog meant for another process of
    /// the unit is not ours to kick).
    pub fn from_vars(
        notify_socket: Option<&str>,
        watchdog_usec: Option<&str>,
        watchdog_pid: Option<&str>,
        pid: u32,
    ) -> ServiceManager {
        let socket = notify_socket.filter(|s| !s.is_empty()).and_then(|path| {
            let sock = UnixDatagram::unbound().ok()?;
            // Never wait for the service manager: a busy one whose queue is full would
            // otherwise stall the control loop in `send` (seen in the device test). A kick
            // that cannot go now is dropped; the next window sends another.
            sock.set_nonblocking(true).ok()?;
            let connected = match path.strip_prefix('@') {
                // an abstract socket: '@' stands for the leading NUL
                Some(name) => {
                    use std::os::linux::net::SocketAddrExt;
                    std::os::unix::net::SocketAddr::from_abstract_name(name)
                        .and_then(|a| sock.connect_addr(&a))
                }
                None => sock.connect(path),
            };
            match connected {
                Ok(()) => Some(sock),
                Err(e) => {
                    tracing::warn!("NOTIFY_SOCKET={path}: {e}: systemd will not hear from us");
                    None
                }
            }
        });
        let ours = watchdog_pid
            .map(|p| p.trim().parse::<u32>().is_ok_and(|p| p == pid))
            .unwrap_or(true);
        let watchdog_ns = watchdog_usec
            .and_then(|u| u.trim().parse::<u64>().ok())
            .filter(|u| *u > 0 && ours)
            .map(|u| u.saturating_mul(1000));
        ServiceManager {
            socket,
            watchdog_ns,
            ready_sent: false,
            misses_before: 0,
            max_late_share: MAX_LATE_SHARE,
        }
    }

    /// The share of a window's cycles that may be late while the loop still kicks its
    /// watchdog (`mesh.watchdog_late_share`, 0 to 1).
    pub fn with_late_share(mut self, share: f64) -> ServiceManager {
        self.max_late_share = share.clamp(0.0, 1.0);
        self
    }

    /// The unit's watchdog interval [ns], if it has one.
    pub fn watchdog_ns(&self) -> Option<u64> {
        self.watchdog_ns
    }

    /// Called once per heartbeat window from the loop: READY the first time (the ports are
    /// open and the loop went round once), then a kick if the window's cycles kept their
    /// deadlines (`cycles` in the window, `misses` since start). Returns what was sent.
    pub fn window(&mut self, cycles: u64, misses: u64) -> Option<&'static str> {
        let late = misses.saturating_sub(self.misses_before);
        self.misses_before = misses;
        let sock = self.socket.as_ref()?;
        if !self.ready_sent {
            // a READY the manager's full queue refused is sent again next window
            self.ready_sent = sock.send(b"READY=1").is_ok();
            return self.ready_sent.then_some("READY=1");
        }
        // A window without work is no fault of ours (an upstream process is down, and the
        // loop woke on its timeouts): only late work counts. A hung loop calls nothing.
        let healthy = late as f64 <= self.max_late_share * cycles as f64;
        if self.watchdog_ns.is_none() || !healthy {
            return None;
        }
        sock.send(b"WATCHDOG=1").ok().map(|_| "WATCHDOG=1")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn listener() -> (UnixDatagram, String, std::path::PathBuf) {
        let dir = std::env::temp_dir().join(format!(
            "qolo-notify-{}-{:?}",
            std::process::id(),
            std::thread::current().id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify");
        let l = UnixDatagram::bind(&path).unwrap();
        l.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        (l, path.to_string_lossy().into_owned(), dir)
    }

    fn recv(l: &UnixDatagram) -> Option<String> {
        let mut buf = [0u8; 256];
        let n = l.recv(&mut buf).ok()?;
        Some(String::from_utf8_lossy(buf.get(..n)?).into_owned())
    }

    #[test]
    fn the_late_share_is_the_config_s() {
        let (_l, path, dir) = listener();
        let mut sm =
            ServiceManager::from_vars(Some(&path), Some("1000000"), None, 1).with_late_share(0.5);
        assert_eq!(sm.window(1, 0), Some("READY=1"));
        // 20 late of 40: at the share, healthy; 21 more of 40: not
        assert_eq!(sm.window(40, 20), Some("WATCHDOG=1"));
        assert_eq!(sm.window(40, 41), None);
        // 1.0: only a loop that stops calling stops kicking
        let mut sm = sm.with_late_share(1.0);
        assert_eq!(sm.window(40, 81), Some("WATCHDOG=1"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn ready_after_the_first_cycle_then_kicks_only_while_healthy() {
        let (l, path, dir) = listener();
        let mut sm = ServiceManager::from_vars(Some(&path), Some("1000000"), None, 1);
        assert_eq!(sm.watchdog_ns(), Some(1_000_000_000));
        assert_eq!(sm.window(1, 0), Some("READY=1"));
        assert_eq!(recv(&l).as_deref(), Some("READY=1"));
        assert_eq!(sm.window(40, 0), Some("WATCHDOG=1"));
        assert_eq!(recv(&l).as_deref(), Some("WATCHDOG=1"));
        // 4 late of 40: still healthy; 5 more late of 40: not
        assert_eq!(sm.window(40, 4), Some("WATCHDOG=1"));
        assert_eq!(sm.window(40, 9), None);
        // an idle window (nothing came in) is healthy; a late one without work is not
        assert_eq!(sm.window(0, 9), Some("WATCHDOG=1"));
        assert_eq!(sm.window(0, 10), None);
        // back on time: kicks again
        assert_eq!(sm.window(40, 9), Some("WATCHDOG=1"));
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn a_service_manager_that_does_not_read_never_blocks_the_loop() {
        let (_l, path, dir) = listener();
        let mut sm = ServiceManager::from_vars(Some(&path), Some("1000000"), None, 1);
        let t = std::time::Instant::now();
        // far more than a datagram queue holds, none read
        let sent = (0..10_000).filter(|_| sm.window(40, 0).is_some()).count();
        assert!(
            sent < 10_000,
            "the queue never filled: the test proves nothing"
        );
        assert!(t.elapsed() < Duration::from_secs(5));
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn no_watchdog_no_kicks_and_another_pids_watchdog_is_not_ours() {
        let (_l, path, dir) = listener();
        let mut sm = ServiceManager::from_vars(Some(&path), None, None, 1);
        assert_eq!(sm.window(1, 0), Some("READY=1"));
        assert_eq!(sm.window(40, 0), None);
        let sm = ServiceManager::from_vars(Some(&path), Some("1000000"), Some("77"), 1);
        assert_eq!(sm.watchdog_ns(), None);
        let sm = ServiceManager::from_vars(Some(&path), Some("1000000"), Some("1"), 1);
        assert_eq!(sm.watchdog_ns(), Some(1_000_000_000));
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn without_systemd_nothing_is_sent_and_nothing_fails() {
        let mut sm = ServiceManager::from_vars(None, Some("1000000"), None, 1);
        assert_eq!(sm.window(40, 0), None);
        let mut sm = ServiceManager::from_vars(Some("/nonexistent/notify"), None, None, 1);
        assert_eq!(sm.window(40, 0), None);
    }
}
