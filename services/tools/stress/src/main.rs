//! `stress`: the latency stress test of the blackboard (issue 8). `stress run` starts a daemon in a domain of its
//! own, N synthetic `camera` publishers and M subscriber processes, measures every frame's latency from the
//! publisher's stamp to the subscriber holding it (HDR histogram), the frames lost and each process's CPU use,
//! then sends the same frames through a copying transport (Unix domain sockets) for comparison. It prints a
//! markdown table (or JSON), writes a CSV file and PNG plots, and can sweep the number of publishers and the frame
//! size in one run. The other subcommands are the processes it starts.
//!
//! It must never leave a process or a shared-memory file behind — not when a child fails, not on Ctrl-C — and
//! never report a number it did not measure: missing phases are shown as missing.

mod copying;
mod histograms;
mod orchestrate;
mod plan;
mod report;
mod subscriber;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use serde_json::json;
use shared::Domain;

use crate::orchestrate::Setup;
use crate::plan::{Mode, Point, Room, SubscriberKind};
use crate::report::{PointResult, Sweep};

/// Latency stress test of the blackboard with synthetic camera publishers.
#[derive(Parser, Debug)]
#[command(name = "stress", version, about)]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Runs the stress test (what scripts/stress calls).
    Run(RunArgs),
    /// A zero-copy subscriber process (started by `run`).
    Subscribe {
        #[command(flatten)]
        agent: blackboard::AgentArgs,
        #[command(flatten)]
        args: subscriber::SubscribeArgs,
    },
    /// A copying-transport publisher process (started by `run`).
    CopyPublish(copying::PublishArgs),
    /// A copying-transport subscriber process (started by `run`).
    CopySubscribe(copying::SubscribeArgs),
}

/// `stress run` options.
#[derive(clap::Args, Debug)]
struct RunArgs {
    /// Publishers (synthetic `camera` processes).
    #[arg(long, default_value_t = 1)]
    publishers: usize,
    /// Frames per second of each publisher.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Frame size: WxH pixels, or bytes (1K, 64K, 900K, 8M) made into an RGB frame of about 4:3.
    #[arg(long, default_value = "640x480")]
    size: String,
    /// Subscriber processes.
    #[arg(long, default_value_t = 2)]
    subscribers: usize,
    /// Seconds measured per point.
    #[arg(long, default_value_t = 5.0)]
    duration: f64,
    /// Each publisher on its own key, or all on one key at different priorities.
    #[arg(long, value_enum, default_value = "keys")]
    mode: Mode,
    /// Plain readers, or the real perception agent (latency frame capture → features written; the copying
    /// transport has no perception, so it is skipped then).
    #[arg(long, value_enum, default_value = "reader")]
    subscriber: SubscriberKind,
    /// Also measure with each of these numbers of publishers (at --size), e.g. 1,2,4,8.
    #[arg(long)]
    sweep_publishers: Option<String>,
    /// Also measure with each of these frame sizes (with --publishers), e.g. 1K,64K,900K,8M.
    #[arg(long)]
    sweep_sizes: Option<String>,
    /// Print JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Folder for the CSV, JSON and PNG files.
    #[arg(long, default_value = "stress-results")]
    out: PathBuf,
    /// Seconds the publishers run before measuring starts.
    #[arg(long, default_value_t = 1.0)]
    warmup: f64,
    /// Skip the copying transport.
    #[arg(long)]
    no_copy: bool,
    /// Folder holding blackboardd, camera (and perception); default: the folder of this binary.
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Domain to run in; default: stress-<pid>, a domain of its own.
    #[arg(long)]
    domain: Option<String>,
    /// Hold a CPU wake-up latency request of this many µs for the whole run, both transports (Linux PM QoS,
    /// /dev/cpu_dma_latency, needs write access): idle CPUs poll instead of halting. Off by default.
    #[arg(long, value_name = "US")]
    cpu_wake_latency_us: Option<u32>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    blackboard::logging::init("stress");
    let result = match args.command {
        Command::Run(a) => run(a),
        Command::Subscribe { agent, args } => subscribe(&agent, &args),
        Command::CopyPublish(a) => copying::publish(&a),
        Command::CopySubscribe(a) => copying::subscribe(&a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if interrupted(&e) => {
            eprintln!(
                "stress: interrupted; every process stopped and the domain's shared memory removed"
            );
            ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("stress: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Whether the run ended because it was asked to stop (Ctrl-C, SIGTERM).
fn interrupted(e: &anyhow::Error) -> bool {
    matches!(e.downcast_ref(), Some(harness::ChildError::Interrupted))
}

/// A subscriber process: connects like every agent (a stop while it waits for the daemon is a normal end).
fn subscribe(
    agent: &blackboard::AgentArgs,
    args: &subscriber::SubscribeArgs,
) -> anyhow::Result<()> {
    let agent = blackboard::agent::start("stress-subscriber", agent)?;
    match agent.connect_with(|b| b.wait_for_daemon(Some(Duration::from_secs(20))))? {
        Some(space) => subscriber::run(&space, args),
        None => Ok(()),
    }
}

/// The points to measure: the base point, or the sweeps.
fn points(a: &RunArgs) -> anyhow::Result<Vec<(Sweep, Point)>> {
    let base = Point {
        publishers: a.publishers,
        subscribers: a.subscribers,
        fps: a.fps,
        size: plan::parse_size(&a.size)?,
        duration: a.duration,
        mode: a.mode,
        subscriber: a.subscriber,
    };
    let mut out = Vec::new();
    if let Some(list) = &a.sweep_publishers {
        for n in plan::list(list, |s| {
            s.parse::<usize>()
                .with_context(|| format!("--sweep-publishers: {s:?} is not a number"))
        })? {
            out.push((
                Sweep::Publishers,
                Point {
                    publishers: n,
                    ..base
                },
            ));
        }
    }
    if let Some(list) = &a.sweep_sizes {
        for size in plan::list(list, plan::parse_size)? {
            out.push((Sweep::Sizes, Point { size, ..base }));
        }
    }
    if out.is_empty() {
        out.push((Sweep::Single, base));
    }
    Ok(out)
}

fn run(a: RunArgs) -> anyhow::Result<()> {
    let points = points(&a)?;
    if !(a.warmup.is_finite() && a.warmup >= 0.2) {
        anyhow::bail!("--warmup must be at least 0.2 s (got {})", a.warmup);
    }
    let room = Room::read()?;
    for (_, p) in &points {
        plan::check(p, &room)?;
    }
    // Held to the end of the run; the kernel withdraws it when this process ends, however it ends.
    let _wake_latency = a
        .cpu_wake_latency_us
        .map(blackboard::cpu_latency::CpuLatencyRequest::hold)
        .transpose()?;
    // Asked once, the blackboard's stop signal installs its SIGINT/SIGTERM handler: from here on Ctrl-C ends the
    // wait in progress, and the run stops its children and cleans up instead of dying with them running.
    blackboard::signals::termination_requested();
    remove_stale_domains();
    let domain = match &a.domain {
        Some(d) => Domain::new(d)?,
        None => Domain::new(&format!("stress-{}", std::process::id()))?,
    };
    ensure_unused(&domain)?;
    let bin_dir = match &a.bin_dir {
        Some(d) => d.clone(),
        None => std::env::current_exe()
            .context("find this binary")?
            .parent()
            .map(PathBuf::from)
            .context("find the folder of this binary")?,
    };
    let setup = Setup {
        work: orchestrate::work_dir(&domain),
        domain,
        bin_dir,
        warmup: a.warmup,
        no_copy: a.no_copy,
    };
    let measured = measure_all(&setup, &points);
    orchestrate::clean_domain(&setup.domain);
    let results = match measured {
        Ok(r) => {
            let _ = std::fs::remove_dir_all(&setup.work);
            r
        }
        Err(e) => {
            if interrupted(&e) {
                let _ = std::fs::remove_dir_all(&setup.work);
            }
            return Err(e);
        }
    };
    write_results(&a, &results)
}

fn measure_all(setup: &Setup, points: &[(Sweep, Point)]) -> anyhow::Result<Vec<PointResult>> {
    let mut results = Vec::new();
    for (i, (sweep, p)) in points.iter().enumerate() {
        tracing::info!(
            "point {}/{}: {} publishers ({:?}), {} {:?} subscribers, {} frames ({} bytes) at {} fps, {} s",
            i + 1,
            points.len(),
            p.publishers,
            p.mode,
            p.subscribers,
            p.subscriber,
            p.size,
            p.size.bytes(),
            p.fps,
            p.duration
        );
        let load_before = report::load_average();
        let (zero, copy) = orchestrate::measure(setup, p)?;
        let ratio = |f: fn(&histograms::Summary) -> f64| {
            copy.as_ref().and_then(|c| {
                let z = f(&zero.latency);
                (z > 0.0 && c.latency.frames > 0).then(|| f(&c.latency) / z)
            })
        };
        let r = PointResult {
            sweep: *sweep,
            mode: p.mode,
            subscriber: p.subscriber,
            publishers: p.publishers,
            subscribers: p.subscribers,
            fps: p.fps,
            width: p.size.width,
            height: p.size.height,
            bytes: p.size.bytes(),
            duration: p.duration,
            load: (load_before, report::load_average()),
            ratio_p50: ratio(|s| s.p50_us),
            ratio_p99: ratio(|s| s.p99_us),
            zero_copy: zero,
            copying: copy,
        };
        tracing::info!(
            "  zero-copy p50 {:.0} µs p99 {:.0} µs, {} dropped; copying p50 {} µs",
            r.zero_copy.latency.p50_us,
            r.zero_copy.latency.p99_us,
            r.zero_copy.frames.dropped,
            r.copying
                .as_ref()
                .map(|c| format!("{:.0}", c.latency.p50_us))
                .unwrap_or_else(|| "–".into())
        );
        results.push(r);
    }
    Ok(results)
}

fn write_results(a: &RunArgs, results: &[PointResult]) -> anyhow::Result<()> {
    std::fs::create_dir_all(&a.out).with_context(|| format!("create {}", a.out.display()))?;
    let doc = json!({
        "latency_from": "FrameHeader.tag.written_ns (stamped by the publisher once the frame is complete, just \
                         before it is published) to the subscriber holding the frame",
        "cpu_wake_latency_us": a.cpu_wake_latency_us,
        "cores": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        "points": results,
    });
    let json_path = a.out.join("stress.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&doc)?)
        .with_context(|| format!("write {}", json_path.display()))?;
    let csv_path = a.out.join("stress.csv");
    report::csv(results, &csv_path)?;
    let pngs = report::plots(results, &a.out)?;
    if a.json {
        println!("{}", serde_json::to_string(&doc)?);
    } else {
        print!("{}", report::table(results));
    }
    tracing::info!(
        "wrote {}, {}{}",
        json_path.display(),
        csv_path.display(),
        pngs.iter()
            .map(|p| format!(", {}", p.display()))
            .collect::<String>()
    );
    Ok(())
}

/// Refuses a domain that holds a blackboard: the run starts a daemon of its own and removes the domain's files
/// when it ends, which would break a running system or lose its snapshot.
fn ensure_unused(domain: &Domain) -> anyhow::Result<()> {
    blackboard::ipc::remove_leftovers_if_unused(domain);
    let prefix = domain.prefix();
    let in_use = std::fs::read_dir("/dev/shm").is_ok_and(|dir| {
        dir.flatten()
            .any(|e| e.file_name().to_string_lossy().starts_with(&prefix))
    });
    if in_use || domain.root().exists() {
        anyhow::bail!(
            "domain {:?} holds a blackboard (processes running in it, or its files in {}); the stress run needs \
             an empty domain of its own, so pick another --domain or leave it out",
            domain.name(),
            domain.root().display()
        );
    }
    Ok(())
}

/// Cleans the domains of earlier stress runs whose orchestrator is gone (killed with SIGKILL, which no handler
/// sees): their children died with it, but their shared memory stayed.
fn remove_stale_domains() {
    let mut names = std::collections::BTreeSet::new();
    if let Ok(dir) = std::fs::read_dir(shared::domain::user_root()) {
        names.extend(
            dir.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned()),
        );
    }
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for e in dir.flatten() {
            if let Some(domain) = shared::domain::domain_of_file(&e.file_name().to_string_lossy()) {
                names.insert(domain.name().to_owned());
            }
        }
    }
    for name in names {
        let Some(pid) = name
            .strip_prefix("stress-")
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        if std::path::Path::new(&format!("/proc/{pid}")).exists() {
            continue;
        }
        if let Ok(d) = Domain::new(&name) {
            tracing::info!("removing what the stress run of pid {pid} left behind");
            orchestrate::clean_domain(&d);
            let _ = std::fs::remove_dir_all(orchestrate::work_dir(&d));
        }
    }
}
