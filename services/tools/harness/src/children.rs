//! A set of children for a tool that runs for a while (stress): each in its own process group and told to die
//! with its parent, its stderr in a log file, its stdout read line by line, its CPU time read from `/proc`, and
//! all of them stopped — politely, then by force — when the set is dropped.
//!
//! Every wait here ends early with [`ChildError::Interrupted`] once the process is asked to stop (SIGINT,
//! SIGTERM: [`blackboard::signals::termination_requested`]), so a tool interrupted in any wait still stops its
//! children and cleans up.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

use crate::Proc;

/// Why a child cannot be started or did not do what was awaited.
#[derive(Debug, thiserror::Error)]
pub enum ChildError {
    /// A log folder or file cannot be created.
    #[error("create {path}: {source}")]
    Log {
        /// The folder or file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The program cannot be started.
    #[error("start {name} ({program}): {source}")]
    Start {
        /// What the child is.
        name: String,
        /// Its program.
        program: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A child did not do what was awaited before the deadline (or exited first).
    #[error("{name} did not {what} in time ({name} {state}); its log {}:\n{tail}", log.display())]
    Late {
        /// What the child is.
        name: String,
        /// What it should have done ("start", "report that it listens").
        what: String,
        /// "is still running" or "has exited".
        state: &'static str,
        /// Its log file.
        log: PathBuf,
        /// The last lines of its log.
        tail: String,
    },
    /// A child exited while it should have been running.
    #[error("{name} (pid {pid}) exited during the run; its log {}:\n{tail}", log.display())]
    Exited {
        /// What the child is.
        name: String,
        /// Its process id.
        pid: u32,
        /// Its log file.
        log: PathBuf,
        /// The last lines of its log.
        tail: String,
    },
    /// The process was asked to stop (SIGINT, SIGTERM) while waiting.
    #[error("interrupted")]
    Interrupted,
}

fn check_interrupted() -> Result<(), ChildError> {
    if blackboard::signals::termination_requested() {
        return Err(ChildError::Interrupted);
    }
    Ok(())
}

/// Sleeps until `deadline`, returning early with [`ChildError::Interrupted`] when the process is asked to stop.
pub fn sleep_until(deadline: Instant) -> Result<(), ChildError> {
    loop {
        check_interrupted()?;
        let now = Instant::now();
        if now >= deadline {
            return Ok(());
        }
        std::thread::sleep((deadline - now).min(Duration::from_millis(20)));
    }
}

/// One line a child printed on stdout.
pub struct Line {
    /// Index of the child in its [`Children`].
    pub child: usize,
    /// The line, without its end.
    pub text: String,
}

/// A child of a [`Children`] set, its stderr going to a log file.
pub struct LoggedChild {
    /// What it is ("daemon", "camera 3", …).
    pub name: String,
    /// Its role, for grouping ("daemon", "publisher", "subscriber").
    pub role: &'static str,
    process: Proc,
    log: PathBuf,
}

impl LoggedChild {
    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.process.pid()
    }

    /// Whether it is still running.
    pub fn alive(&mut self) -> bool {
        self.process.alive()
    }

    /// The last lines of its stderr log, for error messages.
    pub fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        let from = lines.len().saturating_sub(8);
        lines[from..].join("\n")
    }

    fn late(&mut self, what: &str) -> ChildError {
        ChildError::Late {
            name: self.name.clone(),
            what: what.to_owned(),
            state: if self.alive() {
                "is still running"
            } else {
                "has exited"
            },
            log: self.log.clone(),
            tail: self.log_tail(),
        }
    }
}

/// The children of one phase of a run; dropping it stops them all.
pub struct Children {
    children: Vec<LoggedChild>,
    lines_tx: Sender<Line>,
    lines: Receiver<Line>,
    logs: PathBuf,
}

impl Children {
    /// No children yet; their stderr goes to files in `logs`.
    pub fn new(logs: &Path) -> Result<Self, ChildError> {
        std::fs::create_dir_all(logs).map_err(|source| ChildError::Log {
            path: logs.to_owned(),
            source,
        })?;
        let (lines_tx, lines) = channel();
        Ok(Self {
            children: Vec::new(),
            lines_tx,
            lines,
            logs: logs.to_owned(),
        })
    }

    /// Starts `program args…` in its own process group, stderr to `<logs>/<name>.log`, stdout read line by line
    /// into [`Children::next_line`]. Returns its index.
    pub fn spawn(
        &mut self,
        name: &str,
        role: &'static str,
        program: &Path,
        args: &[String],
    ) -> Result<usize, ChildError> {
        self.spawn_with_env(name, role, program, args, &[])
    }

    /// [`Children::spawn`] with extra environment variables.
    pub fn spawn_with_env(
        &mut self,
        name: &str,
        role: &'static str,
        program: &Path,
        args: &[String],
        env: &[(&str, &str)],
    ) -> Result<usize, ChildError> {
        let file: String = name
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
            .collect();
        let log = self.logs.join(format!("{file}.log"));
        let err = File::create(&log).map_err(|source| ChildError::Log {
            path: log.clone(),
            source,
        })?;
        let mut command = Command::new(program);
        command
            .args(args)
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(err))
            .process_group(0);
        // SAFETY: prctl is async-signal-safe; it only asks the kernel to SIGKILL the child when its parent dies,
        // so not even `kill -9` of the parent leaves children running.
        unsafe {
            command.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        let mut child = command.spawn().map_err(|source| ChildError::Start {
            name: name.to_owned(),
            program: program.to_owned(),
            source,
        })?;
        let index = self.children.len();
        if let Some(out) = child.stdout.take() {
            let tx = self.lines_tx.clone();
            std::thread::spawn(move || {
                for text in BufReader::new(out).lines().map_while(Result::ok) {
                    if tx.send(Line { child: index, text }).is_err() {
                        break;
                    }
                }
            });
        }
        self.children.push(LoggedChild {
            name: name.to_owned(),
            role,
            process: Proc {
                name: name.to_owned(),
                child,
                stdout: None,
            },
            log,
        });
        Ok(index)
    }

    /// The children, in the order started.
    pub fn children(&self) -> &[LoggedChild] {
        &self.children
    }

    /// The next stdout line of any child, waiting until `deadline`; `None` when it passes.
    pub fn next_line(&self, deadline: Instant) -> Result<Option<Line>, ChildError> {
        loop {
            check_interrupted()?;
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            match self.lines.recv_timeout(left.min(Duration::from_millis(20))) {
                Ok(line) => return Ok(Some(line)),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return Ok(None),
            }
        }
    }

    /// Collects one line matching `want` from each of the children `which`, until `deadline`; `what` names the
    /// line for the error ("that it listens").
    pub fn one_line_each(
        &mut self,
        which: &[usize],
        deadline: Instant,
        what: &str,
        want: impl Fn(&str) -> bool,
    ) -> Result<Vec<String>, ChildError> {
        let mut got: Vec<Option<String>> = vec![None; which.len()];
        while got.iter().any(Option::is_none) {
            let Some(line) = self.next_line(deadline)? else {
                let pos = got.iter().position(Option::is_none).unwrap_or(0);
                return Err(self.children[which[pos]].late(&format!("report {what}")));
            };
            if let Some(pos) = which.iter().position(|&w| w == line.child) {
                if want(&line.text) && got[pos].is_none() {
                    got[pos] = Some(line.text);
                }
            }
        }
        Ok(got.into_iter().flatten().collect())
    }

    /// Waits until the stderr log of child `which` holds `needle`, failing when it exits first or `deadline`
    /// passes.
    pub fn wait_for_log(
        &mut self,
        which: usize,
        needle: &str,
        deadline: Instant,
    ) -> Result<(), ChildError> {
        loop {
            check_interrupted()?;
            let child = &mut self.children[which];
            if crate::log_holds(&child.log, needle) {
                return Ok(());
            }
            if !child.alive() || Instant::now() >= deadline {
                return Err(child.late("start"));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Fails when a child has exited, naming it and showing its log.
    pub fn check_alive(&mut self) -> Result<(), ChildError> {
        for c in &mut self.children {
            if !c.alive() {
                return Err(ChildError::Exited {
                    name: c.name.clone(),
                    pid: c.pid(),
                    log: c.log.clone(),
                    tail: c.log_tail(),
                });
            }
        }
        Ok(())
    }

    /// CPU seconds (user + system) each child has used so far, in order; NaN for one that is gone.
    pub fn cpu_seconds(&self) -> Vec<f64> {
        self.children.iter().map(|c| cpu_seconds(c.pid())).collect()
    }

    /// Stops every child: SIGTERM to each process group, then SIGKILL to what is left after `grace`.
    pub fn stop_all(&mut self, grace: Duration) {
        for child in &mut self.children {
            if child.alive() {
                signal_group(child.pid(), libc::SIGTERM);
            }
        }
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline && self.children.iter_mut().any(LoggedChild::alive) {
            std::thread::sleep(Duration::from_millis(10));
        }
        for child in &mut self.children {
            if child.alive() {
                tracing::warn!("{} did not stop on SIGTERM; killing it", child.name);
                signal_group(child.pid(), libc::SIGKILL);
            }
            let _ = child.process.child.wait();
        }
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.stop_all(Duration::from_secs(3));
    }
}

fn signal_group(pid: u32, signal: i32) {
    // SAFETY: kill(2) on the process group our own child leads (it was started with process_group(0)).
    unsafe {
        libc::kill(-(pid as i32), signal);
    }
}

/// CPU seconds (utime + stime) process `pid` has used, from `/proc/PID/stat`; NaN if it cannot be read.
pub fn cpu_seconds(pid: u32) -> f64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return f64::NAN;
    };
    // The command name (field 2) may hold spaces; fields after it are plain numbers.
    let Some(rest) = stat.rfind(')').map(|i| &stat[i + 1..]) else {
        return f64::NAN;
    };
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the line, 12 and 13 after the name.
    let ticks = |i: usize| fields.get(i).and_then(|v| v.parse::<u64>().ok());
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    match (ticks(11), ticks(12)) {
        (Some(u), Some(s)) => (u + s) as f64 / hz,
        _ => f64::NAN,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_its_own_cpu_time() {
        let t = cpu_seconds(std::process::id());
        assert!(t.is_finite() && t >= 0.0, "{t}");
    }
}
