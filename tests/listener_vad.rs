//! The listener's voice-activity detectors as a user meets them: without Silero's model the default
//! (`--vad silero`) stops at start with the `scripts/fetch-models` line to run and never a panic, while
//! `--vad energy` (the paper's rule) needs no model and still cuts a replayed command into one utterance.

mod speech_support;

use std::time::{Duration, Instant};

use harness::TestDomain;
use speech_support::*;

/// The listener replaying `source`, with a model cache that holds nothing.
fn listener_without_models(
    td: &TestDomain,
    empty_cache: &std::path::Path,
    args: &[&str],
) -> std::process::Output {
    td.command("listener")
        .args(args)
        .env("WHATISTHIS_CACHE", empty_cache)
        .output()
        .expect("start listener")
}

/// A recorded command as a `wav:` source, and an empty model cache, in a scratch folder named `tag`.
fn command_and_empty_cache(tag: &str) -> (Scratch, String, std::path::PathBuf) {
    let scratch = Scratch::new(tag);
    let wav = record(&scratch.0, "what.wav", "What is this?");
    let empty = scratch.join("cache");
    std::fs::create_dir_all(&empty).expect("make the empty cache");
    let source = format!("wav:{}", wav.display());
    (scratch, source, empty)
}

#[test]
fn silero_without_its_model_names_fetch_models() {
    let (_scratch, source, empty) = command_and_empty_cache("vad-missing");
    let td = TestDomain::new("vadmissing");
    let out = listener_without_models(&td, &empty, &["--source", &source]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "panicked: {stderr}");
    assert_eq!(out.status.code(), Some(1), "stderr: {stderr}");
    for needle in [
        "silero_vad.onnx",
        "scripts/fetch-models --only silero-vad",
        "--vad energy",
    ] {
        assert!(stderr.contains(needle), "stderr lacks {needle:?}: {stderr}");
    }
}

#[test]
fn energy_needs_no_model_and_cuts_a_command() {
    let (_scratch, source, empty) = command_and_empty_cache("vad-energy");
    let td = TestDomain::new("vadenergy");
    let _daemon = td.start_daemon();
    let space = observer(&td);
    let out = listener_without_models(
        &td,
        &empty,
        &["--vad", "energy", "--source", &source, "--gap", "1.0"],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "stderr: {stderr}");
    let deadline = Instant::now() + Duration::from_secs(2);
    let entry = loop {
        match space.entry("audio") {
            Some(e) => break e,
            None if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
            None => panic!("no utterance in `audio`; listener stderr: {stderr}"),
        }
    };
    assert_eq!(entry.header.seq, 1, "one utterance, written once");
    // "What is this?" at espeak-ng's rate: about a second of speech, with 0.3 s of quiet on each side.
    let seconds = entry.header.payload_len as f64 / 16_000.0;
    assert!((0.8..3.0).contains(&seconds), "utterance of {seconds:.2} s");
}
