//! The wheel bus as a layer of its own: what a CAN frame is, how a backend sends and receives
//! one, what the controller's error frames say about the bus, and the byte layouts of the two
//! wheel bus profiles (CiA 301/402 and the original Yamaha JW). Both the motor master and the
//! simulated drives speak through it; neither kinematics nor policy live here.
#![forbid(unsafe_code)]
#![deny(missing_docs)]
// The codecs run inside the motor's cycle: none of these may fail at run time.
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing
    )
)]

pub mod bus;
pub mod candump;
pub mod cia402;
pub mod errframe;
pub mod socketcan_bus;
pub mod yamaha_jw;

pub use bus::{BusError, CanBus, CanFrame, FrameBuf, Received};
pub use errframe::BusLevel;
