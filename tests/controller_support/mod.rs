//! Shared by the `controller_*` tests: the features of real photos (scikit-image's, from the model cache, through
//! the real `embed` binary — the vision code the perception agent runs), a process-side feature writer that
//! "shows" one of them, the controller started as a real process, and one spoken exchange through `bb put text`.

#![allow(dead_code)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use blackboard::{Space, WriteOptions};
use harness::{Proc, TestDomain};
use shared::payload::FeatureHeader;
use shared::{clock, Domain, Features, Value};

/// The dimension of the default model's feature (384 floats on the wire, whatever the backbone).
pub const DIM: usize = 384;
/// The default vision model (`vision::DEFAULT_MODEL`), the one the controller's memory is taught with here.
pub const MODEL: &str = "mobilenetv2-384";
/// A model with features of another dimension (1280), for the "model swapped" cases.
pub const OTHER_MODEL: &str = "efficientnet-lite0";

/// The photos used (`$CACHE/images/skimage`, filled by `scripts/setup`), and the scenario's rendered views of
/// them (`$CACHE/scenario/images`: step-03 is the cat mirrored, step-04 the cup cropped, step-09 the rocket
/// rotated).
const PHOTOS: &[&str] = &[
    "images/skimage/chelsea.png",
    "images/skimage/coffee.png",
    "images/skimage/motorcycle_left.png",
    "images/skimage/motorcycle_right.png",
    "images/skimage/rocket.jpg",
    "images/skimage/astronaut.png",
    "images/skimage/hubble_deep_field.jpg",
    "scenario/images/step-03.png",
    "scenario/images/step-04.png",
    "scenario/images/step-09.png",
];

/// The feature vector of a photo by its short name: `chelsea`, `coffee`, `motorcycle_left`,
/// `motorcycle_right`, `rocket`, `astronaut`, `hubble_deep_field`, and the views `cat-mirrored`, `cup-cropped`,
/// `rocket-rotated` — computed once per test binary by `embed --model` [`MODEL`].
pub fn photo(name: &str) -> Vec<f32> {
    static FEATURES: OnceLock<HashMap<String, Vec<f32>>> = OnceLock::new();
    let all = FEATURES.get_or_init(|| embed(MODEL, PHOTOS));
    let v = all
        .get(name)
        .unwrap_or_else(|| panic!("no photo {name:?} (have {:?})", all.keys()));
    assert_eq!(v.len(), DIM, "{MODEL} gives {DIM}-d features");
    v.clone()
}

/// The feature of a photo through [`OTHER_MODEL`] (1280-d): what the controller sees after a model swap.
pub fn photo_other_model(name: &str) -> Vec<f32> {
    static FEATURES: OnceLock<HashMap<String, Vec<f32>>> = OnceLock::new();
    let all = FEATURES.get_or_init(|| embed(OTHER_MODEL, &["images/skimage/coffee.png"]));
    all.get(name)
        .unwrap_or_else(|| panic!("no photo {name:?} for {OTHER_MODEL}"))
        .clone()
}

/// Runs the real `embed` binary on the cache files `relative` and returns the features by short name.
fn embed(model: &str, relative: &[&str]) -> HashMap<String, Vec<f32>> {
    let cache = shared::paths::cache_dir();
    let paths: Vec<PathBuf> = relative.iter().map(|r| cache.join(r)).collect();
    for p in &paths {
        assert!(
            p.exists(),
            "{} is missing: run scripts/setup (it fetches the photos and renders the scenario)",
            p.display()
        );
    }
    let out = std::process::Command::new(harness::bin("embed"))
        .args(["--model", model, "--threads", "1"])
        .args(&paths)
        .output()
        .expect("run embed");
    assert!(
        out.status.success(),
        "embed --model {model} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut features = HashMap::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let row = harness::json_line(line);
        let path = row["path"].as_str().expect("embed: path");
        let values: Vec<f32> = row["values"]
            .as_array()
            .expect("embed: values")
            .iter()
            .map(|x| x.as_f64().expect("embed: a number") as f32)
            .collect();
        features.insert(short_name(path), values);
    }
    assert_eq!(features.len(), paths.len(), "embed gave one line per photo");
    features
}

fn short_name(path: &str) -> String {
    let file = Path::new(path)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or(path);
    match file {
        "step-03" => "cat-mirrored",
        "step-04" => "cup-cropped",
        "step-09" => "rocket-rotated",
        other => other,
    }
    .to_owned()
}

/// A fixed pseudo-random direction of `dim` floats for `seed`, of norm 1.
pub fn direction(seed: u64, dim: usize) -> Vec<f32> {
    let mut state = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 33) as f64 / (1u64 << 31) as f64) as f32 - 0.5
    };
    let v: Vec<f32> = (0..dim).map(|_| next() + next() + next()).collect();
    scale_to(v, 1.0)
}

fn norm(v: &[f32]) -> f32 {
    v.iter().map(|x| x * x).sum::<f32>().sqrt()
}

fn scale_to(v: Vec<f32>, to: f32) -> Vec<f32> {
    let n = norm(&v).max(1e-12);
    v.into_iter().map(|x| x * to / n).collect()
}

/// A process-side "perception": writes the features of whatever is shown to `features` every 40 ms (validity
/// 0.5 s, as the perception agent does), each frame with a little noise of its own (1% of the feature's length)
/// like the jitter of a real camera; nothing when nothing is shown.
pub struct Scene {
    shown: Arc<Mutex<Option<Vec<f32>>>>,
    written: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Scene {
    /// Starts writing in `domain` (the daemon must run).
    pub fn start(domain: &Domain) -> Self {
        let shown: Arc<Mutex<Option<Vec<f32>>>> = Arc::new(Mutex::new(None));
        let written = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let (s, w, st, domain) = (shown.clone(), written.clone(), stop.clone(), domain.clone());
        let thread = std::thread::spawn(move || {
            let space = Space::builder("scene")
                .domain(domain)
                .wait_for_daemon(Some(Duration::from_secs(10)))
                .open()
                .expect("scene: open the blackboard");
            let mut writer = space
                .payload_writer::<Features>("features")
                .expect("scene: features writer");
            let mut frame = 0u64;
            while !st.load(Ordering::SeqCst) {
                let current = s.lock().map(|g| g.clone()).unwrap_or(None);
                if let Some(v) = current {
                    frame += 1;
                    let noise = direction(1_000_000 + frame, v.len());
                    let jitter = 0.01 * norm(&v);
                    let data: Vec<f32> =
                        v.iter().zip(&noise).map(|(x, n)| x + jitter * n).collect();
                    let header =
                        FeatureHeader::new(data.len() as u32, frame, clock::now_ns(), "photo");
                    let options = WriteOptions {
                        validity: Some(0.5),
                        priority: 1.0,
                    };
                    // NaN features are meant to reach the controller as they are.
                    let data = if v.iter().any(|x| x.is_nan()) {
                        v.clone()
                    } else {
                        data
                    };
                    if writer.write_slice(header, &data, options).is_ok() {
                        w.fetch_add(1, Ordering::SeqCst);
                    }
                }
                std::thread::sleep(Duration::from_millis(40));
            }
        });
        Self {
            shown,
            written,
            stop,
            thread: Some(thread),
        }
    }

    /// Shows `features` (or nothing) and returns once the new view is on the blackboard (or, for nothing, once
    /// the last features have expired).
    pub fn show(&self, features: Option<Vec<f32>>) {
        let nothing = features.is_none();
        *self.shown.lock().unwrap() = features;
        if nothing {
            std::thread::sleep(Duration::from_millis(700));
            return;
        }
        let target = self.written.load(Ordering::SeqCst) + 2;
        let start = Instant::now();
        while self.written.load(Ordering::SeqCst) < target {
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "scene: no features written in 10 s"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Drop for Scene {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The test's own client of the blackboard, for reading entries.
pub fn observer(td: &TestDomain) -> Space {
    td.client("observer")
}

/// A fresh directory for memory files.
pub fn scratch_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("wit-controller-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create a scratch directory");
    dir
}

/// Starts the controller with `memory` and `--voice none` plus `extra` arguments, and waits until it listens
/// (it writes `speaking` = false once its trigger on `text` exists).
pub fn start_controller(td: &TestDomain, space: &Space, memory: &Path, extra: &[&str]) -> Proc {
    assert!(
        std::process::Command::new("espeak-ng")
            .arg("--version")
            .output()
            .is_ok(),
        "espeak-ng is missing: the controller's voice needs it (apt-get install espeak-ng)"
    );
    let memory = memory.to_str().expect("UTF-8 scratch path");
    let mut args = vec!["--memory", memory, "--voice", "none"];
    args.extend_from_slice(extra);
    let mut p = td.spawn_piped("controller", &args);
    let start = Instant::now();
    loop {
        if let Some(slot) = space.entry("speaking") {
            if slot.header.writer_pid == p.pid() {
                return p;
            }
        }
        assert!(p.alive(), "the controller exited at start");
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the controller did not come up in 20 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits until no reply is in progress: the guard on `audio` is not held.
pub fn wait_idle(space: &Space) {
    let start = Instant::now();
    while space
        .entry("audio")
        .is_some_and(|s| s.header.is_valid(clock::now_ns()))
    {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the controller kept the guard for 20 s"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The sequence number of the `dialogue` entry (0 before the first).
pub fn dialogue_seq(space: &Space) -> u64 {
    space.entry("dialogue").map_or(0, |s| s.header.seq)
}

/// Waits for a `dialogue` entry newer than `seq` and returns (heard, replied).
pub fn next_dialogue(space: &Space, seq: u64) -> (String, String) {
    let start = Instant::now();
    loop {
        if let Some(slot) = space.entry("dialogue") {
            if slot.header.seq > seq {
                let Some(Value::Text(line)) = slot.small_value(clock::now_ns()) else {
                    panic!("dialogue is not text: {slot:?}");
                };
                let (heard, replied) = line
                    .split_once('\t')
                    .expect("dialogue is heard<TAB>replied");
                return (heard.to_owned(), replied.to_owned());
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "no reply within 15 s"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Says `text` (as the transcriber would: `bb put text … --validity 1`) once the robot is quiet, and returns
/// what it replied ("" for a remark it ignores).
pub fn exchange(td: &TestDomain, space: &Space, text: &str) -> String {
    wait_idle(space);
    let seq = dialogue_seq(space);
    td.bb(&["put", "text", text, "--type", "text", "--validity", "1"])
        .ok();
    let (heard, replied) = next_dialogue(space, seq);
    match heard.strip_suffix('…') {
        // Shortened to fit the entry next to the reply.
        Some(start) => assert!(
            text.starts_with(start),
            "the dialogue shows what was heard: {heard:?}"
        ),
        None => assert_eq!(heard, text.trim(), "the dialogue shows what was heard"),
    }
    replied
}
