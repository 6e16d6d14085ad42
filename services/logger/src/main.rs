//! `qolo-logger`: records every topic to an MCAP file (JSON-encoded, readable by Foxglove and
//! the `mcap` tools). It is a subscriber like any other: publishers never wait for it, so a
//! slow disk can lose log samples (counted) but never delays a control cycle. Chunks are small,
//! so a killed logger loses at most the last ~64 KiB (`mcap recover` reads the rest).

use clap::Parser;
use mcap::records::MessageHeader;
use mcap::{WriteOptions, Writer};
use qolo_mesh::{load_or_exit, now_ns, CommonArgs, HeartbeatTx, LoopStats, Mesh, Sub, Tick};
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
#[command(version, about = "Qolo logger: records every topic to MCAP")]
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
    id: u16,
    seq: u32,
    /// Newest `seq` seen per publisher (`epoch`): a jump is a loss. Few publishers per topic.
    last_seq: Vec<(u64, u64)>,
}

type McapWriter = Writer<BufWriter<File>>;

/// Samples that never reached the file, written into it where they went missing.
#[derive(Serialize, JsonSchema)]
struct Loss {
    /// Topic whose samples are missing.
    topic: &'static str,
    /// Samples missing in this gap (the jump in the publisher's `seq`).
    lost: u64,
    /// Samples of this topic lost since the logger started.
    lost_total: u64,
    /// `seq` of the first sample after the gap.
    seq: u64,
}

/// What one drain of a topic did.
#[derive(Default)]
struct Drained {
    samples: usize,
    lost: u64,
}

/// Everything the logger does with one topic, whatever its type.
trait Record {
    /// Drains the topic into the file; returns what it drained, or the write error.
    /// `offset_ns` puts the messages' monotonic stamps on the wall clock.
    fn record(
        &mut self,
        w: &mut Option<McapWriter>,
        buf: &mut Vec<u8>,
        offset_ns: i64,
        loss: &mut LossChannel,
    ) -> Result<Drained, String>;
}

/// The channel that records losses.
struct LossChannel {
    id: u16,
    seq: u32,
}

impl<T: Recorded> Channel<T> {
    /// Lost samples before `h`, counted per publisher.
    fn gap(&mut self, h: &Header) -> u64 {
        let found = self.last_seq.iter_mut().find(|(e, _)| *e == h.epoch);
        match found {
            Some((_, last)) => {
                let lost = h.seq.saturating_sub(last.saturating_add(1));
                *last = h.seq;
                lost
            }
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
    fn record(
        &mut self,
        w: &mut Option<McapWriter>,
        buf: &mut Vec<u8>,
        offset_ns: i64,
        loss: &mut LossChannel,
    ) -> Result<Drained, String> {
        let mut out = Drained::default();
        let mut err = None;
        let mut msgs = Vec::new();
        self.sub.drain(|msg| msgs.push(*msg));
        for msg in msgs {
            out.samples += 1;
            let lost = self.gap(msg.header());
            out.lost += lost;
            let Some(writer) = w.as_mut() else { continue };
            if err.is_some() {
                continue;
            }
            let stamp = msg.header().stamp_ns.saturating_add_signed(offset_ns);
            if lost > 0 {
                buf.clear();
                let record = Loss {
                    topic: T::SERVICE,
                    lost,
                    lost_total: out.lost,
                    seq: msg.header().seq,
                };
                loss.seq = loss.seq.wrapping_add(1);
                let header = MessageHeader {
                    channel_id: loss.id,
                    sequence: loss.seq,
                    log_time: stamp,
                    publish_time: stamp,
                };
                if let Err(e) = serde_json::to_writer(&mut *buf, &record)
                    .map_err(|e| e.to_string())
                    .and_then(|()| {
                        writer
                            .write_to_known_channel(&header, buf)
                            .map_err(|e| e.to_string())
                    })
                {
                    err = Some(format!("writing a loss of {}: {e}", T::SERVICE));
                    continue;
                }
            }
            buf.clear();
            if let Err(e) = serde_json::to_writer(&mut *buf, &json::encode(&msg)) {
                err = Some(format!("encoding {}: {e}", T::SERVICE));
                continue;
            }
            self.seq = self.seq.wrapping_add(1);
            let header = MessageHeader {
                channel_id: self.id,
                sequence: self.seq,
                log_time: stamp,
                publish_time: stamp,
            };
            if let Err(e) = writer.write_to_known_channel(&header, buf) {
                err = Some(format!("writing {}: {e}", T::SERVICE));
            }
        }
        match err {
            Some(e) => Err(e),
            None => Ok(out),
        }
    }
}

/// The schema's name: the message type, as the contract names it.
fn schema_name<T: Recorded>() -> String {
    format!("qolo.{}", T::schema_name())
}

fn channel<T: Recorded>(
    mesh: &Mesh,
    w: &mut McapWriter,
) -> Result<Box<dyn Record>, Box<dyn std::error::Error>> {
    let schema = serde_json::to_vec(&json::schema::<T>())?;
    let schema = w.add_schema(&schema_name::<T>(), "jsonschema", &schema)?;
    let id = w.add_channel(
        schema,
        &format!("/{}", T::SERVICE),
        "json",
        &BTreeMap::new(),
    )?;
    Ok(Box::new(Channel::<T> {
        sub: mesh.subscriber::<T>(64, false)?,
        id,
        seq: 0,
        last_seq: Vec::new(),
    }))
}

fn run(cfg: &qolo_config::Config, cli: &Cli) -> Result<(), Box<dyn std::error::Error>> {
    let mesh = Mesh::join(node::LOGGER, &cli.common.instance, &cfg.mesh)?;
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    let mut stats = LoopStats::default();
    let mut tick = Tick::new(20_000_000);
    if !cfg.logger.enabled {
        tracing::info!("logger.enabled = false: not recording");
        while mesh.running() {
            tick.wait();
            heartbeat.maybe_send(now_ns(), 1, &mut stats);
        }
        return Ok(());
    }
    let path = cli.out.clone().unwrap_or_else(|| {
        PathBuf::from(&cfg.logger.dir).join(format!(
            "qolo-{}-{}.mcap",
            cli.common.instance,
            std::process::id()
        ))
    });
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    std::fs::create_dir_all(&dir).map_err(|e| format!("log dir {}: {e}", dir.display()))?;
    // A restarted logger never overwrites what the one before it recorded.
    let path = unused_path(&path);
    let file = File::create_new(&path).map_err(|e| format!("log file {}: {e}", path.display()))?;
    tracing::info!("recording to {}", path.display());
    // Chunks of 64 KiB: about 60 ms of the mesh, the most a crash can lose. Not compressed
    // yet: zstd here cost the logger 5 % of a core and raised the chain's p99 latency by
    // 0.6 ms on the 2-core CI machine (issue 13 has it, with the logger's priority below
    // the chain's).
    let mut w = WriteOptions::new()
        .compression(None)
        .chunk_size(Some(64 * 1024))
        .profile("qolo")
        .create(BufWriter::new(file))?;
    // Message times are the senders' own stamps (CLOCK_MONOTONIC), put on the wall clock by
    // one offset taken now and kept in the file: a viewer dates the run right, and a later
    // step of the wall clock bends nothing.
    let offset_ns = wall_offset_ns();
    w.write_metadata(&mcap::records::Metadata {
        name: "qolo".into(),
        metadata: run_metadata(cfg, cli, offset_ns),
    })?;
    let mut channels: Vec<Box<dyn Record>> = vec![
        channel::<TorsoSample>(&mesh, &mut w)?,
        channel::<Switches>(&mesh, &mut w)?,
        channel::<Intent>(&mesh, &mut w)?,
        channel::<DriveCommand>(&mesh, &mut w)?,
        channel::<SafetyStatus>(&mesh, &mut w)?,
        channel::<WheelState>(&mesh, &mut w)?,
        channel::<Heartbeat>(&mesh, &mut w)?,
        channel::<SimTruth>(&mesh, &mut w)?,
    ];
    let loss_schema = serde_json::to_vec(&schemars::schema_for!(Loss))?;
    let loss_schema = w.add_schema("qolo.Loss", "jsonschema", &loss_schema)?;
    let mut loss = LossChannel {
        id: w.add_channel(loss_schema, "/qolo/logger/loss", "json", &BTreeMap::new())?,
        seq: 0,
    };
    let mut writer = Some(w);
    let mut buf = Vec::with_capacity(4096);
    let mut next_disk_check = 0;
    let mut recorded: u64 = 0;
    tracing::info!(file = %path.display(), "recording");
    while mesh.running() {
        tick.wait();
        let now = now_ns();
        if now >= next_disk_check && writer.is_some() {
            next_disk_check = now + 1_000_000_000;
            if qolo_mesh::free_mb(&dir).is_some_and(|mb| mb < cfg.logger.min_free_mb) {
                tracing::error!(
                    "less than logger.min_free_mb = {} MB free in {}: recording stopped, control unaffected",
                    cfg.logger.min_free_mb,
                    dir.display()
                );
                if let Some(mut w) = writer.take() {
                    let _ = w.finish();
                }
            }
        }
        for c in channels.iter_mut() {
            match c.record(&mut writer, &mut buf, offset_ns, &mut loss) {
                Ok(d) => {
                    recorded += d.samples as u64;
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
                Err(e) => {
                    tracing::error!("{e}: recording stopped, control unaffected");
                    writer = None;
                }
            }
        }
        stats.deadline_misses = tick.misses();
        stats.cycle(now_ns().saturating_sub(now));
        heartbeat.maybe_send(now_ns(), if writer.is_some() { 1 } else { 2 }, &mut stats);
    }
    if let Some(mut w) = writer {
        w.finish()?;
    }
    tracing::info!(recorded, file = %path.display(), "logger stopped");
    Ok(())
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

/// `path` if nothing is there yet, else `stem.1.ext`, `stem.2.ext`, ... whichever is free.
fn unused_path(path: &Path) -> PathBuf {
    if !path.exists() {
        return path.to_path_buf();
    }
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "qolo".into());
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mcap".into());
    (1u32..)
        .map(|n| path.with_file_name(format!("{stem}.{n}.{ext}")))
        .find(|p| !p.exists())
        .unwrap_or_else(|| path.to_path_buf())
}
