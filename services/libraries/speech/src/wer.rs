//! Word error rate: how far a transcript is from what was said, counted in words.
//!
//! Both sides go through the same normalisation, so that only recognition errors count, not spelling
//! conventions: lower case; hyphens split words; punctuation and apostrophes removed; a few spoken abbreviations
//! written out ("Mr" → "mister"); and every run of numbers — written in words or in digits — becomes one token of
//! digits ("fourteen fifty-five", "1455" and "14 55" → `1455`; "five five", "55" and "5 5" → `55`; "twenty
//! ninth" and "29th" → `29`). Whisper writes numbers as digits where speakers and transcripts use words; without
//! this a right transcript of "nineteen oh eight" would count three errors.

/// Abbreviations Whisper writes for words that are said in full.
const ABBREVIATIONS: [(&str, &str); 4] = [
    ("mr", "mister"),
    ("mrs", "missus"),
    ("dr", "doctor"),
    ("st", "saint"),
];

/// Cardinals 0–19, each at its value.
const UNITS: [&str; 20] = [
    "zero",
    "one",
    "two",
    "three",
    "four",
    "five",
    "six",
    "seven",
    "eight",
    "nine",
    "ten",
    "eleven",
    "twelve",
    "thirteen",
    "fourteen",
    "fifteen",
    "sixteen",
    "seventeen",
    "eighteen",
    "nineteen",
];

/// Ordinals 0th–19th (an ordinal counts as its cardinal).
const UNIT_ORDINALS: [&str; 20] = [
    "zeroth",
    "first",
    "second",
    "third",
    "fourth",
    "fifth",
    "sixth",
    "seventh",
    "eighth",
    "ninth",
    "tenth",
    "eleventh",
    "twelfth",
    "thirteenth",
    "fourteenth",
    "fifteenth",
    "sixteenth",
    "seventeenth",
    "eighteenth",
    "nineteenth",
];

/// 20, 30, … 90 from index 2, cardinal and ordinal.
const TENS: [[&str; 2]; 10] = [
    ["", ""],
    ["", ""],
    ["twenty", "twentieth"],
    ["thirty", "thirtieth"],
    ["forty", "fortieth"],
    ["fifty", "fiftieth"],
    ["sixty", "sixtieth"],
    ["seventy", "seventieth"],
    ["eighty", "eightieth"],
    ["ninety", "ninetieth"],
];

/// Multipliers, cardinal and ordinal.
const SCALES: [(&str, &str, u64); 3] = [
    ("hundred", "hundredth", 100),
    ("thousand", "thousandth", 1000),
    ("million", "millionth", 1_000_000),
];

/// One word of a number.
#[derive(Debug, Clone, PartialEq)]
enum NumberWord {
    /// 0–19.
    Unit(u64),
    /// 20, 30, … 90.
    Tens(u64),
    /// × 100, × 1000, …
    Scale(u64),
    /// Digits as written ("1908", the "29" of "29th").
    Digits(String),
}

/// `word` as part of a number, if it is one. "oh" counts as zero only inside a number (see [`words`]).
fn number_word(word: &str) -> Option<NumberWord> {
    let at = |table: &[&str]| table.iter().position(|w| *w == word).map(|i| i as u64);
    if let Some(v) = at(&UNITS).or_else(|| at(&UNIT_ORDINALS)) {
        return Some(NumberWord::Unit(v));
    }
    if let Some(i) = TENS
        .iter()
        .position(|t| !word.is_empty() && t.contains(&word))
    {
        return Some(NumberWord::Tens(i as u64 * 10));
    }
    if let Some(&(_, _, v)) = SCALES.iter().find(|(c, o, _)| *c == word || *o == word) {
        return Some(NumberWord::Scale(v));
    }
    let digits = word.trim_end_matches(|c: char| c.is_ascii_alphabetic());
    let suffix = &word[digits.len()..];
    let ordinal = matches!(suffix, "" | "st" | "nd" | "rd" | "th" | "s");
    (!digits.is_empty() && ordinal && digits.chars().all(|c| c.is_ascii_digit()))
        .then(|| NumberWord::Digits(digits.to_owned()))
}

/// A run of number words as one string of digits: "three hundred" → 300, "forty two" → 42, and groups said one
/// after another are written one after another, as years and digit strings are said ("nineteen oh eight" →
/// 19|0|8 → 1908, "fourteen fifty five" → 14|55 → 1455, "five five" → 55).
fn number_run(run: &[NumberWord]) -> String {
    let mut out = String::new();
    // The group being built: its value and whether its last word was a unit (which ends a "forty two").
    let mut group: Option<u64> = None;
    let mut after_tens = false;
    let flush = |out: &mut String, group: &mut Option<u64>| {
        if let Some(v) = group.take() {
            out.push_str(&v.to_string());
        }
    };
    for word in run {
        match word {
            NumberWord::Digits(d) => {
                flush(&mut out, &mut group);
                out.push_str(d);
                after_tens = false;
            }
            NumberWord::Scale(s) => {
                group = Some(group.unwrap_or(1) * s);
                after_tens = false;
            }
            NumberWord::Tens(t) => {
                match group {
                    Some(v) if v >= 100 && v % 100 == 0 => group = Some(v + t),
                    _ => {
                        flush(&mut out, &mut group);
                        group = Some(*t);
                    }
                }
                after_tens = true;
            }
            NumberWord::Unit(u) => {
                match group {
                    Some(v) if after_tens && *u < 10 => group = Some(v + u),
                    Some(v) if v >= 100 && v % 100 == 0 => group = Some(v + u),
                    _ => {
                        flush(&mut out, &mut group);
                        group = Some(*u);
                    }
                }
                after_tens = false;
            }
        }
    }
    flush(&mut out, &mut group);
    out
}

/// `text` as the words it is compared by (see the module's documentation).
pub fn words(text: &str) -> Vec<String> {
    let plain: Vec<String> = text
        .to_lowercase()
        .replace('-', " ")
        .chars()
        .filter(|c| !matches!(c, '\'' | '’'))
        .map(|c| if c.is_ascii_alphanumeric() { c } else { ' ' })
        .collect::<String>()
        .split_whitespace()
        .map(|w| {
            ABBREVIATIONS
                .iter()
                .find(|(short, _)| *short == w)
                .map_or_else(|| w.to_owned(), |(_, long)| (*long).to_owned())
        })
        .collect();
    let mut out = Vec::with_capacity(plain.len());
    let mut run = Vec::new();
    for (i, w) in plain.iter().enumerate() {
        let inside_number = !run.is_empty()
            && plain
                .get(i + 1)
                .is_some_and(|next| number_word(next).is_some());
        let number = match w.as_str() {
            "oh" | "o" if inside_number => Some(NumberWord::Unit(0)),
            _ => number_word(w),
        };
        match number {
            Some(n) => run.push(n),
            None => {
                if !run.is_empty() {
                    out.push(number_run(&run));
                    run.clear();
                }
                out.push(w.clone());
            }
        }
    }
    if !run.is_empty() {
        out.push(number_run(&run));
    }
    out
}

/// Word-level edit distance (substitutions + deletions + insertions) between two word lists.
pub fn edit_distance(reference: &[String], hypothesis: &[String]) -> usize {
    let mut previous: Vec<usize> = (0..=hypothesis.len()).collect();
    let mut current = vec![0; hypothesis.len() + 1];
    for (i, r) in reference.iter().enumerate() {
        current[0] = i + 1;
        for (j, h) in hypothesis.iter().enumerate() {
            let substitute = previous[j] + usize::from(r != h);
            current[j + 1] = substitute.min(previous[j + 1] + 1).min(current[j] + 1);
        }
        std::mem::swap(&mut previous, &mut current);
    }
    previous[hypothesis.len()]
}

/// Errors against reference words, summed over clips: the WER of a set is its total errors over its total
/// reference words (not the mean of the clips' WERs, which would weigh a two-word clip like a twenty-word one).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WordErrors {
    /// Substitutions, deletions and insertions.
    pub errors: usize,
    /// Words in the reference.
    pub words: usize,
}

impl WordErrors {
    /// The errors of `hypothesis` as a transcript of `reference`.
    pub fn of(reference: &str, hypothesis: &str) -> Self {
        let reference = words(reference);
        Self {
            errors: edit_distance(&reference, &words(hypothesis)),
            words: reference.len(),
        }
    }

    /// Errors per reference word (0 for an empty reference with no insertions).
    pub fn rate(self) -> f64 {
        if self.words == 0 {
            return if self.errors == 0 { 0.0 } else { 1.0 };
        }
        self.errors as f64 / self.words as f64
    }
}

impl std::ops::AddAssign for WordErrors {
    fn add_assign(&mut self, other: Self) {
        self.errors += other.errors;
        self.words += other.words;
    }
}

impl std::fmt::Display for WordErrors {
    /// `10.8 % (15/139)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:.1} % ({}/{})",
            self.rate() * 100.0,
            self.errors,
            self.words
        )
    }
}

/// One clip of a speech set: a recording and what was said in it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Clip {
    /// The wav file.
    pub path: std::path::PathBuf,
    /// What was said.
    pub text: String,
}

/// Why a speech set could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ClipsError {
    /// `clips.tsv` is missing or unreadable.
    #[error("cannot read {path}: {source} (a speech set is a folder with clips.tsv: file<TAB>duration_s<TAB>text…)")]
    Unreadable {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A line does not have the columns it needs.
    #[error("{path} line {line}: {reason}")]
    Malformed {
        /// The file.
        path: std::path::PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
}

/// The clips of the speech set in `dir`: its `clips.tsv` (tab-separated, one header row naming at least the
/// columns `file` and `text`, no quoting), each file relative to `dir`.
pub fn read_clips(dir: &std::path::Path) -> Result<Vec<Clip>, ClipsError> {
    let path = dir.join("clips.tsv");
    let table = std::fs::read_to_string(&path).map_err(|source| ClipsError::Unreadable {
        path: path.clone(),
        source,
    })?;
    let malformed = |line: usize, reason: String| ClipsError::Malformed {
        path: path.clone(),
        line,
        reason,
    };
    let mut lines = table.lines().enumerate();
    let header: Vec<&str> = lines
        .next()
        .map(|(_, h)| h.split('\t').collect())
        .unwrap_or_default();
    let column = |name: &str| {
        header
            .iter()
            .position(|h| h.trim() == name)
            .ok_or_else(|| malformed(1, format!("no `{name}` column in the header")))
    };
    let (file, text) = (column("file")?, column("text")?);
    let mut clips = Vec::new();
    for (i, line) in lines.filter(|(_, l)| !l.trim().is_empty()) {
        let fields: Vec<&str> = line.split('\t').collect();
        match (fields.get(file), fields.get(text)) {
            (Some(f), Some(t)) if !f.trim().is_empty() => clips.push(Clip {
                path: dir.join(f.trim()),
                text: t.trim().to_owned(),
            }),
            _ => return Err(malformed(i + 1, "missing its file or text".to_owned())),
        }
    }
    Ok(clips)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn w(text: &str) -> Vec<String> {
        words(text)
    }

    #[test]
    fn case_punctuation_hyphens_and_apostrophes_do_not_count() {
        assert_eq!(
            w("No, this is a BOTTLE."),
            ["no", "this", "is", "a", "bottle"]
        );
        assert_eq!(w("old-style"), ["old", "style"]);
        assert_eq!(w("I'm homesick"), ["im", "homesick"]);
        assert_eq!(w("Mr. Quilter"), ["mister", "quilter"]);
        assert_eq!(WordErrors::of("What is this?", "what is this").errors, 0);
    }

    #[test]
    fn numbers_in_words_and_in_digits_compare_equal() {
        for (said, written) in [
            ("five five", "55"),
            ("five five", "5 5"),
            ("nineteen oh eight", "1908"),
            ("fourteen fifty-five", "1455"),
            ("three hundred yards", "300 yards"),
            ("forty-two line", "42-line"),
            ("the twenty ninth", "the 29th"),
            ("in eighteen thirteen", "In 1813"),
            ("Seventeen, no, eighteen days", "17, no, 18 days"),
            ("two thousand and five", "2000 and 5"),
        ] {
            assert_eq!(w(said), w(written), "{said} / {written}");
        }
        assert_eq!(w("nineteen oh eight"), ["1908"]);
        assert_ne!(w("five five"), w("5"));
        assert_ne!(w("fifteen"), w("50"));
    }

    #[test]
    fn oh_is_zero_only_inside_a_number() {
        assert_eq!(w("oh no"), ["oh", "no"]);
        assert_eq!(w("one oh one"), ["101"]);
        assert_eq!(w("nine oh"), ["9", "oh"]);
    }

    #[test]
    fn errors_are_substitutions_deletions_and_insertions() {
        let of = WordErrors::of;
        assert_eq!(of("this is a cup", "this is a cup").errors, 0);
        assert_eq!(of("this is a cup", "this is the cup").errors, 1);
        assert_eq!(of("this is a cup", "this a cup").errors, 1);
        assert_eq!(of("this is a cup", "this is a cup cup").errors, 1);
        assert_eq!(of("what is this", "").errors, 3);
        assert_eq!(of("", "hello").errors, 1);
        assert_eq!(
            of(
                "had he married a more amiable woman",
                "how do you marry the more amiable woman"
            ),
            WordErrors {
                errors: 5,
                words: 7
            }
        );
    }

    #[test]
    fn a_set_sums_its_clips() {
        let mut total = WordErrors::default();
        total += WordErrors::of("a b c d", "a b c d");
        total += WordErrors::of("e f", "x");
        assert_eq!(
            total,
            WordErrors {
                errors: 2,
                words: 6
            }
        );
        assert!((total.rate() - 2.0 / 6.0).abs() < 1e-12);
        assert_eq!(total.to_string(), "33.3 % (2/6)");
        assert_eq!(WordErrors::default().rate(), 0.0);
    }

    #[test]
    fn a_speech_set_is_read_by_its_column_names() {
        let dir = tempfile::tempdir().unwrap();
        let tsv = "file\tduration_s\ttext\tlicense\na.wav\t1.0\tThis is a cup.\tCC0\n\nb.wav\t2\tWhat is this?\tMIT\n";
        std::fs::write(dir.path().join("clips.tsv"), tsv).unwrap();
        let clips = read_clips(dir.path()).unwrap();
        assert_eq!(clips.len(), 2);
        assert_eq!(clips[1].path, dir.path().join("b.wav"));
        assert_eq!(clips[0].text, "This is a cup.");
        std::fs::write(dir.path().join("clips.tsv"), "file\ttext\na.wav\n").unwrap();
        let err = read_clips(dir.path()).unwrap_err().to_string();
        assert!(err.contains("line 2"), "{err}");
        std::fs::write(dir.path().join("clips.tsv"), "name\ttext\n").unwrap();
        assert!(read_clips(dir.path()).is_err());
        assert!(read_clips(&dir.path().join("none")).is_err());
    }
}
