//! Speech end to end through the real processes: the daemon, `listener --source wav:a.wav,b.wav,c.wav` and
//! `transcriber` turn espeak-ng recordings of the scenario's three commands, made by this test, into `text`
//! entries that say the same thing (ignoring case and punctuation).

mod speech_support;

use std::time::Duration;

use harness::TestDomain;
use speech::transcriber::normalize;
use speech_support::*;

const COMMANDS: [&str; 3] = ["This is a cup.", "What is this?", "No, this is a bottle."];

#[test]
fn recorded_commands_become_text() {
    let scratch = Scratch::new("pipeline");
    let wavs: Vec<String> = COMMANDS
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let name = format!("{}.wav", ['a', 'b', 'c'][i]);
            record(&scratch.0, &name, c).display().to_string()
        })
        .collect();

    let td = TestDomain::new("speechpipe");
    let mut daemon = td.start_daemon();
    let space = observer(&td);
    let mut transcriber = start_transcriber(&td);
    // The transcriber also takes an utterance written before it listened, but a head start keeps the test
    // about what it tests.
    std::thread::sleep(Duration::from_millis(500));
    assert!(transcriber.alive(), "the transcriber exited at start");

    let source = format!("wav:{}", wavs.join(","));
    let mut listener = td.spawn_piped("listener", &["--source", &source, "--gap", "1.0"]);
    let heard = collect_text(&space, COMMANDS.len(), Duration::from_secs(60));
    // The replay ends by itself after the last file and its gap.
    let (code, _) = listener.finish(Duration::from_secs(30));
    assert_eq!(code, Some(0), "the listener must exit 0 after its replay");

    let expected: Vec<String> = COMMANDS.iter().map(|c| normalize(c)).collect();
    let got: Vec<String> = heard.iter().map(|t| normalize(t)).collect();
    assert_eq!(got, expected, "transcripts {heard:?}");

    assert_eq!(transcriber.terminate(Duration::from_secs(5)), Some(0));
    drop(space);
    daemon.terminate(Duration::from_secs(5));
    td.assert_nothing_left();
}
