//! The child-process kit of the multi-process tests in `tests/` and of the tools that start processes (stress).
//!
//! For tests: finds the workspace's built binaries, gives each test its own iceoryx2 domain ([`TestDomain`]),
//! kills every child it started ([`Proc`]) and checks that nothing is left in `/dev/shm`. The binaries are the
//! real ones (`cargo build --workspace` puts them beside the test executables); a test never substitutes an
//! in-process imitation for a process.
//!
//! For tools: [`children::Children`], a set of children in process groups of their own with their logs, their
//! output lines, their CPU time, and waits on deadlines that a Ctrl-C ends; dropping the set stops them all.

use std::io::{BufRead, BufReader, Read};
use std::path::PathBuf;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use shared::Domain;

pub mod children;

pub use children::{ChildError, Children, LoggedChild};

static COUNTER: AtomicUsize = AtomicUsize::new(0);

/// The directory holding the workspace's binaries (`target/debug` or `target/release`).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap_or_default();
    // Test executables live in target/<profile>/deps.
    let mut dir = exe.parent().map(PathBuf::from).unwrap_or_default();
    if dir.ends_with("deps") {
        dir.pop();
    }
    dir
}

/// Path of the workspace binary `name`; panics with the command to run when it has not been built.
pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} is missing: build the workspace first (`cargo build --workspace`, or run `scripts/test`)",
        p.display()
    );
    p
}

/// A running child process that is killed when dropped.
pub struct Proc {
    /// What it is, for messages.
    pub name: String,
    child: Child,
    stdout: Option<BufReader<ChildStdout>>,
}

impl Proc {
    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Whether it is still running.
    pub fn alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Sends `signal` (e.g. `libc::SIGKILL`).
    pub fn signal(&self, signal: i32) {
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.child.id() as i32, signal);
        }
    }

    /// Kills it with SIGKILL and reaps it.
    pub fn kill_hard(&mut self) {
        self.signal(libc::SIGKILL);
        let _ = self.child.wait();
    }

    /// Asks it to stop with SIGTERM and waits up to `timeout`; returns its exit code (None if killed after
    /// the timeout or by a signal).
    pub fn terminate(&mut self, timeout: Duration) -> Option<i32> {
        self.signal(libc::SIGTERM);
        self.wait_for(timeout)
    }

    /// Waits up to `timeout` for it to exit by itself; SIGKILL after that.
    pub fn wait_for(&mut self, timeout: Duration) -> Option<i32> {
        let start = Instant::now();
        loop {
            match self.child.try_wait() {
                Ok(Some(status)) => return status.code(),
                Ok(None) if start.elapsed() < timeout => {
                    std::thread::sleep(Duration::from_millis(10))
                }
                _ => {
                    self.kill_hard();
                    return None;
                }
            }
        }
    }

    /// The next line of its stdout (needs `spawn_piped`), `None` at end of output.
    pub fn read_line(&mut self) -> Option<String> {
        let out = self.stdout.as_mut()?;
        let mut line = String::new();
        match out.read_line(&mut line) {
            Ok(0) | Err(_) => None,
            Ok(_) => Some(line.trim_end().to_owned()),
        }
    }

    /// Waits up to `timeout` for it to exit and returns its code and everything left on its stdout. The output is
    /// drained while waiting, so a child writing more than a pipe holds cannot block.
    pub fn finish(&mut self, timeout: Duration) -> (Option<i32>, String) {
        let drain = self.stdout.take().map(|mut out| {
            std::thread::spawn(move || {
                let mut rest = String::new();
                let _ = out.read_to_string(&mut rest);
                rest
            })
        });
        let code = self.wait_for(timeout);
        let rest = drain.and_then(|t| t.join().ok()).unwrap_or_default();
        (code, rest)
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.alive() {
            self.kill_hard();
        }
    }
}

/// Output of a finished command.
#[derive(Debug)]
pub struct Output {
    /// Exit code (None if killed by a signal).
    pub code: Option<i32>,
    /// Standard output.
    pub stdout: String,
    /// Standard error.
    pub stderr: String,
}

impl Output {
    /// Panics unless it exited 0; shows everything it printed.
    pub fn ok(self) -> Self {
        assert_eq!(self.code, Some(0), "command failed: {self:?}");
        self
    }

    /// Panics if it panicked.
    pub fn no_panic(self) -> Self {
        assert!(
            !self.stderr.contains("panicked"),
            "command panicked: {self:?}"
        );
        self
    }
}

/// One test's own iceoryx2 domain. Dropping it kills every process it started and removes the domain's files.
pub struct TestDomain {
    domain: Domain,
}

impl TestDomain {
    /// A fresh domain named after the test.
    pub fn new(tag: &str) -> Self {
        let n = COUNTER.fetch_add(1, Ordering::SeqCst);
        let tag: String = tag
            .chars()
            .filter(|c| c.is_ascii_alphanumeric())
            // t<pid>-<n>-<tag> stays within shared::domain::MAX_DOMAIN_LEN (24) for any pid.
            .take(10)
            .collect();
        let name = format!("t{}-{n}-{tag}", std::process::id());
        let domain = Domain::new(&name).unwrap_or_else(|e| panic!("test domain {name}: {e}"));
        let td = Self { domain };
        td.wipe();
        td
    }

    /// The domain.
    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    /// Its name.
    pub fn name(&self) -> &str {
        self.domain.name()
    }

    /// A command for workspace binary `bin`, running in this domain.
    pub fn command(&self, bin_name: &str) -> Command {
        let mut c = Command::new(bin(bin_name));
        c.env("WHATISTHIS_DOMAIN", self.name())
            .env(
                "RUST_LOG",
                std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()),
            )
            .stdin(Stdio::null());
        c
    }

    /// Runs `bin args…` to completion (at most `timeout`).
    pub fn run(&self, bin_name: &str, args: &[&str]) -> Output {
        let mut child = self
            .command(bin_name)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {bin_name}: {e}"));
        let mut stdout = String::new();
        let mut stderr = String::new();
        if let Some(mut o) = child.stdout.take() {
            let _ = o.read_to_string(&mut stdout);
        }
        if let Some(mut e) = child.stderr.take() {
            let _ = e.read_to_string(&mut stderr);
        }
        let code = child.wait().ok().and_then(|s| s.code());
        Output {
            code,
            stdout,
            stderr,
        }
    }

    /// `bb ARGS…` in this domain.
    pub fn bb(&self, args: &[&str]) -> Output {
        self.run("bb", args)
    }

    /// Starts `bin args…` in the background; its stdout is readable with [`Proc::read_line`].
    pub fn spawn_piped(&self, bin_name: &str, args: &[&str]) -> Proc {
        self.spawn_with(
            self.command(bin_name).args(args),
            bin_name,
            Stdio::inherit(),
        )
    }

    /// Starts `bin args…` in the background with its stderr (its log, at `RUST_LOG=info`) going to `log`, which
    /// [`wait_for_log`] can watch; its stdout is readable with [`Proc::read_line`].
    pub fn spawn_logged(&self, bin_name: &str, args: &[&str], log: &std::path::Path) -> Proc {
        let file = std::fs::File::create(log)
            .unwrap_or_else(|e| panic!("cannot create the log {}: {e}", log.display()));
        let mut command = self.command(bin_name);
        command.args(args).env("RUST_LOG", "info");
        self.spawn_with(&mut command, bin_name, Stdio::from(file))
    }

    fn spawn_with(&self, command: &mut Command, bin_name: &str, stderr: Stdio) -> Proc {
        let mut child = command
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {bin_name}: {e}"));
        let stdout = child.stdout.take().map(BufReader::new);
        Proc {
            name: bin_name.to_owned(),
            child,
            stdout,
        }
    }

    /// Starts the daemon and waits until it serves (a `bb list` succeeds).
    pub fn start_daemon(&self) -> Proc {
        let p = self.spawn_piped("blackboardd", &[]);
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(10) {
            if self.bb(&["--wait", "0.2", "list"]).code == Some(0) {
                return p;
            }
        }
        panic!("blackboardd of {} did not come up within 10 s", self.name());
    }

    /// A blackboard client of this domain called `name`, waiting up to 10 s for the daemon.
    pub fn client(&self, name: &str) -> blackboard::Space {
        blackboard::Space::builder(name)
            .domain(self.domain.clone())
            .wait_for_daemon(Some(Duration::from_secs(10)))
            .open()
            .unwrap_or_else(|e| {
                panic!("{name}: cannot open the blackboard of {}: {e}", self.name())
            })
    }

    /// Fails the test when anything of this domain is left in /dev/shm.
    pub fn assert_nothing_left(&self) {
        let left = self.shm_files();
        assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    }

    /// Shared-memory files of this domain in `/dev/shm`.
    pub fn shm_files(&self) -> Vec<String> {
        let prefix = self.domain.prefix();
        std::fs::read_dir("/dev/shm")
            .map(|d| {
                d.flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.starts_with(&prefix))
                    .collect()
            })
            .unwrap_or_default()
    }

    fn wipe(&self) {
        for f in self.shm_files() {
            let _ = std::fs::remove_file(PathBuf::from("/dev/shm").join(f));
        }
        // iceoryx2's sockets and service files of a killed process live in the user's ipc folder.
        blackboard::ipc::remove_ipc_files(&self.domain);
        let _ = std::fs::remove_dir_all(self.domain.root());
    }
}

impl Drop for TestDomain {
    fn drop(&mut self) {
        // Children are owned by the test and killed by their own guards; what they left is removed here so a
        // failing test does not poison /dev/shm for the next one.
        self.wipe();
    }
}

/// A `bbprobe reader` and a `bbprobe writer` of an increasing counter on one key, for tests of the blackboard
/// carrying on through trouble (a killed daemon, stopped processes).
pub struct CounterRun {
    /// The reader: reports what it saw of the counter.
    pub reader: Proc,
    /// The writer: one value every 10 ms.
    pub writer: Proc,
}

impl TestDomain {
    /// Starts the reader for `reader_s` seconds, waits until it listens, then the writer for `writer_s` seconds.
    pub fn counter_run(&self, key: &str, reader_s: u32, writer_s: u32) -> CounterRun {
        let reader_s = reader_s.to_string();
        let mut reader = self.spawn_piped(
            "bbprobe",
            &["reader", "--key", key, "--duration", &reader_s],
        );
        assert_eq!(reader.read_line().as_deref(), Some(r#"{"ready":true}"#));
        let writer_s = writer_s.to_string();
        let writer = self.spawn_piped(
            "bbprobe",
            &[
                "writer",
                "--key",
                key,
                "--interval-ms",
                "10",
                "--duration",
                &writer_s,
            ],
        );
        CounterRun { reader, writer }
    }
}

impl CounterRun {
    /// Waits for both to end by themselves and checks what must hold whatever happened meanwhile: both exit 0,
    /// no write failed, every write was accepted, and the reader saw the writer's last value and never a
    /// decrease. Returns the writer's and the reader's reports.
    pub fn finish(mut self) -> (serde_json::Value, serde_json::Value) {
        let (code, out) = self.writer.finish(Duration::from_secs(20));
        assert_eq!(code, Some(0), "the writer must carry on by itself");
        let w = json_line(out.trim());
        let (code, out) = self.reader.finish(Duration::from_secs(20));
        assert_eq!(code, Some(0), "the reader must carry on by itself");
        let r = json_line(out.trim());
        eprintln!("writer {w}\nreader {r}");
        assert_eq!(w["failed"].as_u64(), Some(0), "no write may fail");
        assert_eq!(w["accepted"], w["written"], "every write accepted");
        assert_eq!(
            r["last"], w["last"],
            "the reader saw the writer's last value"
        );
        assert_eq!(r["decreasing"].as_u64(), Some(0));
        (w, r)
    }
}

/// Parses a JSON line printed by a probe.
pub fn json_line(line: &str) -> serde_json::Value {
    serde_json::from_str(line).unwrap_or_else(|e| panic!("not a JSON line ({e}): {line:?}"))
}

/// Waits up to `timeout` for `needle` to appear in the log file `log`; returns whether it did.
pub fn wait_for_log(log: &std::path::Path, needle: &str, timeout: Duration) -> bool {
    let start = Instant::now();
    loop {
        if log_holds(log, needle) {
            return true;
        }
        if start.elapsed() >= timeout {
            return false;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Whether the log file `log` holds `needle` now (false while it cannot be read).
fn log_holds(log: &std::path::Path, needle: &str) -> bool {
    std::fs::read_to_string(log).is_ok_and(|t| t.contains(needle))
}

impl TestDomain {
    /// A domain whose name is this one's followed by `suffix` (`x` and `x_y`), for tests of domains whose names
    /// start with another's. It is wiped like any test domain.
    pub fn extended(&self, suffix: &str) -> TestDomain {
        let name = format!("{}{suffix}", self.name());
        let domain = Domain::new(&name).unwrap_or_else(|e| panic!("test domain {name}: {e}"));
        let td = TestDomain { domain };
        td.wipe();
        td
    }
}

/// The status code and body of a raw HTTP/1.1 response (0 and "" for what is not one), for the tests that talk to
/// the viewer over a plain socket.
pub fn http_response(raw: &[u8]) -> (u16, String) {
    let text = String::from_utf8_lossy(raw);
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_owned())
        .unwrap_or_default();
    (status, body)
}

/// The replay scenario that `scripts/setup` (`scripts/make-scenario`) builds in the cache; panics naming the
/// command to run when it is missing, as a test's setup should.
pub fn scenario_dir() -> std::path::PathBuf {
    let dir = shared::paths::cache_dir().join("scenario");
    assert!(
        dir.join("scenario.json").is_file(),
        "no replay scenario in {}: run scripts/setup (or scripts/make-scenario)",
        dir.display()
    );
    dir
}

/// The replay scenario's sources as the camera and the listener take them, so picture and speech stay in step:
/// the images folder, each image held for its step's length, and every step's recording in order.
pub struct ScenarioSources {
    /// `folder:<scenario>/images`, the camera's `--source`.
    pub images: String,
    /// Seconds each image is shown (the scenario's `step_seconds`), the camera's `--hold`.
    pub hold: String,
    /// `wav:<step-00.wav>,<step-01.wav>,…`, the listener's `--source`.
    pub wavs: String,
}

impl ScenarioSources {
    /// The camera's arguments for the scenario: its images, each held for a step, at `fps` frames a second.
    pub fn camera_args<'a>(&'a self, fps: &'a str) -> [&'a str; 6] {
        ["--source", &self.images, "--hold", &self.hold, "--fps", fps]
    }
}

/// [`ScenarioSources`] of the scenario in `dir` ([`scenario_dir`]); panics on a scenario that is not whole.
pub fn scenario_sources(dir: &std::path::Path) -> ScenarioSources {
    let path = |p: &std::path::Path| p.to_str().expect("UTF-8 path").to_owned();
    let spec: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("scenario.json")).expect("scenario.json"),
    )
    .expect("scenario.json is JSON");
    let hold = spec["step_seconds"]
        .as_f64()
        .expect("step_seconds")
        .to_string();
    let mut wavs: Vec<String> = std::fs::read_dir(dir.join("audio"))
        .expect("scenario audio")
        .flatten()
        .map(|e| path(&e.path()))
        .filter(|p| p.ends_with(".wav"))
        .collect();
    wavs.sort();
    ScenarioSources {
        images: format!("folder:{}", path(&dir.join("images"))),
        hold,
        wavs: format!("wav:{}", wavs.join(",")),
    }
}

/// The last `lines` lines of a log file (empty when it cannot be read): what a failing test shows of an agent.
pub fn log_tail(path: &std::path::Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}
