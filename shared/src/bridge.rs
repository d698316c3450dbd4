//! The bridge's wire format: one accepted write of a blackboard, as the `bridge` agent carries it to another
//! machine's blackboard over Zenoh (docs/ARCHITECTURE.md, "Several machines").
//!
//! A message is `WITB`, the protocol version (u16, little-endian), the length of a JSON [`Envelope`] (u32), the
//! envelope, and the body: a small value's encoded bytes, a frame's pixels (raw RGB or JPEG), a feature vector's
//! f32s or an utterance's i16 samples, little-endian. Everything a receiver takes from a message is checked here
//! against what its own domain declares before anything is written: a message that fails is dropped whole.

use serde::{Deserialize, Serialize};

use crate::keys;
use crate::record::{AudioMeta, FeatureMeta, FrameMeta, Stamp};
use crate::value::{SmallValue, Value, ValueKind};

// The body is the elements' memory as they lie in this machine's shared memory; the format says little-endian.
#[cfg(not(target_endian = "little"))]
compile_error!("the bridge's wire format is little-endian; this target is not");

/// The first bytes of every message.
pub const MAGIC: [u8; 4] = *b"WITB";
/// The version of this format. A peer that speaks another is not understood: its messages are dropped.
pub const VERSION: u16 = 1;
/// Bytes before the envelope: magic, version, envelope length.
const PREAMBLE: usize = 4 + 2 + 4;
/// Longest envelope: a header of a few names and numbers.
pub const MAX_ENVELOPE: usize = 16 << 10;

/// Where a carried write comes from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Origin {
    /// The sending machine's name (its bridge's `host`).
    pub host: String,
    /// The blackboard domain it was written in.
    pub domain: String,
}

/// How a frame's pixels travel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameEncoding {
    /// RGB, `width × height × 3` bytes.
    Raw,
    /// A baseline JPEG of the same size.
    Jpeg,
}

/// What the body holds, with the payload header fields a carried write keeps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Body {
    /// The write invalidated the entry; no body.
    Nothing,
    /// A small value of this kind (its name, [`ValueKind::name`]); the body is its encoded bytes.
    Small {
        /// The value's kind.
        value: String,
    },
    /// A camera frame.
    Frame {
        /// Its header.
        meta: FrameMeta,
        /// How its pixels are sent.
        encoding: FrameEncoding,
    },
    /// A feature vector; the body is its f32s.
    Features {
        /// Its header.
        meta: FeatureMeta,
    },
    /// An utterance; the body is its i16 samples.
    Audio {
        /// Its header.
        meta: AudioMeta,
    },
}

/// One carried write, less its body.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Envelope {
    /// The key it was written to (the same key on the receiving side).
    pub key: String,
    /// Who sent it.
    pub origin: Origin,
    /// The write's blackboard header on the sending side.
    pub stamp: Stamp,
    /// Validity left when it was sent, ns; `None` for no expiry. The receiver writes it with this much less the
    /// time in transit, so an entry expires on both sides at the same moment.
    pub validity_left_ns: Option<u64>,
    /// The sender's monotonic clock when it sent the message, ns: the times inside payload headers are moved by
    /// the receiver from this clock to its own.
    pub sent_ns: u64,
    /// The sender's wall clock when it sent the message, ns since the Unix epoch: the time in transit, where the
    /// two machines' clocks agree.
    pub sent_unix_ns: u64,
    /// What the body holds.
    pub body: Body,
}

/// Why a message was dropped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    /// Shorter than its preamble or its envelope says.
    #[error("truncated message: {0} bytes")]
    Truncated(usize),
    /// Not a bridge message at all.
    #[error("not a whatisthis bridge message (it starts {0:02x?}, not \"WITB\")")]
    Magic([u8; 4]),
    /// A peer of another version of this format.
    #[error("a peer speaks bridge protocol version {0}; this bridge speaks version {VERSION}")]
    Version(u16),
    /// An envelope over [`MAX_ENVELOPE`].
    #[error("envelope of {0} bytes is over the {MAX_ENVELOPE}-byte limit")]
    EnvelopeTooLong(usize),
    /// The envelope is not JSON of the format.
    #[error("malformed envelope: {0}")]
    Envelope(String),
    /// A key the receiving domain does not declare.
    #[error("key {0:?} is not declared by this domain")]
    Undeclared(String),
    /// A value of another kind than the key's declaration.
    #[error("key {key:?} is declared {declared}; the message holds {got}")]
    Kind {
        /// The key.
        key: String,
        /// What the domain declares.
        declared: &'static str,
        /// What came.
        got: String,
    },
    /// More elements than the key's declaration allows.
    #[error("key {key:?} takes at most {max} elements; the message holds {len}")]
    TooLarge {
        /// The key.
        key: String,
        /// The declaration's limit.
        max: usize,
        /// What came.
        len: usize,
    },
    /// The body does not fit the header: wrong length, an undecodable value, a frame of another size.
    #[error("key {key:?}: {why}")]
    Body {
        /// The key.
        key: String,
        /// What is wrong.
        why: String,
    },
    /// A priority or validity a write cannot take.
    #[error("key {key:?}: {why}")]
    Header {
        /// The key.
        key: String,
        /// What is wrong.
        why: String,
    },
}

/// Writes one message: preamble, envelope, body.
pub fn encode(envelope: &Envelope, body: &[u8]) -> Vec<u8> {
    // An envelope of plain numbers and strings always serialises.
    let json = serde_json::to_vec(envelope).unwrap_or_default();
    let mut out = Vec::with_capacity(PREAMBLE + json.len() + body.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&u32::try_from(json.len()).unwrap_or(u32::MAX).to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(body);
    out
}

/// Reads one message's envelope and body, and checks them against the receiving domain's declarations: the key
/// is declared, the body holds the declared kind within the declared size, the header is one a write can take.
pub fn decode(message: &[u8]) -> Result<(Envelope, &[u8]), WireError> {
    if message.len() < PREAMBLE {
        return Err(WireError::Truncated(message.len()));
    }
    let magic: [u8; 4] = message[..4].try_into().unwrap_or_default();
    if magic != MAGIC {
        return Err(WireError::Magic(magic));
    }
    let version = u16::from_le_bytes([message[4], message[5]]);
    if version != VERSION {
        return Err(WireError::Version(version));
    }
    let len = u32::from_le_bytes([message[6], message[7], message[8], message[9]]) as usize;
    if len > MAX_ENVELOPE {
        return Err(WireError::EnvelopeTooLong(len));
    }
    let Some(json) = message.get(PREAMBLE..PREAMBLE + len) else {
        return Err(WireError::Truncated(message.len()));
    };
    let envelope: Envelope =
        serde_json::from_slice(json).map_err(|e| WireError::Envelope(e.to_string()))?;
    let body = &message[PREAMBLE + len..];
    check(&envelope, body)?;
    Ok((envelope, body))
}

/// The checks of [`decode`] on an envelope and its body.
fn check(e: &Envelope, body: &[u8]) -> Result<(), WireError> {
    let key = e.key.as_str();
    let Some(spec) = keys::spec(key) else {
        return Err(WireError::Undeclared(e.key.clone()));
    };
    let body_err = |why: String| WireError::Body {
        key: e.key.clone(),
        why,
    };
    if !e.stamp.priority.is_finite() {
        return Err(WireError::Header {
            key: e.key.clone(),
            why: format!("priority {} is not a finite number", e.stamp.priority),
        });
    }
    let kind =
        match &e.body {
            Body::Nothing => None,
            Body::Small { value } => Some(ValueKind::parse_small(value).ok_or_else(|| {
                body_err(format!("{value:?} is not the name of a small value kind"))
            })?),
            Body::Frame { .. } => Some(ValueKind::Frame),
            Body::Features { .. } => Some(ValueKind::Features),
            Body::Audio { .. } => Some(ValueKind::Audio),
        };
    if let Some(kind) = kind {
        if kind != spec.kind {
            return Err(WireError::Kind {
                key: e.key.clone(),
                declared: spec.kind.name(),
                got: kind.name().to_owned(),
            });
        }
    }
    let elements = |size: usize| -> Result<usize, WireError> {
        if !body.len().is_multiple_of(size) {
            return Err(body_err(format!(
                "{} bytes are not a whole number of {size}-byte elements",
                body.len()
            )));
        }
        let len = body.len() / size;
        if len > spec.max_len {
            return Err(WireError::TooLarge {
                key: e.key.clone(),
                max: spec.max_len,
                len,
            });
        }
        Ok(len)
    };
    match &e.body {
        Body::Nothing if !body.is_empty() => Err(body_err(format!(
            "an invalidation with {} bytes",
            body.len()
        ))),
        Body::Nothing => Ok(()),
        Body::Small { .. } => small_value(e, body).map(drop),
        Body::Frame { meta, encoding } => {
            let pixels = u64::from(meta.width) * u64::from(meta.height) * 3;
            if meta.width == 0 || meta.height == 0 || pixels > spec.max_len as u64 {
                return Err(WireError::TooLarge {
                    key: e.key.clone(),
                    max: spec.max_len,
                    len: usize::try_from(pixels).unwrap_or(usize::MAX),
                });
            }
            match encoding {
                FrameEncoding::Raw if body.len() as u64 != pixels => Err(body_err(format!(
                    "a {}×{} RGB frame is {pixels} bytes, not {}",
                    meta.width,
                    meta.height,
                    body.len()
                ))),
                // A JPEG is never larger than the raw frame by more than its headers.
                FrameEncoding::Jpeg if body.len() as u64 > pixels + (64 << 10) => {
                    Err(body_err(format!(
                        "a JPEG of {} bytes for a {}×{} frame",
                        body.len(),
                        meta.width,
                        meta.height
                    )))
                }
                _ => Ok(()),
            }
        }
        Body::Features { .. } => elements(4).map(drop),
        Body::Audio { .. } => elements(2).map(drop),
    }
}

/// The small value of a message whose body is [`Body::Small`]; `None` for any other body.
pub fn small_value(e: &Envelope, body: &[u8]) -> Result<Option<Value>, WireError> {
    let Body::Small { value } = &e.body else {
        return Ok(None);
    };
    let err = |why: String| WireError::Body {
        key: e.key.clone(),
        why,
    };
    let kind = ValueKind::parse_small(value)
        .ok_or_else(|| err(format!("{value:?} is not the name of a small value kind")))?;
    let raw = SmallValue::from_raw(body).map_err(|x| err(x.to_string()))?;
    let v = Value::decode(kind, &raw).ok_or_else(|| err(format!("its bytes are not a {value}")))?;
    if let (Value::Text(t), Some(spec)) = (&v, keys::spec(&e.key)) {
        if t.len() > spec.max_len {
            return Err(WireError::TooLarge {
                key: e.key.clone(),
                max: spec.max_len,
                len: t.len(),
            });
        }
    }
    Ok(Some(v))
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    fn envelope(key: &str, body: Body) -> Envelope {
        Envelope {
            key: key.into(),
            origin: Origin {
                host: "b".into(),
                domain: "lab".into(),
            },
            stamp: Stamp {
                seq: 3,
                written_ns: 10,
                validity_ns: 500_000_000,
                priority: 1.0,
                writer: "perception".into(),
                writer_pid: 42,
            },
            validity_left_ns: Some(400_000_000),
            sent_ns: 20,
            sent_unix_ns: 30,
            body,
        }
    }

    fn features() -> Envelope {
        envelope(
            keys::FEATURES,
            Body::Features {
                meta: FeatureMeta {
                    frame_seq: 7,
                    frame_captured_ns: 5,
                    model: "m".into(),
                },
            },
        )
    }

    #[test]
    fn a_message_reads_back_as_it_was_written() {
        let e = features();
        let floats = [1.0f32, -2.5, 3.0];
        let msg = encode(&e, bytemuck::cast_slice(&floats));
        let (back, body) = decode(&msg).expect("decodes");
        assert_eq!(back, e);
        assert_eq!(bytemuck::cast_slice::<u8, f32>(body), floats);

        let text = envelope(
            keys::NAME,
            Body::Small {
                value: "text".into(),
            },
        );
        let raw = Value::Text("cup".into()).encode().expect("encodes");
        let msg = encode(&text, raw.as_bytes());
        let (back, body) = decode(&msg).expect("decodes");
        assert_eq!(
            small_value(&back, body).expect("a value"),
            Some(Value::Text("cup".into()))
        );
    }

    #[test]
    fn foreign_old_and_cut_messages_are_refused() {
        let msg = encode(&features(), &[0; 8]);
        assert!(matches!(decode(b"WIT"), Err(WireError::Truncated(3))));
        assert!(matches!(
            decode(b"GET / HTTP/1.1\r\n"),
            Err(WireError::Magic(_))
        ));
        let mut other = msg.clone();
        other[4] = 2;
        assert_eq!(decode(&other).unwrap_err(), WireError::Version(2));
        assert!(matches!(decode(&msg[..20]), Err(WireError::Truncated(20))));
        let mut long = msg.clone();
        long[6..10].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(matches!(decode(&long), Err(WireError::EnvelopeTooLong(_))));
    }

    #[test]
    fn what_the_domain_does_not_declare_is_refused() {
        let mut e = features();
        e.key = "elsewhere".into();
        assert!(matches!(
            decode(&encode(&e, &[])),
            Err(WireError::Undeclared(_))
        ));
        e.key = keys::CAMERA.into();
        assert!(matches!(
            decode(&encode(&e, &[])),
            Err(WireError::Kind { .. })
        ));
        let e = features();
        assert!(matches!(
            decode(&encode(&e, &[0; 7])),
            Err(WireError::Body { .. })
        ));
        let huge = vec![0u8; 4 * 8193];
        assert!(matches!(
            decode(&encode(&e, &huge)),
            Err(WireError::TooLarge { .. })
        ));
        let frame = envelope(
            keys::CAMERA,
            Body::Frame {
                meta: FrameMeta {
                    width: 4,
                    height: 2,
                    frame_seq: 1,
                    captured_ns: 1,
                },
                encoding: FrameEncoding::Raw,
            },
        );
        assert!(decode(&encode(&frame, &[0; 24])).is_ok());
        assert!(matches!(
            decode(&encode(&frame, &[0; 23])),
            Err(WireError::Body { .. })
        ));
        let mut nan = features();
        nan.stamp.priority = f64::NAN;
        // JSON has no NaN: the envelope itself is refused, as any peer's NaN would be.
        assert!(decode(&encode(&nan, &[0; 4])).is_err());
    }

    proptest! {
        #[test]
        fn any_bytes_are_refused_or_read_never_a_panic(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
            let _ = decode(&bytes);
            let mut framed = MAGIC.to_vec();
            framed.extend_from_slice(&VERSION.to_le_bytes());
            framed.extend_from_slice(&bytes);
            let _ = decode(&framed);
        }
    }
}
