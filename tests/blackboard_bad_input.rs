//! Bad input to the blackboard gets a clear message and a non-zero exit, never a panic.

use harness::TestDomain;

fn fails(td: &TestDomain, args: &[&str], expect_code: i32, expect_text: &str) {
    let out = td.bb(args).no_panic();
    assert_eq!(out.code, Some(expect_code), "bb {args:?}: {out:?}");
    assert!(
        out.stderr.contains(expect_text),
        "bb {args:?} should say {expect_text:?}: {out:?}"
    );
}

#[test]
fn daemon_not_running_is_reported_after_a_bounded_wait() {
    let td = TestDomain::new("nodaemon");
    let start = std::time::Instant::now();
    fails(&td, &["--wait", "0.5", "get", "a"], 1, "not running");
    assert!(start.elapsed().as_secs_f64() < 5.0);
}

#[test]
fn bad_keys_types_sizes_and_cli_values_are_refused() {
    let td = TestDomain::new("badinput");
    let mut daemon = td.start_daemon();
    fails(&td, &["get", "never-written"], 1, "unknown key");
    fails(&td, &["put", "camera", "5"], 1, "wrong type");
    fails(&td, &["put", "speaking", "maybe"], 1, "cannot read");
    let long = "x".repeat(1500);
    fails(&td, &["put", "text", &long], 1, "too large");
    let huge = "y".repeat(5000);
    fails(
        &td,
        &["put", "free-key", &huge],
        1,
        "larger than the maximum",
    );
    let long_key = "k".repeat(65);
    fails(&td, &["put", &long_key, "1"], 1, "longer than 64");
    fails(&td, &["put", "a b", "1"], 1, "may only hold");
    fails(
        &td,
        &["put", "a", "1", "--priority", "abc"],
        2,
        "not a finite number",
    );
    fails(
        &td,
        &["put", "a", "1", "--validity", "-1"],
        2,
        "positive number",
    );
    fails(&td, &["put", "a", "1", "--type", "matrix"], 2, "not one of");
    fails(
        &td,
        &["--domain", "bad/domain", "list"],
        1,
        "invalid domain",
    );
    // A key written as an integer may become text: undeclared keys are the paper's free dictionary.
    assert_eq!(td.bb(&["put", "free", "1"]).code, Some(0));
    assert_eq!(td.bb(&["put", "free", "one"]).code, Some(0));
    assert_eq!(daemon.terminate(std::time::Duration::from_secs(5)), Some(0));
}

#[test]
fn a_second_daemon_in_the_same_domain_is_refused() {
    let td = TestDomain::new("twodaemons");
    let mut daemon = td.start_daemon();
    let second = td.run("blackboardd", &[]).no_panic();
    assert_eq!(second.code, Some(1), "{second:?}");
    assert!(second.stderr.contains("already serves"), "{second:?}");
    assert_eq!(daemon.terminate(std::time::Duration::from_secs(5)), Some(0));
}
