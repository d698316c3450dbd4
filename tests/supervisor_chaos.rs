//! The short chaos run: `chaos --short` brings a probe set (blackboardd, two bbprobe writers, a reader) up under
//! the supervisor, SIGKILLs 10 random agents and the daemon at least once, checks that every one came back and
//! that nothing of the domain is left in /dev/shm or running after `down`. Recovery times are printed, not
//! asserted (the full run, `scripts/chaos`, holds them to 1 s).

use whatisthis::{json_line, TestDomain};

#[test]
fn a_short_storm_leaves_every_agent_back_and_nothing_behind() {
    let td = TestDomain::new("chaos");
    let out = td
        .run(
            "chaos",
            &[
                "--short",
                "--json",
                "--max-back",
                "10",
                "--domain",
                td.name(),
            ],
        )
        .no_panic();
    eprintln!("{}", out.stderr);
    let r = json_line(out.stdout.trim());
    assert_eq!(r["ok"], true, "chaos failed: {r}");
    assert_eq!(r["kills"], 10);
    assert_eq!(r["not_back"], 0);
    assert!(r["daemon_kills"].as_u64().unwrap() >= 1, "{r}");
    assert_eq!(out.code, Some(0));
    assert!(td.shm_files().is_empty(), "left: {:?}", td.shm_files());
}
