//! whisper.cpp's decoding parameters for one utterance, and the rule that ends a decoder caught in a loop.
//!
//! The loop rule runs inside whisper.cpp as a logits filter: before each token is chosen, it looks at the text
//! tokens decoded so far, and when they end in a repeated stretch ("What is this? What is this?",
//! "-y-y-y-y") it leaves end-of-text as the only choice. The decoder then stops where it started repeating
//! instead of running on to a token cap, and the copy it already wrote is removed from the text afterwards.

use std::ffi::{c_int, c_void};

use whisper_rs::whisper_rs_sys::{
    whisper_context, whisper_n_vocab, whisper_state, whisper_token_data, whisper_token_eot,
};
use whisper_rs::{FullParams, SamplingStrategy};

/// Tokens a loop must have repeated before the decoder is stopped: "five five" (1 token again) and "no, no"
/// (2) are speech, a three-token sentence said again or a syllable said three more times is a loop.
pub(super) const MIN_REPEATED_TOKENS: usize = 3;

/// How many tokens at the end of `tokens` repeat what came just before them: the most over every period `k`
/// whose back-to-back repetitions (after the first) cover at least [`MIN_REPEATED_TOKENS`] tokens; 0 when the
/// text does not end in a loop. Dropping them leaves the first period.
pub(super) fn repeated_tail(tokens: &[i32]) -> usize {
    (1..=tokens.len() / 2)
        .map(|k| {
            let mut repeated = 0;
            while repeated + 2 * k <= tokens.len() {
                let end = tokens.len() - repeated;
                if tokens[end - k..end] != tokens[end - 2 * k..end - k] {
                    break;
                }
                repeated += k;
            }
            repeated
        })
        .filter(|&r| r >= MIN_REPEATED_TOKENS)
        .max()
        .unwrap_or(0)
}

/// whisper.cpp's logits filter: end-of-text is the only choice once the text decoded so far ends in a loop.
///
/// # Safety
/// Called by whisper.cpp with its context, `n_tokens` valid token records and a logits array of the
/// vocabulary's size, as its `whisper_logits_filter_callback` contract says.
unsafe extern "C" fn end_loops(
    ctx: *mut whisper_context,
    _state: *mut whisper_state,
    tokens: *const whisper_token_data,
    n_tokens: c_int,
    logits: *mut f32,
    _user_data: *mut c_void,
) {
    let Ok(n) = usize::try_from(n_tokens) else {
        return;
    };
    if ctx.is_null() || tokens.is_null() || logits.is_null() || n < 2 {
        return;
    }
    // SAFETY: whisper.cpp passes `n_tokens` records and a logits array of `whisper_n_vocab` floats.
    let (tokens, eot, n_vocab) = unsafe {
        (
            std::slice::from_raw_parts(tokens, n),
            whisper_token_eot(ctx),
            whisper_n_vocab(ctx),
        )
    };
    // Timestamp and other special tokens have ids above end-of-text; a loop is in the text.
    let text: Vec<i32> = tokens.iter().map(|t| t.id).filter(|&id| id < eot).collect();
    if repeated_tail(&text) == 0 {
        return;
    }
    let (Ok(n_vocab), Ok(eot)) = (usize::try_from(n_vocab), usize::try_from(eot)) else {
        return;
    };
    // SAFETY: as above.
    let logits = unsafe { std::slice::from_raw_parts_mut(logits, n_vocab) };
    for (id, logit) in logits.iter_mut().enumerate() {
        if id != eot {
            *logit = f32::NEG_INFINITY;
        }
    }
}

/// How the decoder runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decoding {
    /// whisper.cpp's own defaults for everything (greedy, best of 5, temperature fallback, timestamps,
    /// segments), apart from language and threads: the reference the project's settings are measured against.
    /// The other fields are ignored.
    pub whisper_defaults: bool,
    /// Decode with timestamp tokens (whisper.cpp's default). Without them the decoder has no notion of where
    /// the audio ends, and on real speech drops or repeats ends of sentences.
    pub timestamps: bool,
    /// Re-decode at a higher temperature when the result looks like a loop or is improbable (whisper.cpp's
    /// default: up to five more passes).
    pub temperature_fallback: bool,
    /// End the decoder when its text repeats (see [`end_loops`]).
    pub stop_loops: bool,
    /// Cap the tokens at 6 per second of audio + 10 (the old guard against loops).
    pub token_cap: bool,
}

impl Default for Decoding {
    fn default() -> Self {
        Self {
            whisper_defaults: false,
            timestamps: true,
            temperature_fallback: false,
            stop_loops: true,
            token_cap: false,
        }
    }
}

/// Token budget for `audio_s` seconds: fast speech is about 4 tokens per second, punctuation included.
pub(super) fn max_tokens(audio_s: f64) -> i32 {
    ((audio_s * 6.0).ceil() as i32 + 10).min(224)
}

/// The parameters for one utterance of `audio_s` seconds with `audio_ctx` encoder positions.
pub(super) fn params<'a, 'b>(
    decoding: Decoding,
    beam_size: u32,
    threads: u32,
    language: &'a str,
    audio_ctx: i32,
    audio_s: f64,
) -> FullParams<'a, 'b> {
    let strategy = if decoding.whisper_defaults {
        // whisper_full_default_params(GREEDY) sets best_of 5; whisper-rs makes us say it.
        SamplingStrategy::Greedy { best_of: 5 }
    } else if beam_size > 1 {
        SamplingStrategy::BeamSearch {
            beam_size: beam_size as i32,
            patience: -1.0,
        }
    } else {
        SamplingStrategy::Greedy { best_of: 1 }
    };
    let mut params = FullParams::new(strategy);
    params.set_n_threads(threads as i32);
    params.set_language(Some(language));
    params.set_print_special(false);
    params.set_print_progress(false);
    params.set_print_realtime(false);
    params.set_print_timestamps(false);
    if decoding.whisper_defaults {
        return params;
    }
    params.set_translate(false);
    // Commands are unrelated sentences: nothing carried from the previous utterance.
    params.set_no_context(true);
    params.set_single_segment(true);
    params.set_no_timestamps(!decoding.timestamps);
    params.set_audio_ctx(audio_ctx);
    if decoding.token_cap {
        params.set_max_tokens(max_tokens(audio_s));
    }
    if !decoding.temperature_fallback {
        params.set_temperature(0.0);
        params.set_temperature_inc(0.0);
    }
    params.set_suppress_nst(true);
    if decoding.stop_loops {
        // SAFETY: `end_loops` follows whisper.cpp's logits-filter contract and uses no user data.
        unsafe {
            params.set_filter_logits_callback(Some(end_loops));
        }
    }
    params
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ends_in_loop(tokens: &[i32]) -> bool {
        repeated_tail(tokens) > 0
    }

    #[test]
    fn a_repeated_sentence_is_a_loop() {
        // "What is this?" as 4 tokens, twice: the second copy is the tail.
        assert_eq!(repeated_tail(&[1, 2, 3, 4, 1, 2, 3, 4]), 4);
        assert!(!ends_in_loop(&[1, 2, 3, 4, 1, 2, 3]));
        // "in 1813. 1813. 1813."
        assert_eq!(repeated_tail(&[7, 1, 2, 3, 1, 2, 3, 1, 2, 3]), 6);
        // "-y" said again and again.
        assert!(ends_in_loop(&[9, 5, 6, 5, 6, 5, 6]));
        assert!(!ends_in_loop(&[9, 5, 6, 5, 6]));
    }

    #[test]
    fn speech_that_repeats_a_word_is_not_a_loop() {
        // "five five", "no, no", "bye bye bye".
        assert!(!ends_in_loop(&[7, 7]));
        assert!(!ends_in_loop(&[3, 8, 3, 8]));
        assert!(!ends_in_loop(&[5, 5, 5]));
        assert_eq!(repeated_tail(&[5, 5, 5, 5]), 3);
        assert!(!ends_in_loop(&[1, 2, 3, 4, 5, 6]));
        assert!(!ends_in_loop(&[]));
        assert!(max_tokens(1.5) >= 15 && max_tokens(100.0) == 224);
    }
}
