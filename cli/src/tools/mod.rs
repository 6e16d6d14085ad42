//! Work on the device and its figures: `qolo calibrate` (the torso band), `qolo sweep` (the
//! exoskeleton over the study's users), `qolo bench` (the chain's cost).

pub mod bench;
pub mod calibrate;
pub mod sweep;
