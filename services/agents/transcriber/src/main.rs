//! `transcriber`: turns each utterance in `audio` into `text` with Whisper (whisper.cpp through whisper-rs),
//! ignoring the controller's empty guard sound. It starts on the listener's candidate (`audio/candidate`) while
//! the pause is still being confirmed, and writes that transcript only when `audio` confirms it; a candidate that
//! speech overtook is never written (docs/ARCHITECTURE.md, "Answering sooner").

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use blackboard::{agent, AgentArgs, Flow, PayloadReader, Space, Waiter, Wake};
use clap::Parser;
use shared::{clock, keys, Audio};
use speech::transcriber::{Transcriber, TranscriberConfig, Transcript};

/// Threads beyond this gain little on tiny.en's small matrices.
const MAX_THREADS: usize = 4;

/// `audio` → Whisper → `text`.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    common: AgentArgs,
    /// ggml Whisper model (default: tiny.en in the project cache).
    #[arg(long, value_name = "FILE")]
    model: Option<std::path::PathBuf>,
    /// whisper.cpp threads, always this many. Default: one per core this process may run on (at most 4), but
    /// before each utterance only as many as other processes leave free (one beside a build).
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
    match args.threads {
        Some(t) => config.threads = t,
        None => {
            config.threads =
                std::thread::available_parallelism().map_or(1, |n| n.get().min(MAX_THREADS) as u32);
            config.free_cores_only = true;
        }
    }
    // Load the model before connecting, so a missing or corrupt model fails at once.
    let whisper = Transcriber::load(config).context("loading the Whisper model")?;
    let Some(space) = program.connect()? else {
        return Ok(());
    };
    let mut ear = Ear {
        space: &space,
        audio: space.payload_reader::<Audio>(keys::AUDIO)?,
        candidates: space.payload_reader::<Audio>(keys::AUDIO_CANDIDATE)?,
        whisper,
        validity: args.validity,
        done: (0, 0),
        done_candidate: (0, 0),
        confirmed: (0, 0),
        speculation: None,
    };
    let mut waiter = Waiter::new();
    waiter.add_trigger(ear.audio.trigger()?);
    waiter.add_trigger(ear.candidates.trigger()?);
    tracing::info!(
        "transcribing `audio` with {}",
        ear.whisper.config().model.display()
    );
    // An utterance written while the model was loading is still valid (2 s) and has fired no trigger for us.
    ear.step()?;
    let mut failure = None;
    waiter.run(|wake| {
        if !matches!(wake, Wake::Trigger(..)) {
            return Flow::Continue;
        }
        match ear.step() {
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

/// A candidate's transcript, kept until the utterance that confirms it arrives.
struct Speculation {
    /// (writer, candidate number) it was made from.
    of: (u64, u32),
    /// `None`: Whisper heard nothing in it.
    transcript: Option<Transcript>,
}

/// The transcriber's state between wake-ups.
struct Ear<'s> {
    space: &'s Space,
    audio: PayloadReader<'s, Audio>,
    candidates: PayloadReader<'s, Audio>,
    whisper: Transcriber,
    validity: f64,
    /// (origin, seq) of the last `audio` sample handled.
    done: (u64, u64),
    /// (origin, seq) of the last candidate sample handled.
    done_candidate: (u64, u64),
    /// (writer, candidate number) of the last utterance handled, so a candidate read after it is not redone.
    confirmed: (u64, u32),
    speculation: Option<Speculation>,
}

impl Ear<'_> {
    /// Handles what is new: the utterance first (it may be waiting for the candidate just transcribed), then a
    /// candidate, then the utterance again in case it came while Whisper ran on the candidate.
    fn step(&mut self) -> anyhow::Result<()> {
        self.utterance()?;
        if self.candidate()? {
            self.utterance()?;
        }
        Ok(())
    }

    /// Transcribes (or takes the confirmed candidate's transcript for) a new utterance in `audio`.
    fn utterance(&mut self) -> anyhow::Result<()> {
        let Some(view) = self.audio.latest()? else {
            return Ok(());
        };
        let header = *view.header();
        let tag = header.tag;
        if (tag.origin, tag.seq) == self.done {
            return Ok(());
        }
        self.done = (tag.origin, tag.seq);
        // The controller's guard is a one-sample "nope" sound: nothing to hear.
        if view.data().len() <= 1 {
            return Ok(());
        }
        let of = (tag.origin, header.candidate);
        self.confirmed = of;
        let speculation = self.speculation.take();
        let (result, how) = match speculation {
            Some(s) if header.candidate != 0 && s.of == of => (Ok(s.transcript), "its candidate"),
            _ => (self.whisper.transcribe(view.data()), "the utterance"),
        };
        match result {
            Ok(Some(t)) => self.write_text(&t, header.end_ns, how),
            Ok(None) => tracing::debug!("utterance too short or silent: not transcribed"),
            Err(e) => tracing::warn!("transcription failed: {e}"),
        }
        Ok(())
    }

    /// Transcribes a new candidate ahead of its confirmation; true when it did.
    fn candidate(&mut self) -> anyhow::Result<bool> {
        let Some(view) = self.candidates.latest()? else {
            return Ok(false);
        };
        let header = *view.header();
        let tag = header.tag;
        if (tag.origin, tag.seq) == self.done_candidate {
            return Ok(false);
        }
        self.done_candidate = (tag.origin, tag.seq);
        let of = (tag.origin, header.candidate);
        if view.data().len() <= 1
            || of == self.confirmed
            || guarded(self.space, view.entry().priority)
        {
            return Ok(false);
        }
        let transcript = match self.whisper.transcribe(view.data()) {
            Ok(t) => t,
            Err(e) => {
                // The utterance will be transcribed itself when it comes.
                tracing::debug!("transcribing candidate {} failed: {e}", header.candidate);
                return Ok(true);
            }
        };
        self.speculation = Some(Speculation { of, transcript });
        Ok(true)
    }

    fn write_text(&self, transcript: &Transcript, ended_ns: u64, how: &str) {
        let mut text = transcript.text.clone();
        let longest = const { keys::declared_max_len(keys::TEXT) };
        if text.len() > longest {
            let mut end = longest;
            while !text.is_char_boundary(end) {
                end -= 1;
            }
            text.truncate(end);
        }
        match self
            .space
            .with(Some(self.validity), 1.0)
            .write(keys::TEXT, text.as_str())
        {
            Ok(_) => {
                let latency = Duration::from_nanos(clock::now_ns().saturating_sub(ended_ns));
                tracing::info!(
                    "heard {:?} ({:.2} s of audio, whisper {} ms on {how} with {} thread(s), {} ms after the speech ended)",
                    text,
                    transcript.audio_s,
                    transcript.elapsed.as_millis(),
                    transcript.threads,
                    latency.as_millis()
                );
            }
            Err(e) => tracing::warn!("could not write `text`: {e}"),
        }
    }
}

/// Whether `audio` is held above `priority` (the controller's guard while the robot speaks): the utterance that
/// would confirm a candidate will be refused, so transcribing the candidate is wasted.
fn guarded(space: &Space, priority: f64) -> bool {
    space.entry(keys::AUDIO).is_some_and(|slot| {
        slot.header.is_valid(clock::now_ns()) && slot.header.priority > priority
    })
}
