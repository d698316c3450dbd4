//! "Not hearing itself": while a priority-2.0 guard (a one-sample sound with no expiry, as the controller writes
//! while it speaks) holds `audio`, the listener's priority-1.0 utterances are refused and replayed speech
//! produces no `text`; once the guard is released, the same replay is transcribed.

mod speech_support;

use std::time::Duration;

use blackboard::WriteOptions;
use harness::TestDomain;
use shared::payload::AudioHeader;
use shared::{clock, Audio};
use speech::transcriber::normalize;
use speech_support::*;

#[test]
fn guarded_audio_gives_no_text_until_released() {
    let scratch = Scratch::new("guard");
    let wav = record(&scratch.0, "what.wav", "What is this?");
    let source = format!("wav:{}", wav.display());

    let td = TestDomain::new("speechguard");
    let mut daemon = td.start_daemon();
    let space = observer(&td);
    let mut guard = space
        .payload_writer::<Audio>("audio")
        .expect("audio writer");
    let now = clock::now_ns();
    let held = guard
        .write_slice(
            AudioHeader::new(16_000, now, now),
            &[0i16],
            WriteOptions {
                validity: None,
                priority: 2.0,
            },
        )
        .expect("write the guard");
    assert!(held.accepted(), "{held:?}");

    let mut transcriber = start_transcriber(&td);
    std::thread::sleep(Duration::from_millis(500));
    assert!(transcriber.alive(), "the transcriber exited at start");

    // Guarded: the utterance is refused, nothing is transcribed (not even the guard's one sample).
    let mut listener = td.spawn_piped("listener", &["--source", &source, "--gap", "1.0"]);
    let (code, _) = listener.finish(Duration::from_secs(30));
    assert_eq!(code, Some(0), "a refused write is not a listener error");
    let heard = collect_text(&space, 1, Duration::from_secs(4));
    assert!(heard.is_empty(), "text while guarded: {heard:?}");
    let entry = space.entry("audio").expect("audio entry");
    assert_eq!(entry.header.priority, 2.0, "the guard still holds");
    assert_eq!(entry.header.payload_len, 1, "the guard's one sample");
    assert!(
        entry.header.refused >= 1,
        "the listener's write was refused"
    );

    // Released: the same replay is heard.
    let released = space
        .with(None, 2.0)
        .invalidate("audio")
        .expect("release the guard");
    assert!(released.accepted(), "{released:?}");
    let mut listener = td.spawn_piped("listener", &["--source", &source, "--gap", "1.0"]);
    let heard = collect_text(&space, 1, Duration::from_secs(30));
    let (code, _) = listener.finish(Duration::from_secs(30));
    assert_eq!(code, Some(0));
    assert_eq!(
        heard.iter().map(|t| normalize(t)).collect::<Vec<_>>(),
        vec!["what is this".to_owned()],
        "after the release"
    );

    assert_eq!(transcriber.terminate(Duration::from_secs(5)), Some(0));
    drop(guard);
    drop(space);
    daemon.terminate(Duration::from_secs(5));
}
