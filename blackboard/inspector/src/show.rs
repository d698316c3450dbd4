//! How `bb` shows entries: a table for people, JSON for machines, and summaries for payloads.

use std::fmt::Write;
use std::time::{Duration, Instant};

use blackboard::{PayloadView, Space};
use shared::payload::PayloadType;
use shared::value::ValueKind;
use shared::{clock, Audio, EntrySlot, Features, Frame};

fn fmt_opt(x: Option<f64>, unit: &str) -> String {
    x.map_or("-".into(), |v| format!("{v:.3}{unit}"))
}

fn value_text(slot: &EntrySlot, now: u64) -> String {
    let h = &slot.header;
    if h.kind().is_payload() {
        return format!("{} elements", h.payload_len);
    }
    match slot.small_value(now) {
        Some(v) => {
            let s = v.to_string();
            if s.chars().count() > 40 {
                format!("{}…", s.chars().take(40).collect::<String>())
            } else {
                s
            }
        }
        None => "none".into(),
    }
}

/// The table of `bb list`.
pub fn list_table(entries: &[EntrySlot], now: u64) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<16} {:<9} {:>6} {:>9} {:>10} {:>8} {:<14} {:>8} {:>7}  VALUE",
        "KEY", "TYPE", "VALID", "AGE", "VALID_LEFT", "PRIORITY", "WRITER", "RATE_HZ", "SEQ"
    );
    let mut sorted: Vec<&EntrySlot> = entries.iter().collect();
    sorted.sort_by(|a, b| a.key.as_str().cmp(b.key.as_str()));
    for s in sorted {
        let h = &s.header;
        let _ = writeln!(
            out,
            "{:<16} {:<9} {:>6} {:>9} {:>10} {:>8.2} {:<14} {:>8.2} {:>7}  {}",
            s.key.as_str(),
            h.kind().name(),
            if h.is_valid(now) { "yes" } else { "no" },
            fmt_opt(h.age(now), "s"),
            if h.expires_ns == 0 {
                "forever".into()
            } else {
                fmt_opt(h.validity_left(now), "s")
            },
            h.priority,
            format!("{}[{}]", h.writer_name.as_str(), h.writer_pid),
            h.rate_hz,
            h.seq,
            value_text(s, now)
        );
    }
    out
}

/// `bb list --json`: `{"entries":[{...}]}`.
pub fn list_json(entries: &[EntrySlot], now: u64) -> String {
    let items: Vec<serde_json::Value> = entries
        .iter()
        .map(|s| {
            let h = &s.header;
            let value = if h.kind().is_payload() {
                serde_json::Value::Null
            } else {
                match s.small_value(now) {
                    Some(shared::Value::Bool(b)) => b.into(),
                    Some(shared::Value::Int(i)) => i.into(),
                    Some(shared::Value::Float(x)) => x.into(),
                    Some(v) => v.to_string().into(),
                    None => serde_json::Value::Null,
                }
            };
            serde_json::json!({
                "key": s.key.as_str(),
                "type": h.kind().name(),
                "valid": h.is_valid(now),
                "age_s": h.age(now),
                "validity_left_s": h.validity_left(now),
                "priority": h.priority,
                "writer": h.writer_name.as_str(),
                "writer_pid": h.writer_pid,
                "rate_hz": h.rate_hz,
                "seq": h.seq,
                "refused": h.refused,
                "payload_len": if h.kind().is_payload() { Some(h.payload_len) } else { None },
                "value": value,
            })
        })
        .collect();
    serde_json::json!({ "entries": items }).to_string()
}

fn first<T: std::fmt::Display>(xs: &[T], n: usize) -> String {
    let parts: Vec<String> = xs.iter().take(n).map(|x| x.to_string()).collect();
    let more = if xs.len() > n { ", …" } else { "" };
    format!("[{}{more}]", parts.join(", "))
}

fn first_f32(xs: &[f32], n: usize) -> String {
    let parts: Vec<String> = xs.iter().take(n).map(|x| format!("{x:.4}")).collect();
    let more = if xs.len() > n { ", …" } else { "" };
    format!("[{}{more}]", parts.join(", "))
}

/// How long `bb` waits for the current sample of a payload key to reach its fresh subscriber. A subscriber
/// made now receives nothing until the writer's next publish (iceoryx2 hands a new subscriber its history then),
/// so the current sample is in hand at the next accepted write: a frame period, well under this.
const REACH_WAIT: Duration = Duration::from_secs(1);

/// The current sample of `key` described by `describe`; `None` if it did not arrive within [`REACH_WAIT`] (its
/// writer is gone, or writes nothing more).
fn current_sample<P: PayloadType>(
    space: &Space,
    key: &str,
    describe: impl Fn(&PayloadView<'_, P>) -> String,
) -> anyhow::Result<Option<String>> {
    let trigger = space.trigger(key)?;
    let mut reader = space.payload_reader::<P>(key)?;
    let until = Instant::now() + REACH_WAIT;
    loop {
        if let Some(view) = reader.latest()? {
            return Ok(Some(describe(&view)));
        }
        let left = until.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(None);
        }
        // Woken by the next accepted write; the short slice also covers a sample that came before the wait began.
        trigger.wait(left.min(Duration::from_millis(50)))?;
    }
}

/// One line describing the current payload of `key` — never its raw bytes.
pub fn payload_summary(space: &Space, key: &str, kind: ValueKind) -> anyhow::Result<String> {
    // Ages are taken when the sample is in hand, after the wait for it.
    let age_ms = |ns: u64| clock::now_ns().saturating_sub(ns) as f64 / 1e6;
    let gone = |what: &str| format!("{what} (current sample not reachable: its writer is gone)");
    let text = match kind {
        ValueKind::Frame => current_sample::<Frame>(space, key, |v| {
            let h = v.header();
            // The header comes from the writer's shared memory: a wrong one is reported, never trusted.
            if let Err(e) = h.check(v.data().len()) {
                return format!("frame with an inconsistent header, seq {}: {e}", h.tag.seq);
            }
            format!(
                "frame {}x{} rgb, {} bytes, seq {} (camera frame {}), captured {:.1} ms ago, first {}",
                h.width,
                h.height,
                v.data().len(),
                h.tag.seq,
                h.frame_seq,
                age_ms(h.captured_ns),
                first(v.data(), 6)
            )
        })?
        .unwrap_or_else(|| gone("frame")),
        ValueKind::Features => current_sample::<Features>(space, key, |v| {
            let h = v.header();
            format!(
                "features dim {} model {}, seq {}, from frame {} ({:.1} ms after capture), first {}",
                h.dim,
                h.model.as_str(),
                h.tag.seq,
                h.frame_seq,
                h.tag.written_ns.saturating_sub(h.frame_captured_ns) as f64 / 1e6,
                first_f32(v.data(), 6)
            )
        })?
        .unwrap_or_else(|| gone("features")),
        ValueKind::Audio => current_sample::<Audio>(space, key, |v| {
            let h = v.header();
            let secs = v.data().len() as f64 / h.sample_rate.max(1) as f64;
            format!(
                "audio {:.2} s at {} Hz, {} samples, seq {}, ended {:.1} ms ago",
                secs,
                h.sample_rate,
                v.data().len(),
                h.tag.seq,
                age_ms(h.end_ns)
            )
        })?
        .unwrap_or_else(|| gone("audio")),
        _ => "not a payload".into(),
    };
    Ok(text)
}

/// One line of `bb watch`.
pub fn watch_line(
    space: &Space,
    key: &str,
    slot: &EntrySlot,
    missed: u64,
) -> anyhow::Result<String> {
    let now = clock::now_ns();
    let h = &slot.header;
    let value = if !h.is_valid(now) {
        "none".to_string()
    } else if h.kind().is_payload() {
        payload_summary(space, key, h.kind())?
    } else {
        value_text(slot, now)
    };
    let missed = if missed > 0 {
        format!(" (+{missed} more since last line)")
    } else {
        String::new()
    };
    Ok(format!(
        "seq {} priority {} writer {}[{}] validity {}: {value}{missed}",
        h.seq,
        h.priority,
        h.writer_name.as_str(),
        h.writer_pid,
        if h.expires_ns == 0 {
            "forever".into()
        } else {
            fmt_opt(h.validity_left(now), "s")
        },
    ))
}
