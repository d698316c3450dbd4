//! The blackboard side of the viewer, run in the one thread that owns the [`Space`]: a timer at the picture
//! rate reads the newest frame (only while a browser wants pictures) and encodes it; a 100 ms timer, and
//! triggers on the keys the page draws, turn the table into a [`PageState`] for the hub.

use std::sync::Arc;
use std::time::{Duration, Instant};

use blackboard::{Flow, PayloadReader, Space, Waiter, Wake};
use shared::{clock, keys, Frame};

use crate::encode::{encode_rgb, JpegOptions};
use crate::hub::Hub;
use crate::state::PageState;

/// How often the state is looked at.
pub const STATE_PERIOD: Duration = Duration::from_millis(100);
/// The table's ages and rates are pushed at least this often even when nothing the page draws changed.
pub const TABLE_PERIOD: Duration = Duration::from_millis(500);

/// Options of the agent loop.
#[derive(Clone, Copy, Debug)]
pub struct AgentOptions {
    /// Pictures per second at most.
    pub fps: f64,
    /// How pictures are encoded.
    pub jpeg: JpegOptions,
}

/// Keys whose writes are pushed to the page at once rather than at the next tick.
const WATCHED: [&str; 4] = [keys::NAME, keys::FACE, keys::DIALOGUE, keys::SPEAKING];

/// The viewer's blackboard loop.
pub struct ViewerAgent<'s> {
    space: &'s Space,
    hub: Arc<Hub>,
    frames: PayloadReader<'s, Frame>,
    opts: AgentOptions,
    last_frame: Option<(u64, u64)>,
    last_state: Option<PageState>,
    last_push: Instant,
    last_error: Option<String>,
}

impl<'s> ViewerAgent<'s> {
    /// An agent reading `space` and publishing to `hub`.
    pub fn new(space: &'s Space, hub: Arc<Hub>, opts: AgentOptions) -> blackboard::Result<Self> {
        Ok(Self {
            frames: space.payload_reader::<Frame>(keys::CAMERA)?,
            space,
            hub,
            opts,
            last_frame: None,
            last_state: None,
            last_push: Instant::now(),
            last_error: None,
        })
    }

    /// Runs until SIGINT/SIGTERM.
    pub fn run(mut self) -> blackboard::Result<()> {
        let mut waiter = Waiter::new();
        let frame_timer = waiter.add_timer(Duration::from_secs_f64(1.0 / self.opts.fps));
        waiter.add_timer(STATE_PERIOD);
        for key in WATCHED {
            waiter.add_trigger(self.space.trigger(key)?);
        }
        self.update_state(true);
        waiter.run(|wake| {
            match wake {
                Wake::Timer(i) if i == frame_timer => self.update_frame(),
                Wake::Timer(_) => self.update_state(false),
                Wake::Trigger(..) => self.update_state(false),
            }
            Flow::Continue
        })
    }

    /// Looks at the table and publishes the state if what the page draws changed, or the table is due.
    pub fn update_state(&mut self, force: bool) {
        let state = PageState::from_entries(
            self.space.domain().name(),
            &self.space.list(),
            clock::now_ns(),
        );
        let changed = self
            .last_state
            .as_ref()
            .is_none_or(|old| !old.same_view(&state));
        if !(force || changed || self.last_push.elapsed() >= TABLE_PERIOD) {
            return;
        }
        match serde_json::to_string(&state) {
            Ok(json) => self.hub.publish_state(json),
            Err(e) => tracing::warn!("cannot encode the page state: {e}"),
        }
        self.last_state = Some(state);
        self.last_push = Instant::now();
    }

    /// Encodes the newest frame if a browser wants pictures and it is new.
    pub fn update_frame(&mut self) {
        if !self.hub.frames_wanted() {
            return;
        }
        let view = match self.frames.latest() {
            Ok(Some(v)) => v,
            Ok(None) => return,
            Err(e) => return self.report(format!("cannot read {}: {e}", keys::CAMERA)),
        };
        let h = *view.header();
        let id = (h.tag.origin, h.tag.seq);
        if self.last_frame == Some(id) {
            return;
        }
        self.last_frame = Some(id);
        // Any process can put any header in shared memory: one whose size does not add up is skipped.
        if let Err(e) = h.check(view.data().len()) {
            return self.report(format!("cannot show the camera's frame: {e}"));
        }
        // Encoded straight from shared memory; the sample is held only for the encode.
        match encode_rgb(view.data(), h.width, h.height, h.frame_seq, self.opts.jpeg) {
            Ok(j) => {
                self.hub.publish_frame(j);
                self.last_error = None;
            }
            Err(e) => self.report(format!("cannot show the camera's frames: {e}")),
        }
    }

    /// Logs a problem once, not at every frame.
    fn report(&mut self, message: String) {
        if self.last_error.as_ref() != Some(&message) {
            tracing::warn!("{message}");
            self.last_error = Some(message);
        }
    }
}
