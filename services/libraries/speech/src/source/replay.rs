//! Replaying recordings as if they were being recorded: one chunk per chunk duration, silence between files.
//! Wav files are read strictly ([`crate::wav`]); media files of any format through ffmpeg ([`crate::media`]).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use super::{AudioSource, SourceError, SourceOptions};
use crate::wav::{self, SAMPLE_RATE};

/// Wav files played back as a chunk stream, optionally paced in real time.
///
/// All files are loaded and validated when the source opens, so a bad file is reported before anything plays.
/// The timeline is: file 1, `gap_s` of silence, file 2, …, file N, `gap_s` of silence, end. The last chunk of a
/// file is padded with silence to a whole chunk.
#[derive(Debug)]
pub struct WavReplay {
    /// `wav` or `media`, for [`AudioSource::describe`].
    kind: &'static str,
    paths: Vec<PathBuf>,
    /// The whole timeline, files and silences, already joined.
    timeline: Vec<i16>,
    position: usize,
    chunk: usize,
    paced: bool,
    /// When the first chunk was handed out; chunk k is due at `start + (k + 1) × chunk duration`.
    start: Option<Instant>,
    chunks_out: u64,
}

impl WavReplay {
    /// Loads the files (16 kHz 16-bit PCM, see [`crate::wav`]) and builds the timeline.
    pub fn open(paths: &[PathBuf], options: &SourceOptions) -> Result<Self, SourceError> {
        Self::build("wav", paths, options, |p| Ok(wav::load(p)?))
    }

    /// Decodes the sound of audio or video files of any format ffmpeg reads and builds the timeline.
    pub fn open_media(paths: &[PathBuf], options: &SourceOptions) -> Result<Self, SourceError> {
        Self::build("media", paths, options, |p| Ok(crate::media::decode(p)?))
    }

    fn build(
        kind: &'static str,
        paths: &[PathBuf],
        options: &SourceOptions,
        load: impl Fn(&std::path::Path) -> Result<Vec<i16>, SourceError>,
    ) -> Result<Self, SourceError> {
        let chunk = options.chunk_samples;
        let gap = (options.gap_s * f64::from(SAMPLE_RATE)).round() as usize;
        let mut timeline = Vec::new();
        for path in paths {
            let samples = load(path)?;
            timeline.extend_from_slice(&samples);
            let pad = (chunk - timeline.len() % chunk) % chunk;
            timeline.resize(timeline.len() + pad + gap, 0);
        }
        Ok(Self {
            kind,
            paths: paths.to_vec(),
            timeline,
            position: 0,
            chunk,
            paced: options.paced,
            start: None,
            chunks_out: 0,
        })
    }

    /// Total length of the replay in seconds (files and silences).
    pub fn duration_s(&self) -> f64 {
        self.timeline.len() as f64 / f64::from(SAMPLE_RATE)
    }

    fn wait_until_due(&mut self) {
        if !self.paced {
            return;
        }
        let start = *self.start.get_or_insert_with(Instant::now);
        let due = start
            + Duration::from_secs_f64(
                (self.chunks_out + 1) as f64 * self.chunk as f64 / f64::from(SAMPLE_RATE),
            );
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
    }
}

impl AudioSource for WavReplay {
    fn next_chunk(&mut self) -> Result<Option<Vec<i16>>, SourceError> {
        if self.position >= self.timeline.len() {
            return Ok(None);
        }
        self.wait_until_due();
        let end = (self.position + self.chunk).min(self.timeline.len());
        let mut out = self.timeline[self.position..end].to_vec();
        out.resize(self.chunk, 0);
        self.position = end;
        self.chunks_out += 1;
        Ok(Some(out))
    }

    fn describe(&self) -> String {
        let names: Vec<String> = self.paths.iter().map(|p| p.display().to_string()).collect();
        format!(
            "{}:{} ({:.1} s{})",
            self.kind,
            names.join(","),
            self.duration_s(),
            if self.paced {
                ", real time"
            } else {
                ", unpaced"
            }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::source::{open, SourceSpec};
    use crate::vad::{Segmenter, SegmenterConfig};

    fn tone_file(dir: &std::path::Path, name: &str, seconds: f64) -> PathBuf {
        let n = (seconds * f64::from(SAMPLE_RATE)) as usize;
        let samples: Vec<i16> = (0..n)
            .map(|i| if i % 40 < 20 { 4000 } else { -4000 })
            .collect();
        let p = dir.join(name);
        wav::write(&p, &samples, SAMPLE_RATE).unwrap();
        p
    }

    #[test]
    fn timeline_has_files_and_gaps_and_segments_into_one_utterance_per_file() {
        let dir = tempfile::tempdir().unwrap();
        let a = tone_file(dir.path(), "a.wav", 0.8);
        let b = tone_file(dir.path(), "b.wav", 1.2);
        let opts = SourceOptions {
            paced: false,
            gap_s: 0.7,
            ..Default::default()
        };
        let mut src = open(&SourceSpec::Wav(vec![a, b]), &opts).unwrap();
        assert!(src.describe().contains("a.wav"));
        let mut seg = Segmenter::new(SegmenterConfig::default()).unwrap();
        let mut utterances = Vec::new();
        let mut chunks = 0;
        while let Some(c) = src.next_chunk().unwrap() {
            assert_eq!(c.len(), 1024);
            chunks += 1;
            utterances.extend(seg.push(&c));
        }
        // 0.8 s → 13 chunks, 0.7 s gap → 11200 samples; 1.2 s → 19 chunks, gap again.
        let expected = (13 * 1024 + 11_200 + 19 * 1024 + 11_200usize).div_ceil(1024);
        assert_eq!(chunks, expected);
        assert_eq!(utterances.len(), 2);
        assert!(seg.finish().is_none());
    }

    #[test]
    fn paced_replay_takes_real_time() {
        let dir = tempfile::tempdir().unwrap();
        let a = tone_file(dir.path(), "a.wav", 0.3);
        let opts = SourceOptions {
            gap_s: 0.2,
            ..Default::default()
        };
        let mut src = WavReplay::open(&[a], &opts).unwrap();
        let t = Instant::now();
        while src.next_chunk().unwrap().is_some() {}
        let took = t.elapsed().as_secs_f64();
        assert!(
            took >= src.duration_s() - 0.01,
            "{took} < {}",
            src.duration_s()
        );
    }

    #[test]
    fn bad_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let good = tone_file(dir.path(), "good.wav", 0.2);
        let bad = dir.path().join("bad.wav");
        std::fs::write(&bad, b"RIFF....nonsense").unwrap();
        let err = WavReplay::open(&[good, bad], &SourceOptions::default()).unwrap_err();
        assert!(err.to_string().contains("bad.wav"), "{err}");
    }
}
