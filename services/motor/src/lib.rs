//! The motor driver's pure core: drive command and CAN frames in, CAN frames and wheel state
//! out. It trusts nobody: a command older than the watchdog limit ramps the wheels to zero on
//! its own, then disables the drives.
#![forbid(unsafe_code)]
#![deny(missing_docs)]
// A panic in a core is a stopped device: none of these may fail at run time.
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing
    )
)]

pub mod driver;
#[doc(hidden)]
pub mod fuzzing;
pub mod gate;
pub mod kinematics;
pub mod master;
pub mod motion;

pub use driver::Driver;
pub use qolo_wheelbus::{BusError, CanBus, CanFrame, FrameBuf, Received};
