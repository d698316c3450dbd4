//! Entry key names: short, printable, fixed-size so they fit in shared memory.

use std::fmt;

use iceoryx2::prelude::ZeroCopySend;

/// Longest key name in bytes.
pub const MAX_KEY_LEN: usize = 64;

/// A key name stored inline: up to [`MAX_KEY_LEN`] bytes of ASCII letters, digits, `_ - . /`.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Eq, Hash, ZeroCopySend)]
pub struct KeyName {
    len: u8,
    bytes: [u8; MAX_KEY_LEN],
}

/// Why a key name was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// The name is empty.
    #[error("empty key name")]
    Empty,
    /// The name is longer than [`MAX_KEY_LEN`] bytes.
    #[error("key name {0:?}… is longer than {MAX_KEY_LEN} bytes")]
    TooLong(String),
    /// The name holds a character outside the allowed set.
    #[error("key name {0:?} may only hold ASCII letters, digits and _ - . /")]
    BadChar(String),
}

impl KeyName {
    /// Checks `name` and stores it.
    pub fn new(name: &str) -> Result<Self, KeyError> {
        if name.is_empty() {
            return Err(KeyError::Empty);
        }
        if name.len() > MAX_KEY_LEN {
            let shown: String = name.chars().take(MAX_KEY_LEN).collect();
            return Err(KeyError::TooLong(shown));
        }
        let allowed = |b: u8| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.' | b'/');
        if !name.bytes().all(allowed) {
            return Err(KeyError::BadChar(name.to_owned()));
        }
        let mut bytes = [0u8; MAX_KEY_LEN];
        bytes[..name.len()].copy_from_slice(name.as_bytes());
        Ok(Self {
            len: name.len() as u8,
            bytes,
        })
    }

    /// The empty name of an unused table slot.
    pub const fn empty() -> Self {
        Self {
            len: 0,
            bytes: [0u8; MAX_KEY_LEN],
        }
    }

    /// Whether this is the empty name of an unused slot.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The name as text. Bytes from shared memory are re-checked, so a torn or foreign value reads as "".
    pub fn as_str(&self) -> &str {
        let len = (self.len as usize).min(MAX_KEY_LEN);
        std::str::from_utf8(&self.bytes[..len]).unwrap_or("")
    }
}

impl fmt::Debug for KeyName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl fmt::Display for KeyName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A short fixed-size label (a writer's agent name), truncated to fit.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Eq, ZeroCopySend)]
pub struct Label {
    len: u8,
    bytes: [u8; 31],
}

impl Label {
    /// The empty label.
    pub const fn empty() -> Self {
        Self {
            len: 0,
            bytes: [0u8; 31],
        }
    }

    /// Stores `text`, cut at a character boundary to at most 31 bytes.
    pub fn new(text: &str) -> Self {
        let mut end = text.len().min(31);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let mut bytes = [0u8; 31];
        bytes[..end].copy_from_slice(&text.as_bytes()[..end]);
        Self {
            len: end as u8,
            bytes,
        }
    }

    /// The label as text ("" if the stored bytes are not UTF-8).
    pub fn as_str(&self) -> &str {
        let len = (self.len as usize).min(31);
        std::str::from_utf8(&self.bytes[..len]).unwrap_or("")
    }
}

impl Default for Label {
    fn default() -> Self {
        Self::empty()
    }
}

impl fmt::Debug for Label {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_names_round_trip_and_bad_ones_are_refused() {
        assert_eq!(KeyName::new("camera").unwrap().as_str(), "camera");
        assert_eq!(KeyName::new("a/b.c-d_1").unwrap().as_str(), "a/b.c-d_1");
        assert_eq!(KeyName::new(""), Err(KeyError::Empty));
        assert!(matches!(
            KeyName::new(&"k".repeat(65)),
            Err(KeyError::TooLong(_))
        ));
        assert!(KeyName::new(&"k".repeat(64)).is_ok());
        assert!(matches!(KeyName::new("a b"), Err(KeyError::BadChar(_))));
    }

    #[test]
    fn labels_are_cut_at_char_boundaries() {
        let l = Label::new(&"é".repeat(40));
        assert!(l.as_str().len() <= 31);
        assert!(l.as_str().chars().all(|c| c == 'é'));
    }
}
