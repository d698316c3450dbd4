//! One supervised agent: its process, its log file, and the restart policy applied when the process ends.
//! Each agent runs in its own process group (so a stop reaches anything it started) and gets SIGTERM should the
//! supervisor itself die, so a killed supervisor leaves no agent behind.

use std::collections::VecDeque;
use std::io::{Read, Seek, SeekFrom, Write};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use shared::Domain;

use crate::command_line::CommandSpec;
use crate::config::{AgentSpec, RestartPolicy};

/// [`shared::exit::CONFIG_EXIT`] as a process status code.
pub const CONFIG_EXIT: i32 = shared::exit::CONFIG_EXIT as i32;

/// How often a running agent's log is looked at for the address it announces, until it has one.
const ADDRESS_POLL: Duration = Duration::from_millis(100);

/// How much of an agent's log, after its start, is searched for an address it announces.
const ADDRESS_SCAN_BYTES: u64 = 64 * 1024;

/// Where an agent is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Not started yet: waiting for the daemon to serve.
    Waiting,
    /// Its process is running.
    Running,
    /// It died and will be started again at `next_start`.
    Backoff,
    /// Asked to stop; SIGKILL follows at the deadline.
    Stopping,
    /// Stopped on request.
    Stopped,
    /// Ended and its policy says not to restart it.
    Exited,
    /// Restarted too often within its window; left stopped and reported.
    GivenUp,
    /// Could not be started (missing binary, spawn error), or exited saying its configuration is wrong.
    Failed,
}

impl State {
    /// The name shown by `status`.
    pub fn name(self) -> &'static str {
        match self {
            State::Waiting => "waiting",
            State::Running => "running",
            State::Backoff => "backoff",
            State::Stopping => "stopping",
            State::Stopped => "stopped",
            State::Exited => "exited",
            State::GivenUp => "given-up",
            State::Failed => "failed",
        }
    }
}

/// What to do once a stopping agent has exited.
#[derive(Debug, Clone, PartialEq)]
pub enum AfterStop {
    /// Start it again with the same command line.
    Restart,
    /// Start it with this command line.
    Replace(CommandSpec),
    /// Leave it stopped.
    Stay,
}

#[derive(Debug)]
struct Stop {
    deadline: Instant,
    killed: bool,
    then: AfterStop,
}

/// The agents' `PATH`: the project's Python venv first (what a Python agent runs, `python` or a subprocess of
/// its own, is the interpreter with the `whatisthis` package), then the supervisor's.
fn agent_path() -> std::ffi::OsString {
    let venv = crate::paths::python_bin_dir();
    let inherited = std::env::var_os("PATH").unwrap_or_default();
    let dirs = std::iter::once(venv).chain(std::env::split_paths(&inherited));
    std::env::join_paths(dirs).unwrap_or(inherited)
}

/// What the agent's processes need from the supervisor.
#[derive(Debug, Clone)]
pub struct Launch {
    /// Domain, passed as `WHATISTHIS_DOMAIN`.
    pub domain: Domain,
    /// Folders searched for binaries before `PATH`.
    pub bin_dirs: Vec<PathBuf>,
    /// The folder agents run in; `None`: the supervisor's own.
    pub workdir: Option<PathBuf>,
    /// SIGTERM-to-SIGKILL delay.
    pub stop_timeout: Duration,
}

/// One agent and its current process.
#[derive(Debug)]
pub struct Agent {
    /// Its configuration; `command` changes with `swap`.
    pub spec: AgentSpec,
    /// Its log file.
    pub log: PathBuf,
    child: Option<Child>,
    state: State,
    started_at: Option<Instant>,
    restarts: u32,
    starts: u32,
    recent: VecDeque<Instant>,
    quick_failures: u32,
    next_start: Option<Instant>,
    last_exit: Option<String>,
    stop: Option<Stop>,
    address: Option<String>,
    log_start: u64,
    address_checked: Option<Instant>,
}

impl Agent {
    /// A not yet started agent logging to `log`.
    pub fn new(spec: AgentSpec, log: PathBuf) -> Self {
        Self {
            spec,
            log,
            child: None,
            state: State::Waiting,
            started_at: None,
            restarts: 0,
            starts: 0,
            recent: VecDeque::new(),
            quick_failures: 0,
            next_start: None,
            last_exit: None,
            stop: None,
            address: None,
            log_start: 0,
            address_checked: None,
        }
    }

    /// The address its running process serves on, as the process announced it: a line of its output that is
    /// a URL (`http://127.0.0.1:8080/`, the viewer's first line), found by [`Agent::look_for_address`].
    pub fn address(&self) -> Option<&str> {
        self.child.as_ref().and(self.address.as_deref())
    }

    /// Looks in the log written since the process started for the URL it announces (at most every 100 ms,
    /// and only in its first 64 KiB). Returns whether it found one now.
    pub fn look_for_address(&mut self, now: Instant) -> bool {
        if self.child.is_none() || self.address.is_some() {
            return false;
        }
        if self
            .address_checked
            .is_some_and(|t| now.duration_since(t) < ADDRESS_POLL)
        {
            return false;
        }
        self.address_checked = Some(now);
        self.address = announced_address(&self.log, self.log_start);
        self.address.is_some()
    }

    /// Its state.
    pub fn state(&self) -> State {
        self.state
    }

    /// Pid of its running process.
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// How long its current process has run.
    pub fn uptime(&self) -> Option<Duration> {
        self.child
            .as_ref()
            .and(self.started_at.map(|t| t.elapsed()))
    }

    /// Starts after the first.
    pub fn restarts(&self) -> u32 {
        self.restarts
    }

    /// How its last process ended, or why it could not start.
    pub fn last_exit(&self) -> Option<&str> {
        self.last_exit.as_deref()
    }

    /// Time until the next start while in backoff.
    pub fn next_start_in(&self, now: Instant) -> Option<Duration> {
        match self.state {
            State::Backoff => self.next_start.map(|t| t.saturating_duration_since(now)),
            _ => None,
        }
    }

    /// Starts its process now. A failure leaves it `Failed` with the reason; it never panics.
    pub fn start(&mut self, launch: &Launch) {
        self.next_start = None;
        if self.starts > 0 {
            self.restarts += 1;
        }
        self.starts += 1;
        self.address = None;
        self.address_checked = None;
        match self.spawn(launch) {
            Ok(child) => {
                tracing::info!(
                    "{}: started pid {}: {}",
                    self.spec.name,
                    child.id(),
                    self.spec.command
                );
                self.child = Some(child);
                self.started_at = Some(Instant::now());
                self.state = State::Running;
            }
            Err(e) => {
                tracing::error!("{}: cannot start: {e}", self.spec.name);
                self.last_exit = Some(format!("cannot start: {e}"));
                self.state = State::Failed;
            }
        }
    }

    fn spawn(&mut self, launch: &Launch) -> Result<Child, String> {
        let program = self
            .spec
            .command
            .resolve(&launch.bin_dirs, launch.workdir.as_deref())?;
        let args = crate::command_line::expand_patterns(&self.spec.command.args)?;
        let mut log = crate::paths::create_private_file(&self.log, false)
            .map_err(|e| format!("cannot open its log {}: {e}", self.log.display()))?;
        let _ = writeln!(
            log,
            "=== supervisor: starting {} ({}) ===",
            self.spec.command,
            program.display()
        );
        self.log_start = log.metadata().map(|m| m.len()).unwrap_or(0);
        let err = log
            .try_clone()
            .map_err(|e| format!("cannot share its log file: {e}"))?;
        let mut cmd = Command::new(&program);
        // Logs are files: no colour codes, unless the config asks for them.
        cmd.args(&args)
            .env("NO_COLOR", "1")
            .env("PATH", agent_path())
            .envs(&self.spec.env)
            .env(shared::domain::DOMAIN_ENV, launch.domain.name())
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(err)
            .process_group(0);
        if let Some(dir) = &launch.workdir {
            cmd.current_dir(dir);
        }
        let cpus = cpu_set(&self.spec.cpus);
        // SAFETY: prctl and sched_setaffinity are async-signal-safe system calls on the child's own attributes;
        // the CPU set was built before the fork, so nothing here allocates.
        unsafe {
            cmd.pre_exec(move || {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong);
                if let Some(set) = &cpus {
                    if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set) != 0
                    {
                        return Err(std::io::Error::last_os_error());
                    }
                }
                Ok(())
            });
        }
        cmd.spawn().map_err(|e| match self.spec.cpus.as_slice() {
            [] => format!("{}: {e}", program.display()),
            cpus => format!("{} (to run on CPUs {cpus:?}): {e}", program.display()),
        })
    }

    /// Reaps its process if it ended and applies the policy. Returns whether anything changed.
    pub fn reap(&mut self, launch: &Launch, now: Instant) -> bool {
        let Some(child) = self.child.as_mut() else {
            return false;
        };
        let status = match child.try_wait() {
            Ok(Some(s)) => s,
            Ok(None) => return false,
            Err(e) => {
                tracing::warn!("{}: cannot check its process: {e}", self.spec.name);
                return false;
            }
        };
        let pid = child.id();
        self.child = None;
        let uptime = self.started_at.map(|t| now - t).unwrap_or_default();
        let reason = describe(status, &self.log);
        self.last_exit = Some(reason.clone());
        if let Some(stop) = self.stop.take() {
            tracing::info!("{}: pid {pid} stopped ({reason})", self.spec.name);
            self.quick_failures = 0;
            self.recent.clear();
            match stop.then {
                AfterStop::Restart => self.start(launch),
                AfterStop::Replace(c) => {
                    self.spec.command = c;
                    self.start(launch);
                }
                AfterStop::Stay => self.state = State::Stopped,
            }
            return true;
        }
        if status.code() == Some(CONFIG_EXIT) {
            let msg = format!("configuration error: {reason}");
            tracing::error!(
                "{}: pid {pid} ended with a {msg}; not restarted — fix its configuration and run `supervisor \
                 restart {}`",
                self.spec.name,
                self.spec.name
            );
            self.last_exit = Some(msg);
            self.state = State::Failed;
            return true;
        }
        self.after_exit(status.success(), uptime, now, pid, launch);
        true
    }

    fn after_exit(
        &mut self,
        success: bool,
        uptime: Duration,
        now: Instant,
        pid: u32,
        launch: &Launch,
    ) {
        let reason = self.last_exit.clone().unwrap_or_default();
        let policy = self.spec.policy;
        let again = match policy.restart {
            RestartPolicy::Never => false,
            RestartPolicy::OnFailure => !success,
            RestartPolicy::Always => true,
        };
        if !again {
            tracing::info!(
                "{}: pid {pid} ended ({reason}); not restarted",
                self.spec.name
            );
            self.state = State::Exited;
            return;
        }
        while self
            .recent
            .front()
            .is_some_and(|t| now.duration_since(*t) >= policy.window)
        {
            self.recent.pop_front();
        }
        if self.recent.len() as u32 >= policy.max_restarts {
            let msg = format!(
                "{reason}; given up after {} restarts within {:.0} s",
                self.recent.len(),
                policy.window.as_secs_f64()
            );
            tracing::error!(
                "{}: {msg} — fix it and run `supervisor restart {}`",
                self.spec.name,
                self.spec.name
            );
            self.last_exit = Some(msg);
            self.state = State::GivenUp;
            return;
        }
        self.recent.push_back(now);
        let delay = if uptime >= policy.min_uptime {
            self.quick_failures = 0;
            Duration::ZERO
        } else {
            self.quick_failures += 1;
            backoff(
                policy.backoff_initial,
                policy.backoff_max,
                self.quick_failures,
            )
        };
        tracing::warn!(
            "{}: pid {pid} died after {:.2} s ({reason}); restarting in {:.2} s",
            self.spec.name,
            uptime.as_secs_f64(),
            delay.as_secs_f64()
        );
        if delay.is_zero() {
            self.start(launch);
        } else {
            self.state = State::Backoff;
            self.next_start = Some(later(now, delay));
        }
    }

    /// Starts a waiting agent, or one whose backoff is over; SIGKILLs one that did not stop in time. Returns
    /// whether anything changed.
    pub fn tick(&mut self, launch: &Launch, now: Instant) -> bool {
        match self.state {
            State::Backoff if self.next_start.is_some_and(|t| now >= t) => {
                self.start(launch);
                true
            }
            State::Stopping => {
                let pid = self.pid();
                match (&mut self.stop, pid) {
                    (Some(stop), Some(pid)) if !stop.killed && now >= stop.deadline => {
                        tracing::warn!(
                            "{}: pid {pid} did not stop within {:.1} s of SIGTERM; sending SIGKILL",
                            self.spec.name,
                            launch.stop_timeout.as_secs_f64()
                        );
                        signal_group(pid, libc::SIGKILL);
                        stop.killed = true;
                        true
                    }
                    _ => false,
                }
            }
            _ => false,
        }
    }

    /// Asks its process to stop (SIGTERM to its group, SIGKILL after `stop_timeout`) and then does `then`. An
    /// agent with no process does `then` at once.
    pub fn stop(&mut self, then: AfterStop, launch: &Launch) {
        match self.pid() {
            Some(pid) => {
                signal_group(pid, libc::SIGTERM);
                self.state = State::Stopping;
                self.stop = Some(Stop {
                    deadline: later(Instant::now(), launch.stop_timeout),
                    killed: false,
                    then,
                });
            }
            None => {
                self.quick_failures = 0;
                self.recent.clear();
                match then {
                    AfterStop::Restart => self.start(launch),
                    AfterStop::Replace(c) => {
                        self.spec.command = c;
                        self.start(launch);
                    }
                    AfterStop::Stay => {
                        if self.state != State::Failed && self.state != State::GivenUp {
                            self.state = State::Stopped;
                        }
                        self.next_start = None;
                    }
                }
            }
        }
    }

    /// Whether it has no process left.
    pub fn is_down(&self) -> bool {
        self.child.is_none()
    }
}

/// `now + d`, never panicking: the config keeps every duration within a day, but an `Instant` near the end of
/// its range (or a duration from elsewhere) must not bring the supervisor down. Past the end it is a day
/// from now, and failing that now itself, so a deadline comes early rather than never.
pub fn later(now: Instant, d: Duration) -> Instant {
    now.checked_add(d)
        .or_else(|| now.checked_add(Duration::from_secs(86_400)))
        .unwrap_or(now)
}

/// Delay before the `n`-th consecutive quick restart: `initial · 2^(n−1)`, at most `max`.
pub fn backoff(initial: Duration, max: Duration, n: u32) -> Duration {
    let factor = 2f64.powi(n.saturating_sub(1).min(30) as i32);
    Duration::from_secs_f64((initial.as_secs_f64() * factor).min(max.as_secs_f64()))
}

/// The affinity mask of `cpus`, `None` for no pinning.
fn cpu_set(cpus: &[usize]) -> Option<libc::cpu_set_t> {
    if cpus.is_empty() {
        return None;
    }
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET ignores indices past CPU_SETSIZE, and the config
    // only lets through CPUs this process may use.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus {
            libc::CPU_SET(c, &mut set);
        }
        Some(set)
    }
}

fn signal_group(pid: u32, sig: i32) {
    // SAFETY: kill(2) on the process group of a child we started (its pgid is its pid).
    unsafe {
        if libc::kill(-(pid as i32), sig) != 0 {
            libc::kill(pid as i32, sig);
        }
    }
}

/// "exit code 3: <its last log line>", "killed by SIGKILL".
fn describe(status: ExitStatus, log: &Path) -> String {
    let how = match (status.code(), status.signal()) {
        (Some(0), _) => "exited 0".to_owned(),
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => format!("killed by {}", signal_name(s)),
        _ => "ended".to_owned(),
    };
    match (status.success(), last_line(log)) {
        (false, Some(line)) if status.code().is_some() => format!("{how}: {line}"),
        _ => how,
    }
}

/// Name of a signal number.
pub fn signal_name(s: i32) -> String {
    match s {
        libc::SIGKILL => "SIGKILL".into(),
        libc::SIGTERM => "SIGTERM".into(),
        libc::SIGINT => "SIGINT".into(),
        libc::SIGSEGV => "SIGSEGV".into(),
        libc::SIGABRT => "SIGABRT".into(),
        libc::SIGBUS => "SIGBUS".into(),
        libc::SIGHUP => "SIGHUP".into(),
        libc::SIGPIPE => "SIGPIPE".into(),
        libc::SIGILL => "SIGILL".into(),
        libc::SIGFPE => "SIGFPE".into(),
        n => format!("signal {n}"),
    }
}

/// The first line of `log` after byte `from` (within [`ADDRESS_SCAN_BYTES`]) that is a URL and nothing else.
fn announced_address(log: &Path, from: u64) -> Option<String> {
    let mut f = std::fs::File::open(log).ok()?;
    f.seek(SeekFrom::Start(from)).ok()?;
    let mut buf = Vec::new();
    f.take(ADDRESS_SCAN_BYTES).read_to_end(&mut buf).ok()?;
    let text = String::from_utf8_lossy(&buf);
    // Only whole lines: one being written may not be complete yet.
    let whole = text.rsplit_once('\n').map_or("", |(w, _)| w);
    whole
        .lines()
        .map(str::trim)
        .find(|l| {
            (l.starts_with("http://") || l.starts_with("https://"))
                && !l.contains(char::is_whitespace)
        })
        .map(str::to_owned)
}

/// The last non-empty line of a log file (its last 4 KiB), shortened for a status line.
fn last_line(log: &Path) -> Option<String> {
    let mut f = std::fs::File::open(log).ok()?;
    let len = f.metadata().ok()?.len();
    f.seek(SeekFrom::Start(len.saturating_sub(4096))).ok()?;
    let mut buf = Vec::new();
    f.read_to_end(&mut buf).ok()?;
    let text = String::from_utf8_lossy(&buf);
    let line = text
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with("=== supervisor:"))?;
    Some(line.chars().take(200).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_up_to_the_cap() {
        let ms = Duration::from_millis;
        assert_eq!(backoff(ms(100), ms(1000), 1), ms(100));
        assert_eq!(backoff(ms(100), ms(1000), 2), ms(200));
        assert_eq!(backoff(ms(100), ms(1000), 4), ms(800));
        assert_eq!(backoff(ms(100), ms(1000), 5), ms(1000));
        assert_eq!(backoff(ms(100), ms(1000), 500), ms(1000));
    }

    #[test]
    fn exits_are_described() {
        let log = std::env::temp_dir().join(format!("sup-describe-{}.log", std::process::id()));
        std::fs::write(&log, "starting\nerror: no such device\n\n").unwrap();
        let s = ExitStatus::from_raw(3 << 8);
        assert_eq!(describe(s, &log), "exit code 3: error: no such device");
        assert_eq!(describe(ExitStatus::from_raw(9), &log), "killed by SIGKILL");
        assert_eq!(describe(ExitStatus::from_raw(0), &log), "exited 0");
        let _ = std::fs::remove_file(log);
    }
}
