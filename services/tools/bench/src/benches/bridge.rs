//! What the bridge between two machines costs (issue 24). `scripts/bench bridge` runs, on this one machine, the
//! two paths of the two-machine set (config/two-machines/) — a 640×480 camera frame A→B and a feature vector
//! B→A — three ways, in rounds so that a change of load falls on every case alike:
//!
//! - **one domain**: the camera, the features writer and both readers in one domain (the path without a bridge);
//! - **bridge, raw** and **bridge, JPEG**: domains A and B, each with its daemon and bridge, linked by Zenoh over
//!   127.0.0.1; the camera and the features reader in A, the features writer and the frame reader in B.
//!
//! The camera shows the real photos of `$CACHE/images/skimage` (JPEG sizes mean nothing on a synthetic pattern)
//! at 30 fps; features (384 floats) are written at 30 Hz by `bbprobe bench-write`. Latency is counted from the
//! frame's capture (`captured_ns`, which the bridge carries) and from the features' `frame_captured_ns` to the
//! sample in the reader's hand (`stress subscribe`); one machine has one clock, so the two domains' times
//! compare. Bandwidth is the bridge's own count of message bytes; CPU is the bridges' over the window.

use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use shared::clock;

use super::system::{self, System};
use crate::record::{Figure, Run};

/// The bridge's latency, bandwidth and CPU beside the same paths within one domain.
#[derive(Parser, Debug)]
#[command(name = "bench bridge")]
struct Options {
    /// Seconds measured per case and round.
    #[arg(long, default_value_t = 15.0)]
    seconds: f64,
    /// Rounds of the three cases.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=10))]
    rounds: u32,
    /// JPEG quality of the JPEG case.
    #[arg(long, default_value_t = 90, value_parser = clap::value_parser!(u8).range(1..=100))]
    jpeg: u8,
}

/// Seconds every case runs before its window opens: the bridges link, the readers subscribe.
const WARMUP_S: f64 = 3.0;
/// Frames and feature vectors per second.
const RATE: f64 = 30.0;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Case {
    OneDomain,
    Raw,
    Jpeg,
}

impl Case {
    fn label(self, jpeg: u8) -> String {
        match self {
            Self::OneDomain => "one domain (no bridge)".into(),
            Self::Raw => "bridge, frames raw".into(),
            Self::Jpeg => format!("bridge, frames JPEG {jpeg}"),
        }
    }
}

/// What one case measured.
#[derive(Default)]
struct Measured {
    /// Latency samples, ns, pooled over the rounds: frames (A→B), features (B→A).
    frames: Vec<(u64, u64)>,
    features: Vec<(u64, u64)>,
    /// Message bytes the bridges sent per second: camera, features.
    camera_bps: Vec<f64>,
    features_bps: Vec<f64>,
    /// CPU of each bridge, % of one core: A, B.
    cpu_a: Vec<f64>,
    cpu_b: Vec<f64>,
}

/// Runs the benchmark.
pub fn run(args: &[String]) -> anyhow::Result<Run> {
    let opts = Options::try_parse_from(super::argv("bench bridge", args))?;
    let photos = shared::paths::cache_dir().join("images").join("skimage");
    anyhow::ensure!(
        photos.is_dir(),
        "{} is missing: run scripts/fetch-models",
        photos.display()
    );
    system::build_release(&["blackboardd", "camera", "bridge", "bbprobe", "stress"])?;
    let work = tempfile::tempdir().context("cannot make a folder for the logs")?;
    let load_start = crate::repo::load_average();
    let cases = [Case::OneDomain, Case::Raw, Case::Jpeg];
    let mut measured: Vec<Measured> = cases.iter().map(|_| Measured::default()).collect();
    for round in 0..opts.rounds {
        for (case, m) in cases.iter().zip(measured.iter_mut()) {
            eprintln!(
                "[bench] round {}/{}: {} for {} s…",
                round + 1,
                opts.rounds,
                case.label(opts.jpeg),
                opts.seconds
            );
            let logs = work.path().join(format!("round{round}-{case:?}"));
            measure(&opts, *case, &photos, &logs, m)?;
        }
    }
    let load_end = crate::repo::load_average();
    Ok(summarise(
        &opts,
        args,
        &cases,
        &mut measured,
        (&load_start, &load_end),
    ))
}

/// The bridge's settings file for one side.
fn settings(
    dir: &Path,
    side: &str,
    link: &str,
    port: u16,
    case: Case,
    jpeg: u8,
) -> anyhow::Result<String> {
    let (export, import, endpoint) = if side == "a" {
        let camera = match case {
            Case::Jpeg => format!("{{ key = 'camera', jpeg = {jpeg} }}"),
            _ => "'camera'".to_owned(),
        };
        (camera, "'features'".to_owned(), "listen")
    } else {
        ("'features'".to_owned(), "'camera'".to_owned(), "connect")
    };
    let text = format!(
        "host = 'bench-{side}'\nlink = '{link}'\nexport = [{export}]\nimport = [{import}]\n[zenoh]\nmode = 'peer'\n\
         {endpoint}.endpoints = ['tcp/127.0.0.1:{port}']\n"
    );
    let file = dir.join(format!("bridge-{side}.toml"));
    std::fs::write(&file, text).with_context(|| format!("write {}", file.display()))?;
    Ok(file.display().to_string())
}

/// One case, once.
fn measure(
    opts: &Options,
    case: Case,
    photos: &Path,
    logs: &Path,
    m: &mut Measured,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(logs).with_context(|| format!("create {}", logs.display()))?;
    let mut a = System::new("bra", &logs.join("a"))?;
    let mut b = System::new("brb", &logs.join("b"))?;
    a.start("daemon", "blackboardd", &[])?;
    let bridged = case != Case::OneDomain;
    if bridged {
        b.start("daemon", "blackboardd", &[])?;
    }
    let total = WARMUP_S + opts.seconds + 5.0;
    let fps = RATE.to_string();
    let folder = format!("folder:{}", photos.display());
    a.start(
        "camera",
        "camera",
        &["--source", &folder, "--hold", "0.5", "--fps", &fps],
    )?;
    let count = ((total * RATE) as u64).to_string();
    let pause = ((1e6 / RATE) as u64).to_string();
    let features = [
        "bench-write",
        "--kind",
        "features",
        "--key",
        "features",
        "--count",
        &count,
        "--pause-us",
        &pause,
    ];
    let mut bridges = Vec::new();
    if bridged {
        let port = free_port()?;
        let link = format!("bench/{}", std::process::id());
        let sa = settings(logs, "a", &link, port, case, opts.jpeg)?;
        let sb = settings(logs, "b", &link, port, case, opts.jpeg)?;
        bridges.push(a.start("bridge", "bridge", &["--settings", &sa])?);
        bridges.push(b.start("bridge", "bridge", &["--settings", &sb])?);
        b.start("features", "bbprobe", &features)?;
    } else {
        a.start("features", "bbprobe", &features)?;
    }
    std::thread::sleep(Duration::from_millis(500));
    let t0 = clock::now_ns() + (WARMUP_S * 1e9) as u64;
    let t1 = t0 + (opts.seconds * 1e9) as u64;
    let (start, end) = (t0.to_string(), t1.to_string());
    let subscribe = |keys: &'static str, kind: &'static str| {
        vec![
            "subscribe".to_owned(),
            "--keys".into(),
            keys.into(),
            "--kind".into(),
            kind.into(),
            "--start-ns".into(),
            start.clone(),
            "--end-ns".into(),
            end.clone(),
        ]
    };
    let frames_args = subscribe("camera", "captured");
    let features_args = subscribe("features", "features");
    // Frames are read where they arrive (B), features where they arrive (A).
    let (frame_reader, feature_reader) = if bridged {
        (
            b.start("frames", "stress", &strs(&frames_args))?,
            a.start("features reader", "stress", &strs(&features_args))?,
        )
    } else {
        (
            a.start("frames", "stress", &strs(&frames_args))?,
            a.start("features reader", "stress", &strs(&features_args))?,
        )
    };
    let cpu = if bridged {
        let pa = a.procs.children()[bridges[0]].pid();
        let pb = b.procs.children()[bridges[1]].pid();
        system::cpu_over(&[pa, pb], t0, t1)
    } else {
        Vec::new()
    };
    let (frames_report, features_report) = if bridged {
        let f = system::reports(&mut b.procs, &[frame_reader], t1)?;
        let v = system::reports(&mut a.procs, &[feature_reader], t1)?;
        (f, v)
    } else {
        let mut both = system::reports(&mut a.procs, &[frame_reader, feature_reader], t1)?;
        let v = both.split_off(1.min(both.len()));
        (both, v)
    };
    let (Some(frames_report), Some(features_report)) =
        (frames_report.first(), features_report.first())
    else {
        anyhow::bail!("a reader printed no report (logs in {})", logs.display());
    };
    system::add_hist(&mut m.frames, frames_report);
    system::add_hist(&mut m.features, features_report);
    if let [ca, cb] = cpu[..] {
        m.cpu_a.push(100.0 * ca / opts.seconds);
        m.cpu_b.push(100.0 * cb / opts.seconds);
    }
    if bridged {
        // The bridges' own counts, said when they stop.
        drop(a.procs);
        drop(b.procs);
        let size = |side: &str, key: &str| message_size(&logs.join(side).join("bridge.log"), key);
        if let Some(bytes) = size("a", "camera") {
            m.camera_bps.push(bytes * RATE);
        }
        if let Some(bytes) = size("b", "features") {
            m.features_bps.push(bytes * RATE);
        }
    }
    Ok(())
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// A TCP port nobody listens on now.
fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .context("find a free port")?
        .port())
}

/// The mean message size of `key` from the bridge's closing line "KEY: N sent (B bytes a message), …".
fn message_size(log: &Path, key: &str) -> Option<f64> {
    let text = std::fs::read_to_string(log).ok()?;
    let line = text
        .lines()
        .rev()
        .find(|l| l.contains(&format!("{key}: ")) && l.contains(" sent ("))?;
    let after = line.split(" sent (").nth(1)?;
    after.split(' ').next()?.parse().ok()
}

fn summarise(
    opts: &Options,
    args: &[String],
    cases: &[Case],
    measured: &mut [Measured],
    (load_start, load_end): (&str, &str),
) -> Run {
    let mut md = format!(
        "Two domains on this machine linked by their bridges over Zenoh (TCP on 127.0.0.1), beside the same paths \
         in one domain: a camera on the real photos of `$CACHE/images/skimage` (640×480, {RATE} fps) in A read in B, \
         384-float features written at {RATE} Hz in B read in A. Latency from the frame's capture (and the features' \
         `frame_captured_ns`) to the sample in the reader's hand; {} round(s) of {} s per case, the cases taken in \
         turn each round, samples pooled. Bandwidth: the bridges' message bytes × {RATE}/s. CPU: each bridge \
         process, % of one core.\n\n\
         | case | frame A→B p50 ms | p99 ms | features B→A p50 ms | p99 ms | camera MB/s | features kB/s | bridge A CPU % | bridge B CPU % |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
        opts.rounds, opts.seconds
    );
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let dash = |x: f64, digits: usize| {
        if x.is_nan() {
            "-".to_owned()
        } else {
            format!("{x:.digits$}")
        }
    };
    let mut run = Run::begin(
        "bridge",
        "The bridge between machines (Zenoh)",
        crate::repo::command_line("bridge", args),
    );
    for (case, m) in cases.iter().zip(measured.iter_mut()) {
        let ms = |h: &mut Vec<(u64, u64)>, q: f64| system::quantile(h, q) / 1e6;
        let (f50, f99) = (ms(&mut m.frames, 0.5), ms(&mut m.frames, 0.99));
        let (v50, v99) = (ms(&mut m.features, 0.5), ms(&mut m.features, 0.99));
        md += &format!(
            "| {} | {f50:.2} | {f99:.2} | {v50:.2} | {v99:.2} | {} | {} | {} | {} |\n",
            case.label(opts.jpeg),
            dash(mean(&m.camera_bps) / 1e6, 1),
            dash(mean(&m.features_bps) / 1e3, 1),
            dash(mean(&m.cpu_a), 0),
            dash(mean(&m.cpu_b), 0),
        );
        let name = match case {
            Case::OneDomain => "one domain",
            Case::Raw => "raw",
            Case::Jpeg => "JPEG",
        };
        run.figures
            .push(Figure::plain(format!("frame A→B p50, {name}"), f50, "ms"));
        run.figures.push(Figure::plain(
            format!("features B→A p50, {name}"),
            v50,
            "ms",
        ));
        if *case != Case::OneDomain {
            run.figures.push(Figure::plain(
                format!("camera bandwidth, {name}"),
                mean(&m.camera_bps) / 1e6,
                "MB/s",
            ));
        }
    }
    md += &format!("\nLoad average (1, 5, 15 min) at start {load_start}, at end {load_end}.\n");
    run.report = md;
    run
}
