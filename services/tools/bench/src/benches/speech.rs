//! Speech: command accuracy of listener → transcriber over synthesized variants (espeak-ng voices × rates 120–170 ×
//! the three scenario commands × noise levels) and the latency from the end of an utterance to `text` on the
//! blackboard, through the real processes (blackboardd, listener replaying each file in real time through
//! `speech-bench`, transcriber), for each voice-activity detector and whisper.cpp thread count given; the table
//! marks the thread count with the lower p50. The `pink` level is a steady fan-like noise at the level of speech
//! around a command and outlasting the listener's cap: the table says, per detector, the longest utterance it
//! held against the cap and how many commands were still cut at their end. With `--data DIR` (real recordings
//! and their `clips.tsv`) it adds their word error rate beside whisper.cpp's defaults (`speech_real`);
//! `--real-only` measures just that.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use rand::{Rng, SeedableRng};
use serde::Deserialize;

use super::system::{self, System};
use crate::record::{Figure, Run};

/// The commands said, as in the scenarios.
const SENTENCES: [&str; 3] = ["This is a cup.", "What is this?", "No, this is a bottle."];

/// The benchmark's title.
const TITLE: &str = "Speech accuracy and latency";

/// Seconds of silence around each recording.
const PAD_S: f64 = 0.3;

/// The recordings' sample rate (the listener's).
const RATE: u32 = 16_000;

/// `--snr pink`: seconds of steady pink noise before the command and after it (longer than the listener's
/// 10 s cap, so a detector the noise fools shows it).
const PINK_LEAD_S: f64 = 1.0;
const PINK_TAIL_S: f64 = 11.0;

/// The listener's cap on an utterance (`SegmenterConfig::default().max_utterance_s`).
const CAP_S: f64 = 10.0;

/// A command is cut at its end when its utterance's speech (lead-in included) lasts at most this much longer
/// than the command itself.
const CUT_SLACK_S: f64 = 0.6;

/// The goal: ≤ 300 ms p50 from the utterance's write to `audio` to `text`, for a 1.2–1.8 s command.
const GOAL_MS: f64 = 300.0;

/// The `--threads` value that starts the transcriber with its own default.
const AUTO_THREADS: &str = "auto";

/// The synthesized recordings: which voices, rates and noise levels.
#[derive(clap::Args, Debug)]
struct Recordings {
    /// espeak-ng voices.
    #[arg(long, default_value = "en-us en-gb en-gb-x-rp en-us-nyc")]
    voices: String,
    /// Speaking rates, words per minute.
    #[arg(long, default_value = "120 145 170")]
    rates: String,
    /// Signal-to-noise ratios in dB of the white noise mixed in; `clean` adds none (the reference row); `pink`
    /// is steady pink noise at the level of speech (0 dB) from 1 s before the command to 11 s after it, on every
    /// third clean recording (each voice and rate once).
    #[arg(long = "snr", default_value = "clean 20 10 pink")]
    snrs: String,
}

impl Recordings {
    /// The noise levels, checked.
    fn levels(&self) -> anyhow::Result<Vec<&str>> {
        let snrs: Vec<&str> = self.snrs.split_whitespace().collect();
        for s in &snrs {
            anyhow::ensure!(
                *s == "clean" || *s == "pink" || s.parse::<f64>().is_ok_and(f64::is_finite),
                "--snr takes `clean`, `pink` or a number of dB, not {s:?}"
            );
        }
        Ok(snrs)
    }
}

/// Speech accuracy and latency through listener and transcriber.
#[derive(Parser, Debug)]
#[command(name = "bench speech")]
struct Options {
    /// whisper.cpp thread counts to compare; `auto` is the agent's default (a thread per core other processes
    /// leave free).
    #[arg(long, default_value = "1 auto")]
    threads: String,
    #[command(flatten)]
    recordings: Recordings,
    /// The listener's voice-activity detectors to compare (`silero`, `energy`).
    #[arg(long = "vad", default_value = "silero energy")]
    vads: String,
    /// A folder of real recordings with clips.tsv: adds their word error rate, beside whisper.cpp's defaults
    /// (see `speech_real`).
    #[arg(long, value_name = "DIR")]
    data: Option<PathBuf>,
    /// Measure only the real recordings of `--data`.
    #[arg(long, requires = "data")]
    real_only: bool,
}

/// `bench speech-sets`: the benchmark's recordings as speech sets, one folder per noise level, for scoring
/// decoder settings offline (`scripts/transcribe --data DIR/snr-10-db …`).
#[derive(Parser, Debug)]
#[command(name = "bench speech-sets")]
struct SetsOptions {
    #[command(flatten)]
    recordings: Recordings,
    /// Where to write the folders (created; files already there are overwritten).
    dir: PathBuf,
}

/// One recording to replay.
struct Variant {
    path: PathBuf,
    sentence: &'static str,
    label: String,
    /// Seconds of the command itself (the recording without its padding).
    speech_s: f64,
}

/// What `speech-bench` prints for one recording.
#[derive(Deserialize)]
struct Heard {
    label: String,
    expected: String,
    heard: String,
    correct: bool,
    /// Utterances the listener wrote for the recording.
    utterances: usize,
    timings: Vec<Timing>,
}

/// One transcript's timing.
#[derive(Deserialize)]
struct Timing {
    speech_s: f64,
    from_speech_end_ms: f64,
    from_audio_write_ms: f64,
}

/// The results with one detector and thread count.
struct Row {
    vad: String,
    threads: String,
    results: Vec<Heard>,
}

/// The `pink` level of one row: the longest utterance, and the commands cut at their end (of all).
struct Steady {
    longest_s: f64,
    cut: usize,
    all: usize,
}

impl Row {
    fn correct(&self) -> usize {
        self.results.iter().filter(|r| r.correct).count()
    }

    /// The timings, all or only of 1.2–1.8 s commands, as `pick` of each.
    fn times(&self, commands_only: bool, pick: fn(&Timing) -> f64) -> Vec<f64> {
        self.results
            .iter()
            .flat_map(|r| &r.timings)
            .filter(|t| !commands_only || (1.2..=1.8).contains(&t.speech_s))
            .map(pick)
            .collect()
    }

    /// The `pink` variants' figures (`None` without any); `command_s` gives each label's command length.
    fn steady(&self, command_s: &dyn Fn(&str) -> Option<f64>) -> Option<Steady> {
        let pink: Vec<&Heard> = self
            .results
            .iter()
            .filter(|r| r.label.ends_with(PINK_LEVEL))
            .collect();
        if pink.is_empty() {
            return None;
        }
        let longest_s = pink
            .iter()
            .flat_map(|r| &r.timings)
            .map(|t| t.speech_s)
            .fold(0.0, f64::max);
        // Cut at its end: one utterance whose speech is the command's, not the noise after it (whether Whisper
        // then heard it right is the accuracy column's).
        let cut = pink
            .iter()
            .filter(|r| {
                r.utterances == 1
                    && command_s(&r.label).is_some_and(|c| {
                        r.timings
                            .first()
                            .is_some_and(|t| t.speech_s <= c + CUT_SLACK_S)
                    })
            })
            .count();
        Some(Steady {
            longest_s,
            cut,
            all: pink.len(),
        })
    }

    /// Correct of all per noise level, in the order the levels were first met.
    fn by_snr(&self) -> Vec<(String, usize, usize)> {
        let mut levels: Vec<(String, usize, usize)> = Vec::new();
        for r in &self.results {
            let level = level_of(&r.label).to_owned();
            let i = match levels.iter().position(|(l, _, _)| *l == level) {
                Some(i) => i,
                None => {
                    levels.push((level, 0, 0));
                    levels.len() - 1
                }
            };
            levels[i].1 += usize::from(r.correct);
            levels[i].2 += 1;
        }
        levels
    }
}

fn speech_end(t: &Timing) -> f64 {
    t.from_speech_end_ms
}

fn audio_write(t: &Timing) -> f64 {
    t.from_audio_write_ms
}

/// Runs the benchmark.
pub fn run(args: &[String]) -> anyhow::Result<Run> {
    let opts = Options::try_parse_from(super::argv("bench speech", args))?;
    if opts.real_only {
        let mut run = Run::begin("speech", TITLE, crate::repo::command_line("speech", args));
        super::speech_real::append(&mut run, opts.data.as_deref())?;
        return Ok(run);
    }
    let threads: Vec<&str> = opts.threads.split_whitespace().collect();
    anyhow::ensure!(!threads.is_empty(), "--threads names no thread count");
    for t in &threads {
        anyhow::ensure!(
            *t == AUTO_THREADS || t.parse::<u32>().is_ok_and(|n| n > 0),
            "--threads takes thread counts or `{AUTO_THREADS}`, not {t:?}"
        );
    }
    let snrs = opts.recordings.levels()?;
    let vads: Vec<&str> = opts.vads.split_whitespace().collect();
    anyhow::ensure!(!vads.is_empty(), "--vad names no detector");
    for v in &vads {
        anyhow::ensure!(
            ["silero", "energy"].contains(v),
            "--vad takes silero or energy, not {v:?}"
        );
    }
    let model = shared::paths::models_dir().join("ggml-tiny.en.bin");
    anyhow::ensure!(
        model.is_file(),
        "Whisper model {} is missing: run scripts/fetch-models",
        model.display()
    );
    system::build_release(&["blackboardd", "listener", "transcriber", "speech-bench"])?;
    let work = tempfile::tempdir().context("cannot make a folder for the recordings")?;
    eprintln!("[bench] synthesizing variants…");
    let clean = synthesize(&opts.recordings, work.path())?;
    let variants = add_noise(&clean, &snrs)?;
    eprintln!("[bench] {} variants", variants.len());
    let manifest = work.path().join("manifest.tsv");
    let lines: String = variants
        .iter()
        .map(|v| format!("{}\t{}\t{}\n", v.path.display(), v.sentence, v.label))
        .collect();
    std::fs::write(&manifest, lines)
        .with_context(|| format!("cannot write {}", manifest.display()))?;
    let rows = measure(&vads, &threads, &manifest, variants.len(), work.path())?;
    let lengths: std::collections::HashMap<String, f64> = variants
        .iter()
        .map(|v| (v.label.clone(), v.speech_s))
        .collect();
    let mut run = summarise(args, &rows, variants.len(), &|label| {
        lengths.get(label).copied()
    })?;
    super::speech_real::append(&mut run, opts.data.as_deref())?;
    Ok(run)
}

/// Writes the benchmark's recordings (the same voices, rates and seeded noise) as speech sets: a folder per
/// noise level (`clean`, `snr-20-db`, `pink-noise`, …) holding its wav files and a `clips.tsv` of file, duration
/// and the sentence said, the layout `scripts/transcribe --data` and `bench speech --data` score.
pub fn write_sets(args: &[String]) -> anyhow::Result<()> {
    let opts = SetsOptions::try_parse_from(super::argv("bench speech-sets", args))?;
    let snrs = opts.recordings.levels()?;
    let work = tempfile::tempdir().context("cannot make a folder for the recordings")?;
    eprintln!("[bench] synthesizing variants…");
    let clean = synthesize(&opts.recordings, work.path())?;
    let variants = add_noise(&clean, &snrs)?;
    let mut sets: Vec<(PathBuf, String)> = Vec::new();
    for v in &variants {
        let level = level_of(&v.label);
        let folder = opts.dir.join(set_folder(level));
        let i = match sets.iter().position(|(f, _)| *f == folder) {
            Some(i) => i,
            None => {
                std::fs::create_dir_all(&folder)
                    .with_context(|| format!("cannot make {}", folder.display()))?;
                sets.push((folder.clone(), "file\tduration_s\ttext\n".to_owned()));
                sets.len() - 1
            }
        };
        let name = v
            .path
            .file_name()
            .context("a recording without a file name")?;
        std::fs::copy(&v.path, folder.join(name))
            .with_context(|| format!("cannot write {}", folder.join(name).display()))?;
        let seconds = hound::WavReader::open(&v.path)
            .map(|r| f64::from(r.duration()) / f64::from(RATE))
            .with_context(|| format!("cannot read {}", v.path.display()))?;
        sets[i].1 += &format!("{}\t{seconds:.2}\t{}\n", name.to_string_lossy(), v.sentence);
    }
    for (folder, tsv) in &sets {
        let path = folder.join("clips.tsv");
        std::fs::write(&path, tsv).with_context(|| format!("cannot write {}", path.display()))?;
        println!("{}", folder.display());
    }
    Ok(())
}

/// The noise level a variant's label ends with ("en-gb 120 wpm, SNR 10 dB" → "SNR 10 dB").
fn level_of(label: &str) -> &str {
    label.rsplit(", ").next().unwrap_or(label)
}

/// A noise level's label as a folder name: "SNR 10 dB" → `snr-10-db`, "pink noise" → `pink-noise`.
fn set_folder(level: &str) -> String {
    level
        .split(|c: char| !c.is_ascii_alphanumeric() && c != '.' && c != '-')
        .filter(|w| !w.is_empty())
        .map(str::to_ascii_lowercase)
        .collect::<Vec<_>>()
        .join("-")
}

/// Fails naming the package when `program` cannot be run.
fn need(program: &str) -> anyhow::Result<()> {
    match Command::new(program).arg("--version").output() {
        Ok(_) => Ok(()),
        Err(_) => anyhow::bail!("{program} is missing (scripts/setup installs it)"),
    }
}

/// Runs `command`, failing with what it printed.
fn run_tool(command: &mut Command) -> anyhow::Result<()> {
    let out = command
        .output()
        .with_context(|| format!("cannot run {command:?}"))?;
    anyhow::ensure!(
        out.status.success(),
        "{command:?} failed ({}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr).trim()
    );
    Ok(())
}

/// The clean recordings: espeak-ng with 50 ms between words (a command said clearly; without the gaps tiny.en
/// hears "This is my cup."), converted to 16 kHz mono 16-bit and padded with 0.3 s of silence on each side.
fn synthesize(opts: &Recordings, dir: &Path) -> anyhow::Result<Vec<Variant>> {
    need("espeak-ng")?;
    need("sox")?;
    let mut clean = Vec::new();
    for voice in opts.voices.split_whitespace() {
        for rate in opts.rates.split_whitespace() {
            for (i, sentence) in SENTENCES.iter().enumerate() {
                let raw = dir.join(format!("{voice}-{rate}-{i}.raw.wav"));
                let wav = dir.join(format!("{voice}-{rate}-{i}.wav"));
                run_tool(
                    Command::new("espeak-ng")
                        .args(["-v", voice, "-s", rate, "-g", "5", "-w"])
                        .arg(&raw)
                        .arg(sentence),
                )?;
                let pad = PAD_S.to_string();
                run_tool(
                    Command::new("sox")
                        .arg(&raw)
                        .args(["-r", &RATE.to_string(), "-c", "1", "-b", "16"])
                        .arg(&wav)
                        .args(["pad", &pad, &pad]),
                )?;
                clean.push(Variant {
                    path: wav,
                    sentence,
                    label: format!("{voice} {rate} wpm"),
                    speech_s: 0.0,
                });
            }
        }
    }
    Ok(clean)
}

/// The label suffix of the `pink` level.
const PINK_LEVEL: &str = "pink noise";

/// Every clean recording at every noise level: white noise over the whole file at each signal-to-noise ratio,
/// relative to the RMS of the speech (the file without its padding); `clean` is the recording itself; `pink` is
/// the command inside steady pink noise of the speech's RMS, on every third recording.
fn add_noise(clean: &[Variant], snrs: &[&str]) -> anyhow::Result<Vec<Variant>> {
    // One seeded generator for the whole set, so a run's noise is the same every time.
    let mut rng = rand::rngs::StdRng::seed_from_u64(4);
    let pad = (PAD_S * f64::from(RATE)) as usize;
    let mut out = Vec::new();
    for (i, v) in clean.iter().enumerate() {
        let mut reader = hound::WavReader::open(&v.path)
            .with_context(|| format!("cannot read {}", v.path.display()))?;
        let spec = reader.spec();
        let x: Vec<i16> = reader
            .samples::<i16>()
            .collect::<Result<_, _>>()
            .with_context(|| format!("cannot read the samples of {}", v.path.display()))?;
        let speech = if x.len() > 2 * pad {
            &x[pad..x.len() - pad]
        } else {
            &x[..]
        };
        let rms = (speech.iter().map(|&s| f64::from(s).powi(2)).sum::<f64>()
            / speech.len().max(1) as f64)
            .sqrt();
        let speech_s = speech.len() as f64 / f64::from(RATE);
        for snr in snrs {
            let (level, path, noisy) = match *snr {
                "clean" => {
                    out.push(Variant {
                        path: v.path.clone(),
                        sentence: v.sentence,
                        label: format!("{}, clean", v.label),
                        speech_s,
                    });
                    continue;
                }
                // Each voice and rate once, the sentences in turn (the recordings come three sentences at a time).
                "pink" if i % 3 != (i / 3) % 3 => continue,
                "pink" => {
                    let lead = (PINK_LEAD_S * f64::from(RATE)) as usize;
                    let tail = (PINK_TAIL_S * f64::from(RATE)) as usize;
                    let mut long = vec![0i16; lead];
                    long.extend_from_slice(&x);
                    long.resize(long.len() + tail, 0);
                    let noise = pink(&mut rng, long.len());
                    (
                        PINK_LEVEL.to_owned(),
                        v.path.with_extension("pink.wav"),
                        mix(&long, &noise, rms),
                    )
                }
                db => {
                    let db: f64 = db.parse().with_context(|| format!("--snr {db}"))?;
                    let white: Vec<f64> = (0..x.len()).map(|_| gaussian(&mut rng)).collect();
                    (
                        format!("SNR {db} dB"),
                        v.path.with_extension(format!("snr{db}.wav")),
                        mix(&x, &white, rms / 10f64.powf(db / 20.0)),
                    )
                }
            };
            let mut writer = hound::WavWriter::create(&path, spec)
                .with_context(|| format!("cannot write {}", path.display()))?;
            for y in noisy {
                writer.write_sample(y)?;
            }
            writer
                .finalize()
                .with_context(|| format!("cannot write {}", path.display()))?;
            out.push(Variant {
                path,
                sentence: v.sentence,
                label: format!("{}, {level}", v.label),
                speech_s,
            });
        }
    }
    Ok(out)
}

/// `x` plus `sigma` times `noise`, rounded and clipped to int16.
fn mix(x: &[i16], noise: &[f64], sigma: f64) -> Vec<i16> {
    x.iter()
        .zip(noise)
        .map(|(&s, &n)| (f64::from(s) + sigma * n).round().clamp(-32768.0, 32767.0) as i16)
        .collect()
}

/// `n` samples of pink (1/f) noise of unit RMS: Paul Kellet's refined filter over white noise, like a fan's hum
/// and rush at once.
fn pink(rng: &mut impl Rng, n: usize) -> Vec<f64> {
    let mut b = [0.0f64; 7];
    let mut out: Vec<f64> = (0..n)
        .map(|_| {
            let w = gaussian(rng);
            b[0] = 0.99886 * b[0] + w * 0.0555179;
            b[1] = 0.99332 * b[1] + w * 0.0750759;
            b[2] = 0.96900 * b[2] + w * 0.1538520;
            b[3] = 0.86650 * b[3] + w * 0.3104856;
            b[4] = 0.55000 * b[4] + w * 0.5329522;
            b[5] = -0.7616 * b[5] - w * 0.0168980;
            let y = b.iter().sum::<f64>() + w * 0.5362;
            b[6] = w * 0.115926;
            y
        })
        .collect();
    let rms = (out.iter().map(|v| v * v).sum::<f64>() / n.max(1) as f64).sqrt();
    out.iter_mut()
        .for_each(|v| *v /= rms.max(f64::MIN_POSITIVE));
    out
}

/// A standard normal sample (Box–Muller).
fn gaussian(rng: &mut impl Rng) -> f64 {
    // 1 − u lies in (0, 1], so the logarithm is finite.
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Replays the manifest once per detector and thread count, against a transcriber started with that many threads.
fn measure(
    vads: &[&str],
    threads: &[&str],
    manifest: &Path,
    n: usize,
    dir: &Path,
) -> anyhow::Result<Vec<Row>> {
    let logs = dir.join("logs");
    let mut system = System::new("speech", &logs)?;
    system.start("daemon", "blackboardd", &[])?;
    let listener = harness::bin_dir().join("listener");
    let listener = listener.to_string_lossy();
    let manifest = manifest.to_string_lossy();
    let mut rows = Vec::new();
    for (vad, t) in vads
        .iter()
        .flat_map(|v| threads.iter().map(move |t| (v, t)))
    {
        eprintln!(
            "[bench] listener --vad {vad}, transcriber with {t} thread(s): replaying {n} variants in real time…"
        );
        // Its own set, so this transcriber is stopped before the next thread count's starts.
        let mut set = harness::Children::new(&logs)?;
        let args: &[&str] = if **t == *AUTO_THREADS {
            &[]
        } else {
            &["--threads", t]
        };
        let transcriber = system.start_in(
            &mut set,
            &format!("transcriber-{vad}-{t}"),
            "transcriber",
            args,
        )?;
        set.wait_for_log(
            transcriber,
            "transcribing `audio`",
            Instant::now() + Duration::from_secs(120),
        )?;
        let bench = system.start_in(
            &mut set,
            &format!("speech-bench-{vad}-{t}"),
            "speech-bench",
            &["--listener", &listener, "--vad", vad, &manifest],
        )?;
        // Each recording lasts a few seconds (a pink one 15) and speech-bench gives up on one after 8 s more.
        let deadline = Instant::now() + Duration::from_secs(40 * n as u64 + 60);
        let mut results = Vec::new();
        while results.len() < n {
            let Some(line) = system::line_of(&set, bench, deadline)? else {
                let tail = set.children()[bench].log_tail();
                anyhow::bail!(
                    "speech-bench reported {} of {n} variants with {t} thread(s): {tail}",
                    results.len()
                );
            };
            let heard: Heard = serde_json::from_str(&line)
                .with_context(|| format!("speech-bench printed {line:?}"))?;
            results.push(heard);
        }
        rows.push(Row {
            vad: (*vad).to_owned(),
            threads: (*t).to_owned(),
            results,
        });
    }
    Ok(rows)
}

/// The table, its notes, the misheard variants and the headline figures; `command_s` gives each variant's
/// command length by label.
fn summarise(
    args: &[String],
    rows: &[Row],
    n: usize,
    command_s: &dyn Fn(&str) -> Option<f64>,
) -> anyhow::Result<Run> {
    let p50 = |v: &[f64]| stats::quantile(v, 0.5);
    // The best thread count with the first detector named (the listener's default unless told otherwise).
    let best = rows
        .iter()
        .filter(|r| r.vad == rows[0].vad)
        .reduce(|best, r| {
            let (b, c) = (
                p50(&best.times(false, speech_end)),
                p50(&r.times(false, speech_end)),
            );
            if c.is_some_and(|c| b.is_none_or(|b| c < b)) {
                r
            } else {
                best
            }
        })
        .context("no thread count was measured")?;
    let mut md = format!(
        "{n} variants: espeak-ng voices × rates × the commands \"This is a cup.\", \"What is this?\", \
         \"No, this is a bottle.\" (50 ms between words), padded with 0.3 s of silence, white noise added at each \
         SNR (`clean`: none; `pink noise`: every third command inside steady pink noise at the level of speech, from \
         {PINK_LEAD_S} s before it to {PINK_TAIL_S} s after). Each file is replayed in real time by `listener` \
         with the row's voice-activity detector (`--vad`); `transcriber` (its defaults: Whisper tiny.en q8_0, \
         flash attention, fitted audio_ctx) writes `text`. A variant is correct when its \
         transcript equals the sentence ignoring case and punctuation. Latency: `text` written − end of speech \
         (audio header `end_ns`, which includes the listener's 0.3 s pause rule, ≈ 0.38 s at 64 ms chunks) and \
         `text` written − utterance written to `audio` (transcription).\n\n"
    );
    // The thread counts compete; the detectors are compared, not chosen between.
    let several_threads = rows.iter().any(|r| r.threads != rows[0].threads);
    md += "| vad | threads | correct | by SNR | pink noise: longest utterance / cut at its end \
           | speech end→text p50 / p99 ms | audio write→text p50 / p99 ms \
           | 1.2–1.8 s commands (n): speech end→text / audio write→text p50 ms |\n";
    md += "|---|---:|---:|---|---|---:|---:|---:|\n";
    for r in rows {
        let (end, write) = (r.times(false, speech_end), r.times(false, audio_write));
        let (cmd, cmd_write) = (r.times(true, speech_end), r.times(true, audio_write));
        let snr: Vec<String> = r
            .by_snr()
            .iter()
            .map(|(level, ok, all)| format!("{level} {ok}/{all}"))
            .collect();
        let mark = if std::ptr::eq(r, best) && several_threads {
            " (chosen)"
        } else {
            ""
        };
        let total = r.results.len();
        let steady = r.steady(command_s).map_or_else(
            || "-".to_owned(),
            |p| format!("{:.1} s (cap {CAP_S} s) / {}/{}", p.longest_s, p.cut, p.all),
        );
        md += &format!(
            "| {} | {}{mark} | {}/{total} ({:.0} %) | {} | {steady} | {} / {} | {} / {} | ({}) {} / {} |\n",
            r.vad,
            r.threads,
            r.correct(),
            100.0 * r.correct() as f64 / total.max(1) as f64,
            snr.join(", "),
            whole(p50(&end)),
            whole(stats::quantile(&end, 0.99)),
            whole(p50(&write)),
            whole(stats::quantile(&write, 0.99)),
            cmd.len(),
            whole(p50(&cmd)),
            whole(p50(&cmd_write)),
        );
    }
    md += &format!(
        "\nGoal: ≤ {GOAL_MS:.0} ms p50 from the end of an utterance (the listener writing it to `audio`) to `text`, \
         for a 1.5 s command: the last column's second number. The end of speech comes 0.3 s earlier by design \
         (the listener can only know an utterance has ended after the pause rule's 0.3 s of silence, \
         docs/paper.md), so speech end→text cannot be under 300 ms with any transcriber. Percentiles by nearest \
         rank. A pink-noise command is cut at its end when it gave one utterance whose speech (lead-in \
         included) is at most {CUT_SLACK_S} s longer than the command; the longest utterance is of all transcribed \
         there (the cap ends one the noise holds open).\n\nMisheard with --vad {}, {} thread(s):\n\n",
        best.vad, best.threads
    );
    for r in best.results.iter().filter(|r| !r.correct) {
        md += &format!("- {}: \"{}\" → \"{}\"\n", r.label, r.expected, r.heard);
    }
    let mut run = Run::begin("speech", TITLE, crate::repo::command_line("speech", args));
    let total = best.results.len().max(1);
    run.figures.push(Figure::plain(
        format!("correct (--vad {}, {} thread(s))", best.vad, best.threads),
        100.0 * best.correct() as f64 / total as f64,
        "%",
    ));
    if let Some(v) = p50(&best.times(true, audio_write)) {
        run.figures.push(Figure::with_goal(
            "1.2–1.8 s command: audio write→text p50",
            v,
            "ms",
            &format!("p50 ≤ {GOAL_MS:.0} ms"),
            v <= GOAL_MS,
        ));
    }
    if let Some(v) = p50(&best.times(false, speech_end)) {
        run.figures
            .push(Figure::plain("speech end→text p50", v, "ms"));
    }
    for r in rows.iter().filter(|r| r.threads == best.threads) {
        for (level, ok, all) in r.by_snr() {
            let name = format!("{level}: commands right (--vad {})", r.vad);
            run.figures.push(match level_goal(&level, all) {
                Some(need) => Figure::with_goal(
                    name,
                    ok as f64,
                    "commands",
                    &format!("≥ {need} of {all}"),
                    ok >= need,
                ),
                None => Figure::plain(name, ok as f64, "commands"),
            });
        }
        if let Some(p) = r.steady(command_s) {
            run.figures.push(Figure::with_goal(
                format!("pink noise: longest utterance (--vad {})", r.vad),
                p.longest_s,
                "s",
                &format!("< the {CAP_S} s cap"),
                p.longest_s < CAP_S,
            ));
        }
    }
    run.report = md;
    Ok(run)
}

/// The commands a level must get right of `all`, where it has a goal: at SNR 20 dB 34 and at 10 dB 30 of the
/// default 36, and clean no fewer than the 28 of 36 before the listener had a voice-activity detector
/// (2026-12-15), scaled to other voice and rate sets.
fn level_goal(level: &str, all: usize) -> Option<usize> {
    let of_36 = match level {
        "clean" => 28,
        "SNR 20 dB" => 34,
        "SNR 10 dB" => 30,
        _ => return None,
    };
    Some((of_36 * all).div_ceil(36))
}

/// Whole milliseconds; "-" where there were none.
fn whole(ms: Option<f64>) -> String {
    ms.map_or_else(|| "-".to_owned(), |v| format!("{v:.0}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn heard(label: &str, correct: bool, speech_s: f64, end_ms: f64) -> Heard {
        Heard {
            label: label.into(),
            expected: "What is this?".into(),
            heard: if correct {
                "What is this?"
            } else {
                "What in this?"
            }
            .into(),
            correct,
            utterances: 1,
            timings: vec![Timing {
                speech_s,
                from_speech_end_ms: end_ms,
                from_audio_write_ms: end_ms - 380.0,
            }],
        }
    }

    fn row(threads: &str, end_ms: f64) -> Row {
        Row {
            vad: "silero".into(),
            threads: threads.into(),
            results: vec![
                heard("en-us 145 wpm, clean", true, 1.5, end_ms),
                heard("en-us 145 wpm, SNR 10 dB", false, 1.5, end_ms + 100.0),
                heard("en-gb 145 wpm, clean", true, 2.5, end_ms + 200.0),
            ],
        }
    }

    #[test]
    fn the_noise_goals_scale_with_the_number_of_recordings() {
        assert_eq!(level_goal("SNR 10 dB", 36), Some(30));
        assert_eq!(level_goal("SNR 20 dB", 36), Some(34));
        assert_eq!(level_goal("clean", 36), Some(28));
        // One voice at one rate: 3 commands, of which 30/36 rounds up to all 3.
        assert_eq!(level_goal("SNR 10 dB", 3), Some(3));
        assert_eq!(level_goal("SNR 5 dB", 36), None);
        assert_eq!(level_goal(PINK_LEVEL, 12), None);
    }

    #[test]
    fn the_recordings_are_written_as_speech_sets_a_folder_per_noise_level() {
        let dir = tempfile::tempdir().unwrap();
        let args: Vec<String> = ["--voices", "en-us", "--rates", "145", "--snr", "clean 10"]
            .iter()
            .map(|a| (*a).to_owned())
            .chain(std::iter::once(dir.path().display().to_string()))
            .collect();
        write_sets(&args).unwrap();
        let clean = speech::wer::read_clips(&dir.path().join("clean")).unwrap();
        let noisy = speech::wer::read_clips(&dir.path().join("snr-10-db")).unwrap();
        let said: Vec<&str> = clean.iter().map(|c| c.text.as_str()).collect();
        assert_eq!(said, SENTENCES);
        assert_eq!(noisy.len(), SENTENCES.len());
        for (c, n) in clean.iter().zip(&noisy) {
            assert_eq!(c.text, n.text);
            let (c, n) = (
                std::fs::read(&c.path).unwrap(),
                std::fs::read(&n.path).unwrap(),
            );
            // The same command, same length, with noise in it.
            assert_eq!(c.len(), n.len());
            assert_ne!(c, n);
        }
    }

    #[test]
    fn noise_levels_name_their_set_folders() {
        assert_eq!(set_folder("clean"), "clean");
        assert_eq!(set_folder("SNR 10 dB"), "snr-10-db");
        assert_eq!(set_folder("SNR 2.5 dB"), "snr-2.5-db");
        assert_eq!(set_folder(PINK_LEVEL), "pink-noise");
    }

    #[test]
    fn the_faster_thread_count_is_chosen_and_its_misheard_variants_listed() {
        let rows = [row("1", 700.0), row("2", 600.0)];
        let run = summarise(&[], &rows, 3, &|_| None).unwrap();
        let md = &run.report;
        assert!(md.contains("| silero | 1 | 2/3 (67 %) | clean 2/2, SNR 10 dB 0/1 | - | 800 / 900 | 420 / 520 | (2) 700 / 320 |"), "{md}");
        assert!(md.contains("| silero | 2 (chosen) | 2/3 (67 %) |"), "{md}");
        assert!(md.contains("Misheard with --vad silero, 2 thread(s):\n\n- en-us 145 wpm, SNR 10 dB: \"What is this?\" → \"What in this?\"\n"));
        let goal = run.figures[1].goal.as_ref().unwrap();
        // The 1.2–1.8 s commands of the chosen row: 220 and 320 ms from the write to `audio`; nearest rank 220.
        assert_eq!((run.figures[1].value, goal.met), (220.0, true));
    }

    #[test]
    fn one_thread_count_is_not_marked_chosen() {
        let run = summarise(&[], &[row("1", 700.0)], 3, &|_| None).unwrap();
        assert!(run.report.contains("| silero | 1 | 2/3"), "{}", run.report);
        assert!(!run.report.contains("(chosen)"));
    }

    #[test]
    fn pink_noise_reports_the_longest_utterance_and_the_commands_cut_at_their_end() {
        let pink = |label: &str, correct: bool, speech_s: f64, utterances: usize| Heard {
            utterances,
            ..heard(&format!("{label}, {PINK_LEVEL}"), correct, speech_s, 700.0)
        };
        let mut energy = row("1", 700.0);
        energy.vad = "energy".into();
        energy.results.push(pink("en-us 120 wpm", false, 10.0, 2));
        let mut silero = row("1", 700.0);
        silero.results.extend([
            // Cut at its end: the command (1.5 s) and its lead-in.
            pink("en-us 120 wpm", true, 1.8, 1),
            // Held open by the noise after it, though heard right.
            pink("en-gb 145 wpm", true, 3.0, 1),
            // Cut at its end, though misheard.
            pink("en-gb 170 wpm", false, 1.7, 1),
        ]);
        let command_s = |label: &str| label.starts_with("en-").then_some(1.5);
        let run = summarise(&[], &[silero, energy], 5, &command_s).unwrap();
        let md = &run.report;
        assert!(md.contains("| silero | 1 | 4/6 (67 %) | clean 2/2, SNR 10 dB 0/1, pink noise 2/3 | 3.0 s (cap 10 s) / 2/3 |"), "{md}");
        assert!(md.contains("| energy | 1 | 2/4 (50 %) | clean 2/2, SNR 10 dB 0/1, pink noise 0/1 | 10.0 s (cap 10 s) / 0/1 |"), "{md}");
        let longest = |vad: &str| {
            run.figures
                .iter()
                .find(|f| f.name == format!("pink noise: longest utterance (--vad {vad})"))
                .and_then(|f| f.goal.as_ref().map(|g| (f.value, g.met)))
        };
        assert_eq!(longest("silero"), Some((3.0, true)));
        assert_eq!(longest("energy"), Some((10.0, false)));
    }
}
