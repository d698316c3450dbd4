//! Where a domain's supervisor keeps its files: `/tmp/whatisthis/<domain>/supervisor/` holds the control socket,
//! the state file, the supervisor's own log and (unless the config moves them) the agents' logs.

use std::path::PathBuf;

use shared::Domain;

/// The run directory of `domain`'s supervisor.
pub fn run_dir(domain: &Domain) -> PathBuf {
    domain.root().join("supervisor")
}

/// The control socket.
pub fn socket(domain: &Domain) -> PathBuf {
    run_dir(domain).join("control.sock")
}

/// The state file: the last status, rewritten whenever something changes (JSON, for people and scripts).
pub fn state_file(domain: &Domain) -> PathBuf {
    run_dir(domain).join("state.json")
}

/// The supervisor's own log when it runs in the background.
pub fn supervisor_log(domain: &Domain) -> PathBuf {
    run_dir(domain).join("supervisor.log")
}

/// Default folder of the agents' logs.
pub fn default_log_dir(domain: &Domain) -> PathBuf {
    run_dir(domain).join("logs")
}
