//! Replaying a folder of images (PNG, JPEG, BMP, TIFF, WebP, … — `shared::image_files`) as camera frames, in file-name order, looped (or once).
//!
//! By default every frame shows the next image. With a hold time ([`FolderSource::with_hold`], `--hold`), each
//! image is shown for that long, counted on the shared clock from the first frame, while frames keep coming at
//! the loop's rate: a replayed scenario then shows image `k` from `k × hold` to `(k + 1) × hold` seconds after
//! the start, whatever the frame rate and however late some frames were.
//!
//! A small folder is decoded and resized once and its frames kept in memory, so replaying costs one copy per
//! frame; a folder too large for that is decoded as needed and resized straight into the sample.
//! Unreadable images are reported once and skipped; a folder with no readable image is an error.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::resize::FrameResizer;
use crate::{FrameSize, FrameSource, SourceError};

/// Most memory spent on decoded frames before switching to decoding each frame as it is needed.
pub const CACHE_BYTES: usize = 256 << 20;

/// A decoded image at its own size.
struct Decoded {
    rgb: Vec<u8>,
    width: u32,
    height: u32,
}

enum Frames {
    /// Every readable image, already at the frame size.
    Cached(Vec<Vec<u8>>),
    /// Paths decoded as they come; `bad[i]` once image `i` failed, so it is reported once. `pending` is the
    /// last decoded image with its index, kept so a held (or only) image is decoded once.
    Streamed {
        paths: Vec<PathBuf>,
        bad: Vec<bool>,
        pending: Option<(usize, Decoded)>,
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
    /// How long each image is shown, in ns (`None`: one image per frame).
    hold_ns: Option<u64>,
    /// Shared-clock time of the first frame, when holding.
    hold_start: Option<u64>,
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
            hold_ns: None,
            hold_start: None,
        })
    }

    /// Shows each image for `hold` (at least 1 ms) instead of one frame, counted from the first frame.
    pub fn with_hold(mut self, hold: Duration) -> Self {
        self.hold_ns = Some((hold.as_nanos() as u64).max(1_000_000));
        self
    }

    /// [`FrameSource::prepare`] at the shared-clock time `now_ns`, which becomes the frame's capture time.
    fn prepare_at(&mut self, now_ns: u64) -> Result<u64, SourceError> {
        let n = match &self.frames {
            Frames::Cached(f) => f.len(),
            Frames::Streamed { paths, .. } => paths.len(),
        };
        let Some(hold_ns) = self.hold_ns else {
            return self.prepare_next(n, now_ns);
        };
        let start = *self.hold_start.get_or_insert(now_ns);
        let slot = now_ns.saturating_sub(start) / hold_ns;
        if !self.looped && slot >= n as u64 {
            return Err(SourceError::Exhausted);
        }
        let i = (slot % n.max(1) as u64) as usize;
        match &mut self.frames {
            Frames::Cached(_) => {
                self.current = i;
                Ok(now_ns)
            }
            Frames::Streamed {
                paths,
                bad,
                pending,
            } => {
                // An unreadable image's slot shows the next readable one, so later images keep their times.
                for j in (0..n).map(|k| (i + k) % n) {
                    if stage(paths, bad, pending, j) {
                        return Ok(now_ns);
                    }
                }
                Err(self.none_decode(n))
            }
        }
    }

    /// One image per frame: the next one after the cursor.
    fn prepare_next(&mut self, n: usize, now_ns: u64) -> Result<u64, SourceError> {
        // In streamed mode, try each image at most once per call before giving up.
        for _ in 0..n.max(1) {
            let i = self.take_index(n).ok_or(SourceError::Exhausted)?;
            match &mut self.frames {
                Frames::Cached(_) => {
                    self.current = i;
                    return Ok(now_ns);
                }
                Frames::Streamed {
                    paths,
                    bad,
                    pending,
                } => {
                    if stage(paths, bad, pending, i) {
                        return Ok(now_ns);
                    }
                }
            }
        }
        Err(self.none_decode(n))
    }

    fn none_decode(&self, tried: usize) -> SourceError {
        SourceError::NoImages {
            path: self.folder.clone(),
            tried,
            detail: "; none of them decodes any more".to_owned(),
        }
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
        self.prepare_at(shared::clock::now_ns())
    }

    fn fill(&mut self, out: &mut [u8]) {
        match &mut self.frames {
            Frames::Cached(frames) => out.copy_from_slice(&frames[self.current]),
            Frames::Streamed { pending, .. } => {
                let result = match pending.as_ref() {
                    Some((_, d)) => self.resizer.fit(&d.rgb, d.width, d.height, out),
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
        let hold = match self.hold_ns {
            Some(ns) => format!(", each held {} s", ns as f64 / 1e9),
            None => String::new(),
        };
        format!(
            "folder {} ({} images, {}{hold}) at {}",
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
        .filter(|p| p.is_file() && shared::image_files::is_image_file(p))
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

/// Makes image `j` the pending one in streamed mode, decoding it unless it already is; an image that does not
/// decode is marked bad (and skipped from then on). Returns whether image `j` is now pending.
fn stage(
    paths: &[PathBuf],
    bad: &mut [bool],
    pending: &mut Option<(usize, Decoded)>,
    j: usize,
) -> bool {
    if bad[j] {
        return false;
    }
    if pending.as_ref().is_some_and(|(k, _)| *k == j) {
        return true;
    }
    match decode(&paths[j]) {
        Ok(d) => {
            *pending = Some((j, d));
            true
        }
        Err(e) => {
            tracing::warn!("skipping {}: {e}", paths[j].display());
            bad[j] = true;
            false
        }
    }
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
        let size = FrameSize {
            width: 4,
            height: 4,
        };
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
    fn every_format_of_the_image_list_is_played() {
        let dir = tempfile::tempdir().unwrap();
        // Lossless formats, so each frame's grey level identifies its file.
        let files = [
            "a.bmp", "b.tiff", "c.webp", "d.ppm", "e.tga", "f.gif", "g.PNG",
        ];
        for (i, name) in files.iter().enumerate() {
            png(dir.path(), name, 8, 6, 10 * (i as u8 + 1));
        }
        let size = FrameSize {
            width: 4,
            height: 4,
        };
        let mut once = FolderSource::open(dir.path(), size, false).unwrap();
        assert_eq!(once.len(), files.len());
        for (i, name) in files.iter().enumerate() {
            let want = 10 * (i as u8 + 1);
            let frame = next(&mut once).unwrap();
            assert!(frame.iter().all(|&v| v == want), "{name}");
        }
    }

    #[test]
    fn a_folder_without_readable_images_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let size = FrameSize {
            width: 4,
            height: 4,
        };
        let err = FolderSource::open(dir.path(), size, true).err().unwrap();
        assert!(
            matches!(err, SourceError::NoImages { tried: 0, .. }),
            "{err}"
        );
        std::fs::write(dir.path().join("x.png"), b"broken").unwrap();
        let err = FolderSource::open(dir.path(), size, true)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("x.png") && err.contains("synthetic"), "{err}");
        let missing = FolderSource::open(&dir.path().join("nope"), size, true)
            .err()
            .unwrap();
        assert!(matches!(missing, SourceError::Folder { .. }), "{missing}");
    }

    /// The grey value of the frame prepared at `t` seconds after an arbitrary clock origin.
    fn grey_at(source: &mut FolderSource, t: f64) -> Result<u8, SourceError> {
        let captured = source.prepare_at(5_000_000_000 + (t * 1e9) as u64)?;
        assert_eq!(captured, 5_000_000_000 + (t * 1e9) as u64);
        let mut out = vec![0u8; source.size().bytes()];
        source.fill(&mut out);
        Ok(out[0])
    }

    #[test]
    fn held_images_follow_the_clock_not_the_frame_count() {
        let dir = tempfile::tempdir().unwrap();
        png(dir.path(), "a.png", 8, 8, 10);
        png(dir.path(), "b.png", 8, 8, 20);
        png(dir.path(), "c.png", 8, 8, 30);
        let size = FrameSize {
            width: 4,
            height: 4,
        };
        let hold = Duration::from_secs(7);
        let mut looped = FolderSource::open(dir.path(), size, true)
            .unwrap()
            .with_hold(hold);
        // Many frames per image, a late gap that jumps a whole image, then the loop starts again.
        let times = [0.0, 0.1, 6.99, 7.0, 8.5, 13.9, 21.0, 22.0, 28.0];
        let want = [10, 10, 10, 20, 20, 20, 10, 10, 20];
        for (t, want) in times.into_iter().zip(want) {
            assert_eq!(grey_at(&mut looped, t).unwrap(), want, "at {t} s");
        }
        let mut once = FolderSource::open(dir.path(), size, false)
            .unwrap()
            .with_hold(hold);
        assert_eq!(grey_at(&mut once, 0.0).unwrap(), 10);
        assert_eq!(grey_at(&mut once, 20.9).unwrap(), 30);
        assert!(matches!(
            grey_at(&mut once, 21.0),
            Err(SourceError::Exhausted)
        ));
        assert!(
            looped.describe().contains("held 7 s"),
            "{}",
            looped.describe()
        );
    }

    /// A frame size two of which exceed the folder source's cache.
    const LARGE: FrameSize = FrameSize {
        width: 8192,
        height: 8192,
    };

    /// A folder of a.png (grey 30), a broken b.png and c.png (grey 40).
    fn grey_30_broken_grey_40() -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        png(dir.path(), "a.png", 8, 8, 30);
        std::fs::write(dir.path().join("b.png"), b"broken").unwrap();
        png(dir.path(), "c.png", 8, 8, 40);
        dir
    }

    #[test]
    fn held_images_of_a_large_folder_are_decoded_once() {
        let dir = grey_30_broken_grey_40();
        let mut source = FolderSource::open(dir.path(), LARGE, true)
            .unwrap()
            .with_hold(Duration::from_secs(1));
        let pending = |s: &FolderSource| match &s.frames {
            Frames::Streamed { pending, .. } => pending.as_ref().map(|(i, d)| (*i, d.rgb[0])),
            Frames::Cached(_) => None,
        };
        source.prepare_at(0).unwrap();
        assert_eq!(pending(&source), Some((0, 30)));
        source.prepare_at(500_000_000).unwrap();
        assert_eq!(pending(&source), Some((0, 30)));
        // b.png's slot shows the next readable image; c.png keeps its own slot.
        source.prepare_at(1_200_000_000).unwrap();
        assert_eq!(pending(&source), Some((2, 40)));
        source.prepare_at(2_200_000_000).unwrap();
        assert_eq!(pending(&source), Some((2, 40)));
        source.prepare_at(3_000_000_000).unwrap();
        assert_eq!(pending(&source), Some((0, 30)));
    }

    #[test]
    fn large_folders_are_decoded_frame_by_frame() {
        let dir = grey_30_broken_grey_40();
        // Two LARGE frames exceed the cache, so this source streams.
        let mut source = FolderSource::open(dir.path(), LARGE, true).unwrap();
        assert!(matches!(source.frames, Frames::Streamed { .. }));
        source.prepare(1).unwrap();
        source.prepare(2).unwrap();
        // The broken b.png was skipped: the second frame is c.png (not filled: 200 MB is not needed here).
        if let Frames::Streamed { pending, .. } = &source.frames {
            assert!(pending
                .as_ref()
                .is_some_and(|(i, d)| *i == 2 && d.rgb[0] == 40));
        }
        assert_eq!(source.len(), 2);
    }
}
