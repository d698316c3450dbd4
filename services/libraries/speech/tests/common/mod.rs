//! Helpers shared by the integration tests: test speech made with espeak-ng, and the Whisper model.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The three commands of the paper's dialogue, and the espeak-ng voice each is synthesized with.
///
/// `en-us` is the recipe in the project's notes. Whisper tiny.en hears en-us "bottle" as "model" at every rate
/// tried (120–150 wpm) and with the full 30-second window too, so that sentence uses the British RP voice,
/// which it transcribes exactly.
pub const COMMANDS: [(&str, &str, &str); 3] = [
    ("cup", "This is a cup.", "en-us"),
    ("what", "What is this?", "en-us"),
    ("bottle", "No, this is a bottle.", "en-gb-x-rp"),
];

fn run(cmd: &mut Command, what: &str) {
    let status = cmd.status().unwrap_or_else(|e| {
        panic!("cannot run {what} ({e}): install espeak-ng and sox (scripts/setup does)")
    });
    assert!(status.success(), "{what} failed: {status}");
}

/// Synthesizes `text` as `dir/NAME.wav`, 16 kHz 16-bit mono: `espeak-ng -v VOICE -s 130 -g 8` then
/// `sox -r 16000 -c 1 -b 16 … pad 0.3 0.3`.
pub fn utterance(dir: &Path, name: &str, text: &str, voice: &str) -> PathBuf {
    let raw = dir.join(format!("{name}-espeak.wav"));
    let out = dir.join(format!("{name}.wav"));
    run(
        Command::new("espeak-ng")
            .args(["-v", voice, "-s", "130", "-g", "8", "-w"])
            .arg(&raw)
            .arg(text),
        "espeak-ng",
    );
    run(
        Command::new("sox")
            .arg(&raw)
            .args(["-r", "16000", "-c", "1", "-b", "16"])
            .arg(&out)
            .args(["pad", "0.3", "0.3"]),
        "sox",
    );
    out
}

/// Converts a wav with sox, e.g. `convert(src, dst, &["-b", "8"])`.
pub fn convert(src: &Path, dst: &Path, args: &[&str]) {
    run(Command::new("sox").arg(src).args(args).arg(dst), "sox");
}

/// The Whisper model the project fetches; fails the test with the script to run when it is missing.
pub fn model() -> PathBuf {
    let path = speech::transcriber::default_model_path();
    assert!(
        path.exists(),
        "Whisper model {} is missing: run scripts/fetch-models",
        path.display()
    );
    path
}

/// The project's transcriber (default settings) on [`model`].
pub fn transcriber() -> speech::transcriber::Transcriber {
    let config = speech::transcriber::TranscriberConfig {
        model: model(),
        ..speech::transcriber::TranscriberConfig::default()
    };
    match speech::transcriber::Transcriber::load(config) {
        Ok(t) => t,
        Err(e) => panic!("{e}"),
    }
}
