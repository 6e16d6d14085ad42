//! Node set-up and typed publish/subscribe with event wake-up.

use crate::clock::now_ns;
use crate::freshness::{Freshness, Received};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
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
    name: String,
    instance: String,
    running: Arc<AtomicBool>,
}

/// The iceoryx2 prefix of an instance: meshes with different instances never see each other.
pub fn instance_config(instance: &str) -> Result<Config, MeshError> {
    if instance.is_empty()
        || instance.len() > 32
        || !instance
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
    {
        return Err(MeshError(format!(
            "instance name {instance:?} must be 1 to 32 characters of letters, digits, '-' or '_'"
        )));
    }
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

/// Where the supervisor keeps its latched faults while the machine runs: a tmpfs file that
/// outlives a crashed or restarted supervisor but not a reboot (nor a clean stop of the whole
/// mesh by `qolo up`, its power-off).
pub fn latch_file(instance: &str) -> std::path::PathBuf {
    std::path::PathBuf::from(format!("/dev/shm/qolo_{instance}_latched_faults"))
}

/// Once no node of the instance is left (alive or dead), removes the segment iceoryx2 keeps
/// per prefix and the latch file, so that a finished run leaves nothing in /dev/shm. Returns
/// iceoryx2 files removed.
pub fn remove_instance_leftovers(instance: &str) -> usize {
    let Ok(config) = instance_config(instance) else {
        return 0;
    };
    let mut nodes = 0;
    let _ = Node::<ipc::Service>::list(&config, |_| {
        nodes += 1;
        CallbackProgression::Continue
    });
    if nodes > 0 {
        return 0;
    }
    let _ = std::fs::remove_file(latch_file(instance));
    let prefix = format!("iox2_{instance}_");
    let Ok(dir) = std::fs::read_dir("/dev/shm") else {
        return 0;
    };
    dir.filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .filter(|e| std::fs::remove_file(e.path()).is_ok())
        .count()
}

impl Mesh {
    /// Joins the mesh of `instance` as `name`: cleans up what dead nodes left behind, installs
    /// the SIGINT/SIGTERM handler and creates the node.
    pub fn join(name: &str, instance: &str) -> Result<Mesh, MeshError> {
        let config = instance_config(instance)?;
        let cleaned = cleanup_dead_nodes(&config);
        if cleaned > 0 {
            tracing::info!(cleaned, "removed resources of dead nodes");
        }
        let running = Arc::new(AtomicBool::new(true));
        let flag = running.clone();
        // ctrlc owns the signals; iceoryx2's own handler is disabled so that there is one owner.
        ctrlc::set_handler(move || flag.store(false, Ordering::SeqCst))
            .map_err(|e| err("installing the SIGINT/SIGTERM handler", e))?;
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
            name: name.into(),
            instance: instance.into(),
            running,
        })
    }

    /// False once SIGINT or SIGTERM arrived.
    pub fn running(&self) -> bool {
        self.running.load(Ordering::SeqCst)
    }

    /// A clone of the shutdown flag (for a second thread).
    pub fn running_flag(&self) -> Arc<AtomicBool> {
        self.running.clone()
    }

    /// This node's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The instance this node belongs to.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    fn pubsub<T: Topic>(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        MeshError,
    > {
        let name = service_name(T::SERVICE)?;
        let q = T::QOS;
        retry(T::SERVICE, || {
            self.node
                .service_builder(&name)
                .publish_subscribe::<T>()
                .history_size(q.history)
                .subscriber_max_buffer_size(q.subscriber_max_buffer)
                .max_publishers(q.max_publishers)
                .max_subscribers(q.max_subscribers)
                .max_nodes(q.max_nodes)
                .enable_safe_overflow(true)
                .subscriber_max_borrowed_samples(2)
                .open_or_create()
        })
    }

    fn event<T: Topic>(
        &self,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, MeshError> {
        let name = service_name(T::SERVICE)?;
        let q = T::QOS;
        retry(T::SERVICE, || {
            self.node
                .service_builder(&name)
                .event()
                .max_notifiers(q.max_publishers)
                .max_listeners(q.max_subscribers)
                .max_nodes(q.max_nodes)
                .open_or_create()
        })
    }

    /// A publisher of `T` that notifies the topic's listeners on every sample. Fails with a
    /// clear message if the service already has its maximum of publishers (the drive command
    /// admits one).
    pub fn publisher<T: Topic>(&self) -> Result<Pub<T>, MeshError> {
        let service = self.pubsub::<T>()?;
        let publisher = service.publisher_builder().create().map_err(|e| {
            MeshError(format!(
                "publishing on {}: {e:?} (this service admits {} publisher(s); is another one running?)",
                T::SERVICE,
                T::QOS.max_publishers
            ))
        })?;
        let notifier = self
            .event::<T>()?
            .notifier_builder()
            .create()
            .map_err(|e| err(format!("notifier on {}", T::SERVICE), e))?;
        Ok(Pub {
            publisher,
            notifier,
            seq: 0,
            epoch: new_epoch(),
        })
    }

    /// A subscriber of `T` keeping up to `buffer` samples. With `wake` it also gets a listener,
    /// so [`Sub::wait`] sleeps until the producer publishes.
    pub fn subscriber<T: Topic>(&self, buffer: usize, wake: bool) -> Result<Sub<T>, MeshError> {
        let service = self.pubsub::<T>()?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(buffer.clamp(1, T::QOS.subscriber_max_buffer))
            .create()
            .map_err(|e| err(format!("subscribing to {}", T::SERVICE), e))?;
        let listener = if wake {
            Some(
                self.event::<T>()?
                    .listener_builder()
                    .create()
                    .map_err(|e| err(format!("listener on {}", T::SERVICE), e))?,
            )
        } else {
            None
        };
        Ok(Sub {
            subscriber,
            listener,
            freshness: Freshness::default(),
        })
    }
}

/// Waits until the listener's socket is readable or `timeout` passes.
#[allow(unsafe_code)]
fn wait_readable(listener: &Listener<ipc::Service>, timeout: Duration) -> bool {
    use iceoryx2::prelude::FileDescriptorBased;
    use nix::poll::{ppoll, PollFd, PollFlags};
    use nix::sys::time::TimeSpec;
    use std::os::fd::BorrowedFd;
    // SAFETY: the descriptor belongs to `listener`, which is borrowed for the whole call and so
    // stays open; we only poll it and never close it.
    let fd = unsafe { BorrowedFd::borrow_raw(listener.file_descriptor().native_handle()) };
    let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
    let ts = TimeSpec::from_duration(timeout);
    // EINTR or an error: report "not readable"; the caller's loop re-checks its deadlines.
    matches!(ppoll(&mut fds, Some(ts), None), Ok(n) if n > 0)
}

fn service_name(name: &str) -> Result<ServiceName, MeshError> {
    ServiceName::new(name).map_err(|e| err(format!("service name {name:?}"), e))
}

/// Opening races with a peer creating the same service, or meets a half-made service left by a
/// crash; both clear within a few tries. Anything else fails closed with the cause.
fn retry<R, E: fmt::Debug>(
    what: &str,
    mut f: impl FnMut() -> Result<R, E>,
) -> Result<R, MeshError> {
    let mut last = None;
    for attempt in 0..20 {
        match f() {
            Ok(r) => return Ok(r),
            Err(e) => {
                last = Some(format!("{e:?}"));
                std::thread::sleep(Duration::from_millis(5 + 5 * attempt));
            }
        }
    }
    Err(MeshError(format!(
        "opening service {what} failed: {} (stale shared memory from a crashed run? `qolo clean` removes it)",
        last.unwrap_or_default()
    )))
}

/// A random-enough epoch: distinct per process start.
fn new_epoch() -> u64 {
    let mut x = now_ns() ^ ((std::process::id() as u64) << 32) ^ 0x9E37_79B9_7F4A_7C15;
    // splitmix64 finaliser
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (x ^ (x >> 31)).max(1)
}

/// Typed publisher: fills in the header and wakes the listeners.
pub struct Pub<T: Topic> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    seq: u64,
    epoch: u64,
}

impl<T: Topic> Pub<T> {
    /// Publishes `msg` with the next seq, this publisher's epoch and `stamp_ns` (its
    /// `origin_ns` is kept), then notifies. Never blocks: a full subscriber loses its oldest.
    pub fn publish(&mut self, msg: T, stamp_ns: u64) -> Result<T, MeshError> {
        let msg = self.publish_quiet(msg, stamp_ns)?;
        // notify() may report MissedDeadline although delivered (DESIGN.md 9): not an error here.
        let _ = self.notifier.notify();
        Ok(msg)
    }

    /// Publishes without waking anyone (for streams nobody waits on).
    pub fn publish_quiet(&mut self, mut msg: T, stamp_ns: u64) -> Result<T, MeshError> {
        self.seq += 1;
        {
            let h = msg.header_mut();
            h.seq = self.seq;
            h.epoch = self.epoch;
            h.stamp_ns = stamp_ns;
        }
        self.publisher
            .send_copy(msg)
            .map_err(|e| err(format!("sending on {}", T::SERVICE), e))?;
        Ok(msg)
    }
}

/// Typed subscriber with optional event wake-up and seq/epoch tracking.
pub struct Sub<T: Topic> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Option<Listener<ipc::Service>>,
    freshness: Freshness,
}

impl<T: Topic> Sub<T> {
    /// Sleeps until the producer notifies or `timeout` passes. Returns true if woken by a
    /// notification. The timeout is precise to tens of microseconds: it is a ppoll() on the
    /// listener's socket (high-resolution timer), where the listener's own timed wait uses a
    /// socket receive timeout that the kernel rounds up to whole jiffies (4 ms here).
    pub fn wait(&self, timeout: Duration) -> bool {
        match &self.listener {
            Some(l) => {
                if wait_readable(l, timeout) {
                    matches!(l.try_wait(|_| {}), Ok(n) if n > 0)
                } else {
                    false
                }
            }
            None => {
                std::thread::sleep(timeout);
                false
            }
        }
    }

    /// Drains the buffer and returns the newest sample, if any arrived.
    pub fn latest(&mut self) -> Option<Received<T>> {
        let mut newest: Option<T> = None;
        let mut restarted = false;
        let mut lost = 0;
        while let Ok(Some(sample)) = self.subscriber.receive() {
            let msg = *sample.payload();
            let (r, l) = self.freshness.observe(msg.header());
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
        while let Ok(Some(sample)) = self.subscriber.receive() {
            let msg = sample.payload();
            self.freshness.observe(msg.header());
            f(msg);
            n += 1;
        }
        n
    }

    /// Takes the oldest queued sample, if any, handing it to `f`; returns whether one was there.
    pub fn drain_one(&mut self, f: impl FnOnce(&T)) -> bool {
        match self.subscriber.receive() {
            Ok(Some(sample)) => {
                let msg = sample.payload();
                self.freshness.observe(msg.header());
                f(msg);
                true
            }
            _ => false,
        }
    }

    /// Seq/epoch statistics of this stream.
    pub fn freshness(&self) -> &Freshness {
        &self.freshness
    }
}
