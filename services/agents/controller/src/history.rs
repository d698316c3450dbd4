//! The last seconds of `features`, so that a teaching can use the frames seen while it was said.
//!
//! The controller wakes on every accepted `features` write and copies the vector here (1.5 KB for 384
//! floats); only the frames of the last [`SPAN`] are kept, at most [`CAPACITY`] of them, so the history
//! costs at most about a megabyte whatever the frame rate.

use std::collections::VecDeque;
use std::time::Duration;

/// How far back the history reaches: the listener's longest utterance (its 10 s cap) and the transcription
/// after it.
pub const SPAN: Duration = Duration::from_secs(12);
/// The most frames kept (12 s at 30 frames/s).
pub const CAPACITY: usize = 360;

/// One frame's features.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The camera's sequence number of the frame.
    pub seq: u64,
    /// When the camera captured it (monotonic ns).
    pub captured_ns: u64,
    /// The model that computed the features.
    pub model: String,
    /// The features.
    pub values: Vec<f32>,
}

/// The frames of the last [`SPAN`], oldest first.
#[derive(Debug, Default)]
pub struct FeatureHistory {
    frames: VecDeque<Frame>,
}

impl FeatureHistory {
    /// An empty history.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds `frame` unless it is already the newest (perception wrote the same frame again) or older than the
    /// newest; drops frames older than [`SPAN`] before `now_ns` and the oldest past [`CAPACITY`].
    pub fn push(&mut self, frame: Frame, now_ns: u64) {
        let newer = self
            .frames
            .back()
            .is_none_or(|last| frame.captured_ns > last.captured_ns && frame.seq != last.seq);
        if newer {
            self.frames.push_back(frame);
        }
        let oldest = now_ns.saturating_sub(SPAN.as_nanos() as u64);
        while self.frames.front().is_some_and(|f| f.captured_ns < oldest)
            || self.frames.len() > CAPACITY
        {
            self.frames.pop_front();
        }
    }

    /// Frames captured at or after `from_ns` by `model`, oldest first, leaving out the frame `except` (the one
    /// in view, which the caller already holds).
    pub fn since(&self, from_ns: u64, model: &str, except: u64) -> Vec<&Frame> {
        self.frames
            .iter()
            .filter(|f| f.captured_ns >= from_ns && f.model == model && f.seq != except)
            .collect()
    }

    /// Frames held.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// True when no frame is held.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(seq: u64, captured_ns: u64) -> Frame {
        Frame {
            seq,
            captured_ns,
            model: "m".into(),
            values: vec![seq as f32],
        }
    }

    #[test]
    fn keeps_the_last_seconds_once_each() {
        let s = 1_000_000_000u64;
        let mut h = FeatureHistory::new();
        h.push(frame(1, s), s);
        h.push(frame(1, s), s);
        h.push(frame(2, 2 * s), 2 * s);
        h.push(frame(0, s / 2), 2 * s);
        assert_eq!(h.len(), 2, "a repeat and an older frame are not added");
        let seqs = |v: Vec<&Frame>| v.iter().map(|f| f.seq).collect::<Vec<_>>();
        assert_eq!(seqs(h.since(0, "m", 0)), [1, 2]);
        assert_eq!(seqs(h.since(s + 1, "m", 0)), [2]);
        assert_eq!(seqs(h.since(0, "m", 2)), [1]);
        assert!(h.since(0, "other model", 0).is_empty());
        h.push(frame(3, 20 * s), 20 * s);
        assert_eq!(
            seqs(h.since(0, "m", 0)),
            [3],
            "frames past the span are dropped"
        );
        for seq in 4..(4 + CAPACITY as u64 + 10) {
            h.push(frame(seq, 20 * s + seq), 20 * s + seq);
        }
        assert_eq!(h.len(), CAPACITY);
    }
}
