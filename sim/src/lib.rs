//! The simulated plant that stands in for the hardware, and the scenario format.
//!
//! Everything here is pure and stepped with explicit time, so the plant runs the same in a
//! unit test as behind `qolo-sim` on the mesh.
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod band;
pub mod base;
pub mod body;
pub mod drive;
pub mod exo;
pub mod inject;
pub mod plant;
pub mod population;
pub mod scenario;
pub mod study;
pub mod sweep;
pub mod transition;
pub mod user;
