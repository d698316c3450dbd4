//! A structural check of a ggml Whisper model file before whisper.cpp sees it.
//!
//! whisper.cpp trusts the sizes in the file: a corrupt header makes it allocate whatever a garbage integer says
//! (and abort the process on failure), and a file cut short is read without noticing the missing bytes. So the
//! layout written by whisper.cpp's `convert-pt-to-ggml.py` is walked here first — magic, hyper-parameters, mel
//! filters, vocabulary, and every tensor header with its data size — and anything that does not add up is
//! reported as an error naming the file.

use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

/// `ggml` in the file's byte order.
const GGML_MAGIC: u32 = 0x6767_6d6c;

/// What the header says about the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModelInfo {
    /// Vocabulary size.
    pub n_vocab: i32,
    /// Encoder positions for 30 s of audio (1500 for every released Whisper model).
    pub n_audio_ctx: i32,
    /// Model width.
    pub n_state: i32,
    /// Encoder layers (4 for tiny).
    pub n_audio_layer: i32,
    /// Mel bands.
    pub n_mels: i32,
    /// Number of tensors in the file.
    pub n_tensors: usize,
}

/// Why the file is not a usable model; the text completes "the model file is …".
pub type Invalid = String;

struct Reader<R> {
    inner: R,
    len: u64,
    pos: u64,
}

impl<R: Read + Seek> Reader<R> {
    fn i32(&mut self, what: &str) -> Result<i32, Invalid> {
        let mut b = [0u8; 4];
        self.inner
            .read_exact(&mut b)
            .map_err(|_| format!("truncated: it ends inside the {what}"))?;
        self.pos += 4;
        Ok(i32::from_le_bytes(b))
    }

    fn skip(&mut self, bytes: u64, what: &str) -> Result<(), Invalid> {
        if self.len - self.pos < bytes {
            return Err(format!(
                "truncated: the {what} needs {bytes} bytes at offset {} but the file has {} bytes",
                self.pos, self.len
            ));
        }
        self.inner
            .seek(SeekFrom::Current(bytes as i64))
            .map_err(|e| format!("unreadable: {e}"))?;
        self.pos += bytes;
        Ok(())
    }
}

fn in_range(name: &str, v: i32, lo: i32, hi: i32) -> Result<i32, Invalid> {
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "corrupt: header field {name} = {v} (expected {lo}..={hi})"
        ))
    }
}

/// Bytes of `n` elements of ggml type `ttype`, for the types whisper.cpp models are stored in.
fn tensor_bytes(ttype: i32, n: u64) -> Result<u64, Invalid> {
    // (block size, bytes per block) from ggml's type traits.
    let (block, bytes) = match ttype {
        0 => (1, 4),     // f32
        1 => (1, 2),     // f16
        2 => (32, 18),   // q4_0
        3 => (32, 20),   // q4_1
        6 => (32, 22),   // q5_0
        7 => (32, 24),   // q5_1
        8 => (32, 34),   // q8_0
        10 => (256, 84), // q2_k
        11 => (256, 110),
        12 => (256, 144),
        13 => (256, 176),
        14 => (256, 210),
        _ => return Err(format!("corrupt or unsupported: tensor type {ttype}")),
    };
    if !n.is_multiple_of(block) {
        return Err(format!(
            "corrupt: {n} elements do not fill blocks of {block}"
        ));
    }
    Ok(n / block * bytes)
}

/// Walks the whole file; `Ok` means whisper.cpp will find every size consistent with the file's length.
pub fn check(path: &Path) -> Result<ModelInfo, Invalid> {
    let file = File::open(path).map_err(|e| format!("unreadable: {e}"))?;
    let len = file
        .metadata()
        .map_err(|e| format!("unreadable: {e}"))?
        .len();
    let mut r = Reader {
        inner: BufReader::new(file),
        len,
        pos: 0,
    };
    let magic = r.i32("magic number")? as u32;
    if magic != GGML_MAGIC {
        return Err(format!(
            "not a ggml model: magic number {magic:#010x} instead of {GGML_MAGIC:#010x}"
        ));
    }
    let n_vocab = in_range("n_vocab", r.i32("header")?, 1, 1_000_000)?;
    let n_audio_ctx = in_range("n_audio_ctx", r.i32("header")?, 1, 1 << 16)?;
    let n_audio_state = in_range("n_audio_state", r.i32("header")?, 1, 1 << 14)?;
    in_range("n_audio_head", r.i32("header")?, 1, 1024)?;
    let n_audio_layer = in_range("n_audio_layer", r.i32("header")?, 1, 1024)?;
    in_range("n_text_ctx", r.i32("header")?, 1, 1 << 16)?;
    let n_text_state = in_range("n_text_state", r.i32("header")?, 1, 1 << 14)?;
    in_range("n_text_head", r.i32("header")?, 1, 1024)?;
    in_range("n_text_layer", r.i32("header")?, 1, 1024)?;
    let n_mels = in_range("n_mels", r.i32("header")?, 1, 1024)?;
    in_range("ftype", r.i32("header")?, 0, 1 << 16)?;
    if n_text_state != n_audio_state {
        return Err(format!(
            "corrupt: n_text_state {n_text_state} differs from n_audio_state {n_audio_state}"
        ));
    }

    let filter_mels = in_range("mel filter rows", r.i32("mel filters")?, 1, 1024)?;
    let filter_fft = in_range("mel filter columns", r.i32("mel filters")?, 1, 1 << 14)?;
    r.skip(
        filter_mels as u64 * filter_fft as u64 * 4,
        "mel filter table",
    )?;

    let tokens = in_range("token count", r.i32("vocabulary")?, 0, 1_000_000)?;
    for _ in 0..tokens {
        let token_len = in_range("token length", r.i32("vocabulary")?, 0, 1 << 16)?;
        r.skip(token_len as u64, "vocabulary")?;
    }

    let mut n_tensors = 0;
    while r.pos < r.len {
        let n_dims = in_range("tensor dimensions", r.i32("tensor header")?, 1, 4)?;
        let name_len = in_range("tensor name length", r.i32("tensor header")?, 1, 1024)?;
        let ttype = r.i32("tensor header")?;
        let mut elements: u64 = 1;
        for _ in 0..n_dims {
            let ne = in_range("tensor shape", r.i32("tensor header")?, 1, i32::MAX)?;
            elements = elements.saturating_mul(ne as u64);
        }
        r.skip(name_len as u64, "tensor name")?;
        r.skip(tensor_bytes(ttype, elements)?, "tensor data")?;
        n_tensors += 1;
    }
    if n_tensors == 0 {
        return Err("incomplete: it holds no tensors".to_owned());
    }
    Ok(ModelInfo {
        n_vocab,
        n_audio_ctx,
        n_state: n_audio_state,
        n_audio_layer,
        n_mels,
        n_tensors,
    })
}
