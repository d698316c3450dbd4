//! What recording the blackboard costs (`bb record`, issue 22). `scripts/bench record` runs two parts:
//!
//! - **Load**: a daemon, N synthetic cameras (`camera --source synthetic`, each on a key of its own, 30 fps) and
//!   the normal small traffic beside them — features at 30 Hz (`bbprobe bench-write`), a counter at 10 Hz
//!   (`bbprobe writer`), the face (`lips`) — read by two `stress subscribe` processes that time every frame from
//!   its writer's stamp to the frame in hand. Measured in rounds in the same run, without a recorder and with
//!   `bb record` recording every key, in the order without, with, with, without, … so that neither case always
//!   runs first on a machine whose load drifts. It shows whether the recorder keeps up (0 missed entries; how
//!   late it read the writes, against the 4 samples a channel's queue holds), its CPU, and whether it slows the
//!   other readers (write→trigger p50 with it ≤ 1.1× without, over every round's frames).
//! - **Compression**: one camera on a folder of real photos (`$CACHE/images/skimage`, 640×480, 30 fps), recorded
//!   raw, with LZ4 and with Zstandard: MB per minute and the recorder's CPU, which decide the default. The
//!   synthetic pattern compresses far better than anything a camera sees, so it does not decide it.
//!
//! CPU % is of one core over the measured window (`/proc/PID/stat`); the load average is recorded beside it.

use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use shared::clock;

use super::system::{self, System};
use crate::record::{Figure, Run};

/// The recorder's cost under load and the file size per minute.
#[derive(Parser, Debug)]
#[command(name = "bench record")]
struct Options {
    /// Seconds measured under load, per case (with and without the recorder).
    #[arg(long, default_value_t = 60.0, value_parser = at_least_3)]
    seconds: f64,
    /// Synthetic cameras.
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u32).range(1..=16))]
    cameras: u32,
    /// Their frame size.
    #[arg(long, default_value = "640x480")]
    size: String,
    /// The recorder's compression under load: none, lz4 or zstd (bb record's default: zstd).
    #[arg(long, default_value = "zstd")]
    compression: String,
    /// Rounds of the two cases under load.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=10))]
    rounds: u32,
    /// Seconds of real photos recorded per compression.
    #[arg(long, default_value_t = 20.0, value_parser = at_least_3)]
    photo_seconds: f64,
}

fn at_least_3(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x >= 3.0 => Ok(x),
        _ => Err(format!("{s:?}: at least 3 seconds")),
    }
}

/// Seconds the writers and readers run before the window opens.
const WARMUP_S: f64 = 3.0;
/// The frame rate of every camera.
const FPS: f64 = 30.0;

/// The recorder's own summary (`bb record --json`) and its CPU over the window.
#[derive(Debug)]
struct Recorder {
    entries: u64,
    missed: u64,
    /// The messages as written, before compression.
    message_bytes: u64,
    file_bytes: u64,
    /// Seconds it recorded.
    recorded_s: f64,
    /// How late it read the writes (acceptance → journal entry in hand), p99 and at most, ms.
    late_p99_ms: f64,
    late_max_ms: f64,
    /// Its log's lines that say what it missed, and why.
    misses: Vec<String>,
    cpu_s: f64,
    secs: f64,
}

impl Recorder {
    fn cpu_percent(&self) -> f64 {
        100.0 * self.cpu_s / self.secs
    }

    fn mb_per_minute(&self) -> f64 {
        self.file_bytes as f64 / 1e6 * 60.0 / self.recorded_s
    }

    fn raw_mb_per_minute(&self) -> f64 {
        self.message_bytes as f64 / 1e6 * 60.0 / self.recorded_s
    }
}

/// One case under load.
struct Load {
    /// Write→in hand of every frame the readers read: (ns, count).
    hist: Vec<(u64, u64)>,
    frames: u64,
    dropped: u64,
    recorder: Option<Recorder>,
    /// The load average when the case ended.
    load_average: String,
}

impl Load {
    fn p50_us(&mut self) -> f64 {
        system::quantile(&mut self.hist, 0.5) / 1e3
    }

    fn p99_us(&mut self) -> f64 {
        system::quantile(&mut self.hist, 0.99) / 1e3
    }
}

/// The with/without order of round `round` (from 0): without first in even rounds, with first in odd ones.
fn round_order(round: u32) -> [bool; 2] {
    if round.is_multiple_of(2) {
        [false, true]
    } else {
        [true, false]
    }
}

/// Runs the benchmark.
pub fn run(args: &[String]) -> anyhow::Result<Run> {
    let opts = Options::try_parse_from(super::argv("bench record", args))?;
    anyhow::ensure!(
        ["none", "lz4", "zstd"].contains(&opts.compression.as_str()),
        "--compression takes none, lz4 or zstd, not {:?}",
        opts.compression
    );
    let photos = shared::paths::cache_dir().join("images").join("skimage");
    anyhow::ensure!(
        photos.is_dir(),
        "{} is missing: run scripts/fetch-models",
        photos.display()
    );
    system::build_release(&["blackboardd", "camera", "lips", "bb", "bbprobe", "stress"])?;
    let work = tempfile::tempdir().context("cannot make a folder for the logs and recordings")?;
    let load_start = crate::repo::load_average();
    let mut cases = Vec::new();
    for round in 0..opts.rounds {
        for recording in round_order(round) {
            cases.push((round + 1, load(&opts, recording, work.path())?));
        }
    }
    let mut photo_cases = Vec::new();
    for compression in ["none", "lz4", "zstd"] {
        photo_cases.push((
            compression,
            photos_recorded(&opts, &photos, compression, work.path())?,
        ));
    }
    let load_end = crate::repo::load_average();
    Ok(summarise(
        &opts,
        args,
        &mut cases,
        &photo_cases,
        (&load_start, &load_end),
    ))
}

/// The load with or without a recorder.
fn load(opts: &Options, recording: bool, work: &Path) -> anyhow::Result<Load> {
    let label = if recording { "with" } else { "without" };
    let logs = work.join(format!("logs-{label}-{}", clock::now_ns()));
    let mut system = System::new("record", &logs)?;
    system.start("daemon", "blackboardd", &[])?;
    let keys: Vec<String> = (0..opts.cameras).map(|i| format!("stress/{i}")).collect();
    let fps = FPS.to_string();
    for (i, key) in keys.iter().enumerate() {
        system.start(
            &format!("camera {i}"),
            "camera",
            &[
                "--source",
                "synthetic",
                "--key",
                key,
                "--size",
                &opts.size,
                "--fps",
                &fps,
            ],
        )?;
    }
    let total = opts.seconds + WARMUP_S + 10.0;
    let count = ((total * FPS) as u64).to_string();
    let pause = ((1e6 / FPS) as u64).to_string();
    let features = ["bench-write", "--kind", "features", "--key", "features"];
    let features = [&features[..], &["--count", &count, "--pause-us", &pause]].concat();
    system.start("features", "bbprobe", &features)?;
    let duration = total.to_string();
    let counter = ["writer", "--key", "probe/count", "--interval-ms", "100"];
    system.start(
        "counter",
        "bbprobe",
        &[&counter[..], &["--duration", &duration]].concat(),
    )?;
    system.start("lips", "lips", &[])?;
    // Every key is in the table before the recorder starts, so it records each from its first look.
    std::thread::sleep(Duration::from_secs(1));
    let t0 = clock::now_ns() + (WARMUP_S * 1e9) as u64;
    let t1 = t0 + (opts.seconds * 1e9) as u64;
    let recorder: Option<usize> = if recording {
        let file = work.join("load.mcap").display().to_string();
        // It stops by itself a little after the window and prints its summary.
        let secs = (WARMUP_S + opts.seconds + 1.0).to_string();
        let args = ["record", "-o", &file, "--json", "--duration", &secs];
        let args = [&args[..], &["--compression", &opts.compression]].concat();
        Some(system.start("recorder", "bb", &args)?)
    } else {
        None
    };
    let (start, end) = (t0.to_string(), t1.to_string());
    let joined = keys.join(",");
    let subscribe = [
        "subscribe",
        "--keys",
        &joined,
        "--kind",
        "frame",
        "--start-ns",
        &start,
        "--end-ns",
        &end,
    ];
    let subscribers = [
        system.start("subscriber 0", "stress", &subscribe)?,
        system.start("subscriber 1", "stress", &subscribe)?,
    ];
    eprintln!(
        "[bench] {} cameras, {label} the recorder: {} s…",
        opts.cameras, opts.seconds
    );
    let recorder_cpu =
        recorder.map(|r| system::cpu_over(&[system.procs.children()[r].pid()], t0, t1)[0]);
    let mut children = subscribers.to_vec();
    children.extend(recorder);
    let reports = system::reports(&mut system.procs, &children, t1)?;
    let recorder = match (recorder_cpu, reports.get(subscribers.len())) {
        (Some(cpu), Some(summary)) => {
            let log = system.procs.children()[children[subscribers.len()]].log_tail();
            Some(Recorder::of(summary, &log, cpu, opts.seconds)?)
        }
        _ => None,
    };
    let mut hist = Vec::new();
    let (mut frames, mut dropped) = (0, 0);
    for report in reports.iter().take(subscribers.len()) {
        frames += report["frames"].as_u64().unwrap_or(0);
        for p in report["publishers"].as_object().into_iter().flatten() {
            let (first, last, seen) = (&p.1["first"], &p.1["last"], &p.1["seen"]);
            let span = (last.as_u64().unwrap_or(0) + 1).saturating_sub(first.as_u64().unwrap_or(0));
            dropped += span.saturating_sub(seen.as_u64().unwrap_or(0));
        }
        for pair in report["hist"].as_array().into_iter().flatten() {
            hist.push((pair[0].as_u64().unwrap_or(0), pair[1].as_u64().unwrap_or(0)));
        }
    }
    Ok(Load {
        hist,
        frames,
        dropped,
        recorder,
        load_average: crate::repo::load_average(),
    })
}

impl Recorder {
    /// The recorder's own summary and its CPU seconds over `secs`.
    fn of(summary: &serde_json::Value, log: &str, cpu_s: f64, secs: f64) -> anyhow::Result<Self> {
        let number = |k: &str| {
            summary[k]
                .as_u64()
                .with_context(|| format!("the recorder's summary has no {k}: {summary}"))
        };
        // Recorders before the journal printed no lateness.
        let late = |q: &str| summary["late_ms"][q].as_f64().unwrap_or(f64::NAN);
        Ok(Self {
            late_p99_ms: late("p99"),
            late_max_ms: late("max"),
            entries: number("entries")?,
            missed: number("missed")?,
            message_bytes: number("message_bytes")?,
            file_bytes: number("file_bytes")?,
            recorded_s: summary["seconds"]
                .as_f64()
                .with_context(|| format!("the recorder's summary has no seconds: {summary}"))?,
            misses: log
                .lines()
                .filter(|l| l.contains("missed "))
                .map(super::perception::strip_ansi)
                .collect(),
            cpu_s,
            secs,
        })
    }
}

/// One camera on the photos, recorded with `compression` for `--photo-seconds`.
fn photos_recorded(
    opts: &Options,
    photos: &Path,
    compression: &str,
    work: &Path,
) -> anyhow::Result<Recorder> {
    let mut system = System::new("recphoto", &work.join(format!("logs-{compression}")))?;
    system.start("daemon", "blackboardd", &[])?;
    let source = format!("folder:{}", photos.display());
    let fps = FPS.to_string();
    let camera = ["--source", &source, "--hold", "0.5", "--fps", &fps];
    system.start("camera", "camera", &camera)?;
    std::thread::sleep(Duration::from_secs(1));
    let file = work.join(format!("photos-{compression}.mcap"));
    let file = file.display().to_string();
    let secs = (opts.photo_seconds + 1.0).to_string();
    let args = [
        "record",
        "camera",
        "-o",
        &file,
        "--json",
        "--duration",
        &secs,
    ];
    let r = system.start(
        "recorder",
        "bb",
        &[&args[..], &["--compression", compression]].concat(),
    )?;
    eprintln!("[bench] photos, {compression}: {} s…", opts.photo_seconds);
    let t0 = clock::now_ns() + 500_000_000;
    let t1 = t0 + (opts.photo_seconds * 1e9) as u64;
    let cpu_s = system::cpu_over(&[system.procs.children()[r].pid()], t0, t1)[0];
    let summary = system::reports(&mut system.procs, &[r], t1);
    let _ = std::fs::remove_file(&file);
    let summary = summary?;
    let summary = summary.first().context("the recorder printed no summary")?;
    let log = system.procs.children()[r].log_tail();
    Recorder::of(summary, &log, cpu_s, opts.photo_seconds)
}

/// The tables, the notes and the headline figures.
fn summarise(
    opts: &Options,
    args: &[String],
    cases: &mut [(u32, Load)],
    photos: &[(&str, Recorder)],
    (load_start, load_end): (&str, &str),
) -> Run {
    let mut md = format!(
        "Load: daemon + {} synthetic cameras ({}, {FPS} fps, each its own key) + features at {FPS} Hz + a counter \
         at 10 Hz + lips, read by 2 `stress subscribe` processes (every frame, writer's stamp → frame in hand); \
         {} s per case after {WARMUP_S} s of warm-up, {} round(s) in the order without, with, with, without, …; \
         the recorder records every key, compression {}. *Messages MB/min*: what was recorded before compression \
         (the raw size); the synthetic pattern compresses far better than camera images (below). *Late*: from the \
         daemon's acceptance of a write to the recorder reading it from the journal, p99 / at most; a payload's \
         sample is lost once that exceeds what the key's channel queue holds (4 samples, 133 ms at {FPS} fps).\n\n",
        opts.cameras, opts.size, opts.seconds, opts.rounds, opts.compression
    );
    md += "| round | case | frames read | frames dropped | write→in hand p50 µs | p99 µs | recorded | missed \
           | late p99 / max ms | recorder CPU % | messages MB/min | file MB/min | load average at end |\n\
           |---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|\n";
    for (round, l) in cases.iter_mut() {
        let label = if l.recorder.is_some() {
            "with the recorder"
        } else {
            "without"
        };
        let rec = l.recorder.as_ref().map_or_else(
            || "- | - | - | - | - | -".to_owned(),
            |r| {
                format!(
                    "{} | {} | {:.0} / {:.0} | {:.0} | {:.0} | {:.0}",
                    r.entries,
                    r.missed,
                    r.late_p99_ms,
                    r.late_max_ms,
                    r.cpu_percent(),
                    r.raw_mb_per_minute(),
                    r.mb_per_minute()
                )
            },
        );
        let (p50, p99) = (l.p50_us(), l.p99_us());
        md += &format!(
            "| {round} | {label} | {} | {} | {p50:.0} | {p99:.0} | {rec} | {} |\n",
            l.frames, l.dropped, l.load_average
        );
    }
    // Every round's frames of a case together: one p50 each, over the same number of rounds.
    let pooled = |recording: bool| {
        let mut hist: Vec<(u64, u64)> = cases
            .iter()
            .filter(|(_, l)| l.recorder.is_some() == recording)
            .flat_map(|(_, l)| l.hist.iter().copied())
            .collect();
        system::quantile(&mut hist, 0.5) / 1e3
    };
    let (without_p50, with_p50) = (pooled(false), pooled(true));
    let ratio = with_p50 / without_p50;
    md += &format!(
        "\nEvery round's frames together: write→in hand p50 {without_p50:.0} µs without the recorder, \
         {with_p50:.0} µs with it: **{ratio:.3}×**.\n"
    );
    md += &format!(
        "\nCompression: one camera on the photos of `$CACHE/images/skimage` (640×480, {FPS} fps, each photo held \
         0.5 s), {} s per compression.\n\n| compression | recorded | missed | late p99 / max ms | recorder CPU % \
         | file MB/min |\n|---|---:|---:|---:|---:|---:|\n",
        opts.photo_seconds
    );
    for (c, r) in photos {
        md += &format!(
            "| {c} | {} | {} | {:.0} / {:.0} | {:.0} | {:.0} |\n",
            r.entries,
            r.missed,
            r.late_p99_ms,
            r.late_max_ms,
            r.cpu_percent(),
            r.mb_per_minute()
        );
    }
    let recorders: Vec<&Recorder> = cases
        .iter()
        .filter_map(|(_, l)| l.recorder.as_ref())
        .collect();
    for r in recorders
        .iter()
        .copied()
        .chain(photos.iter().map(|(_, r)| r))
    {
        if !r.misses.is_empty() {
            md += &format!(
                "\nWhat the recorder missed:\n\n```\n{}\n```\n",
                r.misses.join("\n")
            );
        }
    }
    md += &format!("\nLoad average (1, 5, 15 min) at start {load_start}, at end {load_end}.\n");
    let mut run = Run::begin(
        "record",
        "Recording the blackboard (bb record)",
        crate::repo::command_line("record", args),
    );
    let met = ratio <= 1.1;
    let slowdown = "readers' p50 with / without the recorder";
    run.figures
        .push(Figure::with_goal(slowdown, ratio, "×", "≤ 1.1", met));
    if !recorders.is_empty() {
        let missed: u64 = recorders.iter().map(|r| r.missed).sum();
        let missed = missed as f64;
        let goal = Figure::with_goal("missed entries under load", missed, "", "0", missed == 0.0);
        let n = recorders.len() as f64;
        let cpu = recorders.iter().map(|r| r.cpu_percent()).sum::<f64>() / n;
        let cpu = Figure::plain("recorder CPU under load", cpu, "% of a core");
        let late = recorders.iter().map(|r| r.late_max_ms).fold(0.0, f64::max);
        let late = Figure::plain("recorder's latest read under load", late, "ms");
        run.figures.extend([goal, cpu, late]);
    }
    let sizes = photos
        .iter()
        .map(|(c, r)| (format!("photos, {c}"), r.mb_per_minute()));
    run.figures
        .extend(sizes.map(|(name, mb)| Figure::plain(name, mb, "MB/min")));
    run.report = md;
    run
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_of_a_histogram_of_pairs() {
        let mut h = vec![(30, 1), (10, 2), (20, 1)];
        assert_eq!(system::quantile(&mut h, 0.5), 10.0);
        assert_eq!(system::quantile(&mut h, 0.75), 20.0);
        assert_eq!(system::quantile(&mut h, 1.0), 30.0);
        assert!(system::quantile(&mut [], 0.5).is_nan());
    }

    #[test]
    fn rounds_alternate_which_case_runs_first() {
        let order: Vec<bool> = (0..3).flat_map(round_order).collect();
        assert_eq!(order, [false, true, true, false, false, true]);
    }
}
