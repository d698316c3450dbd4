//! Client ↔ daemon protocol: one request per write, one verdict back (iceoryx2 request–response), with an
//! event on each side so neither spins.

use iceoryx2::prelude::ZeroCopySend;

use crate::key::{KeyName, Label};
use crate::keys::{self, KeyCheckError};
use crate::value::{SmallValue, ValueKind};

/// What a request asks for.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Op {
    /// Store a value (small, or a reference to a published payload sample).
    Write = 1,
    /// Write "nothing": invalidate the entry, under the same priority rule.
    Invalidate = 2,
}

/// A write request. Fixed size, so it moves through shared memory without serialisation.
#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
pub struct Request {
    /// [`Op`] as a byte.
    pub op: u8,
    /// [`crate::value::ValueKind`] of the value, as a byte.
    pub kind: u8,
    _pad: [u8; 2],
    /// Writer's process id.
    pub pid: u32,
    /// The key.
    pub key: KeyName,
    /// Writer's priority.
    pub priority: f64,
    /// Validity in ns from acceptance; 0 for no expiry.
    pub validity_ns: u64,
    /// Writer's client id (random per client).
    pub client_id: u64,
    /// Writer's agent name.
    pub client_name: Label,
    /// Id of the writer's reply listener, so the daemon wakes only that listener.
    pub reply_listener: u128,
    /// For payloads: the sample's sequence number in the writer's stream.
    pub payload_seq: u64,
    /// For payloads: elements in the sample; for text: bytes.
    pub len: u64,
    /// For payloads: bytes per element (size checks of undeclared keys).
    pub elem_bytes: u32,
    _pad2: u32,
    /// For small values: the value.
    pub value: SmallValue,
}

impl Request {
    /// A request with every field set; `value` is empty for payloads and invalidations.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        op: Op,
        kind: u8,
        key: KeyName,
        priority: f64,
        validity_ns: u64,
        client_id: u64,
        client_name: Label,
        reply_listener: u128,
    ) -> Self {
        Self {
            op: op as u8,
            kind,
            _pad: [0; 2],
            pid: std::process::id(),
            key,
            priority,
            validity_ns,
            client_id,
            client_name,
            reply_listener,
            payload_seq: 0,
            len: 0,
            elem_bytes: 1,
            _pad2: 0,
            value: SmallValue::empty(),
        }
    }
}

impl Request {
    /// Decodes a request as it arrived from shared memory, where any process may have put any bytes, and checks
    /// everything that needs no table: a finite priority, a valid key name, a known op and kind, and a size that
    /// fits the key's declaration. The daemon runs this before a request touches its table.
    pub fn check(&self) -> Result<CheckedRequest, Refusal> {
        let refuse = |outcome: Outcome| Err(Refusal::new(outcome, 0));
        // Checked before anything else: a NaN stored as the entry's priority would refuse every later write
        // and make the snapshot unreadable.
        if !self.priority.is_finite() {
            return refuse(Outcome::BadPriority);
        }
        // Re-checked from its bytes: `KeyName`'s own invariant holds only for names this process made.
        let Ok(key) = KeyName::new(self.key.as_str()) else {
            return refuse(Outcome::BadRequest);
        };
        let op = match self.op {
            1 => Op::Write,
            2 => Op::Invalidate,
            _ => return refuse(Outcome::BadRequest),
        };
        let kind = match op {
            Op::Invalidate => ValueKind::Nothing,
            Op::Write => ValueKind::from_u8(self.kind),
        };
        if op == Op::Write && kind == ValueKind::Nothing {
            return refuse(Outcome::BadRequest);
        }
        let len = usize::try_from(self.len).unwrap_or(usize::MAX);
        if let Err(e) = keys::check(key.as_str(), kind, len, self.elem_bytes as usize) {
            let held = keys::spec(key.as_str()).map_or(0, |s| s.kind as u8);
            let outcome = match e {
                KeyCheckError::WrongType { .. } => Outcome::WrongType,
                KeyCheckError::TooLarge { .. } => Outcome::TooLarge,
            };
            return Err(Refusal::new(outcome, held));
        }
        Ok(CheckedRequest { op, key, kind })
    }
}

/// What [`Request::check`] found in a request it accepts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CheckedRequest {
    /// What is asked for.
    pub op: Op,
    /// The key, re-checked.
    pub key: KeyName,
    /// The kind written; [`ValueKind::Nothing`] for an invalidation.
    pub kind: ValueKind,
}

/// Why [`Request::check`] refused a request: the verdict's outcome and, for a wrong type, the kind the key holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Refusal {
    /// The outcome to answer with.
    pub outcome: Outcome,
    /// For [`Outcome::WrongType`] and [`Outcome::TooLarge`] of a declared key: the kind it holds.
    pub held_kind: u8,
}

impl Refusal {
    fn new(outcome: Outcome, held_kind: u8) -> Self {
        Self { outcome, held_kind }
    }
}

/// Outcome codes of a verdict.
///
/// Stored as bytes counting up from 0 in the order declared here (the wire format between the daemon and its
/// clients): a new outcome goes at the end.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// Stored; triggers fired.
    Accepted = 0,
    /// Refused by the priority rule: a valid entry of higher priority is held.
    Refused,
    /// The key holds another kind of value.
    WrongType,
    /// The value exceeds the key's maximum.
    TooLarge,
    /// The table has no free slot for a new key.
    TableFull,
    /// The request was malformed (bad key bytes, unknown op or kind).
    BadRequest,
    /// The priority is not a finite number.
    BadPriority,
}

impl Outcome {
    /// Decodes the stored byte.
    pub fn from_u8(b: u8) -> Self {
        match b {
            0 => Self::Accepted,
            1 => Self::Refused,
            2 => Self::WrongType,
            3 => Self::TooLarge,
            4 => Self::TableFull,
            6 => Self::BadPriority,
            _ => Self::BadRequest,
        }
    }
}

/// The daemon's answer to a request.
#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
pub struct Verdict {
    /// [`Outcome`] as a byte.
    pub outcome: u8,
    /// For `WrongType`: the kind the key holds.
    pub held_kind: u8,
    _pad: [u8; 2],
    /// Table slot of the key (valid for Accepted and Refused).
    pub slot: u32,
    /// The entry's sequence number after the request.
    pub seq: u64,
    /// Priority the entry holds after the request.
    pub priority: f64,
    /// Time of the entry's last accepted write after the request (monotonic ns).
    pub written_ns: u64,
    /// Expiry of the entry after the request (monotonic ns, 0 for never).
    pub expires_ns: u64,
}

impl Verdict {
    /// A verdict that names no entry (errors).
    pub fn error(outcome: Outcome, held_kind: u8) -> Self {
        Self {
            outcome: outcome as u8,
            held_kind,
            _pad: [0; 2],
            slot: u32::MAX,
            seq: 0,
            priority: 0.0,
            written_ns: 0,
            expires_ns: 0,
        }
    }

    /// A verdict on the entry in `slot` as it stands after the request.
    pub fn on_entry(outcome: Outcome, slot: u32, header: &crate::EntryHeader) -> Self {
        Self {
            outcome: outcome as u8,
            held_kind: header.kind,
            _pad: [0; 2],
            slot,
            seq: header.seq,
            priority: header.priority,
            written_ns: header.written_ns,
            expires_ns: header.expires_ns,
        }
    }
}
