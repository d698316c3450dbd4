//! Fuzz target of the request decoder: the daemon takes each write request from shared memory, where any local
//! process may have written any bytes, and `Request::check` is what stands between those bytes and the table.
//! No request may panic it, what it accepts must be a request the table can hold (finite priority, a valid
//! key, a known op and kind that fit the key's declaration), and a request a client built must come out as
//! it went in. The small values a request carries are fuzzed beside it. Cases: `PROPTEST_CASES` (256 by
//! default; `scripts/fuzz` runs 1,000,000).

use proptest::prelude::*;
use shared::keys::{self, SYSTEM_KEYS};
use shared::protocol::{Op, Outcome, Request};
use shared::value::{SmallValue, SMALL_VALUE_MAX};
use shared::{Face, KeyName, Label, Mouth, Value, ValueKind};

/// Reads a request from raw bytes, as the daemon's server hands it over from shared memory.
fn request_from_bytes(bytes: &[u8]) -> Request {
    let mut buf = vec![0u8; std::mem::size_of::<Request>()];
    let n = bytes.len().min(buf.len());
    buf[..n].copy_from_slice(&bytes[..n]);
    // SAFETY: `Request` is `repr(C)` of integers, floats and byte arrays (its key, label and value are
    // `repr(C)` structs of those too), so every bit pattern is a valid value; the buffer holds exactly one, and
    // `read_unaligned` copes with the Vec's alignment.
    unsafe { std::ptr::read_unaligned(buf.as_ptr().cast::<Request>()) }
}

/// What every accepted request satisfies, whatever bytes it came from.
fn check_accepted(req: &Request) -> Result<(), TestCaseError> {
    match req.check() {
        Ok(c) => {
            prop_assert!(req.priority.is_finite());
            prop_assert_eq!(KeyName::new(c.key.as_str()), Ok(c.key));
            prop_assert_eq!(c.key.as_str(), req.key.as_str());
            match c.op {
                Op::Write => {
                    prop_assert_eq!(req.op, 1);
                    prop_assert_ne!(c.kind, ValueKind::Nothing);
                    prop_assert_eq!(c.kind as u8, req.kind);
                }
                Op::Invalidate => {
                    prop_assert_eq!(req.op, 2);
                    prop_assert_eq!(c.kind, ValueKind::Nothing);
                }
            }
            let len = usize::try_from(req.len).unwrap_or(usize::MAX);
            prop_assert!(keys::check(c.key.as_str(), c.kind, len, req.elem_bytes as usize).is_ok());
        }
        Err(r) => {
            // A refusal is one a verdict can carry and a client can read back.
            prop_assert_eq!(Outcome::from_u8(r.outcome as u8), r.outcome);
            prop_assert_ne!(r.outcome, Outcome::Accepted);
        }
    }
    Ok(())
}

/// Key names: system keys, names a client may use, and bytes no client would send.
fn key_name() -> impl Strategy<Value = String> {
    prop_oneof![
        3 => proptest::sample::select(SYSTEM_KEYS.iter().map(|k| k.name).collect::<Vec<_>>())
            .prop_map(str::to_owned),
        3 => "[A-Za-z0-9_./-]{1,64}",
        1 => "[A-Za-z0-9_./-]{65,70}",
        1 => "\\PC{0,10}",
        1 => Just(String::new()),
    ]
}

fn priority() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -10.0f64..10.0,
        1 => prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY), Just(-0.0)],
        1 => any::<f64>(),
    ]
}

fn kind_byte() -> impl Strategy<Value = u8> {
    prop_oneof![
        6 => proptest::sample::select(vec![1u8, 2, 3, 4, 5, 16, 17, 18]),
        1 => any::<u8>(),
    ]
}

fn length() -> impl Strategy<Value = u64> {
    prop_oneof![
        4 => 0u64..2000,
        1 => proptest::sample::select(vec![
            200, 201, 1000, 1001, 8192, 8193, 480_000, 480_001, 3840 * 2160 * 3, 3840 * 2160 * 3 + 1,
            64 << 20, (64 << 20) + 1, u32::MAX as u64, u64::MAX,
        ]),
        1 => any::<u64>(),
    ]
}

/// A request as a client builds it (`Request::new`), with fields set to near-valid or hostile values.
fn built_request() -> impl Strategy<Value = (Request, String)> {
    (
        prop_oneof![5 => Just(Op::Write), 2 => Just(Op::Invalidate)],
        kind_byte(),
        key_name(),
        priority(),
        (any::<u64>(), any::<u64>(), any::<u128>(), any::<u64>()),
        (
            length(),
            prop_oneof![Just(1u32), Just(2), Just(4), any::<u32>()],
        ),
        prop_oneof![9 => Just(None), 1 => any::<u8>().prop_map(Some)],
    )
        .prop_map(
            |(op, kind, key, priority, (validity, client, listener, seq), (len, elem), raw_op)| {
                // A key no client could have made travels as raw bytes: at most 64 of them, unchecked.
                let name = KeyName::new(&key).unwrap_or_else(|_| raw_key(&key));
                let mut r = Request::new(
                    op,
                    kind,
                    name,
                    priority,
                    validity,
                    client,
                    Label::new("fuzz"),
                    listener,
                );
                r.payload_seq = seq;
                r.len = len;
                r.elem_bytes = elem;
                if let Some(o) = raw_op {
                    r.op = o;
                }
                // The name as it stands in the request: a cut raw name may well be a valid one.
                let sent = r.key.as_str().to_owned();
                (r, sent)
            },
        )
}

/// A key name holding `text`'s first bytes unchecked, as a foreign writer could put it in shared memory.
fn raw_key(text: &str) -> KeyName {
    let mut bytes = vec![0u8; std::mem::size_of::<KeyName>()];
    let b = text.as_bytes();
    let n = b.len().min(bytes.len() - 1);
    bytes[0] = n as u8;
    bytes[1..=n].copy_from_slice(&b[..n]);
    // SAFETY: `KeyName` is `repr(C)` of a length byte and a byte array: any bytes are a valid value.
    unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<KeyName>()) }
}

fn value() -> impl Strategy<Value = Value> {
    prop_oneof![
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::Int),
        any::<f64>().prop_map(Value::Float),
        "\\PC{0,300}".prop_map(Value::Text),
        (0u8..3, any::<u8>()).prop_map(|(m, expression)| {
            let mouth = [Mouth::Neutral, Mouth::Open, Mouth::Closed][m as usize];
            Value::Face(Face { mouth, expression })
        }),
    ]
}

/// Values equal as stored: floats by their bits, so NaN round-trips too.
fn same(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Float(x), Value::Float(y)) => x.to_bits() == y.to_bits(),
        _ => a == b,
    }
}

proptest! {
    #[test]
    fn arbitrary_request_bytes_never_panic(
        bytes in proptest::collection::vec(any::<u8>(), std::mem::size_of::<Request>()),
    ) {
        check_accepted(&request_from_bytes(&bytes))?;
    }

    #[test]
    fn built_requests_come_out_as_they_went_in((req, key) in built_request()) {
        check_accepted(&req)?;
        let checked = req.check();
        let kind = ValueKind::from_u8(req.kind);
        let len = usize::try_from(req.len).unwrap_or(usize::MAX);
        let valid_key = KeyName::new(&key).is_ok();
        let fits = keys::check(&key, if req.op == 2 { ValueKind::Nothing } else { kind }, len, req.elem_bytes as usize)
            .is_ok();
        let valid = req.priority.is_finite()
            && valid_key
            && (req.op == 2 || (req.op == 1 && kind != ValueKind::Nothing))
            && fits;
        prop_assert_eq!(checked.is_ok(), valid, "{:?} → {:?}", req, checked);
        if let Ok(c) = checked {
            prop_assert_eq!(c.key.as_str(), key.as_str());
        }
        if !req.priority.is_finite() {
            prop_assert_eq!(checked.err().map(|r| r.outcome), Some(Outcome::BadPriority));
        }
    }

    #[test]
    fn small_values_decode_from_any_bytes(
        bytes in proptest::collection::vec(any::<u8>(), 0..=SMALL_VALUE_MAX + 8),
        kind in any::<u8>(),
    ) {
        match SmallValue::from_raw(&bytes) {
            Ok(raw) => {
                let _ = Value::decode(ValueKind::from_u8(kind), &raw);
                prop_assert_eq!(raw.as_bytes(), &bytes[..]);
            }
            Err(_) => prop_assert!(bytes.len() > SMALL_VALUE_MAX),
        }
    }

    #[test]
    fn small_values_round_trip(v in value()) {
        let encoded = v.encode();
        prop_assert!(encoded.is_ok(), "{:?} does not encode", v);
        if let Ok(e) = encoded {
            let back = Value::decode(v.kind(), &e);
            prop_assert!(back.as_ref().is_some_and(|b| same(b, &v)), "{:?} came back as {:?}", v, back);
        }
    }
}
