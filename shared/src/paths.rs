//! Where the project keeps files that are not in the checkout: downloaded wheels, converted models, the ONNX
//! Runtime library, sample images. One directory, so a user can see and delete everything at once.

use std::path::PathBuf;

/// Environment variable that moves the cache directory.
pub const CACHE_ENV: &str = "WHATISTHIS_CACHE";

/// The project's cache directory: `$WHATISTHIS_CACHE`, else `$XDG_CACHE_HOME/whatisthis`, else
/// `~/.cache/whatisthis`, else `/tmp/whatisthis-cache` when there is no home directory at all.
pub fn cache_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os(CACHE_ENV).filter(|v| !v.is_empty()) {
        return PathBuf::from(dir);
    }
    if let Some(dir) = std::env::var_os("XDG_CACHE_HOME").filter(|v| !v.is_empty()) {
        return PathBuf::from(dir).join("whatisthis");
    }
    match std::env::var_os("HOME").filter(|v| !v.is_empty()) {
        Some(home) => PathBuf::from(home).join(".cache").join("whatisthis"),
        None => PathBuf::from("/tmp/whatisthis-cache"),
    }
}

/// Converted models (`*.onnx`, `ggml-*.bin`).
pub fn models_dir() -> PathBuf {
    cache_dir().join("models")
}

/// Native libraries fetched from wheels (the ONNX Runtime shared library).
pub fn lib_dir() -> PathBuf {
    cache_dir().join("lib")
}

/// Sample images fetched from registry packages (scikit-image's photos).
pub fn images_dir() -> PathBuf {
    cache_dir().join("images")
}
