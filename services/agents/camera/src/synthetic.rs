//! A moving test pattern: diagonal colour bands that shift with every frame, with the frame number and the
//! capture time (ms on the monotonic clock) stamped in the top-left corner as block digits (frames under 28
//! pixels tall show the bands only). Cheap enough to draw at 30 fps into 8 MB frames: each row is one copy out
//! of a precomputed band.

use crate::glyphs::{self, CELL_H};
use crate::{FrameSize, FrameSource, SourceError};

/// Period of the band pattern in pixels.
const PERIOD: usize = 256;
/// Pixels the bands move per frame.
const SPEED: u64 = 4;

/// The synthetic source.
pub struct SyntheticSource {
    size: FrameSize,
    /// One row of the pattern, `width + PERIOD` pixels long: row `y` is a window of it at offset `(y + shift) %
    /// PERIOD`.
    band: Vec<u8>,
    frame_seq: u64,
    captured_ns: u64,
}

impl SyntheticSource {
    /// A pattern of frames of `size`.
    pub fn new(size: FrameSize) -> Self {
        let band = (0..size.width as usize + PERIOD)
            .flat_map(|i| {
                let v = (i % PERIOD) as u8;
                [v, v.wrapping_mul(2), 255 - v]
            })
            .collect();
        SyntheticSource {
            size,
            band,
            frame_seq: 0,
            captured_ns: 0,
        }
    }
}

impl FrameSource for SyntheticSource {
    fn size(&self) -> FrameSize {
        self.size
    }

    fn prepare(&mut self, frame_seq: u64) -> Result<u64, SourceError> {
        self.frame_seq = frame_seq;
        self.captured_ns = shared::clock::now_ns();
        Ok(self.captured_ns)
    }

    fn fill(&mut self, out: &mut [u8]) {
        let (w, h) = (self.size.width, self.size.height);
        let stride = w as usize * 3;
        let shift = (self.frame_seq.wrapping_mul(SPEED) % PERIOD as u64) as usize;
        for (y, row) in out.chunks_exact_mut(stride).enumerate() {
            let offset = (y + PERIOD - shift) % PERIOD * 3;
            row.copy_from_slice(&self.band[offset..offset + stride]);
        }
        let scale = (h / 120).max(1);
        let line = (CELL_H + 1) * scale;
        // The stamps would cover a tiny frame entirely and make consecutive frames identical; there the moving
        // bands alone tell frames apart.
        if h < 4 * line {
            return;
        }
        glyphs::draw_text(out, w, h, 0, 0, scale, &format!("{:08}", self.frame_seq));
        let ms = self.captured_ns / 1_000_000;
        glyphs::draw_text(
            out,
            w,
            h,
            0,
            line,
            scale,
            &format!("{:09}", ms % 1_000_000_000),
        );
    }

    fn describe(&self) -> String {
        format!("synthetic pattern {}", self.size)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn source(width: u32, height: u32) -> SyntheticSource {
        SyntheticSource::new(FrameSize { width, height })
    }

    fn frame(source: &mut SyntheticSource, seq: u64) -> Vec<u8> {
        source.prepare(seq).unwrap();
        let mut out = vec![1u8; source.size().bytes()];
        source.fill(&mut out);
        out
    }

    #[test]
    fn frames_differ_and_every_size_works() {
        for (w, h) in [(16, 16), (1, 1), (640, 480), (17, 3)] {
            let mut s = source(w, h);
            let a = frame(&mut s, 1);
            let b = frame(&mut s, 2);
            assert_eq!(a.len(), (w * h * 3) as usize);
            if w * h > 1 {
                assert_ne!(a, b, "{w}x{h}");
            }
        }
    }

    #[test]
    fn the_bands_move() {
        let mut s = source(640, 480);
        let a = frame(&mut s, 1);
        let b = frame(&mut s, 2);
        // Below the text, row y of frame 2 is row y - SPEED of frame 1.
        let stride = 640 * 3;
        let y = 200;
        assert_eq!(
            &b[y * stride..(y + 1) * stride],
            &a[(y - SPEED as usize) * stride..(y - SPEED as usize + 1) * stride]
        );
    }
}
