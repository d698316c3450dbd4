//! What one clause of a transcript says, before the utterance as a whole is judged (`crate::parse`).

use crate::name::{normalise_name, Name, NameError};

/// What one clause says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Clause {
    /// "this is a cup": a name for the object in view.
    Teach(Name),
    /// "a bottle": a bare noun phrase with an article; a name only after a negation.
    Phrase(Name),
    /// "no", "that's wrong", "this is not a cup": the previous answer was wrong.
    Negation,
    /// "what is this".
    Ask,
    /// "forget the cup".
    Forget(Name),
    /// "forget everything".
    ForgetAll,
    /// A teaching or forgetting pattern whose name was unusable.
    BadName(NameError),
    /// Anything else ("this is great", "hello").
    Other,
}

/// Hesitation sounds: removed wherever they occur; no object is called "um".
pub(crate) const HESITATIONS: &[&str] = &[
    "um", "umm", "ummm", "uh", "uhh", "uhm", "uhmm", "er", "erm", "err", "ah", "ahh", "eh", "hmm",
    "hmmm", "hm", "mm", "mmm", "mhm", "uh-huh",
];

/// Discourse openers skipped at the start of a clause ("Okay, so this is a cup").
const OPENERS: &[&str] = &[
    "let me see",
    "let's see",
    "i think",
    "i guess",
    "i believe",
    "i mean",
    "you know",
    "you see",
    "all right",
    "can you",
    "could you",
    "would you",
    "will you",
    "i want you to",
    "well",
    "so",
    "okay",
    "ok",
    "alright",
    "oh",
    "hey",
    "hi",
    "hello",
    "robot",
    "look",
    "see",
    "now",
    "and",
    "then",
    "please",
    "yeah",
    "yes",
];

/// Words that say the last answer was wrong when they open a clause ("No, this is a bottle").
const NEGATION_OPENERS: &[&str] = &["no", "nope", "nah", "wrong", "actually", "incorrect"];

/// Whole clauses that say the last answer was wrong.
const NEGATION_CLAUSES: &[&str] = &[
    "that's wrong",
    "that is wrong",
    "that's incorrect",
    "that is incorrect",
    "that's not right",
    "that is not right",
    "you're wrong",
    "you are wrong",
    "wrong answer",
    "not quite",
];

/// Questions about the object in view, found anywhere in a clause as consecutive words.
const ASK_PATTERNS: &[&str] = &[
    "what is this",
    "what's this",
    "whats this",
    "what is that",
    "what's that",
    "whats that",
    "what is it",
    "what's it",
    "whats it",
    "what are these",
    "what are those",
    "what're these",
    "what do you see",
    "what can you see",
    "what am i holding",
    "what am i showing",
    "what i'm holding",
    "what i'm showing",
    "what do i have",
    "what do you call this",
    "what do you call it",
    "what would you call this",
    "what is the name of this",
    "what's the name of this",
    "what is its name",
    "what's its name",
    "what thing is this",
    "what object is this",
    "which object is this",
    "do you know this",
    "do you recognize this",
    "do you recognise this",
    "what about this",
    "how about this",
];

/// Embedded questions ("do you know what this is"); not counted when the clause itself starts like a teaching
/// phrase ("it is what it is").
const EMBEDDED_ASK_PATTERNS: &[&str] = &["what this is", "what that is", "what it is"];

/// Openings that introduce a name ("this is", "it's called", "call it"), longest first where they overlap.
const TEACH_PREFIXES: &[&str] = &[
    "the name of this is",
    "you can call it",
    "this one is",
    "that one is",
    "this thing is",
    "this object is",
    "this item is",
    "this here is",
    "the object is",
    "its name is",
    "it's name is",
    "the name is",
    "we call it",
    "we call this",
    "i call it",
    "i call this",
    "this is",
    "it is",
    "that is",
    "these are",
    "those are",
    "they are",
    "here is",
    "call it",
    "call this",
    "name it",
    "name this",
    "this's",
    "it's",
    "its",
    "that's",
    "thats",
    "here's",
    "they're",
];

/// Openings that deny a name ("this isn't a cup").
const NEGATED_PREFIXES: &[&str] = &[
    "this isn't",
    "it isn't",
    "that isn't",
    "this isnt",
    "it isnt",
    "that isnt",
    "these aren't",
    "they aren't",
    "it ain't",
];

/// Words between the opening and the name that carry no meaning here ("this is also called a cup").
const NAME_LEAD_INS: &[&str] = &[
    "called",
    "named",
    "also",
    "actually",
    "really",
    "just",
    "obviously",
    "definitely",
    "probably",
    "clearly",
    "simply",
    "still",
];

/// Words that end a clause without being part of the name ("this is a cup, I think" without the comma).
const NAME_TAILS: &[&str] = &[
    "by the way",
    "i think",
    "i guess",
    "i believe",
    "you know",
    "thank you",
    "as well",
    "please",
    "okay",
    "ok",
    "now",
    "here",
    "there",
    "too",
    "again",
    "then",
    "right",
    "yeah",
    "thanks",
    "alright",
    "robot",
];

/// Articles and possessives: a name after one of these is a noun phrase.
pub(crate) const DETERMINERS: &[&str] = &[
    "a", "an", "the", "my", "your", "our", "his", "her", "their", "some",
];

/// First words that make "this is X" a remark, not a name, when no article precedes them: pronouns,
/// adverbs, common adjectives and participles ("this is great", "it's raining", "that's it").
const NOT_A_NAME: &[&str] = &[
    "it",
    "this",
    "that",
    "these",
    "those",
    "what",
    "who",
    "how",
    "why",
    "where",
    "when",
    "which",
    "me",
    "you",
    "him",
    "her",
    "them",
    "us",
    "mine",
    "yours",
    "ours",
    "hers",
    "theirs",
    "myself",
    "yourself",
    "so",
    "very",
    "really",
    "too",
    "quite",
    "pretty",
    "rather",
    "not",
    "no",
    "never",
    "all",
    "nothing",
    "something",
    "everything",
    "anything",
    "none",
    "here",
    "there",
    "now",
    "today",
    "tomorrow",
    "yesterday",
    "over",
    "done",
    "finished",
    "gone",
    "going",
    "gonna",
    "getting",
    "coming",
    "raining",
    "snowing",
    "working",
    "happening",
    "been",
    "got",
    "broken",
    "ready",
    "true",
    "false",
    "right",
    "wrong",
    "correct",
    "incorrect",
    "good",
    "great",
    "nice",
    "cool",
    "awesome",
    "amazing",
    "fantastic",
    "wonderful",
    "perfect",
    "fine",
    "okay",
    "ok",
    "bad",
    "terrible",
    "awful",
    "horrible",
    "interesting",
    "boring",
    "fun",
    "funny",
    "weird",
    "strange",
    "odd",
    "crazy",
    "silly",
    "stupid",
    "easy",
    "hard",
    "difficult",
    "simple",
    "important",
    "possible",
    "impossible",
    "enough",
    "big",
    "small",
    "tiny",
    "huge",
    "large",
    "heavy",
    "hot",
    "cold",
    "warm",
    "wet",
    "dry",
    "new",
    "old",
    "beautiful",
    "ugly",
    "cute",
    "lovely",
    "clean",
    "dirty",
    "empty",
    "full",
    "open",
    "closed",
    "same",
    "different",
    "better",
    "worse",
    "best",
    "worst",
    "like",
    "about",
    "because",
    "for",
    "from",
    "to",
    "in",
    "on",
    "at",
    "of",
    "with",
    "by",
    "as",
    "time",
    "late",
    "early",
    "off",
    "out",
    "up",
    "down",
    "exciting",
    "delicious",
    "tasty",
    "expensive",
    "cheap",
    "sure",
    "certain",
    "supposed",
    "probably",
    "weird",
    "fascinating",
    "lovely",
    "obvious",
    "useless",
    "useful",
    "mine",
    "yes",
    "yeah",
];

/// Noun phrases that follow "it's a" in remarks rather than names ("it's a bit heavy", "that's a good idea").
const NOT_A_NAME_AFTER_ARTICLE: &[&str] = &[
    "lot", "bit", "little", "shame", "pity", "mess", "joke", "problem", "mistake", "question",
    "miracle", "surprise", "good", "great", "nice", "bad", "pleasure",
];

// The tables above write each phrase as its words one space apart; a clause is a slice of words.

/// Whether `words` are exactly the words of `phrase`.
fn is_phrase(words: &[&str], phrase: &str) -> bool {
    words.iter().copied().eq(phrase.split(' '))
}

/// How many words `phrase` has, when `words` start with them.
fn leading(words: &[&str], phrase: &str) -> Option<usize> {
    let n = phrase.split(' ').count();
    (words.len() >= n && is_phrase(&words[..n], phrase)).then_some(n)
}

/// How many words `phrase` has, when `words` end with them.
fn trailing(words: &[&str], phrase: &str) -> Option<usize> {
    let n = phrase.split(' ').count();
    (words.len() >= n && is_phrase(&words[words.len() - n..], phrase)).then_some(n)
}

/// Whether the words of `phrase` stand anywhere in `words`, one after another.
fn contains_phrase(words: &[&str], phrase: &str) -> bool {
    words
        .windows(phrase.split(' ').count())
        .any(|w| is_phrase(w, phrase))
}

/// Classifies one clause (`words`, lower case, hesitations already removed); `question` says whether its
/// sentence ended with a question mark. The flag says whether the clause opened with a negation word ("No this
/// is a bottle" without the comma).
pub(crate) fn classify(words: &[&str], question: bool) -> (Clause, bool) {
    let (words, negated) = strip_openers(words);
    (classify_rest(words, question, negated), negated)
}

fn classify_rest(words: &[&str], question: bool, negated: bool) -> Clause {
    if words.is_empty() {
        return if negated {
            Clause::Negation
        } else {
            Clause::Other
        };
    }
    if NEGATION_CLAUSES.iter().any(|p| is_phrase(words, p)) || words[0] == "not" {
        return Clause::Negation;
    }
    if let Some(clause) = forget(words) {
        return clause;
    }
    if is_ask(words, question) {
        return Clause::Ask;
    }
    if let Some(clause) = teach(words) {
        return clause;
    }
    if DETERMINERS[..3].contains(&words[0]) {
        if let Ok(name) = normalise_name(&name_words(words).join(" ")) {
            return Clause::Phrase(name);
        }
    }
    if negated {
        Clause::Negation
    } else {
        Clause::Other
    }
}

/// Skips openers and negation words at the start; says whether a negation word was among them.
fn strip_openers<'a, 'w>(mut words: &'a [&'w str]) -> (&'a [&'w str], bool) {
    let mut negated = false;
    loop {
        if let Some(first) = words.first() {
            if NEGATION_OPENERS.contains(first) {
                negated = true;
                words = &words[1..];
                continue;
            }
        }
        match OPENERS.iter().find_map(|o| leading(words, o)) {
            Some(n) => words = &words[n..],
            None => return (words, negated),
        }
    }
}

fn forget(words: &[&str]) -> Option<Clause> {
    if !matches!(words[0], "forget" | "unlearn") {
        return None;
    }
    let mut rest = &words[1..];
    for lead in ["about", "the name", "the word", "name", "word"] {
        if let Some(n) = leading(rest, lead) {
            rest = &rest[n..];
        }
    }
    let rest = strip_tails(rest);
    Some(match rest.first() {
        None => Clause::BadName(NameError::Empty),
        Some(&("everything" | "all" | "every")) => Clause::ForgetAll,
        Some(&("it" | "this" | "that" | "them" | "me" | "you")) if rest.len() == 1 => {
            Clause::BadName(NameError::Empty)
        }
        Some(_) => match normalise_name(&rest.join(" ")) {
            Ok(name) => Clause::Forget(name),
            Err(e) => Clause::BadName(e),
        },
    })
}

fn is_ask(words: &[&str], question: bool) -> bool {
    let contains = |p: &&str| contains_phrase(words, p);
    if ASK_PATTERNS.iter().any(contains) {
        return true;
    }
    let teaches = TEACH_PREFIXES.iter().any(|p| leading(words, p).is_some());
    if !teaches && EMBEDDED_ASK_PATTERNS.iter().any(contains) {
        return true;
    }
    if !question {
        return false;
    }
    // "This?" / "And this one?" and the yes/no form "Is this a cup?": the robot answers what it thinks.
    if words == ["this"] || words == ["this", "one"] {
        return true;
    }
    let yes_no = ["is this", "is that", "is it"];
    yes_no.iter().any(|p| {
        leading(words, p).is_some() && words.get(2).is_some_and(|w| DETERMINERS.contains(w))
    })
}

fn teach(words: &[&str]) -> Option<Clause> {
    if NEGATED_PREFIXES.iter().any(|p| leading(words, p).is_some()) {
        return Some(Clause::Negation);
    }
    let prefix = TEACH_PREFIXES.iter().find_map(|p| leading(words, p))?;
    let mut rest = &words[prefix..];
    if matches!(rest.first(), Some(&("not" | "no" | "never"))) {
        return Some(Clause::Negation);
    }
    while let Some(first) = rest.first() {
        if !NAME_LEAD_INS.contains(first) {
            break;
        }
        rest = &rest[1..];
    }
    if rest.first().is_some_and(|w| NOT_A_NAME.contains(w)) {
        return Some(Clause::Other);
    }
    let rest = name_words(rest);
    let Some(first) = rest.first() else {
        return Some(Clause::BadName(NameError::Empty));
    };
    let remark = rest
        .get(1)
        .is_some_and(|w| NOT_A_NAME_AFTER_ARTICLE.contains(w));
    if DETERMINERS.contains(first) && remark {
        return Some(Clause::Other);
    }
    Some(match normalise_name(&rest.join(" ")) {
        Ok(name) => Clause::Teach(name),
        Err(e) => Clause::BadName(e),
    })
}

/// The words of a name: everything up to the end of the clause, minus tails such as "please".
fn name_words<'a, 'w>(words: &'a [&'w str]) -> &'a [&'w str] {
    strip_tails(words)
}

fn strip_tails<'a, 'w>(mut words: &'a [&'w str]) -> &'a [&'w str] {
    while let Some(n) = NAME_TAILS.iter().find_map(|t| trailing(words, t)) {
        words = &words[..words.len() - n];
    }
    words
}
