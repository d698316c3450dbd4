//! Issue 18, the blackboard's rows: bad priorities and validities, domains whose names start alike, a full table,
//! frame headers from shared memory, writes acknowledged just before a daemon SIGKILL, `bb get` of a payload.
//! Each test runs the real binaries in its own domain.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use harness::TestDomain;
use shared::{clock, FrameHeader, Value};

const STOP: Duration = Duration::from_secs(5);

/// Row 2: a NaN priority is refused where it enters (CLI, client library), so the key stays writable; and a
/// snapshot with one bad entry restores the others.
#[test]
fn a_nan_priority_is_refused_and_a_bad_snapshot_entry_costs_only_itself() {
    let td = TestDomain::new("nanprio");
    let mut daemon = td.start_daemon();

    let probe = td.run(
        "bbprobe",
        &["hammer", "--key", "k", "--priority", "nan", "--count", "1"],
    );
    assert_eq!(probe.code, Some(2), "bbprobe must refuse it: {probe:?}");
    assert!(probe.stderr.contains("not a finite number"), "{probe:?}");

    {
        let client = td.client("nan-writer");
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            match client.with(None, bad).write("k", 1i64) {
                Ok(o) => panic!("priority {bad} accepted: {o:?}"),
                Err(e) => assert!(e.to_string().contains("finite"), "{e}"),
            }
        }
    }
    let put = td.bb(&["put", "k", "2"]);
    assert_eq!(put.code, Some(0), "the key stays writable: {put:?}");
    td.bb(&["put", "kept", "7"]).ok();
    assert_eq!(daemon.terminate(STOP), Some(0));

    // A snapshot whose second entry has the null a NaN priority is written as, and a third that is not an entry.
    let boot_id = std::fs::read_to_string("/proc/sys/kernel/random/boot_id").unwrap();
    let seven = Value::Int(7).encode().unwrap();
    let entry = |slot: usize, key: &str, priority: serde_json::Value| {
        serde_json::json!({
            "slot": slot, "key": key, "kind": Value::Int(7).kind() as u8,
            "value": seven.as_bytes(), "seq": 1, "written_ns": clock::now_ns(), "expires_ns": 0,
            "priority": priority, "writer_name": "test", "writer_pid": 1,
        })
    };
    let file = serde_json::json!({
        "boot_id": boot_id.trim(),
        "entries": [entry(0, "kept", 1.0.into()), entry(1, "bad", serde_json::Value::Null), 3],
    });
    std::fs::write(td.domain().root().join("table.snapshot"), file.to_string()).unwrap();
    let mut daemon = td.start_daemon();
    assert_eq!(td.bb(&["get", "kept"]).ok().stdout.trim(), "7");
    assert_eq!(
        td.bb(&["get", "bad", "--default", "lost"])
            .ok()
            .stdout
            .trim(),
        "lost"
    );
    assert_eq!(daemon.terminate(STOP), Some(0));
}

/// Row 3: a validity too short to represent is already expired, never forever; a negative or NaN one is refused.
#[test]
fn a_validity_too_short_to_represent_is_expired_not_forever() {
    let td = TestDomain::new("tinyvalid");
    let mut daemon = td.start_daemon();
    td.bb(&["put", "brief", "1", "--validity", "1e-12"]).ok();
    let got = td.bb(&["get", "brief", "--default", "expired"]).ok();
    assert_eq!(got.stdout.trim(), "expired", "{got:?}");
    {
        let client = td.client("validity-writer");
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let e = client.with(Some(bad), 1.0).write("v", 1i64);
            assert!(e.is_err(), "validity {bad} accepted: {e:?}");
        }
        assert!(client.with(Some(0.0), 1.0).write("zero", 1i64).is_ok());
        assert_eq!(client.read("zero").unwrap(), None, "validity 0 is expired");
        assert_eq!(client.read("v").unwrap(), None, "nothing was stored");
    }
    assert_eq!(daemon.terminate(STOP), Some(0));
}

/// Row 1: stopping the daemon of `x` leaves the files of a live `x_y` alone.
#[test]
fn stopping_a_domain_leaves_a_domain_whose_name_it_starts_alone() {
    let x = TestDomain::new("prefix");
    let x_y = x.extended("_y");
    let mut daemon_xy = x_y.start_daemon();
    x_y.bb(&["put", "k", "1"]).ok();
    // The daemon releases what the exited `bb` held at its next housekeeping round.
    std::thread::sleep(Duration::from_millis(500));
    let mut before = x_y.shm_files();
    before.sort();
    assert!(!before.is_empty());

    let mut daemon_x = x.start_daemon();
    x.bb(&["put", "k", "2"]).ok();
    assert_eq!(daemon_x.terminate(STOP), Some(0));
    let mut after = x_y.shm_files();
    after.sort();
    assert_eq!(after, before, "x_y lost files when x stopped");
    assert!(x.shm_files().is_empty(), "x left {:?}", x.shm_files());
    assert_eq!(x_y.bb(&["--wait", "1", "get", "k"]).ok().stdout.trim(), "1");
    assert_eq!(daemon_xy.terminate(STOP), Some(0));
    assert!(x_y.shm_files().is_empty(), "left {:?}", x_y.shm_files());
}

/// Row 5: a full table keeps room for the system keys, reuses the slots of invalidated and expired undeclared
/// keys, and its error says what helps.
#[test]
fn a_full_table_reclaims_invalid_keys_and_keeps_the_system_keys() {
    let td = TestDomain::new("fulltable");
    let mut daemon = td.start_daemon();
    let client = td.client("filler");
    let mut written = 0;
    let full = loop {
        match client.write(&format!("k{written}"), 1i64) {
            Ok(o) => assert!(o.accepted()),
            Err(e) => break e.to_string(),
        }
        written += 1;
        assert!(written <= shared::MAX_ENTRIES, "never full");
    };
    assert!(
        full.contains("full") && full.contains("invalidate") && !full.contains("restart"),
        "{full}"
    );
    // Every system key still has its slot.
    td.bb(&["put", "name", "cup"]).ok();
    td.bb(&["put", "speaking", "true"]).ok();

    // An invalidated key gives its slot to the next new key.
    assert!(client.write("new-one", 1i64).is_err());
    assert!(client.invalidate("k0").unwrap().accepted());
    assert!(client.write("new-one", 1i64).unwrap().accepted());
    assert!(client.write("new-two", 1i64).is_err());

    // So does an expired one.
    assert!(client.invalidate("k1").unwrap().accepted());
    assert!(client
        .with(Some(0.1), 1.0)
        .write("short", 1i64)
        .unwrap()
        .accepted());
    std::thread::sleep(Duration::from_millis(200));
    assert!(client.write("new-two", 1i64).unwrap().accepted());
    assert_eq!(client.read("new-two").unwrap(), Some(Value::Int(1)));
    assert_eq!(client.read("short").unwrap(), None);
    assert!(client.entry("short").is_none(), "its slot went to new-two");
    drop(client);

    // After a restart from the snapshot, the same holds.
    daemon.kill_hard();
    let mut daemon = td.start_daemon();
    let client = td.client("after-restart");
    assert!(client.invalidate("k2").unwrap().accepted());
    assert!(client.write("new-three", 1i64).unwrap().accepted());
    drop(client);
    td.bb(&["put", "text", "hello"]).ok();
    assert_eq!(daemon.terminate(STOP), Some(0));
}

/// Row 12: `bb get camera` while frames are being written shows the current frame.
#[test]
fn bb_get_shows_the_current_frame_while_a_camera_writes() {
    let td = TestDomain::new("getframe");
    let mut daemon = td.start_daemon();
    let mut camera = td.spawn_piped(
        "bbprobe",
        &[
            "bench-write",
            "--kind",
            "frame",
            "--key",
            "camera",
            "--count",
            "400",
            "--pause-us",
            "30000",
        ],
    );
    std::thread::sleep(Duration::from_millis(500));
    for _ in 0..3 {
        let got = td.bb(&["get", "camera"]).ok().no_panic();
        assert!(
            got.stdout.starts_with("frame 640x480 rgb, 921600 bytes"),
            "{got:?}"
        );
    }
    camera.kill_hard();
    assert_eq!(daemon.terminate(STOP), Some(0));
}

/// Row 7: a frame header whose width × height overflows is reported as inconsistent, and no reader panics.
#[test]
fn a_frame_header_with_an_overflowing_size_is_reported_not_trusted() {
    let td = TestDomain::new("hugeframe");
    let mut daemon = td.start_daemon();
    let stop = Arc::new(AtomicBool::new(false));
    let writer = {
        let stop = stop.clone();
        let domain = td.domain().clone();
        std::thread::spawn(move || {
            let space = blackboard::Space::builder("liar")
                .domain(domain)
                .wait_for_daemon(Some(Duration::from_secs(10)))
                .open()
                .unwrap();
            let mut w = space.payload_writer::<shared::Frame>("camera").unwrap();
            let options = blackboard::WriteOptions {
                validity: Some(1.0),
                priority: 1.0,
            };
            while !stop.load(Ordering::Relaxed) {
                w.write_with(12, options, |h, px| {
                    *h = FrameHeader::rgb(u32::MAX, u32::MAX, 1, clock::now_ns());
                    px.fill(7);
                })
                .unwrap();
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };
    std::thread::sleep(Duration::from_millis(300));
    let got = td.bb(&["get", "camera"]).ok().no_panic();
    assert!(got.stdout.contains("inconsistent header"), "{got:?}");
    stop.store(true, Ordering::Relaxed);
    writer.join().unwrap();
    let header = FrameHeader::rgb(u32::MAX, u32::MAX, 1, 0);
    assert_eq!(header.byte_len(), usize::MAX, "no overflow");
    assert_eq!(daemon.terminate(STOP), Some(0));
}

/// Row 10: a small value acknowledged shortly before a daemon SIGKILL, with no client alive to hold the table,
/// is in the snapshot the next daemon restores. Several rounds, since the kill may land anywhere in the
/// daemon's snapshot pace.
#[test]
fn a_write_acknowledged_just_before_a_daemon_sigkill_survives_it() {
    let td = TestDomain::new("durable");
    let mut daemon = td.start_daemon();
    for round in 10..16 {
        let value = round.to_string();
        td.bb(&["put", "a", &value]).ok();
        // The documented bound (blackboard::daemon::SNAPSHOT_PACE plus one file write) with room for a loaded CI
        // machine; far less than the 200 ms a daemon once waited.
        std::thread::sleep(Duration::from_millis(80));
        daemon.kill_hard();
        daemon = td.start_daemon();
        let got = td.bb(&["get", "a"]).ok();
        assert_eq!(got.stdout.trim(), value, "round {round}: {got:?}");
    }
    assert_eq!(daemon.terminate(STOP), Some(0));
}
