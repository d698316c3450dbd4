//! The controller answers through the real daemon, on the features of real photos (scikit-image's cat, cup,
//! motorcycle, rocket, astronaut, through the real `embed` binary and the default model): objects taught and
//! asked from other views, "I have no idea" for one never taught, a correction that fixes a wrong answer at
//! once, and after a SIGKILL and restart it still knows every name. Utterances come from `bb put text`, the
//! controller is the real binary with `--voice none` (espeak-ng synthesizes each reply for its length; nothing is
//! played).

mod controller_support;

use std::time::Duration;

use controller_support::*;
use harness::TestDomain;
use shared::{clock, Value};

/// The `name` entry: its value and validity in seconds.
fn shown_name(space: &blackboard::Space) -> (Option<Value>, f64) {
    let value = space.read("name").unwrap();
    let validity = space.entry("name").map_or(0.0, |s| {
        s.header.expires_ns.saturating_sub(s.header.written_ns) as f64 / 1e9
    });
    (value, validity)
}

#[test]
fn teaches_asks_corrects_and_remembers_after_sigkill() {
    let td = TestDomain::new("ctldialog");
    let _daemon = td.start_daemon();
    let space = observer(&td);
    let dir = scratch_dir("dialogue");
    let memory = dir.join("controller.mem");
    let scene = Scene::start(td.domain());
    let mut controller = start_controller(&td, &space, &memory, &[]);

    scene.show(Some(photo("chelsea")));
    assert_eq!(exchange(&td, &space, "What is this?"), "I have no idea.");
    // The user names the cat wrongly, hears the wrong name back, and corrects it: right at once.
    assert_eq!(exchange(&td, &space, "This is a dog."), "O.K.");
    let (name, validity) = shown_name(&space);
    assert_eq!(
        name,
        Some(Value::Text("dog".into())),
        "name shows what was learned"
    );
    assert!(
        (validity - 2.0).abs() < 1e-3,
        "name is valid for 2 s, not {validity}"
    );
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a dog.");
    assert_eq!(exchange(&td, &space, "No, this is a cat."), "O.K.");
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a cat.");
    let (name, validity) = shown_name(&space);
    assert_eq!(name, Some(Value::Text("cat".into())));
    assert!(
        (validity - 2.0).abs() < 1e-3,
        "name is valid for 2 s, not {validity}"
    );

    scene.show(Some(photo("coffee")));
    assert_eq!(exchange(&td, &space, "This is a cup."), "O.K.");
    scene.show(Some(photo("motorcycle_left")));
    assert_eq!(exchange(&td, &space, "this is a motorcycle"), "O.K.");

    // Other views of what was taught.
    for (view, answer) in [
        ("cat-mirrored", "This is a cat."),
        ("cup-cropped", "This is a cup."),
        ("motorcycle_right", "This is a motorcycle."),
    ] {
        scene.show(Some(photo(view)));
        assert_eq!(exchange(&td, &space, "what's this"), answer, "{view}");
    }
    scene.show(Some(photo("hubble_deep_field")));
    assert_eq!(exchange(&td, &space, "What is this?"), "I have no idea.");
    assert_eq!(shown_name(&space).0, None, "no name shown after no idea");

    // An object never named: whatever it is taken for, the correction holds at once, on another view too.
    scene.show(Some(photo("rocket")));
    let before = exchange(&td, &space, "What is this?");
    assert_ne!(before, "This is a rocket.");
    assert_eq!(exchange(&td, &space, "No, this is a rocket."), "O.K.");
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a rocket.");
    scene.show(Some(photo("rocket-rotated")));
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a rocket.");
    scene.show(Some(photo("chelsea")));
    assert_eq!(
        exchange(&td, &space, "What is this?"),
        "This is a cat.",
        "the cat is still the cat"
    );

    // Killed without warning right after a teaching — while it is still speaking and holds the guard.
    scene.show(Some(photo("astronaut")));
    wait_idle(&space);
    let seq = dialogue_seq(&space);
    td.bb(&[
        "put",
        "text",
        "It's an astronaut.",
        "--type",
        "text",
        "--validity",
        "1",
    ])
    .ok();
    assert_eq!(next_dialogue(&space, seq).1, "O.K.");
    assert!(
        space
            .entry("audio")
            .is_some_and(|s| s.header.is_valid(clock::now_ns())),
        "the guard is held while it speaks"
    );
    controller.kill_hard();
    let mut controller = start_controller(&td, &space, &memory, &[]);
    wait_idle(&space);
    assert_eq!(
        space.read("speaking").unwrap(),
        Some(Value::Bool(false)),
        "a restarted controller clears what the killed one left"
    );
    for (view, answer) in [
        ("chelsea", "This is a cat."),
        ("cat-mirrored", "This is a cat."),
        ("coffee", "This is a cup."),
        ("motorcycle_right", "This is a motorcycle."),
        ("rocket-rotated", "This is a rocket."),
        ("astronaut", "This is an astronaut."),
        ("hubble_deep_field", "I have no idea."),
    ] {
        scene.show(Some(photo(view)));
        assert_eq!(exchange(&td, &space, "What is this?"), answer, "{view}");
    }

    // Forgetting is saved too.
    assert_eq!(
        exchange(&td, &space, "Forget the astronaut."),
        "O.K. I have forgotten the astronaut."
    );
    assert_eq!(
        exchange(&td, &space, "Forget the astronaut."),
        "I do not know any astronaut."
    );
    controller.kill_hard();
    let mut controller = start_controller(&td, &space, &memory, &[]);
    assert_ne!(
        exchange(&td, &space, "What is this?"),
        "This is an astronaut.",
        "a forgotten name stays forgotten after a restart"
    );
    scene.show(Some(photo("coffee")));
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a cup.");

    wait_idle(&space);
    assert_eq!(controller.terminate(Duration::from_secs(10)), Some(0));
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn forget_all_on_start_and_by_voice_empties_the_memory() {
    let td = TestDomain::new("ctlforget");
    let _daemon = td.start_daemon();
    let space = observer(&td);
    let dir = scratch_dir("forget");
    let memory = dir.join("controller.mem");
    let scene = Scene::start(td.domain());
    scene.show(Some(photo("coffee")));
    let paper = ["--memory-kind", "paper"];
    let mut controller = start_controller(&td, &space, &memory, &paper);
    assert_eq!(exchange(&td, &space, "This is a cup."), "O.K.");
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a cup.");
    wait_idle(&space);
    assert_eq!(controller.terminate(Duration::from_secs(10)), Some(0));
    let mut controller = start_controller(
        &td,
        &space,
        &memory,
        &["--memory-kind", "paper", "--forget-all"],
    );
    assert_eq!(exchange(&td, &space, "What is this?"), "I have no idea.");
    wait_idle(&space);
    assert_eq!(controller.terminate(Duration::from_secs(10)), Some(0));

    // "Forget everything" by voice, with the default memory; saved, so a restart knows nothing either.
    let mut controller = start_controller(&td, &space, &memory, &[]);
    assert_eq!(exchange(&td, &space, "This is a cup."), "O.K.");
    scene.show(Some(photo("chelsea")));
    assert_eq!(exchange(&td, &space, "This is a cat."), "O.K.");
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a cat.");
    assert_eq!(
        exchange(&td, &space, "Forget everything."),
        "O.K. I have forgotten everything."
    );
    assert_eq!(exchange(&td, &space, "What is this?"), "I have no idea.");
    controller.kill_hard();
    let mut controller = start_controller(&td, &space, &memory, &[]);
    scene.show(Some(photo("coffee")));
    assert_eq!(exchange(&td, &space, "What is this?"), "I have no idea.");
    wait_idle(&space);
    assert_eq!(controller.terminate(Duration::from_secs(10)), Some(0));
    let _ = std::fs::remove_dir_all(dir);
}

/// A question that comes while no feature vector is valid (perception between two frames, slowed by the
/// transcriber on the same cores) waits for the next one, up to one validity, instead of answering "I cannot
/// see anything." at once; with nothing in view it still says so.
#[test]
fn a_question_between_two_feature_vectors_waits_for_the_next() {
    let td = TestDomain::new("ctlgap");
    let _daemon = td.start_daemon();
    let space = observer(&td);
    let dir = scratch_dir("gap");
    let memory = dir.join("controller.mem");
    let scene = Scene::start(td.domain());
    let _controller = start_controller(&td, &space, &memory, &[]);

    scene.show(Some(photo("coffee")));
    assert_eq!(exchange(&td, &space, "This is a cup."), "O.K.");
    // Nothing valid now; the cup is in view again 250 ms after the question is on the blackboard.
    scene.show(None);
    let text_seq = |s: &blackboard::Space| s.entry("text").map_or(0, |e| e.header.seq);
    let asked_before = text_seq(&space);
    let cup = photo("coffee");
    let replied = std::thread::scope(|s| {
        s.spawn(|| {
            let watcher = td.client("watcher");
            let start = std::time::Instant::now();
            while text_seq(&watcher) == asked_before && start.elapsed() < Duration::from_secs(10) {
                std::thread::sleep(Duration::from_millis(2));
            }
            std::thread::sleep(Duration::from_millis(250));
            scene.show(Some(cup));
        });
        exchange(&td, &space, "What is this?")
    });
    assert_eq!(replied, "This is a cup.");
    scene.show(None);
    assert_eq!(
        exchange(&td, &space, "What is this?"),
        "I cannot see anything."
    );
}
