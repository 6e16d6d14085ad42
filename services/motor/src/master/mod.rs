//! The master side of the wheel bus, one per profile behind one trait: it brings the drives
//! up, carries the setpoint to them and reads back what they do. No limits and no watchdog
//! here (`motion`), no table of what may leave (`gate`).

pub mod cia402;
pub mod yamaha_jw;

use crate::motion::Setpoint;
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
