//! The hand-over between the blackboard thread and the HTTP side: the newest page state (as JSON) and the
//! newest JPEG, each in a `tokio::sync::watch` channel that the blackboard thread fills without blocking and
//! every stream reads the newest value of. Only plain data crosses here; the blackboard stays in its thread.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::watch;

use crate::encode::Jpeg;

/// How long a single `/frame.jpg` request keeps frames coming without a stream open.
const SNAPSHOT_DEMAND: Duration = Duration::from_secs(2);

/// The newest page state, as one line of JSON.
pub type StateRx = watch::Receiver<Option<Arc<String>>>;
/// The newest picture.
pub type FrameRx = watch::Receiver<Option<Arc<Jpeg>>>;

/// Shared between the blackboard thread (which publishes) and the HTTP side (which sends).
pub struct Hub {
    state: watch::Sender<Option<Arc<String>>>,
    frame: watch::Sender<Option<Arc<Jpeg>>>,
    streams: AtomicUsize,
    frame_streams: AtomicUsize,
    snapshot_until: Mutex<Option<Instant>>,
    max_streams: usize,
}

/// A live stream's place; dropping it (the browser went away) frees the place.
pub struct StreamSlot {
    hub: Arc<Hub>,
    frames: bool,
}

impl Drop for StreamSlot {
    fn drop(&mut self) {
        self.hub.streams.fetch_sub(1, Ordering::SeqCst);
        if self.frames {
            self.hub.frame_streams.fetch_sub(1, Ordering::SeqCst);
        }
    }
}

impl Hub {
    /// A hub allowing `max_streams` live streams (events and pictures together).
    pub fn new(max_streams: usize) -> Arc<Self> {
        Arc::new(Self {
            state: watch::Sender::new(None),
            frame: watch::Sender::new(None),
            streams: AtomicUsize::new(0),
            frame_streams: AtomicUsize::new(0),
            snapshot_until: Mutex::new(None),
            max_streams,
        })
    }

    /// Publishes a new page state.
    pub fn publish_state(&self, json: String) {
        self.state.send_replace(Some(Arc::new(json)));
    }

    /// Publishes a new picture.
    pub fn publish_frame(&self, jpeg: Jpeg) {
        self.frame.send_replace(Some(Arc::new(jpeg)));
    }

    /// The newest state.
    pub fn state(&self) -> Option<Arc<String>> {
        self.state.borrow().clone()
    }

    /// The newest picture.
    pub fn frame(&self) -> Option<Arc<Jpeg>> {
        self.frame.borrow().clone()
    }

    /// Follows the state.
    pub fn subscribe_state(&self) -> StateRx {
        self.state.subscribe()
    }

    /// Follows the pictures.
    pub fn subscribe_frames(&self) -> FrameRx {
        self.frame.subscribe()
    }

    /// Takes a place for a live stream (`frames`: a picture stream, which makes the agent encode frames);
    /// `None` when `max_streams` are already open.
    pub fn open_stream(self: &Arc<Self>, frames: bool) -> Option<StreamSlot> {
        self.streams
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| {
                (n < self.max_streams).then_some(n + 1)
            })
            .ok()?;
        if frames {
            self.frame_streams.fetch_add(1, Ordering::SeqCst);
        }
        Some(StreamSlot {
            hub: Arc::clone(self),
            frames,
        })
    }

    /// Live streams now.
    pub fn streams(&self) -> usize {
        self.streams.load(Ordering::SeqCst)
    }

    /// The most live streams allowed.
    pub fn max_streams(&self) -> usize {
        self.max_streams
    }

    /// Notes that someone asked for a single picture, so frames are encoded for a little while.
    pub fn want_snapshot(&self) {
        *self
            .snapshot_until
            .lock()
            .unwrap_or_else(|p| p.into_inner()) = Some(Instant::now() + SNAPSHOT_DEMAND);
    }

    /// Whether anyone wants pictures now; with nobody watching, frames are not even read.
    pub fn frames_wanted(&self) -> bool {
        self.frame_streams.load(Ordering::SeqCst) > 0
            || self
                .snapshot_until
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .is_some_and(|t| Instant::now() < t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_counted_and_capped() {
        let hub = Hub::new(2);
        assert!(!hub.frames_wanted());
        let a = hub.open_stream(true).unwrap();
        let _b = hub.open_stream(false).unwrap();
        assert!(hub.open_stream(false).is_none(), "third stream refused");
        assert!(hub.frames_wanted());
        drop(a);
        assert_eq!(hub.streams(), 1);
        assert!(!hub.frames_wanted());
        hub.want_snapshot();
        assert!(hub.frames_wanted());
    }

    #[test]
    fn followers_see_only_the_newest_state() {
        let hub = Hub::new(4);
        let mut rx = hub.subscribe_state();
        assert!(!rx.has_changed().unwrap());
        hub.publish_state("{\"a\":1}".into());
        hub.publish_state("{\"a\":2}".into());
        assert!(rx.has_changed().unwrap());
        assert_eq!(
            rx.borrow_and_update().as_deref().map(|s| s.as_str()),
            Some("{\"a\":2}")
        );
        assert!(!rx.has_changed().unwrap());
        assert_eq!(
            hub.state().as_deref().map(|s| s.as_str()),
            Some("{\"a\":2}")
        );
    }
}
