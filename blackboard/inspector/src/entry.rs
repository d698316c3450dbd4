//! What `bb info` says of a recorded payload. The recorded write itself ([`Record`], [`Stamp`], [`Content`],
//! [`Recorded`]) is `shared::record`'s: the bridge carries the same writes between machines.

pub use shared::record::*;

/// What `bb info` says of any payload.
pub trait PayloadSummary {
    /// Elements (bytes of a frame, values, samples).
    fn elements(&self) -> usize;
    /// Bytes of the elements.
    fn bytes(&self) -> usize;
    /// CRC-32 of what a replay keeps: the header without its times (an utterance's length stays), and the
    /// elements.
    fn digest(&self) -> u32;
}

impl<P: Recorded> PayloadSummary for Payload<P> {
    fn elements(&self) -> usize {
        self.data.len()
    }

    fn bytes(&self) -> usize {
        std::mem::size_of_val(self.data.as_slice())
    }

    fn digest(&self) -> u32 {
        let mut crc = crc32fast::Hasher::new();
        // A header of plain numbers and a name always serialises.
        crc.update(&serde_json::to_vec(&P::timeless(&self.meta)).unwrap_or_default());
        crc.update(bytemuck::cast_slice(&self.data));
        crc.finalize()
    }
}

/// The payload of a recorded write, whatever its type; `None` for a small value or an invalidation.
pub fn payload_of(content: &Content) -> Option<&dyn PayloadSummary> {
    match content {
        Content::Nothing | Content::Small(_) => None,
        Content::Frame(p) => Some(p),
        Content::Features(p) => Some(p),
        Content::Audio(p) => Some(p),
    }
}
