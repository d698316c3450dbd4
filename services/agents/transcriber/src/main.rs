//! `transcriber`: turns each utterance in `audio` into `text` with Whisper (whisper.cpp through whisper-rs),
//! ignoring the controller's empty guard sound.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use blackboard::{agent, AgentArgs, Flow, Space, Waiter, Wake};
use clap::Parser;
use shared::{clock, keys, Audio};
use speech::transcriber::{Transcriber, TranscriberConfig};

/// `audio` → Whisper → `text`.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    common: AgentArgs,
    /// ggml Whisper model (default: tiny.en in the project cache).
    #[arg(long, value_name = "FILE")]
    model: Option<std::path::PathBuf>,
    /// whisper.cpp threads.
    #[arg(long)]
    threads: Option<u32>,
    /// Seconds a transcript stays valid.
    #[arg(long, default_value_t = const { keys::declared_validity(keys::TEXT) })]
    validity: f64,
}

fn main() -> ExitCode {
    agent::exit_with("transcriber", run(&Args::parse()), |e| {
        tracing::error!("{e:#}");
        1
    })
}

fn run(args: &Args) -> anyhow::Result<()> {
    let program = agent::start("transcriber", &args.common)?;
    let mut config = TranscriberConfig::default();
    if let Some(m) = &args.model {
        config.model = m.clone();
    }
    if let Some(t) = args.threads {
        config.threads = t;
    }
    // Load the model before connecting, so a missing or corrupt model fails at once.
    let mut whisper = Transcriber::load(config).context("loading the Whisper model")?;
    let Some(space) = program.connect()? else {
        return Ok(());
    };
    let mut audio = space.payload_reader::<Audio>(keys::AUDIO)?;
    let mut waiter = Waiter::new();
    waiter.add_trigger(audio.trigger()?);
    tracing::info!(
        "transcribing `audio` with {}",
        whisper.config().model.display()
    );
    let mut done_seq = (0u64, 0u64);
    // An utterance written while the model was loading is still valid (2 s) and has fired no trigger for us.
    step(
        &space,
        &mut audio,
        &mut whisper,
        &mut done_seq,
        args.validity,
    )?;
    let mut failure = None;
    waiter.run(|wake| {
        if !matches!(wake, Wake::Trigger(..)) {
            return Flow::Continue;
        }
        match step(
            &space,
            &mut audio,
            &mut whisper,
            &mut done_seq,
            args.validity,
        ) {
            Ok(()) => Flow::Continue,
            Err(e) => {
                failure = Some(e);
                Flow::Stop
            }
        }
    })?;
    match failure {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// Transcribes the current utterance if it is new and not the guard.
fn step(
    space: &Space,
    audio: &mut blackboard::PayloadReader<'_, Audio>,
    whisper: &mut Transcriber,
    done: &mut (u64, u64),
    validity: f64,
) -> anyhow::Result<()> {
    let Some(view) = audio.latest()? else {
        return Ok(());
    };
    let tag = view.header().tag;
    if (tag.origin, tag.seq) == *done {
        return Ok(());
    }
    *done = (tag.origin, tag.seq);
    // The controller's guard is a one-sample "nope" sound: nothing to hear.
    if view.data().len() <= 1 {
        return Ok(());
    }
    let ended_ns = view.header().end_ns;
    let result = whisper.transcribe(view.data());
    let transcript = match result {
        Ok(Some(t)) => t,
        Ok(None) => {
            tracing::debug!("utterance too short or silent: not transcribed");
            return Ok(());
        }
        Err(e) => {
            tracing::warn!("transcription failed: {e}");
            return Ok(());
        }
    };
    let mut text = transcript.text.clone();
    let longest = const { keys::declared_max_len(keys::TEXT) };
    if text.len() > longest {
        let mut end = longest;
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        text.truncate(end);
    }
    match space
        .with(Some(validity), 1.0)
        .write(keys::TEXT, text.as_str())
    {
        Ok(_) => {
            let latency = Duration::from_nanos(clock::now_ns().saturating_sub(ended_ns));
            tracing::info!(
                "heard {:?} ({:.2} s of audio, whisper {} ms, {} ms after the speech ended)",
                text,
                transcript.audio_s,
                transcript.elapsed.as_millis(),
                latency.as_millis()
            );
        }
        Err(e) => tracing::warn!("could not write `text`: {e}"),
    }
    Ok(())
}
