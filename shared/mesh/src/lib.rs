//! The runtime every Qolo process uses.
//!
//! A process calls [`Mesh::join`] once, opens its typed [`Pub`]s and [`Sub`]s from the service
//! table in `qolo-msg`, and runs its loop until [`Mesh::running`] turns false (SIGINT/SIGTERM).
//! Consumers sleep in [`Sub::wait_until`] on the topic's futex word until the producer
//! publishes, so nothing polls; producers pace themselves with [`Tick`], which sleeps to
//! absolute monotonic deadlines.
// The unsafe calls of the runtime: the wake-up word's mapping and futex calls (wake.rs), the
// pre-exec hook that ties a child to its launcher (launch.rs), and the scheduler calls that
// libc alone offers (realtime.rs), and the counting allocator (alloc.rs).
#![deny(unsafe_code)]
#![deny(missing_docs)]

pub mod alloc;
pub mod clock;
pub mod config;
pub mod credentials;
pub mod freshness;
pub mod instance;
pub mod launch;
pub mod mesh;
pub mod node;
pub mod notify;
pub mod pace;
pub mod realtime;
pub mod stats;
pub mod wake;

pub use clock::{now_ns, Tick};
pub use config::{
    bounded_clap_error, load_config, load_or_exit, parse_args, service_main, CommonArgs, LoadError,
    RealtimeError,
};
pub use credentials::{
    generate_command_key, load_command_key, write_credentials, CredentialsGuard, LoadKeyError,
};
pub use freshness::{Freshness, Received};
pub use instance::{
    check_private, credentials_dir, ensure_instance_dir, instance_dir, latch_file, read_private,
    remove_credentials, remove_private, remove_wake_words, wake_dir, wake_file, write_atomic,
};
pub use launch::{
    claim_instance, die_with_parent, launcher_of, lock_path, spawn_unsized_segment_sweeper,
    InstanceLock, UnsizedSweeper,
};
pub use mesh::{
    cleanup_dead_nodes, dead_nodes, free_mb, instance_config, live_nodes,
    remove_instance_leftovers, restrict_instance_files, validate_instance, Mesh, MeshError, Pub,
    ServiceOwner, Sub, SLOTS_KEPT_FOR_CONTROL,
};
pub use node::{run_loop, Cycle, NodeLoop};
pub use notify::ServiceManager;
pub use pace::Pacer;
pub use stats::{HeartbeatTx, LatencyHistogram, LoopStats};

/// Sets up tracing, filtered by `QOLO_LOG` (default `info`). Under systemd (stderr connected
/// to the journal: `$JOURNAL_STREAM`) records go to the journal with their fields, under the
/// process's name (`SYSLOG_IDENTIFIER`, beside the unit systemd adds). Otherwise lines go to
/// stderr, tagged with the node name so that the merged output of `qolo up` stays readable,
/// and coloured only on a terminal: a log file gets no escape codes.
pub fn init_tracing(node: &str) {
    use std::io::IsTerminal;
    use tracing_subscriber::prelude::*;
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_env("QOLO_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let journal = std::env::var_os("JOURNAL_STREAM")
        .is_some()
        .then(|| tracing_journald::layer().ok())
        .flatten()
        .map(|l| l.with_syslog_identifier(format!("qolo-{node}")));
    let registry = tracing_subscriber::registry().with(filter);
    let _ = match journal {
        Some(j) => registry.with(j).try_init(),
        None => registry
            .with(
                tracing_subscriber::fmt::layer()
                    .with_writer(std::io::stderr)
                    .with_target(false)
                    .with_ansi(std::io::stderr().is_terminal())
                    .compact(),
            )
            .try_init(),
    };
    // iceoryx2's own logger speaks at warn about using its default config; keep it to errors.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    tracing::debug!(node, "tracing ready");
}
