//! The whatisthis supervisor: launches the process set described by `config/whatisthis.toml` (the blackboard
//! daemon first, the agents once it serves), restarts crashed agents by policy with exponential backoff and a
//! restart limit, restarts or swaps single agents live, and on `down` stops everything and removes what
//! iceoryx2 left of the domain.
//!
//! A running supervisor is one process per domain. It answers JSON requests on the Unix socket
//! `/tmp/whatisthis-<uid>/<domain>/supervisor/control.sock` (see [`control`]), keeps a state file beside it, and writes
//! each agent's stdout and stderr to `logs/<agent>.log` there — all of it owner-only (the logs hold what was
//! heard). Each request has a deadline and a size cap, and is read a piece at a time from the one loop, so no
//! client can hold up a restart. An agent that exits with [`supervised::CONFIG_EXIT`] (78) is failed with its
//! reason instead of restarted; a line of an agent's output that is a URL is shown as its address.
//!
//! It must never run an agent through a shell, touch an agent's blackboard data, or leave a process or a
//! shared-memory file of its domain behind after `down`.

pub mod command_line;
pub mod config;
pub mod connection;
pub mod control;
pub mod paths;
pub mod supervised;
pub mod supervisor;

pub use config::{load, ConfigError, ProcessSet};
pub use supervisor::{Supervisor, SupervisorError};
