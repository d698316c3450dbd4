//! Speech: command accuracy of listener → transcriber over synthesized variants (espeak-ng voices × rates 120–170 ×
//! the three scenario commands × noise levels) and the latency from the end of an utterance to `text` on the
//! blackboard, through the real processes (blackboardd, listener replaying each file in real time through
//! `speech-bench`, transcriber), for each whisper.cpp thread count given; the table marks the thread count with the
//! lower p50.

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

/// Seconds of silence around each recording.
const PAD_S: f64 = 0.3;

/// The recordings' sample rate (the listener's).
const RATE: u32 = 16_000;

/// The goal: ≤ 300 ms p50 from the utterance's write to `audio` to `text`, for a 1.2–1.8 s command.
const GOAL_MS: f64 = 300.0;

/// Speech accuracy and latency through listener and transcriber.
#[derive(Parser, Debug)]
#[command(name = "bench speech")]
struct Options {
    /// whisper.cpp thread counts to compare.
    #[arg(long, default_value = "1 2")]
    threads: String,
    /// espeak-ng voices.
    #[arg(long, default_value = "en-us en-gb en-gb-x-rp en-us-nyc")]
    voices: String,
    /// Speaking rates, words per minute.
    #[arg(long, default_value = "120 145 170")]
    rates: String,
    /// Signal-to-noise ratios in dB of the white noise mixed in; `clean` adds none (the reference row).
    #[arg(long = "snr", default_value = "clean 20 10")]
    snrs: String,
}

/// One recording to replay.
struct Variant {
    path: PathBuf,
    sentence: &'static str,
    label: String,
}

/// What `speech-bench` prints for one recording.
#[derive(Deserialize)]
struct Heard {
    label: String,
    expected: String,
    heard: String,
    correct: bool,
    timings: Vec<Timing>,
}

/// One transcript's timing.
#[derive(Deserialize)]
struct Timing {
    speech_s: f64,
    from_speech_end_ms: f64,
    from_audio_write_ms: f64,
}

/// The results with one thread count.
struct Row {
    threads: String,
    results: Vec<Heard>,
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

    /// Correct of all per noise level, in the order the levels were first met.
    fn by_snr(&self) -> Vec<(String, usize, usize)> {
        let mut levels: Vec<(String, usize, usize)> = Vec::new();
        for r in &self.results {
            let level = r.label.rsplit(", ").next().unwrap_or("").to_owned();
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
    let threads: Vec<&str> = opts.threads.split_whitespace().collect();
    anyhow::ensure!(!threads.is_empty(), "--threads names no thread count");
    for t in &threads {
        anyhow::ensure!(
            t.parse::<u32>().is_ok_and(|n| n > 0),
            "--threads takes thread counts, not {t:?}"
        );
    }
    let snrs: Vec<&str> = opts.snrs.split_whitespace().collect();
    for s in &snrs {
        anyhow::ensure!(
            *s == "clean" || s.parse::<f64>().is_ok_and(f64::is_finite),
            "--snr takes `clean` or a number of dB, not {s:?}"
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
    let clean = synthesize(&opts, work.path())?;
    let variants = add_noise(&clean, &snrs)?;
    eprintln!("[bench] {} variants", variants.len());
    let manifest = work.path().join("manifest.tsv");
    let lines: String = variants
        .iter()
        .map(|v| format!("{}\t{}\t{}\n", v.path.display(), v.sentence, v.label))
        .collect();
    std::fs::write(&manifest, lines)
        .with_context(|| format!("cannot write {}", manifest.display()))?;
    let rows = measure(&threads, &manifest, variants.len(), work.path())?;
    summarise(args, &rows, variants.len())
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
fn synthesize(opts: &Options, dir: &Path) -> anyhow::Result<Vec<Variant>> {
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
                });
            }
        }
    }
    Ok(clean)
}

/// Every clean recording at every noise level: white noise over the whole file at each signal-to-noise ratio,
/// relative to the RMS of the speech (the file without its padding); `clean` is the recording itself.
fn add_noise(clean: &[Variant], snrs: &[&str]) -> anyhow::Result<Vec<Variant>> {
    // One seeded generator for the whole set, so a run's noise is the same every time.
    let mut rng = rand::rngs::StdRng::seed_from_u64(4);
    let pad = (PAD_S * f64::from(RATE)) as usize;
    let mut out = Vec::new();
    for v in clean {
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
        for snr in snrs {
            if *snr == "clean" {
                out.push(Variant {
                    path: v.path.clone(),
                    sentence: v.sentence,
                    label: format!("{}, clean", v.label),
                });
                continue;
            }
            let db: f64 = snr.parse().with_context(|| format!("--snr {snr}"))?;
            let sigma = rms / 10f64.powf(db / 20.0);
            let noisy = v.path.with_extension(format!("snr{snr}.wav"));
            let mut writer = hound::WavWriter::create(&noisy, spec)
                .with_context(|| format!("cannot write {}", noisy.display()))?;
            for &s in &x {
                let y = (f64::from(s) + sigma * gaussian(&mut rng)).round();
                writer.write_sample(y.clamp(-32768.0, 32767.0) as i16)?;
            }
            writer
                .finalize()
                .with_context(|| format!("cannot write {}", noisy.display()))?;
            out.push(Variant {
                path: noisy,
                sentence: v.sentence,
                label: format!("{}, SNR {snr} dB", v.label),
            });
        }
    }
    Ok(out)
}

/// A standard normal sample (Box–Muller).
fn gaussian(rng: &mut impl Rng) -> f64 {
    // 1 − u lies in (0, 1], so the logarithm is finite.
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Replays the manifest once per thread count, against a transcriber started with that many threads.
fn measure(threads: &[&str], manifest: &Path, n: usize, dir: &Path) -> anyhow::Result<Vec<Row>> {
    let logs = dir.join("logs");
    let mut system = System::new("speech", &logs)?;
    system.start("daemon", "blackboardd", &[])?;
    let listener = harness::bin_dir().join("listener");
    let listener = listener.to_string_lossy();
    let manifest = manifest.to_string_lossy();
    let mut rows = Vec::new();
    for t in threads {
        eprintln!("[bench] transcriber with {t} thread(s): replaying {n} variants in real time…");
        // Its own set, so this transcriber is stopped before the next thread count's starts.
        let mut set = harness::Children::new(&logs)?;
        let transcriber = system.start_in(
            &mut set,
            &format!("transcriber-{t}"),
            "transcriber",
            &["--threads", t],
        )?;
        set.wait_for_log(
            transcriber,
            "transcribing `audio`",
            Instant::now() + Duration::from_secs(120),
        )?;
        let bench = system.start_in(
            &mut set,
            &format!("speech-bench-{t}"),
            "speech-bench",
            &["--listener", &listener, &manifest],
        )?;
        // Each recording lasts a few seconds and speech-bench gives up on one after 8 s more.
        let deadline = Instant::now() + Duration::from_secs(30 * n as u64 + 60);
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
            threads: (*t).to_owned(),
            results,
        });
    }
    Ok(rows)
}

/// The table, its notes, the misheard variants and the headline figures.
fn summarise(args: &[String], rows: &[Row], n: usize) -> anyhow::Result<Run> {
    let p50 = |v: &[f64]| stats::quantile(v, 0.5);
    let best = rows
        .iter()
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
         SNR (`clean`: none). Each file is replayed in real time by `listener`; `transcriber` (its defaults: \
         Whisper tiny.en q8_0, flash attention, fitted audio_ctx) writes `text`. A variant is correct when its \
         transcript equals the sentence ignoring case and punctuation. Latency: `text` written − end of speech \
         (audio header `end_ns`, which includes the listener's 0.3 s pause rule, ≈ 0.38 s at 64 ms chunks) and \
         `text` written − utterance written to `audio` (transcription).\n\n"
    );
    md += "| threads | correct | by SNR | speech end→text p50 / p99 ms | audio write→text p50 / p99 ms \
           | 1.2–1.8 s commands (n): speech end→text / audio write→text p50 ms |\n";
    md += "|---:|---:|---|---:|---:|---:|\n";
    for r in rows {
        let (end, write) = (r.times(false, speech_end), r.times(false, audio_write));
        let (cmd, cmd_write) = (r.times(true, speech_end), r.times(true, audio_write));
        let snr: Vec<String> = r
            .by_snr()
            .iter()
            .map(|(level, ok, all)| format!("{level} {ok}/{all}"))
            .collect();
        let mark = if std::ptr::eq(r, best) && rows.len() > 1 {
            " (chosen)"
        } else {
            ""
        };
        let total = r.results.len();
        md += &format!(
            "| {}{mark} | {}/{total} ({:.0} %) | {} | {} / {} | {} / {} | ({}) {} / {} |\n",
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
         rank.\n\nMisheard with {} thread(s):\n\n",
        best.threads
    );
    for r in best.results.iter().filter(|r| !r.correct) {
        md += &format!("- {}: \"{}\" → \"{}\"\n", r.label, r.expected, r.heard);
    }
    let mut run = Run::begin(
        "speech",
        "Speech accuracy and latency",
        crate::repo::command_line("speech", args),
    );
    let total = best.results.len().max(1);
    run.figures.push(Figure::plain(
        format!("correct ({} thread(s))", best.threads),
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
    run.report = md;
    Ok(run)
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
            timings: vec![Timing {
                speech_s,
                from_speech_end_ms: end_ms,
                from_audio_write_ms: end_ms - 380.0,
            }],
        }
    }

    fn row(threads: &str, end_ms: f64) -> Row {
        Row {
            threads: threads.into(),
            results: vec![
                heard("en-us 145 wpm, clean", true, 1.5, end_ms),
                heard("en-us 145 wpm, SNR 10 dB", false, 1.5, end_ms + 100.0),
                heard("en-gb 145 wpm, clean", true, 2.5, end_ms + 200.0),
            ],
        }
    }

    #[test]
    fn the_faster_thread_count_is_chosen_and_its_misheard_variants_listed() {
        let rows = [row("1", 700.0), row("2", 600.0)];
        let run = summarise(&[], &rows, 3).unwrap();
        let md = &run.report;
        assert!(md.contains("| 1 | 2/3 (67 %) | clean 2/2, SNR 10 dB 0/1 | 800 / 900 | 420 / 520 | (2) 700 / 320 |"), "{md}");
        assert!(md.contains("| 2 (chosen) | 2/3 (67 %) |"), "{md}");
        assert!(md.contains("Misheard with 2 thread(s):\n\n- en-us 145 wpm, SNR 10 dB: \"What is this?\" → \"What in this?\"\n"));
        let goal = run.figures[1].goal.as_ref().unwrap();
        // The 1.2–1.8 s commands of the chosen row: 220 and 320 ms from the write to `audio`; nearest rank 220.
        assert_eq!((run.figures[1].value, goal.met), (220.0, true));
    }

    #[test]
    fn one_thread_count_is_not_marked_chosen() {
        let run = summarise(&[], &[row("1", 700.0)], 3).unwrap();
        assert!(run.report.contains("| 1 | 2/3"), "{}", run.report);
        assert!(!run.report.contains("(chosen)"));
    }
}
