//! The driver state machine: command watchdog, acceleration limits, and the master side of
//! the wheel bus in either profile (CiA 402 or the original Yamaha JW layout). `step` is pure:
//! frames received and `now` in, frames to send and state out.

use crate::kinematics::{from_drive_units, to_drive_units, wheel_speeds};
use qolo_config::{CanProfile, MotorConfig};
use qolo_msg::{DriveCommand, DriveMode, DriveState, Wheel, WheelState};
use qolo_wheelbus::bus::{BusError, CanFrame, FrameBuf, Received};
use qolo_wheelbus::cia402::{self, cw, nmt_state, object, sdo, State402};
use qolo_wheelbus::errframe::{self, BusLevel};
use qolo_wheelbus::yamaha_jw::{self, Side};

/// A drive that does not answer an NMT reset with its boot-up message within this is reset
/// again [ns].
const BOOT_TIMEOUT_NS: u64 = 1_000_000_000;
/// An SDO request unanswered this long is sent again [ns].
const SDO_TIMEOUT_NS: u64 = 50_000_000;
/// Tries of one SDO request before the drive counts as failed (and is reset again).
const SDO_TRIES: u8 = 3;
/// NMT start is repeated this often while a drive is not operational [ns].
const NMT_RETRY_NS: u64 = 500_000_000;
/// A frame carrying one of our own ids keeps `spoofing` set this long [ns].
const SPOOF_HOLD_NS: u64 = 1_000_000_000;
/// Consecutive JW feedback frames whose echo matches none of our last two commands before the
/// drive counts as faulty.
const JW_ECHO_MISMATCH_LIMIT: u8 = 3;

fn ms_ns(ms: f64) -> u64 {
    (ms * 1e6) as u64
}

/// One SDO write of the start-up configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct SdoWrite {
    index: u16,
    sub: u8,
    value: u32,
    size: u8,
}

/// Number of writes in the start-up configuration; one upload (the mode display) follows.
const CONFIG_WRITES: usize = 7;

/// The start-up configuration of a CiA 402 drive, from the config: mode, heartbeats, ramps.
fn config_plan(c: &MotorConfig) -> [SdoWrite; CONFIG_WRITES] {
    let per_s = |a_mps2: f64| to_drive_units(a_mps2, c).unsigned_abs();
    let w = |index, sub, value, size| SdoWrite {
        index,
        sub,
        value,
        size,
    };
    [
        w(
            object::MODE_OF_OPERATION,
            0,
            c.velocity_mode.code() as u32,
            1,
        ),
        // The drive stops by itself when our heartbeat is missing this long.
        w(
            object::CONSUMER_HEARTBEAT,
            1,
            (u32::from(c.master_node) << 16) | (c.drive_consumer_ms.round() as u32 & 0xFFFF),
            4,
        ),
        w(
            object::PRODUCER_HEARTBEAT,
            0,
            c.drive_heartbeat_ms.round() as u32 & 0xFFFF,
            2,
        ),
        w(object::PROFILE_ACCELERATION, 0, per_s(c.a_max_mps2), 4),
        w(object::PROFILE_DECELERATION, 0, per_s(c.a_max_mps2), 4),
        w(
            object::QUICK_STOP_DECELERATION,
            0,
            per_s(c.quick_stop_decel_mps2),
            4,
        ),
        w(object::QUICK_STOP_OPTION, 0, 6, 2),
    ]
}

/// Where a CiA 402 drive is in its start-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// NMT reset sent; waiting for the boot-up message.
    Reset,
    /// Writing the configuration, one SDO at a time (`CONFIG_WRITES` means the verify read).
    Configure { step: usize, tries: u8 },
    /// Configured: NMT operational, PDOs, the power state machine.
    Run,
}

/// What the master knows of one CiA 402 drive.
#[derive(Debug, Clone, Copy)]
struct Link {
    node: u8,
    phase: Phase,
    /// When the outstanding request of this phase (reset or SDO) was sent.
    sent_ns: Option<u64>,
    state: Option<State402>,
    operational: bool,
    actual_units: i32,
    last_feedback_ns: Option<u64>,
    last_heartbeat_ns: Option<u64>,
    last_nmt_ns: Option<u64>,
    /// The fault-reset bit sent last cycle (a reset acts on the rising edge).
    reset_bit: bool,
    emcy_code: u16,
    error_register: u8,
    /// The abort code of a refused configuration write (0x0504_0000: no answer).
    config_failed: Option<u32>,
    /// The drive rebooted or fell silent after we had it running: reported as a fault until
    /// motion is off.
    dropped: bool,
}

impl Link {
    fn new(node: u8) -> Link {
        Link {
            node,
            phase: Phase::Reset,
            sent_ns: None,
            state: None,
            operational: false,
            actual_units: 0,
            last_feedback_ns: None,
            last_heartbeat_ns: None,
            last_nmt_ns: None,
            reset_bit: false,
            emcy_code: 0,
            error_register: 0,
            config_failed: None,
            dropped: false,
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

    /// Starts the configuration over (after a boot-up message).
    fn booted(&mut self, now_ns: u64) {
        if self.phase == Phase::Run && self.state.is_some() {
            self.dropped = true;
        }
        self.phase = Phase::Configure { step: 0, tries: 0 };
        self.sent_ns = None;
        self.state = None;
        self.operational = false;
        self.last_nmt_ns = None;
        self.last_heartbeat_ns = Some(now_ns);
    }

    /// Back to the NMT reset (a lost drive, a failed configuration).
    fn restart(&mut self, now_ns: u64) {
        if self.phase == Phase::Run && self.state.is_some() {
            self.dropped = true;
        }
        self.phase = Phase::Reset;
        // a fresh reset is sent after the boot timeout, not at once: no reset storm
        self.sent_ns = Some(now_ns);
        self.state = None;
        self.operational = false;
    }

    /// Takes an SDO response `(command, index, sub, data)` during the configuration.
    fn sdo_reply(
        &mut self,
        (command, index, sub, data): (u8, u16, u8, u32),
        plan: &[SdoWrite],
        mode: u8,
        now_ns: u64,
    ) {
        let Phase::Configure { step, .. } = self.phase else {
            return;
        };
        let next = |l: &mut Link| {
            l.phase = Phase::Configure {
                step: step + 1,
                tries: 0,
            };
            l.sent_ns = None;
        };
        match plan.get(step) {
            Some(w) if w.index == index && w.sub == sub => match command {
                sdo::DOWNLOAD_OK => next(self),
                sdo::ABORT => {
                    self.config_failed = Some(data);
                    self.restart(now_ns);
                }
                _ => {}
            },
            Some(_) => {}
            None if index == object::MODE_DISPLAY && sub == 0 => match command {
                sdo::ABORT => {
                    self.config_failed = Some(data);
                    self.restart(now_ns);
                }
                c if c & 0xE2 == 0x42 => {
                    // expedited upload: the mode the drive now runs in
                    let n = sdo::expedited_size(c);
                    let v = data & (u32::MAX >> (8 * (4 - u32::from(n))));
                    if v == u32::from(mode) {
                        self.phase = Phase::Run;
                        self.sent_ns = None;
                        self.config_failed = None;
                        self.last_heartbeat_ns = Some(now_ns);
                    } else {
                        self.config_failed = Some(sdo::ABORT_RANGE);
                        self.restart(now_ns);
                    }
                }
                _ => {}
            },
            None => {}
        }
    }

    /// The controlword that moves this drive toward enabled (or toward disabled, or into
    /// quick stop).
    fn controlword(&mut self, enable: bool, quick_stop: bool) -> u16 {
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
            // The drive's own quick stop ramp; it stays there until motion is allowed again.
            Some(State402::OperationEnabled | State402::QuickStopActive) if quick_stop => {
                cw::QUICK_STOP
            }
            _ if !enable || quick_stop => cw::SHUTDOWN,
            Some(State402::SwitchOnDisabled) => cw::SHUTDOWN,
            Some(State402::ReadyToSwitchOn) => cw::SWITCH_ON,
            Some(State402::SwitchedOn | State402::OperationEnabled) => cw::ENABLE_OPERATION,
            Some(State402::QuickStopActive) => cw::DISABLE_VOLTAGE,
            Some(State402::NotReady) | None => cw::SHUTDOWN,
        }
    }
}

/// What the master knows of one JW drive.
#[derive(Debug, Clone, Copy, Default)]
struct JwLink {
    actual_raw: i16,
    last_feedback_ns: Option<u64>,
    echo_mismatches: u8,
    heard: bool,
}

/// The master side of the bus, per profile.
// One instance per process, built once: the size difference costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum Master {
    Cia402 {
        links: [Link; 2],
        plan: [SdoWrite; CONFIG_WRITES],
    },
    YamahaJw {
        links: [JwLink; 2],
        /// Our last two commands, newest first (left, right) [raw]: a drive echoes one of them.
        sent: [(i16, i16); 2],
    },
}

/// The motor driver.
#[derive(Debug, Clone)]
pub struct Driver {
    cfg: MotorConfig,
    master: Master,
    v_mps: f64,
    omega_radps: f64,
    last_ns: Option<u64>,
    last_heartbeat_ns: Option<u64>,
    rx_rejected: u32,
    tx_errors: u32,
    spoofed: u32,
    last_spoof_ns: Option<u64>,
    bus_errors: u32,
    /// The controller state from the newest error frame that reported one.
    controller: BusLevel,
    /// The interface refused to send (down, or bus-off without restart).
    interface_down: bool,
    /// The worst bus state since motion was last off: kept until then, so that a bus that
    /// recovers by itself never resumes motion.
    bus_held: BusLevel,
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
        let master = match cfg.profile {
            CanProfile::Cia402 => Master::Cia402 {
                links: [Link::new(cfg.node_left), Link::new(cfg.node_right)],
                plan: config_plan(&cfg),
            },
            CanProfile::YamahaJw => Master::YamahaJw {
                links: [JwLink::default(); 2],
                sent: [(0, 0); 2],
            },
        };
        Driver {
            cfg,
            master,
            v_mps: 0.0,
            omega_radps: 0.0,
            last_ns: None,
            last_heartbeat_ns: None,
            rx_rejected: 0,
            tx_errors: 0,
            spoofed: 0,
            last_spoof_ns: None,
            bus_errors: 0,
            controller: BusLevel::Active,
            interface_down: false,
            bus_held: BusLevel::Active,
            frames: FrameBuf::default(),
        }
    }

    fn spoof(&mut self, now_ns: u64) {
        self.spoofed = self.spoofed.saturating_add(1);
        self.last_spoof_ns = Some(now_ns);
    }

    /// Handles one received frame or error frame. Unknown ids and wrong lengths are counted
    /// and ignored; frames carrying our own transmit ids (someone else speaking as us) are
    /// counted as spoofed and reported.
    pub fn receive(&mut self, rx: &Received, now_ns: u64) {
        match rx {
            Received::Frame(f) => self.receive_frame(f, now_ns),
            Received::Error { class, data } => {
                self.bus_errors = self.bus_errors.saturating_add(1);
                if let Some(level) = errframe::decode(*class, data).level {
                    self.controller = level;
                }
            }
        }
    }

    fn receive_frame(&mut self, frame: &CanFrame, now_ns: u64) {
        let master_node = self.cfg.master_node;
        match &mut self.master {
            Master::Cia402 { links, plan } => {
                use cia402::Message as M;
                let msg = cia402::decode(frame);
                let ours = |node: u8| links.iter().position(|l| l.node == node);
                let mode = self.cfg.velocity_mode.code();
                match msg {
                    Some(M::Tpdo1 {
                        node,
                        statusword,
                        actual,
                    }) => match ours(node).and_then(|i| links.get_mut(i)) {
                        Some(l) if l.phase == Phase::Run => {
                            l.state = Some(State402::from_statusword(statusword));
                            l.actual_units = actual;
                            l.last_feedback_ns = Some(now_ns);
                            l.operational = true;
                        }
                        Some(_) => {}
                        None => self.rx_rejected = self.rx_rejected.saturating_add(1),
                    },
                    Some(M::Heartbeat { node, .. }) if node == master_node => self.spoof(now_ns),
                    Some(M::Heartbeat { node, state }) => {
                        match ours(node).and_then(|i| links.get_mut(i)) {
                            Some(l) => {
                                l.last_heartbeat_ns = Some(now_ns);
                                l.operational = state == nmt_state::OPERATIONAL;
                                if state == nmt_state::BOOT_UP {
                                    // A drive that booted knows nothing: configure it again,
                                    // and say so if it was running: it dropped its wheel.
                                    l.booted(now_ns);
                                }
                            }
                            None => self.rx_rejected = self.rx_rejected.saturating_add(1),
                        }
                    }
                    Some(M::Emcy {
                        node,
                        code,
                        register,
                    }) => match ours(node).and_then(|i| links.get_mut(i)) {
                        Some(l) => {
                            l.emcy_code = code;
                            l.error_register = register;
                        }
                        None => self.rx_rejected = self.rx_rejected.saturating_add(1),
                    },
                    Some(M::SdoResponse {
                        node,
                        command,
                        index,
                        sub,
                        data,
                    }) => match ours(node).and_then(|i| links.get_mut(i)) {
                        Some(l) => l.sdo_reply((command, index, sub, data), plan, mode, now_ns),
                        None => self.rx_rejected = self.rx_rejected.saturating_add(1),
                    },
                    // SYNC and NMT are ours to send; so are RPDOs and SDO requests to our
                    // drives: receiving one means somebody speaks as us.
                    Some(M::Sync | M::Nmt { .. }) => self.spoof(now_ns),
                    Some(M::Rpdo1 { node, .. } | M::SdoRequest { node, .. })
                        if ours(node).is_some() =>
                    {
                        self.spoof(now_ns)
                    }
                    Some(M::Rpdo1 { .. } | M::SdoRequest { .. }) | None => {
                        self.rx_rejected = self.rx_rejected.saturating_add(1)
                    }
                }
            }
            Master::YamahaJw { links, sent } => match yamaha_jw::decode(frame) {
                Some(yamaha_jw::Message::Feedback { side, echo, actual }) => {
                    let i = side.index();
                    let expected = |s: &(i16, i16)| match side {
                        Side::Left => s.0,
                        Side::Right => s.1,
                    };
                    let matches = sent.iter().any(|s| expected(s) == echo);
                    if let Some(l) = links.get_mut(i) {
                        l.actual_raw = actual;
                        l.last_feedback_ns = Some(now_ns);
                        l.heard = true;
                        l.echo_mismatches = if matches {
                            0
                        } else {
                            l.echo_mismatches.saturating_add(1)
                        };
                    }
                }
                Some(yamaha_jw::Message::Command { .. }) => self.spoof(now_ns),
                None => self.rx_rejected = self.rx_rejected.saturating_add(1),
            },
        }
    }

    /// Takes the result of one send: a refused send counts, and an interface that is down
    /// (or bus-off) is a bus fault until a send succeeds again.
    pub fn sent(&mut self, result: &Result<(), BusError>) {
        match result {
            Ok(()) => self.interface_down = false,
            Err(BusError::Down(_)) => {
                self.tx_errors = self.tx_errors.saturating_add(1);
                self.interface_down = true;
            }
            Err(_) => self.tx_errors = self.tx_errors.saturating_add(1),
        }
    }

    /// True if the command is younger than the watchdog limit at `now_ns`.
    pub fn command_fresh(&self, cmd: Option<&DriveCommand>, now_ns: u64) -> bool {
        cmd.is_some_and(|c| {
            c.header.stamp_ns <= now_ns
                && (now_ns - c.header.stamp_ns) as f64 <= self.cfg.watchdog_ms * 1e6
        })
    }

    /// The bus state as reported: the live one, or worse if it was worse since motion was
    /// last off.
    fn bus_level(&self) -> BusLevel {
        let live = if self.interface_down {
            BusLevel::Off
        } else {
            self.controller
        };
        live.max(self.bus_held)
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
        let quick_stop = fresh && mode == DriveMode::QuickStop;
        // After the bus was passive or off, we stop on the quick stop ramp and stay stopped
        // until motion is off, whatever the command says: no resumption by itself.
        let bus_fault = self.bus_held.max(self.bus_level()) >= BusLevel::Passive;
        let (target_v, target_w, a, alpha) = match (fresh, mode, cmd) {
            _ if bus_fault => (
                0.0,
                0.0,
                c.quick_stop_decel_mps2,
                c.quick_stop_decel_mps2 / c.half_track_m,
            ),
            (true, DriveMode::Drive | DriveMode::ControlledStop, Some(cmd))
                if cmd.v_mps.is_finite() && cmd.omega_radps.is_finite() =>
            {
                (cmd.v_mps, cmd.omega_radps, c.a_max_mps2, c.alpha_max_radps2)
            }
            // The drives' own quick stop ramp: follow it.
            (true, DriveMode::QuickStop, _) => (
                0.0,
                0.0,
                c.quick_stop_decel_mps2,
                c.quick_stop_decel_mps2 / c.half_track_m,
            ),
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
        let enable = moving
            || (fresh
                && matches!(
                    mode,
                    DriveMode::Drive | DriveMode::ControlledStop | DriveMode::QuickStop
                ));
        let speeds = wheel_speeds(self.v_mps, self.omega_radps, c.half_track_m);
        let stale_ns = ms_ns(c.feedback_stale_ms);
        let lost_ns = ms_ns(c.drive_heartbeat_timeout_ms);

        self.frames.clear();
        let mut wheels = [Wheel::default(); 2];
        match &mut self.master {
            Master::Cia402 { links, plan } => {
                for ((link, speed), wheel) in links.iter_mut().zip(speeds).zip(wheels.iter_mut()) {
                    if !enable {
                        link.dropped = false;
                    }
                    Self::cia402_cycle(link, plan, &mut self.frames, now_ns, lost_ns);
                    let control = link.controlword(enable, quick_stop);
                    let target = if link.state == Some(State402::OperationEnabled)
                        && enable
                        && !quick_stop
                    {
                        to_drive_units(speed, c)
                    } else {
                        0
                    };
                    if link.phase == Phase::Run {
                        self.frames.push(cia402::rpdo1(link.node, control, target));
                    }
                    let stale = link
                        .last_feedback_ns
                        .is_none_or(|t| now_ns.saturating_sub(t) > stale_ns);
                    *wheel = Wheel {
                        commanded_mps: speed,
                        measured_mps: from_drive_units(link.actual_units, c),
                        current_a: 0.0,
                        drive_state: link.drive_state() as u8,
                        fault: link.drive_state() == DriveState::Fault
                            || link.dropped
                            || link.config_failed.is_some(),
                        stale,
                        emcy_code: link.emcy_code,
                        error_register: link.error_register,
                    };
                }
                self.frames.push(cia402::sync());
                if self
                    .last_heartbeat_ns
                    .is_none_or(|t| now_ns.saturating_sub(t) >= ms_ns(c.heartbeat_ms))
                {
                    self.frames
                        .push(cia402::heartbeat(c.master_node, nmt_state::OPERATIONAL));
                    self.last_heartbeat_ns = Some(now_ns);
                }
            }
            Master::YamahaJw { links, sent } => {
                let [left, right] = speeds;
                let raw = |s: f64| {
                    if enable {
                        yamaha_jw::to_raw(s, c.wheel_radius_m)
                    } else {
                        0
                    }
                };
                let command = (raw(left), raw(right));
                *sent = [command, sent[0]];
                self.frames.push(yamaha_jw::command(command.0, command.1));
                for ((link, speed), wheel) in links.iter().zip(speeds).zip(wheels.iter_mut()) {
                    let stale = link
                        .last_feedback_ns
                        .is_none_or(|t| now_ns.saturating_sub(t) > stale_ns);
                    let state = match (link.heard, stale) {
                        (false, _) => DriveState::Unknown,
                        (true, true) => DriveState::Disabled,
                        (true, false) => DriveState::Enabled,
                    };
                    *wheel = Wheel {
                        commanded_mps: speed,
                        measured_mps: yamaha_jw::from_raw(link.actual_raw, c.wheel_radius_m),
                        current_a: 0.0,
                        drive_state: state as u8,
                        fault: link.echo_mismatches >= JW_ECHO_MISMATCH_LIMIT,
                        stale,
                        emcy_code: 0,
                        error_register: 0,
                    };
                }
            }
        }
        let live = self.bus_level();
        self.bus_held = if enable {
            self.bus_held.max(live)
        } else {
            BusLevel::Active
        };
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
            bus_state: self.bus_level() as u8,
            watchdog_active: !fresh,
            tx_errors: self.tx_errors,
            rx_rejected: self.rx_rejected,
            bus_errors: self.bus_errors,
            spoofed: self.spoofed,
            spoofing: self
                .last_spoof_ns
                .is_some_and(|t| now_ns.saturating_sub(t) < SPOOF_HOLD_NS),
            // counted by the command gate in front of the driver
            refused_commands: 0,
            // sealed by the publisher
            auth_tag: [0; qolo_msg::AUTH_TAG_LEN],
        };
        (self.frames.as_slice(), state)
    }

    /// The start-up and supervision part of one CiA 402 cycle for one drive.
    fn cia402_cycle(
        link: &mut Link,
        plan: &[SdoWrite; CONFIG_WRITES],
        frames: &mut FrameBuf,
        now_ns: u64,
        lost_ns: u64,
    ) {
        let due =
            |sent: Option<u64>, after: u64| sent.is_none_or(|t| now_ns.saturating_sub(t) >= after);
        match link.phase {
            Phase::Reset => {
                if due(link.sent_ns, BOOT_TIMEOUT_NS) {
                    frames.push(cia402::nmt(cia402::NMT_RESET, link.node));
                    link.sent_ns = Some(now_ns);
                }
            }
            Phase::Configure { step, tries } => {
                if link.sent_ns.is_some() && !due(link.sent_ns, SDO_TIMEOUT_NS) {
                    return;
                }
                if link.sent_ns.is_some() && tries + 1 >= SDO_TRIES {
                    // SDO abort code 0x0504_0000: protocol timed out.
                    link.config_failed = Some(0x0504_0000);
                    link.restart(now_ns);
                    return;
                }
                let tries = if link.sent_ns.is_some() {
                    tries + 1
                } else {
                    tries
                };
                let request = match plan.get(step) {
                    Some(w) => cia402::sdo_download(link.node, w.index, w.sub, w.value, w.size),
                    None => cia402::sdo_upload(link.node, object::MODE_DISPLAY, 0),
                };
                frames.push(request);
                link.phase = Phase::Configure { step, tries };
                link.sent_ns = Some(now_ns);
            }
            Phase::Run => {
                if link
                    .last_heartbeat_ns
                    .is_some_and(|t| now_ns.saturating_sub(t) > lost_ns)
                {
                    // Its heartbeat is gone: the drive is lost; start it over.
                    link.restart(now_ns);
                    return;
                }
                if !link.operational && due(link.last_nmt_ns, NMT_RETRY_NS) {
                    frames.push(cia402::nmt(cia402::NMT_START, link.node));
                    link.last_nmt_ns = Some(now_ns);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use qolo_msg::Header;
    use qolo_wheelbus::cia402::Message;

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
            ..DriveCommand::default()
        }
    }

    fn rx(f: CanFrame) -> Received {
        Received::Frame(f)
    }

    /// A minimal CiA 402 drive: boot-up after reset, an SDO server that accepts everything,
    /// NMT, and the power state machine; answers every RPDO with a TPDO1.
    #[derive(Debug, Clone)]
    struct Mock {
        node: u8,
        state: State402,
        operational: bool,
        mode: u8,
        writes: Vec<(u16, u8, u32)>,
        refuse: Option<u16>,
        silent: bool,
    }

    impl Mock {
        fn new(node: u8) -> Mock {
            Mock {
                node,
                state: State402::SwitchOnDisabled,
                operational: false,
                mode: 0,
                writes: Vec::new(),
                refuse: None,
                silent: false,
            }
        }

        fn answer(&mut self, f: &CanFrame, out: &mut Vec<CanFrame>) {
            if self.silent {
                return;
            }
            match cia402::decode(f) {
                Some(Message::Nmt { command, node }) if node == self.node || node == 0 => {
                    match command {
                        cia402::NMT_RESET => {
                            *self = Mock {
                                refuse: self.refuse,
                                ..Mock::new(self.node)
                            };
                            out.push(cia402::heartbeat(self.node, nmt_state::BOOT_UP));
                        }
                        cia402::NMT_START => self.operational = true,
                        _ => {}
                    }
                }
                Some(Message::SdoRequest {
                    node,
                    command,
                    index,
                    sub,
                    data,
                }) if node == self.node => {
                    if self.refuse == Some(index) {
                        out.push(cia402::sdo_response(
                            node,
                            sdo::ABORT,
                            index,
                            sub,
                            sdo::ABORT_RANGE,
                        ));
                    } else if command == sdo::UPLOAD_REQUEST {
                        out.push(cia402::sdo_response(
                            node,
                            0x4F,
                            index,
                            sub,
                            u32::from(self.mode),
                        ));
                    } else {
                        if index == object::MODE_OF_OPERATION {
                            self.mode = data as u8;
                        }
                        self.writes.push((index, sub, data));
                        out.push(cia402::sdo_response(node, sdo::DOWNLOAD_OK, index, sub, 0));
                    }
                }
                Some(Message::Rpdo1 {
                    node,
                    controlword,
                    target,
                }) if node == self.node && self.operational => {
                    let s = &mut self.state;
                    *s = match (*s, controlword) {
                        (State402::SwitchOnDisabled, cw::SHUTDOWN) => State402::ReadyToSwitchOn,
                        (State402::ReadyToSwitchOn, cw::SWITCH_ON) => State402::SwitchedOn,
                        (State402::SwitchedOn, cw::ENABLE_OPERATION) => State402::OperationEnabled,
                        (State402::OperationEnabled | State402::SwitchedOn, cw::SHUTDOWN) => {
                            State402::ReadyToSwitchOn
                        }
                        (
                            State402::OperationEnabled | State402::QuickStopActive,
                            cw::QUICK_STOP,
                        ) => State402::QuickStopActive,
                        (_, cw::DISABLE_VOLTAGE) if *s != State402::Fault => {
                            State402::SwitchOnDisabled
                        }
                        (State402::Fault, cw::FAULT_RESET) => State402::SwitchOnDisabled,
                        (s, _) => s,
                    };
                    let actual = if *s == State402::OperationEnabled {
                        target
                    } else {
                        0
                    };
                    out.push(cia402::tpdo1(node, s.statusword(), actual));
                    out.push(cia402::heartbeat(node, nmt_state::OPERATIONAL));
                }
                _ => {}
            }
        }
    }

    /// A driver and two mock drives on one bus.
    struct Bench {
        d: Driver,
        drives: [Mock; 2],
        t: u64,
        sent: Vec<CanFrame>,
    }

    impl Bench {
        fn new(cfg: MotorConfig) -> Bench {
            Bench {
                drives: [Mock::new(cfg.node_left), Mock::new(cfg.node_right)],
                d: Driver::new(cfg),
                t: 1_000_000_000,
                sent: Vec::new(),
            }
        }

        fn cycle(&mut self, c: Option<DriveCommand>) -> WheelState {
            let (frames, ws) = self.d.step(c.as_ref(), self.t);
            self.sent = frames.to_vec();
            let mut answers = Vec::new();
            for f in &self.sent {
                for m in self.drives.iter_mut() {
                    m.answer(f, &mut answers);
                }
            }
            for a in answers {
                self.d.receive(&rx(a), self.t);
            }
            self.t += P;
            ws
        }

        fn drive(&mut self, v: f64, mode: DriveMode, cycles: usize) -> WheelState {
            let mut ws = WheelState::default();
            for _ in 0..cycles {
                ws = self.cycle(Some(cmd(self.t, v, mode)));
            }
            ws
        }

        fn targets(&self) -> Vec<i32> {
            targets(&self.sent)
        }

        fn controlwords(&self) -> Vec<u16> {
            self.sent
                .iter()
                .filter_map(|f| match cia402::decode(f) {
                    Some(Message::Rpdo1 { controlword, .. }) => Some(controlword),
                    _ => None,
                })
                .collect()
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
    fn start_up_resets_configures_starts_and_enables_both_drives() {
        let cfg = MotorConfig::default();
        let mut b = Bench::new(cfg.clone());
        let ws = b.drive(0.5, DriveMode::Drive, 400);
        assert_eq!(
            b.drives.clone().map(|m| m.state),
            [State402::OperationEnabled; 2]
        );
        assert!((ws.wheel[0].commanded_mps - 0.5).abs() < 1e-9);
        assert_eq!(ws.wheel[0].drive_state, DriveState::Enabled as u8);
        assert!(!ws.wheel[0].fault && !ws.wheel[1].fault);
        assert!(!ws.watchdog_active);
        // the configuration, in order, from the config
        let writes = &b.drives[0].writes;
        assert_eq!(
            writes.first(),
            Some(&(object::MODE_OF_OPERATION, 0, 9)),
            "cyclic synchronous velocity by default"
        );
        assert!(writes.contains(&(object::CONSUMER_HEARTBEAT, 1, (0x7E << 16) | 50)));
        assert!(writes.contains(&(object::PRODUCER_HEARTBEAT, 0, 100)));
        // 1.5 m/s^2 at the wheel is 1191 motor rpm/s
        assert!(writes.contains(&(object::QUICK_STOP_DECELERATION, 0, 1191)));
        assert_eq!(writes.len(), CONFIG_WRITES);
    }

    #[test]
    fn the_first_cycle_resets_both_drives_then_syncs_and_beats() {
        let mut d = Driver::new(MotorConfig::default());
        let (frames, _) = d.step(None, 1_000);
        let f: Vec<(u32, Vec<u8>)> = frames
            .iter()
            .map(|f| (f.id, f.payload().to_vec()))
            .collect();
        assert_eq!(
            f,
            [
                (0x000, vec![0x81, 1]),
                (0x000, vec![0x81, 2]),
                (0x080, vec![]),
                (0x77E, vec![0x05])
            ]
        );
        // nothing answers: SYNC every cycle, our heartbeat every heartbeat_ms (20 ms)
        let (frames, _) = d.step(None, 1_000 + P);
        assert_eq!(frames.iter().map(|f| f.id).collect::<Vec<_>>(), [0x080]);
        let (frames, _) = d.step(None, 1_000 + 20_000_000);
        assert_eq!(
            frames.iter().map(|f| f.id).collect::<Vec<_>>(),
            [0x080, 0x77E]
        );
        // and the reset is repeated after the boot timeout
        let (frames, _) = d.step(None, 1_000 + BOOT_TIMEOUT_NS);
        assert_eq!(frames.iter().filter(|f| f.id == 0).count(), 2);
    }

    #[test]
    fn profile_velocity_mode_is_configured_when_chosen() {
        let cfg = MotorConfig {
            velocity_mode: qolo_config::VelocityMode::ProfileVelocity,
            ..MotorConfig::default()
        };
        let mut b = Bench::new(cfg);
        b.drive(0.0, DriveMode::Drive, 100);
        assert_eq!(b.drives[1].mode, 3);
        assert_eq!(b.drives[1].state, State402::OperationEnabled);
    }

    #[test]
    fn a_refused_configuration_is_a_drive_fault_and_the_drive_is_never_enabled() {
        let mut b = Bench::new(MotorConfig::default());
        b.drives[0].refuse = Some(object::CONSUMER_HEARTBEAT);
        let ws = b.drive(0.5, DriveMode::Drive, 400);
        assert!(
            ws.wheel[0].fault,
            "a drive that cannot stop by itself is no drive"
        );
        assert_ne!(b.drives[0].state, State402::OperationEnabled);
        assert_eq!(b.drives[1].state, State402::OperationEnabled);
        // once the drive accepts it (after the next reset), the fault clears
        b.drives[0].refuse = None;
        let ws = b.drive(0.0, DriveMode::Drive, 600);
        assert!(!ws.wheel[0].fault);
        assert_eq!(b.drives[0].state, State402::OperationEnabled);
    }

    #[test]
    fn a_silent_drive_during_configuration_is_a_drive_fault() {
        let mut b = Bench::new(MotorConfig::default());
        // boots, then never answers an SDO
        b.cycle(None);
        b.drives[1].silent = true;
        let ws = b.drive(0.0, DriveMode::Drive, 100);
        assert!(ws.wheel[1].fault);
        assert_eq!(ws.wheel[1].drive_state, DriveState::Unknown as u8);
    }

    #[test]
    fn a_stale_command_ramps_to_zero_then_disables() {
        let mut b = Bench::new(MotorConfig::default());
        b.drive(0.5, DriveMode::Drive, 400);
        let c = cmd(b.t - P, 0.5, DriveMode::Drive);
        // The command stops arriving; `c` stays the newest.
        let mut speeds = Vec::new();
        let start = b.t;
        while b.t < start + 1_000_000_000 {
            let t = b.t;
            let ws = b.cycle(Some(c));
            speeds.push((t - start, ws.wheel[0].commanded_mps, ws.watchdog_active));
        }
        // Within the watchdog limit (10 ms since the last command) nothing changes.
        assert!(speeds
            .iter()
            .filter(|(dt, _, _)| *dt + 2 * P < 10_000_000)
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
        assert_eq!(
            b.drives.clone().map(|m| m.state),
            [State402::ReadyToSwitchOn; 2]
        );
    }

    #[test]
    fn disabled_mode_commands_zero_target() {
        let mut b = Bench::new(MotorConfig::default());
        for _ in 0..100 {
            b.drive(0.7, DriveMode::Disabled, 1);
            assert!(b.targets().iter().all(|&t| t == 0));
        }
        assert_eq!(
            b.drives.clone().map(|m| m.state),
            [State402::ReadyToSwitchOn; 2]
        );
    }

    #[test]
    fn quick_stop_uses_the_drives_own_ramp_and_re_enables_only_through_disable() {
        let cfg = MotorConfig::default();
        let mut b = Bench::new(cfg.clone());
        b.drive(0.6, DriveMode::Drive, 400);
        let ws = b.drive(0.6, DriveMode::QuickStop, 1);
        assert_eq!(b.controlwords(), [cw::QUICK_STOP; 2]);
        assert_eq!(b.targets(), [0, 0]);
        assert_eq!(
            b.drives.clone().map(|m| m.state),
            [State402::QuickStopActive; 2]
        );
        assert!(ws.wheel[0].commanded_mps < 0.6);
        // our own view follows the quick stop ramp: 0.6 m/s at 1.5 m/s^2 is 0.4 s
        let mut n = 1;
        while b.drive(0.6, DriveMode::QuickStop, 1).wheel[0].commanded_mps > 0.0 {
            n += 1;
            assert!(n < 1000);
        }
        let t_s = n as f64 * P as f64 * 1e-9;
        assert!((t_s - 0.4).abs() < 0.01, "{t_s}");
        // it stays in quick stop while the mode says so
        b.drive(0.0, DriveMode::QuickStop, 10);
        assert_eq!(
            b.drives.clone().map(|m| m.state),
            [State402::QuickStopActive; 2]
        );
        // motion allowed again: out through switch-on disabled, then enabled
        b.drive(0.0, DriveMode::Drive, 10);
        assert_eq!(
            b.drives.clone().map(|m| m.state),
            [State402::OperationEnabled; 2]
        );
    }

    #[test]
    fn a_faulted_drive_is_reset_only_on_a_rising_edge_while_motion_is_not_requested() {
        let mut b = Bench::new(MotorConfig::default());
        b.drive(0.0, DriveMode::Drive, 100);
        b.drives[0].state = State402::Fault;
        b.drives[1].state = State402::Fault;
        let ws = b.drive(0.5, DriveMode::Drive, 20);
        assert!(ws.wheel[0].fault);
        assert_eq!(b.drives.clone().map(|m| m.state), [State402::Fault; 2]);
        assert!(b.controlwords().iter().all(|&c| c & cw::FAULT_RESET == 0));
        // motion off: no reset while the wheels still roll down the ramp
        let mut n = 0;
        loop {
            let ws = b.drive(0.0, DriveMode::Disabled, 1);
            if b.controlwords().contains(&cw::FAULT_RESET) {
                assert_eq!(ws.wheel[0].commanded_mps, 0.0, "reset only at standstill");
                break;
            }
            n += 1;
            assert!(n < 400, "no fault reset");
        }
        assert_eq!(b.controlwords(), [cw::FAULT_RESET; 2], "the rising edge");
        b.drive(0.0, DriveMode::Disabled, 10);
        assert_eq!(
            b.drives.clone().map(|m| m.state),
            [State402::ReadyToSwitchOn; 2]
        );
    }

    #[test]
    fn a_drive_rebooting_mid_drive_is_reported_as_a_fault_until_motion_is_off() {
        let mut b = Bench::new(MotorConfig::default());
        b.drive(0.5, DriveMode::Drive, 100);
        // the left drive reboots: boot-up message, back to switch-on disabled, unconfigured
        b.d.receive(&rx(cia402::heartbeat(1, nmt_state::BOOT_UP)), b.t);
        b.drives[0] = Mock::new(1);
        for _ in 0..40 {
            let ws = b.drive(0.5, DriveMode::Drive, 1);
            assert!(
                ws.wheel[0].fault,
                "still reported while motion is requested"
            );
            assert!(!ws.wheel[1].fault);
        }
        // it was configured again
        assert_eq!(b.drives[0].mode, 9);
        // motion off: the ramp to zero runs out (0.5 m/s at a_max 1.5 m/s^2: 134 cycles)
        let ws = b.drive(0.0, DriveMode::Disabled, 1);
        assert!(ws.wheel[0].fault, "still reported while the wheels roll");
        let ws = b.drive(0.0, DriveMode::Disabled, 200);
        assert!(!ws.wheel[0].fault, "cleared once motion is off");
        // a drive's first boot-up (never heard before) is no fault
        let mut fresh = Driver::new(MotorConfig::default());
        fresh.receive(&rx(cia402::heartbeat(1, nmt_state::BOOT_UP)), 0);
        let (_, ws) = fresh.step(Some(&cmd(0, 0.0, DriveMode::Drive)), 0);
        assert!(!ws.wheel[0].fault);
    }

    #[test]
    fn a_drive_whose_heartbeat_stops_is_lost_and_started_over() {
        let cfg = MotorConfig::default();
        let mut b = Bench::new(cfg.clone());
        b.drive(0.3, DriveMode::Drive, 100);
        b.drives[1].silent = true;
        let lost_after = (cfg.drive_heartbeat_timeout_ms * 1e6) as u64 / P + 2;
        let ws = b.drive(0.3, DriveMode::Drive, lost_after as usize);
        assert!(ws.wheel[1].fault);
        assert!(ws.wheel[1].stale);
        // and it is reset again: an NMT reset to node 2 within the boot timeout
        let mut reset_seen = false;
        for _ in 0..(BOOT_TIMEOUT_NS / P + 1) {
            b.drive(0.0, DriveMode::Disabled, 1);
            reset_seen |= b.sent.iter().any(|f| f.id == 0 && f.payload() == [0x81, 2]);
        }
        assert!(reset_seen);
    }

    #[test]
    fn emcy_is_decoded_per_drive() {
        let mut b = Bench::new(MotorConfig::default());
        b.drive(0.0, DriveMode::Drive, 50);
        b.d.receive(&rx(cia402::emcy(2, 0x8130, 0x11)), b.t);
        let ws = b.drive(0.0, DriveMode::Drive, 1);
        assert_eq!(
            (ws.wheel[1].emcy_code, ws.wheel[1].error_register),
            (0x8130, 0x11)
        );
        assert_eq!(ws.wheel[0].emcy_code, 0);
        // an EMCY of a node not ours is rejected
        let before = ws.rx_rejected;
        b.d.receive(&rx(cia402::emcy(9, 0x1000, 1)), b.t);
        assert_eq!(b.drive(0.0, DriveMode::Drive, 1).rx_rejected, before + 1);
    }

    #[test]
    fn frames_with_our_own_ids_are_spoofing_and_unknown_frames_are_rejected() {
        let mut d = Driver::new(MotorConfig::default());
        for f in [
            cia402::sync(),
            cia402::nmt(cia402::NMT_START, 1),
            cia402::rpdo1(1, cw::ENABLE_OPERATION, 1000),
            cia402::sdo_download(2, 0x6060, 0, 3, 1),
            cia402::heartbeat(0x7E, 5),
        ] {
            d.receive(&rx(f), 0);
        }
        for f in [
            cia402::tpdo1(9, 0x27, 0),
            cia402::rpdo1(9, 0, 0),
            CanFrame::new(0x123, &[1]).unwrap_or_default(),
            yamaha_jw::command(1, 1),
        ] {
            d.receive(&rx(f), 0);
        }
        let (_, ws) = d.step(None, 1);
        assert_eq!(ws.spoofed, 5);
        assert!(ws.spoofing);
        assert_eq!(ws.rx_rejected, 4);
        assert_eq!(ws.wheel[0].drive_state, DriveState::Unknown as u8);
        let (_, ws) = d.step(None, SPOOF_HOLD_NS + 1);
        assert!(!ws.spoofing, "reported for a second, then it is the count");
        assert_eq!(ws.spoofed, 5);
    }

    #[test]
    fn error_frames_set_the_bus_state_and_a_recovery_never_resumes_motion_by_itself() {
        use qolo_wheelbus::errframe::{class, controller};
        let mut b = Bench::new(MotorConfig::default());
        b.drive(0.5, DriveMode::Drive, 200);
        let err = |class: u32, ctrl: u8| Received::Error {
            class,
            data: [0, ctrl, 0, 0, 0, 0, 0, 0],
        };
        b.d.receive(&err(class::CONTROLLER, controller::TX_WARNING), b.t);
        assert_eq!(b.drive(0.5, DriveMode::Drive, 1).bus_state, 1);
        b.d.receive(&err(class::CONTROLLER, controller::TX_PASSIVE), b.t);
        assert_eq!(b.drive(0.5, DriveMode::Drive, 1).bus_state, 2);
        b.d.receive(&err(class::BUS_OFF, 0), b.t);
        let ws = b.drive(0.5, DriveMode::Drive, 1);
        assert_eq!(ws.bus_state, 3);
        assert_eq!(ws.bus_errors, 3);
        // the controller restarts by itself (restart-ms): still reported while motion is
        // requested, and the wheels are stopped on the quick stop ramp meanwhile
        b.d.receive(&err(class::RESTARTED, 0), b.t);
        let ws = b.drive(0.5, DriveMode::Drive, 200);
        assert_eq!(ws.bus_state, 3);
        assert_eq!(ws.wheel[0].commanded_mps, 0.0);
        assert!(
            b.targets().iter().all(|&t| t == 0),
            "no resumption by itself"
        );
        // motion off and the wheels at rest: the live state shows again
        b.drive(0.0, DriveMode::Disabled, 200);
        assert_eq!(b.drive(0.0, DriveMode::Disabled, 1).bus_state, 0);
    }

    #[test]
    fn an_interface_that_refuses_to_send_is_bus_off_until_a_send_succeeds() {
        let mut d = Driver::new(MotorConfig::default());
        d.sent(&Err(BusError::Down("vcan0: Network is down".into())));
        let (_, ws) = d.step(None, 1);
        assert_eq!((ws.bus_state, ws.tx_errors), (3, 1));
        d.sent(&Err(BusError::WouldBlock));
        d.sent(&Ok(()));
        let (_, ws) = d.step(None, 2);
        assert_eq!((ws.bus_state, ws.tx_errors), (0, 2));
    }

    #[test]
    fn nan_command_is_treated_as_zero() {
        let mut b = Bench::new(MotorConfig::default());
        for _ in 0..100 {
            let ws = b.drive(f64::NAN, DriveMode::Drive, 1);
            assert_eq!(ws.wheel[0].commanded_mps, 0.0);
            assert!(b.targets().iter().all(|&t| t == 0));
        }
    }

    fn jw_cfg() -> MotorConfig {
        MotorConfig {
            profile: CanProfile::YamahaJw,
            ..MotorConfig::default()
        }
    }

    fn jw_command(frames: &[CanFrame]) -> Option<(i16, i16)> {
        match frames {
            [f] => match yamaha_jw::decode(f) {
                Some(yamaha_jw::Message::Command { left, right }) => Some((left, right)),
                _ => None,
            },
            _ => None,
        }
    }

    #[test]
    fn yamaha_jw_sends_one_command_frame_per_cycle_and_reads_feedback() {
        let cfg = jw_cfg();
        let mut d = Driver::new(cfg.clone());
        let mut t = 1_000_000_000;
        let mut last = (0, 0);
        for _ in 0..400 {
            let c = DriveCommand {
                omega_radps: 0.2,
                ..cmd(t, 0.5, DriveMode::Drive)
            };
            let (frames, _) = d.step(Some(&c), t);
            let Some((left, right)) = jw_command(frames) else {
                panic!("one command frame per cycle, got {frames:?}");
            };
            last = (left, right);
            d.receive(&rx(yamaha_jw::feedback(Side::Left, left, left)), t);
            d.receive(&rx(yamaha_jw::feedback(Side::Right, right, right)), t);
            t += P;
        }
        // 0.5 -/+ 0.2 * 0.274 m/s on 0.152 m wheels
        assert_eq!(
            last,
            (
                yamaha_jw::to_raw(0.4452, 0.152),
                yamaha_jw::to_raw(0.5548, 0.152)
            )
        );
        let (_, ws) = d.step(Some(&cmd(t, 0.5, DriveMode::Drive)), t);
        assert!((ws.wheel[1].measured_mps - 0.5548).abs() < 1e-3);
        assert_eq!(ws.wheel[0].drive_state, DriveState::Enabled as u8);
        assert!(!ws.wheel[0].fault && !ws.wheel[0].stale);
    }

    #[test]
    fn yamaha_jw_disabled_commands_zero_and_a_wrong_echo_is_a_fault() {
        let mut d = Driver::new(jw_cfg());
        let (frames, ws) = d.step(Some(&cmd(0, 0.8, DriveMode::Disabled)), 0);
        assert_eq!(jw_command(frames), Some((0, 0)));
        assert_eq!(ws.wheel[0].drive_state, DriveState::Unknown as u8);
        for i in 1..=3u64 {
            d.receive(&rx(yamaha_jw::feedback(Side::Right, 999, 0)), i * P);
            let (_, ws) = d.step(Some(&cmd(i * P, 0.0, DriveMode::Disabled)), i * P);
            assert_eq!(ws.wheel[1].fault, i >= 3, "after {i} wrong echoes");
        }
        d.receive(&rx(yamaha_jw::command(5, 5)), 4 * P);
        let (_, ws) = d.step(None, 4 * P);
        assert!(ws.spoofing);
    }

    proptest::proptest! {
        /// Whatever arrives on the bus, without a fresh drive command no nonzero speed is sent.
        #[test]
        fn no_frame_sequence_moves_a_wheel_without_a_command(
            frames in proptest::collection::vec(
                (0u32..0x800, 0u8..=8, proptest::array::uniform8(0u8..), proptest::bool::ANY),
                0..200,
            ),
            jw in proptest::bool::ANY,
        ) {
            let cfg = if jw { jw_cfg() } else { MotorConfig::default() };
            let mut d = Driver::new(cfg);
            let mut t = 0;
            for (id, len, data, ext) in frames {
                let id = if ext { 0x1FF1_2000 | (id & 0x3F) } else { id };
                d.receive(&rx(CanFrame { id, extended: ext, len, data }), t);
                let (out, _) = d.step(None, t);
                for f in out {
                    if let Some(Message::Rpdo1 { target, .. }) = cia402::decode(f) {
                        proptest::prop_assert_eq!(target, 0);
                    }
                    if let Some(yamaha_jw::Message::Command { left, right }) = yamaha_jw::decode(f) {
                        proptest::prop_assert_eq!((left, right), (0, 0));
                    }
                }
                t += P;
            }
        }
    }
}
