//! One recorded key: which of its journalled writes are new, and where each one's value is. A small value is in
//! the journal entry itself. A payload's sample is in the key's channel, received in the channel's order and
//! copied out, then matched to the journalled write whose header names its (origin, seq); samples no accepted
//! write names were refused, and are dropped.

use std::collections::VecDeque;

use anyhow::Context;
use blackboard::{PayloadReader, Space};
use shared::payload::{Audio, Features, Frame};
use shared::record::Recorded;
use shared::value::{Value, ValueKind};
use shared::{keys, EntrySlot};

use crate::entry::{Content, Payload, Record, Stamp};

/// Samples of one key received and not yet matched. A sample is matched when the journal names it, which is
/// never later than the writer's next sample; more than this many pending means writers whose writes were
/// refused, and the oldest go first.
const MAX_PENDING: usize = 16;

/// Where a key's values come from.
enum Source<'s> {
    /// The journal entry itself.
    Small,
    Frame(PayloadReader<'s, Frame>),
    Features(PayloadReader<'s, Features>),
    Audio(PayloadReader<'s, Audio>),
}

impl<'s> Source<'s> {
    fn for_kind(space: &'s Space, key: &str, kind: ValueKind) -> anyhow::Result<Self> {
        Ok(match kind {
            ValueKind::Frame => Self::Frame(space.payload_reader(key)?),
            ValueKind::Features => Self::Features(space.payload_reader(key)?),
            ValueKind::Audio => Self::Audio(space.payload_reader(key)?),
            _ => Self::Small,
        })
    }

    fn kind(&self) -> Option<ValueKind> {
        match self {
            Self::Small => None,
            Self::Frame(_) => Some(ValueKind::Frame),
            Self::Features(_) => Some(ValueKind::Features),
            Self::Audio(_) => Some(ValueKind::Audio),
        }
    }

    /// Copies every sample received since the last call into `pending`.
    fn receive(&mut self, pending: &mut VecDeque<Received>) -> anyhow::Result<()> {
        match self {
            Self::Small => Ok(()),
            Self::Frame(r) => receive_into(r, pending, Content::Frame),
            Self::Features(r) => receive_into(r, pending, Content::Features),
            Self::Audio(r) => receive_into(r, pending, Content::Audio),
        }
    }
}

/// A sample received from a key's channel, whose verdict the journal has not yet given.
struct Received {
    origin: u64,
    seq: u64,
    /// Its value; why not, when its header does not describe its data.
    content: Result<Content, String>,
}

fn receive_into<P: Recorded>(
    reader: &mut PayloadReader<'_, P>,
    pending: &mut VecDeque<Received>,
    wrap: fn(Payload<P>) -> Content,
) -> anyhow::Result<()> {
    reader.receive_each(|header, data| {
        let tag = P::tag(header);
        let content = P::check(header, data.len()).map(|()| wrap(Payload::of_sample(header, data)));
        pending.push_back(Received {
            origin: tag.origin,
            seq: tag.seq,
            content,
        });
        if pending.len() > MAX_PENDING {
            pending.pop_front();
        }
    })?;
    Ok(())
}

/// What became of one journalled write of a key.
pub enum Taken {
    /// It came before the recording of its key began.
    Before,
    /// It is to be written to the file.
    Record(Record),
    /// It could not be recovered (counted and logged).
    Missed,
}

/// One recorded key.
pub struct Tracked<'s> {
    /// The key.
    pub key: String,
    /// The sequence number of the last write accounted for (recorded or missed).
    seen: u64,
    /// When that write was accepted.
    seen_ns: u64,
    source: Source<'s>,
    /// Whether the channel was subscribed while the key was being written, so its earliest samples may have come
    /// before the recorder could receive them.
    subscribed_late: bool,
    pending: VecDeque<Received>,
    /// Writes recorded.
    pub recorded: u64,
    /// Writes missed.
    pub missed: u64,
}

impl<'s> Tracked<'s> {
    /// A key to record, with its channel subscribed if it holds payloads; `late` when it is first seen while
    /// recording. Its writes count from the one after its current entry: call [`begin`](Self::begin) once every
    /// key's reader is in place.
    pub fn new(space: &'s Space, key: &str, late: bool) -> anyhow::Result<Self> {
        // The kind is the declaration's or, for an undeclared key, the one it holds now (fixed by its first write).
        let kind = keys::spec(key)
            .map(|s| s.kind)
            .or_else(|| space.entry(key).map(|s| s.header.kind()))
            .unwrap_or(ValueKind::Nothing);
        Ok(Self {
            key: key.to_owned(),
            seen: 0,
            seen_ns: 0,
            source: Source::for_kind(space, key, kind)?,
            subscribed_late: late,
            pending: VecDeque::new(),
            recorded: 0,
            missed: 0,
        })
    }

    /// Starts the recording of this key after the entry it holds now: writes accepted before were not for it.
    pub fn begin(&mut self, space: &Space) {
        if let Some(slot) = space.entry(&self.key) {
            self.seen = slot.header.seq;
            self.seen_ns = slot.header.written_ns;
        }
    }

    /// The write the journal entry `slot` of this key describes, with its value; what cannot be recovered is
    /// counted as missed.
    pub fn take(
        &mut self,
        space: &'s Space,
        slot: &EntrySlot,
        missed_so_far: &mut u64,
    ) -> anyhow::Result<Taken> {
        let h = slot.header;
        if h.seq <= self.seen {
            if h.written_ns <= self.seen_ns {
                return Ok(Taken::Before);
            }
            // The key gave up its table slot (invalid and undeclared) and took one again: its sequence began anew.
            self.seen = 0;
        }
        let gap = h.seq - self.seen - 1;
        if gap > 0 {
            let why = format!(
                "they left the daemon's journal before the recorder read them (it was more than {} writes \
                 behind, or the daemon was restarted in between)",
                blackboard::daemon::journal::JOURNAL_DEPTH
            );
            self.miss(missed_so_far, h.seq - 1, gap, &why);
        }
        self.seen = h.seq;
        self.seen_ns = h.written_ns;
        let Some(content) = self.content(space, slot, missed_so_far)? else {
            return Ok(Taken::Missed);
        };
        self.recorded += 1;
        Ok(Taken::Record(Record {
            key: self.key.clone(),
            stamp: Stamp::of(&h),
            content,
        }))
    }

    /// The value of the write `slot`; `None` (counted as missed) when it cannot be had.
    fn content(
        &mut self,
        space: &'s Space,
        slot: &EntrySlot,
        missed_so_far: &mut u64,
    ) -> anyhow::Result<Option<Content>> {
        let h = &slot.header;
        let kind = h.kind();
        if kind == ValueKind::Nothing {
            return Ok(Some(Content::Nothing));
        }
        if !kind.is_payload() {
            let value = Value::decode(kind, &slot.value).with_context(|| {
                format!(
                    "entry {:?} holds bytes that are not a {}",
                    slot.key.as_str(),
                    kind.name()
                )
            })?;
            return Ok(Some(Content::Small(value)));
        }
        if self.source.kind() != Some(kind) {
            // An undeclared key that turned out to hold payloads: its channel is subscribed from now on, so this
            // sample was published before the recorder could receive it.
            self.source = Source::for_kind(space, &self.key, kind)?;
            self.subscribed_late = true;
            self.miss(
                missed_so_far,
                h.seq,
                1,
                "its channel was not yet subscribed",
            );
            return Ok(None);
        }
        self.source.receive(&mut self.pending)?;
        let want = (h.payload_origin, h.payload_seq);
        let Some(pos) = self.pending.iter().position(|r| (r.origin, r.seq) == want) else {
            let why = if self.subscribed_late && self.recorded == 0 {
                "it was published before the recorder subscribed to the key's channel"
            } else {
                "its sample had left the channel's queue before the recorder came for it (the recorder was late \
                 by more than the queue holds)"
            };
            self.miss(missed_so_far, h.seq, 1, why);
            return Ok(None);
        };
        let got = self.pending.remove(pos).map(|r| r.content);
        // The writer's earlier samples still here were refused: a writer publishes its next sample only once the
        // daemon has decided on the last.
        self.pending
            .retain(|r| !(r.origin == want.0 && r.seq < want.1));
        match got {
            Some(Ok(content)) => Ok(Some(content)),
            Some(Err(why)) => {
                let why = format!("its sample's header does not describe its data ({why})");
                self.miss(missed_so_far, h.seq, 1, &why);
                Ok(None)
            }
            None => Ok(None),
        }
    }

    /// Counts `n` writes up to sequence `last` as missed, loudly.
    fn miss(&mut self, missed_so_far: &mut u64, last: u64, n: u64, why: &str) {
        self.missed += n;
        *missed_so_far += n;
        tracing::warn!(
            "missed {n} write(s) of {} (up to seq {last}): {why}; {missed_so_far} missed so far",
            self.key
        );
    }
}
