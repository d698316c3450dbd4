//! The short chaos runs. `chaos --short` brings a probe set (blackboardd, two bbprobe writers, a reader) up under
//! the supervisor, SIGKILLs 10 random agents and the daemon at least once, checks that every one came back and
//! that nothing of the domain is left in /dev/shm or running after `down`. The second storms real agents
//! (camera, controller, lips, viewer and the daemon) after the controller has learned two names, and asks for them
//! after the storm. Recovery times are printed, not asserted (the full run, `scripts/chaos`, holds them to 1 s).

mod controller_support;

use std::time::{Duration, Instant};

use controller_support::{direction, exchange, observer, scratch_dir, Scene, DIM};
use harness::{bin_dir, json_line, TestDomain};

#[test]
fn a_short_storm_leaves_every_agent_back_and_nothing_behind() {
    let td = TestDomain::new("chaos");
    let out = td
        .run(
            "chaos",
            &[
                "--short",
                "--json",
                "--max-back",
                "10",
                "--domain",
                td.name(),
            ],
        )
        .no_panic();
    eprintln!("{}", out.stderr);
    let r = json_line(out.stdout.trim());
    assert_eq!(r["ok"], true, "chaos failed: {r}");
    assert_eq!(r["kills"], 10);
    assert_eq!(r["not_back"], 0);
    assert!(r["daemon_kills"].as_u64().unwrap() >= 1, "{r}");
    assert_eq!(out.code, Some(0));
    assert!(td.shm_files().is_empty(), "left: {:?}", td.shm_files());
}

/// Brings the domain's supervisor down when the test ends, passed or not.
struct Up<'a>(&'a TestDomain);

impl Drop for Up<'_> {
    fn drop(&mut self) {
        let _ = self.0.run("supervisor", &["down"]);
    }
}

/// Pids of processes whose environment puts them in the test's domain.
fn processes_of(td: &TestDomain) -> Vec<u32> {
    let needle = format!("WHATISTHIS_DOMAIN={}", td.name());
    let me = std::process::id();
    std::fs::read_dir("/proc")
        .map(|d| {
            d.flatten()
                .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
                .filter(|p| *p != me)
                .filter(|p| {
                    std::fs::read(format!("/proc/{p}/environ"))
                        .map(|env| env.split(|b| *b == 0).any(|v| v == needle.as_bytes()))
                        .unwrap_or(false)
                })
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn real_agents_come_back_from_a_storm_and_the_controller_keeps_its_names() {
    let td = TestDomain::new("chaosreal");
    let dir = scratch_dir("chaos");
    let memory = dir.join("controller.mem");
    let config = dir.join("set.toml");
    // Generous restart limits: the storm may hit one agent several times in a row.
    let text = format!(
        "[supervisor]\nstop_timeout = 2\nbin_dirs = [{bin:?}]\n\n\
         [defaults]\nrestart = \"on-failure\"\nbackoff_initial = 0.05\nbackoff_max = 1\nmin_uptime = 0.5\n\
         max_restarts = 1000\nwindow = 60\n\n\
         [[agent]]\nname = \"blackboardd\"\nbinary = \"blackboardd\"\nrestart = \"always\"\n\n\
         [[agent]]\nname = \"camera\"\nbinary = \"camera\"\nargs = [\"--source\", \"synthetic\", \"--fps\", \"10\"]\n\n\
         [[agent]]\nname = \"controller\"\nbinary = \"controller\"\nargs = [\"--memory\", {mem:?}, \"--voice\", \"none\"]\n\n\
         [[agent]]\nname = \"lips\"\nbinary = \"lips\"\n\n\
         [[agent]]\nname = \"viewer\"\nbinary = \"viewer\"\nargs = [\"--port\", \"0\"]\n",
        bin = bin_dir().display().to_string(),
        mem = memory.display().to_string(),
    );
    std::fs::write(&config, text).unwrap();
    let up = td
        .run("supervisor", &["up", "--config", config.to_str().unwrap()])
        .no_panic();
    let _guard = Up(&td);
    assert_eq!(up.code, Some(0), "up: {up:?}");

    let space = observer(&td);
    // The controller listens once it has written `speaking`.
    let start = Instant::now();
    while space.entry("speaking").is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the controller never came up"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let scene = Scene::start(td.domain());
    let (cup, cat) = (direction(11, DIM), direction(12, DIM));
    scene.show(Some(cup.clone()));
    assert_eq!(exchange(&td, &space, "This is a cup."), "O.K.");
    scene.show(Some(cat.clone()));
    assert_eq!(exchange(&td, &space, "This is a cat."), "O.K.");

    let out = td
        .run(
            "chaos",
            &[
                "--attach",
                "--short",
                "--json",
                "--max-back",
                "30",
                "--back-timeout",
                "30",
                "--domain",
                td.name(),
            ],
        )
        .no_panic();
    eprintln!("{}", out.stderr);
    let r = json_line(out.stdout.trim());
    assert_eq!(r["ok"], true, "chaos failed: {r}");
    assert_eq!(r["not_back"], 0, "{r}");
    assert!(r["daemon_kills"].as_u64().unwrap() >= 1, "{r}");

    // The names taught before the storm are still known, the controller having been killed or not.
    scene.show(Some(cup));
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a cup.");
    scene.show(Some(cat));
    assert_eq!(exchange(&td, &space, "What is this?"), "This is a cat.");
    drop(scene);
    drop(space);

    let down = td.run("supervisor", &["down"]).no_panic();
    assert_eq!(down.code, Some(0), "down: {down:?}");
    assert!(td.shm_files().is_empty(), "left: {:?}", td.shm_files());
    assert!(
        processes_of(&td).is_empty(),
        "still running: {:?}",
        processes_of(&td)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
