//! Replaying a video file as camera frames, decoded by the `ffmpeg` program (any container and codec it reads).
//!
//! ffmpeg resamples the video to the camera's frame rate and fits it to the frame size the way the folder
//! source does (centre crop to the frame's aspect ratio, then bilinear resize), and writes raw RGB frames into a
//! pipe. The source follows the shared clock from its first frame: a frame shows the video at that moment, so a
//! camera loop that runs late skips video frames instead of slowing the video down. A file ffmpeg cannot read
//! fails at open with ffmpeg's own message; with `looped` the video starts over at its end.

use std::io::{ErrorKind, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use crate::{FrameSize, FrameSource, SourceError};

/// The program that decodes; found on PATH.
pub const FFMPEG: &str = "ffmpeg";

/// Most of ffmpeg's error output kept for a message.
const STDERR_KEEP: usize = 4096;

/// The video source.
pub struct VideoSource {
    path: PathBuf,
    size: FrameSize,
    fps: f64,
    looped: bool,
    child: Child,
    frames: ChildStdout,
    stderr: Arc<Mutex<String>>,
    stderr_reader: Option<JoinHandle<()>>,
    /// The newest frame read from ffmpeg.
    frame: Vec<u8>,
    /// Frames read so far (video frames at `fps`).
    read: u64,
    /// Shared-clock time of the first frame.
    start_ns: Option<u64>,
    /// The end of a video played once has been reached.
    ended: bool,
}

impl VideoSource {
    /// Starts decoding `path` into frames of `size` at `fps`, and reads the first frame (so an unreadable file
    /// is an error here, not later).
    pub fn open(path: &Path, size: FrameSize, fps: f64, looped: bool) -> Result<Self, SourceError> {
        let video_error = |message: String| SourceError::Video {
            path: path.to_owned(),
            message,
        };
        if !path.is_file() {
            return Err(video_error("no such file".to_owned()));
        }
        if !(fps.is_finite() && fps > 0.0) {
            return Err(video_error(format!("frame rate {fps} is not positive")));
        }
        let (w, h) = (size.width, size.height);
        let filter = format!(
            "fps={fps},scale={w}:{h}:force_original_aspect_ratio=increase:flags=bilinear,crop={w}:{h}"
        );
        let mut cmd = Command::new(FFMPEG);
        cmd.args(["-nostdin", "-hide_banner", "-loglevel", "error"]);
        if looped {
            cmd.args(["-stream_loop", "-1"]);
        }
        cmd.arg("-i")
            .arg(path)
            .args(["-an", "-sn", "-vf", &filter])
            .args(["-pix_fmt", "rgb24", "-f", "rawvideo", "pipe:1"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = cmd.spawn().map_err(|e| {
            video_error(if e.kind() == ErrorKind::NotFound {
                format!("`{FFMPEG}` is not installed (scripts/setup installs it; on Debian: apt install ffmpeg)")
            } else {
                format!("cannot start `{FFMPEG}`: {e}")
            })
        })?;
        let (Some(frames), Some(mut err)) = (child.stdout.take(), child.stderr.take()) else {
            let _ = child.kill();
            let _ = child.wait();
            return Err(video_error(format!("`{FFMPEG}` started without pipes")));
        };
        let stderr = Arc::new(Mutex::new(String::new()));
        let sink = Arc::clone(&stderr);
        let stderr_reader = std::thread::Builder::new()
            .name("ffmpeg-stderr".into())
            .spawn(move || {
                let mut buf = [0u8; 1024];
                while let Ok(n) = err.read(&mut buf) {
                    if n == 0 {
                        break;
                    }
                    if let Ok(mut text) = sink.lock() {
                        if text.len() < STDERR_KEEP {
                            text.push_str(&String::from_utf8_lossy(&buf[..n]));
                        }
                    }
                }
            })
            .ok();
        let mut source = VideoSource {
            path: path.to_owned(),
            size,
            fps,
            looped,
            child,
            frames,
            stderr,
            stderr_reader,
            frame: vec![0; size.bytes()],
            read: 0,
            start_ns: None,
            ended: false,
        };
        if !source.read_frame()? {
            return Err(source.failure("no video frame in the file"));
        }
        tracing::info!(
            "{}: video decoded by {FFMPEG} at {size}, {fps} frames/s{}",
            path.display(),
            if looped { ", looped" } else { "" }
        );
        Ok(source)
    }

    /// Reads the next frame into `self.frame`; `Ok(false)` at the end of the stream.
    fn read_frame(&mut self) -> Result<bool, SourceError> {
        let mut filled = 0;
        while filled < self.frame.len() {
            match self.frames.read(&mut self.frame[filled..]) {
                Ok(0) => break,
                Ok(n) => filled += n,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(self.failure(&format!("reading from {FFMPEG}: {e}"))),
            }
        }
        if filled == self.frame.len() {
            self.read += 1;
            return Ok(true);
        }
        // The stream ended (a partial frame is dropped): a clean end, or ffmpeg failed.
        match self.child.wait() {
            Ok(status) if status.success() => Ok(false),
            Ok(status) => Err(self.failure(&format!("{FFMPEG} ended: {status}"))),
            Err(e) => Err(self.failure(&format!("waiting for {FFMPEG}: {e}"))),
        }
    }

    /// An error about this file, with what ffmpeg said.
    fn failure(&mut self, what: &str) -> SourceError {
        if let Some(h) = self.stderr_reader.take() {
            // ffmpeg has ended or is killed here, so its stderr closes and the reader finishes.
            let _ = self.child.kill();
            let _ = h.join();
        }
        let said = self
            .stderr
            .lock()
            .map(|t| t.trim().to_owned())
            .unwrap_or_default();
        SourceError::Video {
            path: self.path.clone(),
            message: if said.is_empty() {
                what.to_owned()
            } else {
                format!("{what}: {said}")
            },
        }
    }
}

impl FrameSource for VideoSource {
    fn size(&self) -> FrameSize {
        self.size
    }

    fn prepare(&mut self, _frame_seq: u64) -> Result<u64, SourceError> {
        let now = shared::clock::now_ns();
        let Some(start) = self.start_ns else {
            // The first frame was read at open.
            self.start_ns = Some(now);
            return Ok(now);
        };
        if self.ended {
            return Err(SourceError::Exhausted);
        }
        // The video frame showing at `now`: frame k covers [k/fps, (k+1)/fps) from the start.
        let due = ((now.saturating_sub(start)) as f64 * 1e-9 * self.fps) as u64 + 1;
        let mut fresh = false;
        while self.read < due || !fresh {
            if !self.read_frame()? {
                self.ended = true;
                return if fresh {
                    Ok(now)
                } else {
                    Err(SourceError::Exhausted)
                };
            }
            fresh = true;
        }
        Ok(now)
    }

    fn fill(&mut self, out: &mut [u8]) {
        out.copy_from_slice(&self.frame);
    }

    fn describe(&self) -> String {
        format!(
            "video {} at {}, {} frames/s{}",
            self.path.display(),
            self.size,
            self.fps,
            if self.looped { ", looped" } else { "" }
        )
    }
}

impl Drop for VideoSource {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if let Some(h) = self.stderr_reader.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SIZE: FrameSize = FrameSize {
        width: 32,
        height: 24,
    };

    /// A lossless one-colour video of `seconds` at 10 frames/s, made by ffmpeg itself.
    fn make_video(dir: &Path, rgb: &str, seconds: u32) -> PathBuf {
        let path = dir.join("clip.mkv");
        let status = Command::new(FFMPEG)
            .args(["-nostdin", "-loglevel", "error", "-f", "lavfi", "-i"])
            .arg(format!("color=c=0x{rgb}:s=64x48:r=10:d={seconds}"))
            .args(["-c:v", "ffv1", "-pix_fmt", "bgr0", "-y"])
            .arg(&path)
            .status()
            .expect("ffmpeg runs (scripts/setup installs it)");
        assert!(status.success(), "ffmpeg made no test video");
        path
    }

    /// Whether every pixel is `rgb`, within the rounding of ffmpeg's colour conversions.
    fn all_near(frame: &[u8], rgb: [u8; 3]) -> bool {
        frame
            .chunks_exact(3)
            .all(|p| p.iter().zip(rgb).all(|(&a, b)| a.abs_diff(b) <= 4))
    }

    fn next(source: &mut VideoSource) -> Result<Vec<u8>, SourceError> {
        source.prepare(0)?;
        let mut out = vec![0u8; SIZE.bytes()];
        source.fill(&mut out);
        Ok(out)
    }

    #[test]
    fn plays_every_frame_once_then_ends() {
        let dir = tempfile::tempdir().unwrap();
        let path = make_video(dir.path(), "204080", 2);
        let mut video = VideoSource::open(&path, SIZE, 10.0, false).unwrap();
        let mut frames = 0;
        loop {
            match next(&mut video) {
                Ok(frame) => {
                    frames += 1;
                    assert!(
                        all_near(&frame, [0x20, 0x40, 0x80]),
                        "frame {frames} is the video's colour: {:?}",
                        &frame[..3]
                    );
                }
                Err(SourceError::Exhausted) => break,
                Err(e) => panic!("{e}"),
            }
            assert!(frames <= 25, "a 2 s video at 10 frames/s has 20 frames");
        }
        assert_eq!(frames, 20);
        assert!(video.describe().contains("clip.mkv"));
    }

    #[test]
    fn a_looped_video_starts_over() {
        let dir = tempfile::tempdir().unwrap();
        let path = make_video(dir.path(), "ff0000", 1);
        let mut video = VideoSource::open(&path, SIZE, 10.0, true).unwrap();
        for _ in 0..35 {
            let frame = next(&mut video).unwrap();
            assert!(all_near(&frame, [0xff, 0, 0]), "{:?}", &frame[..3]);
        }
    }

    #[test]
    fn a_late_reader_skips_video_frames_to_keep_the_video_s_time() {
        let dir = tempfile::tempdir().unwrap();
        let path = make_video(dir.path(), "00ff00", 2);
        let mut video = VideoSource::open(&path, SIZE, 10.0, false).unwrap();
        next(&mut video).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(550));
        next(&mut video).unwrap();
        assert!(
            (6..=9).contains(&video.read),
            "0.55 s into the video is frame 6, read {}",
            video.read
        );
    }

    #[test]
    fn missing_and_unreadable_files_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("none.mp4");
        let e = VideoSource::open(&missing, SIZE, 10.0, true)
            .err()
            .expect("a missing file is refused");
        assert!(e.to_string().contains("none.mp4: no such file"), "{e}");
        let junk = dir.path().join("junk.mp4");
        std::fs::write(&junk, b"this is not a video").unwrap();
        let e = VideoSource::open(&junk, SIZE, 10.0, true)
            .err()
            .expect("a file that is not a video is refused");
        let text = e.to_string();
        assert!(
            text.contains("junk.mp4") && text.contains("ffmpeg"),
            "{text}"
        );
        assert!(text.contains("folder:PATH"), "names an alternative: {text}");
    }
}
