//! `listener`: cuts the microphone (or replayed wav files) into utterances at silence and writes each one to
//! `audio` zero-copy, at priority 1.0 — so the controller's priority-2.0 guard keeps the robot from hearing itself.
//! As soon as an utterance's pause begins it also offers the speech so far on `audio/candidate`, so the
//! transcriber can start while the pause is confirmed (docs/ARCHITECTURE.md, "Answering sooner").
//! Silence is what Silero VAD does not call speech (`--vad energy`: the paper's RMS rule instead), so noise at the
//! level of a voice neither cuts a command apart nor holds it open (docs/ARCHITECTURE.md, "Hearing in noise").

mod echo;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use blackboard::{agent, AgentArgs, WriteOptions, WriteOutcome};
use clap::Parser;
use shared::{clock, keys, Audio, AudioHeader};
use speech::source::{self, SourceOptions, SourceSpec};
use speech::vad::silero::{SileroConfig, SileroDetector};
use speech::vad::{
    DetectorKind, EnergyDetector, Event, Segmenter, SegmenterConfig, SpeechDetector, Utterance,
};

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
    /// What decides that a chunk is speech: `silero` (Silero VAD, models/silero_vad.onnx; holds in noise) or
    /// `energy` (the paper's rule: RMS above `--energy`).
    #[arg(long, default_value_t = DetectorKind::Silero)]
    vad: DetectorKind,
    /// With `--vad energy`: RMS of an int16 chunk above which it counts as speech (the paper: 300).
    #[arg(long, default_value_t = 300.0)]
    energy: f64,
    /// Seconds of quiet that end an utterance (the paper: 0.3).
    #[arg(long, default_value_t = 0.3)]
    pause: f64,
    /// Seconds of quiet after which the speech so far is offered on `audio/candidate` (whole chunks, at least
    /// one; at most `--pause`).
    #[arg(long, default_value_t = 0.064)]
    candidate_after: f64,
    /// Offer no candidates: the transcriber then starts only when the pause is confirmed.
    #[arg(long)]
    no_candidates: bool,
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
        candidate_after_s: (!args.no_candidates).then_some(args.candidate_after),
        ..SegmenterConfig::default()
    };
    // Load the detector and open the device before connecting, so a missing model or microphone is reported at
    // once.
    let mut detector = load_detector(args.vad, args.energy)?;
    let mut input = source::open(&spec, &options)?;
    let Some(space) = program.connect()? else {
        return Ok(());
    };
    let mut echo = args.echo_dir.map(echo::Echo::new);
    let mut out = Outlet {
        audio: space.payload_writer::<Audio>(keys::AUDIO)?,
        candidates: space.payload_writer::<Audio>(keys::AUDIO_CANDIDATE)?,
        options: WriteOptions {
            validity: Some(args.validity),
            priority: args.priority,
        },
    };
    tracing::info!("listening to {}", input.describe());
    let mut segmenter = Segmenter::with_detector(vad.clone(), detector)?;
    let rate = f64::from(speech::wav::SAMPLE_RATE);
    let mut position: u64 = 0;
    loop {
        if space.sleep(Duration::ZERO).is_err() {
            break;
        }
        let Some(mut chunk) = input.next_chunk()? else {
            if let Some(u) = segmenter.finish() {
                publish(&mut out, &u, stamp(&u, position, rate))?;
            }
            if args.repeat {
                input = source::open(&spec, &options)?;
                // A new replay is a new stream: Silero's state starts again.
                detector = load_detector(args.vad, args.energy)?;
                segmenter = Segmenter::with_detector(vad.clone(), detector)?;
                continue;
            }
            tracing::info!("replay finished");
            break;
        };
        if let Some(e) = echo.as_mut() {
            e.mix_into(&mut chunk);
        }
        position += chunk.len() as u64;
        for event in segmenter.push_events(&chunk) {
            match event {
                Event::Ended(u) => publish(&mut out, &u, stamp(&u, position, rate))?,
                Event::Candidate(u) => offer(&mut out, &u, stamp(&u, position, rate))?,
                Event::Resumed => tracing::debug!("speech resumed: the candidate is stale"),
                Event::Started => tracing::debug!("speech started"),
            }
        }
    }
    Ok(())
}

/// The detector `--vad` names.
fn load_detector(kind: DetectorKind, energy: f64) -> anyhow::Result<Box<dyn SpeechDetector>> {
    Ok(match kind {
        DetectorKind::Silero => Box::new(SileroDetector::load(None, SileroConfig::default())?),
        DetectorKind::Energy => Box::new(EnergyDetector { threshold: energy }),
    })
}

/// Where utterances go: `audio`, and `audio/candidate` ahead of their confirmation.
struct Outlet<'s> {
    audio: blackboard::PayloadWriter<'s, Audio>,
    candidates: blackboard::PayloadWriter<'s, Audio>,
    /// The utterances' validity and priority.
    options: WriteOptions,
}

/// The header of `u`: when its speech started and ended on the monotonic clock, and its candidate.
fn stamp(u: &Utterance, position: u64, rate: f64) -> AudioHeader {
    let now = clock::now_ns();
    let ago = |sample: u64| (position.saturating_sub(sample) as f64 / rate * 1e9) as u64;
    AudioHeader::new(
        16_000,
        now.saturating_sub(ago(u.start_sample)),
        now.saturating_sub(ago(u.speech_end_sample)),
    )
    .with_candidate(u.candidate)
}

/// Offers a candidate: the key's own validity, the utterances' priority. It is only ever a head start, so a
/// refusal is no error (the utterance that confirms it goes to `audio` and meets the guard there).
fn offer(out: &mut Outlet<'_>, u: &Utterance, header: AudioHeader) -> anyhow::Result<()> {
    let options = WriteOptions {
        validity: keys::validity(keys::AUDIO_CANDIDATE),
        ..out.options
    };
    let outcome = out
        .candidates
        .write_slice(header, &u.samples, options)
        .context("writing a candidate")?;
    tracing::debug!(
        "candidate {} of {:.2} s: {}",
        u.candidate,
        u.duration_s(),
        if outcome.accepted() {
            "offered"
        } else {
            "refused"
        }
    );
    Ok(())
}

/// Writes one utterance.
fn publish(out: &mut Outlet<'_>, u: &Utterance, header: AudioHeader) -> anyhow::Result<()> {
    match out.audio.write_slice(header, &u.samples, out.options) {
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
