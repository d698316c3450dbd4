//! The whatisthis supervisor: launches the process set described by `config/whatisthis.toml` (the blackboard
//! daemon first, the agents once it serves), restarts crashed agents by policy with exponential backoff and a
//! restart limit, restarts or swaps single agents live, and on `down` stops everything and removes what
//! iceoryx2 left of the domain.
//!
//! A running supervisor is one process per domain. It answers JSON requests on the Unix socket
//! `/tmp/whatisthis/<domain>/supervisor/control.sock` (see [`control`]), keeps a state file beside it, and writes
//! each agent's stdout and stderr to `logs/<agent>.log` there.
//!
//! It must never run an agent through a shell, touch an agent's blackboard data, or leave a process or a
//! shared-memory file of its domain behind after `down`.

pub mod agent;
pub mod config;
pub mod connection;
pub mod control;
pub mod paths;
pub mod scenario;
pub mod spec;
pub mod stats;
pub mod supervisor;

pub use config::{load, ConfigError, ProcessSet};
pub use supervisor::{Supervisor, SupervisorError};
