//! The client side: [`Space`], one process's handle on a domain's blackboard, with the paper's semantics.
//!
//! Reads come straight from the daemon's table in shared memory (a copy of a small slot, no round trip).
//! Writes go to the daemon as requests and return its verdict. A client that starts before the daemon waits for
//! it; when the daemon dies and comes back, the next request is re-sent until the new daemon answers.

use std::cell::RefCell;
use std::collections::HashMap;
use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::reader::Reader;
use iceoryx2::prelude::*;
use shared::payload::PayloadType;
use shared::protocol::{Op, Outcome, Request, Verdict};
use shared::value::{Value, ValueKind};
use shared::{clock, keys, Domain, EntrySlot, KeyName, Label};

use crate::error::{ipc, Error, Result};
use crate::ipc::{self as services, SlotIndex};
use crate::payload::{PayloadReader, PayloadWriter};
use crate::signals;
use crate::trigger::Trigger;

/// How long one request waits for a verdict before it is sent again (a restarted daemon never saw it).
const RESEND_AFTER: Duration = Duration::from_millis(100);

/// Validity and priority of writes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WriteOptions {
    /// Seconds the value stays valid; `None` for no expiry.
    pub validity: Option<f64>,
    /// Write priority (the paper's default is 1.0).
    pub priority: f64,
}

impl Default for WriteOptions {
    fn default() -> Self {
        Self {
            validity: None,
            priority: 1.0,
        }
    }
}

/// Outcome of a write as the daemon decided it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum WriteOutcome {
    /// Stored: readers see it and triggers fired. `seq` is the entry's sequence number after it.
    Accepted {
        /// The entry's sequence number.
        seq: u64,
        /// When the daemon accepted it (monotonic ns).
        written_ns: u64,
        /// When it expires (monotonic ns, 0 for never).
        expires_ns: u64,
    },
    /// Refused: a valid entry of higher priority holds the key.
    Refused {
        /// The priority held.
        held_priority: f64,
        /// When the held entry expires (monotonic ns, 0 for never).
        held_until_ns: u64,
    },
}

impl WriteOutcome {
    /// Whether the write was accepted.
    pub fn accepted(&self) -> bool {
        matches!(self, Self::Accepted { .. })
    }
}

/// Builds a [`Space`].
#[derive(Clone, Debug)]
pub struct SpaceBuilder {
    name: String,
    domain: Option<Domain>,
    wait_for_daemon: Option<Duration>,
    request_timeout: Duration,
}

impl SpaceBuilder {
    /// A client named `name` (the agent's name; it appears as the writer of its entries).
    pub fn new(name: &str) -> Self {
        Self {
            name: name.to_owned(),
            domain: None,
            wait_for_daemon: None,
            request_timeout: Duration::from_secs(3),
        }
    }

    /// The domain; without it `WHATISTHIS_DOMAIN` or the default domain.
    pub fn domain(mut self, domain: Domain) -> Self {
        self.domain = Some(domain);
        self
    }

    /// How long `open` waits for the daemon; `None` (the default) waits until it comes.
    pub fn wait_for_daemon(mut self, wait: Option<Duration>) -> Self {
        self.wait_for_daemon = wait;
        self
    }

    /// How long one write waits for the daemon's verdict, re-sending meanwhile, before it fails.
    pub fn request_timeout(mut self, timeout: Duration) -> Self {
        self.request_timeout = timeout;
        self
    }

    /// Connects, waiting for the daemon as configured.
    pub fn open(self) -> Result<Space> {
        let domain = match self.domain {
            Some(d) => d,
            None => Domain::resolve(None)?,
        };
        let cfg = services::config(&domain)?;
        // Before any iceoryx2 call: a file another user planted under our names is refused here, never opened.
        crate::files::prepare_client(&domain)?;
        // Until the table is there, the client waits without a node: one that gives up has then made nothing in
        // /dev/shm (its node would have left the domain's node counter behind), and removes nothing either, as
        // the last process of a domain does, while a daemon starting meanwhile may be making its files.
        let start = Instant::now();
        let wait = self.wait_for_daemon;
        let no_node_yet = |pause| {
            std::thread::sleep(pause);
            if signals::termination_requested() {
                Err(Error::Interrupted)
            } else {
                Ok(())
            }
        };
        let table_there = || services::table_exists(&cfg).then_some(());
        poll_daemon(&domain, start, wait, table_there, no_node_yet)?;
        // Made before the node so that it is dropped after it on every way out: a client that fails now is still
        // the domain's last process when the daemon is gone again.
        let leftovers = services::DomainLeftovers::new(&domain);
        let node = services::node(&cfg, &sanitize(&self.name), "client")?;
        // A client may be the domain's first process: what its node made, some of it writable by every user,
        // becomes owner-only now.
        if let Err(e) = crate::files::restrict_shm(&domain) {
            tracing::warn!("{e}");
        }
        let open = || services::open_table(&node).ok();
        let table = poll_daemon(&domain, start, wait, open, |d| signals::sleep(&node, d))?;
        let (reader, handles) = services::slot_handles(&table, "create the table reader", "open")?;
        let exchange = services::Exchange::open(&node)?;
        let client = exchange
            .requests
            .client_builder()
            .create()
            .map_err(ipc("create the request client"))?;
        let (replies, wake) = services::event_ports(
            &exchange.replies,
            "the reply listener",
            &exchange.wake,
            "the daemon notifier",
        )?;
        Ok(Space {
            domain,
            label: Label::new(&self.name),
            name: self.name,
            client_id: rand::random::<u64>() | 1,
            request_timeout: self.request_timeout,
            options: WriteOptions::default(),
            slots: RefCell::new(HashMap::new()),
            handles,
            client,
            wake,
            replies,
            _ports: (reader, table, exchange),
            node,
            _leftovers: leftovers,
        })
    }
}

/// Node names only allow some characters; agent names are free text.
fn sanitize(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .take(48)
        .collect();
    if s.is_empty() {
        "client".into()
    } else {
        s
    }
}

/// Asks `ready` every 20 ms, sleeping with `sleep` between, until it gives a value or `wait` has passed since
/// `start`.
fn poll_daemon<T>(
    domain: &Domain,
    start: Instant,
    wait: Option<Duration>,
    mut ready: impl FnMut() -> Option<T>,
    mut sleep: impl FnMut(Duration) -> Result<()>,
) -> Result<T> {
    let mut told = false;
    loop {
        if let Some(t) = ready() {
            return Ok(t);
        }
        let waited = start.elapsed();
        if wait.is_some_and(|w| waited >= w) {
            return Err(Error::DaemonUnavailable {
                domain: domain.name().to_owned(),
                waited,
            });
        }
        if !told && waited > Duration::from_secs(1) {
            tracing::info!("waiting for the blackboard daemon of domain {domain}…");
            told = true;
        }
        sleep(Duration::from_millis(20))?;
    }
}

type TablePorts = (
    Reader<ipc::Service, SlotIndex>,
    iceoryx2::service::port_factory::blackboard::PortFactory<ipc::Service, SlotIndex>,
    services::Exchange,
);

/// One process's connection to a domain's blackboard.
pub struct Space {
    domain: Domain,
    name: String,
    label: Label,
    client_id: u64,
    request_timeout: Duration,
    options: WriteOptions,
    slots: RefCell<HashMap<String, usize>>,
    handles: Vec<services::SlotHandle>,
    client: Client<ipc::Service, Request, (), Verdict, ()>,
    wake: Notifier<ipc::Service>,
    replies: Listener<ipc::Service>,
    _ports: TablePorts,
    node: Node<ipc::Service>,
    // Declared last so it runs after the node is gone.
    _leftovers: services::DomainLeftovers,
}

/// A [`Space`] seen through other write options: `space.with(validity, priority).write(key, value)`.
pub struct With<'a> {
    space: &'a Space,
    options: WriteOptions,
}

impl With<'_> {
    /// Writes a small value with these options.
    pub fn write(&self, key: &str, value: impl Into<Value>) -> Result<WriteOutcome> {
        self.space.write_opts(key, &value.into(), self.options)
    }

    /// Invalidates the entry with these options' priority.
    pub fn invalidate(&self, key: &str) -> Result<WriteOutcome> {
        self.space.invalidate_opts(key, self.options.priority)
    }
}

impl Space {
    /// Connects the agent `name` to the domain from `WHATISTHIS_DOMAIN` (or the default), waiting for the daemon.
    pub fn open(name: &str) -> Result<Self> {
        SpaceBuilder::new(name).open()
    }

    /// A builder for other settings.
    pub fn builder(name: &str) -> SpaceBuilder {
        SpaceBuilder::new(name)
    }

    /// The domain.
    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    /// The agent name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// This client's id as recorded in entries it writes.
    pub fn client_id(&self) -> u64 {
        self.client_id
    }

    /// The iceoryx2 node.
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// Sleeps for `duration`; `Err(Error::Interrupted)` as soon as SIGINT or SIGTERM arrives. Any other
    /// interruption (the process stopped and continued) sleeps on.
    pub fn sleep(&self, duration: Duration) -> Result<()> {
        signals::sleep(&self.node, duration)
    }

    /// Writes with the given validity (seconds, `None` for no expiry) and priority.
    pub fn with(&self, validity: Option<f64>, priority: f64) -> With<'_> {
        With {
            space: self,
            options: WriteOptions { validity, priority },
        }
    }

    /// Writes a small value at priority 1.0 with no expiry.
    pub fn write(&self, key: &str, value: impl Into<Value>) -> Result<WriteOutcome> {
        self.write_opts(key, &value.into(), self.options)
    }

    /// Writes a small value with explicit options.
    pub fn write_opts(
        &self,
        key: &str,
        value: &Value,
        options: WriteOptions,
    ) -> Result<WriteOutcome> {
        let key_name = KeyName::new(key)?;
        let kind = value.kind();
        if let Value::Text(text) = value {
            keys::check(key, kind, text.len(), 1)?;
        }
        let encoded = value.encode()?;
        keys::check(key, kind, encoded.as_bytes().len(), 1)?;
        let mut req = self.request(Op::Write, kind as u8, key_name, options)?;
        req.len = encoded.as_bytes().len() as u64;
        req.value = encoded;
        self.submit(key, kind, &req)
    }

    /// Writes "nothing" at priority 1.0: the entry becomes invalid (if the priority rule allows).
    pub fn invalidate(&self, key: &str) -> Result<WriteOutcome> {
        self.invalidate_opts(key, self.options.priority)
    }

    fn invalidate_opts(&self, key: &str, priority: f64) -> Result<WriteOutcome> {
        let key_name = KeyName::new(key)?;
        let options = WriteOptions {
            validity: None,
            priority,
        };
        let req = self.request(Op::Invalidate, ValueKind::Nothing as u8, key_name, options)?;
        self.submit(key, ValueKind::Nothing, &req)
    }

    /// Reads a small value; `None` if the entry is invalid (never written, expired, invalidated) or holds a
    /// payload.
    pub fn read(&self, key: &str) -> Result<Option<Value>> {
        KeyName::new(key)?;
        Ok(self.entry(key).and_then(|s| s.small_value(clock::now_ns())))
    }

    /// Reads a small value, or `default` if the entry is invalid — the paper's read.
    pub fn read_or(&self, key: &str, default: impl Into<Value>) -> Result<Value> {
        Ok(self.read(key)?.unwrap_or_else(|| default.into()))
    }

    /// The entry's slot (header and small value) as the daemon last wrote it, valid or not; `None` if the key
    /// has never been written.
    pub fn entry(&self, key: &str) -> Option<EntrySlot> {
        if let Some(&i) = self.slots.borrow().get(key) {
            let s = *self.handles[i].get();
            if s.key.as_str() == key {
                return Some(s);
            }
        }
        // Unknown or moved (a restarted daemon without snapshot may place keys anew): search the table.
        for (i, h) in self.handles.iter().enumerate() {
            let s = *h.get();
            if s.key.as_str() == key {
                self.slots.borrow_mut().insert(key.to_owned(), i);
                return Some(s);
            }
        }
        None
    }

    /// Every key in the table, with its slot.
    pub fn list(&self) -> Vec<EntrySlot> {
        self.handles
            .iter()
            .map(|h| *h.get())
            .filter(|s| !s.key.is_empty())
            .collect()
    }

    /// A trigger that wakes on every accepted write of `key`.
    pub fn trigger(&self, key: &str) -> Result<Trigger> {
        KeyName::new(key)?;
        Trigger::new(&self.node, key)
    }

    /// A writer of payloads of kind `P` (frames, features, audio) for `key`.
    pub fn payload_writer<P: PayloadType>(&self, key: &str) -> Result<PayloadWriter<'_, P>> {
        check_payload_key::<P>(key)?;
        PayloadWriter::new(self, key)
    }

    /// A reader of payloads of kind `P` for `key`, that hands out the current sample itself.
    pub fn payload_reader<P: PayloadType>(&self, key: &str) -> Result<PayloadReader<'_, P>> {
        check_payload_key::<P>(key)?;
        PayloadReader::new(self, key)
    }

    /// A request for `key`; refuses a priority or validity the daemon could not honour.
    pub(crate) fn request(
        &self,
        op: Op,
        kind: u8,
        key: KeyName,
        options: WriteOptions,
    ) -> Result<Request> {
        let priority = shared::entry::check_priority(options.priority)?;
        let validity_ns = shared::entry::validity_ns(options.validity)?;
        Ok(Request::new(
            op,
            kind,
            key,
            priority,
            validity_ns,
            self.client_id,
            self.label,
            self.replies.id().value(),
        ))
    }

    /// Sends a request until a daemon answers or the timeout passes, and turns the verdict into a result.
    pub(crate) fn submit(&self, key: &str, kind: ValueKind, req: &Request) -> Result<WriteOutcome> {
        let verdict = self.exchange(req)?;
        match Outcome::from_u8(verdict.outcome) {
            Outcome::Accepted => {
                if verdict.slot != u32::MAX {
                    self.slots
                        .borrow_mut()
                        .insert(key.to_owned(), verdict.slot as usize);
                }
                Ok(WriteOutcome::Accepted {
                    seq: verdict.seq,
                    written_ns: verdict.written_ns,
                    expires_ns: verdict.expires_ns,
                })
            }
            Outcome::Refused => Ok(WriteOutcome::Refused {
                held_priority: verdict.priority,
                held_until_ns: verdict.expires_ns,
            }),
            Outcome::WrongType => Err(Error::WrongType {
                key: key.to_owned(),
                held: ValueKind::from_u8(verdict.held_kind).name(),
                given: kind.name(),
            }),
            Outcome::TooLarge => Err(Error::PayloadSize {
                key: key.to_owned(),
                len: req.len as usize,
                why: "larger than the key's declared maximum",
            }),
            Outcome::TableFull => Err(Error::TableFull),
            Outcome::BadRequest => Err(Error::BadRequest(key.to_owned())),
            Outcome::BadPriority => Err(Error::WriteParam(
                shared::entry::WriteParamError::Priority(req.priority),
            )),
        }
    }

    fn exchange(&self, req: &Request) -> Result<Verdict> {
        let start = Instant::now();
        loop {
            // A full client (responses of earlier timed-out requests still pending) is no reason to give up.
            let pending = match self.client.send_copy(*req) {
                Ok(p) => Some(p),
                Err(e) => {
                    tracing::debug!("request not sent: {e:?}");
                    None
                }
            };
            if let Err(e) = self.wake.notify() {
                tracing::debug!("daemon not notified: {e:?}");
            }
            let resend_at = Instant::now() + RESEND_AFTER;
            loop {
                if let Some(p) = &pending {
                    match p.receive() {
                        Ok(Some(response)) => return Ok(*response.payload()),
                        Ok(None) => {}
                        Err(e) => tracing::debug!("no verdict: {e:?}"),
                    }
                }
                let now = Instant::now();
                if now >= resend_at {
                    break;
                }
                if start.elapsed() >= self.request_timeout {
                    return Err(Error::DaemonUnavailable {
                        domain: self.domain.name().to_owned(),
                        waited: start.elapsed(),
                    });
                }
                let wait = (resend_at - now).min(Duration::from_millis(20));
                signals::timed_wait(&self.replies, |_| {}, wait)?;
            }
            if start.elapsed() >= self.request_timeout {
                return Err(Error::DaemonUnavailable {
                    domain: self.domain.name().to_owned(),
                    waited: start.elapsed(),
                });
            }
        }
    }
}

fn check_payload_key<P: PayloadType>(key: &str) -> Result<()> {
    KeyName::new(key)?;
    match keys::spec(key) {
        Some(s) if s.kind != P::KIND => {
            let known: Vec<&str> = keys::SYSTEM_KEYS
                .iter()
                .filter(|k| k.kind == P::KIND)
                .map(|k| k.name)
                .collect();
            Err(Error::UnknownKey {
                key: key.to_owned(),
                kind: P::KIND.name(),
                known: known.join(", "),
            })
        }
        _ => Ok(()),
    }
}
