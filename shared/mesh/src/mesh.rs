//! Node set-up and typed publish/subscribe, woken through the topics' wake-up words (`crate::wake`).

use crate::clock::now_ns;
use crate::freshness::{Freshness, Received};
use crate::wake::WakeWord;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use qolo_auth::{CommandKey, Gate, Sealed};
use qolo_msg::Topic;
use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// A mesh set-up failure, with what was being done.
#[derive(Debug)]
pub struct MeshError(pub String);

impl fmt::Display for MeshError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for MeshError {}

fn err(what: impl fmt::Display, e: impl fmt::Debug) -> MeshError {
    MeshError(format!("{what}: {e:?}"))
}

/// This process's place in the mesh: its iceoryx2 node, its instance, its shutdown flag.
pub struct Mesh {
    node: Node<ipc::Service>,
    config: Config,
    name: String,
    instance: String,
    running: Arc<AtomicBool>,
    open_timeout: Duration,
    /// `mesh.watchdog_late_share`: for the heartbeat's watchdog rule.
    watchdog_late_share: f64,
    /// `mesh.wake_spin_us` [ns].
    wake_spin_ns: u64,
}

/// Checks a mesh instance name. It becomes a file-name prefix (`/dev/shm/iox2_NAME_...`), a
/// log folder and a lock file, so it is refused before anything is created: 1 to 32 letters,
/// digits or '-' ('_' would let one instance's prefix match another's files).
pub fn validate_instance(instance: &str) -> Result<(), String> {
    if instance.is_empty()
        || instance.len() > 32
        || !instance
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-')
        || instance.starts_with('-')
    {
        return Err(format!(
            "instance name {} must be 1 to 32 letters, digits or '-' (not first)",
            qolo_config::clip::quote(instance)
        ));
    }
    Ok(())
}

/// Subscriber slots of every topic that monitors leave free (see [`Mesh::monitor_subscriber`]).
pub const SLOTS_KEPT_FOR_CONTROL: usize = 4;

/// Space left for an unprivileged writer in the file system of `path` [MB].
#[allow(clippy::unnecessary_cast)] // the statvfs field types differ between targets
pub fn free_mb(path: &std::path::Path) -> Option<u64> {
    let s = nix::sys::statvfs::statvfs(path).ok()?;
    Some((s.blocks_available() as u64).saturating_mul(s.fragment_size() as u64) / 1_000_000)
}

/// Nodes of an instance that died without cleaning up (their resources are still there).
pub fn dead_nodes(config: &Config) -> usize {
    let mut dead = 0;
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(_) = state {
            dead += 1;
        }
        CallbackProgression::Continue
    });
    dead
}

/// The iceoryx2 prefix of an instance: meshes with different instances never see each other.
pub fn instance_config(instance: &str) -> Result<Config, MeshError> {
    validate_instance(instance).map_err(MeshError)?;
    let mut config = Config::global_config().clone();
    let prefix = format!("iox2_{instance}_");
    config.global.prefix = FileName::new(prefix.as_bytes())
        .map_err(|e| err(format!("instance prefix {prefix:?}"), e))?;
    Ok(config)
}

/// Removes what crashed nodes of this instance left behind; returns how many were cleaned.
pub fn cleanup_dead_nodes(config: &Config) -> usize {
    let mut cleaned = 0;
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    });
    cleaned
}

/// The live nodes of an instance: (pid, node name).
pub fn live_nodes(config: &Config) -> Vec<(u32, String)> {
    use iceoryx2::node::NodeView as _;
    let mut out = Vec::new();
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Alive(view) = state {
            let name = view
                .details()
                .as_ref()
                .map(|d| d.name().to_string())
                .unwrap_or_default();
            let pid = view
                .details()
                .as_ref()
                .map(|d| d.process_id().value() as u32)
                .unwrap_or(0);
            out.push((pid, name));
        }
        CallbackProgression::Continue
    });
    out
}

/// Every file iceoryx2 keeps for an instance: in /dev/shm and under its root folder.
fn instance_files(instance: &str) -> Vec<std::path::PathBuf> {
    let prefix = format!("iox2_{instance}_");
    let root = instance_config(instance)
        .ok()
        .map(|c| std::path::PathBuf::from(c.global.root_path().to_string()))
        .unwrap_or_else(|| "/tmp/iceoryx2".into());
    let mut out = Vec::new();
    let mut dirs = vec![std::path::PathBuf::from("/dev/shm"), root];
    while let Some(dir) = dirs.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.filter_map(|e| e.ok()) {
            let path = e.path();
            if e.file_type().is_ok_and(|t| t.is_dir()) && dir != std::path::Path::new("/dev/shm") {
                dirs.push(path);
            } else if e.file_name().to_string_lossy().starts_with(&prefix) {
                out.push(path);
            }
        }
    }
    out
}

/// Takes every permission for others off the instance's iceoryx2 files: iceoryx2 0.10 makes
/// its shared management segment 0666 whatever the umask. The services' processes run as one
/// user and group (`qolo` on the device), which keep what they had. Returns the files changed.
pub fn restrict_instance_files(instance: &str) -> usize {
    use std::os::unix::fs::PermissionsExt;
    instance_files(instance)
        .iter()
        .filter(|p| {
            let Ok(meta) = std::fs::symlink_metadata(p) else {
                return false;
            };
            let mode = meta.permissions().mode() & 0o7777;
            meta.is_file()
                && mode & 0o007 != 0
                && std::fs::set_permissions(p, std::fs::Permissions::from_mode(mode & !0o007))
                    .is_ok()
        })
        .count()
}

/// Once no process of the instance is left, removes every file iceoryx2 keeps
/// for it, so that a finished run leaves nothing in /dev/shm and the next one starts from
/// nothing half-made. The latch file is not touched (faults clear by reset or reboot only).
/// Returns the files removed.
pub fn remove_instance_leftovers(instance: &str) -> usize {
    let Ok(config) = instance_config(instance) else {
        return 0;
    };
    // A node counts while its process lives: alive, or half-made by a process still there.
    // Dead ones, and half-made ones whose process is gone (killed while creating its node),
    // hold nothing anyone can use.
    let mut in_use = 0;
    let _ = Node::<ipc::Service>::list(&config, |state| {
        let process_lives = |id: &iceoryx2::identifiers::UniqueNodeId| {
            id.pid::<ipc::Service>()
                .is_ok_and(|p| std::path::Path::new(&format!("/proc/{}", p.value())).exists())
        };
        match &state {
            NodeState::Alive(_) => in_use += 1,
            NodeState::Dead(_) => {}
            NodeState::Inaccessible(id) | NodeState::Undefined(id) => {
                if process_lives(id) {
                    in_use += 1;
                }
            }
        }
        CallbackProgression::Continue
    });
    if in_use > 0 {
        return 0;
    }
    instance_files(instance)
        .iter()
        .filter(|p| std::fs::remove_file(p).is_ok())
        .count()
}

/// Sorts an iceoryx2 open error (publish-subscribe and event have their own enums with the
/// same variants): what the owner's start or a dead node's cleanup clears is transient.
macro_rules! open_failure {
    ($e:expr, $E:ident) => {
        match $e {
            $E::DoesNotExist
            | $E::InternalFailure
            | $E::ServiceInCorruptedState
            | $E::HangsInCreation
            | $E::IsMarkedForDestruction
            | $E::ExceedsMaxNumberOfNodes
            | $E::Interrupt => OpenFailure::Transient(format!("{:?}", $e)),
            other => OpenFailure::Fatal(format!("{other:?}")),
        }
    };
}

/// Why opening a port failed, and whether a later try may succeed.
enum OpenFailure {
    /// Not there yet (the owner is starting) or being cleaned up: try again.
    Transient(String),
    /// Will not change by waiting (a different contract, no permission).
    Fatal(String),
}

/// Holds every service of the table open for as long as it lives, so that no other process's
/// death removes one or leaves one half-made: the long-lived owner of an instance (`qolo up`,
/// or on the device the first unit of `qolo.target`) creates them once, with their final QoS;
/// everyone else only opens.
pub struct ServiceOwner {
    _pubsub: Vec<Box<dyn std::any::Any>>,
}

struct Creator<'a> {
    mesh: &'a Mesh,
    held: Vec<Box<dyn std::any::Any>>,
}

impl qolo_msg::TopicVisitor for Creator<'_> {
    type Error = MeshError;
    fn visit<T: Topic>(&mut self) -> Result<(), MeshError> {
        let name = service_name(T::SERVICE)?;
        let pubsub = pubsub_builder::<T>(&self.mesh.node, &name)
            .open_or_create()
            .map_err(|e| err(format!("creating service {}", T::SERVICE), e))?;
        let word = crate::instance::wake_file(&self.mesh.instance, T::SERVICE);
        crate::wake::WakeWord::create(&word)
            .map_err(|e| err(format!("creating the wake-up word {}", word.display()), e))?;
        self.held.push(Box::new(pubsub));
        Ok(())
    }
}

/// The one place where a topic's QoS (`qolo_msg::Qos`) becomes an iceoryx2 publish-subscribe
/// service: the owner creates with it, everyone else opens with it as requirements.
fn pubsub_builder<'a, T: Topic>(
    node: &'a Node<ipc::Service>,
    name: &'a ServiceName,
) -> iceoryx2::service::builder::publish_subscribe::Builder<T, (), ipc::Service> {
    let q = T::QOS;
    node.service_builder(name)
        .publish_subscribe::<T>()
        .history_size(q.history)
        .subscriber_max_buffer_size(q.subscriber_max_buffer)
        .max_publishers(q.max_publishers)
        .max_subscribers(q.max_subscribers)
        .max_nodes(q.max_nodes)
        .enable_safe_overflow(true)
        .subscriber_max_borrowed_samples(2)
}

impl Mesh {
    /// Joins the mesh of `instance` as `name`: installs the SIGINT/SIGTERM handler first (so
    /// that every later step can be interrupted), cleans up what dead nodes left behind and
    /// creates the node. Ports then open within `cfg.open_timeout_s`.
    pub fn join(
        name: &str,
        instance: &str,
        cfg: &qolo_config::MeshConfig,
    ) -> Result<Mesh, MeshError> {
        let config = instance_config(instance)?;
        let running = Arc::new(AtomicBool::new(true));
        let flag = running.clone();
        // ctrlc owns the signals; iceoryx2's own handler is disabled so that there is one owner.
        ctrlc::set_handler(move || flag.store(false, Ordering::SeqCst))
            .map_err(|e| err("installing the SIGINT/SIGTERM handler", e))?;
        let cleaned = cleanup_dead_nodes(&config);
        if cleaned > 0 {
            tracing::info!(cleaned, "removed resources of dead nodes");
        }
        let node_name = NodeName::new(name).map_err(|e| err(format!("node name {name:?}"), e))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| {
                err(
                    format!("creating node {name:?} in instance {instance:?}"),
                    e,
                )
            })?;
        Ok(Mesh {
            node,
            config,
            name: name.into(),
            instance: instance.into(),
            running,
            open_timeout: Duration::from_secs_f64(cfg.open_timeout_s),
            watchdog_late_share: cfg.watchdog_late_share,
            wake_spin_ns: (cfg.wake_spin_us * 1000.0) as u64,
        })
    }

    /// Creates (or takes over) every service of the table and keeps it until the returned
    /// owner is dropped. Only the instance's long-lived owner calls this.
    pub fn own_services(&self) -> Result<ServiceOwner, MeshError> {
        crate::instance::ensure_wake_dir(&self.instance).map_err(MeshError)?;
        let mut c = Creator {
            mesh: self,
            held: Vec::new(),
        };
        qolo_msg::visit_all(&mut c)?;
        restrict_instance_files(&self.instance);
        Ok(ServiceOwner { _pubsub: c.held })
    }

    /// False once SIGINT or SIGTERM arrived.
    pub fn running(&self) -> bool {
        self.running.load(Ordering::SeqCst)
    }

    /// A clone of the shutdown flag (for a second thread).
    pub fn running_flag(&self) -> Arc<AtomicBool> {
        self.running.clone()
    }

    /// `mesh.watchdog_late_share` as this node joined with it.
    pub fn watchdog_late_share(&self) -> f64 {
        self.watchdog_late_share
    }

    /// This node's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The instance this node belongs to.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// Retries `f` until it succeeds, fails for good, the open deadline passes or a signal
    /// asks us to stop; each way out says which service and what to do.
    fn open_port<R>(
        &self,
        what: &str,
        mut f: impl FnMut() -> Result<R, OpenFailure>,
    ) -> Result<R, MeshError> {
        let deadline = std::time::Instant::now() + self.open_timeout;
        let mut pause = Duration::from_millis(2);
        loop {
            let last = match f() {
                Ok(r) => return Ok(r),
                Err(OpenFailure::Fatal(e)) => {
                    return Err(MeshError(format!(
                        "opening {what}: {e} (the service was made by a different build of the \
                         message contract, or with other rights: stop the instance and start it again)"
                    )))
                }
                Err(OpenFailure::Transient(e)) => e,
            };
            if !self.running() {
                return Err(MeshError(format!(
                    "opening {what}: stopped by a signal before it was open"
                )));
            }
            if std::time::Instant::now() >= deadline {
                // a service that is not there means nobody owns the instance yet
                let hint = if last.contains("DoesNotExist") {
                    format!(
                        "; is the instance {:?} running (`qolo up --instance {}`, or the \
                         device's qolo.target)?",
                        self.instance, self.instance
                    )
                } else {
                    String::new()
                };
                return Err(MeshError(format!(
                    "opening {what}: not open after {:.1} s ({last}){hint}",
                    self.open_timeout.as_secs_f64(),
                )));
            }
            // a few dead nodes' ports may be in the way: clean them and try again
            cleanup_dead_nodes(&self.config);
            std::thread::sleep(pause);
            pause = (pause * 2).min(Duration::from_millis(50));
        }
    }

    fn pubsub<T: Topic>(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        MeshError,
    > {
        use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError as E;
        let name = service_name(T::SERVICE)?;
        self.open_port(&format!("service {}", T::SERVICE), || {
            pubsub_builder::<T>(&self.node, &name)
                .open()
                .map_err(|e| open_failure!(e, E))
        })
    }

    /// The topic's wake-up word, once the instance's owner has made it.
    fn wake_word<T: Topic>(&self) -> Result<WakeWord, MeshError> {
        let path = crate::instance::wake_file(&self.instance, T::SERVICE);
        self.open_port(&format!("the wake-up word of {}", T::SERVICE), || {
            WakeWord::open(&path).map_err(|e| match e.kind() {
                // not made yet: the owner is starting ("DoesNotExist" names it in the hint)
                std::io::ErrorKind::NotFound => {
                    OpenFailure::Transient(format!("DoesNotExist: {}", path.display()))
                }
                _ => OpenFailure::Fatal(format!("{}: {e}", path.display())),
            })
        })
        .map(|w| w.with_spin_ns(self.wake_spin_ns))
    }

    /// A port that could not be opened, with who holds the service's slots of that kind (pid
    /// and node name from iceoryx2's node list): a full table names its holders, whatever the
    /// port, so an operator knows what to stop.
    fn full_table(
        &self,
        e: MeshError,
        port: &str,
        max: usize,
        holders: &[iceoryx2::identifiers::UniqueNodeId],
    ) -> MeshError {
        if holders.len() < max {
            return e;
        }
        let live = live_nodes(&self.config);
        let names: Vec<String> = holders
            .iter()
            .map(|id| {
                let pid = id
                    .pid::<ipc::Service>()
                    .map(|p| p.value() as u32)
                    .unwrap_or(0);
                let name = live
                    .iter()
                    .find(|(p, _)| *p == pid)
                    .map(|(_, n)| n.as_str())
                    .unwrap_or("not alive");
                format!("pid {pid} ({name})")
            })
            .collect();
        MeshError(format!(
            "{e}; the service admits {max} {port}(s), held by {}: stop them",
            names.join(", ")
        ))
    }

    /// A publisher of `T` that notifies the topic's listeners on every sample. Fails with a
    /// clear message naming who holds the slots if the service already has its maximum of
    /// publishers (a dead holder's slot is reclaimed and retried first).
    pub fn publisher<T: Topic>(&self) -> Result<Pub<T>, MeshError> {
        use iceoryx2::service::port_factory::PortFactory as _;
        let service = self.pubsub::<T>()?;
        let publisher = self.open_port(&format!("a publisher on {}", T::SERVICE), || {
            service
                .publisher_builder()
                .create()
                .map_err(|e| OpenFailure::Transient(format!("{e:?}")))
        });
        let publisher = publisher.map_err(|e| {
            let mut holders = Vec::new();
            service.dynamic_config().list_publishers(|p| {
                holders.push(p.node_id);
                CallbackProgression::Continue
            });
            self.full_table(e, "publisher", T::QOS.max_publishers, &holders)
        })?;
        let wake = self.wake_word::<T>()?;
        Ok(Pub {
            publisher,
            wake,
            seq: 0,
            epoch: new_epoch(),
            seal: None,
        })
    }

    /// One try at a publisher of `T`, reclaiming dead nodes' slots first: for fault injection,
    /// which must not wait for a slot a live process holds.
    #[doc(hidden)]
    pub fn try_publisher<T: Topic>(&self) -> Option<Pub<T>> {
        cleanup_dead_nodes(&self.config);
        let service = self.pubsub::<T>().ok()?;
        let publisher = service.publisher_builder().create().ok()?;
        let path = crate::instance::wake_file(&self.instance, T::SERVICE);
        let wake = WakeWord::open(&path).ok()?;
        Some(Pub {
            publisher,
            wake,
            seq: 0,
            epoch: new_epoch(),
            seal: None,
        })
    }

    /// A publisher whose every sample is sealed with `key` (`qolo-auth`): what a producer
    /// on the control path uses, so that its consumers can tell its samples from a rogue's.
    pub fn sealed_publisher<T: Sealed>(&self, key: &CommandKey) -> Result<Pub<T>, MeshError> {
        let mut p = self.publisher::<T>()?;
        p.seal = Some((key.clone(), |k, m| k.seal(m)));
        Ok(p)
    }

    /// A subscriber that hands out only samples sealed with `key` and newer than the last
    /// one it handed out; the rest it counts ([`Sub::refused`]) and drops.
    pub fn sealed_subscriber<T: Sealed>(
        &self,
        buffer: usize,
        wake: bool,
        key: &CommandKey,
    ) -> Result<Sub<T>, MeshError> {
        let mut s = self.subscriber::<T>(buffer, wake)?;
        s.gate = Some((Gate::new(key.clone()), |g, m| g.admit(m).is_ok()));
        Ok(s)
    }

    /// A subscriber for a monitor (`qolo health`, `echo`, `hz`): refused unless it leaves
    /// [`SLOTS_KEPT_FOR_CONTROL`] of the topic's subscriber slots free, so that watching the
    /// mesh can never keep a restarting control process from its inputs.
    pub fn monitor_subscriber<T: Topic>(&self, buffer: usize) -> Result<Sub<T>, MeshError> {
        let service = self.pubsub::<T>()?;
        // taken first, then counted (ours included): two monitors attaching at once may both
        // give up, but never both stay
        let sub = self.subscriber::<T>(buffer, false)?;
        let used = service.dynamic_config().number_of_subscribers();
        if used + SLOTS_KEPT_FOR_CONTROL > T::QOS.max_subscribers {
            drop(sub);
            return Err(MeshError(format!(
                "{}: {} of its {} subscriber slots are taken, and a monitor leaves {} free \
                 for the control path: close another monitor (qolo health, echo, hz)",
                T::SERVICE,
                used.saturating_sub(1),
                T::QOS.max_subscribers,
                SLOTS_KEPT_FOR_CONTROL
            )));
        }
        Ok(sub)
    }

    /// A subscriber of `T` keeping up to `buffer` samples. With `wake` it also gets a listener,
    /// so [`Sub::wait`] sleeps until the producer publishes.
    pub fn subscriber<T: Topic>(&self, buffer: usize, wake: bool) -> Result<Sub<T>, MeshError> {
        let service = self.pubsub::<T>()?;
        let subscriber = self
            .open_port(&format!("a subscriber to {}", T::SERVICE), || {
                service
                    .subscriber_builder()
                    .buffer_size(buffer.clamp(1, T::QOS.subscriber_max_buffer))
                    .create()
                    .map_err(|e| OpenFailure::Transient(format!("{e:?}")))
            })
            .map_err(|e| {
                let mut holders = Vec::new();
                service.dynamic_config().list_subscribers(|s| {
                    holders.push(s.node_id);
                    CallbackProgression::Continue
                });
                self.full_table(e, "subscriber", T::QOS.max_subscribers, &holders)
            })?;
        let wake = if wake {
            Some(self.wake_word::<T>()?)
        } else {
            None
        };
        Ok(Sub {
            subscriber,
            wake,
            freshness: Freshness::default(),
            gate: None,
        })
    }
}

fn service_name(name: &str) -> Result<ServiceName, MeshError> {
    ServiceName::new(name).map_err(|e| err(format!("service name {name:?}"), e))
}

/// A random-enough epoch: distinct per process start.
fn new_epoch() -> u64 {
    let mut x = now_ns() ^ ((std::process::id() as u64) << 32) ^ 0x9E37_79B9_7F4A_7C15;
    // splitmix64 finaliser
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (x ^ (x >> 31)).max(1)
}

/// How a sealed publisher seals a `T` (`T: Sealed` is known where it is made).
type SealFn<T> = fn(&CommandKey, &mut T);
/// How a sealed subscriber's gate admits a `T`.
type AdmitFn<T> = fn(&mut Gate, &T) -> bool;

/// Typed publisher: fills in the header and wakes the consumers that sleep on the topic.
pub struct Pub<T: Topic> {
    publisher: Publisher<ipc::Service, T, ()>,
    wake: WakeWord,
    seq: u64,
    epoch: u64,
    /// The key and the sealing of `T`, for a sealed publisher.
    seal: Option<(CommandKey, SealFn<T>)>,
}

impl<T: Topic> Pub<T> {
    /// Publishes `msg` with the next seq, this publisher's epoch and `stamp_ns` (its
    /// `origin_ns` is kept), then notifies. Never blocks: a full subscriber loses its oldest.
    pub fn publish(&mut self, msg: T, stamp_ns: u64) -> Result<(), MeshError> {
        self.publish_as(msg, stamp_ns, true)
    }

    /// Publishes without waking anyone (for streams nobody waits on).
    pub fn publish_quiet(&mut self, msg: T, stamp_ns: u64) -> Result<(), MeshError> {
        self.publish_as(msg, stamp_ns, false)
    }

    /// Writes `msg` once, into a loaned sample in shared memory, then fills in its header and
    /// seals it there (a sealed publisher: the tag covers the final header), sends it, and
    /// notifies the listeners if `wake`. No copy on the stack and none back.
    fn publish_as(&mut self, msg: T, stamp_ns: u64, wake: bool) -> Result<(), MeshError> {
        self.seq += 1;
        let (seq, epoch) = (self.seq, self.epoch);
        let publisher = &self.publisher;
        let seal = &self.seal;
        crate::alloc::transport(|| {
            let sample = publisher
                .loan_uninit()
                .map_err(|e| err(format!("loaning a sample on {}", T::SERVICE), e))?;
            let mut sample = sample.write_payload(msg);
            let m = sample.payload_mut();
            {
                let h = m.header_mut();
                h.seq = seq;
                h.epoch = epoch;
                h.stamp_ns = stamp_ns;
            }
            if let Some((key, seal)) = seal {
                seal(key, m);
            }
            sample
                .send()
                .map_err(|e| err(format!("sending on {}", T::SERVICE), e))
        })?;
        if wake {
            // a system call only if a consumer sleeps on the topic
            self.wake.notify();
        }
        Ok(())
    }

    /// Sends `msg` exactly as given, header and tag included. For fault injection only: a
    /// rogue must be able to play back another publisher's samples.
    #[doc(hidden)]
    pub fn send_as_is(&mut self, msg: T) -> Result<T, MeshError> {
        crate::alloc::transport(|| self.publisher.send_copy(msg))
            .map_err(|e| err(format!("sending on {}", T::SERVICE), e))?;
        Ok(msg)
    }
}

/// Typed subscriber with optional event wake-up and seq/epoch tracking.
pub struct Sub<T: Topic> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    /// The topic's wake-up word, for a subscriber that sleeps until the producer publishes.
    wake: Option<WakeWord>,
    freshness: Freshness,
    /// A sealed subscriber's gate, and how it admits a `T`.
    gate: Option<(Gate, AdmitFn<T>)>,
}

impl<T: Topic> Sub<T> {
    /// Sleeps until a sample is there to read or `timeout` passes: [`Sub::wait_until`] from now.
    pub fn wait(&self, timeout: Duration) -> bool {
        let timeout_ns = u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX);
        self.wait_until(now_ns().saturating_add(timeout_ns))
    }

    /// Sleeps until a sample is there to read (true; admitted or not: the caller's drain
    /// decides) or until `deadline_ns` (CLOCK_MONOTONIC; false), to the microsecond: a futex
    /// wait on the topic's word (`crate::wake`). A subscriber without wake-up sleeps to the
    /// deadline.
    pub fn wait_until(&self, deadline_ns: u64) -> bool {
        match &self.wake {
            Some(w) => w.wait_until(deadline_ns, || {
                // a subscriber that cannot reach a publisher has nothing to read: sleep on
                self.subscriber.has_samples().unwrap_or(false)
            }),
            None => {
                crate::clock::sleep_until(deadline_ns);
                false
            }
        }
    }

    /// Drains the buffer and returns the newest sample, if any arrived.
    pub fn latest(&mut self) -> Option<Received<T>> {
        let mut newest: Option<T> = None;
        let mut restarted = false;
        let mut lost = 0;
        while let Some((msg, (r, l))) = self.next_admitted() {
            restarted |= r;
            lost += l;
            newest = Some(msg);
        }
        newest.map(|msg| Received {
            msg,
            restarted,
            lost,
        })
    }

    /// Drains the buffer, handing every sample in order to `f`; returns how many.
    pub fn drain(&mut self, mut f: impl FnMut(&T)) -> usize {
        let mut n = 0;
        while let Some((msg, _)) = self.next_admitted() {
            f(&msg);
            n += 1;
        }
        n
    }

    /// A plain subscriber admits everything; a sealed one what its gate admits.
    fn admit(&mut self, msg: &T) -> bool {
        match self.gate.as_mut() {
            Some((gate, admit)) => admit(gate, msg),
            None => true,
        }
    }

    /// Samples a sealed subscriber refused so far: (forged or edited, played back).
    pub fn refused(&self) -> (u32, u32) {
        self.gate
            .as_ref()
            .map(|(g, _)| g.refused())
            .unwrap_or((0, 0))
    }

    /// Takes the oldest queued sample, if any, handing it to `f`; returns whether one was there.
    pub fn drain_one(&mut self, f: impl FnOnce(&T)) -> bool {
        match self.next_admitted() {
            Some((msg, _)) => {
                f(&msg);
                true
            }
            None => false,
        }
    }

    /// The next queued sample the subscriber admits, and what it says of the stream (restart,
    /// lost samples). A copy: what was checked is what is used, whatever the sender's memory
    /// holds afterwards.
    fn next_admitted(&mut self) -> Option<(T, (bool, u64))> {
        while let Ok(Some(sample)) = crate::alloc::transport(|| self.subscriber.receive()) {
            let msg = *sample.payload();
            if self.admit(&msg) {
                let seen = self.freshness.observe(msg.header());
                return Some((msg, seen));
            }
        }
        None
    }

    /// Seq/epoch statistics of this stream.
    pub fn freshness(&self) -> &Freshness {
        &self.freshness
    }
}
