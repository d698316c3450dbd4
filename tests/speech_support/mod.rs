//! Shared by the `speech_*` tests: commands recorded with espeak-ng (and sox, to 16 kHz) into a scratch
//! directory and an observer of `text` (transcripts are compared with `speech::transcriber::normalize`).
//!
//! The voice is chosen so that Whisper tiny.en hears every test sentence right: espeak-ng's British "received
//! pronunciation" voice at 145 words per minute with 50 ms between words. Without the gaps tiny.en hears "This
//! is my cup." and, with the American voice, "No, this is a model."

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use blackboard::Space;
use harness::TestDomain;
use shared::Value;

/// espeak-ng voice of the test recordings.
pub const VOICE: &str = "en-gb-x-rp";
/// Words per minute.
pub const RATE_WPM: &str = "145";
/// Pause between words, in units of 10 ms.
pub const WORD_GAP: &str = "5";

/// A directory removed when dropped.
pub struct Scratch(pub PathBuf);

impl Scratch {
    /// A fresh directory named after the test.
    pub fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("wit-speech-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create a scratch directory");
        Self(dir)
    }

    /// A path inside it.
    pub fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn run(cmd: &mut Command, what: &str) {
    let out = cmd.output().unwrap_or_else(|e| {
        panic!("cannot run {what}: {e} (scripts/setup installs espeak-ng and sox)")
    });
    assert!(
        out.status.success(),
        "{what} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Records `text` with espeak-ng and converts it with sox to `dir/name` as 16 kHz 16-bit mono.
pub fn record(dir: &Path, name: &str, text: &str) -> PathBuf {
    let raw = dir.join(format!("{name}.espeak.wav"));
    let out = dir.join(name);
    run(
        Command::new("espeak-ng")
            .args(["-v", VOICE, "-s", RATE_WPM, "-g", WORD_GAP, "-w"])
            .arg(&raw)
            .arg(text),
        "espeak-ng",
    );
    run(
        Command::new("sox")
            .arg(&raw)
            .args(["-r", "16000", "-c", "1", "-b", "16"])
            .arg(&out),
        "sox",
    );
    let _ = std::fs::remove_file(&raw);
    out
}

/// A client of the test's blackboard.
pub fn observer(td: &TestDomain) -> Space {
    td.client("observer")
}

/// Every `text` written within `within`, in order, or until `count` have been seen. Polls the entry's
/// sequence number every 10 ms; the transcriber writes at most one transcript per utterance, seconds apart.
pub fn collect_text(space: &Space, count: usize, within: Duration) -> Vec<String> {
    let start = Instant::now();
    let mut last_seq = space.entry("text").map_or(0, |e| e.header.seq);
    let mut seen = Vec::new();
    while seen.len() < count && start.elapsed() < within {
        if let Some(e) = space.entry("text") {
            if e.header.seq != last_seq {
                last_seq = e.header.seq;
                if let Ok(Some(Value::Text(t))) = space.read("text") {
                    seen.push(t);
                }
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    seen
}

/// The transcriber, started and given time to load its model.
pub fn start_transcriber(td: &TestDomain) -> harness::Proc {
    td.spawn_piped("transcriber", &["--threads", "1"])
}
