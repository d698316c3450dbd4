//! Frame → model input: the paper's "short side to 224, centre crop 224×224", then per-channel normalisation into
//! planar NCHW float32. Runs once per camera frame, so it owns and reuses its buffers and does one resize pass.
//!
//! The crop is applied in source coordinates and the resize reads only that window: scaling the whole frame by
//! `s = short_side / min(w, h)` and cutting the centre `S×S` square is the same as resizing the centred
//! `S/s × S/s` source window (fractional edges included) straight to `S×S`. Unlike torchvision, the intermediate
//! size is not rounded to whole pixels, so the two can differ by a fraction of a pixel at the borders.

use fast_image_resize::images::{Image, ImageRef};
use fast_image_resize::{FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer};

use crate::error::{Result, VisionError};
use crate::model_spec::{ModelSpec, ResizeFilter, ResizePolicy};

/// The window of the source frame that becomes the model input, in source pixels (edges may be fractional).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SourceWindow {
    /// Left edge.
    pub left: f64,
    /// Top edge.
    pub top: f64,
    /// Width.
    pub width: f64,
    /// Height.
    pub height: f64,
}

/// Checks that `rgb` holds exactly `width × height` tightly packed RGB pixels.
pub fn check_frame(rgb: &[u8], width: u32, height: u32) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(VisionError::InvalidFrame(format!(
            "{width}×{height} has no pixels"
        )));
    }
    let want = (width as usize)
        .checked_mul(height as usize)
        .and_then(|n| n.checked_mul(3))
        .ok_or_else(|| VisionError::InvalidFrame(format!("{width}×{height} is too large")))?;
    if rgb.len() != want {
        return Err(VisionError::InvalidFrame(format!(
            "{width}×{height} RGB needs {want} bytes, the buffer has {}",
            rgb.len()
        )));
    }
    Ok(())
}

/// Turns RGB frames of any size into one model's normalised input tensor.
pub struct Preprocessor {
    size: u32,
    policy: ResizePolicy,
    short_side: u32,
    options: ResizeOptions,
    /// `lut[c][v]` = normalised value of byte `v` in channel `c`; exact and cheaper than arithmetic per pixel.
    lut: [[f32; 256]; 3],
    resizer: Resizer,
    resized: Image<'static>,
}

impl Preprocessor {
    /// A preprocessor for the spec's input size, resize policy, filter and normalisation.
    pub fn new(spec: &ModelSpec) -> Result<Self> {
        spec.validate()?;
        let filter = match spec.filter {
            ResizeFilter::Bilinear => FilterType::Bilinear,
            ResizeFilter::Bicubic => FilterType::CatmullRom,
            ResizeFilter::Lanczos3 => FilterType::Lanczos3,
        };
        let mut lut = [[0.0f32; 256]; 3];
        for (c, table) in lut.iter_mut().enumerate() {
            for (v, slot) in table.iter_mut().enumerate() {
                *slot = (v as f32 * spec.scale - spec.mean[c]) / spec.std[c];
            }
        }
        Ok(Preprocessor {
            size: spec.input_size,
            policy: spec.resize,
            short_side: spec.effective_short_side(),
            options: ResizeOptions::new().resize_alg(ResizeAlg::Convolution(filter)),
            lut,
            resizer: Resizer::new(),
            resized: Image::new(spec.input_size, spec.input_size, PixelType::U8x3),
        })
    }

    /// Side of the square model input.
    pub fn size(&self) -> u32 {
        self.size
    }

    /// Number of floats in one preprocessed image (`3 × size × size`).
    pub fn input_len(&self) -> usize {
        3 * self.size as usize * self.size as usize
    }

    /// The part of a `width × height` frame that the model will see.
    pub fn window(&self, width: u32, height: u32) -> SourceWindow {
        let (w, h) = (f64::from(width), f64::from(height));
        match self.policy {
            ResizePolicy::Stretch => SourceWindow {
                left: 0.0,
                top: 0.0,
                width: w,
                height: h,
            },
            ResizePolicy::ShortSideCrop => {
                // min(w, h) · size / short_side, in this order so that size == short_side is exact.
                let side = w.min(h) * f64::from(self.size) / f64::from(self.short_side);
                SourceWindow {
                    left: (w - side) / 2.0,
                    top: (h - side) / 2.0,
                    width: side,
                    height: side,
                }
            }
        }
    }

    /// Writes the normalised `[3, size, size]` tensor of a tightly packed RGB frame into `out`
    /// (`out.len()` must be [`Self::input_len`]).
    pub fn run(&mut self, rgb: &[u8], width: u32, height: u32, out: &mut [f32]) -> Result<()> {
        check_frame(rgb, width, height)?;
        if out.len() != self.input_len() {
            return Err(VisionError::InvalidFrame(format!(
                "output buffer holds {} floats, the model input needs {}",
                out.len(),
                self.input_len()
            )));
        }
        let window = self.window(width, height);
        let src = ImageRef::new(width, height, rgb, PixelType::U8x3)
            .map_err(|e| VisionError::InvalidFrame(format!("{width}×{height}: {e}")))?;
        let options = self
            .options
            .crop(window.left, window.top, window.width, window.height);
        self.resizer
            .resize(&src, &mut self.resized, &options)
            .map_err(|e| {
                VisionError::InvalidFrame(format!("resize of {width}×{height} failed: {e}"))
            })?;
        self.normalise(out);
        Ok(())
    }

    /// HWC bytes of the resized image → planar normalised floats.
    fn normalise(&self, out: &mut [f32]) {
        let plane = self.size as usize * self.size as usize;
        let (r, rest) = out.split_at_mut(plane);
        let (g, b) = rest.split_at_mut(plane);
        let [lr, lg, lb] = &self.lut;
        let pixels = self.resized.buffer().chunks_exact(3);
        for (((px, r), g), b) in pixels.zip(r).zip(g).zip(b) {
            *r = lr[px[0] as usize];
            *g = lg[px[1] as usize];
            *b = lb[px[2] as usize];
        }
    }

    /// The resized (not yet normalised) RGB bytes of the last [`Self::run`], `size × size × 3` — for inspection.
    pub fn last_resized(&self) -> &[u8] {
        self.resized.buffer()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model_spec::{IMAGENET_MEAN, IMAGENET_STD};

    fn spec(size: u32) -> ModelSpec {
        ModelSpec {
            input_size: size,
            ..ModelSpec::dinov2_s14()
        }
    }

    /// A frame whose colour says where a pixel came from: R = column band, G = row band, B constant.
    fn banded(width: u32, height: u32, f: impl Fn(u32, u32) -> [u8; 3]) -> Vec<u8> {
        let mut rgb = Vec::with_capacity((width * height * 3) as usize);
        for y in 0..height {
            for x in 0..width {
                rgb.extend_from_slice(&f(x, y));
            }
        }
        rgb
    }

    #[test]
    fn output_shape_and_normalisation_of_a_flat_colour() {
        let mut pre = Preprocessor::new(&ModelSpec::dinov2_s14()).unwrap();
        assert_eq!(pre.input_len(), 3 * 224 * 224);
        let rgb = banded(640, 480, |_, _| [255, 0, 128]);
        let mut out = vec![f32::NAN; pre.input_len()];
        pre.run(&rgb, 640, 480, &mut out).unwrap();
        let plane = 224 * 224;
        let want = [
            (1.0 - IMAGENET_MEAN[0]) / IMAGENET_STD[0],
            (0.0 - IMAGENET_MEAN[1]) / IMAGENET_STD[1],
            (128.0 / 255.0 - IMAGENET_MEAN[2]) / IMAGENET_STD[2],
        ];
        for (c, want) in want.iter().enumerate() {
            for v in &out[c * plane..(c + 1) * plane] {
                assert!((v - want).abs() < 1e-6, "channel {c}: {v} vs {want}");
            }
        }
    }

    #[test]
    fn efficientnet_normalisation_maps_bytes_to_minus_one_one() {
        let mut pre = Preprocessor::new(&ModelSpec::efficientnet_lite0()).unwrap();
        let mut out = vec![0.0; pre.input_len()];
        pre.run(&banded(300, 300, |_, _| [0, 255, 51]), 300, 300, &mut out)
            .unwrap();
        let plane = 224 * 224;
        assert_eq!(out[0], -1.0);
        assert_eq!(out[plane], 1.0);
        assert!((out[2 * plane] - (51.0 / 255.0 - 0.5) / 0.5).abs() < 1e-6);
    }

    #[test]
    fn window_is_the_centred_square_of_the_short_side() {
        let pre = Preprocessor::new(&spec(224)).unwrap();
        let landscape = pre.window(640, 480);
        assert_eq!(
            (landscape.top, landscape.width, landscape.height),
            (0.0, 480.0, 480.0)
        );
        assert_eq!(landscape.left, 80.0);
        let portrait = pre.window(100, 300);
        assert_eq!(
            (portrait.left, portrait.top, portrait.width),
            (0.0, 100.0, 100.0)
        );
        let with_margin = Preprocessor::new(&ModelSpec {
            short_side: Some(256),
            ..spec(224)
        })
        .unwrap();
        let w = with_margin.window(512, 256);
        assert_eq!((w.width, w.left, w.top), (224.0, 144.0, 16.0));
        let stretch = Preprocessor::new(&ModelSpec {
            resize: ResizePolicy::Stretch,
            ..spec(224)
        })
        .unwrap();
        assert_eq!(stretch.window(640, 480).width, 640.0);
    }

    #[test]
    fn crop_keeps_the_centre_and_drops_the_sides() {
        // 300×100: the left and right 100 columns are red and blue, the centre 100 columns green. Only the green
        // square may survive the centre crop (filter edges aside).
        let rgb = banded(300, 100, |x, _| match x {
            0..100 => [255, 0, 0],
            100..200 => [0, 255, 0],
            _ => [0, 0, 255],
        });
        let mut pre = Preprocessor::new(&spec(32)).unwrap();
        let mut out = vec![0.0; pre.input_len()];
        pre.run(&rgb, 300, 100, &mut out).unwrap();
        let resized = pre.last_resized();
        for px in resized.chunks_exact(3).skip(1).take(30) {
            assert_eq!(px, [0, 255, 0]);
        }
        let max_red = resized.chunks_exact(3).map(|p| p[0]).max().unwrap();
        let max_blue = resized.chunks_exact(3).map(|p| p[2]).max().unwrap();
        assert!(
            max_red < 40 && max_blue < 40,
            "red {max_red}, blue {max_blue} leaked into the crop"
        );
    }

    #[test]
    fn geometry_follows_the_source_left_to_right_and_top_to_bottom() {
        // A horizontal and vertical gradient: the output must be monotone the same way (no flips or transposes).
        let rgb = banded(448, 448, |x, y| {
            [(x * 255 / 447) as u8, (y * 255 / 447) as u8, 0]
        });
        let mut pre = Preprocessor::new(&spec(224)).unwrap();
        let mut out = vec![0.0; pre.input_len()];
        pre.run(&rgb, 448, 448, &mut out).unwrap();
        let plane = 224 * 224;
        let r = |x: usize, y: usize| out[y * 224 + x];
        let g = |x: usize, y: usize| out[plane + y * 224 + x];
        assert!(r(0, 100) < r(112, 100) && r(112, 100) < r(223, 100));
        assert!(g(100, 0) < g(100, 112) && g(100, 112) < g(100, 223));
        assert!(
            (r(0, 0) - r(0, 223)).abs() < 1e-6,
            "red must not change down a column"
        );
    }

    #[test]
    fn identity_size_input_is_kept_exactly() {
        let rgb = banded(224, 224, |x, y| {
            [(x % 256) as u8, (y % 256) as u8, ((x + y) % 256) as u8]
        });
        let mut pre = Preprocessor::new(&spec(224)).unwrap();
        let mut out = vec![0.0; pre.input_len()];
        pre.run(&rgb, 224, 224, &mut out).unwrap();
        assert_eq!(pre.last_resized(), &rgb[..]);
    }

    #[test]
    fn tiny_and_odd_frames_are_upscaled() {
        let mut pre = Preprocessor::new(&spec(224)).unwrap();
        let mut out = vec![0.0; pre.input_len()];
        for (w, h) in [(1, 1), (3, 7), (1921, 1081)] {
            let rgb = vec![200; (w * h * 3) as usize];
            pre.run(&rgb, w, h, &mut out).unwrap();
            assert!(out.iter().all(|v| v.is_finite()));
        }
    }

    #[test]
    fn bad_buffers_are_errors() {
        let mut pre = Preprocessor::new(&spec(224)).unwrap();
        let mut out = vec![0.0; pre.input_len()];
        for (len, w, h) in [(0, 0, 0), (0, 10, 0), (299, 10, 10), (301, 10, 10)] {
            let err = pre.run(&vec![0; len], w, h, &mut out).unwrap_err();
            assert!(matches!(err, VisionError::InvalidFrame(_)), "{err}");
        }
        let mut short = vec![0.0; 10];
        assert!(pre.run(&[0; 300], 10, 10, &mut short).is_err());
    }
}
