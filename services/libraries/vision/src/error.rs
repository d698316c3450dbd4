//! The one error type of the crate: every variant says what failed, on which file or model, and what to do.

use std::path::PathBuf;

/// Script that puts the ONNX Runtime library, the models and the sample images into the cache directory.
pub const FETCH_SCRIPT: &str = "scripts/fetch-models";

/// Everything that can go wrong between a frame and its feature vector.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// The ONNX Runtime shared library is not where we look for it.
    #[error(
        "ONNX Runtime library not found at {path} — run `{FETCH_SCRIPT}` to fetch it, or point \
         ORT_DYLIB_PATH (or the `ort_library` option) at a libonnxruntime.so ≥ 1.31"
    )]
    RuntimeMissing {
        /// Where we looked.
        path: PathBuf,
    },
    /// The library exists but could not be loaded or initialised (wrong version, wrong architecture, corrupt).
    #[error("cannot load ONNX Runtime from {path}: {message} — re-run `{FETCH_SCRIPT}` or set ORT_DYLIB_PATH")]
    RuntimeLoad {
        /// The library file.
        path: PathBuf,
        /// What ONNX Runtime or the loader said.
        message: String,
    },
    /// A model asks for the OpenVINO execution provider and its plugin is not where we look for it.
    #[error(
        "OpenVINO execution provider not found at {path} — run `{FETCH_SCRIPT} --only openvino-ep`, point \
         WHATISTHIS_OPENVINO_EP at libonnxruntime_providers_openvino_plugin.so, or use a model with \
         execution = \"cpu\""
    )]
    AcceleratorMissing {
        /// Where we looked.
        path: PathBuf,
    },
    /// The OpenVINO plugin exists but could not be registered or offers no CPU device.
    #[error("cannot use the OpenVINO execution provider {path}: {message} — re-run `{FETCH_SCRIPT} --only openvino-ep`, or use a model with execution = \"cpu\"")]
    AcceleratorLoad {
        /// The plugin file.
        path: PathBuf,
        /// What ONNX Runtime or the plugin said.
        message: String,
    },
    /// The model asks for an engine by name that this machine cannot run (not a fault of the model file).
    #[error(
        "model `{model}`: engine `{engine}` cannot run on this machine: {reason} (CPU: {cpu}) — ask for engine `auto` \
         instead (`--model {model}@auto`, or execution = \"auto\" in the model config), which falls back to \
         one that runs here"
    )]
    EngineUnavailable {
        /// Name of the model spec.
        model: String,
        /// The engine asked for.
        engine: crate::model_spec::Execution,
        /// Why it cannot run here.
        reason: String,
        /// The CPU's features as the selection saw them.
        cpu: String,
    },
    /// The model file does not exist.
    #[error("model `{model}`: file {path} not found — run `{FETCH_SCRIPT}`, or fix `path` in the model config")]
    ModelMissing {
        /// Name of the model spec.
        model: String,
        /// The resolved path.
        path: PathBuf,
    },
    /// The model file exists but ONNX Runtime refused it (truncated download, not an ONNX file, unsupported op).
    #[error("model `{model}`: cannot load {path}: {message} — the file may be corrupt; delete it and re-run `{FETCH_SCRIPT}`")]
    ModelLoad {
        /// Name of the model spec.
        model: String,
        /// The resolved path.
        path: PathBuf,
        /// What ONNX Runtime said.
        message: String,
    },
    /// The model loaded but does not look like the spec says (names, shapes, dimension).
    #[error("model `{model}`: {message}")]
    ModelMismatch {
        /// Name of the model spec.
        model: String,
        /// What differs from the spec.
        message: String,
    },
    /// A model spec is inconsistent on its own (before any file is opened).
    #[error("model spec `{model}`: {message}")]
    InvalidSpec {
        /// Name of the model spec.
        model: String,
        /// What is wrong.
        message: String,
    },
    /// No model of that name is built in or configured.
    #[error("unknown model `{name}`; known models: {known}")]
    UnknownModel {
        /// The requested name.
        name: String,
        /// Comma-separated names that exist.
        known: String,
    },
    /// A model registry file could not be read or parsed.
    #[error("model config {path}: {message}")]
    Config {
        /// The TOML file.
        path: PathBuf,
        /// Why it was refused.
        message: String,
    },
    /// A frame buffer does not match the width and height it claims.
    #[error("invalid frame: {0}")]
    InvalidFrame(String),
    /// An image file could not be read or decoded.
    #[error("cannot read image {path}: {message}")]
    ImageRead {
        /// The image file.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// ONNX Runtime failed while running a loaded model.
    #[error("model `{model}`: inference failed: {message}")]
    Inference {
        /// Name of the model spec.
        model: String,
        /// What ONNX Runtime said.
        message: String,
    },
    /// The model ran but gave a feature value that is NaN or infinite: a reduced-precision engine that overflows
    /// inside the graph, or a broken model. Such a vector is never returned.
    #[error(
        "model `{model}`: engine {engine} gave a non-finite feature value ({value} at index {index}); \
         run it as {model}@cpu or {model}@auto"
    )]
    NonFinite {
        /// Name of the model spec.
        model: String,
        /// The engine that ran it.
        engine: crate::Execution,
        /// The first bad value.
        value: f32,
        /// Its index in the output buffer.
        index: usize,
    },
}

/// Result with [`VisionError`].
pub type Result<T, E = VisionError> = std::result::Result<T, E>;
