//! One file of the recording: a segment, its name, its opening, closing and retention.

use crate::channel::Record;
use mcap::records::MessageHeader;
use mcap::write::NoSeek;
use mcap::{WriteOptions, Writer};
use qolo_mesh::now_ns;
use schemars::JsonSchema;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Not seeking: a seeking writer asks the file for its position per message (a flush and an
/// lseek through the BufWriter, 800 system calls a second at 400 Hz); buffered, each 64 KiB
/// chunk is built in memory and written once.
pub(crate) type McapWriter = Writer<NoSeek<BufWriter<File>>>;

/// Samples that never reached the file, written into it where they went missing.
#[derive(Serialize, JsonSchema)]
pub(crate) struct Loss {
    /// Topic whose samples are missing.
    pub(crate) topic: &'static str,
    /// Samples missing here.
    pub(crate) lost: u64,
    /// Samples of this topic missing since the logger started.
    pub(crate) lost_total: u64,
    /// `seq` of the first sample after the gap (for "not recorded": after the newest one
    /// drained).
    pub(crate) seq: u64,
    /// Why: "seq gap" (the logger fell behind its subscription) or "not recorded" (no file
    /// could be written: disk full, directory gone).
    pub(crate) why: &'static str,
}

/// The file being written: one segment of the recording.
pub(crate) struct Segment {
    pub(crate) writer: McapWriter,
    pub(crate) path: PathBuf,
    /// The open file itself, to notice when `path` no longer names it.
    pub(crate) file: File,
    pub(crate) opened_ns: u64,
    pub(crate) bytes: u64,
    pub(crate) loss_id: u16,
    pub(crate) loss_seq: u32,
}

impl Segment {
    pub(crate) fn write_loss(
        &mut self,
        loss: &Loss,
        stamp: u64,
        buf: &mut Vec<u8>,
    ) -> Result<(), String> {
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

/// Opens the next segment at the first free name from `base`, with the run's metadata and
/// every channel.
pub(crate) fn open_segment(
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
pub(crate) fn pause(seg: &mut Option<Segment>, paused: &mut Option<(u64, String)>, why: String) {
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
pub(crate) fn close_segment(seg: Segment) -> Result<PathBuf, String> {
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
pub(crate) fn segment_lost(seg: &Segment, dir: &Path) -> Option<String> {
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
pub(crate) fn segment_index(base: &Path, name: &str) -> Option<u32> {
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
pub(crate) fn dir_of(base: &Path) -> &Path {
    base.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// The recording's files beside `base`: (path, index, size, modified), oldest first.
pub(crate) fn segments(base: &Path) -> Vec<(PathBuf, u32, u64, std::time::SystemTime)> {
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
pub(crate) fn prune(base: &Path, keep_mb: u64, current: &Path) {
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

/// The name of segment `k` of the recording at `base`: `stem.ext`, then `stem.k.ext`.
pub(crate) fn segment_path(base: &Path, k: u32) -> PathBuf {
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
pub(crate) fn first_free_index(base: &Path) -> u32 {
    segments(base)
        .iter()
        .map(|(_, k, _, _)| k.saturating_add(1))
        .max()
        .unwrap_or(0)
}
