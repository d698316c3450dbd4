//! `embed`: prints the feature vector of each image as one JSON line, through the same `vision` crate the
//! perception agent uses — for users, the evaluation and tests. With `--bench N` it times the model call instead.
//!
//! It must never hide a failure: an image it cannot read is reported on stderr with its path and makes the exit
//! status non-zero, while the other images are still embedded.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context};
use clap::{Parser, ValueEnum};
use serde::Serialize;
use vision::{
    Embedder, EmbedderOptions, Execution, FeatureSelect, ModelRegistry, Optimization, RgbImage,
};

/// Print one feature vector per image as a JSON line: {"path", "model", "feature", "dim", "values"}.
///
/// Images that cannot be read or decoded are reported on stderr (naming the file) and skipped; the others are
/// still printed, and the exit status is then 1. A model that cannot be loaded stops everything with status 1.
#[derive(Parser, Debug)]
#[command(name = "embed", version)]
struct Args {
    /// Model to use: a built-in (`dinov2-s14`, `dinov2-s14-int8`, `dinov2-s14-bf16`, `efficientnet-lite0`,
    /// `efficientnet-lite0-int8`, `efficientnet-lite0-bf16`) or one defined in --model-config, optionally with
    /// `@ENGINE` (`auto`, `cpu`, `cpu-int8`, `openvino-bf16`, `openvino-f32`); the built-ins' own engine is `auto`.
    /// Default: the built-in default (`mobilenetv2-384`), or the only model of --model-config.
    #[arg(long)]
    model: Option<String>,

    /// TOML file with `[[model]]` tables (see config/models.toml) adding models or replacing built-ins.
    #[arg(long, value_name = "FILE")]
    model_config: Option<PathBuf>,

    /// Which part of the output becomes the feature: `cls`, `mean-patch` or `token:N` (default: the model's).
    #[arg(long, value_parser = parse_feature)]
    feature: Option<FeatureSelect>,

    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,

    /// ONNX Runtime library (default: $ORT_DYLIB_PATH, else the cache's lib/libonnxruntime.so.1.32.0).
    #[arg(long, value_name = "FILE")]
    ort_library: Option<PathBuf>,

    /// Instead of printing features, time N model calls (batch 1) on the first image, or on a synthetic
    /// 640×480 frame when no image is given, and print ms per frame.
    #[arg(long, value_name = "N")]
    bench: Option<usize>,

    /// Graph optimisation level (for measuring).
    #[arg(long, value_enum, default_value_t = OptLevel::All)]
    opt_level: OptLevel,

    /// Let idle ONNX Runtime threads spin between operators (may lower latency on an idle machine, burns CPU).
    #[arg(long)]
    spin: bool,

    /// Disable ONNX Runtime's memory-pattern planning (for measuring).
    #[arg(long)]
    no_mem_pattern: bool,

    /// Keep the graph's batch dimension dynamic instead of fixing it to 1 (for measuring).
    #[arg(long)]
    dynamic_batch: bool,

    /// Instead of embedding, print for every model (the built-ins and --model-config's) which engines this
    /// machine offers, why the others are not, and which one `auto` takes (each is loaded to find out).
    #[arg(long, conflicts_with_all = ["bench", "images"])]
    engines: bool,

    /// Image files (PNG, JPEG, BMP, GIF, TIFF, WebP, PNM, TGA).
    #[arg(value_name = "IMAGE")]
    images: Vec<PathBuf>,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum OptLevel {
    Disable,
    Basic,
    Extended,
    All,
}

fn parse_feature(s: &str) -> Result<FeatureSelect, String> {
    s.parse()
}

#[derive(Serialize)]
struct Line<'a> {
    path: &'a Path,
    model: &'a str,
    feature: String,
    dim: usize,
    values: &'a [f32],
}

fn main() -> ExitCode {
    blackboard::logging::init_at("embed", "warn");
    blackboard::agent::exit("embed", run(Args::parse()))
}

/// Returns whether every image was embedded.
fn run(args: Args) -> anyhow::Result<bool> {
    if args.engines {
        return engines(&args);
    }
    let mut embedder = load(&args)?;
    if let Some(n) = args.bench {
        bench(&mut embedder, &args, n)?;
        return Ok(true);
    }
    if args.images.is_empty() {
        bail!("no images given; usage: embed [--model NAME] IMAGE...");
    }
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let mut all_ok = true;
    for path in &args.images {
        match embedder.embed_path(path) {
            Ok(values) => {
                let line = Line {
                    path,
                    model: &embedder.spec().name,
                    feature: embedder.spec().feature.to_string(),
                    dim: values.len(),
                    values: &values,
                };
                serde_json::to_writer(&mut out, &line).context("writing to stdout")?;
                out.write_all(b"\n").context("writing to stdout")?;
                out.flush().context("writing to stdout")?;
            }
            Err(e) => {
                eprintln!("embed: {e}");
                all_ok = false;
            }
        }
    }
    Ok(all_ok)
}

/// The table of `--engines`; returns whether every model has an engine that loads.
///
/// Models whose own engine is `auto` get a row per engine (an engine that passes the cheap checks is loaded, to
/// tell "available" from "fails to load") and one for `auto`'s choice; a model that pins its engine gets one row.
fn engines(args: &Args) -> anyhow::Result<bool> {
    let (registry, _) = registry(args)?;
    let cpu = vision::CpuFeatures::detect();
    let options = embedder_options(args);
    println!("CPU: {}", cpu.summary());
    println!(
        "{:<26} {:<14} {:<11} why not / what auto took",
        "model", "engine", "here"
    );
    let row = |model: &str, engine: &str, here: &str, why: &str| {
        println!("{model:<26} {engine:<14} {here:<11} {why}");
    };
    let mut all_ok = true;
    for spec in registry.specs() {
        let engines: Vec<Execution> = match spec.execution {
            Execution::Auto => Execution::ALL
                .into_iter()
                .filter(|e| *e != Execution::Auto)
                .filter(|e| *e != Execution::CpuInt8 || spec.int8_path.is_some())
                .collect(),
            pinned => vec![pinned],
        };
        for engine in engines {
            let pinned = spec.clone().with_engine(engine);
            match vision::engine::availability(&pinned, engine, &cpu) {
                Err(reason) => row(&spec.name, &engine.to_string(), "no", &reason),
                Ok(()) => match Embedder::load(pinned, &options) {
                    Ok(_) => row(&spec.name, &engine.to_string(), "available", ""),
                    Err(e) => row(
                        &spec.name,
                        &engine.to_string(),
                        "no",
                        &format!("fails to load: {e}"),
                    ),
                },
            }
        }
        if spec.execution != Execution::Auto {
            continue;
        }
        match Embedder::load(spec.clone(), &options) {
            Ok(embedder) => {
                let choice = embedder.engine_choice();
                let took = format!("→ {}", choice.engine);
                row(&spec.name, "auto", &took, &choice.to_string());
            }
            Err(e) => {
                all_ok = false;
                row(&spec.name, "auto", "fails", &e.to_string());
            }
        }
    }
    Ok(all_ok)
}

/// The built-in models plus --model-config's, and the config's model when it defines exactly one.
fn registry(args: &Args) -> anyhow::Result<(ModelRegistry, Option<String>)> {
    Ok(match &args.model_config {
        Some(path) => {
            let mut registry = ModelRegistry::builtin();
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            let names = registry
                .add_toml(&text)
                .map_err(|m| anyhow::anyhow!("model config {}: {m}", path.display()))?;
            let only = match names.as_slice() {
                [one] => Some(one.clone()),
                _ => None,
            };
            (registry, only)
        }
        None => (ModelRegistry::builtin(), None),
    })
}

fn embedder_options(args: &Args) -> EmbedderOptions {
    EmbedderOptions {
        threads: args.threads,
        optimization: match args.opt_level {
            OptLevel::Disable => Optimization::Disable,
            OptLevel::Basic => Optimization::Basic,
            OptLevel::Extended => Optimization::Extended,
            OptLevel::All => Optimization::All,
        },
        memory_pattern: !args.no_mem_pattern,
        spinning: args.spin,
        runtime_library: args.ort_library.clone(),
        batch: if args.dynamic_batch { None } else { Some(1) },
        ..EmbedderOptions::default()
    }
}

fn load(args: &Args) -> anyhow::Result<Embedder> {
    let (registry, only) = registry(args)?;
    let name = args
        .model
        .clone()
        .or(only)
        .unwrap_or_else(|| vision::DEFAULT_MODEL.to_owned());
    let mut spec = registry.select(&name)?;
    if let Some(feature) = args.feature {
        spec = spec.with_feature(feature);
    }
    Ok(Embedder::load(spec, &embedder_options(args))?)
}

fn bench(embedder: &mut Embedder, args: &Args, n: usize) -> anyhow::Result<()> {
    if n == 0 {
        bail!("--bench needs at least 1 run");
    }
    let (image, source) = match args.images.first() {
        Some(path) => (RgbImage::open(path)?, path.display().to_string()),
        None => (synthetic_frame(640, 480), "synthetic 640x480".to_owned()),
    };
    let mut input = vec![0.0; embedder.input_len()];
    let mut feature = vec![0.0; embedder.dim()];
    let mut pre_ms = Vec::with_capacity(n);
    let mut model_ms = Vec::with_capacity(n);
    for _ in 0..n {
        let t0 = Instant::now();
        embedder.preprocess(image.frame(), &mut input)?;
        let t1 = Instant::now();
        embedder.embed_preprocessed(&input, 1, &mut feature)?;
        let t2 = Instant::now();
        pre_ms.push((t1 - t0).as_secs_f64() * 1e3);
        model_ms.push((t2 - t1).as_secs_f64() * 1e3);
    }
    let (pre, model) = (Stats::of(&mut pre_ms), Stats::of(&mut model_ms));
    println!(
        "model={} engine={} feature={} threads={} opt={:?} spin={} mem_pattern={} dynamic_batch={} runs={n} input={source}\n  \
         preprocess ms: mean {:.3} p50 {:.3} p99 {:.3}\n  \
         model call ms: mean {:.2} p50 {:.2} p99 {:.2} min {:.2}  ({:.1} frames/s)",
        embedder.spec().name,
        embedder.spec().execution,
        embedder.spec().feature,
        args.threads,
        args.opt_level,
        args.spin,
        !args.no_mem_pattern,
        args.dynamic_batch,
        pre.mean,
        pre.p50,
        pre.p99,
        model.mean,
        model.p50,
        model.p99,
        model.min,
        1e3 / model.mean,
    );
    Ok(())
}

struct Stats {
    mean: f64,
    p50: f64,
    p99: f64,
    min: f64,
}

impl Stats {
    fn of(samples: &mut [f64]) -> Stats {
        samples.sort_by(f64::total_cmp);
        let at = |q: f64| samples[((samples.len() - 1) as f64 * q).round() as usize];
        Stats {
            mean: samples.iter().sum::<f64>() / samples.len() as f64,
            p50: at(0.5),
            p99: at(0.99),
            min: samples[0],
        }
    }
}

/// A frame with structure at several scales, so the resize does real work.
fn synthetic_frame(width: u32, height: u32) -> RgbImage {
    let mut data = Vec::with_capacity((width * height * 3) as usize);
    for y in 0..height {
        for x in 0..width {
            data.extend_from_slice(&[
                (x % 256) as u8,
                (y % 256) as u8,
                ((x / 16 + y / 16) % 2 * 255) as u8,
            ]);
        }
    }
    RgbImage {
        data,
        width,
        height,
    }
}
