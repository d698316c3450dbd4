//! Whisper on synthesized commands: file by file, and through the listener's path (replay source + segmenter),
//! from wav files and from the sound track of videos.

mod common;

use speech::source::{self, SourceOptions, SourceSpec};
use speech::transcriber::normalize;
use speech::vad::{Segmenter, SegmenterConfig};

#[test]
fn commands_are_transcribed() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = common::transcriber();
    for (name, text, voice) in common::COMMANDS {
        let wav = common::utterance(dir.path(), name, text, voice);
        let samples = speech::wav::load(&wav).unwrap();
        let got = t
            .transcribe(&samples)
            .unwrap()
            .expect("speech must give text");
        assert_eq!(normalize(&got.text), normalize(text), "{name}: {got:?}");
        assert!(got.audio_ctx < 1500);
        eprintln!("{name}: {got:?}");
    }
}

#[test]
fn replayed_commands_are_segmented_and_transcribed() {
    let dir = tempfile::tempdir().unwrap();
    let paths: Vec<_> = common::COMMANDS
        .iter()
        .map(|(name, text, voice)| common::utterance(dir.path(), name, text, voice))
        .collect();
    let options = SourceOptions {
        paced: false,
        ..SourceOptions::default()
    };
    let mut src = source::open(&SourceSpec::Wav(paths), &options).unwrap();
    segments_into_the_commands(src.as_mut(), "file");
}

#[test]
fn the_sound_of_a_video_is_segmented_and_transcribed() {
    // What a phone records: each command spoken over a picture, as H.264 + AAC in mp4 at 48 kHz stereo.
    let dir = tempfile::tempdir().unwrap();
    let mut videos = Vec::new();
    for (name, text, voice) in common::COMMANDS {
        let wav = common::utterance(dir.path(), name, text, voice);
        let video = dir.path().join(format!("{name}.mp4"));
        let status = std::process::Command::new("ffmpeg")
            .args(["-nostdin", "-loglevel", "error", "-f", "lavfi", "-i"])
            .arg("color=c=gray:s=160x120:r=10")
            .arg("-i")
            .arg(&wav)
            .args(["-shortest", "-c:v", "libx264", "-pix_fmt", "yuv420p"])
            .args(["-c:a", "aac", "-ar", "48000", "-ac", "2", "-y"])
            .arg(&video)
            .status()
            .expect("ffmpeg runs (scripts/setup installs it)");
        assert!(status.success(), "ffmpeg made no {name}.mp4");
        videos.push(video);
    }
    let options = SourceOptions {
        paced: false,
        ..SourceOptions::default()
    };
    let mut src = source::open(&SourceSpec::Media(videos), &options).unwrap();
    assert!(src.describe().starts_with("media:"), "{}", src.describe());
    segments_into_the_commands(src.as_mut(), "video");
}

/// Segments the whole of `src` and checks it gives the spoken commands, one utterance per `each`, in order.
fn segments_into_the_commands(src: &mut dyn source::AudioSource, each: &str) {
    let mut seg = Segmenter::new(SegmenterConfig::default()).unwrap();
    let mut utterances = Vec::new();
    while let Some(chunk) = src.next_chunk().unwrap() {
        utterances.extend(seg.push(&chunk));
    }
    assert_eq!(utterances.len(), 3, "one utterance per {each}");
    let mut t = common::transcriber();
    for (u, (name, text, _)) in utterances.iter().zip(common::COMMANDS) {
        let got = t
            .transcribe(&u.samples)
            .unwrap()
            .expect("speech must give text");
        assert_eq!(normalize(&got.text), normalize(text), "{name}: {got:?}");
    }
}

#[test]
fn silence_and_tiny_audio_give_no_text() {
    let mut t = common::transcriber();
    assert!(t.transcribe(&[]).unwrap().is_none());
    assert!(t.transcribe(&[0i16; 800]).unwrap().is_none());
    // Two seconds of near-silence: Whisper would hear "you" in it.
    let hiss: Vec<i16> = (0..32_000).map(|i| ((i * 7919) % 61) as i16 - 30).collect();
    let silent = t.transcribe(&hiss).unwrap();
    assert!(silent.is_none(), "{silent:?}");
}
