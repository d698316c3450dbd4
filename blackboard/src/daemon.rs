//! The blackboard daemon: the single authority over entries.
//!
//! It owns the writer of the table (an iceoryx2 blackboard of [`EntrySlot`]s), serves write requests, applies
//! the paper's priority rule, stamps time, validity, writer and sequence, fires the key's trigger on accepted
//! writes and tells the writer its verdict, and journals each accepted write for the readers that must see every
//! one ([`journal`]). It never touches payload bytes: those stay in the writer's publisher memory and readers take
//! the samples themselves.

pub mod journal;

use std::collections::HashMap;
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::node::NodeView;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use shared::protocol::{CheckedRequest, Op, Outcome, Request, Verdict};
use shared::value::SmallValue;
use shared::{clock, keys, Domain, EntrySlot, KeyName, MAX_ENTRIES};

use crate::error::{ipc, Error, Result};
use crate::files;
use crate::ipc::{self as services, SlotIndex, TRIGGER_EVENT};
use crate::signals;
use crate::snapshot::{Saved, Snapshot};
use journal::Journal;

/// Node name of the daemon; clients and the inspector find it by this name.
pub const DAEMON_NODE_NAME: &str = "blackboardd";

/// How often the daemon removes dead processes' resources.
const HOUSEKEEPING: Duration = Duration::from_millis(200);

/// Least time between two snapshots. A small value accepted while the last snapshot is older than this is
/// handed to the housekeeping thread at once; under a stream of writes, at most this long after it was accepted.
/// So an accepted small-value write is in the snapshot file within this pace plus one file write (about a
/// millisecond), whether or not any client is alive (docs/ARCHITECTURE.md, "Entries valid at the crash").
pub const SNAPSHOT_PACE: Duration = Duration::from_millis(20);

/// What the daemon found when it started, for its log.
#[derive(Debug, Clone, Copy)]
pub struct StartReport {
    /// Dead processes whose resources were removed.
    pub dead_cleaned: usize,
    /// Entries found in a table that outlived the previous daemon (held by live clients).
    pub recovered_from_table: usize,
    /// Entries restored from the snapshot file when no table survived.
    pub recovered_from_snapshot: usize,
}

/// The daemon's mutable state: the authoritative copy of the table and the ports it writes through.
struct State {
    cfg: Config,
    slots: Vec<EntrySlot>,
    index: HashMap<String, usize>,
    // Entry handles are taken per update, never held: a handle marks its entry in shared memory as owned, and
    // a daemon killed while holding one would leave the entry owned by a dead process for good.
    writer: iceoryx2::port::writer::Writer<ipc::Service, SlotIndex>,
    stuck: Vec<bool>,
    triggers: HashMap<usize, Notifier<ipc::Service>>,
    journal: Journal,
    node: Node<ipc::Service>,
    snapshot: Snapshot,
    dirty: bool,
}

/// A running daemon, ready to serve.
pub struct Daemon {
    domain: Domain,
    state: State,
    server: iceoryx2::port::server::Server<ipc::Service, Request, (), Verdict, ()>,
    wake: iceoryx2::port::listener::Listener<ipc::Service>,
    replies: Notifier<ipc::Service>,
    report: StartReport,
    // Dropped last: ports above refer to these services.
    _table: iceoryx2::service::port_factory::blackboard::PortFactory<ipc::Service, SlotIndex>,
    _exchange: services::Exchange,
    // Declared last: removes the domain's remaining files once every port above is gone.
    _leftovers: services::DomainLeftovers,
}

impl Daemon {
    /// Starts the daemon of `domain`: removes what dead processes left, refuses to run beside a live daemon,
    /// reattaches to a table that outlived a crashed daemon (or restores the snapshot), and opens its ports.
    pub fn start(domain: &Domain) -> Result<Self> {
        let cfg = services::config(domain)?;
        // Before any iceoryx2 call: a file another user planted under our names is refused here, never opened.
        files::prepare_daemon(domain)?;
        let dead_cleaned = services::remove_dead_nodes(&cfg);
        if let Some(pid) = live_daemon_pid(&cfg) {
            return Err(Error::AlreadyRunning {
                domain: domain.name().to_owned(),
                pid,
            });
        }
        let node = services::node(&cfg, DAEMON_NODE_NAME, "daemon")?;

        // Request side first, the table last: clients wait for the table, so once they see it everything they
        // need exists.
        let exchange = services::Exchange::open(&node)?;
        let server = exchange.requests.server_builder().create().map_err(ipc(
            "create the request server (is another daemon starting?)",
        ))?;
        let (wake, replies) = services::event_ports(
            &exchange.wake,
            "the daemon's wake-up listener",
            &exchange.replies,
            "the reply notifier",
        )?;
        let journal = Journal::open(&node)?;

        let snapshot = Snapshot::new(domain.root().join("table.snapshot"));
        let (table, slots, recovered_from_table, recovered_from_snapshot) =
            match services::open_table(&node) {
                Ok(table) => {
                    let slots = read_table(&table)?;
                    let n = slots.iter().filter(|s| !s.key.is_empty()).count();
                    (table, slots, n, 0)
                }
                Err(_) => {
                    let table = services::create_table(&node)?;
                    let slots = snapshot.load();
                    let n = slots.iter().filter(|s| !s.key.is_empty()).count();
                    (table, slots, 0, n)
                }
            };
        let writer = table.writer_builder().create().map_err(ipc(
            "create the table writer (a previous daemon's writer is still registered)",
        ))?;
        let stuck: Vec<bool> = (0..MAX_ENTRIES)
            .map(|i| writer.entry::<EntrySlot>(&(i as SlotIndex)).is_err())
            .collect();
        for (i, _) in stuck.iter().enumerate().filter(|(_, s)| **s) {
            tracing::error!(
                "table slot {i} (key {:?}) is still owned by the killed daemon, which died in the middle of updating                  it; that key is frozen until every process of the domain has stopped",
                slots[i].key.as_str()
            );
        }
        let mut index = HashMap::new();
        for (i, s) in slots.iter().enumerate() {
            if !s.key.is_empty() {
                index.insert(s.key.as_str().to_owned(), i);
            }
        }
        // A restored snapshot must reach shared memory before anyone reads it.
        if recovered_from_snapshot > 0 {
            for (i, s) in slots.iter().enumerate() {
                if let Ok(h) = writer.entry::<EntrySlot>(&(i as SlotIndex)) {
                    h.update_with_copy(*s);
                }
            }
        }
        // The files iceoryx2 just made for our ports, some writable by every user, become owner-only now rather
        // than at the first housekeeping round.
        if let Err(e) = files::restrict_shm(domain) {
            tracing::warn!("{e}");
        }
        let report = StartReport {
            dead_cleaned,
            recovered_from_table,
            recovered_from_snapshot,
        };
        Ok(Self {
            domain: domain.clone(),
            state: State {
                cfg,
                slots,
                index,
                writer,
                stuck,
                triggers: HashMap::new(),
                journal,
                node,
                snapshot,
                dirty: false,
            },
            server,
            wake,
            replies,
            report,
            _table: table,
            _exchange: exchange,
            _leftovers: services::DomainLeftovers::new(domain),
        })
    }

    /// What the start found.
    pub fn report(&self) -> StartReport {
        self.report
    }

    /// The domain served.
    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    /// Serves requests until SIGINT or SIGTERM, then saves the snapshot and returns.
    pub fn run(self) -> Result<()> {
        let Daemon {
            mut state,
            server,
            wake,
            replies,
            ..
        } = self;
        // One listener and a deadline: waiting on the listener itself is a single blocking receive, where a wait
        // set adds an epoll round and its own bookkeeping to every request's path.
        let housekeeper = Housekeeper::start(state.cfg.clone(), state.snapshot.clone());
        let mut next_cleanup = Instant::now() + HOUSEKEEPING;
        // When the last snapshot was handed over: the next one may go at `last_snapshot + SNAPSHOT_PACE`.
        let mut last_snapshot = Instant::now()
            .checked_sub(SNAPSHOT_PACE)
            .unwrap_or_else(Instant::now);
        let served = loop {
            if signals::termination_requested() {
                break Ok(());
            }
            let deadline = if state.dirty {
                last_snapshot + SNAPSHOT_PACE
            } else if housekeeper.is_none() {
                next_cleanup
            } else {
                // Nothing is due here: the housekeeping thread cleans; this wake only bounds the wait.
                Instant::now() + HOUSEKEEPING
            };
            let left = deadline.saturating_duration_since(Instant::now());
            match signals::timed_wait(&wake, |_| {}, left) {
                Ok(()) => {}
                Err(Error::Interrupted) => break Ok(()),
                Err(e) => break Err(e),
            }
            if let Err(e) = serve(&mut state, &server, &replies) {
                break Err(e);
            }
            let now = Instant::now();
            if housekeeper.is_none() && now >= next_cleanup {
                chores(&state.cfg);
                next_cleanup = now + HOUSEKEEPING;
            }
            if state.dirty && now >= last_snapshot + SNAPSHOT_PACE {
                state.hand_over_snapshot(housekeeper.as_ref());
                last_snapshot = now;
            }
        };
        // Pending snapshot writes finish before the last one, written here.
        if let Some(h) = housekeeper {
            h.stop();
        }
        state.hand_over_snapshot(None);
        served?;
        // The node goes with `state`; the rest of `self`, the leftover sweep last, drops after this body.
        drop(state);
        Ok(())
    }
}

/// Serves every request waiting in the server's queue.
fn serve(
    state: &mut State,
    server: &iceoryx2::port::server::Server<ipc::Service, Request, (), Verdict, ()>,
    replies: &Notifier<ipc::Service>,
) -> Result<()> {
    while let Some(active) = server.receive().map_err(ipc("receive a request"))? {
        let req = *active.payload();
        let (verdict, fire) = state.decide(&req, clock::now_ns());
        if let Some(slot) = fire {
            // Journalled before the trigger: a reader the trigger wakes finds the write in the journal. (After
            // it, a woken recorder that took the daemon's CPU read the journal before the write was in it, and
            // got it a frame late.)
            state.journal.publish(&state.slots[slot]);
            state.fire(slot);
        }
        if let Err(e) = active.send_copy(verdict) {
            // The writer died between asking and hearing back: nothing to tell anyone.
            tracing::debug!("verdict for {:?} not delivered: {e:?}", req.key);
        }
        let wanted = req.reply_listener;
        replies.for_each_listener(|monofier, details| {
            if details.listener_id.value() == wanted {
                let _ = monofier.notify();
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
    }
    Ok(())
}

impl State {
    /// Applies one request to the table. Returns the verdict and, for an accepted write, the slot to trigger.
    fn decide(&mut self, req: &Request, now: u64) -> (Verdict, Option<usize>) {
        let refuse = |o: Outcome, held: u8| (Verdict::error(o, held), None);
        let CheckedRequest { op, key, kind } = match req.check() {
            Ok(checked) => checked,
            Err(r) => return refuse(r.outcome, r.held_kind),
        };
        let slot = match self.slot_of(&key, op, now) {
            Some(s) if self.stuck[s] => return refuse(Outcome::BadRequest, 0),
            Some(s) => s,
            None if op == Op::Invalidate => {
                // Nothing to invalidate: the entry is already invalid everywhere.
                return (Verdict::error(Outcome::Accepted, 0), None);
            }
            None => return refuse(Outcome::TableFull, 0),
        };
        let entry = &mut self.slots[slot];
        let h = &mut entry.header;
        if !h.accepts(req.priority, now) {
            h.refused += 1;
            let v = Verdict::on_entry(Outcome::Refused, slot as u32, h);
            let copy = *entry;
            self.store(slot, copy);
            return (v, None);
        }
        if h.seq > 0 && now > h.written_ns {
            let inst = 1e9 / (now - h.written_ns) as f64;
            h.rate_hz = if h.rate_hz == 0.0 {
                inst
            } else {
                0.8 * h.rate_hz + 0.2 * inst
            };
        }
        h.seq += 1;
        h.written_ns = now;
        h.expires_ns = if req.validity_ns == 0 {
            0
        } else {
            now.saturating_add(req.validity_ns)
        };
        h.priority = req.priority;
        h.writer_id = req.client_id;
        h.writer_pid = req.pid;
        h.writer_name = req.client_name;
        h.kind = kind as u8;
        if kind.is_payload() {
            h.payload_origin = req.client_id;
            h.payload_seq = req.payload_seq;
            h.payload_len = req.len;
            entry.value = SmallValue::empty();
        } else {
            h.payload_origin = 0;
            h.payload_seq = 0;
            h.payload_len = 0;
            entry.value = req.value;
        }
        let v = Verdict::on_entry(Outcome::Accepted, slot as u32, h);
        let copy = *entry;
        self.store(slot, copy);
        // The snapshot holds small values only, so a frame or feature write leaves it as it was.
        if !kind.is_payload() {
            self.dirty = true;
        }
        (v, Some(slot))
    }

    /// Publishes one slot to the table.
    fn store(&self, slot: usize, value: EntrySlot) {
        match self.writer.entry::<EntrySlot>(&(slot as SlotIndex)) {
            Ok(h) => h.update_with_copy(value),
            Err(e) => tracing::error!("table slot {slot} cannot be updated: {e:?}"),
        }
    }

    /// The slot of `key`, taking one for a new key (not for an invalidation): a free slot, else the slot of an
    /// undeclared key that is no longer valid (expired or invalidated), which that key gives up.
    fn slot_of(&mut self, key: &KeyName, op: Op, now: u64) -> Option<usize> {
        if let Some(&i) = self.index.get(key.as_str()) {
            return Some(i);
        }
        if op == Op::Invalidate {
            return None;
        }
        let slot = self.slot_for_new_key(key, now)?;
        let old = self.slots[slot].key;
        if !old.is_empty() {
            tracing::info!(
                "key {old} is no longer valid and was never declared: its table slot {slot} goes to {key}"
            );
            self.index.remove(old.as_str());
            // The notifier belongs to the old key's trigger service.
            self.triggers.remove(&slot);
        }
        self.slots[slot] = EntrySlot::empty();
        self.slots[slot].key = *key;
        self.index.insert(key.as_str().to_owned(), slot);
        Some(slot)
    }

    /// Which slot a key without one gets, if any. Every system key not yet written keeps a free slot of its own,
    /// so undeclared keys can never crowd out `name` or `camera`.
    fn slot_for_new_key(&self, key: &KeyName, now: u64) -> Option<usize> {
        let usable = |i: &usize| !self.stuck[*i];
        let mut empty = (0..self.slots.len())
            .filter(usable)
            .filter(|&i| self.slots[i].key.is_empty());
        let reserved = if keys::spec(key.as_str()).is_some() {
            0
        } else {
            keys::SYSTEM_KEYS
                .iter()
                .filter(|k| !self.index.contains_key(k.name))
                .count()
        };
        if let Some(i) = empty.clone().nth(reserved) {
            return Some(i);
        }
        // The least recently written of the reclaimable slots: the one least likely to be read again.
        let reclaimable = (0..self.slots.len()).filter(usable).filter(|&i| {
            let s = &self.slots[i];
            !s.key.is_empty() && keys::spec(s.key.as_str()).is_none() && !s.header.is_valid(now)
        });
        reclaimable
            .min_by_key(|&i| self.slots[i].header.written_ns)
            .or_else(|| if reserved == 0 { empty.next() } else { None })
    }

    /// Wakes everyone waiting on the slot's key.
    fn fire(&mut self, slot: usize) {
        if !self.triggers.contains_key(&slot) {
            let key = self.slots[slot].key;
            let notifier = services::trigger(&self.node, key.as_str()).and_then(|s| {
                s.notifier_builder()
                    .create()
                    .map_err(ipc(format!("create the trigger notifier of {key}")))
            });
            match notifier {
                Ok(n) => {
                    self.triggers.insert(slot, n);
                }
                Err(e) => {
                    tracing::error!("{e}");
                    return;
                }
            }
        }
        if let Some(n) = self.triggers.get(&slot) {
            if let Err(e) = n.notify_with_custom_event_id(EventId::new(TRIGGER_EVENT)) {
                tracing::warn!("trigger of {} failed: {e:?}", self.slots[slot].key);
            }
        }
    }

    /// Gives the housekeeping thread the small values to write if one changed; writes them here without one (or
    /// when it is gone).
    fn hand_over_snapshot(&mut self, housekeeper: Option<&Housekeeper>) {
        if !self.dirty {
            return;
        }
        let saved = Snapshot::prepare(&self.slots);
        let unsent = match housekeeper {
            Some(h) => h.save(saved),
            None => Some(saved),
        };
        match unsent.map(|saved| self.snapshot.write(&saved)) {
            None | Some(Ok(())) => self.dirty = false,
            Some(Err(e)) => tracing::warn!("snapshot not saved: {e}"),
        }
    }
}

/// The periodic file-system chore: dead processes' resources removed.
fn chores(cfg: &Config) {
    let cleaned = services::remove_dead_nodes(cfg);
    if cleaned > 0 {
        tracing::info!("removed the resources of {cleaned} dead process(es)");
    }
}

/// The snapshot waiting for the housekeeping thread. One place, not a queue: a newer snapshot replaces one not
/// yet written, so a slow disk costs intermediate snapshots, never memory.
#[derive(Default)]
struct PendingSave {
    saved: Option<Saved>,
    stop: bool,
}

type SaveSlot = std::sync::Arc<(Mutex<PendingSave>, Condvar)>;

/// The daemon's second thread: dead processes' cleanup and snapshot writes, which take milliseconds of file
/// system work, kept off the path of the requests.
struct Housekeeper {
    pending: SaveSlot,
    thread: std::thread::JoinHandle<()>,
}

impl Housekeeper {
    /// Starts the thread; `None` (logged) if it cannot be made, and the daemon does the chores itself.
    fn start(cfg: Config, snapshot: Snapshot) -> Option<Self> {
        let pending: SaveSlot = Default::default();
        let theirs = pending.clone();
        let work = move || housekeeping(&cfg, &snapshot, &theirs);
        match std::thread::Builder::new()
            .name("housekeeping".into())
            .spawn(work)
        {
            Ok(thread) => Some(Self { pending, thread }),
            Err(e) => {
                tracing::warn!("no housekeeping thread ({e}); the daemon's loop does the chores");
                None
            }
        }
    }

    /// Hands over a snapshot to write, replacing one still waiting; gives it back if the thread is gone.
    fn save(&self, saved: Saved) -> Option<Saved> {
        if self.thread.is_finished() {
            return Some(saved);
        }
        let (lock, wake) = &*self.pending;
        let Ok(mut pending) = lock.lock() else {
            return Some(saved);
        };
        pending.saved = Some(saved);
        wake.notify_one();
        None
    }

    /// Lets the waiting write finish and ends the thread.
    fn stop(self) {
        let (lock, wake) = &*self.pending;
        if let Ok(mut pending) = lock.lock() {
            pending.stop = true;
            wake.notify_one();
        }
        if self.thread.join().is_err() {
            tracing::warn!("the housekeeping thread had panicked");
        }
    }
}

/// The housekeeping thread's loop: writes each snapshot handed over, removes dead processes' resources every
/// [`HOUSEKEEPING`], and ends once asked to with nothing left to write.
fn housekeeping(cfg: &Config, snapshot: &Snapshot, pending: &SaveSlot) {
    let (lock, wake) = &**pending;
    let mut next_cleanup = Instant::now() + HOUSEKEEPING;
    loop {
        let (saved, stop) = {
            let Ok(mut guard) = lock.lock() else {
                return;
            };
            while guard.saved.is_none() && !guard.stop {
                let left = next_cleanup.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    break;
                }
                guard = match wake.wait_timeout(guard, left) {
                    Ok((g, _)) => g,
                    Err(_) => return,
                };
            }
            (guard.saved.take(), guard.stop)
        };
        match saved {
            Some(saved) => {
                if let Err(e) = snapshot.write(&saved) {
                    tracing::warn!("snapshot not saved: {e}");
                }
            }
            None if stop => return,
            None => {}
        }
        if Instant::now() >= next_cleanup {
            chores(cfg);
            next_cleanup = Instant::now() + HOUSEKEEPING;
        }
    }
}

/// Reads every slot of an existing table.
fn read_table(
    table: &iceoryx2::service::port_factory::blackboard::PortFactory<ipc::Service, SlotIndex>,
) -> Result<Vec<EntrySlot>> {
    let (_reader, handles) = services::slot_handles(table, "read the surviving table", "read")?;
    Ok(handles.iter().map(|h| *h.get()).collect())
}

/// Process id of a live daemon of this domain, if one runs.
fn live_daemon_pid(cfg: &Config) -> Option<u32> {
    let mut pid = None;
    let _ = Node::<ipc::Service>::list(cfg, |state| {
        if let NodeState::Alive(view) = &state {
            if let Some(details) = view.details() {
                if details.name().as_str() == DAEMON_NODE_NAME {
                    pid = Some(details.process_id().value() as u32);
                    return CallbackProgression::Stop;
                }
            }
        }
        CallbackProgression::Continue
    });
    pid
}
