//! The viewer's page in real headless Chromium, driven over the DevTools protocol by tests/browser/cdp.mjs,
//! with the real daemon, viewer and lips: the page says "no camera" until frames come, shows a `name` after
//! it is written and drops it when its validity ends, moves the mouth while `speaking` is true, and notices
//! the camera and the lips agent going away.
//!
//! Needs Debian's `chromium` and Node.js >= 20.10 (`scripts/setup` installs them). With VIEWER_SCREENSHOTS=DIR
//! the three screenshots are written there (`VIEWER_SCREENSHOTS=docs/img` refreshes the documentation's).

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use blackboard::{Space, WriteOptions};
use serde_json::{json, Value};
use shared::{clock, keys, Frame, FrameHeader};
use whatisthis::TestDomain;

const SETUP: &str = "run scripts/setup (it installs Debian's chromium package and checks Node.js)";

fn chromium() -> PathBuf {
    let candidates = [
        std::env::var_os("WHATISTHIS_CHROMIUM").map(PathBuf::from),
        Some(PathBuf::from("/usr/bin/chromium")),
        Some(PathBuf::from("/usr/bin/chromium-browser")),
    ];
    candidates
        .into_iter()
        .flatten()
        .find(|p| p.exists())
        .unwrap_or_else(|| panic!("Chromium is missing (looked for /usr/bin/chromium): {SETUP}"))
}

/// Headless Chromium with a fresh profile, killed and its profile removed on drop.
struct Chromium {
    child: Child,
    profile: PathBuf,
    ws_url: String,
}

impl Chromium {
    fn start() -> Self {
        let exe = chromium();
        let profile =
            std::env::temp_dir().join(format!("whatisthis-chromium-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&profile);
        std::fs::create_dir_all(&profile).expect("create a Chromium profile folder");
        let mut child = Command::new(&exe)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--remote-debugging-address=127.0.0.1",
                "--remote-debugging-port=0",
                "about:blank",
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}; {SETUP}", exe.display()));
        let stderr = child.stderr.take().expect("piped stderr");
        let (tx, rx) = mpsc::channel();
        // Chromium announces its DevTools endpoint on stderr; the rest of stderr is drained so it never blocks.
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Some(i) = line.find("ws://") {
                    let _ = tx.send(line[i..].trim().to_owned());
                }
            }
        });
        let ws_url = rx
            .recv_timeout(Duration::from_secs(30))
            .unwrap_or_else(|_| panic!("Chromium did not open its DevTools port in 30 s"));
        Self {
            child,
            profile,
            ws_url,
        }
    }
}

impl Drop for Chromium {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.profile);
    }
}

/// One page, driven through tests/browser/cdp.mjs.
struct Page {
    driver: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    _chromium: Chromium,
}

impl Page {
    fn open(url: &str) -> Self {
        let chromium = Chromium::start();
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser/cdp.mjs");
        let mut driver = Command::new("node")
            .arg("--experimental-websocket")
            .arg(&script)
            .args([&chromium.ws_url, url, "1280", "900"])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| {
                panic!("cannot start node (Node.js >= 20.10 is needed): {e}; {SETUP}")
            });
        let stdin = driver.stdin.take().expect("piped stdin");
        let mut stdout = BufReader::new(driver.stdout.take().expect("piped stdout"));
        let mut first = String::new();
        let _ = stdout.read_line(&mut first);
        assert!(
            first.contains("\"ready\":true"),
            "the page driver did not start: {first:?} (Node.js >= 20.10 is needed; {SETUP})"
        );
        Self {
            driver,
            stdin,
            stdout,
            _chromium: chromium,
        }
    }

    fn command(&mut self, cmd: Value) -> Value {
        writeln!(self.stdin, "{cmd}").expect("send to the page driver");
        let mut line = String::new();
        self.stdout
            .read_line(&mut line)
            .expect("read from the page driver");
        serde_json::from_str(&line)
            .unwrap_or_else(|e| panic!("page driver said {line:?} ({e}) to {cmd}"))
    }

    fn eval(&mut self, expr: &str) -> Value {
        let r = self.command(json!({"cmd": "eval", "expr": expr}));
        assert_eq!(r["ok"], true, "{expr}: {r}");
        r["value"].clone()
    }

    /// Waits until `expr` is truthy on the page; panics with `what` after `timeout`.
    fn wait(&mut self, what: &str, expr: &str, timeout: Duration) {
        let r = self.command(
            json!({"cmd": "wait", "expr": expr, "timeout_ms": timeout.as_millis() as u64}),
        );
        assert_eq!(r["ok"], true, "{what}: {r}");
    }

    fn screenshot(&mut self, path: &Path) {
        let r = self.command(json!({"cmd": "screenshot", "path": path.to_string_lossy()}));
        assert_eq!(r["ok"], true, "screenshot {}: {r}", path.display());
    }
}

impl Drop for Page {
    fn drop(&mut self) {
        let _ = writeln!(self.stdin, "{}", json!({"cmd": "quit"}));
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.driver.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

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

    let mut page = Page::open(&url);
    page.wait(
        "page live, no camera, lips' neutral face",
        &format!(
            "document.getElementById('status').textContent.includes('live') && {NO_CAMERA_SHOWN} && \
             {MOUTH} === 'neutral'"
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
    assert!(
        shown >= Duration::from_millis(1700) && shown <= Duration::from_millis(4000),
        "the name lasted {shown:?}, its validity is 2 s"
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
