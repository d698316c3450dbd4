//! Microphone capture with cpal: the device's own rate and channel count, downmixed to mono and resampled to
//! 16 kHz with rubato.
//!
//! cpal's ALSA host reports a "default" input device even on a machine with no sound card; the absence only
//! shows when its configuration is asked for. Both failures become [`SourceError::NoInputDevice`], whose message
//! names the `wav:` replay source.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use cpal::traits::{DeviceTrait, HostTrait, StreamTrait};
use cpal::{FromSample, SampleFormat, SizedSample};

use super::{AudioSource, SourceError, STALL_LIMIT};
use crate::resample::StreamResampler;
use crate::wav::SAMPLE_RATE;

/// Device callbacks buffered between the audio thread and the reader (at 10 ms each, over a second).
const QUEUE_DEPTH: usize = 128;

/// A live capture stream delivering 16 kHz mono chunks.
pub struct MicSource {
    /// Kept alive: dropping it stops the capture.
    _stream: cpal::Stream,
    device: String,
    device_rate: u32,
    rx: Receiver<Vec<f32>>,
    error: Arc<Mutex<Option<String>>>,
    resampler: StreamResampler,
    ready: Vec<i16>,
    chunk: usize,
}

debug_fields!(MicSource: device, device_rate);

impl MicSource {
    /// Opens the default input device (`None`) or the one whose name or id is `name`, and starts capturing.
    pub fn open(name: Option<&str>, chunk_samples: usize) -> Result<Self, SourceError> {
        let host = cpal::default_host();
        let device = find_device(&host, name)?;
        let device_name = device.to_string();
        let config = device
            .default_input_config()
            .map_err(|e| SourceError::NoInputDevice {
                reason: format!("`{device_name}` has no usable input configuration: {e}"),
            })?;
        let device_rate = config.sample_rate();
        let channels = usize::from(config.channels()).max(1);
        let (tx, rx) = mpsc::sync_channel(QUEUE_DEPTH);
        let error = Arc::new(Mutex::new(None));
        let stream_config: cpal::StreamConfig = config.config();
        let stream = match config.sample_format() {
            SampleFormat::I16 => build::<i16>(&device, &stream_config, channels, tx, &error),
            SampleFormat::I32 => build::<i32>(&device, &stream_config, channels, tx, &error),
            SampleFormat::U16 => build::<u16>(&device, &stream_config, channels, tx, &error),
            SampleFormat::U8 => build::<u8>(&device, &stream_config, channels, tx, &error),
            SampleFormat::I8 => build::<i8>(&device, &stream_config, channels, tx, &error),
            SampleFormat::F32 => build::<f32>(&device, &stream_config, channels, tx, &error),
            SampleFormat::F64 => build::<f64>(&device, &stream_config, channels, tx, &error),
            other => {
                return Err(SourceError::Stream {
                    device: device_name,
                    reason: format!("sample format {other} is not supported"),
                })
            }
        }
        .map_err(|e| SourceError::Stream {
            device: device_name.clone(),
            reason: format!("cannot open the capture stream: {e}"),
        })?;
        stream.play().map_err(|e| SourceError::Stream {
            device: device_name.clone(),
            reason: format!("cannot start the capture stream: {e}"),
        })?;
        tracing::info!(
            device = %device_name,
            rate = device_rate,
            channels,
            "capturing; resampling to {SAMPLE_RATE} Hz mono"
        );
        Ok(Self {
            _stream: stream,
            device: device_name,
            device_rate,
            rx,
            error,
            resampler: StreamResampler::new(device_rate, SAMPLE_RATE)?,
            ready: Vec::with_capacity(chunk_samples * 2),
            chunk: chunk_samples,
        })
    }

    fn take_error(&self) -> Option<String> {
        match self.error.lock() {
            Ok(mut slot) => slot.take(),
            Err(poisoned) => poisoned.into_inner().take(),
        }
    }
}

impl AudioSource for MicSource {
    fn next_chunk(&mut self) -> Result<Option<Vec<i16>>, SourceError> {
        while self.ready.len() < self.chunk {
            if let Some(reason) = self.take_error() {
                return Err(SourceError::Stream {
                    device: self.device.clone(),
                    reason,
                });
            }
            match self.rx.recv_timeout(STALL_LIMIT) {
                Ok(buffer) => self.resampler.push(&buffer, &mut self.ready)?,
                Err(RecvTimeoutError::Timeout) => {
                    return Err(SourceError::Stream {
                        device: self.device.clone(),
                        reason: format!("no audio for {} s", STALL_LIMIT.as_secs()),
                    })
                }
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(SourceError::Stream {
                        device: self.device.clone(),
                        reason: self
                            .take_error()
                            .unwrap_or_else(|| "the capture stream stopped".to_owned()),
                    })
                }
            }
        }
        Ok(Some(self.ready.drain(..self.chunk).collect()))
    }

    fn describe(&self) -> String {
        if self.device_rate == SAMPLE_RATE {
            format!("mic:{}", self.device)
        } else {
            format!("mic:{} ({} Hz, resampled)", self.device, self.device_rate)
        }
    }
}

fn find_device(host: &cpal::Host, name: Option<&str>) -> Result<cpal::Device, SourceError> {
    let Some(name) = name else {
        return host
            .default_input_device()
            .ok_or_else(|| SourceError::NoInputDevice {
                reason: "the sound system reports no default input device".to_owned(),
            });
    };
    let devices: Vec<cpal::Device> = host
        .input_devices()
        .map_err(|e| SourceError::NoInputDevice {
            reason: format!("cannot list input devices: {e}"),
        })?
        .collect();
    let id_of = |d: &cpal::Device| d.id().map(|id| id.to_string()).unwrap_or_default();
    let mut available = Vec::new();
    for device in devices {
        if device.to_string() == name || id_of(&device) == name {
            return Ok(device);
        }
        available.push(device.to_string());
    }
    Err(SourceError::DeviceNotFound {
        name: name.to_owned(),
        available: if available.is_empty() {
            "none".to_owned()
        } else {
            available.join(", ")
        },
    })
}

fn build<T>(
    device: &cpal::Device,
    config: &cpal::StreamConfig,
    channels: usize,
    tx: SyncSender<Vec<f32>>,
    error: &Arc<Mutex<Option<String>>>,
) -> Result<cpal::Stream, cpal::Error>
where
    T: SizedSample + Send + 'static,
    f32: FromSample<T>,
{
    let error_slot = Arc::clone(error);
    let overflow_slot = Arc::clone(error);
    let mut dropped_warned = false;
    device.build_input_stream(
        *config,
        move |data: &[T], _: &cpal::InputCallbackInfo| {
            let mono: Vec<f32> = data
                .chunks(channels)
                .map(|frame| {
                    frame
                        .iter()
                        .map(|&s| <f32 as FromSample<T>>::from_sample_(s))
                        .sum::<f32>()
                        / frame.len() as f32
                })
                .collect();
            match tx.try_send(mono) {
                Ok(()) => {}
                // The reader fell behind; dropping audio is better than blocking the audio thread.
                Err(TrySendError::Full(_)) if !dropped_warned => {
                    dropped_warned = true;
                    tracing::warn!("capture queue full: audio is being dropped (reader too slow)");
                }
                Err(TrySendError::Full(_)) => {}
                Err(TrySendError::Disconnected(_)) => {
                    if let Ok(mut slot) = overflow_slot.lock() {
                        slot.get_or_insert_with(|| "reader gone".to_owned());
                    }
                }
            }
        },
        move |e: cpal::Error| {
            tracing::warn!("capture stream error: {e}");
            if let Ok(mut slot) = error_slot.lock() {
                slot.get_or_insert_with(|| e.to_string());
            }
        },
        Some(Duration::from_secs(2)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On a machine without a sound card the error must name the replay source. With a card, this opens the
    /// microphone for real and checks it delivers whole chunks.
    #[test]
    fn default_mic_works_or_names_the_wav_source() {
        match MicSource::open(None, 1024) {
            Ok(mut mic) => {
                let chunk = mic.next_chunk().unwrap().unwrap();
                assert_eq!(chunk.len(), 1024);
            }
            Err(e) => {
                let msg = e.to_string();
                assert!(msg.contains("wav:PATH"), "{msg}");
            }
        }
    }

    #[test]
    fn unknown_device_name_lists_what_exists() {
        let err = MicSource::open(Some("no-such-microphone-xyz"), 1024).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("no-such-microphone-xyz") || msg.contains("wav:PATH"),
            "{msg}"
        );
    }
}
