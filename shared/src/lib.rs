//! Types that cross process boundaries in whatisthis, defined once.
//!
//! Everything a second process reads (entry headers in the daemon's table, payload headers of frames, features and
//! audio, the request/verdict protocol, the declared system keys, domain names) lives here, `#[repr(C)]` and
//! `ZeroCopySend`, so iceoryx2 matches the same type on both sides. This crate must never open a port, spawn a
//! thread or allocate shared memory itself: it only describes bytes and the rules that read them.

pub mod bridge;
pub mod clock;
pub mod domain;
pub mod entry;
pub mod exit;
pub mod image_files;
pub mod key;
pub mod keys;
pub mod paths;
pub mod payload;
pub mod protocol;
pub mod record;
pub mod value;

pub use domain::Domain;
pub use entry::{EntryHeader, EntrySlot, MAX_ENTRIES};
pub use key::{KeyName, Label};
pub use payload::{
    Audio, AudioHeader, FeatureHeader, Features, Frame, FrameHeader, PayloadTag, PayloadType,
};
pub use value::{Face, Mouth, Value, ValueKind};
