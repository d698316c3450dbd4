//! Two machines on one: domains A and B, each with its own daemon and supervisor running the process sets of
//! config/two-machines/, linked only by their bridges over Zenoh on 127.0.0.1. Perception runs in B; the camera,
//! listener, transcriber, controller and the rest in A. The replay scenario must get its 11 replies; then B's
//! bridge is killed — A's features expire, a question is answered "I cannot see anything.", never with a stale
//! name — and restarted, and the robot sees again within 2 s.
//!
//! Also: what a peer on the link can send wrong (each dropped with a log line, nothing written, no panic), and
//! two bridges that both export and import one key (a write crosses once, never back).
//!
//! The dialogue test needs the model cache and the scenario (`scripts/setup` makes both).

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use harness::{json_line, scenario_dir, scenario_sources, wait_for_log, Proc, TestDomain};
use shared::bridge::{self, Body, Envelope, Origin};
use shared::record::{FeatureMeta, FrameMeta, Stamp};
use shared::{clock, keys, Value};
use zenoh::Wait;

fn path(p: &Path) -> String {
    p.to_str().expect("UTF-8 path").to_owned()
}

fn tail(log: &Path) -> String {
    harness::log_tail(log, 30)
}

/// A TCP port nobody listens on now.
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

/// One "machine": a domain run by its supervisor from a process set of config/two-machines/.
struct Machine {
    td: TestDomain,
    env: Vec<(String, String)>,
}

impl Machine {
    /// The example `file` with `edits` (each must apply), written into the domain's folder.
    fn process_set(&self, file: &str, edits: &[(&str, &str)]) -> PathBuf {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut text = std::fs::read_to_string(root.join("config/two-machines").join(file))
            .expect("the two-machine example");
        // Relative to the example's folder there; the copy lives elsewhere.
        let edits = [("workdir = \"../..\"", format!("workdir = {:?}", path(root)))]
            .into_iter()
            .chain(edits.iter().map(|(a, b)| (*a, (*b).to_owned())));
        for (from, to) in edits {
            assert!(text.contains(from), "{file} no longer holds {from:?}");
            text = text.replacen(from, &to, 1);
        }
        let dir = self.td.domain().root();
        std::fs::create_dir_all(&dir).expect("domain dir");
        let out = dir.join(file);
        std::fs::write(&out, text).expect("write the process set");
        out
    }

    fn supervisor(&self, args: &[&str]) -> harness::Output {
        let out = self
            .td
            .command("supervisor")
            .args(args)
            .envs(self.env.iter().map(|(k, v)| (k.as_str(), v.as_str())))
            .output()
            .expect("run the supervisor");
        harness::Output {
            code: out.status.code(),
            stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        }
    }

    fn up(&self, config: &Path, extra: &[&str]) {
        let mut args = vec!["up", "--config", config.to_str().expect("UTF-8")];
        args.extend_from_slice(extra);
        let out = self.supervisor(&args);
        assert_eq!(out.code, Some(0), "{} up: {out:?}", self.td.name());
    }

    /// An agent's log as the supervisor keeps it.
    fn log(&self, agent: &str) -> PathBuf {
        self.td
            .domain()
            .root()
            .join("supervisor/logs")
            .join(format!("{agent}.log"))
    }

    fn ready(&self, agent: &str, line: &str) {
        assert!(
            wait_for_log(&self.log(agent), line, Duration::from_secs(120)),
            "{agent} of {} did not log {line:?}:\n{}",
            self.td.name(),
            tail(&self.log(agent))
        );
    }

    fn pid(&self, agent: &str) -> i32 {
        let status = json_line(self.supervisor(&["status", "--json"]).stdout.trim());
        status["agents"]
            .as_array()
            .and_then(|a| a.iter().find(|a| a["name"] == agent))
            .and_then(|a| a["pid"].as_i64())
            .and_then(|p| i32::try_from(p).ok())
            .unwrap_or_else(|| panic!("no running {agent} in {status}"))
    }
}

impl Drop for Machine {
    fn drop(&mut self) {
        let _ = self.supervisor(&["down"]);
    }
}

/// The `dialogue` entry's seq and reply.
fn dialogue(space: &blackboard::Space) -> (u64, String) {
    let seq = space.entry(keys::DIALOGUE).map_or(0, |s| s.header.seq);
    let line = match space.read(keys::DIALOGUE) {
        Ok(Some(Value::Text(t))) => t,
        _ => String::new(),
    };
    let replied = line.split_once('\t').map_or("", |(_, r)| r).to_owned();
    (seq, replied)
}

/// How many times `speaking` was written.
fn said(space: &blackboard::Space) -> u64 {
    space.entry(keys::SPEAKING).map_or(0, |e| e.header.seq)
}

/// Asks "What is this?" as the transcriber would and waits for the controller's reply; with it, how many times
/// `speaking` had been written before the question.
fn ask(space: &blackboard::Space) -> (String, u64) {
    // Never over the robot's own voice: the controller answers one thing at a time.
    let start = Instant::now();
    while matches!(space.read(keys::SPEAKING), Ok(Some(Value::Bool(true)))) {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the robot never stopped speaking"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let (before, _) = dialogue(space);
    let speaking = said(space);
    let written = space
        .with(keys::validity(keys::TEXT), 1.0)
        .write(keys::TEXT, "What is this?")
        .expect("write text");
    assert!(written.accepted(), "{written:?}");
    let start = Instant::now();
    loop {
        let (seq, replied) = dialogue(space);
        if seq > before && !replied.is_empty() {
            return (replied, speaking);
        }
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "no reply to the question"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn features_valid(space: &blackboard::Space) -> Option<String> {
    space
        .entry(keys::FEATURES)
        .filter(|s| s.header.is_valid(clock::now_ns()))
        .map(|s| s.header.writer_name.as_str().to_owned())
}

#[test]
fn perception_on_another_machine_names_objects_and_a_cut_link_is_survived() {
    let scenario = scenario_dir();
    let port = free_port().to_string();
    let a_td = TestDomain::new("brA");
    let link = format!("test/{}", a_td.name());
    let env = |host: &str| {
        vec![
            ("WIT_BRIDGE_HOST".to_owned(), host.to_owned()),
            ("WIT_BRIDGE_PORT".to_owned(), port.clone()),
            ("WIT_BRIDGE_LISTEN".to_owned(), "127.0.0.1".to_owned()),
            ("WIT_BRIDGE_PEER".to_owned(), "127.0.0.1".to_owned()),
            ("WIT_BRIDGE_LINK".to_owned(), link.clone()),
            ("WIT_VIEWER_PORT".to_owned(), "0".to_owned()),
            // The agents' readiness lines, which the test waits for, are info lines.
            ("RUST_LOG".to_owned(), "info".to_owned()),
        ]
    };
    let a = Machine {
        td: a_td,
        env: env("machine-a"),
    };
    let b = Machine {
        td: TestDomain::new("brB"),
        env: env("machine-b"),
    };
    // The camera and the listener are started by the test, together, once everything is ready (the scenario is
    // paced in real time); B's bridge is not restarted by its supervisor, so the test decides how long the cut
    // lasts.
    let a_set = a.process_set("machine-a.toml", &[]);
    let b_set = b.process_set(
        "machine-b.toml",
        &[(
            "name = \"bridge\"\nbinary = \"bridge\"\n",
            "name = \"bridge\"\nbinary = \"bridge\"\nrestart = \"never\"\n",
        )],
    );
    a.up(
        &a_set,
        &["--replay", "--without", "camera", "--without", "listener"],
    );
    b.up(&b_set, &[]);
    for (m, agent, line) in [
        (&a, "bridge", "linked to Zenoh peer"),
        (&b, "bridge", "linked to Zenoh peer"),
        (&b, "perception", "→ `features`"),
        (&a, "transcriber", "transcribing `audio`"),
        (&a, "controller", "listening for commands"),
    ] {
        m.ready(agent, line);
    }

    let work = tempfile::tempdir().expect("temp dir");
    let log = |name: &str| work.path().join(format!("{name}.log"));
    let scenario_file = path(&scenario.join("scenario.json"));
    let mut follower = a.td.spawn_logged(
        "dialogue",
        &["--scenario", &scenario_file, "--json", "--settle", "4"],
        &log("dialogue"),
    );
    assert!(
        wait_for_log(&log("dialogue"), "following", Duration::from_secs(30)),
        "the follower did not start:\n{}",
        tail(&log("dialogue"))
    );
    let media = scenario_sources(&scenario);
    let mut sources: Vec<Proc> = vec![
        a.td.spawn_logged("camera", &media.camera_args("5"), &log("camera")),
        a.td.spawn_logged(
            "listener",
            &["--source", &media.wavs, "--gap", "0"],
            &log("listener"),
        ),
    ];

    let (code, out) = follower.finish(Duration::from_secs(240));
    let report: serde_json::Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| {
        panic!(
            "the follower printed no report ({e}; exit {code:?}):\n{out}\ncontroller:\n{}\nA's bridge:\n{}\nB's bridge:\n{}",
            tail(&a.log("controller")),
            tail(&a.log("bridge")),
            tail(&b.log("bridge"))
        )
    });
    let judgement = &report["judgement"];
    assert_eq!(
        (judgement["passed"].as_bool(), code),
        (Some(true), Some(0)),
        "the dialogue across two machines went wrong: {judgement:#}\ncontroller:\n{}\nB's perception:\n{}",
        tail(&a.log("controller")),
        tail(&b.log("perception"))
    );
    assert_eq!(judgement["steps"].as_array().map(Vec::len), Some(11));

    // Where each entry came from, as `bb list` shows it.
    let list = |m: &Machine| -> serde_json::Value {
        let out = m.td.bb(&["list", "--json"]);
        serde_json::from_str(out.stdout.trim())
            .unwrap_or_else(|e| panic!("bb list --json: {e}: {out:?}"))
    };
    let writer = |l: &serde_json::Value, key: &str| -> String {
        l["entries"]
            .as_array()
            .and_then(|a| a.iter().find(|e| e["key"] == key))
            .and_then(|e| e["writer"].as_str())
            .unwrap_or_default()
            .to_owned()
    };
    let (la, lb) = (list(&a), list(&b));
    assert_eq!(writer(&la, keys::FEATURES), "bridge@machine-b", "{la}");
    assert_eq!(writer(&la, keys::CAMERA), "camera", "{la}");
    assert_eq!(writer(&lb, keys::CAMERA), "bridge@machine-a", "{lb}");
    assert_eq!(writer(&lb, keys::FEATURES), "perception", "{lb}");

    // The link cut: B's bridge killed.
    let space = a.td.client("test");
    assert!(
        features_valid(&space).is_some(),
        "A sees nothing before the cut"
    );
    let bridge_b = b.pid("bridge");
    // SAFETY: a plain kill of a pid the supervisor reported as its running child.
    unsafe { libc::kill(bridge_b, libc::SIGKILL) };
    let cut = Instant::now();
    while features_valid(&space).is_some() {
        assert!(
            cut.elapsed() < Duration::from_secs(2),
            "A's features stayed valid for 2 s after the link was cut"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let expired_after = cut.elapsed();
    let blind = ask(&space);
    assert_eq!(
        blind.0, "I cannot see anything.",
        "a stale name while the link is cut"
    );

    // Restored, once the robot has said so: the reply is written before it is spoken, and the controller takes
    // the next question only after its voice and the guard after it (that time is not the link's).
    let spoken = Instant::now();
    while said(&space) < blind.1 + 2 {
        assert!(
            spoken.elapsed() < Duration::from_secs(20),
            "the robot never finished its reply"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(700));
    let out = b.supervisor(&["restart", "bridge"]);
    assert_eq!(out.code, Some(0), "{out:?}");
    let restored = Instant::now();
    while features_valid(&space).is_none() {
        assert!(
            restored.elapsed() < Duration::from_secs(2),
            "A saw nothing for 2 s after the link was restored:\nA's bridge:\n{}\nB's bridge:\n{}",
            tail(&a.log("bridge")),
            tail(&b.log("bridge"))
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let back_after = restored.elapsed();
    let (reply, _) = ask(&space);
    assert!(
        reply.starts_with("This is a"),
        "after the link came back: {reply:?}"
    );
    let answered_after = restored.elapsed();
    eprintln!(
        "features expired {:.0} ms after the cut; back {:.0} ms after the restart; answered {reply:?} after {:.0} ms",
        expired_after.as_secs_f64() * 1e3,
        back_after.as_secs_f64() * 1e3,
        answered_after.as_secs_f64() * 1e3
    );
    assert!(
        answered_after < Duration::from_secs(2),
        "the dialogue took {answered_after:?} to recover"
    );

    drop(space);
    for mut s in sources.drain(..) {
        s.terminate(Duration::from_secs(10));
    }
    let out = a.supervisor(&["down"]);
    assert_eq!(out.code, Some(0), "{out:?}");
    let out = b.supervisor(&["down"]);
    assert_eq!(out.code, Some(0), "{out:?}");
    a.td.assert_nothing_left();
    b.td.assert_nothing_left();
}

/// Settings of a bridge listening on `port` (or connecting to it), carrying `export` and `import`.
fn settings(
    dir: &Path,
    name: &str,
    link: &str,
    port: u16,
    listen: bool,
    export: &str,
    import: &str,
) -> PathBuf {
    let endpoint = if listen { "listen" } else { "connect" };
    let text = format!(
        "host = {name:?}\nlink = {link:?}\nexport = [{export}]\nimport = [{import}]\n[zenoh]\nmode = 'peer'\n\
         {endpoint}.endpoints = ['tcp/127.0.0.1:{port}']\n"
    );
    let file = dir.join(format!("{name}.toml"));
    std::fs::write(&file, text).expect("settings");
    file
}

/// A peer of the link that is not a bridge: a Zenoh session of the test's own.
fn rogue(port: u16) -> zenoh::Session {
    let mut config = zenoh::Config::default();
    config
        .insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
        .expect("endpoint");
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .expect("scouting");
    zenoh::open(config).wait().expect("a Zenoh session")
}

fn features_envelope(key: &str, body: Body) -> Envelope {
    Envelope {
        key: key.into(),
        origin: Origin {
            host: "rogue".into(),
            domain: "elsewhere".into(),
        },
        stamp: Stamp {
            seq: 1,
            written_ns: 1,
            validity_ns: 500_000_000,
            priority: 1.0,
            writer: "perception".into(),
            writer_pid: 1,
        },
        validity_left_ns: Some(500_000_000),
        sent_ns: clock::now_ns(),
        sent_unix_ns: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64),
        body,
    }
}

#[test]
fn what_a_peer_sends_wrong_is_dropped_with_a_reason_and_nothing_is_written() {
    let td = TestDomain::new("brbad");
    let work = tempfile::tempdir().expect("temp dir");
    let port = free_port();
    let link = format!("test/{}", td.name());
    let file = settings(
        work.path(),
        "b",
        &link,
        port,
        true,
        "",
        "'features', 'camera'",
    );
    let mut daemon = td.start_daemon();
    let log = work.path().join("bridge.log");
    let mut bridge = td.spawn_logged("bridge", &["--settings", &path(&file)], &log);
    let peer = rogue(port);
    let features_ke = format!("{link}/features");
    // Blocking, so a large message is sent whole rather than dropped by the rogue's own queue.
    let put = |ke: &str, bytes: Vec<u8>| {
        peer.put(ke, bytes)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .expect("put")
    };
    let wait_said = |what: &str| {
        assert!(
            wait_for_log(&log, what, Duration::from_secs(20)),
            "the bridge did not say {what:?}:\n{}",
            tail(&log)
        );
    };
    wait_said("linked to Zenoh peer");
    let meta = FeatureMeta {
        frame_seq: 1,
        frame_captured_ns: clock::now_ns(),
        model: "m".into(),
    };
    let floats = [0.5f32; 384];
    let good = bridge::encode(
        &features_envelope("features", Body::Features { meta: meta.clone() }),
        bytemuck::cast_slice(&floats),
    );

    put(&features_ke, b"GET / HTTP/1.1\r\n\r\n".to_vec());
    wait_said("not a whatisthis bridge message");
    let mut other_version = good.clone();
    other_version[4..6].copy_from_slice(&9u16.to_le_bytes());
    put(&features_ke, other_version);
    wait_said("protocol version 9");
    let mut cut = good.clone();
    cut.truncate(40);
    put(&features_ke, cut);
    wait_said("truncated message");
    put(
        &features_ke,
        bridge::encode(
            &features_envelope("objects", Body::Features { meta: meta.clone() }),
            bytemuck::cast_slice(&floats),
        ),
    );
    wait_said("\"objects\" is not declared by this domain");
    let frame = Body::Frame {
        meta: FrameMeta {
            width: 2,
            height: 2,
            frame_seq: 1,
            captured_ns: 1,
        },
        encoding: bridge::FrameEncoding::Raw,
    };
    put(
        &features_ke,
        bridge::encode(&features_envelope("features", frame), &[0; 12]),
    );
    wait_said("is declared features");
    put(&features_ke, vec![7u8; 40 << 20]);
    wait_said("dropped a message of 41943040 bytes");
    let jpeg = Body::Frame {
        meta: FrameMeta {
            width: 64,
            height: 48,
            frame_seq: 1,
            captured_ns: 1,
        },
        encoding: bridge::FrameEncoding::Jpeg,
    };
    put(
        &format!("{link}/camera"),
        bridge::encode(&features_envelope("camera", jpeg), b"\xff\xd8 not a JPEG"),
    );
    wait_said("not a JPEG");

    let space = td.client("test");
    for key in [keys::FEATURES, keys::CAMERA, "objects"] {
        assert_eq!(
            space.entry(key).map_or(0, |s| s.header.seq),
            0,
            "{key} was written from a bad message"
        );
    }
    assert!(bridge.alive(), "the bridge died:\n{}", tail(&log));
    // A good message after all that is written, by the bridge on behalf of its origin. Made now: the one above
    // is older than its validity, and the bridge drops a write whose validity ran out on the way.
    let good = bridge::encode(
        &features_envelope("features", Body::Features { meta }),
        bytemuck::cast_slice(&floats),
    );
    put(&features_ke, good);
    let start = Instant::now();
    while features_valid(&space).is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "the good message was not written:\n{}",
            tail(&log)
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(features_valid(&space).as_deref(), Some("bridge@rogue"));
    assert!(!std::fs::read_to_string(&log)
        .unwrap_or_default()
        .contains("panicked"));
    drop(space);
    drop(peer);
    assert_eq!(
        bridge.terminate(Duration::from_secs(10)),
        Some(0),
        "{}",
        tail(&log)
    );
    assert_eq!(daemon.terminate(Duration::from_secs(10)), Some(0));
    td.assert_nothing_left();
}

#[test]
fn a_key_carried_both_ways_crosses_once_and_never_comes_back() {
    let (c, d) = (TestDomain::new("brloopc"), TestDomain::new("brloopd"));
    let work = tempfile::tempdir().expect("temp dir");
    let port = free_port();
    let link = format!("test/{}", c.name());
    let fc = settings(work.path(), "c", &link, port, true, "'name'", "'name'");
    let fd = settings(work.path(), "d", &link, port, false, "'name'", "'name'");
    let (mut dc, mut dd) = (c.start_daemon(), d.start_daemon());
    let (lc, ld) = (work.path().join("c.log"), work.path().join("d.log"));
    let mut bc = c.spawn_logged("bridge", &["--settings", &path(&fc)], &lc);
    let mut bd = d.spawn_logged("bridge", &["--settings", &path(&fd)], &ld);
    for l in [&lc, &ld] {
        assert!(
            wait_for_log(l, "linked to Zenoh peer", Duration::from_secs(20)),
            "{}",
            tail(l)
        );
    }
    let (sc, sd) = (c.client("test"), d.client("test"));
    let written = sc
        .with(Some(30.0), 2.0)
        .write(keys::NAME, "cup")
        .expect("write name");
    assert!(written.accepted());
    let start = Instant::now();
    while sd.read(keys::NAME).ok().flatten() != Some(Value::Text("cup".into())) {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "name did not cross:\n{}",
            tail(&lc)
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let there = sd.entry(keys::NAME).expect("entry");
    assert_eq!(there.header.writer_name.as_str(), "bridge@c");
    assert_eq!(there.header.priority, 2.0, "the priority crossed");
    let left = there
        .header
        .validity_left(clock::now_ns())
        .expect("an expiry");
    assert!(left > 29.0 && left <= 30.0, "validity left {left}");
    // Had D sent it back, C's entry would have a second write.
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(sc.entry(keys::NAME).map(|s| s.header.seq), Some(1));
    assert_eq!(sd.entry(keys::NAME).map(|s| s.header.seq), Some(1));
    // The priority rule holds on the far side: a lower-priority local write is refused while the import is valid.
    let refused = sd
        .with(Some(1.0), 1.0)
        .write(keys::NAME, "pen")
        .expect("write");
    assert!(!refused.accepted(), "{refused:?}");
    drop((sc, sd));
    for (b, l) in [(&mut bc, &lc), (&mut bd, &ld)] {
        assert_eq!(b.terminate(Duration::from_secs(10)), Some(0), "{}", tail(l));
    }
    assert_eq!(dc.terminate(Duration::from_secs(10)), Some(0));
    assert_eq!(dd.terminate(Duration::from_secs(10)), Some(0));
    c.assert_nothing_left();
    d.assert_nothing_left();
}

#[test]
fn the_two_machine_example_loads_and_bad_settings_stop_the_bridge_with_the_reason() {
    let td = TestDomain::new("brcheck");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for file in ["machine-a.toml", "machine-b.toml"] {
        let config = root.join("config/two-machines").join(file);
        let out = td.run("supervisor", &["check", "--config", &path(&config)]);
        assert_eq!(out.code, Some(0), "{file}: {out:?}");
        assert!(out.stdout.contains("bridge"), "{file}: {}", out.stdout);
    }
    let work = tempfile::tempdir().expect("temp dir");
    let bad = work.path().join("bad.toml");
    for (text, says) in [
        ("import = ['objects']\n", "not a key this domain declares"),
        (
            "export = [{ key = 'camera', jpeg = 101 }]\n",
            "not 1 to 100",
        ),
        (
            "import = ['features']\n[zenoh]\nmode = 'sideways'\n",
            "zenoh",
        ),
    ] {
        std::fs::write(&bad, text).expect("settings");
        let out = td.run("bridge", &["--settings", &path(&bad)]);
        assert_eq!(out.code, Some(78), "{text:?}: {out:?}");
        assert!(out.stderr.contains(says), "{text:?}: {}", out.stderr);
        assert!(!out.stderr.contains("panicked"), "{}", out.stderr);
    }
    let out = td.run("bridge", &[]);
    assert_eq!(out.code, Some(78), "{out:?}");
    assert!(out.stderr.contains("no settings"), "{}", out.stderr);
    td.assert_nothing_left();
}
