//! Silero VAD in the segmenter: espeak-ng commands in white noise at SNR 10 dB are still cut one utterance each,
//! at their end; steady pink noise (sox's) at the level of speech holds no utterance open. Needs the ONNX Runtime
//! library and `models/silero_vad.onnx` of `scripts/fetch-models`.

mod common;

use std::path::Path;

use speech::vad::silero::{self, SileroConfig, SileroDetector, SileroError};
use speech::vad::{Segmenter, SegmenterConfig, Utterance};

const RATE: f64 = 16_000.0;

fn detector() -> SileroDetector {
    let path = silero::default_model();
    assert!(
        path.is_file(),
        "{} is missing: run scripts/fetch-models --only silero-vad",
        path.display()
    );
    SileroDetector::load(Some(&path), SileroConfig::default()).expect("Silero VAD loads")
}

fn segment(samples: &[i16]) -> Vec<Utterance> {
    let mut seg =
        Segmenter::with_detector(SegmenterConfig::default(), Box::new(detector())).unwrap();
    let mut out = Vec::new();
    for piece in samples.chunks(1024) {
        out.extend(seg.push(piece));
    }
    out.extend(seg.finish());
    out
}

fn read(path: &Path) -> Vec<i16> {
    speech::wav::load(path).expect("espeak-ng's wav reads")
}

fn rms(x: &[i16]) -> f64 {
    speech::vad::rms(x)
}

/// A small deterministic generator (xorshift), uniform in [-1, 1).
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }

    /// Approximately Gaussian (the sum of four uniforms), unit variance.
    fn gaussian(&mut self) -> f64 {
        (0..4).map(|_| self.uniform()).sum::<f64>() * (3.0f64 / 4.0).sqrt()
    }
}

/// `seconds` of sox's pink noise, scaled to unit RMS.
fn pink(dir: &Path, seconds: f64) -> Vec<f64> {
    let path = dir.join("pink.wav");
    let status = std::process::Command::new("sox")
        .args(["-n", "-r", "16000", "-c", "1", "-b", "16"])
        .arg(&path)
        .args(["synth", &seconds.to_string(), "pinknoise", "vol", "0.3"])
        .status()
        .expect("run sox (scripts/setup installs it)");
    assert!(status.success(), "sox pinknoise: {status}");
    let x = read(&path);
    let r = rms(&x).max(1.0);
    x.iter().map(|&s| f64::from(s) / r).collect()
}

fn mix(x: &[i16], noise: &[f64], sigma: f64) -> Vec<i16> {
    x.iter()
        .zip(noise)
        .map(|(&s, &n)| (f64::from(s) + sigma * n).round().clamp(-32768.0, 32767.0) as i16)
        .collect()
}

#[test]
fn commands_in_noise_at_snr_10_db_are_cut_at_their_end() {
    let dir = tempfile::tempdir().unwrap();
    let mut noise = Noise(0x5eed);
    for (name, text, voice) in common::COMMANDS {
        let clean = read(&common::utterance(dir.path(), name, text, voice));
        // 1 s of quiet before and 1.5 s after the padded command, so the pause rule has room to end it.
        let mut x = vec![0i16; 16_000];
        x.extend_from_slice(&clean);
        x.extend(std::iter::repeat_n(0i16, 24_000));
        let pad = (0.3 * RATE) as usize;
        let speech_rms = rms(&clean[pad..clean.len() - pad]);
        let white: Vec<f64> = (0..x.len()).map(|_| noise.gaussian()).collect();
        let noisy = mix(&x, &white, speech_rms / 10f64.powf(10.0 / 20.0));
        let cut = segment(&noisy);
        assert_eq!(cut.len(), 1, "{text:?}: {} utterances", cut.len());
        let u = &cut[0];
        assert!(!u.truncated, "{text:?} was held open to the cap");
        // Where the speech ends: the end of the last clean chunk the paper's energy rule calls speech.
        let loud = clean
            .chunks(1024)
            .rposition(|c| rms(c) > 300.0)
            .expect("espeak-ng said something");
        let speech_end = (16_000 + (loud + 1) * 1024) as f64 / RATE;
        let got = u.speech_end_sample as f64 / RATE;
        assert!(
            (speech_end - 0.4..speech_end + 0.3).contains(&got),
            "{text:?}: speech ends at {speech_end:.2} s, cut says {got:.2} s"
        );
    }
}

#[test]
fn steady_pink_noise_holds_nothing_open_and_a_command_in_it_is_cut_at_its_end() {
    let dir = tempfile::tempdir().unwrap();
    let (name, text, voice) = common::COMMANDS[0];
    let clean = read(&common::utterance(dir.path(), name, text, voice));
    let pad = (0.3 * RATE) as usize;
    let level = rms(&clean[pad..clean.len() - pad]);
    let seconds = 30.0;
    let pink = pink(dir.path(), seconds);
    let fan = mix(&vec![0i16; pink.len()], &pink, level);
    let cap = SegmenterConfig::default().max_utterance_s;
    let cut = segment(&fan);
    let longest = cut.iter().map(Utterance::duration_s).fold(0.0, f64::max);
    assert!(
        cut.iter().all(|u| !u.truncated) && longest < cap,
        "{} utterances in {seconds} s of pink noise, the longest {longest:.2} s (cap {cap} s)",
        cut.len()
    );
    assert!(
        cut.len() <= 1,
        "{} utterances in {seconds} s of pink noise alone",
        cut.len()
    );

    // The command said 5 s into the same noise is still cut at its end.
    let start = 5 * 16_000;
    let mut x = vec![0i16; pink.len()];
    x[start..start + clean.len()].copy_from_slice(&clean);
    let loud = clean
        .chunks(1024)
        .rposition(|c| rms(c) > 300.0)
        .expect("espeak-ng said something");
    let speech_end = (start + (loud + 1) * 1024) as f64 / RATE;
    let cut = segment(&mix(&x, &pink, level));
    assert!(cut.iter().all(|u| !u.truncated), "held open to the cap");
    let ends: Vec<f64> = cut
        .iter()
        .map(|u| u.speech_end_sample as f64 / RATE)
        .collect();
    assert!(
        ends.iter()
            .any(|&e| (speech_end - 0.4..speech_end + 0.3).contains(&e)),
        "speech ends at {speech_end:.2} s; utterances end at {ends:.2?}"
    );
}

#[test]
fn a_corrupt_model_is_a_load_error_naming_fetch_models() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(silero::MODEL_FILE);
    let real =
        std::fs::read(silero::default_model()).expect("run scripts/fetch-models --only silero-vad");
    std::fs::write(&path, &real[..real.len() / 2]).unwrap();
    let err = SileroDetector::load(Some(&path), SileroConfig::default()).unwrap_err();
    assert!(matches!(err, SileroError::ModelLoad { .. }), "{err:?}");
    assert!(err.to_string().contains("scripts/fetch-models"), "{err}");
}

#[test]
fn a_comma_does_not_split_a_command_wherever_the_chunks_fall() {
    let dir = tempfile::tempdir().unwrap();
    let (name, text, voice) = common::COMMANDS[2];
    let clean = read(&common::utterance(dir.path(), name, text, voice));
    // The stream's chunks and windows fall anywhere in a recording; try a window's worth of offsets.
    for offset in (0..1024).step_by(128) {
        let mut x = vec![0i16; 16_000 + offset];
        x.extend_from_slice(&clean);
        x.extend(std::iter::repeat_n(0i16, 24_000));
        let cut = segment(&x);
        assert_eq!(
            cut.len(),
            1,
            "{text:?} at offset {offset}: {} utterances",
            cut.len()
        );
    }
}
