//! `bb record`: one more reader of the blackboard. It reads the daemon's journal of accepted writes
//! (`blackboard::daemon::journal`) — every write, in the order the daemon accepted it, with the header it was
//! stamped with — takes each payload's sample from the key's channel by the (origin, seq) that header names,
//! and appends them to an MCAP file, which a thread of its own compresses and writes so that neither a chunk
//! nor the disk makes the recorder late. It wakes on the triggers of the keys it records.
//!
//! It never writes to the blackboard and never holds a writer up: the journal and the payload channels are
//! bounded queues that overflow, oldest first. A write it could not recover — its sample gone from the
//! channel's queue, its journal entry gone, a key's channel not yet subscribed — is counted as missed and
//! reported, at once and in the summary, never skipped silently.

mod file;
mod tracked;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use blackboard::daemon::journal::JournalReader;
use blackboard::{Flow, Space, Trigger, Waiter, Wake};
use shared::{clock, keys, EntrySlot};

use crate::mcap_file::{Compression, RecordingWriter};
use file::{FileThread, Written};
use tracked::{Taken, Tracked};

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

/// How often the recorder looks at the clock and the file size even when no trigger wakes it, and at most how
/// long a journalled write waits to be read then.
const TICK: Duration = Duration::from_millis(200);
/// How often the current chunk is handed to the file: what a killed recorder can lose.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// How late the recorder read each write: from the daemon's acceptance to its journal entry in the recorder's
/// hand. A payload's sample is lost once the recorder is later than the key's channel queue lasts (4 samples:
/// 130 ms of a camera at 30 fps), so this says how much margin a run had.
struct Lateness {
    /// Writes per millisecond of lateness; the last bucket holds everything later.
    per_ms: Vec<u64>,
    max_ns: u64,
}

/// Milliseconds of lateness told apart.
const LATENESS_MS: usize = 10_000;

impl Lateness {
    fn new() -> Self {
        Self {
            per_ms: vec![0; LATENESS_MS + 1],
            max_ns: 0,
        }
    }

    fn add(&mut self, ns: u64) {
        let ms = (ns / 1_000_000).min(LATENESS_MS as u64) as usize;
        self.per_ms[ms] += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    /// The `q` quantile in ms, at the top of its millisecond; 0 with nothing read.
    fn quantile_ms(&self, q: f64) -> f64 {
        let total: u64 = self.per_ms.iter().sum();
        let rank = (q * total as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (ms, n) in self.per_ms.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return ((ms + 1) as f64).min(self.max_ms());
            }
        }
        0.0
    }

    fn max_ms(&self) -> f64 {
        self.max_ns as f64 / 1e6
    }
}

/// Why a recording ended.
enum End {
    Asked,
    Duration,
    MaxSize,
}

/// A recording in progress: where it reads, what it tracks, where it writes.
struct Recording<'s, 'o> {
    space: &'s Space,
    options: &'o Options,
    journal: JournalReader<'s>,
    tracked: Vec<Tracked<'s>>,
    file: FileThread,
    missed: u64,
    lateness: Lateness,
    start: Instant,
    last_flush: Instant,
}

/// Records until SIGINT/SIGTERM, the duration or the size; returns the exit status.
pub fn record(space: &Space, options: &Options) -> anyhow::Result<u8> {
    for k in &options.keys {
        shared::KeyName::new(k)?;
    }
    let path = options.output.display();
    let file = File::create(&options.output).with_context(|| format!("create {path}"))?;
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
    let writer = RecordingWriter::new(
        BufWriter::with_capacity(1 << 20, file),
        options.compression,
        session,
    )
    .with_context(|| format!("start the recording {path}"))?;
    // The journal first: every write accepted from here on is in it, and the recording begins later still.
    let journal = JournalReader::open(space)?;
    let mut tracked = Vec::new();
    let mut triggers = Vec::new();
    for key in initial_keys(space, &options.keys) {
        tracked.push(Tracked::new(space, &key, false)?);
        triggers.push(space.trigger(&key)?);
    }
    // The recording begins once every reader and trigger is in place: a write accepted while they were being
    // made came before it, and no reader made later could have received its sample. (Begun before the triggers
    // were made, the recorder started tens of milliseconds behind the cameras' queues.)
    for t in &mut tracked {
        t.begin(space);
    }
    let mut rec = Recording {
        space,
        options,
        journal,
        tracked,
        file: FileThread::start(writer)?,
        missed: 0,
        lateness: Lateness::new(),
        start: Instant::now(),
        last_flush: Instant::now(),
    };
    tracing::info!(
        "recording {} into {path} ({:?} chunks); Ctrl-C ends it",
        if options.keys.is_empty() {
            "every key".to_owned()
        } else {
            options.keys.join(", ")
        },
        options.compression
    );
    let outcome = run(&mut rec, triggers);
    let secs = rec.start.elapsed().as_secs_f64();
    let Recording {
        tracked,
        file,
        missed,
        lateness,
        ..
    } = rec;
    let (written, done) = file.finish();
    let end = match (outcome, done) {
        (Ok(end), Ok(())) => end,
        // The file's own failure (a full disk) is the cause when there is one.
        (_, Err(e)) | (Err(e), Ok(())) => {
            return Err(e.context(format!(
                "recording stopped after {} entries in {secs:.1} s; what was recorded before is readable \
                 (`bb info {path}`)",
                written.entries
            )));
        }
    };
    let bytes = std::fs::metadata(&options.output).map_or(0, |m| m.len());
    let summary = Summary {
        written,
        missed,
        lateness: &lateness,
        file_bytes: bytes,
        secs,
    };
    report(options, &tracked, &summary, end);
    Ok(if missed > 0 { MISSED_EXIT } else { 0 })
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

/// Records until the end; `triggers` are those of the keys tracked so far, in their order.
fn run(rec: &mut Recording<'_, '_>, mut triggers: Vec<Trigger>) -> anyhow::Result<End> {
    loop {
        // Triggers are kept from one waiter to the next; only a new key's is made.
        while triggers.len() < rec.tracked.len() {
            triggers.push(rec.space.trigger(&rec.tracked[triggers.len()].key)?);
        }
        let mut waiter = Waiter::new();
        for t in triggers {
            waiter.add_trigger(t);
        }
        waiter.add_timer(TICK);
        let keys = rec.tracked.len();
        // Writes journalled while no trigger listened (before the first wait, or while the waiter was rebuilt for
        // a new key) are read now.
        rec.read_journal()?;
        let mut failure = None;
        let mut end = None;
        if rec.tracked.len() == keys {
            // Any wake reads the whole journal, whichever key's trigger it was.
            waiter.run(|wake| {
                let step = match wake {
                    Wake::Trigger(..) => rec.read_journal().map(|()| None),
                    Wake::Timer(_) => rec.tick().and_then(|e| rec.read_journal().map(|()| e)),
                };
                match step {
                    Ok(None) if rec.tracked.len() == keys => Flow::Continue,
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
        }
        triggers = waiter.into_triggers();
        if let Some(e) = failure {
            return Err(e);
        }
        if rec.tracked.len() > keys && end.is_none() {
            // A key first written now: its trigger joins the others.
            continue;
        }
        // What was accepted up to the end is in the recording.
        rec.read_journal()?;
        // The wait ends without an end of its own on SIGINT or SIGTERM.
        return Ok(end.unwrap_or(End::Asked));
    }
}

impl<'s> Recording<'s, '_> {
    /// Records every write journalled since the last read.
    fn read_journal(&mut self) -> anyhow::Result<()> {
        while let Some(slot) = self.journal.receive()? {
            self.take(&slot)?;
        }
        Ok(())
    }

    /// Records one journalled write if its key is recorded, tracking a key first written now.
    fn take(&mut self, slot: &EntrySlot) -> anyhow::Result<()> {
        let key = slot.key.as_str();
        let i = match self.tracked.iter().position(|t| t.key == key) {
            Some(i) => i,
            None if self.options.keys.is_empty() => {
                tracing::info!("recording {key}, first written now");
                self.tracked.push(Tracked::new(self.space, key, true)?);
                self.tracked.len() - 1
            }
            None => return Ok(()),
        };
        let late = clock::now_ns().saturating_sub(slot.header.written_ns);
        match self.tracked[i].take(self.space, slot, &mut self.missed)? {
            Taken::Before => {}
            Taken::Record(record) => {
                self.lateness.add(late);
                self.file.write(record)?;
            }
            Taken::Missed => self.lateness.add(late),
        }
        Ok(())
    }

    /// The periodic chores: the end conditions, the flush.
    fn tick(&mut self) -> anyhow::Result<Option<End>> {
        if self
            .options
            .duration
            .is_some_and(|d| self.start.elapsed().as_secs_f64() >= d)
        {
            return Ok(Some(End::Duration));
        }
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.file.flush()?;
            self.last_flush = Instant::now();
        }
        if let Some(max) = self.options.max_size {
            let size = std::fs::metadata(&self.options.output).map_or(0, |m| m.len());
            if size >= max {
                return Ok(Some(End::MaxSize));
            }
        }
        Ok(None)
    }
}

/// What a finished recording did.
struct Summary<'a> {
    written: Written,
    missed: u64,
    lateness: &'a Lateness,
    file_bytes: u64,
    secs: f64,
}

fn report(options: &Options, tracked: &[Tracked<'_>], s: &Summary<'_>, end: End) {
    let why = match end {
        End::Asked => "stopped",
        End::Duration => "duration reached",
        End::MaxSize => "size limit reached",
    };
    if s.missed > 0 {
        tracing::warn!(
            "{} write(s) were missed: the recording is not every accepted write",
            s.missed
        );
    }
    let path = options.output.display();
    let (p50, p99, max) = (
        s.lateness.quantile_ms(0.5),
        s.lateness.quantile_ms(0.99),
        s.lateness.max_ms(),
    );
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
                "entries": s.written.entries,
                "missed": s.missed,
                "message_bytes": s.written.bytes,
                "file_bytes": s.file_bytes,
                "seconds": s.secs,
                "end": why,
                "late_ms": {"p50": p50, "p99": p99, "max": max},
                "keys": keys,
            })
        );
    } else {
        println!(
            "recorded {} entries of {} keys in {:.1} s into {path} ({:.1} MB; {why}); {} missed; writes read \
             {p99:.0} ms after acceptance at p99, {max:.0} ms at most",
            s.written.entries,
            tracked.iter().filter(|t| t.recorded > 0).count(),
            s.secs,
            s.file_bytes as f64 / 1e6,
            s.missed
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lateness_quantiles_are_the_top_of_their_millisecond_never_above_the_maximum() {
        let mut l = Lateness::new();
        assert_eq!(l.quantile_ms(0.5), 0.0);
        for ns in [200_000, 300_000, 1_500_000, 40_000_000] {
            l.add(ns);
        }
        assert_eq!(l.quantile_ms(0.5), 1.0);
        assert_eq!(l.quantile_ms(0.75), 2.0);
        assert_eq!(l.quantile_ms(1.0), 40.0);
        assert_eq!(l.max_ms(), 40.0);
        l.add(u64::MAX);
        assert_eq!(l.per_ms[LATENESS_MS], 1);
    }
}
