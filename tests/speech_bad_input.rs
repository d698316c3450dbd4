//! Bad input to the speech programs as a user meets it: wav files that are not 16 kHz 16-bit PCM, files that are
//! not wav at all, a corrupt Whisper model, and a machine without a sound device. Each is a clear message naming
//! the file (or the way out), a non-zero exit status, and never a panic.

mod speech_support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use harness::{Output, TestDomain};
use speech_support::*;

/// `sox GOOD ARGS… OUT`: the good recording converted to a format the pipeline refuses.
fn convert(good: &Path, out: &Path, args: &[&str]) -> PathBuf {
    let status = Command::new("sox")
        .arg(good)
        .args(args)
        .arg(out)
        .status()
        .expect("run sox");
    assert!(status.success(), "sox {args:?}");
    out.to_owned()
}

/// Bad wav files and the words their error must contain.
fn bad_wavs(dir: &Path) -> Vec<(PathBuf, &'static str)> {
    let good = record(dir, "good.wav", "What is this?");
    let bytes = std::fs::read(&good).expect("read the recording");
    let junk = dir.join("junk.wav");
    std::fs::write(&junk, b"this is not a wav file, only words").expect("write");
    let header_only = dir.join("header-only.wav");
    std::fs::write(&header_only, &bytes[..30]).expect("write");
    let cut = dir.join("cut.wav");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    vec![
        (junk, "not a valid PCM wav file"),
        (header_only, "not a valid PCM wav file"),
        (cut, "truncated"),
        (
            convert(&good, &dir.join("eight-bit.wav"), &["-b", "8"]),
            "8-bit",
        ),
        (
            convert(
                &good,
                &dir.join("float.wav"),
                &["-e", "floating-point", "-b", "32"],
            ),
            "float",
        ),
        (
            convert(&good, &dir.join("24-bit.wav"), &["-b", "24"]),
            "24-bit",
        ),
        (
            convert(&good, &dir.join("44k.wav"), &["-r", "44100"]),
            "sample rate 44100 Hz",
        ),
        (dir.join("missing.wav"), "cannot read"),
    ]
}

fn assert_clear_failure(out: &Output, what: &str, needles: &[&str]) {
    assert!(
        !out.stderr.contains("panicked"),
        "{what}: panicked: {}",
        out.stderr
    );
    assert!(
        matches!(out.code, Some(c) if c != 0),
        "{what}: exit {:?}, expected a failure; stderr: {}",
        out.code,
        out.stderr
    );
    for n in needles {
        assert!(
            out.stderr.contains(n),
            "{what}: stderr lacks {n:?}: {}",
            out.stderr
        );
    }
}

/// Corrupt copies of the real model: cut to a third, cut inside the header, and random bytes.
fn bad_models(dir: &Path) -> Vec<PathBuf> {
    let real = speech_model();
    let bytes = std::fs::read(&real).expect("read the Whisper model");
    let third = dir.join("third.bin");
    std::fs::write(&third, &bytes[..bytes.len() / 3]).expect("write");
    let head = dir.join("head.bin");
    std::fs::write(&head, &bytes[..40]).expect("write");
    let noise = dir.join("noise.bin");
    let junk: Vec<u8> = (0..100_000u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    std::fs::write(&noise, junk).expect("write");
    vec![third, head, noise]
}

fn speech_model() -> PathBuf {
    let p = shared::paths::models_dir().join("ggml-tiny.en.bin");
    assert!(
        p.exists(),
        "{} is missing: run scripts/fetch-models",
        p.display()
    );
    p
}

#[test]
fn transcribe_refuses_bad_wavs_by_name() {
    let scratch = Scratch::new("badwav-transcribe");
    let td = TestDomain::new("speechbadtr");
    for (wav, needle) in bad_wavs(&scratch.0) {
        let name = wav
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        let out = td.run("transcribe", &[&wav.display().to_string()]);
        assert_clear_failure(&out, &name, &[&name, needle]);
    }
}

#[test]
fn transcribe_refuses_media_it_cannot_decode_by_name() {
    let scratch = Scratch::new("badmedia-transcribe");
    let td = TestDomain::new("speechbadmd");
    let junk = scratch.0.join("junk.mp4");
    std::fs::write(&junk, b"not a recording").expect("write");
    let out = td.run("transcribe", &[&junk.display().to_string()]);
    assert_clear_failure(&out, "junk.mp4", &["junk.mp4", "ffmpeg"]);
    let missing = scratch.0.join("none.ogg");
    let out = td.run("transcribe", &[&missing.display().to_string()]);
    assert_clear_failure(&out, "none.ogg", &["none.ogg", "no such file"]);
    let out = td.run("listener", &["--source", "media:"]);
    assert_clear_failure(&out, "listener --source media:", &["media:PATH"]);
}

#[test]
fn transcribe_and_transcriber_refuse_corrupt_models() {
    let scratch = Scratch::new("badmodel");
    let wav = record(&scratch.0, "good.wav", "What is this?");
    let wav = wav.display().to_string();
    let td = TestDomain::new("speechbadmod");
    for model in bad_models(&scratch.0) {
        let m = model.display().to_string();
        let out = td.run("transcribe", &["--model", &m, &wav]);
        assert_clear_failure(
            &out,
            &format!("transcribe --model {m}"),
            &[&m, "Whisper model"],
        );
        // The agent loads its model before it connects: no daemon is needed to see the error.
        let out = td.run("transcriber", &["--model", &m]);
        assert_clear_failure(
            &out,
            &format!("transcriber --model {m}"),
            &[&m, "Whisper model"],
        );
    }
    let missing = scratch.join("missing.bin").display().to_string();
    let out = td.run("transcribe", &["--model", &missing, &wav]);
    assert_clear_failure(&out, "missing model", &[&missing, "scripts/fetch-models"]);
}

#[test]
fn listener_refuses_bad_wavs_by_name() {
    let scratch = Scratch::new("badwav-listener");
    let td = TestDomain::new("speechbadli");
    let good = scratch.join("good.wav");
    for (wav, needle) in bad_wavs(&scratch.0) {
        let name = wav
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        // A good file first: every file is checked before anything plays.
        let source = format!("wav:{},{}", good.display(), wav.display());
        let out = td.run("listener", &["--source", &source]);
        assert_clear_failure(&out, &name, &[&name, needle]);
    }
    for bad in ["wav:", "camera:0", "speaker"] {
        let out = td.run("listener", &["--source", bad]);
        assert_clear_failure(&out, bad, &["bad audio source", "wav:PATH"]);
    }
}

/// Without a capture device the listener says how to replay recordings instead. On a machine with a working
/// microphone the listener runs; then this only checks that it does not fail.
#[test]
fn listener_without_a_sound_device_names_the_wav_source() {
    let td = TestDomain::new("speechnomic");
    let _daemon = td.start_daemon();
    for source in ["mic", "mic:no-such-device-here"] {
        let mut p = td
            .command("listener")
            .args(["--source", source])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("start listener");
        let mut stderr = p.stderr.take().expect("stderr");
        let reader = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = std::io::Read::read_to_string(&mut stderr, &mut s);
            s
        });
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        let code = loop {
            match p.try_wait() {
                Ok(Some(status)) => break status.code(),
                Ok(None) if std::time::Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                _ => {
                    let _ = p.kill();
                    let _ = p.wait();
                    break None;
                }
            }
        };
        let stderr = reader.join().unwrap_or_default();
        assert!(!stderr.contains("panicked"), "{source}: {stderr}");
        if code.is_none() && source == "mic" {
            // A microphone is there and the listener was capturing.
            continue;
        }
        assert!(
            matches!(code, Some(c) if c != 0),
            "{source}: exit {code:?}: {stderr}"
        );
        assert!(
            stderr.contains("--source wav:PATH"),
            "{source}: the error must name the wav source: {stderr}"
        );
    }
}
