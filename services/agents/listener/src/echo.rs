//! The loudspeaker-to-microphone path for machines without either: wav files the robot's voice writes into a
//! directory are mixed into the listener's input as they appear, so the "not hearing itself" guard is exercised
//! with the robot's real voice.

use std::collections::{HashSet, VecDeque};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Watches a directory and plays new wav files into the input.
pub struct Echo {
    dir: PathBuf,
    seen: HashSet<PathBuf>,
    pending: VecDeque<i16>,
    last_scan: Option<Instant>,
}

impl Echo {
    /// Watches `dir`; files already there are old news and are not heard.
    pub fn new(dir: PathBuf) -> Self {
        let mut e = Self {
            dir,
            seen: HashSet::new(),
            pending: VecDeque::new(),
            last_scan: None,
        };
        for p in e.list() {
            e.seen.insert(p);
        }
        e
    }

    fn list(&self) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(&self.dir)
            .map(|d| {
                d.flatten()
                    .map(|e| e.path())
                    .filter(|p| p.extension().is_some_and(|x| x == "wav"))
                    .collect()
            })
            .unwrap_or_default();
        v.sort();
        v
    }

    /// Adds whatever the robot is saying to `chunk` (saturating, as two sounds add in the air).
    pub fn mix_into(&mut self, chunk: &mut [i16]) {
        if self
            .last_scan
            .is_none_or(|t| t.elapsed() >= Duration::from_millis(50))
        {
            self.last_scan = Some(Instant::now());
            for p in self.list() {
                if self.seen.insert(p.clone()) {
                    match hear(&p) {
                        Ok(samples) => {
                            tracing::debug!("hearing the robot's voice from {}", p.display());
                            self.pending.extend(samples);
                        }
                        Err(e) => tracing::warn!("echo file {} unusable: {e}", p.display()),
                    }
                }
            }
        }
        for s in chunk.iter_mut() {
            match self.pending.pop_front() {
                Some(v) => *s = s.saturating_add(v),
                None => break,
            }
        }
    }
}

/// The file's sound at the listener's 16 kHz: the voice writes at the synthesiser's own rate (espeak-ng: 22,050 Hz),
/// and a microphone hears a loudspeaker whatever rate it plays.
fn hear(path: &std::path::Path) -> Result<Vec<i16>, String> {
    let file = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let (samples, rate) = speech::wav::decode_stream(std::io::BufReader::new(file), path)
        .map_err(|e| e.to_string())?;
    if rate == speech::wav::SAMPLE_RATE {
        return Ok(samples);
    }
    speech::resample::resample_i16(&samples, rate, speech::wav::SAMPLE_RATE)
        .map_err(|e| e.to_string())
}
