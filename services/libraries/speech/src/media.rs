//! The sound of any audio or video file, decoded by the `ffmpeg` program into the pipeline's format (16 kHz,
//! 16-bit, mono).
//!
//! Unlike [`crate::wav`], which refuses what is not already in that format, this converts on purpose: it is the
//! replay source for recordings made elsewhere (a phone's video of a teaching session, an mp3, an ogg), chosen
//! explicitly with `media:`.

use std::io::{ErrorKind, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use crate::wav::SAMPLE_RATE;

/// The program that decodes; found on PATH.
pub const FFMPEG: &str = "ffmpeg";

/// Why a file's sound could not be decoded.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct MediaError {
    /// The file.
    pub path: PathBuf,
    /// Why, with what ffmpeg said.
    pub message: String,
}

/// Decodes the first audio stream of `path` into 16 kHz mono int16 samples.
pub fn decode(path: &Path) -> Result<Vec<i16>, MediaError> {
    let error = |message: String| MediaError {
        path: path.to_owned(),
        message,
    };
    if !path.is_file() {
        return Err(error("no such file".to_owned()));
    }
    let rate = SAMPLE_RATE.to_string();
    let mut child = Command::new(FFMPEG)
        .args(["-nostdin", "-hide_banner", "-loglevel", "error", "-i"])
        .arg(path)
        .args(["-vn", "-sn", "-map", "0:a:0", "-ac", "1", "-ar", &rate])
        .args(["-f", "s16le", "-acodec", "pcm_s16le", "pipe:1"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| {
            error(if e.kind() == ErrorKind::NotFound {
                format!("`{FFMPEG}` is not installed (scripts/setup installs it; on Debian: apt install ffmpeg)")
            } else {
                format!("cannot start `{FFMPEG}`: {e}")
            })
        })?;
    // stderr is read on a thread so that a chatty ffmpeg cannot block on a full pipe while we read stdout.
    let stderr = child.stderr.take().map(|mut err| {
        std::thread::spawn(move || {
            let mut text = String::new();
            let _ = err.read_to_string(&mut text);
            text
        })
    });
    let mut bytes = Vec::new();
    let read = match child.stdout.take() {
        Some(mut out) => out.read_to_end(&mut bytes).map(|_| ()),
        None => Err(std::io::Error::other("no output pipe")),
    };
    let status = child.wait();
    let said = stderr
        .and_then(|h| h.join().ok())
        .map(|t| t.trim().to_owned())
        .unwrap_or_default();
    let with_said = |what: String| {
        if said.is_empty() {
            what
        } else {
            format!("{what}: {said}")
        }
    };
    if let Err(e) = read {
        return Err(error(with_said(format!("reading from {FFMPEG}: {e}"))));
    }
    match status {
        Ok(s) if s.success() => {}
        Ok(s) => {
            return Err(error(with_said(format!(
                "{FFMPEG} cannot decode its sound ({s})"
            ))))
        }
        Err(e) => return Err(error(format!("waiting for {FFMPEG}: {e}"))),
    }
    if bytes.len() < 2 {
        return Err(error(with_said("no sound in the file".to_owned())));
    }
    Ok(bytes
        .chunks_exact(2)
        .map(|b| i16::from_le_bytes([b[0], b[1]]))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Writes `path` from ffmpeg's generator `lavfi` with the output options `options`.
    fn generate(lavfi: &str, options: &[&str], path: &Path) {
        let status = Command::new(FFMPEG)
            .args(["-nostdin", "-loglevel", "error", "-f", "lavfi", "-i", lavfi])
            .args(options)
            .arg("-y")
            .arg(path)
            .status()
            .expect("ffmpeg runs (scripts/setup installs it)");
        assert!(status.success(), "ffmpeg made no {}", path.display());
    }

    /// A 1 s 440 Hz tone at 44.1 kHz stereo in `name` (its container and codec from the extension).
    fn tone(dir: &Path, name: &str) -> PathBuf {
        let path = dir.join(name);
        generate(
            "sine=frequency=440:sample_rate=44100:duration=1",
            &["-ac", "2"],
            &path,
        );
        path
    }

    #[test]
    fn any_container_becomes_16_khz_mono() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["tone.ogg", "tone.flac", "tone.mp4", "tone-44k.wav"] {
            let samples = decode(&tone(dir.path(), name)).unwrap();
            let seconds = samples.len() as f64 / f64::from(SAMPLE_RATE);
            assert!((0.95..=1.1).contains(&seconds), "{name}: {seconds} s");
            let rms = (samples.iter().map(|&s| f64::from(s).powi(2)).sum::<f64>()
                / samples.len() as f64)
                .sqrt();
            assert!(rms > 1000.0, "{name}: the tone is there (rms {rms})");
        }
    }

    #[test]
    fn missing_silent_and_unreadable_files_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let e = decode(&dir.path().join("none.mp3")).unwrap_err();
        assert!(e.to_string().ends_with("none.mp3: no such file"), "{e}");
        let junk = dir.path().join("junk.mp3");
        std::fs::write(&junk, b"not a recording").unwrap();
        let e = decode(&junk).unwrap_err().to_string();
        assert!(e.contains("junk.mp3") && e.contains("cannot decode"), "{e}");
        // A video without sound.
        let video = dir.path().join("silent.mkv");
        generate("color=c=blue:s=32x24:d=1", &["-c:v", "ffv1"], &video);
        let e = decode(&video).unwrap_err().to_string();
        assert!(e.contains("silent.mkv"), "{e}");
    }
}
