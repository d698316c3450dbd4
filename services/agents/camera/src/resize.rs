//! Fitting a decoded image to the frame size: crop the centre to the frame's aspect ratio, then resize with an
//! antialiasing filter, writing straight into the destination buffer (a shared-memory sample or a cache).

use fast_image_resize::images::{Image, ImageRef};
use fast_image_resize::{FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer};

use crate::FrameSize;

/// Resizes tightly packed RGB images into frames of one size; reuses its scratch buffers.
pub struct FrameResizer {
    size: FrameSize,
    resizer: Resizer,
    options: ResizeOptions,
}

impl FrameResizer {
    /// A resizer producing `size` frames.
    pub fn new(size: FrameSize) -> Self {
        FrameResizer {
            size,
            resizer: Resizer::new(),
            options: ResizeOptions::new()
                .resize_alg(ResizeAlg::Convolution(FilterType::Bilinear))
                .fit_into_destination(Some((0.5, 0.5))),
        }
    }

    /// Writes `rgb` (`width × height`) into `out` (the frame size). An image already of the frame size is copied
    /// exactly, so a replayed folder of frame-sized images reaches perception bit for bit.
    pub fn fit(
        &mut self,
        rgb: &[u8],
        width: u32,
        height: u32,
        out: &mut [u8],
    ) -> Result<(), String> {
        let want = self.size.bytes();
        if out.len() != want {
            return Err(format!(
                "destination holds {} bytes, a {} frame needs {want}",
                out.len(),
                self.size
            ));
        }
        if rgb.len() != width as usize * height as usize * 3 {
            return Err(format!(
                "{width}x{height} RGB image with {} bytes",
                rgb.len()
            ));
        }
        if (width, height) == (self.size.width, self.size.height) {
            out.copy_from_slice(rgb);
            return Ok(());
        }
        let src = ImageRef::new(width, height, rgb, PixelType::U8x3).map_err(|e| e.to_string())?;
        let mut dst = Image::from_slice_u8(self.size.width, self.size.height, out, PixelType::U8x3)
            .map_err(|e| e.to_string())?;
        self.resizer
            .resize(&src, &mut dst, &self.options)
            .map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_size_is_copied_and_other_sizes_fill_the_frame() {
        let size = FrameSize {
            width: 4,
            height: 2,
        };
        let mut r = FrameResizer::new(size);
        let src: Vec<u8> = (0..24).collect();
        let mut out = vec![0u8; 24];
        r.fit(&src, 4, 2, &mut out).unwrap();
        assert_eq!(out, src);
        // A flat 10×10 image becomes a flat 4×2 frame (centre-cropped to 2:1, then scaled).
        let flat = vec![200u8; 300];
        r.fit(&flat, 10, 10, &mut out).unwrap();
        assert!(out.iter().all(|&v| v == 200), "{out:?}");
        assert!(r.fit(&flat, 10, 9, &mut out).is_err());
        assert!(r.fit(&flat, 10, 10, &mut out[..5]).is_err());
    }
}
