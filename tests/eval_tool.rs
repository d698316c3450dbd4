//! The evaluation tool end to end, as a user runs it: the real `eval` binary on a folder of real photos (scikit-
//! image's and the scenario's rendered views of them, from the project cache), with the real default model. It
//! writes its report, JSON and plots; a second run on a copy of the folder (new paths, new modification times)
//! takes every feature from the cache; a missing folder is a clear error. `--select` ranks a model's feature
//! choices and memories on two folders and writes its table and JSON.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

/// Classes of the test set, each with two views: the first is named, the second asked.
const CLASSES: &[(&str, [&str; 2])] = &[
    (
        "cat",
        ["images/skimage/chelsea.png", "scenario/images/step-03.png"],
    ),
    (
        "cup",
        ["images/skimage/coffee.png", "scenario/images/step-04.png"],
    ),
    (
        "motorcycle",
        [
            "images/skimage/motorcycle_left.png",
            "images/skimage/motorcycle_right.png",
        ],
    ),
    (
        "rocket",
        ["images/skimage/rocket.jpg", "scenario/images/step-09.png"],
    ),
];

/// Builds `DIR/<class>/{a,b}.<ext>` from the cache's photos.
fn make_set(dir: &Path) {
    let cache = shared::paths::cache_dir();
    for (class, views) in CLASSES {
        let folder = dir.join(class);
        std::fs::create_dir_all(&folder).expect("create a class folder");
        for (stem, relative) in ["a", "b"].iter().zip(views) {
            let from = cache.join(relative);
            assert!(
                from.exists(),
                "{} is missing: run scripts/setup (it fetches the photos and renders the scenario)",
                from.display()
            );
            let ext = from.extension().and_then(|e| e.to_str()).unwrap_or("png");
            std::fs::copy(&from, folder.join(format!("{stem}.{ext}"))).expect("copy a photo");
        }
    }
}

fn eval(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(harness::bin("eval"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("run eval")
}

/// Runs `eval --json` on `data`, the features cached in `cache`, and returns its JSON object.
fn eval_json(data: &Path, out: &Path, cache: &Path) -> Value {
    let output = eval(&[
        "--data".as_ref(),
        data.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--cache".as_ref(),
        cache.as_os_str(),
        "--json".as_ref(),
    ]);
    assert!(
        output.status.success(),
        "eval failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap_or_else(|e| {
        panic!(
            "eval --json printed no JSON object ({e}): {}",
            String::from_utf8_lossy(&output.stdout)
        )
    })
}

fn accuracy(run: &Value, protocol: &str, memory: &str) -> f64 {
    run[protocol][memory]["accuracy"]
        .as_f64()
        .unwrap_or_else(|| panic!("no {protocol}.{memory}.accuracy in {run}"))
}

fn is_png(path: &Path) -> bool {
    std::fs::read(path).is_ok_and(|b| b.starts_with(b"\x89PNG\r\n\x1a\n") && b.len() > 1000)
}

#[test]
fn evaluates_a_photo_folder_and_reuses_its_features_after_a_copy() {
    let scratch = tempfile::tempdir().expect("scratch directory");
    let root = scratch.path();
    let (data, cache) = (root.join("photos"), root.join("features"));
    make_set(&data);

    let first = eval_json(&data, &root.join("out-1"), &cache);
    let run = &first["runs"][0];
    assert_eq!(run["model"], "mobilenetv2-384", "the default model");
    assert_eq!(run["counts"]["classes"], 4);
    assert_eq!(run["counts"]["asked"], 4);
    assert_eq!(run["counts"]["computed"], 8, "every photo embedded once");
    assert_eq!(run["counts"]["cached"], 0);
    for memory in ["default", "paper", "1nn"] {
        let a = accuracy(run, "one_shot", memory);
        assert!((0.0..=1.0).contains(&a), "{memory}: {a}");
    }
    // The second views are other views of the same objects: the nearest key finds most of them.
    assert!(
        accuracy(run, "one_shot", "1nn") >= 0.75,
        "1nn one-shot: {run}"
    );
    let out: PathBuf = root.join("out-1");
    assert!(out.join("report.md").is_file() && out.join("results.json").is_file());
    let plots: Vec<PathBuf> = std::fs::read_dir(&out)
        .expect("read the output folder")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    assert!(
        plots
            .iter()
            .any(|p| p.to_string_lossy().contains("incremental")),
        "an incremental plot: {plots:?}"
    );
    assert!(plots.iter().all(|p| is_png(p)), "plots are PNG: {plots:?}");

    // The same photos elsewhere, copied later: found in the cache by their content.
    let copy = root.join("photos-copied");
    make_set(&copy);
    let second = eval_json(&copy, &root.join("out-2"), &cache);
    let again = &second["runs"][0];
    assert_eq!(again["counts"]["computed"], 0, "nothing embedded again");
    assert_eq!(again["counts"]["cached"], 8);
    assert_eq!(
        again["one_shot"], run["one_shot"],
        "same features, same answers"
    );
}

#[test]
fn a_missing_folder_is_a_clear_error() {
    let scratch = tempfile::tempdir().expect("scratch directory");
    let missing = scratch.path().join("no-such-folder");
    let output = eval(&["--data".as_ref(), missing.as_os_str()]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("no-such-folder"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn select_ranks_every_feature_choice_and_memory_of_a_model_over_folders() {
    let scratch = tempfile::tempdir().expect("scratch directory");
    let (a, b, out, cache) = (
        scratch.path().join("set-a"),
        scratch.path().join("set-b"),
        scratch.path().join("out"),
        scratch.path().join("cache"),
    );
    make_set(&a);
    make_set(&b);
    let output = eval(&[
        "--select".as_ref(),
        a.as_os_str(),
        b.as_os_str(),
        "--model".as_ref(),
        "dinov2-s14".as_ref(),
        // A debug build on a loaded machine may run under 10 frames/s; the ranking is what is checked here.
        "--min-fps".as_ref(),
        "0".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
        "--cache".as_ref(),
        cache.as_os_str(),
        "--json".as_ref(),
    ]);
    assert!(
        output.status.success(),
        "eval --select failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let selection: Value = serde_json::from_slice(&output.stdout).expect("one JSON object");
    let rows = selection["rows"].as_array().expect("rows");
    // cls and mean-patch, each with default, paper and 1nn.
    assert_eq!(rows.len(), 6, "{selection}");
    let scores: Vec<f64> = rows.iter().map(|r| r["score"].as_f64().unwrap()).collect();
    assert!(
        scores.windows(2).all(|w| w[0] >= w[1]),
        "best first: {scores:?}"
    );
    for row in rows {
        assert_eq!(row["one_shot"].as_array().map(Vec::len), Some(2), "{row}");
        assert!(row["frames_per_second"].as_f64().unwrap() > 0.0, "{row}");
    }
    let markdown = std::fs::read_to_string(out.join("select.md")).expect("select.md");
    assert!(
        markdown.contains("**Winner (384 floats, the width the system publishes): `dinov2-s14`"),
        "{markdown}"
    );
    assert!(
        !markdown.contains("/ `1nn`**"),
        "the baseline never wins: {markdown}"
    );
    assert!(out.join("select.json").is_file());
}

#[test]
fn select_names_a_missing_folder_before_loading_any_model() {
    let scratch = tempfile::tempdir().expect("scratch directory");
    let good = scratch.path().join("good");
    make_set(&good);
    let missing = scratch.path().join("no-such-folder");
    let output = eval(&["--select".as_ref(), good.as_os_str(), missing.as_os_str()]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("no-such-folder"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}
