//! The paper's Fig. 3 sequence through the real daemon, with writes and reads in separate processes: by hand
//! with `bb put` / `bb get`, and through the client library in this process reading what `bb` wrote.

use std::time::Duration;

use blackboard::Space;
use harness::TestDomain;
use shared::Value;

fn get(td: &TestDomain, args: &[&str]) -> String {
    let mut full = vec!["get"];
    full.extend_from_slice(args);
    td.bb(&full).no_panic().stdout.trim().to_owned()
}

fn put(td: &TestDomain, args: &[&str]) -> String {
    let mut full = vec!["put"];
    full.extend_from_slice(args);
    td.bb(&full).no_panic().stdout.trim().to_owned()
}

#[test]
fn fig3_by_hand_with_bb() {
    let td = TestDomain::new("fig3bb");
    let mut daemon = td.start_daemon();

    assert_eq!(put(&td, &["a", "2"]), "accepted (seq 1)");
    assert_eq!(get(&td, &["a"]), "2");
    assert_eq!(get(&td, &["b"]), "none");
    assert_eq!(get(&td, &["b", "--default", "-1"]), "-1");

    assert!(put(&td, &["b", "1", "--validity", "0.5"]).starts_with("accepted"));
    assert_eq!(get(&td, &["b"]), "1");
    std::thread::sleep(Duration::from_secs(1));
    assert_eq!(get(&td, &["b", "--default", "-1"]), "-1");

    assert!(put(&td, &["c", "1", "--priority", "1"]).starts_with("accepted"));
    assert!(put(&td, &["c", "2", "--validity", "0.5", "--priority", "2"]).starts_with("accepted"));
    let refused = td.bb(&["put", "c", "3", "--validity", "2", "--priority", "1.5"]);
    assert_eq!(
        refused.code,
        Some(3),
        "a refused write exits 3: {refused:?}"
    );
    assert!(refused.stdout.starts_with("refused"), "{refused:?}");
    assert_eq!(get(&td, &["c"]), "2");
    std::thread::sleep(Duration::from_secs(1));
    assert_eq!(get(&td, &["c", "--default", "0"]), "0");

    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
}

#[test]
fn fig3_through_the_library_reading_other_processes_writes() {
    let td = TestDomain::new("fig3lib");
    let mut daemon = td.start_daemon();
    {
        let space = Space::builder("fig3-reader")
            .domain(td.domain().clone())
            .wait_for_daemon(Some(Duration::from_secs(5)))
            .open()
            .expect("open the space");

        put(&td, &["a", "2"]);
        assert_eq!(space.read("a").unwrap(), Some(Value::Int(2)));
        assert_eq!(space.read("b").unwrap(), None);
        assert_eq!(space.read_or("b", -1).unwrap(), Value::Int(-1));

        put(&td, &["b", "1", "--validity", "0.5"]);
        assert_eq!(space.read("b").unwrap(), Some(Value::Int(1)));
        std::thread::sleep(Duration::from_secs(1));
        assert_eq!(space.read_or("b", -1).unwrap(), Value::Int(-1));

        put(&td, &["c", "1", "--priority", "1"]);
        put(&td, &["c", "2", "--validity", "0.5", "--priority", "2"]);
        // The refused write comes from this process, the accepted ones from bb.
        let refused = space.with(Some(2.0), 1.5).write("c", 3).unwrap();
        assert!(!refused.accepted());
        assert_eq!(space.read("c").unwrap(), Some(Value::Int(2)));
        std::thread::sleep(Duration::from_secs(1));
        assert_eq!(space.read_or("c", 0).unwrap(), Value::Int(0));
        assert_eq!(get(&td, &["c", "--default", "0"]), "0");

        // Invalidation ("writing nothing") follows the same rule and makes reads fall back to the default.
        assert!(space.invalidate("a").unwrap().accepted());
        assert_eq!(get(&td, &["a", "--default", "gone"]), "gone");
    }
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
    td.assert_nothing_left();
}
