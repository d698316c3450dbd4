//! Loading the ONNX Runtime shared library, once per process.
//!
//! `ort` is built with `load-dynamic`: the library is opened at run time. If any `ort` call happens before it is
//! opened, `ort` looks for `libonnxruntime.so` on its own and panics when it is not found, so every path into
//! `ort` in this crate goes through [`environment`] first, which checks the file and returns an error instead.
//! ONNX Runtime allows one environment per process, so the first successful load is kept and shared.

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

struct Loaded {
    library: PathBuf,
    environment: Environment,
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
    });
    Ok(environment)
}
