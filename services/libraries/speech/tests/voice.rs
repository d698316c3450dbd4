//! The robot's voice: espeak-ng synthesis, played on the default output or sent to the declared fallback.

use std::time::Duration;

use speech::voice::{Fallback, Output, Voice, VoiceConfig};

#[test]
fn speaks_or_falls_back_to_a_file_and_blocks_for_the_sound() {
    let dir = tempfile::tempdir().unwrap();
    let voice = Voice::new(VoiceConfig {
        fallback: Fallback::WriteTo(dir.path().join("voice")),
        ..VoiceConfig::default()
    });
    let report = voice.speak("This is a cup.").unwrap();
    assert!(report.duration > Duration::from_millis(500), "{report:?}");
    assert!(report.blocked >= report.duration, "{report:?}");
    match &report.output {
        Output::Device(name) => assert!(report.fallback_reason.is_none(), "{name}"),
        Output::File(path) => {
            assert!(report.fallback_reason.is_some());
            let reader = hound::WavReader::open(path).unwrap();
            let secs = f64::from(reader.duration()) / f64::from(reader.spec().sample_rate);
            assert!(
                (secs - report.duration.as_secs_f64()).abs() < 0.01,
                "{secs} vs {report:?}"
            );
        }
        Output::Discarded => panic!("configured to write a file: {report:?}"),
    }
}

#[test]
fn discard_fallback_can_skip_the_wait() {
    let voice = Voice::new(VoiceConfig {
        fallback: Fallback::Discard,
        pace_fallback: false,
        ..VoiceConfig::default()
    });
    let report = voice.speak("-I have no idea.").unwrap();
    if report.output == Output::Discarded {
        assert!(report.fallback_reason.is_some());
        assert!(report.blocked < report.duration, "{report:?}");
    }
}

#[test]
fn synthesis_is_16_bit_speech() {
    let voice = Voice::new(VoiceConfig::default());
    let (samples, rate) = voice.synthesize("What is this?").unwrap();
    assert_eq!(rate, 22_050);
    assert!(samples.len() > rate as usize / 2);
    assert!(samples.iter().any(|s| s.unsigned_abs() > 1000));
}

#[test]
fn on_start_marks_the_sound_and_the_return_its_end() {
    let voice = Voice::new(VoiceConfig {
        fallback: Fallback::Discard,
        ..VoiceConfig::default()
    });
    let mut calls = 0;
    let mut began = None;
    let report = voice
        .speak_with("What is this?", || {
            calls += 1;
            began = Some(std::time::Instant::now());
        })
        .unwrap();
    let ended = std::time::Instant::now();
    assert_eq!(calls, 1, "on_start is called exactly once");
    let heard = ended - began.unwrap();
    // From the first sample heard to the return is the sound's length (plus a scheduler's wake-up).
    assert!(heard >= report.duration, "{heard:?} < {report:?}");
    assert!(
        report.blocked >= report.lead_in + report.duration,
        "{report:?}"
    );
}
