//! Errors of the blackboard client and daemon.

use std::time::Duration;

use shared::key::KeyError;
use shared::keys::KeyCheckError;
use shared::value::ValueError;

/// Everything that can go wrong talking to the blackboard.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The key name is not acceptable.
    #[error(transparent)]
    Key(#[from] KeyError),
    /// The value does not fit its key's declaration.
    #[error(transparent)]
    KeyCheck(#[from] KeyCheckError),
    /// The value could not be encoded or parsed.
    #[error(transparent)]
    Value(#[from] ValueError),
    /// The priority or validity of a write is not acceptable.
    #[error(transparent)]
    WriteParam(#[from] shared::entry::WriteParamError),
    /// The domain name is not acceptable.
    #[error(transparent)]
    Domain(#[from] shared::domain::DomainError),
    /// No daemon answered within the wait.
    #[error(
        "the blackboard daemon of domain {domain:?} is not running (waited {waited:?}); start it with \
         `blackboardd --domain {domain}` or `scripts/supervisor up`"
    )]
    DaemonUnavailable {
        /// The domain.
        domain: String,
        /// How long the client waited.
        waited: Duration,
    },
    /// The key was written with another kind before.
    #[error("wrong type for key {key:?}: it holds {held}, not {given}")]
    WrongType {
        /// The key.
        key: String,
        /// Kind the entry holds.
        held: &'static str,
        /// Kind written.
        given: &'static str,
    },
    /// The daemon's table has no room for another key.
    #[error(
        "the blackboard table is full: its {} slots hold valid keys (and a few are kept for the system keys); \
         invalidate keys no longer needed (`bb invalidate KEY`) or write them with a validity \
         (`--validity SECONDS`): a key that is invalidated or expired gives its slot to the next new key",
        shared::MAX_ENTRIES
    )]
    TableFull,
    /// The daemon refused a malformed request.
    #[error("the daemon refused a malformed request for key {0:?}")]
    BadRequest(String),
    /// The key is not a declared key of the payload kind asked for.
    #[error("unknown key {key:?} for {kind}: declared {kind} keys are {known}")]
    UnknownKey {
        /// The key.
        key: String,
        /// The payload kind asked for.
        kind: &'static str,
        /// Declared keys of that kind.
        known: String,
    },
    /// Another daemon already serves this domain.
    #[error("another blackboardd (pid {pid}) already serves domain {domain:?}")]
    AlreadyRunning {
        /// The domain.
        domain: String,
        /// Its process id.
        pid: u32,
    },
    /// A payload larger than the channel's elements was requested, or a zero-length one.
    #[error("payload of {len} elements for key {key:?} is not allowed: {why}")]
    PayloadSize {
        /// The key.
        key: String,
        /// Requested elements.
        len: usize,
        /// Why.
        why: &'static str,
    },
    /// The process was asked to stop (SIGINT/SIGTERM) while waiting.
    #[error("interrupted by a termination signal")]
    Interrupted,
    /// A file or directory of ours belongs to another user: it was planted, and is not used.
    #[error(
        "{path} belongs to user {owner}, not to this user ({me}): another user made it where this domain keeps \
         its files, so it is not used; remove it (as that user or root) or pick another --domain"
    )]
    NotOurs {
        /// The file or directory.
        path: std::path::PathBuf,
        /// Its owner's user id.
        owner: u32,
        /// This process's user id.
        me: u32,
    },
    /// A file or directory of the blackboard could not be made or used.
    #[error("cannot {doing} {path}: {detail}")]
    Files {
        /// The file or directory.
        path: std::path::PathBuf,
        /// What was being done.
        doing: &'static str,
        /// Why not.
        detail: String,
    },
    /// An iceoryx2 operation failed.
    #[error("iceoryx2 failed to {context}: {detail}")]
    Ipc {
        /// What was being done.
        context: String,
        /// iceoryx2's own description.
        detail: String,
    },
}

/// Result with the blackboard's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// Wraps an iceoryx2 error with what was being done, for `map_err`.
pub(crate) fn ipc<E: std::fmt::Debug>(context: impl Into<String>) -> impl FnOnce(E) -> Error {
    let context = context.into();
    move |e| Error::Ipc {
        context,
        detail: format!("{e:?}"),
    }
}
