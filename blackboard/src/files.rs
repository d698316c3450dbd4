//! The blackboard's own files, made owner-only and checked before use: the user's directory, the domain's
//! directory, iceoryx2's directory and its shared memory in `/dev/shm`. Another local user can create files in
//! `/tmp` and `/dev/shm` with names we will use; such a file is refused with an error naming it, never trusted
//! (and never waited on).

use std::fs;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use shared::domain::{ipc_root, user_id, user_root};
use shared::Domain;

use crate::error::{Error, Result};

/// Where iceoryx2 puts shared memory.
const SHM_DIR: &str = "/dev/shm";

fn io_error(path: &Path, doing: &'static str) -> impl FnOnce(std::io::Error) -> Error {
    let path = path.to_owned();
    move |e| Error::Files {
        path,
        doing,
        detail: e.to_string(),
    }
}

/// Makes `dir` an owner-only directory of this user: created 0700 if missing; if present, it must be a real
/// directory (not a link) owned by this user, and loses any group or other permission.
pub fn private_dir(dir: &Path) -> Result<()> {
    match fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(io_error(dir, "create the directory")(e)),
    }
    // lstat, not stat: a link planted in our name is refused, not followed.
    let meta = fs::symlink_metadata(dir).map_err(io_error(dir, "inspect the directory"))?;
    if meta.uid() != user_id() {
        return Err(Error::NotOurs {
            path: dir.to_owned(),
            owner: meta.uid(),
            me: user_id(),
        });
    }
    if !meta.file_type().is_dir() {
        return Err(Error::Files {
            path: dir.to_owned(),
            doing: "use the directory",
            detail: "it is not a directory (a link or a file is in its place)".into(),
        });
    }
    if meta.mode() & 0o077 != 0 {
        fs::set_permissions(dir, fs::Permissions::from_mode(0o700))
            .map_err(io_error(dir, "make the directory owner-only"))?;
    }
    Ok(())
}

/// How long a file of the domain in `/dev/shm` may stay empty before it counts as damaged. iceoryx2 sizes a
/// segment right after creating it, so only a truncated file stays empty for more than microseconds.
const EMPTY_GRACE: Duration = Duration::from_secs(1);

/// Prepares what every process of `domain` needs before it makes an iceoryx2 node: the user's directory and
/// iceoryx2's, owner-only, and no shared memory of the domain that another user made or that is damaged.
pub fn prepare_client(domain: &Domain) -> Result<()> {
    private_dir(&user_root())?;
    private_dir(&ipc_root())?;
    restrict_shm(domain)?;
    refuse_empty_shm(domain)
}

/// What the daemon needs besides: the domain's own directory, for the snapshot.
pub fn prepare_daemon(domain: &Domain) -> Result<()> {
    prepare_client(domain)?;
    private_dir(&domain.root())
}

/// Checks every file of `domain` in `/dev/shm`: one owned by another user (or a link) is an error naming it;
/// one of ours that others may write (iceoryx2 makes some 0666) becomes 0600, so no other user can truncate or
/// overwrite it.
pub fn restrict_shm(domain: &Domain) -> Result<()> {
    let Ok(dir) = fs::read_dir(SHM_DIR) else {
        return Ok(());
    };
    for entry in dir.flatten() {
        if !domain.owns_file(&entry.file_name().to_string_lossy()) {
            continue;
        }
        let path: PathBuf = entry.path();
        // The file may go between the listing and here (its process ended): nothing to check then.
        let Ok(meta) = fs::symlink_metadata(&path) else {
            continue;
        };
        if meta.uid() != user_id() {
            return Err(Error::NotOurs {
                path,
                owner: meta.uid(),
                me: user_id(),
            });
        }
        if !meta.file_type().is_file() {
            return Err(Error::Files {
                path,
                doing: "use the shared memory",
                detail: "it is not a plain file (a link?)".into(),
            });
        }
        if meta.mode() & 0o077 != 0 {
            if let Err(e) = fs::set_permissions(&path, fs::Permissions::from_mode(0o600)) {
                // Gone meanwhile, most likely; the next sweep sees what remains.
                tracing::debug!("cannot restrict {}: {e}", path.display());
            }
        }
    }
    Ok(())
}

/// Waits up to [`EMPTY_GRACE`] for empty files of `domain` in `/dev/shm` to be sized; one still empty is an
/// error naming it. iceoryx2 0.10 waits without end on an empty segment when it opens one (a node-counter
/// file truncated by anyone who could write it made every new client hang), so it must never see one.
fn refuse_empty_shm(domain: &Domain) -> Result<()> {
    let start = Instant::now();
    loop {
        let Some(path) = first_empty_shm(domain) else {
            return Ok(());
        };
        if start.elapsed() >= EMPTY_GRACE {
            return Err(Error::Files {
                path,
                doing: "use the shared memory",
                detail: format!(
                    "it is empty (truncated) after {EMPTY_GRACE:?}, and iceoryx2 would wait on it for ever; \
                     stop every process of the domain and remove it"
                ),
            });
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn first_empty_shm(domain: &Domain) -> Option<PathBuf> {
    fs::read_dir(SHM_DIR)
        .ok()?
        .flatten()
        .filter(|e| domain.owns_file(&e.file_name().to_string_lossy()))
        .find(|e| fs::symlink_metadata(e.path()).is_ok_and(|m| m.len() == 0))
        .map(|e| e.path())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_private_dir_is_made_owner_only_and_a_link_is_refused() {
        let base = std::env::temp_dir().join(format!("wit-files-test-{}", std::process::id()));
        let _ = fs::remove_dir_all(&base);
        fs::create_dir_all(&base).unwrap();
        let dir = base.join("d");
        fs::create_dir(&dir).unwrap();
        fs::set_permissions(&dir, fs::Permissions::from_mode(0o755)).unwrap();
        private_dir(&dir).unwrap();
        let mode = fs::symlink_metadata(&dir).unwrap().mode() & 0o777;
        let link = base.join("l");
        std::os::unix::fs::symlink(&dir, &link).unwrap();
        let refused = private_dir(&link);
        fs::remove_dir_all(&base).unwrap();
        assert_eq!(mode, 0o700);
        assert!(refused.is_err(), "{refused:?}");
    }
}
