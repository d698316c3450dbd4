//! The supervisor with real processes: `up`/`status`/`down`, a killed agent restarted, an agent that crashes at
//! once forever backed off and given up while the rest keeps running, `restart NAME`, `swap NAME`, and clear
//! messages for a malformed file, an unknown agent name and a missing binary. Each test has its own domain.

use std::path::PathBuf;
use std::time::{Duration, Instant};

mod supervisor_support;

use harness::{json_line, TestDomain};
use supervisor_support::*;

fn all_connected(s: &serde_json::Value) -> bool {
    s["agents"]
        .as_array()
        .is_some_and(|a| a.iter().all(|a| a["connected"] == true))
}

fn alive(pid: u64) -> bool {
    PathBuf::from(format!("/proc/{pid}")).exists()
}

#[test]
fn up_status_logs_down() {
    let td = TestDomain::new("supup");
    let cfg = process_set(&td, &writer("writer", "counter"));
    let (guard, out) = up(&td, &cfg);
    assert_eq!(out.code, Some(0), "up: {out:?}");
    assert!(
        out.stdout.contains("writer"),
        "up prints the status: {out:?}"
    );

    let s = wait_for(&td, "every agent connected", all_connected);
    assert_eq!(s["phase"], "running");
    let daemon_pid = agent(&s, "blackboardd")["pid"].as_u64().unwrap();
    let writer_pid = agent(&s, "writer")["pid"].as_u64().unwrap();
    assert_eq!(agent(&s, "writer")["state"], "running");
    assert_eq!(agent(&s, "writer")["restarts"], 0);

    // The writer really writes through the supervised daemon.
    let start = Instant::now();
    while td.bb(&["get", "counter"]).stdout.trim() == "none" {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "the writer never wrote"
        );
        std::thread::sleep(Duration::from_millis(50));
    }

    let again = td.run("supervisor", &["up", "--config", cfg.to_str().unwrap()]);
    assert_eq!(again.code, Some(1));
    assert!(again.stderr.contains("already up"), "{again:?}");

    let table = td.run("supervisor", &["status"]).ok();
    assert!(
        table.stdout.contains("AGENT") && table.stdout.contains("blackboardd"),
        "{table:?}"
    );
    let logs = td.run("supervisor", &["logs", "writer"]).ok();
    assert!(
        logs.stdout.contains("=== supervisor: starting bbprobe"),
        "{logs:?}"
    );

    let down = td.run("supervisor", &["down"]).no_panic().ok();
    assert!(down.stdout.contains("stopped every agent"), "{down:?}");
    drop(guard);
    assert!(
        !alive(daemon_pid) && !alive(writer_pid),
        "agents still running after down"
    );
    td.assert_nothing_left();
    let st = td.run("supervisor", &["status"]);
    assert_eq!(st.code, Some(3), "status of a stopped domain: {st:?}");
    assert!(st.stderr.contains("not up"));
    // Logs of the last run stay readable after down.
    td.run("supervisor", &["logs", "writer", "-n", "1"]).ok();
}

/// The `Cpus_allowed_list` of every thread of `pid`.
fn cpus_of(pid: u64) -> Vec<String> {
    let tasks =
        std::fs::read_dir(format!("/proc/{pid}/task")).expect("read the threads of an agent");
    tasks
        .flatten()
        .filter_map(|t| std::fs::read_to_string(t.path().join("status")).ok())
        .filter_map(|status| {
            status
                .lines()
                .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
                .map(|v| v.trim().to_owned())
        })
        .collect()
}

#[test]
fn an_agent_with_cpus_runs_only_there_and_keeps_them_after_a_restart() {
    let td = TestDomain::new("supcpus");
    // The last CPU this test may use: pinning there differs from the default on any machine with two or more.
    let mine = cpus_of(std::process::id() as u64);
    let last = mine[0]
        .rsplit([',', '-'])
        .next()
        .and_then(|c| c.parse::<usize>().ok())
        .expect("a CPU list");
    let pinned = writer("pinned", "counter").replace(
        "name = \"pinned\"\n",
        &format!("name = \"pinned\"\ncpus = [{last}]\n"),
    );
    let cfg = process_set(&td, &format!("{pinned}{}", writer("free", "other")));
    // The daemon pinned too: it runs a housekeeping thread beside its main one.
    let text = std::fs::read_to_string(&cfg).unwrap().replace(
        "binary = \"blackboardd\"\n",
        &format!("binary = \"blackboardd\"\ncpus = [{last}]\n"),
    );
    std::fs::write(&cfg, text).unwrap();
    let (_guard, out) = up(&td, &cfg);
    assert_eq!(out.code, Some(0), "up: {out:?}");
    let s = wait_for(&td, "every agent connected", all_connected);
    let daemon = cpus_of(agent(&s, "blackboardd")["pid"].as_u64().unwrap());
    assert!(daemon.len() > 1, "the daemon's threads: {daemon:?}");
    assert!(daemon.iter().all(|c| *c == last.to_string()), "{daemon:?}");
    let pid = agent(&s, "pinned")["pid"].as_u64().unwrap();
    assert!(cpus_of(pid).iter().all(|c| *c == last.to_string()));
    let free = agent(&s, "free")["pid"].as_u64().unwrap();
    assert_eq!(
        cpus_of(free),
        [mine[0].clone()],
        "an agent without cpus is not pinned"
    );

    // SAFETY: plain kill(2) of the supervised agent.
    unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    let s = wait_for(&td, "the pinned writer back", |s| {
        agent(s, "pinned")["pid"].as_u64().is_some_and(|p| p != pid) && all_connected(s)
    });
    let again = agent(&s, "pinned")["pid"].as_u64().unwrap();
    assert!(cpus_of(again).iter().all(|c| *c == last.to_string()));
}

#[test]
fn a_killed_agent_and_a_killed_daemon_are_restarted() {
    let td = TestDomain::new("supcrash");
    let cfg = process_set(&td, &writer("writer", "counter"));
    let (_guard, out) = up(&td, &cfg);
    assert_eq!(out.code, Some(0), "up: {out:?}");
    let s = wait_for(&td, "every agent connected", all_connected);
    let old = agent(&s, "writer")["pid"].as_u64().unwrap();
    let daemon = agent(&s, "blackboardd")["pid"].as_u64().unwrap();

    // SAFETY: plain kill(2) of the supervised agent.
    unsafe { libc::kill(old as i32, libc::SIGKILL) };
    let s = wait_for(&td, "the writer restarted", |s| {
        let w = agent(s, "writer");
        w["pid"].as_u64().is_some_and(|p| p != old) && w["connected"] == true
    });
    let w = agent(&s, "writer");
    assert_eq!(w["restarts"], 1);
    assert_eq!(w["last_exit"], "killed by SIGKILL");
    assert_eq!(
        agent(&s, "blackboardd")["pid"].as_u64(),
        Some(daemon),
        "the daemon was not touched"
    );

    // The daemon is restarted at once; the writer keeps its process and reconnects by itself.
    let writer_pid = w["pid"].as_u64().unwrap();
    // SAFETY: as above.
    unsafe { libc::kill(daemon as i32, libc::SIGKILL) };
    let s = wait_for(&td, "the daemon restarted", |s| {
        let d = agent(s, "blackboardd");
        d["pid"].as_u64().is_some_and(|p| p != daemon) && d["connected"] == true
    });
    assert_eq!(agent(&s, "writer")["pid"].as_u64(), Some(writer_pid));
    let before = td.bb(&["get", "counter"]).ok().stdout;
    std::thread::sleep(Duration::from_millis(300));
    assert_ne!(
        td.bb(&["get", "counter"]).ok().stdout,
        before,
        "the writer writes to the new daemon"
    );
}

#[test]
fn an_agent_that_crashes_at_once_is_backed_off_and_given_up() {
    let td = TestDomain::new("supforever");
    let crasher = "[[agent]]\nname = \"crasher\"\nbinary = \"sh\"\n\
                   args = [\"-c\", \"echo boom: no such device >&2; exit 3\"]\nmax_restarts = 3\n\n";
    let cfg = process_set(&td, &format!("{}{crasher}", writer("writer", "counter")));
    let (_guard, out) = up(&td, &cfg);
    assert_eq!(out.code, Some(0), "up: {out:?}");
    let first = wait_for(&td, "every agent started", |s| {
        agent(s, "writer")["connected"] == true
    });
    let writer_pid = agent(&first, "writer")["pid"].as_u64();

    let saw_backoff = std::cell::Cell::new(false);
    let s = wait_for(&td, "the crasher given up", |s| {
        let c = agent(s, "crasher");
        if c["state"] == "backoff" && c["next_start_in_s"].as_f64().is_some() {
            saw_backoff.set(true);
        }
        c["state"] == "given-up"
    });
    // Delays of 0.1, 0.2 and 0.4 s: a status poll every 50 ms sees the agent waiting at least once.
    assert!(saw_backoff.get(), "the crasher was never seen in backoff");
    let c = agent(&s, "crasher");
    assert_eq!(c["restarts"], 3);
    let why = c["last_exit"].as_str().unwrap();
    assert!(why.contains("exit code 3: boom: no such device"), "{why}");
    assert!(why.contains("given up after 3 restarts"), "{why}");
    // The rest keeps running, untouched.
    assert_eq!(agent(&s, "writer")["pid"].as_u64(), writer_pid);
    assert_eq!(agent(&s, "writer")["state"], "running");
    assert_eq!(agent(&s, "blackboardd")["state"], "running");
    let table = td.run("supervisor", &["status"]).ok();
    assert!(table.stdout.contains("given-up"), "{table:?}");
    let log = td.run("supervisor", &["logs", "supervisor"]).ok();
    assert!(
        log.stdout.contains("crasher") && log.stdout.contains("given up"),
        "{log:?}"
    );
}

#[test]
fn restart_and_swap_touch_only_their_agent() {
    let td = TestDomain::new("supswap");
    let agents = format!(
        "{}{}",
        writer("writer", "counter"),
        writer("other", "other")
    );
    let cfg = process_set(&td, &agents);
    let (_guard, out) = up(&td, &cfg);
    assert_eq!(out.code, Some(0), "up: {out:?}");
    let s = wait_for(&td, "every agent connected", all_connected);
    let pid = |s: &serde_json::Value, n: &str| agent(s, n)["pid"].as_u64().unwrap();
    let (daemon, w, o) = (pid(&s, "blackboardd"), pid(&s, "writer"), pid(&s, "other"));

    let r = td.run("supervisor", &["restart", "writer"]).no_panic().ok();
    assert!(r.stdout.contains("writer restarted"), "{r:?}");
    let s = status(&td);
    let w2 = pid(&s, "writer");
    assert_ne!(w2, w);
    assert_eq!(agent(&s, "writer")["restarts"], 1);
    assert_eq!((pid(&s, "blackboardd"), pid(&s, "other")), (daemon, o));

    let spec = "bbprobe --name swapped writer --key swapped --interval-ms 10 --duration 100000";
    let r = td
        .run("supervisor", &["swap", "writer", "--with", spec])
        .no_panic()
        .ok();
    assert!(r.stdout.contains("writer swapped"), "{r:?}");
    let s = status(&td);
    let w3 = pid(&s, "writer");
    assert_ne!(w3, w2);
    assert_eq!(agent(&s, "writer")["command"], spec);
    assert_eq!((pid(&s, "blackboardd"), pid(&s, "other")), (daemon, o));
    let start = Instant::now();
    while td.bb(&["get", "swapped"]).stdout.trim() == "none" {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "the swapped agent never wrote"
        );
        std::thread::sleep(Duration::from_millis(50));
    }

    // A swap to a binary that does not exist leaves the agent as it is.
    let bad = td
        .run(
            "supervisor",
            &["swap", "writer", "--with", "no-such-agent-bin --fps 60"],
        )
        .no_panic();
    assert_eq!(bad.code, Some(1));
    assert!(
        bad.stderr.contains("no-such-agent-bin") && bad.stderr.contains("left as it is"),
        "{bad:?}"
    );
    let s = status(&td);
    assert_eq!(pid(&s, "writer"), w3);

    for args in [
        &["restart", "nosuch"][..],
        &["swap", "nosuch", "--with", "bbprobe"],
        &["logs", "nosuch"],
    ] {
        let e = td.run("supervisor", args).no_panic();
        assert_eq!(e.code, Some(1), "{args:?}: {e:?}");
        assert!(
            e.stderr.contains("no agent called \"nosuch\"") && e.stderr.contains("writer"),
            "{args:?}: {e:?}"
        );
    }
}

#[test]
fn bad_input_gets_clear_messages() {
    let td = TestDomain::new("supbad");
    let dir = td.domain().root();
    std::fs::create_dir_all(&dir).unwrap();

    let broken = dir.join("broken.toml");
    std::fs::write(&broken, "[[agent]]\nname = \"camera\"\nbinary = camera\n").unwrap();
    let e = td
        .run("supervisor", &["up", "--config", broken.to_str().unwrap()])
        .no_panic();
    assert_eq!(e.code, Some(1));
    assert!(
        e.stderr.contains("line 3") && e.stderr.contains("column"),
        "{e:?}"
    );
    assert_eq!(
        td.run("supervisor", &["status"]).code,
        Some(3),
        "nothing started"
    );

    let typo = dir.join("typo.toml");
    std::fs::write(
        &typo,
        "[[agent]]\nname = \"camera\"\nbinary = \"camera\"\nrestart = \"sometimes\"\n",
    )
    .unwrap();
    let e = td
        .run("supervisor", &["up", "--config", typo.to_str().unwrap()])
        .no_panic();
    assert_eq!(e.code, Some(1));
    assert!(
        e.stderr.contains("sometimes") && e.stderr.contains("line 4"),
        "{e:?}"
    );

    let missing = td
        .run("supervisor", &["up", "--config", "/no/such/file.toml"])
        .no_panic();
    assert_eq!(missing.code, Some(1));
    assert!(missing.stderr.contains("/no/such/file.toml"), "{missing:?}");

    // A binary that does not exist: reported, and the rest runs.
    let agents = format!(
        "{}[[agent]]\nname = \"camera\"\nbinary = \"no-such-camera-bin\"\nargs = [\"--source\", \"v4l:0\"]\n",
        writer("writer", "counter")
    );
    let cfg = process_set(&td, &agents);
    let (_guard, out) = up(&td, &cfg);
    assert_eq!(out.code, Some(1), "up reports the failed agent: {out:?}");
    assert!(
        out.stderr.contains("no-such-camera-bin") && out.stderr.contains("cargo build"),
        "{out:?}"
    );
    let s = wait_for(&td, "the writer connected", |s| {
        agent(s, "writer")["connected"] == true
    });
    let c = agent(&s, "camera");
    assert_eq!(c["state"], "failed");
    assert!(
        c["last_exit"].as_str().unwrap().contains("not found"),
        "{c}"
    );
    assert_eq!(agent(&s, "blackboardd")["state"], "running");
    let check = td
        .run("supervisor", &["check", "--config", cfg.to_str().unwrap()])
        .no_panic();
    assert_eq!(check.code, Some(1));
    assert!(check.stdout.contains("MISSING"), "{check:?}");
}

#[test]
fn swapcheck_measures_a_swap_and_a_restart_without_disturbing_the_rest() {
    let td = TestDomain::new("supswapchk");
    let agents = format!(
        "[[agent]]\nname = \"camera\"\nbinary = \"camera\"\nargs = [\"--source\", \"synthetic\", \"--fps\", \"20\"]\n\n{}{}",
        writer("writer", "counter"),
        writer("other", "other")
    );
    let cfg = process_set(&td, &agents);
    let (_guard, out) = up(&td, &cfg);
    assert_eq!(out.code, Some(0), "up: {out:?}");
    wait_for(&td, "every agent connected", all_connected);
    let out = td
        .run(
            "swapcheck",
            &[
                "--settle",
                "1",
                "--key",
                "camera",
                "--json",
                "--action",
                "swap camera=camera --source synthetic --fps 20 --size 320x240",
                "--action",
                "restart writer",
            ],
        )
        .no_panic();
    eprintln!("{}{}", out.stdout, out.stderr);
    assert_eq!(out.code, Some(0), "{out:?}");
    let r = json_line(out.stdout.lines().last().unwrap_or_default());
    assert_eq!(r["ok"], true, "{r}");
    let actions = r["actions"].as_array().unwrap();
    assert_eq!(actions.len(), 2);
    for a in actions {
        assert_eq!(a["others_restarted"], serde_json::json!([]), "{a}");
        let camera = &a["keys"][0];
        assert_eq!(camera["key"], "camera");
        assert!(camera["missed"].as_i64().is_some(), "{a}");
        assert!(camera["writes_after"].as_u64().unwrap() > 0, "{a}");
    }
    let s = status(&td);
    assert_eq!(agent(&s, "other")["restarts"], 0);
    assert_eq!(agent(&s, "blackboardd")["restarts"], 0);
    assert!(agent(&s, "camera")["command"]
        .as_str()
        .unwrap()
        .contains("320x240"));
}
