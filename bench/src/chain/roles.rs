//! What a child does: one of the four roles, over one of the transports. The loops are generic
//! over [`Input`] and [`Output`], so every transport runs the very same code between its
//! wake-up and its send.

use super::wire::{self, Record, EPOCH, ORIGIN, PREV, SEQ, STAMP, STOP};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::Service;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use qolo_mesh::clock::{now_ns, sleep_until};
use qolo_mesh::wake::WakeWord;
use std::io::{BufRead, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::time::Duration;

/// The four processes of the chain, in chain order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Role {
    /// Ticks, stamps and publishes the torso-sized message (the sensors' place).
    Source,
    /// Woken by the torso message, publishes the intent-sized one (the intent's place).
    Relay1,
    /// Woken by the intent, publishes the drive-command-sized one (the safety's place).
    Relay2,
    /// Woken by the drive command, records the stamps (the motor's place).
    Sink,
}

impl Role {
    /// In chain order.
    pub const ALL: [Role; 4] = [Role::Source, Role::Relay1, Role::Relay2, Role::Sink];

    /// The name on the command line and in the report.
    pub fn name(self) -> &'static str {
        match self {
            Role::Source => "source",
            Role::Relay1 => "relay1",
            Role::Relay2 => "relay2",
            Role::Sink => "sink",
        }
    }

    /// Place in the chain: 0 (source) to 3 (sink).
    pub fn index(self) -> usize {
        self as usize
    }

    /// The hop it reads (0: torso, 1: intent, 2: drive), if any.
    pub fn input_hop(self) -> Option<usize> {
        self.index().checked_sub(1)
    }

    /// The hop it writes, if any.
    pub fn output_hop(self) -> Option<usize> {
        (self.index() < 3).then_some(self.index())
    }
}

/// How the chain is carried.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Transport {
    /// iceoryx2, waking in `Listener::blocking_wait`.
    Iceoryx2,
    /// iceoryx2, waking as qolo-mesh does: ppoll() on the listener's descriptor, then try_wait.
    Iceoryx2Ppoll,
    /// iceoryx2 for the data, a futex word per hop for the wake-up: qolo-mesh's own.
    Iceoryx2Futex,
    /// iceoryx2 with its semaphore event ([`SemaphoreIpc`]), in `Listener::timed_wait`.
    Iceoryx2Semaphore,
    /// SOCK_SEQPACKET socket pairs, blocking in recv().
    Uds,
}

impl Transport {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Iceoryx2Ppoll => "iceoryx2-ppoll",
            Transport::Iceoryx2Futex => "iceoryx2-futex",
            Transport::Iceoryx2Semaphore => "iceoryx2-semaphore",
            Transport::Uds => "uds",
        }
    }

    /// The name of the chain in the report.
    pub fn chain(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2-bare",
            Transport::Iceoryx2Ppoll => "iceoryx2-ppoll",
            Transport::Iceoryx2Futex => "iceoryx2-futex",
            Transport::Iceoryx2Semaphore => "iceoryx2-semaphore",
            Transport::Uds => "uds",
        }
    }
}

/// When the run starts and ends [ns, CLOCK_MONOTONIC], as the parent says on the child's stdin.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schedule {
    /// The source's first deadline.
    pub t0: u64,
    /// Warm-up over: measuring starts.
    pub warm_end: u64,
    /// Measuring ends.
    pub measure_end: u64,
    /// The source's last deadline is before this; then it sends [`STOP`].
    pub stop: u64,
}

impl Schedule {
    /// The line the parent writes.
    pub fn line(&self) -> String {
        format!(
            "start {} {} {} {}\n",
            self.t0, self.warm_end, self.measure_end, self.stop
        )
    }

    /// Reads [`Schedule::line`].
    pub fn parse(line: &str) -> Option<Schedule> {
        let mut it = line.split_whitespace();
        if it.next()? != "start" {
            return None;
        }
        let mut n = || it.next()?.parse::<u64>().ok();
        let s = Schedule {
            t0: n()?,
            warm_end: n()?,
            measure_end: n()?,
            stop: n()?,
        };
        (s.t0 <= s.warm_end && s.warm_end <= s.measure_end && s.measure_end <= s.stop).then_some(s)
    }

    /// Cycles of `period_ns` between t0 and stop, with room to spare.
    pub fn capacity(&self, period_ns: u64) -> usize {
        ((self.stop - self.t0) / period_ns.max(1) + 16) as usize
    }
}

/// How long a stage that waits with a timeout goes on without the stop message after the
/// source's end before it gives up.
const GRACE_NS: u64 = 3_000_000_000;
/// How long a stage keeps its ports after sending the stop message: a publisher that goes at
/// once may take its last samples with it before the next stage has read them.
const LINGER: Duration = Duration::from_millis(100);
/// The timeout of a ppoll wait (the mesh's services wait to their next deadline, tens of ms).
const PPOLL_TIMEOUT: Duration = Duration::from_millis(50);

/// Why a wait returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// Woken by the previous stage.
    Woken,
    /// The timeout passed.
    Timeout,
    /// The previous stage is gone.
    Closed,
}

/// A stage's input.
pub trait Input {
    /// Sleeps until the previous stage wakes us.
    fn wait(&mut self) -> Result<Wake, String>;
    /// Hands every message that arrived to `f`, oldest first; returns how many.
    fn drain<F: FnMut(&[u64]) -> Result<(), String>>(&mut self, f: F) -> Result<usize, String>;
}

/// A stage's output.
pub trait Output {
    /// Publishes a message of `words` words, word i being `fill(i)`, and wakes the next stage.
    /// False: the next stage's buffer was full and the message was dropped.
    fn publish<F: FnMut(usize) -> u64>(&mut self, words: usize, fill: F) -> Result<bool, String>;
}

/// What a stage counted, for the parent's summary line.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    /// Messages published (source) or received (relays, sink).
    pub messages: u64,
    /// Wake-ups.
    pub wakes: u64,
    /// Wake-ups that found nothing to read.
    pub empty_wakes: u64,
    /// Messages the next stage's full buffer refused.
    pub dropped: u64,
    /// Source deadlines missed by more than a period.
    pub late: u64,
}

impl Counts {
    fn line(&self) -> String {
        format!(
            "{} {} {} {} {}",
            self.messages, self.wakes, self.empty_wakes, self.dropped, self.late
        )
    }

    /// Reads [`Counts::line`].
    pub fn parse(s: &str) -> Option<Counts> {
        let v: Vec<u64> = s
            .split_whitespace()
            .map(|w| w.parse().ok())
            .collect::<Option<_>>()?;
        match v[..] {
            [messages, wakes, empty_wakes, dropped, late] => Some(Counts {
                messages,
                wakes,
                empty_wakes,
                dropped,
                late,
            }),
            _ => None,
        }
    }
}

fn new_epoch() -> u64 {
    (now_ns() ^ ((std::process::id() as u64) << 40)).max(1)
}

/// The torso message's word `i` of cycle `seq`: the header, then values that change every
/// cycle, as fresh ADC readings do.
fn torso_word(i: usize, seq: u64, epoch: u64, now: u64) -> u64 {
    match i {
        SEQ => seq,
        EPOCH => epoch,
        STAMP | ORIGIN => now,
        _ => seq
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .rotate_left(i as u32),
    }
}

fn stop_word(i: usize) -> u64 {
    if i == SEQ {
        STOP
    } else {
        0
    }
}

/// The source: a message at every absolute deadline of `period_ns` from `s.t0` until `s.stop`,
/// then the stop message. Returns the stamps it sent (the origins the sink should see).
pub fn source<O: Output>(
    out: &mut O,
    s: &Schedule,
    period_ns: u64,
    words: usize,
) -> Result<(Vec<u64>, Counts), String> {
    let mut stamps = Vec::with_capacity(s.capacity(period_ns));
    let mut c = Counts::default();
    let epoch = new_epoch();
    let mut next = s.t0;
    let mut seq = 0;
    while next < s.stop {
        sleep_until(next);
        let now = now_ns();
        seq += 1;
        if !out.publish(words, |i| torso_word(i, seq, epoch, now))? {
            c.dropped += 1;
        }
        c.messages += 1;
        if stamps.len() < stamps.capacity() {
            stamps.push(now);
        }
        // the schedule of qolo_mesh::Tick: absolute deadlines, a missed one skipped and counted
        next += period_ns;
        if now > next {
            c.late += 1;
            next += ((now - next) / period_ns + 1) * period_ns;
        }
    }
    out.publish(words, stop_word)?;
    std::thread::sleep(LINGER);
    Ok((stamps, c))
}

/// Waits for the next wake-up; on a timeout, gives up once the run is long over.
fn wake<I: Input>(inp: &mut I, s: &Schedule, c: &mut Counts) -> Result<Wake, String> {
    let w = inp.wait()?;
    match w {
        Wake::Woken => c.wakes += 1,
        Wake::Timeout if now_ns() > s.stop + GRACE_NS => {
            return Err(format!(
                "no stop message {:.1} s after the source's end",
                GRACE_NS as f64 / 1e9
            ))
        }
        _ => {}
    }
    Ok(w)
}

/// A relay: for every message in, one message of `words` words out, stamped when it was
/// made, with the input's origin and stamp; it reads every word of its input (as a consumer
/// that uses the data must). Forwards the stop message and ends.
pub fn relay<I: Input, O: Output>(
    inp: &mut I,
    out: &mut O,
    s: &Schedule,
    words: usize,
) -> Result<Counts, String> {
    let mut c = Counts::default();
    let epoch = new_epoch();
    let mut seq = 0;
    let mut stopped = false;
    while !stopped {
        let w = wake(inp, s, &mut c)?;
        if w == Wake::Closed {
            break;
        }
        let (mut dropped, mut got) = (0, 0);
        let n = inp.drain(|m| {
            if stopped {
                return Ok(());
            }
            if m.get(SEQ) == Some(&STOP) {
                stopped = true;
                return Ok(());
            }
            let now = now_ns();
            got += 1;
            if m.len() <= PREV {
                return Err(format!("a message of {} words", m.len()));
            }
            let (prev, origin) = (m[STAMP], m[ORIGIN]);
            let fold = m[PREV..].iter().fold(0u64, |a, w| a.rotate_left(1) ^ w);
            seq += 1;
            let sent = out.publish(words, |i| match i {
                SEQ => seq,
                EPOCH => epoch,
                STAMP => now,
                ORIGIN => origin,
                PREV => prev,
                _ => fold.rotate_left(i as u32),
            })?;
            if !sent {
                dropped += 1;
            }
            Ok(())
        })?;
        c.messages += got;
        c.dropped += dropped;
        if n == 0 && w == Wake::Woken {
            c.empty_wakes += 1;
        }
    }
    if stopped {
        out.publish(words, stop_word)?;
        std::thread::sleep(LINGER);
    }
    Ok(c)
}

/// The sink: records every message until the stop message.
pub fn sink<I: Input>(
    inp: &mut I,
    s: &Schedule,
    period_ns: u64,
) -> Result<(Vec<Record>, Counts), String> {
    let mut records = Vec::with_capacity(s.capacity(period_ns));
    let mut c = Counts::default();
    let mut stopped = false;
    while !stopped {
        let w = wake(inp, s, &mut c)?;
        if w == Wake::Closed {
            break;
        }
        let mut got = 0;
        let n = inp.drain(|m| {
            let now = now_ns();
            if stopped {
                return Ok(());
            }
            if m.get(SEQ) == Some(&STOP) {
                stopped = true;
                return Ok(());
            }
            if m.len() <= PREV {
                return Err(format!("a message of {} words", m.len()));
            }
            got += 1;
            if records.len() < records.capacity() {
                records.push(Record::of(m, now));
            }
            Ok(())
        })?;
        c.messages += got;
        if n == 0 && w == Wake::Woken {
            c.empty_wakes += 1;
        }
    }
    Ok((records, c))
}

// ---------------------------------------------------------------------------------------------
// iceoryx2

/// Service names of the three hops (under the run's own instance prefix).
const HOP_SERVICES: [&str; 3] = ["bench/torso", "bench/intent", "bench/drive"];

fn ioerr(what: impl std::fmt::Display, e: impl std::fmt::Debug) -> String {
    format!("{what}: {e:?}")
}

type PubSub<S> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, [u64], ()>;
type Event<S> = iceoryx2::service::port_factory::event::PortFactory<S>;

/// iceoryx2's `ipc` service with one concept changed, as its `service_variant_customization`
/// example does: the event is a semaphore in shared memory instead of a Unix datagram. Its
/// listener has no descriptor, and its timed wait is iceoryx2's adaptive spin-then-sleep loop.
#[derive(Debug, Clone)]
pub struct SemaphoreIpc {}

impl iceoryx2::service::Service for SemaphoreIpc {
    type StaticStorage = iceoryx2_cal::static_storage::recommended::Ipc;
    type ConfigSerializer = iceoryx2_cal::serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: std::fmt::Debug + Send + Sync + ZeroCopySend + 'static> =
        iceoryx2_cal::dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = iceoryx2_cal::bag::recommended::Recommended;
    type DynamicStorage<T: std::fmt::Debug + Send + Sync + ZeroCopySend + 'static> =
        iceoryx2_cal::dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = iceoryx2_cal::hash::recommended::Recommended;
    type SharedMemory = iceoryx2_cal::shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory =
        iceoryx2_cal::resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = iceoryx2_cal::zero_copy_connection::recommended::Ipc;
    // the one change
    type Event = iceoryx2_cal::event::SemaphoreShmCountingBitSet;
    type Monitoring = iceoryx2_cal::monitoring::recommended::Ipc;
    type Reactor = iceoryx2_cal::reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + std::fmt::Debug + Abandonable> =
        iceoryx2_cal::arc_sync_policy::single_threaded::SingleThreaded<T>;
    type BlackboardMgmt<KeyType: Send + Sync + std::fmt::Debug + ZeroCopySend + 'static> =
        iceoryx2_cal::dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = iceoryx2_cal::shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl iceoryx2::service::internal::ServiceInternal<SemaphoreIpc> for SemaphoreIpc {}

/// The hop's publish-subscribe service, with the QoS of the mesh's control topics
/// (`qolo_msg::CONTROL_QOS`: no history, the newest wins, one publisher), and, unless the hop
/// wakes through a futex word, its event service. Both ends open them with the same settings;
/// the first creates them.
fn hop_services<S: Service>(
    node: &Node<S>,
    hop: usize,
    event: bool,
) -> Result<(PubSub<S>, Option<Event<S>>), String> {
    let q = qolo_msg::CONTROL_QOS;
    let name = ServiceName::new(HOP_SERVICES[hop])
        .map_err(|e| ioerr(format!("service name {}", HOP_SERVICES[hop]), e))?;
    let pubsub = node
        .service_builder(&name)
        .publish_subscribe::<[u64]>()
        .history_size(q.history)
        .subscriber_max_buffer_size(q.subscriber_max_buffer)
        .max_publishers(q.max_publishers)
        .max_subscribers(q.max_subscribers)
        .max_nodes(q.max_nodes)
        .enable_safe_overflow(true)
        .subscriber_max_borrowed_samples(2)
        .open_or_create()
        .map_err(|e| ioerr(format!("service {}", HOP_SERVICES[hop]), e))?;
    if !event {
        return Ok((pubsub, None));
    }
    let event = node
        .service_builder(&name)
        .event()
        .max_notifiers(q.max_publishers)
        .max_listeners(q.max_subscribers)
        .max_nodes(q.max_nodes)
        .open_or_create()
        .map_err(|e| ioerr(format!("event service {}", HOP_SERVICES[hop]), e))?;
    Ok((pubsub, Some(event)))
}

/// The hop's wake-up word (qolo-mesh's), in the run's instance folder; whichever end comes
/// first makes it.
fn hop_word(instance: &str, hop: usize) -> Result<WakeWord, String> {
    let dir = qolo_mesh::instance::ensure_wake_dir(instance)?;
    let path = dir.join(HOP_SERVICES[hop].replace('/', "."));
    WakeWord::create(&path).map_err(|e| ioerr(format!("wake-up word {}", path.display()), e))
}

/// A node of the run's instance, with iceoryx2's own signal handling off (the parent stops us
/// with the stop message, or kills us).
pub fn iox_node<S: Service>(role: Role, instance: &str) -> Result<Node<S>, String> {
    let config = qolo_mesh::instance_config(instance).map_err(|e| e.to_string())?;
    let name = NodeName::new(role.name()).map_err(|e| ioerr("node name", e))?;
    NodeBuilder::new()
        .name(&name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<S>()
        .map_err(|e| ioerr(format!("node {} in {instance}", role.name()), e))
}

/// How an iceoryx2 stage sleeps until the previous one published.
enum InWake<S: Service> {
    /// `Listener::blocking_wait`.
    Blocking(Listener<S>),
    /// ppoll() on the listener's descriptor, then try_wait (how qolo-mesh woke before its
    /// futex words); the poll function is the `ipc` service's.
    Ppoll(Listener<S>, fn(&Listener<S>, Duration) -> bool),
    /// `Listener::timed_wait` (the semaphore event has no descriptor to poll).
    Timed(Listener<S>),
    /// A futex word beside the data, as qolo-mesh's `Sub::wait_until` sleeps.
    Futex(WakeWord),
}

/// A subscriber (buffer 4, as the services take theirs) and how it is woken.
pub struct IoxIn<S: Service> {
    subscriber: Subscriber<S, [u64], ()>,
    wake: InWake<S>,
}

/// How an iceoryx2 input of `transport` is woken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InKind {
    /// `Listener::blocking_wait`.
    Blocking,
    /// ppoll() on the descriptor (ipc only).
    Ppoll,
    /// `Listener::timed_wait`.
    Timed,
    /// The futex word.
    Futex,
}

impl<S: Service> IoxIn<S> {
    /// Opens the reading end of `hop`, woken as `kind` says (`ppoll`: the poll function, for
    /// [`InKind::Ppoll`]).
    pub fn open(
        node: &Node<S>,
        hop: usize,
        kind: InKind,
        instance: &str,
        ppoll: Option<fn(&Listener<S>, Duration) -> bool>,
    ) -> Result<IoxIn<S>, String> {
        let (pubsub, event) = hop_services(node, hop, kind != InKind::Futex)?;
        let subscriber = pubsub
            .subscriber_builder()
            .buffer_size(4)
            .create()
            .map_err(|e| ioerr("subscriber", e))?;
        let listener = || {
            event
                .as_ref()
                .ok_or("no event service")?
                .listener_builder()
                .create()
                .map_err(|e| ioerr("listener", e))
        };
        let wake = match kind {
            InKind::Blocking => InWake::Blocking(listener()?),
            InKind::Ppoll => InWake::Ppoll(listener()?, ppoll.ok_or("ppoll without a poll")?),
            InKind::Timed => InWake::Timed(listener()?),
            InKind::Futex => InWake::Futex(hop_word(instance, hop)?),
        };
        Ok(IoxIn { subscriber, wake })
    }
}

/// qolo-mesh's former `wait_readable`, verbatim in what it asks of the kernel.
pub fn wait_readable(listener: &Listener<ipc::Service>, timeout: Duration) -> bool {
    use nix::poll::{ppoll, PollFd, PollFlags};
    use nix::sys::time::TimeSpec;
    use std::os::fd::BorrowedFd;
    // SAFETY: the descriptor belongs to `listener`, borrowed for the whole call, so it stays
    // open; it is only polled, never closed.
    let fd = unsafe { BorrowedFd::borrow_raw(listener.file_descriptor().native_handle()) };
    let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
    matches!(ppoll(&mut fds, Some(TimeSpec::from_duration(timeout)), None), Ok(n) if n > 0)
}

impl<S: Service> Input for IoxIn<S> {
    fn wait(&mut self) -> Result<Wake, String> {
        let woken = match &self.wake {
            InWake::Blocking(l) => {
                l.blocking_wait(|_| {})
                    .map_err(|e| ioerr("blocking_wait", e))?;
                true
            }
            InWake::Ppoll(l, poll) => {
                // as qolo_mesh::Sub::wait was: ppoll, then collect the notifications
                let readable = poll(l, PPOLL_TIMEOUT);
                if readable {
                    let _ = l.try_wait(|_| {});
                }
                readable
            }
            InWake::Timed(l) => {
                let mut n = 0;
                l.timed_wait(|_| n += 1, PPOLL_TIMEOUT)
                    .map_err(|e| ioerr("timed_wait", e))?;
                n > 0
            }
            InWake::Futex(w) => {
                let sub = &self.subscriber;
                let deadline = now_ns() + PPOLL_TIMEOUT.as_nanos() as u64;
                w.wait_until(deadline, || sub.has_samples().unwrap_or(false))
            }
        };
        Ok(if woken { Wake::Woken } else { Wake::Timeout })
    }

    fn drain<F: FnMut(&[u64]) -> Result<(), String>>(&mut self, mut f: F) -> Result<usize, String> {
        let mut n = 0;
        while let Some(sample) = self.subscriber.receive().map_err(|e| ioerr("receive", e))? {
            // read in place in shared memory: no copy out
            f(sample.payload())?;
            n += 1;
        }
        Ok(n)
    }
}

/// How an iceoryx2 stage wakes the next.
enum OutWake<S: Service> {
    /// An event notifier.
    Notifier(Notifier<S>),
    /// The futex word.
    Futex(WakeWord),
}

/// A publisher of `[u64]` slices and how it wakes the next stage.
pub struct IoxOut<S: Service> {
    publisher: Publisher<S, [u64], ()>,
    wake: OutWake<S>,
}

impl<S: Service> IoxOut<S> {
    /// Opens the writing end of `hop`, for messages of `words` words; `futex`: wakes through
    /// the word instead of the event service.
    pub fn open(
        node: &Node<S>,
        hop: usize,
        words: usize,
        futex: bool,
        instance: &str,
    ) -> Result<IoxOut<S>, String> {
        let (pubsub, event) = hop_services(node, hop, !futex)?;
        let publisher = pubsub
            .publisher_builder()
            .initial_max_slice_len(words)
            .create()
            .map_err(|e| ioerr("publisher", e))?;
        let wake = match event {
            Some(event) => OutWake::Notifier(
                event
                    .notifier_builder()
                    .create()
                    .map_err(|e| ioerr("notifier", e))?,
            ),
            None => OutWake::Futex(hop_word(instance, hop)?),
        };
        Ok(IoxOut { publisher, wake })
    }
}

impl<S: Service> Output for IoxOut<S> {
    fn publish<F: FnMut(usize) -> u64>(&mut self, words: usize, fill: F) -> Result<bool, String> {
        // loaned from the shared segment and written there in place: zero-copy
        let sample = self
            .publisher
            .loan_slice_uninit(words)
            .map_err(|e| ioerr("loan", e))?
            .write_from_fn(fill);
        sample.send().map_err(|e| ioerr("send", e))?;
        match &self.wake {
            // notify() may say MissedDeadline although delivered (DESIGN.md 9): not an error
            OutWake::Notifier(n) => {
                let _ = n.notify();
            }
            OutWake::Futex(w) => {
                w.notify();
            }
        }
        Ok(true)
    }
}

// ---------------------------------------------------------------------------------------------
// Unix domain sockets

fn errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

/// A socket of a SOCK_SEQPACKET pair, read with a blocking recv() into a buffer of its own.
pub struct UdsIn {
    fd: OwnedFd,
    buf: Vec<u64>,
    pending: Option<usize>,
}

impl UdsIn {
    /// Takes the inherited descriptor `fd`.
    pub fn new(fd: i32) -> Result<UdsIn, String> {
        // SAFETY: fcntl(F_GETFD) only asks whether `fd` is open.
        if unsafe { libc::fcntl(fd, libc::F_GETFD) } < 0 {
            return Err(format!("descriptor {fd} is not open"));
        }
        Ok(UdsIn {
            // SAFETY: the parent passed this descriptor to us alone; nothing else owns it.
            fd: unsafe { OwnedFd::from_raw_fd(fd) },
            // the largest message is the torso's at 64 channels
            buf: vec![0; wire::torso_bytes(64) / 8 + 8],
            pending: None,
        })
    }
}

impl Input for UdsIn {
    fn wait(&mut self) -> Result<Wake, String> {
        loop {
            // SAFETY: recv writes at most buf's length in bytes into buf, which we own.
            let r = unsafe {
                libc::recv(
                    self.fd.as_raw_fd(),
                    self.buf.as_mut_ptr().cast(),
                    self.buf.len() * 8,
                    0,
                )
            };
            match r {
                0 => return Ok(Wake::Closed),
                r if r > 0 => {
                    let r = r as usize;
                    if !r.is_multiple_of(8) {
                        return Err(format!("a message of {r} bytes"));
                    }
                    self.pending = Some(r / 8);
                    return Ok(Wake::Woken);
                }
                _ if errno() == libc::EINTR => continue,
                _ => return Err(format!("recv: {}", std::io::Error::last_os_error())),
            }
        }
    }

    fn drain<F: FnMut(&[u64]) -> Result<(), String>>(&mut self, mut f: F) -> Result<usize, String> {
        match self.pending.take() {
            Some(n) => {
                f(&self.buf[..n])?;
                Ok(1)
            }
            None => Ok(0),
        }
    }
}

/// A socket of a SOCK_SEQPACKET pair, written with a non-blocking send() (a full peer loses
/// the message: a publisher never blocks, as in the mesh).
pub struct UdsOut {
    fd: OwnedFd,
    buf: Vec<u64>,
}

impl UdsOut {
    /// Takes the inherited descriptor `fd`, for messages of `words` words.
    pub fn new(fd: i32, words: usize) -> Result<UdsOut, String> {
        // SAFETY: fcntl(F_GETFD) only asks whether `fd` is open.
        if unsafe { libc::fcntl(fd, libc::F_GETFD) } < 0 {
            return Err(format!("descriptor {fd} is not open"));
        }
        Ok(UdsOut {
            // SAFETY: the parent passed this descriptor to us alone; nothing else owns it.
            fd: unsafe { OwnedFd::from_raw_fd(fd) },
            buf: vec![0; words],
        })
    }
}

impl Output for UdsOut {
    fn publish<F: FnMut(usize) -> u64>(
        &mut self,
        words: usize,
        mut fill: F,
    ) -> Result<bool, String> {
        if words > self.buf.len() {
            self.buf.resize(words, 0);
        }
        for (i, w) in self.buf[..words].iter_mut().enumerate() {
            *w = fill(i);
        }
        loop {
            // SAFETY: send reads `words * 8` bytes of buf, which holds at least that many.
            let r = unsafe {
                libc::send(
                    self.fd.as_raw_fd(),
                    self.buf.as_ptr().cast(),
                    words * 8,
                    libc::MSG_DONTWAIT | libc::MSG_NOSIGNAL,
                )
            };
            match r {
                r if r >= 0 => return Ok(true),
                _ if errno() == libc::EINTR => continue,
                _ if errno() == libc::EAGAIN => return Ok(false),
                _ => return Err(format!("send: {}", std::io::Error::last_os_error())),
            }
        }
    }
}

/// A connected SOCK_SEQPACKET pair, both ends close-on-exec (a child is given its end
/// explicitly).
pub fn seqpacket_pair() -> std::io::Result<(OwnedFd, OwnedFd)> {
    let mut fds = [-1; 2];
    // SAFETY: socketpair writes two descriptors into the array we pass.
    let r = unsafe {
        libc::socketpair(
            libc::AF_UNIX,
            libc::SOCK_SEQPACKET | libc::SOCK_CLOEXEC,
            0,
            fds.as_mut_ptr(),
        )
    };
    if r != 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: both descriptors were just created and are owned by nobody else.
    Ok(unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) })
}

// ---------------------------------------------------------------------------------------------
// the child's life

/// What the parent tells a child on its command line.
#[derive(Debug, Clone)]
pub struct ChildArgs {
    /// Which role.
    pub role: Role,
    /// Which transport.
    pub transport: Transport,
    /// Control rate [Hz].
    pub rate_hz: f64,
    /// Torso channels.
    pub channels: usize,
    /// iceoryx2 instance (prefix) of the run.
    pub instance: String,
    /// SCHED_FIFO priority to take (0: none).
    pub fifo_priority: i32,
    /// Inherited socket to read (uds).
    pub in_fd: Option<i32>,
    /// Inherited socket to write (uds).
    pub out_fd: Option<i32>,
}

/// Makes this process SCHED_FIFO at `priority` (as qolo-mesh's realtime.rs does).
fn set_fifo(priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: sched_setscheduler reads the sched_param we pass for the duration of the call;
    // pid 0 is this process.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Runs a child to its end; the exit status.
pub fn child_main(a: &ChildArgs) -> i32 {
    let tag = format!("qolo-bench-chain[{}]", a.role.name());
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let mut fifo = 0;
    if a.fifo_priority > 0 {
        match set_fifo(a.fifo_priority) {
            Ok(()) => fifo = a.fifo_priority,
            Err(e) => eprintln!(
                "{tag}: SCHED_FIFO priority {} refused ({e}): runs at normal priority",
                a.fifo_priority
            ),
        }
    }
    match run_child(a, fifo) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("{tag}: {e}");
            1
        }
    }
}

fn run_child(a: &ChildArgs, fifo: i32) -> Result<(), String> {
    let words = wire::words(a.channels);
    let out_words = a.role.output_hop().map(|h| words[h]).unwrap_or(0);
    match a.transport {
        Transport::Uds => {
            let inp = a.in_fd.map(UdsIn::new).transpose()?;
            let out = a.out_fd.map(|fd| UdsOut::new(fd, out_words)).transpose()?;
            play(a, inp, out, out_words, fifo)
        }
        Transport::Iceoryx2 | Transport::Iceoryx2Ppoll | Transport::Iceoryx2Futex => {
            let kind = match a.transport {
                Transport::Iceoryx2 => InKind::Blocking,
                Transport::Iceoryx2Ppoll => InKind::Ppoll,
                _ => InKind::Futex,
            };
            let poll: fn(&Listener<ipc::Service>, Duration) -> bool = wait_readable;
            iox_child::<ipc::Service>(a, out_words, fifo, kind, Some(poll))
        }
        Transport::Iceoryx2Semaphore => {
            iox_child::<SemaphoreIpc>(a, out_words, fifo, InKind::Timed, None)
        }
    }
}

/// An iceoryx2 child on service variant `S`, woken as `kind` says.
fn iox_child<S: Service>(
    a: &ChildArgs,
    out_words: usize,
    fifo: i32,
    kind: InKind,
    ppoll: Option<fn(&Listener<S>, Duration) -> bool>,
) -> Result<(), String> {
    let node = iox_node::<S>(a.role, &a.instance)?;
    let inp = a
        .role
        .input_hop()
        .map(|h| IoxIn::open(&node, h, kind, &a.instance, ppoll))
        .transpose()?;
    let out = a
        .role
        .output_hop()
        .map(|h| IoxOut::open(&node, h, out_words, kind == InKind::Futex, &a.instance))
        .transpose()?;
    // the ports go before the node
    play(a, inp, out, out_words, fifo)
}

fn say(line: &str, bytes: &[u8]) -> Result<(), String> {
    let mut out = std::io::stdout().lock();
    out.write_all(line.as_bytes())
        .and_then(|_| out.write_all(bytes))
        .and_then(|_| out.flush())
        .map_err(|e| format!("writing to the parent: {e}"))
}

/// Says ready, waits for the schedule, plays the role, hands back what it has.
fn play<I: Input, O: Output>(
    a: &ChildArgs,
    inp: Option<I>,
    out: Option<O>,
    out_words: usize,
    fifo: i32,
) -> Result<(), String> {
    say(&format!("ready {fifo}\n"), &[])?;
    let mut line = String::new();
    std::io::stdin()
        .lock()
        .read_line(&mut line)
        .map_err(|e| format!("reading the schedule: {e}"))?;
    let s = Schedule::parse(&line).ok_or_else(|| {
        if line.is_empty() {
            "the parent went before starting the run".to_string()
        } else {
            format!("bad schedule line {line:?}")
        }
    })?;
    let period_ns = (1e9 / a.rate_hz).round() as u64;
    let missing = |what: &str| format!("{} has no {what}", a.role.name());
    let (bytes, counts) = match a.role {
        Role::Source => {
            let mut out = out.ok_or_else(|| missing("output"))?;
            let (stamps, c) = source(&mut out, &s, period_ns, out_words)?;
            (wire::to_bytes(stamps), c)
        }
        Role::Relay1 | Role::Relay2 => {
            let mut inp = inp.ok_or_else(|| missing("input"))?;
            let mut out = out.ok_or_else(|| missing("output"))?;
            (Vec::new(), relay(&mut inp, &mut out, &s, out_words)?)
        }
        Role::Sink => {
            let mut inp = inp.ok_or_else(|| missing("input"))?;
            let (records, c) = sink(&mut inp, &s, period_ns)?;
            (wire::records_to_bytes(&records), c)
        }
    };
    say(&format!("done {} {}\n", bytes.len(), counts.line()), &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_round_trips_and_refuses_disorder() {
        let s = Schedule {
            t0: 1,
            warm_end: 2,
            measure_end: 3,
            stop: 4,
        };
        assert_eq!(Schedule::parse(&s.line()), Some(s));
        assert_eq!(Schedule::parse("start 1 3 2 4"), None);
        assert_eq!(Schedule::parse("start 1 2 3"), None);
    }

    #[test]
    fn roles_read_and_write_the_hops_in_chain_order() {
        let io: Vec<_> = Role::ALL
            .iter()
            .map(|r| (r.input_hop(), r.output_hop()))
            .collect();
        assert_eq!(
            io,
            [
                (None, Some(0)),
                (Some(0), Some(1)),
                (Some(1), Some(2)),
                (Some(2), None)
            ]
        );
    }

    #[test]
    fn uds_chain_in_one_process_carries_stamps_to_the_sink() {
        // source -> relay -> relay -> sink over real socket pairs, without processes
        let words = wire::words(10);
        let pairs: Vec<_> = (0..3).map(|_| seqpacket_pair().unwrap()).collect();
        // a duplicate the transports may own
        // SAFETY: dup only reads the descriptor number of a socket we hold.
        let fd = |f: &OwnedFd| unsafe { libc::dup(f.as_raw_fd()) };
        let mut out0 = UdsOut::new(fd(&pairs[0].0), words[0]).unwrap();
        let mut in1 = UdsIn::new(fd(&pairs[0].1)).unwrap();
        let mut out1 = UdsOut::new(fd(&pairs[1].0), words[1]).unwrap();
        let mut in2 = UdsIn::new(fd(&pairs[1].1)).unwrap();
        let mut out2 = UdsOut::new(fd(&pairs[2].0), words[2]).unwrap();
        let mut in3 = UdsIn::new(fd(&pairs[2].1)).unwrap();
        drop(pairs);
        let now = now_ns();
        let s = Schedule {
            t0: now,
            warm_end: now,
            measure_end: now,
            stop: now + 10_000_000,
        };
        let (stamps, c0) = source(&mut out0, &s, 1_000_000, words[0]).unwrap();
        drop(out0);
        let c1 = relay(&mut in1, &mut out1, &s, words[1]).unwrap();
        drop(out1);
        let c2 = relay(&mut in2, &mut out2, &s, words[2]).unwrap();
        drop(out2);
        let (records, c3) = sink(&mut in3, &s, 1_000_000).unwrap();
        // socket buffers hold ten small messages: nothing is lost
        assert_eq!(c0.messages as usize, stamps.len());
        assert_eq!((c1.messages, c2.messages), (c0.messages, c0.messages));
        assert_eq!(c3.messages, c0.messages);
        let origins: Vec<u64> = records.iter().map(|r| r.origin).collect();
        assert_eq!(origins, stamps);
        assert!(records
            .iter()
            .all(|r| r.origin <= r.relay1 && r.relay1 <= r.relay2 && r.relay2 <= r.received));
    }
}
