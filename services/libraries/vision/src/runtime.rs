//! Loading the ONNX Runtime shared library, once per process.
//!
//! `ort` is built with `load-dynamic`: the library is opened at run time. If any `ort` call happens before it is
//! opened, `ort` looks for `libonnxruntime.so` on its own and panics when it is not found, so every path into
//! `ort` in this crate goes through [`environment`] first, which checks the file and returns an error instead.
//! ONNX Runtime allows one environment per process, so the first successful load is kept and shared.
//!
//! The OpenVINO execution provider is a plugin library (`scripts/fetch-models` unpacks PyPI's
//! `onnxruntime-ep-openvino` into the cache's `lib/openvino-ep/`, beside the OpenVINO runtime it bundles). It is
//! registered with the environment the first time a model asks for it ([`openvino_device`]), so processes that
//! never use it never open it.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use ort::environment::Environment;

use crate::error::{Result, VisionError};

/// File name of the ONNX Runtime library that `scripts/fetch-models` puts into the cache's `lib/` folder.
pub const RUNTIME_LIBRARY_FILE: &str = "libonnxruntime.so.1.32.0";

/// Environment variable naming another ONNX Runtime library (the variable `ort` itself reads).
pub const RUNTIME_LIBRARY_ENV: &str = "ORT_DYLIB_PATH";

/// The library used when no path is configured: `$ORT_DYLIB_PATH`, else the cache's `lib/` copy.
pub fn default_runtime_library() -> PathBuf {
    match std::env::var_os(RUNTIME_LIBRARY_ENV).filter(|v| !v.is_empty()) {
        Some(path) => PathBuf::from(path),
        None => shared::paths::lib_dir().join(RUNTIME_LIBRARY_FILE),
    }
}

/// Folder of the OpenVINO execution provider plugin under the cache's `lib/`.
pub const OPENVINO_DIR: &str = "openvino-ep";
/// The plugin's file name.
pub const OPENVINO_PLUGIN_FILE: &str = "libonnxruntime_providers_openvino_plugin.so";
/// Environment variable naming another copy of the plugin.
pub const OPENVINO_PLUGIN_ENV: &str = "WHATISTHIS_OPENVINO_EP";
/// The execution provider's name, as the plugin reports it.
pub const OPENVINO_EP: &str = "OpenVINOExecutionProvider";

/// The plugin used: `$WHATISTHIS_OPENVINO_EP`, else the cache's copy.
pub fn default_openvino_plugin() -> PathBuf {
    match std::env::var_os(OPENVINO_PLUGIN_ENV).filter(|v| !v.is_empty()) {
        Some(path) => PathBuf::from(path),
        None => shared::paths::lib_dir()
            .join(OPENVINO_DIR)
            .join(OPENVINO_PLUGIN_FILE),
    }
}

struct Loaded {
    library: PathBuf,
    environment: Environment,
    /// The OpenVINO plugin, once registered.
    openvino: Option<PathBuf>,
}

static LOADED: Mutex<Option<Loaded>> = Mutex::new(None);

/// The process's ONNX Runtime environment, loading `library` (or [`default_runtime_library`]) the first time.
///
/// A later call naming a different library gets the one already loaded (a process cannot load two), with a
/// warning in the log.
pub fn environment(library: Option<&Path>) -> Result<Environment> {
    let wanted = library.map_or_else(default_runtime_library, Path::to_path_buf);
    // A poisoned lock only means another thread panicked while loading; the Option inside is still consistent.
    let mut loaded = LOADED
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(done) = loaded.as_ref() {
        if done.library != wanted {
            tracing::warn!(
                loaded = %done.library.display(),
                requested = %wanted.display(),
                "ONNX Runtime is already loaded in this process; keeping the first library"
            );
        }
        return Ok(done.environment.clone());
    }
    if !wanted.is_file() {
        return Err(VisionError::RuntimeMissing { path: wanted });
    }
    // `ort` resolves relative paths against the executable's folder; the user meant the working directory.
    let absolute = std::path::absolute(&wanted).unwrap_or_else(|_| wanted.clone());
    let load_error = |message: String| VisionError::RuntimeLoad {
        path: absolute.clone(),
        message,
    };
    let environment = ort::init_from(&absolute)
        .map_err(|e| load_error(e.to_string()))?
        .with_name("whatisthis-vision")
        .with_telemetry(false)
        .build()
        .map_err(|e| load_error(e.to_string()))?;
    tracing::debug!(library = %absolute.display(), "loaded ONNX Runtime");
    *loaded = Some(Loaded {
        library: wanted,
        environment: environment.clone(),
        openvino: None,
    });
    Ok(environment)
}

/// The OpenVINO execution provider's CPU device in `environment` (the process's, from [`environment`]),
/// registering the plugin at [`default_openvino_plugin`] first if this process has not yet.
pub fn openvino_device(environment: &Environment) -> Result<ort::device::Device<'_>> {
    let plugin = default_openvino_plugin();
    {
        let mut loaded = LOADED
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        let done = loaded
            .as_mut()
            .ok_or_else(|| VisionError::AcceleratorLoad {
                path: plugin.clone(),
                message: "ONNX Runtime is not loaded yet".to_owned(),
            })?;
        if done.openvino.is_none() {
            if !plugin.is_file() {
                return Err(VisionError::AcceleratorMissing { path: plugin });
            }
            let absolute = std::path::absolute(&plugin).unwrap_or_else(|_| plugin.clone());
            environment
                .register_ep_library("openvino", &absolute)
                .map_err(|e| VisionError::AcceleratorLoad {
                    path: absolute.clone(),
                    message: e.to_string(),
                })?;
            tracing::debug!(plugin = %absolute.display(), "registered the OpenVINO execution provider");
            done.openvino = Some(absolute);
        }
    }
    environment
        .devices()
        .find(|d| {
            d.ep().is_ok_and(|ep| ep == OPENVINO_EP)
                && d.hardware_device().ty() == ort::memory::DeviceType::CPU
        })
        .ok_or_else(|| VisionError::AcceleratorLoad {
            path: plugin,
            message: format!("{OPENVINO_EP} offers no CPU device on this machine"),
        })
}
