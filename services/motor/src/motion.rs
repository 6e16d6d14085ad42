//! Motion: what the wheels should do this cycle, whatever bus carries it. The command
//! watchdog, the acceleration limits, the ramp to zero of a stop, and the wheel speed limit.

use crate::kinematics::wheel_speeds;
use qolo_config::MotorConfig;
use qolo_msg::{DriveCommand, DriveMode};

/// How long leaving takes at most [s]: the ramp from `v_max_mps` on the quick stop
/// deceleration, and the drives' release; the config keeps it within the 3 s that `qolo up`
/// and systemd (TimeoutStopSec) give a process to stop.
pub fn leave_limit_s(cfg: &MotorConfig) -> f64 {
    cfg.v_max_mps / cfg.quick_stop_decel_mps2 + 0.5
}

/// Longest time step a ramp takes at once [s]: a stalled process does not jump the wheels.
const MAX_DT_S: f64 = 0.01;

/// What the wheels should do this cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Ground speed of each wheel, left then right [m/s], within `motor.v_max_mps`.
    pub wheel_mps: [f64; 2],
    /// The drives are to be enabled (something moves, or motion is allowed).
    pub enable: bool,
    /// The drives are to stop on their own quick stop ramp.
    pub quick_stop: bool,
    /// A fresh command is in charge (false: our own watchdog ramps to zero).
    pub fresh: bool,
}

/// The base motion being ramped toward the command.
#[derive(Debug, Clone, Default)]
pub struct Motion {
    v_mps: f64,
    omega_radps: f64,
    last_ns: Option<u64>,
}

/// Moves `x` toward `target` by at most `step`.
fn approach(x: f64, target: f64, step: f64) -> f64 {
    if x < target {
        (x + step).min(target)
    } else {
        (x - step).max(target)
    }
}

/// True if the command is younger than the watchdog limit at `now_ns`.
pub fn command_fresh(cfg: &MotorConfig, cmd: Option<&DriveCommand>, now_ns: u64) -> bool {
    cmd.is_some_and(|c| {
        c.header.stamp_ns <= now_ns && (now_ns - c.header.stamp_ns) as f64 <= cfg.watchdog_ms * 1e6
    })
}

/// The first moment [ns] at which `cmd` is no longer fresh (the watchdog's ramp starts), so the
/// loop can wake then; `None` without a command.
pub fn command_stale_at_ns(cfg: &MotorConfig, cmd: Option<&DriveCommand>) -> Option<u64> {
    // `as` saturates: a NaN limit is 0 (stale at once), an infinite one never.
    let limit_ns = (cfg.watchdog_ms * 1e6).floor().max(0.0) as u64;
    cmd.map(|c| c.header.stamp_ns.saturating_add(limit_ns).saturating_add(1))
}

impl Motion {
    /// True while the ramped base motion is not zero.
    pub fn moving(&self) -> bool {
        self.v_mps != 0.0 || self.omega_radps != 0.0
    }

    fn dt_s(&mut self, now_ns: u64) -> f64 {
        let dt = match self.last_ns {
            Some(last) => (now_ns.saturating_sub(last) as f64 * 1e-9).min(MAX_DT_S),
            None => 0.0,
        };
        self.last_ns = Some(now_ns);
        dt
    }

    fn ramp(&mut self, (v, w, a, alpha): (f64, f64, f64, f64), dt_s: f64) {
        self.v_mps = approach(self.v_mps, v, a * dt_s);
        self.omega_radps = approach(self.omega_radps, w, alpha * dt_s);
    }

    fn wheels(&self, cfg: &MotorConfig) -> [f64; 2] {
        let lim = cfg.v_max_mps;
        wheel_speeds(self.v_mps, self.omega_radps, cfg.half_track_m).map(|s| s.clamp(-lim, lim))
    }

    /// One cycle at `now_ns` with the newest command; `bus_fault` (the bus was passive or off
    /// since motion was last off) stops on the quick stop ramp whatever the command says.
    pub fn step(
        &mut self,
        cfg: &MotorConfig,
        cmd: Option<&DriveCommand>,
        now_ns: u64,
        bus_fault: bool,
    ) -> Setpoint {
        let c = cfg;
        let dt_s = self.dt_s(now_ns);
        let fresh = command_fresh(cfg, cmd, now_ns);
        let mode = cmd
            .filter(|_| fresh)
            .map(|c| DriveMode::from_u8(c.mode))
            .unwrap_or(DriveMode::Disabled);
        let quick_stop = fresh && mode == DriveMode::QuickStop;
        let quick = (
            0.0,
            0.0,
            c.quick_stop_decel_mps2,
            c.quick_stop_decel_mps2 / c.half_track_m,
        );
        let target = match (fresh, mode, cmd) {
            _ if bus_fault => quick,
            (true, DriveMode::Drive | DriveMode::ControlledStop, Some(cmd))
                if cmd.v_mps.is_finite() && cmd.omega_radps.is_finite() =>
            {
                (cmd.v_mps, cmd.omega_radps, c.a_max_mps2, c.alpha_max_radps2)
            }
            // The drives' own quick stop ramp: follow it.
            (true, DriveMode::QuickStop, _) => quick,
            (true, _, _) => (0.0, 0.0, c.a_max_mps2, c.alpha_max_radps2),
            // Our own watchdog: nobody fresh is in charge, ramp to zero.
            (false, _, _) => (
                0.0,
                0.0,
                c.watchdog_decel_mps2,
                c.watchdog_decel_mps2 / c.half_track_m,
            ),
        };
        self.ramp(target, dt_s);
        // Drives stay enabled while anything moves or motion is allowed; disabled otherwise.
        let enable = self.moving()
            || (fresh
                && matches!(
                    mode,
                    DriveMode::Drive | DriveMode::ControlledStop | DriveMode::QuickStop
                ));
        Setpoint {
            wheel_mps: self.wheels(cfg),
            enable,
            quick_stop,
            fresh,
        }
    }

    /// One cycle of leaving: ramp to zero on the quick stop deceleration (the drives' own
    /// ramp, as if they had lost us) with the drives enabled, then disable them. Real time
    /// passes between calls: nothing is faked.
    pub fn shutdown_step(&mut self, cfg: &MotorConfig, now_ns: u64) -> Setpoint {
        let dt_s = self.dt_s(now_ns);
        let d = cfg.quick_stop_decel_mps2;
        self.ramp((0.0, 0.0, d, d / cfg.half_track_m), dt_s);
        Setpoint {
            wheel_mps: self.wheels(cfg),
            enable: self.moving(),
            quick_stop: false,
            fresh: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use qolo_msg::Header;

    const P: u64 = 2_500_000;

    fn cmd(now: u64, v: f64, w: f64, mode: DriveMode) -> DriveCommand {
        DriveCommand {
            header: Header {
                stamp_ns: now,
                ..Header::default()
            },
            v_mps: v,
            omega_radps: w,
            mode: mode as u8,
            ..DriveCommand::default()
        }
    }

    proptest::proptest! {
        /// The wake-up the loop takes for the watchdog is the first stale moment: fresh one
        /// nanosecond before it, stale at it, for any stamp and limit (fractional ms too).
        #[test]
        fn the_stale_moment_is_where_freshness_ends(
            stamp in 0u64..u64::MAX / 2,
            watchdog_ms in 0.0f64..1000.0,
        ) {
            let cfg = MotorConfig { watchdog_ms, ..MotorConfig::default() };
            let c = cmd(stamp, 0.0, 0.0, DriveMode::Drive);
            let at = command_stale_at_ns(&cfg, Some(&c)).unwrap();
            proptest::prop_assert!(at > stamp);
            proptest::prop_assert!(command_fresh(&cfg, Some(&c), at - 1));
            proptest::prop_assert!(!command_fresh(&cfg, Some(&c), at));
        }
    }

    #[test]
    fn no_command_has_no_stale_moment_and_the_default_is_ten_ms() {
        let cfg = MotorConfig::default();
        assert_eq!(command_stale_at_ns(&cfg, None), None);
        let c = cmd(1_000, 0.0, 0.0, DriveMode::Drive);
        // DESIGN.md: drive command stale at the motor process after 10 ms
        assert_eq!(
            command_stale_at_ns(&cfg, Some(&c)),
            Some(1_000 + 10_000_000 + 1)
        );
    }

    #[test]
    fn the_ramp_is_limited_by_the_acceleration_and_the_wheels_by_v_max() {
        let cfg = MotorConfig::default();
        let mut m = Motion::default();
        let mut t = 1_000_000_000;
        let mut last = 0.0;
        for i in 0..2000 {
            let sp = m.step(&cfg, Some(&cmd(t, 3.0, 0.0, DriveMode::Drive)), t, false);
            let [l, r] = sp.wheel_mps;
            assert!(l <= cfg.v_max_mps && r <= cfg.v_max_mps);
            if i > 0 {
                assert!(l - last <= cfg.a_max_mps2 * 0.0025 + 1e-12, "cycle {i}");
            }
            last = l;
            t += P;
        }
        assert_eq!(last, cfg.v_max_mps);
        // a spin at the limit clamps each wheel, not the sum
        let sp = m.step(&cfg, Some(&cmd(t, 1.5, 4.0, DriveMode::Drive)), t, false);
        assert!(sp.wheel_mps.iter().all(|s| s.abs() <= cfg.v_max_mps));
    }

    #[test]
    fn a_stale_command_ramps_to_zero_at_the_watchdog_deceleration_then_disables() {
        let cfg = MotorConfig::default();
        let mut m = Motion::default();
        let mut t = 1_000_000_000;
        for _ in 0..400 {
            m.step(&cfg, Some(&cmd(t, 0.5, 0.0, DriveMode::Drive)), t, false);
            t += P;
        }
        let stale = cmd(t, 0.5, 0.0, DriveMode::Drive);
        let mut cycles = 0;
        loop {
            t += P;
            let sp = m.step(&cfg, Some(&stale), t, false);
            cycles += 1;
            // fresh for the watchdog's 10 ms, then not
            assert_eq!(sp.fresh, cycles <= 4, "cycle {cycles}");
            if !sp.enable {
                assert_eq!(sp.wheel_mps, [0.0, 0.0]);
                break;
            }
        }
        // 0.5 m/s at 1 m/s^2 is 0.5 s = 200 cycles, plus the watchdog's 10 ms
        assert!((200..=206).contains(&cycles), "{cycles}");
    }

    #[test]
    fn shutdown_ramps_to_zero_in_real_time_and_then_disables() {
        let cfg = MotorConfig::default();
        let mut m = Motion::default();
        let mut t = 1_000_000_000;
        for _ in 0..400 {
            m.step(&cfg, Some(&cmd(t, 0.5, 0.0, DriveMode::Drive)), t, false);
            t += P;
        }
        let mut speeds = Vec::new();
        loop {
            let sp = m.shutdown_step(&cfg, t);
            speeds.push(sp.wheel_mps[0]);
            if !sp.enable {
                break;
            }
            t += P;
        }
        assert!(speeds.windows(2).all(|w| w[1] <= w[0]));
        // 0.5 m/s at 1.5 m/s^2: 0.33 s, 133 cycles
        assert!(
            (133..=135).contains(&speeds.len()),
            "{} cycles",
            speeds.len()
        );
        assert_eq!(speeds.last(), Some(&0.0));
    }

    #[test]
    fn a_bus_fault_stops_on_the_quick_stop_ramp_whatever_the_command() {
        let cfg = MotorConfig::default();
        let mut m = Motion::default();
        let mut t = 1_000_000_000;
        for _ in 0..400 {
            m.step(&cfg, Some(&cmd(t, 0.5, 0.0, DriveMode::Drive)), t, false);
            t += P;
        }
        let before = m.v_mps;
        let sp = m.step(&cfg, Some(&cmd(t, 0.5, 0.0, DriveMode::Drive)), t, true);
        let step = before - sp.wheel_mps[0];
        assert!((step - cfg.quick_stop_decel_mps2 * 0.0025).abs() < 1e-9);
    }
}
