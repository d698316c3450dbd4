//! Fuzz target of wav input: the listener replays wav files a user names (`wav::load`, which is `wav::decode` on
//! the file) and the voice reads espeak-ng's output through `wav::decode_stream`, so no bytes may panic either,
//! and a well-formed 16 kHz file must decode to exactly its samples. Cases: `PROPTEST_CASES` (256 by default;
//! `scripts/fuzz` runs 1,000,000).

use std::io::Cursor;
use std::path::Path;

use proptest::prelude::*;
use speech::wav::{self, WavError, SAMPLE_RATE};

/// The fields of a wav file, each of which a generator may set to a wrong value.
#[derive(Debug, Clone)]
struct WavFile {
    format_tag: u16,
    channels: u16,
    sample_rate: u32,
    bits: u16,
    block_align: Option<u16>,
    byte_rate: Option<u32>,
    /// Extra bytes of the `fmt ` chunk (18 and 40-byte forms, extensible's sub-format).
    fmt_extra: Vec<u8>,
    /// The `fmt ` chunk's size field; `None`: the true size.
    fmt_size: Option<u32>,
    /// A chunk before `data` (`LIST`, `fact`, junk), with its size field and bytes.
    other_chunk: Option<([u8; 4], u32, Vec<u8>)>,
    /// The `data` chunk's size field; `None`: the true size.
    data_size: Option<u32>,
    /// The RIFF size field; `None`: the true size.
    riff_size: Option<u32>,
    samples: Vec<i16>,
    /// Bytes cut from the end of the file.
    cut: usize,
}

impl WavFile {
    fn bytes(&self) -> Vec<u8> {
        let sample_bytes = usize::from(self.bits).div_ceil(8).max(1);
        let mut data = Vec::new();
        for s in &self.samples {
            let le = (i32::from(*s) << 16).to_le_bytes();
            // The sample's most significant bytes, as many as a sample of this width has.
            data.extend_from_slice(&le[4 - sample_bytes.min(4)..]);
        }
        let block_align = self
            .block_align
            .unwrap_or(self.channels.wrapping_mul(sample_bytes as u16));
        let byte_rate = self
            .byte_rate
            .unwrap_or(self.sample_rate.wrapping_mul(u32::from(block_align)));
        let mut fmt = Vec::new();
        fmt.extend_from_slice(&self.format_tag.to_le_bytes());
        fmt.extend_from_slice(&self.channels.to_le_bytes());
        fmt.extend_from_slice(&self.sample_rate.to_le_bytes());
        fmt.extend_from_slice(&byte_rate.to_le_bytes());
        fmt.extend_from_slice(&block_align.to_le_bytes());
        fmt.extend_from_slice(&self.bits.to_le_bytes());
        fmt.extend_from_slice(&self.fmt_extra);
        let mut body = b"WAVE".to_vec();
        chunk(&mut body, b"fmt ", self.fmt_size, &fmt);
        if let Some((id, size, bytes)) = &self.other_chunk {
            chunk(&mut body, id, Some(*size), bytes);
        }
        chunk(&mut body, b"data", self.data_size, &data);
        let mut file = b"RIFF".to_vec();
        let riff = self.riff_size.unwrap_or(body.len() as u32);
        file.extend_from_slice(&riff.to_le_bytes());
        file.extend_from_slice(&body);
        file.truncate(file.len().saturating_sub(self.cut));
        file
    }

    /// Whether this is a file `wav::decode` must accept, and the mono samples it must give.
    fn expected(&self) -> Option<Vec<i16>> {
        let plain = self.format_tag == 1
            && (1..=2).contains(&self.channels)
            && self.sample_rate == SAMPLE_RATE
            && self.bits == 16
            && self.block_align.is_none()
            && self.byte_rate.is_none()
            && self.fmt_extra.is_empty()
            && self.fmt_size.is_none()
            && self.other_chunk.is_none()
            && self.data_size.is_none()
            && self.riff_size.is_none()
            && self.cut == 0
            && self
                .samples
                .len()
                .is_multiple_of(usize::from(self.channels));
        plain.then(|| {
            let c = usize::from(self.channels);
            self.samples
                .chunks_exact(c)
                .map(|f| (f.iter().map(|&s| i32::from(s)).sum::<i32>() / c as i32) as i16)
                .collect()
        })
    }
}

fn chunk(out: &mut Vec<u8>, id: &[u8; 4], size: Option<u32>, bytes: &[u8]) {
    out.extend_from_slice(id);
    out.extend_from_slice(&size.unwrap_or(bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(bytes);
    // Chunks are padded to an even length.
    if bytes.len() % 2 == 1 {
        out.push(0);
    }
}

/// Mostly the valid value, sometimes a wrong one from `wrong`.
fn mostly<T: Clone + std::fmt::Debug + 'static>(
    valid: T,
    wrong: impl Strategy<Value = T> + 'static,
) -> BoxedStrategy<T> {
    prop_oneof![6 => Just(valid), 1 => wrong].boxed()
}

/// `None` (the true value) mostly, sometimes a size or count that lies.
fn lie_u32() -> BoxedStrategy<Option<u32>> {
    prop_oneof![
        8 => Just(None),
        1 => prop_oneof![Just(0u32), Just(1), Just(u32::MAX), Just(u32::MAX - 1), any::<u32>(), 0u32..64]
            .prop_map(Some),
    ]
    .boxed()
}

fn wav_file() -> impl Strategy<Value = WavFile> {
    let format = (
        mostly(
            1u16,
            prop_oneof![Just(3u16), Just(0xFFFE), Just(0), Just(2), any::<u16>()],
        ),
        mostly(
            1u16,
            prop_oneof![Just(2u16), Just(0), Just(3), Just(u16::MAX), any::<u16>()],
        ),
        mostly(
            SAMPLE_RATE,
            prop_oneof![Just(44_100u32), Just(0), Just(u32::MAX), any::<u32>()],
        ),
        mostly(
            16u16,
            prop_oneof![
                Just(8u16),
                Just(24),
                Just(32),
                Just(0),
                Just(1),
                any::<u16>()
            ],
        ),
        mostly(None, any::<u16>().prop_map(Some)),
        mostly(None, any::<u32>().prop_map(Some)),
        mostly(
            Vec::new(),
            prop_oneof![
                Just(vec![0u8, 0]),
                proptest::collection::vec(any::<u8>(), 0..30),
                // The 40-byte extensible form: cbSize 22, valid bits, channel mask, PCM's sub-format GUID.
                (any::<u16>(), any::<u32>()).prop_map(|(valid_bits, mask)| {
                    let mut e = 22u16.to_le_bytes().to_vec();
                    e.extend_from_slice(&valid_bits.to_le_bytes());
                    e.extend_from_slice(&mask.to_le_bytes());
                    e.extend_from_slice(&[
                        1, 0, 0, 0, 0, 0, 0x10, 0, 0x80, 0, 0, 0xAA, 0, 0x38, 0x9B, 0x71,
                    ]);
                    e
                }),
            ],
        ),
    );
    let other = mostly(
        None,
        (
            prop_oneof![
                Just(*b"LIST"),
                Just(*b"fact"),
                Just(*b"data"),
                any::<[u8; 4]>()
            ],
            lie_u32().prop_map(|s| s.unwrap_or(3)),
            proptest::collection::vec(any::<u8>(), 0..12),
        )
            .prop_map(Some),
    );
    let sizes = (lie_u32(), other, lie_u32(), lie_u32());
    let samples = proptest::collection::vec(any::<i16>(), 0..64);
    let cut = prop_oneof![6 => Just(0usize), 1 => 0usize..80];
    (format, sizes, samples, cut).prop_map(
        |(
            (format_tag, channels, sample_rate, bits, block_align, byte_rate, fmt_extra),
            (fmt_size, other_chunk, data_size, riff_size),
            samples,
            cut,
        )| WavFile {
            format_tag,
            channels,
            sample_rate,
            bits,
            block_align,
            byte_rate,
            fmt_extra,
            fmt_size,
            other_chunk,
            data_size,
            riff_size,
            samples,
            cut,
        },
    )
}

fn decode(bytes: &[u8]) -> Result<Vec<i16>, WavError> {
    wav::decode(Cursor::new(bytes), Path::new("fuzz.wav"))
}

fn decode_stream(bytes: &[u8]) -> Result<(Vec<i16>, u32), WavError> {
    wav::decode_stream(Cursor::new(bytes), Path::new("fuzz.wav"))
}

proptest! {
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..128)) {
        let _ = decode(&bytes);
        let _ = decode_stream(&bytes);
    }

    #[test]
    fn near_valid_files_never_panic_and_valid_ones_decode_exactly(w in wav_file()) {
        let bytes = w.bytes();
        let decoded = decode(&bytes);
        if let Ok(samples) = &decoded {
            // An accepted file never gives more samples than its bytes hold.
            prop_assert!(samples.len() * 2 <= bytes.len());
        }
        if let Some(expected) = w.expected() {
            prop_assert_eq!(decoded.ok(), Some(expected.clone()));
            prop_assert_eq!(decode_stream(&bytes).ok(), Some((expected, SAMPLE_RATE)));
        } else {
            let _ = decode_stream(&bytes);
        }
    }

    #[test]
    fn what_hound_writes_decodes_to_the_same_samples(
        samples in proptest::collection::vec(any::<i16>(), 0..256),
    ) {
        let spec = hound::WavSpec {
            channels: 1,
            sample_rate: SAMPLE_RATE,
            bits_per_sample: 16,
            sample_format: hound::SampleFormat::Int,
        };
        let mut out = Cursor::new(Vec::new());
        let mut writer = hound::WavWriter::new(&mut out, spec).expect("a writer in memory");
        for &s in &samples {
            writer.write_sample(s).expect("written to memory");
        }
        writer.finalize().expect("finalised in memory");
        prop_assert_eq!(decode(out.get_ref()).ok(), Some(samples));
    }
}
