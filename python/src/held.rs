//! The samples that arrays read from the blackboard hold, and the way back for one whose last array is dropped
//! on another thread.
//!
//! iceoryx2's samples, and the `Rc` that shares one among the arrays over it, belong to the thread that read
//! them. Python may drop the last array anywhere (a thread pool's worker), so a sample let go on another thread
//! is not released there: it is handed back, untouched, to its space's [`Returns`], and released by the space's
//! own thread when it next reads a payload or closes. (PyO3 alone would leak it with a warning on stderr, and its
//! channel would have lost one of its 4 borrowed samples for good.)

use std::mem::ManuallyDrop;
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::{self, ThreadId};

use blackboard::SharedPayload;
use pyo3::exceptions::PyRuntimeError;
use pyo3::PyResult;
use shared::payload::{Audio, Features, Frame, PayloadType};

/// A payload read from the blackboard, holding its sample.
pub enum Held {
    Frame(SharedPayload<Frame>),
    Features(SharedPayload<Features>),
    Audio(SharedPayload<Audio>),
}

impl Held {
    /// The payload if it is of kind `P`.
    pub fn shared<P: PayloadType>(&self) -> Option<&SharedPayload<P>> {
        let any: &dyn std::any::Any = match self {
            Held::Frame(p) => p,
            Held::Features(p) => p,
            Held::Audio(p) => p,
        };
        any.downcast_ref()
    }
}

/// A held sample on its way back to the thread that read it.
struct Moved {
    _held: Held,
}

// SAFETY: a `Moved` is never used on the thread it is moved from or through: it is stored in a `Returns` and
// dropped by the thread that read it (`Returns::release`), so its reference counts and its sample are only ever
// touched there.
unsafe impl Send for Moved {}

/// What other threads handed back to one space's thread.
#[derive(Default)]
struct Mailbox {
    moved: Vec<Moved>,
    /// The space is gone: nothing more can be released on its thread.
    closed: bool,
}

/// Samples handed back by other threads, released by the space's own thread.
#[derive(Default)]
pub struct Returns(Mutex<Mailbox>);

impl Returns {
    /// Releases what other threads handed back. Only on the space's thread (the one every sample came from).
    pub fn release(&self) {
        let moved = std::mem::take(&mut self.lock().moved);
        drop(moved);
    }

    /// Releases what was handed back, and takes nothing more: the space is closing (on its thread).
    pub fn close(&self) {
        let moved = {
            let mut mailbox = self.lock();
            mailbox.closed = true;
            std::mem::take(&mut mailbox.moved)
        };
        drop(moved);
    }

    fn hand_back(&self, held: Held) {
        let mut mailbox = self.lock();
        if mailbox.closed {
            // Its thread will release nothing more, and releasing it here could race that thread's own use of
            // the reference count: it stays borrowed until the process ends (ARCHITECTURE, Agents in Python).
            std::mem::forget(held);
        } else {
            mailbox.moved.push(Moved { _held: held });
        }
    }

    fn lock(&self) -> MutexGuard<'_, Mailbox> {
        // A panic while the lock was held left a list of samples, still valid.
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// A held sample that knows its thread: dropped there it is released, dropped elsewhere it is handed back.
pub struct OnThread {
    held: ManuallyDrop<Held>,
    thread: ThreadId,
    returns: Arc<Returns>,
}

// SAFETY: the held sample is only used on `thread` (`get` refuses every other) and is either dropped there or
// moved, untouched, into `returns`, whose owner drops it there (see `Moved`).
unsafe impl Send for OnThread {}
// SAFETY: through a shared reference only `get` reaches the sample, and only on `thread`.
unsafe impl Sync for OnThread {}

impl OnThread {
    /// `held`, read on this thread; handed back through `returns` if dropped on another.
    pub fn new(held: Held, returns: &Arc<Returns>) -> Self {
        Self {
            held: ManuallyDrop::new(held),
            thread: thread::current().id(),
            returns: Arc::clone(returns),
        }
    }

    /// The held sample, on the thread that read it; on another thread a `RuntimeError`.
    pub fn get(&self) -> PyResult<&Held> {
        if thread::current().id() == self.thread {
            Ok(&self.held)
        } else {
            Err(PyRuntimeError::new_err(
                "a payload's header and entry are read on the thread that read the payload (its array's data \
                 may be read on any thread): take what you need there, e.g. dict(frame.base.header)",
            ))
        }
    }
}

impl Drop for OnThread {
    fn drop(&mut self) {
        // SAFETY: taken once, here, and never used again.
        let held = unsafe { ManuallyDrop::take(&mut self.held) };
        if thread::current().id() == self.thread {
            drop(held);
        } else {
            self.returns.hand_back(held);
        }
    }
}
