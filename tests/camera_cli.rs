//! The `camera` agent as a process: a missing device or an empty folder is a clear error naming the
//! alternatives; the synthetic source writes fresh frames of any size from 16×16 to 8 MB, never faster than
//! `--fps`, and exits 0 on SIGTERM; a folder with `--hold` shows each image for many frames, in name order; a
//! video file plays in real time and ends by itself with `--once`, and one ffmpeg cannot read is refused.

use std::time::{Duration, Instant};

use blackboard::Space;
use harness::TestDomain;
use shared::payload::Frame;

#[test]
fn no_v4l_device_is_a_clear_error() {
    let td = TestDomain::new("camnodev");
    // No daemon: the source is opened (and refused) before the blackboard is contacted.
    let out = td.run("camera", &["--source", "v4l:97"]).no_panic();
    assert_eq!(out.code, Some(1), "{out:?}");
    assert!(
        out.stderr.contains("camera 97")
            && out.stderr.contains("folder:PATH")
            && out.stderr.contains("synthetic"),
        "the error must name the alternatives: {}",
        out.stderr
    );
}

#[test]
fn bad_sources_are_clear_errors() {
    let td = TestDomain::new("cambad");
    let empty = std::env::temp_dir().join(format!("wit-{}-camempty", std::process::id()));
    std::fs::create_dir_all(&empty).unwrap();
    std::fs::write(empty.join("broken.png"), b"not a png").unwrap();
    let source = format!("folder:{}", empty.display());
    let out = td.run("camera", &["--source", &source]).no_panic();
    let _ = std::fs::remove_dir_all(&empty);
    assert_eq!(out.code, Some(1), "{out:?}");
    assert!(
        out.stderr.contains("no readable") && out.stderr.contains("broken.png"),
        "{}",
        out.stderr
    );

    let out = td.run("camera", &["--source", "webcam"]).no_panic();
    assert_ne!(out.code, Some(0));
    assert!(out.stderr.contains("synthetic"), "{}", out.stderr);
    let out = td
        .run("camera", &["--source", "synthetic", "--size", "0x10"])
        .no_panic();
    assert_ne!(out.code, Some(0));
}

/// Frames seen on `key` within `window`: (count of distinct samples, last header).
fn watch(space: &Space, key: &str, window: Duration) -> (u64, Option<shared::FrameHeader>, usize) {
    let mut reader = space.payload_reader::<Frame>(key).unwrap();
    let trigger = reader.trigger().unwrap();
    let start = Instant::now();
    let (mut n, mut last, mut bytes) = (0u64, None::<shared::FrameHeader>, 0usize);
    while start.elapsed() < window {
        if trigger.wait(Duration::from_millis(50)).unwrap() == 0 {
            continue;
        }
        if let Some(v) = reader.latest().unwrap() {
            let h = *v.header();
            if last.is_some_and(|l| l.tag.seq == h.tag.seq) {
                continue;
            }
            if let Some(l) = last {
                assert!(h.frame_seq > l.frame_seq, "frame numbers advance");
                assert!(h.captured_ns > l.captured_ns, "capture times advance");
            }
            bytes = v.data().len();
            assert_eq!(bytes, h.byte_len());
            last = Some(h);
            n += 1;
        }
    }
    (n, last, bytes)
}

#[test]
fn synthetic_frames_of_every_size_are_paced_and_stop_cleanly() {
    let td = TestDomain::new("camsynth");
    let mut daemon = td.start_daemon();
    let space = td.client("test-reader");
    for (i, (size, w, h)) in [("16x16", 16u32, 16u32), ("1664x1664", 1664, 1664)]
        .into_iter()
        .enumerate()
    {
        let key = format!("camera/{i}");
        let mut camera = td.spawn_piped(
            "camera",
            &[
                "--source",
                "synthetic",
                "--key",
                &key,
                "--size",
                size,
                "--fps",
                "20",
            ],
        );
        // Let it start, then count for two seconds.
        let _ = watch(&space, &key, Duration::from_millis(700));
        let window = Duration::from_secs(2);
        let (n, last, bytes) = watch(&space, &key, window);
        let last = last.unwrap_or_else(|| panic!("no frame of {size} arrived"));
        assert_eq!((last.width, last.height), (w, h));
        assert_eq!(bytes, (w * h * 3) as usize);
        assert!(n >= 1, "{size}: frames arrive");
        // Never faster than --fps (2 s at 20 fps, one slot of slack for the window's edges).
        assert!(n <= 41, "{size}: {n} frames in {window:?} at 20 fps");
        assert_eq!(camera.terminate(Duration::from_secs(5)), Some(0));
    }
    drop(space);
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
}

/// A fingerprint (byte sum) of each distinct frame on `key` within `window`, in arrival order.
fn fingerprints(space: &Space, key: &str, window: Duration) -> Vec<u64> {
    let mut reader = space.payload_reader::<Frame>(key).unwrap();
    let trigger = reader.trigger().unwrap();
    let start = Instant::now();
    let (mut last, mut out) = (None, Vec::new());
    while start.elapsed() < window {
        if trigger.wait(Duration::from_millis(50)).unwrap() == 0 {
            continue;
        }
        if let Some(v) = reader.latest().unwrap() {
            let seq = v.header().tag.seq;
            if last != Some(seq) {
                last = Some(seq);
                out.push(v.data().iter().map(|&b| u64::from(b)).sum());
            }
        }
    }
    out
}

/// A photo of the model cache (`scripts/fetch-models`) by file name.
fn sample_photo(name: &str) -> std::path::PathBuf {
    let path = shared::paths::images_dir().join("skimage").join(name);
    assert!(
        path.is_file(),
        "{} is missing: run scripts/fetch-models",
        path.display()
    );
    path
}

#[test]
fn a_held_folder_repeats_each_image_in_name_order() {
    let td = TestDomain::new("camhold");
    let dir = std::env::temp_dir().join(format!("wit-{}-camhold", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Two photos of the model cache (`scripts/fetch-models`), as a.png and b.png.
    for (photo, name) in [("chelsea.png", "a.png"), ("coffee.png", "b.png")] {
        let from = sample_photo(photo);
        std::fs::copy(&from, dir.join(name)).unwrap();
    }
    let source = format!("folder:{}", dir.display());

    // --hold is for folders only.
    let out = td
        .run("camera", &["--source", "synthetic", "--hold", "1"])
        .no_panic();
    assert_eq!(out.code, Some(1), "{out:?}");
    assert!(out.stderr.contains("folder:PATH"), "{}", out.stderr);
    let out = td
        .run("camera", &["--source", &source, "--hold", "-2"])
        .no_panic();
    assert_ne!(out.code, Some(0), "{out:?}");

    let mut daemon = td.start_daemon();
    let space = td.client("test-reader");
    let mut camera = td.spawn_piped(
        "camera",
        &[
            "--source", &source, "--size", "32x24", "--fps", "20", "--hold", "1",
        ],
    );
    let seen = fingerprints(&space, "camera", Duration::from_secs(5));
    assert_eq!(camera.terminate(Duration::from_secs(5)), Some(0));
    drop(space);
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
    let _ = std::fs::remove_dir_all(&dir);

    // Runs of equal frames: a, b, a, … in turn, each complete run several frames long (20 fps, 1 s each).
    let mut runs: Vec<(u64, usize)> = Vec::new();
    for g in seen {
        match runs.last_mut() {
            Some((v, n)) if *v == g => *n += 1,
            _ => runs.push((g, 1)),
        }
    }
    assert!(runs.len() >= 3, "the images must change: {runs:?}");
    // Two images only, alternating (runs differ from their neighbours by construction).
    assert!(
        runs.iter()
            .skip(2)
            .zip(&runs)
            .all(|(r, two_before)| r.0 == two_before.0),
        "{runs:?}"
    );
    let inner = &runs[1..runs.len() - 1];
    assert!(
        inner.iter().all(|(_, n)| *n >= 2),
        "each image is held: {runs:?}"
    );
}

#[test]
fn a_video_file_plays_in_real_time_once_and_a_bad_one_is_refused() {
    let td = TestDomain::new("camvideo");
    let dir = tempfile::tempdir().unwrap();
    // Two photos of the model cache, one second each, as a 10 frames/s H.264 video made by ffmpeg.
    for (photo, name) in [("chelsea.png", "0.png"), ("coffee.png", "1.png")] {
        let from = sample_photo(photo);
        let status = std::process::Command::new("ffmpeg")
            .args(["-nostdin", "-loglevel", "error", "-i"])
            .arg(&from)
            .args(["-vf", "scale=320:240", "-y"])
            .arg(dir.path().join(name))
            .status()
            .expect("ffmpeg runs (scripts/setup installs it)");
        assert!(status.success());
    }
    let video = dir.path().join("objects.mp4");
    let status = std::process::Command::new("ffmpeg")
        .args(["-nostdin", "-loglevel", "error", "-framerate", "1", "-i"])
        .arg(dir.path().join("%d.png"))
        .args(["-c:v", "libx264", "-pix_fmt", "yuv420p", "-r", "10", "-y"])
        .arg(&video)
        .status()
        .expect("ffmpeg runs");
    assert!(status.success(), "ffmpeg made no test video");

    let junk = dir.path().join("junk.mp4");
    std::fs::write(&junk, b"not a video").unwrap();
    let out = td
        .run(
            "camera",
            &["--source", &format!("video:{}", junk.display())],
        )
        .no_panic();
    assert_eq!(out.code, Some(1), "{out:?}");
    assert!(
        out.stderr.contains("junk.mp4") && out.stderr.contains("folder:PATH"),
        "{}",
        out.stderr
    );

    let mut daemon = td.start_daemon();
    let space = td.client("test-reader");
    let source = format!("video:{}", video.display());
    let started = Instant::now();
    let mut camera = td.spawn_piped(
        "camera",
        &[
            "--source", &source, "--size", "64x48", "--fps", "20", "--once",
        ],
    );
    let seen = fingerprints(&space, "camera", Duration::from_secs(4));
    assert_eq!(
        camera.wait_for(Duration::from_secs(10)),
        Some(0),
        "a video played once ends by itself"
    );
    let took = started.elapsed();
    drop(space);
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));

    // Two seconds of video at 20 frames/s: about 40 frames, the cat's then the cup's.
    assert!((25..=45).contains(&seen.len()), "{} frames", seen.len());
    assert!(
        took >= Duration::from_millis(1500),
        "played in real time, not in {took:?}"
    );
    let changes = seen.windows(2).filter(|w| w[0] != w[1]).count();
    assert!(changes >= 1, "the picture changes from the cat to the cup");
    let (first, last) = (seen[0], seen[seen.len() - 1]);
    assert_ne!(first, last, "it ends on the other photo");
}
