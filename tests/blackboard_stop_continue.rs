//! A process that is stopped and continued (Ctrl-Z then `fg`, `kill -STOP`/`-CONT`, a debugger attaching) has its
//! waits cut short by the kernel. That is no request to stop: the daemon, an agent waiting in a wait set, and
//! clients waiting on triggers and verdicts all carry on, and SIGTERM still ends them cleanly afterwards.

use std::time::{Duration, Instant};

use harness::{json_line, Proc, TestDomain};

fn stop_and_continue(p: &Proc) {
    p.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(150));
    p.signal(libc::SIGCONT);
    std::thread::sleep(Duration::from_millis(150));
}

/// The `face` entry's sequence number, from `bb list --json`.
fn face_seq(td: &TestDomain) -> u64 {
    let out = td.bb(&["list", "--json"]).ok().stdout;
    let list = json_line(out.trim());
    list["entries"]
        .as_array()
        .and_then(|entries| entries.iter().find(|e| e["key"] == "face"))
        .and_then(|e| e["seq"].as_u64())
        .unwrap_or(0)
}

#[test]
fn stopped_and_continued_processes_carry_on() {
    let td = TestDomain::new("stopcont");
    let mut daemon = td.start_daemon();
    let mut lips = td.spawn_piped("lips", &[]);
    let run = td.counter_run("counter", 5, 4);

    std::thread::sleep(Duration::from_millis(300));
    for _ in 0..3 {
        for p in [&daemon, &lips, &run.reader, &run.writer] {
            stop_and_continue(p);
        }
    }
    assert!(
        daemon.alive(),
        "the daemon must survive a stop and continue"
    );
    assert!(lips.alive(), "an agent in a wait set must survive it");
    run.finish();

    // lips still ticks: its `face` writes go on after all the stops.
    let before = face_seq(&td);
    let start = Instant::now();
    while face_seq(&td) <= before && start.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(face_seq(&td) > before, "lips stopped writing face");

    // A termination request still ends both cleanly.
    assert_eq!(lips.terminate(Duration::from_secs(5)), Some(0));
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
}
