//! The vision pipeline as processes: daemon + `camera --source folder:…` + `perception`, read by this test
//! through the blackboard. The features must be fresh (frame numbers and capture times advancing), carry the
//! model's name and dimension, and equal the `embed` tool's feature of the very image the camera sent.
//! Also: perception survives the camera going and coming back and a daemon restart, and refuses bad models
//! with a clear message and a non-zero exit.
//!
//! Needs the models and photos of `scripts/fetch-models` in the cache directory.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use blackboard::Space;
use harness::{json_line, TestDomain};
use shared::payload::Features;

const FETCH: &str =
    "run `scripts/fetch-models` to put the models and sample photos into the cache directory";

fn require(path: PathBuf) -> PathBuf {
    assert!(path.is_file(), "{} is missing: {FETCH}", path.display());
    path
}

fn photo(name: &str) -> PathBuf {
    require(shared::paths::images_dir().join("skimage").join(name))
}

/// A scratch folder removed on drop.
struct Scratch(PathBuf);

impl Scratch {
    fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("wit-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// One received feature vector.
#[derive(Debug, Clone)]
struct Received {
    sample_seq: u64,
    frame_seq: u64,
    frame_captured_ns: u64,
    model: String,
    values: Vec<f32>,
}

/// Reads `count` distinct feature samples (waiting at most `timeout`).
fn read_features(space: &Space, count: usize, timeout: Duration) -> Vec<Received> {
    let mut reader = space.payload_reader::<Features>("features").unwrap();
    let trigger = reader.trigger().unwrap();
    let start = Instant::now();
    let mut got: Vec<Received> = Vec::new();
    while got.len() < count && start.elapsed() < timeout {
        if trigger.wait(Duration::from_millis(200)).unwrap() == 0 {
            continue;
        }
        if let Some(v) = reader.latest().unwrap() {
            let h = *v.header();
            if got.last().is_some_and(|r| r.sample_seq == h.tag.seq) {
                continue;
            }
            assert_eq!(h.dim as usize, v.data().len());
            got.push(Received {
                sample_seq: h.tag.seq,
                frame_seq: h.frame_seq,
                frame_captured_ns: h.frame_captured_ns,
                model: h.model.as_str().to_owned(),
                values: v.data().to_vec(),
            });
        }
    }
    assert!(
        got.len() >= count,
        "only {} of {count} feature vectors arrived within {timeout:?}",
        got.len()
    );
    got
}

/// `embed`'s feature of one image: the reference, computed by the same vision crate in another process.
fn embed(td: &TestDomain, model: &str, image: &Path) -> Vec<f32> {
    let out = td
        .run("embed", &["--model", model, &image.to_string_lossy()])
        .ok();
    let line = json_line(out.stdout.trim());
    line["values"]
        .as_array()
        .expect("embed prints values")
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn folder_camera_and_perception_give_the_embedding_of_each_frame() {
    require(shared::paths::models_dir().join("dinov2-s14.onnx"));
    // Two photos of the same size, used at that size, so the frames are the files' pixels exactly.
    let scratch = Scratch::new("folder");
    let names = ["motorcycle_left.png", "motorcycle_right.png"];
    for name in names {
        std::fs::copy(photo(name), scratch.0.join(name)).unwrap();
    }
    let td = TestDomain::new("percfolder");
    let mut daemon = td.start_daemon();
    let mut perception = td.spawn_piped("perception", &["--model", "dinov2-s14"]);
    let source = format!("folder:{}", scratch.0.display());
    let mut camera = td.spawn_piped(
        "camera",
        &["--source", &source, "--size", "741x500", "--fps", "10"],
    );
    let reference: Vec<Vec<f32>> = names
        .iter()
        .map(|n| embed(&td, "dinov2-s14", &scratch.0.join(n)))
        .collect();
    let space = td.client("test-reader");
    let got = read_features(&space, 4, Duration::from_secs(60));

    for (i, r) in got.iter().enumerate() {
        assert_eq!(r.model, "dinov2-s14");
        assert_eq!(r.values.len(), 384);
        // Frames alternate left, right, left…: frame n is image (n - 1) % 2.
        let want = &reference[((r.frame_seq - 1) % 2) as usize];
        let diff = max_abs_diff(&r.values, want);
        assert!(
            diff < 1e-4,
            "frame {} differs from embed's feature of {} by {diff}",
            r.frame_seq,
            names[((r.frame_seq - 1) % 2) as usize]
        );
        if i > 0 {
            let prev = &got[i - 1];
            assert!(
                r.frame_seq > prev.frame_seq,
                "frame numbers advance: {prev:?} then {r:?}"
            );
            assert!(
                r.frame_captured_ns > prev.frame_captured_ns,
                "capture times advance"
            );
        }
        // Fresh: computed from a frame captured moments ago (generous for a loaded machine).
        let age = shared::clock::now_ns().saturating_sub(r.frame_captured_ns);
        assert!(age < 30_000_000_000, "feature of a frame {age} ns old");
    }
    assert_eq!(camera.terminate(Duration::from_secs(5)), Some(0));
    assert_eq!(perception.terminate(Duration::from_secs(10)), Some(0));
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
}

#[test]
fn perception_survives_the_camera_and_the_daemon_going_away() {
    require(shared::paths::models_dir().join("efficientnet-lite0.onnx"));
    let td = TestDomain::new("percsurvive");
    let mut daemon = td.start_daemon();
    let mut perception = td.spawn_piped("perception", &["--model", "efficientnet-lite0"]);
    let camera_args = ["--source", "synthetic", "--size", "320x240", "--fps", "15"];
    let mut camera = td.spawn_piped("camera", &camera_args);
    let space = td.client("test-reader");
    let first = read_features(&space, 2, Duration::from_secs(60));
    assert_eq!(first[0].values.len(), 1280);
    assert_eq!(first[0].model, "efficientnet-lite0");

    // The camera goes away and a new one comes: its frame numbers start again and perception follows.
    assert_eq!(camera.terminate(Duration::from_secs(5)), Some(0));
    std::thread::sleep(Duration::from_millis(700));
    assert!(perception.alive(), "perception must outlive the camera");
    let mut camera = td.spawn_piped("camera", &camera_args);
    let after_camera = read_features(&space, 2, Duration::from_secs(30));
    assert!(after_camera
        .iter()
        .all(|r| r.values.iter().all(|v| v.is_finite())));

    // The daemon is killed and restarted; neither agent is.
    daemon.kill_hard();
    std::thread::sleep(Duration::from_millis(300));
    let mut daemon = td.spawn_piped("blackboardd", &[]);
    let after_daemon = read_features(&space, 2, Duration::from_secs(30));
    let last = after_daemon.last().unwrap();
    assert!(
        last.frame_captured_ns > after_camera.last().unwrap().frame_captured_ns,
        "features after the restart come from newer frames"
    );
    assert!(perception.alive() && camera.alive());
    drop(space);
    assert_eq!(camera.terminate(Duration::from_secs(5)), Some(0));
    assert_eq!(perception.terminate(Duration::from_secs(10)), Some(0));
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
}

/// Runs `perception` with a model config holding one `[[model]]` table and expects a clean failure.
fn refused(td: &TestDomain, scratch: &Scratch, table: &str, extra: &[&str]) -> String {
    let config = scratch.0.join("models.toml");
    std::fs::write(&config, format!("[[model]]\nname = \"bad\"\n{table}")).unwrap();
    let mut args = vec!["--model", "bad", "--model-config", config.to_str().unwrap()];
    args.extend_from_slice(extra);
    let out = td.run("perception", &args).no_panic();
    assert_eq!(out.code, Some(1), "perception must fail: {out:?}");
    out.stderr
}

#[test]
fn perception_refuses_bad_models_clearly() {
    let dinov2 = require(shared::paths::models_dir().join("dinov2-s14.onnx"));
    let td = TestDomain::new("percbad");
    let scratch = Scratch::new("percbad");
    let imagenet = "mean = [0.485, 0.456, 0.406]\nstd = [0.229, 0.224, 0.225]\noutput = \"cls\"\n";

    let missing = refused(
        &td,
        &scratch,
        &format!("path = \"/nonexistent/model.onnx\"\n{imagenet}dim = 384\n"),
        &[],
    );
    assert!(
        missing.contains("not found") && missing.contains("fetch-models"),
        "{missing}"
    );

    let corrupt_path = scratch.0.join("corrupt.onnx");
    std::fs::write(&corrupt_path, b"this is not an onnx model").unwrap();
    let corrupt = refused(
        &td,
        &scratch,
        &format!(
            "path = \"{}\"\n{imagenet}dim = 384\n",
            corrupt_path.display()
        ),
        &[],
    );
    assert!(
        corrupt.contains("corrupt") || corrupt.contains("cannot load"),
        "{corrupt}"
    );

    let wrong_dim = refused(
        &td,
        &scratch,
        &format!("path = \"{}\"\n{imagenet}dim = 512\n", dinov2.display()),
        &[],
    );
    assert!(
        wrong_dim.contains("512") && wrong_dim.contains("384"),
        "{wrong_dim}"
    );

    let no_runtime = refused(
        &td,
        &scratch,
        &format!("path = \"{}\"\n{imagenet}dim = 384\n", dinov2.display()),
        &["--ort-library", "/nonexistent/libonnxruntime.so"],
    );
    assert!(no_runtime.contains("ONNX Runtime"), "{no_runtime}");

    let unknown = td.run("perception", &["--model", "resnet-9000"]).no_panic();
    assert_eq!(unknown.code, Some(1));
    assert!(unknown.stderr.contains("dinov2-s14"), "{unknown:?}");
}
