//! Bad input to the real controller: a damaged memory file (kept aside, never replaced), empty and huge
//! transcripts, a 1,000-character name, no features, NaN features and features of another dimension (a
//! perception model swap from the default model's 384-d to efficientnet-lite0's 1280-d features of the same photo) —
//! each handled clearly, no crash, nothing lost. Features are those of real photos (through the real `embed`).
//! (Non-UTF-8 transcripts cannot be written as text entries; the controller's unit tests cover them.)

mod controller_support;

use std::time::Duration;

use controller_support::*;
use harness::TestDomain;

#[test]
fn a_damaged_memory_file_is_kept_aside_and_the_controller_starts_empty() {
    let td = TestDomain::new("ctlcorrupt");
    let _daemon = td.start_daemon();
    let space = observer(&td);
    let dir = scratch_dir("corrupt");
    let memory = dir.join("controller.mem");
    let scene = Scene::start(td.domain());
    let cup = photo("coffee");
    scene.show(Some(cup.clone()));

    let mut controller = start_controller(&td, &space, &memory, &[]);
    assert_eq!(exchange(&td, &space, "This is a cup."), "O.K.");
    wait_idle(&space);
    controller.kill_hard();
    // A torn or damaged file: the last bytes flipped.
    let mut bytes = std::fs::read(&memory).unwrap();
    let n = bytes.len();
    bytes[n - 10] ^= 0x5a;
    std::fs::write(&memory, &bytes).unwrap();

    let mut controller = start_controller(&td, &space, &memory, &[]);
    let kept: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().contains(".corrupt-"))
        .collect();
    assert_eq!(kept.len(), 1, "the damaged file is moved aside: {kept:?}");
    assert_eq!(
        std::fs::read(&kept[0]).unwrap(),
        bytes,
        "kept byte for byte"
    );
    assert_eq!(
        exchange(&td, &space, "What is this?"),
        "I have no idea.",
        "it starts empty"
    );
    assert_eq!(exchange(&td, &space, "This is a cup."), "O.K.");
    assert_eq!(
        std::fs::read(&kept[0]).unwrap(),
        bytes,
        "a new memory never overwrites it"
    );
    wait_idle(&space);
    controller.kill_hard();
    let mut controller = start_controller(&td, &space, &memory, &[]);
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a cup.");
    wait_idle(&space);
    assert_eq!(controller.terminate(Duration::from_secs(10)), Some(0));
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn bad_transcripts_and_features_are_handled_and_nothing_is_lost() {
    let td = TestDomain::new("ctlbad");
    let _daemon = td.start_daemon();
    let space = observer(&td);
    let dir = scratch_dir("bad");
    let memory = dir.join("controller.mem");
    let scene = Scene::start(td.domain());
    let cup = photo("coffee");
    scene.show(Some(cup.clone()));
    let mut controller = start_controller(&td, &space, &memory, &[]);
    assert_eq!(exchange(&td, &space, "This is a cup."), "O.K.");
    let saved = std::fs::read(&memory).unwrap();

    // Transcripts.
    assert_eq!(exchange(&td, &space, ""), "", "empty text: silence");
    assert_eq!(exchange(&td, &space, "[BLANK_AUDIO]"), "");
    assert_eq!(
        exchange(&td, &space, &"blah ".repeat(199)),
        "",
        "a long remark: silence"
    );
    let name = format!("This is a {}", "x".repeat(990));
    assert_eq!(name.len(), 1000);
    assert_eq!(
        exchange(&td, &space, &name),
        "That name is too long for me."
    );
    let many = format!("This is a {}.", ["cup", "bottle"].join(" and this is a "));
    assert_eq!(
        exchange(&td, &space, &many),
        "Please tell me one thing at a time."
    );
    let too_big = "a".repeat(5000);
    assert_ne!(
        td.bb(&["put", "text", &too_big, "--type", "text"]).code,
        Some(0),
        "the blackboard refuses a transcript larger than its entry"
    );

    // Features.
    scene.show(None);
    assert_eq!(
        exchange(&td, &space, "This is a bottle."),
        "I cannot see anything."
    );
    assert_eq!(
        exchange(&td, &space, "What is this?"),
        "I cannot see anything."
    );
    let mut nan = photo("chelsea");
    nan[7] = f32::NAN;
    scene.show(Some(nan));
    assert_eq!(
        exchange(&td, &space, "This is a bottle."),
        "I cannot see anything."
    );
    // The perception model is swapped for one with 1280-d features.
    let swapped = photo_other_model("coffee");
    assert_eq!(swapped.len(), 1280);
    scene.show(Some(swapped));
    let other = "My memory was made with another vision model. I cannot use it with this one.";
    assert_eq!(exchange(&td, &space, "This is a bottle."), other);
    assert_eq!(exchange(&td, &space, "What is this?"), other);
    assert!(controller.alive());
    assert_eq!(
        std::fs::read(&memory).unwrap(),
        saved,
        "the memory file is untouched"
    );

    // Back to the 384-d model: everything is still there.
    scene.show(Some(cup));
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a cup.");
    wait_idle(&space);
    assert_eq!(controller.terminate(Duration::from_secs(10)), Some(0));
    let _ = std::fs::remove_dir_all(dir);
}
