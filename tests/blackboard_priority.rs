//! Three writer processes hammer one key at priorities 1, 1.5 and 2. Every verdict is checked against the
//! paper's rule, and a separate process counts exactly one trigger per accepted write.

use std::time::Duration;

use harness::{json_line, TestDomain};
use serde_json::Value as Json;

struct Write {
    priority: f64,
    accepted: bool,
    seq: u64,
    written_ns: u64,
    expires_ns: u64,
    held_priority: f64,
    held_until_ns: u64,
    sent_ns: u64,
}

fn parse(line: &str) -> Write {
    let j: Json = json_line(line);
    let f = |k: &str| j[k].as_f64().unwrap_or(0.0);
    let u = |k: &str| j[k].as_u64().unwrap_or(0);
    Write {
        priority: f("priority"),
        accepted: j["accepted"].as_bool().unwrap_or(false),
        seq: u("seq"),
        written_ns: u("written_ns"),
        expires_ns: u("expires_ns"),
        held_priority: f("held_priority"),
        held_until_ns: u("held_until_ns"),
        sent_ns: u("sent_ns"),
    }
}

fn hammer_round(td: &TestDomain, key: &str, validities: [Option<&str>; 3], count: &str) {
    let mut counter = td.spawn_piped("bbprobe", &["count", "--key", key, "--idle-ms", "1500"]);
    assert_eq!(counter.read_line().as_deref(), Some(r#"{"ready":true}"#));

    let priorities = ["1", "1.5", "2"];
    let mut writers = Vec::new();
    for (p, v) in priorities.iter().zip(validities) {
        let mut args = vec![
            "hammer",
            "--key",
            key,
            "--priority",
            p,
            "--count",
            count,
            "--pause-us",
            "200",
        ];
        if let Some(v) = v {
            args.extend_from_slice(&["--validity", v]);
        }
        writers.push(td.spawn_piped("bbprobe", &args));
    }
    let mut writes = Vec::new();
    for w in &mut writers {
        let (code, out) = w.finish(Duration::from_secs(120));
        assert_eq!(code, Some(0), "a hammer failed");
        writes.extend(out.lines().map(parse));
    }
    let (code, out) = counter.finish(Duration::from_secs(60));
    assert_eq!(code, Some(0));
    let triggers = json_line(out.trim())["triggers"]
        .as_u64()
        .expect("trigger count");

    let mut accepted: Vec<&Write> = writes.iter().filter(|w| w.accepted).collect();
    accepted.sort_by_key(|w| w.seq);
    let refused = writes.len() - accepted.len();
    assert!(!accepted.is_empty());
    // Sequence numbers are the daemon's order of accepted writes: 1, 2, 3, … with none lost or repeated.
    for (i, w) in accepted.iter().enumerate() {
        assert_eq!(
            w.seq,
            i as u64 + 1,
            "accepted writes must be numbered without gaps"
        );
    }
    // Each accepted write either met an invalid entry (expired) or a priority not above its own.
    for pair in accepted.windows(2) {
        let (prev, cur) = (pair[0], pair[1]);
        let prev_valid = prev.expires_ns == 0 || cur.written_ns < prev.expires_ns;
        assert!(
            !prev_valid || prev.priority <= cur.priority,
            "write at priority {} accepted over a valid entry of priority {}",
            cur.priority,
            prev.priority
        );
    }
    // Each refused write met a valid entry of higher priority.
    for w in writes.iter().filter(|w| !w.accepted) {
        assert!(
            w.held_priority > w.priority,
            "refused at {} by priority {}",
            w.priority,
            w.held_priority
        );
        assert!(
            w.held_until_ns == 0 || w.held_until_ns > w.sent_ns,
            "refused by an entry already expired"
        );
    }
    assert_eq!(
        triggers,
        accepted.len() as u64,
        "one trigger per accepted write, none for the {refused} refused"
    );
    eprintln!(
        "{key}: {} accepted, {refused} refused, {triggers} triggers",
        accepted.len()
    );
}

#[test]
fn priority_rule_holds_for_every_write_and_triggers_count_accepted_writes() {
    let td = TestDomain::new("prio");
    let mut daemon = td.start_daemon();
    // With validity: the high-priority entries expire quickly, so lower priorities get in between.
    hammer_round(
        &td,
        "contested",
        [Some("0.004"), Some("0.002"), Some("0.001")],
        "1500",
    );
    // Without validity: once priority 2 has written, nothing lower gets in again.
    hammer_round(&td, "locked", [None, None, None], "600");
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
}
