//! Fuzz target of the command grammar: the controller hands `grammar::parse_bytes` whatever bytes the `text`
//! entry holds, so no input may panic, and every name a command carries must be one the memory can store as
//! it is. Cases: `PROPTEST_CASES` (256 by default; `scripts/fuzz` runs 1,000,000).

use grammar::{normalise_name, parse, parse_bytes, Command, Name, MAX_NAME_CHARS, MAX_NAME_WORDS};
use proptest::prelude::*;

/// Words the grammar gives a meaning to, so generated utterances reach its teaching, asking, negating and
/// forgetting rules instead of stopping at "not a command".
const GRAMMAR_WORDS: &[&str] = &[
    "this",
    "is",
    "a",
    "an",
    "the",
    "my",
    "it's",
    "that's",
    "these",
    "are",
    "here",
    "one",
    "called",
    "named",
    "call",
    "it",
    "its",
    "name",
    "what",
    "what's",
    "do",
    "you",
    "know",
    "no",
    "nope",
    "not",
    "isn't",
    "wrong",
    "actually",
    "forget",
    "about",
    "everything",
    "all",
    "unlearn",
    "but",
    "and",
    "please",
    "okay",
    "so",
    "well",
    "i",
    "think",
    "um",
    "uh",
    "hmm",
    "too",
    "cup",
    "bottle",
    "coffee",
    "mug",
    "great",
    "raining",
    "t-shirt",
    "john's",
    "3.5",
    "İstanbul",
    "Straße",
    "café",
    "ǅ",
    "ﬁ",
];

/// Separators and the characters the lexer treats specially.
const PUNCTUATION: &[&str] = &[
    " ",
    " ",
    " ",
    ",",
    ".",
    "?",
    "!",
    ";",
    ":",
    "…",
    "—",
    "–",
    "-",
    "'",
    "’",
    "`",
    "[",
    "]",
    "(",
    ")",
    "{",
    "}",
    "\"",
    "\t",
    "\n",
    "[BLANK_AUDIO]",
    "(music)",
    "\u{301}",
    "\u{200b}",
];

/// An utterance-like string: grammar words, punctuation and a few arbitrary words.
fn utterance() -> impl Strategy<Value = String> {
    let piece = prop_oneof![
        4 => proptest::sample::select(GRAMMAR_WORDS).prop_map(str::to_owned),
        3 => proptest::sample::select(PUNCTUATION).prop_map(str::to_owned),
        1 => "\\PC{1,12}",
        1 => "[a-zA-Z0-9'\\-]{1,20}",
    ];
    proptest::collection::vec(piece, 0..40).prop_map(|pieces| pieces.concat())
}

/// A command's name is one the memory can store and compare: non-empty, trimmed, single spaces, within the
/// limits, and normalising it again changes nothing (two spellings of one name must meet in one entry).
fn check_name(name: &Name) -> Result<(), TestCaseError> {
    let s = name.as_str();
    prop_assert!(!s.is_empty(), "empty name");
    prop_assert_eq!(s.trim(), s, "untrimmed name");
    prop_assert!(!s.contains("  "), "double space in {:?}", s);
    prop_assert!(s.chars().count() <= MAX_NAME_CHARS, "too long: {:?}", s);
    prop_assert!(
        s.split(' ').count() <= MAX_NAME_WORDS,
        "too many words: {:?}",
        s
    );
    let again = normalise_name(s);
    prop_assert_eq!(again.as_ref(), Ok(name), "not a fixed point");
    Ok(())
}

fn check_command(command: &Command) -> Result<(), TestCaseError> {
    match command {
        Command::Teach { name } | Command::Correct { name } | Command::Forget { name } => {
            check_name(name)
        }
        Command::Ask | Command::ForgetAll | Command::Ignore { .. } => Ok(()),
    }
}

proptest! {
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..5000)) {
        check_command(&parse_bytes(&bytes))?;
    }

    #[test]
    fn utterances_give_storable_names(text in utterance()) {
        let command = parse(&text);
        check_command(&command)?;
        // The controller's path (bytes) and the text path agree on valid UTF-8.
        prop_assert_eq!(parse_bytes(text.as_bytes()), command);
    }

    #[test]
    fn normalised_names_are_fixed_points(raw in utterance()) {
        if let Ok(name) = normalise_name(&raw) {
            check_name(&name)?;
        }
    }
}
