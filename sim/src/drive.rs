//! A simulated CiA 402 wheel drive: NMT, the power state machine, RPDO/TPDO on SYNC, its own
//! heartbeat, a first-order speed response, and its own bus timeout (it stops by itself when
//! the master falls silent).

use qolo_config::{MotorConfig, SimConfig};
use qolo_motor::cia402::{self, cw, nmt_state, Message, State402};
use qolo_motor::kinematics::{from_drive_units, to_drive_units};
use qolo_motor::CanFrame;

const HEARTBEAT_PERIOD_NS: u64 = 100_000_000;

/// One simulated drive.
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
        }
    }

    /// Goes to the fault state at once (an internal drive fault: overcurrent, encoder...).
    pub fn inject_fault(&mut self) {
        self.state = State402::Fault;
    }

    /// Reboots: power state and NMT as at power-on, the wheel keeps rolling.
    pub fn reboot(&mut self) {
        let speed = self.speed_mps;
        *self = SimDrive::new(self.node);
        self.speed_mps = speed;
    }

    /// The power state.
    pub fn state(&self) -> State402 {
        self.state
    }

    /// Handles one frame from the master; may answer (TPDO1 on SYNC).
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
                cia402::NMT_RESET => *self = SimDrive::new(self.node),
                0x02 => self.nmt = nmt_state::STOPPED,
                0x80 => self.nmt = nmt_state::PRE_OPERATIONAL,
                _ => {}
            },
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
        self.state = match self.state {
            Fault if rising_reset => {
                self.timed_out = false;
                SwitchOnDisabled
            }
            Fault | FaultReactionActive => self.state,
            // disable voltage (bit 1 clear) from anywhere
            _ if c & 0x0002 == 0 => SwitchOnDisabled,
            // quick stop (bit 2 clear, bit 1 set) while running
            OperationEnabled if c & 0x0007 == 0x0002 => QuickStopActive,
            SwitchOnDisabled if c & 0x0087 == cw::SHUTDOWN => ReadyToSwitchOn,
            ReadyToSwitchOn if c & 0x008F == cw::SWITCH_ON => SwitchedOn,
            ReadyToSwitchOn | SwitchedOn if c & 0x008F == cw::ENABLE_OPERATION => OperationEnabled,
            SwitchedOn | OperationEnabled if c & 0x0087 == cw::SHUTDOWN => ReadyToSwitchOn,
            OperationEnabled if c & 0x008F == cw::SWITCH_ON => SwitchedOn,
            s => s,
        };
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
        if !self.booted {
            self.booted = true;
            out.push(cia402::heartbeat(self.node, nmt_state::BOOT_UP));
            self.next_heartbeat_ns = now_ns + HEARTBEAT_PERIOD_NS;
        } else if now_ns >= self.next_heartbeat_ns {
            out.push(cia402::heartbeat(self.node, self.nmt));
            self.next_heartbeat_ns = now_ns + HEARTBEAT_PERIOD_NS;
        }
        // The drive's own bus timeout: a silent master while enabled is a fault.
        let silent = self
            .last_master_ns
            .is_some_and(|t| now_ns.saturating_sub(t) as f64 > sim.drive_timeout_ms * 1e6);
        if silent
            && matches!(
                self.state,
                State402::OperationEnabled | State402::QuickStopActive
            )
        {
            self.state = State402::Fault;
            self.timed_out = true;
        }
        let approach = |x: f64, step: f64| {
            if x > 0.0 {
                (x - step).max(0.0)
            } else {
                (x + step).min(0.0)
            }
        };
        self.speed_mps = match self.state {
            State402::OperationEnabled if !brake_engaged => {
                let target = from_drive_units(self.target_units, motor);
                let k = (dt_s / sim.drive_tau_s).min(1.0);
                self.speed_mps + k * (target - self.speed_mps)
            }
            State402::OperationEnabled
            | State402::SwitchedOn
            | State402::ReadyToSwitchOn
            | State402::SwitchOnDisabled
            | State402::NotReady
                if brake_engaged =>
            {
                approach(self.speed_mps, sim.brake_decel_mps2 * dt_s)
            }
            State402::QuickStopActive | State402::Fault | State402::FaultReactionActive => {
                let a = if brake_engaged {
                    sim.brake_decel_mps2.max(sim.drive_quick_stop_mps2)
                } else {
                    sim.drive_quick_stop_mps2
                };
                approach(self.speed_mps, a * dt_s)
            }
            // unpowered and unbraked: rolling friction
            _ => approach(self.speed_mps, 0.5 * dt_s),
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn enable(d: &mut SimDrive, m: &MotorConfig, t: u64) {
        let mut out = Vec::new();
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
