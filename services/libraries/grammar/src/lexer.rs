//! Splits a transcript into lower-case words and the punctuation that separates clauses and sentences.
//!
//! This is the only place that decides which characters belong to a word, so the command matcher and the name
//! normaliser (`crate::name`) can never disagree about it.

/// One piece of a transcript.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Token {
    /// A lower-case word: letters and digits, with apostrophes and hyphens kept only inside it.
    Word(String),
    /// A clause separator inside a sentence (`,`, `:`, dashes).
    Comma,
    /// The end of a sentence; `true` when it ended with a question mark.
    Stop { question: bool },
}

/// Apostrophe look-alikes that Whisper and keyboards produce; all become `'`.
fn is_apostrophe(c: char) -> bool {
    matches!(
        c,
        '\'' | '\u{2019}' | '\u{2018}' | '\u{02BC}' | '`' | '\u{00B4}'
    )
}

/// Tokenises `text`. Text inside `[...]`, `(...)` and `{...}` is dropped: Whisper writes non-speech there
/// (`[BLANK_AUDIO]`, `(music)`), and it is never something the user said.
pub(crate) fn tokenise(text: &str) -> Vec<Token> {
    let chars: Vec<char> = text.chars().collect();
    let mut tokens = Vec::new();
    let mut word = String::new();
    let mut depth = 0usize;
    for (i, &c) in chars.iter().enumerate() {
        let next = chars.get(i + 1).copied();
        if depth > 0 {
            match c {
                '[' | '(' | '{' => depth += 1,
                ']' | ')' | '}' => depth -= 1,
                _ => {}
            }
            continue;
        }
        if c.is_alphanumeric() {
            // Only the letters of the lower case: 'İ' lowers to 'i' and a combining dot, which is no word
            // character, so keeping it would make a normalised name split differently when read again.
            word.extend(c.to_lowercase().filter(|l| l.is_alphanumeric()));
            continue;
        }
        let inside_word = !word.is_empty() && next.is_some_and(char::is_alphanumeric);
        match c {
            _ if is_apostrophe(c) && inside_word => word.push('\''),
            '-' if inside_word => word.push('-'),
            // Decimal numbers ("3.5") stay one word.
            '.' if inside_word && word.ends_with(|d: char| d.is_ascii_digit()) => word.push('.'),
            '[' | '(' | '{' => {
                flush(&mut word, &mut tokens);
                depth = 1;
            }
            '.' | '!' | ';' | '\u{2026}' => {
                flush(&mut word, &mut tokens);
                tokens.push(Token::Stop { question: false });
            }
            '?' => {
                flush(&mut word, &mut tokens);
                tokens.push(Token::Stop { question: true });
            }
            ',' | ':' | '\u{2014}' | '\u{2013}' | '-' => {
                flush(&mut word, &mut tokens);
                tokens.push(Token::Comma);
            }
            _ => flush(&mut word, &mut tokens),
        }
    }
    flush(&mut word, &mut tokens);
    tokens
}

fn flush(word: &mut String, tokens: &mut Vec<Token>) {
    if !word.is_empty() {
        tokens.push(Token::Word(std::mem::take(word)));
    }
}

/// The words of `text`, punctuation dropped.
pub(crate) fn words(text: &str) -> Vec<String> {
    tokenise(text)
        .into_iter()
        .filter_map(|t| match t {
            Token::Word(w) => Some(w),
            _ => None,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn w(s: &str) -> Token {
        Token::Word(s.to_string())
    }

    #[test]
    fn punctuation_becomes_separators() {
        assert_eq!(
            tokenise("No, it\u{2019}s a T-shirt?"),
            vec![
                w("no"),
                Token::Comma,
                w("it's"),
                w("a"),
                w("t-shirt"),
                Token::Stop { question: true }
            ]
        );
    }

    #[test]
    fn bracketed_annotations_are_dropped() {
        assert_eq!(words("[BLANK_AUDIO] This (music) is"), vec!["this", "is"]);
        assert_eq!(words("cup [unclosed"), vec!["cup"]);
    }

    #[test]
    fn lower_case_is_letters_only() {
        assert_eq!(words("İstanbul"), vec!["istanbul"]);
        assert_eq!(words("istanbul"), words("İstanbul"));
    }

    #[test]
    fn decimals_and_trailing_apostrophes() {
        assert_eq!(words("3.5 dogs' 'quoted'"), vec!["3.5", "dogs", "quoted"]);
    }
}
