//! The command key: made fresh by the launcher (`qolo up`, or on the device a unit that runs
//! once per boot), handed only to the processes that seal or check commands, the way systemd
//! hands credentials to a unit: a file named [`KEY_NAME`] in `$CREDENTIALS_DIRECTORY`.

use qolo_auth::{CommandKey, KEY_LEN, KEY_NAME};
use std::io::Read;
use std::path::{Path, PathBuf};

/// The environment variable that names the credentials folder (systemd's `LoadCredential=`).
pub const CREDENTIALS_ENV: &str = "CREDENTIALS_DIRECTORY";

/// Why the command key handed to this process could not be loaded. Each says what to do.
#[derive(Debug)]
pub enum LoadKeyError {
    /// `$CREDENTIALS_DIRECTORY` is not set: nobody handed us a key.
    NotHanded,
    /// The key file could not be read.
    Read {
        /// The key file.
        path: PathBuf,
        /// What reading it said.
        source: std::io::Error,
    },
    /// The key file holds no valid key.
    Invalid {
        /// The key file.
        path: PathBuf,
        /// What is wrong with its contents.
        source: qolo_auth::KeyError,
    },
}

impl std::fmt::Display for LoadKeyError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LoadKeyError::NotHanded => write!(
                f,
                "no command key: ${CREDENTIALS_ENV} is not set; `qolo up` hands it to safety, \
                 motor and sim, and on the device their units load it \
                 (LoadCredential={KEY_NAME}:...)"
            ),
            LoadKeyError::Read { path, source } => {
                write!(f, "command key {}: cannot read: {source}", path.display())
            }
            LoadKeyError::Invalid { path, source } => {
                write!(f, "command key {}: {source}", path.display())
            }
        }
    }
}

impl std::error::Error for LoadKeyError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            LoadKeyError::NotHanded => None,
            LoadKeyError::Read { source, .. } => Some(source),
            LoadKeyError::Invalid { source, .. } => Some(source),
        }
    }
}

impl From<LoadKeyError> for String {
    fn from(e: LoadKeyError) -> String {
        e.to_string()
    }
}

/// Reads the command key handed to this process. The error is one line saying what to do.
pub fn load_command_key() -> Result<CommandKey, LoadKeyError> {
    let dir = std::env::var_os(CREDENTIALS_ENV).ok_or(LoadKeyError::NotHanded)?;
    let path = PathBuf::from(dir).join(KEY_NAME);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(source) => return Err(LoadKeyError::Read { path, source }),
    };
    CommandKey::from_hex(&text).map_err(|source| LoadKeyError::Invalid { path, source })
}

/// A fresh random key from the kernel.
pub fn generate_command_key() -> Result<CommandKey, String> {
    let mut bytes = [0u8; KEY_LEN];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .map_err(|e| format!("/dev/urandom: {e}"))?;
    CommandKey::from_bytes(bytes).map_err(|e| format!("a fresh command key {e}"))
}

/// Writes `key` as the only file of credentials folder `dir`, readable by its owner alone
/// (folder 0700, file 0400), replacing what an earlier launch left. The folder is made anew
/// (never through a link, never one somebody else made first), so its mode is the one asked.
pub fn write_credentials(dir: &Path, key: &CommandKey) -> Result<(), String> {
    use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
    let what = |e: std::io::Error| format!("credentials {}: {e}", dir.display());
    match std::fs::symlink_metadata(dir) {
        // a link is removed, not followed; a folder of ours from an earlier launch too
        Ok(m) if m.file_type().is_symlink() || m.is_file() => {
            std::fs::remove_file(dir).map_err(what)?
        }
        Ok(_) => std::fs::remove_dir_all(dir).map_err(what)?,
        Err(_) => {}
    }
    // not recursive: it fails if somebody made it in between
    std::fs::DirBuilder::new()
        .mode(0o700)
        .create(dir)
        .map_err(what)?;
    let path = dir.join(KEY_NAME);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o400)
        .open(&path)
        .map_err(what)?;
    std::io::Write::write_all(&mut f, format!("{}\n", key.to_hex()).as_bytes()).map_err(what)
}

/// Removes the credentials folder when dropped: however a launcher leaves, the key goes.
pub struct CredentialsGuard(pub PathBuf);

impl Drop for CredentialsGuard {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
