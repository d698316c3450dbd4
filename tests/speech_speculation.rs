//! "Answering sooner": the listener offers each utterance on `audio/candidate` as soon as its pause begins and the
//! transcriber starts on it, but `text` is written only when `audio` confirms the pause, exactly once per
//! utterance. A candidate that speech overtook (a pause shorter than the 0.3 s rule) is never written: the whole
//! utterance is heard as one text. (The guard against hearing itself: tests/speech_guard.rs.)

mod speech_support;

use std::path::Path;
use std::time::{Duration, Instant};

use harness::TestDomain;
use shared::{Audio, Value};
use speech::transcriber::normalize;
use speech::vad::rms;
use speech::wav;
use speech_support::*;

/// What the board showed while a replay ran.
struct Heard {
    texts: Vec<String>,
    /// The `candidate` field of each utterance written to `audio`.
    confirmed: Vec<u32>,
    /// Candidates accepted on `audio/candidate`.
    candidates: u64,
    /// The transcriber's log.
    log: String,
}

/// Replays `wav` through the real listener and transcriber and watches `text`, `audio` and `audio/candidate`.
fn replay(tag: &str, scratch: &Scratch, wav: &Path) -> Heard {
    let td = TestDomain::new(tag);
    let mut daemon = td.start_daemon();
    let space = observer(&td);
    let log = scratch.join("transcriber.log");
    let mut transcriber = td.spawn_logged("transcriber", &["--threads", "1"], &log);
    std::thread::sleep(Duration::from_millis(500));
    assert!(transcriber.alive(), "the transcriber exited at start");

    let mut audio = space
        .payload_reader::<Audio>("audio")
        .expect("audio reader");
    let source = format!("wav:{}", wav.display());
    let mut listener = td.spawn_piped("listener", &["--source", &source, "--gap", "1.0"]);
    let mut heard = Heard {
        texts: Vec::new(),
        confirmed: Vec::new(),
        candidates: 0,
        log: String::new(),
    };
    let (mut text_seq, mut audio_seq) = (0, (0, 0));
    // Past the replay's end (its gap), long enough for a second, wrong text to show.
    let mut until = Instant::now() + Duration::from_secs(60);
    while Instant::now() < until {
        if let Some(e) = space.entry("text").filter(|e| e.header.seq != text_seq) {
            text_seq = e.header.seq;
            if let Ok(Some(Value::Text(t))) = space.read("text") {
                heard.texts.push(t);
            }
        }
        if let Ok(Some(view)) = audio.latest() {
            let h = *view.header();
            if (h.tag.origin, h.tag.seq) != audio_seq {
                audio_seq = (h.tag.origin, h.tag.seq);
                heard.confirmed.push(h.candidate);
            }
        }
        if let Some(e) = space.entry("audio/candidate") {
            heard.candidates = e.header.seq;
        }
        if !listener.alive() && until > Instant::now() + Duration::from_secs(2) {
            until = Instant::now() + Duration::from_secs(2);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let (code, _) = listener.finish(Duration::from_secs(30));
    assert_eq!(code, Some(0), "the listener must exit 0 after its replay");
    assert_eq!(transcriber.terminate(Duration::from_secs(5)), Some(0));
    heard.log = std::fs::read_to_string(&log).unwrap_or_default();
    drop(audio);
    drop(space);
    daemon.terminate(Duration::from_secs(5));
    td.assert_nothing_left();
    heard
}

/// `samples` without the quiet (64 ms chunks the paper's energy rule calls silence) at its start and end.
fn trimmed(samples: &[i16]) -> &[i16] {
    let loud = |c: &[i16]| rms(c) > 300.0;
    let chunks: Vec<&[i16]> = samples.chunks(1024).collect();
    let first = chunks.iter().position(|c| loud(c)).expect("some speech");
    let last = chunks.iter().rposition(|c| loud(c)).expect("some speech");
    &samples[first * 1024..(last * 1024 + chunks[last].len())]
}

#[test]
fn a_confirmed_candidate_gives_exactly_one_text() {
    let scratch = Scratch::new("speculation-one");
    let wav = record(&scratch.0, "what.wav", "What is this?");
    let heard = replay("specone", &scratch, &wav);
    assert_eq!(
        heard.texts.iter().map(|t| normalize(t)).collect::<Vec<_>>(),
        vec!["what is this".to_owned()],
        "one text, right: {}",
        heard.log
    );
    assert_eq!(heard.candidates, 1, "one pause began");
    assert_eq!(
        heard.confirmed,
        vec![1],
        "the utterance confirms candidate 1"
    );
    assert!(
        heard.log.contains("on its candidate"),
        "the transcript was the candidate's, made before the pause was confirmed: {}",
        heard.log
    );
}

#[test]
fn speech_that_resumes_overtakes_the_candidate() {
    let scratch = Scratch::new("speculation-resume");
    let first = wav::load(&record(&scratch.0, "a.wav", "This is a cup.")).expect("read a.wav");
    let second =
        wav::load(&record(&scratch.0, "b.wav", "No, this is a bottle.")).expect("read b.wav");
    // A 0.2 s pause: long enough to offer a candidate (one quiet chunk), shorter than the 0.3 s rule (six).
    let mut joined = vec![0i16; 8000];
    joined.extend_from_slice(trimmed(&first));
    joined.extend(std::iter::repeat_n(0i16, 3200));
    joined.extend_from_slice(trimmed(&second));
    joined.extend(std::iter::repeat_n(0i16, 8000));
    let wav_path = scratch.join("joined.wav");
    wav::write(&wav_path, &joined, wav::SAMPLE_RATE).expect("write joined.wav");

    let heard = replay("specresume", &scratch, &wav_path);
    assert_eq!(
        heard.texts.len(),
        1,
        "one text for one utterance: {:?}",
        heard.texts
    );
    let text = normalize(&heard.texts[0]);
    assert!(
        text.contains("cup") && text.contains("bottle"),
        "the whole utterance, not its first candidate: {text:?}"
    );
    // Quiet chunks between words begin pauses too; the 0.2 s one surely does.
    assert!(
        heard.candidates >= 2,
        "a candidate before the end: {}",
        heard.candidates
    );
    assert_eq!(
        heard.confirmed,
        vec![heard.candidates as u32],
        "the utterance confirms the last candidate only"
    );
}
