//! Replaying a folder of PNG/JPEG images as camera frames, in file-name order, looped (or once).
//!
//! A small folder is decoded and resized once and its frames kept in memory, so replaying costs one copy per
//! frame; a folder too large for that is decoded frame by frame and resized straight into the sample.
//! Unreadable images are reported once and skipped; a folder with no readable image is an error.

use std::path::{Path, PathBuf};

use crate::resize::FrameResizer;
use crate::{FrameSize, FrameSource, SourceError};

/// Most memory spent on decoded frames before switching to decoding each frame as it is needed.
pub const CACHE_BYTES: usize = 256 << 20;

/// File extensions taken as images (case-insensitive).
const EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// A decoded image at its own size.
struct Decoded {
    rgb: Vec<u8>,
    width: u32,
    height: u32,
}

enum Frames {
    /// Every readable image, already at the frame size.
    Cached(Vec<Vec<u8>>),
    /// Paths decoded as they come; `bad[i]` once image `i` failed, so it is reported once.
    Streamed {
        paths: Vec<PathBuf>,
        bad: Vec<bool>,
        pending: Option<Decoded>,
    },
}

/// The folder source.
pub struct FolderSource {
    folder: PathBuf,
    size: FrameSize,
    looped: bool,
    frames: Frames,
    /// Index of the next image to play.
    cursor: usize,
    /// Index of the prepared frame (cached mode).
    current: usize,
    resizer: FrameResizer,
}

impl FolderSource {
    /// Lists `folder`, and decodes its images now when they fit in [`CACHE_BYTES`]. `looped`: start again after
    /// the last image instead of ending.
    pub fn open(folder: &Path, size: FrameSize, looped: bool) -> Result<Self, SourceError> {
        let paths = list_images(folder)?;
        let mut resizer = FrameResizer::new(size);
        let no_images = |detail: String| SourceError::NoImages {
            path: folder.to_owned(),
            tried: paths.len(),
            detail,
        };
        let frames = if paths.len().saturating_mul(size.bytes()) <= CACHE_BYTES {
            let mut cached = Vec::with_capacity(paths.len());
            let mut first_error = String::new();
            for path in &paths {
                match decode(path).and_then(|d| {
                    let mut frame = vec![0u8; size.bytes()];
                    resizer
                        .fit(&d.rgb, d.width, d.height, &mut frame)
                        .map(|()| frame)
                        .map_err(|e| format!("cannot resize: {e}"))
                }) {
                    Ok(frame) => cached.push(frame),
                    Err(e) => {
                        tracing::warn!("skipping {}: {e}", path.display());
                        if first_error.is_empty() {
                            first_error = format!("; {}: {e}", path.display());
                        }
                    }
                }
            }
            if cached.is_empty() {
                return Err(no_images(first_error));
            }
            tracing::info!(
                "{}: {} of {} images decoded and kept at {size}",
                folder.display(),
                cached.len(),
                paths.len()
            );
            Frames::Cached(cached)
        } else {
            if paths.is_empty() {
                return Err(no_images(String::new()));
            }
            tracing::info!(
                "{}: {} images, decoded frame by frame (too many to keep at {size})",
                folder.display(),
                paths.len()
            );
            let bad = vec![false; paths.len()];
            Frames::Streamed {
                paths,
                bad,
                pending: None,
            }
        };
        Ok(FolderSource {
            folder: folder.to_owned(),
            size,
            looped,
            frames,
            cursor: 0,
            current: 0,
            resizer,
        })
    }

    /// Number of images the source plays (readable ones, when known).
    pub fn len(&self) -> usize {
        match &self.frames {
            Frames::Cached(f) => f.len(),
            Frames::Streamed { paths, bad, .. } => paths.len() - bad.iter().filter(|b| **b).count(),
        }
    }

    /// Whether it plays no image (never true for an opened source).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Advances the cursor; `None` at the end of a single pass.
    fn take_index(&mut self, n: usize) -> Option<usize> {
        if self.cursor >= n {
            if !self.looped {
                return None;
            }
            self.cursor = 0;
        }
        self.cursor += 1;
        Some(self.cursor - 1)
    }
}

impl FrameSource for FolderSource {
    fn size(&self) -> FrameSize {
        self.size
    }

    fn prepare(&mut self, _frame_seq: u64) -> Result<u64, SourceError> {
        let n = match &self.frames {
            Frames::Cached(f) => f.len(),
            Frames::Streamed { paths, .. } => paths.len(),
        };
        // In streamed mode, try each image at most once per call before giving up.
        for _ in 0..n.max(1) {
            let i = self.take_index(n).ok_or(SourceError::Exhausted)?;
            match &mut self.frames {
                Frames::Cached(_) => {
                    self.current = i;
                    return Ok(shared::clock::now_ns());
                }
                Frames::Streamed { paths, bad, pending } => {
                    if bad[i] {
                        continue;
                    }
                    match decode(&paths[i]) {
                        Ok(d) => {
                            *pending = Some(d);
                            return Ok(shared::clock::now_ns());
                        }
                        Err(e) => {
                            tracing::warn!("skipping {}: {e}", paths[i].display());
                            bad[i] = true;
                        }
                    }
                }
            }
        }
        Err(SourceError::NoImages {
            path: self.folder.clone(),
            tried: n,
            detail: "; none of them decodes any more".to_owned(),
        })
    }

    fn fill(&mut self, out: &mut [u8]) {
        match &mut self.frames {
            Frames::Cached(frames) => out.copy_from_slice(&frames[self.current]),
            Frames::Streamed { pending, .. } => {
                let result = match pending.take() {
                    Some(d) => self.resizer.fit(&d.rgb, d.width, d.height, out),
                    None => Err("no frame was prepared".to_owned()),
                };
                if let Err(e) = result {
                    // Cannot happen for a decoded image; still, never publish stale pixels.
                    tracing::error!("{}: {e}; sending a black frame", self.folder.display());
                    out.fill(0);
                }
            }
        }
    }

    fn describe(&self) -> String {
        format!(
            "folder {} ({} images, {}) at {}",
            self.folder.display(),
            self.len(),
            if self.looped { "looped" } else { "once" },
            self.size
        )
    }
}

/// The image files of `folder`, sorted by name.
pub fn list_images(folder: &Path) -> Result<Vec<PathBuf>, SourceError> {
    let folder_error = |message: String| SourceError::Folder {
        path: folder.to_owned(),
        message,
    };
    let entries = std::fs::read_dir(folder).map_err(|e| folder_error(e.to_string()))?;
    let mut paths: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_file())
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x)))
        })
        .collect();
    paths.sort();
    Ok(paths)
}

fn decode(path: &Path) -> Result<Decoded, String> {
    let image = image::ImageReader::open(path)
        .map_err(|e| e.to_string())?
        .with_guessed_format()
        .map_err(|e| e.to_string())?
        .decode()
        .map_err(|e| e.to_string())?
        .into_rgb8();
    let (width, height) = image.dimensions();
    Ok(Decoded {
        rgb: image.into_raw(),
        width,
        height,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(dir: &Path, name: &str, w: u32, h: u32, v: u8) {
        image::RgbImage::from_pixel(w, h, image::Rgb([v, v, v]))
            .save(dir.join(name))
            .unwrap();
    }

    fn next(source: &mut FolderSource) -> Result<Vec<u8>, SourceError> {
        source.prepare(0)?;
        let mut out = vec![0u8; source.size().bytes()];
        source.fill(&mut out);
        Ok(out)
    }

    #[test]
    fn plays_readable_images_in_name_order_and_skips_the_rest() {
        let dir = tempfile::tempdir().unwrap();
        png(dir.path(), "b.png", 8, 8, 20);
        png(dir.path(), "a.png", 16, 8, 10);
        std::fs::write(dir.path().join("c.jpg"), b"not a jpeg").unwrap();
        std::fs::write(dir.path().join("notes.txt"), b"ignored").unwrap();
        let size = FrameSize { width: 4, height: 4 };
        let mut once = FolderSource::open(dir.path(), size, false).unwrap();
        assert_eq!(once.len(), 2);
        assert!(next(&mut once).unwrap().iter().all(|&v| v == 10));
        assert!(next(&mut once).unwrap().iter().all(|&v| v == 20));
        assert!(matches!(next(&mut once), Err(SourceError::Exhausted)));
        let mut looped = FolderSource::open(dir.path(), size, true).unwrap();
        for want in [10, 20, 10] {
            assert!(next(&mut looped).unwrap().iter().all(|&v| v == want));
        }
    }

    #[test]
    fn a_folder_without_readable_images_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let size = FrameSize { width: 4, height: 4 };
        let err = FolderSource::open(dir.path(), size, true).err().unwrap();
        assert!(matches!(err, SourceError::NoImages { tried: 0, .. }), "{err}");
        std::fs::write(dir.path().join("x.png"), b"broken").unwrap();
        let err = FolderSource::open(dir.path(), size, true).err().unwrap().to_string();
        assert!(err.contains("x.png") && err.contains("synthetic"), "{err}");
        let missing = FolderSource::open(&dir.path().join("nope"), size, true).err().unwrap();
        assert!(matches!(missing, SourceError::Folder { .. }), "{missing}");
    }

    #[test]
    fn large_folders_are_decoded_frame_by_frame() {
        let dir = tempfile::tempdir().unwrap();
        png(dir.path(), "a.png", 8, 8, 30);
        std::fs::write(dir.path().join("b.png"), b"broken").unwrap();
        png(dir.path(), "c.png", 8, 8, 40);
        // Two 8192×8192 frames exceed the cache, so this source streams.
        let size = FrameSize { width: 8192, height: 8192 };
        let mut source = FolderSource::open(dir.path(), size, true).unwrap();
        assert!(matches!(source.frames, Frames::Streamed { .. }));
        source.prepare(1).unwrap();
        source.prepare(2).unwrap();
        // The broken b.png was skipped: the second frame is c.png (not filled: 200 MB is not needed here).
        if let Frames::Streamed { pending, .. } = &source.frames {
            assert!(pending.as_ref().is_some_and(|d| d.rgb[0] == 40));
        }
        assert_eq!(source.len(), 2);
    }
}
