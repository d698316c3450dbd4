//! Shared by the supervisor tests: a process set of the daemon plus test agents written for a test's domain, the
//! supervisor brought up (and down again when the test ends), and its status polled.

#![allow(dead_code)] // Each test file uses its own part of this.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use harness::{bin_dir, json_line, Output, TestDomain};

/// Brings the domain's supervisor down when the test ends, passed or not.
pub struct Up<'a>(pub &'a TestDomain);

impl Drop for Up<'_> {
    fn drop(&mut self) {
        let _ = self.0.run("supervisor", &["down"]);
    }
}

/// An `[[agent]]` table: a `bbprobe writer` of `key` every 20 ms.
pub fn writer(name: &str, key: &str) -> String {
    format!(
        "[[agent]]\nname = \"{name}\"\nbinary = \"bbprobe\"\nargs = [\"--name\", \"{name}\", \"writer\", \"--key\", \
         \"{key}\", \"--interval-ms\", \"20\", \"--duration\", \"100000\"]\n\n"
    )
}

/// Writes a process set of the daemon plus `agents` (TOML `[[agent]]` tables) for `td`, with `supervisor`
/// added to its `[supervisor]` section.
pub fn process_set_with(td: &TestDomain, supervisor: &str, agents: &str) -> PathBuf {
    let dir = td.domain().root();
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("test.toml");
    let text = format!(
        "[supervisor]\nbin_dirs = [{:?}]\n{supervisor}\n\n[defaults]\nrestart = \"on-failure\"\n\
         backoff_initial = 0.1\nbackoff_max = 1\nmin_uptime = 0.5\nmax_restarts = 5\nwindow = 60\n\n\
         [[agent]]\nname = \"blackboardd\"\nbinary = \"blackboardd\"\nrestart = \"always\"\n\n{agents}",
        bin_dir().display().to_string()
    );
    std::fs::write(&path, text).unwrap();
    path
}

/// [`process_set_with`] with a 1 s stop timeout.
pub fn process_set(td: &TestDomain, agents: &str) -> PathBuf {
    process_set_with(td, "stop_timeout = 1", agents)
}

/// `supervisor up --config CONFIG` in `td`'s domain, and the guard that brings it down.
pub fn up<'a>(td: &'a TestDomain, config: &Path) -> (Up<'a>, Output) {
    let out = td
        .run("supervisor", &["up", "--config", config.to_str().unwrap()])
        .no_panic();
    (Up(td), out)
}

/// `supervisor status --json`.
pub fn status(td: &TestDomain) -> serde_json::Value {
    let out = td.run("supervisor", &["status", "--json"]).ok();
    json_line(out.stdout.trim())
}

/// The status of the agent `name`.
pub fn agent<'v>(s: &'v serde_json::Value, name: &str) -> &'v serde_json::Value {
    s["agents"]
        .as_array()
        .and_then(|a| a.iter().find(|a| a["name"] == name))
        .unwrap_or_else(|| panic!("no agent {name} in {s}"))
}

/// Polls the status until `pred` holds (at most 20 s).
pub fn wait_for(
    td: &TestDomain,
    what: &str,
    pred: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    wait_for_within(td, what, Duration::from_secs(20), pred)
}

/// Polls the status until `pred` holds (at most `timeout`).
pub fn wait_for_within(
    td: &TestDomain,
    what: &str,
    timeout: Duration,
    pred: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let start = Instant::now();
    loop {
        let s = status(td);
        if pred(&s) {
            return s;
        }
        assert!(
            start.elapsed() < timeout,
            "timed out waiting for {what}: {s}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}
