//! Speech for whatisthis: everything between air and text, as libraries an agent can run in a thin loop.
//!
//! - [`wav`]: strict loading of 16 kHz 16-bit PCM wav files (and writing them);
//! - [`vad`]: the paper's listener segmentation (energy threshold 300 on int16 RMS, 0.3 s pause), streaming;
//! - [`source`]: where audio comes from, `mic[:NAME]` (cpal capture, resampled to 16 kHz),
//!   `wav:PATH[,PATH...]` (files replayed in real time with silence between them) or `media:PATH[,PATH...]`
//!   (the same for any audio or video file, decoded by ffmpeg — [`media`]), as one chunk stream;
//! - [`transcriber`]: Whisper (whisper-rs, ggml models, tiny.en by default) tuned for short commands;
//! - [`wer`]: word error rate of a transcript, numbers in words and digits alike;
//! - [`voice`]: the robot's voice, espeak-ng played on the default output device or a declared fallback.
//!
//! A listener agent is [`source::open`] then [`vad::Segmenter::push`] on each chunk, writing every utterance
//! it returns; a transcriber agent is [`transcriber::Transcriber::transcribe`] on each utterance it is given;
//! the controller holds the listener guard around [`voice::Voice::speak_with`] and sets `speaking` from its
//! start callback until it returns.
//!
//! This crate must never talk to the blackboard, spawn agents or keep global state beyond whisper.cpp's log
//! hook: it turns sound into utterances and text, and text into sound.

#![warn(missing_docs)]

/// `Debug` for a type holding handles without one of their own (a capture stream, whisper.cpp's state): its
/// name and the listed fields; `debug_fields!(MicSource: device, device_rate)` shows
/// `MicSource { device: "default", device_rate: 48000 }`. Defined before the modules so that each can use it.
macro_rules! debug_fields {
    ($type:ident: $($field:ident),+) => {
        impl std::fmt::Debug for $type {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.debug_struct(stringify!($type))
                    $(.field(stringify!($field), &self.$field))+
                    .finish()
            }
        }
    };
}

pub mod media;
pub mod resample;
pub mod source;
pub mod transcriber;
pub mod vad;
pub mod voice;
pub mod wav;
pub mod wer;
