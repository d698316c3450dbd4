//! `speech-bench`: the measuring side of `scripts/bench speech`. For each recording in a manifest it starts the
//! real `listener` replaying that one file in real time, watches `audio` and `text` on the blackboard, and prints
//! one JSON line: the transcripts, whether they match the expected sentence, and for each transcript the time
//! from the end of the speech (the audio header's `end_ns`, stamped by the listener) and from the utterance's
//! write to `audio` until `text` was written. The daemon and the transcriber must already run in the domain.
//!
//! Manifest: one `PATH<TAB>EXPECTED SENTENCE<TAB>LABEL` per line.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use blackboard::Space;
use clap::Parser;
use shared::{keys, Audio, Domain, Value};
use speech::transcriber::normalize;

/// Replays each recording of a manifest through `listener` and times `text`.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Isolation domain; default: $WHATISTHIS_DOMAIN or "default".
    #[arg(long)]
    domain: Option<String>,
    /// The listener binary.
    #[arg(long)]
    listener: PathBuf,
    /// The listener's voice-activity detector (its `--vad`: silero or energy).
    #[arg(long, default_value = "silero")]
    vad: String,
    /// Seconds of silence the listener replays after each file.
    #[arg(long, default_value_t = 0.6)]
    gap: f64,
    /// Seconds to wait for a transcript after the listener has finished.
    #[arg(long, default_value_t = 8.0)]
    wait: f64,
    /// The manifest file.
    manifest: PathBuf,
}

/// One accepted utterance in `audio`.
#[derive(Debug, Clone, Copy)]
struct Utterance {
    written_ns: u64,
    start_ns: u64,
    end_ns: u64,
}

fn main() {
    let args = Args::parse();
    blackboard::logging::init("speech-bench");
    if let Err(e) = run(args) {
        eprintln!("speech-bench: {e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let manifest = std::fs::read_to_string(&args.manifest)
        .with_context(|| format!("reading {}", args.manifest.display()))?;
    let domain = Domain::resolve(args.domain.as_deref())?;
    let space = Space::builder("speech-bench")
        .domain(domain.clone())
        .wait_for_daemon(Some(Duration::from_secs(10)))
        .open()?;
    let mut audio = space.payload_reader::<Audio>(keys::AUDIO)?;
    for line in manifest.lines().filter(|l| !l.trim().is_empty()) {
        let mut fields = line.split('\t');
        let (Some(path), Some(expected)) = (fields.next(), fields.next()) else {
            anyhow::bail!("manifest line without PATH<TAB>SENTENCE: {line:?}");
        };
        let label = fields.next().unwrap_or("");
        let mut text_seq = space.entry(keys::TEXT).map_or(0, |e| e.header.seq);
        let mut audio_seq = space.entry(keys::AUDIO).map_or(0, |e| e.header.seq);
        let mut utterances: Vec<Utterance> = Vec::new();
        let mut heard: Vec<(String, u64, Option<Utterance>)> = Vec::new();
        let mut child = Command::new(&args.listener)
            .args([
                "--source",
                &format!("wav:{path}"),
                "--vad",
                &args.vad,
                "--gap",
            ])
            .arg(args.gap.to_string())
            .env("WHATISTHIS_DOMAIN", domain.name())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .with_context(|| format!("starting {}", args.listener.display()))?;
        let mut finished: Option<Instant> = None;
        loop {
            if let Some(e) = space.entry(keys::AUDIO) {
                if e.header.seq != audio_seq {
                    audio_seq = e.header.seq;
                    if e.header.payload_len > 1 {
                        if let Some(view) = audio.latest()? {
                            let h = view.header();
                            utterances.push(Utterance {
                                written_ns: view.entry().written_ns,
                                start_ns: h.start_ns,
                                end_ns: h.end_ns,
                            });
                        }
                    }
                }
            }
            if let Some(e) = space.entry(keys::TEXT) {
                if e.header.seq != text_seq {
                    text_seq = e.header.seq;
                    if let Some(Value::Text(t)) = space.read(keys::TEXT)? {
                        // A transcript is of the newest utterance written before it.
                        let of = utterances
                            .iter()
                            .rev()
                            .find(|u| u.written_ns <= e.header.written_ns)
                            .copied();
                        heard.push((t, e.header.written_ns, of));
                    }
                }
            }
            if finished.is_none() {
                if let Some(status) = child.try_wait()? {
                    anyhow::ensure!(status.success(), "listener failed on {path}: {status}");
                    finished = Some(Instant::now());
                }
            }
            if let Some(t) = finished {
                let all_heard = !utterances.is_empty() && heard.len() >= utterances.len();
                if all_heard || t.elapsed() > Duration::from_secs_f64(args.wait) {
                    break;
                }
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let joined: Vec<&str> = heard.iter().map(|(t, _, _)| t.as_str()).collect();
        let joined = joined.join(" ");
        let correct = normalize(&joined) == normalize(expected);
        let timings: Vec<serde_json::Value> = heard
            .iter()
            .filter_map(|(_, written, of)| {
                of.map(|u| {
                    serde_json::json!({
                        "speech_s": u.end_ns.saturating_sub(u.start_ns) as f64 / 1e9,
                        "from_speech_end_ms": written.saturating_sub(u.end_ns) as f64 / 1e6,
                        "from_audio_write_ms": written.saturating_sub(u.written_ns) as f64 / 1e6,
                    })
                })
            })
            .collect();
        let line = serde_json::json!({
            "path": path,
            "label": label,
            "expected": expected,
            "heard": joined,
            "correct": correct,
            "utterances": utterances.len(),
            "timings": timings,
        });
        println!("{line}");
    }
    Ok(())
}
