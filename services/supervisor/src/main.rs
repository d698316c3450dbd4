//! `supervisor`: the user's entry point to a whatisthis system — `up`, `down`, `status`, `restart`, `swap`,
//! `logs`, `check`. Everything but `up --foreground` talks to the domain's running supervisor over its control
//! socket; `up` without `--foreground` starts that supervisor in the background and returns once the daemon
//! serves and every agent has been started.

use std::io::{Read, Seek, SeekFrom, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use blackboard::{agent, AgentArgs};
use clap::{Args, Parser, Subcommand};
use shared::Domain;
use supervisor::control::{self, ClientError, Request, Response, Status};
use supervisor::{command_line, paths, Supervisor};

/// Launch, watch and control the whatisthis process set.
#[derive(Parser, Debug)]
#[command(
    version,
    about,
    after_help = "Exit status: 0 ok, 1 error, 3 `status` of a domain whose supervisor is not up.\n\
                  Files: /tmp/whatisthis-<uid>/<domain>/supervisor/{control.sock,state.json,supervisor.log,logs/}"
)]
struct Cli {
    #[command(flatten)]
    common: AgentArgs,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Args, Debug, Clone)]
struct SetArgs {
    /// Process-set file; default: $WHATISTHIS_CONFIG, else ./config/whatisthis.toml, else the repository's.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Apply the `[profiles.replay]` overrides: camera from an image folder, listener from wav files.
    #[arg(long, conflicts_with = "profile")]
    replay: bool,
    /// Apply the overrides of `[profiles.NAME]`.
    #[arg(long)]
    profile: Option<String>,
    /// Record every key of the domain into this MCAP file while the set runs (`bb record`, as agent
    /// `recorder`; `bb info FILE` and `bb play FILE` read it).
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// Leave this agent out (repeatable), e.g. the camera and the listener while `bb play` writes their keys.
    #[arg(long, value_name = "NAME")]
    without: Vec<String>,
}

impl SetArgs {
    fn profile(&self) -> Option<String> {
        if self.replay {
            Some("replay".into())
        } else {
            self.profile.clone()
        }
    }
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Start the daemon and every agent (in the background unless --foreground).
    Up {
        #[command(flatten)]
        set: SetArgs,
        /// Stay in the foreground (Ctrl-C stops everything) instead of starting a background supervisor.
        #[arg(long)]
        foreground: bool,
    },
    /// Stop every agent (daemon last) and the supervisor; remove the domain's shared memory.
    Down,
    /// Each agent: state, pid, uptime, restarts, blackboard connection, last exit.
    Status {
        /// The state as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Stop an agent and start it again.
    Restart {
        /// Agent name.
        name: String,
    },
    /// Replace an agent's command line while everything else keeps running.
    Swap {
        /// Agent name.
        name: String,
        /// The new command line, e.g. 'camera --source synthetic --fps 60'.
        #[arg(long = "with", value_name = "SPEC")]
        with: String,
    },
    /// Print an agent's log (stdout and stderr).
    Logs {
        /// Agent name (or "supervisor" for the supervisor's own log).
        name: String,
        /// Keep printing what it writes.
        #[arg(long, short)]
        follow: bool,
        /// Only the last N lines.
        #[arg(long, short = 'n')]
        lines: Option<usize>,
    },
    /// Load the process set and say what would run, and which binaries are missing; starts nothing.
    Check {
        #[command(flatten)]
        set: SetArgs,
    },
}

fn main() -> ExitCode {
    agent::exit("supervisor", run(Cli::parse()))
}

fn run(cli: Cli) -> anyhow::Result<u8> {
    let program = agent::start("supervisor", &cli.common)?;
    let domain = program.domain();
    // `${WHATISTHIS_DOMAIN}` in the process-set file is the domain being run (e.g. a replay's own memory file
    // under /tmp/whatisthis-<uid>/<domain>/), also when it was given with --domain. Set before any thread exists.
    std::env::set_var(shared::domain::DOMAIN_ENV, domain.name());
    match cli.command {
        Cmd::Up { set, foreground } => up(domain, &set, foreground),
        Cmd::Down => down(domain),
        Cmd::Status { json } => status(domain, json),
        Cmd::Restart { name } => command(domain, Request::Restart { name }),
        Cmd::Swap { name, with } => command(domain, Request::Swap { name, spec: with }),
        Cmd::Logs {
            name,
            follow,
            lines,
        } => logs(domain, &name, follow, lines),
        Cmd::Check { set } => check(&set),
    }
}

fn config_path(given: Option<&Path>) -> anyhow::Result<PathBuf> {
    let path = match given {
        Some(p) => p.to_owned(),
        None => {
            let candidates = [
                std::env::var_os("WHATISTHIS_CONFIG").map(PathBuf::from),
                Some(PathBuf::from("config/whatisthis.toml")),
                std::env::var_os("WIT_REPO_CONFIG").map(PathBuf::from),
                std::env::current_exe().ok().and_then(|e| {
                    Some(
                        e.parent()?
                            .parent()?
                            .parent()?
                            .join("config/whatisthis.toml"),
                    )
                }),
            ];
            match candidates.into_iter().flatten().find(|p| p.is_file()) {
                Some(p) => p,
                None => bail!(
                    "no process-set file: pass --config FILE or run from the repository (config/whatisthis.toml)"
                ),
            }
        }
    };
    std::path::absolute(&path).with_context(|| format!("resolve {}", path.display()))
}

fn load(set: &SetArgs) -> anyhow::Result<supervisor::ProcessSet> {
    let path = config_path(set.config.as_deref())?;
    let mut loaded = supervisor::load(&path, set.profile().as_deref())?;
    for name in &set.without {
        loaded = loaded.without(name).map_err(anyhow::Error::msg)?;
    }
    if let Some(file) = &set.record {
        loaded = loaded.with_recorder(file).map_err(anyhow::Error::msg)?;
    }
    Ok(loaded)
}

/// Warns about every agent whose binary cannot be found; returns how many.
fn warn_missing(set: &supervisor::ProcessSet) -> usize {
    let dirs = supervisor::supervisor::bin_dirs(set);
    let mut n = 0;
    for a in &set.agents {
        if let Err(e) = a.command.resolve(&dirs, set.settings.workdir.as_deref()) {
            eprintln!(
                "supervisor: warning: agent {}: {e}; it will be reported as failed",
                a.name
            );
            n += 1;
        }
    }
    n
}

fn check(args: &SetArgs) -> anyhow::Result<u8> {
    let set = load(args)?;
    let dirs = supervisor::supervisor::bin_dirs(&set);
    println!(
        "{} ({}):",
        set.path.display(),
        set.profile
            .as_deref()
            .map_or("no profile".to_owned(), |p| format!("profile {p}"))
    );
    let mut missing = 0;
    for a in &set.agents {
        let found = match a.command.resolve(&dirs, set.settings.workdir.as_deref()) {
            Ok(p) => p.display().to_string(),
            Err(e) => {
                missing += 1;
                format!("MISSING — {e}")
            }
        };
        let pinned = match a.cpus.as_slice() {
            [] => String::new(),
            cpus => format!(" (on CPUs {cpus:?})"),
        };
        println!(
            "  {:<12} {:<10} {}{pinned}\n  {:<12} {:<10} → {found}",
            a.name,
            format!("{:?}", a.policy.restart).to_lowercase(),
            a.command,
            "",
            ""
        );
    }
    Ok(if missing == 0 { 0 } else { 1 })
}

fn up(domain: &Domain, args: &SetArgs, foreground: bool) -> anyhow::Result<u8> {
    let set = load(args)?;
    if let Some(s) = control::is_up(domain) {
        eprintln!(
            "supervisor: the supervisor of domain {domain} is already up (pid {}, config {}); `supervisor down` \
             stops it",
            s.pid, s.config
        );
        return Ok(1);
    }
    warn_missing(&set);
    if foreground {
        Supervisor::new(domain.clone(), set)?.run()?;
        return Ok(0);
    }
    let run_dir = paths::run_dir(domain);
    paths::create_private_dir(&run_dir).with_context(|| format!("create {}", run_dir.display()))?;
    let log_path = paths::supervisor_log(domain);
    let log = paths::create_private_file(&log_path, true)
        .with_context(|| format!("create {}", log_path.display()))?;
    let err = log.try_clone()?;
    let exe = std::env::current_exe().context("find the supervisor's own binary")?;
    let mut cmd = Command::new(exe);
    cmd.arg("--domain")
        .arg(domain.name())
        .args(["up", "--foreground", "--config"])
        .arg(&set.path);
    if let Some(p) = &set.profile {
        cmd.args(["--profile", p]);
    }
    if let Some(file) = &args.record {
        cmd.arg("--record").arg(std::path::absolute(file)?);
    }
    for name in &args.without {
        cmd.args(["--without", name]);
    }
    cmd.stdin(Stdio::null())
        .stdout(log)
        .stderr(err)
        .env("NO_COLOR", "1");
    // SAFETY: setsid is async-signal-safe; it detaches the background supervisor from our terminal session.
    unsafe {
        cmd.pre_exec(|| {
            libc::setsid();
            Ok(())
        });
    }
    let mut child = cmd.spawn().context("start the background supervisor")?;
    let start = Instant::now();
    let timeout = set
        .settings
        .ready_timeout
        .saturating_add(Duration::from_secs(20));
    loop {
        if let Some(code) = child.try_wait()? {
            eprintln!(
                "supervisor: the background supervisor ended at once ({code}); its log {}:",
                log_path.display()
            );
            eprint!("{}", std::fs::read_to_string(&log_path).unwrap_or_default());
            return Ok(1);
        }
        if let Some(s) = control::is_up(domain) {
            if s.phase != "starting" {
                print_status(&s);
                let bad = s.agents.iter().filter(|a| a.state == "failed").count();
                return Ok(if bad == 0 { 0 } else { 1 });
            }
        }
        if start.elapsed() > timeout {
            eprintln!(
                "supervisor: the background supervisor (pid {}) is not ready after {:.0} s; see {}",
                child.id(),
                timeout.as_secs_f64(),
                log_path.display()
            );
            return Ok(1);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn down(domain: &Domain) -> anyhow::Result<u8> {
    match control::send(domain, &Request::Down, Duration::from_secs(120)) {
        Ok(r) => {
            // It answers just before it exits: once `down` returns, nothing of the domain runs.
            if let Some(s) = &r.status {
                wait_gone(s.pid, Duration::from_secs(10));
            }
            println!("{}", r.message);
            for f in &r.left_in_shm {
                println!("  left: /dev/shm/{f}");
            }
            Ok(if r.ok { 0 } else { 1 })
        }
        Err(ClientError::NotUp(_)) => {
            // Nothing to stop; still clear what killed processes may have left.
            let left = supervisor::connection::clean_domain(domain);
            println!("the supervisor of domain {domain} is not up; nothing to stop");
            for f in &left {
                println!("  in use: /dev/shm/{f}");
            }
            Ok(0)
        }
        Err(e) => Err(e.into()),
    }
}

/// Waits until process `pid` has ended (at most `timeout`); a zombie waiting for its parent counts as ended.
fn wait_gone(pid: u32, timeout: Duration) {
    let start = Instant::now();
    let running = || {
        std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
            // The state follows the command name, which is in parentheses and may hold spaces.
            stat.rsplit_once(") ")
                .is_some_and(|(_, rest)| !rest.starts_with('Z') && !rest.starts_with('X'))
        })
    };
    while running() && start.elapsed() < timeout {
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn status(domain: &Domain, json: bool) -> anyhow::Result<u8> {
    match control::send(domain, &Request::Status, Duration::from_secs(5)) {
        Ok(Response {
            status: Some(s), ..
        }) => {
            if json {
                println!("{}", serde_json::to_string(&s)?);
            } else {
                print_status(&s);
            }
            Ok(0)
        }
        Ok(r) => bail!("{}", r.message),
        Err(ClientError::NotUp(d)) => {
            if json {
                println!("{}", serde_json::json!({"domain": d, "up": false}));
            } else {
                eprintln!("the supervisor of domain {d} is not up (start it with `supervisor up`)");
            }
            Ok(3)
        }
        Err(e) => Err(e.into()),
    }
}

fn print_status(s: &Status) {
    println!(
        "supervisor of domain {} — pid {}, {}, up {:.1} s, {}{}",
        s.domain,
        s.pid,
        s.phase,
        s.uptime_s,
        s.config,
        s.profile
            .as_deref()
            .map_or(String::new(), |p| format!(" (profile {p})"))
    );
    println!(
        "{:<14} {:<9} {:>8} {:>9} {:>8} {:<3} LAST EXIT",
        "AGENT", "STATE", "PID", "UPTIME", "RESTARTS", "BB"
    );
    for a in &s.agents {
        let state = match a.next_start_in_s {
            Some(t) => format!("{} {t:.1}s", a.state),
            None => a.state.clone(),
        };
        println!(
            "{:<14} {:<9} {:>8} {:>9} {:>8} {:<3} {}",
            a.name,
            state,
            a.pid.map_or("-".into(), |p| p.to_string()),
            a.uptime_s.map_or("-".into(), |u| format!("{u:.1}s")),
            a.restarts,
            if a.connected { "yes" } else { "no" },
            a.last_exit.as_deref().unwrap_or("-")
        );
    }
    for a in s.agents.iter().filter(|a| a.address.is_some()) {
        println!(
            "{} serves {}",
            a.name,
            a.address.as_deref().unwrap_or_default()
        );
    }
}

fn command(domain: &Domain, request: Request) -> anyhow::Result<u8> {
    let r = control::send(domain, &request, Duration::from_secs(60))?;
    if r.ok {
        println!("{}", r.message);
        Ok(0)
    } else {
        eprintln!("supervisor: {}", r.message);
        Ok(1)
    }
}

fn log_path(domain: &Domain, name: &str) -> anyhow::Result<PathBuf> {
    if name == "supervisor" {
        return Ok(paths::supervisor_log(domain));
    }
    match control::send(domain, &Request::Status, Duration::from_secs(5)) {
        Ok(Response {
            status: Some(s), ..
        }) => match s.agent(name) {
            Some(a) => Ok(PathBuf::from(&a.log)),
            None => bail!(
                "{}",
                supervisor::config::unknown_agent(name, s.agents.iter().map(|a| a.name.as_str()))
            ),
        },
        _ => {
            // Not up: the logs of the last run stay in the default place.
            let p = paths::default_log_dir(domain).join(format!("{name}.log"));
            if p.is_file() {
                Ok(p)
            } else {
                bail!(
                    "no log of {name:?} in {} (the supervisor of domain {domain} is not up)",
                    paths::default_log_dir(domain).display()
                )
            }
        }
    }
}

fn logs(domain: &Domain, name: &str, follow: bool, lines: Option<usize>) -> anyhow::Result<u8> {
    if command_line::split_words(name)
        .map(|w| w.len())
        .unwrap_or(0)
        != 1
    {
        bail!("{name:?} is not an agent name");
    }
    let path = log_path(domain, name)?;
    let mut f = std::fs::File::open(&path).with_context(|| format!("open {}", path.display()))?;
    let mut text = String::new();
    f.read_to_string(&mut text)
        .with_context(|| format!("read {}", path.display()))?;
    let shown = match lines {
        Some(n) => {
            let all: Vec<&str> = text.lines().collect();
            all[all.len().saturating_sub(n)..].join("\n") + if all.is_empty() { "" } else { "\n" }
        }
        None => text,
    };
    let mut out = std::io::stdout();
    out.write_all(shown.as_bytes())?;
    out.flush()?;
    if !follow {
        return Ok(0);
    }
    let mut pos = f.stream_position()?;
    loop {
        std::thread::sleep(Duration::from_millis(200));
        let len = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        if len < pos {
            // Truncated by a new `up`: start over.
            pos = 0;
        }
        if len > pos {
            f = std::fs::File::open(&path)?;
            f.seek(SeekFrom::Start(pos))?;
            let mut buf = Vec::new();
            f.read_to_end(&mut buf)?;
            pos += buf.len() as u64;
            out.write_all(&buf)?;
            out.flush()?;
        }
    }
}
