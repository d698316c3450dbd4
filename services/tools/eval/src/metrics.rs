//! Counting answers: accuracy tallies, AUROC, and the accuracy / "no idea" trade-off curve.

use serde::Serialize;

use crate::judges::Reply;

/// One question and what a memory said.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// The true class.
    pub truth: usize,
    /// The memory's reply.
    pub reply: Reply,
}

impl Outcome {
    /// Whether the memory named the true class.
    pub fn correct(&self) -> bool {
        self.reply.answer == Some(self.truth)
    }
}

/// Answers to images of classes the memory was taught.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Tally {
    /// Images asked.
    pub asked: usize,
    /// Named correctly.
    pub correct: usize,
    /// Named wrongly.
    pub wrong: usize,
    /// "I have no idea".
    pub no_idea: usize,
    /// `correct / asked`: a "no idea" counts as not correct.
    pub accuracy: f64,
    /// Fraction whose nearest name (ignoring the no-idea threshold) is right: the closed-set accuracy.
    pub nearest_accuracy: f64,
}

impl Tally {
    /// Counts `outcomes`.
    pub fn of<'a>(outcomes: impl IntoIterator<Item = &'a Outcome>) -> Self {
        let mut t = Tally::default();
        let mut nearest = 0;
        for o in outcomes {
            t.asked += 1;
            match o.reply.answer {
                Some(c) if c == o.truth => t.correct += 1,
                Some(_) => t.wrong += 1,
                None => t.no_idea += 1,
            }
            nearest += usize::from(o.reply.nearest == Some(o.truth));
        }
        t.accuracy = ratio(t.correct, t.asked);
        t.nearest_accuracy = ratio(nearest, t.asked);
        t
    }
}

/// `a / b`, 0 when `b` is 0.
pub fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 {
        0.0
    } else {
        a as f64 / b as f64
    }
}

/// Area under the ROC curve of `scores` separating `positive` from the rest: the probability that a random
/// positive scores above a random negative, ties counting half (Mann–Whitney). `None` without both kinds.
pub fn auroc(scores: &[(f32, bool)]) -> Option<f64> {
    let positives = scores.iter().filter(|s| s.1).count();
    let negatives = scores.len() - positives;
    if positives == 0 || negatives == 0 {
        return None;
    }
    let mut sorted: Vec<(f32, bool)> = scores.to_vec();
    sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut rank_sum = 0f64;
    let mut i = 0;
    while i < sorted.len() {
        let mut j = i;
        while j + 1 < sorted.len() && sorted[j + 1].0 == sorted[i].0 {
            j += 1;
        }
        // Ranks i+1 ..= j+1 share their mean.
        let mean_rank = (i + j) as f64 / 2.0 + 1.0;
        rank_sum += mean_rank * sorted[i..=j].iter().filter(|s| s.1).count() as f64;
        i = j + 1;
    }
    let p = positives as f64;
    Some((rank_sum - p * (p + 1.0) / 2.0) / (p * negatives as f64))
}

/// One point of the trade-off: at some confidence threshold, the fraction of unknown objects still named
/// (wrongly) and the fraction of known objects named correctly.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TradeOff {
    /// Unknown objects given a name.
    pub unknown_named: f64,
    /// Known objects named correctly.
    pub known_correct: f64,
}

/// The trade-off as the threshold on confidence sweeps from above every score to below every score, at most
/// `points` points. `known` says which outcomes are of taught classes.
pub fn trade_off(outcomes: &[(Outcome, bool)], points: usize) -> Vec<TradeOff> {
    let known = outcomes.iter().filter(|o| o.1).count();
    let unknown = outcomes.len() - known;
    let mut sorted: Vec<&(Outcome, bool)> = outcomes.iter().collect();
    sorted.sort_by(|a, b| b.0.reply.confidence.total_cmp(&a.0.reply.confidence));
    let mut curve = vec![TradeOff {
        unknown_named: 0.0,
        known_correct: 0.0,
    }];
    let (mut named, mut correct) = (0, 0);
    let step = (sorted.len() / points.max(1)).max(1);
    for (i, (o, is_known)) in sorted.iter().enumerate() {
        if *is_known {
            correct += usize::from(o.reply.nearest == Some(o.truth));
        } else {
            named += usize::from(o.reply.nearest.is_some());
        }
        let last_of_tie = sorted
            .get(i + 1)
            .is_none_or(|next| next.0.reply.confidence != o.reply.confidence);
        if last_of_tie && (i % step == 0 || i + 1 == sorted.len()) {
            curve.push(TradeOff {
                unknown_named: ratio(named, unknown),
                known_correct: ratio(correct, known),
            });
        }
    }
    curve
}

/// Open-set results at the memory's own threshold, over every fold of held-out classes.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct OpenSet {
    /// Images of taught classes asked.
    pub known_asked: usize,
    /// ... named correctly.
    pub known_correct: usize,
    /// ... named wrongly.
    pub known_wrong: usize,
    /// ... answered "no idea".
    pub known_no_idea: usize,
    /// Images of never-taught classes asked.
    pub unknown_asked: usize,
    /// ... answered "no idea" (right).
    pub unknown_no_idea: usize,
    /// ... given a name (wrong).
    pub unknown_named: usize,
}

impl OpenSet {
    /// Adds `outcome`, of a taught class when `known`.
    pub fn add(&mut self, outcome: &Outcome, known: bool) {
        if known {
            self.known_asked += 1;
            match outcome.reply.answer {
                Some(c) if c == outcome.truth => self.known_correct += 1,
                Some(_) => self.known_wrong += 1,
                None => self.known_no_idea += 1,
            }
        } else {
            self.unknown_asked += 1;
            match outcome.reply.answer {
                Some(_) => self.unknown_named += 1,
                None => self.unknown_no_idea += 1,
            }
        }
    }

    /// Fraction of known objects named correctly.
    pub fn known_accuracy(&self) -> f64 {
        ratio(self.known_correct, self.known_asked)
    }

    /// Fraction of unknown objects answered "no idea".
    pub fn unknown_rejection(&self) -> f64 {
        ratio(self.unknown_no_idea, self.unknown_asked)
    }

    /// The mean of the two: 50 % for a memory that always names, and for one that never does.
    pub fn balanced(&self) -> f64 {
        (self.known_accuracy() + self.unknown_rejection()) / 2.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(truth: usize, answer: Option<usize>, nearest: Option<usize>, c: f32) -> Outcome {
        Outcome {
            truth,
            reply: Reply {
                answer,
                nearest,
                confidence: c,
            },
        }
    }

    #[test]
    fn tallies_count_no_idea_as_not_correct() {
        let o = [
            outcome(0, Some(0), Some(0), 0.9),
            outcome(1, Some(0), Some(0), 0.8),
            outcome(1, None, Some(1), 0.1),
            outcome(2, None, None, 0.1),
        ];
        let t = Tally::of(&o);
        assert_eq!((t.asked, t.correct, t.wrong, t.no_idea), (4, 1, 1, 2));
        assert_eq!(t.accuracy, 0.25);
        assert_eq!(t.nearest_accuracy, 0.5);
    }

    #[test]
    fn auroc_matches_hand_counts() {
        assert_eq!(auroc(&[(0.9, true), (0.1, false)]), Some(1.0));
        assert_eq!(auroc(&[(0.1, true), (0.9, false)]), Some(0.0));
        assert_eq!(auroc(&[(0.5, true), (0.5, false)]), Some(0.5));
        // 2 positives × 2 negatives: pairs won 1 + 1 + 1 + 0.5 = 3.5 of 4.
        let s = [(0.9, true), (0.5, true), (0.5, false), (0.2, false)];
        assert_eq!(auroc(&s), Some(0.875));
        assert_eq!(auroc(&[(0.5, true)]), None);
    }

    #[test]
    fn trade_off_runs_from_nothing_named_to_everything_named() {
        let o = [
            (outcome(0, Some(0), Some(0), 0.9), true),
            (outcome(5, Some(0), Some(0), 0.7), false),
            (outcome(1, Some(0), Some(0), 0.5), true),
            (outcome(6, None, Some(1), 0.1), false),
        ];
        let curve = trade_off(&o, 100);
        assert_eq!(curve.len(), 5);
        assert_eq!(curve[1].known_correct, 0.5);
        assert_eq!(curve[2].unknown_named, 0.5);
        let last = curve.last().unwrap();
        assert_eq!((last.unknown_named, last.known_correct), (1.0, 0.5));
        let mut open = OpenSet::default();
        for (o, k) in &o {
            open.add(o, *k);
        }
        assert_eq!(open.known_accuracy(), 0.5);
        assert_eq!(open.unknown_rejection(), 0.5);
        assert_eq!(open.balanced(), 0.5);
    }
}
