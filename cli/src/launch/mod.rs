//! Starting and keeping the mesh: `qolo up` (the launcher on a laptop or in CI), `qolo mesh`
//! (the instance's owner on the device), the launcher's stall watchdog, and what the latch
//! store holds as the launcher and `qolo clean` tell a person.

pub mod latches;
pub mod mesh;
pub mod stall_watchdog;
pub mod up;
