//! Frames as JPEG on the link: encoded by the sender at the export's quality, decoded by the receiver straight
//! into the sample it publishes.

use std::io::Cursor;

use image::codecs::jpeg::JpegDecoder;
use image::{ColorType, ImageDecoder};

/// Encodes an RGB frame.
pub fn jpeg(rgb: &[u8], width: u32, height: u32, quality: u8) -> anyhow::Result<Vec<u8>> {
    let (w, h) = (
        u16::try_from(width)
            .map_err(|_| anyhow::anyhow!("a {width}-pixel-wide frame is too wide for JPEG"))?,
        u16::try_from(height)
            .map_err(|_| anyhow::anyhow!("a {height}-pixel-high frame is too high for JPEG"))?,
    );
    let mut out = Vec::with_capacity(rgb.len() / 8);
    jpeg_encoder::Encoder::new(&mut out, quality)
        .encode(rgb, w, h, jpeg_encoder::ColorType::Rgb)
        .map_err(|e| anyhow::anyhow!("JPEG encoding: {e}"))?;
    Ok(out)
}

/// A JPEG's size, checked to be an RGB image of `width × height`, and a decoder ready to write its pixels.
pub struct Jpeg<'a> {
    decoder: JpegDecoder<Cursor<&'a [u8]>>,
}

impl<'a> Jpeg<'a> {
    /// Reads the JPEG's header; refuses one that is not an RGB image of the size the envelope says.
    pub fn open(bytes: &'a [u8], width: u32, height: u32) -> Result<Self, String> {
        let decoder =
            JpegDecoder::new(Cursor::new(bytes)).map_err(|e| format!("not a JPEG: {e}"))?;
        let (w, h) = decoder.dimensions();
        if (w, h) != (width, height) {
            return Err(format!("a {w}×{h} JPEG for a {width}×{height} frame"));
        }
        if decoder.color_type() != ColorType::Rgb8 {
            return Err(format!("a {:?} JPEG, not RGB", decoder.color_type()));
        }
        Ok(Self { decoder })
    }

    /// Decodes the pixels into `out` (`width × height × 3` bytes).
    pub fn decode_into(self, out: &mut [u8]) -> Result<(), String> {
        self.decoder
            .read_image(out)
            .map_err(|e| format!("corrupt JPEG: {e}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_survives_jpeg_and_a_wrong_one_is_refused() {
        let (w, h) = (64u32, 48u32);
        let rgb: Vec<u8> = (0..w * h * 3)
            .map(|i| ((i / 3) % 251) as u8 / 4 * 4)
            .collect();
        let bytes = jpeg(&rgb, w, h, 90).expect("encodes");
        let mut out = vec![0u8; rgb.len()];
        Jpeg::open(&bytes, w, h)
            .expect("opens")
            .decode_into(&mut out)
            .expect("decodes");
        let err = rgb
            .iter()
            .zip(&out)
            .map(|(a, b)| (i32::from(*a) - i32::from(*b)).abs())
            .max();
        assert!(err.is_some_and(|e| e < 64), "{err:?}");
        assert!(Jpeg::open(&bytes, w + 1, h).is_err());
        assert!(Jpeg::open(b"not a jpeg at all", w, h).is_err());
        let mut cut = bytes.clone();
        cut.truncate(bytes.len() / 2);
        let mut out = vec![0u8; rgb.len()];
        // A cut JPEG either fails to open or to decode; never a panic.
        if let Ok(j) = Jpeg::open(&cut, w, h) {
            let _ = j.decode_into(&mut out);
        }
    }
}
