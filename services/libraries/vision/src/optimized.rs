//! A cache of ONNX Runtime's optimised graphs, so that a restarted agent skips the graph rewrites.
//!
//! Loading a model at the `All` level spends most of its time rewriting the graph (fusions, constant folding,
//! layout changes); for DINOv2 that is most of the load, and a perception agent restarted by the supervisor waits
//! for it before its first feature vector. ONNX Runtime can save the rewritten graph and load it back with
//! rewrites off, which gives the same session. The saved graph may contain layout rewrites for this CPU, so the
//! file's key covers everything the rewrite depends on: the model file (path, size, modification time), the
//! runtime library (the same), the batch size and the CPU's feature flags. Any doubt — unreadable, corrupt, or a
//! signature that does not match — and the file is removed and the model loaded the ordinary way; a cache that
//! cannot be written (read-only or full disk) only costs the speed-up.

use std::collections::hash_map::DefaultHasher;
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

/// The default folder of the saved graphs, inside the project's cache.
pub(crate) fn default_dir() -> PathBuf {
    shared::paths::cache_dir().join("optimized")
}

/// Where in `dir` the optimised graph of `model` for these settings lives (whether or not it exists yet); `None` when a
/// file the key needs cannot be read.
pub(crate) fn path_for(
    dir: &Path,
    model: &Path,
    runtime_library: &Path,
    batch: Option<usize>,
) -> Option<PathBuf> {
    let mut hasher = DefaultHasher::new();
    file_identity(model)?.hash(&mut hasher);
    file_identity(runtime_library)?.hash(&mut hasher);
    batch.hash(&mut hasher);
    cpu_flags().hash(&mut hasher);
    let stem = model.file_stem()?.to_string_lossy().into_owned();
    Some(dir.join(format!("{stem}.{:016x}.onnx", hasher.finish())))
}

/// Removes the other saved graphs of the same model (older settings or older files), keeping `keep`.
pub(crate) fn remove_stale(keep: &Path) {
    let (Some(folder), Some(name)) = (keep.parent(), keep.file_name()) else {
        return;
    };
    let name = name.to_string_lossy();
    let Some(stem) = stem_of(&name) else {
        return;
    };
    let Ok(entries) = std::fs::read_dir(folder) else {
        return;
    };
    for entry in entries.flatten() {
        let other = entry.file_name().to_string_lossy().into_owned();
        if other != name && stem_of(&other) == Some(stem) {
            // Another process may be removing it too.
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// The model's stem in a saved graph's name `{stem}.{key}.onnx` (the stem may contain dots itself).
fn stem_of(name: &str) -> Option<&str> {
    name.strip_suffix(".onnx")?
        .rsplit_once('.')
        .map(|(stem, _)| stem)
}

/// A temporary name next to `target`, unique to this process and call, for writing it before the rename.
pub(crate) fn temporary_for(target: &Path) -> PathBuf {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    let mut name = target.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".{}-{n}.tmp", std::process::id()));
    target.with_file_name(name)
}

fn file_identity(path: &Path) -> Option<(PathBuf, u64, u128)> {
    let meta = std::fs::metadata(path).ok()?;
    let modified = meta.modified().ok()?.duration_since(UNIX_EPOCH).ok()?;
    let absolute = std::fs::canonicalize(path).ok()?;
    Some((absolute, meta.len(), modified.as_nanos()))
}

/// The first `flags` line of /proc/cpuinfo (empty where there is none): what the layout rewrites depend on.
fn cpu_flags() -> String {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let flags = cpuinfo.lines().find(|l| l.starts_with("flags"));
    flags.unwrap_or_default().to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_key_follows_the_model_file_and_the_batch() {
        let dir = tempfile::tempdir().unwrap();
        let model = dir.path().join("m.onnx");
        let lib = dir.path().join("lib.so");
        std::fs::write(&model, b"one").unwrap();
        std::fs::write(&lib, b"lib").unwrap();
        let a = path_for(dir.path(), &model, &lib, Some(1)).unwrap();
        assert_eq!(a, path_for(dir.path(), &model, &lib, Some(1)).unwrap());
        assert_ne!(a, path_for(dir.path(), &model, &lib, Some(2)).unwrap());
        assert!(a.file_name().unwrap().to_string_lossy().starts_with("m."));
        std::fs::write(&model, b"longer").unwrap();
        assert_ne!(a, path_for(dir.path(), &model, &lib, Some(1)).unwrap());
        assert_eq!(
            path_for(dir.path(), &dir.path().join("absent.onnx"), &lib, Some(1)),
            None
        );
    }

    #[test]
    fn stale_graphs_of_the_same_model_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["m.1.onnx", "m.2.onnx", "other.1.onnx", "m.v2.1.onnx"] {
            std::fs::write(dir.path().join(name), b"x").unwrap();
        }
        remove_stale(&dir.path().join("m.2.onnx"));
        let mut left: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, ["m.2.onnx", "m.v2.1.onnx", "other.1.onnx"]);
        let tmp = temporary_for(&dir.path().join("m.2.onnx"));
        assert!(tmp.to_string_lossy().ends_with(".tmp"));
        assert_ne!(tmp, temporary_for(&dir.path().join("m.2.onnx")));
    }
}
