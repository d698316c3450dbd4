//! The perception agent's logic: wake on every accepted `camera` write, take the newest frame (dropping the
//! ones that came while the model was busy — the paper's sampling), run the vision model on it through the
//! `vision` crate and write the feature vector straight into a loaned shared-memory `features` sample, with
//! the source frame's number and capture time so frame→features latency can be measured downstream.
//!
//! The `perception` binary only parses arguments and calls [`load_embedder`] and [`run`]; [`Perceiver`] is the
//! per-frame step, usable without a blackboard (tests, benchmarks).
//!
//! This crate must never queue frames (only the newest one matters), publish a feature vector that the model
//! did not compute (a failed call invalidates `features` instead), stop when the camera or the daemon goes
//! away, or panic on a missing runtime, a missing or corrupt model or a model of the wrong dimension: those are
//! [`PerceptionError`]s that say what to do.

pub mod bench;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use blackboard::{Flow, Space, Waiter, Wake, WriteOptions};
use shared::payload::{FeatureHeader, Features, Frame, FrameHeader, PayloadTag};
use vision::{Embedder, EmbedderOptions, FeatureSelect, ModelRegistry, RgbFrame, VisionError};

/// What the agent runs and where it writes.
#[derive(Debug, Clone)]
pub struct PerceptionOptions {
    /// Model name (a built-in or one of `model_config`).
    pub model: String,
    /// Override of the model's feature selection.
    pub feature: Option<FeatureSelect>,
    /// TOML file with `[[model]]` tables adding or replacing models.
    pub model_config: Option<PathBuf>,
    /// ONNX Runtime intra-op threads.
    pub threads: usize,
    /// ONNX Runtime library (`None`: `$ORT_DYLIB_PATH`, else the cache's copy).
    pub ort_library: Option<PathBuf>,
    /// Key of the frames read.
    pub camera_key: String,
    /// Key of the features written.
    pub features_key: String,
    /// Seconds each feature vector stays valid.
    pub validity: f64,
    /// Write priority.
    pub priority: f64,
    /// How often the counters are logged.
    pub report_every: Duration,
}

impl Default for PerceptionOptions {
    fn default() -> Self {
        PerceptionOptions {
            model: vision::DEFAULT_MODEL.to_owned(),
            feature: None,
            model_config: None,
            threads: 2,
            ort_library: None,
            camera_key: shared::keys::CAMERA.to_owned(),
            features_key: shared::keys::FEATURES.to_owned(),
            validity: const { shared::keys::declared_validity(shared::keys::FEATURES) },
            priority: 1.0,
            report_every: Duration::from_secs(5),
        }
    }
}

/// Why the agent cannot run.
#[derive(Debug, thiserror::Error)]
pub enum PerceptionError {
    /// The model or its runtime could not be loaded.
    #[error(transparent)]
    Vision(#[from] VisionError),
    /// The blackboard failed in a way that retrying does not fix.
    #[error(transparent)]
    Blackboard(#[from] blackboard::Error),
}

/// Loads the model `options` names, checked against its spec (inputs, outputs, dimension) with one warm-up run.
pub fn load_embedder(options: &PerceptionOptions) -> Result<Embedder, PerceptionError> {
    let registry = match &options.model_config {
        Some(path) => ModelRegistry::with_file(path)?,
        None => ModelRegistry::builtin(),
    };
    let mut spec = registry.select(&options.model)?;
    if let Some(feature) = options.feature {
        spec = spec.with_feature(feature);
    }
    let embedder_options = EmbedderOptions {
        threads: options.threads.max(1),
        runtime_library: options.ort_library.clone(),
        ..EmbedderOptions::default()
    };
    Ok(Embedder::load(spec, &embedder_options)?)
}

/// Counters of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Stats {
    /// Frames turned into features.
    pub processed: u64,
    /// Frames never looked at because a newer one came first (gaps in the camera's frame numbers).
    pub dropped: u64,
    /// Wake-ups that found no valid new frame (expired, or already processed).
    pub idle_wakes: u64,
    /// Frames whose model call failed.
    pub failed: u64,
    /// Feature vectors the daemon accepted.
    pub written: u64,
    /// Feature writes the daemon refused or did not answer.
    pub unwritten: u64,
    /// Sum of the model calls (preprocessing included), ns.
    pub model_ns: u64,
    /// Sum of the whole per-frame path (frame in hand → features accepted), ns.
    pub path_ns: u64,
    /// Sum of frame capture → features accepted, ns.
    pub latency_ns: u64,
}

impl Stats {
    fn mean_ms(total_ns: u64, n: u64) -> f64 {
        if n == 0 {
            0.0
        } else {
            total_ns as f64 / n as f64 / 1e6
        }
    }

    /// Mean model call, ms.
    pub fn mean_model_ms(&self) -> f64 {
        Self::mean_ms(self.model_ns, self.processed)
    }

    /// Mean per-frame path of the written features, ms.
    pub fn mean_path_ms(&self) -> f64 {
        Self::mean_ms(self.path_ns, self.written)
    }

    /// Mean frame→features latency of the written features, ms.
    pub fn mean_latency_ms(&self) -> f64 {
        Self::mean_ms(self.latency_ns, self.written)
    }

    fn minus(&self, earlier: &Stats) -> Stats {
        Stats {
            processed: self.processed - earlier.processed,
            dropped: self.dropped - earlier.dropped,
            idle_wakes: self.idle_wakes - earlier.idle_wakes,
            failed: self.failed - earlier.failed,
            written: self.written - earlier.written,
            unwritten: self.unwritten - earlier.unwritten,
            model_ns: self.model_ns - earlier.model_ns,
            path_ns: self.path_ns - earlier.path_ns,
            latency_ns: self.latency_ns - earlier.latency_ns,
        }
    }
}

/// What [`Perceiver::embed_frame`] made of a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrameOutcome {
    /// Features were written into the buffer; the model call took this long.
    Embedded(Duration),
    /// The frame was processed before (a wake-up with nothing new).
    AlreadySeen,
}

/// The per-frame step: sampling bookkeeping and the model call.
pub struct Perceiver {
    embedder: Embedder,
    /// Tag of the last frame sample processed (writer and its sequence number).
    last_sample: Option<PayloadTag>,
    /// The last processed frame's camera frame number, per camera writer.
    last_frame: Option<(u64, u64)>,
    stats: Stats,
}

impl Perceiver {
    /// A perceiver running `embedder`.
    pub fn new(embedder: Embedder) -> Self {
        Perceiver {
            embedder,
            last_sample: None,
            last_frame: None,
            stats: Stats::default(),
        }
    }

    /// The embedder.
    pub fn embedder(&mut self) -> &mut Embedder {
        &mut self.embedder
    }

    /// Feature dimension.
    pub fn dim(&self) -> usize {
        self.embedder.dim()
    }

    /// Name of the model (travels in every feature header).
    pub fn model_name(&self) -> &str {
        &self.embedder.spec().name
    }

    /// Counters so far.
    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// Whether the frame sample `tag` was processed already.
    pub fn seen(&self, tag: &PayloadTag) -> bool {
        self.last_sample
            .is_some_and(|t| t.origin == tag.origin && t.seq == tag.seq)
    }

    /// Runs the model on one frame and writes its features into `out` (`dim` floats, e.g. a loaned sample).
    /// Counts the frames skipped since the last one of the same camera as dropped.
    pub fn embed_frame(
        &mut self,
        header: &FrameHeader,
        pixels: &[u8],
        out: &mut [f32],
    ) -> Result<FrameOutcome, VisionError> {
        if self.seen(&header.tag) {
            return Ok(FrameOutcome::AlreadySeen);
        }
        self.last_sample = Some(header.tag);
        match self.last_frame {
            // The same camera: frames between the two were never looked at. A restarted camera (another writer,
            // or numbers starting again) begins a new count.
            Some((origin, seq)) if origin == header.tag.origin && header.frame_seq > seq => {
                self.stats.dropped += header.frame_seq - seq - 1;
            }
            _ => {}
        }
        self.last_frame = Some((header.tag.origin, header.frame_seq));
        let started = Instant::now();
        let frame = RgbFrame {
            data: pixels,
            width: header.width,
            height: header.height,
        };
        let result =
            check_header(header, pixels).and_then(|()| self.embedder.embed_into(frame, out));
        let took = started.elapsed();
        match result {
            Ok(()) => {
                self.stats.processed += 1;
                self.stats.model_ns += took.as_nanos() as u64;
                Ok(FrameOutcome::Embedded(took))
            }
            Err(e) => {
                self.stats.failed += 1;
                Err(e)
            }
        }
    }
}

/// Refuses frames whose header does not describe the pixels (another writer's bug must not reach the model),
/// with sizes computed without overflow.
fn check_header(header: &FrameHeader, pixels: &[u8]) -> Result<(), VisionError> {
    header
        .check(pixels.len())
        .map(|_| ())
        .map_err(|e| VisionError::InvalidFrame(e.to_string()))
}

/// Runs the agent on `space` until SIGINT/SIGTERM: one model call per wake-up, on the newest frame.
pub fn run(
    space: &Space,
    perceiver: &mut Perceiver,
    options: &PerceptionOptions,
) -> Result<Stats, PerceptionError> {
    let mut frames = space.payload_reader::<Frame>(&options.camera_key)?;
    let mut features = space.payload_writer::<Features>(&options.features_key)?;
    let write_options = WriteOptions {
        validity: Some(options.validity),
        priority: options.priority,
    };
    let mut waiter = Waiter::new();
    waiter.add_trigger(frames.trigger()?);
    waiter.add_timer(options.report_every);
    tracing::info!(
        "perception: `{}` → `{}` with {} ({} floats)",
        options.camera_key,
        options.features_key,
        perceiver.model_name(),
        perceiver.dim()
    );
    let mut failure = None;
    let mut window = (Instant::now(), perceiver.stats());
    let mut last_daemon_warning: Option<Instant> = None;
    waiter.run(|wake| {
        match wake {
            Wake::Trigger(..) => {
                let step = process_newest(
                    space,
                    &mut frames,
                    &mut features,
                    perceiver,
                    write_options,
                );
                match step {
                    Ok(()) => {}
                    Err(blackboard::Error::Interrupted) => return Flow::Stop,
                    Err(e @ blackboard::Error::DaemonUnavailable { .. }) => {
                        perceiver.stats.unwritten += 1;
                        if last_daemon_warning.is_none_or(|t| t.elapsed() >= options.report_every) {
                            tracing::warn!("{e}; waiting for it");
                            last_daemon_warning = Some(Instant::now());
                        }
                    }
                    Err(e) => {
                        failure = Some(e);
                        return Flow::Stop;
                    }
                }
            }
            Wake::Timer(_) => {
                let now = perceiver.stats();
                let d = now.minus(&window.1);
                let secs = window.0.elapsed().as_secs_f64();
                if d.processed > 0 || d.dropped > 0 || d.failed > 0 {
                    tracing::info!(
                        "{} frames processed ({:.1}/s), {} dropped, {} failed; model {:.1} ms, path {:.1} ms, \
                         frame→features {:.1} ms (means); total {} processed, {} dropped",
                        d.processed,
                        d.processed as f64 / secs,
                        d.dropped,
                        d.failed,
                        d.mean_model_ms(),
                        d.mean_path_ms(),
                        d.mean_latency_ms(),
                        now.processed,
                        now.dropped
                    );
                }
                window = (Instant::now(), now);
            }
        }
        Flow::Continue
    })?;
    match failure {
        Some(e) => Err(e.into()),
        None => Ok(perceiver.stats()),
    }
}

/// One wake-up: the newest valid frame, if new, becomes one features sample.
fn process_newest(
    space: &Space,
    frames: &mut blackboard::PayloadReader<'_, Frame>,
    features: &mut blackboard::PayloadWriter<'_, Features>,
    perceiver: &mut Perceiver,
    write_options: WriteOptions,
) -> blackboard::Result<()> {
    let Some(view) = frames.latest()? else {
        perceiver.stats.idle_wakes += 1;
        return Ok(());
    };
    let picked = Instant::now();
    let header = *view.header();
    if perceiver.seen(&header.tag) {
        perceiver.stats.idle_wakes += 1;
        return Ok(());
    }
    let dim = perceiver.dim();
    let model = perceiver.model_name().to_owned();
    let mut outcome = None;
    let written = features.write_with(dim, write_options, |h, out| {
        *h = FeatureHeader::new(dim as u32, header.frame_seq, header.captured_ns, &model);
        let result = perceiver.embed_frame(&header, view.data(), out);
        if result.is_err() {
            // The sample is published whatever happens; make sure it holds nothing that looks like a feature.
            out.fill(f32::NAN);
        }
        outcome = Some(result);
    })?;
    match outcome {
        Some(Err(e)) => {
            tracing::error!("frame {}: {e}", header.frame_seq);
            space
                .with(None, write_options.priority)
                .invalidate(features.key())?;
        }
        Some(Ok(FrameOutcome::Embedded(_))) if written.accepted() => {
            let stats = &mut perceiver.stats;
            stats.written += 1;
            stats.path_ns += picked.elapsed().as_nanos() as u64;
            stats.latency_ns += shared::clock::now_ns().saturating_sub(header.captured_ns);
        }
        Some(Ok(FrameOutcome::Embedded(_))) => perceiver.stats.unwritten += 1,
        Some(Ok(FrameOutcome::AlreadySeen)) | None => {}
    }
    Ok(())
}
