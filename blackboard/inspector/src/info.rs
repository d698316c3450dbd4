//! `bb info`: what a recording holds — per key its kind, entries, rate, bytes and writers; the whole file's
//! duration and whether it is complete. Every message is read and decoded, so a file `bb info` accepts is one
//! `bb play` can play.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::Path;

use crate::entry::{payload_of, Content};
use crate::mcap_file::{Cut, RecordingReader};

#[derive(Default)]
struct KeySummary {
    kinds: Vec<&'static str>,
    entries: u64,
    invalidations: u64,
    bytes: u64,
    first_ns: u64,
    last_ns: u64,
    writers: Vec<String>,
}

/// A recording's summary.
pub struct Summary {
    keys: BTreeMap<String, KeySummary>,
    complete: bool,
    first_ns: Option<u64>,
    last_ns: u64,
    file_bytes: u64,
}

/// Reads the whole recording at `path`.
pub fn summarise(path: &Path) -> anyhow::Result<Summary> {
    let mut reader = RecordingReader::open(path)?;
    let mut keys: BTreeMap<String, KeySummary> = BTreeMap::new();
    let (mut first_ns, mut last_ns) = (None, 0);
    let complete = loop {
        let read = match reader.next_read()? {
            Ok(Some(r)) => r,
            Ok(None) => break true,
            Err(Cut::Truncated) => break false,
        };
        let r = &read.record;
        let s = keys.entry(r.key.clone()).or_default();
        let kind = r.content.kind().name();
        if !s.kinds.contains(&kind) {
            s.kinds.push(kind);
        }
        if s.entries == 0 {
            s.first_ns = read.log_time;
        }
        s.entries += 1;
        if kind == "none" {
            s.invalidations += 1;
        }
        s.bytes += payload_of(&r.content).map_or(0, |p| p.bytes()) as u64;
        s.last_ns = read.log_time;
        if !s.writers.contains(&r.stamp.writer) {
            s.writers.push(r.stamp.writer.clone());
        }
        first_ns.get_or_insert(read.log_time);
        last_ns = last_ns.max(read.log_time);
    };
    Ok(Summary {
        keys,
        complete,
        first_ns,
        last_ns,
        file_bytes: std::fs::metadata(path).map_or(0, |m| m.len()),
    })
}

/// `bb info --entries`: one JSON line per entry, in file order — key, kind, priority, validity, writer and the
/// value (small values as they are, payloads as their length and a CRC-32 of their header and data), so two
/// recordings can be compared line by line.
pub fn entries(path: &Path, out: &mut impl std::io::Write) -> anyhow::Result<bool> {
    let mut reader = RecordingReader::open(path)?;
    loop {
        let read = match reader.next_read()? {
            Ok(Some(r)) => r,
            Ok(None) => return Ok(true),
            Err(Cut::Truncated) => return Ok(false),
        };
        let r = &read.record;
        let (value, digest) = describe(&r.content);
        writeln!(
            out,
            "{}",
            serde_json::json!({
                "key": r.key,
                "kind": r.content.kind().name(),
                "priority": r.stamp.priority,
                "validity_ns": r.stamp.validity_ns,
                "writer": r.stamp.writer,
                "seq": r.stamp.seq,
                "written_ns": r.stamp.written_ns,
                "value": value,
                "digest": digest,
            })
        )?;
    }
}

/// A small value as JSON, or a payload's length and the digest of what a replay keeps of it.
fn describe(c: &Content) -> (serde_json::Value, serde_json::Value) {
    match (c, payload_of(c)) {
        (_, Some(p)) => (
            serde_json::json!({ "len": p.elements() }),
            format!("{:08x}", p.digest()).into(),
        ),
        (Content::Small(v), None) => (v.to_string().into(), serde_json::Value::Null),
        _ => (serde_json::Value::Null, serde_json::Value::Null),
    }
}

impl Summary {
    /// Seconds from the first message to the last.
    pub fn duration_s(&self) -> f64 {
        self.first_ns
            .map_or(0.0, |f| self.last_ns.saturating_sub(f) as f64 / 1e9)
    }

    /// Messages in all.
    pub fn entries(&self) -> u64 {
        self.keys.values().map(|k| k.entries).sum()
    }

    /// The table `bb info` prints.
    pub fn table(&self, path: &Path) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "{}: {} entries of {} keys over {:.1} s, {:.1} MB{}",
            path.display(),
            self.entries(),
            self.keys.len(),
            self.duration_s(),
            self.file_bytes as f64 / 1e6,
            if self.complete {
                ""
            } else {
                " — INCOMPLETE: the file ends inside a record (its recorder was killed or the disk filled); \
                 everything listed is readable"
            }
        );
        let _ = writeln!(
            out,
            "{:<16} {:<14} {:>8} {:>8} {:>12}  WRITERS",
            "KEY", "KIND", "ENTRIES", "RATE_HZ", "PAYLOAD_MB"
        );
        for (key, s) in &self.keys {
            let _ = writeln!(
                out,
                "{:<16} {:<14} {:>8} {:>8.2} {:>12.2}  {}",
                key,
                s.kinds.join("/"),
                s.entries,
                rate(s),
                s.bytes as f64 / 1e6,
                s.writers.join(", ")
            );
        }
        out
    }

    /// `bb info --json`.
    pub fn json(&self) -> serde_json::Value {
        let keys: serde_json::Map<String, serde_json::Value> = self
            .keys
            .iter()
            .map(|(k, s)| {
                (
                    k.clone(),
                    serde_json::json!({
                        "kinds": s.kinds,
                        "entries": s.entries,
                        "invalidations": s.invalidations,
                        "rate_hz": rate(s),
                        "payload_bytes": s.bytes,
                        "writers": s.writers,
                    }),
                )
            })
            .collect();
        serde_json::json!({
            "complete": self.complete,
            "entries": self.entries(),
            "duration_s": self.duration_s(),
            "file_bytes": self.file_bytes,
            "keys": keys,
        })
    }
}

/// Writes per second between a key's first and last entry.
fn rate(s: &KeySummary) -> f64 {
    let span = s.last_ns.saturating_sub(s.first_ns) as f64 / 1e9;
    if s.entries > 1 && span > 0.0 {
        (s.entries - 1) as f64 / span
    } else {
        0.0
    }
}
