//! One evaluation: the folder, then for every model and feature choice the features and every protocol.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;
use vision::{ModelRegistry, ModelSpec};

use crate::dataset::{Dataset, Item, LeftOut};
use crate::features::FeatureSource;
use crate::judges::MemoryChoice;
use crate::metrics::Tally;
use crate::protocols::{self, Curve, GapBin, MultiView, Prepared, Sample, Unknown};
use crate::{Args, Protocol};

/// Everything measured, as written to JSON.
#[derive(Debug, Serialize)]
pub struct Evaluation {
    /// Folder name.
    pub dataset: String,
    /// Folder path as given.
    pub path: String,
    /// How images were chosen for naming and asking.
    pub layout: String,
    /// Classes found with something to name them from.
    pub classes: usize,
    /// Classes left out (asked images but nothing to name them from) and non-image files in class folders;
    /// flattened, so the JSON keeps their keys.
    #[serde(flatten)]
    pub left_out: LeftOut,
    /// The memories compared, in report order.
    pub memories: Vec<String>,
    /// One entry per model and feature choice.
    pub runs: Vec<RunResult>,
    /// Model and feature combinations that were skipped, with the reason.
    pub skipped: Vec<String>,
}

/// Results of one model and feature choice.
#[derive(Debug, Serialize)]
pub struct RunResult {
    /// Model name.
    pub model: String,
    /// Feature choice.
    pub feature: String,
    /// Feature length.
    pub dim: usize,
    /// Image counts.
    pub counts: Counts,
    /// Images that could not be read (path, reason).
    pub unreadable: Vec<(String, String)>,
    /// One-shot tallies per memory.
    pub one_shot: Option<BTreeMap<String, Tally>>,
    /// Incremental curves per memory.
    pub incremental: Option<Incremental>,
    /// View-gap bins (`None` when not run or the file names carry no angles).
    pub view_gap: Option<Vec<GapBin>>,
    /// Unknown-object detection per memory (`None` when not run or with fewer than 3 classes).
    pub unknown: Option<BTreeMap<String, Unknown>>,
    /// Accuracy against the number of views taught per class (`None` when not run or nothing is left to ask).
    pub multi_view: Option<MultiView>,
}

/// How many images took part.
#[derive(Debug, Serialize)]
pub struct Counts {
    /// Classes named (with a readable image to name them from).
    pub classes: usize,
    /// Images named (one per class).
    pub named: usize,
    /// Images asked.
    pub asked: usize,
    /// Images that could not be read and were skipped.
    pub unreadable: usize,
    /// Classes left out because none of their naming candidates could be read.
    pub classes_unreadable: Vec<String>,
    /// Features computed by the model in this run.
    pub computed: usize,
    /// Features read from the cache.
    pub cached: usize,
}

/// Both incremental curves per memory.
#[derive(Debug, Serialize)]
pub struct Incremental {
    /// Class order (names), the order of the curves' entries.
    pub order: Vec<String>,
    /// Without correction.
    pub without_correction: BTreeMap<String, Curve>,
    /// Correcting the newest class.
    pub with_correction: BTreeMap<String, Curve>,
}

/// Runs everything `args` asks for on the folder `data`.
pub fn evaluate(args: &Args, data: &Path) -> Result<Evaluation> {
    let dataset = Dataset::open(data, args.enrol.as_deref(), &args.ask)?;
    let registry = match &args.models_config {
        Some(path) => ModelRegistry::with_file(path)?,
        None => ModelRegistry::builtin(),
    };
    let cache = args
        .cache
        .clone()
        .unwrap_or_else(|| shared::paths::cache_dir().join("features"));
    let mut evaluation = Evaluation {
        dataset: dataset.name(),
        path: data.display().to_string(),
        layout: dataset.layout.describe(),
        classes: dataset.classes.len(),
        left_out: dataset.left_out.clone(),
        memories: args.memories.iter().map(|m| m.name().to_owned()).collect(),
        runs: Vec::new(),
        skipped: Vec::new(),
    };
    for model in &args.models {
        let base = registry.select(model)?;
        for &feature in &args.features {
            if feature.uses_tokens() && base.tokens_output.is_none() {
                let why = format!(
                    "{model} / {feature}: the model has no token output (only `{}`)",
                    base.output
                );
                tracing::warn!("{why}; skipped");
                evaluation.skipped.push(why);
                continue;
            }
            let spec = base.clone().with_feature(feature);
            evaluation.runs.push(run_one(args, &dataset, spec, &cache)?);
        }
    }
    Ok(evaluation)
}

fn run_one(args: &Args, dataset: &Dataset, spec: ModelSpec, cache: &Path) -> Result<RunResult> {
    let mut source = FeatureSource::new(spec.clone(), cache)?;
    let (mut data, classes_unreadable) = prepare(dataset, &mut source)?;
    if args.memories.iter().any(|m| m.teaches_mirror()) {
        for sample in &data.enrolled {
            let mirrored = source
                .mirrored(&sample.item.path)?
                .with_context(|| format!("{} became unreadable", sample.item.path.display()))?;
            data.mirrored.push(mirrored);
        }
    }
    anyhow::ensure!(
        !data.enrolled.is_empty() && !data.asked.is_empty(),
        "{}: no readable image to name or to ask about with model `{}`",
        dataset.root.display(),
        spec.name
    );
    let unreadable: Vec<(String, String)> = source
        .unreadable()
        .into_iter()
        .map(|(p, m)| (p.display().to_string(), m))
        .collect();
    let counts = Counts {
        classes: data.classes.len(),
        named: data.enrolled.len(),
        asked: data.asked.len(),
        unreadable: unreadable.len(),
        classes_unreadable,
        computed: source.computed,
        cached: source.cached,
    };
    let memories = &args.memories;
    let need_one_shot = args.wants(Protocol::OneShot) || args.wants(Protocol::ViewGap);
    let outcomes: Vec<_> = if need_one_shot {
        memories
            .iter()
            .map(|&m| Ok((m, protocols::one_shot(&data, m)?)))
            .collect::<Result<_>>()?
    } else {
        Vec::new()
    };
    let one_shot = args.wants(Protocol::OneShot).then(|| {
        outcomes
            .iter()
            .map(|(m, o)| (m.name().to_owned(), protocols::tally(o)))
            .collect()
    });
    let view_gap = if args.wants(Protocol::ViewGap) {
        let bins = protocols::view_gap(&data, &outcomes);
        if bins.is_none() {
            tracing::info!("file names carry no view angle: no view-gap protocol");
        }
        bins
    } else {
        None
    };
    let incremental = if args.wants(Protocol::Incremental) {
        Some(Incremental {
            order: data.classes.clone(),
            without_correction: by_name(memories, |m| protocols::incremental(&data, m, false))?,
            with_correction: by_name(memories, |m| protocols::incremental(&data, m, true))?,
        })
    } else {
        None
    };
    let folds = protocols::unknown_folds(data.classes.len());
    let unknown = if args.wants(Protocol::Unknown) && folds > 0 {
        Some(by_name(memories, |m| protocols::unknown(&data, m, folds))?)
    } else {
        None
    };
    let multi_view = if args.wants(Protocol::MultiView) {
        let views = neighbour_views(dataset, &data, &mut source)?;
        let selection = memory::ViewSelection {
            duplicate_similarity: args.view_duplicate,
            same_object_similarity: args.view_same_object,
            ..memory::ViewSelection::default()
        };
        protocols::multi_view(&data, &views, memories, &selection)?
    } else {
        None
    };
    Ok(RunResult {
        model: spec.name.clone(),
        feature: spec.feature.to_string(),
        dim: data.dim,
        counts,
        unreadable,
        one_shot,
        incremental,
        view_gap,
        unknown,
        multi_view,
    })
}

/// For every class taking part, its named image and the readable images after it in its enrolment list (name
/// order), up to [`protocols::MAX_VIEWS`] in all.
fn neighbour_views(
    dataset: &Dataset,
    data: &Prepared,
    source: &mut FeatureSource,
) -> Result<Vec<Vec<Sample>>> {
    let mut lists = Vec::with_capacity(data.classes.len());
    for named in &data.enrolled {
        let class = dataset
            .classes
            .iter()
            .find(|c| c.name == data.classes[named.item.class])
            .context("a class taking part is not in the folder")?;
        let start = class
            .enrol
            .iter()
            .position(|p| *p == named.item.path)
            .unwrap_or(0);
        lists.push(&class.enrol[start..]);
    }
    let wanted: Vec<&Path> = lists
        .iter()
        .flat_map(|l| l.iter().take(protocols::MAX_VIEWS))
        .map(|p| p.as_path())
        .collect();
    source.prepare(&wanted)?;
    let mut views = Vec::with_capacity(lists.len());
    for (class, list) in lists.iter().enumerate() {
        let mut samples = Vec::new();
        for path in list.iter() {
            if samples.len() == protocols::MAX_VIEWS {
                break;
            }
            if let Some(f) = source.get(path)? {
                samples.push(Sample {
                    item: Item::new(path, class),
                    feature: f.to_vec(),
                });
            }
        }
        views.push(samples);
    }
    Ok(views)
}

/// Reads the features: the first readable naming candidate of each class, and every other asked image.
/// Returns the samples and the classes dropped because no candidate could be read.
fn prepare(dataset: &Dataset, source: &mut FeatureSource) -> Result<(Prepared, Vec<String>)> {
    // The asked images and each class's first candidate first, in one progress bar; later candidates only
    // when the first cannot be read.
    let mut first: Vec<&Path> = dataset
        .classes
        .iter()
        .flat_map(|c| c.enrol.first().into_iter().chain(&c.ask))
        .map(|p| p.as_path())
        .collect();
    first.sort();
    first.dedup();
    source.prepare(&first)?;
    let mut data = Prepared {
        classes: Vec::new(),
        enrolled: Vec::new(),
        asked: Vec::new(),
        mirrored: Vec::new(),
        dim: source.spec().dim,
    };
    let mut dropped = Vec::new();
    for class in &dataset.classes {
        let mut named = None;
        for path in &class.enrol {
            if let Some(f) = source.get(path)? {
                named = Some((path.clone(), f.to_vec()));
                break;
            }
        }
        let Some((named_path, feature)) = named else {
            tracing::warn!(class = %class.name, "no readable image to name it from; class left out");
            dropped.push(class.name.clone());
            continue;
        };
        let index = data.classes.len();
        data.classes.push(class.name.clone());
        data.enrolled.push(Sample {
            item: Item::new(&named_path, index),
            feature,
        });
        for path in class.ask.iter().filter(|p| **p != named_path) {
            if let Some(f) = source.get(path)? {
                data.asked.push(Sample {
                    item: Item::new(path, index),
                    feature: f.to_vec(),
                });
            }
        }
    }
    if data.enrolled.is_empty() {
        return Err(anyhow::anyhow!("no class has a readable image"))
            .with_context(|| dataset.root.display().to_string());
    }
    Ok((data, dropped))
}

/// `f` for every memory, keyed by the memory's name.
fn by_name<T>(
    memories: &[MemoryChoice],
    f: impl Fn(MemoryChoice) -> Result<T>,
) -> Result<BTreeMap<String, T>> {
    memories
        .iter()
        .map(|&m| Ok((m.name().to_owned(), f(m)?)))
        .collect()
}
