//! Looking at a running mesh or a recording: `qolo health` (its verdict and its live view),
//! `echo` and `hz` (in `health`), `replay` and `plot`.

pub mod health;
pub mod health_view;
pub mod plot;
pub mod replay;
