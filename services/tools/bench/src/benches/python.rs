//! The Python package beside the Rust client, in one run: write→trigger latency of a feature entry and a
//! 640×480 frame for every pairing of a Rust and a Python writer and reader (`bbprobe`, and `python_probe.py`
//! beside this file, which takes bbprobe's `bench-write`/`bench-read` options and prints the same JSON), and the
//! cost of reading a frame — woken → array in hand — at sizes from 160×120 to 3840×2160, for a Rust and a Python
//! reader of the same writes: a view of the sample, so flat in its size.
//!
//! The rows that are compared run in rounds, one after another within a round (in reverse order every other
//! round), each with fresh processes: drift in the machine's load, and where the scheduler happens to put a
//! process, then reach every row alike instead of the row that ran last. Every ratio is taken within a round and
//! the median of the rounds' ratios is reported with their range.
//!
//! The package is built in release from this tree for the run (maturin, as `scripts/setup` builds it) and put
//! first on the probe's `PYTHONPATH`, so the run measures this tree's code whatever build the venv holds.

use std::fmt::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;
use clap::Parser;
use harness::TestDomain;
use serde::Deserialize;

use super::blackboard::{self, Latency, Probe};
use crate::record::{Figure, Run};

/// Python's read and write→trigger latency beside the Rust client's.
#[derive(Parser, Debug)]
#[command(name = "bench python")]
struct Args {
    /// Writes per pairing and entry kind, over all rounds.
    #[arg(long, default_value_t = 5000)]
    count: u64,
    /// Microseconds between two writes.
    #[arg(long = "pause-us", default_value_t = 1000)]
    pause_us: u64,
    /// Rounds: each runs every row (and every size of the sweep) with its share of the writes.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..))]
    rounds: u64,
    /// Frame sizes of the read-cost sweep (WxH, comma-separated).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "160x120,640x480,1920x1080,3840x2160"
    )]
    sizes: Vec<String>,
    /// Writes per size in the sweep, over all rounds.
    #[arg(long = "sweep-count", default_value_t = 500)]
    sweep_count: u64,
    /// Microseconds between two writes of the sweep (the Python writer copies a 4K frame in a few ms).
    #[arg(long = "sweep-pause-us", default_value_t = 20_000)]
    sweep_pause_us: u64,
}

/// The goal: Python's p50 within this factor of Rust's.
const RATIO_GOAL: f64 = 2.0;
/// The goal of flatness: a frame read at the largest size at most this factor of one at the smallest.
const FLAT_GOAL: f64 = 1.5;

/// Which client writes or reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Side {
    Rust,
    Python,
}

impl Side {
    fn name(self) -> &'static str {
        match self {
            Side::Rust => "Rust",
            Side::Python => "Python",
        }
    }
}

/// One row of the latency table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Pairing {
    kind: &'static str,
    writer: Side,
    reader: Side,
    /// The writer writes every element (bbprobe's `--fill`), as Python's `write_frame` always does by copying
    /// the array in. Without it bbprobe writes one element, and the frame's 921,600 bytes never pass through
    /// the writer's caches: not the same work as the Python writer's.
    fill: bool,
}

/// Every pairing of each kind, both writers writing every element, and bbprobe's one-element frame write (the
/// `blackboard` benchmark's row) for reference.
const PAIRINGS: [Pairing; 9] = {
    use Side::{Python as P, Rust as R};
    [
        filled("features", R, R),
        filled("features", R, P),
        filled("features", P, R),
        filled("features", P, P),
        filled("frame", R, R),
        filled("frame", R, P),
        filled("frame", P, R),
        filled("frame", P, P),
        Pairing {
            fill: false,
            ..filled("frame", R, R)
        },
    ]
};

/// The pairing of `kind` from `writer` to `reader`, every element written.
const fn filled(kind: &'static str, writer: Side, reader: Side) -> Pairing {
    Pairing {
        kind,
        writer,
        reader,
        fill: true,
    }
}

/// A pairing's runs, one per round.
struct Row {
    pairing: Pairing,
    rounds: Vec<Latency>,
}

/// What `python_probe.py --read-again-to` writes: the second read of each payload, at once after the first.
#[derive(Debug, Deserialize)]
struct Again {
    p50_us: f64,
    p99_us: f64,
}

/// One size of the sweep: the Rust and the Python reader of the same writes, each round.
struct Size {
    size: String,
    bytes: u64,
    rust: Vec<Latency>,
    python: Vec<Latency>,
    again: Vec<Again>,
}

/// The median of some rounds' values and their range.
#[derive(Clone, Copy)]
struct Spread {
    median: f64,
    min: f64,
    max: f64,
}

impl Spread {
    fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let values: Vec<f64> = values.into_iter().filter(|v| v.is_finite()).collect();
        let fold = |init: f64, f: fn(f64, f64) -> f64| values.iter().copied().fold(init, f);
        Self {
            median: stats::median(&values).unwrap_or(f64::NAN),
            min: fold(f64::INFINITY, f64::min),
            max: fold(f64::NEG_INFINITY, f64::max),
        }
    }

    /// "1.23 (1.10–1.40)".
    fn text(self, decimals: usize) -> String {
        format!(
            "{:.d$} ({:.d$}–{:.d$})",
            self.median,
            self.min,
            self.max,
            d = decimals
        )
    }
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
    let python = PythonProbe::build(&dir.path)?;
    let td = TestDomain::new("benchpy");
    let daemon = blackboard::start_daemon(&td, &[], &dir.path.join("daemon.log"))?;
    let load_before = crate::repo::load_average();
    let rows = pairings(&td, &a, &python)?;
    let sweep = sizes(&td, &a, &bytes, &python, &dir.path)?;
    let load_after = crate::repo::load_average();
    blackboard::stop(daemon);
    run.report = report(&a, &rows, &sweep, [&load_before, &load_after]);
    run.figures = figures(&rows, &sweep);
    Ok(run)
}

/// The indices `0..n` in turn, reversed every other round: a row early in one round is late in the next.
fn in_turn(n: usize, round: u64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    if round % 2 == 1 {
        order.reverse();
    }
    order
}

/// Writes per round out of `total`.
fn per_round(total: u64, rounds: u64) -> u64 {
    (total / rounds).max(1)
}

/// Every pairing, round after round.
fn pairings(td: &TestDomain, a: &Args, python: &PythonProbe) -> anyhow::Result<Vec<Row>> {
    let mut rows: Vec<Row> = PAIRINGS
        .iter()
        .map(|&pairing| Row {
            pairing,
            rounds: Vec::new(),
        })
        .collect();
    let count = per_round(a.count, a.rounds);
    let probe = |side| match side {
        Side::Rust => Probe::Rust,
        Side::Python => python.probe(&[]),
    };
    for round in 0..a.rounds {
        eprintln!("[bench] round {} of {}", round + 1, a.rounds);
        for i in in_turn(rows.len(), round) {
            let p = rows[i].pairing;
            let (w, r) = (p.writer.name(), p.reader.name());
            let one = if p.fill { "" } else { "-one" };
            let key = format!("bench-{}-{w}-{r}{one}-{round}", p.kind).to_lowercase();
            let fill: &[&str] = if p.fill { &["--fill"] } else { &[] };
            let (writer, reader) = (probe(p.writer), probe(p.reader));
            let mut got = blackboard::write_and_read(
                td,
                &writer,
                fill,
                &[&reader],
                p.kind,
                &key,
                count,
                a.pause_us,
            )?;
            rows[i].rounds.push(got.pop().context("no reader")?);
        }
    }
    Ok(rows)
}

/// A frame of each size written by Python and read by a Rust and a Python reader at once, round after round.
fn sizes(
    td: &TestDomain,
    a: &Args,
    bytes: &[u64],
    python: &PythonProbe,
    dir: &Path,
) -> anyhow::Result<Vec<Size>> {
    let mut sweep: Vec<Size> = a
        .sizes
        .iter()
        .zip(bytes)
        .map(|(size, &bytes)| Size {
            size: size.clone(),
            bytes,
            rust: Vec::new(),
            python: Vec::new(),
            again: Vec::new(),
        })
        .collect();
    let (n, pause) = (per_round(a.sweep_count, a.rounds), a.sweep_pause_us);
    let writer = python.probe(&[]);
    for round in 0..a.rounds {
        eprintln!("[bench] sweep, round {} of {}", round + 1, a.rounds);
        for i in in_turn(sweep.len(), round) {
            let size = sweep[i].size.clone();
            let key = format!("bench-frame-{size}-{round}");
            let again_file = dir.join(format!("again-{size}-{round}.json"));
            let reader =
                python.probe(&["--read-again-to".into(), again_file.display().to_string()]);
            let mut got = blackboard::write_and_read(
                td,
                &writer,
                &["--size", &size],
                &[&Probe::Rust, &reader],
                "frame",
                &key,
                n,
                pause,
            )?;
            let (Some(py), Some(rust)) = (got.pop(), got.pop()) else {
                anyhow::bail!("a reader of the {size} frames gave nothing");
            };
            let text = std::fs::read_to_string(&again_file)
                .with_context(|| format!("the Python reader wrote no {}", again_file.display()))?;
            let again: Again = serde_json::from_str(&text)
                .with_context(|| format!("unexpected {}: {text:?}", again_file.display()))?;
            let s = &mut sweep[i];
            s.rust.push(rust);
            s.python.push(py);
            s.again.push(again);
        }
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
/// this tree and unpacked ahead of the venv's own on `PYTHONPATH`.
struct PythonProbe {
    python: PathBuf,
    script: PathBuf,
    site: PathBuf,
}

impl PythonProbe {
    /// Builds the package into `dir` and unpacks it there.
    fn build(dir: &Path) -> anyhow::Result<Self> {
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
        Ok(Self {
            python,
            script: root.join("services/tools/bench/src/benches/python_probe.py"),
            site,
        })
    }

    /// The probe with `options` ahead of bbprobe's.
    fn probe(&self, options: &[String]) -> Probe {
        let mut args = vec![self.script.display().to_string()];
        args.extend_from_slice(options);
        Probe::Other {
            program: self.python.clone(),
            args,
            env: vec![("PYTHONPATH".to_owned(), self.site.display().to_string())],
        }
    }
}

/// The row of `pairing`.
fn row(rows: &[Row], pairing: Pairing) -> Option<&Row> {
    rows.iter().find(|r| r.pairing == pairing)
}

/// The row a pairing's ratio is taken against: Rust → Rust of its kind, every element written.
fn reference(pairing: Pairing) -> Pairing {
    Pairing {
        writer: Side::Rust,
        reader: Side::Rust,
        fill: true,
        ..pairing
    }
}

/// `a / b`, or NaN without a positive `b`.
fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 {
        a / b
    } else {
        f64::NAN
    }
}

/// A pairing's p50 over its reference's, round by round.
fn p50_ratio(rows: &[Row], pairing: Pairing) -> Spread {
    let (Some(r), Some(base)) = (row(rows, pairing), row(rows, reference(pairing))) else {
        return Spread::of([]);
    };
    Spread::of(
        r.rounds
            .iter()
            .zip(&base.rounds)
            .map(|(r, b)| ratio(r.p50_us, b.p50_us)),
    )
}

/// A figure of `value` against the goal `≤ goal`.
fn goal_figure(name: String, value: f64, goal: f64) -> Figure {
    Figure::with_goal(name, value, "×", &format!("≤ {goal}"), value <= goal)
}

/// A quantity of the sweep at the largest size over the smallest, round by round.
fn flatness(sweep: &[Size], value: impl Fn(&Size, usize) -> f64) -> Spread {
    let (Some(first), Some(last)) = (sweep.first(), sweep.last()) else {
        return Spread::of([]);
    };
    let rounds = first.python.len().min(last.python.len());
    Spread::of((0..rounds).map(|i| ratio(value(last, i), value(first, i))))
}

/// The Python reader's read (woken → array) in round `i`.
fn python_read(s: &Size, i: usize) -> f64 {
    s.python[i].stages.to_hand.p50_us
}

fn rust_read(s: &Size, i: usize) -> f64 {
    s.rust[i].stages.to_hand.p50_us
}

fn python_again(s: &Size, i: usize) -> f64 {
    s.again[i].p50_us
}

/// "3840×2160 / 160×120".
fn size_span(sweep: &[Size]) -> String {
    match (sweep.first(), sweep.last()) {
        (Some(first), Some(last)) => format!(
            "{} / {}",
            last.size.replace('x', "×"),
            first.size.replace('x', "×")
        ),
        _ => String::new(),
    }
}

fn figures(rows: &[Row], sweep: &[Size]) -> Vec<Figure> {
    use Side::{Python, Rust};
    let ratio_figure = |name: &str, p: Pairing| {
        goal_figure(name.to_owned(), p50_ratio(rows, p).median, RATIO_GOAL)
    };
    let mut figures = vec![
        ratio_figure(
            "features p50, Python → Python / Rust → Rust",
            filled("features", Python, Python),
        ),
        ratio_figure(
            "frame 640×480 p50, Rust → Python / Rust → Rust",
            filled("frame", Rust, Python),
        ),
        ratio_figure(
            "frame 640×480 p50, Python → Python / Rust → Rust",
            filled("frame", Python, Python),
        ),
    ];
    if let Some(r) = row(rows, filled("frame", Rust, Python)) {
        figures.push(Figure::plain(
            "Python frame read 640×480 (woken → array) p50",
            Spread::of(r.rounds.iter().map(|l| l.stages.to_hand.p50_us)).median,
            "µs",
        ));
    }
    if !sweep.is_empty() {
        let span = size_span(sweep);
        figures.push(goal_figure(
            format!("Python frame read p50, {span}"),
            flatness(sweep, python_read).median,
            FLAT_GOAL,
        ));
        figures.push(Figure::plain(
            format!("Python frame read again (warm) p50, {span}"),
            flatness(sweep, python_again).median,
            "×",
        ));
    }
    figures
}

/// The median over rounds of one quantity of a row.
fn med(r: &Row, value: impl Fn(&Latency) -> f64) -> f64 {
    Spread::of(r.rounds.iter().map(value)).median
}

fn report(a: &Args, rows: &[Row], sweep: &[Size], load: [&str; 2]) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "Write→trigger latency between two processes: the writer stamps the sample, the reader wakes on the \
         trigger and has the payload\nin hand (`bbprobe` for Rust, `python_probe.py` on the `whatisthis` package \
         for Python; the same daemon, in one run). *Read* = woken →\npayload in hand (for Python, the NumPy array \
         over the sample); neither reader touches the elements. {} rounds of {} writes per row, one\nevery {} µs: \
         in each round every row runs once with fresh processes, in reverse order every other round. Each figure \
         is the\nmedian over the rounds of that round's value (its range in brackets); a ratio is taken within \
         each round. Load average\n(1, 5, 15 min) {} at the start, {} at the end.\n",
        a.rounds,
        per_round(a.count, a.rounds),
        a.pause_us,
        load[0],
        load[1]
    );
    md.push_str(
        "| entry | writer → reader | samples | p50 µs (range) | p90 µs | p99 µs | to daemon p50 | read p50 / p99 | \
         p50 / Rust → Rust (range) |\n|---|---|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for r in rows {
        let p = r.pairing;
        let entry = match (p.kind, p.fill) {
            ("frame", true) => "frame 640×480 RGB",
            ("frame", false) => "frame 640×480 RGB, Rust writer writes one element",
            _ => "features (384 f32)",
        };
        let samples: u64 = r.rounds.iter().map(|l| l.n).sum();
        let _ = writeln!(
            md,
            "| {entry} | {} → {} | {samples} | {} | {:.1} | {:.1} | {:.1} | {:.1} / {:.1} | {} |",
            p.writer.name(),
            p.reader.name(),
            Spread::of(r.rounds.iter().map(|l| l.p50_us)).text(1),
            med(r, |l| l.p90_us),
            med(r, |l| l.p99_us),
            med(r, |l| l.stages.to_daemon.p50_us),
            med(r, |l| l.stages.to_hand.p50_us),
            med(r, |l| l.stages.to_hand.p99_us),
            p50_ratio(rows, p).text(2)
        );
    }
    let _ = writeln!(
        md,
        "\nGoal: Python's p50 within {RATIO_GOAL}× of Rust → Rust. Every writer writes the whole payload into its \
         loaned sample, as a camera does:\nPython's `write_frame` copies the array in (921,600 bytes for a frame), \
         bbprobe runs with `--fill`. The publish stamp is taken once\nthe sample is full, so the copy itself is not \
         in these latencies; what it leaves in the caches is. The last row is bbprobe's\none-element write (the \
         `blackboard` benchmark's), against the same reference."
    );
    sweep_report(&mut md, a, sweep);
    md
}

fn sweep_report(md: &mut String, a: &Args, sweep: &[Size]) {
    let _ = writeln!(
        md,
        "\nA frame read at each size: {} rounds of {} writes by the Python writer, one every {} µs, each read by a \
         Rust and a Python reader at\nonce. *Read again* = the Python reader reads the same payload a second time \
         at once: the same code, warm.\n",
        a.rounds,
        per_round(a.sweep_count, a.rounds),
        a.sweep_pause_us
    );
    md.push_str(
        "| frame | bytes | Rust read p50 / p99 µs | Python read p50 / p99 µs | Python read again p50 / p99 µs | Rust \
         total p50 µs | Python total p50 µs |\n|---|---:|---:|---:|---:|---:|---:|\n",
    );
    for s in sweep {
        let m = |v: Vec<f64>| Spread::of(v).median;
        let stage = |ls: &[Latency], f: fn(&Latency) -> f64| m(ls.iter().map(f).collect());
        let _ = writeln!(
            md,
            "| {} | {} | {:.1} / {:.1} | {:.1} / {:.1} | {:.1} / {:.1} | {:.1} | {:.1} |",
            s.size.replace('x', "×"),
            crate::summary::thousands(i64::try_from(s.bytes).unwrap_or(i64::MAX)),
            stage(&s.rust, |l| l.stages.to_hand.p50_us),
            stage(&s.rust, |l| l.stages.to_hand.p99_us),
            stage(&s.python, |l| l.stages.to_hand.p50_us),
            stage(&s.python, |l| l.stages.to_hand.p99_us),
            m(s.again.iter().map(|g| g.p50_us).collect()),
            m(s.again.iter().map(|g| g.p99_us).collect()),
            stage(&s.rust, |l| l.p50_us),
            stage(&s.python, |l| l.p50_us),
        );
    }
    let _ = writeln!(
        md,
        "\n{}, p50 (median of the rounds' ratios, range): Python read {} (goal ≤ {FLAT_GOAL}), Rust read {}, \
         Python read again {}.\nThe array is a view of the sample, never a copy (copying 24.9 MB would take \
         milliseconds). The first read after a wake runs on\nwhatever the caches hold: the writer has just copied \
         the frame through them, and the Python read's code and objects are\nmore of what it evicts than the Rust \
         read's. The read again shows the read's own cost at each size.",
        size_span(sweep),
        flatness(sweep, python_read).text(2),
        flatness(sweep, rust_read).text(2),
        flatness(sweep, python_again).text(2)
    );
}
