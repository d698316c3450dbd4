//! Types that cross process boundaries in whatisthis, defined once.
//!
//! Everything a second process reads (entry headers in the daemon's table, payload headers of frames, features and
//! audio, the request/verdict protocol, the declared system keys, domain names) lives here, `#[repr(C)]` and
//! `ZeroCopySend`, so iceoryx2 matches the same type on both sides. This crate must never open a port, spawn a
//! thread or allocate shared memory itself: it only describes bytes.

pub mod paths;
