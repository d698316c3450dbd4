//! `chaos`: the supervisor's chaos test. It brings a process set up under the supervisor, kills a random agent —
//! and sometimes the daemon — with SIGKILL at random times, measures for every kill how long until the agent is
//! back, checks the system after the storm, brings it down and checks that nothing of the domain is left in
//! `/dev/shm` or running. `scripts/chaos` builds it and runs it; the test suite runs `--short`.
//!
//! "Back" means: the supervisor runs a new process for the agent, that process has a live blackboard
//! connection (it is registered at the daemon's table, request and reply services — see
//! `supervisor::connection`), and, for an agent declared with `--writes AGENT=KEY`, the blackboard holds an
//! accepted write of KEY by the new process made after the kill. For the daemon, back also needs an accepted
//! write of any declared key after the kill: the new daemon serves writes again.
//!
//! Where the real system plugs in: pass the real process set with `--config config/whatisthis.toml --replay`,
//! declare its writers (`--writes camera=camera --writes perception=features …`), and give the replayed
//! dialogue's checker as `--check CMD` (run after the storm in the same domain; it must exit 0 — e.g. a
//! command that replays the scenario's questions and compares the controller's answers, so that a lost learned
//! name fails the run). Without `--config` the storm runs on a probe set: `blackboardd` and `bbprobe`
//! writer/reader agents.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::Parser;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde_json::json;
use shared::{clock, Domain};
use supervisor::connection;
use supervisor::control::{self, AgentStatus, Request, Status};

mod scenario;
mod storm;

/// Kill agents of a supervised system at random and measure how fast they come back.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Number of kills.
    #[arg(long, default_value_t = 50)]
    kills: usize,
    /// Seconds the storm should last (the mean gap between kills is SECONDS / KILLS).
    #[arg(long, default_value_t = 40.0)]
    seconds: f64,
    /// The short form for the test suite: 10 kills over about 3 seconds.
    #[arg(long)]
    short: bool,
    /// Domain to run in; default: chaos-<pid>.
    #[arg(long)]
    domain: Option<String>,
    /// Process set to storm (default: a generated probe set of blackboardd and bbprobe agents).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Profile of --config to apply (e.g. replay).
    #[arg(long)]
    profile: Option<String>,
    /// AGENT=KEY: AGENT writes KEY; its "back" then needs a write of KEY by the new process.
    #[arg(long = "writes", value_name = "AGENT=KEY")]
    writes: Vec<String>,
    /// Share of kills that hit the daemon.
    #[arg(long, default_value_t = 0.2)]
    daemon_share: f64,
    /// Random seed (default: from the clock); printed so a run can be repeated.
    #[arg(long)]
    seed: Option<u64>,
    /// Fail when an agent takes longer than this to be back (seconds).
    #[arg(long, default_value_t = 1.0)]
    max_back: f64,
    /// Give up waiting for one agent after this many seconds (counted as not back).
    #[arg(long, default_value_t = 10.0)]
    back_timeout: f64,
    /// Command run after the storm in the domain (env WHATISTHIS_DOMAIN); must exit 0.
    #[arg(long)]
    check: Option<String>,
    /// Print the result as one JSON line on stdout (the human report goes to stderr).
    #[arg(long)]
    json: bool,
    /// The storm during a replayed dialogue (scenario.json of the replay; needs agents named camera, listener
    /// and controller): let the replay teach every name once, replay only the questions while the storm
    /// rages, then check that the controller's memory file kept every name and that one more question pass,
    /// camera and listener restarted in step, gets the right answers.
    #[arg(long, value_name = "SCENARIO_JSON")]
    dialogue: Option<PathBuf>,
    /// The real system: --config of the repository, --profile replay and --dialogue of the cache's scenario.
    #[arg(long)]
    replay: bool,
    /// Storm the system the supervisor of --domain runs now, and leave it up: no `up`, no `down`, no check
    /// of leftovers (for a caller that prepares the system and checks it after the storm).
    #[arg(long, requires = "domain", conflicts_with_all = ["config", "replay"])]
    attach: bool,
}

/// One kill and its recovery.
struct Kill {
    victim: String,
    old_pid: u32,
    new_pid: Option<u32>,
    back: Option<Duration>,
}

fn main() {
    let mut args = Args::parse();
    blackboard::logging::init("chaos");
    if args.short {
        args.kills = 10;
        args.seconds = 3.0;
    }
    if args.replay {
        args.config.get_or_insert_with(repo_config);
        args.profile.get_or_insert_with(|| "replay".to_owned());
        args.dialogue
            .get_or_insert_with(|| shared::paths::cache_dir().join("scenario/scenario.json"));
    }
    match run(&args) {
        Ok(true) => std::process::exit(0),
        Ok(false) => std::process::exit(1),
        Err(e) => {
            eprintln!("chaos: {e:#}");
            std::process::exit(1);
        }
    }
}

/// `config/whatisthis.toml` of the repository the binary was built in (target/<profile>/chaos).
fn repo_config() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|e| {
            Some(
                e.parent()?
                    .parent()?
                    .parent()?
                    .join("config/whatisthis.toml"),
            )
        })
        .filter(|p| p.is_file())
        .unwrap_or_else(|| PathBuf::from("config/whatisthis.toml"))
}

/// Prints to stdout, or to stderr when stdout carries the JSON result.
macro_rules! say {
    ($json:expr, $($t:tt)*) => {
        if $json { eprintln!($($t)*) } else { println!($($t)*) }
    };
}

fn run(args: &Args) -> anyhow::Result<bool> {
    let domain = Domain::new(
        &args
            .domain
            .clone()
            .unwrap_or_else(|| format!("chaos-{}", std::process::id())),
    )?;
    let bin_dir = std::env::current_exe()?
        .parent()
        .map(Path::to_path_buf)
        .context("find the folder of the chaos binary")?;
    let supervisor_bin = bin_dir.join("supervisor");
    if !supervisor_bin.is_file() {
        bail!(
            "{} is missing: build it with `cargo build --bin supervisor`",
            supervisor_bin.display()
        );
    }
    let (config, mut writes) = match &args.config {
        Some(c) => (c.clone(), BTreeMap::new()),
        None if args.attach => (PathBuf::new(), BTreeMap::new()),
        None => probe_set(&domain, &bin_dir)?,
    };
    for w in &args.writes {
        let (a, k) = w
            .split_once('=')
            .with_context(|| format!("--writes {w:?}: write AGENT=KEY"))?;
        writes.insert(a.to_owned(), k.to_owned());
    }
    let seed = args.seed.unwrap_or_else(clock::now_ns);
    let j = args.json;
    say!(
        j,
        "chaos: domain {domain}, {} kills over ~{:.0} s, seed {seed}",
        args.kills,
        args.seconds
    );

    let sup = |extra: &[&str]| -> anyhow::Result<std::process::Output> {
        Command::new(&supervisor_bin)
            .arg("--domain")
            .arg(domain.name())
            .args(extra)
            .output()
            .with_context(|| format!("run {}", supervisor_bin.display()))
    };
    let mut up = vec!["up", "--config"];
    let config_s = config.display().to_string();
    up.push(&config_s);
    if let Some(p) = &args.profile {
        up.extend(["--profile", p]);
    }
    if args.attach {
        let (kills, problems, _) = match storm(args, &domain, &writes, seed) {
            Ok(r) => r,
            Err(e) => (
                Vec::new(),
                vec![format!("the storm stopped: {e:#}")],
                HashSet::new(),
            ),
        };
        return Ok(report(args, &kills, &problems, seed));
    }
    let out = sup(&up)?;
    if !out.status.success() {
        bail!(
            "`supervisor up` failed:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let storm = storm(args, &domain, &writes, seed);
    let out = sup(&["down"])?;
    let down_ok = out.status.success();
    let (kills, mut problems, seen_pids) = match storm {
        Ok(r) => r,
        Err(e) => (
            Vec::new(),
            vec![format!("the storm stopped: {e:#}")],
            HashSet::new(),
        ),
    };
    if !down_ok {
        problems.push(format!(
            "`supervisor down` failed: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    problems.extend(leftovers(&domain, &seen_pids));
    Ok(report(args, &kills, &problems, seed))
}

/// Writes the probe process set into the domain's run folder; returns it and which agent writes which key.
fn probe_set(
    domain: &Domain,
    bin_dir: &Path,
) -> anyhow::Result<(PathBuf, BTreeMap<String, String>)> {
    let dir = supervisor::paths::run_dir(domain);
    std::fs::create_dir_all(&dir).with_context(|| format!("create {}", dir.display()))?;
    let path = dir.join("chaos.toml");
    let writer = |name: &str, key: &str, ms: u32| {
        format!(
            "[[agent]]\nname = \"{name}\"\nbinary = \"bbprobe\"\nargs = [\"--name\", \"{name}\", \"writer\", \"--key\", \
             \"{key}\", \"--interval-ms\", \"{ms}\", \"--duration\", \"1000000\"]\n\n"
        )
    };
    let text = format!(
        "# Generated by `chaos`: the blackboard daemon and bbprobe agents.\n\
         [supervisor]\nstop_timeout = 2\nbin_dirs = [{bin:?}]\n\n\
         [defaults]\nrestart = \"always\"\nbackoff_initial = 0.05\nbackoff_max = 1\nmin_uptime = 0.5\n\
         max_restarts = 10000\nwindow = 60\n\n\
         [[agent]]\nname = \"blackboardd\"\nbinary = \"blackboardd\"\n\n{}{}\
         [[agent]]\nname = \"reader\"\nbinary = \"bbprobe\"\n\
         args = [\"--name\", \"reader\", \"reader\", \"--key\", \"chaos_a\", \"--duration\", \"1000000\"]\n",
        writer("writer-a", "chaos_a", 20),
        writer("writer-b", "chaos_b", 50),
        bin = bin_dir.display().to_string(),
    );
    std::fs::write(&path, text).with_context(|| format!("write {}", path.display()))?;
    let writes = [("writer-a", "chaos_a"), ("writer-b", "chaos_b")]
        .into_iter()
        .map(|(a, k)| (a.to_owned(), k.to_owned()))
        .collect();
    Ok((path, writes))
}

fn status(domain: &Domain) -> anyhow::Result<Status> {
    let r = control::send(domain, &Request::Status, Duration::from_secs(5))?;
    r.status
        .with_context(|| format!("no status: {}", r.message))
}

type StormResult = (Vec<Kill>, Vec<String>, HashSet<u32>);

fn storm(
    args: &Args,
    domain: &Domain,
    writes: &BTreeMap<String, String>,
    seed: u64,
) -> anyhow::Result<StormResult> {
    let j = args.json;
    let mut seen = HashSet::new();
    let mut problems = Vec::new();
    wait_all_connected(domain, Duration::from_secs(30), &mut seen)?;
    let space = blackboard::Space::builder("chaos")
        .domain(domain.clone())
        .wait_for_daemon(Some(Duration::from_secs(10)))
        .open()
        .context("open the blackboard")?;
    let replay = match &args.dialogue {
        Some(path) => Some(storm::before_storm(j, domain, &space, path)?),
        None => None,
    };
    let mut rng = StdRng::seed_from_u64(seed);
    let mean_gap = args.seconds / args.kills.max(1) as f64;
    let mut kills = Vec::new();
    let mut daemon_kills = 0;
    for n in 0..args.kills {
        let s = status(domain)?;
        let running: Vec<_> = s
            .agents
            .iter()
            .filter(|a| a.state == "running" && a.pid.is_some())
            .collect();
        let daemons: Vec<&AgentStatus> = running.iter().copied().filter(|a| a.daemon).collect();
        let others: Vec<&AgentStatus> = running.iter().copied().filter(|a| !a.daemon).collect();
        let force_daemon = daemon_kills == 0 && n == args.kills / 2 && args.kills >= 3;
        let hit_daemon = !daemons.is_empty()
            && (others.is_empty() || force_daemon || rng.random::<f64>() < args.daemon_share);
        let victim = if hit_daemon {
            daemon_kills += 1;
            daemons[0]
        } else if let Some(a) = others.get(rng.random_range(0..others.len().max(1))) {
            *a
        } else {
            bail!("no agent is running to kill");
        };
        let old_pid = victim.pid.unwrap_or_default();
        let kill_ns = clock::now_ns();
        let t0 = Instant::now();
        // SAFETY: kill(2) of a pid the supervisor reports as its running agent.
        unsafe {
            libc::kill(old_pid as i32, libc::SIGKILL);
        }
        let (new_pid, back) = wait_back(
            domain,
            &space,
            &victim.name,
            victim.daemon,
            old_pid,
            kill_ns,
            writes,
            t0,
            Duration::from_secs_f64(args.back_timeout),
        );
        seen.insert(old_pid);
        seen.extend(new_pid);
        match back {
            Some(d) => say!(
                j,
                "kill {:>3}: {:<12} pid {old_pid} → {} back in {:>6.1} ms",
                n + 1,
                victim.name,
                new_pid.unwrap_or_default(),
                d.as_secs_f64() * 1e3
            ),
            None => {
                say!(
                    j,
                    "kill {:>3}: {:<12} pid {old_pid} NOT BACK within {} s",
                    n + 1,
                    victim.name,
                    args.back_timeout
                );
                problems.push(format!(
                    "{} (pid {old_pid}) was not back within {} s",
                    victim.name, args.back_timeout
                ));
            }
        }
        kills.push(Kill {
            victim: victim.name.clone(),
            old_pid,
            new_pid,
            back,
        });
        let gap = rng.random_range(0.2 * mean_gap..=1.8 * mean_gap);
        std::thread::sleep(Duration::from_secs_f64(gap));
    }
    problems.extend(after_storm(args, domain, &space, writes, &mut seen));
    if let Some(r) = &replay {
        problems.extend(storm::after_storm(j, domain, &space, r));
    }
    Ok((kills, problems, seen))
}

fn wait_all_connected(
    domain: &Domain,
    timeout: Duration,
    seen: &mut HashSet<u32>,
) -> anyhow::Result<()> {
    let start = Instant::now();
    loop {
        let s = status(domain)?;
        let connected = connection::connected_pids(domain);
        seen.extend(s.agents.iter().filter_map(|a| a.pid));
        let missing: Vec<String> = s
            .agents
            .iter()
            .filter(|a| !a.pid.is_some_and(|p| connected.contains(&p)))
            .map(|a| {
                format!(
                    "{} ({}{})",
                    a.name,
                    a.state,
                    a.last_exit
                        .as_deref()
                        .map_or(String::new(), |e| format!(": {e}"))
                )
            })
            .collect();
        if missing.is_empty() {
            return Ok(());
        }
        if start.elapsed() > timeout {
            bail!(
                "not every agent is connected after {:.0} s: {}",
                timeout.as_secs_f64(),
                missing.join(", ")
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Written by `pid` after `since_ns`?
fn wrote_since(space: &blackboard::Space, key: &str, pid: Option<u32>, since_ns: u64) -> bool {
    space.entry(key).is_some_and(|e| {
        e.header.written_ns > since_ns && pid.is_none_or(|p| e.header.writer_pid == p)
    })
}

#[allow(clippy::too_many_arguments)]
fn wait_back(
    domain: &Domain,
    space: &blackboard::Space,
    name: &str,
    daemon: bool,
    old_pid: u32,
    kill_ns: u64,
    writes: &BTreeMap<String, String>,
    t0: Instant,
    timeout: Duration,
) -> (Option<u32>, Option<Duration>) {
    let mut new_pid = None;
    while t0.elapsed() < timeout {
        if let Ok(s) = status(domain) {
            if let Some(a) = s.agent(name) {
                if a.state == "running" && a.pid.is_some_and(|p| p != old_pid) {
                    new_pid = a.pid;
                }
            }
        }
        if let Some(pid) = new_pid {
            let connected = connection::is_connected(domain, pid);
            let writing = if daemon {
                writes.is_empty()
                    || writes
                        .values()
                        .any(|k| wrote_since(space, k, None, kill_ns))
            } else {
                writes
                    .get(name)
                    .is_none_or(|k| wrote_since(space, k, Some(pid), kill_ns))
            };
            if connected && writing {
                return (new_pid, Some(t0.elapsed()));
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    (new_pid, None)
}

/// After the storm: every agent runs and is connected, every writer still writes, and `--check` passes.
fn after_storm(
    args: &Args,
    domain: &Domain,
    space: &blackboard::Space,
    writes: &BTreeMap<String, String>,
    seen: &mut HashSet<u32>,
) -> Vec<String> {
    let mut problems = Vec::new();
    if let Err(e) = wait_all_connected(domain, Duration::from_secs(10), seen) {
        problems.push(format!("after the storm: {e:#}"));
    }
    let since = clock::now_ns();
    std::thread::sleep(Duration::from_millis(500));
    for (agent, key) in writes {
        if !wrote_since(space, key, None, since) {
            problems.push(format!("after the storm {agent} no longer writes {key}"));
        }
    }
    if let Some(cmd) = &args.check {
        match Command::new("sh")
            .args(["-c", cmd])
            .env(shared::domain::DOMAIN_ENV, domain.name())
            .status()
        {
            Ok(s) if s.success() => {}
            Ok(s) => problems.push(format!("the after-storm check `{cmd}` failed ({s})")),
            Err(e) => problems.push(format!("cannot run the after-storm check `{cmd}`: {e}")),
        }
    }
    problems
}

/// After `down`: files of the domain in /dev/shm, and processes of it still running.
fn leftovers(domain: &Domain, seen: &HashSet<u32>) -> Vec<String> {
    let mut problems = Vec::new();
    // The chaos process's own Space is gone by now; give the last exits a moment to be reaped.
    let start = Instant::now();
    let mut shm = connection::shm_files(domain);
    while !shm.is_empty() && start.elapsed() < Duration::from_secs(2) {
        std::thread::sleep(Duration::from_millis(50));
        connection::clean_domain(domain);
        shm = connection::shm_files(domain);
    }
    if !shm.is_empty() {
        problems.push(format!("left in /dev/shm after down: {}", shm.join(", ")));
    }
    let running = processes_of(domain);
    if !running.is_empty() {
        problems.push(format!("still running after down: pids {running:?}"));
    }
    let alive: Vec<u32> = seen
        .iter()
        .copied()
        .filter(|p| Path::new(&format!("/proc/{p}")).exists() && !running.contains(p))
        .filter(|p| is_ours(*p, domain))
        .collect();
    if !alive.is_empty() {
        problems.push(format!("agent processes still alive after down: {alive:?}"));
    }
    problems
}

fn is_ours(pid: u32, domain: &Domain) -> bool {
    let needle = format!("{}={}", shared::domain::DOMAIN_ENV, domain.name());
    std::fs::read(format!("/proc/{pid}/environ"))
        .map(|env| env.split(|b| *b == 0).any(|v| v == needle.as_bytes()))
        .unwrap_or(false)
}

/// Processes (other than this one) whose environment puts them in `domain`.
fn processes_of(domain: &Domain) -> Vec<u32> {
    let me = std::process::id();
    let mut v: Vec<u32> = std::fs::read_dir("/proc")
        .map(|d| {
            d.flatten()
                .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
                .filter(|p| *p != me && is_ours(*p, domain))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Prints the result; returns whether the run passed.
fn report(args: &Args, kills: &[Kill], problems: &[String], seed: u64) -> bool {
    let j = args.json;
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let backs: Vec<f64> = kills.iter().filter_map(|k| k.back).map(ms).collect();
    let p50 = stats::quantile(&backs, 0.5);
    let p90 = stats::quantile(&backs, 0.9);
    let max = backs.iter().copied().reduce(f64::max);
    let daemon_kills = kills.iter().filter(|k| k.victim == "blackboardd").count();
    let not_back = kills.iter().filter(|k| k.back.is_none()).count();
    let mut problems = problems.to_vec();
    if let Some(m) = max {
        if m > args.max_back * 1e3 {
            problems.push(format!(
                "slowest recovery {m:.1} ms is over the {:.0} ms allowed",
                args.max_back * 1e3
            ));
        }
    }
    let fmt = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.1} ms"));
    say!(
        j,
        "chaos: {} kills ({daemon_kills} of the daemon), back p50 {} p90 {} max {}; not back {not_back}",
        kills.len(),
        fmt(p50),
        fmt(p90),
        fmt(max)
    );
    let mut by_agent: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    for k in kills {
        if let Some(b) = k.back {
            by_agent.entry(k.victim.as_str()).or_default().push(ms(b));
        }
    }
    for (name, v) in &by_agent {
        say!(
            j,
            "chaos:   {name:<12} {:>2} kills, back p50 {} max {}",
            v.len(),
            fmt(stats::quantile(v, 0.5)),
            fmt(v.iter().copied().reduce(f64::max))
        );
    }
    for p in &problems {
        say!(j, "chaos: FAIL: {p}");
    }
    if problems.is_empty() && args.attach {
        say!(
            j,
            "chaos: ok — every agent came back (the system is left up)"
        );
    } else if problems.is_empty() {
        say!(
            j,
            "chaos: ok — every agent came back, and nothing of the domain is left after down"
        );
    }
    if j {
        let per_kill: Vec<_> = kills
            .iter()
            .map(|k| {
                json!({"victim": k.victim, "old_pid": k.old_pid, "new_pid": k.new_pid,
                            "back_ms": k.back.map(ms)})
            })
            .collect();
        println!(
            "{}",
            json!({"ok": problems.is_empty(), "seed": seed, "kills": kills.len(), "daemon_kills": daemon_kills,
                   "not_back": not_back, "p50_ms": p50, "p90_ms": p90, "max_ms": max,
                   "problems": problems, "per_kill": per_kill})
        );
    }
    problems.is_empty()
}
