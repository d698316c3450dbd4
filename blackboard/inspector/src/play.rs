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
use shared::payload::{Audio, Features, Frame};
use shared::value::ValueKind;
use shared::{clock, keys};

use crate::entry::{Content, Payload, Record, Recorded};
use crate::mcap_file::{Cut, Read, RecordingReader};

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
#[derive(clap::Args, Debug)]
pub struct Options {
    /// The MCAP file `bb record` wrote.
    pub file: PathBuf,
    /// Only these keys (comma-separated; default: all).
    #[arg(long, value_delimiter = ',')]
    pub keys: Vec<String>,
    /// Not these keys (comma-separated).
    #[arg(long, value_delimiter = ',')]
    pub skip_keys: Vec<String>,
    /// Only the writes of these agents (comma-separated writer names, e.g. camera,listener).
    #[arg(long, value_delimiter = ',')]
    pub writers: Vec<String>,
    /// Pace: a factor of the recorded one (1.0), or max for no pauses.
    #[arg(long, default_value = "1.0", value_parser = parse_rate)]
    pub rate: Rate,
    /// Start again at the end until stopped.
    #[arg(long = "loop")]
    pub looping: bool,
}

impl Options {
    fn wants(&self, r: &Record) -> bool {
        (self.keys.is_empty() || self.keys.contains(&r.key))
            && !self.skip_keys.contains(&r.key)
            && (self.writers.is_empty() || self.writers.contains(&r.stamp.writer))
    }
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
    let mut writers = Writers::default();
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
    writers: &mut Writers<'s>,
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

/// How far a message may come after one accepted later. `bb record` writes in the order the daemon accepted the
/// writes (its journal's); recorders before the journal found a key first written while they recorded at their
/// next look at the table (every 200 ms), and wrote that key's first entry then.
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
        if kind != ValueKind::Nothing && spec.kind != kind {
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
    writers: &mut Writers<'s>,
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
    let kind = r.content.kind();
    if kind.is_payload() {
        let first = *writers.kinds.entry(key.to_owned()).or_insert(kind);
        if first != kind {
            bail!(
                "key {key:?} holds {} and {} in one recording: a key's channel carries one kind",
                first.name(),
                kind.name()
            );
        }
    }
    Ok(match &r.content {
        Content::Nothing => space.with(None, r.stamp.priority).invalidate(key)?,
        Content::Small(v) => space.write_opts(key, v, options)?,
        Content::Frame(p) => publish(space, &mut writers.frames, key, p, options, moved)?,
        Content::Features(p) => publish(space, &mut writers.features, key, p, options, moved)?,
        Content::Audio(p) => publish(space, &mut writers.audio, key, p, options, moved)?,
    })
}

/// The payload writers made so far, per key.
#[derive(Default)]
struct Writers<'s> {
    frames: HashMap<String, PayloadWriter<'s, Frame>>,
    features: HashMap<String, PayloadWriter<'s, Features>>,
    audio: HashMap<String, PayloadWriter<'s, Audio>>,
    /// The payload kind each key was first played with.
    kinds: HashMap<String, ValueKind>,
}

/// Publishes `payload` on `key`'s channel (its writer made the first time) with its times moved.
fn publish<'s, P: Recorded>(
    space: &'s Space,
    writers: &mut HashMap<String, PayloadWriter<'s, P>>,
    key: &str,
    payload: &Payload<P>,
    options: WriteOptions,
    moved: impl Fn(u64) -> u64,
) -> anyhow::Result<WriteOutcome> {
    let writer = match writers.entry(key.to_owned()) {
        std::collections::hash_map::Entry::Occupied(w) => w.into_mut(),
        std::collections::hash_map::Entry::Vacant(slot) => slot.insert(space.payload_writer(key)?),
    };
    Ok(writer.write_slice(payload.header(moved), &payload.data, options)?)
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
