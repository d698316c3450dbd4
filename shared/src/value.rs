//! Small values: the ones stored inline in the daemon's table (numbers, flags, text, the face), as opposed to
//! payloads (frames, features, audio) that travel over their own zero-copy channels.

use std::fmt;

use iceoryx2::prelude::ZeroCopySend;

/// Largest encoded small value in bytes.
pub const SMALL_VALUE_MAX: usize = 1024;

/// What an entry holds. Stored as one byte in entry headers and requests.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ValueKind {
    /// No value: the entry is invalid.
    Nothing = 0,
    /// `true` / `false`.
    Bool = 1,
    /// A signed 64-bit integer.
    Int = 2,
    /// A 64-bit float.
    Float = 3,
    /// UTF-8 text.
    Text = 4,
    /// The robot's face ([`Face`]).
    Face = 5,
    /// A camera frame (payload channel).
    Frame = 16,
    /// A feature vector (payload channel).
    Features = 17,
    /// An audio chunk (payload channel).
    Audio = 18,
}

impl ValueKind {
    /// Decodes the stored byte; unknown bytes read as `Nothing`.
    pub fn from_u8(b: u8) -> Self {
        match b {
            1 => Self::Bool,
            2 => Self::Int,
            3 => Self::Float,
            4 => Self::Text,
            5 => Self::Face,
            16 => Self::Frame,
            17 => Self::Features,
            18 => Self::Audio,
            _ => Self::Nothing,
        }
    }

    /// Whether values of this kind travel as zero-copy payloads rather than inline.
    pub fn is_payload(self) -> bool {
        matches!(self, Self::Frame | Self::Features | Self::Audio)
    }

    /// A lower-case name for listings and errors.
    pub fn name(self) -> &'static str {
        match self {
            Self::Nothing => "none",
            Self::Bool => "bool",
            Self::Int => "int",
            Self::Float => "float",
            Self::Text => "text",
            Self::Face => "face",
            Self::Frame => "frame",
            Self::Features => "features",
            Self::Audio => "audio",
        }
    }

    /// Parses a kind name as written on a command line (`bool`, `int`, `float`, `text`, `face`).
    pub fn parse_small(name: &str) -> Option<Self> {
        match name {
            "bool" => Some(Self::Bool),
            "int" => Some(Self::Int),
            "float" => Some(Self::Float),
            "text" => Some(Self::Text),
            "face" => Some(Self::Face),
            _ => None,
        }
    }
}

/// How the mouth looks.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mouth {
    /// At rest, not speaking.
    Neutral = 0,
    /// Open (speaking).
    Open = 1,
    /// Closed (speaking, between syllables).
    Closed = 2,
}

/// The robot's face as the lips agent writes it and any front end draws it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Face {
    /// Mouth state.
    pub mouth: Mouth,
    /// Expression name index: 0 neutral, 1 happy, 2 puzzled.
    pub expression: u8,
}

impl Face {
    fn mouth_name(&self) -> &'static str {
        match self.mouth {
            Mouth::Neutral => "neutral",
            Mouth::Open => "open",
            Mouth::Closed => "closed",
        }
    }

    fn expression_name(&self) -> &'static str {
        match self.expression {
            1 => "happy",
            2 => "puzzled",
            _ => "neutral",
        }
    }
}

/// A small value as a program sees it.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    /// A flag.
    Bool(bool),
    /// An integer.
    Int(i64),
    /// A float.
    Float(f64),
    /// Text.
    Text(String),
    /// The face.
    Face(Face),
}

/// Encoded bytes of a small value, inline in shared memory.
#[repr(C)]
#[derive(Clone, Copy, ZeroCopySend)]
pub struct SmallValue {
    len: u32,
    bytes: [u8; SMALL_VALUE_MAX],
}

impl fmt::Debug for SmallValue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "SmallValue({} bytes)", self.len)
    }
}

/// Why a value could not be encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ValueError {
    /// The encoded value is longer than the limit.
    #[error("value of {len} bytes is larger than the maximum of {max} bytes")]
    TooLarge {
        /// Encoded length.
        len: usize,
        /// The limit that applied.
        max: usize,
    },
    /// A command-line value could not be read as the requested kind.
    #[error("cannot read {text:?} as {kind}")]
    Parse {
        /// The text given.
        text: String,
        /// The kind asked for.
        kind: &'static str,
    },
}

impl SmallValue {
    /// No bytes.
    pub const fn empty() -> Self {
        Self {
            len: 0,
            bytes: [0u8; SMALL_VALUE_MAX],
        }
    }

    /// The stored bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..(self.len as usize).min(SMALL_VALUE_MAX)]
    }

    /// Stores raw encoded bytes (as read back from a file); check them with [`Value::decode`].
    pub fn from_raw(b: &[u8]) -> Result<Self, ValueError> {
        if b.len() > SMALL_VALUE_MAX {
            return Err(ValueError::TooLarge {
                len: b.len(),
                max: SMALL_VALUE_MAX,
            });
        }
        let mut v = Self::empty();
        v.bytes[..b.len()].copy_from_slice(b);
        v.len = b.len() as u32;
        Ok(v)
    }
}

impl Value {
    /// The kind of this value.
    pub fn kind(&self) -> ValueKind {
        match self {
            Self::Bool(_) => ValueKind::Bool,
            Self::Int(_) => ValueKind::Int,
            Self::Float(_) => ValueKind::Float,
            Self::Text(_) => ValueKind::Text,
            Self::Face(_) => ValueKind::Face,
        }
    }

    /// Encodes the value for the table.
    pub fn encode(&self) -> Result<SmallValue, ValueError> {
        match self {
            Self::Bool(b) => SmallValue::from_raw(&[*b as u8]),
            Self::Int(i) => SmallValue::from_raw(&i.to_le_bytes()),
            Self::Float(x) => SmallValue::from_raw(&x.to_le_bytes()),
            Self::Text(s) => SmallValue::from_raw(s.as_bytes()),
            Self::Face(f) => SmallValue::from_raw(&[f.mouth as u8, f.expression]),
        }
    }

    /// Decodes a stored value; `None` if the kind is not a small value or the bytes do not fit it.
    pub fn decode(kind: ValueKind, v: &SmallValue) -> Option<Self> {
        let b = v.as_bytes();
        match kind {
            ValueKind::Bool => b.first().map(|&x| Self::Bool(x != 0)),
            ValueKind::Int => b.try_into().ok().map(|a| Self::Int(i64::from_le_bytes(a))),
            ValueKind::Float => b
                .try_into()
                .ok()
                .map(|a| Self::Float(f64::from_le_bytes(a))),
            ValueKind::Text => std::str::from_utf8(b)
                .ok()
                .map(|s| Self::Text(s.to_owned())),
            ValueKind::Face => match b {
                [m, e] => {
                    let mouth = match m {
                        1 => Mouth::Open,
                        2 => Mouth::Closed,
                        _ => Mouth::Neutral,
                    };
                    Some(Self::Face(Face {
                        mouth,
                        expression: *e,
                    }))
                }
                _ => None,
            },
            _ => None,
        }
    }

    /// Reads a command-line value. With `kind` given it must parse as that kind; without, the first of
    /// bool (`true`/`false`), int, float that fits is taken, else text.
    pub fn parse_cli(text: &str, kind: Option<ValueKind>) -> Result<Self, ValueError> {
        let fail = |kind: &'static str| ValueError::Parse {
            text: text.to_owned(),
            kind,
        };
        match kind {
            Some(ValueKind::Bool) => match text {
                "true" | "True" | "1" => Ok(Self::Bool(true)),
                "false" | "False" | "0" => Ok(Self::Bool(false)),
                _ => Err(fail("bool")),
            },
            Some(ValueKind::Int) => text.parse().map(Self::Int).map_err(|_| fail("int")),
            Some(ValueKind::Float) => text
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .map(Self::Float)
                .ok_or_else(|| fail("float")),
            Some(ValueKind::Text) => Ok(Self::Text(text.to_owned())),
            Some(ValueKind::Face) => {
                parse_face(text).ok_or_else(|| fail("face (e.g. mouth=open,expression=happy)"))
            }
            Some(_) => Err(fail("a small value kind")),
            None => Ok(match text {
                "true" | "True" => Self::Bool(true),
                "false" | "False" => Self::Bool(false),
                _ => {
                    if let Ok(i) = text.parse::<i64>() {
                        Self::Int(i)
                    } else if let Some(x) = text.parse::<f64>().ok().filter(|x| x.is_finite()) {
                        Self::Float(x)
                    } else {
                        Self::Text(text.to_owned())
                    }
                }
            }),
        }
    }
}

macro_rules! value_from {
    ($($t:ty => $v:expr),* $(,)?) => {
        $(impl From<$t> for Value {
            fn from(x: $t) -> Self {
                $v(x)
            }
        })*
    };
}

value_from! {
    bool => Value::Bool,
    i64 => Value::Int,
    f64 => Value::Float,
    String => Value::Text,
    Face => Value::Face,
}

impl From<i32> for Value {
    fn from(x: i32) -> Self {
        Value::Int(x.into())
    }
}

impl From<&str> for Value {
    fn from(x: &str) -> Self {
        Value::Text(x.to_owned())
    }
}

fn parse_face(text: &str) -> Option<Value> {
    let mut face = Face {
        mouth: Mouth::Neutral,
        expression: 0,
    };
    for part in text.split(',') {
        let (k, v) = part.split_once('=')?;
        match (k.trim(), v.trim()) {
            ("mouth", "neutral") => face.mouth = Mouth::Neutral,
            ("mouth", "open") => face.mouth = Mouth::Open,
            ("mouth", "closed") => face.mouth = Mouth::Closed,
            ("expression", "neutral") => face.expression = 0,
            ("expression", "happy") => face.expression = 1,
            ("expression", "puzzled") => face.expression = 2,
            _ => return None,
        }
    }
    Some(Value::Face(face))
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Bool(b) => write!(f, "{b}"),
            Self::Int(i) => write!(f, "{i}"),
            Self::Float(x) => write!(f, "{x}"),
            Self::Text(s) => f.write_str(s),
            Self::Face(face) => write!(
                f,
                "mouth={},expression={}",
                face.mouth_name(),
                face.expression_name()
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_round_trips() {
        let values = [
            Value::Bool(true),
            Value::Int(-7),
            Value::Float(0.5),
            Value::Text("a cup".into()),
            Value::Face(Face {
                mouth: Mouth::Open,
                expression: 1,
            }),
        ];
        for v in values {
            let enc = v.encode().unwrap();
            assert_eq!(Value::decode(v.kind(), &enc), Some(v));
        }
    }

    #[test]
    fn cli_values_are_guessed_or_forced() {
        assert_eq!(Value::parse_cli("2", None), Ok(Value::Int(2)));
        assert_eq!(Value::parse_cli("-1", None), Ok(Value::Int(-1)));
        assert_eq!(Value::parse_cli("1.5", None), Ok(Value::Float(1.5)));
        assert_eq!(Value::parse_cli("true", None), Ok(Value::Bool(true)));
        assert_eq!(Value::parse_cli("cup", None), Ok(Value::Text("cup".into())));
        assert_eq!(
            Value::parse_cli("2", Some(ValueKind::Text)),
            Ok(Value::Text("2".into()))
        );
        assert!(Value::parse_cli("x", Some(ValueKind::Int)).is_err());
        assert!(Value::parse_cli("nan", Some(ValueKind::Float)).is_err());
        assert!(Value::parse_cli("mouth=wide", Some(ValueKind::Face)).is_err());
        assert_eq!(
            Value::parse_cli("mouth=open,expression=happy", Some(ValueKind::Face))
                .unwrap()
                .to_string(),
            "mouth=open,expression=happy"
        );
    }

    #[test]
    fn oversized_text_is_refused() {
        let big = Value::Text("x".repeat(SMALL_VALUE_MAX + 1));
        assert!(matches!(big.encode(), Err(ValueError::TooLarge { .. })));
    }
}
