//! The spoken command grammar of whatisthis: one transcript, as Whisper writes it, in; one [`Command`] out.
//!
//! It is pure text processing for the controller: it must never touch the memory, the blackboard, files or
//! the clock, and it must never panic, whatever the bytes ([`parse_bytes`]).
//!
//! # Rules
//!
//! 1. **Input.** Text longer than [`MAX_TEXT_BYTES`] is ignored unread ([`Ignored::TooLong`]): one utterance cut
//!    at a pause is a few hundred bytes, and anything larger is a fault upstream. [`parse_bytes`] decodes
//!    invalid UTF-8 lossily (each broken sequence becomes U+FFFD, which separates words like punctuation),
//!    because Whisper's tokens can split a multi-byte character and one broken character should not cost the
//!    whole utterance.
//! 2. **Words.** Lower-cased; apostrophes (also `’`) and hyphens are kept inside words; text in `[...]`,
//!    `(...)`, `{...}` (Whisper's `[BLANK_AUDIO]`, `(music)`) is dropped. `. ! ; …` end a sentence, `?` ends a
//!    question, `, : – —` and the word "but" separate clauses. Hesitations ("um", "uh", "hmm", …) are removed
//!    everywhere, a word said twice in a row counts once, and a clause ending in "is", "this", an article, … is
//!    joined to the next one, so "This is, um, a coffee mug." is "this is a coffee mug".
//! 3. **Openers** such as "okay", "so", "well", "please", "I think", "can you" are skipped at the start of a
//!    clause. "no", "nope", "nah", "wrong", "actually", "incorrect" at the start of a clause, whole clauses such
//!    as "that's wrong" or "not a cup", and denials such as "this is not a cup" / "it isn't a cup" are
//!    *negations*.
//! 4. **Ask:** a clause containing "what is this/that/it", "what's this", "what do you call this", "do you know
//!    what this is", …; or a question "Is this a cup?" / "This?"; never "what is a cup?".
//! 5. **Teach:** a clause starting "this is", "it's", "that's", "these are", "here is", "this one is", "it's
//!    called", "call it", "its name is", …, followed by the name up to the end of the clause (trailing
//!    "please", "okay", "I think", "too", … dropped). Without an article or possessive the first word must not
//!    be a pronoun, adverb, common adjective or participle: "this is cup" teaches "cup", "this is great",
//!    "it's raining", "that's it" are remarks. "it's a bit heavy", "that's a good idea" are remarks too.
//!    A teaching clause in a sentence that ends with "?" is not a teaching ("This is a cup, isn't it?"):
//!    [`Ignored::Question`].
//! 6. **Correct:** a teaching with a negation anywhere in the utterance ("No, this is a bottle.", "It's a
//!    bottle, not a cup.", "That's wrong. It's a bottle."), or a negation followed by a bare phrase with an
//!    article ("No, a bottle.", "It's not a cup but a bottle.").
//! 7. **Forget:** "forget X", "forget about X", "forget the name X", "unlearn X"; "forget everything", "forget
//!    all (the names)" is [`Command::ForgetAll`]; "forget it" / "forget that" (an idiom) is ignored.
//! 8. **Names** are normalised once, by [`normalise_name`]: case, articles and possessives, punctuation,
//!    whitespace; at most [`MAX_NAME_CHARS`] characters and [`MAX_NAME_WORDS`] words, longer names are rejected
//!    ([`Ignored::NameTooLong`]), never cut.
//! 9. **One utterance, one command.** Two different names taught in one utterance, or a forget mixed with
//!    anything else, is [`Ignored::Ambiguous`]: a wrong association is worse than asking again. A teaching
//!    wins over a question in the same utterance ("What is this? It's a cup." teaches "cup").

mod clause;
mod lexer;
mod name;

pub use name::{normalise_name, Name, NameError, MAX_NAME_CHARS, MAX_NAME_WORDS};

use clause::{classify, Clause, DETERMINERS, HESITATIONS};
use lexer::{tokenise, Token};

/// The longest transcript read, in bytes; longer ones are ignored unread.
pub const MAX_TEXT_BYTES: usize = 4096;

/// What the user asked the robot to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Command {
    /// Associate `name` with the object in view ("This is a cup.").
    Teach {
        /// The normalised name.
        name: Name,
    },
    /// The last answer was wrong; the object in view is `name` ("No, this is a bottle.").
    Correct {
        /// The normalised name.
        name: Name,
    },
    /// Say what the object in view is ("What is this?").
    Ask,
    /// Remove every association of `name` ("Forget the cup.").
    Forget {
        /// The normalised name.
        name: Name,
    },
    /// Remove every association ("Forget everything.").
    ForgetAll,
    /// Not a command for the robot; `reason` says why, for the log.
    Ignore {
        /// Why nothing is to be done.
        reason: Ignored,
    },
}

/// Why a transcript is not a command.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Ignored {
    /// No words at all (silence, punctuation, `[BLANK_AUDIO]`).
    #[error("no words")]
    Empty,
    /// More than [`MAX_TEXT_BYTES`] bytes.
    #[error("transcript of {bytes} bytes is longer than {MAX_TEXT_BYTES} bytes; not read")]
    TooLong {
        /// The transcript's length in bytes.
        bytes: usize,
    },
    /// Words, but no command in them.
    #[error("not a command")]
    NotACommand,
    /// A teaching or forgetting phrase without a usable name ("this is my", "forget it").
    #[error("no name given")]
    NoName,
    /// The name is too long to be a name.
    #[error("name too long: {chars} characters in {words} words (at most {MAX_NAME_CHARS} and {MAX_NAME_WORDS})")]
    NameTooLong {
        /// Characters after normalisation.
        chars: usize,
        /// Words after normalisation.
        words: usize,
    },
    /// A teaching phrase said as a question ("This is a cup?").
    #[error("a name said as a question")]
    Question,
    /// Several names, or a forget together with another command.
    #[error("more than one command in one utterance")]
    Ambiguous,
}

/// Parses raw transcript bytes; invalid UTF-8 is decoded lossily (see the crate rules).
pub fn parse_bytes(bytes: &[u8]) -> Command {
    if bytes.len() > MAX_TEXT_BYTES {
        return ignore(Ignored::TooLong { bytes: bytes.len() });
    }
    parse(&String::from_utf8_lossy(bytes))
}

/// Parses one transcript into a command (see the crate rules).
pub fn parse(text: &str) -> Command {
    if text.len() > MAX_TEXT_BYTES {
        return ignore(Ignored::TooLong { bytes: text.len() });
    }
    let mut clauses: Vec<Judged> = Vec::new();
    let mut sentence: Vec<Vec<String>> = vec![Vec::new()];
    let mut any_word = false;
    for token in tokenise(text) {
        match token {
            Token::Word(w) => {
                if !HESITATIONS.contains(&w.as_str()) {
                    any_word = true;
                    if let Some(clause) = sentence.last_mut() {
                        clause.push(w);
                    }
                }
            }
            Token::Comma => sentence.push(Vec::new()),
            Token::Stop { question } => {
                finish_sentence(
                    std::mem::replace(&mut sentence, vec![Vec::new()]),
                    question,
                    &mut clauses,
                );
            }
        }
    }
    finish_sentence(sentence, false, &mut clauses);
    if !any_word {
        return ignore(Ignored::Empty);
    }
    judge(&clauses)
}

fn ignore(reason: Ignored) -> Command {
    Command::Ignore { reason }
}

/// Words after which a clause cannot end, so a comma there is a pause, not a boundary ("this is, um, a cup").
const DANGLING: &[&str] = &[
    "is", "it's", "that's", "this", "that", "called", "named", "what", "what's", "forget", "about",
    "call", "are",
];

fn finish_sentence(parts: Vec<Vec<String>>, question: bool, out: &mut Vec<Judged>) {
    let mut merged: Vec<Vec<String>> = Vec::new();
    for part in parts.into_iter().filter(|p| !p.is_empty()) {
        let joins = merged
            .last()
            .and_then(|c| c.last())
            .is_some_and(|w| DANGLING.contains(&w.as_str()) || DETERMINERS.contains(&w.as_str()));
        match merged.last_mut() {
            Some(previous) if joins => previous.extend(part),
            _ => merged.push(part),
        }
    }
    for mut words in merged {
        words.dedup();
        let words: Vec<&str> = words.iter().map(String::as_str).collect();
        for clause in split_clauses(&words) {
            let (clause, negated) = classify(clause, question);
            out.push(Judged {
                clause,
                negated,
                question,
            });
        }
    }
}

/// Words that start a new clause after "and" ("this is a cup and this is a bottle"); otherwise "and" belongs to
/// the name ("cup and saucer").
const AND_STARTERS: &[&str] = &[
    "this", "that", "it", "it's", "that's", "these", "those", "what", "what's", "here's",
];

/// Splits a clause at "but", and at "and" before a new subject.
fn split_clauses<'a, 'w>(words: &'a [&'w str]) -> Vec<&'a [&'w str]> {
    let mut parts = Vec::new();
    let mut start = 0;
    for i in 0..words.len() {
        let next_starts = words.get(i + 1).is_some_and(|w| AND_STARTERS.contains(w));
        if words[i] == "but" || (words[i] == "and" && next_starts) {
            parts.push(&words[start..i]);
            start = i + 1;
        }
    }
    parts.push(&words[start..]);
    parts.retain(|p| !p.is_empty());
    parts
}

/// One classified clause and the context it was said in.
struct Judged {
    clause: Clause,
    /// The clause opened with a negation word.
    negated: bool,
    /// Its sentence ended with "?".
    question: bool,
}

/// Decides what the clauses of one utterance mean together (rules 6 and 9).
fn judge(clauses: &[Judged]) -> Command {
    let mut names: Vec<&Name> = Vec::new();
    let mut forgets: Vec<Command> = Vec::new();
    let mut negated = false;
    let mut asked = false;
    let mut reason = Ignored::NotACommand;
    for Judged {
        clause,
        negated: opened_negated,
        question,
    } in clauses
    {
        negated |= *opened_negated;
        match clause {
            Clause::Teach(_) if *question => reason = Ignored::Question,
            Clause::Teach(name) => names.push(name),
            Clause::Phrase(name) if negated => names.push(name),
            Clause::Phrase(_) | Clause::Other => {}
            Clause::Negation => negated = true,
            Clause::Ask => asked = true,
            Clause::Forget(name) => forgets.push(Command::Forget { name: name.clone() }),
            Clause::ForgetAll => forgets.push(Command::ForgetAll),
            Clause::BadName(NameError::Empty) => reason = Ignored::NoName,
            Clause::BadName(NameError::TooLong { chars, words }) => {
                reason = Ignored::NameTooLong {
                    chars: *chars,
                    words: *words,
                }
            }
        }
    }
    names.sort();
    names.dedup();
    if let Some(first) = forgets.first() {
        let agree = forgets.iter().all(|f| f == first);
        return if agree && names.is_empty() && !asked {
            first.clone()
        } else {
            ignore(Ignored::Ambiguous)
        };
    }
    match names.as_slice() {
        [] if asked => Command::Ask,
        [] => ignore(reason),
        [name] if negated => Command::Correct {
            name: (*name).clone(),
        },
        [name] => Command::Teach {
            name: (*name).clone(),
        },
        _ => ignore(Ignored::Ambiguous),
    }
}

#[cfg(test)]
mod tests;
