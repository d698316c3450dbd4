//! The controller on the blackboard: wakes on `text`, reads `features`, answers through [`Replies`], and
//! around every spoken reply holds the listener guard on `audio`, sets `speaking`, writes `name` and
//! `dialogue` (docs/paper.md, "Not hearing itself").
//!
//! It also wakes on every `features` write to keep the last seconds of frames ([`FeatureHistory`]): a
//! teaching is offered the frames captured from the start of its utterance (the `audio` entry's header, when
//! it is the utterance the transcript came from) to the moment the transcript arrives, beside the one in view.

use std::time::{Duration, Instant};

use blackboard::{Flow, PayloadReader, PayloadWriter, Space, Waiter, Wake, WriteOptions};
use shared::payload::AudioHeader;
use shared::value::ValueKind;
use shared::{clock, keys, Audio, Features};

use crate::history::{FeatureHistory, Frame};
use crate::replies::{Replies, Reply, ShownName};
use crate::voice::{RobotVoice, Spoken};

/// Priority of the guard on `audio`: above the listener's 1.0, so its utterances are refused while it holds.
pub const GUARD_PRIORITY: f64 = 2.0;
/// Names whose answer ("This is a cup.") is synthesized when the controller starts, the most recently learned.
const PREPARED_NAMES: usize = 16;

/// How long the guard stays after the reply has been heard, so the room's echo is not taken for a command.
pub const GUARD_RELEASE_AFTER: Duration = Duration::from_millis(500);
/// The guard's sample rate (the listener's).
const GUARD_RATE: u32 = 16_000;
/// Largest `dialogue` entry in bytes.
const DIALOGUE_MAX: usize = keys::declared_max_len(keys::DIALOGUE);
/// Tries to get the sample of a valid `features` entry, and the pause between them (about two frames of the
/// perception agent in all).
const FEATURE_RETRIES: usize = 10;
const FEATURE_RETRY_PAUSE: Duration = Duration::from_millis(20);
/// The longest a transcript may come after the end of the last utterance for that utterance to be taken as
/// the one it came from (Whisper takes under a second in the process set, a few on a busy machine; a
/// transcript put by hand has none).
const TRANSCRIPT_AFTER_UTTERANCE: Duration = Duration::from_secs(5);
/// How long a question waits for the next feature vector when none is valid: one validity of `features` (its
/// declaration in `shared::keys`), the longest a running perception agent may be between two vectors.
fn feature_wait() -> Duration {
    Duration::from_secs_f64(const { keys::declared_validity(keys::FEATURES) })
}

/// The controller agent: its blackboard ports, its memory and its voice.
pub struct Agent<'s> {
    space: &'s Space,
    features: PayloadReader<'s, Features>,
    /// Fires on every accepted `features` write: what a question waits on when no vector is valid.
    features_written: blackboard::Trigger,
    guard: PayloadWriter<'s, Audio>,
    /// Read only for the header of the utterance a transcript came from: when it was said.
    utterance: PayloadReader<'s, Audio>,
    history: FeatureHistory,
    /// Start and end (monotonic ns) of the listener's newest utterance.
    last_utterance: Option<(u64, u64)>,
    replies: Replies,
    voice: RobotVoice,
    last_text_seq: u64,
}

/// The features in view, copied out of shared memory.
struct Seen {
    values: Vec<f32>,
    age: Duration,
    model: String,
    frame_seq: u64,
}

/// Timings of one exchange, for the log.
struct Timings {
    parse: Duration,
    text_age: Duration,
    /// From waking to the reply being decided (features read, memory asked or taught and saved).
    decided: Duration,
}

impl<'s> Agent<'s> {
    /// An agent on `space` answering with `dialogue` and speaking with `voice`.
    pub fn new(
        space: &'s Space,
        replies: Replies,
        voice: RobotVoice,
    ) -> Result<Self, blackboard::Error> {
        Ok(Self {
            space,
            features: space.payload_reader::<Features>(keys::FEATURES)?,
            features_written: space.trigger(keys::FEATURES)?,
            guard: space.payload_writer::<Audio>(keys::AUDIO)?,
            utterance: space.payload_reader::<Audio>(keys::AUDIO)?,
            history: FeatureHistory::new(),
            last_utterance: None,
            replies,
            voice,
            last_text_seq: 0,
        })
    }

    /// The dialogue (memory and file).
    pub fn replies(&self) -> &Replies {
        &self.replies
    }

    /// Answers every transcript until SIGINT or SIGTERM.
    pub fn run(&mut self) -> Result<(), blackboard::Error> {
        let mut waiter = Waiter::new();
        let text = waiter.add_trigger(self.space.trigger(keys::TEXT)?);
        let frames = waiter.add_trigger(self.space.trigger(keys::FEATURES)?);
        let utterances = waiter.add_trigger(self.space.trigger(keys::AUDIO)?);
        // After the trigger exists, so that the `speaking` entry written here tells others it is listening.
        self.recover();
        self.prepare_replies();
        tracing::info!("listening for commands on `{}`", keys::TEXT);
        waiter.run(|wake| {
            match wake {
                Wake::Trigger(i, writes) if i == text => self.on_text(writes),
                Wake::Trigger(i, _) if i == frames => self.record_frame(),
                Wake::Trigger(i, _) if i == utterances => self.record_utterance(),
                _ => {}
            }
            Flow::Continue
        })
    }

    /// Copies the newest valid features into the history.
    fn record_frame(&mut self) {
        let now = clock::now_ns();
        match self.features.latest() {
            Ok(Some(view)) => {
                let header = *view.header();
                let frame = Frame {
                    seq: header.frame_seq,
                    captured_ns: header.frame_captured_ns,
                    model: header.model.as_str().to_owned(),
                    values: view.data().to_vec(),
                };
                self.history.push(frame, now);
            }
            Ok(None) => {}
            Err(e) => tracing::debug!("cannot read `features` for the history: {e}"),
        }
    }

    /// Remembers when the listener's newest utterance was said: the transcript comes after it, when the
    /// `audio` entry may have expired already (Whisper on a busy machine takes seconds).
    fn record_utterance(&mut self) {
        match self.utterance.latest() {
            Ok(Some(view)) if view.entry().priority < GUARD_PRIORITY => {
                let header = *view.header();
                if header.start_ns <= header.end_ns {
                    self.last_utterance = Some((header.start_ns, header.end_ns));
                }
            }
            Ok(_) => {}
            Err(e) => tracing::debug!("cannot read `audio` for the utterance's times: {e}"),
        }
    }

    /// When the utterance that `text` (written at `text_written_ns`) was transcribed from began: the last
    /// utterance heard, if it ended before the transcript and not long before. `None` for a transcript with
    /// no utterance (put by hand).
    fn utterance_start(&mut self, text_written_ns: u64) -> Option<u64> {
        self.record_utterance();
        let (start, end) = self.last_utterance?;
        let gap = text_written_ns.checked_sub(end)?;
        (Duration::from_nanos(gap) <= TRANSCRIPT_AFTER_UTTERANCE).then_some(start)
    }

    /// Clears what a controller killed while speaking left behind: a guard with no expiry would keep the
    /// listener deaf forever, and `speaking` would keep the mouth moving.
    fn recover(&mut self) {
        let now = clock::now_ns();
        if let Some(slot) = self.space.entry(keys::AUDIO) {
            let h = slot.header;
            let ours = h.writer_name.as_str() == self.space.name();
            if h.is_valid(now) && h.priority >= GUARD_PRIORITY && ours {
                tracing::warn!(
                    writer_pid = h.writer_pid,
                    "releasing the listener guard left on `audio` by a controller that stopped while speaking"
                );
                self.release_guard();
            }
        }
        note(self.space.write(keys::SPEAKING, false), "reset `speaking`");
    }

    fn on_text(&mut self, writes: u64) {
        let woke = Instant::now();
        let now = clock::now_ns();
        let Some(slot) = self.space.entry(keys::TEXT) else {
            return;
        };
        let h = slot.header;
        if h.seq == self.last_text_seq {
            return;
        }
        self.last_text_seq = h.seq;
        if !h.is_valid(now) {
            tracing::info!(
                "a transcript expired before it could be answered (the controller was speaking)"
            );
            return;
        }
        if h.kind() != ValueKind::Text {
            tracing::warn!(kind = h.kind().name(), "`text` holds no text; ignored");
            return;
        }
        if writes > 1 {
            tracing::info!(
                writes,
                "several transcripts arrived at once; only the newest is answered"
            );
        }
        let bytes = slot.value.as_bytes();
        let heard = String::from_utf8_lossy(bytes).into_owned();
        let parse_started = Instant::now();
        let command = grammar::parse_bytes(bytes);
        let mut timings = Timings {
            parse: parse_started.elapsed(),
            text_age: Duration::from_nanos(now.saturating_sub(h.written_ns)),
            decided: Duration::ZERO,
        };
        let needs_view = matches!(
            command,
            grammar::Command::Teach { .. }
                | grammar::Command::Correct { .. }
                | grammar::Command::Ask
        );
        let seen = if needs_view {
            self.read_features()
        } else {
            None
        };
        let teaches = matches!(
            command,
            grammar::Command::Teach { .. } | grammar::Command::Correct { .. }
        );
        // Frames arrived while the transcript was waiting are part of "right after" the sentence.
        self.record_frame();
        let since = if teaches {
            self.utterance_start(h.written_ns)
        } else {
            None
        };
        // The frames seen since the utterance began, other than the one in view, oldest first.
        let earlier: Vec<&[f32]> = match (since, &seen) {
            (Some(from), Some(seen)) => self
                .history
                .since(from, &seen.model, seen.frame_seq)
                .into_iter()
                .map(|f| f.values.as_slice())
                .collect(),
            _ => Vec::new(),
        };
        let reply = self.replies.handle_seen(
            &command,
            seen.as_ref().map(|s| s.values.as_slice()),
            &earlier,
        );
        timings.decided = woke.elapsed();
        let spoken = self.deliver(&heard, &reply);
        log_exchange(
            &heard,
            &command,
            &reply,
            seen.as_ref(),
            &timings,
            spoken,
            woke,
        );
    }

    /// The current valid features, copied: the reply takes seconds, and the memory keeps its own copy.
    /// Expired features are never used (`latest` gives only a valid entry's sample). When the entry is valid
    /// but its sample has not reached this reader yet (it subscribed after that sample was sent, as right
    /// after a start), the next frames are waited for, briefly. When no vector is valid, the next one is waited
    /// for, up to [`feature_wait`]: perception may be between two frames (its model call slowed by the
    /// transcriber, which has just run on the same cores), and "I cannot see anything" must mean that nothing
    /// is in view, not that the question came a moment too early.
    fn read_features(&mut self) -> Option<Seen> {
        if !self.wait_for_valid_features() {
            return None;
        }
        for _ in 0..FEATURE_RETRIES {
            if !self.features_valid() {
                return None;
            }
            if let Some(seen) = self.read_features_once() {
                return Some(seen);
            }
            std::thread::sleep(FEATURE_RETRY_PAUSE);
        }
        tracing::warn!(
            "`features` is valid but none of its samples reached the controller in time; answering as blind"
        );
        None
    }

    /// Whether the `features` entry holds a valid vector now.
    fn features_valid(&self) -> bool {
        self.space
            .entry(keys::FEATURES)
            .is_some_and(|slot| slot.header.is_valid(clock::now_ns()))
    }

    /// Whether `features` is valid now or becomes valid within [`feature_wait`].
    fn wait_for_valid_features(&self) -> bool {
        // Writes before now are the past: only one after this check can make the entry valid.
        let _ = self.features_written.poll();
        if self.features_valid() {
            return true;
        }
        let deadline = Instant::now() + feature_wait();
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return false;
            }
            match self.features_written.wait(left) {
                Ok(_) if self.features_valid() => return true,
                Ok(_) => {}
                // A stop request or a lost daemon: answer blind now; the agent's loop handles the cause.
                Err(_) => return false,
            }
        }
    }

    fn read_features_once(&mut self) -> Option<Seen> {
        let now = clock::now_ns();
        match self.features.latest() {
            Ok(Some(view)) => {
                let header = *view.header();
                let values = view.data().to_vec();
                if header.dim as usize != values.len() {
                    tracing::warn!(
                        header_dim = header.dim,
                        values = values.len(),
                        "feature header and payload disagree on the dimension; using the payload's length"
                    );
                }
                Some(Seen {
                    values,
                    age: Duration::from_nanos(now.saturating_sub(view.entry().written_ns)),
                    model: header.model.as_str().to_owned(),
                    frame_seq: header.frame_seq,
                })
            }
            Ok(None) => None,
            Err(e) => {
                tracing::warn!("cannot read `features`: {e}");
                None
            }
        }
    }

    /// Writes the reply's entries and speaks it, guarded; returns what the voice did.
    fn deliver(&mut self, heard: &str, reply: &Reply) -> Option<Result<Spoken, String>> {
        let Some(say) = reply.say.as_deref() else {
            note(
                self.space
                    .write(keys::DIALOGUE, dialogue_line(heard, "").as_str()),
                "write `dialogue`",
            );
            return None;
        };
        self.hold_guard();
        match &reply.name {
            ShownName::Show(name) => note(
                self.space
                    .with(keys::validity(keys::NAME), 1.0)
                    .write(keys::NAME, name.as_str()),
                "write `name`",
            ),
            ShownName::Clear => note(self.space.invalidate(keys::NAME), "clear `name`"),
            ShownName::Leave => {}
        }
        note(
            self.space
                .write(keys::DIALOGUE, dialogue_line(heard, say).as_str()),
            "write `dialogue`",
        );
        let space = self.space;
        let spoken = self
            .voice
            .speak(say, || {
                note(space.write(keys::SPEAKING, true), "set `speaking`")
            })
            .map_err(|e| e.to_string());
        note(self.space.write(keys::SPEAKING, false), "clear `speaking`");
        if let Err(e) = &spoken {
            tracing::error!("the reply {say:?} could not be voiced: {e}");
        }
        let release_at = Instant::now() + GUARD_RELEASE_AFTER;
        // The guard's wait is idle time: the answer to the next question about this object is made ready.
        if let ShownName::Show(name) = &reply.name {
            self.prepare(&crate::replies::phrases::this_is(name));
        }
        std::thread::sleep(release_at.saturating_duration_since(Instant::now()));
        self.release_guard();
        Some(spoken)
    }

    /// Synthesizes the fixed replies and the answers about the most recently learned names ahead of time: an
    /// answer then starts about 20 ms sooner (espeak-ng's time for a sentence).
    fn prepare_replies(&self) {
        use crate::replies::phrases;
        let started = Instant::now();
        let names = self.replies.memory().associations().vocabulary();
        let recent = names.iter().rev().take(PREPARED_NAMES);
        let sentences: Vec<String> = [phrases::OK, phrases::NO_IDEA, phrases::CANNOT_SEE]
            .into_iter()
            .map(str::to_owned)
            .chain(recent.map(|n| phrases::this_is(n)))
            .collect();
        for sentence in &sentences {
            self.prepare(sentence);
        }
        tracing::debug!(
            "{} replies synthesized ahead in {:.0} ms",
            sentences.len(),
            started.elapsed().as_secs_f64() * 1e3
        );
    }

    fn prepare(&self, sentence: &str) {
        if let Err(e) = self.voice.prepare(sentence) {
            // Saying it will fail the same way, and say so then.
            tracing::debug!("cannot synthesize {sentence:?} ahead: {e}");
        }
    }

    /// Writes the "nope" sound: one silent sample at the guard priority with no expiry.
    fn hold_guard(&mut self) {
        let now = clock::now_ns();
        let header = AudioHeader::new(GUARD_RATE, now, now);
        let options = WriteOptions {
            validity: None,
            priority: GUARD_PRIORITY,
        };
        match self.guard.write_slice(header, &[0i16], options) {
            Ok(outcome) if outcome.accepted() => {}
            Ok(outcome) => {
                tracing::warn!(
                    ?outcome,
                    "the listener guard on `audio` was refused; replying unguarded"
                )
            }
            Err(e) => tracing::warn!("cannot hold the listener guard on `audio`: {e}"),
        }
    }

    fn release_guard(&mut self) {
        note(
            self.space
                .with(None, GUARD_PRIORITY)
                .invalidate(keys::AUDIO),
            "release the listener guard on `audio`",
        );
    }
}

/// Logs a failed or refused write; the agent goes on (the daemon may be restarting).
fn note(result: Result<blackboard::WriteOutcome, blackboard::Error>, what: &str) {
    match result {
        Ok(outcome) if outcome.accepted() => {}
        Ok(outcome) => tracing::warn!(?outcome, "cannot {what}: refused"),
        Err(e) => tracing::warn!("cannot {what}: {e}"),
    }
}

/// "heard<TAB>replied", one line, within the entry's size: the heard text is shortened if need be.
pub fn dialogue_line(heard: &str, replied: &str) -> String {
    let clean = |s: &str| -> String {
        s.chars()
            .map(|c| if c.is_control() { ' ' } else { c })
            .collect::<String>()
            .trim()
            .to_owned()
    };
    let replied = cut(&clean(replied), DIALOGUE_MAX / 2).to_owned();
    let room = DIALOGUE_MAX - replied.len() - 1;
    let heard = clean(heard);
    let heard = if heard.len() > room {
        format!("{}…", cut(&heard, room - '…'.len_utf8()))
    } else {
        heard
    };
    format!("{heard}\t{replied}")
}

/// The longest prefix of `s` of at most `max` bytes that ends on a character boundary.
fn cut(s: &str, max: usize) -> &str {
    let mut end = s.len().min(max);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

fn log_exchange(
    heard: &str,
    command: &grammar::Command,
    reply: &Reply,
    seen: Option<&Seen>,
    timings: &Timings,
    spoken: Option<Result<Spoken, String>>,
    woke: Instant,
) {
    let heard: String = cut(heard, 200).to_owned();
    let features = seen.map_or_else(
        || "none".to_owned(),
        |s| {
            format!(
                "{}-d from {:?}, {:.0} ms old",
                s.values.len(),
                s.model,
                s.age.as_secs_f64() * 1e3
            )
        },
    );
    let voice = match &spoken {
        None => "silent".to_owned(),
        Some(Ok(s)) => format!("{:.2} s, {}", s.duration.as_secs_f64(), s.output),
        Some(Err(e)) => format!("failed: {e}"),
    };
    let saved = match &reply.saved {
        None => "no change".to_owned(),
        Some(Ok(())) => format!("saved in {:.1} ms", reply.save_time.as_secs_f64() * 1e3),
        Some(Err(e)) => format!("NOT SAVED: {e}"),
    };
    tracing::info!(
        "heard {heard:?} ({:.0} ms old) → {command:?} → said {:?}; {:?}; features {features}; parse {:.0} µs, \
         memory {:.0} µs, {saved}; reply ready {:.1} ms after waking; voice {voice}; exchange {:.2} s",
        timings.text_age.as_secs_f64() * 1e3,
        reply.say.as_deref().unwrap_or(""),
        reply.event,
        timings.parse.as_secs_f64() * 1e6,
        reply.memory_time.as_secs_f64() * 1e6,
        timings.decided.as_secs_f64() * 1e3,
        woke.elapsed().as_secs_f64(),
    );
    if let Some(Err(e)) = &reply.saved {
        tracing::error!(
            "the memory file could not be written ({e}); the change is kept in this process only until the \
             next change saves again"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dialogue_lines_fit_their_entry() {
        assert_eq!(
            dialogue_line("What is this?", "O.K."),
            "What is this?\tO.K."
        );
        assert_eq!(dialogue_line("a\tb\nc", "x"), "a b c\tx");
        let long = "é".repeat(2000);
        let line = dialogue_line(&long, "I have no idea.");
        assert!(line.len() <= DIALOGUE_MAX, "{}", line.len());
        assert!(line.ends_with("…\tI have no idea."));
    }
}
