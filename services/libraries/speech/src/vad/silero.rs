//! Silero VAD (`models/silero_vad.onnx`, from PyPI's `silero-vad`) as a [`SpeechDetector`]: a small recurrent
//! network that tells speech from noise where an energy threshold cannot (a fan, traffic, music at the level of
//! a voice).
//!
//! The model is run through the same ONNX Runtime as the vision models ([`vision::runtime::environment`]: one
//! library, one environment per process). It takes 512-sample windows at 16 kHz, each preceded by the last 64
//! samples of the window before (the context Silero's own wrapper adds), and carries a `[2, 1, 128]` state from
//! one window to the next; both persist across chunks, so the detector follows the stream as one signal.
//! The speech probability goes through Silero's own hysteresis: speech starts at `threshold` (0.5) and ends only
//! below `threshold - 0.15`, so a word's soft end is not a pause.

use std::path::{Path, PathBuf};

use ort::session::Session;
use ort::value::TensorRef;

use super::detector::SpeechDetector;
use crate::wav::SAMPLE_RATE;

/// The model's file name in the cache's `models/`.
pub const MODEL_FILE: &str = "silero_vad.onnx";
/// Samples per window at 16 kHz (the only window the model takes at that rate).
pub const WINDOW: usize = 512;
/// Samples of the previous window prepended to each.
const CONTEXT: usize = 64;
/// Floats in the recurrent state (`[2, 1, 128]`).
const STATE_LEN: usize = 2 * 128;
/// Windows still counted as speech after the model's speech ends (64 ms). Silero's own segments are padded by
/// 30 ms at each end (`speech_pad_ms`), which bridges 60 ms of every gap; a stream cannot pad a start it has not
/// heard yet, so the end carries both. The model's probability falls within one window at a word's end and rises
/// a window late on a soft onset ("th"), so without the pad a comma's pause ("No, this is …") reaches the
/// pause rule's 0.38 s where the energy rule's does not.
const PAD_WINDOWS: u32 = 2;

/// The model used when none is named: the cache's `models/silero_vad.onnx`.
pub fn default_model() -> PathBuf {
    shared::paths::models_dir().join(MODEL_FILE)
}

/// Why the detector could not be made.
#[derive(Debug, thiserror::Error)]
pub enum SileroError {
    /// No model file where we looked.
    #[error(
        "Silero VAD model not found at {path} — run `scripts/fetch-models --only silero-vad` (or use the \
         energy rule: --vad energy)"
    )]
    ModelMissing {
        /// Where we looked.
        path: PathBuf,
    },
    /// ONNX Runtime itself could not be loaded.
    #[error(transparent)]
    Runtime(#[from] vision::VisionError),
    /// The file is there but is not a Silero VAD model ONNX Runtime can run (corrupt, truncated, another model).
    #[error(
        "cannot load the Silero VAD model {path}: {message} — re-run `scripts/fetch-models --only silero-vad`"
    )]
    ModelLoad {
        /// The model file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// Silero's thresholds on the speech probability.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SileroConfig {
    /// Probability at or above which speech starts (Silero's default 0.5).
    pub threshold: f32,
    /// Probability below which speech ends (Silero's default: `threshold - 0.15`).
    pub neg_threshold: f32,
}

impl Default for SileroConfig {
    fn default() -> Self {
        Self {
            threshold: 0.5,
            neg_threshold: 0.35,
        }
    }
}

/// Silero VAD over a 16 kHz stream, window by window.
pub struct SileroDetector {
    path: PathBuf,
    config: SileroConfig,
    session: Session,
    state: Vec<f32>,
    /// The window being run: `CONTEXT` samples of the previous window, then `WINDOW` new ones.
    input: Vec<f32>,
    /// Samples of the stream not yet making a whole window.
    pending: Vec<f32>,
    speaking: bool,
    /// Windows of [`PAD_WINDOWS`] left since speech ended.
    pad_left: u32,
    last_probability: f32,
    failures: u64,
}

debug_fields!(SileroDetector: path, config, speaking, last_probability, failures);

impl SileroDetector {
    /// Loads the model at `path` (or [`default_model`]) and checks that it runs.
    pub fn load(path: Option<&Path>, config: SileroConfig) -> Result<Self, SileroError> {
        let path = path.map_or_else(default_model, Path::to_path_buf);
        if !path.is_file() {
            return Err(SileroError::ModelMissing { path });
        }
        let environment = vision::runtime::environment(None)?;
        let fail = |message: String| SileroError::ModelLoad {
            path: path.clone(),
            message,
        };
        // One thread: a window is ~0.1 ms of work, and the listener shares its cores with Whisper.
        let session = Session::builder(&environment)
            .map_err(|e| fail(e.to_string()))?
            .with_intra_threads(1)
            .map_err(|e| fail(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| fail(e.to_string()))?
            .commit_from_file(&path)
            .map_err(|e| fail(e.to_string()))?;
        check_signature(&session).map_err(fail)?;
        let mut detector = Self {
            path: path.clone(),
            config,
            session,
            state: vec![0.0; STATE_LEN],
            input: vec![0.0; CONTEXT + WINDOW],
            pending: Vec::with_capacity(2 * WINDOW),
            speaking: false,
            pad_left: 0,
            last_probability: 0.0,
            failures: 0,
        };
        // A file with the right names can still fail to run (wrong shapes); find out now, not mid-stream.
        detector.run_window().map_err(fail)?;
        detector.reset();
        Ok(detector)
    }

    /// Forgets the stream: state, context and hysteresis back to their start.
    pub fn reset(&mut self) {
        self.state.fill(0.0);
        self.input.fill(0.0);
        self.pending.clear();
        self.speaking = false;
        self.pad_left = 0;
        self.last_probability = 0.0;
    }

    /// The model file in use.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The speech probability of the last window run.
    pub fn last_probability(&self) -> f32 {
        self.last_probability
    }

    /// Runs the model on `input` with the carried state; returns the speech probability and keeps the new state.
    fn run_window(&mut self) -> Result<f32, String> {
        let text = |e: ort::Error| e.to_string();
        let input = TensorRef::from_array_view(([1usize, CONTEXT + WINDOW], &self.input[..]))
            .map_err(text)?;
        let state =
            TensorRef::from_array_view(([2usize, 1, 128], &self.state[..])).map_err(text)?;
        let rate = [i64::from(SAMPLE_RATE)];
        let sr = TensorRef::from_array_view(((), &rate[..])).map_err(text)?;
        let outputs = self
            .session
            .run(ort::inputs!["input" => input, "state" => state, "sr" => sr])
            .map_err(text)?;
        let (_, probability) = outputs["output"]
            .try_extract_tensor::<f32>()
            .map_err(text)?;
        let probability = *probability
            .first()
            .ok_or_else(|| "the model returned an empty `output`".to_owned())?;
        let (_, state) = outputs["stateN"]
            .try_extract_tensor::<f32>()
            .map_err(text)?;
        if state.len() != STATE_LEN {
            return Err(format!(
                "`stateN` has {} values, not {STATE_LEN}",
                state.len()
            ));
        }
        self.state.copy_from_slice(state);
        Ok(probability)
    }

    /// Runs one whole window from `pending` and moves the hysteresis; returns whether the window is speech: while
    /// speech is on, and for [`PAD_WINDOWS`] windows after it ends.
    fn next_window(&mut self) -> bool {
        self.input.copy_within(WINDOW.., 0);
        self.input[CONTEXT..].copy_from_slice(&self.pending[..WINDOW]);
        self.pending.drain(..WINDOW);
        match self.run_window() {
            Ok(p) => {
                self.last_probability = p;
                if p >= self.config.threshold {
                    self.speaking = true;
                } else if p < self.config.neg_threshold {
                    self.speaking = false;
                }
            }
            Err(message) => {
                // Cannot happen with the model checked at load; if it does, counting the window as quiet lets the
                // pause rule close the utterance rather than hold it open.
                self.failures += 1;
                if self.failures.is_power_of_two() {
                    tracing::error!(failures = self.failures, %message, "Silero VAD failed on a window");
                }
                self.speaking = false;
            }
        }
        if self.speaking {
            self.pad_left = PAD_WINDOWS;
            true
        } else if self.pad_left > 0 {
            self.pad_left -= 1;
            true
        } else {
            false
        }
    }
}

impl SpeechDetector for SileroDetector {
    /// Speech when any whole window the chunk completes is speech; a chunk completing none (the stream's last
    /// scraps) keeps the state the last window left.
    fn is_speech(&mut self, chunk: &[i16]) -> bool {
        self.pending
            .extend(chunk.iter().map(|&s| f32::from(s) / 32768.0));
        let mut any = None;
        while self.pending.len() >= WINDOW {
            let speech = self.next_window();
            any = Some(any.unwrap_or(false) || speech);
        }
        any.unwrap_or(self.speaking)
    }
}

/// The inputs and outputs of Silero VAD v5/v6, or what the file has instead.
fn check_signature(session: &Session) -> Result<(), String> {
    let names = |outlets: &[ort::value::Outlet]| -> Vec<String> {
        outlets.iter().map(|o| o.name().to_owned()).collect()
    };
    let (inputs, outputs) = (names(session.inputs()), names(session.outputs()));
    let has = |list: &[String], want: &[&str]| want.iter().all(|w| list.iter().any(|n| n == w));
    if has(&inputs, &["input", "state", "sr"]) && has(&outputs, &["output", "stateN"]) {
        Ok(())
    } else {
        Err(format!(
            "not Silero VAD v5/v6: inputs {inputs:?}, outputs {outputs:?} (want input, state, sr → output, \
             stateN)"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_model_names_fetch_models() {
        let dir = tempfile::tempdir().unwrap();
        let err = SileroDetector::load(Some(&dir.path().join(MODEL_FILE)), SileroConfig::default())
            .unwrap_err();
        assert!(matches!(err, SileroError::ModelMissing { .. }), "{err:?}");
        let text = err.to_string();
        assert!(
            text.contains("scripts/fetch-models --only silero-vad"),
            "{text}"
        );
    }
}
