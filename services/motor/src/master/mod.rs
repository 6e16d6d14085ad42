//! The master side of the wheel bus, one module per profile: each holds everything its profile
//! means to the motor, the master (brings the drives up, carries the setpoint to them and reads
//! back what they do) and the gate's tables and clamp for it ([`Profile`]). [`profile`] is the
//! one place a profile is chosen. No limits and no watchdog here (`motion`); the gate that
//! applies the tables is `gate`.

pub mod cia402;
pub mod yamaha_jw;

use crate::gate::Gate;
use crate::motion::Setpoint;
use qolo_config::{CanProfile, MotorConfig};
use qolo_msg::Wheel;
use qolo_wheelbus::{CanFrame, FrameBuf};

/// A master of one wheel bus profile.
pub trait Master: Send {
    /// Takes one frame the gate heard from a drive; false if the profile does not understand
    /// it (counted as rejected).
    fn receive(&mut self, f: &CanFrame, now_ns: u64) -> bool;

    /// One cycle: pushes the frames to send (in order) and returns what each wheel does, left
    /// then right. `leaving`: the process is shutting down; the setpoint ramps to zero and the
    /// master releases the drives once they are disabled.
    fn cycle(
        &mut self,
        sp: &Setpoint,
        leaving: bool,
        now_ns: u64,
        frames: &mut FrameBuf,
    ) -> [Wheel; 2];

    /// After `leaving` cycles: every drive is disabled and let go of (or was never ours).
    fn released(&self) -> bool;

    /// A line for the operator about a drive's configuration, once per new event.
    fn take_report(&mut self) -> Option<String>;
}

/// One wheel bus profile: its master and the gate for it.
pub trait Profile: Sync {
    /// The master of both drives, both unknown.
    fn master(&self, cfg: &MotorConfig) -> Box<dyn Master>;

    /// The gate: the frames the drives send us and those we send (for the configured nodes),
    /// and the clamp of the values a frame to send carries (within `motor.v_max_mps`).
    fn gate(&self, cfg: &MotorConfig) -> Gate;
}

/// The profile of the wheel bus: the one match on [`CanProfile`] of the motor.
pub fn profile(p: CanProfile) -> &'static dyn Profile {
    match p {
        CanProfile::Cia402 => &cia402::Cia402Profile,
        CanProfile::YamahaJw => &yamaha_jw::JwProfile,
    }
}
