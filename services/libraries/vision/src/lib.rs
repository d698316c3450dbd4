//! Frames in, feature vectors out: the vision side of whatisthis.
//!
//! A [`ModelSpec`] describes a frozen vision model as data (ONNX file, tensor names, input size, resize policy,
//! normalisation, which output becomes the feature, its dimension); [`ModelRegistry`] holds the built-in specs and
//! those a TOML file adds. [`Preprocessor`] does the paper's preparation of a frame of any size (short side to
//! 224, centre crop, per-channel normalisation into NCHW float32) and [`Embedder`] runs the model through ONNX
//! Runtime. The perception agent, the `embed` tool, the benchmarks and the evaluation all go through this crate,
//! so a feature means the same thing everywhere:
//!
//! ```no_run
//! # fn main() -> Result<(), vision::VisionError> {
//! // `auto` (the default) picks the fastest engine this CPU runs accurately: bf16 on AMX, else fp32.
//! let spec = vision::ModelRegistry::builtin().select("dinov2-s14")?;
//! let mut embedder = vision::Embedder::load(spec, &vision::EmbedderOptions::default())?;
//! let frame = vec![0u8; 640 * 480 * 3];
//! let feature: Vec<f32> = embedder.embed_rgb(&frame, 640, 480)?;
//! assert_eq!(feature.len(), embedder.dim());
//! // The perception agent's loop writes straight into its outgoing buffer instead:
//! let mut sample = vec![0.0f32; embedder.dim()];
//! embedder.embed_into(vision::RgbFrame { data: &frame, width: 640, height: 480 }, &mut sample)?;
//! # Ok(())
//! # }
//! ```
//!
//! This crate must never touch the blackboard, open a camera or spawn processes, never download anything (files
//! come from `scripts/fetch-models`), and never panic on bad input: missing runtime, missing or corrupt model,
//! wrong dimension and unreadable images are [`VisionError`]s.

pub mod embedder;
pub mod engine;
pub mod error;
mod graph;
pub mod model_spec;
mod optimized;
pub mod preprocess;
pub mod registry;
pub mod runtime;

pub use embedder::{Embedder, EmbedderOptions, Optimization, RgbFrame, RgbImage};
pub use engine::{CpuFeatures, EngineChoice};
pub use error::{Result, VisionError, FETCH_SCRIPT};
pub use model_spec::{
    Execution, FeatureSelect, ModelSpec, ResizeFilter, ResizePolicy, DEFAULT_MODEL,
};
pub use preprocess::{Preprocessor, SourceWindow};
pub use registry::ModelRegistry;
