//! Write→trigger latency and idle cost of the blackboard, measured between two real processes.

use std::time::{Duration, Instant};

use blackboard::{Space, WriteOptions};
use clap::{Args, ValueEnum};
use hdrhistogram::Histogram;
use serde_json::json;
use shared::payload::PayloadType;
use shared::{clock, FeatureHeader, Features, Frame, FrameHeader};

/// What a benchmark writes.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Kind {
    /// 384 f32 features (1,536 bytes + header).
    Features,
    /// A 640×480 RGB frame (921,600 bytes).
    Frame,
}

/// What the writer writes and the reader awaits: the same options on both sides.
#[derive(Args, Debug)]
pub struct Stream {
    #[arg(long, value_enum)]
    kind: Kind,
    #[arg(long, default_value = "bench")]
    key: String,
    #[arg(long, default_value_t = 10_000)]
    count: u64,
}

/// `bench-write` options.
#[derive(Args, Debug)]
pub struct WriteArgs {
    #[command(flatten)]
    stream: Stream,
    #[arg(long, default_value_t = 1000)]
    pause_us: u64,
    /// Fill every byte of each payload (measures the fill, not the transport).
    #[arg(long)]
    fill: bool,
}

/// `bench-read` options.
#[derive(Args, Debug)]
pub struct ReadArgs {
    #[command(flatten)]
    stream: Stream,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 120.0)]
    max_seconds: f64,
}

/// `wake-floor` options.
#[derive(Args, Debug)]
pub struct WakeFloorArgs {
    #[arg(long, default_value_t = 5000)]
    count: u64,
    #[arg(long, default_value_t = 1000)]
    pause_us: u64,
    /// Run as the woken child (reads the stamps on stdin).
    #[arg(long, hide = true)]
    child: bool,
}

/// One process waking another through a pipe: what any wake-up between processes costs on this machine, with
/// nothing of iceoryx2 or the daemon in between. A write→trigger crosses two of these (writer → daemon →
/// reader), so its floor is about twice this.
pub fn wake_floor(a: &WakeFloorArgs) -> anyhow::Result<()> {
    use std::io::{Read, Write};
    use std::process::{Command, Stdio};
    if a.child {
        let mut stdin = std::io::stdin().lock();
        let mut hist = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
        let mut stamp = [0u8; 8];
        for _ in 0..a.count {
            stdin.read_exact(&mut stamp)?;
            let lat = clock::now_ns().saturating_sub(u64::from_le_bytes(stamp));
            hist.record(lat.max(1))?;
        }
        let us = |q: f64| hist.value_at_quantile(q) as f64 / 1e3;
        println!(
            "{}",
            json!({"n": hist.len(), "p50_us": us(0.5), "p90_us": us(0.9), "p99_us": us(0.99),
                   "max_us": hist.max() as f64 / 1e3})
        );
        return Ok(());
    }
    let mut child = Command::new(std::env::current_exe()?)
        .args(["wake-floor", "--child", "--count", &a.count.to_string()])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()?;
    let mut pipe = child
        .stdin
        .take()
        .ok_or_else(|| anyhow::anyhow!("no pipe to the child"))?;
    for _ in 0..a.count {
        std::thread::sleep(Duration::from_micros(a.pause_us));
        pipe.write_all(&clock::now_ns().to_le_bytes())?;
    }
    drop(pipe);
    let out = child.wait_with_output()?;
    anyhow::ensure!(
        out.status.success(),
        "the woken child failed: {}",
        out.status
    );
    std::io::stdout().write_all(&out.stdout)?;
    Ok(())
}

/// Writes the benchmark's payloads.
pub fn write(space: &Space, a: &WriteArgs) -> anyhow::Result<()> {
    let start = Instant::now();
    match a.stream.kind {
        Kind::Features => write_kind::<Features>(space, a, 384, |i| {
            (
                FeatureHeader::new(384, i, clock::now_ns(), "bench"),
                i as f32,
            )
        })?,
        Kind::Frame => write_kind::<Frame>(space, a, 640 * 480 * 3, |i| {
            (FrameHeader::rgb(640, 480, i, clock::now_ns()), i as u8)
        })?,
    }
    println!(
        "{}",
        json!({"written": a.stream.count, "seconds": start.elapsed().as_secs_f64()})
    );
    Ok(())
}

/// Writes `a.stream.count` samples of `len` elements; `sample(i)` gives the i-th one's header and the value of its
/// elements (every element with `--fill`, else only the first: the cost of the write, not of the filling).
fn write_kind<P: PayloadType>(
    space: &Space,
    a: &WriteArgs,
    len: usize,
    sample: impl Fn(u64) -> (P::Header, P::Elem),
) -> anyhow::Result<()> {
    let options = WriteOptions {
        validity: Some(1.0),
        priority: 1.0,
    };
    let mut w = space.payload_writer::<P>(&a.stream.key)?;
    for i in 0..a.stream.count {
        w.write_with(len, options, |h, v| {
            let (header, value) = sample(i);
            *h = header;
            if a.fill {
                v.fill(value);
            } else {
                v[0] = value;
            }
        })?;
        std::thread::sleep(Duration::from_micros(a.pause_us));
    }
    Ok(())
}

/// Waits for each write and records how long after the writer stamped it the sample was in hand, until the
/// writer's last sample (seq `count`: a writer numbers its samples from 1) has arrived; writes that came too close
/// together to wake the reader once each are not in the histogram. The total is also split in three stages by the
/// daemon's own stamp on the entry (same clock, CLOCK_MONOTONIC): writer's stamp → accepted by the daemon,
/// accepted → the reader's wait returned, and woken → sample in hand.
pub fn read(space: &Space, a: &ReadArgs) -> anyhow::Result<()> {
    let result = match a.stream.kind {
        Kind::Features => read_kind::<Features>(space, a)?,
        Kind::Frame => read_kind::<Frame>(space, a)?,
    };
    println!("{result}");
    Ok(())
}

fn read_kind<P: PayloadType>(space: &Space, a: &ReadArgs) -> anyhow::Result<serde_json::Value> {
    let new_hist = || Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3);
    let (mut total, mut to_daemon, mut to_wake, mut to_hand) =
        (new_hist()?, new_hist()?, new_hist()?, new_hist()?);
    let start = Instant::now();
    let mut seen = 0u64;
    let mut missing = 0u64;
    let mut last_seq = 0u64;
    let mut r = space.payload_reader::<P>(&a.stream.key)?;
    let t = r.trigger()?;
    println!("{}", json!({"ready": true}));
    while last_seq < a.stream.count && start.elapsed().as_secs_f64() < a.max_seconds {
        if t.wait(Duration::from_millis(100))? == 0 {
            continue;
        }
        let woke = clock::now_ns();
        match r.latest()? {
            Some(v) if P::tag(v.header()).seq != last_seq => {
                let in_hand = clock::now_ns();
                let stamped = P::tag(v.header()).written_ns;
                let accepted = v.entry().written_ns;
                last_seq = P::tag(v.header()).seq;
                total.record(in_hand.saturating_sub(stamped).max(1))?;
                to_daemon.record(accepted.saturating_sub(stamped).max(1))?;
                to_wake.record(woke.saturating_sub(accepted).max(1))?;
                to_hand.record(in_hand.saturating_sub(woke).max(1))?;
                seen += 1;
            }
            Some(_) => {}
            None => missing += 1,
        }
    }
    let us = |h: &Histogram<u64>, q: f64| h.value_at_quantile(q) as f64 / 1e3;
    let stage = |h: &Histogram<u64>| json!({"p50_us": us(h, 0.5), "p90_us": us(h, 0.9), "p99_us": us(h, 0.99), "max_us": h.max() as f64 / 1e3});
    Ok(
        json!({"n": seen, "missing": missing, "p50_us": us(&total, 0.5), "p90_us": us(&total, 0.9),
              "p99_us": us(&total, 0.99), "max_us": total.max() as f64 / 1e3, "mean_us": total.mean() / 1e3,
              "stages": {"to_daemon": stage(&to_daemon), "to_wake": stage(&to_wake), "to_hand": stage(&to_hand)}}),
    )
}

fn cpu_seconds() -> f64 {
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `u` is a valid rusage to fill for this process.
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return f64::NAN;
    }
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

/// An idle subscriber: waits on a trigger nobody writes and reports its own CPU use.
pub fn idle(space: &Space, key: &str, seconds: f64) -> anyhow::Result<()> {
    let t = space.trigger(key)?;
    let before = cpu_seconds();
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < seconds {
        t.wait(Duration::from_secs(1))?;
    }
    let used = cpu_seconds() - before;
    let wall = start.elapsed().as_secs_f64();
    println!(
        "{}",
        json!({"wall_s": wall, "cpu_s": used, "cpu_percent": 100.0 * used / wall})
    );
    Ok(())
}
