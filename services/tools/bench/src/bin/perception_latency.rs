//! `perception-latency`: a reader of `features` for `scripts/bench perception` and tests. On every accepted
//! write it records `now − frame_captured_ns` (the frame→features latency across the camera and perception
//! processes) and the gaps in frame numbers, and after `--seconds` prints one JSON line with the percentiles.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use hdrhistogram::Histogram;
use shared::payload::Features;

/// Measure frame→features latency of the `features` key.
#[derive(Parser, Debug)]
#[command(name = "perception-latency", version)]
struct Args {
    /// Key read.
    #[arg(long, default_value = shared::keys::FEATURES)]
    key: String,
    /// Seconds to measure (after the first feature arrived and --warmup passed).
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// Seconds of features ignored first (model warm-up, the first frames).
    #[arg(long, default_value_t = 2.0)]
    warmup: f64,
    /// Give up when no feature came for this many seconds.
    #[arg(long, default_value_t = 60.0)]
    timeout: f64,
    /// Isolation domain; default: $WHATISTHIS_DOMAIN or "default".
    #[arg(long)]
    domain: Option<String>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    blackboard::logging::init("perception-latency");
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("perception-latency: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> anyhow::Result<()> {
    let domain = shared::Domain::resolve(args.domain.as_deref())?;
    let space = blackboard::Space::builder("perception-latency")
        .domain(domain)
        .open()
        .context("cannot connect to the blackboard")?;
    let mut reader = space.payload_reader::<Features>(&args.key)?;
    let trigger = reader.trigger()?;
    let mut hist = Histogram::<u64>::new_with_bounds(1_000, 100_000_000_000, 3)?;
    let mut first: Option<Instant> = None;
    let mut last_heard = Instant::now();
    let mut last_seen: Option<(u64, u64)> = None;
    let (mut n, mut gaps, mut frames_between) = (0u64, 0u64, 0u64);
    let (mut model, mut dim) = (String::new(), 0u32);
    let mut measured_from: Option<Instant> = None;
    loop {
        if measured_from.is_some_and(|t| t.elapsed().as_secs_f64() >= args.seconds) {
            break;
        }
        if last_heard.elapsed().as_secs_f64() > args.timeout {
            anyhow::bail!("no feature vector on `{}` for {} s", args.key, args.timeout);
        }
        if trigger.wait(Duration::from_millis(200))? == 0 {
            continue;
        }
        let Some(view) = reader.latest()? else {
            continue;
        };
        let now = shared::clock::now_ns();
        let h = *view.header();
        if last_seen == Some((h.tag.origin, h.tag.seq)) {
            continue;
        }
        last_heard = Instant::now();
        let start = *first.get_or_insert_with(Instant::now);
        if start.elapsed().as_secs_f64() < args.warmup {
            last_seen = Some((h.tag.origin, h.frame_seq));
            continue;
        }
        measured_from.get_or_insert_with(Instant::now);
        if let Some((origin, seq)) = last_seen {
            if origin == h.tag.origin && h.frame_seq > seq + 1 {
                gaps += 1;
                frames_between += h.frame_seq - seq - 1;
            }
        }
        last_seen = Some((h.tag.origin, h.frame_seq));
        hist.record(
            now.saturating_sub(h.frame_captured_ns)
                .clamp(1_000, 100_000_000_000),
        )?;
        n += 1;
        model = h.model.as_str().to_owned();
        dim = h.dim;
    }
    let secs = measured_from.map_or(0.0, |t| t.elapsed().as_secs_f64());
    let ms = |q: f64| hist.value_at_quantile(q) as f64 / 1e6;
    println!(
        "{}",
        serde_json::json!({
            "model": model, "dim": dim, "n": n, "seconds": secs,
            "features_per_s": if secs > 0.0 { n as f64 / secs } else { 0.0 },
            "p50_ms": ms(0.5), "p90_ms": ms(0.9), "p99_ms": ms(0.99), "max_ms": hist.max() as f64 / 1e6,
            "mean_ms": hist.mean() / 1e6, "gaps": gaps, "frames_skipped": frames_between,
        })
    );
    Ok(())
}
