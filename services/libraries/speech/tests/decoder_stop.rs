//! The decoder stops where the speech ends: a short command does not run on into a repetition, and a long
//! sentence is not cut (espeak-ng speech, the project's settings).

mod common;

use speech::wer::WordErrors;

#[test]
fn a_short_command_does_not_run_on() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = common::transcriber();
    for (name, text, voice) in common::COMMANDS {
        let wav = common::utterance(dir.path(), name, text, voice);
        let got = t
            .transcribe(&speech::wav::load(&wav).unwrap())
            .unwrap()
            .expect("speech must give text");
        assert_eq!(WordErrors::of(text, &got.text).errors, 0, "{name}: {got:?}");
        // A command is 4–7 tokens; a decoder that ran on would write up to whisper.cpp's 224, and one stopped
        // by the loop rule writes at most one more copy.
        assert!(got.tokens <= 16, "{name}: {} tokens: {got:?}", got.tokens);
    }
}

#[test]
fn a_long_sentence_is_not_cut() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = common::transcriber();
    let text = "He began a confused complaint against the wizard, who had vanished behind the curtain on the left, \
                and then we stopped for a long cup of coffee by the river.";
    let wav = common::utterance(dir.path(), "long", text, "en-us");
    let got = t
        .transcribe(&speech::wav::load(&wav).unwrap())
        .unwrap()
        .expect("speech must give text");
    let errors = WordErrors::of(text, &got.text);
    assert!(errors.rate() <= 0.1, "{errors}: {got:?}");
    let words = speech::wer::words(&got.text);
    assert_eq!(
        words[words.len().saturating_sub(3)..],
        ["by", "the", "river"],
        "{got:?}"
    );
}
