//! The control protocol between the `supervisor` commands and a running supervisor: one JSON request line on
//! the domain's Unix socket (`/tmp/whatisthis-<uid>/<domain>/supervisor/control.sock`), one JSON response line back.
//! A socket file nobody answers on is what a killed supervisor leaves; it counts as "not up".

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use shared::Domain;

use crate::paths;

/// A command for the running supervisor.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(tag = "cmd", rename_all = "kebab-case")]
pub enum Request {
    /// Every agent's state.
    Status,
    /// Stop the agent and start it again with the same command line.
    Restart {
        /// Agent name.
        name: String,
    },
    /// Stop the agent and start it with another command line.
    Swap {
        /// Agent name.
        name: String,
        /// The new command line, e.g. `camera --source synthetic --fps 60`.
        spec: String,
    },
    /// Stop every agent and the supervisor.
    Down,
}

/// The answer to a [`Request`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Response {
    /// Whether the command did what was asked.
    pub ok: bool,
    /// What happened, in words.
    pub message: String,
    /// The state afterwards (serde reads a missing `Option` as `None`).
    pub status: Option<Status>,
    /// After `down`: files of the domain still in /dev/shm (should be none).
    #[serde(default)]
    pub left_in_shm: Vec<String>,
}

impl Response {
    /// A failure with a message.
    pub fn error(message: impl Into<String>) -> Self {
        Self {
            ok: false,
            message: message.into(),
            status: None,
            left_in_shm: Vec::new(),
        }
    }
}

/// A supervisor's state.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Status {
    /// The supervisor's pid.
    pub pid: u32,
    /// Its domain.
    pub domain: String,
    /// The process-set file.
    pub config: String,
    /// The profile applied (`replay`), if any.
    pub profile: Option<String>,
    /// `starting` (waiting for the daemon), `running` or `stopping`.
    pub phase: String,
    /// Seconds since it started.
    pub uptime_s: f64,
    /// Its agents in start order.
    pub agents: Vec<AgentStatus>,
}

/// One agent's state.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AgentStatus {
    /// Its name.
    pub name: String,
    /// `running`, `backoff`, `waiting` (for the daemon), `stopping`, `stopped`, `exited`, `given-up`, `failed`.
    pub state: String,
    /// Pid of the running process.
    pub pid: Option<u32>,
    /// Seconds the current process has been running.
    pub uptime_s: Option<f64>,
    /// Starts after the first one (crash restarts, `restart`, `swap`).
    pub restarts: u32,
    /// How the last process ended, or why it could not start.
    pub last_exit: Option<String>,
    /// Seconds until the next start, while in backoff.
    pub next_start_in_s: Option<f64>,
    /// Whether the running process has a live blackboard connection (see `connection`).
    pub connected: bool,
    /// Whether it is the blackboard daemon.
    pub daemon: bool,
    /// The command line it runs.
    pub command: String,
    /// Its log file.
    pub log: String,
    /// The address the running process serves on, as it announced it (the viewer's URL); an answer without
    /// the key reads as `None`.
    pub address: Option<String>,
}

impl Status {
    /// The agent called `name`.
    pub fn agent(&self, name: &str) -> Option<&AgentStatus> {
        self.agents.iter().find(|a| a.name == name)
    }
}

/// Why a command could not reach the supervisor.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// No supervisor answers for the domain.
    #[error("the supervisor of domain {0} is not up (start it with `supervisor up`)")]
    NotUp(String),
    /// It answered with something unreadable, or the connection broke.
    #[error("talking to the supervisor of domain {domain}: {message}")]
    Broken {
        /// The domain.
        domain: String,
        /// What went wrong.
        message: String,
    },
}

/// Sends `request` to `domain`'s supervisor and waits up to `timeout` for the answer.
pub fn send(
    domain: &Domain,
    request: &Request,
    timeout: Duration,
) -> Result<Response, ClientError> {
    let broken = |m: String| ClientError::Broken {
        domain: domain.name().to_owned(),
        message: m,
    };
    let mut stream = UnixStream::connect(paths::socket(domain))
        .map_err(|_| ClientError::NotUp(domain.name().to_owned()))?;
    stream
        .set_read_timeout(Some(timeout))
        .map_err(|e| broken(e.to_string()))?;
    let mut line = serde_json::to_string(request).map_err(|e| broken(e.to_string()))?;
    line.push('\n');
    stream
        .write_all(line.as_bytes())
        .map_err(|e| broken(format!("sending the request: {e}")))?;
    let mut answer = String::new();
    BufReader::new(stream)
        .read_line(&mut answer)
        .map_err(|e| broken(format!("no answer within {timeout:?}: {e}")))?;
    if answer.is_empty() {
        return Err(broken("it closed the connection without answering".into()));
    }
    serde_json::from_str(&answer).map_err(|e| broken(format!("unreadable answer ({e}): {answer}")))
}

/// Whether a supervisor answers for `domain`.
pub fn is_up(domain: &Domain) -> Option<Status> {
    send(domain, &Request::Status, Duration::from_secs(3))
        .ok()
        .and_then(|r| r.status)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_are_one_json_line() {
        let r = Request::Swap {
            name: "camera".into(),
            spec: "camera --fps 60".into(),
        };
        let s = serde_json::to_string(&r).unwrap();
        assert_eq!(
            s,
            r#"{"cmd":"swap","name":"camera","spec":"camera --fps 60"}"#
        );
        assert_eq!(serde_json::from_str::<Request>(&s).unwrap(), r);
        assert!(serde_json::from_str::<Request>(r#"{"cmd":"dance"}"#).is_err());
    }

    #[test]
    fn an_answer_without_the_optional_keys_reads_as_none_or_empty() {
        let r: Response = serde_json::from_str(r#"{"ok":false,"message":"no"}"#).unwrap();
        assert!(r.status.is_none());
        assert!(r.left_in_shm.is_empty());
        let agent = r#"{"name":"camera","state":"running","pid":7,"uptime_s":1.0,"restarts":0,"last_exit":null,
            "next_start_in_s":null,"connected":true,"daemon":false,"command":"camera","log":"camera.log"}"#;
        let a: AgentStatus = serde_json::from_str(agent).unwrap();
        assert_eq!(a.address, None);
    }
}
