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

    /// Bytes of pixels the header describes.
    pub fn byte_len(&self) -> usize {
        self.width as usize * self.height as usize * 3
    }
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
    _pad: u32,
    /// Monotonic time of the first sample, ns.
    pub start_ns: u64,
    /// Monotonic time just after the last sample, ns (the end of the utterance).
    pub end_ns: u64,
}

impl AudioHeader {
    /// A header for mono audio at `sample_rate` spanning `start_ns..end_ns`.
    pub fn new(sample_rate: u32, start_ns: u64, end_ns: u64) -> Self {
        Self {
            tag: PayloadTag::default(),
            sample_rate,
            _pad: 0,
            start_ns,
            end_ns,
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

impl PayloadType for Frame {
    type Elem = u8;
    type Header = FrameHeader;
    const KIND: ValueKind = ValueKind::Frame;
    fn tag(h: &FrameHeader) -> &PayloadTag {
        &h.tag
    }
    fn tag_mut(h: &mut FrameHeader) -> &mut PayloadTag {
        &mut h.tag
    }
}

impl PayloadType for Features {
    type Elem = f32;
    type Header = FeatureHeader;
    const KIND: ValueKind = ValueKind::Features;
    fn tag(h: &FeatureHeader) -> &PayloadTag {
        &h.tag
    }
    fn tag_mut(h: &mut FeatureHeader) -> &mut PayloadTag {
        &mut h.tag
    }
}

impl PayloadType for Audio {
    type Elem = i16;
    type Header = AudioHeader;
    const KIND: ValueKind = ValueKind::Audio;
    fn tag(h: &AudioHeader) -> &PayloadTag {
        &h.tag
    }
    fn tag_mut(h: &mut AudioHeader) -> &mut PayloadTag {
        &mut h.tag
    }
}
