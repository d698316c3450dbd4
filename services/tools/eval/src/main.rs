//! `eval`: the paper's offline evaluation of the association memories on any folder of photos.
//!
//! It names one image per class and asks about the others (one-shot), names classes one at a time (the paper's
//! Fig. 8, with and without correcting the newest class), groups answers by view angle where file names carry
//! one, and holds classes out as never named to measure "I have no idea". The `memory` crate's `default` and
//! `paper` memories and a plain cosine 1-nearest-neighbour run side by side on the same features, computed by
//! the `vision` crate (the agent's own code) and cached on disk. It prints markdown tables (or one JSON object
//! with `--json`) and writes PNG plots.
//!
//! It must never write into the image folder it judges, never copy images anywhere, and never change what the
//! memories do: it measures them as the controller uses them.

mod dataset;
mod features;
mod judges;
mod metrics;
mod plots;
mod protocols;
mod report;
mod run;
mod select;

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use tracing_subscriber::EnvFilter;
use vision::FeatureSelect;

use crate::judges::MemoryChoice;

/// Which protocols to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Protocol {
    /// Name one image per class, ask all others.
    OneShot,
    /// Name classes one at a time; accuracy after each (paper Fig. 8), with and without correction.
    Incremental,
    /// One-shot accuracy against the angle from the named view (file names with angles only).
    ViewGap,
    /// Hold classes out as never named: AUROC and the accuracy / "no idea" trade-off.
    Unknown,
    /// Teach each class from its first k views (1 to 7), as the controller teaches from the frames of a
    /// sentence; accuracy against k.
    MultiView,
    /// All of the above.
    All,
}

/// Offline evaluation of the association memories on a folder of photos.
#[derive(Debug, Clone, Parser)]
#[command(version, about)]
pub struct Args {
    /// Image folder: `DIR/<class>/<image>` or `DIR/<split>/<class>/<image>` (train/, test/, ...).
    #[arg(long, required_unless_present = "select", conflicts_with = "select")]
    pub data: Option<PathBuf>,
    /// Rank every built-in model × feature × memory on these folders by one score (mean over the folders of
    /// one-shot and incremental accuracy), models under `--min-fps` marked; writes `select.md` and
    /// `select.json` (default `eval-out/select`).
    #[arg(long, num_args = 1.., value_name = "DIR")]
    pub select: Vec<PathBuf>,
    /// With `--select`: the cost limit, frames per second with `auto` on this machine.
    #[arg(long, default_value_t = 10.0)]
    pub min_fps: f64,
    /// With `--select`: the winner is the best row of this feature width, the one the system publishes on
    /// `features` (the paper's ViT-S width); 0 takes any width. Every width is ranked either way.
    #[arg(long, default_value_t = 384)]
    pub wire_dim: usize,
    /// Vision model(s) to evaluate (repeat for several; default: the built-in default, or with `--select`
    /// every built-in model).
    #[arg(long = "model")]
    pub models: Vec<String>,
    /// Feature choice(s): `cls`, `mean-patch`, `token:N` (repeat; skipped for models without token output).
    #[arg(long = "feature", default_value = "cls")]
    pub features: Vec<FeatureSelect>,
    /// Protocol(s) to run (repeat for several).
    #[arg(long = "protocol", value_enum, default_value = "all")]
    pub protocols: Vec<Protocol>,
    /// With split folders: the split whose first image per class is named (default `train`).
    #[arg(long)]
    pub enrol: Option<String>,
    /// With split folders: the split whose images are asked.
    #[arg(long, default_value = "test")]
    pub ask: String,
    /// Multi-view: views at least this similar (cosine) to a view already kept add nothing (the controller's
    /// `ViewSelection::duplicate_similarity`; above 1 keeps every view).
    #[arg(long, default_value_t = memory::ViewSelection::default().duplicate_similarity)]
    pub view_duplicate: f32,
    /// Multi-view: views less similar than this to the named one are left out (`same_object_similarity`).
    #[arg(long, default_value_t = memory::ViewSelection::default().same_object_similarity)]
    pub view_same_object: f32,
    /// Memories to compare (repeat): default, paper, 1nn; variants default-plain, default-centre, default-always,
    /// paper-phi0.1; prototypes default-sqrt, default-flip, default-sqrt-flip, default-fisher, default-nearest-other.
    #[arg(long = "memory", default_values = ["default", "paper", "1nn"])]
    pub memories: Vec<MemoryChoice>,
    /// Where tables, JSON and plots are written (default `eval-out/<folder name>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object on stdout instead of the markdown tables.
    #[arg(long)]
    pub json: bool,
    /// Feature cache folder (default: the project cache's `features/`).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// TOML file with `[[model]]` tables adding or replacing models (see `config/models.toml`).
    #[arg(long)]
    pub models_config: Option<PathBuf>,
}

impl Args {
    fn wants(&self, protocol: Protocol) -> bool {
        self.protocols.contains(&Protocol::All) || self.protocols.contains(&protocol)
    }
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let mut args = Args::parse();
    dedup(&mut args.memories);
    dedup(&mut args.models);
    dedup(&mut args.features);
    let Some(data) = args.data.clone() else {
        return run_selection(&args);
    };
    if args.models.is_empty() {
        args.models.push(vision::DEFAULT_MODEL.to_owned());
    }
    let evaluation = run::evaluate(&args, &data)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("eval-out").join(&evaluation.dataset));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let plots = report::plots(&evaluation, &args.memories, &out)?;
    let markdown = report::markdown(&evaluation, &args.memories, &plots);
    let json = serde_json::to_string_pretty(&evaluation).context("cannot write JSON")?;
    write(&out.join("report.md"), &markdown)?;
    write(&out.join("results.json"), &json)?;
    if args.json {
        println!("{json}");
    } else {
        println!("{markdown}");
        eprintln!("written: {}", out.display());
    }
    Ok(())
}

/// `--select`: the ranking, printed (markdown, or JSON with `--json`) and written to the output folder.
fn run_selection(args: &Args) -> Result<()> {
    let selection = select::select(args, &args.select)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("eval-out").join("select"));
    let markdown = select::write(&selection, &out)?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&selection).context("cannot write JSON")?
        );
    } else {
        println!("{markdown}");
        eprintln!("written: {}", out.display());
    }
    Ok(())
}

fn write(path: &std::path::Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

/// Removes repeats, keeping the first occurrence (clap's defaults and the user's values may overlap).
fn dedup<T: PartialEq + Clone>(list: &mut Vec<T>) {
    let mut seen: Vec<T> = Vec::with_capacity(list.len());
    list.retain(|x| {
        let new = !seen.contains(x);
        if new {
            seen.push(x.clone());
        }
        new
    });
}
