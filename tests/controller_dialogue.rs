//! The controller answers through the real daemon: two objects taught and asked, "I have no idea" for one never
//! taught, a correction that fixes a wrong answer at once, and after a SIGKILL and restart it still knows every
//! name. Features come from a writer in this process (distinct synthetic vectors per object), utterances from
//! `bb put text`, the controller is the real binary with `--voice none` (espeak-ng synthesizes each reply for
//! its length; nothing is played).

mod controller_support;

use std::time::Duration;

use controller_support::*;
use shared::{clock, Value};
use whatisthis::TestDomain;

#[test]
fn teaches_asks_corrects_and_remembers_after_sigkill() {
    let td = TestDomain::new("ctldialog");
    let _daemon = td.start_daemon();
    let space = observer(&td);
    let dir = scratch_dir("dialogue");
    let memory = dir.join("controller.mem");
    let scene = Scene::start(td.domain());
    let mut controller = start_controller(&td, &space, &memory, &[]);

    let cup = direction(1, DIM);
    let bottle = direction(2, DIM);
    // A mug looks much like the cup (cosine 0.8) but is another object.
    let mug = mix(0.8, &cup, 0.6, &direction(3, DIM));
    // Unlike anything taught.
    let stranger = mix(-1.0, &cup, -1.0, &bottle);

    scene.show(Some(cup.clone()));
    assert_eq!(exchange(&td, &space, "What is this?"), "I have no idea.");
    assert_eq!(exchange(&td, &space, "This is a cup."), "O.K.");
    assert_eq!(
        space.read("name").unwrap(),
        Some(Value::Text("cup".into())),
        "name shows what was learned"
    );
    scene.show(Some(bottle.clone()));
    assert_eq!(exchange(&td, &space, "this is a bottle"), "O.K.");

    scene.show(Some(cup.clone()));
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a cup.");
    assert_eq!(space.read("name").unwrap(), Some(Value::Text("cup".into())));
    scene.show(Some(bottle.clone()));
    assert_eq!(exchange(&td, &space, "what's this"), "This is a bottle.");
    scene.show(Some(stranger.clone()));
    assert_eq!(exchange(&td, &space, "What is this?"), "I have no idea.");
    assert_eq!(
        space.read("name").unwrap(),
        None,
        "no name shown after no idea"
    );

    // The wrong answer, the correction, and the right answer at once.
    scene.show(Some(mug.clone()));
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a cup.");
    assert_eq!(exchange(&td, &space, "No, this is a mug."), "O.K.");
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a mug.");
    scene.show(Some(cup.clone()));
    assert_eq!(
        exchange(&td, &space, "What is this?"),
        "This is a cup.",
        "the cup is still the cup"
    );

    // Killed without warning right after a teaching — while it is still speaking and holds the guard.
    scene.show(Some(direction(4, DIM)));
    wait_idle(&space);
    let seq = dialogue_seq(&space);
    td.bb(&[
        "put",
        "text",
        "It's a coffee pot.",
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
    for (features, answer) in [
        (&cup, "This is a cup."),
        (&bottle, "This is a bottle."),
        (&mug, "This is a mug."),
        (&direction(4, DIM), "This is a coffee pot."),
    ] {
        scene.show(Some(features.clone()));
        assert_eq!(exchange(&td, &space, "What is this?"), answer);
    }
    scene.show(Some(stranger));
    assert_eq!(exchange(&td, &space, "What is this?"), "I have no idea.");

    // Forgetting is saved too.
    assert_eq!(
        exchange(&td, &space, "Forget the mug."),
        "O.K. I have forgotten the mug."
    );
    controller.kill_hard();
    let mut controller = start_controller(&td, &space, &memory, &[]);
    scene.show(Some(mug));
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a cup.");

    wait_idle(&space);
    assert_eq!(controller.terminate(Duration::from_secs(10)), Some(0));
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn forget_all_on_start_empties_the_memory() {
    let td = TestDomain::new("ctlforget");
    let _daemon = td.start_daemon();
    let space = observer(&td);
    let dir = scratch_dir("forget");
    let memory = dir.join("controller.mem");
    let scene = Scene::start(td.domain());
    let cup = direction(11, DIM);
    scene.show(Some(cup));
    let mut controller = start_controller(&td, &space, &memory, &["--memory-kind", "paper"]);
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
    let _ = std::fs::remove_dir_all(dir);
}
