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

/// Longest validity a write can ask for, ns: about 146 years, far beyond any boot, and small enough that
/// `now + validity` never overflows.
pub const MAX_VALIDITY_NS: u64 = u64::MAX / 2;

/// Converts a validity in seconds (as users write it) to the nanoseconds of a request, where 0 means "no expiry".
///
/// `None` for a validity that means nothing (negative, NaN, infinite): the caller refuses it. A validity too
/// short to represent (0 s, 1e-12 s) becomes 1 ns, the shortest there is, so the entry is already expired when
/// anyone reads it — never the 0 that would make it valid forever. A very long one is capped at
/// [`MAX_VALIDITY_NS`].
pub fn validity_secs_to_ns(secs: f64) -> Option<u64> {
    if !secs.is_finite() || secs < 0.0 {
        return None;
    }
    let ns = (secs * 1e9).ceil();
    // The float→int cast saturates, and the cap keeps the value below that anyway.
    Some((ns.min(MAX_VALIDITY_NS as f64) as u64).clamp(1, MAX_VALIDITY_NS))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_validity_too_short_to_represent_is_the_shortest_never_forever() {
        for tiny in [0.0, 1e-12, 5e-10, f64::MIN_POSITIVE] {
            assert_eq!(validity_secs_to_ns(tiny), Some(1), "{tiny}");
        }
        assert_eq!(validity_secs_to_ns(1.5), Some(1_500_000_000));
        assert_eq!(validity_secs_to_ns(1e300), Some(MAX_VALIDITY_NS));
    }

    #[test]
    fn a_meaningless_validity_is_refused() {
        for bad in [-1.0, -1e-12, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(validity_secs_to_ns(bad), None, "{bad}");
        }
    }
}
