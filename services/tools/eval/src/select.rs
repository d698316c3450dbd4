//! `eval --select DIR...`: every built-in model (or those named with `--model`) × feature choice × memory on
//! every folder, ranked by one score.
//!
//! **Score** = the mean over the folders of ½·(one-shot accuracy + incremental accuracy, uncorrected): the two
//! protocols where every question is about a taught object, weighted alike, each folder alike (a folder with
//! more images does not outvote one with fewer).
//!
//! **Cost limit**: a model is eligible only when it embeds at least `--min-fps` frames per second (10 by
//! default) on this machine, with `auto` and the perception agent's settings (2 threads, no spinning), measured
//! in the same run on a 640×480 frame (the camera's size): median of [`TIMED`] calls after [`WARM_UP`]. The
//! measurement is only as quiet as the machine; the table prints its load average beside it.
//!
//! The winner is the best-scoring eligible row of a memory the controller runs (`default`, `paper` and their
//! variants: the `memory` crate's own) whose features have the width the system publishes (`--wire-dim`, 384);
//! `1nn` is the baseline each is held against, ranked beside them but never the winner. The best row of any
//! width is named beside it when it is another. Rows over the cost limit stay in the table, marked.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;
use vision::{Embedder, EmbedderOptions, FeatureSelect, ModelRegistry, ModelSpec, RgbFrame};

use crate::dataset::Dataset;
use crate::judges::MemoryChoice;
use crate::run::{self, Evaluation};
use crate::{Args, Protocol};

/// Calls before the timed ones (graph planning, caches).
pub const WARM_UP: usize = 3;
/// Timed calls; their median is the frame time.
pub const TIMED: usize = 15;
/// The camera's frame size.
const FRAME: (u32, u32) = (640, 480);

/// One model × feature × memory, over every folder: `model`, its `feature` choice and that feature's length
/// `dim`, the `memory`; `fps`, the frames per second on this machine (`auto`, 2 threads; `frames_per_second`
/// in JSON) and the `engine` `auto` took; `per_folder` accuracies (flattened in JSON); the `score` (see the
/// module documentation); whether the model meets the cost limit (`eligible`) and whether the memory is one
/// the controller runs (`deployable`: not the `1nn` baseline).
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub model: String,
    pub feature: String,
    pub dim: usize,
    pub memory: String,
    #[serde(rename = "frames_per_second")]
    pub fps: f64,
    pub engine: String,
    #[serde(flatten)]
    pub per_folder: PerFolder,
    pub score: f64,
    pub eligible: bool,
    pub deployable: bool,
}

/// Accuracies of one row per folder, in the order given (see [`Row`]).
#[derive(Debug, Clone, Default, Serialize)]
pub struct PerFolder {
    /// One-shot accuracy.
    pub one_shot: Vec<f64>,
    /// Incremental accuracy, uncorrected.
    pub incremental: Vec<f64>,
    /// Incremental accuracy correcting the newest class.
    pub corrected: Vec<f64>,
}

/// The whole selection, as written to JSON.
#[derive(Debug, Serialize)]
pub struct Selection {
    /// The folders, as given.
    pub folders: Vec<String>,
    /// The folders' names, the columns' order.
    pub datasets: Vec<String>,
    /// The cost limit in frames per second.
    pub min_fps: f64,
    /// The feature width the winner must have (`None`: any).
    pub wire_dim: Option<usize>,
    /// The machine's 1-minute load average when the costs were measured (`None` where unknown).
    pub load_average: Option<f64>,
    /// How the score is computed.
    pub score: String,
    /// Every row, best score first; eligible rows before the others.
    pub rows: Vec<Row>,
    /// Models or features left out, with the reason.
    pub skipped: Vec<String>,
}

impl Selection {
    /// The best eligible row of a memory the controller runs, of the wire width.
    pub fn winner(&self) -> Option<&Row> {
        self.rows
            .iter()
            .find(|r| r.eligible && r.deployable && self.wire_dim.is_none_or(|d| r.dim == d))
    }

    /// The best eligible row of a memory the controller runs, of any width.
    pub fn best_of_any_width(&self) -> Option<&Row> {
        self.rows.iter().find(|r| r.eligible && r.deployable)
    }
}

/// The feature choices tried for `spec`: CLS, the mean of the patch tokens where the model has tokens, and any
/// the user asked for with `--feature`.
fn features_of(spec: &ModelSpec, asked: &[FeatureSelect]) -> Vec<FeatureSelect> {
    // The tokens are the final block's: a choice of the file's own CLS model only. A variant reading another
    // output (DINOv2's intermediate CLS tokens, their concatenation) would rank the same token feature again,
    // or one of a width its spec does not declare (1536 for `dinov2-s14-cat8-11`, whose load then fails).
    let tokens = spec.tokens_output.is_some() && spec.output == "cls";
    let mut list = vec![FeatureSelect::Cls];
    if tokens {
        list.push(FeatureSelect::MeanPatch);
    }
    for f in asked {
        if !list.contains(f) && (!f.uses_tokens() || tokens) {
            list.push(*f);
        }
    }
    list
}

/// Frames per second of `spec` with `auto`, the agent's settings, and the engine it ran on.
fn measure_cost(spec: &ModelSpec) -> Result<(f64, String)> {
    let mut embedder = Embedder::load(spec.clone(), &EmbedderOptions::default())
        .with_context(|| format!("cannot load vision model `{}`", spec.name))?;
    let (width, height) = FRAME;
    // A smooth gradient: the model's time does not depend on what the frame shows.
    let data: Vec<u8> = (0..height)
        .flat_map(|y| (0..width).flat_map(move |x| [(x % 256) as u8, (y % 256) as u8, 128]))
        .collect();
    let frame = RgbFrame {
        data: &data,
        width,
        height,
    };
    let mut out = vec![0f32; embedder.dim()];
    let mut times = Vec::with_capacity(TIMED);
    for i in 0..WARM_UP + TIMED {
        let start = Instant::now();
        embedder
            .embed_into(frame, &mut out)
            .with_context(|| format!("timing `{}`", spec.name))?;
        if i >= WARM_UP {
            times.push(start.elapsed().as_secs_f64());
        }
    }
    let median = stats::median(&times).context("no timed call")?;
    Ok((1.0 / median, embedder.engine_choice().engine.to_string()))
}

fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// Runs the selection on `folders`.
pub fn select(args: &Args, folders: &[PathBuf]) -> Result<Selection> {
    anyhow::ensure!(!folders.is_empty(), "--select needs at least one folder");
    // A wrong folder is reported before any model is loaded or timed.
    for folder in folders {
        Dataset::open(folder, args.enrol.as_deref(), &args.ask)?;
    }
    let registry = match &args.models_config {
        Some(path) => ModelRegistry::with_file(path)?,
        None => ModelRegistry::builtin(),
    };
    let mut rows = Vec::new();
    let mut skipped = Vec::new();
    let mut datasets = Vec::new();
    let load = load_average();
    let specs: Vec<ModelSpec> = if args.models.is_empty() {
        registry.specs().to_vec()
    } else {
        args.models
            .iter()
            .map(|m| registry.select(m))
            .collect::<Result<_, _>>()?
    };
    for spec in &specs {
        let (fps, engine) = match measure_cost(spec) {
            Ok(cost) => cost,
            Err(e) => {
                let why = format!("{}: {e:#}", spec.name);
                tracing::warn!("{why}; skipped");
                skipped.push(why);
                continue;
            }
        };
        let mut per_model = Args {
            models: vec![spec.name.clone()],
            features: features_of(spec, &args.features),
            protocols: vec![Protocol::OneShot, Protocol::Incremental],
            ..args.clone()
        };
        per_model.select.clear();
        let evaluations: Vec<Evaluation> = folders
            .iter()
            .map(|f| run::evaluate(&per_model, f))
            .collect::<Result<_>>()?;
        if datasets.is_empty() {
            datasets = evaluations.iter().map(|e| e.dataset.clone()).collect();
        }
        skipped.extend(evaluations[0].skipped.iter().cloned());
        let eligible = fps >= args.min_fps;
        for (i, run) in evaluations[0].runs.iter().enumerate() {
            for memory in &args.memories {
                let name = memory.name();
                let mut row = Row {
                    model: run.model.clone(),
                    feature: run.feature.clone(),
                    dim: run.dim,
                    memory: name.to_owned(),
                    fps,
                    engine: engine.clone(),
                    per_folder: PerFolder::default(),
                    score: 0.0,
                    eligible,
                    deployable: *memory != MemoryChoice::OneNn,
                };
                for evaluation in &evaluations {
                    let r = &evaluation.runs[i];
                    let one_shot = r.one_shot.as_ref().and_then(|o| o.get(name));
                    let inc = r.incremental.as_ref();
                    let without = inc.and_then(|c| c.without_correction.get(name));
                    let with = inc.and_then(|c| c.with_correction.get(name));
                    let (Some(o), Some(w), Some(c)) = (one_shot, without, with) else {
                        anyhow::bail!("{}: no result for memory `{name}`", evaluation.path);
                    };
                    row.per_folder.one_shot.push(o.accuracy);
                    row.per_folder.incremental.push(w.mean);
                    row.per_folder.corrected.push(c.mean);
                }
                row.score = score(&row.per_folder.one_shot, &row.per_folder.incremental);
                rows.push(row);
            }
        }
    }
    rows.sort_by(|a, b| {
        b.eligible
            .cmp(&a.eligible)
            .then(b.score.total_cmp(&a.score))
    });
    Ok(Selection {
        folders: folders.iter().map(|f| f.display().to_string()).collect(),
        datasets,
        min_fps: args.min_fps,
        wire_dim: (args.wire_dim > 0).then_some(args.wire_dim),
        load_average: load,
        score: "mean over folders of (one-shot + incremental) / 2".to_owned(),
        rows,
        skipped,
    })
}

/// The mean over folders of the mean of one-shot and incremental accuracy.
pub fn score(one_shot: &[f64], incremental: &[f64]) -> f64 {
    let n = one_shot.len().min(incremental.len());
    if n == 0 {
        return 0.0;
    }
    one_shot
        .iter()
        .zip(incremental)
        .map(|(o, i)| (o + i) / 2.0)
        .sum::<f64>()
        / n as f64
}

/// The ranking as a markdown table, with the winner and the cost limit above it.
pub fn markdown(selection: &Selection) -> String {
    let mut s = String::new();
    let load = selection
        .load_average
        .map_or("unknown".to_owned(), |l| format!("{l:.2}"));
    let _ = writeln!(
        s,
        "Score: {}. Cost limit: ≥ {} frames/s with `auto` (2 threads, 640×480, measured in this run; load \
         average {load}).\n",
        selection.score, selection.min_fps
    );
    let width = selection.wire_dim.map_or(String::new(), |d| {
        format!(" ({d} floats, the width the system publishes)")
    });
    match selection.winner() {
        Some(w) => {
            let _ = writeln!(
                s,
                "**Winner{width}: `{}` / `{}` / `{}`** (score {:.1}, {:.0} frames/s on {}).\n",
                w.model,
                w.feature,
                w.memory,
                100.0 * w.score,
                w.fps,
                w.engine
            );
        }
        None => {
            let _ = writeln!(s, "**No row{width} meets the cost limit.**\n");
        }
    }
    if let (Some(best), Some(w)) = (selection.best_of_any_width(), selection.winner()) {
        if !std::ptr::eq(best, w) {
            let _ = writeln!(
                s,
                "Best of any width: `{}` / `{}` / `{}`, {} floats (score {:.1}).\n",
                best.model,
                best.feature,
                best.memory,
                best.dim,
                100.0 * best.score
            );
        }
    }
    let mut header = "| rank | model | feature | dim | memory | frames/s (engine) |".to_owned();
    let mut rule = "|---:|---|---|---:|---|---:|".to_owned();
    for d in &selection.datasets {
        let _ = write!(header, " {d} one-shot | {d} incremental | {d} corrected |");
        rule.push_str("---:|---:|---:|");
    }
    header.push_str(" score |");
    rule.push_str("---:|");
    let _ = writeln!(s, "{header}\n{rule}");
    for (i, r) in selection.rows.iter().enumerate() {
        let rank = if r.eligible {
            (i + 1).to_string()
        } else {
            "too slow".to_owned()
        };
        let _ = write!(
            s,
            "| {rank} | {} | {} | {} | {} | {:.0} ({}) |",
            r.model, r.feature, r.dim, r.memory, r.fps, r.engine
        );
        let f = &r.per_folder;
        for k in 0..f.one_shot.len() {
            let _ = write!(
                s,
                " {:.1} | {:.1} | {:.1} |",
                100.0 * f.one_shot[k],
                100.0 * f.incremental[k],
                100.0 * f.corrected[k]
            );
        }
        let _ = writeln!(s, " **{:.1}** |", 100.0 * r.score);
    }
    if !selection.skipped.is_empty() {
        let _ = writeln!(s, "\nLeft out:\n");
        for why in &selection.skipped {
            let _ = writeln!(s, "- {why}");
        }
    }
    s
}

/// Writes `select.md` and `select.json` into `out`; returns the markdown.
pub fn write(selection: &Selection, out: &Path) -> Result<String> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let markdown = markdown(selection);
    let json = serde_json::to_string_pretty(selection).context("cannot write JSON")?;
    for (name, text) in [("select.md", &markdown), ("select.json", &json)] {
        let path = out.join(name);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(markdown)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_score_is_the_mean_of_one_shot_and_incremental_over_folders() {
        assert_eq!(score(&[0.8, 0.4], &[0.6, 0.2]), 0.5);
        assert_eq!(score(&[], &[]), 0.0);
    }

    fn row(model: &str, score: f64, eligible: bool) -> Row {
        Row {
            model: model.to_owned(),
            feature: "cls".to_owned(),
            dim: 384,
            memory: "default".to_owned(),
            fps: if eligible { 30.0 } else { 5.0 },
            engine: "cpu".to_owned(),
            per_folder: PerFolder {
                one_shot: vec![score],
                incremental: vec![score],
                corrected: vec![score],
            },
            score,
            eligible,
            deployable: true,
        }
    }

    #[test]
    fn the_winner_is_the_best_row_within_the_cost_limit() {
        let selection = Selection {
            folders: vec!["a".into()],
            datasets: vec!["a".into()],
            min_fps: 10.0,
            wire_dim: Some(384),
            load_average: Some(0.5),
            score: String::new(),
            rows: vec![
                Row {
                    memory: "1nn".to_owned(),
                    deployable: false,
                    ..row("baseline", 0.8, true)
                },
                Row {
                    dim: 1280,
                    ..row("wide", 0.75, true)
                },
                row("fast", 0.7, true),
                row("slow", 0.9, false),
            ],
            skipped: vec!["x: no file".into()],
        };
        assert_eq!(selection.winner().map(|r| r.model.as_str()), Some("fast"));
        let md = markdown(&selection);
        assert!(
            md.contains(
                "**Winner (384 floats, the width the system publishes): `fast` / `cls` / `default`**"
            ),
            "{md}"
        );
        assert!(
            md.contains("Best of any width: `wide` / `cls` / `default`, 1280 floats"),
            "{md}"
        );
        assert!(md.contains("| too slow | slow |"), "{md}");
        assert!(md.contains("- x: no file"), "{md}");
    }

    #[test]
    fn token_features_are_ranked_for_the_cls_model_only() {
        let registry = vision::ModelRegistry::builtin();
        let choices = |name: &str| features_of(registry.get(name).unwrap(), &[]);
        assert_eq!(
            choices("dinov2-s14"),
            vec![FeatureSelect::Cls, FeatureSelect::MeanPatch]
        );
        for variant in ["dinov2-s14-l8", "dinov2-s14-cat8-11", "mobilenetv2-384"] {
            assert_eq!(choices(variant), vec![FeatureSelect::Cls], "{variant}");
        }
        let asked = [FeatureSelect::MeanPatch];
        let cat = features_of(registry.get("dinov2-s14-cat8-11").unwrap(), &asked);
        assert_eq!(cat, vec![FeatureSelect::Cls]);
    }
}
