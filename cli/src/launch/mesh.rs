//! `qolo mesh`: the instance's long-lived owner on the device (qolo-mesh.service), what
//! `qolo up` is on a laptop without the launching: it holds the instance's lock (so no `qolo
//! up` can start beside the services), makes the command key once per boot, creates every
//! service and keeps it, so no death of a control process removes one, and removes segments
//! a dead process never sized. The control processes come and go under systemd around it.

use qolo_mesh::{load_config, now_ns, HeartbeatTx, LoopStats, Mesh};
use qolo_msg::NodeState;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// Options of `qolo mesh`.
#[derive(Debug, Clone, clap::Args)]
pub struct MeshArgs {
    #[command(flatten)]
    pub common: qolo_mesh::CommonArgs,
    /// Folder of the command key (made 0700 with the key 0400 in it, if it holds no valid key
    /// yet; a restarted owner keeps the key the running processes hold). The units load it
    /// with LoadCredential=qolo-command-key:<this folder>/qolo-command-key.
    #[arg(long, default_value = "/run/qolo/credentials")]
    pub key_dir: PathBuf,
}

fn fail(msg: impl std::fmt::Display) -> ExitCode {
    eprintln!("qolo mesh: {msg}");
    ExitCode::from(2)
}

pub fn run(args: MeshArgs) -> ExitCode {
    let cfg = match load_config(args.common.config.as_deref()) {
        Ok(c) => c,
        Err(e) => return fail(e),
    };
    let instance = args.common.instance.clone();
    let (_lock, iox) = match qolo_mesh::claim_instance(&instance) {
        Ok(c) => c,
        Err(e) => return fail(e),
    };
    // What the dead left; everything of the instance, if nobody of it is alive.
    qolo_mesh::cleanup_dead_nodes(&iox);
    qolo_mesh::remove_instance_leftovers(&instance);
    // the private folder the supervisor keeps its latch store in: ours, 0770 for the group
    if let Err(e) = qolo_mesh::ensure_instance_dir(&instance) {
        return fail(e);
    }
    let key_file = args.key_dir.join(qolo_auth::KEY_NAME);
    let kept = std::fs::read_to_string(&key_file)
        .ok()
        .is_some_and(|t| qolo_auth::CommandKey::from_hex(&t).is_ok());
    if kept {
        tracing::info!("command key kept from this boot: {}", key_file.display());
    } else {
        match qolo_mesh::generate_command_key()
            .and_then(|k| qolo_mesh::write_credentials(&args.key_dir, &k))
        {
            Ok(()) => tracing::info!("fresh command key in {}", key_file.display()),
            Err(e) => return fail(e),
        }
    }
    if let Err(e) = qolo_mesh::spawn_unsized_segment_sweeper(&instance) {
        return fail(format!("cannot start the shared-memory sweeper: {e}"));
    }
    let mesh = match Mesh::join("qolo-mesh", &instance, &cfg.mesh) {
        Ok(m) => m,
        Err(e) => return fail(e),
    };
    let _services = match mesh.own_services() {
        Ok(o) => o,
        Err(e) => return fail(e),
    };
    let mut heartbeat = match HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz) {
        Ok(h) => h,
        Err(e) => return fail(e),
    };
    let mut stats = LoopStats::default();
    tracing::info!(instance, "mesh owned: every service created and held");
    while mesh.running() {
        std::thread::sleep(Duration::from_millis(50));
        let now = now_ns();
        stats.cycle(0);
        // READY after the first round, then the watchdog from this loop
        heartbeat.maybe_send(now, NodeState::Running, &mut stats);
    }
    tracing::info!("mesh owner stopping; the key stays for the processes that hold it");
    ExitCode::SUCCESS
}
