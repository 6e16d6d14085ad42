//! The driver: motion, the gate and the profile's master composed into one pure step.
//! Frames received and `now` in, frames to send and wheel state out.

use crate::gate::{Gate, Heard, Refused};
use crate::master::{cia402::Cia402Master, yamaha_jw::JwMaster, Master};
use crate::motion::{self, Motion, Setpoint};
use qolo_config::{CanProfile, MotorConfig};
use qolo_msg::{DriveCommand, WheelState};
use qolo_wheelbus::errframe::{self, BusLevel};
use qolo_wheelbus::{BusError, CanFrame, FrameBuf, Received};

/// A frame carrying one of our own ids keeps `spoofing` set this long [ns].
const SPOOF_HOLD_NS: u64 = 1_000_000_000;

/// The motor driver.
pub struct Driver {
    cfg: MotorConfig,
    motion: Motion,
    gate: Gate,
    master: Box<dyn Master>,
    rx_rejected: u32,
    tx_errors: u32,
    /// Frames the master made that the gate did not let out (none, unless the master errs).
    tx_refused: u32,
    last_refusal: Option<Refused>,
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
    made: FrameBuf,
    frames: FrameBuf,
}

impl Driver {
    /// A driver with both drives unknown and the wheels commanded at zero.
    pub fn new(cfg: MotorConfig) -> Driver {
        let master: Box<dyn Master> = match cfg.profile {
            CanProfile::Cia402 => Box::new(Cia402Master::new(&cfg)),
            CanProfile::YamahaJw => Box::new(JwMaster::new(&cfg)),
        };
        Driver {
            gate: Gate::new(&cfg),
            cfg,
            motion: Motion::default(),
            master,
            rx_rejected: 0,
            tx_errors: 0,
            tx_refused: 0,
            last_refusal: None,
            spoofed: 0,
            last_spoof_ns: None,
            bus_errors: 0,
            controller: BusLevel::Active,
            interface_down: false,
            bus_held: BusLevel::Active,
            made: FrameBuf::default(),
            frames: FrameBuf::default(),
        }
    }

    /// Handles one received frame or error frame. Frames the gate does not name are counted
    /// and ignored; frames carrying our own transmit ids (someone else speaking as us) are
    /// counted as spoofed and reported.
    pub fn receive(&mut self, rx: &Received, now_ns: u64) {
        match rx {
            Received::Frame(f) => match self.gate.rx(f) {
                Heard::Drive => {
                    if !self.master.receive(f, now_ns) {
                        self.rx_rejected = self.rx_rejected.saturating_add(1);
                    }
                }
                Heard::Spoofed => {
                    self.spoofed = self.spoofed.saturating_add(1);
                    self.last_spoof_ns = Some(now_ns);
                }
                Heard::Rejected => self.rx_rejected = self.rx_rejected.saturating_add(1),
            },
            Received::Error { class, data } => {
                self.bus_errors = self.bus_errors.saturating_add(1);
                if let Some(level) = errframe::decode(*class, data).level {
                    self.controller = level;
                }
            }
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
        motion::command_fresh(&self.cfg, cmd, now_ns)
    }

    /// A line for the operator, once per new event: a drive that refused its configuration,
    /// or a frame the gate held back.
    pub fn take_report(&mut self) -> Option<String> {
        if let Some(r) = self.master.take_report() {
            return Some(r);
        }
        self.last_refusal.take().map(|r| {
            format!(
                "the gate held back {} frame(s) of the master ({r:?}): a defect of qolo-motor; the wheels got none of them",
                self.tx_refused
            )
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
        // After the bus was passive or off, we stop on the quick stop ramp and stay stopped
        // until motion is off, whatever the command says: no resumption by itself.
        let bus_fault = self.bus_level() >= BusLevel::Passive;
        let sp = self.motion.step(&self.cfg, cmd, now_ns, bus_fault);
        let origin_ns = cmd.map(|c| c.header.origin_ns).unwrap_or(0);
        let state = self.cycle(&sp, false, origin_ns, now_ns);
        (self.frames.as_slice(), state)
    }

    /// One cycle of leaving, at `now_ns` (call it each period until it says done): the
    /// wheels ramp to zero with the drives enabled, then the drives are disabled and let go
    /// of. True once nothing more needs sending.
    pub fn shutdown_step(&mut self, now_ns: u64) -> (&[CanFrame], bool) {
        let sp = self.motion.shutdown_step(&self.cfg, now_ns);
        self.cycle(&sp, true, 0, now_ns);
        (self.frames.as_slice(), self.master.released())
    }

    fn cycle(&mut self, sp: &Setpoint, leaving: bool, origin_ns: u64, now_ns: u64) -> WheelState {
        self.made.clear();
        let wheels = self.master.cycle(sp, leaving, now_ns, &mut self.made);
        self.frames.clear();
        for f in self.made.iter() {
            match self.gate.tx(f) {
                Ok(out) => {
                    self.frames.push(out);
                }
                Err(r) => {
                    self.tx_refused = self.tx_refused.saturating_add(1);
                    self.last_refusal = Some(r);
                }
            }
        }
        let live = self.bus_level();
        self.bus_held = if sp.enable {
            self.bus_held.max(live)
        } else {
            BusLevel::Active
        };
        let [left, right] = wheels;
        let (measured_v_mps, measured_omega_radps) = crate::kinematics::base_motion(
            left.measured_mps,
            right.measured_mps,
            self.cfg.half_track_m,
        );
        WheelState {
            header: qolo_msg::Header {
                origin_ns,
                ..qolo_msg::Header::default()
            },
            wheel: wheels,
            measured_v_mps,
            measured_omega_radps,
            bus_state: self.bus_level() as u8,
            watchdog_active: !sp.fresh,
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
        }
    }
}
