//! The camera agent's logic: where frames come from ([`FrameSource`]: a V4L2 device, a folder of images, a
//! video file, a synthetic pattern) and the real-time loop that writes them to the blackboard's `camera` key zero-copy
//! ([`run`]). The `camera` binary only parses arguments and calls into this crate, so tests can drive a source
//! without a process.
//!
//! A source is split in two: [`FrameSource::prepare`] does whatever can fail (grab from the device, decode a
//! file) before a shared-memory sample is loaned, and [`FrameSource::fill`] — which cannot fail — writes the
//! pixels straight into the loaned sample. So a failed grab never publishes a half-written frame.
//!
//! This crate must never run faster than the requested frame rate, let a late frame make the stream drift
//! (it skips ahead instead), publish a frame whose pixels were not all written, or panic on a missing device
//! or an unreadable image: those are [`SourceError`]s with a message naming what to do.

pub mod folder;
mod glyphs;
pub mod resize;
pub mod run;
pub mod synthetic;
pub mod v4l;
pub mod video;

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;
use std::time::Duration;

pub use folder::FolderSource;
pub use run::{run, RunOptions, RunReport};
pub use synthetic::SyntheticSource;
pub use v4l::V4lSource;
pub use video::VideoSource;

/// Width and height of the frames written, in pixels (RGB, 3 bytes each).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameSize {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl FrameSize {
    /// Largest side accepted; 8K is more than any camera or stress test uses.
    pub const MAX_SIDE: u32 = 8192;

    /// Bytes of one tightly packed RGB frame.
    pub fn bytes(&self) -> usize {
        self.width as usize * self.height as usize * 3
    }
}

impl fmt::Display for FrameSize {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}", self.width, self.height)
    }
}

impl FromStr for FrameSize {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("frame size {s:?} is not WIDTHxHEIGHT (e.g. 640x480)");
        let (w, h) = s.split_once(['x', 'X', '×']).ok_or_else(bad)?;
        let width: u32 = w.trim().parse().map_err(|_| bad())?;
        let height: u32 = h.trim().parse().map_err(|_| bad())?;
        let side = 1..=Self::MAX_SIDE;
        if !side.contains(&width) || !side.contains(&height) {
            let empty = if width == 0 || height == 0 {
                " is empty"
            } else {
                ""
            };
            return Err(format!(
                "frame size {s:?}{empty}: each side must be 1..={}",
                Self::MAX_SIDE
            ));
        }
        Ok(FrameSize { width, height })
    }
}

/// Which source `--source` names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceSpec {
    /// A V4L2 camera by index (`v4l:0` is `/dev/video0`).
    V4l(u32),
    /// A folder of images (PNG, JPEG, BMP, TIFF, WebP, …), played in name order.
    Folder(PathBuf),
    /// A video file (any format ffmpeg reads), resampled to the frame rate.
    Video(PathBuf),
    /// A moving test pattern with the frame number and time drawn in.
    Synthetic,
}

/// The `--source` forms, for messages.
pub const SOURCE_FORMS: &str = "`v4l:INDEX`, `folder:PATH`, `video:FILE` or `synthetic`";

impl FromStr for SourceSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        if s == "synthetic" {
            return Ok(SourceSpec::Synthetic);
        }
        if let Some(index) = s.strip_prefix("v4l:") {
            return index.parse().map(SourceSpec::V4l).map_err(|_| {
                format!("camera source {s:?}: the index after `v4l:` must be a number (e.g. v4l:0)")
            });
        }
        if let Some(path) = s.strip_prefix("folder:") {
            if path.is_empty() {
                return Err(
                    "camera source `folder:` needs a path (e.g. folder:./images)".to_owned(),
                );
            }
            return Ok(SourceSpec::Folder(PathBuf::from(path)));
        }
        if let Some(path) = s.strip_prefix("video:") {
            if path.is_empty() {
                return Err(
                    "camera source `video:` needs a file (e.g. video:./objects.mp4)".to_owned(),
                );
            }
            return Ok(SourceSpec::Video(PathBuf::from(path)));
        }
        Err(format!("unknown camera source {s:?}; use {SOURCE_FORMS}"))
    }
}

impl fmt::Display for SourceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SourceSpec::V4l(i) => write!(f, "v4l:{i}"),
            SourceSpec::Folder(p) => write!(f, "folder:{}", p.display()),
            SourceSpec::Video(p) => write!(f, "video:{}", p.display()),
            SourceSpec::Synthetic => f.write_str("synthetic"),
        }
    }
}

/// Why a source cannot give a frame.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// No camera at that index, or it cannot be opened.
    #[error(
        "camera {index}: {message} — no usable V4L2 camera here{found}; use `--source folder:PATH` to replay \
         images, `--source video:FILE` to replay a video or `--source synthetic` for a test pattern"
    )]
    NoDevice {
        /// The requested index.
        index: u32,
        /// What the driver said.
        message: String,
        /// A note on the devices that were found, if any.
        found: String,
    },
    /// The camera opened but a frame could not be grabbed or decoded.
    #[error("camera {index}: cannot grab a frame: {message}")]
    Grab {
        /// The camera index.
        index: u32,
        /// What the driver said.
        message: String,
    },
    /// The folder cannot be listed.
    #[error("image folder {path}: {message}")]
    Folder {
        /// The folder.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// The folder holds no image that decodes.
    #[error(
        "image folder {path}: no readable image (PNG, JPEG, BMP, GIF, TIFF, WebP, PNM, TGA) ({tried} tried){detail} — put images there or use \
         `--source synthetic`"
    )]
    NoImages {
        /// The folder.
        path: PathBuf,
        /// How many candidate files were tried.
        tried: usize,
        /// The first failure, if any.
        detail: String,
    },
    /// The video file cannot be played.
    #[error("video {path}: {message} — or use `--source folder:PATH` to replay images")]
    Video {
        /// The file.
        path: PathBuf,
        /// Why, with what ffmpeg said.
        message: String,
    },
    /// The source came to its end (`--once`).
    #[error("the source has no more frames")]
    Exhausted,
    /// `--hold` was given for a source that is not a folder.
    #[error("--hold applies to `folder:PATH` sources only, not to `{0}`")]
    HoldNeedsFolder(String),
}

/// Where frames come from.
pub trait FrameSource {
    /// Size of the frames [`Self::fill`] writes.
    fn size(&self) -> FrameSize;

    /// Gets frame number `frame_seq` ready — everything that can fail — and returns its capture time on the
    /// shared monotonic clock ([`shared::clock::now_ns`]).
    fn prepare(&mut self, frame_seq: u64) -> Result<u64, SourceError>;

    /// Writes the prepared frame into `out` (exactly [`FrameSize::bytes`] bytes, e.g. a shared-memory sample).
    /// Every byte is written.
    fn fill(&mut self, out: &mut [u8]);

    /// One line describing the source, for the log.
    fn describe(&self) -> String;
}

/// Opens the source `spec` producing frames of `size`. With `once`, a folder plays each image once and a
/// device or pattern gives one frame. `hold` shows each image of a folder for that long instead of one frame
/// (see [`FolderSource::with_hold`]); other sources refuse it.
pub fn open(
    spec: &SourceSpec,
    size: FrameSize,
    fps: f64,
    once: bool,
    hold: Option<Duration>,
) -> Result<Box<dyn FrameSource>, SourceError> {
    if hold.is_some() && !matches!(spec, SourceSpec::Folder(_)) {
        return Err(SourceError::HoldNeedsFolder(spec.to_string()));
    }
    Ok(match spec {
        SourceSpec::V4l(index) => Box::new(V4lSource::open(*index, size, fps)?),
        SourceSpec::Folder(path) => {
            let source = FolderSource::open(path, size, !once)?;
            Box::new(match hold {
                Some(hold) => source.with_hold(hold),
                None => source,
            })
        }
        SourceSpec::Video(path) => Box::new(VideoSource::open(path, size, fps, !once)?),
        SourceSpec::Synthetic => Box::new(SyntheticSource::new(size)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse() {
        assert_eq!(
            "640x480".parse::<FrameSize>(),
            Ok(FrameSize {
                width: 640,
                height: 480
            })
        );
        assert_eq!("16X16".parse::<FrameSize>().map(|s| s.bytes()), Ok(768));
        assert!("640".parse::<FrameSize>().is_err());
        assert!("0x10".parse::<FrameSize>().is_err());
        assert!("99999x10".parse::<FrameSize>().is_err());
    }

    #[test]
    fn sources_parse() {
        assert_eq!("v4l:2".parse(), Ok(SourceSpec::V4l(2)));
        assert_eq!("synthetic".parse(), Ok(SourceSpec::Synthetic));
        assert_eq!(
            "folder:/a b".parse(),
            Ok(SourceSpec::Folder(PathBuf::from("/a b")))
        );
        let err = "webcam".parse::<SourceSpec>().unwrap_err();
        assert!(
            err.contains("folder:PATH") && err.contains("synthetic"),
            "{err}"
        );
        assert!("v4l:x".parse::<SourceSpec>().is_err());
        assert!("folder:".parse::<SourceSpec>().is_err());
        assert_eq!(
            "video:/v/objects.mp4".parse(),
            Ok(SourceSpec::Video(PathBuf::from("/v/objects.mp4")))
        );
        assert!("video:".parse::<SourceSpec>().is_err());
    }
}
