//! The `dialogue` follower (what `scripts/demo --once` judges with) against the real daemon: a reply already on
//! the blackboard when it starts — the last line of an earlier run, which a daemon restores from its snapshot —
//! is not reported as part of the new dialogue, and the new exchanges are.

use std::time::Duration;

use harness::{json_line, TestDomain};

#[test]
fn a_reply_left_from_an_earlier_run_is_not_reported() {
    let td = TestDomain::new("follower");
    let _daemon = td.start_daemon();
    td.bb(&["put", "dialogue", "What is this?\tThis is a cup."])
        .ok();
    let mut follower = td.spawn_piped("dialogue", &["--json", "--timeout", "4"]);
    // The follower prints nothing until the end; give it time to take its first look at the blackboard.
    std::thread::sleep(Duration::from_millis(1500));
    td.bb(&["put", "dialogue", "This is a knife.\tO.K."]).ok();
    td.bb(&["put", "speaking", "true"]).ok();
    let (code, out) = follower.finish(Duration::from_secs(15));
    assert_eq!(code, Some(0), "{out}");
    let report = json_line(out.lines().last().unwrap_or_default());
    let heard: Vec<&str> = report["exchanges"]
        .as_array()
        .unwrap_or_else(|| panic!("no exchanges in {report}"))
        .iter()
        .filter_map(|e| e["heard"].as_str())
        .collect();
    assert_eq!(heard, ["This is a knife."], "{report}");
}
