//! What decides whether one chunk of the stream is speech: the paper's energy rule or Silero VAD.
//!
//! The segmenter ([`super::Segmenter`]) asks its detector once per chunk, in stream order, and applies the
//! paper's pause, phrase and cap rules to the answers; a detector only ever sees consecutive chunks, so one that
//! keeps state across them (Silero's recurrent state, its hysteresis) stays in step with the stream.

use super::rms;

/// Decides, chunk by chunk, whether the stream is speech.
pub trait SpeechDetector: Send + std::fmt::Debug {
    /// Whether `chunk` (the next samples of the stream, 16 kHz int16) is speech.
    fn is_speech(&mut self, chunk: &[i16]) -> bool;
}

/// The paper's rule: a chunk is speech when its int16 RMS exceeds a fixed threshold (300).
#[derive(Debug, Clone, PartialEq)]
pub struct EnergyDetector {
    /// RMS above which a chunk is speech.
    pub threshold: f64,
}

impl SpeechDetector for EnergyDetector {
    fn is_speech(&mut self, chunk: &[i16]) -> bool {
        rms(chunk) > self.threshold
    }
}

/// Which detector a listener runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DetectorKind {
    /// Silero VAD (`models/silero_vad.onnx`): holds in noise.
    #[default]
    Silero,
    /// The paper's energy rule (RMS > `energy_threshold`).
    Energy,
}

impl DetectorKind {
    /// The name the command lines use (`silero`, `energy`).
    pub fn name(self) -> &'static str {
        match self {
            DetectorKind::Silero => "silero",
            DetectorKind::Energy => "energy",
        }
    }
}

impl std::fmt::Display for DetectorKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for DetectorKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "silero" => Ok(DetectorKind::Silero),
            "energy" => Ok(DetectorKind::Energy),
            _ => Err(format!(
                "unknown voice-activity detector '{s}' (choose silero or energy)"
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn energy_is_the_rms_rule() {
        let mut d = EnergyDetector { threshold: 300.0 };
        assert!(!d.is_speech(&[300, -300, 300, -300]));
        assert!(d.is_speech(&[301, -301]));
        assert!(!d.is_speech(&[]));
    }

    #[test]
    fn kinds_parse_by_name() {
        for k in [DetectorKind::Silero, DetectorKind::Energy] {
            assert_eq!(k.name().parse::<DetectorKind>(), Ok(k));
        }
        assert!("rms".parse::<DetectorKind>().is_err());
        assert_eq!(DetectorKind::default(), DetectorKind::Silero);
    }
}
