//! The parts of `qolo-bench-chain` (see the binary's documentation).

pub mod analysis;
pub mod parent;
pub mod roles;
pub mod wire;
