//! The model call: a loaded ONNX session plus its preprocessing, turning RGB frames into feature vectors.

use std::path::{Path, PathBuf};

use ort::session::{HasSelectedOutputs, OutputSelector, RunOptions, Session};
use ort::value::TensorRef;

use crate::engine::{CpuFeatures, EngineChoice};
use crate::error::{Result, VisionError};
pub use crate::graph::select_features;
use crate::graph::{build_session, check_model_file, check_signature};
use crate::model_spec::{Execution, ModelSpec};
use crate::preprocess::Preprocessor;

/// ONNX Runtime's graph optimisation levels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Optimization {
    /// No rewrites.
    Disable,
    /// Constant folding and redundant node removal.
    Basic,
    /// Plus operator fusions (attention, GELU, LayerNorm, …).
    Extended,
    /// Plus layout rewrites (NCHWc convolutions); the fastest on CPU.
    #[default]
    All,
}

/// How ONNX Runtime runs the model.
#[derive(Debug, Clone, PartialEq)]
pub struct EmbedderOptions {
    /// Intra-op threads, the calling thread included (this machine has 2 cores).
    pub threads: usize,
    /// Graph optimisation level.
    pub optimization: Optimization,
    /// Whether ONNX Runtime plans buffers once for the fixed input shape (helps when the shape never changes).
    pub memory_pattern: bool,
    /// Whether idle intra-op threads spin between operators. Off by default: on a 2-core machine shared with the
    /// other agents, spinning threads burn the CPU the others need, and under such load the model call measured
    /// slower with spinning than without.
    pub spinning: bool,
    /// ONNX Runtime library; `None` = [`crate::runtime::default_runtime_library`].
    pub runtime_library: Option<PathBuf>,
    /// Batch size the session is specialised for (`None`: keep the graph's dynamic batch). With a fixed batch,
    /// ONNX Runtime can constant-fold subgraphs that depend on the input shape; for the DINOv2 export that is
    /// the position-embedding interpolation, about 30 ms of every 1-thread call. [`Embedder::embed_batch`] then
    /// runs frames in chunks of this size.
    pub batch: Option<usize>,
    /// Folder where an `All`-level load saves its rewritten graph, which the next load of the same file (same
    /// runtime, batch and CPU) reuses, skipping the rewrites; `None` = off. Default: `$CACHE/optimized`.
    pub graph_cache: Option<PathBuf>,
}

impl Default for EmbedderOptions {
    fn default() -> Self {
        EmbedderOptions {
            threads: 2,
            optimization: Optimization::All,
            memory_pattern: true,
            spinning: false,
            runtime_library: None,
            batch: Some(1),
            graph_cache: Some(crate::optimized::default_dir()),
        }
    }
}

/// A borrowed, tightly packed RGB frame (`width × height × 3` bytes, row-major).
#[derive(Debug, Clone, Copy)]
pub struct RgbFrame<'a> {
    /// The pixels.
    pub data: &'a [u8],
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

/// A decoded image that owns its pixels.
#[derive(Debug, Clone)]
pub struct RgbImage {
    /// Tightly packed RGB bytes.
    pub data: Vec<u8>,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl RgbImage {
    /// Reads and decodes an image file (any format of `shared::image_files`, recognised by its content) into RGB
    /// (alpha dropped, grey expanded).
    pub fn open(path: &Path) -> Result<Self> {
        let read_error = |message: String| VisionError::ImageRead {
            path: path.to_owned(),
            message,
        };
        let decoded = image::ImageReader::open(path)
            .map_err(|e| read_error(e.to_string()))?
            .with_guessed_format()
            .map_err(|e| read_error(e.to_string()))?
            .decode()
            .map_err(|e| read_error(e.to_string()))?
            .into_rgb8();
        let (width, height) = decoded.dimensions();
        Ok(RgbImage {
            data: decoded.into_raw(),
            width,
            height,
        })
    }

    /// A borrowed view of the pixels.
    pub fn frame(&self) -> RgbFrame<'_> {
        RgbFrame {
            data: &self.data,
            width: self.width,
            height: self.height,
        }
    }
}

/// A vision model ready to turn frames into feature vectors.
///
/// One call = preprocess into a reused input buffer, run the session, copy the selected feature out. `run` takes
/// `&mut self` because an ONNX Runtime session must not be run from two threads at once.
pub struct Embedder {
    spec: ModelSpec,
    session: Session,
    preprocessor: Preprocessor,
    input: Vec<f32>,
    run_options: RunOptions<HasSelectedOutputs>,
    /// `Some(n)` when the graph's batch dimension is fixed.
    fixed_batch: Option<usize>,
    /// Which engine runs it, and why that one.
    choice: EngineChoice,
}

impl Embedder {
    /// Loads the model of `spec` on its engine, checks its input and output against the spec (names, shapes,
    /// feature dimension — the last with one warm-up run) and prepares the buffers.
    ///
    /// With [`Execution::Auto`] the engines of [`crate::engine::plan`] are tried in order: one this machine cannot
    /// run, or that fails to load, is passed over, down to `cpu`, whose failure is the error. An engine asked for
    /// by name that cannot run here is [`VisionError::EngineUnavailable`]. The choice and its reasons are logged
    /// once, in the "loaded vision model" line, and kept in [`Self::engine_choice`].
    pub fn load(spec: ModelSpec, options: &EmbedderOptions) -> Result<Self> {
        spec.validate()?;
        let cpu = CpuFeatures::detect();
        let mut choice = EngineChoice {
            engine: spec.execution,
            by_auto: spec.execution == Execution::Auto,
            passed_over: Vec::new(),
            cpu: cpu.summary(),
        };
        let mut embedder = if choice.by_auto {
            let mut loaded = None;
            for engine in crate::engine::candidates(&spec) {
                if let Err(reason) = crate::engine::availability(&spec, engine, &cpu) {
                    choice.passed_over.push((engine, reason));
                    continue;
                }
                match Self::load_engine(spec.clone().with_engine(engine), options) {
                    Ok(embedder) => {
                        loaded = Some(embedder);
                        break;
                    }
                    // `cpu` is the last resort: its error is the model's (missing, corrupt, wrong shape).
                    Err(e) if engine != Execution::Cpu => {
                        choice
                            .passed_over
                            .push((engine, format!("it failed to load: {e}")));
                    }
                    Err(e) => return Err(e),
                }
            }
            // The candidates end with `cpu`, which either loads or returns its error above.
            loaded.ok_or_else(|| VisionError::EngineUnavailable {
                model: spec.name.clone(),
                engine: Execution::Cpu,
                reason: "no engine loaded".to_owned(),
                cpu: cpu.summary(),
            })?
        } else {
            if let Err(reason) = crate::engine::availability(&spec, spec.execution, &cpu) {
                return Err(VisionError::EngineUnavailable {
                    model: spec.name.clone(),
                    engine: spec.execution,
                    reason,
                    cpu: cpu.summary(),
                });
            }
            Self::load_engine(spec, options)?
        };
        choice.engine = embedder.spec.execution;
        tracing::info!(
            model = %embedder.spec.name,
            path = %embedder.spec.resolved_path().display(),
            dim = embedder.spec.dim,
            feature = %embedder.spec.feature,
            threads = options.threads,
            "loaded vision model: {choice}"
        );
        embedder.choice = choice;
        Ok(embedder)
    }

    /// What [`Self::load`] does for one concrete engine (the spec's `execution` is not `auto`).
    ///
    /// A model OpenVINO loaded from its compiled-model cache has been seen to give all-NaN features where the
    /// same model compiled afresh is right (an AMX Xeon, DINOv2 in bf16), so such a load is done again with that
    /// cache emptied (it is moved aside first: a process reading it keeps its open files) before the engine is
    /// given up.
    fn load_engine(spec: ModelSpec, options: &EmbedderOptions) -> Result<Self> {
        let first = Self::load_engine_once(spec.clone(), options);
        let (Err(e @ VisionError::NonFinite { .. }), true, Some(dir)) =
            (&first, spec.execution.is_openvino(), &options.graph_cache)
        else {
            return first;
        };
        let cache = crate::graph::openvino_cache_dir(dir);
        tracing::warn!(error = %e, cache = %cache.display(), "compiling the model again with OpenVINO's model cache emptied");
        let aside = cache.with_extension(format!("stale-{}", std::process::id()));
        match std::fs::rename(&cache, &aside) {
            Ok(()) => {
                if let Err(e) = std::fs::remove_dir_all(&aside) {
                    tracing::warn!(path = %aside.display(), error = %e, "cannot remove the old OpenVINO cache");
                }
                Self::load_engine_once(spec, options)
            }
            // Someone else emptied it first, or it cannot be moved: compile without it.
            Err(_) => Self::load_engine_once(
                spec,
                &EmbedderOptions {
                    graph_cache: None,
                    ..options.clone()
                },
            ),
        }
    }

    fn load_engine_once(spec: ModelSpec, options: &EmbedderOptions) -> Result<Self> {
        let path = spec.resolved_path();
        check_model_file(&spec, &path)?;
        let environment = crate::runtime::environment(options.runtime_library.as_deref())?;
        if spec.execution.is_openvino() {
            // Its own error (plugin missing or unusable), not one blaming the model file.
            crate::runtime::openvino_device(&environment)?;
        }
        let model_error = |message: String| VisionError::ModelLoad {
            model: spec.name.clone(),
            path: path.clone(),
            message,
        };
        let commit = |options: &EmbedderOptions,
                      batch_override: Option<(&str, usize)>,
                      file: &Path,
                      save_to: Option<&Path>| {
            let mut builder =
                build_session(&environment, options, spec.execution).map_err(&model_error)?;
            if let Some((symbol, n)) = batch_override {
                builder = builder
                    .with_dimension_override(symbol, n as i64)
                    .map_err(|e| model_error(e.to_string()))?;
            }
            if let Some(save_to) = save_to {
                builder = builder
                    .with_optimized_model_path(save_to)
                    .map_err(|e| model_error(e.to_string()))?;
            }
            builder
                .commit_from_file(file)
                .map_err(|e| model_error(e.to_string()))
        };
        // OpenVINO compiles the graph itself; ONNX Runtime's rewritten graph is not what it runs.
        let cached = match (&options.graph_cache, options.optimization) {
            (Some(dir), Optimization::All) if !spec.execution.is_openvino() => {
                let library = options
                    .runtime_library
                    .clone()
                    .unwrap_or_else(crate::runtime::default_runtime_library);
                crate::optimized::path_for(dir, &path, &library, options.batch.map(|n| n.max(1)))
            }
            _ => None,
        };
        let from_cache = cached
            .as_deref()
            .filter(|c| c.is_file())
            .and_then(|c| load_saved_graph(&spec, options, c, &commit));
        let (session, batch) = match from_cache {
            Some(loaded) => loaded,
            None => {
                // The final, optimising load saves its graph for the next start; if saving is what fails (a
                // read-only or full cache), load again without it.
                let optimising =
                    |options: &EmbedderOptions, batch_override: Option<(&str, usize)>| {
                        let Some(target) = cached.as_deref() else {
                            let result = commit(options, batch_override, &path, None);
                            // OpenVINO fails the load when it cannot keep its compiled model (a read-only or
                            // full cache); the model itself runs without that.
                            if let (Err(e), true, Some(_)) =
                                (&result, spec.execution.is_openvino(), &options.graph_cache)
                            {
                                tracing::warn!(error = %e, "loading with OpenVINO's model cache failed; loading without it");
                                let without = EmbedderOptions {
                                    graph_cache: None,
                                    ..options.clone()
                                };
                                return commit(&without, batch_override, &path, None);
                            }
                            return result;
                        };
                        let saving = target
                            .parent()
                            .is_some_and(|dir| std::fs::create_dir_all(dir).is_ok())
                            .then(|| crate::optimized::temporary_for(target));
                        let result = commit(options, batch_override, &path, saving.as_deref());
                        match (result, saving) {
                            (Ok(session), Some(tmp)) => {
                                match std::fs::rename(&tmp, target) {
                                    Ok(()) => crate::optimized::remove_stale(target),
                                    Err(e) => {
                                        tracing::warn!(path = %target.display(), error = %e, "cannot keep the optimised graph");
                                        let _ = std::fs::remove_file(&tmp);
                                    }
                                }
                                Ok(session)
                            }
                            (Err(e), Some(tmp)) => {
                                let _ = std::fs::remove_file(&tmp);
                                tracing::warn!(error = %e, "loading while saving the optimised graph failed; loading without saving it");
                                commit(options, batch_override, &path, None)
                            }
                            (result, None) => result,
                        }
                    };
                // The batch dimension's symbol is only known once the graph is loaded, so specialising it takes a
                // first, unoptimised (cheap) load to read the signature.
                let probe_options = EmbedderOptions {
                    optimization: Optimization::Disable,
                    threads: 1,
                    ..options.clone()
                };
                let mut session = if options.batch.is_some() {
                    // It only reads the signature: ONNX Runtime's CPU side does that without compiling.
                    build_session(&environment, &probe_options, Execution::Cpu)
                        .map_err(&model_error)?
                        .commit_from_file(&path)
                        .map_err(|e| model_error(e.to_string()))?
                } else {
                    optimising(options, None)?
                };
                let mut batch = check_signature(&spec, &session)?;
                match (options.batch, batch.fixed, batch.symbol.clone()) {
                    (Some(n), None, Some(symbol)) => {
                        session = optimising(options, Some((&symbol, n.max(1))))?;
                        batch = check_signature(&spec, &session)?;
                    }
                    (Some(_), _, _) => session = optimising(options, None)?,
                    (None, _, _) => {}
                }
                (session, batch)
            }
        };
        let fixed_batch = batch.fixed;
        let run_options = RunOptions::new()
            .map_err(|e| model_error(e.to_string()))?
            .with_outputs(OutputSelector::no_default().with(spec.selected_output()));
        let preprocessor = Preprocessor::new(&spec)?;
        let input = vec![0.0; preprocessor.input_len()];
        let choice = EngineChoice {
            engine: spec.execution,
            by_auto: false,
            passed_over: Vec::new(),
            cpu: String::new(),
        };
        let mut embedder = Embedder {
            spec,
            session,
            preprocessor,
            input,
            run_options,
            fixed_batch,
            choice,
        };
        embedder.warm_up()?;
        Ok(embedder)
    }

    /// Runs one all-zero input: proves the output really has `dim` values and takes ONNX Runtime's slow first run
    /// out of the first frame.
    fn warm_up(&mut self) -> Result<()> {
        let batch = self.fixed_batch.unwrap_or(1).max(1);
        let zeros = vec![0.0; self.preprocessor.input_len() * batch];
        let mut out = vec![0.0; self.spec.dim * batch];
        self.embed_preprocessed(&zeros, batch, &mut out)
            .map_err(|e| match e {
                VisionError::Inference { model, message } => {
                    VisionError::ModelMismatch { model, message }
                }
                other => other,
            })
    }

    /// The spec this embedder was loaded from, its `execution` the engine that runs it (never `auto`).
    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// Which engine runs the model and why that one.
    pub fn engine_choice(&self) -> &EngineChoice {
        &self.choice
    }

    /// Length of every feature vector.
    pub fn dim(&self) -> usize {
        self.spec.dim
    }

    /// Floats in one preprocessed image (`3 × S × S`).
    pub fn input_len(&self) -> usize {
        self.preprocessor.input_len()
    }

    /// Preprocesses one frame into `out` ([`Self::input_len`] floats) exactly as the embed calls do.
    pub fn preprocess(&mut self, frame: RgbFrame<'_>, out: &mut [f32]) -> Result<()> {
        self.preprocessor
            .run(frame.data, frame.width, frame.height, out)
    }

    /// The feature vector of one frame, written into `out` (`dim` floats) — e.g. straight into a shared-memory
    /// sample.
    pub fn embed_into(&mut self, frame: RgbFrame<'_>, out: &mut [f32]) -> Result<()> {
        if !matches!(self.fixed_batch, None | Some(1)) {
            let feature = self.embed_batch(&[frame])?.concat();
            if out.len() != feature.len() {
                return Err(VisionError::Inference {
                    model: self.spec.name.clone(),
                    message: format!(
                        "output buffer holds {} floats, want {}",
                        out.len(),
                        feature.len()
                    ),
                });
            }
            out.copy_from_slice(&feature);
            return Ok(());
        }
        self.preprocessor
            .run(frame.data, frame.width, frame.height, &mut self.input)?;
        run_model(
            &mut self.session,
            &self.run_options,
            &self.spec,
            &self.input,
            1,
            out,
        )
    }

    /// The feature vector of one tightly packed RGB frame of any size.
    pub fn embed_rgb(&mut self, rgb: &[u8], width: u32, height: u32) -> Result<Vec<f32>> {
        let mut out = vec![0.0; self.spec.dim];
        self.embed_into(
            RgbFrame {
                data: rgb,
                width,
                height,
            },
            &mut out,
        )?;
        Ok(out)
    }

    /// The feature vectors of several frames: one run when the graph's batch is dynamic, else chunks of its
    /// fixed batch size (the last one padded with zeros).
    pub fn embed_batch(&mut self, frames: &[RgbFrame<'_>]) -> Result<Vec<Vec<f32>>> {
        let (len, dim) = (self.preprocessor.input_len(), self.spec.dim);
        let step = self.fixed_batch.unwrap_or(frames.len()).max(1);
        let mut input = vec![0.0; len * step];
        let mut out = vec![0.0; dim * step];
        let mut features = Vec::with_capacity(frames.len());
        for chunk in frames.chunks(step) {
            input.fill(0.0);
            for (frame, slot) in chunk.iter().zip(input.chunks_exact_mut(len)) {
                self.preprocessor
                    .run(frame.data, frame.width, frame.height, slot)?;
            }
            self.embed_preprocessed(&input, step, &mut out)?;
            features.extend(out.chunks_exact(dim).take(chunk.len()).map(<[f32]>::to_vec));
        }
        Ok(features)
    }

    /// The feature vector of an image file (PNG, JPEG, BMP, TIFF, WebP, …).
    pub fn embed_path(&mut self, path: &Path) -> Result<Vec<f32>> {
        let image = RgbImage::open(path)?;
        self.embed_rgb(&image.data, image.width, image.height)
    }

    /// Only the model call: `batch` already preprocessed images in `input` (NCHW) → `batch × dim` floats in `out`.
    pub fn embed_preprocessed(
        &mut self,
        input: &[f32],
        batch: usize,
        out: &mut [f32],
    ) -> Result<()> {
        run_model(
            &mut self.session,
            &self.run_options,
            &self.spec,
            input,
            batch,
            out,
        )
    }
}

fn run_model(
    session: &mut Session,
    run_options: &RunOptions<HasSelectedOutputs>,
    spec: &ModelSpec,
    input: &[f32],
    batch: usize,
    out: &mut [f32],
) -> Result<()> {
    let fail = |message: String| VisionError::Inference {
        model: spec.name.clone(),
        message,
    };
    let size = spec.input_size as usize;
    if batch == 0 || input.len() != batch * 3 * size * size || out.len() != batch * spec.dim {
        return Err(fail(format!(
            "buffer sizes do not match batch {batch}: input {} floats (want {}), output {} (want {})",
            input.len(),
            batch * 3 * size * size,
            out.len(),
            batch * spec.dim
        )));
    }
    let tensor = TensorRef::from_array_view(([batch, 3, size, size], input))
        .map_err(|e| fail(e.to_string()))?;
    let outputs = session
        .run_with_options(ort::inputs![spec.input.as_str() => tensor], run_options)
        .map_err(|e| fail(e.to_string()))?;
    let name = spec.selected_output();
    let value = outputs
        .get(name)
        .ok_or_else(|| fail(format!("the run returned no output `{name}`")))?;
    let (shape, data) = value
        .try_extract_tensor::<f32>()
        .map_err(|e| fail(format!("output `{name}`: {e}")))?;
    select_features(spec.feature, shape, data, batch, spec.dim, out)
        .map_err(|m| fail(format!("output `{name}`: {m}")))?;
    // A reduced-precision engine can overflow inside the graph (OpenVINO's bf16 on some CPUs gives DINOv2 all-NaN
    // features); such a vector must never be published or taught, and `auto` must pass that engine over.
    if let Some(index) = out.iter().position(|v| !v.is_finite()) {
        return Err(VisionError::NonFinite {
            model: spec.name.clone(),
            engine: spec.execution,
            value: out[index],
            index,
        });
    }
    Ok(())
}

/// Loads a graph saved by an earlier optimising load, with rewrites off (it is already rewritten). Anything
/// amiss — the file unreadable, a signature that differs from the spec, a batch other than the one asked for —
/// removes the file and returns `None`, and the caller loads the model itself.
fn load_saved_graph<F>(
    spec: &ModelSpec,
    options: &EmbedderOptions,
    saved: &Path,
    commit: &F,
) -> Option<(Session, crate::graph::BatchDim)>
where
    F: Fn(&EmbedderOptions, Option<(&str, usize)>, &Path, Option<&Path>) -> Result<Session>,
{
    let as_saved = EmbedderOptions {
        optimization: Optimization::Disable,
        ..options.clone()
    };
    let loaded = commit(&as_saved, None, saved, None).and_then(|session| {
        let batch = check_signature(spec, &session)?;
        Ok((session, batch))
    });
    let problem = match loaded {
        Ok((session, batch)) if options.batch.is_none_or(|n| batch.fixed == Some(n.max(1))) => {
            tracing::debug!(path = %saved.display(), "loaded the saved optimised graph");
            return Some((session, batch));
        }
        Ok(_) => "its batch dimension differs".to_owned(),
        Err(e) => e.to_string(),
    };
    tracing::warn!(path = %saved.display(), %problem, "discarding the saved optimised graph");
    let _ = std::fs::remove_file(saved);
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedder_can_move_to_another_thread() {
        fn assert_send<T: Send>() {}
        assert_send::<Embedder>();
    }

    #[test]
    fn missing_model_file_names_the_fetch_script() {
        let spec = ModelSpec {
            path: PathBuf::from("/nonexistent/whatisthis/model.onnx"),
            ..ModelSpec::dinov2_s14()
        };
        let err = Embedder::load(spec, &EmbedderOptions::default()).err();
        let text = err.map(|e| e.to_string()).unwrap_or_default();
        for needed in ["scripts/fetch-models", "/nonexistent"] {
            assert!(text.contains(needed), "{needed} not in: {text}");
        }
    }

    #[test]
    fn missing_runtime_library_names_the_fetch_script() {
        let dir = tempfile::tempdir().unwrap();
        let model = dir.path().join("m.onnx");
        std::fs::write(&model, b"not a model").unwrap();
        let spec = ModelSpec {
            path: model,
            ..ModelSpec::dinov2_s14()
        };
        let options = EmbedderOptions {
            runtime_library: Some(dir.path().join("libonnxruntime.so.1.32.0")),
            ..EmbedderOptions::default()
        };
        // Another test in this process may already have loaded the real library; then the model is what fails.
        match Embedder::load(spec, &options) {
            Err(VisionError::RuntimeMissing { path }) => assert!(path.starts_with(dir.path())),
            Err(VisionError::ModelLoad { .. }) => {}
            Err(other) => panic!("unexpected error: {other}"),
            Ok(_) => panic!("a text file loaded as a model"),
        }
    }

    #[test]
    fn unreadable_images_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let bad = dir.path().join("broken.png");
        std::fs::write(&bad, b"\x89PNG\r\n\x1a\nnot really").unwrap();
        for path in [bad, dir.path().join("absent.jpg")] {
            let err = RgbImage::open(&path).unwrap_err();
            assert!(
                matches!(&err, VisionError::ImageRead { path: p, .. } if *p == path),
                "{err}"
            );
            assert!(err.to_string().contains(&*path.to_string_lossy()));
        }
    }

    #[test]
    fn decoded_images_are_rgb() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("grey.png");
        image::GrayImage::from_pixel(5, 4, image::Luma([77]))
            .save(&path)
            .unwrap();
        let img = RgbImage::open(&path).unwrap();
        assert_eq!((img.width, img.height, img.data.len()), (5, 4, 60));
        assert!(img.data.iter().all(|&v| v == 77));
    }
}
