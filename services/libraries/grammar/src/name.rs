//! The one place where a spoken name becomes the name the memory stores.

use crate::lexer;
use std::fmt;

/// The longest name accepted, in characters (Unicode scalar values) after normalisation.
///
/// Object names are a few words; a longer "name" is a transcription run-away (Whisper repeating itself) or a
/// sentence that is not a name, and storing it would make the robot read it back in full.
pub const MAX_NAME_CHARS: usize = 64;

/// The most words a name may have after normalisation ("red coffee mug with handle" is five).
pub const MAX_NAME_WORDS: usize = 6;

/// Leading words removed from a name: articles and possessives ("my phone" and "the phone" are one name).
const DETERMINERS: &[&str] = &[
    "a", "an", "the", "my", "your", "our", "his", "her", "their", "some",
];

/// A normalised object name: lower case, words of letters and digits (inner `'` and `-` kept) separated by
/// single spaces, no leading article or possessive, 1 to [`MAX_NAME_CHARS`] characters. Only
/// [`normalise_name`] makes one, so two spellings of the same spoken name always compare equal.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Name(String);

impl Name {
    /// The name as text, e.g. `"coffee mug"`.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The name as an owned string.
    pub fn into_string(self) -> String {
        self.0
    }
}

impl fmt::Display for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl AsRef<str> for Name {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

/// Why some text cannot be a name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    /// Nothing is left once punctuation, articles and possessives are removed.
    #[error("no name given (only articles, possessives or punctuation)")]
    Empty,
    /// Longer than [`MAX_NAME_CHARS`] characters or [`MAX_NAME_WORDS`] words.
    #[error(
        "name too long: {chars} characters in {words} words (at most {MAX_NAME_CHARS} characters and \
         {MAX_NAME_WORDS} words)"
    )]
    TooLong {
        /// Characters after normalisation.
        chars: usize,
        /// Words after normalisation.
        words: usize,
    },
}

/// Normalises a spoken or typed name: lower case; punctuation removed (apostrophes and hyphens inside a word
/// kept: "t-shirt", "john's cup"); text in brackets removed; leading articles and possessives (a, an, the, my,
/// your, our, his, her, their, some) removed; whitespace collapsed. Names over [`MAX_NAME_CHARS`] characters or
/// [`MAX_NAME_WORDS`] words are rejected, not cut, because a cut name would be a different, wrong name.
pub fn normalise_name(raw: &str) -> Result<Name, NameError> {
    let words = lexer::words(raw);
    let start = words
        .iter()
        .position(|w| !DETERMINERS.contains(&w.as_str()))
        .unwrap_or(words.len());
    let words = &words[start..];
    if words.is_empty() {
        return Err(NameError::Empty);
    }
    let name = words.join(" ");
    let chars = name.chars().count();
    if chars > MAX_NAME_CHARS || words.len() > MAX_NAME_WORDS {
        return Err(NameError::TooLong {
            chars,
            words: words.len(),
        });
    }
    Ok(Name(name))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalises_case_articles_possessives_punctuation() {
        for (raw, want) in [
            ("Cup", "cup"),
            ("a cup.", "cup"),
            ("  The   Coffee\tMug!! ", "coffee mug"),
            ("my phone", "phone"),
            ("an apple?", "apple"),
            ("your T-shirt", "t-shirt"),
            ("John's cup", "john's cup"),
            ("Café au lait", "café au lait"),
            ("\"bottle\"", "bottle"),
        ] {
            assert_eq!(
                normalise_name(raw).map(Name::into_string),
                Ok(want.to_string()),
                "{raw}"
            );
        }
    }

    #[test]
    fn normalising_twice_changes_nothing() {
        let once = normalise_name("The Big, RED mug").unwrap();
        assert_eq!(normalise_name(once.as_str()).unwrap(), once);
    }

    #[test]
    fn empty_and_long_names_are_rejected() {
        assert_eq!(normalise_name(""), Err(NameError::Empty));
        assert_eq!(normalise_name(" the ... "), Err(NameError::Empty));
        let long = "x".repeat(1000);
        assert_eq!(
            normalise_name(&long),
            Err(NameError::TooLong {
                chars: 1000,
                words: 1
            })
        );
        assert!(matches!(
            normalise_name("one two three four five six seven"),
            Err(NameError::TooLong { words: 7, .. })
        ));
        let just_fits = "y".repeat(MAX_NAME_CHARS);
        assert!(normalise_name(&just_fits).is_ok());
    }
}
