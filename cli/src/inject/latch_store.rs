//! `plant_at_latch_store`: a folder where the supervisor writes its latch store.

use std::path::{Path, PathBuf};

/// Where the folder goes: the store itself (`store_path = "store"`), else its temporary file.
pub(crate) fn plant_path(store: &Path, store_path: Option<&str>) -> PathBuf {
    if store_path == Some("store") {
        store.to_path_buf()
    } else {
        store.with_extension("tmp")
    }
}

/// Plants a folder with a file in it at `at` (an attack on a path the supervisor writes): a
/// file already there is replaced by it, so the store's own path can be taken too.
pub(crate) fn plant_folder(at: &Path) -> std::io::Result<()> {
    if std::fs::symlink_metadata(at).is_ok_and(|m| !m.is_dir()) {
        std::fs::remove_file(at)?;
    }
    std::fs::create_dir_all(at)?;
    std::fs::write(
        at.join("planted"),
        "by qolo up's plant_at_latch_store fault\n",
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_store_or_its_temporary_file() {
        let store = Path::new("/run/qolo/x/latched_faults.json");
        assert_eq!(plant_path(store, Some("store")), store);
        let tmp = Path::new("/run/qolo/x/latched_faults.tmp");
        assert_eq!(plant_path(store, None), tmp);
        assert_eq!(plant_path(store, Some("tmp")), tmp);
    }

    #[test]
    fn a_folder_is_planted_over_nothing_and_over_a_file() {
        let dir = super::super::scratch("plant");
        let at = dir.join("store.json");
        plant_folder(&at).unwrap();
        assert!(at.is_dir());
        assert!(at.join("planted").is_file());
        // again over itself: still a folder, no error
        plant_folder(&at).unwrap();
        assert!(at.join("planted").is_file());
        // over a file: the file is replaced
        let file = dir.join("other.json");
        std::fs::write(&file, "{}").unwrap();
        plant_folder(&file).unwrap();
        assert!(file.is_dir());
        assert!(file.join("planted").is_file());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
