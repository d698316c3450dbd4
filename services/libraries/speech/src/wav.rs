//! Loading and writing wav files in the one format the speech pipeline uses: 16 kHz, 16-bit PCM, mono.
//!
//! Loading is strict on purpose. Only integer PCM with 16 bits per sample is accepted (8, 24 and 32-bit integer
//! and float files are refused), because a silent conversion would hide a recording made with the wrong settings
//! and the energy threshold of the segmenter is defined on int16 amplitudes. Stereo is accepted and averaged to
//! mono (nothing is lost for speech, and many recorders write two identical channels); more than two channels is
//! refused. The sample rate must be 16 kHz: a file at another rate is refused with the `sox` command that converts
//! it, rather than resampled here, so that what a test or benchmark feeds the recogniser is exactly the file on
//! disk. (The microphone path resamples, because a device's rate is not the user's choice.)

use std::io::Read;
use std::path::{Path, PathBuf};

/// The sample rate of every buffer in this crate, in Hz (Whisper's rate).
pub const SAMPLE_RATE: u32 = 16_000;

/// Why a wav file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum WavError {
    /// The file could not be opened or read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The bytes are not a wav file hound can parse (bad header, garbage, unsupported encoding).
    #[error("{path}: not a valid PCM wav file: {reason}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// What the parser found wrong.
        reason: String,
    },
    /// The data chunk ends before the number of samples its header promises.
    #[error("{path}: truncated: the data ends after {read} of {expected} samples")]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Samples read before the end.
        read: usize,
        /// Samples announced by the header.
        expected: usize,
    },
    /// A valid wav file in a format this pipeline does not take.
    #[error(
        "{path}: unsupported format: {found}; need 16 kHz 16-bit PCM mono \
         (convert with `sox IN.wav -r 16000 -c 1 -b 16 OUT.wav`)"
    )]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// The format found, in words.
        found: String,
    },
    /// Writing a wav file failed.
    #[error("{path}: cannot write wav: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The reason.
        reason: String,
    },
}

/// Loads a wav file as 16 kHz mono int16 samples, refusing anything else (see the module documentation).
pub fn load(path: &Path) -> Result<Vec<i16>, WavError> {
    let file = std::fs::File::open(path).map_err(|source| WavError::Io {
        path: path.to_owned(),
        source,
    })?;
    decode(std::io::BufReader::new(file), path)
}

/// Decodes wav bytes from any reader with the rules of [`load`]; `path` only names the source in errors.
pub fn decode<R: Read>(reader: R, path: &Path) -> Result<Vec<i16>, WavError> {
    let reader = hound::WavReader::new(reader).map_err(|e| malformed(path, e))?;
    let spec = reader.spec();
    check_spec(&spec, path)?;
    let expected = reader.len() as usize;
    let channels = usize::from(spec.channels);
    // The header's length may be a lie (a 44-byte file can claim 4 GB): reserve at most about a minute of
    // 16 kHz audio up front and let a real long file grow the buffer.
    let mut interleaved = Vec::with_capacity(expected.min(1 << 20));
    for sample in reader.into_samples::<i16>() {
        match sample {
            Ok(s) => interleaved.push(s),
            Err(hound::Error::IoError(e)) if is_short_read(&e) => {
                return Err(WavError::Truncated {
                    path: path.to_owned(),
                    read: interleaved.len(),
                    expected,
                });
            }
            Err(e) => return Err(malformed(path, e)),
        }
    }
    Ok(downmix(&interleaved, channels))
}

/// Decodes a wav *stream* of 16-bit PCM at any rate, as programs write to a pipe: their header cannot know the
/// length and announces a placeholder, so the data simply ends. Returns mono samples and the sample rate.
pub fn decode_stream<R: Read>(reader: R, name: &Path) -> Result<(Vec<i16>, u32), WavError> {
    let reader = hound::WavReader::new(reader).map_err(|e| malformed(name, e))?;
    let spec = reader.spec();
    let rate16k = hound::WavSpec {
        sample_rate: SAMPLE_RATE,
        ..spec
    };
    check_spec(&rate16k, name)?;
    let mut interleaved = Vec::new();
    for sample in reader.into_samples::<i16>() {
        match sample {
            Ok(s) => interleaved.push(s),
            Err(hound::Error::IoError(e)) if is_short_read(&e) => break,
            Err(e) => return Err(malformed(name, e)),
        }
    }
    Ok((
        downmix(&interleaved, usize::from(spec.channels)),
        spec.sample_rate,
    ))
}

/// Checks the header: integer PCM, 16 bits, 1 or 2 channels, 16 kHz.
fn check_spec(spec: &hound::WavSpec, path: &Path) -> Result<(), WavError> {
    let unsupported = |found: String| WavError::Unsupported {
        path: path.to_owned(),
        found,
    };
    match spec.sample_format {
        hound::SampleFormat::Float => {
            return Err(unsupported(format!(
                "{}-bit float samples",
                spec.bits_per_sample
            )))
        }
        hound::SampleFormat::Int if spec.bits_per_sample != 16 => {
            return Err(unsupported(format!(
                "{}-bit integer samples",
                spec.bits_per_sample
            )))
        }
        hound::SampleFormat::Int => {}
    }
    if !(1..=2).contains(&spec.channels) {
        return Err(unsupported(format!("{} channels", spec.channels)));
    }
    if spec.sample_rate != SAMPLE_RATE {
        return Err(unsupported(format!("sample rate {} Hz", spec.sample_rate)));
    }
    Ok(())
}

/// Averages interleaved frames to mono; a lone trailing sample of an incomplete frame is dropped.
fn downmix(interleaved: &[i16], channels: usize) -> Vec<i16> {
    if channels <= 1 {
        return interleaved.to_vec();
    }
    interleaved
        .chunks_exact(channels)
        .map(|frame| {
            let sum: i32 = frame.iter().map(|&s| i32::from(s)).sum();
            // The mean of i16 values always fits an i16.
            (sum / channels as i32) as i16
        })
        .collect()
}

/// hound reports a short read as `UnexpectedEof` or as its own "Failed to read enough bytes." error.
fn is_short_read(e: &std::io::Error) -> bool {
    e.kind() == std::io::ErrorKind::UnexpectedEof || e.to_string().contains("read enough bytes")
}

fn malformed(path: &Path, e: hound::Error) -> WavError {
    match e {
        hound::Error::IoError(source) if is_short_read(&source) => WavError::Malformed {
            path: path.to_owned(),
            reason: "the file ends inside its header".to_owned(),
        },
        hound::Error::IoError(source) => WavError::Io {
            path: path.to_owned(),
            source,
        },
        hound::Error::Unsupported => WavError::Unsupported {
            path: path.to_owned(),
            found: "a non-PCM encoding (compressed or extensible format hound cannot read)"
                .to_owned(),
        },
        other => WavError::Malformed {
            path: path.to_owned(),
            reason: other.to_string(),
        },
    }
}

/// Writes mono int16 samples as a 16-bit PCM wav file at `sample_rate`.
pub fn write(path: &Path, samples: &[i16], sample_rate: u32) -> Result<(), WavError> {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let fail = |e: hound::Error| WavError::Write {
        path: path.to_owned(),
        reason: e.to_string(),
    };
    let mut writer = hound::WavWriter::create(path, spec).map_err(fail)?;
    for &s in samples {
        writer.write_sample(s).map_err(fail)?;
    }
    writer.finalize().map_err(fail)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_spec(path: &Path, spec: hound::WavSpec, n: usize) {
        let mut w = hound::WavWriter::create(path, spec).unwrap();
        for i in 0..n {
            match (spec.sample_format, spec.bits_per_sample) {
                (hound::SampleFormat::Float, _) => w.write_sample(0.1f32).unwrap(),
                (_, 8) => w.write_sample((i % 100) as i8).unwrap(),
                (_, 16) => w.write_sample((i % 1000) as i16).unwrap(),
                _ => w.write_sample(i as i32).unwrap(),
            }
        }
        w.finalize().unwrap();
    }

    fn spec(rate: u32, bits: u16, fmt: hound::SampleFormat, channels: u16) -> hound::WavSpec {
        hound::WavSpec {
            channels,
            sample_rate: rate,
            bits_per_sample: bits,
            sample_format: fmt,
        }
    }

    #[test]
    fn round_trip_mono() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.wav");
        let samples: Vec<i16> = (0..1600).map(|i| (i * 7 % 3000) as i16 - 1500).collect();
        write(&p, &samples, SAMPLE_RATE).unwrap();
        assert_eq!(load(&p).unwrap(), samples);
    }

    #[test]
    fn stereo_is_averaged() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.wav");
        let mut w =
            hound::WavWriter::create(&p, spec(16_000, 16, hound::SampleFormat::Int, 2)).unwrap();
        for (l, r) in [(100i16, 300i16), (-1000, 1000), (i16::MAX, i16::MAX)] {
            w.write_sample(l).unwrap();
            w.write_sample(r).unwrap();
        }
        w.finalize().unwrap();
        assert_eq!(load(&p).unwrap(), vec![200, 0, i16::MAX]);
    }

    #[test]
    fn refuses_other_formats() {
        use hound::SampleFormat::{Float, Int};
        let dir = tempfile::tempdir().unwrap();
        let cases = [
            ("f32.wav", spec(16_000, 32, Float, 1), "32-bit float"),
            ("u8.wav", spec(16_000, 8, Int, 1), "8-bit integer"),
            ("i24.wav", spec(16_000, 24, Int, 1), "24-bit integer"),
            ("i32.wav", spec(16_000, 32, Int, 1), "32-bit integer"),
            ("44k.wav", spec(44_100, 16, Int, 1), "44100 Hz"),
            ("4ch.wav", spec(16_000, 16, Int, 4), "4 channels"),
        ];
        for (name, s, needle) in cases {
            let p = dir.path().join(name);
            write_spec(&p, s, 64);
            let err = load(&p).unwrap_err();
            assert!(matches!(err, WavError::Unsupported { .. }), "{name}: {err}");
            let msg = err.to_string();
            assert!(msg.contains(needle) && msg.contains(name), "{name}: {msg}");
        }
    }

    #[test]
    fn truncated_data_and_header_and_garbage() {
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("good.wav");
        write(&good, &vec![5i16; 1000], SAMPLE_RATE).unwrap();
        let bytes = std::fs::read(&good).unwrap();

        let cut = dir.path().join("cut.wav");
        std::fs::write(&cut, &bytes[..bytes.len() - 501]).unwrap();
        let r = load(&cut);
        assert!(matches!(r, Err(WavError::Truncated { .. })), "{r:?}");

        let head = dir.path().join("head.wav");
        std::fs::write(&head, &bytes[..20]).unwrap();
        assert!(matches!(load(&head), Err(WavError::Malformed { .. })));

        let junk = dir.path().join("junk.wav");
        std::fs::write(&junk, b"this is not a wav file at all, just words").unwrap();
        assert!(matches!(load(&junk), Err(WavError::Malformed { .. })));

        let empty = dir.path().join("empty.wav");
        std::fs::write(&empty, b"").unwrap();
        assert!(matches!(load(&empty), Err(WavError::Malformed { .. })));

        let missing = dir.path().join("missing.wav");
        assert!(matches!(load(&missing), Err(WavError::Io { .. })));
    }
}
