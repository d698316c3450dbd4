//! The `transcribe` tool as a user runs it: transcripts on stdout, bad input named on stderr, never a panic.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn transcribe(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_transcribe"))
        .args(args)
        .output()
        .unwrap()
}

fn model() -> PathBuf {
    let path = speech::transcriber::default_model_path();
    assert!(
        path.exists(),
        "Whisper model {} is missing: run scripts/fetch-models",
        path.display()
    );
    path
}

fn cup(dir: &Path) -> PathBuf {
    let raw = dir.join("raw.wav");
    let out = dir.join("cup.wav");
    let ok = Command::new("espeak-ng")
        .args(["-v", "en-us", "-s", "130", "-g", "8", "-w"])
        .arg(&raw)
        .arg("This is a cup.")
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
        && Command::new("sox")
            .arg(&raw)
            .args(["-r", "16000", "-c", "1", "-b", "16"])
            .arg(&out)
            .args(["pad", "0.3", "0.3"])
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
    assert!(
        ok,
        "espeak-ng and sox are needed (scripts/setup installs them)"
    );
    out
}

#[test]
fn prints_path_tab_transcript_and_reports_bad_files() {
    let model = model();
    let dir = tempfile::tempdir().unwrap();
    let good = cup(dir.path());
    let junk = dir.path().join("junk.wav");
    std::fs::write(&junk, b"not audio").unwrap();
    let out = transcribe(&[
        "--model".as_ref(),
        model.as_os_str(),
        good.as_os_str(),
        junk.as_os_str(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "a bad file must make the exit status non-zero"
    );
    let line = stdout.lines().next().unwrap_or_default();
    let (path, text) = line.split_once('\t').unwrap_or_default();
    assert_eq!(path, good.display().to_string());
    assert_eq!(
        text.trim_end_matches('.').to_lowercase(),
        "this is a cup",
        "{stdout}"
    );
    assert!(
        stderr.contains("junk.wav") && !stderr.contains("panicked"),
        "{stderr}"
    );

    let json = transcribe(&[
        "--json".as_ref(),
        "--model".as_ref(),
        model.as_os_str(),
        good.as_os_str(),
    ]);
    assert!(json.status.success());
    let line = String::from_utf8_lossy(&json.stdout);
    assert!(
        line.contains("\"text\"") && line.contains("\"transcribe_s\""),
        "{line}"
    );
}

#[test]
fn corrupt_model_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("ggml-broken.bin");
    std::fs::write(&model, vec![7u8; 4096]).unwrap();
    let wav = dir.path().join("any.wav");
    let out = transcribe(&["--model".as_ref(), model.as_os_str(), wav.as_os_str()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("ggml-broken.bin") && stderr.contains("scripts/fetch-models"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn missing_wav_and_no_arguments() {
    let model = model();
    let out = transcribe(&[
        "--model".as_ref(),
        model.as_os_str(),
        "/nonexistent/x.wav".as_ref(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("/nonexistent/x.wav") && !stderr.contains("panicked"),
        "{stderr}"
    );
    let none = transcribe(&[]);
    assert!(!none.status.success());
}

#[test]
fn a_speech_set_is_scored_with_the_project_and_the_reference() {
    let model = model();
    let dir = tempfile::tempdir().unwrap();
    let good = cup(dir.path());
    let file = good.file_name().unwrap().to_string_lossy().into_owned();
    // The second clip's reference is not what is said: two of its four words are wrong.
    let tsv = format!("file\ttext\n{file}\tThis is a cup.\n{file}\tThis was the cup.\n");
    std::fs::write(dir.path().join("clips.tsv"), tsv).unwrap();
    for extra in [None, Some("--defaults")] {
        let mut args = vec![
            "--model".as_ref(),
            model.as_os_str(),
            "--data".as_ref(),
            dir.path().as_os_str(),
        ];
        args.extend(extra.map(std::ffi::OsStr::new));
        let out = transcribe(&args);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{extra:?}: {stdout}");
        assert!(stdout.contains("  said:  This was the cup."), "{stdout}");
        let total = stdout.lines().last().unwrap_or_default();
        assert!(
            total.starts_with("total\t25.0 % (2/8)"),
            "{extra:?}: {stdout}"
        );
    }
    let missing = transcribe(&[
        "--model".as_ref(),
        model.as_os_str(),
        "--data".as_ref(),
        dir.path().join("none").as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&missing.stderr);
    assert!(!missing.status.success());
    assert!(
        stderr.contains("clips.tsv") && !stderr.contains("panicked"),
        "{stderr}"
    );
}
