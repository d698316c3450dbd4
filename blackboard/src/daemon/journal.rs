//! The daemon's journal of accepted writes: every write the daemon accepts, as the table slot it made (key,
//! header, small value), published in the order of acceptance on the publish–subscribe service
//! `whatisthis/journal`.
//!
//! The table keeps each key's newest entry only, so a reader woken late finds the writes in between gone. A
//! reader that must see every write — `bb record` — reads the journal instead, and finds a payload's sample in
//! its channel by the (origin, seq) the header names. Refused writes are never in it.
//!
//! An accepted write is journalled just before its trigger fires, so a reader woken by the trigger finds it there.
//! The other clients pay nothing measurable: without a journal reader connected the daemon only looks at the
//! service's subscriber count (one load from shared memory); with one, it copies the 1.2 KB slot into a loaned
//! sample and queues it, about a microsecond before the trigger. A reader's queue overflows oldest first rather
//! than hold the daemon up; a reader that falls further behind than [`JOURNAL_DEPTH`] writes finds the key's
//! sequence numbers skip, and says so.

use std::marker::PhantomData;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe;
use shared::EntrySlot;

use crate::error::{ipc, Error, Result};
use crate::space::Space;

/// Accepted writes a journal reader's queue holds: how far behind it may fall (3 s of a system of 8 cameras at
/// 30 fps and its usual keys, about 300 writes a second). Its cost is the daemon's: one 1.2 KB slot per write
/// queued, for each reader, in the daemon's publisher memory (about 1.3 MB per reader).
pub const JOURNAL_DEPTH: usize = 1024;

/// Journal readers at once (recorders: the supervisor's and a user's `bb record`, with room to spare).
const MAX_READERS: usize = 4;

type JournalService = publish_subscribe::PortFactory<ipc::Service, EntrySlot, ()>;

/// The journal's service, with the same qualities whoever opens it first.
fn service(node: &Node<ipc::Service>) -> Result<JournalService> {
    let name = "whatisthis/journal";
    let service_name = ServiceName::new(name).map_err(ipc(format!("name the service {name}")))?;
    node.service_builder(&service_name)
        .publish_subscribe::<EntrySlot>()
        // A restarted daemon's publisher beside one of a killed daemon not yet cleaned up.
        .max_publishers(2)
        .max_subscribers(MAX_READERS)
        .history_size(0)
        .subscriber_max_buffer_size(JOURNAL_DEPTH)
        .subscriber_max_borrowed_samples(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(ipc(format!("open the journal service {name}")))
}

/// The daemon's side: publishes each accepted write.
pub(crate) struct Journal {
    publisher: Publisher<ipc::Service, EntrySlot, ()>,
    // Declared last: the publisher refers to the service.
    service: JournalService,
}

impl Journal {
    pub(crate) fn open(node: &Node<ipc::Service>) -> Result<Self> {
        let service = service(node)?;
        let publisher = service
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(ipc("create the journal publisher"))?;
        Ok(Self { publisher, service })
    }

    /// Publishes the slot an accepted write made, if anyone reads the journal.
    pub(crate) fn publish(&self, slot: &EntrySlot) {
        if self.service.dynamic_config().number_of_subscribers() == 0 {
            return;
        }
        if let Err(e) = self.publisher.send_copy(*slot) {
            // The reader finds the key's sequence skip and counts the write as missed.
            tracing::warn!(
                "write {} of {} not journalled: {e:?}",
                slot.header.seq,
                slot.key
            );
        }
    }
}

/// A reader of the journal: every accepted write from the moment it was opened, in the order the daemon
/// accepted them.
pub struct JournalReader<'s> {
    subscriber: Subscriber<ipc::Service, EntrySlot, ()>,
    // Held, never read: the subscriber needs the service alive.
    _service: JournalService,
    _space: PhantomData<&'s Space>,
}

impl<'s> JournalReader<'s> {
    /// Starts reading the journal of `space`'s domain: writes accepted from now on (the daemon sees the reader
    /// at its next accepted write). An error if no daemon publishes it, rather than a reader that would wait for
    /// ever and see nothing missed.
    pub fn open(space: &'s Space) -> Result<Self> {
        let service = service(space.node())?;
        // The daemon makes its publisher before the table that clients wait for: none means no daemon journals.
        if service.dynamic_config().number_of_publishers() == 0 {
            return Err(Error::Ipc {
                context: "read the daemon's journal of accepted writes".into(),
                detail: "no daemon of this domain publishes it (one older than this client? rebuild both)".into(),
            });
        }
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(ipc("create the journal subscriber"))?;
        Ok(Self {
            subscriber,
            _service: service,
            _space: PhantomData,
        })
    }

    /// The next accepted write not yet read, if one is there.
    pub fn receive(&mut self) -> Result<Option<EntrySlot>> {
        let sample = self
            .subscriber
            .receive()
            .map_err(ipc("receive from the journal"))?;
        Ok(sample.map(|s| *s.payload()))
    }
}
