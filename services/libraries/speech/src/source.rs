//! Where the listener's audio comes from, as one stream of 16 kHz mono int16 chunks.
//!
//! A source is named by a string, so an agent's `--source` flag and the configuration file can pick it:
//! - `mic` (the default input device) or `mic:NAME` (the input device whose name or id is NAME);
//! - `wav:PATH[,PATH...]`: the files, replayed in real time, with silence between them and after the last;
//! - `media:PATH[,PATH...]`: the same for any audio or video file ffmpeg reads (its sound converted to 16 kHz
//!   mono), e.g. a phone's video of a teaching session.
//!
//! Both produce the same chunks ([`AudioSource::next_chunk`]), so the listener agent cannot tell them apart.

mod mic;
mod replay;

use std::path::PathBuf;
use std::str::FromStr;
use std::time::Duration;

pub use mic::MicSource;
pub use replay::WavReplay;

use crate::resample::ResampleError;
use crate::wav::WavError;

/// A parsed source string.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceSpec {
    /// A capture device: the default input (`None`) or the one with this name or id.
    Mic(Option<String>),
    /// Wav files to replay in order.
    Wav(Vec<PathBuf>),
    /// Audio or video files to replay in order, decoded by ffmpeg.
    Media(Vec<PathBuf>),
}

impl FromStr for SourceSpec {
    type Err = SourceError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |why: &str| SourceError::BadSpec {
            spec: s.to_owned(),
            why: why.to_owned(),
        };
        let (kind, rest) = match s.split_once(':') {
            Some((k, r)) => (k, Some(r)),
            None => (s, None),
        };
        match (kind, rest) {
            ("mic", None) => Ok(Self::Mic(None)),
            ("mic", Some(name)) if name.trim().is_empty() => Ok(Self::Mic(None)),
            ("mic", Some(name)) => Ok(Self::Mic(Some(name.to_owned()))),
            (kind @ ("wav" | "media"), Some(paths)) => {
                let paths: Vec<PathBuf> = paths
                    .split(',')
                    .filter(|p| !p.trim().is_empty())
                    .map(PathBuf::from)
                    .collect();
                if paths.is_empty() {
                    return Err(bad(&format!(
                        "`{kind}:` needs at least one path: `{kind}:PATH[,PATH...]`"
                    )));
                }
                Ok(if kind == "wav" {
                    Self::Wav(paths)
                } else {
                    Self::Media(paths)
                })
            }
            (kind @ ("wav" | "media"), None) => Err(bad(&format!(
                "`{kind}` needs paths: `{kind}:PATH[,PATH...]`"
            ))),
            _ => Err(bad(
                "expected `mic`, `mic:NAME`, `wav:PATH[,PATH...]` or `media:PATH[,PATH...]`",
            )),
        }
    }
}

impl std::fmt::Display for SourceSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Mic(None) => write!(f, "mic"),
            Self::Mic(Some(name)) => write!(f, "mic:{name}"),
            Self::Wav(paths) | Self::Media(paths) => {
                let joined: Vec<String> = paths.iter().map(|p| p.display().to_string()).collect();
                let kind = if matches!(self, Self::Wav(_)) {
                    "wav"
                } else {
                    "media"
                };
                write!(f, "{kind}:{}", joined.join(","))
            }
        }
    }
}

/// How a source delivers its chunks.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceOptions {
    /// Samples per chunk (1024 = 64 ms, the buffer the paper's listener reads).
    pub chunk_samples: usize,
    /// Replay: seconds of silence between files and after the last one.
    pub gap_s: f64,
    /// Replay: release chunks at the pace they would be recorded (false: as fast as they are asked for).
    pub paced: bool,
}

impl Default for SourceOptions {
    fn default() -> Self {
        Self {
            chunk_samples: 1024,
            gap_s: 1.0,
            paced: true,
        }
    }
}

/// Why a source cannot deliver audio.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The source string does not parse.
    #[error("bad audio source `{spec}`: {why}")]
    BadSpec {
        /// The string given.
        spec: String,
        /// What is wrong with it.
        why: String,
    },
    /// A replay file is unusable.
    #[error(transparent)]
    Wav(#[from] WavError),
    /// A media file's sound cannot be decoded.
    #[error(transparent)]
    Media(#[from] crate::media::MediaError),
    /// There is no usable capture device.
    #[error(
        "no sound input device ({reason}); to run without a microphone, replay recordings with \
         `--source wav:PATH[,PATH...]` (or any audio or video file with `--source media:PATH[,PATH...]`)"
    )]
    NoInputDevice {
        /// What the sound system said.
        reason: String,
    },
    /// `mic:NAME` names no device.
    #[error(
        "no input device named `{name}`; available: {available}; or replay recordings with \
         `--source wav:PATH[,PATH...]`"
    )]
    DeviceNotFound {
        /// The name asked for.
        name: String,
        /// The input devices there are, comma-separated (or "none").
        available: String,
    },
    /// The capture stream failed after it was opened.
    #[error("input device `{device}` failed: {reason}")]
    Stream {
        /// The device.
        device: String,
        /// The reason.
        reason: String,
    },
    /// Converting the device's rate to 16 kHz failed.
    #[error(transparent)]
    Resample(#[from] ResampleError),
    /// An option value that cannot work.
    #[error("bad source option: {0}")]
    BadOption(String),
}

/// A stream of 16 kHz mono int16 chunks.
pub trait AudioSource {
    /// Blocks until the next chunk is available; `Ok(None)` when a finite source has ended.
    fn next_chunk(&mut self) -> Result<Option<Vec<i16>>, SourceError>;

    /// What this source is, for logs ("mic:default (48000 Hz, resampled)", "wav:a.wav,b.wav").
    fn describe(&self) -> String;
}

/// Opens the source a spec names.
pub fn open(
    spec: &SourceSpec,
    options: &SourceOptions,
) -> Result<Box<dyn AudioSource>, SourceError> {
    if options.chunk_samples == 0 {
        return Err(SourceError::BadOption("chunk_samples must be > 0".into()));
    }
    if !(options.gap_s.is_finite() && options.gap_s >= 0.0) {
        return Err(SourceError::BadOption(format!(
            "gap_s must be a finite number >= 0, got {}",
            options.gap_s
        )));
    }
    Ok(match spec {
        SourceSpec::Mic(name) => Box::new(MicSource::open(name.as_deref(), options.chunk_samples)?),
        SourceSpec::Wav(paths) => Box::new(WavReplay::open(paths, options)?),
        SourceSpec::Media(paths) => Box::new(WavReplay::open_media(paths, options)?),
    })
}

/// How long a capture device may stay silent (no callbacks at all) before it counts as failed.
pub(crate) const STALL_LIMIT: Duration = Duration::from_secs(5);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_source_strings() {
        assert_eq!("mic".parse::<SourceSpec>().unwrap(), SourceSpec::Mic(None));
        assert_eq!("mic:".parse::<SourceSpec>().unwrap(), SourceSpec::Mic(None));
        assert_eq!(
            "mic:hw:1,0".parse::<SourceSpec>().unwrap(),
            SourceSpec::Mic(Some("hw:1,0".into()))
        );
        assert_eq!(
            "wav:a.wav,dir/b.wav".parse::<SourceSpec>().unwrap(),
            SourceSpec::Wav(vec!["a.wav".into(), "dir/b.wav".into()])
        );
        assert_eq!(
            "media:talk.mp4".parse::<SourceSpec>().unwrap(),
            SourceSpec::Media(vec!["talk.mp4".into()])
        );
        assert_eq!(
            "media:a.ogg,b.mp3"
                .parse::<SourceSpec>()
                .unwrap()
                .to_string(),
            "media:a.ogg,b.mp3"
        );
        for bad in [
            "",
            "wav",
            "wav:",
            "wav:,",
            "media",
            "media:",
            "camera:0",
            "microphone",
        ] {
            assert!(bad.parse::<SourceSpec>().is_err(), "{bad}");
        }
        let round = "wav:x.wav,y.wav".parse::<SourceSpec>().unwrap();
        assert_eq!(round.to_string(), "wav:x.wav,y.wav");
    }

    #[test]
    fn bad_options_are_refused() {
        let spec = SourceSpec::Wav(vec!["nowhere.wav".into()]);
        let zero = SourceOptions {
            chunk_samples: 0,
            ..Default::default()
        };
        assert!(matches!(open(&spec, &zero), Err(SourceError::BadOption(_))));
        let nan = SourceOptions {
            gap_s: f64::NAN,
            ..Default::default()
        };
        assert!(matches!(open(&spec, &nan), Err(SourceError::BadOption(_))));
    }
}
