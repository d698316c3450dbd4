//! Sample-rate conversion with rubato (FFT resampling with an anti-aliasing filter), for devices and for the
//! voice, whose rates are not ours to choose.

use rubato::{FftFixedIn, Resampler};

/// Input frames per resampler call: 10 ms at 48 kHz; small enough to keep capture latency low.
const CHUNK_IN: usize = 480;

/// Why a resampler could not be made or run.
#[derive(Debug, thiserror::Error)]
pub enum ResampleError {
    /// rubato refused the rates.
    #[error("cannot resample {from} Hz to {to} Hz: {reason}")]
    Construction {
        /// Input rate.
        from: u32,
        /// Output rate.
        to: u32,
        /// rubato's reason.
        reason: String,
    },
    /// rubato failed while processing.
    #[error("resampling failed: {0}")]
    Process(String),
}

/// Converts a mono f32 stream (range −1..1) at any rate into a mono int16 stream at another rate, in pieces of
/// any length. At equal rates it only converts the sample type.
pub struct StreamResampler {
    inner: Option<FftFixedIn<f32>>,
    input: Vec<f32>,
    output: Vec<Vec<f32>>,
    /// Output frames still owed to the filter's delay; dropped so output and input line up.
    delay_left: usize,
}

impl std::fmt::Debug for StreamResampler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StreamResampler")
            .field("resampling", &self.inner.is_some())
            .field("buffered", &self.input.len())
            .finish()
    }
}

impl StreamResampler {
    /// A converter from `from` Hz to `to` Hz.
    pub fn new(from: u32, to: u32) -> Result<Self, ResampleError> {
        if from == to {
            return Ok(Self {
                inner: None,
                input: Vec::new(),
                output: Vec::new(),
                delay_left: 0,
            });
        }
        let inner =
            FftFixedIn::<f32>::new(from as usize, to as usize, CHUNK_IN, 1, 1).map_err(|e| {
                ResampleError::Construction {
                    from,
                    to,
                    reason: e.to_string(),
                }
            })?;
        let output = inner.output_buffer_allocate(true);
        let delay_left = inner.output_delay();
        Ok(Self {
            inner: Some(inner),
            input: Vec::with_capacity(CHUNK_IN * 2),
            output,
            delay_left,
        })
    }

    /// Feeds samples and appends every output sample that is ready to `out`.
    pub fn push(&mut self, samples: &[f32], out: &mut Vec<i16>) -> Result<(), ResampleError> {
        let Some(inner) = self.inner.as_mut() else {
            out.extend(samples.iter().map(|&s| to_i16(s)));
            return Ok(());
        };
        self.input.extend_from_slice(samples);
        let mut consumed = 0;
        while self.input.len() - consumed >= inner.input_frames_next() {
            let need = inner.input_frames_next();
            let (used, produced) = inner
                .process_into_buffer(
                    &[&self.input[consumed..consumed + need]],
                    &mut self.output,
                    None,
                )
                .map_err(|e| ResampleError::Process(e.to_string()))?;
            consumed += used;
            let skip = self.delay_left.min(produced);
            self.delay_left -= skip;
            out.extend(self.output[0][skip..produced].iter().map(|&s| to_i16(s)));
        }
        self.input.drain(..consumed);
        Ok(())
    }

    /// Flushes what the filter still holds (pads with silence), for the end of a finite buffer.
    pub fn finish(&mut self, out: &mut Vec<i16>) -> Result<(), ResampleError> {
        let Some(inner) = self.inner.as_mut() else {
            return Ok(());
        };
        let pending = std::mem::take(&mut self.input);
        // rubato treats an empty channel as missing input, so an empty remainder is passed as `None`.
        let wave_in = [&pending[..]];
        let wave_in = (!pending.is_empty()).then_some(&wave_in[..]);
        let (_, produced) = inner
            .process_partial_into_buffer(wave_in, &mut self.output, None)
            .map_err(|e| ResampleError::Process(e.to_string()))?;
        let skip = self.delay_left.min(produced);
        self.delay_left -= skip;
        out.extend(self.output[0][skip..produced].iter().map(|&s| to_i16(s)));
        Ok(())
    }
}

/// Resamples a whole int16 buffer from `from` Hz to `to` Hz, keeping its duration.
pub fn resample_i16(samples: &[i16], from: u32, to: u32) -> Result<Vec<i16>, ResampleError> {
    if from == to {
        return Ok(samples.to_vec());
    }
    let mut r = StreamResampler::new(from, to)?;
    let expected = (samples.len() as u64 * u64::from(to) / u64::from(from)) as usize;
    let input: Vec<f32> = samples.iter().map(|&s| to_f32(s)).collect();
    let mut out = Vec::with_capacity(expected + CHUNK_IN);
    r.push(&input, &mut out)?;
    // Flush until the filter delay has been paid and every input sample has come out.
    while out.len() < expected {
        let before = out.len();
        r.finish(&mut out)?;
        if out.len() == before && r.delay_left == 0 {
            break;
        }
    }
    out.truncate(expected);
    Ok(out)
}

/// int16 → f32 in −1..1.
pub fn to_f32(s: i16) -> f32 {
    f32::from(s) / 32768.0
}

/// f32 in −1..1 → int16, clipping.
pub fn to_i16(s: f32) -> i16 {
    (s * 32768.0).round().clamp(-32768.0, 32767.0) as i16
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(rate: u32, freq: f64, seconds: f64) -> Vec<f32> {
        (0..(f64::from(rate) * seconds) as usize)
            .map(|i| {
                (0.5 * (i as f64 * 2.0 * std::f64::consts::PI * freq / f64::from(rate)).sin())
                    as f32
            })
            .collect()
    }

    /// Zero crossings per second ≈ 2 × frequency.
    fn frequency(samples: &[i16], rate: u32) -> f64 {
        let crossings = samples
            .windows(2)
            .filter(|w| (w[0] < 0) != (w[1] < 0))
            .count();
        crossings as f64 / 2.0 / (samples.len() as f64 / f64::from(rate))
    }

    #[test]
    fn stream_48k_to_16k_keeps_pitch_and_length() {
        let input = sine(48_000, 440.0, 2.0);
        let mut r = StreamResampler::new(48_000, 16_000).unwrap();
        let mut out = Vec::new();
        for piece in input.chunks(777) {
            r.push(piece, &mut out).unwrap();
        }
        // All but the last partial block are out.
        assert!(out.len() > 31_000 && out.len() <= 32_000, "{}", out.len());
        let f = frequency(&out[1000..], 16_000);
        assert!((f - 440.0).abs() < 5.0, "{f}");
        let peak = out[1000..].iter().map(|s| s.unsigned_abs()).max().unwrap();
        assert!((15_000..17_500).contains(&peak), "{peak}");
    }

    #[test]
    fn whole_buffer_resample_22050_to_48000() {
        let input: Vec<i16> = sine(22_050, 300.0, 1.0)
            .iter()
            .map(|&s| to_i16(s))
            .collect();
        let out = resample_i16(&input, 22_050, 48_000).unwrap();
        assert_eq!(out.len(), 48_000);
        let f = frequency(&out, 48_000);
        assert!((f - 300.0).abs() < 5.0, "{f}");
    }

    #[test]
    fn equal_rates_only_convert() {
        let mut r = StreamResampler::new(16_000, 16_000).unwrap();
        let mut out = Vec::new();
        r.push(&[0.0, 0.5, -1.0, 2.0], &mut out).unwrap();
        assert_eq!(out, vec![0, 16384, -32768, 32767]);
    }

    #[test]
    fn zero_rate_is_an_error() {
        assert!(StreamResampler::new(0, 16_000).is_err());
    }
}
