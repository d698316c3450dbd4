//! Cutting a continuous 16 kHz int16 stream into utterances at silence, the way the paper's listener does.
//!
//! The authors' listener is the Python `speech_recognition` package's `Recognizer.listen` with
//! `energy_threshold = 300`, `pause_threshold = 0.3`, `non_speaking_duration = 0.3`, a fixed (not dynamic)
//! threshold and the package's defaults `phrase_threshold = 0.3` and 1024-sample microphone buffers at 16 kHz.
//! `listen` measures each buffer's energy with `audioop.rms` (root mean square of the int16 samples) and
//! compares it with the threshold. This module follows that algorithm chunk by chunk:
//! - while waiting, it keeps the last `non_speaking` seconds of quiet chunks as lead-in; the first chunk whose
//!   RMS exceeds the threshold starts a phrase;
//! - inside a phrase a quiet chunk counts toward the pause, a loud one resets it; more than `ceil(pause /
//!   chunk)` quiet chunks in a row end the phrase (with the defaults 6 chunks, 0.384 s, exactly as the original);
//! - a phrase with fewer than `phrase_min` seconds of chunks before its final pause is discarded (a click);
//! - the emitted utterance keeps `non_speaking` seconds of the final pause, like the original.
//!
//! For a listener that answers sooner it also offers each phrase as a *candidate* as soon as its pause begins
//! ([`Event::Candidate`], after `candidate_after_s` of quiet): the speech so far, which a transcriber may start on
//! while the pause is confirmed. The utterance that ends the phrase names the candidate when no speech came
//! after it ([`Utterance::candidate`]); speech that resumes first ([`Event::Resumed`]) makes it stale. The pause
//! rule that *ends* an utterance is unchanged.
//!
//! Whether a chunk is speech is a [`SpeechDetector`]'s answer: the energy rule above ([`Segmenter::new`]) or
//! Silero VAD ([`silero`], given to [`Segmenter::with_detector`]), which holds in noise the rule cannot.
//!
//! Unlike the original it also caps an utterance at `max_utterance` seconds (continuous noise above the
//! threshold would otherwise grow one phrase without bound); at the cap the phrase is emitted as it is, like
//! `speech_recognition`'s `phrase_time_limit`, and the next loud chunk starts a new one.

use std::collections::VecDeque;

use crate::wav::SAMPLE_RATE;

pub mod detector;
pub mod silero;

pub use detector::{DetectorKind, EnergyDetector, SpeechDetector};

/// Parameters of the segmenter. `Default` gives the paper's values.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmenterConfig {
    /// RMS of an int16 chunk above which the chunk counts as speech (paper: 300).
    pub energy_threshold: f64,
    /// Seconds of quiet chunks that end an utterance (paper: 0.3).
    pub pause_s: f64,
    /// Seconds of quiet after which a phrase is offered as a candidate (rounded up to whole chunks, at least
    /// one, at most the pause); `None` offers none.
    pub candidate_after_s: Option<f64>,
    /// Minimum seconds of chunks before the final pause for a phrase to count (speech_recognition: 0.3).
    pub phrase_min_s: f64,
    /// Seconds of quiet kept before and after the speech (paper: 0.3).
    pub non_speaking_s: f64,
    /// An utterance is emitted when it reaches this many seconds even without a pause.
    pub max_utterance_s: f64,
    /// Samples per energy measurement (speech_recognition's microphone buffer: 1024 = 64 ms).
    pub chunk_samples: usize,
}

impl Default for SegmenterConfig {
    fn default() -> Self {
        Self {
            energy_threshold: 300.0,
            pause_s: 0.3,
            // The first quiet chunk: Whisper (~0.2 s) is then done before the pause is confirmed.
            candidate_after_s: Some(0.064),
            phrase_min_s: 0.3,
            non_speaking_s: 0.3,
            max_utterance_s: 10.0,
            chunk_samples: 1024,
        }
    }
}

/// A configuration value that cannot work.
#[derive(Debug, thiserror::Error)]
#[error("invalid segmenter setting: {0}")]
pub struct ConfigError(String);

impl SegmenterConfig {
    /// Checks the values and turns the durations into chunk counts the way speech_recognition does
    /// (`ceil(seconds / seconds_per_chunk)`).
    fn counts(&self) -> Result<Counts, ConfigError> {
        if self.chunk_samples == 0 {
            return Err(ConfigError("chunk_samples must be > 0".into()));
        }
        let finite_nonneg = |name: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(v)
            } else {
                Err(ConfigError(format!(
                    "{name} must be a finite number >= 0, got {v}"
                )))
            }
        };
        finite_nonneg("energy_threshold", self.energy_threshold)?;
        let chunk_s = self.chunk_samples as f64 / f64::from(SAMPLE_RATE);
        let to_chunks = |name: &str, v: f64| -> Result<usize, ConfigError> {
            Ok((finite_nonneg(name, v)? / chunk_s).ceil() as usize)
        };
        let counts = Counts {
            pause: to_chunks("pause_s", self.pause_s)?,
            phrase_min: to_chunks("phrase_min_s", self.phrase_min_s)?,
            non_speaking: to_chunks("non_speaking_s", self.non_speaking_s)?,
            max_chunks: to_chunks("max_utterance_s", self.max_utterance_s)?,
            candidate: match self.candidate_after_s {
                Some(v) => Some(to_chunks("candidate_after_s", v)?.max(1)),
                None => None,
            },
        };
        if let Some(c) = self.candidate_after_s.filter(|&c| c > self.pause_s) {
            return Err(ConfigError(format!(
                "candidate_after_s ({c}) must not exceed pause_s ({})",
                self.pause_s
            )));
        }
        if self.non_speaking_s > self.pause_s {
            return Err(ConfigError(format!(
                "non_speaking_s ({}) must not exceed pause_s ({})",
                self.non_speaking_s, self.pause_s
            )));
        }
        if counts.max_chunks <= counts.non_speaking + counts.phrase_min {
            return Err(ConfigError(format!(
                "max_utterance_s ({}) must be longer than non_speaking_s + phrase_min_s",
                self.max_utterance_s
            )));
        }
        Ok(counts)
    }
}

#[derive(Debug, Clone, Copy)]
struct Counts {
    pause: usize,
    phrase_min: usize,
    non_speaking: usize,
    max_chunks: usize,
    candidate: Option<usize>,
}

/// One utterance cut from the stream.
#[derive(Debug, Clone, PartialEq)]
pub struct Utterance {
    /// 16 kHz mono int16 samples, lead-in and kept pause included.
    pub samples: Vec<i16>,
    /// Stream position (samples since the segmenter started) of the utterance's first sample.
    pub start_sample: u64,
    /// Stream position just after the last chunk that was loud (where the speech ended).
    pub speech_end_sample: u64,
    /// True when the utterance was cut at `max_utterance_s` instead of at a pause.
    pub truncated: bool,
    /// The candidate's number (from 1) for an [`Event::Candidate`]; for an ended utterance, the number of the
    /// candidate that holds all of its speech (nothing loud after it), or 0 when none does.
    pub candidate: u32,
}

/// What one chunk of the stream changed.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A loud chunk started a phrase.
    Started,
    /// The phrase's pause has begun: the speech so far, offered before the pause is confirmed.
    Candidate(Utterance),
    /// Speech came back before the pause was confirmed: the last candidate is stale, the phrase goes on.
    Resumed,
    /// The pause was confirmed (or the cap reached): the utterance.
    Ended(Utterance),
}

impl Utterance {
    /// Length in seconds.
    pub fn duration_s(&self) -> f64 {
        self.samples.len() as f64 / f64::from(SAMPLE_RATE)
    }
}

/// Root mean square of int16 samples, as `audioop.rms` computes it (0 for an empty slice).
pub fn rms(samples: &[i16]) -> f64 {
    if samples.is_empty() {
        return 0.0;
    }
    let sum: f64 = samples.iter().map(|&s| f64::from(s) * f64::from(s)).sum();
    (sum / samples.len() as f64).sqrt()
}

/// Streaming utterance segmenter: push samples of any length, get finished utterances back.
#[derive(Debug)]
pub struct Segmenter {
    config: SegmenterConfig,
    counts: Counts,
    /// What says whether a chunk is speech.
    detector: Box<dyn SpeechDetector>,
    /// Samples not yet forming a whole chunk.
    pending: Vec<i16>,
    /// Chunks of the current phrase, or the lead-in while waiting.
    frames: VecDeque<Vec<i16>>,
    in_phrase: bool,
    /// Chunks of `frames` before the loud chunk that started the phrase.
    lead_in: usize,
    pause_count: usize,
    /// Stream position of the first sample of `frames`.
    frames_start: u64,
    /// Stream position after the last loud chunk of the phrase.
    last_loud_end: u64,
    /// Stream position after the last whole chunk.
    position: u64,
    /// Number of the candidate offered in the current pause (0: none offered since the last loud chunk).
    offered: u32,
    /// Number of the last candidate offered.
    last_candidate: u32,
}

impl Segmenter {
    /// A segmenter with the given parameters and the paper's energy rule (`energy_threshold`).
    pub fn new(config: SegmenterConfig) -> Result<Self, ConfigError> {
        let energy = EnergyDetector {
            threshold: config.energy_threshold,
        };
        Self::with_detector(config, Box::new(energy))
    }

    /// A segmenter that asks `detector` whether each chunk is speech (`energy_threshold` is then unused).
    pub fn with_detector(
        config: SegmenterConfig,
        detector: Box<dyn SpeechDetector>,
    ) -> Result<Self, ConfigError> {
        let counts = config.counts()?;
        Ok(Self {
            config,
            counts,
            detector,
            pending: Vec::new(),
            frames: VecDeque::new(),
            in_phrase: false,
            lead_in: 0,
            pause_count: 0,
            frames_start: 0,
            last_loud_end: 0,
            position: 0,
            offered: 0,
            last_candidate: 0,
        })
    }

    /// The parameters in use.
    pub fn config(&self) -> &SegmenterConfig {
        &self.config
    }

    /// True while a phrase has started and not yet ended.
    pub fn in_utterance(&self) -> bool {
        self.in_phrase
    }

    /// Feeds samples; returns the utterances they complete (usually none, sometimes one).
    pub fn push(&mut self, samples: &[i16]) -> Vec<Utterance> {
        self.push_events(samples)
            .into_iter()
            .filter_map(|e| match e {
                Event::Ended(u) => Some(u),
                _ => None,
            })
            .collect()
    }

    /// Feeds samples; returns what they changed, in stream order (at most one event per chunk).
    pub fn push_events(&mut self, samples: &[i16]) -> Vec<Event> {
        let mut done = Vec::new();
        let n = self.config.chunk_samples;
        let mut rest = samples;
        while !rest.is_empty() {
            let take = (n - self.pending.len()).min(rest.len());
            self.pending.extend_from_slice(&rest[..take]);
            rest = &rest[take..];
            if self.pending.len() == n {
                let chunk = std::mem::replace(&mut self.pending, Vec::with_capacity(n));
                if let Some(e) = self.push_chunk(chunk) {
                    done.push(e);
                }
            }
        }
        done
    }

    /// Ends the stream: a phrase in progress is emitted as if a pause had followed (when long enough).
    pub fn finish(&mut self) -> Option<Utterance> {
        let pending = std::mem::take(&mut self.pending);
        if self.in_phrase && !pending.is_empty() {
            self.position += pending.len() as u64;
            if self.detector.is_speech(&pending) {
                self.last_loud_end = self.position;
                self.pause_count = 0;
                self.offered = 0;
            } else {
                self.pause_count += 1;
            }
            self.frames.push_back(pending);
        }
        if !self.in_phrase {
            self.reset_waiting();
            return None;
        }
        let long_enough =
            self.phrase_chunks().saturating_sub(self.pause_count) >= self.counts.phrase_min;
        let utterance = self.take_utterance(false);
        long_enough.then_some(utterance)
    }

    fn push_chunk(&mut self, chunk: Vec<i16>) -> Option<Event> {
        let loud = self.detector.is_speech(&chunk);
        let len = chunk.len() as u64;
        self.frames.push_back(chunk);
        self.position += len;
        if !self.in_phrase {
            if loud {
                self.in_phrase = true;
                self.pause_count = 0;
                self.phrase_chunks_reset();
                self.last_loud_end = self.position;
                return Some(Event::Started);
            } else {
                // Keep only the lead-in.
                while self.frames.len() > self.counts.non_speaking {
                    if let Some(f) = self.frames.pop_front() {
                        self.frames_start += f.len() as u64;
                    }
                }
            }
            return None;
        }
        let resumed = loud && self.offered != 0;
        if loud {
            self.pause_count = 0;
            self.last_loud_end = self.position;
            self.offered = 0;
        } else {
            self.pause_count += 1;
        }
        if self.frames.len() >= self.counts.max_chunks {
            return Some(Event::Ended(self.take_utterance(true)));
        }
        let speech_chunks = self.phrase_chunks().saturating_sub(self.pause_count);
        if Some(self.pause_count) == self.counts.candidate
            && speech_chunks >= self.counts.phrase_min
        {
            return Some(Event::Candidate(self.offer()));
        }
        if resumed {
            return Some(Event::Resumed);
        }
        if self.pause_count > self.counts.pause {
            if speech_chunks >= self.counts.phrase_min {
                return Some(Event::Ended(self.take_utterance(false)));
            }
            // Too short: drop it and keep waiting, keeping the recent quiet as the next lead-in.
            self.in_phrase = false;
            while self.frames.len() > self.counts.non_speaking {
                if let Some(f) = self.frames.pop_front() {
                    self.frames_start += f.len() as u64;
                }
            }
        }
        None
    }

    /// Chunks recorded since the phrase started (the lead-in excluded), as speech_recognition's `phrase_count`.
    fn phrase_chunks(&self) -> usize {
        self.frames.len().saturating_sub(self.lead_in)
    }

    fn phrase_chunks_reset(&mut self) {
        // As in speech_recognition, neither the lead-in nor the loud chunk that started the phrase counts.
        self.lead_in = self.frames.len();
    }

    /// The phrase so far as a new candidate (the frames stay: the phrase goes on).
    ///
    /// It is padded with silence to the length the utterance will have if the pause is confirmed: Whisper's
    /// encoder window follows the length, and a shorter tail alone changes what it hears ("motorcycle" →
    /// "motor cycle").
    fn offer(&mut self) -> Utterance {
        self.last_candidate = self.last_candidate.wrapping_add(1).max(1);
        self.offered = self.last_candidate;
        let missing = self.counts.non_speaking.saturating_sub(self.pause_count);
        let mut samples: Vec<i16> = self.frames.iter().flatten().copied().collect();
        samples.resize(samples.len() + missing * self.config.chunk_samples, 0);
        Utterance {
            samples,
            start_sample: self.frames_start,
            speech_end_sample: self.last_loud_end,
            truncated: false,
            candidate: self.offered,
        }
    }

    /// Builds the utterance from the frames, dropping pause chunks beyond `non_speaking`, and starts waiting.
    fn take_utterance(&mut self, truncated: bool) -> Utterance {
        let drop = self.pause_count.saturating_sub(self.counts.non_speaking);
        for _ in 0..drop.min(self.frames.len()) {
            self.frames.pop_back();
        }
        let total: usize = self.frames.iter().map(Vec::len).sum();
        let mut samples = Vec::with_capacity(total);
        for f in self.frames.drain(..) {
            samples.extend_from_slice(&f);
        }
        let utterance = Utterance {
            samples,
            start_sample: self.frames_start,
            speech_end_sample: self.last_loud_end,
            truncated,
            // A cut at the cap is not the phrase a candidate offered.
            candidate: if truncated { 0 } else { self.offered },
        };
        self.reset_waiting();
        utterance
    }

    fn reset_waiting(&mut self) {
        self.frames.clear();
        self.in_phrase = false;
        self.pause_count = 0;
        self.lead_in = 0;
        self.frames_start = self.position;
        self.offered = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SR: usize = SAMPLE_RATE as usize;

    fn silence(s: f64) -> Vec<i16> {
        vec![0; (s * SR as f64) as usize]
    }

    fn tone(s: f64, amplitude: f64) -> Vec<i16> {
        (0..(s * SR as f64) as usize)
            .map(|i| {
                (amplitude * (i as f64 * 2.0 * std::f64::consts::PI * 220.0 / SR as f64).sin())
                    as i16
            })
            .collect()
    }

    /// Silence and speech (a loud tone) in turn, starting with silence, for the given seconds each.
    fn signal(seconds: &[f64]) -> Vec<i16> {
        seconds
            .iter()
            .enumerate()
            .flat_map(|(i, &s)| {
                if i % 2 == 1 {
                    tone(s, 3000.0)
                } else {
                    silence(s)
                }
            })
            .collect()
    }

    fn run(samples: &[i16], piece: usize) -> Vec<Utterance> {
        let mut seg = Segmenter::new(SegmenterConfig::default()).unwrap();
        let mut out = Vec::new();
        for p in samples.chunks(piece) {
            out.extend(seg.push(p));
        }
        out.extend(seg.finish());
        out
    }

    #[test]
    fn rms_matches_audioop() {
        assert_eq!(rms(&[]), 0.0);
        assert_eq!(rms(&[300, -300, 300, -300]), 300.0);
        assert!((rms(&tone(1.0, 1000.0)) - 1000.0 / 2f64.sqrt()).abs() < 1.0);
    }

    #[test]
    fn silence_and_quiet_noise_give_nothing() {
        assert!(run(&silence(5.0), 1024).is_empty());
        // A tone whose RMS (~212) stays under the threshold of 300.
        assert!(run(&tone(3.0, 300.0), 1024).is_empty());
    }

    #[test]
    fn one_burst_one_utterance_with_lead_in_and_tail() {
        let s = signal(&[1.0, 1.0, 1.5]);
        let u = run(&s, 1024);
        assert_eq!(u.len(), 1);
        let d = u[0].duration_s();
        // 0.32 s lead-in + 1.0 s speech (rounded to chunks) + 0.32 s kept tail.
        assert!((1.6..1.8).contains(&d), "duration {d}");
        assert!(!u[0].truncated);
        let speech_end = u[0].speech_end_sample as f64 / SR as f64;
        assert!((1.95..2.1).contains(&speech_end), "speech end {speech_end}");
        assert!(u[0].start_sample as f64 / (SR as f64) < 1.0);
    }

    #[test]
    fn short_pause_joins_long_pause_splits() {
        let two_bursts = |pause: f64| run(&signal(&[0.5, 0.6, pause, 0.6, 1.0]), 1024);
        for (pause, utterances, what) in [
            (0.2, 1, "must not end"),
            (0.3, 1, "must not end"),
            (0.5, 2, "must end"),
        ] {
            let got = two_bursts(pause).len();
            assert_eq!(got, utterances, "a {pause} s pause {what} the utterance");
        }
        let split = two_bursts(0.5);
        assert!(split[0].speech_end_sample < split[1].start_sample + 6 * 1024);
    }

    #[test]
    fn clicks_are_dropped() {
        assert!(run(&signal(&[0.5, 0.1, 1.0]), 1024).is_empty());
        assert_eq!(run(&signal(&[0.5, 0.5, 1.0]), 1024).len(), 1);
    }

    #[test]
    fn endless_noise_is_cut_at_the_maximum() {
        let cfg = SegmenterConfig {
            max_utterance_s: 2.0,
            ..SegmenterConfig::default()
        };
        let mut seg = Segmenter::new(cfg).unwrap();
        let mut out = Vec::new();
        for p in tone(7.0, 3000.0).chunks(4000) {
            out.extend(seg.push(p));
        }
        assert_eq!(out.len(), 3);
        for u in &out {
            assert!(u.truncated);
            assert!(u.duration_s() <= 2.05, "{}", u.duration_s());
        }
    }

    #[test]
    fn piece_size_does_not_matter() {
        let s = signal(&[0.7, 0.8, 0.6, 0.4, 0.9]);
        let a = run(&s, 1);
        assert_eq!(a.len(), 2);
        assert_eq!(a, run(&s, 333));
        assert_eq!(a, run(&s, 1024));
        assert_eq!(a, run(&s, 100_000));
    }

    fn events(samples: &[i16]) -> Vec<Event> {
        let mut seg = Segmenter::new(SegmenterConfig::default()).unwrap();
        samples
            .chunks(700)
            .flat_map(|p| seg.push_events(p))
            .collect()
    }

    #[test]
    fn a_confirmed_pause_ends_the_utterance_its_candidate_offered() {
        let got = events(&signal(&[0.5, 1.0, 1.0]));
        let [Event::Started, Event::Candidate(c), Event::Ended(u)] = got.as_slice() else {
            panic!("{got:?}");
        };
        assert_eq!(c.candidate, 1);
        assert_eq!(u.candidate, 1, "no speech after the candidate");
        assert_eq!(
            (c.start_sample, c.speech_end_sample),
            (u.start_sample, u.speech_end_sample)
        );
        // The candidate is the utterance with the rest of its kept pause as silence: here, the same sound.
        assert_eq!(c.samples, u.samples);
    }

    #[test]
    fn resumed_speech_makes_the_candidate_stale() {
        let got = events(&signal(&[0.5, 0.6, 0.2, 0.6, 1.0]));
        let kinds: Vec<&str> = got
            .iter()
            .map(|e| match e {
                Event::Started => "started",
                Event::Candidate(_) => "candidate",
                Event::Resumed => "resumed",
                Event::Ended(_) => "ended",
            })
            .collect();
        assert_eq!(
            kinds,
            ["started", "candidate", "resumed", "candidate", "ended"]
        );
        let (Event::Candidate(first), Event::Candidate(second), Event::Ended(u)) =
            (&got[1], &got[3], &got[4])
        else {
            unreachable!()
        };
        assert_eq!((first.candidate, second.candidate), (1, 2));
        assert_eq!(
            u.candidate, 2,
            "the utterance is the second candidate's, never the first's"
        );
        assert!(u.samples.len() > first.samples.len() + 8 * 1024);
    }

    #[test]
    fn no_candidate_when_asked_for_none_or_cut_at_the_cap() {
        let mut seg = Segmenter::new(SegmenterConfig {
            candidate_after_s: None,
            ..SegmenterConfig::default()
        })
        .unwrap();
        let got = seg.push_events(&signal(&[0.5, 1.0, 1.0]));
        assert!(matches!(got.as_slice(), [Event::Started, Event::Ended(u)] if u.candidate == 0));
        let mut seg = Segmenter::new(SegmenterConfig {
            max_utterance_s: 2.0,
            ..SegmenterConfig::default()
        })
        .unwrap();
        let got = seg.push_events(&signal(&[0.0, 1.0, 0.1, 3.0]));
        let ended: Vec<_> = got
            .iter()
            .filter_map(|e| match e {
                Event::Ended(u) => Some(u),
                _ => None,
            })
            .collect();
        assert!(ended[0].truncated && ended[0].candidate == 0, "{ended:?}");
    }

    #[test]
    fn finish_emits_a_phrase_in_progress() {
        let s = signal(&[0.5, 1.0]);
        let mut seg = Segmenter::new(SegmenterConfig::default()).unwrap();
        assert!(seg.push(&s).is_empty());
        assert!(seg.in_utterance());
        let u = seg.finish().unwrap();
        assert!(u.duration_s() > 1.0);
        assert!(seg.finish().is_none());
    }

    #[test]
    fn positions_continue_across_utterances() {
        let s = signal(&[1.0, 0.5, 1.0, 0.5, 1.0]);
        let u = run(&s, 1024);
        assert_eq!(u.len(), 2);
        let second_start = u[1].start_sample as f64 / SR as f64;
        assert!((2.1..2.5).contains(&second_start), "{second_start}");
        assert_eq!(u[1].samples.len() % 1024, 0);
    }

    #[test]
    fn bad_configs_are_refused() {
        let bad = [
            SegmenterConfig {
                chunk_samples: 0,
                ..Default::default()
            },
            SegmenterConfig {
                pause_s: f64::NAN,
                ..Default::default()
            },
            SegmenterConfig {
                energy_threshold: -1.0,
                ..Default::default()
            },
            SegmenterConfig {
                non_speaking_s: 0.5,
                ..Default::default()
            },
            SegmenterConfig {
                max_utterance_s: 0.5,
                ..Default::default()
            },
            SegmenterConfig {
                candidate_after_s: Some(0.5),
                ..Default::default()
            },
        ];
        for c in bad {
            assert!(Segmenter::new(c.clone()).is_err(), "{c:?}");
        }
    }
}
