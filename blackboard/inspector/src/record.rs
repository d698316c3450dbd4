//! `bb record`: one more reader of the blackboard. It wakes on the triggers of the keys it records, reads each
//! accepted write with its header from the table (and a payload's sample from its channel) and appends it to
//! an MCAP file. It never writes to the blackboard and never holds a writer up: its payload subscribers sit in
//! the channels' bounded queues like any reader's. A write it did not see — the entry's sequence number moved
//! on by more than one between two reads, or the sample was gone — is counted and reported as missed, at once
//! and in the summary, never skipped silently.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use blackboard::{Flow, PayloadReader, Space, Waiter, Wake};
use shared::payload::{Audio, Features, Frame};
use shared::value::{Value, ValueKind};
use shared::{keys, EntryHeader, EntrySlot};

use crate::entry::{Content, Payload, Record, Recorded, Stamp};
use crate::mcap_file::{Compression, RecordingWriter};

/// What `bb record` was asked.
#[derive(clap::Args, Debug)]
pub struct Options {
    /// Keys to record (default: all, including keys first written while recording).
    pub keys: Vec<String>,
    /// The MCAP file to write.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Stop after this many seconds.
    #[arg(long, value_parser = crate::positive_secs)]
    pub duration: Option<f64>,
    /// Stop once the file reaches this size: bytes, or with a unit (500M, 2G).
    #[arg(long, value_parser = crate::byte_size)]
    pub max_size: Option<u64>,
    /// How chunks are compressed.
    #[arg(long, value_enum, default_value_t = Compression::Zstd)]
    pub compression: Compression,
    /// The summary at the end as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Exit status of a recording that missed entries (it is complete and readable, but not every write is in it).
pub const MISSED_EXIT: u8 = 4;

/// How often the recorder looks for new keys, the clock and the file size, and at most how long an entry
/// waits in memory before it is in the file.
const TICK: Duration = Duration::from_millis(200);
/// How often the current chunk is handed to the file: what a killed recorder can lose.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// Where a key's values come from.
enum Source<'s> {
    /// The table slot itself.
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
}

/// One recorded key.
struct Tracked<'s> {
    key: String,
    /// The entry's sequence number when it was last read.
    seen: u64,
    source: Source<'s>,
    recorded: u64,
    missed: u64,
}

/// What a recording did.
#[derive(Default)]
struct Totals {
    recorded: u64,
    missed: u64,
    bytes: u64,
}

/// Why a recording ended.
enum End {
    Asked,
    Duration,
    MaxSize,
}

/// Records until SIGINT/SIGTERM, the duration or the size; returns the exit status.
pub fn record(space: &Space, options: &Options) -> anyhow::Result<u8> {
    for k in &options.keys {
        shared::KeyName::new(k)?;
    }
    let file = File::create(&options.output)
        .with_context(|| format!("create {}", options.output.display()))?;
    let session = BTreeMap::from([
        ("domain".to_owned(), space.domain().name().to_owned()),
        (
            "recorder".to_owned(),
            format!("bb {}", env!("CARGO_PKG_VERSION")),
        ),
        (
            "keys".to_owned(),
            if options.keys.is_empty() {
                "all".to_owned()
            } else {
                options.keys.join(",")
            },
        ),
    ]);
    let mut writer = RecordingWriter::new(
        BufWriter::with_capacity(1 << 20, file),
        options.compression,
        session,
    )
    .with_context(|| format!("start the recording {}", options.output.display()))?;
    let mut tracked = Vec::new();
    for key in initial_keys(space, &options.keys) {
        tracked.push(track(space, &key)?);
    }
    tracing::info!(
        "recording {} into {} ({:?} chunks); Ctrl-C ends it",
        if options.keys.is_empty() {
            "every key".to_owned()
        } else {
            options.keys.join(", ")
        },
        options.output.display(),
        options.compression
    );
    let start = Instant::now();
    let mut totals = Totals::default();
    let outcome = run(
        space,
        options,
        &mut tracked,
        &mut writer,
        &mut totals,
        start,
    );
    let secs = start.elapsed().as_secs_f64();
    let end = match outcome {
        Ok(end) => end,
        Err(e) => {
            // Whatever reached the file is whole up to its last flushed chunk; the footer cannot be written.
            drop(writer);
            return Err(e.context(format!(
                "recording stopped after {} entries in {secs:.1} s; what was recorded before is readable \
                 (`bb info {}`)",
                totals.recorded,
                options.output.display()
            )));
        }
    };
    writer
        .finish()
        .with_context(|| format!("finish {}", options.output.display()))?;
    let bytes = std::fs::metadata(&options.output).map_or(0, |m| m.len());
    report(options, &tracked, &totals, end, secs, bytes);
    Ok(if totals.missed > 0 { MISSED_EXIT } else { 0 })
}

/// The keys recorded from the start: those asked for, or every key in the table and every system key.
fn initial_keys(space: &Space, asked: &[String]) -> Vec<String> {
    if !asked.is_empty() {
        return asked.to_vec();
    }
    let mut all: Vec<String> = keys::SYSTEM_KEYS
        .iter()
        .map(|k| k.name.to_owned())
        .collect();
    for slot in space.list() {
        let key = slot.key.as_str().to_owned();
        if !all.contains(&key) {
            all.push(key);
        }
    }
    all
}

/// A key to record, every write of it from sequence 1 on (the keys there from the start begin where the
/// recording begins instead: `run` sets their `seen` then).
fn track<'s>(space: &'s Space, key: &str) -> anyhow::Result<Tracked<'s>> {
    // The kind is the declaration's or, for an undeclared key, the one it holds now (fixed by its first write).
    let kind = keys::spec(key)
        .map(|s| s.kind)
        .or_else(|| space.entry(key).map(|s| s.header.kind()))
        .unwrap_or(ValueKind::Nothing);
    Ok(Tracked {
        key: key.to_owned(),
        seen: 0,
        source: Source::for_kind(space, key, kind)?,
        recorded: 0,
        missed: 0,
    })
}

fn run<'s>(
    space: &'s Space,
    options: &Options,
    tracked: &mut Vec<Tracked<'s>>,
    writer: &mut RecordingWriter<BufWriter<File>>,
    totals: &mut Totals,
    start: Instant,
) -> anyhow::Result<End> {
    let mut last_flush = Instant::now();
    let mut triggers = Vec::new();
    let mut started = false;
    loop {
        // Triggers are kept from one waiter to the next; only a new key's is made.
        for t in &tracked[triggers.len()..] {
            triggers.push(space.trigger(&t.key)?);
        }
        if !started {
            // The recording begins once every reader and trigger is in place: a write accepted while they were
            // being made came before it, and no reader made later could have received it.
            for t in tracked.iter_mut() {
                t.seen = space.entry(&t.key).map_or(0, |s| s.header.seq);
            }
            started = true;
        }
        let mut waiter = Waiter::new();
        for t in triggers {
            waiter.add_trigger(t);
        }
        waiter.add_timer(TICK);
        // Writes accepted while no trigger listened (before the first wait, or while the waiter was rebuilt for a
        // new key) are in the table: take them now. Taking is by sequence number, so nothing is taken twice.
        for t in tracked.iter_mut() {
            take(space, t, writer, totals)?;
        }
        let mut failure = None;
        let mut end = None;
        let mut new_keys = Vec::new();
        waiter.run(|wake| {
            let step = match wake {
                Wake::Trigger(i, _) => take(space, &mut tracked[i], writer, totals).map(|_| None),
                Wake::Timer(_) => tick(space, options, tracked, writer, start, &mut last_flush)
                    .map(|(e, keys)| {
                        new_keys = keys;
                        e
                    }),
            };
            match step {
                Ok(None) if new_keys.is_empty() => Flow::Continue,
                Ok(e) => {
                    end = e;
                    Flow::Stop
                }
                Err(e) => {
                    failure = Some(e);
                    Flow::Stop
                }
            }
        })?;
        triggers = waiter.into_triggers();
        if let Some(e) = failure {
            return Err(e);
        }
        if let Some(e) = end {
            return Ok(e);
        }
        if new_keys.is_empty() {
            // The wait ended on SIGINT or SIGTERM.
            return Ok(End::Asked);
        }
        for key in new_keys {
            tracing::info!("recording {key}, first written now");
            // Its first writes came before its trigger was made: the current one is taken from the table with
            // the others, any earlier one counted as missed.
            tracked.push(track(space, &key)?);
        }
    }
}

/// The periodic chores: the end conditions, the flush, keys written for the first time.
fn tick(
    space: &Space,
    options: &Options,
    tracked: &[Tracked<'_>],
    writer: &mut RecordingWriter<BufWriter<File>>,
    start: Instant,
    last_flush: &mut Instant,
) -> anyhow::Result<(Option<End>, Vec<String>)> {
    if options
        .duration
        .is_some_and(|d| start.elapsed().as_secs_f64() >= d)
    {
        return Ok((Some(End::Duration), Vec::new()));
    }
    if last_flush.elapsed() >= FLUSH_EVERY {
        writer.flush().context("write the recording")?;
        *last_flush = Instant::now();
    }
    if let Some(max) = options.max_size {
        let size = std::fs::metadata(&options.output).map_or(0, |m| m.len());
        if size >= max {
            return Ok((Some(End::MaxSize), Vec::new()));
        }
    }
    let mut new_keys = Vec::new();
    if options.keys.is_empty() {
        for slot in space.list() {
            let key = slot.key.as_str();
            if !tracked.iter().any(|t| t.key == key) {
                new_keys.push(key.to_owned());
            }
        }
    }
    Ok((None, new_keys))
}

/// Reads the key's entry and records it if it is a write not yet recorded.
fn take<'s>(
    space: &'s Space,
    t: &mut Tracked<'s>,
    writer: &mut RecordingWriter<BufWriter<File>>,
    totals: &mut Totals,
) -> anyhow::Result<()> {
    let Some(slot) = space.entry(&t.key) else {
        return Ok(());
    };
    if slot.header.seq <= t.seen {
        return Ok(());
    }
    let kind = slot.header.kind();
    if kind.is_payload() && t.source.kind() != Some(kind) {
        // An undeclared key that turned out to hold payloads: its channel is subscribed from now on, so this
        // sample was published before the recorder could receive it.
        t.source = Source::for_kind(space, &t.key, kind)?;
        miss(
            t,
            totals,
            slot.header.seq,
            1,
            "its channel was not yet subscribed",
        );
        return Ok(());
    }
    let (header, content) = match read_content(&mut t.source, &slot, kind)? {
        Some(got) => got,
        None => {
            miss(
                t,
                totals,
                slot.header.seq,
                slot.header.seq - t.seen,
                "its sample was gone",
            );
            return Ok(());
        }
    };
    let gap = header.seq.saturating_sub(t.seen).saturating_sub(1);
    if gap > 0 {
        miss(t, totals, header.seq - 1, gap, "the recorder fell behind");
    }
    t.seen = header.seq;
    let record = Record {
        key: t.key.clone(),
        stamp: stamp(&header),
        content,
    };
    totals.bytes += writer.write(&record).context("write the recording")? as u64;
    t.recorded += 1;
    totals.recorded += 1;
    Ok(())
}

/// Counts `n` writes of `t` up to sequence `last` as missed, loudly.
fn miss(t: &mut Tracked<'_>, totals: &mut Totals, last: u64, n: u64, why: &str) {
    t.missed += n;
    totals.missed += n;
    t.seen = t.seen.max(last);
    tracing::warn!(
        "missed {n} write(s) of {} (up to seq {last}): {why}; {} missed so far",
        t.key,
        totals.missed
    );
}

/// The header that made the recorded value current, and the value; `None` when a payload's sample is not in
/// hand any more.
fn read_content(
    source: &mut Source<'_>,
    slot: &EntrySlot,
    kind: ValueKind,
) -> anyhow::Result<Option<(EntryHeader, Content)>> {
    if kind == ValueKind::Nothing {
        return Ok(Some((slot.header, Content::Nothing)));
    }
    if !kind.is_payload() {
        let value = Value::decode(kind, &slot.value).with_context(|| {
            format!(
                "entry {:?} holds bytes that are not a {}",
                slot.key.as_str(),
                kind.name()
            )
        })?;
        return Ok(Some((slot.header, Content::Small(value))));
    }
    // The reader hands out the entry's current sample with the header that made it current, which may be a
    // write newer than `slot`: the gap is counted from that header.
    match source {
        Source::Small => Ok(None),
        Source::Frame(r) => take_sample(r, Content::Frame),
        Source::Features(r) => take_sample(r, Content::Features),
        Source::Audio(r) => take_sample(r, Content::Audio),
    }
}

/// The channel's current sample with the header of the write that made it current; `None` when there is none,
/// or when its header does not describe its data (no value to record).
fn take_sample<P: Recorded>(
    reader: &mut PayloadReader<'_, P>,
    content: fn(Payload<P>) -> Content,
) -> anyhow::Result<Option<(EntryHeader, Content)>> {
    Ok(reader.last_accepted()?.and_then(|v| {
        P::check(v.header(), v.data().len()).ok()?;
        Some((
            *v.entry(),
            content(Payload::of_sample(v.header(), v.data())),
        ))
    }))
}

fn stamp(h: &EntryHeader) -> Stamp {
    Stamp {
        seq: h.seq,
        written_ns: h.written_ns,
        validity_ns: if h.expires_ns == 0 {
            0
        } else {
            h.expires_ns.saturating_sub(h.written_ns).max(1)
        },
        priority: h.priority,
        writer: h.writer_name.as_str().to_owned(),
        writer_pid: h.writer_pid,
    }
}

fn report(
    options: &Options,
    tracked: &[Tracked<'_>],
    totals: &Totals,
    end: End,
    secs: f64,
    bytes: u64,
) {
    let why = match end {
        End::Asked => "stopped",
        End::Duration => "duration reached",
        End::MaxSize => "size limit reached",
    };
    if totals.missed > 0 {
        tracing::warn!(
            "{} write(s) were missed: the recording is not every accepted write",
            totals.missed
        );
    }
    let path = options.output.display();
    if options.json {
        let keys: serde_json::Map<String, serde_json::Value> = tracked
            .iter()
            .filter(|t| t.recorded + t.missed > 0)
            .map(|t| {
                (
                    t.key.clone(),
                    serde_json::json!({"entries": t.recorded, "missed": t.missed}),
                )
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({
                "file": path.to_string(),
                "entries": totals.recorded,
                "missed": totals.missed,
                "message_bytes": totals.bytes,
                "file_bytes": bytes,
                "seconds": secs,
                "end": why,
                "keys": keys,
            })
        );
    } else {
        println!(
            "recorded {} entries of {} keys in {secs:.1} s into {path} ({:.1} MB; {why}); {} missed",
            totals.recorded,
            tracked.iter().filter(|t| t.recorded > 0).count(),
            bytes as f64 / 1e6,
            totals.missed
        );
    }
}
