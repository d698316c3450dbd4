//! The viewer under bad input and load, with the real binaries: a port that is taken, an address that is not
//! loopback, a foreign `Host`, 20 browsers at once (half of which vanish mid-stream), more streams than allowed,
//! and a daemon that is not there yet or restarts. Each must be handled with a clear message and no panic.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::time::{Duration, Instant};

use harness::{http_response, Proc, TestDomain};

/// Starts a viewer on a free port; returns it and its address.
fn start_viewer(td: &TestDomain, extra: &[&str]) -> (Proc, SocketAddr) {
    let mut args = vec!["--port", "0"];
    args.extend_from_slice(extra);
    let mut v = td.spawn_piped("viewer", &args);
    let url = v.read_line().expect("viewer prints its address");
    let addr = url
        .trim_start_matches("http://")
        .trim_end_matches('/')
        .parse()
        .unwrap_or_else(|e| panic!("not an address ({e}): {url}"));
    (v, addr)
}

/// One plain HTTP GET; status line and body.
fn get(addr: SocketAddr, path: &str, host: &str) -> (u16, String) {
    let mut s = TcpStream::connect(addr).expect("connect to the viewer");
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw);
    http_response(&raw)
}

fn json(addr: SocketAddr, path: &str) -> serde_json::Value {
    let (status, body) = get(addr, path, "127.0.0.1");
    assert_eq!(status, 200, "{path}: {body}");
    serde_json::from_str(&body).unwrap_or_else(|e| panic!("{path} is not JSON ({e}): {body}"))
}

/// Opens a stream and reads until `marker` has been seen; the connection is returned still open.
fn open_stream(addr: SocketAddr, path: &str, marker: &[u8]) -> TcpStream {
    let mut s = TcpStream::connect(addr).expect("connect to the viewer");
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: localhost\r\n\r\n").unwrap();
    let mut seen = Vec::new();
    let mut buf = [0u8; 16384];
    let start = Instant::now();
    while !seen.windows(marker.len()).any(|w| w == marker) {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "{path}: no {:?} within 10 s",
            String::from_utf8_lossy(marker)
        );
        match s.read(&mut buf) {
            Ok(0) => panic!("{path}: the viewer closed the stream"),
            Ok(n) => seen.extend_from_slice(&buf[..n]),
            Err(e) => panic!("{path}: {e}"),
        }
    }
    s
}

fn wait_until(what: &str, timeout: Duration, mut ok: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ok() {
        assert!(start.elapsed() < timeout, "{what}: not within {timeout:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn a_taken_port_is_a_clear_error() {
    let td = TestDomain::new("vport");
    let taken = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port().to_string();
    let out = td.run("viewer", &["--port", &port]).no_panic();
    assert_ne!(out.code, Some(0), "must fail: {out:?}");
    assert!(
        out.stderr.contains("already in use") && out.stderr.contains("--port"),
        "the message says what to do: {}",
        out.stderr
    );
}

#[test]
fn only_loopback_unless_allowed() {
    let td = TestDomain::new("vbind");
    let out = td
        .run("viewer", &["--bind", "0.0.0.0", "--port", "0"])
        .no_panic();
    assert_ne!(out.code, Some(0));
    assert!(out.stderr.contains("--allow-remote"), "{}", out.stderr);
    let out = td.run("viewer", &["--fps", "0"]).no_panic();
    assert_eq!(out.code, Some(2), "clap refuses a zero rate: {out:?}");
}

#[test]
fn the_viewer_waits_for_the_daemon_and_survives_its_restart() {
    let td = TestDomain::new("vdaemon");
    let (mut viewer, addr) = start_viewer(&td, &[]);
    // Serving before the daemon exists: the page says so.
    assert_eq!(json(addr, "/state")["connected"], false);
    let (status, page) = get(addr, "/", "localhost");
    assert_eq!(status, 200);
    assert!(page.contains("<title>whatisthis"));

    let mut daemon = td.start_daemon();
    wait_until("connected", Duration::from_secs(10), || {
        json(addr, "/state")["connected"] == true
    });
    td.bb(&["put", "name", "cup", "--validity", "5"]).ok();
    wait_until("name shown", Duration::from_secs(3), || {
        json(addr, "/state")["name"] == "cup"
    });

    daemon.kill_hard();
    std::thread::sleep(Duration::from_millis(300));
    assert!(viewer.alive(), "the viewer outlives the daemon");
    let mut daemon = td.start_daemon();
    td.bb(&["put", "name", "bottle", "--validity", "5"]).ok();
    wait_until("name after restart", Duration::from_secs(5), || {
        json(addr, "/state")["name"] == "bottle"
    });

    assert_eq!(viewer.terminate(Duration::from_secs(5)), Some(0));
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
}

#[test]
fn twenty_clients_at_once_and_half_vanish_mid_stream() {
    let td = TestDomain::new("vclients");
    let mut daemon = td.start_daemon();
    let mut camera = td.spawn_piped(
        "bbprobe",
        &[
            "--name",
            "camera",
            "bench-write",
            "--kind",
            "frame",
            "--key",
            "camera",
            "--fill",
            "--count",
            "100000",
            "--pause-us",
            "33000",
        ],
    );
    let (mut viewer, addr) = start_viewer(&td, &[]);
    wait_until("camera seen", Duration::from_secs(10), || {
        !json(addr, "/state")["camera"].is_null()
    });

    let clients: Vec<_> = (0..20)
        .map(|_| {
            std::thread::spawn(move || {
                let events = open_stream(addr, "/events", b"\"connected\":true");
                let frames = open_stream(addr, "/stream.mjpg", &[0xFF, 0xD9]);
                (events, frames)
            })
        })
        .collect();
    let mut open: Vec<_> = clients
        .into_iter()
        .map(|c| c.join().expect("a client thread failed"))
        .collect();
    assert_eq!(json(addr, "/status")["streams"], 40);

    // Half go away without a word, in the middle of their streams.
    for (events, frames) in open.drain(..10) {
        let _ = events.shutdown(std::net::Shutdown::Both);
        drop(frames);
    }
    // The others are still served.
    for (events, frames) in &mut open {
        let mut buf = [0u8; 4096];
        assert!(events.read(&mut buf).unwrap_or(0) > 0, "events still flow");
        assert!(frames.read(&mut buf).unwrap_or(0) > 0, "frames still flow");
    }
    wait_until("gone streams freed", Duration::from_secs(15), || {
        json(addr, "/status")["streams"] == 20
    });
    drop(open);
    wait_until("all streams freed", Duration::from_secs(15), || {
        json(addr, "/status")["streams"] == 0
    });
    assert!(viewer.alive());
    assert_eq!(viewer.terminate(Duration::from_secs(5)), Some(0));
    camera.kill_hard();
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
}

#[test]
fn streams_past_the_limit_and_foreign_hosts_are_refused() {
    let td = TestDomain::new("vlimit");
    let mut daemon = td.start_daemon();
    let (mut viewer, addr) = start_viewer(&td, &["--max-streams", "3"]);
    // Connected, so SIGTERM at the end meets the agent's own handler rather than the start-up default.
    wait_until("connected", Duration::from_secs(10), || {
        json(addr, "/state")["connected"] == true
    });
    let held: Vec<_> = (0..3)
        .map(|_| open_stream(addr, "/events", b"data: "))
        .collect();
    let (status, body) = get(addr, "/events", "localhost");
    assert_eq!(status, 503, "{body}");
    assert!(body.contains("--max-streams"), "{body}");
    drop(held);

    let (status, _) = get(addr, "/state", "evil.example:80");
    assert_eq!(status, 403, "a page on another site cannot read the viewer");
    let (status, _) = get(addr, "/nothing", "localhost");
    assert_eq!(status, 404);
    assert_eq!(viewer.terminate(Duration::from_secs(5)), Some(0));
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
}
