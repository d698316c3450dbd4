//! Fuzz target of the shared-memory headers: a frame, feature or audio header travels in its writer's shared
//! memory and a table slot in the daemon's, and every reader takes them as they are, so no bytes may panic the
//! functions that read them (`FrameHeader::check`, `checked_byte_len`, `byte_len`, the labels, `EntrySlot`'s
//! validity and value), and a frame header that `check` accepts must describe exactly the pixels that came
//! with it (issue 18, row 7). Cases: `PROPTEST_CASES` (256 by default; `scripts/fuzz` runs 1,000,000).

use proptest::prelude::*;
use shared::payload::{FrameHeaderError, PIXEL_RGB8};
use shared::{AudioHeader, EntrySlot, FeatureHeader, FrameHeader};

/// Reads a `T` from raw bytes, as a reader finds it in shared memory.
///
/// # Safety
/// `T` must be valid for every bit pattern (a `repr(C)` struct of integers, floats and byte arrays).
unsafe fn from_bytes<T: Copy>(bytes: &[u8]) -> T {
    let mut buf = vec![0u8; std::mem::size_of::<T>()];
    let n = bytes.len().min(buf.len());
    buf[..n].copy_from_slice(&bytes[..n]);
    // SAFETY: the buffer holds exactly one `T`, any bytes are a valid `T` (the caller's promise), and
    // `read_unaligned` copes with the Vec's alignment.
    unsafe { std::ptr::read_unaligned(buf.as_ptr().cast::<T>()) }
}

fn raw(n: usize) -> impl Strategy<Value = Vec<u8>> {
    proptest::collection::vec(any::<u8>(), n)
}

/// Sides of a frame: ordinary ones, the edges of `u32` and sizes whose products overflow.
fn side() -> impl Strategy<Value = u32> {
    prop_oneof![
        4 => 0u32..5000,
        2 => proptest::sample::select(vec![
            0, 1, 2, 3840, 2160, 65_535, 65_536, 1 << 31, u32::MAX - 1, u32::MAX, 0x5555_5556,
        ]),
        1 => any::<u32>(),
    ]
}

/// The sample length that came with a header: its own size, next to it, or anything.
fn data_len(w: u32, h: u32) -> impl Strategy<Value = usize> {
    let exact = (w as u128 * h as u128 * 3).min(usize::MAX as u128) as usize;
    prop_oneof![
        4 => Just(exact),
        1 => Just(exact.wrapping_add(1)),
        1 => Just(exact.wrapping_sub(1)),
        1 => Just(exact.wrapping_mul(2)),
        1 => any::<usize>(),
        1 => 0usize..64,
    ]
}

/// A frame header whose sizes are near-valid, with its format and tag sometimes wrong.
fn frame() -> impl Strategy<Value = (FrameHeader, usize)> {
    (
        side(),
        side(),
        prop_oneof![6 => Just(PIXEL_RGB8), 1 => any::<u32>()],
        any::<u64>(),
        any::<u64>(),
    )
        .prop_flat_map(|(w, h, format, seq, ns)| {
            let mut header = FrameHeader::rgb(w, h, seq, ns);
            header.format = format;
            header.tag.seq = seq;
            (Just(header), data_len(w, h))
        })
}

/// What a frame header read from shared memory promises, whatever its bytes: `check` accepts exactly the headers
/// whose RGB pixels are the sample's bytes, and the size functions never overflow.
fn check_frame(header: &FrameHeader, data_len: usize) -> Result<(), TestCaseError> {
    let (w, h) = (header.width, header.height);
    let bytes = w as u128 * h as u128 * 3;
    let fits = bytes <= usize::MAX as u128;
    prop_assert_eq!(header.checked_byte_len(), fits.then_some(bytes as usize));
    prop_assert_eq!(
        header.byte_len(),
        if fits { bytes as usize } else { usize::MAX }
    );
    match header.check(data_len) {
        Ok(n) => {
            prop_assert_eq!(n, data_len);
            prop_assert_eq!(n as u128, bytes);
            prop_assert!(w > 0 && h > 0 && header.format == PIXEL_RGB8);
            // What a reader then does with it: index the last pixel, row by row.
            let row = (w as usize).checked_mul(3);
            prop_assert!(row.is_some_and(|r| r.checked_mul(h as usize) == Some(n)));
        }
        Err(FrameHeaderError::Format(f)) => prop_assert_ne!(f, PIXEL_RGB8),
        Err(FrameHeaderError::Empty { .. }) => prop_assert!(w == 0 || h == 0),
        Err(FrameHeaderError::TooLarge { .. }) => prop_assert!(!fits),
        Err(FrameHeaderError::Mismatch {
            expected, actual, ..
        }) => {
            prop_assert_eq!(expected as u128, bytes);
            prop_assert_eq!(actual, data_len);
            prop_assert_ne!(expected, actual);
        }
    }
    // The error is shown to users; writing it must not panic either.
    if let Err(e) = header.check(data_len) {
        prop_assert!(!e.to_string().is_empty());
    }
    Ok(())
}

proptest! {
    #[test]
    fn frame_headers_from_any_bytes(bytes in raw(std::mem::size_of::<FrameHeader>()), len in any::<usize>()) {
        // SAFETY: `FrameHeader` is `repr(C)` of integers only.
        let header: FrameHeader = unsafe { from_bytes(&bytes) };
        check_frame(&header, len)?;
        check_frame(&header, header.byte_len())?;
    }

    #[test]
    fn near_valid_frame_headers((header, len) in frame()) {
        check_frame(&header, len)?;
    }

    #[test]
    fn feature_and_audio_headers_from_any_bytes(
        features in raw(std::mem::size_of::<FeatureHeader>()),
        audio in raw(std::mem::size_of::<AudioHeader>()),
        samples in any::<usize>(),
    ) {
        // SAFETY: both are `repr(C)` of integers and a `Label` (a length byte and a byte array).
        let f: FeatureHeader = unsafe { from_bytes(&features) };
        let a: AudioHeader = unsafe { from_bytes(&audio) };
        // What the controller, `bb get` and the latency tools read from them.
        let model = f.model.as_str();
        prop_assert!(model.len() <= 31);
        let _ = f.tag.written_ns.saturating_sub(f.frame_captured_ns) as f64 / 1e6;
        let secs = samples as f64 / a.sample_rate.max(1) as f64;
        prop_assert!(secs.is_finite() && secs >= 0.0);
        let _ = a.end_ns.saturating_sub(a.start_ns);
    }

    #[test]
    fn table_slots_from_any_bytes(
        bytes in raw(std::mem::size_of::<EntrySlot>()),
        kind in prop_oneof![Just(None), (0u8..20).prop_map(Some)],
        now in any::<u64>(),
        priority in any::<f64>(),
    ) {
        // SAFETY: `EntrySlot` is `repr(C)` of a key name, a header and a small value, all integers, floats and
        // byte arrays.
        let mut slot: EntrySlot = unsafe { from_bytes(&bytes) };
        if let Some(k) = kind {
            // A kind a reader knows, so the value's decoding is reached more often than 1 in 28.
            slot.header.kind = k;
        }
        let h = &slot.header;
        let _ = slot.key.as_str();
        let _ = h.writer_name.as_str();
        let valid = h.is_valid(now);
        prop_assert!(!valid || h.kind() != shared::ValueKind::Nothing);
        // A held priority that is not a number holds nothing (issue 18, row 2).
        prop_assert!(h.priority.is_finite() || h.accepts(priority, now));
        prop_assert!(h.validity_left(now).is_none_or(|s| s.is_finite() && s >= 0.0));
        prop_assert!(h.age(now).is_none_or(|s| s.is_finite() && s >= 0.0));
        if slot.small_value(now).is_some() {
            prop_assert!(valid);
        }
    }
}
