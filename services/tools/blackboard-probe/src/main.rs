//! `bbprobe`: real client processes that exercise the blackboard, for the multi-process tests and
//! `scripts/bench blackboard`. Each subcommand is one agent-like process; results are JSON lines on stdout.

mod bench;

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use blackboard::{agent, AgentArgs, Space, WriteOptions, WriteOutcome};
use clap::{Parser, Subcommand};
use serde_json::json;
use shared::{clock, Value};

/// Blackboard probe processes for tests and benchmarks.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    common: AgentArgs,
    /// Agent name written as the writer of entries.
    #[arg(long, global = true, default_value = "bbprobe")]
    name: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Writes COUNT integers to KEY as fast as verdicts come; one JSON line per write.
    Hammer {
        #[arg(long)]
        key: String,
        #[arg(long, allow_hyphen_values = true, value_parser = finite)]
        priority: f64,
        /// Validity of each write in seconds (default: none).
        #[arg(long, allow_hyphen_values = true, value_parser = non_negative_secs)]
        validity: Option<f64>,
        #[arg(long)]
        count: u64,
        /// Pause between writes, microseconds.
        #[arg(long, default_value_t = 0)]
        pause_us: u64,
    },
    /// Counts accepted-write triggers of KEY until no trigger came for IDLE_MS; prints {"triggers":N}.
    Count {
        #[arg(long)]
        key: String,
        #[arg(long, default_value_t = 1000)]
        idle_ms: u64,
        /// Give up after this many seconds in all.
        #[arg(long, default_value_t = 120.0)]
        max_seconds: f64,
    },
    /// Writes an increasing counter to KEY every INTERVAL_MS for DURATION seconds, surviving daemon restarts.
    Writer {
        #[arg(long)]
        key: String,
        #[arg(long, default_value_t = 10)]
        interval_ms: u64,
        #[arg(long)]
        duration: f64,
    },
    /// Reads KEY on every trigger for DURATION seconds; reports what it saw and the longest silence.
    Reader {
        #[arg(long)]
        key: String,
        #[arg(long)]
        duration: f64,
    },
    /// Benchmark writer: COUNT payload writes of KIND (features or frame), one every PAUSE_US.
    BenchWrite(bench::WriteArgs),
    /// Benchmark reader: latency from write to trigger wake-up with the sample in hand.
    BenchRead(bench::ReadArgs),
    /// The floor under every trigger, without the blackboard: this process wakes a child of its own COUNT times
    /// through a pipe, one write every PAUSE_US; the child reports the one-way latency.
    WakeFloor(bench::WakeFloorArgs),
    /// Waits on a trigger that never fires for SECONDS and reports the CPU time used.
    Idle {
        #[arg(long, default_value = "idle")]
        key: String,
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
    },
}

fn finite(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        _ => Err(format!("{s:?} is not a finite number")),
    }
}

fn non_negative_secs(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
        _ => Err(format!("{s:?} is not a finite number of seconds ≥ 0")),
    }
}

fn main() -> ExitCode {
    agent::exit("bbprobe", run(Args::parse()))
}

fn run(args: Args) -> anyhow::Result<()> {
    if let Command::WakeFloor(a) = &args.command {
        // It measures what lies beneath the blackboard, so it needs no daemon (nor a domain).
        return bench::wake_floor(a);
    }
    let space = agent::start(&args.name, &args.common)?
        .connect_with(|b| {
            b.wait_for_daemon(Some(Duration::from_secs(20)))
                .request_timeout(Duration::from_secs(5))
        })?
        // A probe asked to stop has measured nothing: that is not success.
        .ok_or(blackboard::Error::Interrupted)?;
    match args.command {
        Command::Hammer {
            key,
            priority,
            validity,
            count,
            pause_us,
        } => hammer(&space, &key, priority, validity, count, pause_us),
        Command::Count {
            key,
            idle_ms,
            max_seconds,
        } => count(&space, &key, idle_ms, max_seconds),
        Command::Writer {
            key,
            interval_ms,
            duration,
        } => writer(&space, &key, interval_ms, duration),
        Command::Reader { key, duration } => reader(&space, &key, duration),
        Command::BenchWrite(a) => bench::write(&space, &a),
        Command::BenchRead(a) => bench::read(&space, &a),
        Command::Idle { key, seconds } => bench::idle(&space, &key, seconds),
        Command::WakeFloor(a) => bench::wake_floor(&a),
    }
}

fn hammer(
    space: &Space,
    key: &str,
    priority: f64,
    validity: Option<f64>,
    count: u64,
    pause_us: u64,
) -> anyhow::Result<()> {
    let options = WriteOptions { validity, priority };
    let base = (priority * 1000.0) as i64 * 1_000_000;
    for i in 0..count {
        let sent_ns = clock::now_ns();
        let outcome = space
            .write_opts(key, &Value::Int(base + i as i64), options)
            .with_context(|| format!("write {i} of {key}"))?;
        let line = match outcome {
            WriteOutcome::Accepted {
                seq,
                written_ns,
                expires_ns,
            } => json!({"priority": priority, "accepted": true, "seq": seq,
                        "written_ns": written_ns, "expires_ns": expires_ns, "sent_ns": sent_ns}),
            WriteOutcome::Refused {
                held_priority,
                held_until_ns,
            } => json!({"priority": priority, "accepted": false, "held_priority": held_priority,
                        "held_until_ns": held_until_ns, "sent_ns": sent_ns}),
        };
        println!("{line}");
        if pause_us > 0 {
            std::thread::sleep(Duration::from_micros(pause_us));
        }
    }
    Ok(())
}

fn count(space: &Space, key: &str, idle_ms: u64, max_seconds: f64) -> anyhow::Result<()> {
    let trigger = space.trigger(key)?;
    println!("{}", json!({"ready": true}));
    let start = Instant::now();
    let mut total = 0u64;
    let mut last = Instant::now();
    let mut started = false;
    while start.elapsed().as_secs_f64() < max_seconds {
        let n = trigger.wait(Duration::from_millis(50))?;
        if n > 0 {
            total += n;
            started = true;
            last = Instant::now();
        } else if started && last.elapsed() >= Duration::from_millis(idle_ms) {
            break;
        }
    }
    println!("{}", json!({"triggers": total}));
    Ok(())
}

fn writer(space: &Space, key: &str, interval_ms: u64, duration: f64) -> anyhow::Result<()> {
    let start = Instant::now();
    let (mut written, mut accepted, mut failed) = (0u64, 0u64, 0u64);
    let mut last_ok = Instant::now();
    let mut longest_gap = Duration::ZERO;
    let mut i = 0i64;
    while start.elapsed().as_secs_f64() < duration {
        i += 1;
        written += 1;
        match space.write(key, i) {
            Ok(o) if o.accepted() => {
                accepted += 1;
                longest_gap = longest_gap.max(last_ok.elapsed());
                last_ok = Instant::now();
            }
            Ok(_) => {}
            Err(e) => {
                failed += 1;
                eprintln!("bbprobe writer: {e}");
            }
        }
        std::thread::sleep(Duration::from_millis(interval_ms));
    }
    println!(
        "{}",
        json!({"pid": std::process::id(), "written": written, "accepted": accepted, "failed": failed,
               "longest_gap_ms": longest_gap.as_secs_f64() * 1e3, "last": i})
    );
    Ok(())
}

fn reader(space: &Space, key: &str, duration: f64) -> anyhow::Result<()> {
    let trigger = space.trigger(key)?;
    println!("{}", json!({"ready": true}));
    let start = Instant::now();
    let (mut wakes, mut reads) = (0u64, 0u64);
    let mut last_value = 0i64;
    let mut decreasing = 0u64;
    let mut last_seen = Instant::now();
    let mut longest_gap = Duration::ZERO;
    while start.elapsed().as_secs_f64() < duration {
        if trigger.wait(Duration::from_millis(50))? == 0 {
            continue;
        }
        wakes += 1;
        if let Some(Value::Int(v)) = space.read(key)? {
            reads += 1;
            if v < last_value {
                decreasing += 1;
            }
            last_value = v;
            longest_gap = longest_gap.max(last_seen.elapsed());
            last_seen = Instant::now();
        }
    }
    println!(
        "{}",
        json!({"pid": std::process::id(), "wakes": wakes, "reads": reads, "last": last_value,
               "decreasing": decreasing, "longest_gap_ms": longest_gap.as_secs_f64() * 1e3})
    );
    Ok(())
}
