//! The robot's voice: espeak-ng synthesis played on the default output device.
//!
//! [`Voice::speak`] returns only when the sound has finished playing (the device's own output latency
//! included), so a caller can hold the listener guard around the call. [`Voice::speak_with`] also calls back at
//! the moment the sound starts to be heard (after synthesis and the device's latency), so a caller that sets
//! `speaking = true` in the callback and `false` on return has it true exactly while the sound plays. Without a usable output device the sound goes to the configured [`Fallback`] instead — written to a wav
//! file in a directory, or discarded — with a log line saying which, and the call still blocks for the sound's
//! duration (configurable), so the rest of the system behaves the same with or without speakers.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use cpal::traits::{DeviceTrait, HostTrait, StreamTrait};
use cpal::{FromSample, SampleFormat, SizedSample};

use crate::resample;
use crate::wav;

/// What to do with the sound when there is no output device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Fallback {
    /// Write each utterance to `DIR/voice-<unix ms>-<n>.wav`.
    WriteTo(PathBuf),
    /// Drop it.
    Discard,
}

/// Settings of the voice.
#[derive(Debug, Clone, PartialEq)]
pub struct VoiceConfig {
    /// The espeak-ng program.
    pub espeak: PathBuf,
    /// espeak-ng voice (`-v`).
    pub voice: String,
    /// Words per minute (`-s`).
    pub rate_wpm: u32,
    /// Output device name or id; `None` for the default output.
    pub device: Option<String>,
    /// Where the sound goes without an output device.
    pub fallback: Fallback,
    /// With the fallback, still block for the sound's duration (as if it had played).
    pub pace_fallback: bool,
}

impl Default for VoiceConfig {
    fn default() -> Self {
        Self {
            espeak: PathBuf::from("espeak-ng"),
            voice: "en-us".to_owned(),
            rate_wpm: 150,
            device: None,
            fallback: Fallback::Discard,
            pace_fallback: true,
        }
    }
}

/// Where a sentence went.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Output {
    /// Played on this output device.
    Device(String),
    /// No device: written to this file.
    File(PathBuf),
    /// No device: dropped.
    Discarded,
}

/// What [`Voice::speak`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeechReport {
    /// Length of the synthesized sound.
    pub duration: Duration,
    /// Wall time the call blocked for.
    pub blocked: Duration,
    /// Time from the call until the sound started (synthesis, opening the device and its latency).
    pub lead_in: Duration,
    /// Where the sound went.
    pub output: Output,
    /// Why the device was not used, when it was not.
    pub fallback_reason: Option<String>,
}

/// Why the voice could not speak.
#[derive(Debug, thiserror::Error)]
pub enum VoiceError {
    /// Nothing to say.
    #[error("nothing to say: the text is empty")]
    EmptyText,
    /// espeak-ng could not be started.
    #[error("cannot run `{program}`: {reason}; install espeak-ng (scripts/setup does) or set the voice's espeak path")]
    EspeakMissing {
        /// The program.
        program: PathBuf,
        /// The operating system's reason.
        reason: String,
    },
    /// espeak-ng ran but failed.
    #[error("espeak-ng failed ({status}): {stderr}")]
    EspeakFailed {
        /// Its exit status.
        status: String,
        /// Its error output.
        stderr: String,
    },
    /// espeak-ng's output was not the expected wav.
    #[error("espeak-ng produced unusable audio: {0}")]
    BadAudio(#[from] wav::WavError),
    /// The fallback file could not be written.
    #[error("cannot write the voice's fallback file in {dir}: {reason}")]
    FallbackWrite {
        /// The directory.
        dir: PathBuf,
        /// The reason.
        reason: String,
    },
    /// Resampling for the device failed.
    #[error(transparent)]
    Resample(#[from] resample::ResampleError),
}

/// Sentences whose sound is kept once synthesized: the robot's fixed replies and "This is a …" for the names
/// it answers with most recently, a few MB at most.
const KEPT_SOUNDS: usize = 64;

/// Synthesized sounds by their text, oldest use first; espeak-ng gives the same sound for the same text and
/// settings, and synthesizing a reply took ≈ 20 ms of every answer.
#[derive(Debug, Default)]
struct Sounds {
    kept: Vec<(String, Arc<Vec<i16>>, u32)>,
}

impl Sounds {
    fn get(&mut self, text: &str) -> Option<(Arc<Vec<i16>>, u32)> {
        let i = self.kept.iter().position(|(t, _, _)| t == text)?;
        let entry = self.kept.remove(i);
        let found = (Arc::clone(&entry.1), entry.2);
        self.kept.push(entry);
        Some(found)
    }

    fn put(&mut self, text: &str, samples: Arc<Vec<i16>>, rate: u32) {
        self.kept.retain(|(t, _, _)| t != text);
        if self.kept.len() >= KEPT_SOUNDS {
            self.kept.remove(0);
        }
        self.kept.push((text.to_owned(), samples, rate));
    }
}

/// The robot's voice.
#[derive(Debug)]
pub struct Voice {
    config: VoiceConfig,
    written: AtomicU64,
    sounds: Mutex<Sounds>,
}

impl Voice {
    /// A voice with these settings; nothing is opened until it speaks.
    pub fn new(config: VoiceConfig) -> Self {
        Self {
            config,
            written: AtomicU64::new(0),
            sounds: Mutex::new(Sounds::default()),
        }
    }

    /// The settings in use.
    pub fn config(&self) -> &VoiceConfig {
        &self.config
    }

    /// Synthesizes `text` now and keeps its sound, so that saying it later starts without espeak-ng's delay.
    pub fn prepare(&self, text: &str) -> Result<(), VoiceError> {
        self.sound(text).map(|_| ())
    }

    /// The sound of `text`: kept from an earlier synthesis, or synthesized and kept.
    pub fn sound(&self, text: &str) -> Result<(Arc<Vec<i16>>, u32), VoiceError> {
        if let Some(found) = self.sounds().get(text) {
            return Ok(found);
        }
        let (samples, rate) = self.synthesize(text)?;
        let samples = Arc::new(samples);
        self.sounds().put(text, Arc::clone(&samples), rate);
        Ok((samples, rate))
    }

    fn sounds(&self) -> std::sync::MutexGuard<'_, Sounds> {
        // A panic while the lock was held left a list that is still well formed.
        self.sounds
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Synthesizes `text` with espeak-ng: mono int16 samples and their rate (22050 Hz for espeak-ng voices).
    pub fn synthesize(&self, text: &str) -> Result<(Vec<i16>, u32), VoiceError> {
        if text.trim().is_empty() {
            return Err(VoiceError::EmptyText);
        }
        let program = &self.config.espeak;
        // The text goes through stdin so that a sentence starting with '-' is never taken for an option.
        let mut child = Command::new(program)
            .args([
                "-v",
                &self.config.voice,
                "-s",
                &self.config.rate_wpm.to_string(),
                "--stdout",
            ])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| VoiceError::EspeakMissing {
                program: program.clone(),
                reason: e.to_string(),
            })?;
        if let Some(mut stdin) = child.stdin.take() {
            // A write error shows up as espeak-ng's failure below.
            let _ = stdin.write_all(text.as_bytes());
        }
        let out = child
            .wait_with_output()
            .map_err(|e| VoiceError::EspeakMissing {
                program: program.clone(),
                reason: e.to_string(),
            })?;
        if !out.status.success() {
            return Err(VoiceError::EspeakFailed {
                status: out.status.to_string(),
                stderr: String::from_utf8_lossy(&out.stderr).trim().to_owned(),
            });
        }
        Ok(wav::decode_stream(
            &out.stdout[..],
            Path::new("espeak-ng output"),
        )?)
    }

    /// Says `text`: synthesizes it, plays it and returns when the sound has ended (see the module documentation).
    pub fn speak(&self, text: &str) -> Result<SpeechReport, VoiceError> {
        self.speak_with(text, || {})
    }

    /// As [`Voice::speak`], calling `on_start` once when the sound starts to be heard: when the device plays
    /// its first sample, or, with the fallback, as soon as the sound is synthesized (the paced wait then lasts
    /// the sound's duration from there). Not called when synthesis fails.
    pub fn speak_with(
        &self,
        text: &str,
        on_start: impl FnOnce(),
    ) -> Result<SpeechReport, VoiceError> {
        let started = Instant::now();
        let (samples, rate) = self.sound(text)?;
        let duration = Duration::from_secs_f64(samples.len() as f64 / f64::from(rate));
        let mut on_start = Some(on_start);
        let mut sound_started = None;
        let mut begin = || {
            if let Some(f) = on_start.take() {
                sound_started = Some(Instant::now());
                f();
            }
        };
        let played = play(&samples, rate, self.config.device.as_deref(), &mut begin);
        match played {
            Ok(device) => {
                begin();
                Ok(SpeechReport {
                    duration,
                    blocked: started.elapsed(),
                    lead_in: sound_started.map_or(Duration::ZERO, |t| t - started),
                    output: Output::Device(device),
                    fallback_reason: None,
                })
            }
            Err(reason) => {
                let output = self.fall_back(&samples, rate, &reason)?;
                // A device that failed after it started playing has already called `on_start`.
                begin();
                let from = sound_started.unwrap_or(started);
                if self.config.pace_fallback {
                    let spent = from.elapsed();
                    if duration > spent {
                        std::thread::sleep(duration - spent);
                    }
                }
                Ok(SpeechReport {
                    duration,
                    blocked: started.elapsed(),
                    lead_in: from - started,
                    output,
                    fallback_reason: Some(reason),
                })
            }
        }
    }

    fn fall_back(&self, samples: &[i16], rate: u32, reason: &str) -> Result<Output, VoiceError> {
        match &self.config.fallback {
            Fallback::Discard => {
                tracing::info!("no sound output ({reason}): speech discarded");
                Ok(Output::Discarded)
            }
            Fallback::WriteTo(dir) => {
                let fail = |reason: String| VoiceError::FallbackWrite {
                    dir: dir.clone(),
                    reason,
                };
                std::fs::create_dir_all(dir).map_err(|e| fail(e.to_string()))?;
                let ms = SystemTime::now()
                    .duration_since(UNIX_EPOCH)
                    .map(|d| d.as_millis())
                    .unwrap_or(0);
                let n = self.written.fetch_add(1, Ordering::Relaxed);
                let path = dir.join(format!("voice-{ms}-{n}.wav"));
                wav::write(&path, samples, rate).map_err(|e| fail(e.to_string()))?;
                tracing::info!(
                    "no sound output ({reason}): speech written to {}",
                    path.display()
                );
                Ok(Output::File(path))
            }
        }
    }
}

/// When the sound is heard, as the device callback learns it.
#[derive(Debug, Default, Clone, Copy)]
struct Progress {
    /// When the first sample will be heard (set by the first callback).
    first_heard: Option<Instant>,
    /// When the last sample will be heard (set by the callback that hands it to the device).
    last_heard: Option<Instant>,
}

/// Playback progress shared with the device callback.
struct Playback {
    progress: Mutex<Progress>,
    wake: Condvar,
}

/// Plays mono samples on the output device, calls `on_start` when the first sample is heard and blocks until
/// the last one has been heard; `Err` says why not.
fn play(
    samples: &[i16],
    rate: u32,
    name: Option<&str>,
    on_start: &mut dyn FnMut(),
) -> Result<String, String> {
    let host = cpal::default_host();
    let device = match name {
        None => host
            .default_output_device()
            .ok_or_else(|| "no default output device".to_owned())?,
        Some(name) => host
            .output_devices()
            .map_err(|e| format!("cannot list output devices: {e}"))?
            .find(|d| {
                d.to_string() == name || d.id().map(|id| id.to_string() == name).unwrap_or(false)
            })
            .ok_or_else(|| format!("no output device named `{name}`"))?,
    };
    let device_name = device.to_string();
    let config = device
        .default_output_config()
        .map_err(|e| format!("output device `{device_name}` unusable: {e}"))?;
    let out_rate = config.sample_rate();
    let resampled = resample::resample_i16(samples, rate, out_rate).map_err(|e| e.to_string())?;
    let mono: Vec<f32> = resampled.iter().map(|&s| resample::to_f32(s)).collect();
    let sound_len = Duration::from_secs_f64(mono.len() as f64 / f64::from(out_rate));
    let playback = Arc::new(Playback {
        progress: Mutex::new(Progress::default()),
        wake: Condvar::new(),
    });
    let stream_config = config.config();
    let stream = match config.sample_format() {
        SampleFormat::F32 => build::<f32>(&device, &stream_config, mono, &playback),
        SampleFormat::I16 => build::<i16>(&device, &stream_config, mono, &playback),
        SampleFormat::I32 => build::<i32>(&device, &stream_config, mono, &playback),
        SampleFormat::U16 => build::<u16>(&device, &stream_config, mono, &playback),
        SampleFormat::U8 => build::<u8>(&device, &stream_config, mono, &playback),
        SampleFormat::F64 => build::<f64>(&device, &stream_config, mono, &playback),
        other => return Err(format!("output sample format {other} not supported")),
    }
    .map_err(|e| format!("cannot open output stream on `{device_name}`: {e}"))?;
    stream
        .play()
        .map_err(|e| format!("cannot start output stream on `{device_name}`: {e}"))?;
    // A stalled device must not hang the caller forever.
    let deadline = Instant::now() + sound_len + Duration::from_secs(2);
    let first = wait_for(&playback, deadline, &device_name, |p| p.first_heard)?;
    sleep_until(first);
    on_start();
    // The last samples are in the device's buffer; they are heard at `last`.
    let last = wait_for(&playback, deadline, &device_name, |p| p.last_heard)?;
    sleep_until(last);
    drop(stream);
    Ok(device_name)
}

/// Waits until the callback has set what `field` picks, or fails at `deadline`.
fn wait_for(
    playback: &Playback,
    deadline: Instant,
    device_name: &str,
    field: impl Fn(&Progress) -> Option<Instant>,
) -> Result<Instant, String> {
    let mut progress = playback.progress.lock().map_err(poisoned)?;
    loop {
        if let Some(t) = field(&progress) {
            return Ok(t);
        }
        let now = Instant::now();
        if now >= deadline {
            return Err(format!(
                "output device `{device_name}` stopped consuming audio"
            ));
        }
        progress = playback
            .wake
            .wait_timeout(progress, deadline - now)
            .map_err(poisoned)?
            .0;
    }
}

fn poisoned<T>(_: T) -> String {
    "playback state poisoned".to_owned()
}

fn sleep_until(t: Instant) {
    let now = Instant::now();
    if t > now {
        std::thread::sleep(t - now);
    }
}

fn build<T>(
    device: &cpal::Device,
    config: &cpal::StreamConfig,
    mono: Vec<f32>,
    playback: &Arc<Playback>,
) -> Result<cpal::Stream, cpal::Error>
where
    T: SizedSample + FromSample<f32> + Send + 'static,
{
    let shared = Arc::clone(playback);
    let channels = usize::from(config.channels).max(1);
    let rate = f64::from(config.sample_rate.max(1));
    let mut position = 0usize;
    device.build_output_stream(
        *config,
        move |out: &mut [T], info: &cpal::OutputCallbackInfo| {
            let buffer_start = position;
            for frame in out.chunks_mut(channels) {
                let value = mono.get(position).copied().unwrap_or(0.0);
                position += 1;
                for s in frame.iter_mut() {
                    *s = T::from_sample_(value);
                }
            }
            let ts = info.timestamp();
            // The device plays this buffer's first frame at `heard`.
            let heard = Instant::now() + ts.playback.duration_since(ts.callback);
            let first = buffer_start == 0;
            let last = position >= mono.len();
            if first || last {
                if let Ok(mut p) = shared.progress.lock() {
                    if first && p.first_heard.is_none() {
                        p.first_heard = Some(heard);
                    }
                    if last && p.last_heard.is_none() {
                        // The sound's last frame is `mono.len() - buffer_start` frames into this buffer.
                        let into_buffer = mono.len().saturating_sub(buffer_start) as f64 / rate;
                        p.last_heard = Some(heard + Duration::from_secs_f64(into_buffer));
                    }
                    shared.wake.notify_all();
                }
            }
        },
        |e: cpal::Error| tracing::warn!("output stream error: {e}"),
        Some(Duration::from_secs(2)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kept_sounds_are_found_and_the_least_recently_used_goes_first() {
        let mut sounds = Sounds::default();
        for i in 0..KEPT_SOUNDS {
            sounds.put(&format!("s{i}"), Arc::new(vec![i as i16]), 22050);
        }
        // Using the oldest makes it the newest; the next put then drops "s1".
        assert_eq!(sounds.get("s0").map(|(v, r)| (v[0], r)), Some((0, 22050)));
        sounds.put("new", Arc::new(vec![7]), 16000);
        assert!(sounds.get("s1").is_none());
        assert!(sounds.get("s0").is_some());
        assert_eq!(sounds.get("new").map(|(v, r)| (v[0], r)), Some((7, 16000)));
        assert_eq!(sounds.kept.len(), KEPT_SOUNDS);
        // Putting a text again replaces it.
        sounds.put("new", Arc::new(vec![8]), 16000);
        assert_eq!(sounds.get("new").map(|(v, _)| v[0]), Some(8));
        assert_eq!(sounds.kept.len(), KEPT_SOUNDS);
    }

    #[test]
    fn empty_text_is_refused() {
        let v = Voice::new(VoiceConfig::default());
        assert!(matches!(v.speak("  "), Err(VoiceError::EmptyText)));
    }

    #[test]
    fn missing_espeak_is_a_clear_error() {
        let v = Voice::new(VoiceConfig {
            espeak: "/nonexistent/espeak-ng".into(),
            ..Default::default()
        });
        let err = v.speak("hello").unwrap_err();
        assert!(err.to_string().contains("install espeak-ng"), "{err}");
    }
}
