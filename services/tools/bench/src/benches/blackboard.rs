//! Cross-process write→trigger latency of the blackboard for a 1,552-byte feature entry and a 921,600-byte frame
//! entry (≥ 10,000 writes each), the CPU use of an idle subscriber, and the floor under both: one process waking
//! another through a pipe.
//!
//! Besides the writes at 1 kHz it runs the feature entry at a camera's pace (one write every 33 ms, where every
//! wake-up finds an idle, cold CPU) with the pipe floor at the same pace, and splits every latency in three stages
//! by the daemon's own stamp on the entry. Where /dev/cpu_dma_latency is writable the whole set runs again with
//! `blackboardd --cpu-wake-latency-us 0`, and once more with the daemon, writer and reader on CPU 0.

use std::fmt::Write;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use harness::{Proc, TestDomain};
use serde::Deserialize;

use crate::record::{Figure, Run};
use crate::summary::thousands;

/// Write→trigger latency of the blackboard between processes, the idle subscriber and the pipe floor.
#[derive(Parser, Debug)]
#[command(name = "bench blackboard")]
struct Args {
    /// Writes per entry kind at the fast pace.
    #[arg(long, default_value_t = 10_000)]
    count: u64,
    /// Microseconds between two writes at the fast pace.
    #[arg(long = "pause-us", default_value_t = 1000)]
    pause_us: u64,
    /// Writes at a camera's pace (one every 33 ms).
    #[arg(long = "slow-count", default_value_t = 300)]
    slow_count: u64,
    /// Seconds the idle subscriber waits.
    #[arg(long = "idle-seconds", default_value_t = 10.0)]
    idle_seconds: f64,
}

/// A camera's pace: one write every 33 ms.
const SLOW_PAUSE_US: u64 = 33_000;

/// `bbprobe bench-read`'s result.
#[derive(Debug, Deserialize)]
pub(super) struct Latency {
    pub n: u64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    pub stages: Stages,
}

/// A latency split by the daemon's stamp on the entry (see [`report`]).
#[derive(Debug, Deserialize)]
pub(super) struct Stages {
    pub to_daemon: Stage,
    pub to_wake: Stage,
    pub to_hand: Stage,
}

#[derive(Debug, Deserialize)]
pub(super) struct Stage {
    pub p50_us: f64,
    pub p99_us: f64,
}

/// What writes or reads in a latency run: `bbprobe`, or another program that takes its `bench-write` and
/// `bench-read` options and prints the same JSON (the Python package's probe, in `bench python`).
pub(super) enum Probe {
    /// `bbprobe`.
    Rust,
    /// `program args…` before bbprobe's options, with `env` added.
    Other {
        program: PathBuf,
        args: Vec<String>,
        env: Vec<(String, String)>,
    },
}

impl Probe {
    fn command(&self, td: &TestDomain) -> Command {
        match self {
            Probe::Rust => td.command("bbprobe"),
            Probe::Other { program, args, env } => {
                let mut c = Command::new(program);
                c.args(args)
                    .envs(env.iter().map(|(k, v)| (k, v)))
                    .env(shared::domain::DOMAIN_ENV, td.name())
                    .stdin(Stdio::null());
                c
            }
        }
    }

    fn name(&self) -> String {
        match self {
            Probe::Rust => "bbprobe".to_owned(),
            Probe::Other { program, args, .. } => {
                format!("{} {}", program.display(), args.join(" "))
            }
        }
    }
}

/// Readers of a run, killed if it ends early.
struct Readers(Vec<(Child, BufReader<ChildStdout>)>);

impl Drop for Readers {
    fn drop(&mut self) {
        for (child, _) in &mut self.0 {
            // Ok without a signal for a child already waited for.
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// `bbprobe wake-floor`'s result.
#[derive(Debug, Deserialize)]
struct Floor {
    p50_us: f64,
    p90_us: f64,
    p99_us: f64,
    max_us: f64,
}

/// `bbprobe idle`'s result.
#[derive(Debug, Deserialize)]
struct Idle {
    wall_s: f64,
    cpu_s: f64,
    cpu_percent: f64,
}

/// One daemon's measurements: both kinds at the fast pace, features at a camera's pace, and the pipe floor at
/// both paces.
struct Set {
    feat: Latency,
    frame: Latency,
    slow: Latency,
    floor: Floor,
    slow_floor: Floor,
}

/// Runs the benchmark with its own command-line options.
pub fn run(args: &[String]) -> anyhow::Result<Run> {
    let a = Args::try_parse_from(super::argv("bench blackboard", args))?;
    let mut run = Run::begin(
        "blackboard",
        "Blackboard latency",
        crate::repo::command_line("blackboard", args),
    );
    super::system::build_release(&["blackboardd", "bbprobe"])?;
    let logs = crate::repo::tempdir("bench-blackboard")?;
    let td = TestDomain::new("benchbb");

    let daemon = start_daemon(&td, &[], &logs.path.join("daemon.log"))?;
    let (feat, frame, slow) = latencies(&td, &a)?;
    eprintln!("[bench] idle subscriber for {} s…", a.idle_seconds);
    let idle: Idle = probe(&td, &["idle", "--seconds", &a.idle_seconds.to_string()])?;
    eprintln!(
        "[bench] the floor: one process waking another through a pipe, {} times…",
        a.count
    );
    let (floor, slow_floor) = floors(&td, &a)?;
    let base = Set {
        feat,
        frame,
        slow,
        floor,
        slow_floor,
    };
    stop(daemon);

    // The same again with the daemon holding a CPU wake-up latency request of 0 µs (idle CPUs poll instead of
    // halting), where this user may make one.
    let (mut qos, mut pinned) = (None, None);
    if dma_latency_writable() {
        let daemon = start_daemon(
            &td,
            &["--cpu-wake-latency-us", "0"],
            &logs.path.join("daemon-qos.log"),
        )?;
        eprintln!("[bench] again with blackboardd --cpu-wake-latency-us 0…");
        qos = Some(set(&td, &a)?);
        stop(daemon);
        // Every process started from here on inherits this process's CPU set.
        match pin_to_cpu0() {
            Ok(()) => {
                let log = logs.path.join("daemon-pinned.log");
                let daemon = start_daemon(&td, &["--cpu-wake-latency-us", "0"], &log)?;
                eprintln!("[bench] again with the daemon, the writer and the reader on CPU 0…");
                pinned = Some(set(&td, &a)?);
                stop(daemon);
            }
            Err(e) => eprintln!("[bench] cannot pin to CPU 0 ({e}): the run on one CPU is skipped"),
        }
    } else {
        eprintln!(
            "[bench] /dev/cpu_dma_latency is not writable here: the run with a wake-up latency request is skipped"
        );
    }

    run.report = report(&a, &base, &idle, qos.as_ref(), pinned.as_ref());
    run.figures = figures(&base, &idle, qos.as_ref());
    Ok(run)
}

/// Starts the daemon with `args`, its log in `log`.
pub(super) fn start_daemon(td: &TestDomain, args: &[&str], log: &Path) -> anyhow::Result<Proc> {
    let mut daemon = td.spawn_logged("blackboardd", args, log);
    // The probes wait for the daemon themselves; this only catches one that cannot start at all.
    std::thread::sleep(Duration::from_millis(200));
    if !daemon.alive() {
        let log_text = std::fs::read_to_string(log).unwrap_or_default();
        anyhow::bail!("blackboardd {} did not start:\n{log_text}", args.join(" "));
    }
    Ok(daemon)
}

pub(super) fn stop(mut daemon: Proc) {
    daemon.terminate(Duration::from_secs(10));
}

/// The three latency runs of one daemon: features and frames at the fast pace, features at a camera's pace.
fn latencies(td: &TestDomain, a: &Args) -> anyhow::Result<(Latency, Latency, Latency)> {
    Ok((
        latency(td, "features", a.count, a.pause_us)?,
        latency(td, "frame", a.count, a.pause_us)?,
        latency(td, "features", a.slow_count, SLOW_PAUSE_US)?,
    ))
}

/// The pipe floor at the fast pace and at a camera's pace.
fn floors(td: &TestDomain, a: &Args) -> anyhow::Result<(Floor, Floor)> {
    let floor = |n: u64, p: u64| {
        probe(
            td,
            &[
                "wake-floor",
                "--count",
                &n.to_string(),
                "--pause-us",
                &p.to_string(),
            ],
        )
    };
    Ok((
        floor(a.count, a.pause_us)?,
        floor(a.slow_count, SLOW_PAUSE_US)?,
    ))
}

fn set(td: &TestDomain, a: &Args) -> anyhow::Result<Set> {
    let (feat, frame, slow) = latencies(td, a)?;
    let (floor, slow_floor) = floors(td, a)?;
    Ok(Set {
        feat,
        frame,
        slow,
        floor,
        slow_floor,
    })
}

/// `count` writes of `kind`, one every `pause_us`, between two `bbprobe`s.
fn latency(td: &TestDomain, kind: &str, count: u64, pause_us: u64) -> anyhow::Result<Latency> {
    let key = format!("bench-{kind}-{pause_us}");
    let mut got = write_and_read(
        td,
        &Probe::Rust,
        &[],
        &[&Probe::Rust],
        kind,
        &key,
        count,
        pause_us,
    )?;
    got.pop().context("no reader")
}

/// `count` writes of `kind` to `key`, one every `pause_us`, by `writer` (with `writer_args` added), each awaited by
/// every one of `readers`: the readers started first, the writer once they all listen. Their results, in order.
#[allow(clippy::too_many_arguments)]
pub(super) fn write_and_read(
    td: &TestDomain,
    writer: &Probe,
    writer_args: &[&str],
    readers: &[&Probe],
    kind: &str,
    key: &str,
    count: u64,
    pause_us: u64,
) -> anyhow::Result<Vec<Latency>> {
    let (n, p) = (count.to_string(), pause_us.to_string());
    eprintln!("[bench] {kind} → {key}: {count} writes, one every {pause_us} µs…");
    let mut running = Readers(Vec::new());
    for reader in readers {
        let mut child = reader
            .command(td)
            .args(["bench-read", "--kind", kind, "--key", key, "--count", &n])
            .stdout(Stdio::piped())
            .spawn()
            .with_context(|| format!("cannot start {}", reader.name()))?;
        let out = BufReader::new(child.stdout.take().context("no stdout")?);
        running.0.push((child, out));
    }
    // Each reader's first line says it listens.
    for ((_, out), reader) in running.0.iter_mut().zip(readers) {
        let mut line = String::new();
        anyhow::ensure!(
            out.read_line(&mut line)? > 0,
            "{} bench-read ({kind}) ended before it listened",
            reader.name()
        );
    }
    let written = writer
        .command(td)
        .args([
            "bench-write",
            "--kind",
            kind,
            "--key",
            key,
            "--count",
            &n,
            "--pause-us",
            &p,
        ])
        .args(writer_args)
        .stderr(Stdio::inherit())
        .output()
        .with_context(|| format!("cannot start {}", writer.name()))?;
    anyhow::ensure!(
        written.status.success(),
        "{} bench-write ({kind}) failed: {}",
        writer.name(),
        String::from_utf8_lossy(&written.stdout)
    );
    // Each reader gives up by itself after 120 s (its --max-seconds).
    let mut results = Vec::new();
    for ((child, out), reader) in running.0.iter_mut().zip(readers) {
        let mut rest = String::new();
        out.read_to_string(&mut rest)?;
        let status = child.wait()?;
        anyhow::ensure!(
            status.success(),
            "{} bench-read ({kind}) failed ({status})",
            reader.name()
        );
        results.push(
            last_json(&rest).with_context(|| format!("{} bench-read ({kind})", reader.name()))?,
        );
    }
    Ok(results)
}

/// Runs `bbprobe ARGS` to the end and reads its last line.
fn probe<T: serde::de::DeserializeOwned>(td: &TestDomain, args: &[&str]) -> anyhow::Result<T> {
    let out = td.run("bbprobe", args);
    anyhow::ensure!(
        out.code == Some(0),
        "bbprobe {} failed: {}",
        args.join(" "),
        out.stderr
    );
    last_json(&out.stdout).with_context(|| format!("bbprobe {}", args.join(" ")))
}

fn last_json<T: serde::de::DeserializeOwned>(out: &str) -> anyhow::Result<T> {
    let line = out
        .lines()
        .rfind(|l| !l.trim().is_empty())
        .context("printed nothing")?;
    serde_json::from_str(line).with_context(|| format!("unexpected output {line:?}"))
}

/// Whether this user may write /dev/cpu_dma_latency (the daemon's `--cpu-wake-latency-us` needs it). Only asks:
/// opening the file would itself make a wake-up latency request.
fn dma_latency_writable() -> bool {
    // SAFETY: access(2) on a NUL-terminated path; it reads nothing else.
    unsafe { libc::access(c"/dev/cpu_dma_latency".as_ptr(), libc::W_OK) == 0 }
}

/// Puts this process, and so every child it starts afterwards, on CPU 0 (what `taskset -c 0` does).
fn pin_to_cpu0() -> std::io::Result<()> {
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET and sched_setaffinity get a valid pointer and its size.
    let ok = unsafe {
        let mut cpus: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(0, &mut cpus);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &cpus) == 0
    };
    if ok {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The goals of the write→trigger latency, µs: the median and the 99th percentile.
const P50_GOAL_US: f64 = 50.0;
const P99_GOAL_US: f64 = 100.0;

/// The headline figures: the unassisted daemon against its targets, the idle subscriber, and with the wake-up
/// latency request where it ran.
fn figures(base: &Set, idle: &Idle, qos: Option<&Set>) -> Vec<Figure> {
    let ratio = ratio(base);
    let mut figures = vec![
        latency_figure("features p50", base.feat.p50_us, P50_GOAL_US),
        latency_figure("features p99", base.feat.p99_us, P99_GOAL_US),
        latency_figure("frame p50", base.frame.p50_us, P50_GOAL_US),
        latency_figure("frame p99", base.frame.p99_us, P99_GOAL_US),
        Figure::with_goal(
            "frame p50 / features p50",
            ratio,
            "×",
            "≤ 1.2",
            ratio <= 1.2,
        ),
        Figure::plain(
            "features p50 at a camera's pace (33 ms)",
            base.slow.p50_us,
            "µs",
        ),
        Figure::plain("pipe floor p50 (one wake-up)", base.floor.p50_us, "µs"),
        Figure::plain("idle subscriber CPU", idle.cpu_percent, "%"),
    ];
    if let Some(q) = qos {
        let with_qos = "daemon with --cpu-wake-latency-us 0";
        figures.push(latency_figure(
            &format!("features p50, {with_qos}"),
            q.feat.p50_us,
            P50_GOAL_US,
        ));
        figures.push(latency_figure(
            &format!("features p99, {with_qos}"),
            q.feat.p99_us,
            P99_GOAL_US,
        ));
    }
    figures
}

/// A latency of `value_us` µs against its goal of at most `goal_us` µs.
fn latency_figure(name: &str, value_us: f64, goal_us: f64) -> Figure {
    Figure::with_goal(
        name,
        value_us,
        "µs",
        &format!("≤ {goal_us} µs"),
        value_us <= goal_us,
    )
}

fn ratio(s: &Set) -> f64 {
    if s.feat.p50_us != 0.0 {
        s.frame.p50_us / s.feat.p50_us
    } else {
        f64::NAN
    }
}

/// The run's markdown: the latency table, the floor, the stages and the idle subscriber.
fn report(a: &Args, base: &Set, idle: &Idle, qos: Option<&Set>, pinned: Option<&Set>) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "Write→trigger latency between two processes, {} writes each (writer stamps the sample, reader wakes on",
        a.count
    );
    md.push_str(
        "the trigger and holds the sample); the frame writer touches only its header, so the difference is the \
         transport.\n\n",
    );
    md.push_str("| entry | bytes | samples | p50 µs | p90 µs | p99 µs | max µs |\n");
    md.push_str("|---|---:|---:|---:|---:|---:|---:|\n");
    let mut rows: Vec<(&str, i64, &Latency)> = vec![
        ("features (384 f32)", 1552, &base.feat),
        ("frame 640×480 RGB", 921_600, &base.frame),
    ];
    if let Some(q) = qos {
        rows.push((
            "features, daemon with `--cpu-wake-latency-us 0`",
            1552,
            &q.feat,
        ));
        rows.push((
            "frame, daemon with `--cpu-wake-latency-us 0`",
            921_600,
            &q.frame,
        ));
    }
    if let Some(p) = pinned {
        rows.push((
            "features, `--cpu-wake-latency-us 0`, all three on CPU 0",
            1552,
            &p.feat,
        ));
        rows.push((
            "frame, `--cpu-wake-latency-us 0`, all three on CPU 0",
            921_600,
            &p.frame,
        ));
    }
    for (name, size, r) in rows {
        let _ = writeln!(
            md,
            "| {name} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} |",
            thousands(size),
            thousands(r.n as i64),
            r.p50_us,
            r.p90_us,
            r.p99_us,
            r.max_us
        );
    }
    let _ = writeln!(
        md,
        "\nFrame p50 / feature p50 = {:.2} (goal ≤ 1.2). Targets: p50 ≤ 50 µs, p99 ≤ 100 µs.",
        ratio(base)
    );
    if qos.is_some() {
        md.push_str(
            "\n`--cpu-wake-latency-us 0` makes the daemon hold a Linux PM QoS request (`/dev/cpu_dma_latency`) while \
             it runs:\nidle CPUs poll instead of halting, so no wake-up waits for a halted vCPU — at the price of idle \
             CPUs that\nstay busy (the host sees both vCPUs at 100 %; on bare metal, power). It is off by default.\n",
        );
    }
    if pinned.is_some() {
        md.push_str(
            "\n*All three on CPU 0*: the daemon, the writer and the reader started with `taskset -c 0` (in a process \
             set:\n`cpus = [0]` on those agents), so each wake-up hands the CPU to a process on the same CPU instead \
             of waking\nthe other one, and the entry's bytes stay in that CPU's caches.\n",
        );
    }
    let f = &base.floor;
    let _ = writeln!(
        md,
        "\nThe floor on this machine (`bbprobe wake-floor`: one process waking another through a pipe, no iceoryx2, \
         same pacing): p50 {:.1} µs, p90 {:.1}, p99 {:.1}, max {:.1}. A write→trigger crosses two such wake-ups \
         (writer → daemon → reader).",
        f.p50_us, f.p90_us, f.p99_us, f.max_us
    );
    md.push_str(
        "\nWhere the time goes, split by the daemon's own stamp on the entry (one clock): *to daemon* = writer's \
         stamp →\naccepted (publish, request, waking the daemon, its decision); *to wake* = accepted → the reader's \
         wait returned\n(table update, trigger, waking the reader); *to hand* = woken → sample in hand (table read, \
         receive).\n\n",
    );
    md.push_str(
        "| run | total p50 µs | to daemon p50 / p99 | to wake p50 / p99 | to hand p50 / p99 | pipe floor p50 / p99 \
         (one wake-up) |\n|---|---:|---:|---:|---:|---:|\n",
    );
    let pause = a.pause_us;
    let mut runs: Vec<(String, &Latency, &Floor)> = vec![
        (
            format!("features, one write every {pause} µs"),
            &base.feat,
            &base.floor,
        ),
        (
            format!("frame, one write every {pause} µs"),
            &base.frame,
            &base.floor,
        ),
        (
            format!(
                "features, one write every 33 ms ({} writes, a camera's pace)",
                a.slow_count
            ),
            &base.slow,
            &base.slow_floor,
        ),
    ];
    for (label, s) in [
        ("with the wake-up latency request", qos),
        ("request + all on CPU 0", pinned),
    ] {
        if let Some(s) = s {
            runs.push((
                format!("{label}: features, every {pause} µs"),
                &s.feat,
                &s.floor,
            ));
            runs.push((
                format!("{label}: frame, every {pause} µs"),
                &s.frame,
                &s.floor,
            ));
            runs.push((
                format!("{label}: features, every 33 ms"),
                &s.slow,
                &s.slow_floor,
            ));
        }
    }
    let cell = |s: &Stage| format!("{:.1} / {:.1}", s.p50_us, s.p99_us);
    for (name, r, fl) in runs {
        let st = &r.stages;
        let _ = writeln!(
            md,
            "| {name} | {:.1} | {} | {} | {} | {:.1} / {:.1} |",
            r.p50_us,
            cell(&st.to_daemon),
            cell(&st.to_wake),
            cell(&st.to_hand),
            fl.p50_us,
            fl.p99_us
        );
    }
    md.push_str(
        "\nAt a camera's pace every wake-up finds an idle CPU whose caches and TLB have gone cold (this VM's vCPUs \
         halt);\nthe pipe floor grows the same way, so the comparison with the floor holds at both paces.\n",
    );
    let _ = writeln!(
        md,
        "\nIdle subscriber: {:.1} ms of CPU in {:.1} s ({:.3} %).",
        idle.cpu_s * 1e3,
        idle.wall_s,
        idle.cpu_percent
    );
    md
}
