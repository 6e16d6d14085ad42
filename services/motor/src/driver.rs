//! The driver state machine: command watchdog, acceleration limits, CiA 402 master for the two
//! wheel drives. `step` is pure: frames received and `now` in, frames to send and state out.

use crate::bus::{CanFrame, FrameBuf};
use crate::cia402::{self, cw, nmt_state, Message, State402};
use crate::kinematics::{from_drive_units, to_drive_units, wheel_speeds};
use qolo_config::MotorConfig;
use qolo_msg::{DriveCommand, DriveMode, DriveState, Wheel, WheelState};

/// Heartbeat period of the driver on the bus [ns].
const HEARTBEAT_PERIOD_NS: u64 = 100_000_000;
/// NMT start is repeated this often while a drive is not operational [ns].
const NMT_RETRY_NS: u64 = 500_000_000;

/// What the master knows of one drive.
#[derive(Debug, Clone, Copy)]
struct Link {
    node: u8,
    state: Option<State402>,
    operational: bool,
    actual_units: i32,
    last_feedback_ns: Option<u64>,
    last_nmt_ns: Option<u64>,
    /// The fault-reset bit sent last cycle (a reset acts on the rising edge).
    reset_bit: bool,
    emcy_count: u32,
    /// The drive rebooted after we had heard it: reported as a fault until motion is off.
    rebooted: bool,
}

impl Link {
    fn new(node: u8) -> Link {
        Link {
            node,
            state: None,
            operational: false,
            actual_units: 0,
            last_feedback_ns: None,
            last_nmt_ns: None,
            reset_bit: false,
            emcy_count: 0,
            rebooted: false,
        }
    }

    fn drive_state(&self) -> DriveState {
        match self.state {
            None => DriveState::Unknown,
            Some(State402::OperationEnabled) => DriveState::Enabled,
            Some(State402::QuickStopActive) => DriveState::QuickStop,
            Some(State402::Fault | State402::FaultReactionActive) => DriveState::Fault,
            Some(_) => DriveState::Disabled,
        }
    }

    /// The controlword that moves this drive toward enabled (or toward disabled).
    fn controlword(&mut self, enable: bool) -> u16 {
        let reset_was = self.reset_bit;
        self.reset_bit = false;
        match self.state {
            Some(State402::Fault) if !enable => {
                // Reset faults only at standstill with motion not requested: a rising edge.
                self.reset_bit = !reset_was;
                if self.reset_bit {
                    cw::FAULT_RESET
                } else {
                    cw::DISABLE_VOLTAGE
                }
            }
            Some(State402::Fault | State402::FaultReactionActive) => cw::DISABLE_VOLTAGE,
            _ if !enable => cw::SHUTDOWN,
            Some(State402::SwitchOnDisabled) => cw::SHUTDOWN,
            Some(State402::ReadyToSwitchOn) => cw::SWITCH_ON,
            Some(State402::SwitchedOn | State402::OperationEnabled) => cw::ENABLE_OPERATION,
            Some(State402::QuickStopActive) => cw::DISABLE_VOLTAGE,
            Some(State402::NotReady) | None => cw::SHUTDOWN,
        }
    }
}

/// The motor driver.
#[derive(Debug, Clone)]
pub struct Driver {
    cfg: MotorConfig,
    links: [Link; 2],
    v_mps: f64,
    omega_radps: f64,
    last_ns: Option<u64>,
    last_heartbeat_ns: Option<u64>,
    rx_rejected: u32,
    tx_errors: u32,
    frames: FrameBuf,
}

/// Moves `x` toward `target` by at most `step`.
fn approach(x: f64, target: f64, step: f64) -> f64 {
    if x < target {
        (x + step).min(target)
    } else {
        (x - step).max(target)
    }
}

impl Driver {
    /// A driver with both drives unknown and the wheels commanded at zero.
    pub fn new(cfg: MotorConfig) -> Driver {
        let links = [Link::new(cfg.node_left), Link::new(cfg.node_right)];
        Driver {
            cfg,
            links,
            v_mps: 0.0,
            omega_radps: 0.0,
            last_ns: None,
            last_heartbeat_ns: None,
            rx_rejected: 0,
            tx_errors: 0,
            frames: FrameBuf::default(),
        }
    }

    /// Handles one received frame. Unknown ids, wrong lengths and frames carrying our own
    /// transmit ids (someone else speaking as us) are counted and ignored.
    pub fn receive(&mut self, frame: &CanFrame, now_ns: u64) {
        let ours = |node: u8| self.links.iter().position(|l| l.node == node);
        match cia402::decode(frame) {
            Some(Message::Tpdo1 {
                node,
                statusword,
                actual,
            }) => match ours(node).and_then(|i| self.links.get_mut(i)) {
                Some(l) => {
                    l.state = Some(State402::from_statusword(statusword));
                    l.actual_units = actual;
                    l.last_feedback_ns = Some(now_ns);
                    l.operational = true;
                }
                None => self.rx_rejected += 1,
            },
            Some(Message::Heartbeat { node, state }) => {
                match ours(node).and_then(|i| self.links.get_mut(i)) {
                    Some(l) => {
                        l.operational = state == nmt_state::OPERATIONAL;
                        if state == nmt_state::BOOT_UP {
                            // A drive that rebooted knows nothing: start it again at once,
                            // and say so: mid-drive it dropped its wheel for a while.
                            l.rebooted |= l.state.is_some();
                            l.state = None;
                            l.last_nmt_ns = None;
                        }
                    }
                    None => self.rx_rejected += 1,
                }
            }
            Some(Message::Emcy { node, .. }) => {
                match ours(node).and_then(|i| self.links.get_mut(i)) {
                    Some(l) => l.emcy_count += 1,
                    None => self.rx_rejected += 1,
                }
            }
            // SYNC, NMT and RPDOs are ours to send: receiving one means a second master.
            Some(Message::Sync | Message::Nmt { .. } | Message::Rpdo1 { .. }) | None => {
                self.rx_rejected += 1
            }
        }
    }

    /// Counts a frame the backend failed to send.
    pub fn tx_failed(&mut self) {
        self.tx_errors += 1;
    }

    /// True if the command is younger than the watchdog limit at `now_ns`.
    pub fn command_fresh(&self, cmd: Option<&DriveCommand>, now_ns: u64) -> bool {
        cmd.is_some_and(|c| {
            c.header.stamp_ns <= now_ns
                && (now_ns - c.header.stamp_ns) as f64 <= self.cfg.watchdog_ms * 1e6
        })
    }

    /// One cycle at `now_ns` with the newest drive command. Returns the frames to send (in
    /// order) and the wheel state to publish.
    pub fn step(&mut self, cmd: Option<&DriveCommand>, now_ns: u64) -> (&[CanFrame], WheelState) {
        let c = &self.cfg;
        let dt_s = match self.last_ns {
            Some(last) => (now_ns.saturating_sub(last) as f64 * 1e-9).min(0.01),
            None => 0.0,
        };
        self.last_ns = Some(now_ns);
        let fresh = self.command_fresh(cmd, now_ns);
        let mode = cmd
            .filter(|_| fresh)
            .map(|c| DriveMode::from_u8(c.mode))
            .unwrap_or(DriveMode::Disabled);
        let (target_v, target_w, a, alpha) = match (fresh, mode, cmd) {
            (true, DriveMode::Drive | DriveMode::ControlledStop, Some(cmd))
                if cmd.v_mps.is_finite() && cmd.omega_radps.is_finite() =>
            {
                (cmd.v_mps, cmd.omega_radps, c.a_max_mps2, c.alpha_max_radps2)
            }
            (true, _, _) => (0.0, 0.0, c.a_max_mps2, c.alpha_max_radps2),
            // Our own watchdog: nobody fresh is in charge, ramp to zero.
            (false, _, _) => (
                0.0,
                0.0,
                c.watchdog_decel_mps2,
                c.watchdog_decel_mps2 / c.half_track_m,
            ),
        };
        self.v_mps = approach(self.v_mps, target_v, a * dt_s);
        self.omega_radps = approach(self.omega_radps, target_w, alpha * dt_s);
        let moving = self.v_mps != 0.0 || self.omega_radps != 0.0;
        // Drives stay enabled while anything moves or motion is allowed; disabled otherwise.
        let enable =
            moving || (fresh && matches!(mode, DriveMode::Drive | DriveMode::ControlledStop));
        let speeds = wheel_speeds(self.v_mps, self.omega_radps, c.half_track_m);

        self.frames.clear();
        let mut wheels = [Wheel::default(); 2];
        for ((link, speed), wheel) in self.links.iter_mut().zip(speeds).zip(wheels.iter_mut()) {
            let needs_start = !link.operational
                && link
                    .last_nmt_ns
                    .is_none_or(|t| now_ns.saturating_sub(t) >= NMT_RETRY_NS);
            if needs_start {
                self.frames.push(cia402::nmt(cia402::NMT_START, link.node));
                link.last_nmt_ns = Some(now_ns);
            }
            if !enable {
                link.rebooted = false;
            }
            let control = link.controlword(enable);
            let target = if link.state == Some(State402::OperationEnabled) && enable {
                to_drive_units(speed, c)
            } else {
                0
            };
            self.frames.push(cia402::rpdo1(link.node, control, target));
            let stale = link
                .last_feedback_ns
                .is_none_or(|t| now_ns.saturating_sub(t) as f64 > c.feedback_stale_ms * 1e6);
            *wheel = Wheel {
                commanded_mps: speed,
                measured_mps: from_drive_units(link.actual_units, c),
                current_a: 0.0,
                drive_state: link.drive_state() as u8,
                fault: link.drive_state() == DriveState::Fault || link.rebooted,
                stale,
            };
        }
        self.frames.push(cia402::sync());
        if self
            .last_heartbeat_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= HEARTBEAT_PERIOD_NS)
        {
            self.frames
                .push(cia402::heartbeat(c.master_node, nmt_state::OPERATIONAL));
            self.last_heartbeat_ns = Some(now_ns);
        }
        let [left, right] = wheels;
        let (measured_v_mps, measured_omega_radps) =
            crate::kinematics::base_motion(left.measured_mps, right.measured_mps, c.half_track_m);
        let state = WheelState {
            header: qolo_msg::Header {
                origin_ns: cmd.map(|c| c.header.origin_ns).unwrap_or(0),
                ..qolo_msg::Header::default()
            },
            wheel: wheels,
            measured_v_mps,
            measured_omega_radps,
            bus_state: 0,
            watchdog_active: !fresh,
            tx_errors: self.tx_errors,
            rx_rejected: self.rx_rejected,
        };
        (self.frames.as_slice(), state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use qolo_msg::Header;

    const P: u64 = 2_500_000;

    fn cmd(now: u64, v: f64, mode: DriveMode) -> DriveCommand {
        DriveCommand {
            header: Header {
                stamp_ns: now,
                ..Header::default()
            },
            v_mps: v,
            omega_radps: 0.0,
            mode: mode as u8,
            brake_release: true,
        }
    }

    /// A minimal drive answering every cycle with TPDO1 in the state its controlword leads to.
    fn answer(d: &mut Driver, frames: &[CanFrame], now: u64, states: &mut [State402; 2]) {
        for f in frames {
            if let Some(Message::Rpdo1 {
                node,
                controlword,
                target,
            }) = cia402::decode(f)
            {
                let i = usize::from(node - 1);
                let s = &mut states[i];
                *s = match (*s, controlword) {
                    (State402::SwitchOnDisabled, cw::SHUTDOWN) => State402::ReadyToSwitchOn,
                    (State402::ReadyToSwitchOn, cw::SWITCH_ON) => State402::SwitchedOn,
                    (State402::SwitchedOn, cw::ENABLE_OPERATION) => State402::OperationEnabled,
                    (State402::OperationEnabled | State402::SwitchedOn, cw::SHUTDOWN) => {
                        State402::ReadyToSwitchOn
                    }
                    (State402::Fault, cw::FAULT_RESET) => State402::SwitchOnDisabled,
                    (s, _) => s,
                };
                let actual = if *s == State402::OperationEnabled {
                    target
                } else {
                    0
                };
                d.receive(&cia402::tpdo1(node, s.statusword(), actual), now);
            }
        }
    }

    fn targets(frames: &[CanFrame]) -> Vec<i32> {
        frames
            .iter()
            .filter_map(|f| match cia402::decode(f) {
                Some(Message::Rpdo1 { target, .. }) => Some(target),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn enables_the_drives_and_follows_the_command_within_the_ramp() {
        let cfg = MotorConfig::default();
        let mut d = Driver::new(cfg.clone());
        let mut states = [State402::SwitchOnDisabled; 2];
        let mut t = 1_000_000_000;
        let mut last = WheelState::default();
        for _ in 0..400 {
            let c = cmd(t, 0.5, DriveMode::Drive);
            let (frames, ws) = d.step(Some(&c), t);
            let frames = frames.to_vec();
            answer(&mut d, &frames, t, &mut states);
            last = ws;
            t += P;
        }
        assert_eq!(states, [State402::OperationEnabled; 2]);
        assert!((last.wheel[0].commanded_mps - 0.5).abs() < 1e-9);
        assert_eq!(last.wheel[0].drive_state, DriveState::Enabled as u8);
        assert!(!last.watchdog_active);
    }

    #[test]
    fn every_cycle_ends_with_sync_after_both_rpdos() {
        let mut d = Driver::new(MotorConfig::default());
        let (frames, _) = d.step(None, 1_000);
        let ids: Vec<u32> = frames.iter().map(|f| f.id).collect();
        assert_eq!(ids, [0x000, 0x201, 0x000, 0x202, 0x080, 0x77E]);
        let (frames, _) = d.step(None, 1_000 + P);
        let ids: Vec<u32> = frames.iter().map(|f| f.id).collect();
        assert_eq!(ids, [0x201, 0x202, 0x080]);
    }

    #[test]
    fn a_stale_command_ramps_to_zero_then_disables() {
        let cfg = MotorConfig::default();
        let mut d = Driver::new(cfg.clone());
        let mut states = [State402::SwitchOnDisabled; 2];
        let mut t = 1_000_000_000;
        let mut c = cmd(t, 0.5, DriveMode::Drive);
        for _ in 0..400 {
            c = cmd(t, 0.5, DriveMode::Drive);
            let (frames, _) = d.step(Some(&c), t);
            let frames = frames.to_vec();
            answer(&mut d, &frames, t, &mut states);
            t += P;
        }
        // The command stops arriving; `c` stays the newest.
        let mut speeds = Vec::new();
        let start = t;
        while t < start + 1_000_000_000 {
            let (frames, ws) = d.step(Some(&c), t);
            let frames = frames.to_vec();
            answer(&mut d, &frames, t, &mut states);
            speeds.push((t - start, ws.wheel[0].commanded_mps, ws.watchdog_active));
            t += P;
        }
        // Within the watchdog limit (10 ms since the last command) nothing changes.
        assert!(speeds
            .iter()
            .filter(|(dt, _, _)| *dt + P < 10_000_000)
            .all(|s| s.1 == 0.5));
        // Then it ramps at watchdog_decel: 0.5 m/s at 1 m/s^2 is 0.5 s.
        let zero_at = speeds
            .iter()
            .find(|s| s.1 == 0.0)
            .map(|s| s.0)
            .unwrap_or(u64::MAX);
        assert!((490_000_000..530_000_000).contains(&zero_at), "{zero_at}");
        assert!(speeds.windows(2).all(|w| w[1].1 <= w[0].1));
        // And the drives end disabled.
        assert_eq!(states, [State402::ReadyToSwitchOn; 2]);
    }

    #[test]
    fn disabled_mode_commands_zero_target() {
        let mut d = Driver::new(MotorConfig::default());
        let mut states = [State402::SwitchOnDisabled; 2];
        let mut t = 1_000_000_000;
        for _ in 0..50 {
            let c = cmd(t, 0.7, DriveMode::Disabled);
            let (frames, _) = d.step(Some(&c), t);
            let frames = frames.to_vec();
            assert_eq!(targets(&frames), [0, 0]);
            answer(&mut d, &frames, t, &mut states);
            t += P;
        }
        assert_eq!(states, [State402::ReadyToSwitchOn; 2]);
    }

    #[test]
    fn a_faulted_drive_is_reset_only_while_motion_is_not_requested() {
        let mut d = Driver::new(MotorConfig::default());
        let mut states = [State402::Fault; 2];
        let mut t = 1_000_000_000;
        for _ in 0..10 {
            let c = cmd(t, 0.5, DriveMode::Drive);
            let (frames, _) = d.step(Some(&c), t);
            let frames = frames.to_vec();
            answer(&mut d, &frames, t, &mut states);
            t += P;
        }
        assert_eq!(states, [State402::Fault; 2]);
        for _ in 0..10 {
            let c = cmd(t, 0.0, DriveMode::Disabled);
            let (frames, _) = d.step(Some(&c), t);
            let frames = frames.to_vec();
            answer(&mut d, &frames, t, &mut states);
            t += P;
        }
        assert_ne!(states[0], State402::Fault);
    }

    #[test]
    fn a_drive_rebooting_mid_drive_is_reported_as_a_fault_until_motion_is_off() {
        let mut d = Driver::new(MotorConfig::default());
        let mut states = [State402::SwitchOnDisabled; 2];
        let mut t = 1_000_000_000;
        let go = |d: &mut Driver, states: &mut [State402; 2], t: &mut u64, mode| {
            let c = cmd(*t, 0.5, mode);
            let (frames, ws) = d.step(Some(&c), *t);
            let frames = frames.to_vec();
            answer(d, &frames, *t, states);
            *t += P;
            ws
        };
        for _ in 0..40 {
            go(&mut d, &mut states, &mut t, DriveMode::Drive);
        }
        // the left drive reboots: boot-up message, back to switch-on disabled
        d.receive(&cia402::heartbeat(1, nmt_state::BOOT_UP), t);
        states[0] = State402::SwitchOnDisabled;
        for _ in 0..40 {
            let ws = go(&mut d, &mut states, &mut t, DriveMode::Drive);
            assert!(
                ws.wheel[0].fault,
                "still reported while motion is requested"
            );
            assert!(!ws.wheel[1].fault);
        }
        // motion off: the ramp to zero runs out (0.5 m/s at a_max 1.5 m/s^2: 134 cycles)
        let mut ws = go(&mut d, &mut states, &mut t, DriveMode::Disabled);
        assert!(ws.wheel[0].fault, "still reported while the wheels roll");
        for _ in 0..200 {
            ws = go(&mut d, &mut states, &mut t, DriveMode::Disabled);
        }
        assert!(!ws.wheel[0].fault, "cleared once motion is off");
        // a drive's first boot-up (never heard before) is no fault
        let mut fresh = Driver::new(MotorConfig::default());
        fresh.receive(&cia402::heartbeat(1, nmt_state::BOOT_UP), t);
        let (_, ws) = fresh.step(Some(&cmd(t, 0.0, DriveMode::Drive)), t);
        assert!(!ws.wheel[0].fault);
    }

    #[test]
    fn frames_from_a_second_master_are_rejected() {
        let mut d = Driver::new(MotorConfig::default());
        d.receive(&cia402::sync(), 0);
        d.receive(&cia402::rpdo1(1, cw::ENABLE_OPERATION, 1000), 0);
        d.receive(&cia402::tpdo1(9, 0x27, 0), 0);
        let (_, ws) = d.step(None, 1);
        assert_eq!(ws.rx_rejected, 3);
        assert_eq!(ws.wheel[0].drive_state, DriveState::Unknown as u8);
    }

    #[test]
    fn nan_command_is_treated_as_zero() {
        let mut d = Driver::new(MotorConfig::default());
        let mut t = 1_000;
        for _ in 0..100 {
            let c = cmd(t, f64::NAN, DriveMode::Drive);
            let (_, ws) = d.step(Some(&c), t);
            assert_eq!(ws.wheel[0].commanded_mps, 0.0);
            t += P;
        }
    }
}
