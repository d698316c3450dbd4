//! The real `embed` binary on the photos `scripts/fetch-models` puts into the cache directory (fails, naming the
//! script, when they are missing).

use std::path::PathBuf;
use std::process::Command;

fn photo(name: &str) -> PathBuf {
    let path = shared::paths::images_dir().join("skimage").join(name);
    assert!(
        path.is_file(),
        "{} is missing — run `scripts/fetch-models` first",
        path.display()
    );
    path
}

#[test]
fn prints_one_json_line_per_image_and_fails_on_unreadable_ones() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    let broken = dir.path().join("broken.jpg");
    std::fs::write(&broken, b"not a jpeg").unwrap_or_else(|e| panic!("{e}"));
    let (coffee, rocket) = (photo("coffee.png"), photo("rocket.jpg"));
    let out = Command::new(env!("CARGO_BIN_EXE_embed"))
        .args(["--model", "efficientnet-lite0"])
        .arg(&coffee)
        .arg(&broken)
        .arg(&rocket)
        .output()
        .unwrap_or_else(|e| panic!("running embed: {e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr: {stderr}");
    assert!(
        stderr.contains("broken.jpg"),
        "stderr does not name the file: {stderr}"
    );
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect();
    assert_eq!(lines.len(), 2);
    for (line, path) in lines.iter().zip([&coffee, &rocket]) {
        assert_eq!(line["path"], path.to_string_lossy().as_ref());
        assert_eq!(line["model"], "efficientnet-lite0");
        assert_eq!(line["dim"], 1280);
        assert_eq!(line["values"].as_array().map(Vec::len), Some(1280));
    }
}

#[test]
fn an_unknown_model_is_an_error_naming_the_known_ones() {
    let out = Command::new(env!("CARGO_BIN_EXE_embed"))
        .args(["--model", "resnet-9000", "x.png"])
        .output()
        .unwrap_or_else(|e| panic!("running embed: {e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("resnet-9000") && stderr.contains("dinov2-s14"),
        "{stderr}"
    );
    assert!(out.stdout.is_empty());
}

/// A model that runs on OpenVINO without its plugin, or with a file that is not one, fails with a message that
/// says what is missing and how to get it, never a panic.
#[test]
fn a_missing_or_broken_openvino_plugin_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    let junk = dir
        .path()
        .join("libonnxruntime_providers_openvino_plugin.so");
    std::fs::write(&junk, b"not a shared library").unwrap_or_else(|e| panic!("{e}"));
    let coffee = photo("coffee.png");
    for (plugin, says) in [
        (dir.path().join("absent.so"), "not found"),
        (junk, "cannot use the OpenVINO execution provider"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_embed"))
            .args(["--model", "efficientnet-lite0-bf16"])
            .arg(&coffee)
            .env("WHATISTHIS_OPENVINO_EP", &plugin)
            .output()
            .unwrap_or_else(|e| panic!("running embed: {e}"));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "stderr: {stderr}");
        assert!(
            stderr.contains(says)
                && stderr.contains(&*plugin.to_string_lossy())
                && stderr.contains("fetch-models --only openvino-ep"),
            "{stderr}"
        );
        assert!(
            !stderr.contains("panicked") && !stderr.contains("corrupt"),
            "{stderr}"
        );
        assert!(out.stdout.is_empty());
    }
}
