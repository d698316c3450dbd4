//! The Python package beside the Rust client, in one run: write→trigger latency of a feature entry and a
//! 640×480 frame for every pairing of a Rust and a Python writer and reader (`bbprobe`, and `python_probe.py`
//! beside this file, which takes bbprobe's `bench-write`/`bench-read` options and prints the same JSON), and the
//! cost of reading a frame — woken → array in hand — at sizes from 160×120 to 3840×2160, for a Rust and a Python
//! reader of the same writes: a view of the sample, so flat in its size.
//!
//! The package is built in release from this tree for the run (maturin, as `scripts/setup` builds it) and put
//! first on the probe's `PYTHONPATH`, so the run measures this tree's code whatever build the venv holds.

use std::fmt::Write;
use std::path::Path;
use std::process::Command;

use anyhow::Context;
use clap::Parser;
use harness::TestDomain;

use super::blackboard::{self, Latency, Probe};
use crate::record::{Figure, Run};

/// Python's read and write→trigger latency beside the Rust client's.
#[derive(Parser, Debug)]
#[command(name = "bench python")]
struct Args {
    /// Writes per pairing and entry kind.
    #[arg(long, default_value_t = 5000)]
    count: u64,
    /// Microseconds between two writes.
    #[arg(long = "pause-us", default_value_t = 1000)]
    pause_us: u64,
    /// Frame sizes of the read-cost sweep (WxH, comma-separated).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "160x120,640x480,1920x1080,3840x2160"
    )]
    sizes: Vec<String>,
    /// Writes per size in the sweep.
    #[arg(long = "sweep-count", default_value_t = 300)]
    sweep_count: u64,
    /// Microseconds between two writes of the sweep (the Python writer copies a 4K frame in a few ms).
    #[arg(long = "sweep-pause-us", default_value_t = 20_000)]
    sweep_pause_us: u64,
}

/// The goal: Python's p50 within this factor of Rust's.
const RATIO_GOAL: f64 = 2.0;
/// The goal of flatness: a frame read at the largest size at most this factor of one at the smallest.
const FLAT_GOAL: f64 = 1.5;

/// One pairing's run.
struct Row {
    kind: &'static str,
    writer: &'static str,
    reader: &'static str,
    latency: Latency,
}

/// One size of the sweep: the Rust and the Python reader of the same writes.
struct Size {
    size: String,
    bytes: u64,
    rust: Latency,
    python: Latency,
}

/// Runs the benchmark with its own command-line options.
pub fn run(args: &[String]) -> anyhow::Result<Run> {
    let a = Args::try_parse_from(super::argv("bench python", args))?;
    let bytes: Vec<u64> = a
        .sizes
        .iter()
        .map(|s| frame_bytes(s))
        .collect::<anyhow::Result<_>>()?;
    let command = crate::repo::command_line("python", args);
    let mut run = Run::begin("python", "Python package beside the Rust client", command);
    super::system::build_release(&["blackboardd", "bbprobe"])?;
    let dir = crate::repo::tempdir("bench-python")?;
    let python = python_probe(&dir.path)?;
    let td = TestDomain::new("benchpy");
    let daemon = blackboard::start_daemon(&td, &[], &dir.path.join("daemon.log"))?;
    let rows = pairings(&td, &a, &python)?;
    let sweep = sizes(&td, &a, &bytes, &python)?;
    blackboard::stop(daemon);
    run.report = report(&a, &rows, &sweep);
    run.figures = figures(&rows, &sweep);
    Ok(run)
}

/// Every pairing of a Rust and a Python writer and reader, for features and for a 640×480 frame.
fn pairings(td: &TestDomain, a: &Args, python: &Probe) -> anyhow::Result<Vec<Row>> {
    let sides = [("Rust", &Probe::Rust), ("Python", python)];
    let mut rows = Vec::new();
    for kind in ["features", "frame"] {
        for (writer, w) in sides {
            for (reader, r) in sides {
                let key = format!("bench-{kind}-{writer}-{reader}").to_lowercase();
                let mut got =
                    blackboard::write_and_read(td, w, &[], &[r], kind, &key, a.count, a.pause_us)?;
                rows.push(Row {
                    kind,
                    writer,
                    reader,
                    latency: got.pop().context("no reader")?,
                });
            }
        }
    }
    Ok(rows)
}

/// A frame of each size written by Python and read by a Rust and a Python reader at once.
fn sizes(td: &TestDomain, a: &Args, bytes: &[u64], python: &Probe) -> anyhow::Result<Vec<Size>> {
    let mut sweep = Vec::new();
    for (size, &bytes) in a.sizes.iter().zip(bytes) {
        let key = format!("bench-frame-{size}");
        let readers = [&Probe::Rust, python];
        let (n, pause) = (a.sweep_count, a.sweep_pause_us);
        let mut got = blackboard::write_and_read(
            td,
            python,
            &["--size", size],
            &readers,
            "frame",
            &key,
            n,
            pause,
        )?;
        let (Some(python), Some(rust)) = (got.pop(), got.pop()) else {
            anyhow::bail!("a reader of the {size} frames gave nothing");
        };
        sweep.push(Size {
            size: size.clone(),
            bytes,
            rust,
            python,
        });
    }
    Ok(sweep)
}

/// The bytes of a `WxH` RGB frame.
fn frame_bytes(size: &str) -> anyhow::Result<u64> {
    let parsed = size
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse::<u64>().ok()?, h.parse::<u64>().ok()?)));
    match parsed {
        Some((w, h)) if w > 0 && h > 0 && w * h <= 3840 * 2160 * 4 => Ok(w * h * 3),
        _ => anyhow::bail!("--sizes takes WxH sizes up to 7680x4320, not {size:?}"),
    }
}

/// The Python side: `python_probe.py` on the project venv's interpreter, with the package built in release from
/// this tree and unpacked into `dir` ahead of the venv's own on `PYTHONPATH`.
fn python_probe(dir: &Path) -> anyhow::Result<Probe> {
    let root = crate::repo::root()?;
    let venv = shared::paths::cache_dir().join("venv").join("bin");
    let (python, maturin) = (venv.join("python"), venv.join("maturin"));
    anyhow::ensure!(
        python.is_file() && maturin.is_file(),
        "no Python venv with maturin in {}: run scripts/fetch-models",
        venv.display()
    );
    eprintln!("[bench] building the Python package (release)…");
    let wheels = dir.join("wheels");
    let status = Command::new(&maturin)
        .current_dir(&root)
        .args(["build", "--quiet", "--release", "-m", "python/Cargo.toml"])
        .arg("--out")
        .arg(&wheels)
        .arg("--interpreter")
        .arg(&python)
        .status()
        .with_context(|| format!("cannot run {}", maturin.display()))?;
    anyhow::ensure!(
        status.success(),
        "maturin could not build the Python package (python/)"
    );
    let wheel = std::fs::read_dir(&wheels)?
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "whl"))
        .context("maturin made no wheel")?;
    let site = dir.join("site");
    let status = Command::new(&python)
        .args(["-m", "zipfile", "-e"])
        .arg(&wheel)
        .arg(&site)
        .status()?;
    anyhow::ensure!(status.success(), "cannot unpack {}", wheel.display());
    let script = root.join("services/tools/bench/src/benches/python_probe.py");
    Ok(Probe::Other {
        program: python,
        args: vec![script.display().to_string()],
        env: vec![("PYTHONPATH".to_owned(), site.display().to_string())],
    })
}

/// The run of `kind` from `writer` to `reader`.
fn row<'r>(rows: &'r [Row], kind: &str, writer: &str, reader: &str) -> Option<&'r Latency> {
    rows.iter()
        .find(|r| r.kind == kind && r.writer == writer && r.reader == reader)
        .map(|r| &r.latency)
}

/// `a / b`, or NaN without both.
fn ratio(a: Option<f64>, b: Option<f64>) -> f64 {
    match (a, b) {
        (Some(a), Some(b)) if b > 0.0 => a / b,
        _ => f64::NAN,
    }
}

/// Python's p50 of `kind` from `writer` to `reader` over Rust's from Rust to Rust.
fn p50_ratio(rows: &[Row], kind: &str, writer: &str, reader: &str) -> f64 {
    let p50 = |w, r| row(rows, kind, w, r).map(|l| l.p50_us);
    ratio(p50(writer, reader), p50("Rust", "Rust"))
}

/// A reader's frame read (woken → in hand) at the largest size over the smallest.
fn flatness(sweep: &[Size], reader: fn(&Size) -> &Latency) -> f64 {
    let read = |s: Option<&Size>| s.map(|s| reader(s).stages.to_hand.p50_us);
    ratio(read(sweep.last()), read(sweep.first()))
}

fn figures(rows: &[Row], sweep: &[Size]) -> Vec<Figure> {
    let goal = |name: &str, value: f64| {
        let text = format!("≤ {RATIO_GOAL}");
        Figure::with_goal(name, value, "×", &text, value <= RATIO_GOAL)
    };
    let mut figures = vec![
        goal(
            "features p50, Python → Python / Rust → Rust",
            p50_ratio(rows, "features", "Python", "Python"),
        ),
        goal(
            "frame 640×480 p50, Rust → Python / Rust → Rust",
            p50_ratio(rows, "frame", "Rust", "Python"),
        ),
        goal(
            "frame 640×480 p50, Python → Python / Rust → Rust",
            p50_ratio(rows, "frame", "Python", "Python"),
        ),
    ];
    if let Some(l) = row(rows, "frame", "Rust", "Python") {
        figures.push(Figure::plain(
            "Python frame read 640×480 (woken → array) p50",
            l.stages.to_hand.p50_us,
            "µs",
        ));
    }
    if let (Some(first), Some(last)) = (sweep.first(), sweep.last()) {
        let flat = flatness(sweep, |s| &s.python);
        figures.push(Figure::with_goal(
            format!(
                "Python frame read p50, {} / {}",
                last.size.replace('x', "×"),
                first.size.replace('x', "×")
            ),
            flat,
            "×",
            &format!("≤ {FLAT_GOAL}"),
            flat <= FLAT_GOAL,
        ));
    }
    figures
}

fn report(a: &Args, rows: &[Row], sweep: &[Size]) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "Write→trigger latency between two processes, {} writes per row, one every {} µs: the writer stamps the \
         sample, the reader\nwakes on the trigger and has the payload in hand (`bbprobe` for Rust, \
         `python_probe.py` on the `whatisthis` package for Python;\nthe same daemon, in one run). *Read* = woken → \
         payload in hand (for Python, the NumPy array over the sample).\n",
        a.count, a.pause_us
    );
    md.push_str(
        "| entry | writer → reader | samples | p50 µs | p90 µs | p99 µs | to daemon p50 | read p50 / p99 | p50 / Rust → \
         Rust |\n|---|---|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for r in rows {
        let l = &r.latency;
        let entry = match r.kind {
            "frame" => "frame 640×480 RGB",
            _ => "features (384 f32)",
        };
        let _ = writeln!(
            md,
            "| {entry} | {} → {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} / {:.1} | {:.2} |",
            r.writer,
            r.reader,
            l.n,
            l.p50_us,
            l.p90_us,
            l.p99_us,
            l.stages.to_daemon.p50_us,
            l.stages.to_hand.p50_us,
            l.stages.to_hand.p99_us,
            p50_ratio(rows, r.kind, r.writer, r.reader)
        );
    }
    let _ = writeln!(
        md,
        "\nGoal: Python's p50 within {RATIO_GOAL}× of Rust → Rust. The Rust writer touches only the first element \
         of its loaned sample;\nPython's `write_frame` copies the whole array into it (921,600 bytes for a frame). \
         Either way the publish stamp is taken\nonce the sample is filled, so the copy is not in these latencies."
    );
    let _ = writeln!(
        md,
        "\nA frame read at each size: {} writes by the Python writer, one every {} µs, each read by a Rust and a \
         Python reader at once.\n",
        a.sweep_count, a.sweep_pause_us
    );
    md.push_str(
        "| frame | bytes | Rust read p50 / p99 µs | Python read p50 / p99 µs | Rust total p50 µs | Python total p50 µs \
         |\n|---|---:|---:|---:|---:|---:|\n",
    );
    for s in sweep {
        let _ = writeln!(
            md,
            "| {} | {} | {:.1} / {:.1} | {:.1} / {:.1} | {:.1} | {:.1} |",
            s.size.replace('x', "×"),
            crate::summary::thousands(i64::try_from(s.bytes).unwrap_or(i64::MAX)),
            s.rust.stages.to_hand.p50_us,
            s.rust.stages.to_hand.p99_us,
            s.python.stages.to_hand.p50_us,
            s.python.stages.to_hand.p99_us,
            s.rust.p50_us,
            s.python.p50_us
        );
    }
    let _ = writeln!(
        md,
        "\nThe Python read at the largest size is {:.2}× the one at the smallest (goal ≤ {FLAT_GOAL}), the Rust \
         read {:.2}×: the array is a view of\nthe sample, never a copy (copying 24.9 MB would take milliseconds). \
         What growth there is both readers share: the writer has just\ncopied the frame through the caches they \
         wake into. The totals hardly move either: the publish stamp is taken after that copy.",
        flatness(sweep, |s| &s.python),
        flatness(sweep, |s| &s.rust)
    );
    md
}
