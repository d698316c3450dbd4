//! The orchestrator's children: each in its own process group, told to die with the orchestrator, their CPU time
//! read from `/proc`, and all of them stopped — politely, then by force — when a run ends or is interrupted.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

/// Set by SIGINT/SIGTERM; every wait of the orchestrator checks it.
static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Installs the SIGINT/SIGTERM handler that makes [`interrupted`] true.
pub fn install_interrupt_handler() -> anyhow::Result<()> {
    ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::SeqCst))
        .context("install the Ctrl-C handler")
}

/// Whether the run was interrupted.
pub fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::SeqCst)
}

/// The error a wait returns when the run was interrupted.
#[derive(Debug)]
pub struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("interrupted")
    }
}

impl std::error::Error for Interrupted {}

/// Sleeps until `deadline`, returning early with [`Interrupted`] when the run is interrupted.
pub fn sleep_until(deadline: Instant) -> anyhow::Result<()> {
    loop {
        if interrupted() {
            return Err(Interrupted.into());
        }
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

/// A started child.
pub struct Kid {
    /// What it is ("daemon", "camera 3", …).
    pub name: String,
    /// Its role for the CPU table ("daemon", "publisher", "subscriber").
    pub role: &'static str,
    child: Child,
    log: PathBuf,
}

impl Kid {
    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Whether it is still running.
    pub fn alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// The last lines of its stderr log, for error messages.
    pub fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        let from = lines.len().saturating_sub(8);
        lines[from..].join("\n")
    }
}

/// The children of one measured phase; dropping it stops them all.
pub struct Children {
    kids: Vec<Kid>,
    lines_tx: Sender<Line>,
    lines: Receiver<Line>,
    logs: PathBuf,
}

impl Children {
    /// No children yet; their stderr goes to files in `logs`.
    pub fn new(logs: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(logs)
            .with_context(|| format!("create the log folder {}", logs.display()))?;
        let (lines_tx, lines) = channel();
        Ok(Self {
            kids: Vec::new(),
            lines_tx,
            lines,
            logs: logs.to_owned(),
        })
    }

    /// Starts `program args…` in its own process group, stderr to `<logs>/<file>.log`, stdout read line by line
    /// into [`Children::next_line`]. Returns its index.
    pub fn spawn(
        &mut self,
        name: &str,
        role: &'static str,
        program: &Path,
        args: &[String],
    ) -> anyhow::Result<usize> {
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
    ) -> anyhow::Result<usize> {
        let file: String = name
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
            .collect();
        let log = self.logs.join(format!("{file}.log"));
        let err = File::create(&log).with_context(|| format!("create {}", log.display()))?;
        let mut cmd = Command::new(program);
        cmd.args(args)
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(err))
            .process_group(0);
        // SAFETY: prctl is async-signal-safe; it only asks the kernel to SIGKILL the child when the orchestrator
        // dies, so not even `kill -9` of the orchestrator leaves publishers running.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        let mut child = cmd
            .spawn()
            .with_context(|| format!("start {name} ({})", program.display()))?;
        let index = self.kids.len();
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
        self.kids.push(Kid {
            name: name.to_owned(),
            role,
            child,
            log,
        });
        Ok(index)
    }

    /// The children, in the order started.
    pub fn kids(&mut self) -> &mut [Kid] {
        &mut self.kids
    }

    /// The next stdout line of any child, waiting until `deadline`; `None` when it passes.
    pub fn next_line(&self, deadline: Instant) -> anyhow::Result<Option<Line>> {
        loop {
            if interrupted() {
                return Err(Interrupted.into());
            }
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

    /// Collects one line matching `want` from each of the children `which`, until `deadline`.
    pub fn one_line_each(
        &mut self,
        which: &[usize],
        deadline: Instant,
        what: &str,
        want: impl Fn(&str) -> bool,
    ) -> anyhow::Result<Vec<String>> {
        let mut got: Vec<Option<String>> = vec![None; which.len()];
        while got.iter().any(Option::is_none) {
            match self.next_line(deadline)? {
                Some(line) => {
                    if let Some(pos) = which.iter().position(|&w| w == line.child) {
                        if want(&line.text) && got[pos].is_none() {
                            got[pos] = Some(line.text);
                        }
                    }
                }
                None => {
                    let pos = got.iter().position(Option::is_none).unwrap_or(0);
                    let kid = &mut self.kids[which[pos]];
                    let state = if kid.alive() {
                        "is still running"
                    } else {
                        "has exited"
                    };
                    bail!(
                        "{} did not report {what} in time ({} {state}); its log {}:\n{}",
                        kid.name,
                        kid.name,
                        kid.log.display(),
                        kid.log_tail()
                    );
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
    ) -> anyhow::Result<()> {
        loop {
            if interrupted() {
                return Err(Interrupted.into());
            }
            let kid = &mut self.kids[which];
            if std::fs::read_to_string(&kid.log).is_ok_and(|t| t.contains(needle)) {
                return Ok(());
            }
            if !kid.alive() || Instant::now() >= deadline {
                let state = if kid.alive() {
                    "is still running"
                } else {
                    "has exited"
                };
                bail!(
                    "{} did not start in time ({} {state}); its log {}:\n{}",
                    kid.name,
                    kid.name,
                    kid.log.display(),
                    kid.log_tail()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Fails when a child has exited, naming it and showing its log.
    pub fn check_alive(&mut self) -> anyhow::Result<()> {
        for kid in &mut self.kids {
            if !kid.alive() {
                bail!(
                    "{} (pid {}) exited during the run; its log {}:\n{}",
                    kid.name,
                    kid.pid(),
                    kid.log.display(),
                    kid.log_tail()
                );
            }
        }
        Ok(())
    }

    /// CPU seconds (user + system) each child has used so far, in order; NaN for one that is gone.
    pub fn cpu_seconds(&self) -> Vec<f64> {
        self.kids.iter().map(|k| cpu_seconds(k.pid())).collect()
    }

    /// Stops every child: SIGTERM to each process group, then SIGKILL to what is left after `grace`.
    pub fn stop_all(&mut self, grace: Duration) {
        for kid in &mut self.kids {
            if kid.alive() {
                signal_group(kid.pid(), libc::SIGTERM);
            }
        }
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline && self.kids.iter_mut().any(Kid::alive) {
            std::thread::sleep(Duration::from_millis(10));
        }
        for kid in &mut self.kids {
            if kid.alive() {
                tracing::warn!("{} did not stop on SIGTERM; killing it", kid.name);
                signal_group(kid.pid(), libc::SIGKILL);
            }
            let _ = kid.child.wait();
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
