//! How the controller's replies are voiced: espeak-ng through `speech::voice`, with a choice of where the sound
//! goes. Every choice blocks for the length of the synthesized sound, so `speaking` and the listener guard
//! last exactly as long as the sentence would be heard.

use std::path::PathBuf;
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use speech::voice::{Fallback, Output, Voice, VoiceConfig, VoiceError};

/// Where the voice goes (`--voice`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum VoiceChoice {
    /// `espeak`: played on the default output device; without one the sound is discarded (paced).
    Espeak,
    /// `none`: synthesized by espeak-ng for its length, then discarded — for machines without speakers and for
    /// tests. `speaking` is still true for the sentence's real duration.
    Silent,
    /// `file:DIR`: each sentence written to `DIR/reply-<unix ms>-<n>.wav`, paced like playback.
    File(PathBuf),
}

/// A `--voice` value that is none of `espeak`, `none`, `file:DIR`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown voice {0:?}: use `espeak`, `none` or `file:DIR`")]
pub struct BadVoiceChoice(String);

impl FromStr for VoiceChoice {
    type Err = BadVoiceChoice;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "espeak" => Ok(Self::Espeak),
            "none" => Ok(Self::Silent),
            _ => match s.strip_prefix("file:") {
                Some(dir) if !dir.is_empty() => Ok(Self::File(PathBuf::from(dir))),
                _ => Err(BadVoiceChoice(s.to_owned())),
            },
        }
    }
}

/// What one sentence took.
#[derive(Debug, Clone, PartialEq)]
pub struct Spoken {
    /// Length of the sound.
    pub duration: Duration,
    /// Wall time the call blocked (synthesis included).
    pub blocked: Duration,
    /// Where it went, for the log.
    pub output: String,
}

/// The robot's voice as the controller uses it.
#[derive(Debug)]
pub struct RobotVoice {
    choice: VoiceChoice,
    voice: Voice,
    written: AtomicU64,
}

impl RobotVoice {
    /// A voice for `choice` with the default espeak-ng settings (voice en-us, 150 words per minute).
    pub fn new(choice: VoiceChoice) -> Self {
        let config = VoiceConfig {
            fallback: Fallback::Discard,
            pace_fallback: true,
            ..VoiceConfig::default()
        };
        Self {
            choice,
            voice: Voice::new(config),
            written: AtomicU64::new(0),
        }
    }

    /// The choice in use.
    pub fn choice(&self) -> &VoiceChoice {
        &self.choice
    }

    /// Checks that espeak-ng works by synthesizing a word (nothing is played); the error says how to fix it.
    pub fn check(&self) -> Result<Duration, VoiceError> {
        let (samples, rate) = self.voice.synthesize("O.K.")?;
        Ok(sound_length(samples.len(), rate))
    }

    /// Synthesizes `text` ahead of saying it (see [`Voice::prepare`]).
    pub fn prepare(&self, text: &str) -> Result<(), VoiceError> {
        self.voice.prepare(text)
    }

    /// Says `text` and returns when the sound has ended (or would have, for `none` and `file:`); `on_start` is
    /// called once when the sound starts (synthesis done, the device playing), so `speaking` means "heard".
    pub fn speak(&self, text: &str, on_start: impl FnOnce()) -> Result<Spoken, VoiceError> {
        match &self.choice {
            VoiceChoice::Espeak => {
                let report = self.voice.speak_with(text, on_start)?;
                let output = match report.output {
                    Output::Device(name) => format!("device {name}"),
                    Output::File(path) => format!("file {}", path.display()),
                    Output::Discarded => "discarded (no output device)".to_owned(),
                };
                Ok(Spoken {
                    duration: report.duration,
                    blocked: report.blocked,
                    output,
                })
            }
            VoiceChoice::Silent => self.paced(text, on_start, |_, _| {
                Ok("discarded (--voice none)".to_owned())
            }),
            VoiceChoice::File(dir) => self.paced(text, on_start, |samples, rate| {
                let path = self.next_file(dir)?;
                speech::wav::write(&path, samples, rate).map_err(|e| {
                    VoiceError::FallbackWrite {
                        dir: dir.clone(),
                        reason: e.to_string(),
                    }
                })?;
                Ok(format!("file {}", path.display()))
            }),
        }
    }

    /// Synthesizes `text`, hands the sound to `put` (which says where it went), then waits as long as the sound
    /// lasts, as if it played from the moment `on_start` is called.
    fn paced(
        &self,
        text: &str,
        on_start: impl FnOnce(),
        put: impl FnOnce(&[i16], u32) -> Result<String, VoiceError>,
    ) -> Result<Spoken, VoiceError> {
        let started = Instant::now();
        let (samples, rate) = self.voice.sound(text)?;
        let duration = sound_length(samples.len(), rate);
        let output = put(&samples, rate)?;
        let sounding = Instant::now();
        on_start();
        pace(sounding, duration);
        Ok(Spoken {
            duration,
            blocked: started.elapsed(),
            output,
        })
    }

    fn next_file(&self, dir: &std::path::Path) -> Result<PathBuf, VoiceError> {
        std::fs::create_dir_all(dir).map_err(|e| VoiceError::FallbackWrite {
            dir: dir.to_owned(),
            reason: e.to_string(),
        })?;
        let ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_millis());
        let n = self.written.fetch_add(1, Ordering::Relaxed);
        Ok(dir.join(format!("reply-{ms}-{n}.wav")))
    }
}

fn sound_length(samples: usize, rate: u32) -> Duration {
    Duration::from_secs_f64(samples as f64 / f64::from(rate.max(1)))
}

/// Sleeps until `duration` has passed since `started`.
fn pace(started: Instant, duration: Duration) {
    if let Some(rest) = duration.checked_sub(started.elapsed()) {
        std::thread::sleep(rest);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn choices_parse() {
        assert_eq!("espeak".parse(), Ok(VoiceChoice::Espeak));
        assert_eq!("none".parse(), Ok(VoiceChoice::Silent));
        assert_eq!(
            "file:/tmp/x".parse(),
            Ok(VoiceChoice::File(PathBuf::from("/tmp/x")))
        );
        assert!("file:".parse::<VoiceChoice>().is_err());
        assert!("loud".parse::<VoiceChoice>().is_err());
    }
}
