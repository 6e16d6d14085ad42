//! Simulated wheel drives, one per profile, behind one interface ([`WheelDrive`]).
//! - [`SimDrive`] (CiA 402): NMT, an SDO server for the start-up configuration, the power
//!   state machine, RPDO/TPDO on SYNC, its own heartbeat, EMCY on faults, and its own
//!   timeouts: it stops by itself when the master's RPDOs or SYNC fall silent for
//!   `sim.drive_timeout_ms`, or its heartbeat for the consumer time the master configured.
//! - [`JwDrive`] (the original Qolo wheel bus): follows the command frame, answers each with
//!   its feedback, and stops when the master falls silent for `sim.drive_timeout_ms`.
//!
//! Both have a first-order speed response and brakes.

use qolo_config::{CanProfile, MotorConfig, SimConfig};
use qolo_motor::kinematics::{from_drive_units, to_drive_units};
use qolo_wheelbus::cia402::{self, cw, nmt_state, object, sdo, Message, State402};
use qolo_wheelbus::yamaha_jw::{self, Side};
use qolo_wheelbus::CanFrame;

const HEARTBEAT_PERIOD_NS: u64 = 100_000_000;
/// EMCY error code of a generic drive fault (CiA 301: 0x1000 generic error).
pub const EMCY_GENERIC: u16 = 0x1000;
/// EMCY error code of a lost master heartbeat (CiA 301: 0x8130 life guard / heartbeat error).
pub const EMCY_HEARTBEAT: u16 = 0x8130;
/// A rebooting JW drive is silent this long [ns].
const JW_BOOT_NS: u64 = 200_000_000;

/// Deceleration of a drive's own stop at `own_mps2`: engaged brakes stop at least as hard.
fn stop_decel(own_mps2: f64, brake_engaged: bool, sim: &SimConfig) -> f64 {
    if brake_engaged {
        sim.brake_decel_mps2.max(own_mps2)
    } else {
        own_mps2
    }
}

fn approach_zero(x: f64, step: f64) -> f64 {
    if x > 0.0 {
        (x - step).max(0.0)
    } else {
        (x + step).min(0.0)
    }
}

/// One simulated CiA 402 drive.
#[derive(Debug, Clone)]
pub struct SimDrive {
    node: u8,
    nmt: u8,
    state: State402,
    controlword: u16,
    target_units: i32,
    last_master_ns: Option<u64>,
    next_heartbeat_ns: u64,
    /// Ground speed of the wheel [m/s].
    pub speed_mps: f64,
    /// The drive stopped because the master fell silent (latched until a fault reset).
    pub timed_out: bool,
    booted: bool,
    /// Object dictionary entries the master writes.
    mode: u8,
    consumer: Option<(u8, u64)>,
    producer_ms: u16,
    quick_stop_decel_units: Option<u32>,
    last_master_heartbeat_ns: Option<u64>,
    /// EMCY to send on the next step.
    emcy_pending: Option<u16>,
}

impl SimDrive {
    /// A drive that has just been powered (it will send its boot-up message).
    pub fn new(node: u8) -> SimDrive {
        SimDrive {
            node,
            nmt: nmt_state::PRE_OPERATIONAL,
            state: State402::SwitchOnDisabled,
            controlword: 0,
            target_units: 0,
            last_master_ns: None,
            next_heartbeat_ns: 0,
            speed_mps: 0.0,
            timed_out: false,
            booted: false,
            mode: 0,
            consumer: None,
            producer_ms: 0,
            quick_stop_decel_units: None,
            last_master_heartbeat_ns: None,
            emcy_pending: None,
        }
    }

    /// Goes to the fault state at once (an internal drive fault: overcurrent, encoder...).
    pub fn inject_fault(&mut self) {
        self.state = State402::Fault;
        self.emcy_pending = Some(EMCY_GENERIC);
    }

    /// Reboots: power state, NMT and configuration as at power-on; the wheel keeps rolling.
    pub fn reboot(&mut self) {
        let speed = self.speed_mps;
        *self = SimDrive::new(self.node);
        self.speed_mps = speed;
    }

    /// The power state.
    pub fn state(&self) -> State402 {
        self.state
    }

    /// The mode of operation the master configured (0: none yet).
    pub fn mode(&self) -> u8 {
        self.mode
    }

    /// The NMT state.
    pub fn nmt(&self) -> u8 {
        self.nmt
    }

    /// The consumer heartbeat time the master configured [ms], if any.
    pub fn consumer_ms(&self) -> Option<u64> {
        self.consumer.map(|(_, ms)| ms)
    }

    /// The last target velocity received [drive units].
    pub fn target_units(&self) -> i32 {
        self.target_units
    }

    fn sdo_write(&mut self, index: u16, sub: u8, value: u32) -> Result<(), u32> {
        match (index, sub) {
            (object::MODE_OF_OPERATION, 0) => match value {
                3 | 9 => self.mode = value as u8,
                _ => return Err(sdo::ABORT_RANGE),
            },
            (object::CONSUMER_HEARTBEAT, 1) => {
                let node = (value >> 16) as u8;
                let ms = u64::from(value & 0xFFFF);
                self.consumer = (ms > 0).then_some((node, ms));
            }
            (object::PRODUCER_HEARTBEAT, 0) => self.producer_ms = value as u16,
            (object::PROFILE_ACCELERATION | object::PROFILE_DECELERATION, 0) => {}
            (object::QUICK_STOP_DECELERATION, 0) => self.quick_stop_decel_units = Some(value),
            (object::QUICK_STOP_OPTION, 0) => {}
            _ => return Err(sdo::ABORT_NO_OBJECT),
        }
        Ok(())
    }

    fn sdo_read(&self, index: u16, sub: u8) -> Result<(u32, u8), u32> {
        match (index, sub) {
            (object::MODE_DISPLAY, 0) => Ok((u32::from(self.mode), 1)),
            (object::PRODUCER_HEARTBEAT, 0) => Ok((u32::from(self.producer_ms), 2)),
            _ => Err(sdo::ABORT_NO_OBJECT),
        }
    }

    /// Handles one frame from the master; may answer (TPDO1 on SYNC, SDO responses).
    pub fn on_frame(
        &mut self,
        f: &CanFrame,
        now_ns: u64,
        motor: &MotorConfig,
        out: &mut Vec<CanFrame>,
    ) {
        match cia402::decode(f) {
            Some(Message::Nmt { command, node }) if node == 0 || node == self.node => match command
            {
                cia402::NMT_START => self.nmt = nmt_state::OPERATIONAL,
                cia402::NMT_RESET => {
                    let speed = self.speed_mps;
                    *self = SimDrive::new(self.node);
                    self.speed_mps = speed;
                }
                0x02 => self.nmt = nmt_state::STOPPED,
                0x80 => self.nmt = nmt_state::PRE_OPERATIONAL,
                _ => {}
            },
            Some(Message::SdoRequest {
                node,
                command,
                index,
                sub,
                data,
            }) if node == self.node && self.nmt != nmt_state::STOPPED => {
                let reply = if command & 0xE3 == 0x23 {
                    let n = sdo::expedited_size(command);
                    let value = data & (u32::MAX >> (8 * (4 - u32::from(n))));
                    match self.sdo_write(index, sub, value) {
                        Ok(()) => (sdo::DOWNLOAD_OK, 0),
                        Err(code) => (sdo::ABORT, code),
                    }
                } else if command == sdo::UPLOAD_REQUEST {
                    match self.sdo_read(index, sub) {
                        Ok((v, n)) => (sdo::upload_response_command(n), v),
                        Err(code) => (sdo::ABORT, code),
                    }
                } else {
                    // only expedited transfers here: command specifier not valid
                    (sdo::ABORT, 0x0504_0001)
                };
                out.push(cia402::sdo_response(
                    self.node, reply.0, index, sub, reply.1,
                ));
            }
            Some(Message::Heartbeat { node, .. })
                if self.consumer.is_some_and(|(n, _)| n == node) =>
            {
                self.last_master_heartbeat_ns = Some(now_ns);
            }
            Some(Message::Rpdo1 {
                node,
                controlword,
                target,
            }) if node == self.node && self.nmt == nmt_state::OPERATIONAL => {
                self.last_master_ns = Some(now_ns);
                let rising_reset =
                    controlword & cw::FAULT_RESET != 0 && self.controlword & cw::FAULT_RESET == 0;
                self.controlword = controlword;
                self.target_units = target;
                self.apply_controlword(rising_reset);
            }
            Some(Message::Sync) if self.nmt == nmt_state::OPERATIONAL => {
                self.last_master_ns = Some(now_ns);
                out.push(cia402::tpdo1(
                    self.node,
                    // bit 4: voltage enabled, set while operating
                    self.state.statusword()
                        | (u16::from(self.state == State402::OperationEnabled) << 4),
                    to_drive_units(self.speed_mps, motor),
                ));
            }
            _ => {}
        }
    }

    fn apply_controlword(&mut self, rising_reset: bool) {
        use State402::*;
        let c = self.controlword;
        let was = self.state;
        self.state = match self.state {
            Fault if rising_reset => {
                self.timed_out = false;
                SwitchOnDisabled
            }
            Fault | FaultReactionActive => self.state,
            // disable voltage (bit 1 clear) from anywhere
            _ if c & 0x0002 == 0 => SwitchOnDisabled,
            // quick stop (bit 2 clear, bit 1 set) while running; option code 6 stays there
            OperationEnabled | QuickStopActive if c & 0x0007 == 0x0002 => QuickStopActive,
            SwitchOnDisabled if c & 0x0087 == cw::SHUTDOWN => ReadyToSwitchOn,
            ReadyToSwitchOn if c & 0x008F == cw::SWITCH_ON => SwitchedOn,
            ReadyToSwitchOn | SwitchedOn if c & 0x008F == cw::ENABLE_OPERATION => OperationEnabled,
            SwitchedOn | OperationEnabled if c & 0x0087 == cw::SHUTDOWN => ReadyToSwitchOn,
            OperationEnabled if c & 0x008F == cw::SWITCH_ON => SwitchedOn,
            s => s,
        };
        if was == Fault && self.state != Fault {
            // EMCY "error reset or no error"
            self.emcy_pending = Some(0);
        }
    }

    /// Advances the drive by `dt_s` at `now_ns`; pushes its heartbeat when due.
    pub fn step(
        &mut self,
        dt_s: f64,
        now_ns: u64,
        brake_engaged: bool,
        sim: &SimConfig,
        motor: &MotorConfig,
        out: &mut Vec<CanFrame>,
    ) {
        let period_ns = if self.producer_ms > 0 {
            u64::from(self.producer_ms) * 1_000_000
        } else {
            HEARTBEAT_PERIOD_NS
        };
        if !self.booted {
            self.booted = true;
            out.push(cia402::heartbeat(self.node, nmt_state::BOOT_UP));
            self.next_heartbeat_ns = now_ns + period_ns;
        } else if now_ns >= self.next_heartbeat_ns {
            out.push(cia402::heartbeat(self.node, self.nmt));
            self.next_heartbeat_ns = now_ns + period_ns;
        }
        // The drive's own bus timeouts: a silent master while enabled is a fault.
        let silent = self
            .last_master_ns
            .is_some_and(|t| now_ns.saturating_sub(t) as f64 > sim.drive_timeout_ms * 1e6);
        let heartbeat_lost = match (self.consumer, self.last_master_heartbeat_ns) {
            (Some((_, ms)), Some(t)) => now_ns.saturating_sub(t) > ms * 1_000_000,
            _ => false,
        };
        if (silent || heartbeat_lost)
            && matches!(
                self.state,
                State402::OperationEnabled | State402::QuickStopActive
            )
        {
            self.state = State402::Fault;
            self.timed_out = true;
            self.emcy_pending = Some(EMCY_HEARTBEAT);
        }
        if let Some(code) = self.emcy_pending.take() {
            if self.nmt != nmt_state::STOPPED {
                let register = if code == 0 { 0 } else { 0x01 };
                out.push(cia402::emcy(self.node, code, register));
            }
        }
        let quick_stop_mps2 = self
            .quick_stop_decel_units
            .map(|u| from_drive_units(u.min(i32::MAX as u32) as i32, motor))
            .unwrap_or(sim.drive_quick_stop_mps2);
        // Only a configured velocity mode follows the target.
        let follows = matches!(self.mode, 3 | 9);
        self.speed_mps = match self.state {
            State402::OperationEnabled if !brake_engaged && follows => {
                let target = from_drive_units(self.target_units, motor);
                let k = (dt_s / sim.drive_tau_s).min(1.0);
                self.speed_mps + k * (target - self.speed_mps)
            }
            State402::OperationEnabled if !brake_engaged => {
                approach_zero(self.speed_mps, sim.drive_quick_stop_mps2 * dt_s)
            }
            State402::OperationEnabled
            | State402::SwitchedOn
            | State402::ReadyToSwitchOn
            | State402::SwitchOnDisabled
            | State402::NotReady
                if brake_engaged =>
            {
                approach_zero(self.speed_mps, sim.brake_decel_mps2 * dt_s)
            }
            State402::QuickStopActive => approach_zero(
                self.speed_mps,
                stop_decel(quick_stop_mps2, brake_engaged, sim) * dt_s,
            ),
            State402::Fault | State402::FaultReactionActive => approach_zero(
                self.speed_mps,
                stop_decel(sim.drive_quick_stop_mps2, brake_engaged, sim) * dt_s,
            ),
            // unpowered and unbraked: rolling friction
            _ => approach_zero(self.speed_mps, 0.5 * dt_s),
        };
    }
}

/// One simulated drive of the original Qolo wheel bus.
#[derive(Debug, Clone)]
pub struct JwDrive {
    side: Side,
    target_raw: i16,
    last_command_raw: i16,
    last_master_ns: Option<u64>,
    /// Ground speed of the wheel [m/s].
    pub speed_mps: f64,
    /// Stopped because the master fell silent; motion resumes only after a zero command.
    pub timed_out: bool,
    /// Faulted: stopped and silent until rebooted.
    pub faulted: bool,
    /// Rebooting until then: silent.
    boot_until_ns: Option<u64>,
    reboot_requested: bool,
}

impl JwDrive {
    /// A powered drive on `side`.
    pub fn new(side: Side) -> JwDrive {
        JwDrive {
            side,
            target_raw: 0,
            last_command_raw: 0,
            last_master_ns: None,
            speed_mps: 0.0,
            timed_out: false,
            faulted: false,
            boot_until_ns: None,
            reboot_requested: false,
        }
    }

    fn silent(&self, now_ns: u64) -> bool {
        self.faulted || self.boot_until_ns.is_some_and(|t| now_ns < t)
    }

    /// Handles one frame from the master: a command is followed and answered at once.
    pub fn on_frame(
        &mut self,
        f: &CanFrame,
        now_ns: u64,
        motor: &MotorConfig,
        out: &mut Vec<CanFrame>,
    ) {
        if self.silent(now_ns) {
            return;
        }
        if let Some(yamaha_jw::Message::Command { left, right }) = yamaha_jw::decode(f) {
            let raw = match self.side {
                Side::Left => left,
                Side::Right => right,
            };
            self.last_master_ns = Some(now_ns);
            self.last_command_raw = raw;
            if self.timed_out && raw == 0 {
                self.timed_out = false;
            }
            self.target_raw = if self.timed_out { 0 } else { raw };
            out.push(yamaha_jw::feedback(
                self.side,
                raw,
                yamaha_jw::to_raw(self.speed_mps, motor.wheel_radius_m),
            ));
        }
    }

    /// Advances by `dt_s` at `now_ns`.
    pub fn step(
        &mut self,
        dt_s: f64,
        now_ns: u64,
        brake_engaged: bool,
        sim: &SimConfig,
        motor: &MotorConfig,
    ) {
        if std::mem::take(&mut self.reboot_requested) {
            self.boot_until_ns = Some(now_ns + JW_BOOT_NS);
            self.target_raw = 0;
            self.faulted = false;
            // a rebooted drive waits for a zero command like after a timeout
            self.timed_out = true;
            self.last_master_ns = None;
        }
        if self
            .last_master_ns
            .is_some_and(|t| now_ns.saturating_sub(t) as f64 > sim.drive_timeout_ms * 1e6)
            && !self.timed_out
        {
            self.timed_out = true;
            self.target_raw = 0;
        }
        self.speed_mps = if self.faulted || self.timed_out || self.silent(now_ns) {
            approach_zero(
                self.speed_mps,
                stop_decel(sim.drive_quick_stop_mps2, brake_engaged, sim) * dt_s,
            )
        } else if brake_engaged {
            approach_zero(self.speed_mps, sim.brake_decel_mps2 * dt_s)
        } else {
            let target = yamaha_jw::from_raw(self.target_raw, motor.wheel_radius_m);
            let k = (dt_s / sim.drive_tau_s).min(1.0);
            self.speed_mps + k * (target - self.speed_mps)
        };
    }
}

/// A simulated wheel drive of either profile.
#[derive(Debug, Clone)]
pub enum WheelDrive {
    /// CiA 402.
    Cia402(SimDrive),
    /// The original Qolo wheel bus.
    YamahaJw(JwDrive),
}

impl WheelDrive {
    /// The drive of wheel `index` (0 left, 1 right) in the configured profile.
    pub fn new(motor: &MotorConfig, index: usize) -> WheelDrive {
        match motor.profile {
            CanProfile::Cia402 => WheelDrive::Cia402(SimDrive::new(if index == 0 {
                motor.node_left
            } else {
                motor.node_right
            })),
            CanProfile::YamahaJw => WheelDrive::YamahaJw(JwDrive::new(if index == 0 {
                Side::Left
            } else {
                Side::Right
            })),
        }
    }

    /// Ground speed of the wheel [m/s].
    pub fn speed_mps(&self) -> f64 {
        match self {
            WheelDrive::Cia402(d) => d.speed_mps,
            WheelDrive::YamahaJw(d) => d.speed_mps,
        }
    }

    /// Sets the wheel's ground speed (a stalled wheel) [m/s].
    pub fn set_speed_mps(&mut self, v: f64) {
        match self {
            WheelDrive::Cia402(d) => d.speed_mps = v,
            WheelDrive::YamahaJw(d) => d.speed_mps = v,
        }
    }

    /// An internal drive fault.
    pub fn inject_fault(&mut self) {
        match self {
            WheelDrive::Cia402(d) => d.inject_fault(),
            WheelDrive::YamahaJw(d) => d.faulted = true,
        }
    }

    /// A reboot (power glitch): configuration lost, the wheel keeps rolling.
    pub fn reboot(&mut self) {
        match self {
            WheelDrive::Cia402(d) => d.reboot(),
            WheelDrive::YamahaJw(d) => d.reboot_requested = true,
        }
    }

    /// Since the master's last heartbeat [ms], where the master configured a consumer time.
    pub fn heartbeat_age_ms(&self, now_ns: u64) -> Option<f64> {
        match self {
            WheelDrive::Cia402(d) => d
                .last_master_heartbeat_ns
                .map(|t| now_ns.saturating_sub(t) as f64 * 1e-6),
            WheelDrive::YamahaJw(_) => None,
        }
    }

    /// The drive stopped by itself because the master fell silent.
    pub fn timed_out(&self) -> bool {
        match self {
            WheelDrive::Cia402(d) => d.timed_out,
            WheelDrive::YamahaJw(d) => d.timed_out,
        }
    }

    /// The drive follows a nonzero speed now (enabled and commanded).
    pub fn engaged(&self) -> bool {
        match self {
            WheelDrive::Cia402(d) => d.state() == State402::OperationEnabled,
            WheelDrive::YamahaJw(d) => !d.timed_out && !d.faulted,
        }
    }

    /// Handles one frame from the master.
    pub fn on_frame(
        &mut self,
        f: &CanFrame,
        now_ns: u64,
        motor: &MotorConfig,
        out: &mut Vec<CanFrame>,
    ) {
        match self {
            WheelDrive::Cia402(d) => d.on_frame(f, now_ns, motor, out),
            WheelDrive::YamahaJw(d) => d.on_frame(f, now_ns, motor, out),
        }
    }

    /// Advances by `dt_s` at `now_ns`.
    pub fn step(
        &mut self,
        dt_s: f64,
        now_ns: u64,
        brake_engaged: bool,
        sim: &SimConfig,
        motor: &MotorConfig,
        out: &mut Vec<CanFrame>,
    ) {
        match self {
            WheelDrive::Cia402(d) => d.step(dt_s, now_ns, brake_engaged, sim, motor, out),
            WheelDrive::YamahaJw(d) => d.step(dt_s, now_ns, brake_engaged, sim, motor),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use qolo_wheelbus::yamaha_jw;

    fn enable(d: &mut SimDrive, m: &MotorConfig, t: u64) {
        let mut out = Vec::new();
        d.on_frame(
            &cia402::sdo_download(1, object::MODE_OF_OPERATION, 0, 9, 1),
            t,
            m,
            &mut out,
        );
        d.on_frame(&cia402::nmt(cia402::NMT_START, 0), t, m, &mut out);
        for c in [cw::SHUTDOWN, cw::SWITCH_ON, cw::ENABLE_OPERATION] {
            d.on_frame(&cia402::rpdo1(1, c, 0), t, m, &mut out);
        }
    }

    #[test]
    fn follows_the_power_state_machine_to_operation_enabled() {
        let m = MotorConfig::default();
        let mut d = SimDrive::new(1);
        enable(&mut d, &m, 0);
        assert_eq!(d.state(), State402::OperationEnabled);
    }

    #[test]
    fn answers_sync_with_tpdo1_only_when_operational() {
        let m = MotorConfig::default();
        let mut d = SimDrive::new(1);
        let mut out = Vec::new();
        d.on_frame(&cia402::sync(), 0, &m, &mut out);
        assert!(out.is_empty());
        enable(&mut d, &m, 0);
        d.on_frame(&cia402::sync(), 0, &m, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].id, 0x181);
    }

    #[test]
    fn stops_by_itself_when_the_master_falls_silent() {
        let m = MotorConfig::default();
        let s = SimConfig::default();
        let mut d = SimDrive::new(1);
        let mut out = Vec::new();
        enable(&mut d, &m, 0);
        d.on_frame(
            &cia402::rpdo1(1, cw::ENABLE_OPERATION, 794),
            0,
            &m,
            &mut out,
        );
        let mut t = 0;
        for _ in 0..400 {
            t += 2_500_000;
            d.on_frame(
                &cia402::rpdo1(1, cw::ENABLE_OPERATION, 794),
                t,
                &m,
                &mut out,
            );
            d.step(0.0025, t, false, &s, &m, &mut out);
        }
        assert!((d.speed_mps - 1.0).abs() < 0.01, "{}", d.speed_mps);
        // silence from t on
        let silent_from = t;
        while d.state() != State402::Fault {
            t += 2_500_000;
            d.step(0.0025, t, false, &s, &m, &mut out);
            assert!(t - silent_from < 100_000_000);
        }
        let detected = t - silent_from;
        assert!(
            detected > 50_000_000 && detected <= 52_500_000,
            "{detected}"
        );
        assert!(d.timed_out);
        for _ in 0..200 {
            t += 2_500_000;
            d.step(0.0025, t, false, &s, &m, &mut out);
        }
        assert_eq!(d.speed_mps, 0.0);
    }

    #[test]
    fn the_sdo_server_takes_the_configuration_and_refuses_what_it_does_not_have() {
        let m = MotorConfig::default();
        let mut d = SimDrive::new(1);
        let mut out = Vec::new();
        d.on_frame(
            &cia402::sdo_download(1, object::MODE_OF_OPERATION, 0, 9, 1),
            0,
            &m,
            &mut out,
        );
        d.on_frame(
            &cia402::sdo_download(1, object::CONSUMER_HEARTBEAT, 1, (0x7E << 16) | 50, 4),
            0,
            &m,
            &mut out,
        );
        d.on_frame(
            &cia402::sdo_upload(1, object::MODE_DISPLAY, 0),
            0,
            &m,
            &mut out,
        );
        d.on_frame(&cia402::sdo_download(1, 0x2000, 0, 1, 1), 0, &m, &mut out);
        d.on_frame(
            &cia402::sdo_download(1, object::MODE_OF_OPERATION, 0, 1, 1),
            0,
            &m,
            &mut out,
        );
        // a request to another node is not ours to answer
        d.on_frame(
            &cia402::sdo_upload(2, object::MODE_DISPLAY, 0),
            0,
            &m,
            &mut out,
        );
        let payloads: Vec<_> = out.iter().map(|f| (f.id, f.payload().to_vec())).collect();
        assert_eq!(
            payloads,
            [
                (0x581, vec![0x60, 0x60, 0x60, 0, 0, 0, 0, 0]),
                (0x581, vec![0x60, 0x16, 0x10, 1, 0, 0, 0, 0]),
                (0x581, vec![0x4F, 0x61, 0x60, 0, 9, 0, 0, 0]),
                (0x581, vec![0x80, 0x00, 0x20, 0, 0x00, 0x00, 0x02, 0x06]),
                (0x581, vec![0x80, 0x60, 0x60, 0, 0x30, 0x00, 0x09, 0x06]),
            ]
        );
        assert_eq!((d.mode(), d.consumer_ms()), (9, Some(50)));
    }

    #[test]
    fn stops_by_itself_when_the_master_heartbeat_stops() {
        let m = MotorConfig::default();
        let s = SimConfig {
            drive_timeout_ms: 1000.0,
            ..SimConfig::default()
        };
        let mut d = SimDrive::new(1);
        let mut out = Vec::new();
        d.on_frame(
            &cia402::sdo_download(1, object::CONSUMER_HEARTBEAT, 1, (0x7E << 16) | 50, 4),
            0,
            &m,
            &mut out,
        );
        enable(&mut d, &m, 0);
        let mut t = 0;
        // RPDOs keep coming, our heartbeat stops after t = 100 ms
        while t < 300_000_000 {
            t += 2_500_000;
            if t <= 100_000_000 && t % 20_000_000 == 0 {
                d.on_frame(&cia402::heartbeat(0x7E, 5), t, &m, &mut out);
            }
            d.on_frame(&cia402::rpdo1(1, cw::ENABLE_OPERATION, 0), t, &m, &mut out);
            d.step(0.0025, t, false, &s, &m, &mut out);
            if d.state() == State402::Fault {
                break;
            }
        }
        assert_eq!(d.state(), State402::Fault);
        assert!((150_000_000..=155_000_000).contains(&t), "{t}");
        assert!(
            out.iter()
                .any(|f| f.id == 0x081 && f.payload()[..2] == [0x30, 0x81]),
            "EMCY 0x8130"
        );
    }

    #[test]
    fn an_unconfigured_drive_does_not_turn_its_wheel() {
        let m = MotorConfig::default();
        let s = SimConfig::default();
        let mut d = SimDrive::new(1);
        let mut out = Vec::new();
        d.on_frame(&cia402::nmt(cia402::NMT_START, 0), 0, &m, &mut out);
        for c in [cw::SHUTDOWN, cw::SWITCH_ON, cw::ENABLE_OPERATION] {
            d.on_frame(&cia402::rpdo1(1, c, 794), 0, &m, &mut out);
        }
        for i in 0..100 {
            d.on_frame(
                &cia402::rpdo1(1, cw::ENABLE_OPERATION, 794),
                i * 2_500_000,
                &m,
                &mut out,
            );
            d.step(0.0025, i * 2_500_000, false, &s, &m, &mut out);
        }
        assert_eq!(d.speed_mps, 0.0);
    }

    #[test]
    fn jw_drive_follows_answers_and_stops_when_the_master_falls_silent() {
        let m = MotorConfig::default();
        let s = SimConfig::default();
        let mut d = JwDrive::new(Side::Right);
        let mut out = Vec::new();
        let raw = yamaha_jw::to_raw(1.0, m.wheel_radius_m);
        let mut t = 0;
        for _ in 0..400 {
            t += 2_500_000;
            d.on_frame(&yamaha_jw::command(0, raw), t, &m, &mut out);
            d.step(0.0025, t, false, &s, &m);
        }
        assert!((d.speed_mps - 1.0).abs() < 0.01);
        assert_eq!(out.len(), 400, "one feedback per command");
        assert_eq!(
            yamaha_jw::decode(&out[399]),
            Some(yamaha_jw::Message::Feedback {
                side: Side::Right,
                echo: raw,
                actual: yamaha_jw::to_raw(d.speed_mps, m.wheel_radius_m)
            })
        );
        let silent_from = t;
        while !d.timed_out {
            t += 2_500_000;
            d.step(0.0025, t, false, &s, &m);
        }
        assert!(t - silent_from > 50_000_000 && t - silent_from <= 52_500_000);
        // the master is back with the old speed: no motion until it commands zero once
        for _ in 0..200 {
            let before = d.speed_mps;
            t += 2_500_000;
            d.on_frame(&yamaha_jw::command(0, raw), t, &m, &mut out);
            d.step(0.0025, t, false, &s, &m);
            assert!(d.speed_mps <= before);
        }
        assert_eq!(d.speed_mps, 0.0);
        d.on_frame(&yamaha_jw::command(0, 0), t, &m, &mut out);
        assert!(!d.timed_out);
    }

    #[test]
    fn a_fault_clears_only_on_a_rising_reset_edge() {
        let m = MotorConfig::default();
        let mut d = SimDrive::new(1);
        let mut out = Vec::new();
        enable(&mut d, &m, 0);
        d.state = State402::Fault;
        d.on_frame(&cia402::rpdo1(1, cw::ENABLE_OPERATION, 0), 1, &m, &mut out);
        assert_eq!(d.state(), State402::Fault);
        d.on_frame(&cia402::rpdo1(1, cw::FAULT_RESET, 0), 2, &m, &mut out);
        assert_eq!(d.state(), State402::SwitchOnDisabled);
    }
}
