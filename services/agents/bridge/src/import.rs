//! The receiving half: Zenoh hands each message of an imported key to [`Importer::on_message`] on its own
//! threads; a message that passes every check goes to the writer thread of the machine it came from, which writes
//! it into the local blackboard under the paper's rule — the sender's priority, the validity it had left less the
//! time in transit — as client `bridge@<origin host>`, so `bb list` shows where an entry came from and the
//! sending half knows never to send it back.

use std::collections::HashMap;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use blackboard::{PayloadWriter, Space, WriteOptions, WriteOutcome};
use shared::bridge::{self, Body, Envelope, FrameEncoding, Origin, WireError};
use shared::payload::{Audio, Features, Frame, PayloadType};
use shared::record::Recorded;
use shared::{clock, keys, Domain};

use crate::export::{unix_ns, IMPORTED_PREFIX};
use crate::frames::Jpeg;
use crate::stats::{Complaints, Counter};

/// Messages waiting for one origin's writer: a little over a frame period's worth. A writer further behind
/// than that (the daemon restarting) drops the newest; the ones waiting are newer than anything it holds.
const QUEUE: usize = 8;
/// A peer whose wall clock differs from ours by more than this is taken to have a wrong clock: the time in
/// transit is then not subtracted (validity is carried as the sender had it left).
const MAX_TRANSIT_NS: u64 = 5_000_000_000;
/// Most machines one bridge writes for; messages from more are dropped.
const MAX_ORIGINS: usize = 16;

/// One message that passed the checks, as it arrived.
struct Arrival {
    envelope: Envelope,
    body: Vec<u8>,
    /// Our monotonic and wall clocks when it arrived.
    received_ns: u64,
    received_unix_ns: u64,
}

/// The writer thread of one origin.
struct OriginWriter {
    queue: SyncSender<Arrival>,
    thread: JoinHandle<()>,
}

/// The receiving half, shared by the subscribers' callbacks.
pub struct Importer {
    domain: Domain,
    own: Origin,
    imports: Vec<String>,
    counters: HashMap<String, Arc<Counter>>,
    writers: Mutex<HashMap<String, OriginWriter>>,
    complaints: Complaints,
}

impl Importer {
    /// An importer writing `imports` into `domain`, for a bridge that sends as `own`.
    pub fn new(domain: Domain, own: Origin, imports: &[String]) -> Self {
        Self {
            domain,
            own,
            imports: imports.to_vec(),
            counters: imports
                .iter()
                .map(|k| (k.clone(), Arc::new(Counter::new(k, "imported"))))
                .collect(),
            writers: Mutex::new(HashMap::new()),
            complaints: Complaints::new(),
        }
    }

    /// Checks one message that came on the key expression of import `key` and hands it to its origin's writer;
    /// anything wrong is logged (rate-limited) and the message dropped, nothing written.
    pub fn on_message(&self, key: &str, key_expr: &str, bytes: &[u8]) {
        let received_ns = clock::now_ns();
        let received_unix_ns = unix_ns();
        // Refused before it is parsed: the most a declared key can hold, its envelope and a JPEG's headers.
        let limit =
            keys::spec(key).map_or(0, |s| s.max_len * 4) + bridge::MAX_ENVELOPE + (64 << 10);
        if bytes.len() > limit {
            self.complaints.complain(
                "oversized",
                &format!(
                    "dropped a message of {} bytes on {key_expr}: over the {limit} bytes key {key:?} can hold",
                    bytes.len()
                ),
            );
            return;
        }
        let (envelope, body) = match bridge::decode(bytes) {
            Ok(m) => m,
            Err(e) => {
                // Each kind of fault is rate-limited on its own, so one flood hides no other.
                let (kind, hint) = match &e {
                    WireError::Version(_) => (
                        "version",
                        " (run the same whatisthis version on both machines)",
                    ),
                    WireError::Magic(_) => (
                        "foreign",
                        " (something else publishes on this link's key expressions)",
                    ),
                    WireError::Truncated(_) => ("truncated", ""),
                    WireError::EnvelopeTooLong(_) | WireError::Envelope(_) => ("envelope", ""),
                    WireError::Undeclared(_) => ("undeclared", ""),
                    WireError::Kind { .. } => ("kind", ""),
                    WireError::TooLarge { .. } => ("too large", ""),
                    WireError::Body { .. } | WireError::Header { .. } => ("body", ""),
                };
                self.complaints
                    .complain(kind, &format!("dropped a message on {key_expr}: {e}{hint}"));
                return;
            }
        };
        if envelope.key != key || !self.imports.iter().any(|k| k == key) {
            self.complaints.complain(
                "misaddressed",
                &format!(
                    "dropped a message on {key_expr}: it is a write of {:?}, which this bridge does not import there",
                    envelope.key
                ),
            );
            return;
        }
        if envelope.origin == self.own {
            self.complaints.complain(
                "own",
                &format!(
                    "dropped a write of {key} that names this bridge ({} in {}) as its origin: do two bridges on the \
                     link share a host name?",
                    self.own.host, self.own.domain
                ),
            );
            return;
        }
        let arrival = Arrival {
            body: body.to_vec(),
            envelope,
            received_ns,
            received_unix_ns,
        };
        self.dispatch(arrival);
    }

    /// Queues the arrival for its origin's writer, starting that writer the first time.
    fn dispatch(&self, arrival: Arrival) {
        let host = arrival.envelope.origin.host.clone();
        let key = arrival.envelope.key.clone();
        let mut writers = self.writers.lock().unwrap_or_else(|p| p.into_inner());
        // A writer whose thread ended (it could not reach the daemon) is started again by the next message.
        if writers.get(&host).is_some_and(|w| w.thread.is_finished()) {
            writers.remove(&host);
        }
        if !writers.contains_key(&host) {
            if writers.len() >= MAX_ORIGINS {
                self.complaints.complain(
                    "origins",
                    &format!(
                        "dropped a write from {host}: this bridge already writes for {MAX_ORIGINS} machines"
                    ),
                );
                return;
            }
            match self.start_writer(&host) {
                Ok(w) => {
                    writers.insert(host.clone(), w);
                }
                Err(e) => {
                    self.complaints.complain(
                        "thread",
                        &format!("cannot start the writer for {host}: {e}"),
                    );
                    return;
                }
            }
        }
        let Some(w) = writers.get(&host) else {
            return;
        };
        match w.queue.try_send(arrival) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                if let Some(c) = self.counters.get(&key) {
                    c.fail(&format!(
                        "the local blackboard is behind the link ({QUEUE} writes from {host} waiting): dropped"
                    ));
                }
            }
            Err(TrySendError::Disconnected(_)) => {
                writers.remove(&host);
            }
        }
    }

    fn start_writer(&self, host: &str) -> std::io::Result<OriginWriter> {
        let (queue, arrivals) = mpsc::sync_channel(QUEUE);
        let domain = self.domain.clone();
        let counters = self.counters.clone();
        let host = host.to_owned();
        let thread = std::thread::Builder::new()
            .name(format!("import {host}"))
            .spawn(move || write_for(&domain, &host, &arrivals, &counters))?;
        Ok(OriginWriter { queue, thread })
    }

    /// Stops every writer (after the subscribers are gone) and waits for them, so each leaves the blackboard
    /// cleanly.
    pub fn shutdown(&self) {
        let writers: Vec<OriginWriter> = {
            let mut w = self.writers.lock().unwrap_or_else(|p| p.into_inner());
            w.drain().map(|(_, w)| w).collect()
        };
        for w in writers {
            drop(w.queue);
            if w.thread.join().is_err() {
                tracing::warn!("an import writer ended with a panic");
            }
        }
        for c in self.counters.values() {
            c.summary();
        }
    }
}

/// One origin's writer: a blackboard client of its own, named after the origin.
fn write_for(
    domain: &Domain,
    host: &str,
    arrivals: &Receiver<Arrival>,
    counters: &HashMap<String, Arc<Counter>>,
) {
    let name = format!("{IMPORTED_PREFIX}{host}");
    let space = match Space::builder(&name).domain(domain.clone()).open() {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!("cannot write for {host}: {e}");
            return;
        }
    };
    tracing::info!("writing what {host} sends into {domain} as {name}");
    let mut local = Local::new(&space, host);
    loop {
        match arrivals.recv_timeout(Duration::from_millis(200)) {
            Ok(a) => {
                let Some(counter) = counters.get(&a.envelope.key) else {
                    continue;
                };
                match local.write(&a) {
                    Ok(Some(o)) if o.accepted() => counter.done(),
                    Ok(Some(o)) => {
                        counter.refused();
                        tracing::debug!("{}: refused by the priority rule: {o:?}", a.envelope.key);
                    }
                    Ok(None) => counter.stale(),
                    Err(e) => counter.fail(&format!("{e:#}")),
                }
            }
            Err(RecvTimeoutError::Timeout) if blackboard::agent::termination_requested() => return,
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return,
        }
    }
}

/// An origin's payload writers and what it knows of that machine's clock.
struct Local<'s> {
    space: &'s Space,
    host: String,
    frames: HashMap<String, PayloadWriter<'s, Frame>>,
    features: HashMap<String, PayloadWriter<'s, Features>>,
    audio: HashMap<String, PayloadWriter<'s, Audio>>,
    pixels: Vec<u8>,
    clock_warned: bool,
}

impl<'s> Local<'s> {
    fn new(space: &'s Space, host: &str) -> Self {
        Self {
            space,
            host: host.to_owned(),
            frames: HashMap::new(),
            features: HashMap::new(),
            audio: HashMap::new(),
            pixels: Vec::new(),
            clock_warned: false,
        }
    }

    /// The time the message spent in transit, by the two wall clocks; 0 when they cannot be trusted.
    fn transit_ns(&mut self, a: &Arrival) -> u64 {
        let sent = a.envelope.sent_unix_ns;
        // A millisecond of disagreement either way is within what NTP keeps.
        let plausible = a.received_unix_ns + 1_000_000 >= sent
            && a.received_unix_ns.saturating_sub(sent) <= MAX_TRANSIT_NS;
        if !plausible && !self.clock_warned {
            self.clock_warned = true;
            let skew = (i128::from(a.received_unix_ns) - i128::from(sent)) as f64 / 1e9;
            tracing::warn!(
                "the wall clocks of this machine and {} differ by {skew:+.3} s: writes from there keep the validity \
                 they had left when sent (the time in transit is not subtracted); synchronise the clocks (NTP, chrony)",
                self.host
            );
        }
        if plausible {
            a.received_unix_ns.saturating_sub(sent)
        } else {
            0
        }
    }

    /// Writes the arrival; `None` when its validity ran out on the way.
    fn write(&mut self, a: &Arrival) -> anyhow::Result<Option<WriteOutcome>> {
        let e = &a.envelope;
        let transit = self.transit_ns(a);
        // The sender's "sent" is our arrival less the transit; its monotonic times move by the same amount.
        let sent_here = a.received_ns.saturating_sub(transit);
        let now = clock::now_ns();
        let validity = match e.validity_left_ns {
            None => None,
            Some(left) => {
                let expires = sent_here.saturating_add(left);
                if expires <= now {
                    return Ok(None);
                }
                Some((expires - now) as f64 / 1e9)
            }
        };
        let options = WriteOptions {
            validity,
            priority: e.stamp.priority,
        };
        let moved = |t: u64| {
            let shifted = i128::from(t) - i128::from(e.sent_ns) + i128::from(sent_here);
            u64::try_from(shifted.max(0)).unwrap_or(u64::MAX)
        };
        let key = e.key.as_str();
        let space = self.space;
        Ok(Some(match &e.body {
            Body::Nothing => space.with(None, e.stamp.priority).invalidate(key)?,
            Body::Small { .. } => {
                let Some(value) = bridge::small_value(e, &a.body)? else {
                    anyhow::bail!("{key}: not a small value");
                };
                space.write_opts(key, &value, options)?
            }
            Body::Frame { meta, encoding } => {
                let header = Frame::header(meta, 0, moved);
                let data: &[u8] = match encoding {
                    FrameEncoding::Raw => &a.body,
                    FrameEncoding::Jpeg => {
                        let jpeg = Jpeg::open(&a.body, meta.width, meta.height)
                            .map_err(|why| anyhow::anyhow!("{key}: {why}"))?;
                        self.pixels.resize(header.byte_len(), 0);
                        jpeg.decode_into(&mut self.pixels)
                            .map_err(|why| anyhow::anyhow!("{key}: {why}"))?;
                        &self.pixels
                    }
                };
                let w = writer(space, &mut self.frames, key)?;
                w.write_slice(header, data, options)?
            }
            Body::Features { meta } => {
                let values: Vec<f32> = bytemuck::pod_collect_to_vec(&a.body);
                let header = Features::header(meta, values.len(), moved);
                writer(space, &mut self.features, key)?.write_slice(header, &values, options)?
            }
            Body::Audio { meta } => {
                let samples: Vec<i16> = bytemuck::pod_collect_to_vec(&a.body);
                let header = Audio::header(meta, samples.len(), moved);
                writer(space, &mut self.audio, key)?.write_slice(header, &samples, options)?
            }
        }))
    }
}

/// The key's payload writer, made the first time.
fn writer<'s, 'm, P: PayloadType>(
    space: &'s Space,
    writers: &'m mut HashMap<String, PayloadWriter<'s, P>>,
    key: &str,
) -> blackboard::Result<&'m mut PayloadWriter<'s, P>> {
    Ok(match writers.entry(key.to_owned()) {
        std::collections::hash_map::Entry::Occupied(w) => w.into_mut(),
        std::collections::hash_map::Entry::Vacant(slot) => slot.insert(space.payload_writer(key)?),
    })
}
