//! `bench record-stress`: the stress sweep of issue 8 (`scripts/stress --issue-sweep --record`) as a run of the
//! `stress` benchmark, written from the folder `stress run` filled (stress.json and table.md): what was measured,
//! the table, the two goals and the plots.

use std::fmt::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use serde::Deserialize;

use crate::record::{Figure, Run};
use crate::summary::thousands;

/// Keep a stress sweep in docs/bench/stress.jsonl and rewrite docs/benchmarks.md.
#[derive(Parser, Debug)]
#[command(name = "bench record-stress")]
struct Args {
    /// The folder `stress run --out` wrote (stress.json, table.md).
    #[arg(long)]
    out: PathBuf,
    /// The load average when the sweep started.
    #[arg(long = "load-start")]
    load_start: String,
    /// The plots' suffix in docs/img/stress/ ("-wake0" for a run with a wake-up latency request).
    #[arg(long, default_value = "")]
    suffix: String,
    /// The command line that measured it.
    #[arg(long, default_value = "scripts/stress --issue-sweep --record")]
    command: String,
}

#[derive(Debug, Deserialize)]
struct Sweep {
    points: Vec<Point>,
    cpu_wake_latency_us: Option<u32>,
}

#[derive(Debug, Deserialize)]
struct Point {
    sweep: String,
    publishers: u64,
    fps: f64,
    bytes: u64,
    duration: f64,
    zero_copy: Phase,
    copying: Option<Phase>,
    ratio_p50: Option<f64>,
    ratio_p99: Option<f64>,
}

#[derive(Debug, Deserialize)]
struct Phase {
    latency: Latency,
    #[serde(default)]
    dropped: u64,
    #[serde(default)]
    expected: u64,
}

#[derive(Debug, Deserialize)]
struct Latency {
    p50_us: f64,
    p99_us: f64,
}

/// Records the sweep in `--out`.
pub fn record(args: &[String]) -> anyhow::Result<()> {
    let a = Args::try_parse_from(super::benches::argv("bench record-stress", args))?;
    let json = a.out.join("stress.json");
    let sweep: Sweep = serde_json::from_str(
        &std::fs::read_to_string(&json)
            .with_context(|| format!("cannot read {}", json.display()))?,
    )
    .with_context(|| format!("{}: not a stress run's result", json.display()))?;
    let table_file = a.out.join("table.md");
    let table = std::fs::read_to_string(&table_file)
        .with_context(|| format!("cannot read {}", table_file.display()))?;
    let mut run = Run::begin(
        "stress",
        "Stress: synthetic camera publishers",
        a.command.clone(),
    );
    let (report, figures) = report(
        &sweep,
        &table,
        &a.load_start,
        &crate::repo::load_average(),
        &a.suffix,
    );
    run.report = report;
    run.figures = figures;
    crate::keep(&run)
}

fn report(
    sweep: &Sweep,
    table: &str,
    load_start: &str,
    load_end: &str,
    suffix: &str,
) -> (String, Vec<Figure>) {
    let pts = &sweep.points;
    let by_n: Vec<&Point> = pts.iter().filter(|p| p.sweep == "publishers").collect();
    let by_size: Vec<&Point> = pts.iter().filter(|p| p.sweep == "sizes").collect();
    let mut md = String::new();
    md.push_str(
        "`scripts/stress --issue-sweep`: a daemon of its own, N `camera --source synthetic` processes (each its own \
         key),\nM = 2 subscriber processes waking on the trigger; latency is the frame's `tag.written_ns` (stamped by \
         the\npublisher once the frame is drawn in shared memory, just before it is published) to the subscriber \
         holding it,\nevery frame in an HDR histogram. \"copy\" is the same frames, drawn by the same pattern code, \
         sent as header + pixels over a Unix\ndomain socket per publisher–subscriber pair and read into the \
         subscriber's own buffer (a stand-in for a\nserialising middleware). CPU is % of one core over the window, \
         all processes of a role together.\nThe publisher sweep sends 640×480 RGB frames; the size sweep runs one \
         publisher. Each point measures\n",
    );
    if let Some(first) = pts.first() {
        let _ = writeln!(md, "{} s per transport after a warm-up.", first.duration);
    } else {
        md.push('\n');
    }
    if let Some(wake) = sweep.cpu_wake_latency_us {
        let _ = writeln!(
            md,
            "**With a CPU wake-up latency request of {wake} µs held for the whole run** (`--cpu-wake-latency-us \
             {wake}`,\nLinux PM QoS: idle CPUs poll instead of halting, for both transports alike)."
        );
    }
    let _ = writeln!(
        md,
        "Load average at the start {load_start}, at the end {load_end} (other engineers' builds share the 2 cores).\n"
    );
    md.push_str(table);
    md.push('\n');
    // A sweep under a wake-up latency request measures another configuration: its figures stand beside the plain
    // ones.
    let wake = sweep.cpu_wake_latency_us.map_or_else(String::new, |us| {
        format!(" (wake-up latency request {us} µs)")
    });
    let mut figures = Vec::new();
    if let Some(top) = by_n.iter().max_by_key(|p| p.publishers) {
        let z = &top.zero_copy;
        let ok = z.latency.p99_us <= 1000.0 && z.dropped == 0;
        let _ = writeln!(
            md,
            "Goal 1 — {} publishers at {} fps, p99 ≤ 1 ms and no drops: p99 {:.0} µs, {} dropped of {} → {}.",
            top.publishers,
            top.fps,
            z.latency.p99_us,
            z.dropped,
            z.expected,
            if ok { "met" } else { "NOT met" }
        );
        let name = format!(
            "p99 with {} publishers at {} fps{wake}",
            top.publishers, top.fps
        );
        let p99_ok = z.latency.p99_us <= 1000.0;
        figures.push(Figure::with_goal(
            name,
            z.latency.p99_us,
            "µs",
            "≤ 1 ms",
            p99_ok,
        ));
        let name = format!("frames dropped with {} publishers{wake}", top.publishers);
        figures.push(Figure::with_goal(
            name,
            z.dropped as f64,
            "",
            "none",
            z.dropped == 0,
        ));
    }
    let smallest = by_size.iter().min_by_key(|p| p.bytes);
    let biggest = by_size.iter().max_by_key(|p| p.bytes);
    if let (true, Some(small), Some(big)) = (by_size.len() >= 2, smallest, biggest) {
        let p50 = |p: &Point| p.zero_copy.latency.p50_us;
        let r = p50(big) / p50(small).max(1e-9);
        let _ = writeln!(
            md,
            "Goal 2 — p50 at {} bytes within 1.5× of p50 at {} bytes: {:.0} / {:.0} µs = {r:.2}× → {}.",
            thousands(big.bytes as i64),
            thousands(small.bytes as i64),
            p50(big),
            p50(small),
            if r <= 1.5 { "met" } else { "NOT met" }
        );
        let name = format!(
            "p50 at {} bytes / p50 at {} bytes{wake}",
            thousands(big.bytes as i64),
            thousands(small.bytes as i64)
        );
        figures.push(Figure::with_goal(name, r, "×", "≤ 1.5", r <= 1.5));
        if let (Some(bc), Some(sc)) = (&big.copying, &small.copying) {
            let rc = bc.latency.p50_us / sc.latency.p50_us.max(1e-9);
            let _ = writeln!(
                md,
                "The copying transport's p50 over the same sizes grows {rc:.1}×; at {} bytes its latency is {:.1}× the \
                 zero-copy latency at p50 and {:.1}× at p99 (above 1×: zero-copy is faster).",
                thousands(big.bytes as i64),
                big.ratio_p50.unwrap_or(f64::NAN),
                big.ratio_p99.unwrap_or(f64::NAN)
            );
            if let Some(ratio) = big.ratio_p50 {
                let name = format!(
                    "copying p50 / zero-copy p50 at {} bytes",
                    thousands(big.bytes as i64)
                );
                figures.push(Figure::plain(name, ratio, "×"));
            }
        }
    }
    md.push('\n');
    for name in ["stress-publishers", "stress-sizes"] {
        let _ = writeln!(md, "![{name}{suffix}.png](img/stress/{name}{suffix}.png)");
    }
    (md, figures)
}
