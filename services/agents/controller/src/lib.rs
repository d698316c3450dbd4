//! The controller agent of whatisthis: it hears a command (`text`), looks at what the camera sees
//! (`features`), teaches or asks the association memory, and says the reply — "O.K.", "This is a cup.",
//! "I have no idea." — while guarding the listener so the robot does not hear itself.
//!
//! - [`dialogue`]: command + features → reply, with the memory file saved after every change (no blackboard);
//! - [`voice`]: how replies are voiced (espeak-ng played, discarded, or written to files);
//! - [`agent`]: the blackboard loop: triggers, the guard on `audio`, `speaking`, `name`, `dialogue`;
//! - [`history`]: the last seconds of `features`, the frames a teaching may store beside the one in view.
//!
//! This crate must never lose a stored association silently: a damaged memory file is moved aside, not
//! overwritten, and features of another dimension are refused rather than mixed in. It must never speak
//! without holding the guard, and never leave the guard or `speaking` set after a reply.

pub mod board_loop;
pub mod history;
pub mod replies;
pub mod voice;

pub use board_loop::Agent;
pub use replies::{Loaded, Replies, Reply};
pub use voice::{RobotVoice, VoiceChoice};

/// The memory file used without `--memory`: one per domain, so two domains' controllers never share one —
/// `$CACHE/memory/controller.mem` for the default domain (where it always was), `controller-<domain>.mem`
/// for any other.
pub fn default_memory_path(domain: &shared::Domain) -> std::path::PathBuf {
    let file = match domain.name() {
        shared::domain::DEFAULT_DOMAIN => "controller.mem".to_owned(),
        other => format!("controller-{other}.mem"),
    };
    shared::paths::cache_dir().join("memory").join(file)
}
