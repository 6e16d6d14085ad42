//! The instance's private folder, `/dev/shm/qolo_<instance>.d`: what only the instance's own
//! user and group may write (0770, made by its owner, checked by everyone who writes in it).
//! It holds the supervisor's latch store, the control topics' wake-up words (`wake/`, see
//! `crate::wake`) and, for `qolo up`, the credentials folder. Top-level
//! `/dev/shm` is writable by every local user, so nothing the control path relies on lives
//! there directly: a path planted there beforehand (a file, a folder, a link) must never
//! decide whether a latch is kept.
//!
//! tmpfs: the folder outlives every process and launcher, but not a reboot.

use std::io::Write;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// The instance's private folder.
pub fn instance_dir(instance: &str) -> PathBuf {
    PathBuf::from(format!("/dev/shm/qolo_{instance}.d"))
}

/// Where the supervisor keeps its latches and whether it was engaged
/// (`qolo_safety::store::Record`).
pub fn latch_file(instance: &str) -> PathBuf {
    instance_dir(instance).join("latch")
}

/// Where `qolo up` hands the command key to the processes that seal or check commands.
pub fn credentials_dir(instance: &str) -> PathBuf {
    instance_dir(instance).join("credentials")
}

/// The folder of the topics' wake-up words (made by the instance's owner).
pub fn wake_dir(instance: &str) -> PathBuf {
    instance_dir(instance).join("wake")
}

/// The wake-up word of the topic `service` (`qolo/sensors/torso` is `wake/qolo.sensors.torso`).
pub fn wake_file(instance: &str, service: &str) -> PathBuf {
    wake_dir(instance).join(service.replace('/', "."))
}

/// Makes the folder of the wake-up words if it is missing (0770, in the instance's checked
/// private folder), and checks it as that one.
pub fn ensure_wake_dir(instance: &str) -> Result<PathBuf, String> {
    ensure_instance_dir(instance)?;
    let dir = wake_dir(instance);
    match std::fs::DirBuilder::new().mode(0o770).create(&dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(format!("making {}: {e}", dir.display())),
    }
    check_private(&dir)?;
    // the group's too, whatever the umask (the words are written by every process)
    let _ = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o770));
    Ok(dir)
}

/// Removes the wake-up words, once no process of the instance runs (a launcher's end); true if
/// they were there. On the device they stay: a restarted owner keeps the files its processes map.
pub fn remove_wake_words(instance: &str) -> bool {
    remove_path(&wake_dir(instance))
}

/// Where earlier versions kept the key and the latches, directly in `/dev/shm`: removed with
/// the rest of an instance.
fn legacy_paths(instance: &str) -> [PathBuf; 3] {
    [
        PathBuf::from(format!("/dev/shm/qolo_{instance}.credentials")),
        PathBuf::from(format!("/dev/shm/qolo_{instance}_latched_faults")),
        PathBuf::from(format!("/dev/shm/qolo_{instance}_latched_faults.tmp")),
    ]
}

/// Makes the instance's folder if it is missing (0770), and checks it: a real folder (not a
/// link), ours (this user's), and closed to everyone else. A folder somebody else made, or one
/// others may write, is refused with what to do: what it holds could have been planted.
pub fn ensure_instance_dir(instance: &str) -> Result<PathBuf, String> {
    let dir = instance_dir(instance);
    // not recursive: /dev/shm is there, and a folder made in between is checked below
    match std::fs::DirBuilder::new().mode(0o770).create(&dir) {
        Ok(()) => {
            // the umask may have taken the group's bits: the group (the device's units) needs them
            let _ = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o770));
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(format!("instance folder {}: {e}", dir.display())),
    }
    check_private(&dir)?;
    Ok(dir)
}

/// The checks of [`ensure_instance_dir`] on an existing folder.
pub fn check_private(dir: &Path) -> Result<(), String> {
    let meta = std::fs::symlink_metadata(dir)
        .map_err(|e| format!("instance folder {}: {e}", dir.display()))?;
    let me = nix::unistd::geteuid().as_raw();
    let why = if meta.file_type().is_symlink() {
        Some("is a link, not a folder".to_string())
    } else if !meta.is_dir() {
        Some("is not a folder".to_string())
    } else if meta.uid() != me {
        Some(format!(
            "belongs to uid {}, not to this user ({me})",
            meta.uid()
        ))
    } else if meta.mode() & 0o007 != 0 {
        Some(format!(
            "is open to other users (mode {:o})",
            meta.mode() & 0o777
        ))
    } else {
        None
    };
    match why {
        None => Ok(()),
        Some(why) => Err(format!(
            "instance folder {} {why}: what it holds could have been planted by someone else; \
             remove it (as root if need be) and start again",
            dir.display()
        )),
    }
}

/// Replaces `path` (in a private folder) with `bytes`, atomically and durably: a temporary
/// file beside it (`<name>.tmp`, whatever was left there removed first: a file, or an empty
/// folder), written, synced, renamed over `path`, and the folder synced. A crash at any point
/// leaves either the old contents or the new. Nothing is followed through a link.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .ok_or_else(|| std::io::Error::other("a file without a folder"))?;
    let tmp = path.with_extension("tmp");
    match std::fs::symlink_metadata(&tmp) {
        Ok(m) if m.is_dir() => std::fs::remove_dir(&tmp).map_err(|e| {
            std::io::Error::new(
                e.kind(),
                format!("{} is a folder that cannot be removed: {e}", tmp.display()),
            )
        })?,
        Ok(_) => std::fs::remove_file(&tmp)?,
        Err(_) => {}
    }
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .custom_flags(nix::libc::O_NOFOLLOW)
        .mode(0o660)
        .open(&tmp)?;
    f.write_all(bytes)?;
    f.sync_all()?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        std::io::Error::new(e.kind(), format!("replacing {}: {e}", path.display()))
    })?;
    std::fs::File::open(dir)?.sync_all()
}

/// Reads a file of a private folder: `Ok(None)` if it does not exist; an error if it exists
/// but is not a plain file we can read (a folder or a link planted there is not "empty").
pub fn read_private(path: &Path) -> std::io::Result<Option<String>> {
    match std::fs::symlink_metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e),
        Ok(m) if !m.is_file() => {
            return Err(std::io::Error::other(format!(
                "{} is not a plain file",
                path.display()
            )))
        }
        Ok(_) => {}
    }
    // bounded: the store is a few bytes, and a huge file planted there must not stall us
    let mut text = String::new();
    std::io::Read::read_to_string(
        &mut std::io::Read::take(
            std::fs::OpenOptions::new()
                .read(true)
                .custom_flags(nix::libc::O_NOFOLLOW)
                .open(path)?,
            4096,
        ),
        &mut text,
    )?;
    Ok(Some(text))
}

/// Removes the instance's credentials (the key), wherever a version of `qolo up` kept them.
/// Returns how many were there.
pub fn remove_credentials(instance: &str) -> usize {
    let [legacy_key, ..] = legacy_paths(instance);
    [credentials_dir(instance), legacy_key]
        .iter()
        .filter(|p| remove_path(p))
        .count()
}

/// Removes `p` whatever it is (a folder with what is in it, a file, a link; a link is never
/// followed). True if something was there and is gone.
fn remove_path(p: &Path) -> bool {
    match std::fs::symlink_metadata(p) {
        Ok(m) if m.is_dir() => std::fs::remove_dir_all(p).is_ok(),
        Ok(_) => std::fs::remove_file(p).is_ok(),
        Err(_) => false,
    }
}

/// Removes what is left of an instance's private files but the latch store: the credentials,
/// the wake-up words, the legacy paths, a temporary file of a write that was cut off, and the
/// folder itself if nothing else is in it. With `latches`, the latch store goes too (a fresh
/// device). Returns how many paths were removed.
pub fn remove_private(instance: &str, latches: bool) -> usize {
    let [_, legacy_latch, legacy_tmp] = legacy_paths(instance);
    let store = latch_file(instance);
    let mut paths = vec![
        legacy_latch,
        legacy_tmp,
        store.with_extension("tmp"),
        wake_dir(instance),
    ];
    if latches {
        paths.push(store);
    }
    let mut n = remove_credentials(instance) + paths.iter().filter(|p| remove_path(p)).count();
    // only if empty: the latch store stays unless asked
    if std::fs::remove_dir(instance_dir(instance)).is_ok() {
        n += 1;
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("qolo-inst-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o770)).unwrap();
        d
    }

    #[test]
    fn a_write_replaces_the_file_whole_whatever_was_left_at_the_temporary_path() {
        let d = scratch("write");
        let path = d.join("latch");
        write_atomic(&path, b"one\n").unwrap();
        // a leftover file, then an empty folder planted at the temporary path
        std::fs::write(path.with_extension("tmp"), "garbage").unwrap();
        write_atomic(&path, b"two\n").unwrap();
        std::fs::create_dir(path.with_extension("tmp")).unwrap();
        write_atomic(&path, b"three\n").unwrap();
        assert_eq!(read_private(&path).unwrap().as_deref(), Some("three\n"));
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode & 0o007, 0, "{mode:o}");
        // a folder with something in it cannot be removed: the write fails, the old stays
        std::fs::create_dir(path.with_extension("tmp")).unwrap();
        std::fs::write(path.with_extension("tmp").join("x"), "").unwrap();
        assert!(write_atomic(&path, b"four\n").is_err());
        assert_eq!(read_private(&path).unwrap().as_deref(), Some("three\n"));
        // a link at the temporary path is removed, not followed
        std::fs::remove_dir_all(path.with_extension("tmp")).unwrap();
        let target = d.join("elsewhere");
        std::fs::write(&target, "keep").unwrap();
        std::os::unix::fs::symlink(&target, path.with_extension("tmp")).unwrap();
        write_atomic(&path, b"five\n").unwrap();
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "keep");
        assert_eq!(read_private(&path).unwrap().as_deref(), Some("five\n"));
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_store_that_is_a_folder_or_a_link_is_an_error_not_empty() {
        let d = scratch("read");
        assert_eq!(read_private(&d.join("none")).unwrap(), None);
        std::fs::create_dir(d.join("dir")).unwrap();
        assert!(read_private(&d.join("dir")).is_err());
        std::fs::write(d.join("real"), "x").unwrap();
        std::os::unix::fs::symlink(d.join("real"), d.join("link")).unwrap();
        assert!(read_private(&d.join("link")).is_err());
        // a folder at the file's own path: the write fails, it never succeeds silently
        assert!(write_atomic(&d.join("dir"), b"x").is_err());
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_folder_open_to_others_or_a_link_is_refused() {
        let d = scratch("check");
        check_private(&d).unwrap();
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = check_private(&d).unwrap_err();
        assert!(e.contains("open to other users (mode 777)"), "{e}");
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o770)).unwrap();
        let link = d.with_extension("link");
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink(&d, &link).unwrap();
        let e = check_private(&link).unwrap_err();
        assert!(e.contains("is a link"), "{e}");
        std::fs::remove_file(&link).unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }
}
