//! Entries of the daemon's table and the paper's rules for them (docs/paper.md, "Blackboard semantics").
//!
//! The daemon is the only writer of the table; every client reads it. The rules are here, not in the daemon,
//! so a reader decides validity exactly as the daemon decides acceptance.

use iceoryx2::prelude::ZeroCopySend;

use crate::key::{KeyName, Label};
use crate::value::{SmallValue, Value, ValueKind};

/// Number of slots in the daemon's table: the most distinct keys a domain can hold.
pub const MAX_ENTRIES: usize = 256;

/// A write's priority or validity that cannot be honoured; refused where it enters (client library, CLI, daemon).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum WriteParamError {
    /// NaN or infinite. The priority rule compares priorities, and NaN compares false with everything: an entry
    /// holding it would refuse every later write.
    #[error("priority {0} is not a finite number")]
    Priority(f64),
    /// Negative, NaN or infinite.
    #[error(
        "validity {0} s is not a finite number of seconds ≥ 0 (leave the validity out for no expiry)"
    )]
    Validity(f64),
}

/// Checks a write's priority: any finite number.
pub fn check_priority(priority: f64) -> Result<f64, WriteParamError> {
    if priority.is_finite() {
        Ok(priority)
    } else {
        Err(WriteParamError::Priority(priority))
    }
}

/// A write's validity as a request carries it: `None` (no expiry) is 0 ns, anything else at least 1 ns (see
/// [`crate::clock::validity_secs_to_ns`]); negative or non-finite seconds are refused.
pub fn validity_ns(validity: Option<f64>) -> Result<u64, WriteParamError> {
    match validity {
        None => Ok(0),
        Some(secs) => {
            crate::clock::validity_secs_to_ns(secs).ok_or(WriteParamError::Validity(secs))
        }
    }
}

/// Metadata of one entry, kept by the daemon.
#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
pub struct EntryHeader {
    /// Accepted writes so far (0: never written). Increases by one per accepted write, invalidations included.
    pub seq: u64,
    /// Monotonic time of the last accepted write, ns.
    pub written_ns: u64,
    /// Monotonic time at which the value expires, ns; 0 for never.
    pub expires_ns: u64,
    /// Priority of the last accepted write.
    pub priority: f64,
    /// Client id of the last accepted writer.
    pub writer_id: u64,
    /// Process id of the last accepted writer.
    pub writer_pid: u32,
    /// [`ValueKind`] of the value, as a byte; `Nothing` when the entry holds no value.
    pub kind: u8,
    _pad: [u8; 3],
    /// Agent name of the last accepted writer.
    pub writer_name: Label,
    /// For payload entries: the writer client whose sample is current.
    pub payload_origin: u64,
    /// For payload entries: that writer's sequence number of the current sample.
    pub payload_seq: u64,
    /// For payload entries: length of the current sample in elements.
    pub payload_len: u64,
    /// Accepted writes per second, smoothed.
    pub rate_hz: f64,
    /// Writes refused by the priority rule so far.
    pub refused: u64,
}

impl EntryHeader {
    /// The header of a never-written entry.
    pub const fn empty() -> Self {
        Self {
            seq: 0,
            written_ns: 0,
            expires_ns: 0,
            priority: 0.0,
            writer_id: 0,
            writer_pid: 0,
            kind: ValueKind::Nothing as u8,
            _pad: [0; 3],
            writer_name: Label::empty(),
            payload_origin: 0,
            payload_seq: 0,
            payload_len: 0,
            rate_hz: 0.0,
            refused: 0,
        }
    }

    /// The kind of value held.
    pub fn kind(&self) -> ValueKind {
        ValueKind::from_u8(self.kind)
    }

    /// Valid: holds a value and has not expired at `now_ns`.
    pub fn is_valid(&self, now_ns: u64) -> bool {
        self.kind() != ValueKind::Nothing && (self.expires_ns == 0 || now_ns < self.expires_ns)
    }

    /// The paper's write rule: accepted if the entry is invalid or its priority is not above the new one.
    ///
    /// A held priority that is not a number (left by a daemon that took one before writes were checked) holds
    /// nothing: otherwise it would refuse every write to the key for good.
    pub fn accepts(&self, priority: f64, now_ns: u64) -> bool {
        !self.is_valid(now_ns) || !self.priority.is_finite() || self.priority <= priority
    }

    /// Seconds of validity left at `now_ns`: `None` for no expiry, 0 once expired.
    pub fn validity_left(&self, now_ns: u64) -> Option<f64> {
        (self.expires_ns != 0).then(|| self.expires_ns.saturating_sub(now_ns) as f64 / 1e9)
    }

    /// Seconds since the last accepted write, `None` if never written.
    pub fn age(&self, now_ns: u64) -> Option<f64> {
        (self.seq > 0).then(|| now_ns.saturating_sub(self.written_ns) as f64 / 1e9)
    }
}

/// One slot of the daemon's table: key, header and (for small values) the value itself.
#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
pub struct EntrySlot {
    /// The key, empty for an unused slot.
    pub key: KeyName,
    /// The entry's metadata.
    pub header: EntryHeader,
    /// The value, for small values.
    pub value: SmallValue,
}

impl EntrySlot {
    /// An unused slot.
    pub const fn empty() -> Self {
        Self {
            key: KeyName::empty(),
            header: EntryHeader::empty(),
            value: SmallValue::empty(),
        }
    }

    /// The small value if the entry is valid at `now_ns` and holds one.
    pub fn small_value(&self, now_ns: u64) -> Option<Value> {
        if self.header.is_valid(now_ns) {
            Value::decode(self.header.kind(), &self.value)
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn holding(priority: f64, expires_ns: u64) -> EntryHeader {
        let mut h = EntryHeader::empty();
        h.seq = 1;
        h.kind = ValueKind::Int as u8;
        h.priority = priority;
        h.expires_ns = expires_ns;
        h
    }

    #[test]
    fn empty_entry_accepts_anything() {
        assert!(EntryHeader::empty().accepts(-10.0, 5));
        assert!(!EntryHeader::empty().is_valid(5));
    }

    #[test]
    fn valid_higher_priority_refuses_lower_and_accepts_equal() {
        let h = holding(2.0, 1_000);
        assert!(!h.accepts(1.5, 500));
        assert!(h.accepts(2.0, 500));
        assert!(h.accepts(3.0, 500));
    }

    #[test]
    fn expired_entry_accepts_lower_priority() {
        let h = holding(2.0, 1_000);
        assert!(!h.is_valid(1_000));
        assert!(h.accepts(1.0, 1_000));
        assert_eq!(h.validity_left(1_500), Some(0.0));
        assert_eq!(holding(1.0, 0).validity_left(9), None);
    }

    #[test]
    fn a_held_nan_priority_does_not_lock_the_key() {
        assert!(holding(f64::NAN, 0).accepts(0.5, 10));
    }

    #[test]
    fn non_finite_priorities_and_validities_are_refused() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert!(check_priority(bad).is_err());
            assert!(validity_ns(Some(bad)).is_err());
        }
        assert!(validity_ns(Some(-1.0)).is_err());
        assert_eq!(check_priority(-3.0), Ok(-3.0));
        assert_eq!(validity_ns(None), Ok(0));
        assert_eq!(validity_ns(Some(1e-12)), Ok(1));
    }
}
