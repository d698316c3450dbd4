//! Payloads: values too large for the table (frames, feature vectors, audio). Each travels zero-copy over its
//! key's own iceoryx2 publish–subscribe channel as a slice of elements behind a typed header; the table entry
//! only names which sample is current ([`PayloadTag`]).

use std::fmt::Debug;

use iceoryx2::prelude::ZeroCopySend;

use crate::key::Label;
use crate::value::ValueKind;

/// Identifies one published sample: which client wrote it and its sequence number in that client's stream.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
pub struct PayloadTag {
    /// Client id of the writer.
    pub origin: u64,
    /// The writer's sequence number for this key, from 1.
    pub seq: u64,
    /// Monotonic time the writer published it, ns.
    pub written_ns: u64,
}

/// Pixel layout of a frame.
pub const PIXEL_RGB8: u32 = 0;

/// Header of a camera frame; the pixels (row-major, `height × width × 3` bytes of RGB) follow as the slice.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, ZeroCopySend)]
pub struct FrameHeader {
    /// Which sample this is.
    pub tag: PayloadTag,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Pixel layout, [`PIXEL_RGB8`].
    pub format: u32,
    _pad: u32,
    /// The camera's own frame counter, from 1.
    pub frame_seq: u64,
    /// Monotonic time the frame was captured (or made, for synthetic and replayed sources), ns.
    pub captured_ns: u64,
}

impl FrameHeader {
    /// A header for an RGB frame.
    pub fn rgb(width: u32, height: u32, frame_seq: u64, captured_ns: u64) -> Self {
        Self {
            tag: PayloadTag::default(),
            width,
            height,
            format: PIXEL_RGB8,
            _pad: 0,
            frame_seq,
            captured_ns,
        }
    }

    /// Bytes of pixels the header describes; `None` when `width × height × 3` does not fit a `usize` (a header
    /// no camera wrote: it comes from shared memory, so any process may have put anything there).
    pub fn checked_byte_len(&self) -> Option<usize> {
        (self.width as usize)
            .checked_mul(self.height as usize)?
            .checked_mul(3)
    }

    /// Bytes of pixels the header describes, `usize::MAX` when that does not fit (no sample is that long, so a
    /// comparison with the sample's length still fails). Prefer [`FrameHeader::check`].
    pub fn byte_len(&self) -> usize {
        self.checked_byte_len().unwrap_or(usize::MAX)
    }

    /// Checks the header against the `data_len` pixel bytes that came with it; the byte count when they agree.
    pub fn check(&self, data_len: usize) -> Result<usize, FrameHeaderError> {
        let (width, height) = (self.width, self.height);
        if self.format != PIXEL_RGB8 {
            return Err(FrameHeaderError::Format(self.format));
        }
        if width == 0 || height == 0 {
            return Err(FrameHeaderError::Empty { width, height });
        }
        let expected = self
            .checked_byte_len()
            .ok_or(FrameHeaderError::TooLarge { width, height })?;
        if expected != data_len {
            return Err(FrameHeaderError::Mismatch {
                width,
                height,
                expected,
                actual: data_len,
            });
        }
        Ok(expected)
    }
}

/// Why a frame's header does not describe the pixels that came with it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameHeaderError {
    /// The pixel format is not [`PIXEL_RGB8`].
    #[error("frame header: pixel format {0} is not RGB8")]
    Format(u32),
    /// No pixels at all.
    #[error("frame header: a {width}×{height} frame has no pixels")]
    Empty {
        /// Width in the header.
        width: u32,
        /// Height in the header.
        height: u32,
    },
    /// `width × height × 3` does not fit in memory's address range.
    #[error("frame header: {width}×{height} pixels is more than any memory holds")]
    TooLarge {
        /// Width in the header.
        width: u32,
        /// Height in the header.
        height: u32,
    },
    /// The header's size disagrees with the sample's.
    #[error(
        "frame header: {width}×{height} RGB is {expected} bytes, but the sample holds {actual}"
    )]
    Mismatch {
        /// Width in the header.
        width: u32,
        /// Height in the header.
        height: u32,
        /// Bytes the header describes.
        expected: usize,
        /// Bytes in the sample.
        actual: usize,
    },
}

/// Header of a feature vector; `dim` f32 values follow as the slice.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, ZeroCopySend)]
pub struct FeatureHeader {
    /// Which sample this is.
    pub tag: PayloadTag,
    /// Number of floats.
    pub dim: u32,
    _pad: u32,
    /// `frame_seq` of the frame the features were computed from.
    pub frame_seq: u64,
    /// `captured_ns` of that frame, so frame→features latency can be measured.
    pub frame_captured_ns: u64,
    /// Name of the model that produced them.
    pub model: Label,
}

impl FeatureHeader {
    /// A header for `dim` features of the frame `frame_seq` captured at `frame_captured_ns`.
    pub fn new(dim: u32, frame_seq: u64, frame_captured_ns: u64, model: &str) -> Self {
        Self {
            tag: PayloadTag::default(),
            dim,
            _pad: 0,
            frame_seq,
            frame_captured_ns,
            model: Label::new(model),
        }
    }
}

/// Header of an audio chunk (one utterance); mono i16 samples follow as the slice.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, ZeroCopySend)]
pub struct AudioHeader {
    /// Which sample this is.
    pub tag: PayloadTag,
    /// Samples per second.
    pub sample_rate: u32,
    /// The writer's number of a speculative candidate (from 1; 0 for none). On `audio/candidate` it is the
    /// candidate's own number; on `audio` the number of the candidate that holds this utterance's whole speech
    /// (no speech came after it), whose transcript may then be taken as this utterance's.
    pub candidate: u32,
    /// Monotonic time of the first sample, ns.
    pub start_ns: u64,
    /// Monotonic time just after the last sample, ns (the end of the utterance).
    pub end_ns: u64,
}

impl AudioHeader {
    /// A header for mono audio at `sample_rate` spanning `start_ns..end_ns`, of no candidate.
    pub fn new(sample_rate: u32, start_ns: u64, end_ns: u64) -> Self {
        Self {
            tag: PayloadTag::default(),
            sample_rate,
            candidate: 0,
            start_ns,
            end_ns,
        }
    }

    /// The same header naming candidate `number` (0: none).
    pub fn with_candidate(self, number: u32) -> Self {
        Self {
            candidate: number,
            ..self
        }
    }
}

/// A kind of payload: its element type, its header and how the header carries the [`PayloadTag`].
pub trait PayloadType: 'static {
    /// One element of the slice.
    type Elem: ZeroCopySend + Copy + Debug + Default + 'static;
    /// The header travelling with each sample.
    type Header: ZeroCopySend + Copy + Debug + Default + 'static;
    /// The entry kind recorded in the table.
    const KIND: ValueKind;
    /// The header's tag.
    fn tag(header: &Self::Header) -> &PayloadTag;
    /// The header's tag, to fill in.
    fn tag_mut(header: &mut Self::Header) -> &mut PayloadTag;
}

/// Camera frames: bytes.
pub struct Frame;
/// Feature vectors: f32.
pub struct Features;
/// Audio: i16 samples.
pub struct Audio;

/// The impl of [`PayloadType`] for a payload whose header keeps its tag in a field `tag`, as every header here does.
macro_rules! payload_type {
    ($payload:ident: $elem:ty, $header:ty, $kind:expr) => {
        impl PayloadType for $payload {
            type Elem = $elem;
            type Header = $header;
            const KIND: ValueKind = $kind;
            fn tag(h: &$header) -> &PayloadTag {
                &h.tag
            }
            fn tag_mut(h: &mut $header) -> &mut PayloadTag {
                &mut h.tag
            }
        }
    };
}

payload_type!(Frame: u8, FrameHeader, ValueKind::Frame);
payload_type!(Features: f32, FeatureHeader, ValueKind::Features);
payload_type!(Audio: i16, AudioHeader, ValueKind::Audio);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_huge_frame_header_is_an_error_not_an_overflow() {
        let h = FrameHeader::rgb(u32::MAX, u32::MAX, 1, 0);
        assert_eq!(h.checked_byte_len(), None);
        assert_eq!(h.byte_len(), usize::MAX);
        assert!(matches!(
            h.check(12),
            Err(FrameHeaderError::TooLarge { .. })
        ));
    }

    #[test]
    fn a_frame_header_must_match_its_sample() {
        let h = FrameHeader::rgb(4, 2, 1, 0);
        assert_eq!(h.check(24), Ok(24));
        assert!(matches!(
            h.check(23),
            Err(FrameHeaderError::Mismatch { .. })
        ));
        assert!(matches!(
            FrameHeader::rgb(0, 2, 1, 0).check(0),
            Err(FrameHeaderError::Empty { .. })
        ));
    }
}
