//! `scripts/fetch-models` (and so `scripts/setup`) with an int8 variant whose accuracy check fails on this CPU: the
//! run still succeeds, says in one line that the variant is unavailable here, writes the verdict the vision crate
//! reads, and a second run does not check again.
//!
//! It runs on a cache of its own that borrows the real cache's downloads, venv and photos (read only), so nothing
//! is fetched and the real cache is never written.

use std::path::{Path, PathBuf};
use std::process::Command;

fn require(path: PathBuf) -> PathBuf {
    assert!(
        path.exists(),
        "{} is missing — run `scripts/fetch-models` first",
        path.display()
    );
    path
}

/// A cache whose downloads, venv and photos are the real cache's, with a copy of its manifest and of the fp32
/// DINOv2 model (hard-linked where the file system allows).
fn borrowed_cache(dir: &Path) -> PathBuf {
    let real = shared::paths::cache_dir();
    let cache = dir.join("cache");
    std::fs::create_dir_all(cache.join("models")).unwrap_or_else(|e| panic!("{e}"));
    for shared_dir in ["downloads", "venv", "images"] {
        std::os::unix::fs::symlink(require(real.join(shared_dir)), cache.join(shared_dir))
            .unwrap_or_else(|e| panic!("{e}"));
    }
    std::fs::copy(
        require(real.join("manifest.json")),
        cache.join("manifest.json"),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let model = "models/dinov2-s14.onnx";
    if std::fs::hard_link(require(real.join(model)), cache.join(model)).is_err() {
        std::fs::copy(real.join(model), cache.join(model)).unwrap_or_else(|e| panic!("{e}"));
    }
    cache
}

fn fetch(cache: &Path) -> (bool, String) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/fetch-models");
    let out = Command::new("bash")
        .arg(&script)
        .arg("--cache")
        .arg(cache)
        .args(["--only", "dinov2-s14-int8"])
        // A cosine can never exceed 1: the check fails on every CPU.
        .env("WIT_INT8_MIN_COSINE", "1.01")
        .output()
        .unwrap_or_else(|e| panic!("running {}: {e}", script.display()));
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_failed_variant_check_leaves_setup_successful() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    let cache = borrowed_cache(dir.path());
    let (ok, stderr) = fetch(&cache);
    assert!(ok, "fetch-models failed: {stderr}");
    let said: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("unavailable on this CPU: models/dinov2-s14-int8.onnx"))
        .collect();
    assert_eq!(said.len(), 1, "{stderr}");
    assert!(
        !stderr.contains("error"),
        "a failed check is not an error: {stderr}"
    );
    assert!(!cache.join("models/dinov2-s14-int8.onnx").exists());
    let verdict: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(cache.join("models/dinov2-s14-int8.onnx.check.json"))
            .unwrap_or_else(|e| panic!("no check verdict: {e}")),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(verdict["passed"], false, "{verdict}");
    assert_eq!(verdict["bound"], 1.01, "{verdict}");

    // Idempotent: the verdict stands until the inputs change; nothing is quantised again.
    let (ok, again) = fetch(&cache);
    assert!(ok, "second run failed: {again}");
    assert!(
        again.contains("its accuracy check failed here before"),
        "{again}"
    );
    assert!(!again.contains("quantising"), "{again}");
}
