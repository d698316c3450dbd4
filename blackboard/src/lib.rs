//! The whatisthis blackboard: the daemon that owns every entry, and the client library agents use.
//!
//! Semantics are the paper's Agent-Space (docs/paper.md, "Blackboard semantics"): reads return a default for invalid entries; writes carry
//! a validity and a priority, and a write of lower priority than a valid entry's is refused; accepted writes —
//! and only those — wake the key's triggers. Small values live in the daemon's table in iceoryx2 shared memory;
//! frames, features and audio travel zero-copy over per-key publish–subscribe channels and the table records which
//! sample is current.
//!
//! This crate must never copy a payload on the way from writer to reader, spin while waiting, or let a client
//! decide a write by itself: the daemon is the only authority.

pub mod agent;
pub mod cpu_latency;
pub mod daemon;
pub mod error;
pub mod files;
pub mod ipc;
pub mod logging;
pub mod payload;
pub mod signals;
mod snapshot;
pub mod space;
pub mod trigger;

pub use agent::{Agent, AgentArgs, StartError};
pub use daemon::Daemon;
pub use error::{Error, Result};
pub use payload::{PayloadReader, PayloadView, PayloadWriter, SharedPayload};
pub use space::{Space, SpaceBuilder, With, WriteOptions, WriteOutcome};
pub use trigger::{Flow, Trigger, Waiter, Wake};
