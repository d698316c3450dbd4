//! Payload writers and readers: frames, features and audio without copies.
//!
//! A writer loans a sample from its own publisher memory, fills it in place, publishes it, then asks the daemon
//! to make it the key's current value. A reader receives samples into its queue and hands out the one the
//! table names as current — the sample itself, borrowed from shared memory, never a copy. Samples that are
//! published but not (yet) accepted are kept a little in case the verdict comes, then dropped.

use std::collections::VecDeque;
use std::rc::{Rc, Weak};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use shared::payload::{PayloadTag, PayloadType};
use shared::protocol::Op;
use shared::{clock, keys, EntryHeader, KeyName};

use crate::error::{ipc, Error, Result};
use crate::ipc as services;
use crate::space::{Space, WriteOptions, WriteOutcome};
use crate::trigger::Trigger;

/// Samples a reader keeps besides the current one; with the current one and the one being received this stays
/// within the channel's 4 borrowed samples.
const KEEP_NEWER: usize = 3;

/// One key's payload channel, as a writer or a reader on a space holds it.
struct Channel<'s, P: PayloadType> {
    space: &'s Space,
    key: String,
    // Held, never read: the ports made on it need the service alive.
    _service: services::PayloadService<P>,
}

impl<'s, P: PayloadType> Channel<'s, P> {
    /// Opens the channel of `key` and makes one port on it with `make`; `port` ("publisher") names it in errors.
    fn open<Port, E: std::fmt::Debug>(
        space: &'s Space,
        key: &str,
        port: &str,
        make: impl FnOnce(&services::PayloadService<P>) -> std::result::Result<Port, E>,
    ) -> Result<(Self, Port)> {
        let service = services::payload::<P>(space.node(), key)?;
        let made = make(&service).map_err(ipc(format!("create the payload {port} of {key}")))?;
        let channel = Self {
            space,
            key: key.to_owned(),
            _service: service,
        };
        Ok((channel, made))
    }
}

/// Writes payloads of kind `P` to one key.
pub struct PayloadWriter<'s, P: PayloadType> {
    key_name: KeyName,
    publisher: Publisher<ipc::Service, [P::Elem], P::Header>,
    seq: u64,
    // Declared last: the publisher refers to the channel's service.
    channel: Channel<'s, P>,
}

impl<'s, P: PayloadType> PayloadWriter<'s, P> {
    pub(crate) fn new(space: &'s Space, key: &str) -> Result<Self> {
        let (channel, publisher) = Channel::open(space, key, "publisher", |service| {
            service
                .publisher_builder()
                .initial_max_slice_len(1)
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .create()
        })?;
        Ok(Self {
            key_name: KeyName::new(key)?,
            publisher,
            seq: 0,
            channel,
        })
    }

    /// Publishes a payload of `len` elements, filled in place by `fill`, and asks the daemon to make it current.
    ///
    /// `fill` gets the header (tag already set) and the sample's elements in shared memory. Its contents on entry
    /// are whatever the memory held (a previous sample, or zeros): `fill` must write every element it means.
    pub fn write_with(
        &mut self,
        len: usize,
        options: WriteOptions,
        fill: impl FnOnce(&mut P::Header, &mut [P::Elem]),
    ) -> Result<WriteOutcome> {
        let elem_bytes = std::mem::size_of::<P::Elem>();
        if len == 0 {
            return Err(Error::PayloadSize {
                key: self.channel.key.clone(),
                len,
                why: "empty payloads are not sent; invalidate the entry instead",
            });
        }
        keys::check(&self.channel.key, P::KIND, len, elem_bytes)?;
        // Checked before publishing, so a refused write leaves no sample behind.
        shared::entry::check_priority(options.priority)?;
        shared::entry::validity_ns(options.validity)?;
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(ipc(format!("loan {len} elements for {}", self.channel.key)))?;
        self.seq += 1;
        let tag = PayloadTag {
            origin: self.channel.space.client_id(),
            seq: self.seq,
            written_ns: clock::now_ns(),
        };
        let mut header = P::Header::default();
        *P::tag_mut(&mut header) = tag;
        let elems = sample.payload_mut();
        // SAFETY: the elements are plain numbers (u8, i16, f32: `Pod`, every bit pattern valid) in shared memory
        // that the kernel zero-filled when it was mapped, so viewing it as initialised is sound; `fill` then
        // overwrites what it needs. This is what lets a camera write a frame straight into shared memory.
        let elems: &mut [P::Elem] = unsafe {
            std::slice::from_raw_parts_mut(elems.as_mut_ptr().cast::<P::Elem>(), elems.len())
        };
        fill(&mut header, elems);
        // The publish time is taken once the payload is complete, so latency measured from it is the transport's
        // alone; when the content was made is the header's business (a frame's `captured_ns`).
        let tag = PayloadTag {
            written_ns: clock::now_ns(),
            ..tag
        };
        *P::tag_mut(&mut header) = tag;
        // SAFETY: as above, every element is a valid value.
        let mut sample = unsafe { sample.assume_init() };
        *sample.user_header_mut() = header;
        sample
            .send()
            .map_err(ipc(format!("publish a sample of {}", self.channel.key)))?;
        let mut req =
            self.channel
                .space
                .request(Op::Write, P::KIND as u8, self.key_name, options)?;
        req.payload_seq = tag.seq;
        req.len = len as u64;
        req.elem_bytes = elem_bytes as u32;
        self.channel.space.submit(&self.channel.key, P::KIND, &req)
    }

    /// Publishes a copy of `data` (for sources that already hold the values elsewhere).
    pub fn write_slice(
        &mut self,
        header: P::Header,
        data: &[P::Elem],
        options: WriteOptions,
    ) -> Result<WriteOutcome> {
        self.write_with(data.len(), options, |h, elems| {
            *h = header;
            elems.copy_from_slice(data);
        })
    }

    /// The key written.
    pub fn key(&self) -> &str {
        &self.channel.key
    }
}

/// The current payload of a key, borrowed from shared memory.
pub struct PayloadView<'r, P: PayloadType> {
    sample: &'r Sample<ipc::Service, [P::Elem], P::Header>,
    entry: EntryHeader,
}

impl<'r, P: PayloadType> PayloadView<'r, P> {
    /// The payload's own header (frame size, feature dimension, …).
    pub fn header(&self) -> &'r P::Header {
        self.sample.user_header()
    }

    /// The elements, in shared memory.
    pub fn data(&self) -> &'r [P::Elem] {
        self.sample.payload()
    }

    /// The table entry that made it current (time, validity, priority, writer).
    pub fn entry(&self) -> &EntryHeader {
        &self.entry
    }
}

type PayloadSample<P> =
    Sample<ipc::Service, [<P as PayloadType>::Elem], <P as PayloadType>::Header>;

/// The current payload of a key that holds its sample itself: the sample stays borrowed from the writer's memory
/// until the last clone of this handle is dropped, however the reader moves on (a NumPy array's base in the
/// Python package, whose lifetime no Rust borrow can bound).
pub struct SharedPayload<P: PayloadType> {
    sample: Rc<PayloadSample<P>>,
    entry: EntryHeader,
}

impl<P: PayloadType> SharedPayload<P> {
    /// The payload, as [`PayloadReader::latest`] gives it.
    pub fn view(&self) -> PayloadView<'_, P> {
        PayloadView {
            sample: &self.sample,
            entry: self.entry,
        }
    }
}

/// Reads the current payload of one key.
pub struct PayloadReader<'s, P: PayloadType> {
    subscriber: Subscriber<ipc::Service, [P::Elem], P::Header>,
    current: Option<Rc<PayloadSample<P>>>,
    newer: VecDeque<PayloadSample<P>>,
    // Samples handed out by `latest_shared` that may still be alive: they count against the channel's borrows.
    shared: Vec<Weak<PayloadSample<P>>>,
    // Declared last: the subscriber and its samples refer to the channel's service.
    channel: Channel<'s, P>,
}

impl<'s, P: PayloadType> PayloadReader<'s, P> {
    pub(crate) fn new(space: &'s Space, key: &str) -> Result<Self> {
        let (channel, subscriber) = Channel::open(space, key, "subscriber", |service| {
            service.subscriber_builder().create()
        })?;
        Ok(Self {
            subscriber,
            current: None,
            newer: VecDeque::new(),
            shared: Vec::new(),
            channel,
        })
    }

    /// A trigger on this key's accepted writes.
    pub fn trigger(&self) -> Result<Trigger> {
        self.channel.space.trigger(&self.channel.key)
    }

    /// The key read.
    pub fn key(&self) -> &str {
        &self.channel.key
    }

    /// The current payload if the entry is valid — the newest accepted sample, older ones dropped.
    pub fn latest(&mut self) -> Result<Option<PayloadView<'_, P>>> {
        let entry = self.advance()?;
        match (&self.current, entry) {
            (Some(s), Some(entry)) => Ok(Some(PayloadView { sample: s, entry })),
            _ => Ok(None),
        }
    }

    /// The sample of the entry's last accepted write whether or not it is still valid: what a recorder records (a
    /// write it wakes for a little late is still a write, though its validity has run out since).
    pub fn last_accepted(&mut self) -> Result<Option<PayloadView<'_, P>>> {
        let entry = self.advance_to(|_| true)?;
        match (&self.current, entry) {
            (Some(s), Some(entry)) => Ok(Some(PayloadView { sample: s, entry })),
            _ => Ok(None),
        }
    }

    /// Like [`latest`](Self::latest), as a handle that keeps the sample alive by itself. Each handle still alive
    /// holds one of the channel's 4 borrowed samples, so a holder keeps at most two or three.
    pub fn latest_shared(&mut self) -> Result<Option<SharedPayload<P>>> {
        let entry = self.advance()?;
        match (&self.current, entry) {
            (Some(s), Some(entry)) => {
                self.shared.retain(|w| w.strong_count() > 0);
                if !self
                    .shared
                    .iter()
                    .any(|w| std::ptr::eq(w.as_ptr(), Rc::as_ptr(s)))
                {
                    self.shared.push(Rc::downgrade(s));
                }
                Ok(Some(SharedPayload {
                    sample: Rc::clone(s),
                    entry,
                }))
            }
            _ => Ok(None),
        }
    }

    /// Hands every sample received since the last call to `each`, in the order the channel delivers them (writer
    /// by writer, each writer's in the order it published), and lets each go at once; returns how many. For a
    /// reader that must see every accepted write rather than the newest — a recorder, which matches each sample
    /// to the journalled write that names it ([`crate::daemon::journal`]): whether a sample was accepted is not
    /// known here. Samples kept by [`latest`](Self::latest) come first; a reader uses one or the other.
    pub fn receive_each(&mut self, mut each: impl FnMut(&P::Header, &[P::Elem])) -> Result<usize> {
        let mut n = 0;
        for s in self.newer.drain(..) {
            each(s.user_header(), s.payload());
            n += 1;
        }
        while let Some(s) = self
            .subscriber
            .receive()
            .map_err(ipc(format!("receive a sample of {}", self.channel.key)))?
        {
            each(s.user_header(), s.payload());
            n += 1;
        }
        Ok(n)
    }

    /// Makes the entry's current sample `current`; its entry header if the entry is valid and that sample is in
    /// hand.
    fn advance(&mut self) -> Result<Option<EntryHeader>> {
        self.advance_to(|entry| entry.is_valid(clock::now_ns()))
    }

    /// [`advance`](Self::advance) for an entry that `wanted` accepts.
    fn advance_to(&mut self, wanted: impl Fn(&EntryHeader) -> bool) -> Result<Option<EntryHeader>> {
        let Some(slot) = self.channel.space.entry(&self.channel.key) else {
            return Ok(None);
        };
        let entry = slot.header;
        if !wanted(&entry) || entry.kind() != P::KIND {
            return Ok(None);
        }
        let want = (entry.payload_origin, entry.payload_seq);
        let tag_of = |s: &Sample<ipc::Service, [P::Elem], P::Header>| {
            let t = P::tag(s.user_header());
            (t.origin, t.seq)
        };
        if self.current.as_deref().map(tag_of) != Some(want) {
            self.drain(want)?;
            if let Some(pos) = self.newer.iter().position(|s| tag_of(s) == want) {
                // Samples before the accepted one can no longer become current.
                self.newer.drain(..pos);
                self.current = self.newer.pop_front().map(Rc::new);
            }
        }
        match &self.current {
            Some(s) if tag_of(s) == want => Ok(Some(entry)),
            _ => Ok(None),
        }
    }

    /// Handed-out samples still alive other than the current one.
    fn held_elsewhere(&self) -> usize {
        let current = self.current.as_ref().map(Rc::as_ptr);
        self.shared
            .iter()
            .filter(|w| w.strong_count() > 0 && Some(w.as_ptr()) != current)
            .count()
    }

    /// Receives pending samples until the one tagged `want` is in hand. It stops there: with several writers on
    /// one key the channel hands out samples writer by writer, not in time order, so draining past the accepted
    /// sample could push it out of the bounded queue behind other writers' refused ones.
    fn drain(&mut self, want: (u64, u64)) -> Result<()> {
        loop {
            // Room for one more borrow before taking it; the oldest pending sample is the least likely to be accepted.
            while !self.newer.is_empty() && self.newer.len() + self.held_elsewhere() >= KEEP_NEWER {
                self.newer.pop_front();
            }
            match self
                .subscriber
                .receive()
                .map_err(ipc(format!(
                    "receive a sample of {} ({} earlier samples still held by their handles count against the \
                     channel's 4 borrowed samples: let old ones go)",
                    self.channel.key,
                    self.held_elsewhere()
                )))?
            {
                Some(sample) => {
                    let t = P::tag(sample.user_header());
                    let found = (t.origin, t.seq) == want;
                    self.newer.push_back(sample);
                    if found {
                        return Ok(());
                    }
                }
                None => return Ok(()),
            }
        }
    }
}
