//! The viewer's page in real headless Chromium, driven over the DevTools protocol (tests/viewer_support),
//! with the real daemon, viewer and lips: the page says "no camera" until frames come, shows a `name` after
//! it is written and drops it when its validity ends, moves the mouth while `speaking` is true, and notices
//! the camera and the lips agent going away.
//!
//! Needs Debian's `chromium` (`scripts/setup` installs it). With VIEWER_SCREENSHOTS=DIR
//! the three screenshots are written there (`VIEWER_SCREENSHOTS=docs/img` refreshes the documentation's).

mod viewer_support;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use blackboard::{Space, WriteOptions};
use harness::TestDomain;
use serde_json::Value;
use shared::{clock, keys, Frame, FrameHeader};
use viewer_support::Page;

/// A test picture: a wall, a table and a cup, as a camera in front of one would see it.
fn scene(w: usize, h: usize) -> Vec<u8> {
    let mut px = vec![0u8; w * h * 3];
    let (cx, top, bottom, half) = (
        w as f32 * 0.5,
        h as f32 * 0.38,
        h as f32 * 0.78,
        w as f32 * 0.11,
    );
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (x as f32, y as f32);
            let mut c = if fy < h as f32 * 0.62 {
                let t = fy / h as f32;
                [
                    (200.0 - 60.0 * t) as u8,
                    (190.0 - 50.0 * t) as u8,
                    (170.0 - 30.0 * t) as u8,
                ]
            } else {
                let grain = ((fx * 0.05).sin() * 8.0) as i32;
                [
                    (120 + grain) as u8,
                    (80 + grain) as u8,
                    (50 + grain / 2) as u8,
                ]
            };
            let dx = (fx - cx).abs();
            let body = dx < half && fy > top && fy < bottom;
            let rim = ((fx - cx) / half).powi(2) + ((fy - top) / (half * 0.25)).powi(2) < 1.0;
            let r = (((fx - cx - half) / (half * 0.55)).powi(2)
                + ((fy - (top + bottom) / 2.0) / (half * 0.75)).powi(2))
            .sqrt();
            let handle = fx > cx + half * 0.9 && (0.62..1.0).contains(&r);
            if body || handle {
                let shade = 1.0 - 0.35 * ((fx - cx) / half).clamp(-1.0, 1.0);
                c = [
                    (40.0 * shade) as u8,
                    (110.0 * shade) as u8,
                    (200.0 * shade) as u8,
                ];
            }
            if rim {
                c = [30, 70, 140];
            }
            px[(y * w + x) * 3..][..3].copy_from_slice(&c);
        }
    }
    px
}

/// A camera-like writer of `camera` frames at 30 fps in its own thread (a `Space` stays in the thread that
/// opened it), until stopped.
struct FrameWriter {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FrameWriter {
    fn start(td: &TestDomain) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let domain = td.domain().clone();
        let thread = std::thread::spawn(move || {
            let (w, h) = (640usize, 480usize);
            let picture = scene(w, h);
            let space = Space::builder("camera")
                .domain(domain)
                .open()
                .expect("test camera connects");
            let mut writer = space
                .payload_writer::<Frame>(keys::CAMERA)
                .expect("camera writer");
            let opts = WriteOptions {
                validity: Some(0.1),
                priority: 1.0,
            };
            let mut seq = 0;
            while !flag.load(Ordering::SeqCst) {
                seq += 1;
                let header = FrameHeader::rgb(w as u32, h as u32, seq, clock::now_ns());
                writer
                    .write_slice(header, &picture, opts)
                    .expect("camera frame written");
                std::thread::sleep(Duration::from_millis(33));
            }
        });
        Self {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for FrameWriter {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

const NO_CAMERA_SHOWN: &str = "!document.getElementById('nocamera').classList.contains('hidden')";
const PICTURE_SHOWN: &str = "document.getElementById('nocamera').classList.contains('hidden') && \
     document.getElementById('frame').naturalWidth === 640";
const NAME_HIDDEN: &str = "document.getElementById('name').classList.contains('hidden') && \
     document.getElementById('name').textContent === ''";
const MOUTH: &str = "document.getElementById('face').dataset.mouth";

#[test]
fn the_page_shows_the_name_and_moves_the_mouth_in_chromium() {
    let shots = std::env::var_os("VIEWER_SCREENSHOTS")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("whatisthis-viewer-shots"));
    std::fs::create_dir_all(&shots).expect("screenshot folder");

    let td = TestDomain::new("vpage");
    let mut daemon = td.start_daemon();
    let mut viewer = td.spawn_piped("viewer", &["--port", "0"]);
    let url = viewer.read_line().expect("viewer prints its address");
    let mut lips = td.spawn_piped("lips", &[]);

    let mut page = Page::open(&url, 1280, 900);
    // No controller runs in this test: nothing names anything until the test writes `name` itself.
    page.wait(
        "page live, no camera, no name, lips' neutral face",
        &format!(
            "document.getElementById('status').textContent.includes('live') && {NO_CAMERA_SHOWN} && \
             {NAME_HIDDEN} && {MOUTH} === 'neutral'"
        ),
        Duration::from_secs(10),
    );
    assert_eq!(
        page.eval("document.getElementById('nocamera').textContent"),
        "no camera"
    );
    page.screenshot(&shots.join("viewer-idle.png"));

    let camera = FrameWriter::start(&td);
    page.wait("the camera picture", PICTURE_SHOWN, Duration::from_secs(10));

    td.bb(&["put", "dialogue", "What is this?\tThis is a cup."])
        .ok();
    let written = Instant::now();
    td.bb(&["put", "name", "cup", "--validity", "2"]).ok();
    page.wait(
        "the name over the picture",
        "document.getElementById('name').textContent === 'cup' && \
         !document.getElementById('name').classList.contains('hidden')",
        Duration::from_secs(3),
    );
    assert_eq!(
        page.eval("document.getElementById('replied').textContent"),
        "This is a cup."
    );
    page.screenshot(&shots.join("viewer-name.png"));
    page.wait(
        "the name gone after its validity",
        NAME_HIDDEN,
        Duration::from_secs(5),
    );
    let shown = written.elapsed();
    // Only a lower bound: a loaded machine may hide it late, but never before the entry's validity ends.
    assert!(
        shown >= Duration::from_millis(1700),
        "the name went after {shown:?}, its validity is 2 s"
    );

    td.bb(&["put", "speaking", "true"]).ok();
    let mut seen = std::collections::BTreeSet::new();
    for _ in 0..15 {
        if let Value::String(m) = page.eval(MOUTH) {
            seen.insert(m);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        seen.contains("open") && seen.contains("closed"),
        "the mouth moves while speaking: saw {seen:?}"
    );
    page.wait(
        "mouth open",
        &format!("{MOUTH} === 'open'"),
        Duration::from_secs(2),
    );
    page.screenshot(&shots.join("viewer-speaking.png"));
    td.bb(&["put", "speaking", "false"]).ok();
    page.wait(
        "mouth at rest after speaking",
        &format!("{MOUTH} === 'neutral'"),
        Duration::from_secs(2),
    );

    drop(camera);
    page.wait(
        "no camera once it stops",
        NO_CAMERA_SHOWN,
        Duration::from_secs(3),
    );
    assert_eq!(lips.terminate(Duration::from_secs(5)), Some(0));
    page.wait(
        "no face once lips stops",
        &format!("{MOUTH} === 'none'"),
        Duration::from_secs(4),
    );

    drop(page);
    assert_eq!(viewer.terminate(Duration::from_secs(5)), Some(0));
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
    eprintln!("screenshots in {}", shots.display());
}
