//! `listener`: cuts the microphone (or replayed wav files) into utterances at silence and writes each one to
//! `audio` zero-copy, at priority 1.0 — so the controller's priority-2.0 guard keeps the robot from hearing itself.

mod echo;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use blackboard::{agent, AgentArgs, WriteOptions, WriteOutcome};
use clap::Parser;
use shared::{clock, keys, Audio, AudioHeader};
use speech::source::{self, SourceOptions, SourceSpec};
use speech::vad::{Segmenter, SegmenterConfig};

/// Microphone (or wav replay) → utterances → `audio`.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    common: AgentArgs,
    /// `mic`, `mic:NAME`, `wav:PATH[,PATH...]` (replayed in real time with silence between files), or
    /// `media:PATH[,PATH...]` (the same for the sound of any audio or video file, decoded by ffmpeg).
    #[arg(long, default_value = "mic")]
    source: String,
    /// RMS of an int16 chunk above which it counts as speech (the paper: 300).
    #[arg(long, default_value_t = 300.0)]
    energy: f64,
    /// Seconds of quiet that end an utterance (the paper: 0.3).
    #[arg(long, default_value_t = 0.3)]
    pause: f64,
    /// Replay: seconds of silence between files.
    #[arg(long, default_value_t = 1.0)]
    gap: f64,
    /// Replay: start again after the last file instead of exiting.
    #[arg(long = "loop")]
    repeat: bool,
    /// Also hear every wav file that appears in DIR (the robot's voice written there when it has no speaker),
    /// mixed into the input as a microphone next to a loudspeaker would.
    #[arg(long)]
    echo_dir: Option<PathBuf>,
    /// Write priority of utterances.
    #[arg(long, default_value_t = 1.0)]
    priority: f64,
    /// Seconds an utterance stays valid.
    #[arg(long, default_value_t = const { keys::declared_validity(keys::AUDIO) })]
    validity: f64,
}

fn main() -> ExitCode {
    agent::exit_with("listener", run(Args::parse()), |e| {
        tracing::error!("{e:#}");
        1
    })
}

fn run(args: Args) -> anyhow::Result<()> {
    let program = agent::start("listener", &args.common)?;
    let spec: SourceSpec = args.source.parse()?;
    let options = SourceOptions {
        gap_s: args.gap,
        ..SourceOptions::default()
    };
    let vad = SegmenterConfig {
        energy_threshold: args.energy,
        pause_s: args.pause,
        chunk_samples: options.chunk_samples,
        ..SegmenterConfig::default()
    };
    // Open the device before connecting, so a missing microphone is reported at once.
    let mut input = source::open(&spec, &options)?;
    let Some(space) = program.connect()? else {
        return Ok(());
    };
    let mut writer = space.payload_writer::<Audio>(keys::AUDIO)?;
    let mut echo = args.echo_dir.map(echo::Echo::new);
    let write_opts = WriteOptions {
        validity: Some(args.validity),
        priority: args.priority,
    };
    tracing::info!("listening to {}", input.describe());
    let mut segmenter = Segmenter::new(vad.clone())?;
    let rate = f64::from(speech::wav::SAMPLE_RATE);
    let mut position: u64 = 0;
    loop {
        if space.sleep(Duration::ZERO).is_err() {
            break;
        }
        let Some(mut chunk) = input.next_chunk()? else {
            if let Some(u) = segmenter.finish() {
                publish(&mut writer, &u, position, rate, write_opts)?;
            }
            if args.repeat {
                input = source::open(&spec, &options)?;
                segmenter = Segmenter::new(vad.clone())?;
                continue;
            }
            tracing::info!("replay finished");
            break;
        };
        if let Some(e) = echo.as_mut() {
            e.mix_into(&mut chunk);
        }
        position += chunk.len() as u64;
        for u in segmenter.push(&chunk) {
            publish(&mut writer, &u, position, rate, write_opts)?;
        }
    }
    Ok(())
}

/// Writes one utterance, stamped with when its speech started and ended on the monotonic clock.
fn publish(
    writer: &mut blackboard::PayloadWriter<'_, Audio>,
    u: &speech::vad::Utterance,
    position: u64,
    rate: f64,
    options: WriteOptions,
) -> anyhow::Result<()> {
    let now = clock::now_ns();
    let ago = |sample: u64| (position.saturating_sub(sample) as f64 / rate * 1e9) as u64;
    let header = AudioHeader::new(
        16_000,
        now.saturating_sub(ago(u.start_sample)),
        now.saturating_sub(ago(u.speech_end_sample)),
    );
    match writer.write_slice(header, &u.samples, options) {
        Ok(WriteOutcome::Accepted { .. }) => {
            tracing::info!(
                "utterance of {:.2} s written{}",
                u.duration_s(),
                if u.truncated {
                    " (cut at the maximum length)"
                } else {
                    ""
                }
            );
        }
        Ok(WriteOutcome::Refused { held_priority, .. }) => {
            tracing::info!(
                "utterance of {:.2} s not written: `audio` is held at priority {held_priority} (the robot is speaking)",
                u.duration_s()
            );
        }
        Err(e) => return Err(e).context("writing an utterance"),
    }
    Ok(())
}
