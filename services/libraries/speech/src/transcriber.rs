//! Whisper transcription of one utterance at a time, tuned for short spoken commands.
//!
//! Whisper's encoder is built for 30-second windows (1500 encoder positions, 50 per second of audio). A command
//! lasts about 1.5 s, so by default the encoder runs on the positions the utterance needs plus a margin of 5 s
//! (`audio_ctx`), which is where most of the time goes otherwise; measured on real speech, shorter margins
//! (1–4 s) lose words unpredictably, 4.5–10 s are as accurate as the full window or better. Decoding is greedy,
//! single segment, with timestamp tokens (without them the decoder loses the ends of sentences) and without
//! temperature fallback, in English; a logits filter ends the decoder when its text starts repeating (see
//! `decoding`) and the repetition is dropped. Every call is independent (no context carried from the previous
//! utterance: commands are unrelated sentences). [`TranscriberConfig::whisper_defaults`] is whisper.cpp with
//! its own settings, the reference these are measured against (`scripts/bench speech --data DIR`).
//!
//! Loading validates the model file's layout before whisper.cpp reads it (see `model_file`), because
//! whisper.cpp trusts the sizes in the file and aborts the process on nonsense. whisper.cpp's own log lines are
//! routed into `tracing` (target `whisper_rs`), so they follow the caller's log filter.

pub mod cores;
mod decoding;
mod model_file;
mod text;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use whisper_rs::{WhisperContext, WhisperContextParameters, WhisperState};

pub use decoding::Decoding;
pub use model_file::ModelInfo;

use crate::wav::SAMPLE_RATE;
use text::{collapse_repetition, strip_annotations, text_of};

/// The default model file name inside the project's model directory: Whisper tiny.en with its weight matrices in
/// q8_0 (`scripts/fetch-models` makes it from the f16 `ggml-tiny.en.bin`). The decoder reads every weight once per
/// token, so half the bytes is about a third less time per command on this machine; of the speech benchmark's 108
/// variants the same number is transcribed right as with f16 (96 of the 108 transcripts are identical).
pub const DEFAULT_MODEL_FILE: &str = "ggml-tiny.en-q8_0.bin";

/// Encoder positions per second of audio (1500 for 30 s).
const POSITIONS_PER_SECOND: f64 = 50.0;

/// `$CACHE/models/ggml-tiny.en-q8_0.bin`, where `scripts/fetch-models` puts Whisper tiny.en (q8_0).
pub fn default_model_path() -> PathBuf {
    shared::paths::models_dir().join(DEFAULT_MODEL_FILE)
}

/// How much of Whisper's 30-second encoder window to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AudioContext {
    /// The full window the model was trained with (1500 positions): slowest, the reference.
    Full,
    /// `ceil(seconds × 50) + margin` positions, capped at the model's window.
    Fitted {
        /// Extra positions beyond the audio (50 = 1 s).
        margin: u32,
    },
}

impl AudioContext {
    /// Encoder positions to use for `samples` samples with a model whose window is `model_ctx`.
    pub fn positions(self, samples: usize, model_ctx: i32) -> i32 {
        match self {
            Self::Full => model_ctx,
            Self::Fitted { margin } => {
                let seconds = samples as f64 / f64::from(SAMPLE_RATE);
                let needed = (seconds * POSITIONS_PER_SECOND).ceil() as i64 + i64::from(margin);
                needed.clamp(1, i64::from(model_ctx)) as i32
            }
        }
    }
}

/// Settings of the transcriber.
#[derive(Debug, Clone, PartialEq)]
pub struct TranscriberConfig {
    /// The ggml model file.
    pub model: PathBuf,
    /// CPU threads for whisper.cpp (the most, with `free_cores_only`). Default 1: ggml's worker threads spin
    /// while they wait for each other, so when other processes share the cores a thread that gets preempted
    /// stalls the others: beside an evaluation keeping both cores of a 2-core machine busy, 2 threads took
    /// 0.33–5.5 s for a 2 s command; on the idle machine, half the time of one.
    pub threads: u32,
    /// Before each transcription, use only as many of the `threads` as other processes leave cores free over
    /// the last second ([`cores`]; at least one): the agent's setting, so that two cores serve a command on
    /// an idle machine and one does beside a build.
    pub free_cores_only: bool,
    /// Encoder window (see [`AudioContext`]).
    pub audio_ctx: AudioContext,
    /// Spoken language (ignored by English-only models, which is what tiny.en is).
    pub language: String,
    /// Utterances shorter than this many seconds are not transcribed (`Ok(None)`).
    pub min_audio_s: f64,
    /// Use whisper.cpp's flash attention kernels. On by default: measured on the benchmark's 108 variants, 65
    /// commands right instead of 49 and a little faster (the attention is computed in one pass, with other
    /// rounding).
    pub flash_attn: bool,
    /// Audio in which no 64 ms window has an int16 RMS above this is silence and not transcribed
    /// (`Ok(None)`): Whisper turns silence into hallucinated words ("you"), and its no-speech probability
    /// does not flag it with a shortened window.
    pub min_peak_rms: f64,
    /// Beam width of the decoder; 1 decodes greedily.
    pub beam_size: u32,
    /// How the decoder runs (see [`Decoding`]).
    pub decoding: Decoding,
}

impl TranscriberConfig {
    /// whisper.cpp with its own defaults (full 30-second window, no flash attention, greedy best of 5 with
    /// temperature fallback, timestamps) on `model`: the reference for the project's settings.
    pub fn whisper_defaults(model: PathBuf) -> Self {
        Self {
            model,
            audio_ctx: AudioContext::Full,
            flash_attn: false,
            decoding: Decoding {
                whisper_defaults: true,
                ..Decoding::default()
            },
            ..Self::default()
        }
    }
}

impl Default for TranscriberConfig {
    fn default() -> Self {
        Self {
            model: default_model_path(),
            threads: 1,
            free_cores_only: false,
            audio_ctx: AudioContext::Fitted { margin: 256 },
            language: "en".to_owned(),
            min_audio_s: 0.15,
            flash_attn: true,
            min_peak_rms: 100.0,
            beam_size: 1,
            decoding: Decoding::default(),
        }
    }
}

/// Why transcription could not be set up or run.
#[derive(Debug, thiserror::Error)]
pub enum TranscribeError {
    /// The model file does not exist.
    #[error("Whisper model {path} not found; run `scripts/fetch-models` to create it, or pass another ggml model")]
    ModelMissing {
        /// The file looked for.
        path: PathBuf,
    },
    /// The model file exists but is broken.
    #[error("Whisper model {path} is {reason}; delete it and run `scripts/fetch-models` to create it again")]
    ModelInvalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// whisper.cpp refused a file that looked structurally sound (its reason is in the log, target `whisper_rs`).
    #[error(
        "whisper.cpp could not load {path}: {reason} (see whisper.cpp's log lines above); \
         run `scripts/fetch-models` to create fresh Whisper models"
    )]
    ModelRejected {
        /// The file.
        path: PathBuf,
        /// whisper-rs's error.
        reason: String,
    },
    /// A setting that cannot work.
    #[error("bad transcriber setting: {0}")]
    BadConfig(String),
    /// whisper.cpp failed while transcribing.
    #[error("transcription failed while {stage}: {reason}")]
    Whisper {
        /// What it was doing.
        stage: &'static str,
        /// whisper-rs's error.
        reason: String,
    },
}

/// The text of one utterance and what it cost.
#[derive(Debug, Clone, PartialEq)]
pub struct Transcript {
    /// What was said, trimmed; never empty.
    pub text: String,
    /// Length of the audio in seconds.
    pub audio_s: f64,
    /// Wall time spent in whisper.cpp (mel, encoder, decoder).
    pub elapsed: Duration,
    /// Encoder positions used.
    pub audio_ctx: i32,
    /// Text tokens the decoder wrote, a loop it was stopped in included.
    pub tokens: usize,
    /// whisper.cpp threads it ran on.
    pub threads: u32,
}

/// A loaded Whisper model with its working state, ready for one utterance after another.
pub struct Transcriber {
    config: TranscriberConfig,
    info: ModelInfo,
    state: WhisperState,
    /// The model; also kept so that it outlives the state on every whisper-rs version.
    context: WhisperContext,
    /// With `free_cores_only`: the cores other processes leave free.
    free_cores: Option<cores::FreeCores>,
}

debug_fields!(Transcriber: config, info);

impl Transcriber {
    /// Validates and loads the model and allocates whisper.cpp's state.
    pub fn load(config: TranscriberConfig) -> Result<Self, TranscribeError> {
        if !(1..=16).contains(&config.beam_size) {
            return Err(TranscribeError::BadConfig(format!(
                "beam_size must be 1..=16, got {}",
                config.beam_size
            )));
        }
        if config.threads == 0 || config.threads > 256 {
            return Err(TranscribeError::BadConfig(format!(
                "threads must be 1..=256, got {}",
                config.threads
            )));
        }
        for (name, v) in [
            ("min_audio_s", config.min_audio_s),
            ("min_peak_rms", config.min_peak_rms),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(TranscribeError::BadConfig(format!(
                    "{name} must be a finite number >= 0, got {v}"
                )));
            }
        }
        let info = check_model(&config.model)?;
        whisper_rs::install_logging_hooks();
        let params = WhisperContextParameters {
            flash_attn: config.flash_attn,
            ..WhisperContextParameters::default()
        };
        let path_str = config.model.to_str().ok_or_else(|| {
            TranscribeError::BadConfig(format!(
                "model path {} is not UTF-8",
                config.model.display()
            ))
        })?;
        let context = WhisperContext::new_with_params(path_str, params).map_err(|e| {
            TranscribeError::ModelRejected {
                path: config.model.clone(),
                reason: e.to_string(),
            }
        })?;
        let state = context
            .create_state()
            .map_err(|e| TranscribeError::ModelRejected {
                path: config.model.clone(),
                reason: format!("cannot create a decoding state: {e}"),
            })?;
        tracing::info!(
            model = %config.model.display(),
            layers = info.n_audio_layer,
            width = info.n_state,
            threads = config.threads,
            "Whisper model loaded"
        );
        let free_cores = config
            .free_cores_only
            .then(|| cores::FreeCores::start(config.threads));
        Ok(Self {
            config,
            info,
            state,
            context,
            free_cores,
        })
    }

    /// The settings in use.
    pub fn config(&self) -> &TranscriberConfig {
        &self.config
    }

    /// What the model file's header says.
    pub fn model_info(&self) -> ModelInfo {
        self.info
    }

    /// Transcribes 16 kHz mono int16 samples. `Ok(None)` for audio too short to hold a word, and for audio in
    /// which Whisper hears only non-speech (its `[BLANK_AUDIO]`-style annotations).
    pub fn transcribe(&mut self, samples: &[i16]) -> Result<Option<Transcript>, TranscribeError> {
        let audio_s = samples.len() as f64 / f64::from(SAMPLE_RATE);
        if samples.is_empty() || audio_s < self.config.min_audio_s {
            return Ok(None);
        }
        if peak_rms(samples) <= self.config.min_peak_rms {
            tracing::debug!(audio_s, "silent utterance not transcribed");
            return Ok(None);
        }
        let started = Instant::now();
        let pcm: Vec<f32> = samples
            .iter()
            .map(|&s| crate::resample::to_f32(s))
            .collect();
        let audio_ctx = self
            .config
            .audio_ctx
            .positions(samples.len(), self.info.n_audio_ctx);
        let threads = self
            .free_cores
            .as_ref()
            .map_or(self.config.threads, |f| f.now().min(self.config.threads));
        let params = decoding::params(
            self.config.decoding,
            self.config.beam_size,
            threads,
            &self.config.language,
            audio_ctx,
            audio_s,
        );
        self.state
            .full(params, &pcm)
            .map_err(|e| TranscribeError::Whisper {
                stage: "running the model",
                reason: e.to_string(),
            })?;
        let tokens = self.text_tokens()?;
        let text = if self.config.decoding.whisper_defaults {
            // The reference: whisper.cpp's text as it is.
            strip_annotations(&text_of(&tokens))
        } else {
            let ids: Vec<i32> = tokens.iter().map(|(id, _)| *id).collect();
            let kept = &tokens[..ids.len() - decoding::repeated_tail(&ids)];
            collapse_repetition(&strip_annotations(&text_of(kept)))
        };
        let elapsed = started.elapsed();
        if text.is_empty() {
            tracing::debug!(audio_s, "no speech in the utterance");
            return Ok(None);
        }
        Ok(Some(Transcript {
            text,
            audio_s,
            elapsed,
            audio_ctx,
            tokens: tokens.len(),
            threads,
        }))
    }
}

impl Transcriber {
    /// The text tokens of every segment (ids and bytes), without timestamps and other special tokens.
    fn text_tokens(&self) -> Result<Vec<(i32, Vec<u8>)>, TranscribeError> {
        let eot = self.context.token_eot();
        let mut tokens = Vec::new();
        for segment in self.state.as_iter() {
            for i in 0..segment.n_tokens() {
                let Some(token) = segment.get_token(i) else {
                    continue;
                };
                let id = token.token_id();
                if id >= eot {
                    continue;
                }
                let bytes = token.to_bytes().map_err(|e| TranscribeError::Whisper {
                    stage: "reading the tokens",
                    reason: e.to_string(),
                })?;
                tokens.push((id, bytes.to_vec()));
            }
        }
        Ok(tokens)
    }
}

/// A transcript as it is compared with the sentence that was said, ignoring case and punctuation: lower case,
/// letters and digits only, single spaces ("No, this is a bottle." → "no this is a bottle"). The tests and the
/// speech benchmark judge Whisper with it.
pub fn normalize(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                ' '
            }
        })
        .collect::<String>()
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
}

/// Checks that the model exists and is structurally a ggml Whisper model.
pub fn check_model(path: &Path) -> Result<ModelInfo, TranscribeError> {
    if !path.exists() {
        return Err(TranscribeError::ModelMissing {
            path: path.to_owned(),
        });
    }
    model_file::check(path).map_err(|reason| TranscribeError::ModelInvalid {
        path: path.to_owned(),
        reason,
    })
}

/// The largest RMS over 1024-sample windows (the segmenter's chunk).
fn peak_rms(samples: &[i16]) -> f64 {
    samples
        .chunks(1024)
        .map(crate::vad::rms)
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transcripts_compare_without_case_and_punctuation() {
        assert_eq!(normalize("No, this is a bottle."), "no this is a bottle");
        assert_eq!(normalize("  What  is this?! "), "what is this");
        assert_ne!(normalize("This is my cup."), normalize("This is a cup."));
    }

    #[test]
    fn audio_context_fits_the_utterance() {
        let fitted = AudioContext::Fitted { margin: 64 };
        assert_eq!(fitted.positions(24_000, 1500), 75 + 64);
        assert_eq!(fitted.positions(16_001, 1500), 51 + 64);
        assert_eq!(fitted.positions(16_000 * 60, 1500), 1500);
        assert_eq!(AudioContext::Full.positions(100, 1500), 1500);
        assert_eq!(AudioContext::Fitted { margin: 0 }.positions(0, 1500), 1);
    }

    #[test]
    fn annotations_are_removed() {
        for (heard, kept) in [
            (" [BLANK_AUDIO]", ""),
            (" (wind blowing) ", ""),
            (" This is a cup.", "This is a cup."),
            ("What [inaudible] is this?", "What is this?"),
            ("*coughs* No, this is a bottle.", "No, this is a bottle."),
        ] {
            assert_eq!(strip_annotations(heard), kept, "{heard:?}");
        }
    }

    #[test]
    fn repetition_loops_are_collapsed() {
        for (heard, kept) in [
            (
                "What is this? What is this? What is this? What",
                "What is this?",
            ),
            ("This is a cup this is a cup this is a", "This is a cup"),
            ("This is a cup.", "This is a cup."),
            ("no no", "no no"),
            ("Bye bye bye.", "Bye bye bye."),
            ("no no no no", "no"),
            ("This is a bottle, a bottle", "This is a bottle, a bottle"),
            ("", ""),
        ] {
            assert_eq!(collapse_repetition(heard), kept, "{heard:?}");
        }
    }

    #[test]
    fn missing_model_names_the_script() {
        let err = Transcriber::load(TranscriberConfig {
            model: "/nonexistent/ggml-tiny.en.bin".into(),
            ..Default::default()
        })
        .unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, TranscribeError::ModelMissing { .. }));
        assert!(
            msg.contains("/nonexistent/ggml-tiny.en.bin") && msg.contains("scripts/fetch-models"),
            "{msg}"
        );
    }

    #[test]
    fn bad_settings_are_refused() {
        let zero = TranscriberConfig {
            threads: 0,
            ..Default::default()
        };
        assert!(matches!(
            Transcriber::load(zero),
            Err(TranscribeError::BadConfig(_))
        ));
    }
}
