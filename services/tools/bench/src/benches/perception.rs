//! The perception agent's model call, side by side with Python onnxruntime on the same model, batch size and
//! threads, for every vision backbone; then the whole frame→features path between processes (camera at 30 fps →
//! perception → `perception-latency` measuring now − frame_captured_ns when each feature vector arrives).
//!
//! The two base models run on `auto` (the table shows the engine it chose on this CPU, and why); the others pin an
//! engine (int8, or bf16 through OpenVINO) and are skipped, saying why, where this CPU does not offer it. Python
//! runs the same file on the same engine (ort_reference.py beside this file). Needs `scripts/fetch-models` first.
//! WHATISTHIS_CPU_FEATURES (e.g. avx2,fma) hides CPU features from the engine selection, as on an AVX2-only CPU.

use std::fmt::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use harness::TestDomain;
use serde::Deserialize;

use crate::record::{Figure, Run};

/// The perception agent's model call against Python onnxruntime, and the frame→features path.
#[derive(Parser, Debug)]
#[command(name = "bench perception")]
struct Args {
    /// Timed calls per measurement.
    #[arg(long, default_value_t = 30)]
    calls: u32,
    /// Seconds of frame→features path per model.
    #[arg(long, default_value_t = 20)]
    seconds: u64,
    /// Threads of the model.
    #[arg(long, default_value_t = 2)]
    threads: u32,
    /// The models, separated by spaces.
    #[arg(
        long,
        default_value = "mobilenetv2-384 dinov2-s14 dinov2-s14-int8 dinov2-s14-bf16 efficientnet-lite0 \
                         efficientnet-lite0-int8 efficientnet-lite0-bf16"
    )]
    models: String,
    /// The camera's frames: synthetic, or the sample photos (folder).
    #[arg(long, default_value = "synthetic", value_parser = ["synthetic", "folder"])]
    source: String,
    /// Only the model call, not the path between processes.
    #[arg(long = "no-path")]
    no_path: bool,
}

/// `perception --bench`'s result.
#[derive(Debug, Deserialize)]
struct AgentCall {
    engine: String,
    #[serde(default)]
    engine_choice: String,
    file: String,
    model_only: Timing,
    call: Timing,
}

#[derive(Debug, Deserialize)]
struct Timing {
    p50_ms: f64,
}

/// `perception-latency`'s result.
#[derive(Debug, Deserialize)]
struct PathLatency {
    features_per_s: f64,
    frames_skipped: u64,
    p50_ms: f64,
    p99_ms: f64,
}

/// One model's call: the agent's and Python's two, or why the model cannot run here.
enum ModelCall {
    Ran {
        agent: AgentCall,
        py_agent: Timing,
        py_default: Timing,
    },
    Skipped(String),
}

/// One model's run of the whole path, and perception's last log line (its means over the run).
struct PathRun {
    model: String,
    latency: PathLatency,
    stopped: String,
}

/// Runs the benchmark with its own command-line options.
pub fn run(args: &[String]) -> anyhow::Result<Run> {
    let a = Args::try_parse_from(super::argv("bench perception", args))?;
    let root = crate::repo::root()?;
    let cache = shared::paths::cache_dir();
    let python = cache.join("venv/bin/python");
    anyhow::ensure!(
        python.is_file(),
        "no Python venv in {}: run scripts/fetch-models",
        cache.join("venv").display()
    );
    let camera_source = match a.source.as_str() {
        "folder" => {
            let photos = cache.join("images/skimage");
            anyhow::ensure!(
                photos.is_dir(),
                "no sample photos in {}: run scripts/fetch-models",
                photos.display()
            );
            format!("folder:{}", photos.display())
        }
        _ => "synthetic".to_owned(),
    };
    let mut run = Run::begin(
        "perception",
        "Perception model call and frame→features path",
        crate::repo::command_line("perception", args),
    );
    super::system::build_release(&["blackboardd", "camera", "perception", "perception-latency"])?;
    let bins = harness::bin_dir();
    let logs = crate::repo::tempdir("bench-perception")?;
    let load_start = crate::repo::load_average();
    let reference = Reference {
        python,
        script: root.join("services/tools/bench/src/benches/ort_reference.py"),
        plugin: cache.join("lib/openvino-ep/libonnxruntime_providers_openvino_plugin.so"),
    };

    let mut calls = Vec::new();
    for model in a.models.split_whitespace() {
        eprintln!(
            "[bench] {model}: model call, {} calls each (Rust agent, Python as the agent, Python defaults)…",
            a.calls
        );
        let call = model_call(&bins.join("perception"), &reference, model, &a, &logs.path)?;
        if let ModelCall::Skipped(why) = &call {
            eprintln!("[bench] {model}: skipped: its engine {why}");
        }
        calls.push((model.to_owned(), call));
    }
    let mut paths = Vec::new();
    if !a.no_path {
        for (model, call) in &calls {
            if matches!(call, ModelCall::Ran { .. }) {
                paths.push(path_run(model, &a, &camera_source, &logs.path)?);
            }
        }
    }
    let load_end = crate::repo::load_average();
    run.report = report(&a, &calls, &paths, &camera_source, &load_start, &load_end);
    run.figures = figures(&calls, &paths);
    Ok(run)
}

/// Python onnxruntime as the reference: its interpreter, the script, and the OpenVINO plugin it registers.
struct Reference {
    python: PathBuf,
    script: PathBuf,
    plugin: PathBuf,
}

fn model_call(
    perception: &Path,
    reference: &Reference,
    model: &str,
    a: &Args,
    logs: &Path,
) -> anyhow::Result<ModelCall> {
    let out = Command::new(perception)
        .args([
            "--model",
            model,
            "--threads",
            &a.threads.to_string(),
            "--bench",
            &a.calls.to_string(),
        ])
        .env("RUST_LOG", "info")
        .output()
        .with_context(|| format!("cannot run {}", perception.display()))?;
    let log = String::from_utf8_lossy(&out.stderr);
    std::fs::write(logs.join(format!("bench-{model}.log")), log.as_bytes())?;
    if !out.status.success() {
        if let Some(at) = log.find("cannot run on this machine") {
            let why = log[at..].split(['—', '\n']).next().unwrap_or_default();
            return Ok(ModelCall::Skipped(why.replace('"', "")));
        }
        anyhow::bail!("perception --bench failed for {model}:\n{log}");
    }
    let agent: AgentCall = serde_json::from_slice(&out.stdout)
        .with_context(|| format!("perception --bench {model}: unexpected output"))?;
    // Python runs the file and engine the agent ran.
    let python = |mode: &str| -> anyhow::Result<Timing> {
        let out = Command::new(&reference.python)
            .arg(&reference.script)
            .args([
                &agent.file,
                &output_of(model),
                &a.calls.to_string(),
                &a.threads.to_string(),
                mode,
            ])
            .arg(&agent.engine)
            .arg(&reference.plugin)
            .output()
            .with_context(|| format!("cannot run {}", reference.python.display()))?;
        anyhow::ensure!(
            out.status.success(),
            "Python onnxruntime failed for {model}:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout)
            .with_context(|| format!("Python onnxruntime {model}: unexpected output"))
    };
    Ok(ModelCall::Ran {
        py_agent: python("agent")?,
        py_default: python("default")?,
        agent,
    })
}

/// The model's feature output, as the built-in registry names it (a name it does not know: DINOv2's `cls`).
fn output_of(model: &str) -> String {
    vision::ModelRegistry::builtin()
        .select(model)
        .map_or_else(|_| "cls".to_owned(), |spec| spec.output)
}

/// The model's goal for one call, in ms.
fn goal_ms(model: &str) -> f64 {
    if model.starts_with("dinov2") {
        40.0
    } else {
        4.0
    }
}

/// Camera at 30 fps → perception → `perception-latency` for `--seconds`, in a domain of its own per model (the
/// daemon's shared-memory names grow with the domain's name; see shared::domain).
fn path_run(model: &str, a: &Args, camera_source: &str, logs: &Path) -> anyhow::Result<PathRun> {
    eprintln!(
        "[bench] {model}: frame→features path, camera {camera_source} 640x480 at 30 fps, {} s…",
        a.seconds
    );
    let td = TestDomain::new("perc");
    let log = |what: &str| logs.join(format!("{what}-{model}.log"));
    let mut daemon = td.spawn_logged("blackboardd", &[], &log("daemon"));
    std::thread::sleep(Duration::from_millis(500));
    if !daemon.alive() {
        anyhow::bail!(
            "blackboardd did not start ({model}):\n{}",
            read(&log("daemon"))
        );
    }
    let threads = a.threads.to_string();
    let mut perception = td.spawn_logged(
        "perception",
        &[
            "--model",
            model,
            "--threads",
            &threads,
            "--report-every",
            "1000",
        ],
        &log("perception"),
    );
    let mut camera = td.spawn_logged(
        "camera",
        &[
            "--source",
            camera_source,
            "--size",
            "640x480",
            "--fps",
            "30",
        ],
        &log("camera"),
    );
    // Bounded: the reader waits for the daemon forever, and a run must end even if an agent died.
    let mut reader = td.spawn_piped(
        "perception-latency",
        &["--seconds", &a.seconds.to_string(), "--warmup", "3"],
    );
    let (code, out) = reader.finish(Duration::from_secs(a.seconds + 120));
    let latency = match code {
        Some(0) => serde_json::from_str::<PathLatency>(out.trim())
            .with_context(|| format!("perception-latency ({model}): unexpected output {out:?}")),
        _ => Err(anyhow::anyhow!(
            "no features from perception ({model}):\n{}\n{}",
            read(&log("perception")),
            read(&log("daemon"))
        )),
    };
    camera.terminate(Duration::from_secs(10));
    perception.terminate(Duration::from_secs(10));
    daemon.terminate(Duration::from_secs(10));
    // perception's last log line has its means over the run: model call, path (frame in hand → features
    // accepted) and frame→features.
    let stopped = read(&log("perception"))
        .lines()
        .rfind(|l| l.contains("stopped:"))
        .map(strip_ansi)
        .unwrap_or_default();
    Ok(PathRun {
        model: model.to_owned(),
        latency: latency?,
        stopped,
    })
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_default()
}

/// The line without its terminal colour codes (ESC [ … m).
pub(super) fn strip_ansi(line: &str) -> String {
    let mut out = String::new();
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c == 'm' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// The number in "`word` NUMBER ms" in `text`, e.g. the path mean in perception's "stopped:" line.
fn ms_after(text: &str, word: &str) -> Option<f64> {
    let needle = format!("{word} ");
    text.match_indices(&needle).find_map(|(at, _)| {
        let rest = &text[at + needle.len()..];
        let end = rest
            .find(|c: char| !c.is_ascii_digit() && c != '.')
            .unwrap_or(rest.len());
        if end > 0 && rest[end..].starts_with(" ms") {
            rest[..end].parse().ok()
        } else {
            None
        }
    })
}

/// The headline figures: each model's call against its goal, and its frame→features latency.
fn figures(calls: &[(String, ModelCall)], paths: &[PathRun]) -> Vec<Figure> {
    // A run with CPU features hidden measures another configuration: its figures stand beside the plain ones.
    let switch = std::env::var("WHATISTHIS_CPU_FEATURES")
        .ok()
        .filter(|v| !v.is_empty())
        .map_or_else(String::new, |v| format!(" (WHATISTHIS_CPU_FEATURES={v})"));
    let mut figures = Vec::new();
    for (model, call) in calls {
        if let ModelCall::Ran { agent, .. } = call {
            let (ms, goal) = (agent.call.p50_ms, goal_ms(model));
            figures.push(Figure::with_goal(
                format!("{model} call p50{switch}"),
                ms,
                "ms",
                &format!("≤ {goal} ms"),
                ms <= goal,
            ));
        }
    }
    for p in paths {
        figures.push(Figure::plain(
            format!("{} frame→features p50{switch}", p.model),
            p.latency.p50_ms,
            "ms",
        ));
    }
    figures
}

fn report(
    a: &Args,
    calls: &[(String, ModelCall)],
    paths: &[PathRun],
    source: &str,
    load_start: &str,
    load_end: &str,
) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "Model call, batch 1, {} threads, {} timed calls each (p50 ms; frames/s = 1000 / p50). Rust = the perception \
         agent's Embedder (`perception --bench`): *model* = session run on a preprocessed input, *call* = \
         `embed_into` on a 640×480 frame (preprocessing included). Python onnxruntime on the same file and output: \
         *as agent* = the agent's session settings (batch fixed to 1, no spinning), *defaults* = onnxruntime's \
         defaults.\n",
        a.threads, a.calls
    );
    md.push_str(
        "| model | engine | Rust model ms | Rust call ms | Rust frames/s | Python as agent ms | Python defaults ms | \
         goal ms |\n|---|---|---:|---:|---:|---:|---:|---:|\n",
    );
    let mut model_p50 = std::collections::HashMap::new();
    let mut choices = Vec::new();
    for (m, call) in calls {
        let goal = goal_ms(m);
        match call {
            ModelCall::Skipped(why) => {
                let _ = writeln!(
                    md,
                    "| {m} | not on this CPU | – | – | – | – | – | ≤ {goal} |"
                );
                choices.push(format!("{m}: skipped, its engine {}", why.trim()));
            }
            ModelCall::Ran {
                agent,
                py_agent,
                py_default,
            } => {
                let (rm, rc) = (agent.model_only.p50_ms, agent.call.p50_ms);
                model_p50.insert(m.as_str(), rm);
                let mut engine = agent.engine.clone();
                if agent.engine_choice.starts_with("engine auto") {
                    engine = format!("auto → {engine}");
                    choices.push(format!("{m}: {}", agent.engine_choice));
                }
                let _ = writeln!(
                    md,
                    "| {m} | {engine} | {rm:.1} | {rc:.1} | {:.1} | {:.1} | {:.1} | ≤ {goal} |",
                    1000.0 / rc,
                    py_agent.p50_ms,
                    py_default.p50_ms
                );
            }
        }
    }
    md.push('\n');
    for c in choices {
        let _ = writeln!(md, "- {c}");
    }
    if !paths.is_empty() {
        let _ = writeln!(
            md,
            "\nWhole path, camera `{source}` 640×480 at 30 fps → perception → reader, {} s per model: frame→features \
             latency = reader's clock at arrival − the frame's capture stamp. *Path* = perception's own mean from \
             frame in hand to features accepted, against the model's own mean in the same run (the camera and the \
             reader share the 2 cores with it, so the model is slower than alone) and against the model call's p50 \
             alone above (goal ≤ 1.2).\n",
            a.seconds
        );
        md.push_str(
            "| model | features/s | frames skipped by sampling | latency p50 ms | p99 ms | path mean ms | model mean \
             ms in the run | path / model in the run | path / model alone | latency p50 / model alone |\n\
             |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
        );
        for p in paths {
            let lat = &p.latency;
            let path_ms = ms_after(&p.stopped, "path").unwrap_or(f64::NAN);
            let run_model = ms_after(&p.stopped, "model").unwrap_or(f64::NAN);
            let base = model_p50.get(p.model.as_str()).copied().unwrap_or(f64::NAN);
            let _ = writeln!(
                md,
                "| {} | {:.1} | {} | {:.1} | {:.1} | {path_ms:.1} | {run_model:.1} | {:.2} | {:.2} | {:.2} |",
                p.model,
                lat.features_per_s,
                lat.frames_skipped,
                lat.p50_ms,
                lat.p99_ms,
                path_ms / run_model,
                path_ms / base,
                lat.p50_ms / base
            );
        }
    }
    let _ = writeln!(
        md,
        "\nLoad average (1, 5, 15 min) at start {load_start}, at end {load_end}; other engineers' builds share the 2 \
         cores, so these are upper bounds."
    );
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_means_are_read_from_perceptions_last_line() {
        let line = "\u{1b}[2mINFO\u{1b}[0m stopped: 600 frames processed, 0 dropped, 0 failed, 600 features \
                    written; means: model 12.34 ms, path 13.5 ms, frame→features 15.00 ms";
        let line = strip_ansi(line);
        assert!(line.starts_with("INFO stopped:"), "{line}");
        assert_eq!(ms_after(&line, "model"), Some(12.34));
        assert_eq!(ms_after(&line, "path"), Some(13.5));
        assert_eq!(ms_after("no numbers here", "path"), None);
    }
}
