//! The supervisor process: starts the daemon, waits until it serves, starts the other agents, restarts what
//! dies by policy, answers control requests, and on `down` (or SIGTERM/SIGINT) stops the agents — daemon last —
//! and removes what iceoryx2 left of the domain.
//!
//! One thread does everything, in a loop that sleeps in `poll(2)` on the control socket for at most
//! [`TICK`]: agents are reaped, restarted and killed from that loop, so there is no lock and no race between a
//! crash and a control request.

use std::io::Write;
use std::os::fd::AsRawFd;
use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use blackboard::signals;
use shared::Domain;

use crate::command_line::CommandSpec;
use crate::config::{unknown_agent, ProcessSet};
use crate::connection;
use crate::control::{AgentStatus, Request, Response, Status};
use crate::paths;
use crate::supervised::{later, AfterStop, Agent, Launch, State};

/// Longest sleep of the loop: bounds how late a death is noticed and a backoff ends.
pub const TICK: Duration = Duration::from_millis(10);

/// How often the daemon is checked while the others wait for it.
const DAEMON_POLL: Duration = Duration::from_millis(20);

/// How long a control client has, from connecting, to send its whole request line.
pub const REQUEST_DEADLINE: Duration = Duration::from_secs(2);

/// The longest request line taken (a `swap` command line is far shorter).
pub const MAX_REQUEST_BYTES: usize = 64 * 1024;

/// Control connections read at once; more are refused until some are answered or time out.
pub const MAX_CONNECTIONS: usize = 32;

/// How long writing an answer may take before the client is given up.
const REPLY_TIMEOUT: Duration = Duration::from_secs(1);

/// Why the supervisor cannot run.
#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    /// Another supervisor answers on the domain's socket.
    #[error("the supervisor of domain {domain} is already up (pid {pid}); `supervisor status` shows it, `supervisor down` stops it")]
    AlreadyUp {
        /// The domain.
        domain: String,
        /// The running supervisor's pid.
        pid: u32,
    },
    /// A file or socket operation failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// Why it failed.
        source: std::io::Error,
    },
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> SupervisorError {
    let what = what.into();
    move |source| SupervisorError::Io { what, source }
}

/// A control connection whose request line has not fully arrived. It is read a piece at a time from the loop,
/// so a client that sends slowly, or endlessly, never holds up a restart.
struct Incoming {
    stream: UnixStream,
    line: Vec<u8>,
    deadline: Instant,
}

/// What reading an incoming connection came to.
enum Arrived {
    /// Nothing complete yet.
    More,
    /// A whole request line (or what came before the client closed its side).
    Line(String),
    /// Closed with nothing sent, or broken.
    Gone,
    /// Over the size cap.
    TooLong,
}

impl Incoming {
    /// Reads what has arrived, without blocking.
    fn read(&mut self) -> Arrived {
        let mut buf = [0u8; 4096];
        loop {
            match std::io::Read::read(&mut self.stream, &mut buf) {
                Ok(0) if self.line.is_empty() => return Arrived::Gone,
                Ok(0) => return Arrived::Line(String::from_utf8_lossy(&self.line).into_owned()),
                Ok(n) => {
                    if let Some(end) = buf[..n].iter().position(|&b| b == b'\n') {
                        self.line.extend_from_slice(&buf[..end]);
                        return if self.line.len() > MAX_REQUEST_BYTES {
                            Arrived::TooLong
                        } else {
                            Arrived::Line(String::from_utf8_lossy(&self.line).into_owned())
                        };
                    }
                    self.line.extend_from_slice(&buf[..n]);
                    if self.line.len() > MAX_REQUEST_BYTES {
                        return Arrived::TooLong;
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Arrived::More,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(_) => return Arrived::Gone,
            }
        }
    }
}

/// A request whose answer waits until an agent has been started again.
struct Pending {
    stream: UnixStream,
    agent: usize,
    old_pid: Option<u32>,
    deadline: Instant,
    verb: &'static str,
}

/// A running supervisor of one domain.
pub struct Supervisor {
    domain: Domain,
    set: ProcessSet,
    launch: Launch,
    agents: Vec<Agent>,
    listener: UnixListener,
    pending: Vec<Pending>,
    incoming: Vec<Incoming>,
    down_requests: Vec<UnixStream>,
    started: Instant,
    waiting_since: Option<Instant>,
    last_daemon_check: Instant,
    dirty: bool,
    // Held while this supervisor lives: two `up`s racing for one domain cannot both win.
    _lock: std::fs::File,
}

impl Supervisor {
    /// Takes the domain's control socket (refusing when another supervisor answers on it), creates the log
    /// folder and removes what dead processes left in the domain. Starts nothing yet.
    pub fn new(domain: Domain, set: ProcessSet) -> Result<Self, SupervisorError> {
        let run = paths::run_dir(&domain);
        paths::create_private_dir(&run).map_err(io(format!("create {}", run.display())))?;
        let lock = take_lock(&domain)?;
        if let Some(s) = crate::control::is_up(&domain) {
            return Err(SupervisorError::AlreadyUp {
                domain: domain.name().to_owned(),
                pid: s.pid,
            });
        }
        let sock = paths::socket(&domain);
        // Nobody answers on it: a killed supervisor's leftover.
        let _ = std::fs::remove_file(&sock);
        let listener =
            UnixListener::bind(&sock).map_err(io(format!("listen on {}", sock.display())))?;
        // Anyone who can connect can stop the domain: the owner only.
        std::fs::set_permissions(&sock, std::fs::Permissions::from_mode(0o600))
            .map_err(io(format!("make {} owner-only", sock.display())))?;
        listener
            .set_nonblocking(true)
            .map_err(io("make the control socket non-blocking"))?;
        let log_dir = set
            .settings
            .log_dir
            .clone()
            .unwrap_or_else(|| paths::default_log_dir(&domain));
        // A folder the config names may be shared on purpose, so only one made here is owner-only; the
        // logs in it are owner-only either way.
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o700)
            .create(&log_dir)
            .map_err(io(format!("create the log folder {}", log_dir.display())))?;
        let mut agents = Vec::new();
        for spec in &set.agents {
            let log = log_dir.join(format!("{}.log", spec.name));
            // Each `up` starts fresh logs; restarts within a run append.
            paths::create_private_file(&log, true)
                .map_err(io(format!("create the log {}", log.display())))?;
            agents.push(Agent::new(spec.clone(), log));
        }
        let launch = Launch {
            domain: domain.clone(),
            bin_dirs: bin_dirs(&set),
            workdir: set.settings.workdir.clone(),
            stop_timeout: set.settings.stop_timeout,
        };
        let left = connection::clean_domain(&domain);
        if !left.is_empty() {
            tracing::info!(
                "domain {domain} is in use already ({} shared-memory files)",
                left.len()
            );
        }
        Ok(Self {
            domain,
            set,
            launch,
            agents,
            listener,
            pending: Vec::new(),
            incoming: Vec::new(),
            down_requests: Vec::new(),
            started: Instant::now(),
            waiting_since: None,
            last_daemon_check: Instant::now(),
            dirty: true,
            _lock: lock,
        })
    }

    /// Runs until `down` or SIGTERM/SIGINT, then stops everything.
    pub fn run(mut self) -> Result<(), SupervisorError> {
        // SIGTERM and SIGINT stop everything, as `down` does; a closed terminal does not.
        signals::handle_termination();
        signals::ignore_hangup();
        self.start_all();
        while !signals::termination_requested() && self.down_requests.is_empty() {
            let now = Instant::now();
            for a in &mut self.agents {
                self.dirty |= a.reap(&self.launch, now);
                self.dirty |= a.tick(&self.launch, now);
                self.dirty |= a.look_for_address(now);
            }
            self.check_daemon_ready(now);
            self.answer_pending(now);
            if self.dirty {
                self.write_state();
                self.dirty = false;
            }
            self.serve_control();
        }
        let left = self.shutdown();
        let status = self.status();
        for mut s in std::mem::take(&mut self.down_requests) {
            let r = Response {
                ok: left.is_empty(),
                message: if left.is_empty() {
                    format!("stopped every agent of domain {}", self.domain)
                } else {
                    format!(
                        "stopped every agent of domain {}, but {} file(s) are left in /dev/shm",
                        self.domain,
                        left.len()
                    )
                },
                status: Some(status.clone()),
                left_in_shm: left.clone(),
            };
            reply(&mut s, &r);
        }
        let _ = std::fs::remove_file(paths::socket(&self.domain));
        Ok(())
    }

    /// The daemon first; the others once it serves (see `check_daemon_ready`).
    fn start_all(&mut self) {
        let mut has_daemon = false;
        for a in self.agents.iter_mut().filter(|a| a.spec.daemon) {
            a.start(&self.launch);
            has_daemon |= a.state() == State::Running;
        }
        if has_daemon {
            self.waiting_since = Some(Instant::now());
        } else {
            if self.agents.iter().any(|a| a.spec.daemon) {
                tracing::error!("the daemon could not be started; starting the agents anyway (they wait for it)");
            }
            self.start_waiting();
        }
    }

    fn start_waiting(&mut self) {
        self.waiting_since = None;
        for a in self
            .agents
            .iter_mut()
            .filter(|a| a.state() == State::Waiting)
        {
            a.start(&self.launch);
        }
        self.dirty = true;
    }

    fn check_daemon_ready(&mut self, now: Instant) {
        let Some(since) = self.waiting_since else {
            return;
        };
        if now.duration_since(self.last_daemon_check) < DAEMON_POLL {
            return;
        }
        self.last_daemon_check = now;
        let daemon = self.agents.iter().find(|a| a.spec.daemon);
        let ready = daemon
            .and_then(Agent::pid)
            .is_some_and(|pid| connection::is_connected(&self.domain, pid));
        let dead = daemon.is_some_and(|a| matches!(a.state(), State::Failed | State::GivenUp));
        if ready {
            tracing::info!(
                "the daemon serves after {:.2} s; starting the agents",
                now.duration_since(since).as_secs_f64()
            );
            self.start_waiting();
        } else if dead || now.duration_since(since) >= self.set.settings.ready_timeout {
            tracing::error!(
                "the daemon did not serve within {:.1} s; starting the agents anyway (they wait for it) — see \
                 `supervisor logs blackboardd`",
                now.duration_since(since).as_secs_f64()
            );
            self.start_waiting();
        }
    }

    /// Sleeps until a control connection has something to read (at most [`TICK`]), then takes new connections
    /// and reads each open one as far as it has arrived. A request is handled once its line is whole; one that
    /// is too long or not whole by its deadline is answered with an error and closed.
    fn serve_control(&mut self) {
        let mut fds: Vec<libc::pollfd> = std::iter::once(self.listener.as_raw_fd())
            .chain(self.incoming.iter().map(|c| c.stream.as_raw_fd()))
            .map(|fd| libc::pollfd {
                fd,
                events: libc::POLLIN,
                revents: 0,
            })
            .collect();
        // SAFETY: `fds` holds valid pollfds for descriptors we own, and its length is passed with it.
        let n = unsafe {
            libc::poll(
                fds.as_mut_ptr(),
                fds.len() as libc::nfds_t,
                TICK.as_millis() as i32,
            )
        };
        if n > 0 && fds[0].revents != 0 {
            self.accept_control();
        }
        let now = Instant::now();
        for mut c in std::mem::take(&mut self.incoming) {
            match c.read() {
                Arrived::More if now < c.deadline => self.incoming.push(c),
                Arrived::More => reply(
                    &mut c.stream,
                    &Response::error(format!(
                        "no complete request line within {:.0} s",
                        REQUEST_DEADLINE.as_secs_f64()
                    )),
                ),
                Arrived::Gone => {}
                Arrived::TooLong => reply(
                    &mut c.stream,
                    &Response::error(format!(
                        "request longer than {MAX_REQUEST_BYTES} bytes; a request is one short JSON line"
                    )),
                ),
                Arrived::Line(line) => self.handle(c.stream, &line),
            }
        }
    }

    fn accept_control(&mut self) {
        while let Ok((mut stream, _)) = self.listener.accept() {
            if self.incoming.len() >= MAX_CONNECTIONS {
                let _ = stream.set_nonblocking(true);
                reply(
                    &mut stream,
                    &Response::error("too many control connections at once; try again"),
                );
                continue;
            }
            if stream.set_nonblocking(true).is_err() {
                continue;
            }
            self.incoming.push(Incoming {
                stream,
                line: Vec::new(),
                deadline: later(Instant::now(), REQUEST_DEADLINE),
            });
        }
    }

    fn handle(&mut self, mut stream: UnixStream, line: &str) {
        // Answers are written blocking but bounded: a client that does not read cannot stall the loop.
        let _ = stream.set_nonblocking(false);
        let _ = stream.set_write_timeout(Some(REPLY_TIMEOUT));
        let request: Request = match serde_json::from_str(line) {
            Ok(r) => r,
            Err(e) => {
                let shown: String = line.trim().chars().take(200).collect();
                reply(
                    &mut stream,
                    &Response::error(format!("bad request ({e}): {shown}")),
                );
                return;
            }
        };
        tracing::debug!("control request {request:?}");
        match request {
            Request::Status => {
                let r = Response {
                    ok: true,
                    message: String::new(),
                    status: Some(self.status()),
                    left_in_shm: Vec::new(),
                };
                reply(&mut stream, &r);
            }
            Request::Down => {
                tracing::info!("down requested");
                self.down_requests.push(stream);
            }
            Request::Restart { name } => self.restart_or_swap(stream, &name, None),
            Request::Swap { name, spec } => match CommandSpec::parse(&spec) {
                Ok(c) => match c.resolve(&self.launch.bin_dirs, self.launch.workdir.as_deref()) {
                    Ok(_) => self.restart_or_swap(stream, &name, Some(c)),
                    Err(e) => reply(
                        &mut stream,
                        &Response::error(format!("swap {name}: {e}; {name} is left as it is")),
                    ),
                },
                Err(e) => reply(&mut stream, &Response::error(format!("swap {name}: {e}"))),
            },
        }
    }

    fn restart_or_swap(&mut self, mut stream: UnixStream, name: &str, with: Option<CommandSpec>) {
        let Some(i) = self.agents.iter().position(|a| a.spec.name == name) else {
            let known = self.agents.iter().map(|a| a.spec.name.as_str());
            reply(&mut stream, &Response::error(unknown_agent(name, known)));
            return;
        };
        if self.waiting_since.is_some() && !self.agents[i].spec.daemon {
            reply(
                &mut stream,
                &Response::error(format!(
                    "{name} has not been started yet: the supervisor is waiting for the daemon"
                )),
            );
            return;
        }
        let (verb, then) = match with {
            Some(c) => {
                tracing::info!("swap {name}: {} → {c}", self.agents[i].spec.command);
                ("swapped", AfterStop::Replace(c))
            }
            None => {
                tracing::info!("restart {name}");
                ("restarted", AfterStop::Restart)
            }
        };
        let old_pid = self.agents[i].pid();
        self.agents[i].stop(then, &self.launch);
        self.dirty = true;
        self.pending.push(Pending {
            stream,
            agent: i,
            old_pid,
            deadline: later(
                Instant::now(),
                self.launch
                    .stop_timeout
                    .saturating_add(Duration::from_secs(5)),
            ),
            verb,
        });
    }

    fn answer_pending(&mut self, now: Instant) {
        if self.pending.is_empty() {
            return;
        }
        let mut still = Vec::new();
        for mut p in std::mem::take(&mut self.pending) {
            let a = &self.agents[p.agent];
            let name = &a.spec.name;
            let r = match a.state() {
                State::Running if a.pid() != p.old_pid => Some(Response {
                    ok: true,
                    message: format!(
                        "{name} {}: pid {} runs {}",
                        p.verb,
                        a.pid().unwrap_or_default(),
                        a.spec.command
                    ),
                    status: None,
                    left_in_shm: Vec::new(),
                }),
                State::Failed | State::GivenUp | State::Exited => Some(Response::error(format!(
                    "{name} did not start: {}",
                    a.last_exit().unwrap_or("unknown reason")
                ))),
                _ if now >= p.deadline => Some(Response::error(format!(
                    "{name} is still {} after {:.0} s",
                    a.state().name(),
                    (self
                        .launch
                        .stop_timeout
                        .saturating_add(Duration::from_secs(5)))
                    .as_secs_f64()
                ))),
                _ => None,
            };
            match r {
                Some(mut r) => {
                    r.status = Some(self.status());
                    reply(&mut p.stream, &r);
                }
                None => still.push(p),
            }
        }
        self.pending = still;
    }

    /// Every agent's state now.
    pub fn status(&self) -> Status {
        let now = Instant::now();
        let connected = connection::connected_pids(&self.domain);
        let phase = if signals::termination_requested() || !self.down_requests.is_empty() {
            "stopping"
        } else if self.waiting_since.is_some() {
            "starting"
        } else {
            "running"
        };
        Status {
            pid: std::process::id(),
            domain: self.domain.name().to_owned(),
            config: self.set.path.display().to_string(),
            profile: self.set.profile.clone(),
            phase: phase.to_owned(),
            uptime_s: self.started.elapsed().as_secs_f64(),
            agents: self
                .agents
                .iter()
                .map(|a| AgentStatus {
                    name: a.spec.name.clone(),
                    state: a.state().name().to_owned(),
                    pid: a.pid(),
                    uptime_s: a.uptime().map(|d| d.as_secs_f64()),
                    restarts: a.restarts(),
                    last_exit: a.last_exit().map(str::to_owned),
                    next_start_in_s: a.next_start_in(now).map(|d| d.as_secs_f64()),
                    connected: a.pid().is_some_and(|p| connected.contains(&p)),
                    daemon: a.spec.daemon,
                    command: a.spec.command.to_string(),
                    log: a.log.display().to_string(),
                    address: a.address().map(str::to_owned),
                })
                .collect(),
        }
    }

    fn write_state(&self) {
        let path = paths::state_file(&self.domain);
        let tmp = path.with_extension("json.tmp");
        let Ok(text) = serde_json::to_string_pretty(&self.status()) else {
            return;
        };
        let written =
            paths::create_private_file(&tmp, true).and_then(|mut f| f.write_all(text.as_bytes()));
        if written.is_ok() {
            let _ = std::fs::rename(&tmp, &path);
        }
    }

    /// Stops the agents (SIGTERM, SIGKILL after the timeout), the daemon last, then cleans the domain. Returns
    /// the files of the domain left in /dev/shm.
    fn shutdown(&mut self) -> Vec<String> {
        tracing::info!("stopping every agent of domain {}", self.domain);
        for p in std::mem::take(&mut self.pending) {
            let mut s = p.stream;
            reply(&mut s, &Response::error("the supervisor is going down"));
        }
        for daemons in [false, true] {
            for a in self.agents.iter_mut().filter(|a| a.spec.daemon == daemons) {
                a.stop(AfterStop::Stay, &self.launch);
            }
            self.wait_stopped(daemons);
        }
        self.write_state();
        let left = connection::clean_domain(&self.domain);
        if left.is_empty() {
            tracing::info!("domain {} is clean", self.domain);
        } else {
            tracing::warn!("left in /dev/shm after the stop: {left:?}");
        }
        left
    }

    fn wait_stopped(&mut self, daemons: bool) {
        loop {
            let now = Instant::now();
            let mut all_down = true;
            for a in self.agents.iter_mut().filter(|a| a.spec.daemon == daemons) {
                a.reap(&self.launch, now);
                a.tick(&self.launch, now);
                all_down &= a.is_down();
            }
            if all_down {
                return;
            }
            std::thread::sleep(TICK);
        }
    }
}

/// Takes `supervisor.lock` in the run folder (an flock, released by the kernel when the process ends, however it
/// ends) and writes our pid into it.
fn take_lock(domain: &Domain) -> Result<std::fs::File, SupervisorError> {
    let path = paths::run_dir(domain).join("supervisor.lock");
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(&path)
        .map_err(io(format!("open {}", path.display())))?;
    // SAFETY: flock(2) on a file descriptor we own.
    if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let pid = std::fs::read_to_string(&path)
            .ok()
            .and_then(|s| s.trim().parse().ok())
            .unwrap_or(0);
        return Err(SupervisorError::AlreadyUp {
            domain: domain.name().to_owned(),
            pid,
        });
    }
    let _ = f.set_len(0);
    let _ = write!(f, "{}", std::process::id());
    Ok(f)
}

/// Folders searched for agent binaries before `PATH`: the config's `bin_dirs`, the folder of the supervisor's
/// own binary (where cargo puts every binary of the workspace), then the project's Python venv (so `python` is
/// the interpreter with the `whatisthis` package, as it is on the agents' `PATH`).
pub fn bin_dirs(set: &ProcessSet) -> Vec<PathBuf> {
    let mut dirs = set.settings.bin_dirs.clone();
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(PathBuf::from))
    {
        dirs.push(dir);
    }
    dirs.push(paths::python_bin_dir());
    dirs
}

fn reply(stream: &mut UnixStream, r: &Response) {
    if let Ok(mut line) = serde_json::to_string(r) {
        line.push('\n');
        let _ = stream.write_all(line.as_bytes());
    }
}
