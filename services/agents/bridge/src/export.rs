//! The sending half: wakes on the triggers of the exported keys, reads each accepted write with its header (a
//! payload's sample from its channel) and publishes it on the link. Publishing never blocks: Zenoh drops what a
//! congested or lost link cannot take, so a local writer is never held up by the network.

use std::time::{Duration, Instant};

use blackboard::{Flow, PayloadReader, Space, Waiter, Wake};
use shared::bridge::{self, Body, Envelope, FrameEncoding, Origin};
use shared::payload::{Audio, Features, Frame};
use shared::record::{AudioMeta, FeatureMeta, FrameMeta, Stamp};
use shared::value::ValueKind;
use shared::{clock, keys, EntryHeader};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

use crate::settings::{Export, Settings};
use crate::stats::Counter;

/// How often the loop looks at the stop signal and reports its counts when asked (debug log).
const TICK: Duration = Duration::from_secs(1);

/// The writer name of every write a bridge imported (`bridge@<origin host>`): such a write is never exported
/// again, by this bridge or any other, so no write can go round a loop of links.
pub const IMPORTED_PREFIX: &str = "bridge@";

/// Whether the entry's last write came in over a bridge.
pub fn is_imported(h: &EntryHeader) -> bool {
    h.writer_name.as_str().starts_with(IMPORTED_PREFIX)
}

/// Where an exported key's values come from.
enum Source<'s> {
    Small,
    Frame(PayloadReader<'s, Frame>),
    Features(PayloadReader<'s, Features>),
    Audio(PayloadReader<'s, Audio>),
}

/// One exported key.
struct Exported<'s> {
    spec: Export,
    source: Source<'s>,
    publisher: zenoh::pubsub::Publisher<'static>,
    /// The entry's sequence number last looked at.
    seen: u64,
    counts: Counter,
}

/// Runs the sending half until SIGINT/SIGTERM.
pub fn run(space: &Space, session: &zenoh::Session, settings: &Settings) -> anyhow::Result<()> {
    let origin = Origin {
        host: settings.host.clone(),
        domain: space.domain().name().to_owned(),
    };
    let mut exported = Vec::new();
    let mut waiter = Waiter::new();
    for spec in &settings.export {
        let kind = keys::spec(&spec.key)
            .map(|s| s.kind)
            .unwrap_or(ValueKind::Nothing);
        let source = match kind {
            ValueKind::Frame => Source::Frame(space.payload_reader(&spec.key)?),
            ValueKind::Features => Source::Features(space.payload_reader(&spec.key)?),
            ValueKind::Audio => Source::Audio(space.payload_reader(&spec.key)?),
            _ => Source::Small,
        };
        // Frames yield to everything else on a busy link: a late feature vector or transcript costs more than a
        // frame, which the next one replaces anyway.
        let priority = if kind == ValueKind::Frame {
            Priority::Data
        } else {
            Priority::InteractiveHigh
        };
        let publisher = session
            .declare_publisher(settings.key_expr(&spec.key))
            .congestion_control(CongestionControl::Drop)
            .priority(priority)
            .express(true)
            .wait()
            .map_err(|e| anyhow::anyhow!("declare the publisher of {}: {e}", spec.key))?;
        waiter.add_trigger(space.trigger(&spec.key)?);
        exported.push(Exported {
            spec: spec.clone(),
            source,
            publisher,
            // What the table holds when the bridge starts is sent too: a peer that connects late still gets
            // the current value of a key written rarely (a name, the dialogue).
            seen: 0,
            counts: Counter::new(&spec.key, "sent"),
        });
    }
    waiter.add_timer(TICK);
    for e in &mut exported {
        send(space, e, &origin);
    }
    let mut last_report = Instant::now();
    let mut peers = Peers::default();
    peers.look(session);
    waiter.run(|wake| {
        match wake {
            Wake::Trigger(i, _) => send(space, &mut exported[i], &origin),
            Wake::Timer(_) => {
                peers.look(session);
                if last_report.elapsed() >= Duration::from_secs(10) {
                    for e in &exported {
                        e.counts.report();
                    }
                    last_report = Instant::now();
                }
            }
        }
        Flow::Continue
    })?;
    for e in &exported {
        e.counts.summary();
    }
    Ok(())
}

/// The Zenoh peers this bridge is linked to, so that a link made or lost is said in the log (what a user looks
/// for first when the other machine's entries do not come).
#[derive(Default)]
struct Peers {
    linked: Vec<String>,
}

impl Peers {
    fn look(&mut self, session: &zenoh::Session) {
        let now: Vec<String> = session
            .info()
            .peers_zid()
            .wait()
            .map(|z| z.to_string())
            .collect();
        for p in now.iter().filter(|p| !self.linked.contains(p)) {
            tracing::info!("linked to Zenoh peer {p}");
        }
        for p in self.linked.iter().filter(|p| !now.contains(p)) {
            tracing::warn!(
                "lost Zenoh peer {p}: its imported entries expire as their validity says"
            );
        }
        self.linked = now;
    }
}

/// Sends the key's current write if it is new, valid, and not itself imported.
fn send(space: &Space, e: &mut Exported<'_>, origin: &Origin) {
    match message(space, e, origin) {
        Ok(Some(bytes)) => {
            let n = bytes.len();
            match e.publisher.put(bytes).wait() {
                Ok(()) => e.counts.sent(n),
                Err(err) => e.counts.fail(&format!("Zenoh refused the message: {err}")),
            }
        }
        Ok(None) => {}
        Err(err) => e.counts.fail(&format!("{err:#}")),
    }
}

/// The message for the key's newest accepted write; `None` when there is nothing to send.
fn message(
    space: &Space,
    e: &mut Exported<'_>,
    origin: &Origin,
) -> anyhow::Result<Option<Vec<u8>>> {
    let key = e.spec.key.as_str();
    let Some(slot) = space.entry(key) else {
        return Ok(None);
    };
    if slot.header.seq <= e.seen {
        return Ok(None);
    }
    let kind = slot.header.kind();
    let (header, body, bytes) = match (&mut e.source, kind) {
        (_, ValueKind::Nothing) => (slot.header, Body::Nothing, Vec::new()),
        (Source::Small, kind) if !kind.is_payload() => (
            slot.header,
            Body::Small {
                value: kind.name().to_owned(),
            },
            slot.value.as_bytes().to_vec(),
        ),
        (Source::Frame(r), ValueKind::Frame) => {
            let Some(v) = r.last_accepted()? else {
                return Ok(None);
            };
            let meta = FrameMeta::from(v.header());
            let (encoding, bytes) = match e.spec.jpeg {
                Some(quality) => (
                    FrameEncoding::Jpeg,
                    crate::frames::jpeg(v.data(), meta.width, meta.height, quality)?,
                ),
                None => (FrameEncoding::Raw, v.data().to_vec()),
            };
            (*v.entry(), Body::Frame { meta, encoding }, bytes)
        }
        (Source::Features(r), ValueKind::Features) => {
            let Some(v) = r.last_accepted()? else {
                return Ok(None);
            };
            let meta = FeatureMeta::from(v.header());
            let bytes = bytemuck::cast_slice(v.data()).to_vec();
            (*v.entry(), Body::Features { meta }, bytes)
        }
        (Source::Audio(r), ValueKind::Audio) => {
            let Some(v) = r.last_accepted()? else {
                return Ok(None);
            };
            let meta = AudioMeta::from(v.header());
            let bytes = bytemuck::cast_slice(v.data()).to_vec();
            (*v.entry(), Body::Audio { meta }, bytes)
        }
        (_, kind) => anyhow::bail!(
            "{key} holds {}, not what this domain declares for it",
            kind.name()
        ),
    };
    // The payload reader hands out the newest sample with the write that made it current, which may be newer
    // than the slot read above.
    e.seen = e.seen.max(header.seq).max(slot.header.seq);
    if is_imported(&header) {
        return Ok(None);
    }
    let now = clock::now_ns();
    if header.expires_ns != 0 && header.expires_ns <= now {
        // Expired before it could be sent (the bridge was held off the CPU): the peer must not get it as valid.
        e.counts.stale();
        return Ok(None);
    }
    let envelope = Envelope {
        key: key.to_owned(),
        origin: origin.clone(),
        stamp: Stamp::of(&header),
        validity_left_ns: (header.expires_ns != 0).then(|| header.expires_ns - now),
        sent_ns: now,
        sent_unix_ns: unix_ns(),
        body,
    };
    Ok(Some(bridge::encode(&envelope, &bytes)))
}

/// The wall clock, ns since the Unix epoch.
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_that_came_over_a_bridge_are_known_by_their_writer() {
        let mut h = EntryHeader::empty();
        h.writer_name = shared::Label::new("bridge@machine-b");
        assert!(is_imported(&h));
        h.writer_name = shared::Label::new("perception");
        assert!(!is_imported(&h));
        // The bridge's own agent name is not an import: it never writes under it.
        h.writer_name = shared::Label::new("bridge");
        assert!(!is_imported(&h));
    }
}
