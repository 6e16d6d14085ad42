//! `qolo-logger`: records the control path's topics, the heartbeats and the plant's truth to
//! MCAP (JSON with a JSON Schema per channel, readable by Foxglove and the `mcap` tools). It is
//! a subscriber like any other: publishers never wait for it, so a slow disk can lose log
//! samples (counted, and written into the file where they went missing) but never delays a
//! control cycle. Chunks are small, so a killed logger loses at most the last ~64 KiB. Files
//! rotate by size and age, the oldest are deleted past a total, and when no file can be
//! written the logger pauses, keeps draining, and resumes.

use clap::Parser;
use mcap::records::MessageHeader;
use mcap::write::NoSeek;
use mcap::{WriteOptions, Writer};
use qolo_mesh::{
    load_or_exit, now_ns, run_loop, CommonArgs, Cycle, HeartbeatTx, LoopStats, Mesh, NodeLoop, Sub,
    Tick,
};
use qolo_msg::json::{self, Recorded};
use qolo_msg::*;
use schemars::JsonSchema;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    version,
    about = "Qolo logger: records the control path, heartbeats and plant truth to MCAP"
)]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
    /// Output file (default: <logger.dir>/qolo-<instance>-<pid>.mcap).
    #[arg(long)]
    out: Option<PathBuf>,
    /// The scenario the sim plays, kept in the file's metadata.
    #[arg(long)]
    scenario: Option<String>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let cfg = load_or_exit(&cli.common, "qolo-logger");
    qolo_mesh::init_tracing(node::LOGGER);
    if cli.common.realtime {
        if let Err(e) = qolo_mesh::config::realtime(node::LOGGER, &cfg) {
            tracing::error!("{e}");
            return ExitCode::FAILURE;
        }
    }
    match run(&cfg, &cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e}");
            ExitCode::FAILURE
        }
    }
}

/// One recorded topic.
struct Channel<T: Topic> {
    sub: Sub<T>,
    /// Its channel in the current segment.
    id: u16,
    seq: u32,
    /// Newest `seq` seen per publisher (`epoch`): a jump is a loss. Few publishers per topic.
    last_seq: Vec<(u64, u64)>,
    /// Samples drained while no file was open (recording paused), since the last segment.
    unrecorded: u64,
    lost_total: u64,
}

/// Not seeking: a seeking writer asks the file for its position per message (a flush and an
/// lseek through the BufWriter, 800 system calls a second at 400 Hz); buffered, each 64 KiB
/// chunk is built in memory and written once.
type McapWriter = Writer<NoSeek<BufWriter<File>>>;

/// Samples that never reached the file, written into it where they went missing.
#[derive(Serialize, JsonSchema)]
struct Loss {
    /// Topic whose samples are missing.
    topic: &'static str,
    /// Samples missing here.
    lost: u64,
    /// Samples of this topic missing since the logger started.
    lost_total: u64,
    /// `seq` of the first sample after the gap (for "not recorded": after the newest one
    /// drained).
    seq: u64,
    /// Why: "seq gap" (the logger fell behind its subscription) or "not recorded" (no file
    /// could be written: disk full, directory gone).
    why: &'static str,
}

/// What one drain of a topic did.
#[derive(Default)]
struct Drained {
    samples: usize,
    lost: u64,
    /// Bytes written to the file.
    bytes: u64,
}

/// The file being written: one segment of the recording.
struct Segment {
    writer: McapWriter,
    path: PathBuf,
    /// The open file itself, to notice when `path` no longer names it.
    file: File,
    opened_ns: u64,
    bytes: u64,
    loss_id: u16,
    loss_seq: u32,
}

impl Segment {
    fn write_loss(&mut self, loss: &Loss, stamp: u64, buf: &mut Vec<u8>) -> Result<(), String> {
        buf.clear();
        serde_json::to_writer(&mut *buf, loss).map_err(|e| e.to_string())?;
        self.loss_seq = self.loss_seq.wrapping_add(1);
        let header = MessageHeader {
            channel_id: self.loss_id,
            sequence: self.loss_seq,
            log_time: stamp,
            publish_time: stamp,
        };
        self.writer
            .write_to_known_channel(&header, buf)
            .map_err(|e| format!("writing a loss of {}: {e}", loss.topic))?;
        self.bytes += buf.len() as u64 + 31;
        Ok(())
    }
}

/// Everything the logger does with one topic, whatever its type.
trait Record {
    /// Adds the topic's schema and channel to a new segment.
    fn register(&mut self, w: &mut McapWriter) -> Result<(), String>;
    /// Drains the topic into the segment (or, with none, counts what was not recorded);
    /// returns what it drained, or the write error. `offset_ns` puts the messages'
    /// monotonic stamps on the wall clock.
    fn record(
        &mut self,
        seg: Option<&mut Segment>,
        buf: &mut Vec<u8>,
        offset_ns: i64,
    ) -> Result<Drained, String>;
    /// Writes, first thing in a new segment, what was drained without a file since the last
    /// one (at `stamp` [ns, wall clock]).
    fn write_unrecorded(
        &mut self,
        seg: &mut Segment,
        buf: &mut Vec<u8>,
        stamp: u64,
    ) -> Result<(), String>;
}

impl<T: Recorded> Channel<T> {
    /// A sample drained with no file to write it to.
    fn not_recorded(&mut self) {
        self.unrecorded += 1;
        self.lost_total += 1;
    }

    /// Lost samples before `h`, counted per publisher.
    fn gap(&mut self, h: &Header) -> u64 {
        let found = self.last_seq.iter_mut().find(|(e, _)| *e == h.epoch);
        match found {
            // only forward: a repeated or older sample (a replay) is no loss and moves nothing
            Some((_, last)) if h.seq > *last => {
                let lost = h.seq.saturating_sub(last.saturating_add(1));
                *last = h.seq;
                lost
            }
            Some(_) => 0,
            None => {
                if self.last_seq.len() >= 32 {
                    self.last_seq.remove(0);
                }
                self.last_seq.push((h.epoch, h.seq));
                0
            }
        }
    }
}

impl<T: Recorded> Record for Channel<T> {
    fn write_unrecorded(
        &mut self,
        seg: &mut Segment,
        buf: &mut Vec<u8>,
        stamp: u64,
    ) -> Result<(), String> {
        if self.unrecorded == 0 {
            return Ok(());
        }
        let loss = Loss {
            topic: T::SERVICE,
            lost: self.unrecorded,
            lost_total: self.lost_total,
            seq: self.last_seq.last().map_or(0, |(_, s)| s.saturating_add(1)),
            why: "not recorded",
        };
        seg.write_loss(&loss, stamp, buf)?;
        self.unrecorded = 0;
        Ok(())
    }

    fn register(&mut self, w: &mut McapWriter) -> Result<(), String> {
        let schema = serde_json::to_vec(&json::schema::<T>()).map_err(|e| e.to_string())?;
        let schema = w
            .add_schema(&format!("qolo.{}", T::schema_name()), "jsonschema", &schema)
            .map_err(|e| format!("schema of {}: {e}", T::SERVICE))?;
        self.id = w
            .add_channel(
                schema,
                &format!("/{}", T::SERVICE),
                "json",
                &BTreeMap::new(),
            )
            .map_err(|e| format!("channel of {}: {e}", T::SERVICE))?;
        self.seq = 0;
        Ok(())
    }

    fn record(
        &mut self,
        mut seg: Option<&mut Segment>,
        buf: &mut Vec<u8>,
        offset_ns: i64,
    ) -> Result<Drained, String> {
        let mut out = Drained::default();
        let mut msgs = Vec::new();
        self.sub.drain(|msg| msgs.push(*msg));
        let mut failed = None;
        for msg in msgs {
            out.samples += 1;
            let lost = self.gap(msg.header());
            out.lost += lost;
            self.lost_total += lost;
            match seg.as_deref_mut().filter(|_| failed.is_none()) {
                None => self.not_recorded(),
                Some(seg) => match self.write(seg, &msg, lost, buf, offset_ns) {
                    Ok(n) => out.bytes += n,
                    Err(e) => {
                        // this sample and the rest of the drain wait for the next segment
                        self.not_recorded();
                        failed = Some(e);
                    }
                },
            }
        }
        match failed {
            Some(e) => Err(e),
            None => Ok(out),
        }
    }
}

impl<T: Recorded> Channel<T> {
    /// Writes one sample, after what went missing before it; returns the bytes written.
    fn write(
        &mut self,
        seg: &mut Segment,
        msg: &T,
        lost: u64,
        buf: &mut Vec<u8>,
        offset_ns: i64,
    ) -> Result<u64, String> {
        let stamp = msg.header().stamp_ns.saturating_add_signed(offset_ns);
        if lost > 0 {
            let loss = Loss {
                topic: T::SERVICE,
                lost,
                lost_total: self.lost_total,
                seq: msg.header().seq,
                why: "seq gap",
            };
            seg.write_loss(&loss, stamp, buf)?;
        }
        buf.clear();
        serde_json::to_writer(&mut *buf, &json::encode(msg))
            .map_err(|e| format!("encoding {}: {e}", T::SERVICE))?;
        self.seq = self.seq.wrapping_add(1);
        let header = MessageHeader {
            channel_id: self.id,
            sequence: self.seq,
            log_time: stamp,
            publish_time: stamp,
        };
        seg.writer
            .write_to_known_channel(&header, buf)
            .map_err(|e| format!("writing {}: {e}", T::SERVICE))?;
        // the message record's own fields: opcode, length, header
        let n = buf.len() as u64 + 31;
        seg.bytes += n;
        Ok(n)
    }
}

fn channel<T: Recorded>(mesh: &Mesh) -> Result<Box<dyn Record>, Box<dyn std::error::Error>> {
    Ok(Box::new(Channel::<T> {
        sub: mesh.subscriber::<T>(qolo_msg::RECORDER_BUFFER, false)?,
        id: 0,
        seq: 0,
        last_seq: Vec::new(),
        unrecorded: 0,
        lost_total: 0,
    }))
}

/// A channel for every topic of the contract's recorded list (`qolo_msg::visit_recorded`).
fn channels(mesh: &Mesh) -> Result<Vec<Box<dyn Record>>, Box<dyn std::error::Error>> {
    struct Open<'a>(&'a Mesh, Vec<Box<dyn Record>>);
    impl RecordedVisitor for Open<'_> {
        type Error = Box<dyn std::error::Error>;
        fn visit<T: Recorded>(&mut self) -> Result<(), Self::Error> {
            self.1.push(channel::<T>(self.0)?);
            Ok(())
        }
    }
    let mut open = Open(mesh, Vec::new());
    visit_recorded(&mut open)?;
    Ok(open.1)
}

/// Opens the next segment at the first free name from `base`, with the run's metadata and
/// every channel.
fn open_segment(
    base: &Path,
    next: &mut u32,
    metadata: &BTreeMap<String, String>,
    channels: &mut [Box<dyn Record>],
) -> Result<Segment, String> {
    let mut k = *next;
    while segment_path(base, k).exists() {
        k += 1;
    }
    let path = segment_path(base, k);
    let file = File::create_new(&path).map_err(|e| format!("log file {}: {e}", path.display()))?;
    let same_file = file
        .try_clone()
        .map_err(|e| format!("log file {}: {e}", path.display()))?;
    // a name is used up only once its file exists
    *next = k + 1;
    // Chunks of 64 KiB: about 60 ms of the mesh, the most a crash can lose. Not compressed
    // yet: zstd here cost the logger 5 % of a core and raised the chain's p99 latency by
    // 0.6 ms on the 2-core CI machine.
    let mut w = WriteOptions::new()
        .compression(None)
        .chunk_size(Some(64 * 1024))
        .profile("qolo")
        .disable_seeking(true)
        .create(NoSeek::new(BufWriter::new(file)))
        .map_err(|e| format!("log file {}: {e}", path.display()))?;
    let err = |e: mcap::McapError| format!("log file {}: {e}", path.display());
    w.write_metadata(&mcap::records::Metadata {
        name: "qolo".into(),
        metadata: metadata.clone(),
    })
    .map_err(err)?;
    for c in channels.iter_mut() {
        c.register(&mut w)?;
    }
    let loss_schema =
        serde_json::to_vec(&schemars::schema_for!(Loss)).map_err(|e| e.to_string())?;
    let loss_schema = w
        .add_schema("qolo.Loss", "jsonschema", &loss_schema)
        .map_err(err)?;
    let loss_id = w
        .add_channel(loss_schema, "/qolo/logger/loss", "json", &BTreeMap::new())
        .map_err(err)?;
    Ok(Segment {
        writer: w,
        path,
        file: same_file,
        opened_ns: now_ns(),
        bytes: 0,
        loss_id,
        loss_seq: 0,
    })
}

/// Stops writing: the segment is closed if it can be (a footer makes it whole), and the
/// pause is said once.
fn pause(seg: &mut Option<Segment>, paused: &mut Option<(u64, String)>, why: String) {
    if let Some(s) = seg.take() {
        let _ = close_segment(s);
    }
    if paused.is_none() {
        tracing::error!("recording paused: {why}; control unaffected, retrying every second");
        *paused = Some((now_ns(), why));
    }
}

/// Closes a segment with its summary and footer (so that every reader reads it whole).
/// Flushed and synced: "closed" means on the disk, and only then may retention delete older
/// files on its strength.
fn close_segment(seg: Segment) -> Result<PathBuf, String> {
    let Segment {
        mut writer, path, ..
    } = seg;
    let err = |e: &dyn std::fmt::Display| format!("closing {}: {e}", path.display());
    writer.finish().map_err(|e| err(&e))?;
    let file = writer
        .into_inner()
        .into_inner()
        .into_inner()
        .map_err(|e| err(&e.error().to_string()))?;
    file.sync_all().map_err(|e| err(&e))?;
    Ok(path)
}

/// Why the open segment can no longer be trusted to reach the disk, if it cannot: its name
/// no longer names it (the directory was removed or renamed), or its file system cannot say
/// how much room is left.
fn segment_lost(seg: &Segment, dir: &Path) -> Option<String> {
    use std::os::unix::fs::MetadataExt;
    let here = std::fs::metadata(&seg.path).ok();
    let open = seg.file.metadata().ok();
    let same =
        matches!((&here, &open), (Some(a), Some(b)) if a.dev() == b.dev() && a.ino() == b.ino());
    if !same {
        return Some(format!(
            "{} is gone (its directory was removed, renamed or replaced)",
            seg.path.display()
        ));
    }
    if qolo_mesh::free_mb(dir).is_none() {
        return Some(format!("cannot read the free space of {}", dir.display()));
    }
    None
}

/// Index of the segment `name` of the recording at `base` (`stem.mcap` 0, `stem.N.mcap` N).
fn segment_index(base: &Path, name: &str) -> Option<u32> {
    let stem = base.file_stem()?.to_string_lossy().into_owned();
    let ext = base
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mcap".into());
    if name == format!("{stem}.{ext}") {
        return Some(0);
    }
    name.strip_prefix(&format!("{stem}."))?
        .strip_suffix(&format!(".{ext}"))?
        .parse()
        .ok()
}

/// The directory of `base` ("." for a bare file name).
fn dir_of(base: &Path) -> &Path {
    base.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// The recording's files beside `base`: (path, index, size, modified), oldest first.
fn segments(base: &Path) -> Vec<(PathBuf, u32, u64, std::time::SystemTime)> {
    let mut out: Vec<_> = std::fs::read_dir(dir_of(base))
        .map(|d| {
            d.filter_map(|e| e.ok())
                .filter_map(|e| {
                    let k = segment_index(base, &e.file_name().to_string_lossy())?;
                    let m = e.metadata().ok()?;
                    Some((e.path(), k, m.len(), m.modified().ok()?))
                })
                .collect()
        })
        .unwrap_or_default();
    out.sort_by_key(|(_, k, _, t)| (*t, *k));
    out
}

/// Deletes the oldest finished segments while the recording takes more than `keep_mb`
/// (0: keep everything); never `current`. With the segment being written, the recording can
/// take up to `keep_mb + rotate_mb`.
fn prune(base: &Path, keep_mb: u64, current: &Path) {
    if keep_mb == 0 {
        return;
    }
    let files = segments(base);
    let mut total: u64 = files.iter().map(|(_, _, n, _)| n).sum();
    for (path, _, n, _) in files {
        if total <= keep_mb.saturating_mul(1_000_000) || path == current {
            continue;
        }
        match std::fs::remove_file(&path) {
            Ok(()) => {
                total = total.saturating_sub(n);
                tracing::info!(
                    "removed {} ({} MB): the recording keeps logger.keep_mb = {keep_mb} MB",
                    path.display(),
                    n / 1_000_000
                );
            }
            Err(e) => tracing::warn!("cannot remove {}: {e}", path.display()),
        }
    }
}

fn run(cfg: &qolo_config::Config, cli: &Cli) -> Result<(), Box<dyn std::error::Error>> {
    let mesh = Mesh::join(node::LOGGER, &cli.common.instance, &cfg.mesh)?;
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    let tick = Tick::new(20_000_000);
    if !cfg.logger.enabled {
        tracing::info!("logger.enabled = false: not recording");
        let mut idle = NotRecording(tick);
        let Ok(()) = run_loop(&mut idle, &mut heartbeat, &|| mesh.running());
        return Ok(());
    }
    let base = cli.out.clone().unwrap_or_else(|| {
        PathBuf::from(&cfg.logger.dir).join(format!(
            "qolo-{}-{}.mcap",
            cli.common.instance,
            std::process::id()
        ))
    });
    // Message times are the senders' own stamps (CLOCK_MONOTONIC), put on the wall clock by
    // one offset taken now and kept in every segment: a viewer dates the run right, and a
    // later step of the wall clock bends nothing.
    let offset_ns = wall_offset_ns();
    let mut node = Logger {
        tick,
        channels: channels(&mesh)?,
        dir: dir_of(&base).to_path_buf(),
        next_index: first_free_index(&base),
        base,
        metadata: run_metadata(cfg, cli, offset_ns),
        offset_ns,
        cfg: cfg.logger.clone(),
        seg: None,
        paused: None,
        next_try: 0,
        next_disk_check: 0,
        buf: Vec::with_capacity(4096),
        recorded: 0,
        close_error: None,
    };
    let Ok(()) = run_loop(&mut node, &mut heartbeat, &|| mesh.running());
    node.close_error.map_or(Ok(()), |e| Err(e.into()))
}

/// `logger.enabled = false`: a heartbeat and nothing else.
struct NotRecording(Tick);

impl NodeLoop for NotRecording {
    type Error = std::convert::Infallible;
    fn wait(&mut self, _: &dyn Fn() -> bool) {
        self.0.wait();
    }
    fn cycle(&mut self, _: u64, _: &mut LoopStats) -> Result<Cycle, Self::Error> {
        Ok(Cycle::Ran)
    }
    fn exit(&mut self, _: Option<&Self::Error>) {}
}

/// The recorder. Recording never stops it: without a file (no directory, a full disk, a
/// write error) it keeps draining its subscriptions, counts what it could not record, says so
/// once, and tries again every second. The control path never waits for any of it.
struct Logger {
    tick: Tick,
    channels: Vec<Box<dyn Record>>,
    base: PathBuf,
    dir: PathBuf,
    next_index: u32,
    metadata: BTreeMap<String, String>,
    /// Wall clock minus CLOCK_MONOTONIC at start [ns].
    offset_ns: i64,
    cfg: qolo_config::LoggerConfig,
    seg: Option<Segment>,
    /// Since when, and why, nothing is recorded.
    paused: Option<(u64, String)>,
    next_try: u64,
    next_disk_check: u64,
    buf: Vec<u8>,
    recorded: u64,
    /// The last segment could not be closed at the exit.
    close_error: Option<String>,
}

impl NodeLoop for Logger {
    type Error = std::convert::Infallible;

    fn wait(&mut self, _: &dyn Fn() -> bool) {
        self.tick.wait();
    }

    fn cycle(&mut self, now: u64, stats: &mut LoopStats) -> Result<Cycle, Self::Error> {
        if now >= self.next_disk_check {
            self.next_disk_check = now + 1_000_000_000;
            self.check_disk();
        }
        if self.seg.is_none() && now >= self.next_try {
            self.next_try = now + 1_000_000_000;
            self.open(now);
        }
        for c in self.channels.iter_mut() {
            match c.record(self.seg.as_mut(), &mut self.buf, self.offset_ns) {
                Ok(d) => {
                    self.recorded += d.samples as u64;
                    if d.lost > 0 {
                        if stats.lost_samples == 0 {
                            tracing::warn!(
                                "samples lost before they reached the file (the logger fell \
                                 behind): each gap is in the file on /qolo/logger/loss"
                            );
                        }
                        stats.lost_samples += d.lost;
                    }
                }
                Err(e) => pause(&mut self.seg, &mut self.paused, e),
            }
        }
        self.rotate();
        stats.deadline_misses = self.tick.misses();
        Ok(Cycle::Ran)
    }

    fn state(&self) -> NodeState {
        NodeState::running_if(self.seg.is_some())
    }

    fn exit(&mut self, _: Option<&Self::Error>) {
        if let Some(s) = self.seg.take() {
            match close_segment(s) {
                Ok(done) => {
                    tracing::info!(recorded = self.recorded, file = %done.display(), "logger stopped")
                }
                Err(e) => self.close_error = Some(e),
            }
        }
    }
}

impl Logger {
    /// Pauses when the segment's file is gone or the disk is short of room.
    fn check_disk(&mut self) {
        if let Some(why) = self.seg.as_ref().and_then(|s| segment_lost(s, &self.dir)) {
            pause(&mut self.seg, &mut self.paused, why);
        }
        let min_free_mb = self.cfg.min_free_mb;
        if let Some(mb) = qolo_mesh::free_mb(&self.dir).filter(|mb| *mb < min_free_mb) {
            if self.seg.is_some() {
                let why = format!(
                    "{mb} MB free in {}, under logger.min_free_mb = {min_free_mb}",
                    self.dir.display(),
                );
                pause(&mut self.seg, &mut self.paused, why);
            }
        }
    }

    /// Opens (or reopens) a segment, starting with what was not recorded meanwhile.
    fn open(&mut self, now: u64) {
        // resume with some room above the limit, not to pause again a second later
        let min_free_mb = self.cfg.min_free_mb;
        let resume_mb = min_free_mb + (min_free_mb / 10).max(50);
        let room = qolo_mesh::free_mb(&self.dir).is_none_or(|mb| mb >= resume_mb);
        let opened = std::fs::create_dir_all(&self.dir)
            .map_err(|e| format!("log dir {}: {e}", self.dir.display()))
            .and_then(|()| {
                if room {
                    open_segment(
                        &self.base,
                        &mut self.next_index,
                        &self.metadata,
                        &mut self.channels,
                    )
                } else {
                    Err(format!(
                        "under {resume_mb} MB free (logger.min_free_mb = {min_free_mb} and a margin)",
                    ))
                }
            });
        let opened = opened.and_then(|mut s| {
            let stamp = now_ns().saturating_add_signed(self.offset_ns);
            for c in self.channels.iter_mut() {
                c.write_unrecorded(&mut s, &mut self.buf, stamp)?;
            }
            Ok(s)
        });
        match opened {
            Ok(s) => {
                match self.paused.take() {
                    Some((since, _)) => tracing::warn!(
                        "recording resumed in {} after {:.1} s; what was not recorded meanwhile is in the file on /qolo/logger/loss",
                        s.path.display(),
                        now.saturating_sub(since) as f64 / 1e9
                    ),
                    None => tracing::info!("recording to {}", s.path.display()),
                }
                self.seg = Some(s);
            }
            Err(e) => pause(&mut self.seg, &mut self.paused, e),
        }
    }

    /// Rotation by size and age, then retention.
    fn rotate(&mut self) {
        let Some(s) = self.seg.as_ref() else {
            return;
        };
        let rotate_bytes = self.cfg.rotate_mb.saturating_mul(1_000_000);
        let rotate_ns = (self.cfg.rotate_s * 1e9) as u64;
        if s.bytes < rotate_bytes && now_ns().saturating_sub(s.opened_ns) < rotate_ns {
            return;
        }
        if let Some(s) = self.seg.take() {
            match close_segment(s) {
                Ok(done) => {
                    tracing::info!("closed {} (logger.rotate_mb / rotate_s)", done.display());
                    prune(&self.base, self.cfg.keep_mb, &done);
                }
                Err(e) => pause(&mut self.seg, &mut self.paused, e),
            }
        }
        self.next_try = 0; // the next segment at once
    }
}

/// Wall clock minus CLOCK_MONOTONIC now [ns].
fn wall_offset_ns() -> i64 {
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
        .unwrap_or(0);
    wall.saturating_sub(i64::try_from(now_ns()).unwrap_or(i64::MAX))
}

/// What a reader needs to know of the run: the clock offset, the build, the host, the
/// instance, and the config as the file said it.
fn run_metadata(cfg: &qolo_config::Config, cli: &Cli, offset_ns: i64) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("wall_clock_offset_ns".into(), offset_ns.to_string());
    m.insert(
        "clock".into(),
        "log_time = sender's CLOCK_MONOTONIC stamp + wall_clock_offset_ns".into(),
    );
    m.insert("build_version".into(), env!("CARGO_PKG_VERSION").into());
    m.insert(
        "host".into(),
        std::fs::read_to_string("/etc/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_default(),
    );
    m.insert("instance".into(), cli.common.instance.clone());
    let file = cli.common.config.clone().or_else(|| {
        let p = PathBuf::from(qolo_mesh::config::SYSTEM_CONFIG);
        p.exists().then_some(p)
    });
    m.insert(
        "config_file".into(),
        file.as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "(built-in defaults)".into()),
    );
    m.insert(
        "config".into(),
        file.and_then(|p| std::fs::read_to_string(p).ok())
            .unwrap_or_default(),
    );
    m.insert("rate_hz".into(), cfg.mesh.rate_hz.to_string());
    if let Some(s) = &cli.scenario {
        m.insert("scenario".into(), s.clone());
    }
    m
}

/// The name of segment `k` of the recording at `base`: `stem.ext`, then `stem.k.ext`.
fn segment_path(base: &Path, k: u32) -> PathBuf {
    if k == 0 {
        return base.to_path_buf();
    }
    let stem = base
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "qolo".into());
    let ext = base
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mcap".into());
    base.with_file_name(format!("{stem}.{k}.{ext}"))
}

/// Index of the next segment: past every segment already there, so that names grow with
/// time (a restarted logger never overwrites, and never fills a hole retention left).
fn first_free_index(base: &Path) -> u32 {
    segments(base)
        .iter()
        .map(|(_, k, _, _)| k.saturating_add(1))
        .max()
        .unwrap_or(0)
}
