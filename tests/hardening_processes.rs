//! Hardening of the process side (issue 18), with the real binaries: durations in the process-set file that
//! are out of range, an agent that exits because of its configuration, two domains' viewers on one machine,
//! slow and huge requests on the supervisor's control socket, half-sent HTTP requests to the viewer, two
//! controllers on one memory file, a frame header with an impossible size, domains whose names are prefixes of
//! each other, and the permissions of the files that hold transcripts. Each test has its own domain.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

mod supervisor_support;

use harness::{http_response, json_line, Proc, TestDomain};
use supervisor_support::*;

/// Row 9: durations that overflowed an `Instant` (or `Duration::from_secs_f64`) are refused at load, by
/// `check` and by `up`, with the setting's name; nothing panics and nothing starts.
#[test]
fn out_of_range_durations_in_the_config_are_refused_at_load() {
    let td = TestDomain::new("hcfgdur");
    for (section, setting) in [
        ("supervisor", "stop_timeout = 1e30"),
        ("supervisor", "stop_timeout = 1e19"),
        ("supervisor", "stop_timeout = nan"),
        ("supervisor", "ready_timeout = -1"),
        ("defaults", "backoff_max = 1e19"),
        ("defaults", "window = inf"),
    ] {
        let dir = td.domain().root();
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = dir.join("bad.toml");
        std::fs::write(
            &cfg,
            format!(
                "[{section}]\n{setting}\n\n[[agent]]\nname = \"blackboardd\"\nbinary = \"blackboardd\"\n"
            ),
        )
        .unwrap();
        let name = setting.split(' ').next().unwrap();
        for cmd in ["check", "up"] {
            let out = td
                .run("supervisor", &[cmd, "--config", cfg.to_str().unwrap()])
                .no_panic();
            assert_eq!(out.code, Some(1), "{cmd} with {setting}: {out:?}");
            assert!(
                out.stderr.contains(name) && out.stderr.contains("a day"),
                "{cmd} with {setting} names the setting and its range: {out:?}"
            );
        }
        assert_eq!(
            td.run("supervisor", &["status"]).code,
            Some(3),
            "nothing started with {setting}"
        );
    }
}

/// The viewer's announced address in a status, once it has one.
fn viewer_address(td: &TestDomain) -> String {
    let s = wait_for_within(td, "the viewer's address", Duration::from_secs(15), |s| {
        agent(s, "viewer")["address"].as_str().is_some()
    });
    agent(&s, "viewer")["address"].as_str().unwrap().to_owned()
}

fn addr_of(url: &str) -> SocketAddr {
    url.trim_start_matches("http://")
        .trim_end_matches('/')
        .parse()
        .unwrap_or_else(|e| panic!("not an address ({e}): {url}"))
}

/// One plain HTTP GET with a loopback `Host`; status code and body.
fn get(addr: SocketAddr, path: &str) -> (u16, String) {
    let mut s = TcpStream::connect(addr).expect("connect to the viewer");
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    // A viewer refusing the connection may close it before the request is written; its answer, if any, is
    // still read below.
    let _ = write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n"
    );
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw);
    http_response(&raw)
}

/// Row 13: a viewer whose port is taken exits with the configuration exit code; the supervisor reports it as
/// failed with the reason instead of restarting it, and its log holds the one-line reason, no backtrace, even
/// with RUST_BACKTRACE set (a configuration error is not a bug). Once the port is free, `restart` starts it.
#[test]
fn an_agent_failing_on_its_configuration_is_reported_not_restarted() {
    let td = TestDomain::new("hcfgexit");
    let taken = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let viewer = format!(
        "[[agent]]\nname = \"viewer\"\nbinary = \"viewer\"\nargs = [\"--port\", \"{port}\"]\n\
         env = {{ RUST_BACKTRACE = \"1\" }}\n\n"
    );
    let cfg = process_set(&td, &viewer);
    let (_guard, _out) = up(&td, &cfg);
    wait_for_within(&td, "the viewer failed", Duration::from_secs(15), |s| {
        agent(s, "viewer")["state"] == "failed"
    });
    // Long enough for several restarts under the old policy (backoff 0.1, 0.2, 0.4 s).
    std::thread::sleep(Duration::from_millis(1500));
    let s = status(&td);
    let v = agent(&s, "viewer");
    assert_eq!(v["state"], "failed", "{v}");
    assert_eq!(v["restarts"], 0, "never restarted: {v}");
    let why = v["last_exit"].as_str().unwrap_or_default();
    assert!(
        why.contains("configuration error") && why.contains("exit code 78"),
        "{why}"
    );
    assert!(
        why.contains("already in use") && why.contains("--port"),
        "{why}"
    );
    let log = std::fs::read_to_string(v["log"].as_str().unwrap()).unwrap();
    assert!(
        !log.to_lowercase().contains("backtrace"),
        "no backtrace for a configuration error: {log}"
    );
    let table = td.run("supervisor", &["status"]).ok();
    assert!(
        table.stdout.contains("failed") && table.stdout.contains("configuration error"),
        "{table:?}"
    );

    drop(taken);
    let r = td.run("supervisor", &["restart", "viewer"]).no_panic().ok();
    assert!(r.stdout.contains("viewer restarted"), "{r:?}");
    assert_eq!(viewer_address(&td), format!("http://127.0.0.1:{port}/"));
}

/// Row 13: two domains' process sets with the same viewer port on one machine: the second domain's viewer
/// takes a free port (`--or-free-port`, as in config/whatisthis.toml), both serve their own domain, and
/// `supervisor status` shows each address.
#[test]
fn two_domains_each_get_a_working_viewer() {
    let a = TestDomain::new("hviewa");
    let b = TestDomain::new("hviewb");
    let port = {
        let probe = TcpListener::bind("127.0.0.1:0").unwrap();
        probe.local_addr().unwrap().port()
    };
    let viewer = format!(
        "[[agent]]\nname = \"viewer\"\nbinary = \"viewer\"\n\
         args = [\"--port\", \"{port}\", \"--or-free-port\"]\n\n"
    );
    let (_ga, out) = up(&a, &process_set(&a, &viewer));
    assert_eq!(out.code, Some(0), "up a: {out:?}");
    let url_a = viewer_address(&a);
    assert_eq!(url_a, format!("http://127.0.0.1:{port}/"));
    let (_gb, out) = up(&b, &process_set(&b, &viewer));
    assert_eq!(out.code, Some(0), "up b: {out:?}");
    let url_b = viewer_address(&b);
    assert_ne!(url_a, url_b, "b's viewer has a port of its own");
    for (td, url) in [(&a, &url_a), (&b, &url_b)] {
        let (code, body) = get(addr_of(url), "/state");
        assert_eq!(code, 200, "{url}: {body}");
        let state = json_line(&body);
        assert_eq!(state["domain"], td.name(), "{url} serves its own domain");
        let s = status(td);
        assert_eq!(agent(&s, "viewer")["restarts"], 0, "{s}");
        let table = td.run("supervisor", &["status"]).ok();
        assert!(
            table.stdout.contains(&format!("viewer serves {url}")),
            "{table:?}"
        );
    }
}

fn control_socket(td: &TestDomain) -> PathBuf {
    td.domain().root().join("supervisor").join("control.sock")
}

fn rss_kib(pid: u64) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0)
}

/// Row 6: clients that send their request a byte at a time, or an endless line, on the supervisor's control
/// socket: `status` is still answered at once, a SIGKILLed agent is restarted as fast as ever, the endless line
/// is cut off at the size cap and the supervisor's memory does not grow with it.
#[test]
fn slow_and_endless_control_clients_do_not_stall_the_supervisor() {
    let td = TestDomain::new("hslowctl");
    let cfg = process_set(&td, &writer("writer", "counter"));
    let (_guard, out) = up(&td, &cfg);
    assert_eq!(out.code, Some(0), "up: {out:?}");
    let s = wait_for_within(&td, "the writer connected", Duration::from_secs(20), |s| {
        agent(s, "writer")["connected"] == true
    });
    let supervisor_pid = s["pid"].as_u64().unwrap();
    let writer_pid = agent(&s, "writer")["pid"].as_u64().unwrap();

    // Three clients that each send one byte every 0.3 s for 4 s, never a newline.
    let sock = control_socket(&td);
    let dribblers: Vec<_> = (0..3)
        .map(|_| {
            let sock = sock.clone();
            std::thread::spawn(move || {
                let Ok(mut c) = UnixStream::connect(&sock) else {
                    return;
                };
                let start = Instant::now();
                while start.elapsed() < Duration::from_secs(4) {
                    if c.write_all(b"{").is_err() {
                        return;
                    }
                    std::thread::sleep(Duration::from_millis(300));
                }
            })
        })
        .collect();
    std::thread::sleep(Duration::from_millis(300));

    // SAFETY: plain kill(2) of the supervised agent.
    unsafe { libc::kill(writer_pid as i32, libc::SIGKILL) };
    let killed = Instant::now();
    let s = wait_for_within(&td, "the writer restarted", Duration::from_secs(10), |s| {
        agent(s, "writer")["pid"]
            .as_u64()
            .is_some_and(|p| p != writer_pid)
    });
    // When the new process started, from its uptime: independent of how long the status took to come back.
    let uptime = agent(&s, "writer")["uptime_s"].as_f64().unwrap();
    let back_after = killed.elapsed().as_secs_f64() - uptime;
    assert!(
        back_after < 1.0,
        "the killed writer came back {back_after:.2} s after the kill, with slow clients connected"
    );

    // An endless line: cut off at the cap, answered with an error, not read into memory.
    let before = rss_kib(supervisor_pid);
    let mut c = UnixStream::connect(&sock).unwrap();
    c.set_write_timeout(Some(Duration::from_secs(10))).unwrap();
    let chunk = vec![b'a'; 1 << 20];
    let mut sent = 0usize;
    let mut refused = false;
    for _ in 0..64 {
        match c.write_all(&chunk) {
            Ok(()) => sent += chunk.len(),
            Err(_) => {
                refused = true;
                break;
            }
        }
    }
    assert!(
        refused,
        "the supervisor took {} MiB of one request line",
        sent >> 20
    );
    let after = rss_kib(supervisor_pid);
    assert!(
        after < before + 8 * 1024,
        "the supervisor grew from {before} to {after} KiB"
    );
    for d in dribblers {
        let _ = d.join();
    }
    assert_eq!(status(&td)["phase"], "running");
}

/// Starts a viewer (no daemon needed) on a free port; returns it and its address.
fn start_viewer(td: &TestDomain, extra: &[&str], log: &Path) -> (Proc, SocketAddr) {
    let mut args = vec!["--port", "0"];
    args.extend_from_slice(extra);
    let mut v = td.spawn_logged("viewer", &args, log);
    let url = v.read_line().unwrap_or_else(|| {
        panic!(
            "the viewer printed no address: {}",
            std::fs::read_to_string(log).unwrap_or_default()
        )
    });
    (v, addr_of(&url))
}

/// Whether the server closed `s` (or answered and closed) within `timeout`.
fn closed_within(s: &mut TcpStream, timeout: Duration) -> bool {
    s.set_read_timeout(Some(timeout)).unwrap();
    let mut buf = [0u8; 1024];
    loop {
        match s.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => continue,
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => return true,
            Err(_) => return false,
        }
    }
}

/// Row 11: half-sent requests are dropped after the header timeout, connections over the cap are answered 503
/// at once instead of holding a descriptor, and the viewer keeps answering throughout.
#[test]
fn half_sent_requests_time_out_and_connections_are_capped() {
    let td = TestDomain::new("hhalfhttp");
    let log = td.domain().root().join("viewer.log");
    std::fs::create_dir_all(td.domain().root()).unwrap();
    let (mut viewer, addr) = start_viewer(
        &td,
        &["--header-timeout", "1", "--max-connections", "16"],
        &log,
    );
    let mut held: Vec<TcpStream> = (0..16)
        .map(|i| {
            let mut s = TcpStream::connect(addr).expect("connect");
            // Half of them send part of a request, the others nothing at all.
            if i % 2 == 0 {
                s.write_all(b"GET / HTTP/1.1\r\nHost: localhost\r\n")
                    .unwrap();
            }
            s
        })
        .collect();
    std::thread::sleep(Duration::from_millis(200));

    // Over the cap: refused at once, not queued. The refusal is a 503, or a reset when the request reached the
    // viewer before it closed the connection (the kernel then discards the answer); never a 200.
    let start = Instant::now();
    let (code, _) = get(addr, "/status");
    assert!(
        code == 503 || code == 0,
        "a connection over the cap is refused, not served: {code}"
    );
    assert!(start.elapsed() < Duration::from_secs(2));

    // The header timeout closes every half-sent or silent connection.
    for (i, s) in held.iter_mut().enumerate() {
        assert!(
            closed_within(s, Duration::from_secs(5)),
            "connection {i} still open after the header timeout"
        );
    }
    let (code, body) = get(addr, "/status");
    assert_eq!(code, 200, "{body}");
    assert!(
        viewer.alive(),
        "{}",
        std::fs::read_to_string(&log).unwrap_or_default()
    );
}

/// Waits until `path` exists and holds a pid (a memory lock file); returns the pid.
fn lock_holder(path: &Path, timeout: Duration) -> Option<u32> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Some(pid) = std::fs::read_to_string(path)
            .ok()
            .and_then(|s| s.trim().parse().ok())
        {
            return Some(pid);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    None
}

/// Row 8: a second controller on a memory file another one holds stops at once with a clear error naming the
/// holder, and without `--memory` each domain's controller has a file of its own; the process set's memory
/// path holds the domain too.
#[test]
fn a_memory_file_is_per_domain_and_locked() {
    let a = TestDomain::new("hmema");
    let b = TestDomain::new("hmemb");
    let cache = a.domain().root().join("cache");
    std::fs::create_dir_all(&cache).unwrap();
    let spawn = |td: &TestDomain, args: &[&str]| {
        let mut c = td.command("controller");
        c.args(["--voice", "none"])
            .args(args)
            .env("WHATISTHIS_CACHE", &cache)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped());
        c.spawn().expect("start the controller")
    };

    // Without --memory: one file per domain, each locked by its own controller (which waits for a daemon
    // that never comes, holding the lock).
    let mut first_a = spawn(&a, &[]);
    let mut first_b = spawn(&b, &[]);
    let lock_a = cache
        .join("memory")
        .join(format!("controller-{}.mem.lock", a.name()));
    let lock_b = cache
        .join("memory")
        .join(format!("controller-{}.mem.lock", b.name()));
    assert_eq!(
        lock_holder(&lock_a, Duration::from_secs(10)),
        Some(first_a.id())
    );
    assert_eq!(
        lock_holder(&lock_b, Duration::from_secs(10)),
        Some(first_b.id())
    );

    // A second controller of domain a: refused, naming the file and the holder.
    let second = spawn(&a, &[]);
    let out = second
        .wait_with_output()
        .expect("the second controller ends");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(78),
        "a configuration error (EX_CONFIG): {stderr}"
    );
    assert!(
        stderr.contains(&format!(
            "is in use by another controller (pid {})",
            first_a.id()
        )) && stderr.contains(&format!("controller-{}.mem", a.name())),
        "{stderr}"
    );
    for c in [&mut first_a, &mut first_b] {
        let _ = c.kill();
        let _ = c.wait();
    }
    let mode = std::fs::metadata(&lock_a).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600, "the lock file is the owner's");

    // The process set names the domain in the memory path.
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/whatisthis.toml");
    let check = a
        .run(
            "supervisor",
            &[
                "--domain",
                a.name(),
                "check",
                "--config",
                config.to_str().unwrap(),
            ],
        )
        .no_panic();
    assert!(
        // The file is also per model (the main set's), so a memory of another backbone is never read as this one's.
        check
            .stdout
            .contains(&format!("memory/{}-mobilenetv2-384.json", a.name())),
        "{check:?}"
    );
}

/// Opens `/stream.mjpg` (so the viewer reads frames) and returns the connection once the headers came.
fn open_picture_stream(addr: SocketAddr) -> TcpStream {
    let mut s = TcpStream::connect(addr).expect("connect to the viewer");
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(s, "GET /stream.mjpg HTTP/1.1\r\nHost: localhost\r\n\r\n").unwrap();
    let mut seen = Vec::new();
    let mut buf = [0u8; 4096];
    while !seen.windows(4).any(|w| w == b"\r\n\r\n") {
        match s.read(&mut buf) {
            Ok(0) | Err(_) => panic!("the viewer closed the picture stream"),
            Ok(n) => seen.extend_from_slice(&buf[..n]),
        }
    }
    s
}

/// Row 7: a frame whose header claims u32::MAX × u32::MAX pixels (any process can put that in shared memory)
/// is skipped with a log line; the viewer keeps serving and shows the next good frame.
#[test]
fn a_frame_header_with_an_impossible_size_is_skipped() {
    use blackboard::WriteOptions;
    use shared::{clock, keys, Frame, FrameHeader};

    let td = TestDomain::new("hhugeframe");
    let _daemon = td.start_daemon();
    std::fs::create_dir_all(td.domain().root()).unwrap();
    let log = td.domain().root().join("viewer.log");
    let (mut viewer, addr) = start_viewer(&td, &[], &log);
    // Connected first, so its subscriber is there when the frame is published.
    let start = Instant::now();
    while json_line(&get(addr, "/state").1)["connected"] != true {
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "the viewer did not connect"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let _stream = open_picture_stream(addr);
    let camera = td.client("camera");
    let mut frames = camera
        .payload_writer::<Frame>(keys::CAMERA)
        .expect("camera writer");
    let opts = WriteOptions {
        validity: Some(5.0),
        priority: 1.0,
    };
    let bad = FrameHeader::rgb(u32::MAX, u32::MAX, 1, clock::now_ns());
    // The writer may refuse a header this wrong itself; what matters is that the viewer never dies of one.
    let _ = frames.write_slice(bad, &[0u8; 12], opts);
    let logged = harness::wait_for_log(&log, "cannot show the camera", Duration::from_secs(5));
    std::thread::sleep(Duration::from_millis(300));
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(viewer.alive(), "the viewer died of the frame: {text}");
    assert!(logged, "the bad frame is logged: {text}");
    let (w, h) = (64u32, 48u32);
    let good = FrameHeader::rgb(w, h, 2, clock::now_ns());
    frames
        .write_slice(good, &vec![128u8; (w * h * 3) as usize], opts)
        .expect("a good frame");
    let start = Instant::now();
    loop {
        let (code, _) = get(addr, "/frame.jpg");
        if code == 200 {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "no picture after the good frame (last status {code})"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(viewer.alive());
}

/// Row 1: two domains whose names start alike (`x` and `x_y`), each with its supervisor: `down` of `x` says
/// nothing of `x_y`'s files, removes none of them, and `x_y` keeps serving.
#[test]
fn stopping_a_domain_leaves_a_domain_whose_name_it_starts_alone() {
    let x = TestDomain::new("hpfx");
    let x_y = x.extended("_y");
    let (gx, out) = up(&x, &process_set(&x, ""));
    assert_eq!(out.code, Some(0), "up x: {out:?}");
    let (_gy, out) = up(&x_y, &process_set(&x_y, &writer("writer", "counter")));
    assert_eq!(out.code, Some(0), "up x_y: {out:?}");
    wait_for_within(
        &x_y,
        "x_y's writer connected",
        Duration::from_secs(20),
        |s| agent(s, "writer")["connected"] == true,
    );
    let files_y = x_y.shm_files();
    assert!(!files_y.is_empty());

    let down = x.run("supervisor", &["down"]).no_panic();
    drop(gx);
    assert_eq!(down.code, Some(0), "{down:?}");
    assert!(
        !down.stdout.contains("left"),
        "x's down counts only x's files: {down:?}"
    );
    let mut still = x_y.shm_files();
    still.sort();
    let mut before = files_y.clone();
    before.sort();
    assert!(
        before.iter().all(|f| still.contains(f)),
        "x's down removed files of x_y: {before:?} → {still:?}"
    );
    assert_eq!(
        x_y.bb(&["--wait", "2", "list"]).code,
        Some(0),
        "x_y's daemon still serves"
    );
    let s = status(&x_y);
    assert_eq!(agent(&s, "writer")["connected"], true, "{s}");
}

/// Row 4: what the supervisor writes is its user's only — the run folder 0700, the control socket, the state
/// file and the logs (which hold transcripts) 0600, also when a log existed before with wider permissions.
#[test]
fn the_supervisors_files_are_owner_only() {
    let td = TestDomain::new("hperms");
    let logs = td.domain().root().join("supervisor").join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    let old = logs.join("writer.log");
    std::fs::write(&old, "a transcript of an earlier run\n").unwrap();
    std::fs::set_permissions(&old, std::fs::Permissions::from_mode(0o644)).unwrap();
    let cfg = process_set(&td, &writer("writer", "counter"));
    let (_guard, out) = up(&td, &cfg);
    assert_eq!(out.code, Some(0), "up: {out:?}");
    let s = wait_for_within(&td, "the writer connected", Duration::from_secs(20), |s| {
        agent(s, "writer")["connected"] == true
    });
    let mode = |p: &Path| {
        std::fs::metadata(p)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
            .permissions()
            .mode()
            & 0o777
    };
    let run = td.domain().root().join("supervisor");
    assert_eq!(mode(&run), 0o700, "{}", run.display());
    for f in [
        control_socket(&td),
        run.join("state.json"),
        run.join("supervisor.log"),
        PathBuf::from(agent(&s, "writer")["log"].as_str().unwrap()),
        PathBuf::from(agent(&s, "blackboardd")["log"].as_str().unwrap()),
    ] {
        assert_eq!(mode(&f), 0o600, "{}", f.display());
    }
}
