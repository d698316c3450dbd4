//! Teaching from the frames of a sentence, with the real processes: the camera shows a short folder of
//! views of scikit-image's cat (made here from the cached photo: mirrored and cropped, a few frames each),
//! perception computes their features (the default model through ONNX Runtime), the listener plays the scenario's
//! recording of "This is a cat." and the transcriber writes it; the controller then stores several of the
//! frames seen while the sentence was said as keys of one name, which the memory file shows.
//!
//! Needs the model cache and the scenario (`scripts/setup` makes both).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use harness::{wait_for_log, Proc, TestDomain};
use shared::{clock, Value};

/// Views of the cat, each a different picture of the same object.
fn make_frames(dir: &Path) {
    let cat = shared::paths::cache_dir().join("images/skimage/chelsea.png");
    let photo = image::open(&cat)
        .unwrap_or_else(|e| panic!("{}: {e} (run scripts/setup)", cat.display()))
        .to_rgb8();
    let (w, h) = photo.dimensions();
    let crop = |x: f32, y: f32, share: f32| {
        let (cw, ch) = ((w as f32 * share) as u32, (h as f32 * share) as u32);
        let (x, y) = (((w - cw) as f32 * x) as u32, ((h - ch) as f32 * y) as u32);
        image::imageops::crop_imm(&photo, x, y, cw, ch).to_image()
    };
    let views = [
        photo.clone(),
        image::imageops::flip_horizontal(&photo),
        crop(0.0, 0.0, 0.7),
        crop(1.0, 1.0, 0.7),
        image::imageops::flip_horizontal(&crop(0.5, 0.5, 0.6)),
        crop(0.0, 1.0, 0.8),
    ];
    for (i, view) in views.iter().enumerate() {
        view.save(dir.join(format!("frame-{i:02}.png")))
            .expect("write a frame");
    }
}

fn scenario_wav(step: usize) -> PathBuf {
    let wav = shared::paths::cache_dir().join(format!("scenario/audio/step-{step:02}.wav"));
    assert!(
        wav.is_file(),
        "{} is missing: run scripts/setup (or scripts/make-scenario)",
        wav.display()
    );
    wav
}

/// Waits for the first `dialogue` entry and returns (heard, replied).
fn first_dialogue(space: &blackboard::Space, timeout: Duration) -> Option<(String, String)> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Some(Value::Text(line)) = space
            .entry("dialogue")
            .and_then(|s| s.small_value(clock::now_ns()))
        {
            let (heard, replied) = line.split_once('\t')?;
            return Some((heard.to_owned(), replied.to_owned()));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

#[test]
fn a_teaching_stores_several_views_of_one_name() {
    // Step 01 of the scenario says "This is a cat.".
    let wav = scenario_wav(1);
    let td = TestDomain::new("ctlviews");
    let work = tempfile::tempdir().expect("temp dir");
    let frames = work.path().join("frames");
    std::fs::create_dir_all(&frames).expect("frames dir");
    make_frames(&frames);
    let log = |name: &str| work.path().join(format!("{name}.log"));
    let path = |p: &Path| p.to_str().expect("UTF-8 path").to_owned();
    let memory = work.path().join("controller.mem");

    let mut daemon = td.start_daemon();
    let mut agents: Vec<Proc> = vec![
        td.spawn_logged("perception", &[], &log("perception")),
        td.spawn_logged("transcriber", &[], &log("transcriber")),
        td.spawn_logged(
            "controller",
            &["--memory", &path(&memory), "--voice", "none"],
            &log("controller"),
        ),
    ];
    for (name, ready) in [
        ("perception", "→ `features`"),
        ("transcriber", "transcribing `audio`"),
        ("controller", "listening for commands"),
    ] {
        assert!(
            wait_for_log(&log(name), ready, Duration::from_secs(120)),
            "{name} did not get ready:\n{}",
            harness::log_tail(&log(name), 20)
        );
    }
    // A new view every 0.25 s, so the sentence (1.0 s into the recording, about 1.3 s long) sees all of them.
    agents.push(td.spawn_logged(
        "camera",
        &[
            "--source",
            &format!("folder:{}", path(&frames)),
            "--hold",
            "0.25",
            "--fps",
            "8",
        ],
        &log("camera"),
    ));
    let space = td.client("observer");
    // The sentence must come once perception writes the camera's frames.
    let start = Instant::now();
    while space
        .entry("features")
        .is_none_or(|s| !s.header.is_valid(clock::now_ns()))
    {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no features from the camera's frames:\n{}",
            harness::log_tail(&log("perception"), 20)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    agents.push(td.spawn_logged(
        "listener",
        &["--source", &format!("wav:{}", path(&wav)), "--gap", "0"],
        &log("listener"),
    ));

    let (heard, replied) = first_dialogue(&space, Duration::from_secs(60)).unwrap_or_else(|| {
        panic!(
            "no reply in 60 s\ncontroller:\n{}\nlistener:\n{}\ntranscriber:\n{}",
            harness::log_tail(&log("controller"), 20),
            harness::log_tail(&log("listener"), 20),
            harness::log_tail(&log("transcriber"), 20)
        )
    });
    assert_eq!(
        replied,
        "O.K.",
        "heard {heard:?}; controller:\n{}",
        harness::log_tail(&log("controller"), 20)
    );

    for mut agent in agents {
        let name = agent.name.clone();
        assert_eq!(
            agent.terminate(Duration::from_secs(10)),
            Some(0),
            "{name} did not stop cleanly:\n{}",
            harness::log_tail(&log(&name), 20)
        );
    }
    drop(space);
    assert_eq!(daemon.terminate(Duration::from_secs(10)), Some(0));
    td.assert_nothing_left();

    let set = memory::MemoryStore::new(&memory)
        .load(384)
        .expect("the memory file loads")
        .expect("the memory file exists");
    assert_eq!(set.vocabulary(), ["cat"], "one name was taught");
    let controller_log = harness::log_tail(&log("controller"), 20);
    eprintln!("keys stored for `cat`: {}\n{controller_log}", set.len());
    assert!(
        set.len() >= 3,
        "one teaching stored {} key(s); several views were in sight while it was said:\n{controller_log}",
        set.len()
    );
    assert!(
        set.len() <= memory::ViewSelection::default().max_keys,
        "at most max_keys keys: {}",
        set.len()
    );
    assert!(
        controller_log.contains("stored: "),
        "the controller's log says how many views it stored:\n{controller_log}"
    );
}
