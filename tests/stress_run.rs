//! `stress run` end to end with the real binaries: a 2-second run of 2 publishers and 1 subscriber whose JSON has
//! every field and which leaves nothing behind; 4 publishers on one key at different priorities; runs interrupted
//! with SIGINT (Ctrl-C) in either phase that leave nothing behind either; the bad inputs it refuses before
//! starting anything; and a domain that already holds a blackboard, which it leaves alone.

use std::time::{Duration, Instant};

use harness::{json_line, TestDomain};

/// Processes whose command line names `needle` (the domain appears in every child's arguments).
fn processes_naming(needle: &str) -> Vec<String> {
    let me = std::process::id().to_string();
    let mut found = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let pid = e.file_name().to_string_lossy().into_owned();
        if !pid.bytes().all(|b| b.is_ascii_digit()) || pid == me {
            continue;
        }
        if let Ok(cmd) = std::fs::read(e.path().join("cmdline")) {
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            if cmd.contains(needle) {
                found.push(format!("{pid}: {cmd}"));
            }
        }
    }
    found
}

fn assert_nothing_left(td: &TestDomain) {
    // Children get a moment to be reaped by the kernel after the orchestrator exits.
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(3) && !processes_naming(td.name()).is_empty() {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(
        processes_naming(td.name()),
        Vec::<String>::new(),
        "processes left behind"
    );
    assert_eq!(
        td.shm_files(),
        Vec::<String>::new(),
        "shared memory left behind"
    );
}

#[test]
fn a_short_run_reports_every_field_and_leaves_nothing() {
    let td = TestDomain::new("stressrun");
    let out = std::env::temp_dir().join(format!("stress-test-{}", td.name()));
    let out_s = out.display().to_string();
    let o = td
        .run(
            "stress",
            &[
                "run",
                "--publishers",
                "2",
                "--subscribers",
                "1",
                "--size",
                "64x48",
                "--fps",
                "50",
                "--duration",
                "2",
                "--warmup",
                "0.5",
                "--json",
                "--out",
                &out_s,
                "--domain",
                td.name(),
            ],
        )
        .ok()
        .no_panic();
    let doc = json_line(o.stdout.trim());
    let points = doc["points"].as_array().expect("a points array");
    assert_eq!(points.len(), 1);
    let p = &points[0];
    for field in [
        "publishers",
        "subscribers",
        "fps",
        "width",
        "height",
        "bytes",
        "mode",
        "load",
        "ratio_p50",
        "ratio_p99",
    ] {
        assert!(!p[field].is_null(), "field {field} missing in {p}");
    }
    for phase in ["zero_copy", "copying"] {
        let ph = &p[phase];
        for field in ["frames", "expected", "dropped", "subscribers", "cpu"] {
            assert!(!ph[field].is_null(), "{phase}.{field} missing in {ph}");
        }
        for q in ["p50_us", "p90_us", "p99_us", "p999_us", "max_us"] {
            let v = ph["latency"][q].as_f64().unwrap_or(-1.0);
            assert!(
                v > 0.0,
                "{phase}.latency.{q} should be a positive number: {ph}"
            );
        }
        assert!(
            ph["frames"].as_u64().unwrap_or(0) > 0,
            "{phase} received no frames: {ph}"
        );
        let cpu = ph["cpu"].as_array().expect("cpu array");
        assert!(
            cpu.iter().all(|c| c["percent"].as_f64().is_some()),
            "cpu use of each process: {ph}"
        );
    }
    // Daemon, 2 cameras and a subscriber; 2 socket publishers and a subscriber.
    assert_eq!(p["zero_copy"]["cpu"].as_array().map(Vec::len), Some(4));
    assert_eq!(p["copying"]["cpu"].as_array().map(Vec::len), Some(3));
    assert!(out.join("stress.csv").is_file() && out.join("stress.json").is_file());
    let _ = std::fs::remove_dir_all(&out);
    assert_nothing_left(&td);
}

#[test]
fn priorities_mode_delivers_the_top_publishers_frames() {
    // Four writers on one key is where a reader that drained past the accepted sample lost it behind the
    // refused ones of the other writers.
    let td = TestDomain::new("stressprio");
    let out = std::env::temp_dir().join(format!("stress-test-{}", td.name()));
    let out_s = out.display().to_string();
    let o = td
        .run(
            "stress",
            &[
                "run",
                "--mode",
                "priorities",
                "--publishers",
                "4",
                "--subscribers",
                "1",
                "--size",
                "64x48",
                "--fps",
                "30",
                "--duration",
                "2",
                "--warmup",
                "0.5",
                "--no-copy",
                "--json",
                "--out",
                &out_s,
                "--domain",
                td.name(),
            ],
        )
        .ok()
        .no_panic();
    let doc = json_line(o.stdout.trim());
    let p = &doc["points"][0];
    assert_eq!(p["mode"], "priorities", "{p}");
    assert!(
        p["copying"].is_null(),
        "--no-copy skips the copying transport: {p}"
    );
    let z = &p["zero_copy"];
    assert!(
        z["frames"].as_u64().unwrap_or(0) > 0,
        "the subscriber received no frames: {z}"
    );
    // Daemon, 4 cameras and a subscriber.
    assert_eq!(z["cpu"].as_array().map(Vec::len), Some(6));
    let _ = std::fs::remove_dir_all(&out);
    assert_nothing_left(&td);
}

/// Starts a run, waits until `ready` holds for the processes naming its domain, sends SIGINT to the orchestrator
/// and checks it exits 130 leaving no process, shared memory or work folder behind.
fn interrupt_when(tag: &str, duration: &str, what: &str, ready: impl Fn(&[String]) -> bool) {
    let td = TestDomain::new(tag);
    let out = std::env::temp_dir().join(format!("stress-test-{}", td.name()));
    let out_s = out.display().to_string();
    let mut p = td.spawn_piped(
        "stress",
        &[
            "run",
            "--publishers",
            "2",
            "--subscribers",
            "2",
            "--size",
            "64x48",
            "--duration",
            duration,
            "--warmup",
            "0.5",
            "--out",
            &out_s,
            "--domain",
            td.name(),
        ],
    );
    let start = Instant::now();
    while !ready(&processes_naming(td.name())) && start.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let running = processes_naming(td.name());
    assert!(ready(&running), "the run did not reach {what}: {running:?}");
    p.signal(libc::SIGINT);
    let (code, _) = p.finish(Duration::from_secs(15));
    assert_eq!(code, Some(130), "a run interrupted during {what} exits 130");
    let _ = std::fs::remove_dir_all(&out);
    assert_nothing_left(&td);
    let work = std::path::Path::new("/tmp").join(format!("wit-{}", td.name()));
    assert!(
        !work.exists(),
        "{} (logs, sockets) left behind",
        work.display()
    );
}

#[test]
fn ctrl_c_during_the_zero_copy_phase_leaves_nothing_behind() {
    // Daemon, 2 cameras and 2 subscribers up: the daemon holds shared memory by then.
    interrupt_when("stressint", "30", "the zero-copy phase", |procs| {
        procs
            .iter()
            .filter(|c| c.contains("blackboardd") || c.contains(" subscribe "))
            .count()
            >= 3
    });
}

#[test]
fn ctrl_c_during_the_copying_phase_leaves_nothing_behind() {
    interrupt_when("stressintcp", "1", "the copying phase", |procs| {
        procs.iter().any(|c| c.contains("copy-subscribe"))
    });
}

#[test]
fn bad_input_is_refused_with_a_clear_error() {
    let td = TestDomain::new("stressbad");
    let cases: &[(&[&str], &str)] = &[
        (&["--size", "0x480"], "empty"),
        (&["--size", "0"], "0 bytes"),
        (&["--size", "8000x3000"], "payload limit"),
        (&["--fps", "0"], "--fps must be above 0"),
        (&["--publishers", "17"], "maximum of 16 publishers"),
        (&["--subscribers", "17"], "maximum of 16 subscribers"),
        (
            &["--sweep-publishers", "1,2,99"],
            "maximum of 16 publishers",
        ),
        (
            &["--size", "60M", "--publishers", "16", "--subscribers", "16"],
            "memory",
        ),
    ];
    for (args, want) in cases {
        let mut all = vec!["run", "--domain", td.name(), "--duration", "1"];
        all.extend_from_slice(args);
        let o = td.run("stress", &all).no_panic();
        assert_ne!(o.code, Some(0), "{args:?} should fail: {o:?}");
        assert!(
            o.stderr.contains(want),
            "{args:?}: the error should say {want:?}: {}",
            o.stderr
        );
    }
    assert_nothing_left(&td);
}

#[test]
fn a_domain_holding_a_blackboard_is_refused() {
    let td = TestDomain::new("stressbusy");
    let mut daemon = td.start_daemon();
    let o = td
        .run("stress", &["run", "--domain", td.name(), "--duration", "1"])
        .no_panic();
    assert_ne!(o.code, Some(0), "a run in a busy domain should fail: {o:?}");
    assert!(
        o.stderr.contains("holds a blackboard"),
        "the error should say why: {}",
        o.stderr
    );
    assert!(daemon.alive(), "the domain's own daemon must be left alone");
    assert!(
        !td.shm_files().is_empty(),
        "the domain's shared memory must be left alone"
    );
    daemon.terminate(Duration::from_secs(5));
}
