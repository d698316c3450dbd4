//! One accepted write as it leaves the blackboard — its header ([`Stamp`]) and what it held ([`Content`]) — and
//! the one description of payloads ([`Recorded`]) that every carrier of writes shares: `bb record`, `bb play` and
//! `bb info` (MCAP recordings) and the bridge (writes carried between machines). Which header fields are kept, how
//! a header is made again from them with its times moved, what a replay may change: a payload kind is described
//! here once, and the carriers are generic over it.

use std::fmt;

use crate::payload::{
    Audio, AudioHeader, FeatureHeader, Features, Frame, FrameHeader, PayloadType,
};
use crate::value::{Value, ValueKind};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// The blackboard's header of one accepted write.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stamp {
    /// The entry's sequence number after the write.
    pub seq: u64,
    /// When the daemon accepted it (monotonic ns).
    pub written_ns: u64,
    /// The validity the write asked for, ns; 0 for no expiry.
    pub validity_ns: u64,
    /// Its priority.
    pub priority: f64,
    /// The writing agent.
    pub writer: String,
    /// Its process id.
    pub writer_pid: u32,
}

impl Stamp {
    /// The stamp of the write that `h`, an entry's header, describes.
    pub fn of(h: &crate::EntryHeader) -> Self {
        Self {
            seq: h.seq,
            written_ns: h.written_ns,
            validity_ns: if h.expires_ns == 0 {
                0
            } else {
                h.expires_ns.saturating_sub(h.written_ns).max(1)
            },
            priority: h.priority,
            writer: h.writer_name.as_str().to_owned(),
            writer_pid: h.writer_pid,
        }
    }

    /// The validity in seconds as a write takes it (`None`: no expiry).
    pub fn validity(&self) -> Option<f64> {
        (self.validity_ns != 0).then(|| self.validity_ns as f64 / 1e9)
    }
}

/// One accepted write of a key.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    /// The key.
    pub key: String,
    /// Its header.
    pub stamp: Stamp,
    /// Its value.
    pub content: Content,
}

/// What one write held.
#[derive(Clone, Debug, PartialEq)]
pub enum Content {
    /// Nothing: the write invalidated the entry.
    Nothing,
    /// A small value.
    Small(Value),
    /// A camera frame.
    Frame(Payload<Frame>),
    /// A feature vector.
    Features(Payload<Features>),
    /// An utterance.
    Audio(Payload<Audio>),
}

impl Content {
    /// The entry kind the write had (`Nothing` for an invalidation).
    pub fn kind(&self) -> ValueKind {
        match self {
            Self::Nothing => ValueKind::Nothing,
            Self::Small(v) => v.kind(),
            Self::Frame(_) => ValueKind::Frame,
            Self::Features(_) => ValueKind::Features,
            Self::Audio(_) => ValueKind::Audio,
        }
    }
}

/// A recorded payload: the header fields a recording keeps, and the elements.
#[derive(Serialize, Deserialize)]
#[serde(bound = "")]
pub struct Payload<P: Recorded> {
    /// The header, less the sample's tag (which names a sample of the recorded domain only).
    #[serde(flatten)]
    pub meta: P::Meta,
    /// The elements: pixels, values, samples.
    pub data: Vec<P::Elem>,
}

impl<P: Recorded> Payload<P> {
    /// What a sample of the channel holds.
    pub fn of_sample(header: &P::Header, data: &[P::Elem]) -> Self {
        Self {
            meta: header.into(),
            data: data.to_vec(),
        }
    }

    /// The header to publish it with, its monotonic times moved by `moved`.
    pub fn header(&self, moved: impl Fn(u64) -> u64) -> P::Header {
        P::header(&self.meta, self.data.len(), moved)
    }

    /// Whether the header describes the elements; why not.
    pub fn check(&self) -> Result<(), String> {
        P::check(&self.header(|t| t), self.data.len())
    }
}

impl<P: Recorded> Clone for Payload<P> {
    fn clone(&self) -> Self {
        Self {
            meta: self.meta.clone(),
            data: self.data.clone(),
        }
    }
}

impl<P: Recorded> PartialEq for Payload<P> {
    fn eq(&self, other: &Self) -> bool {
        self.meta == other.meta && self.data == other.data
    }
}

impl<P: Recorded> fmt::Debug for Payload<P> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} {:?} + {} elements",
            P::KIND.name(),
            self.meta,
            self.data.len()
        )
    }
}

/// A payload kind as recordings hold it.
pub trait Recorded:
    PayloadType<Elem: bytemuck::Pod + PartialEq + Serialize + DeserializeOwned> + Sized
{
    /// The header's fields a recording keeps, taken from a header.
    type Meta: Clone
        + fmt::Debug
        + PartialEq
        + Serialize
        + DeserializeOwned
        + for<'h> From<&'h Self::Header>;
    /// The header of `len` elements described by `meta`, its monotonic times passed through `moved`.
    fn header(meta: &Self::Meta, len: usize, moved: impl Fn(u64) -> u64) -> Self::Header;
    /// `meta` without what a replay changes: its times.
    fn timeless(meta: &Self::Meta) -> Self::Meta;
    /// Whether `header` describes `len` elements.
    fn check(_header: &Self::Header, _len: usize) -> Result<(), String> {
        Ok(())
    }
}

/// A header's fields that a recording keeps, as a struct of the same field names (each means what the header's
/// does), made from the header by `From`.
macro_rules! kept_fields {
    ($(#[$doc:meta])* $name:ident of $header:ty { $($field:ident: $ty:ty),* }) => {
        $(#[$doc])*
        #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
        pub struct $name {
            $(pub $field: $ty),*
        }

        impl From<&$header> for $name {
            fn from(h: &$header) -> Self {
                Self { $($field: h.$field),* }
            }
        }
    };
}

kept_fields! {
    /// What a recording keeps of a [`FrameHeader`] (the pixels are RGB).
    FrameMeta of FrameHeader { width: u32, height: u32, frame_seq: u64, captured_ns: u64 }
}

impl Recorded for Frame {
    type Meta = FrameMeta;

    fn header(m: &FrameMeta, _len: usize, moved: impl Fn(u64) -> u64) -> FrameHeader {
        FrameHeader::rgb(m.width, m.height, m.frame_seq, moved(m.captured_ns))
    }

    fn timeless(m: &FrameMeta) -> FrameMeta {
        FrameMeta {
            captured_ns: 0,
            ..m.clone()
        }
    }

    fn check(h: &FrameHeader, len: usize) -> Result<(), String> {
        h.check(len).map(drop).map_err(|e| e.to_string())
    }
}

/// What a recording keeps of a [`FeatureHeader`] (its length is the vector's).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeatureMeta {
    /// The counter of the frame they describe.
    pub frame_seq: u64,
    /// That frame's capture time, monotonic ns.
    pub frame_captured_ns: u64,
    /// Which model computed them.
    pub model: String,
}

impl From<&FeatureHeader> for FeatureMeta {
    fn from(h: &FeatureHeader) -> Self {
        Self {
            frame_seq: h.frame_seq,
            frame_captured_ns: h.frame_captured_ns,
            model: h.model.as_str().to_owned(),
        }
    }
}

impl Recorded for Features {
    type Meta = FeatureMeta;

    fn header(m: &FeatureMeta, len: usize, moved: impl Fn(u64) -> u64) -> FeatureHeader {
        let dim = u32::try_from(len).unwrap_or(u32::MAX);
        FeatureHeader::new(dim, m.frame_seq, moved(m.frame_captured_ns), &m.model)
    }

    fn timeless(m: &FeatureMeta) -> FeatureMeta {
        FeatureMeta {
            frame_captured_ns: 0,
            ..m.clone()
        }
    }
}

kept_fields! {
    /// What a recording keeps of an [`AudioHeader`] (mono samples).
    AudioMeta of AudioHeader { sample_rate: u32, candidate: u32, start_ns: u64, end_ns: u64 }
}

impl Recorded for Audio {
    type Meta = AudioMeta;

    fn header(m: &AudioMeta, _len: usize, moved: impl Fn(u64) -> u64) -> AudioHeader {
        AudioHeader::new(m.sample_rate, moved(m.start_ns), moved(m.end_ns))
            .with_candidate(m.candidate)
    }

    fn timeless(m: &AudioMeta) -> AudioMeta {
        // The utterance's length survives a replay's shift of its times.
        AudioMeta {
            start_ns: 0,
            end_ns: m.end_ns.saturating_sub(m.start_ns),
            ..m.clone()
        }
    }
}
