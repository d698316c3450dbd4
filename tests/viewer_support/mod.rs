//! Shared by the `viewer_*` tests: headless Chromium (Debian's `chromium` package) with a fresh profile, and one
//! page of it driven over the DevTools protocol by a small client on a WebSocket (`tungstenite`), so the tests
//! need nothing but Chromium itself.

#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use tungstenite::{Message, WebSocket};

const SETUP: &str = "run scripts/setup (it installs Debian's chromium package)";

/// How long one DevTools command may take before the test gives up on Chromium.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(15);

/// The Chromium executable: $WHATISTHIS_CHROMIUM, else Debian's.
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
pub struct Chromium {
    child: Child,
    profile: PathBuf,
    ws_url: String,
}

impl Chromium {
    /// Starts Chromium and waits for its DevTools endpoint.
    pub fn start() -> Self {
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
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg("about:blank")
            // Chromium keeps its singleton socket in a folder of $TMPDIR that a killed browser leaves behind:
            // inside the profile it goes with it.
            .env("TMPDIR", &profile)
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
        let ws_url = match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(u) => u,
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                let _ = std::fs::remove_dir_all(&profile);
                panic!("Chromium did not open its DevTools port in 30 s");
            }
        };
        Self {
            child,
            profile,
            ws_url,
        }
    }
}

impl Drop for Chromium {
    fn drop(&mut self) {
        // A browser told to close (Page's drop) ends with its helpers; one that does not is killed, and its
        // helpers may still write into the profile for a moment, so the removal is tried a few times.
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline && matches!(self.child.try_wait(), Ok(None)) {
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        for _ in 0..20 {
            if std::fs::remove_dir_all(&self.profile).is_ok() || !self.profile.exists() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

/// A DevTools-protocol connection to the browser: numbered commands, each answered by the message with its
/// id; events in between are skipped (the tests poll the page instead).
struct Cdp {
    ws: WebSocket<TcpStream>,
    next_id: u64,
}

impl Cdp {
    fn connect(ws_url: &str) -> Self {
        let hostport = ws_url
            .strip_prefix("ws://")
            .and_then(|r| r.split('/').next())
            .unwrap_or_else(|| panic!("not a DevTools address: {ws_url}"));
        let stream = TcpStream::connect(hostport)
            .unwrap_or_else(|e| panic!("cannot reach Chromium at {hostport}: {e}"));
        stream
            .set_read_timeout(Some(Duration::from_millis(500)))
            .expect("read timeout on the DevTools socket");
        let (ws, _) = tungstenite::client(ws_url, stream)
            .unwrap_or_else(|e| panic!("DevTools handshake with {ws_url} failed: {e}"));
        Self { ws, next_id: 1 }
    }

    /// Sends `method` (to the page `session`, or the browser) and waits for its answer; the `result`, or
    /// the protocol's error message.
    fn call(
        &mut self,
        method: &str,
        params: Value,
        session: Option<&str>,
    ) -> Result<Value, String> {
        let id = self.next_id;
        self.next_id += 1;
        let mut msg = json!({"id": id, "method": method, "params": params});
        if let Some(s) = session {
            msg["sessionId"] = json!(s);
        }
        self.ws
            .send(Message::text(msg.to_string()))
            .map_err(|e| format!("{method}: cannot send to Chromium: {e}"))?;
        let deadline = Instant::now() + ANSWER_TIMEOUT;
        loop {
            if Instant::now() > deadline {
                return Err(format!(
                    "{method}: no answer from Chromium in {ANSWER_TIMEOUT:?}"
                ));
            }
            let text = match self.ws.read() {
                Ok(Message::Text(t)) => t,
                Ok(_) => continue,
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    continue
                }
                Err(e) => return Err(format!("{method}: DevTools connection lost: {e}")),
            };
            let reply: Value = serde_json::from_str(text.as_str())
                .map_err(|e| format!("{method}: Chromium sent no JSON ({e}): {text}"))?;
            if reply["id"].as_u64() != Some(id) {
                continue;
            }
            if let Some(err) = reply.get("error") {
                return Err(format!("{method}: {err}"));
            }
            return Ok(reply["result"].clone());
        }
    }
}

/// One page (a tab) of its own Chromium.
pub struct Page {
    cdp: Cdp,
    session: String,
    target: String,
    _chromium: Chromium,
}

impl Page {
    /// Starts Chromium, opens `url` in a `width`×`height` tab and waits until the page's script runs.
    pub fn open(url: &str, width: u32, height: u32) -> Self {
        let chromium = Chromium::start();
        let mut cdp = Cdp::connect(&chromium.ws_url);
        let target = cdp
            .call("Target.createTarget", json!({"url": "about:blank"}), None)
            .unwrap_or_else(|e| panic!("{e}"))["targetId"]
            .as_str()
            .expect("Target.createTarget gives a targetId")
            .to_owned();
        let session = cdp
            .call(
                "Target.attachToTarget",
                json!({"targetId": target, "flatten": true}),
                None,
            )
            .unwrap_or_else(|e| panic!("{e}"))["sessionId"]
            .as_str()
            .expect("Target.attachToTarget gives a sessionId")
            .to_owned();
        let mut page = Self {
            cdp,
            session,
            target,
            _chromium: chromium,
        };
        page.call("Runtime.enable", json!({}));
        page.call(
            "Emulation.setDeviceMetricsOverride",
            json!({"width": width, "height": height, "deviceScaleFactor": 1, "mobile": false}),
        );
        page.call("Page.navigate", json!({"url": url}));
        page.wait(
            &format!("the page {url} loads"),
            "document.readyState !== 'loading' && typeof render === 'function'",
            Duration::from_secs(15),
        );
        page
    }

    fn call(&mut self, method: &str, params: Value) -> Value {
        self.cdp
            .call(method, params, Some(&self.session))
            .unwrap_or_else(|e| panic!("{e}"))
    }

    /// Evaluates `expr` on the page: its value, or the exception's description.
    fn try_eval(&mut self, expr: &str) -> Result<Value, String> {
        let r = self.cdp.call(
            "Runtime.evaluate",
            json!({"expression": expr, "returnByValue": true}),
            Some(&self.session),
        )?;
        if let Some(ex) = r.get("exceptionDetails") {
            let what = ex["exception"]["description"]
                .as_str()
                .or(ex["text"].as_str())
                .unwrap_or("exception");
            return Err(format!("{expr}: {what}"));
        }
        Ok(r["result"]["value"].clone())
    }

    /// The value of `expr` on the page (null for undefined).
    pub fn eval(&mut self, expr: &str) -> Value {
        self.try_eval(expr).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Waits until `expr` is truthy on the page; panics with `what` and the last value after `timeout`.
    pub fn wait(&mut self, what: &str, expr: &str, timeout: Duration) {
        let end = Instant::now() + timeout;
        loop {
            let last = self.try_eval(expr);
            if let Ok(v) = &last {
                if truthy(v) {
                    return;
                }
            }
            assert!(
                Instant::now() < end,
                "{what}: not so after {timeout:?} ({expr} gave {last:?})"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Writes a PNG of the page to `path`.
    pub fn screenshot(&mut self, path: &Path) {
        let r = self.call("Page.captureScreenshot", json!({"format": "png"}));
        let b64 = r["data"]
            .as_str()
            .expect("Page.captureScreenshot gives data");
        let png = base64_decode(b64).expect("Chromium's screenshot is base64");
        assert!(png.starts_with(b"\x89PNG"), "the screenshot is not a PNG");
        std::fs::write(path, png)
            .unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
    }
}

impl Drop for Page {
    fn drop(&mut self) {
        // The whole browser closes, taking its helper processes with it, before its profile is removed.
        let _ = self
            .cdp
            .call("Target.closeTarget", json!({"targetId": self.target}), None);
        let _ = self.cdp.call("Browser.close", json!({}), None);
    }
}

/// JavaScript's truthiness of a JSON value.
fn truthy(v: &Value) -> bool {
    match v {
        Value::Null => false,
        Value::Bool(b) => *b,
        Value::Number(n) => n.as_f64().is_some_and(|x| x != 0.0 && !x.is_nan()),
        Value::String(s) => !s.is_empty(),
        Value::Array(_) | Value::Object(_) => true,
    }
}

/// Standard base64 (with padding), as Chromium sends screenshots.
fn base64_decode(s: &str) -> Option<Vec<u8>> {
    fn sextet(c: u8) -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    }
    let bytes = s.trim_end_matches('=').as_bytes();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for chunk in bytes.chunks(4) {
        let mut acc = 0u32;
        for (i, &c) in chunk.iter().enumerate() {
            acc |= sextet(c)? << (18 - 6 * i);
        }
        let n = match chunk.len() {
            4 => 3,
            3 => 2,
            2 => 1,
            _ => return None,
        };
        out.extend_from_slice(&acc.to_be_bytes()[1..=n]);
    }
    Some(out)
}

#[test]
fn base64_decodes_as_chromium_encodes() {
    assert_eq!(
        base64_decode("iVBORw0KGgo=").as_deref(),
        Some(&b"\x89PNG\r\n\x1a\n"[..])
    );
    assert_eq!(base64_decode("YQ==").as_deref(), Some(&b"a"[..]));
    assert_eq!(base64_decode("YWI=").as_deref(), Some(&b"ab"[..]));
    assert_eq!(base64_decode("YWJj").as_deref(), Some(&b"abc"[..]));
    assert_eq!(base64_decode("Y"), None);
    assert_eq!(base64_decode("Y!=="), None);
}
