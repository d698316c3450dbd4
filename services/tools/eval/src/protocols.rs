//! The evaluation protocols, on features already computed.
//!
//! - **one-shot**: every class is named once (in class order) from its named image; every asked image is asked.
//! - **incremental** (the paper's Fig. 8): classes are named one at a time in class (name) order; after each new
//!   class, every asked image of the classes named so far is asked and the accuracy recorded. *With correction*,
//!   right after naming class k its own asked images are shown one by one in name order, and each that the
//!   memory does not name k (wrong name or no idea) is corrected at once ("No, this is a k": one `correct` call
//!   with that image) before the next is shown — the user walking the object round once and fixing every
//!   mistake. The images of class k are then asked again with the others; the number of corrections (the
//!   user's effort) is reported beside the accuracy.
//! - **view-gap**: the one-shot answers grouped by the angle between the asked view and the named view, when
//!   every file name carries an angle.
//! - **unknown**: the classes are dealt into F folds by their index (class c in fold c mod F); in turn each fold
//!   is held out as never named, the rest are named, and every asked image is asked. A memory's confidence
//!   should be higher for images of named classes: AUROC (mean over folds). At the memory's own threshold:
//!   known images named correctly, unknown images answered "no idea", and their mean (balanced accuracy).
//! - **multi-view** (teaching from several frames, as the controller does when told "This is a cup."): each
//!   class is named from its named image and the k − 1 images after it in name order (COIL's next angles, a
//!   video's next frames, the enrolment split's next photos), through the controller's own choice of views
//!   (`memory::select_views`: near copies and views unlike the named one left out); for k = 1 to
//!   [`MAX_VIEWS`], every asked image that is none of the first [`MAX_VIEWS`] views of its class is asked, so
//!   every k is judged on the same images.

use std::collections::BTreeMap;

use anyhow::{Context, Result};
use serde::Serialize;

use crate::dataset::{angular_distance, Item};
use crate::judges::{Judge, MemoryChoice};
use crate::metrics::{self, auroc, OpenSet, Outcome, Tally, TradeOff};

/// Width of a view-gap bin in degrees.
pub const GAP_BIN: f32 = 10.0;

/// The most views the multi-view protocol teaches a class from.
pub const MAX_VIEWS: usize = 7;

/// An image with its feature.
#[derive(Debug, Clone)]
pub struct Sample {
    /// The image.
    pub item: Item,
    /// Its feature vector.
    pub feature: Vec<f32>,
}

/// Everything a protocol needs: one named sample per class and the asked samples.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// Class names, indexed like `enrolled`.
    pub classes: Vec<String>,
    /// The named image of each class.
    pub enrolled: Vec<Sample>,
    /// The images asked about.
    pub asked: Vec<Sample>,
    /// The feature of each named image mirrored left to right (empty unless a memory teaches mirrors).
    pub mirrored: Vec<Vec<f32>>,
    /// Feature length.
    pub dim: usize,
}

impl Prepared {
    fn teach_all(
        &self,
        judge: &mut dyn Judge,
        choice: MemoryChoice,
        keep: impl Fn(usize) -> bool,
    ) -> Result<()> {
        for class in (0..self.classes.len()).filter(|c| keep(*c)) {
            self.teach(judge, choice, class)?;
        }
        Ok(())
    }

    /// Names `class` from its named image (and its mirror image, for memories that teach one).
    fn teach(&self, judge: &mut dyn Judge, choice: MemoryChoice, class: usize) -> Result<()> {
        let name = &self.classes[class];
        judge.teach(class, name, &self.enrolled[class].feature)?;
        if choice.teaches_mirror() {
            let mirrored = self
                .mirrored
                .get(class)
                .context("mirrored features were not computed")?;
            judge.teach(class, name, mirrored)?;
        }
        Ok(())
    }

    fn asked_by_class(&self) -> Vec<Vec<usize>> {
        let mut by = vec![Vec::new(); self.classes.len()];
        for (i, s) in self.asked.iter().enumerate() {
            by[s.item.class].push(i);
        }
        by
    }

    /// Whether every image carries a view angle.
    pub fn has_angles(&self) -> bool {
        self.enrolled
            .iter()
            .chain(&self.asked)
            .all(|s| s.item.angle.is_some())
    }
}

/// One-shot: the answer to every asked image, in `asked` order.
pub fn one_shot(data: &Prepared, choice: MemoryChoice) -> Result<Vec<Outcome>> {
    let mut judge = choice.build(data.dim)?;
    data.teach_all(judge.as_mut(), choice, |_| true)?;
    data.asked
        .iter()
        .map(|s| {
            Ok(Outcome {
                truth: s.item.class,
                reply: judge.ask(&s.feature)?,
            })
        })
        .collect()
}

/// The accuracy after each class is named.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Curve {
    /// Entry k: accuracy over the asked images of the first k + 1 classes (`None` when they have none).
    pub accuracy: Vec<Option<f64>>,
    /// Mean of the defined entries: the area under the curve, per class.
    pub mean: f64,
    /// Corrections made (0 without correction).
    pub corrections: usize,
}

/// Incremental: see the module documentation.
pub fn incremental(data: &Prepared, choice: MemoryChoice, correct: bool) -> Result<Curve> {
    let mut judge = choice.build(data.dim)?;
    let by_class = data.asked_by_class();
    let mut accuracy = Vec::with_capacity(data.classes.len());
    let mut corrections = 0;
    for class in 0..data.classes.len() {
        let name = &data.classes[class];
        data.teach(judge.as_mut(), choice, class)?;
        if correct {
            for &i in &by_class[class] {
                let feature = &data.asked[i].feature;
                if judge.ask(feature)?.answer != Some(class) {
                    judge.correct(class, name, feature)?;
                    corrections += 1;
                }
            }
        }
        let (mut right, mut total) = (0usize, 0usize);
        for indices in &by_class[..=class] {
            for &i in indices {
                let s = &data.asked[i];
                total += 1;
                right += usize::from(judge.ask(&s.feature)?.answer == Some(s.item.class));
            }
        }
        accuracy.push((total > 0).then(|| metrics::ratio(right, total)));
    }
    let defined: Vec<f64> = accuracy.iter().flatten().copied().collect();
    Ok(Curve {
        mean: defined.iter().sum::<f64>() / defined.len().max(1) as f64,
        accuracy,
        corrections,
    })
}

/// One view-gap bin.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GapBin {
    /// Gap in degrees, rounded to the nearest multiple of [`GAP_BIN`].
    pub gap: f32,
    /// Images in the bin.
    pub count: usize,
    /// Accuracy per memory.
    pub accuracy: BTreeMap<String, f64>,
}

/// View gap: accuracy against the angle from the named view, from one-shot outcomes (in `asked` order).
pub fn view_gap(data: &Prepared, outcomes: &[(MemoryChoice, Vec<Outcome>)]) -> Option<Vec<GapBin>> {
    if !data.has_angles() {
        return None;
    }
    let gaps: Vec<f32> = data
        .asked
        .iter()
        .map(|s| {
            let named = data.enrolled[s.item.class].item.angle.unwrap_or(0.0);
            let gap = angular_distance(s.item.angle.unwrap_or(0.0), named);
            (gap / GAP_BIN).round() * GAP_BIN
        })
        .collect();
    let mut bins: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
    for (i, g) in gaps.iter().enumerate() {
        bins.entry(*g as u32).or_default().push(i);
    }
    Some(
        bins.into_iter()
            .map(|(gap, indices)| GapBin {
                gap: gap as f32,
                count: indices.len(),
                accuracy: outcomes
                    .iter()
                    .map(|(choice, o)| {
                        let right = indices.iter().filter(|&&i| o[i].correct()).count();
                        (
                            choice.name().to_owned(),
                            metrics::ratio(right, indices.len()),
                        )
                    })
                    .collect(),
            })
            .collect(),
    )
}

/// Unknown-object detection for one memory.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Unknown {
    /// Folds of held-out classes.
    pub folds: usize,
    /// AUROC of the confidence, known against unknown, per fold.
    pub auroc_per_fold: Vec<f64>,
    /// Their mean.
    pub auroc: f64,
    /// Counts at the memory's own threshold, over all folds.
    pub at_threshold: OpenSet,
    /// Known correct against unknown named as the threshold sweeps (all folds pooled).
    pub trade_off: Vec<TradeOff>,
}

/// Folds for the unknown protocol with `classes` classes: 4, or fewer for fewer classes; 0 when there are
/// too few classes to hold any out (fewer than 3).
pub fn unknown_folds(classes: usize) -> usize {
    if classes < 3 {
        0
    } else {
        classes.min(4)
    }
}

/// Unknown: see the module documentation.
pub fn unknown(data: &Prepared, choice: MemoryChoice, folds: usize) -> Result<Unknown> {
    let mut at_threshold = OpenSet::default();
    let mut pooled = Vec::new();
    let mut per_fold = Vec::new();
    for fold in 0..folds {
        let known = |c: usize| c % folds != fold;
        let mut judge = choice.build(data.dim)?;
        data.teach_all(judge.as_mut(), choice, known)?;
        let mut scores = Vec::with_capacity(data.asked.len());
        for s in &data.asked {
            let outcome = Outcome {
                truth: s.item.class,
                reply: judge.ask(&s.feature)?,
            };
            let is_known = known(s.item.class);
            at_threshold.add(&outcome, is_known);
            scores.push((outcome.reply.confidence, is_known));
            pooled.push((outcome, is_known));
        }
        if let Some(a) = auroc(&scores) {
            per_fold.push(a);
        }
    }
    Ok(Unknown {
        folds,
        auroc: per_fold.iter().sum::<f64>() / per_fold.len().max(1) as f64,
        auroc_per_fold: per_fold,
        at_threshold,
        trade_off: metrics::trade_off(&pooled, 200),
    })
}

/// One k of the multi-view protocol.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ViewsRow {
    /// Views offered per class (fewer for a class that has fewer).
    pub offered: usize,
    /// Keys stored per class, on average, after the choice of views.
    pub keys_per_class: f64,
    /// Accuracy per memory.
    pub accuracy: BTreeMap<String, f64>,
}

/// The multi-view protocol's results (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MultiView {
    /// Images asked (the same for every k).
    pub asked: usize,
    /// One row per k, from 1.
    pub rows: Vec<ViewsRow>,
    /// Cosine of each further view (2nd to last offered) to its class's named image: quantiles 0, 0.1, 0.5.
    pub same_class_similarity: [f64; 3],
    /// Cosine of each named image to the other classes' named images: quantiles 0.5, 0.9, 1.
    pub other_class_similarity: [f64; 3],
}

/// Multi-view: `views[c]` are class c's views in name order, the named image first; `choices` the memories;
/// `selection` the controller's choice of views (its `max_keys` is set to each k). `None` when no asked image
/// is left once every class's first views are set aside.
pub fn multi_view(
    data: &Prepared,
    views: &[Vec<Sample>],
    choices: &[MemoryChoice],
    selection: &memory::ViewSelection,
) -> Result<Option<MultiView>> {
    let taught: std::collections::HashSet<&std::path::Path> = views
        .iter()
        .flatten()
        .map(|s| s.item.path.as_path())
        .collect();
    let asked: Vec<&Sample> = data
        .asked
        .iter()
        .filter(|s| !taught.contains(s.item.path.as_path()))
        .collect();
    if asked.is_empty() || views.len() != data.classes.len() {
        return Ok(None);
    }
    let mut rows = Vec::with_capacity(MAX_VIEWS);
    for k in 1..=MAX_VIEWS {
        // Oldest first, the named image last: the controller's anchor is the view in sight at the end.
        let chosen: Vec<Vec<&[f32]>> = views
            .iter()
            .map(|class| {
                let offered: Vec<&[f32]> = class
                    .iter()
                    .take(k)
                    .rev()
                    .map(|s| s.feature.as_slice())
                    .collect();
                let selection = memory::ViewSelection {
                    max_keys: k,
                    ..selection.clone()
                };
                memory::select_views(&[], &offered, &selection)
                    .into_iter()
                    .map(|i| offered[i])
                    .collect()
            })
            .collect();
        let mut accuracy = BTreeMap::new();
        for &choice in choices {
            let mut judge = choice.build(data.dim)?;
            for (class, keys) in chosen.iter().enumerate() {
                for key in keys {
                    judge.teach(class, &data.classes[class], key)?;
                }
            }
            let mut right = 0;
            for s in &asked {
                right += usize::from(judge.ask(&s.feature)?.answer == Some(s.item.class));
            }
            accuracy.insert(choice.name().to_owned(), metrics::ratio(right, asked.len()));
        }
        let keys: usize = chosen.iter().map(Vec::len).sum();
        rows.push(ViewsRow {
            offered: k,
            keys_per_class: keys as f64 / chosen.len().max(1) as f64,
            accuracy,
        });
    }
    let cos = |a: &[f32], b: &[f32]| -> f64 {
        let dot = |x: &[f32], y: &[f32]| x.iter().zip(y).map(|(p, q)| (p * q) as f64).sum::<f64>();
        dot(a, b) / (dot(a, a) * dot(b, b)).sqrt().max(f64::MIN_POSITIVE)
    };
    let same: Vec<f64> = views
        .iter()
        .flat_map(|class| {
            class
                .iter()
                .skip(1)
                .map(|s| cos(&s.feature, &class[0].feature))
        })
        .collect();
    let mut other = Vec::new();
    for (c, a) in views.iter().enumerate() {
        for b in &views[c + 1..] {
            other.push(cos(&a[0].feature, &b[0].feature));
        }
    }
    let q = |v: &[f64], p: f64| stats::quantile(v, p).unwrap_or(f64::NAN);
    Ok(Some(MultiView {
        asked: asked.len(),
        rows,
        same_class_similarity: [q(&same, 0.0), q(&same, 0.1), q(&same, 0.5)],
        other_class_similarity: [q(&other, 0.5), q(&other, 0.9), q(&other, 1.0)],
    }))
}

/// Accuracy of one-shot outcomes.
pub fn tally(outcomes: &[Outcome]) -> Tally {
    Tally::of(outcomes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// Three well separated classes in 8 dimensions, 4 views each, the named one at angle 0.
    fn synthetic() -> Prepared {
        let mut enrolled = Vec::new();
        let mut asked = Vec::new();
        for class in 0..6 {
            let mut base = vec![1.0f32; 8];
            base[class] += 6.0;
            for view in 0..4 {
                let mut f = base.clone();
                f[(class + 1) % 8] += view as f32 * 0.8;
                let name = format!("c{class}/{:03}.png", view * 30);
                let sample = Sample {
                    item: Item::new(Path::new(&name), class),
                    feature: f,
                };
                if view == 0 {
                    enrolled.push(sample);
                } else {
                    asked.push(sample);
                }
            }
        }
        Prepared {
            classes: (0..6).map(|c| format!("class {c}")).collect(),
            enrolled,
            asked,
            mirrored: Vec::new(),
            dim: 8,
        }
    }

    #[test]
    fn separable_classes_are_all_named() {
        let data = synthetic();
        for choice in [
            MemoryChoice::OneNn,
            MemoryChoice::Default,
            MemoryChoice::Paper,
        ] {
            let o = one_shot(&data, choice).unwrap();
            let t = tally(&o);
            assert_eq!(t.asked, 18);
            assert_eq!(t.nearest_accuracy, 1.0, "{choice}");
            let curve = incremental(&data, choice, false).unwrap();
            assert_eq!(curve.accuracy.len(), 6);
            assert_eq!(curve.corrections, 0);
        }
    }

    #[test]
    fn corrections_fix_the_newest_class() {
        let mut data = synthetic();
        // Class 1's named view looks more like class 0 than its own views: they go wrong uncorrected.
        data.enrolled[1].feature = data.enrolled[0].feature.clone();
        data.enrolled[1].feature[0] += 3.0;
        let plain = incremental(&data, MemoryChoice::OneNn, false).unwrap();
        let fixed = incremental(&data, MemoryChoice::OneNn, true).unwrap();
        assert!(fixed.corrections >= 1);
        assert!(fixed.accuracy[1].unwrap() > plain.accuracy[1].unwrap());
        assert_eq!(fixed.accuracy[5], Some(1.0));
    }

    #[test]
    fn view_gaps_group_by_angle() {
        let data = synthetic();
        let o = one_shot(&data, MemoryChoice::OneNn).unwrap();
        let bins = view_gap(&data, &[(MemoryChoice::OneNn, o)]).unwrap();
        let gaps: Vec<f32> = bins.iter().map(|b| b.gap).collect();
        assert_eq!(gaps, [30.0, 60.0, 90.0]);
        assert!(bins
            .iter()
            .all(|b| b.count == 6 && b.accuracy["1nn"] == 1.0));
    }

    #[test]
    fn unknown_classes_are_less_confident() {
        let data = synthetic();
        assert_eq!(unknown_folds(2), 0);
        assert_eq!(unknown_folds(6), 4);
        let u = unknown(&data, MemoryChoice::OneNn, 3).unwrap();
        assert_eq!(u.folds, 3);
        assert!(u.auroc > 0.9, "{}", u.auroc);
        assert_eq!(
            u.at_threshold.known_asked + u.at_threshold.unknown_asked,
            3 * 18
        );
        assert_eq!(u.at_threshold.unknown_no_idea, 0);
        assert!(u.trade_off.len() >= 2);
    }
}
