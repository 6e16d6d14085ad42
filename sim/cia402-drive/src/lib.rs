//! A simulated CiA 402 wheel drive that behaves like a real one with factory defaults.
//!
//! Written from CiA 301 (CANopen application layer) and CiA 402 (drives and motion control),
//! independently of the motor master: it parses and builds every frame itself from its own
//! object dictionary and converts velocities with its own gearbox and wheel, so that a
//! mistake in the master's codec or kinematics shows instead of being mirrored. It takes only
//! the frame type and named constants (object indices, abort codes, NMT states) from the wheel
//! bus crate.
//!
//! - [`od`]: the object dictionary (CiA 301 communication objects with the predefined
//!   connection set, CiA 402 objects, access, sizes, ranges, PDO mappability).
//! - SDO server (expedited), NMT slave, boot-up and heartbeat producer, heartbeat consumer,
//!   EMCY producer, RPDOs and TPDOs from the mapping objects ([`Drive`]).
//! - [`power`]: the power state machine.
//! - [`wheel`]: motor velocity units to ground speed.
//! - [`load`]: what the wheel carries and pushes against (mass, the motor's torque limit,
//!   slope, rolling resistance), handed in by the plant ([`Drive::set_load`]); without one
//!   the wheel is massless and follows the velocity loop exactly.
//!
//! Pure: no clock, no I/O. Time comes in as `now_ns`; frames go out into a vector.
//!
//! Not implemented (a drive may leave these out; the master must not need them): segmented
//! and block SDO (aborted 0x05040001), store/restore parameters (0x1010/0x1011; the plant's
//! [`Drive::commission`] stands for stored values), dummy mapping, RTR, the SYNC counter and
//! SYNC start value (0x1800:6), the error history (0x1003), LSS, bus-off, the shutdown and
//! disable operation option codes (0x605B/0x605C: transitions 5, 8 and 9 let the motor coast,
//! as their option 0 does), and the pv velocity threshold (0x606F: the velocity window 0x606D
//! serves for both).
#![forbid(unsafe_code)]
#![deny(missing_docs)]
// The drive runs inside the plant's step: none of this may fail at run time.
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing
    )
)]

mod drive;
pub mod load;
pub mod od;
pub mod pdo;
pub mod power;
pub mod wheel;

pub use drive::{
    Drive, Params, EMCY_COMMUNICATION, EMCY_GENERIC, EMCY_HEARTBEAT, EMCY_NO_ERROR,
    EMCY_PDO_LENGTH, EMCY_PDO_LENGTH_EXCEEDED, EMCY_RPDO_TIMEOUT,
};
pub use load::Load;
pub use power::PowerState;
pub use wheel::{WheelModel, QOLO_MAX_MOTOR_RPM};

#[cfg(test)]
mod tests;
