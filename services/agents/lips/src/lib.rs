//! The lips agent's logic: on every tick of its 0.25 s timer the mouth alternates open and closed while
//! `speaking` is true, and rests neutral otherwise (docs/paper.md, the agent table). The result is a [`shared::Face`]
//! that the `lips` binary writes to the `face` entry, where the viewer — or a real robot's face — reads it.
//!
//! This crate must never read the camera or audio, sleep, or talk to the blackboard itself: it only decides the
//! next face from what it is told, so it can be tested without a process.

use shared::{Face, Mouth};

/// Tick period of the lips timer, seconds (the paper's 0.25 s).
pub const TICK_SECONDS: f64 = 0.25;

/// The mouth's state from tick to tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Lips {
    mouth: Mouth,
}

impl Default for Lips {
    fn default() -> Self {
        Self::new()
    }
}

impl Lips {
    /// A mouth at rest.
    pub fn new() -> Self {
        Self {
            mouth: Mouth::Neutral,
        }
    }

    /// The mouth now.
    pub fn mouth(&self) -> Mouth {
        self.mouth
    }

    /// Advances one tick: while speaking, open after closed or neutral and closed after open; otherwise neutral.
    pub fn tick(&mut self, speaking: bool) -> Mouth {
        self.mouth = match (speaking, self.mouth) {
            (false, _) => Mouth::Neutral,
            (true, Mouth::Open) => Mouth::Closed,
            (true, Mouth::Closed | Mouth::Neutral) => Mouth::Open,
        };
        self.mouth
    }

    /// Called when `speaking` changes between ticks: speech that starts opens the mouth at once, speech that
    /// ends closes it to neutral at once, so the face follows the voice without waiting up to a tick.
    pub fn speaking_changed(&mut self, speaking: bool) -> Mouth {
        let moving = self.mouth != Mouth::Neutral;
        if speaking != moving {
            self.tick(speaking)
        } else {
            self.mouth
        }
    }

    /// The face to write: this mouth with `expression` (kept from whoever set it; lips only moves the mouth).
    pub fn face(&self, expression: u8) -> Face {
        Face {
            mouth: self.mouth,
            expression,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mouth_alternates_while_speaking_and_rests_otherwise() {
        let mut l = Lips::new();
        // (speaking, the mouth that tick shows), one tick after another.
        let ticks = [
            (false, Mouth::Neutral),
            (true, Mouth::Open),
            (true, Mouth::Closed),
            (true, Mouth::Open),
            (false, Mouth::Neutral),
            (false, Mouth::Neutral),
        ];
        for (i, (speaking, mouth)) in ticks.into_iter().enumerate() {
            assert_eq!(l.tick(speaking), mouth, "tick {i}");
        }
    }

    #[test]
    fn a_change_of_speaking_acts_at_once_but_only_once() {
        let mut l = Lips::new();
        assert_eq!(l.speaking_changed(true), Mouth::Open);
        // A repeated "true" (the controller rewriting the flag) must not reset the rhythm.
        assert_eq!(l.speaking_changed(true), Mouth::Open);
        assert_eq!(l.tick(true), Mouth::Closed);
        assert_eq!(l.speaking_changed(true), Mouth::Closed);
        assert_eq!(l.speaking_changed(false), Mouth::Neutral);
        assert_eq!(l.face(1).expression, 1);
    }
}
