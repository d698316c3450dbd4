//! "Not hearing itself": while the controller speaks, `audio` is held at priority 2 with no expiry, so a
//! listener's priority-1 utterance is refused; `speaking` is true exactly while the reply plays; the guard is
//! released about 0.5 s after the reply ended, and then the listener's writes are accepted again.
//! Run with the real controller (`--voice none`: espeak-ng synthesizes the reply, the call lasts its length) on
//! the features of a real photo (scikit-image's coffee cup, through the real `embed` binary).

mod controller_support;

use std::time::{Duration, Instant};

use blackboard::{WriteOptions, WriteOutcome};
use controller_support::*;
use harness::TestDomain;
use shared::payload::AudioHeader;
use shared::{clock, Audio, Value};

/// What a listener writes: one second of a quiet tone at priority 1.0, validity 2 s.
fn listener_write(writer: &mut blackboard::PayloadWriter<'_, Audio>) -> WriteOutcome {
    let samples: Vec<i16> = (0..16_000).map(|i| ((i % 40) as i16 - 20) * 50).collect();
    let now = clock::now_ns();
    writer
        .write_slice(
            AudioHeader::new(16_000, now, now),
            &samples,
            WriteOptions {
                validity: Some(2.0),
                priority: 1.0,
            },
        )
        .expect("listener write")
}

#[test]
fn every_reply_is_guarded_and_the_guard_released_half_a_second_after() {
    let td = TestDomain::new("ctlguard");
    let _daemon = td.start_daemon();
    let space = observer(&td);
    let mut listener = space.payload_writer::<Audio>("audio").unwrap();
    let dir = scratch_dir("guard");
    let scene = Scene::start(td.domain());
    scene.show(Some(photo("coffee")));
    let mut controller = start_controller(&td, &space, &dir.join("controller.mem"), &[]);

    // "O.K.", "This is a cup." and "I cannot see anything." are all guarded.
    for (text, reply, view) in [
        ("This is a cup.", "O.K.", Some(photo("coffee"))),
        (
            "What is this?",
            "This is a cup.",
            Some(photo("cup-cropped")),
        ),
        ("What is this?", "I cannot see anything.", None),
    ] {
        scene.show(view);
        wait_idle(&space);
        assert!(
            listener_write(&mut listener).accepted(),
            "an idle controller holds no guard"
        );
        std::thread::sleep(Duration::from_millis(50));
        let seq = dialogue_seq(&space);
        td.bb(&["put", "text", text, "--type", "text", "--validity", "1"])
            .ok();
        assert_eq!(next_dialogue(&space, seq).1, reply);

        let held = space.entry("audio").expect("audio entry");
        assert!(
            held.header.is_valid(clock::now_ns()),
            "guard held during the reply to {text:?}"
        );
        assert_eq!(held.header.priority, 2.0);
        assert_eq!(held.header.expires_ns, 0, "the guard has no expiry");
        assert_eq!(held.header.writer_name.as_str(), "controller");
        assert_eq!(
            held.header.payload_len, 1,
            "the guard is an empty sound of one sample"
        );

        // Until speaking ends: it is true, and a listener is refused.
        let start = Instant::now();
        let mut saw_speaking = false;
        let mut refused = 0;
        let spoke_for = loop {
            match space.read("speaking").unwrap() {
                Some(Value::Bool(true)) => {
                    saw_speaking = true;
                    match listener_write(&mut listener) {
                        WriteOutcome::Refused { held_priority, .. } => {
                            assert_eq!(held_priority, 2.0);
                            refused += 1;
                        }
                        other => {
                            panic!("listener write accepted while the robot speaks: {other:?}")
                        }
                    }
                }
                Some(Value::Bool(false)) if saw_speaking => break start.elapsed(),
                _ => {}
            }
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "the reply to {text:?} never ended"
            );
            std::thread::sleep(Duration::from_millis(20));
        };
        assert!(
            saw_speaking && refused > 0,
            "speaking was never seen true for {text:?}"
        );
        let ended = Instant::now();
        // After the reply, the guard still holds for a while…
        assert!(
            !listener_write(&mut listener).accepted(),
            "the guard must outlast the reply (echo)"
        );
        // …and goes about 0.5 s after it.
        while space
            .entry("audio")
            .is_some_and(|s| s.header.is_valid(clock::now_ns()) && s.header.priority == 2.0)
        {
            assert!(
                ended.elapsed() < Duration::from_secs(5),
                "the guard was never released"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        let released_after = ended.elapsed();
        assert!(
            released_after >= Duration::from_millis(350)
                && released_after <= Duration::from_millis(1500),
            "guard released {released_after:?} after the reply to {text:?}, not about 0.5 s"
        );
        assert!(
            listener_write(&mut listener).accepted(),
            "the listener is heard again"
        );
        eprintln!(
            "{text:?} → {reply:?}: speaking seen for {spoke_for:?}, {refused} listener writes refused, guard \
             released {released_after:?} after"
        );
    }
    wait_idle(&space);
    assert_eq!(controller.terminate(Duration::from_secs(10)), Some(0));
    let _ = std::fs::remove_dir_all(dir);
}
