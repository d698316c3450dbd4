//! A client that gives up waiting for the daemon leaves nothing of the domain behind: its iceoryx2 node made
//! files (the node counter in /dev/shm, the node's records) that only the last process of a domain removes,
//! and a client that never connected is the last one too.

use std::time::Duration;

use blackboard::{Error, Space};
use shared::Domain;

/// The domain's files in /dev/shm and in this user's iceoryx2 folders.
fn files_of(domain: &Domain) -> Vec<String> {
    let root = shared::domain::ipc_root();
    let dirs = [
        "/dev/shm".into(),
        root.clone(),
        root.join("services"),
        root.join("nodes"),
    ];
    dirs.iter()
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flat_map(|entries| entries.flatten())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|name| domain.owns_file(name))
        .collect()
}

/// Removes what the test left, passed or failed.
struct Cleanup(Domain);

impl Drop for Cleanup {
    fn drop(&mut self) {
        blackboard::ipc::remove_leftovers_if_unused(&self.0);
    }
}

#[test]
fn a_client_that_finds_no_daemon_leaves_nothing_behind() {
    let domain = Domain::new(&format!("t{}-nodaemon", std::process::id())).unwrap();
    let _cleanup = Cleanup(domain.clone());
    assert_eq!(files_of(&domain), Vec::<String>::new(), "a fresh domain");
    let opened = Space::builder("alone")
        .domain(domain.clone())
        .wait_for_daemon(Some(Duration::from_millis(100)))
        .open();
    assert!(
        matches!(opened, Err(Error::DaemonUnavailable { .. })),
        "no daemon: {:?}",
        opened.err()
    );
    assert_eq!(files_of(&domain), Vec::<String>::new(), "left behind");
}
