//! Follows the robot's dialogue on the blackboard from outside, as a user would watch it: every exchange (what
//! was heard, what was replied) with its timings — when the utterance ended (`audio`), when its transcript
//! appeared (`text`), when the reply was decided (`dialogue`) and when the robot began to speak (`speaking`) —
//! and, given a replay scenario, whether every reply was the expected one.
//!
//! - [`exchange`]: the timeline of one exchange and the [`exchange::Follower`] that assembles them from the
//!   entries' writes (no blackboard inside, so it is tested without processes);
//! - [`scenario`]: the replay scenario's steps and the judgement of a dialogue against them;
//! - [`stats`]: latency percentiles.
//!
//! This crate only reads the blackboard; it must never write an entry the agents use.

pub mod exchange;
pub mod scenario;
pub mod stats;

pub use exchange::{Exchange, Follower, Times};
pub use scenario::{Judgement, Scenario, StepVerdict};
pub use stats::Summary;
