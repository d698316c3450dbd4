//! The system's keys, declared once: their kind, largest size and usual validity (docs/paper.md, the agent table).
//! The daemon checks writes against the kind and size; the writers take their validity and size from here
//! ([`validity`], [`max_len`]) rather than restating them. Any other key may be written without declaration, like
//! the paper's dictionary; its kind is then fixed by its first write.

use crate::value::ValueKind;

/// The newest camera frame.
pub const CAMERA: &str = "camera";
/// The newest feature vector.
pub const FEATURES: &str = "features";
/// The last utterance heard (and the controller's guard).
pub const AUDIO: &str = "audio";
/// The listener's speculative utterance: its speech so far, written as soon as a pause begins, so the
/// transcriber can start before `audio` confirms the pause.
pub const AUDIO_CANDIDATE: &str = "audio/candidate";
/// The last transcript.
pub const TEXT: &str = "text";
/// The name the robot last said.
pub const NAME: &str = "name";
/// Whether the robot is speaking.
pub const SPEAKING: &str = "speaking";
/// The robot's face.
pub const FACE: &str = "face";
/// The last exchange, "heard\treplied", for the viewer.
pub const DIALOGUE: &str = "dialogue";

/// Largest payload of an undeclared key, in bytes.
pub const MAX_PAYLOAD_BYTES: usize = 64 << 20;

/// A declared key.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeySpec {
    /// The key name.
    pub name: &'static str,
    /// What it holds.
    pub kind: ValueKind,
    /// Largest value: bytes for text, elements for payloads, unused otherwise.
    pub max_len: usize,
    /// The validity its writer uses, seconds (None: no expiry).
    pub validity: Option<f64>,
    /// One line on what it is.
    pub about: &'static str,
}

/// Every declared key.
pub const SYSTEM_KEYS: &[KeySpec] = &[
    KeySpec {
        name: CAMERA,
        kind: ValueKind::Frame,
        max_len: 3840 * 2160 * 3,
        validity: Some(0.1),
        about: "newest camera frame, RGB",
    },
    KeySpec {
        name: FEATURES,
        kind: ValueKind::Features,
        max_len: 8192,
        validity: Some(0.5),
        about: "feature vector of a recent frame",
    },
    KeySpec {
        name: AUDIO,
        kind: ValueKind::Audio,
        max_len: 16_000 * 30,
        validity: Some(2.0),
        about: "one utterance, 16 kHz mono; empty while the controller guards it",
    },
    KeySpec {
        name: AUDIO_CANDIDATE,
        kind: ValueKind::Audio,
        max_len: 16_000 * 30,
        // Confirmed (0.3 s) or superseded well within this.
        validity: Some(1.0),
        about: "an utterance whose pause has begun but is not yet confirmed, 16 kHz mono",
    },
    KeySpec {
        name: TEXT,
        kind: ValueKind::Text,
        max_len: 1000,
        validity: Some(1.0),
        about: "transcript of the last utterance",
    },
    KeySpec {
        name: NAME,
        kind: ValueKind::Text,
        max_len: 200,
        validity: Some(2.0),
        about: "the name the robot last said",
    },
    KeySpec {
        name: SPEAKING,
        kind: ValueKind::Bool,
        max_len: 1,
        validity: None,
        about: "true while the robot speaks",
    },
    KeySpec {
        name: FACE,
        kind: ValueKind::Face,
        max_len: 2,
        // A few of the lips agent's 0.25 s ticks, so the face goes soon after that agent does.
        validity: Some(1.0),
        about: "mouth state and expression",
    },
    KeySpec {
        name: DIALOGUE,
        kind: ValueKind::Text,
        max_len: 1000,
        validity: None,
        about: "last exchange as heard<TAB>replied",
    },
];

/// The declaration of `name`, if it is a system key.
pub const fn spec(name: &str) -> Option<&'static KeySpec> {
    let mut i = 0;
    while i < SYSTEM_KEYS.len() {
        if same_bytes(SYSTEM_KEYS[i].name.as_bytes(), name.as_bytes()) {
            return Some(&SYSTEM_KEYS[i]);
        }
        i += 1;
    }
    None
}

/// `==` on byte strings, which a `const fn` cannot call yet.
const fn same_bytes(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

/// The validity `name`'s writer uses, seconds: `None` for a key declared without expiry, or not declared.
pub const fn validity(name: &str) -> Option<f64> {
    match spec(name) {
        Some(s) => s.validity,
        None => None,
    }
}

/// The largest value `name` takes (bytes of text, elements of a payload), if it is a system key.
pub const fn max_len(name: &str) -> Option<usize> {
    match spec(name) {
        Some(s) => Some(s.max_len),
        None => None,
    }
}

/// [`validity`] for a key declared with one, for the constants and `--validity` defaults of its writers:
/// evaluated in a constant (`const { declared_validity(CAMERA) }`), a key without one fails the build.
///
/// # Panics
/// When `name` is not declared with a validity.
pub const fn declared_validity(name: &str) -> f64 {
    match validity(name) {
        Some(v) => v,
        None => panic!("the key is not declared with a validity"),
    }
}

/// [`max_len`] of a system key, for constants (`const { declared_max_len(TEXT) }`): evaluated in a constant,
/// an undeclared key fails the build.
///
/// # Panics
/// When `name` is not a system key.
pub const fn declared_max_len(name: &str) -> usize {
    match max_len(name) {
        Some(n) => n,
        None => panic!("the key is not a system key"),
    }
}

/// Why a write does not fit its key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyCheckError {
    /// The key holds another kind of value.
    #[error("wrong type for key {key:?}: it holds {expected}, not {given}")]
    WrongType {
        /// The key.
        key: String,
        /// What it holds.
        expected: &'static str,
        /// What was written.
        given: &'static str,
    },
    /// The value is larger than the key allows.
    #[error("value too large for key {key:?}: {len} > {max} {unit}")]
    TooLarge {
        /// The key.
        key: String,
        /// Given length.
        len: usize,
        /// Allowed length.
        max: usize,
        /// Bytes or elements.
        unit: &'static str,
    },
}

/// Checks a write of `kind` with `len` (bytes of text, elements of a payload) against the declaration of `key`,
/// if it has one. Writing nothing (invalidating) fits every key.
pub fn check(
    key: &str,
    kind: ValueKind,
    len: usize,
    elem_bytes: usize,
) -> Result<(), KeyCheckError> {
    if kind == ValueKind::Nothing {
        return Ok(());
    }
    match spec(key) {
        Some(s) => {
            if s.kind != kind {
                return Err(KeyCheckError::WrongType {
                    key: key.to_owned(),
                    expected: s.kind.name(),
                    given: kind.name(),
                });
            }
            let limited = matches!(kind, ValueKind::Text) || kind.is_payload();
            if limited && len > s.max_len {
                return Err(KeyCheckError::TooLarge {
                    key: key.to_owned(),
                    len,
                    max: s.max_len,
                    unit: if kind.is_payload() {
                        "elements"
                    } else {
                        "bytes"
                    },
                });
            }
            Ok(())
        }
        None if kind.is_payload() && len.saturating_mul(elem_bytes) > MAX_PAYLOAD_BYTES => {
            Err(KeyCheckError::TooLarge {
                key: key.to_owned(),
                len: len.saturating_mul(elem_bytes),
                max: MAX_PAYLOAD_BYTES,
                unit: "bytes",
            })
        }
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn declared_keys_check_kind_and_size() {
        assert!(check(TEXT, ValueKind::Text, 10, 1).is_ok());
        assert!(matches!(
            check(TEXT, ValueKind::Int, 8, 1),
            Err(KeyCheckError::WrongType { .. })
        ));
        assert!(matches!(
            check(TEXT, ValueKind::Text, 1001, 1),
            Err(KeyCheckError::TooLarge { .. })
        ));
        assert!(matches!(
            check(CAMERA, ValueKind::Int, 8, 1),
            Err(KeyCheckError::WrongType { .. })
        ));
        assert!(check(CAMERA, ValueKind::Nothing, 0, 1).is_ok());
        assert!(check("anything", ValueKind::Float, 8, 1).is_ok());
        assert!(check("stress/0", ValueKind::Frame, MAX_PAYLOAD_BYTES + 1, 1).is_err());
    }

    #[test]
    fn validities_and_sizes_come_from_the_declarations() {
        assert_eq!(validity(CAMERA), Some(0.1));
        assert_eq!(validity(SPEAKING), None);
        assert_eq!(validity("anything"), None);
        assert_eq!(max_len(TEXT), Some(1000));
        assert_eq!(max_len("anything"), None);
        const FACE_VALIDITY: f64 = declared_validity(FACE);
        assert_eq!(FACE_VALIDITY, 1.0);
        assert_eq!(declared_max_len(DIALOGUE), 1000);
        for s in SYSTEM_KEYS {
            assert_eq!(spec(s.name), Some(s));
        }
        assert_eq!(spec("camer"), None);
        assert_eq!(spec("cameras"), None);
    }

    #[test]
    #[should_panic(expected = "not declared with a validity")]
    fn a_key_without_expiry_has_no_declared_validity() {
        declared_validity(std::hint::black_box(DIALOGUE));
    }

    #[test]
    fn names_are_unique() {
        for (i, a) in SYSTEM_KEYS.iter().enumerate() {
            assert!(SYSTEM_KEYS[i + 1..].iter().all(|b| b.name != a.name));
        }
    }
}
