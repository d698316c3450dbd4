//! One exchange of the dialogue and how it is assembled from the writes of `audio`, `text`, `dialogue` and
//! `speaking`. The controller writes `dialogue` ("heard<TAB>replied") once the reply is decided and then sets
//! `speaking`; the listener's utterance carries when its speech ended. Times are the monotonic clock, ns.

use serde::Serialize;

/// Utterances remembered to find the one an exchange answered (several may be written between two replies).
const UTTERANCES_KEPT: usize = 16;

/// What happened in one exchange, with the times of its steps.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Exchange {
    /// What the transcriber heard.
    pub heard: String,
    /// What the robot replied ("" when the utterance was not a command).
    pub replied: String,
    /// When its steps happened; flattened, so each time is a key of the exchange's own JSON.
    #[serde(flatten)]
    pub at: Times,
}

/// When the steps of one exchange happened.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Times {
    /// When the utterance's speech ended, if the listener's entry was seen.
    pub speech_end_ns: Option<u64>,
    /// When its transcript was written.
    pub text_ns: Option<u64>,
    /// When the reply was decided (`dialogue` written).
    pub decided_ns: u64,
    /// When the robot began to speak (`speaking` set), for spoken replies.
    pub speaking_ns: Option<u64>,
}

impl Exchange {
    /// From the end of speech to its transcript, ms.
    pub fn transcribe_ms(&self) -> Option<f64> {
        Some(ms(self.at.text_ns?, self.at.speech_end_ns?))
    }

    /// From the end of speech to the start of the spoken answer, ms.
    pub fn answer_ms(&self) -> Option<f64> {
        Some(ms(self.at.speaking_ns?, self.at.speech_end_ns?))
    }

    /// From the transcript to the decided reply, ms (the controller's share).
    pub fn decide_ms(&self) -> Option<f64> {
        Some(ms(self.at.decided_ns, self.at.text_ns?))
    }
}

fn ms(later: u64, earlier: u64) -> f64 {
    later.saturating_sub(earlier) as f64 / 1e6
}

/// Assembles exchanges from entry writes, fed in the order they are observed.
#[derive(Debug, Default)]
pub struct Follower {
    /// (start, end) of recent utterances, oldest first.
    utterances: Vec<(u64, u64)>,
    /// The newest transcript: (written, text).
    text: Option<(u64, String)>,
    /// An exchange whose reply is decided but whose speech has not started yet.
    pending: Option<Exchange>,
}

impl Follower {
    /// A follower that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// The listener wrote an utterance spoken from `start_ns` to `end_ns`.
    pub fn utterance(&mut self, start_ns: u64, end_ns: u64) {
        if self.utterances.last() == Some(&(start_ns, end_ns)) {
            return;
        }
        self.utterances.push((start_ns, end_ns));
        if self.utterances.len() > UTTERANCES_KEPT {
            self.utterances.remove(0);
        }
    }

    /// The transcriber wrote `text` at `written_ns`.
    pub fn transcript(&mut self, written_ns: u64, text: &str) {
        self.text = Some((written_ns, text.to_owned()));
    }

    /// The controller wrote `dialogue` = `line` at `written_ns`. Returns the exchanges this completes: the
    /// previous one if it never got to speak, and this one if its reply is silent.
    pub fn dialogue(&mut self, written_ns: u64, line: &str) -> Vec<Exchange> {
        let mut done: Vec<Exchange> = self.pending.take().into_iter().collect();
        let (heard, replied) = line.split_once('\t').unwrap_or((line, ""));
        let text_ns = self
            .text
            .as_ref()
            .map(|(t, _)| *t)
            .filter(|t| *t <= written_ns);
        // The utterance answered is the newest one that ended before its transcript (or the reply) was written.
        let before = text_ns.unwrap_or(written_ns);
        let speech_end_ns = self
            .utterances
            .iter()
            .rev()
            .map(|(_, end)| *end)
            .find(|end| *end <= before);
        let exchange = Exchange {
            heard: heard.to_owned(),
            replied: replied.to_owned(),
            at: Times {
                speech_end_ns,
                text_ns,
                decided_ns: written_ns,
                speaking_ns: None,
            },
        };
        if replied.is_empty() {
            done.push(exchange);
        } else {
            self.pending = Some(exchange);
        }
        done
    }

    /// `speaking` was written `value` at `written_ns`; returns the exchange whose speech this starts.
    pub fn speaking(&mut self, written_ns: u64, value: bool) -> Option<Exchange> {
        if !value {
            return None;
        }
        let mut exchange = self.pending.take()?;
        if written_ns < exchange.at.decided_ns {
            self.pending = Some(exchange);
            return None;
        }
        exchange.at.speaking_ns = Some(written_ns);
        Some(exchange)
    }

    /// The exchange still waiting for its speech, if `now_ns` is past `patience_ns` after its decision: the
    /// controller could not speak (no voice), so it is reported without a speaking time.
    pub fn overdue(&mut self, now_ns: u64, patience_ns: u64) -> Option<Exchange> {
        let late = self
            .pending
            .as_ref()
            .is_some_and(|p| now_ns.saturating_sub(p.at.decided_ns) > patience_ns);
        if late {
            self.pending.take()
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_spoken_reply_gets_every_time() {
        let mut f = Follower::new();
        f.utterance(1000 * MS, 2000 * MS);
        f.transcript(2400 * MS, "What is this?");
        assert!(f
            .dialogue(2410 * MS, "What is this?\tI have no idea.")
            .is_empty());
        let e = f.speaking(2420 * MS, true).expect("completed");
        assert_eq!(e.heard, "What is this?");
        assert_eq!(e.replied, "I have no idea.");
        assert_eq!(e.transcribe_ms(), Some(400.0));
        assert_eq!(e.answer_ms(), Some(420.0));
        assert_eq!(e.decide_ms(), Some(10.0));
        assert_eq!(f.speaking(3000 * MS, false), None);
    }

    #[test]
    fn a_silent_reply_is_complete_at_once_and_speech_needs_a_pending_reply() {
        let mut f = Follower::new();
        assert_eq!(f.speaking(10, true), None);
        f.utterance(0, 5 * MS);
        f.transcript(6 * MS, "hello");
        let done = f.dialogue(7 * MS, "hello\t");
        assert_eq!(done.len(), 1);
        assert_eq!(done[0].replied, "");
        assert_eq!(done[0].at.speech_end_ns, Some(5 * MS));
    }

    #[test]
    fn the_answered_utterance_is_the_last_one_before_its_transcript() {
        let mut f = Follower::new();
        f.utterance(0, 10 * MS);
        f.transcript(20 * MS, "What is this?");
        // A later utterance (refused or not yet transcribed) must not be taken for this one.
        f.utterance(30 * MS, 40 * MS);
        f.dialogue(50 * MS, "What is this?\tO.K.");
        let e = f.speaking(60 * MS, true).expect("completed");
        assert_eq!(e.at.speech_end_ns, Some(10 * MS));
    }

    #[test]
    fn a_reply_that_never_speaks_is_reported_when_overdue_or_by_the_next_one() {
        let mut f = Follower::new();
        f.dialogue(100, "a\tO.K.");
        assert_eq!(f.overdue(150, 100), None);
        let late = f.overdue(300, 100).expect("overdue");
        assert_eq!(late.at.speaking_ns, None);
        f.dialogue(400, "b\tO.K.");
        let done = f.dialogue(500, "c\t");
        assert_eq!(done.len(), 2);
        assert_eq!(done[0].heard, "b");
        assert_eq!(done[1].heard, "c");
    }

    #[test]
    fn an_exchange_is_one_flat_json_object() {
        let mut f = Follower::new();
        f.utterance(0, 5);
        f.transcript(6, "hello");
        let done = f.dialogue(7, "hello\t");
        let json = serde_json::to_string(&done[0]).expect("serialisable");
        assert_eq!(
            json,
            r#"{"heard":"hello","replied":"","speech_end_ns":5,"text_ns":6,"decided_ns":7,"speaking_ns":null}"#
        );
    }
}
