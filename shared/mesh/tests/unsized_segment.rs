//! iceoryx2 0.10 waits for ever on a shared-memory segment its creator never sized (a process
//! killed between creating and sizing it); `UnsizedSweeper` ends the wait. Run against
//! iceoryx2's own storage layer, not a model of it.

use iceoryx2_bb_container::semantic_string::SemanticString;
use iceoryx2_bb_posix::access_mode::AccessMode;
use iceoryx2_bb_system_types::file_name::FileName;
use iceoryx2_cal::dynamic_storage::posix_shared_memory::{Builder, Configuration};
use iceoryx2_cal::dynamic_storage::{DynamicStorageBuilder, DynamicStorageOpenError};
use iceoryx2_cal::named_concept::{NamedConceptBuilder, NamedConceptConfiguration};
use std::os::unix::fs::OpenOptionsExt;
use std::sync::mpsc;
use std::time::Duration;

#[test]
fn an_unsized_segment_hangs_its_opener_until_the_sweeper_removes_it() {
    let instance = format!("sweep{}", std::process::id());
    let prefix = FileName::new(format!("iox2_{instance}_").as_bytes()).unwrap();
    let config = Configuration::<u64>::default().prefix(&prefix);
    let name = FileName::new(b"halfmade").unwrap();
    let file = config.path_for(&name).file_name();
    let path = format!("/dev/shm/{file}");
    // what a creator killed right after shm_open(O_CREAT) leaves: readable, size zero
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&path)
        .unwrap();
    // a sized segment of the instance, and an empty one of another instance: not touched
    let sized = format!("/dev/shm/iox2_{instance}_sized.dyn");
    std::fs::write(&sized, [0u8; 64]).unwrap();
    let other = format!("/dev/shm/iox2_other{}_empty.dyn", std::process::id());
    std::fs::write(&other, []).unwrap();

    let (tx, rx) = mpsc::channel();
    let opener_config = config.clone();
    std::thread::spawn(move || {
        let name = FileName::new(b"halfmade").unwrap();
        let r = Builder::<u64>::new(&name)
            .config(&opener_config)
            .timeout(Duration::from_millis(100))
            .open(AccessMode::ReadWrite)
            .map(|_| ());
        let _ = tx.send(r);
    });
    // the defect: the opener's own 100 ms timeout does not apply, it is still waiting
    assert!(
        rx.recv_timeout(Duration::from_millis(1500)).is_err(),
        "iceoryx2 no longer waits on an unsized segment: the sweeper may be unneeded"
    );
    // first seen now: too young to be a dead creator's, kept; seen empty 500 ms later: removed
    let mut sweeper = qolo_mesh::UnsizedSweeper::default();
    assert!(sweeper
        .sweep(&instance, Duration::from_millis(500))
        .is_empty());
    std::thread::sleep(Duration::from_millis(600));
    let removed = sweeper.sweep(&instance, Duration::from_millis(500));
    assert_eq!(removed, vec![file.to_string()]);
    // the opener goes on, told the segment does not exist
    let r = rx
        .recv_timeout(Duration::from_secs(5))
        .expect("opener still hangs");
    assert!(
        matches!(r, Err(DynamicStorageOpenError::DoesNotExist)),
        "{r:?}"
    );
    assert!(std::path::Path::new(&sized).exists());
    assert!(std::path::Path::new(&other).exists());
    let _ = std::fs::remove_file(&sized);
    let _ = std::fs::remove_file(&other);
}
