//! Starting and keeping the mesh: `qolo up` (the launcher on a laptop or in CI, with its live
//! copy of the run and the scenario's verdict on it; the assertions are judged beside their
//! declaration, `qolo_sim::scenario::assert`), `qolo mesh` (the instance's owner on the
//! device), the launcher's stall watchdog, and what the latch store holds as the launcher and
//! `qolo clean` tell a person.

pub mod latches;
pub mod mesh;
pub mod record;
pub mod stall_watchdog;
pub mod up;
pub mod verdict;
