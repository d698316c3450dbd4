//! `blackboardd --cpu-wake-latency-us N` holds a Linux PM QoS request while it runs, and the kernel withdraws it
//! when the daemon ends, SIGKILL included; bad values are refused with a clear message.

use std::time::{Duration, Instant};

use harness::TestDomain;

const DEVICE: &str = "/dev/cpu_dma_latency";

/// The CPU wake-up latency the kernel currently enforces (the smallest of all requests held), µs.
fn enforced() -> i32 {
    let bytes = std::fs::read(DEVICE).expect("read the PM QoS device");
    i32::from_ne_bytes(bytes[..4].try_into().expect("4 bytes"))
}

fn wait_until(what: &str, mut cond: impl FnMut() -> bool) {
    let start = Instant::now();
    while !cond() {
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "timed out: {what}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn the_request_is_held_while_the_daemon_runs_and_withdrawn_when_it_is_killed() {
    if std::fs::OpenOptions::new()
        .write(true)
        .open(DEVICE)
        .is_err()
    {
        eprintln!(
            "skipped: {DEVICE} is not writable for this user (the daemon would refuse the option)"
        );
        return;
    }
    let before = enforced();
    // Below anything a system holds by default, above 0 so that an unrelated 0-µs holder would be noticed.
    let asked = 7;
    assert!(
        before > asked,
        "someone already holds a request of {before} µs"
    );
    let td = TestDomain::new("wakelat");
    let mut daemon = td.spawn_piped("blackboardd", &["--cpu-wake-latency-us", "7"]);
    wait_until("the request is held", || enforced() == asked);
    td.bb(&["put", "x", "1"]).ok();
    daemon.kill_hard();
    wait_until("the request is withdrawn", || enforced() == before);
}

#[test]
fn bad_wake_latency_values_are_refused() {
    let td = TestDomain::new("wakelatbad");
    let out = td
        .run("blackboardd", &["--cpu-wake-latency-us", "soon"])
        .no_panic();
    assert_eq!(out.code, Some(2), "{out:?}");
    assert!(out.stderr.contains("invalid value"), "{out:?}");
    let out = td
        .run("blackboardd", &["--cpu-wake-latency-us", "3000000000"])
        .no_panic();
    assert_eq!(out.code, Some(1), "{out:?}");
    assert!(out.stderr.contains("at most 2,147,483,647"), "{out:?}");
}
