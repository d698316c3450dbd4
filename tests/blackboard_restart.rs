//! The daemon is killed with SIGKILL mid-run and restarted; a writer and a reader agent carry on without being
//! restarted. After a clean shutdown nothing of the test's domain is left in /dev/shm.

use std::time::Duration;

use harness::{json_line, TestDomain};

#[test]
fn clients_survive_a_daemon_sigkill_and_restart() {
    let td = TestDomain::new("restart");
    let mut daemon = td.start_daemon();
    td.bb(&["put", "kept", "42"]).ok();

    let run = td.counter_run("counter", 6, 5);
    let (writer_pid, reader_pid) = (run.writer.pid(), run.reader.pid());

    std::thread::sleep(Duration::from_millis(1500));
    daemon.kill_hard();
    std::thread::sleep(Duration::from_millis(200));
    let mut daemon = td.spawn_piped("blackboardd", &[]);

    let (w, r) = run.finish();
    assert_eq!(w["pid"].as_u64(), Some(writer_pid as u64));
    assert_eq!(r["pid"].as_u64(), Some(reader_pid as u64));
    // The outage (kill, 200 ms, restart, reconnect) must stay under a second for the writer.
    let gap = w["longest_gap_ms"].as_f64().unwrap();
    assert!(gap < 1000.0, "writer reconnected after {gap} ms");

    // Entries valid at the crash survive it (the table is held by the live clients).
    assert_eq!(td.bb(&["get", "kept"]).ok().stdout.trim(), "42");

    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
}

#[test]
fn entries_survive_a_daemon_crash_with_no_client_alive() {
    let td = TestDomain::new("snapshot");
    let mut daemon = td.start_daemon();
    td.bb(&["put", "kept", "7", "--priority", "2"]).ok();
    td.bb(&["put", "brief", "1", "--validity", "0.3"]).ok();
    std::thread::sleep(Duration::from_millis(600));
    daemon.kill_hard();
    let mut daemon = td.start_daemon();
    assert_eq!(td.bb(&["get", "kept"]).ok().stdout.trim(), "7");
    assert_eq!(
        td.bb(&["get", "brief", "--default", "x"])
            .ok()
            .stdout
            .trim(),
        "x"
    );
    // The restored entry keeps its priority.
    assert_eq!(td.bb(&["put", "kept", "8"]).code, Some(3));
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
}

#[test]
fn nothing_is_left_in_dev_shm_after_shutdown() {
    let td = TestDomain::new("leftover");
    let mut daemon = td.start_daemon();
    td.bb(&["put", "x", "1"]).ok();
    let mut writer = td.spawn_piped(
        "bbprobe",
        &["bench-write", "--kind", "frame", "--count", "20"],
    );
    assert_eq!(writer.finish(Duration::from_secs(20)).0, Some(0));
    assert!(
        !td.shm_files().is_empty(),
        "a running domain has shared memory"
    );
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
    td.assert_nothing_left();
    assert!(!td.domain().root().join("nodes").exists());
}

#[test]
fn an_agent_started_before_the_daemon_waits_for_it() {
    let td = TestDomain::new("early");
    let mut writer = td.spawn_piped(
        "bbprobe",
        &[
            "writer",
            "--key",
            "early",
            "--interval-ms",
            "20",
            "--duration",
            "1",
        ],
    );
    std::thread::sleep(Duration::from_millis(700));
    assert!(writer.alive());
    let mut daemon = td.start_daemon();
    let (code, out) = writer.finish(Duration::from_secs(20));
    assert_eq!(code, Some(0));
    assert_eq!(json_line(out.trim())["failed"].as_u64(), Some(0));
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
}
