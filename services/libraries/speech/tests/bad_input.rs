//! Malformed wav files and corrupt models give errors that name the file, never a panic or an abort.

mod common;

use std::path::Path;

use speech::transcriber::{TranscribeError, Transcriber, TranscriberConfig};
use speech::wav::{self, WavError};

fn spoken(dir: &Path) -> std::path::PathBuf {
    common::utterance(dir, "cup", "This is a cup.", "en-us")
}

#[test]
fn wav_files_in_other_formats_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let good = spoken(dir.path());
    assert!(!wav::load(&good).unwrap().is_empty());
    let cases: [(&str, &[&str], &str); 4] = [
        ("u8.wav", &["-b", "8"], "8-bit"),
        ("float.wav", &["-e", "floating-point", "-b", "32"], "float"),
        ("i24.wav", &["-b", "24"], "24-bit"),
        ("44k.wav", &["-r", "44100"], "44100 Hz"),
    ];
    for (name, args, needle) in cases {
        let path = dir.path().join(name);
        common::convert(&good, &path, args);
        let err = wav::load(&path).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, WavError::Unsupported { .. }), "{name}: {msg}");
        assert!(
            msg.contains(name) && msg.contains(needle) && msg.contains("sox"),
            "{name}: {msg}"
        );
    }
}

#[test]
fn broken_wav_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let good = spoken(dir.path());
    let bytes = std::fs::read(&good).unwrap();
    let write = |name: &str, data: &[u8]| {
        let p = dir.path().join(name);
        std::fs::write(&p, data).unwrap();
        p
    };
    let header = write("header.wav", &bytes[..30]);
    let data = write("data.wav", &bytes[..bytes.len() / 2]);
    let junk: Vec<u8> = (0..5000u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    let garbage = write("garbage.wav", &junk);
    let mut riff = b"RIFF\x10\x00\x00\x00WAVEfmt ".to_vec();
    riff.extend_from_slice(&junk[..64]);
    let bad_fmt = write("badfmt.wav", &riff);
    for (path, want_truncated) in [
        (header, false),
        (data, true),
        (garbage, false),
        (bad_fmt, false),
    ] {
        let err = wav::load(&path).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains(&*path.file_name().unwrap().to_string_lossy()),
            "{msg}"
        );
        assert_eq!(
            matches!(err, WavError::Truncated { .. }),
            want_truncated,
            "{msg}"
        );
    }
}

fn load_error(path: &Path) -> TranscribeError {
    let config = TranscriberConfig {
        model: path.to_owned(),
        ..TranscriberConfig::default()
    };
    match Transcriber::load(config) {
        Ok(_) => panic!("{} loaded although it is corrupt", path.display()),
        Err(e) => e,
    }
}

#[test]
fn corrupt_models_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let junk: Vec<u8> = (0..100_000u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 11) as u8)
        .collect();
    let mut cases = vec![
        ("empty.bin", Vec::new()),
        ("garbage.bin", junk.clone()),
        ("magic-only.bin", {
            let mut v = b"lmgg".to_vec();
            v.extend_from_slice(&junk);
            v
        }),
    ];
    let real = std::fs::read(common::model()).unwrap();
    cases.push(("truncated.bin", real[..real.len() / 3].to_vec()));
    cases.push(("header-only.bin", real[..4096].to_vec()));
    let mut bad_hparams = real[..1 << 20].to_vec();
    bad_hparams[4..8].copy_from_slice(&i32::MAX.to_le_bytes());
    cases.push(("bad-hparams.bin", bad_hparams));
    let mut bad_mels = real.clone();
    // The mel filter table's row count sits right after the 11 header integers.
    bad_mels[48..52].copy_from_slice(&100_000i32.to_le_bytes());
    cases.push(("bad-mel-table.bin", bad_mels));
    for (name, bytes) in cases {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let err = load_error(&path);
        let msg = err.to_string();
        assert!(
            matches!(err, TranscribeError::ModelInvalid { .. }),
            "{name}: {msg}"
        );
        assert!(
            msg.contains(name) && msg.contains("scripts/fetch-models"),
            "{name}: {msg}"
        );
    }
}

#[test]
fn missing_model_names_the_fetch_script() {
    let err = load_error(Path::new("/nonexistent/models/ggml-tiny.en.bin"));
    assert!(matches!(err, TranscribeError::ModelMissing { .. }));
    assert!(err.to_string().contains("scripts/fetch-models"));
}
