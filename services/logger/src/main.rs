//! `qolo-logger`: records the control path's topics, the heartbeats and the plant's truth to
//! MCAP (JSON with a JSON Schema per channel, readable by Foxglove and the `mcap` tools). It is
//! a subscriber like any other: publishers never wait for it, so a slow disk can lose log
//! samples (counted, and written into the file where they went missing) but never delays a
//! control cycle. Chunks are small, so a killed logger loses at most the last ~64 KiB. Files
//! rotate by size and age, the oldest are deleted past a total, and when no file can be
//! written the logger pauses, keeps draining, and resumes.

mod channel;
mod segment;

use channel::{channels, Record};
use clap::Parser;
use qolo_mesh::{
    load_or_exit, now_ns, run_loop, CommonArgs, Cycle, HeartbeatTx, LoopStats, Mesh, NodeLoop, Tick,
};
use qolo_msg::*;
use segment::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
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
