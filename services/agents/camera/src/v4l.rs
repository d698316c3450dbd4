//! A V4L2 camera through `nokhwa`: opened at the format closest to the frame size and rate, each frame decoded
//! to RGB (MJPEG, YUYV, …) and fitted to the frame size straight into the sample.

use nokhwa::pixel_format::RgbFormat;
use nokhwa::utils::{
    ApiBackend, CameraFormat, CameraIndex, FrameFormat, RequestedFormat, RequestedFormatType,
    Resolution,
};
use nokhwa::Camera;

use crate::resize::FrameResizer;
use crate::{FrameSize, FrameSource, SourceError};

/// The V4L2 source.
pub struct V4lSource {
    index: u32,
    size: FrameSize,
    camera: Camera,
    resizer: FrameResizer,
    /// The last grabbed frame, decoded to RGB at the camera's resolution.
    pending: Option<image::RgbImage>,
}

impl V4lSource {
    /// Opens camera `index` (`/dev/video<index>`) and starts its stream.
    pub fn open(index: u32, size: FrameSize, fps: f64) -> Result<Self, SourceError> {
        let no_device = |message: String| SourceError::NoDevice {
            index,
            message,
            found: devices_found(),
        };
        let rate = fps.round().clamp(1.0, 240.0) as u32;
        let wanted = CameraFormat::new(
            Resolution::new(size.width, size.height),
            FrameFormat::MJPEG,
            rate,
        );
        let request = RequestedFormat::new::<RgbFormat>(RequestedFormatType::Closest(wanted));
        let mut camera =
            Camera::with_backend(CameraIndex::Index(index), request, ApiBackend::Video4Linux)
                .map_err(|e| no_device(e.to_string()))?;
        camera
            .open_stream()
            .map_err(|e| no_device(format!("cannot start streaming: {e}")))?;
        tracing::info!(
            "camera {index}: {} opened at {}",
            camera.info().human_name(),
            camera.camera_format()
        );
        Ok(V4lSource {
            index,
            size,
            camera,
            resizer: FrameResizer::new(size),
            pending: None,
        })
    }
}

/// "; found: 0 (name), 2 (name)" or "" when the system lists no camera.
fn devices_found() -> String {
    match nokhwa::query(ApiBackend::Video4Linux) {
        Ok(list) if !list.is_empty() => {
            let names: Vec<String> = list
                .iter()
                .map(|c| format!("{} ({})", c.index(), c.human_name()))
                .collect();
            format!(" at that index; cameras found: {}", names.join(", "))
        }
        _ => String::new(),
    }
}

impl FrameSource for V4lSource {
    fn size(&self) -> FrameSize {
        self.size
    }

    fn prepare(&mut self, _frame_seq: u64) -> Result<u64, SourceError> {
        let grab = |message: String| SourceError::Grab {
            index: self.index,
            message,
        };
        let buffer = self.camera.frame().map_err(|e| grab(e.to_string()))?;
        let captured_ns = shared::clock::now_ns();
        let rgb = buffer
            .decode_image::<RgbFormat>()
            .map_err(|e| grab(e.to_string()))?;
        self.pending = Some(rgb);
        Ok(captured_ns)
    }

    fn fill(&mut self, out: &mut [u8]) {
        let result = match self.pending.take() {
            Some(rgb) => {
                let (w, h) = rgb.dimensions();
                self.resizer.fit(rgb.as_raw(), w, h, out)
            }
            None => Err("no frame was grabbed".to_owned()),
        };
        if let Err(e) = result {
            tracing::error!("camera {}: {e}; sending a black frame", self.index);
            out.fill(0);
        }
    }

    fn describe(&self) -> String {
        format!(
            "V4L2 camera {} ({}) at {}",
            self.index,
            self.camera.camera_format(),
            self.size
        )
    }
}
