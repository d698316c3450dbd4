//! `perception`: the perception agent. Wakes on `camera`, takes the newest frame, runs the vision model and
//! writes `features` (validity 0.5 s) zero-copy. With `--bench N` it times the model call instead. Exits 0 on
//! SIGINT/SIGTERM; a model or runtime that cannot be loaded is a clear error and exit status 1.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use blackboard::{agent, AgentArgs};
use clap::Parser;
use perception::{Perceiver, PerceptionOptions};
use shared::keys;
use vision::{FeatureSelect, RgbFrame, RgbImage};

/// The perception agent: newest camera frame in, feature vector out.
#[derive(Parser, Debug)]
#[command(name = "perception", version)]
struct Args {
    /// Vision model: `mobilenetv2-384` (default), `dinov2-s14` (the paper's), any other built-in
    /// (`scripts/eval --select` ranks them; config/models.toml lists them), or one defined in --model-config.
    #[arg(long, default_value = vision::DEFAULT_MODEL)]
    model: String,
    /// Which part of the output becomes the feature: `cls`, `mean-patch` or `token:N` (default: the model's).
    #[arg(long, value_parser = parse_feature)]
    feature: Option<FeatureSelect>,
    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// TOML file with `[[model]]` tables (see config/models.toml) adding models or replacing built-ins.
    #[arg(long, value_name = "FILE")]
    model_config: Option<PathBuf>,
    /// ONNX Runtime library (default: $ORT_DYLIB_PATH, else the cache's lib/libonnxruntime.so.1.32.0).
    #[arg(long, value_name = "FILE")]
    ort_library: Option<PathBuf>,
    /// Key of the frames read.
    #[arg(long, default_value = keys::CAMERA)]
    camera_key: String,
    /// Key of the features written.
    #[arg(long, default_value = keys::FEATURES)]
    features_key: String,
    /// Seconds each feature vector stays valid.
    #[arg(long, default_value_t = const { keys::declared_validity(keys::FEATURES) })]
    validity: f64,
    /// Write priority.
    #[arg(long, default_value_t = 1.0)]
    priority: f64,
    /// Seconds between counter log lines.
    #[arg(long, default_value_t = 5.0)]
    report_every: f64,
    /// Instead of running the agent, time N model calls (batch 1) and print one JSON line.
    #[arg(long, value_name = "N")]
    bench: Option<usize>,
    /// With --bench: the image to time on (default: a synthetic 640×480 frame).
    #[arg(long, value_name = "IMAGE", requires = "bench")]
    bench_image: Option<PathBuf>,
    #[command(flatten)]
    common: AgentArgs,
    /// Scheduling niceness (0–19) to run at: the model would otherwise take every core it can from the
    /// transcriber, whose latency the user hears, while a skipped frame costs nothing (the newest is taken).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(i32).range(0..=19))]
    nice: i32,
}

/// Lowers this process's scheduling priority by `nice`.
fn be_nice(nice: i32) -> anyhow::Result<()> {
    if nice == 0 {
        return Ok(());
    }
    // SAFETY: setpriority(2) on this process (who = 0); no memory is passed.
    let rc = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) };
    if rc != 0 {
        anyhow::bail!(
            "cannot lower perception's priority to nice {nice}: {}",
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

fn parse_feature(s: &str) -> Result<FeatureSelect, String> {
    s.parse()
}

fn main() -> ExitCode {
    agent::exit("perception", run(&Args::parse()))
}

fn run(args: &Args) -> anyhow::Result<()> {
    let program = agent::start("perception", &args.common)?;
    let options = PerceptionOptions {
        model: args.model.clone(),
        feature: args.feature,
        model_config: args.model_config.clone(),
        threads: args.threads,
        ort_library: args.ort_library.clone(),
        camera_key: args.camera_key.clone(),
        features_key: args.features_key.clone(),
        validity: args.validity,
        priority: args.priority,
        report_every: Duration::from_secs_f64(args.report_every.max(0.1)),
    };
    be_nice(args.nice)?;
    // The model first: a missing runtime or a bad model is reported without waiting for the daemon.
    let mut embedder = perception::load_embedder(&options)?;
    if let Some(n) = args.bench {
        return bench(args, &mut embedder, n);
    }
    let Some(space) = program.connect()? else {
        return Ok(());
    };
    let mut perceiver = Perceiver::new(embedder);
    let stats = perception::run(&space, &mut perceiver, &options)?;
    tracing::info!(
        "stopped: {} frames processed, {} dropped, {} failed, {} features written; means: model {:.2} ms, \
         path {:.2} ms, frame→features {:.2} ms",
        stats.processed,
        stats.dropped,
        stats.failed,
        stats.written,
        stats.mean_model_ms(),
        stats.mean_path_ms(),
        stats.mean_latency_ms()
    );
    Ok(())
}

fn bench(args: &Args, embedder: &mut vision::Embedder, n: usize) -> anyhow::Result<()> {
    let image = match &args.bench_image {
        Some(path) => RgbImage::open(path)?,
        None => RgbImage {
            data: (0..640 * 480 * 3).map(|i| (i % 251) as u8).collect(),
            width: 640,
            height: 480,
        },
    };
    let frame = RgbFrame {
        data: &image.data,
        width: image.width,
        height: image.height,
    };
    let t = perception::bench::time_model(embedder, frame, n)?;
    let summary = |s: perception::bench::Summary| serde_json::json!({"p50_ms": s.p50, "p90_ms": s.p90, "mean_ms": s.mean, "min_ms": s.min});
    println!(
        "{}",
        serde_json::json!({
            "model": embedder.spec().name,
            "engine": embedder.spec().execution.to_string(),
            "engine_choice": embedder.engine_choice().to_string(),
            "file": embedder.spec().resolved_path(),
            "dim": embedder.dim(),
            "threads": args.threads,
            "batch": 1,
            "n": t.n,
            "frame": format!("{}x{}", image.width, image.height),
            "model_only": summary(t.model_only),
            "call": summary(t.call),
        })
    );
    Ok(())
}
