//! Frames to JPEG for the browser: an RGB frame, straight from shared memory, scaled down by a whole factor if
//! it is wider than the page needs, then encoded with `jpeg-encoder`.

use jpeg_encoder::{ColorType, Encoder};

/// Why a frame could not be encoded.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EncodeError {
    /// The pixel buffer does not match the header's size.
    #[error("frame of {width}×{height} should hold {expected} bytes of RGB but holds {got}")]
    Size {
        /// Width from the header.
        width: u32,
        /// Height from the header.
        height: u32,
        /// Bytes the header implies.
        expected: usize,
        /// Bytes there are.
        got: usize,
    },
    /// Zero-sized, or too large for JPEG (65 535 pixels a side) even after scaling.
    #[error("frame of {width}×{height} cannot be encoded as JPEG")]
    Dimensions {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// The encoder failed.
    #[error("JPEG encoder: {0}")]
    Encoder(String),
}

/// How frames are encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct JpegOptions {
    /// JPEG quality, 1–100.
    pub quality: u8,
    /// Frames wider than this are scaled down by the smallest whole factor that fits.
    pub max_width: u32,
}

impl Default for JpegOptions {
    fn default() -> Self {
        Self {
            quality: 75,
            max_width: 960,
        }
    }
}

/// A frame encoded for the browser.
#[derive(Clone, Debug)]
pub struct Jpeg {
    /// The JPEG file.
    pub bytes: Vec<u8>,
    /// Encoded width.
    pub width: u32,
    /// Encoded height.
    pub height: u32,
    /// The camera's frame counter.
    pub frame_seq: u64,
}

/// Encodes `pixels` (row-major RGB, `width × height × 3` bytes).
pub fn encode_rgb(
    pixels: &[u8],
    width: u32,
    height: u32,
    frame_seq: u64,
    opts: JpegOptions,
) -> Result<Jpeg, EncodeError> {
    // The header comes from another process's shared memory: a forged or torn one may claim any size.
    let Some(expected) = (width as usize)
        .checked_mul(height as usize)
        .and_then(|n| n.checked_mul(3))
    else {
        return Err(EncodeError::Dimensions { width, height });
    };
    if pixels.len() != expected {
        return Err(EncodeError::Size {
            width,
            height,
            expected,
            got: pixels.len(),
        });
    }
    if width == 0 || height == 0 {
        return Err(EncodeError::Dimensions { width, height });
    }
    let factor = width.div_ceil(opts.max_width.max(1)).max(1);
    let scaled;
    let (data, w, h) = if factor > 1 {
        let (s, w, h) = subsample(pixels, width, height, factor);
        scaled = s;
        (&scaled[..], w, h)
    } else {
        (pixels, width, height)
    };
    let (Ok(w16), Ok(h16)) = (u16::try_from(w), u16::try_from(h)) else {
        return Err(EncodeError::Dimensions { width, height });
    };
    let mut bytes = Vec::with_capacity(data.len() / 8);
    Encoder::new(&mut bytes, opts.quality.clamp(1, 100))
        .encode(data, w16, h16, ColorType::Rgb)
        .map_err(|e| EncodeError::Encoder(e.to_string()))?;
    Ok(Jpeg {
        bytes,
        width: w,
        height: h,
        frame_seq,
    })
}

/// Keeps every `factor`-th pixel of every `factor`-th row: cheap, and a preview needs no better.
fn subsample(pixels: &[u8], width: u32, height: u32, factor: u32) -> (Vec<u8>, u32, u32) {
    let (w, h) = (width / factor, height / factor);
    let (w, h) = (w.max(1), h.max(1));
    let mut out = Vec::with_capacity(w as usize * h as usize * 3);
    let stride = width as usize * 3;
    for y in 0..h as usize {
        let row = &pixels[y * factor as usize * stride..][..stride];
        for x in 0..w as usize {
            let i = x * factor as usize * 3;
            out.extend_from_slice(&row[i..i + 3]);
        }
    }
    (out, w, h)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(w: u32, h: u32) -> Vec<u8> {
        (0..w * h)
            .flat_map(|i| [(i % w) as u8, (i / w) as u8, 128])
            .collect()
    }

    #[test]
    fn a_frame_becomes_a_jpeg_file() {
        let j = encode_rgb(&gradient(64, 48), 64, 48, 7, JpegOptions::default()).unwrap();
        assert_eq!(&j.bytes[..2], &[0xFF, 0xD8], "JPEG start of image");
        assert_eq!(&j.bytes[j.bytes.len() - 2..], &[0xFF, 0xD9], "end of image");
        assert_eq!((j.width, j.height, j.frame_seq), (64, 48, 7));
    }

    #[test]
    fn wide_frames_are_scaled_down_by_a_whole_factor() {
        let opts = JpegOptions {
            quality: 50,
            max_width: 30,
        };
        let j = encode_rgb(&gradient(64, 48), 64, 48, 1, opts).unwrap();
        assert_eq!((j.width, j.height), (21, 16));
    }

    #[test]
    fn a_buffer_that_does_not_match_its_header_is_refused() {
        let e = encode_rgb(&[0u8; 10], 4, 4, 1, JpegOptions::default()).unwrap_err();
        assert!(matches!(
            e,
            EncodeError::Size {
                expected: 48,
                got: 10,
                ..
            }
        ));
        let e = encode_rgb(&[], 0, 4, 1, JpegOptions::default()).unwrap_err();
        assert!(matches!(e, EncodeError::Dimensions { .. }));
        let e = encode_rgb(&[0u8; 12], u32::MAX, u32::MAX, 1, JpegOptions::default()).unwrap_err();
        assert!(matches!(e, EncodeError::Dimensions { .. }), "{e}");
    }
}
