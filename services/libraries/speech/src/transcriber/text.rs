//! The text of a decoded utterance: its tokens' bytes as text, without non-speech annotations and loops.

/// The text of `tokens`, decoded from all their bytes at once: tokens split multi-byte characters.
pub(super) fn text_of(tokens: &[(i32, Vec<u8>)]) -> String {
    let bytes: Vec<u8> = tokens.iter().flat_map(|(_, b)| b.iter().copied()).collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// Reduces a decoder loop ("What is this? What is this? What is") to its first period.
///
/// Words are compared without case and punctuation; the text is a loop when some prefix of at most half the
/// words, repeated, reproduces every following word (the last repetition may be cut short) and the repetitions
/// cover at least three words: "no, no" and "bye bye bye" are speech.
pub(super) fn collapse_repetition(text: &str) -> String {
    let words: Vec<&str> = text.split_whitespace().collect();
    let key = |w: &str| -> String {
        w.chars()
            .filter(|c| c.is_alphanumeric())
            .flat_map(char::to_lowercase)
            .collect()
    };
    let keys: Vec<String> = words.iter().map(|w| key(w)).collect();
    for period in 1..=keys.len() / 2 {
        if keys.len() - period >= 3 && (period..keys.len()).all(|i| keys[i] == keys[i % period]) {
            let kept = words[..period].join(" ");
            tracing::debug!(original = text, kept, "collapsed a repeating transcript");
            return kept;
        }
    }
    text.to_owned()
}

/// Removes Whisper's non-speech annotations (`[BLANK_AUDIO]`, `(music)`, `*coughs*`) and trims.
pub(super) fn strip_annotations(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut closing: Option<char> = None;
    for c in text.chars() {
        match closing {
            Some(end) if c == end => closing = None,
            Some(_) => {}
            None => match c {
                '[' => closing = Some(']'),
                '(' => closing = Some(')'),
                '*' => closing = Some('*'),
                _ => out.push(c),
            },
        }
    }
    out.split_whitespace().collect::<Vec<_>>().join(" ")
}
