//! Where a domain's supervisor keeps its files: `/tmp/whatisthis-<uid>/<domain>/supervisor/` holds the control socket,
//! the state file, the supervisor's own log and (unless the config moves them) the agents' logs.

use std::fs::{DirBuilder, File, OpenOptions, Permissions};
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use shared::Domain;

/// The `bin` folder of the project's Python venv (`$WHATISTHIS_CACHE/venv`, made by `scripts/fetch-models`, with
/// the `whatisthis` package `scripts/setup` installs): an agent's `python` is this venv's interpreter.
pub fn python_bin_dir() -> PathBuf {
    shared::paths::cache_dir().join("venv").join("bin")
}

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

/// Creates `dir` (and its parents) for the owner only; an existing one is made owner-only too, since logs of
/// transcripts and the control socket live there. Below the user's directory (`/tmp/whatisthis-<uid>`) every
/// level goes through the blackboard's own check ([`blackboard::files::private_dir`]: a link or another user's
/// directory in our name is refused, not followed); elsewhere (a folder the user chose) it is created 0700.
pub fn create_private_dir(dir: &Path) -> std::io::Result<()> {
    let root = shared::domain::user_root();
    if !dir.starts_with(&root) {
        DirBuilder::new().recursive(true).mode(0o700).create(dir)?;
        return std::fs::set_permissions(dir, Permissions::from_mode(0o700));
    }
    let mut levels: Vec<&Path> = dir
        .ancestors()
        .take_while(|a| a.starts_with(&root))
        .collect();
    levels.reverse();
    for level in levels {
        blackboard::files::private_dir(level).map_err(std::io::Error::other)?;
    }
    Ok(())
}

/// Opens `path` for appending (emptied first when `truncate`), created readable and writable by the owner
/// only; a file that existed with wider permissions is narrowed.
pub fn create_private_file(path: &Path, truncate: bool) -> std::io::Result<File> {
    let f = OpenOptions::new()
        .create(true)
        .write(true)
        .append(!truncate)
        .truncate(truncate)
        .mode(0o600)
        .open(path)?;
    f.set_permissions(Permissions::from_mode(0o600))?;
    Ok(f)
}
