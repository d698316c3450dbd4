//! `bb play`: writes a recording's entries into a domain as they were accepted — each with its recorded priority
//! and the validity its writer gave it — at the recorded pace (or as fast as the writes go), so the agents that
//! are not replayed run live on the replayed inputs. The times inside payload headers (a frame's capture, an
//! utterance's start and end) are moved by the same amount as the write, so every age and latency an agent
//! measures from them stays what it was.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use blackboard::{PayloadWriter, Space, WriteOptions, WriteOutcome};
use shared::payload::{Audio, AudioHeader, FeatureHeader, Features, Frame, FrameHeader};
use shared::{clock, keys};

use crate::mcap_file::{Content, Cut, Read, Record, RecordingReader};

/// How fast to play.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Rate {
    /// This many times the recorded pace.
    Times(f64),
    /// No pause between writes.
    Max,
}

/// Parses `--rate`: a positive factor or `max`.
pub fn parse_rate(s: &str) -> Result<Rate, String> {
    if s == "max" {
        return Ok(Rate::Max);
    }
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(Rate::Times(x)),
        _ => Err(format!(
            "{s:?} is neither a positive factor (1.0: as recorded) nor max"
        )),
    }
}

/// What `bb play` was asked.
pub struct Options {
    /// The recording.
    pub file: PathBuf,
    /// Only these keys (empty: every key).
    pub keys: Vec<String>,
    /// Never these keys.
    pub skip_keys: Vec<String>,
    /// Only the writes of these agents (empty: every writer).
    pub writers: Vec<String>,
    /// The pace.
    pub rate: Rate,
    /// Start again at the end, until stopped.
    pub looping: bool,
}

impl Options {
    fn wants(&self, r: &Record) -> bool {
        (self.keys.is_empty() || self.keys.contains(&r.key))
            && !self.skip_keys.contains(&r.key)
            && (self.writers.is_empty() || self.writers.contains(&r.stamp.writer))
    }
}

/// A payload writer of one key.
enum Writer<'s> {
    Frame(PayloadWriter<'s, Frame>),
    Features(PayloadWriter<'s, Features>),
    Audio(PayloadWriter<'s, Audio>),
}

#[derive(Default)]
struct Counts {
    written: u64,
    refused: u64,
    skipped: u64,
}

/// Plays the recording (once, or until stopped with `--loop`); returns the exit status.
pub fn play(space: &Space, options: &Options) -> anyhow::Result<u8> {
    for k in options.keys.iter().chain(&options.skip_keys) {
        shared::KeyName::new(k)?;
    }
    let mut writers: HashMap<String, Writer<'_>> = HashMap::new();
    let mut counts = Counts::default();
    tracing::info!(
        "playing {} into domain {}",
        options.file.display(),
        space.domain()
    );
    let start = Instant::now();
    loop {
        let complete = play_once(space, options, &mut writers, &mut counts)?;
        if !complete {
            tracing::warn!(
                "{} ends in the middle of a record: its recorder was stopped before it finished the file (killed, \
                 or the disk was full); everything before that was played",
                options.file.display()
            );
        }
        if !options.looping {
            break;
        }
    }
    println!(
        "played {} entries in {:.1} s ({} refused by the priority rule, {} left out by --keys/--skip-keys/--writers)",
        counts.written,
        start.elapsed().as_secs_f64(),
        counts.refused,
        counts.skipped
    );
    Ok(0)
}

/// One pass over the file; whether the file was complete.
fn play_once<'s>(
    space: &'s Space,
    options: &Options,
    writers: &mut HashMap<String, Writer<'s>>,
    counts: &mut Counts,
) -> anyhow::Result<bool> {
    let mut reader = RecordingReader::open(&options.file)?;
    // The pace: the first played message's log time is now.
    let mut origin: Option<(u64, Instant)> = None;
    let mut pending = InOrder::default();
    let mut complete = None;
    loop {
        if complete.is_none() {
            match reader.next_read()? {
                Ok(Some(read)) if options.wants(&read.record) => {
                    check_kind(&read.record)?;
                    pending.push(read);
                }
                Ok(Some(_)) => counts.skipped += 1,
                Ok(None) => complete = Some(true),
                Err(Cut::Truncated) => complete = Some(false),
            }
        }
        let Some(read) = pending.pop(complete.is_some()) else {
            match complete {
                Some(c) if pending.is_empty() => return Ok(c),
                _ => continue,
            }
        };
        if let Rate::Times(rate) = options.rate {
            let (t0, s0) = *origin.get_or_insert((read.log_time, Instant::now()));
            let due =
                s0 + Duration::from_secs_f64(read.log_time.saturating_sub(t0) as f64 / 1e9 / rate);
            let wait = due.saturating_duration_since(Instant::now());
            if !wait.is_zero() {
                space.sleep(wait)?;
            }
        }
        let outcome = write(space, writers, &read)
            .with_context(|| format!("play {} (seq {})", read.record.key, read.record.stamp.seq))?;
        if outcome.accepted() {
            counts.written += 1;
        } else {
            counts.refused += 1;
            tracing::debug!("{} refused: a live writer holds it", read.record.key);
        }
    }
}

/// How far a message may come after one accepted later: the recorder finds a key first written while it records
/// at its next look at the table (every 200 ms), and writes that key's first entry then.
const REORDER_NS: u64 = 500_000_000;

/// Messages read ahead, handed out in the order the daemon accepted them.
#[derive(Default)]
struct InOrder {
    pending: std::collections::BTreeMap<(u64, u64), Read>,
    newest_ns: u64,
    count: u64,
}

impl InOrder {
    fn push(&mut self, read: Read) {
        let at = read.record.stamp.written_ns;
        self.newest_ns = self.newest_ns.max(at);
        self.count += 1;
        self.pending.insert((at, self.count), read);
    }

    /// The earliest pending message once nothing earlier can still come (or, at the end, `all`).
    fn pop(&mut self, all: bool) -> Option<Read> {
        let (&(at, _), _) = self.pending.first_key_value()?;
        if all || at.saturating_add(REORDER_NS) <= self.newest_ns {
            self.pending.pop_first().map(|(_, r)| r)
        } else {
            None
        }
    }

    fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }
}

/// A recorded write of a kind the domain declares otherwise is refused here, before it is sent.
fn check_kind(r: &Record) -> anyhow::Result<()> {
    let kind = r.content.kind();
    if let Some(spec) = keys::spec(&r.key) {
        if kind != shared::value::ValueKind::Nothing && spec.kind != kind {
            bail!(
                "the recording holds {} for key {:?}, which the domain declares as {}: it was not recorded from \
                 this system (leave the key out with --skip-keys {})",
                kind.name(),
                r.key,
                spec.kind.name(),
                r.key
            );
        }
    }
    Ok(())
}

fn write<'s>(
    space: &'s Space,
    writers: &mut HashMap<String, Writer<'s>>,
    read: &Read,
) -> anyhow::Result<WriteOutcome> {
    let r = &read.record;
    let options = WriteOptions {
        validity: r.stamp.validity(),
        priority: r.stamp.priority,
    };
    // Monotonic times in the payload's header move with the write.
    let now = clock::now_ns();
    let moved = |t: u64| {
        let shifted = i128::from(t) + i128::from(now) - i128::from(r.stamp.written_ns);
        u64::try_from(shifted.max(0)).unwrap_or(u64::MAX)
    };
    let key = r.key.as_str();
    Ok(match &r.content {
        Content::Nothing => space.with(None, r.stamp.priority).invalidate(key)?,
        Content::Small(v) => space.write_opts(key, v, options)?,
        Content::Frame {
            width,
            height,
            frame_seq,
            captured_ns,
            pixels,
        } => {
            let header = FrameHeader::rgb(*width, *height, *frame_seq, moved(*captured_ns));
            match writer(writers, key, || {
                Ok(Writer::Frame(space.payload_writer(key)?))
            })? {
                Writer::Frame(w) => w.write_slice(header, pixels, options)?,
                _ => bail!("key {key:?} holds frames and another kind in one recording"),
            }
        }
        Content::Features {
            frame_seq,
            frame_captured_ns,
            model,
            values,
        } => {
            let header = FeatureHeader::new(
                values.len() as u32,
                *frame_seq,
                moved(*frame_captured_ns),
                model,
            );
            match writer(writers, key, || {
                Ok(Writer::Features(space.payload_writer(key)?))
            })? {
                Writer::Features(w) => w.write_slice(header, values, options)?,
                _ => bail!("key {key:?} holds features and another kind in one recording"),
            }
        }
        Content::Audio {
            sample_rate,
            candidate,
            start_ns,
            end_ns,
            samples,
        } => {
            let header = AudioHeader::new(*sample_rate, moved(*start_ns), moved(*end_ns))
                .with_candidate(*candidate);
            match writer(writers, key, || {
                Ok(Writer::Audio(space.payload_writer(key)?))
            })? {
                Writer::Audio(w) => w.write_slice(header, samples, options)?,
                _ => bail!("key {key:?} holds audio and another kind in one recording"),
            }
        }
    })
}

/// The payload writer of `key`, made by `make` the first time.
fn writer<'w, 's>(
    writers: &'w mut HashMap<String, Writer<'s>>,
    key: &str,
    make: impl FnOnce() -> anyhow::Result<Writer<'s>>,
) -> anyhow::Result<&'w mut Writer<'s>> {
    if !writers.contains_key(key) {
        writers.insert(key.to_owned(), make()?);
    }
    writers
        .get_mut(key)
        .context("the payload writer just made is not there")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_are_factors_or_max() {
        assert_eq!(parse_rate("max"), Ok(Rate::Max));
        assert_eq!(parse_rate("2"), Ok(Rate::Times(2.0)));
        for bad in ["0", "-1", "nan", "inf", "fast"] {
            assert!(parse_rate(bad).is_err(), "{bad}");
        }
    }
}
