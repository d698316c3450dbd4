//! The one clock every process stamps entries and payloads with.
//!
//! `CLOCK_MONOTONIC` is shared by all processes of a boot and never jumps, so an age or a latency computed from
//! two processes' stamps is meaningful, and expiry survives a daemon restart.

/// Nanoseconds on the system-wide monotonic clock.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC is always available on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

/// Converts seconds (as users write validity) to nanoseconds; `None` for "no expiry", negative or non-finite.
pub fn secs_to_ns(secs: f64) -> Option<u64> {
    if secs.is_finite() && secs > 0.0 {
        Some((secs * 1e9).min(u64::MAX as f64 / 2.0) as u64)
    } else {
        None
    }
}
