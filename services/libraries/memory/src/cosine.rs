//! Our association memory: the nearest stored key by cosine similarity, with a calibrated "no idea".
//!
//! - Every teaching adds a key; a name has as many keys (views) as it was taught, and there is no cap on names.
//! - Features are compared by angle (L2-normalised), optionally after subtracting the mean of all stored keys
//!   (`centre`), which removes what all features of a backbone share (background, lighting) once at least two
//!   names are known. The answer is the name of the most similar key; on a tie the newest key wins, so the
//!   latest thing the user said about a view counts.
//! - "No idea" ([`NoIdeaRule::Adaptive`]): the similarity between keys of *different* names in this memory is the
//!   memory's own sample of "a different object"; modelling it as a normal distribution N(μ, σ) (robustly: median
//!   and scaled median absolute deviation), an unknown
//!   object's best similarity over m names stays below μ + z·σ with probability 1 − α when
//!   z = Φ⁻¹((1 − α)^(1/m)), capped at (1 + μ)/2 so a few names cannot lift it past a new view of a taught
//!   object. Below that the answer is no idea. So the threshold follows the backbone, the
//!   feature normalisation and the number of names, with one setting α (the accepted rate of unknown objects
//!   named wrongly), instead of a constant tuned for one model.
//! - Whitening (`whiten = λ`, on by default): once four names are known, features are compared after a
//!   shrinkage whitening estimated from the stored keys (see [`crate::whiten`]), which damps the few directions
//!   that dominate every feature of a backbone; it subsumes centring. The no-idea threshold is then calibrated
//!   out of sample, leaving one name out at a time (the whitening fitted without it, its keys asked against
//!   the others'), since keys compared in a transform fitted on themselves look more different from each
//!   other than a new object looks from them. That threshold is then lowered so that at most a share β
//!   (`false_reject`) of new views of taught objects is expected to be refused: estimated from the left-out
//!   names' own keys where names have several, and otherwise, in the worst case of features that tell nothing
//!   apart, from the left-out names' best similarities (see `known_refusal_bound`).
//! - Corrections add the new key like a teaching, and remove keys of other names that are near duplicates of
//!   it (similarity ≥ `duplicate_similarity`): the same view cannot be two things, and the user's latest word
//!   wins. Keys of other names further away stay; the new key is nearer to the corrected view than any of
//!   them, so the correction holds at once without erasing another object taught from a similar view.

use crate::whiten::{Whitening, FIT_SAMPLE};
use crate::{kernel, Answer, AssociationMemory, Associations, MemoryError, MemoryKind, NoIdea};
use serde::{Deserialize, Serialize};
use std::sync::OnceLock;

/// How our memory decides it has no idea.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "rule", rename_all = "snake_case", deny_unknown_fields)]
pub enum NoIdeaRule {
    /// Always name the nearest key.
    Off,
    /// No idea below a fixed cosine similarity.
    Fixed {
        /// The similarity threshold.
        min_similarity: f32,
    },
    /// The calibrated threshold described in the module documentation.
    Adaptive {
        /// α: the accepted probability that an object never taught is named (0 < α < 1).
        false_accept: f32,
        /// The threshold never goes below this, and it is the threshold while fewer than two names are known.
        floor: f32,
        /// β: the accepted share of new views of taught objects answered "no idea" (0 < β < 1); the threshold
        /// is lowered until that holds, as estimated from the stored keys (see the module documentation).
        #[serde(default = "default_false_reject")]
        false_reject: f32,
    },
}

fn default_false_reject() -> f32 {
    0.1
}

/// Settings of our memory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CosineConfig {
    /// Subtract the mean of the stored keys before comparing angles (only once two names are known).
    pub centre: bool,
    /// When to say "I have no idea".
    pub no_idea: NoIdeaRule,
    /// A teaching or correction removes keys of other names at least this similar to the new key.
    pub duplicate_similarity: f32,
    /// Shrinkage λ of the whitening estimated from the stored keys (0 < λ ≤ 1; `None`: no whitening).
    pub whiten: Option<f32>,
}

impl Default for CosineConfig {
    fn default() -> Self {
        Self {
            centre: false,
            no_idea: NoIdeaRule::Adaptive {
                false_accept: 0.05,
                floor: 0.0,
                false_reject: default_false_reject(),
            },
            duplicate_similarity: 0.98,
            whiten: Some(0.5),
        }
    }
}

/// Keys of different names sampled for the adaptive threshold: enough pairs (≈ 32,000) for a stable mean
/// and deviation, few enough to cost a few milliseconds at any memory size.
const THRESHOLD_SAMPLE: usize = 256;
/// Whitening starts with this many names: with fewer, what they share cannot be told from what tells them apart
/// (three centred keys are always 120° apart), and leaving one out to calibrate the threshold would leave too
/// few; until then features are compared as they are.
const WHITEN_NAMES: usize = 4;
/// With whitening, at most this many names are left out in turn to calibrate the threshold.
const CALIBRATION_NAMES: usize = 12;

/// What is computed from the stored keys, once after every change.
#[derive(Debug, Clone)]
struct Derived {
    /// Subtracted from every feature before normalising (zeros when centring is off or not yet possible).
    centre: Vec<f32>,
    /// The keys, centred and L2-normalised, row-major; a key of zero length stays zeros.
    rows: Vec<f32>,
    /// The current no-idea threshold on cosine similarity.
    threshold: f32,
    /// The whitening in use (replaces the centre), once [`WHITEN_NAMES`] names are known.
    whitening: Option<Whitening>,
}

/// Our memory; see the module documentation.
#[derive(Debug)]
pub struct CosineMemory {
    config: CosineConfig,
    set: Associations,
    derived: OnceLock<Derived>,
}

impl CosineMemory {
    /// A memory holding `set`.
    pub fn new(config: CosineConfig, set: Associations) -> Result<Self, MemoryError> {
        check_config(&config)?;
        Ok(Self {
            config,
            set,
            derived: OnceLock::new(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &CosineConfig {
        &self.config
    }

    /// The cosine similarity below which the answer is now "no idea".
    pub fn threshold(&self) -> f32 {
        self.derived().threshold
    }

    fn derived(&self) -> &Derived {
        self.derived.get_or_init(|| derive(&self.config, &self.set))
    }

    fn changed(&mut self) {
        self.derived = OnceLock::new();
    }

    /// After one key was appended: without centring, appends its normalised row and updates the threshold
    /// (milliseconds at any size) instead of deriving everything again on the next question.
    fn extend_or_reset(&mut self, feature: &[f32]) {
        let incremental = !self.config.centre && self.config.whiten.is_none();
        let Some(derived) = self.derived.get_mut().filter(|_| incremental) else {
            self.changed();
            return;
        };
        let norm = kernel::dot(feature, feature).sqrt();
        let scale = if norm > 0.0 { 1.0 / norm } else { 0.0 };
        derived.rows.extend(feature.iter().map(|x| x * scale));
        derived.threshold = threshold(&self.config, derived, &self.set);
    }

    /// Adds the key, then removes near duplicates of it that carry another name.
    fn add(&mut self, name: &str, feature: &[f32]) -> Result<(), MemoryError> {
        self.set.check_feature(feature)?;
        if !self.config.centre && feature.iter().all(|x| *x == 0.0) {
            return Err(MemoryError::ZeroFeature);
        }
        let index = self.set.push(name, feature)?;
        self.extend_or_reset(feature);
        let sims = if self.config.whiten.is_some() {
            // "The same view" is judged on the features as they are: a whitening fitted on two near-identical
            // keys would magnify the camera's jitter between them into a difference.
            let unit = unit_of(feature.to_vec());
            (0..self.set.len())
                .map(|j| {
                    let key = self.set.key(j);
                    let norm = kernel::dot(key, key).sqrt();
                    if norm > 0.0 {
                        kernel::dot(key, &unit) / norm
                    } else {
                        0.0
                    }
                })
                .collect::<Vec<f32>>()
        } else {
            let derived = self.derived();
            let Ok(unit) = project(derived, feature) else {
                return Ok(());
            };
            let mut sims = vec![0f32; self.set.len()];
            kernel::dots(&derived.rows, self.set.dim(), &unit, &mut sims);
            sims
        };
        let limit = self.config.duplicate_similarity;
        let labels = self.set.labels().to_vec();
        let removed = self
            .set
            .remove_keys(|j| labels[j] as usize != index && sims[j] >= limit);
        if removed > 0 {
            tracing::debug!(name, removed, "removed near-duplicate keys of other names");
            self.changed();
        }
        Ok(())
    }
}

fn check_config(config: &CosineConfig) -> Result<(), MemoryError> {
    let bad = |what: &str| Err(MemoryError::InvalidConfig(what.to_string()));
    if !config.duplicate_similarity.is_finite() {
        return bad("duplicate_similarity must be a finite number (above 1 disables it)");
    }
    match config.no_idea {
        NoIdeaRule::Off => Ok(()),
        NoIdeaRule::Fixed { min_similarity } if min_similarity.is_finite() => Ok(()),
        NoIdeaRule::Fixed { .. } => bad("min_similarity must be a finite number"),
        NoIdeaRule::Adaptive {
            false_accept,
            floor,
            false_reject,
        } if false_accept > 0.0
            && false_accept < 1.0
            && false_reject > 0.0
            && false_reject < 1.0
            && floor.is_finite() =>
        {
            Ok(())
        }
        NoIdeaRule::Adaptive { .. } => {
            bad("false_accept and false_reject must be between 0 and 1 and floor finite")
        }
    }?;
    match config.whiten {
        Some(l) if !(l > 0.0 && l <= 1.0) => bad("whiten (the shrinkage) must be in (0, 1]"),
        _ => Ok(()),
    }
}

/// Indices of at most `max` of `of`, spread evenly.
fn spread(of: &[usize], max: usize) -> Vec<usize> {
    if of.len() <= max {
        return of.to_vec();
    }
    (0..max).map(|t| of[t * of.len() / max]).collect()
}

fn fit_whitening(set: &Associations, keys: &[usize], shrinkage: f32) -> Option<Whitening> {
    let sample = spread(keys, FIT_SAMPLE);
    Whitening::fit(sample.iter().map(|&j| set.key(j)), set.dim(), shrinkage)
}

fn unit_of(mut v: Vec<f32>) -> Vec<f32> {
    let norm = kernel::dot(&v, &v).sqrt();
    let scale = if norm > 0.0 && norm.is_finite() {
        1.0 / norm
    } else {
        0.0
    };
    v.iter_mut().for_each(|x| *x *= scale);
    v
}

fn derive(config: &CosineConfig, set: &Associations) -> Derived {
    let dim = set.dim();
    if let Some(shrinkage) = config
        .whiten
        .filter(|_| set.vocabulary().len() >= WHITEN_NAMES)
    {
        let all: Vec<usize> = (0..set.len()).collect();
        if let Some(whitening) = fit_whitening(set, &all, shrinkage) {
            let mut rows = Vec::with_capacity(set.len() * dim);
            for j in 0..set.len() {
                rows.extend(unit_of(whitening.apply(set.key(j))));
            }
            let mut derived = Derived {
                centre: vec![0f32; dim],
                rows,
                threshold: f32::NEG_INFINITY,
                whitening: Some(whitening),
            };
            derived.threshold = threshold(config, &derived, set);
            return derived;
        }
    }
    let mut centre = vec![0f32; dim];
    if config.centre && set.vocabulary().len() >= 2 {
        let mut sum = vec![0f64; dim];
        for row in set.keys().chunks_exact(dim) {
            for (s, x) in sum.iter_mut().zip(row) {
                *s += *x as f64;
            }
        }
        for (c, s) in centre.iter_mut().zip(&sum) {
            *c = (*s / set.len() as f64) as f32;
        }
    }
    let mut rows = set.keys().to_vec();
    for row in rows.chunks_exact_mut(dim) {
        for (x, c) in row.iter_mut().zip(&centre) {
            *x -= c;
        }
        let norm = kernel::dot(row, row).sqrt();
        let scale = if norm > 0.0 { 1.0 / norm } else { 0.0 };
        row.iter_mut().for_each(|x| *x *= scale);
    }
    let mut derived = Derived {
        centre,
        rows,
        threshold: f32::NEG_INFINITY,
        whitening: None,
    };
    derived.threshold = threshold(config, &derived, set);
    derived
}

fn threshold(config: &CosineConfig, derived: &Derived, set: &Associations) -> f32 {
    match config.no_idea {
        NoIdeaRule::Off => f32::NEG_INFINITY,
        NoIdeaRule::Fixed { min_similarity } => min_similarity,
        NoIdeaRule::Adaptive {
            false_accept,
            floor,
            false_reject,
        } => {
            let t = match (&derived.whitening, config.whiten) {
                (Some(_), Some(shrinkage)) => leave_one_out_threshold(
                    set,
                    shrinkage,
                    false_accept as f64,
                    false_reject as f64,
                ),
                _ => adaptive_threshold(derived, set, false_accept as f64),
            };
            t.map_or(floor, |t| t.max(floor))
        }
    }
}

/// μ + z·σ of the similarities between sampled keys of different names, or `None` with fewer than two names.
///
/// μ and σ are the median and the scaled median absolute deviation, so that a few confusable pairs (two mugs)
/// do not lift the threshold for everything. With centring, each pair is compared the way a question is: the
/// "asking" key is left out of the centre, as a new view is not part of the stored mean (otherwise the
/// stored keys look more different from each other than a new object looks from them, by about 1/m).
fn adaptive_threshold(derived: &Derived, set: &Associations, false_accept: f64) -> Option<f32> {
    let names = set.vocabulary().len();
    if names < 2 {
        return None;
    }
    let len = set.len();
    let sample: Vec<usize> = if len <= THRESHOLD_SAMPLE {
        (0..len).collect()
    } else {
        (0..THRESHOLD_SAMPLE)
            .map(|t| t * len / THRESHOLD_SAMPLE)
            .collect()
    };
    let centred = derived.centre.iter().any(|c| *c != 0.0);
    let labels = set.labels();
    let mut sims = Vec::new();
    if centred {
        let c = &derived.centre;
        let cc = kernel::dot(c, c) as f64;
        let norms: Vec<(f64, f64)> = sample
            .iter()
            .map(|&j| {
                (
                    kernel::dot(set.key(j), set.key(j)) as f64,
                    kernel::dot(set.key(j), c) as f64,
                )
            })
            .collect();
        let n = len as f64;
        let (g, d) = (n / (n - 1.0), 1.0 / (n - 1.0));
        for (a, &ja) in sample.iter().enumerate() {
            for (b, &jb) in sample.iter().enumerate().skip(a + 1) {
                if labels[ja] == labels[jb] {
                    continue;
                }
                let ab = kernel::dot(set.key(ja), set.key(jb)) as f64;
                for ((kk, kc), (qq, qc)) in [(norms[a], norms[b]), (norms[b], norms[a])] {
                    // Key k and "question" q, centred on u = g·c − d·q (the mean without q).
                    let dot = (1.0 + d) * ab - g * kc - g * (1.0 + d) * qc
                        + g * g * cc
                        + d * (1.0 + d) * qq
                        - d * g * qc;
                    let k2 = kk + g * g * cc + d * d * qq - 2.0 * g * kc + 2.0 * d * ab
                        - 2.0 * g * d * qc;
                    let q2 = (1.0 + d) * (1.0 + d) * qq - 2.0 * g * (1.0 + d) * qc + g * g * cc;
                    if k2 > 0.0 && q2 > 0.0 {
                        sims.push(dot / (k2 * q2).sqrt());
                    }
                }
            }
        }
    } else {
        let dim = set.dim();
        let row = |j: usize| &derived.rows[j * dim..(j + 1) * dim];
        for (a, &ja) in sample.iter().enumerate() {
            for &jb in &sample[a + 1..] {
                if labels[ja] != labels[jb] {
                    sims.push(kernel::dot(row(ja), row(jb)) as f64);
                }
            }
        }
    }
    tail_threshold(sims, names, false_accept)
}

/// The adaptive threshold with whitening, out of sample: in turn, each of up to [`CALIBRATION_NAMES`] names is
/// left out, the whitening is fitted on the (sampled) keys of the others, and the left-out name's keys are
/// asked against theirs — exactly "an object never taught against this memory", one name smaller.
///
/// That gives the α threshold (an unknown object is named with probability about α), which is then lowered so
/// that at most a share β of new views of *taught* objects is refused ([`known_refusal_bound`]).
fn leave_one_out_threshold(
    set: &Associations,
    shrinkage: f32,
    false_accept: f64,
    false_reject: f64,
) -> Option<f32> {
    let labels = set.labels();
    let names = set.vocabulary().len();
    let all_names: Vec<usize> = (0..names).collect();
    let mut sims = Vec::new();
    // The best similarity of each left-out key: what a never-taught object reaches against this memory.
    let mut unknown_best = Vec::new();
    // For a left-out name with several keys, each key's best similarity to its other keys, both unseen by the
    // whitening: what a new view of a taught object reaches against its own name.
    let mut known_best = Vec::new();
    for left_out in spread(&all_names, CALIBRATION_NAMES) {
        let (asked, stored): (Vec<usize>, Vec<usize>) =
            (0..set.len()).partition(|&j| labels[j] as usize == left_out);
        let Some(whitening) = fit_whitening(set, &stored, shrinkage) else {
            continue;
        };
        let rows: Vec<Vec<f32>> = spread(&stored, FIT_SAMPLE)
            .iter()
            .map(|&j| unit_of(whitening.apply(set.key(j))))
            .collect();
        let own: Vec<Vec<f32>> = spread(&asked, 8)
            .iter()
            .map(|&j| unit_of(whitening.apply(set.key(j))))
            .collect();
        for (i, q) in own.iter().enumerate() {
            let best_own = own
                .iter()
                .enumerate()
                .filter(|(k, _)| *k != i)
                .map(|(_, r)| kernel::dot(r, q) as f64)
                .fold(f64::NEG_INFINITY, f64::max);
            if best_own.is_finite() {
                known_best.push(best_own);
            }
            if i % 2 == 1 {
                // Half of them (at most four) are asked against the other names, as before.
                continue;
            }
            let before = sims.len();
            sims.extend(rows.iter().map(|r| kernel::dot(r, q) as f64));
            let best = sims[before..]
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max);
            if best.is_finite() {
                unknown_best.push(best);
            }
        }
    }
    // After whitening, what keys of one name share is damped and what is left of each is mostly its own: an
    // unknown object's best similarity is the best of about as many draws as there are keys.
    let unknown_rule = tail_threshold(sims, set.len().max(names), false_accept)?;
    let bound = known_refusal_bound(known_best, unknown_best, false_reject);
    Some(bound.map_or(unknown_rule, |b| unknown_rule.min(b)))
}

/// Same-name pairs needed before their spread, rather than the worst case, bounds the refusals of taught objects.
const KNOWN_SAMPLES: usize = 8;

/// The highest threshold at which at most a share β of new views of taught objects is expected to be refused.
///
/// - Where names have several keys, each such key is a new view of a taught object as seen from the others:
///   its similarity to the nearest other key of its own name (`known_best`, out of sample: the name left out
///   of the whitening) is a sample of what a known object reaches, and the threshold is at most its
///   β-quantile.
/// - Where (almost) every name has one key, the memory has no evidence of how far views of one object spread.
///   It then assumes only that a taught object's new view is at least as similar to the memory as a
///   never-taught object is (the worst case: features that cannot tell objects apart), and the threshold is at
///   most the β-quantile of the never-taught objects' best similarities (`unknown_best`). So refusals of taught
///   objects stay below β even where the features separate nothing, and "no idea" is kept for what is less
///   like this memory than nearly every other object — a photo unlike anything taught.
/// - With fewer than 1/β samples of either kind (fewer than ten names at β = 0.1) there is no bound.
fn known_refusal_bound(
    mut known_best: Vec<f64>,
    mut unknown_best: Vec<f64>,
    false_reject: f64,
) -> Option<f32> {
    // A β-quantile cannot be told from fewer than 1/β samples (with 5 names, the lowest of 5 is the
    // 20 % point at best): until then the α rule alone decides.
    let needed = (1.0 / false_reject).ceil() as usize;
    let sample = if known_best.len() >= needed.max(KNOWN_SAMPLES) {
        &mut known_best
    } else if unknown_best.len() >= needed {
        &mut unknown_best
    } else {
        return None;
    };
    quantile_of(sample, false_reject).map(|q| q as f32)
}

/// The `p`-quantile (lower order statistic) of `values`, or `None` when empty.
fn quantile_of(values: &mut [f64], p: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let at = ((p * values.len() as f64).floor() as usize).min(values.len() - 1);
    let (_, value, _) = values.select_nth_unstable_by(at, f64::total_cmp);
    Some(*value)
}

/// μ + z·σ (median and scaled MAD of `sims`) for the best of `names` draws, capped; `None` without samples.
fn tail_threshold(mut sims: Vec<f64>, names: usize, false_accept: f64) -> Option<f32> {
    if sims.is_empty() {
        return None;
    }
    let median = median_of(&mut sims);
    let mut deviations: Vec<f64> = sims.iter().map(|s| (s - median).abs()).collect();
    // 1.4826 · MAD estimates σ of a normal distribution.
    let sd = 1.4826 * median_of(&mut deviations);
    // Upper tail of the maximum of `names` independent draws: 1 − (1 − α)^(1/m), computed without
    // cancellation for large m.
    let tail = -((1.0 - false_accept).ln() / names as f64).exp_m1();
    let z = -normal_quantile(tail);
    // With a handful of names the sample is a few pairs and its spread says little (three names give three
    // pairs, and μ + z·σ came out at 0.99, refusing even a mirrored view of a taught object). A new view of a
    // taught object is taken to be nearer its key than halfway from "a different object" (μ) to "the same
    // image" (1): the threshold never goes above that midpoint.
    let ceiling = (median + 1.0) / 2.0;
    Some((median + z * sd).min(ceiling) as f32)
}

fn median_of(values: &mut [f64]) -> f64 {
    let mid = values.len() / 2;
    let (_, upper, _) = values.select_nth_unstable_by(mid, f64::total_cmp);
    let upper = *upper;
    if values.len() % 2 == 1 {
        return upper;
    }
    let lower = values[..mid]
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    (lower + upper) / 2.0
}

/// Φ⁻¹(p) for 0 < p < 1 (P. J. Acklam's rational approximation, relative error below 1.2e-9).
fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    const LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - LOW {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// The feature as the memory compares it: whitened or centred, and L2-normalised.
fn project(derived: &Derived, feature: &[f32]) -> Result<Vec<f32>, MemoryError> {
    let mut unit: Vec<f32> = match &derived.whitening {
        Some(w) => w.apply(feature),
        None => feature
            .iter()
            .zip(&derived.centre)
            .map(|(x, c)| x - c)
            .collect(),
    };
    let norm = kernel::dot(&unit, &unit).sqrt();
    if !(norm > 0.0 && norm.is_finite()) {
        return Err(MemoryError::ZeroFeature);
    }
    unit.iter_mut().for_each(|x| *x /= norm);
    Ok(unit)
}

impl AssociationMemory for CosineMemory {
    fn kind(&self) -> MemoryKind {
        MemoryKind::Default
    }

    fn dim(&self) -> usize {
        self.set.dim()
    }

    fn teach(&mut self, name: &str, feature: &[f32]) -> Result<(), MemoryError> {
        self.add(name, feature)
    }

    fn correct(&mut self, name: &str, feature: &[f32]) -> Result<(), MemoryError> {
        self.add(name, feature)
    }

    fn ask(&self, feature: &[f32]) -> Result<Answer, MemoryError> {
        self.set.check_feature(feature)?;
        if self.set.is_empty() {
            return Ok(Answer::NoIdea {
                reason: NoIdea::Empty,
            });
        }
        let derived = self.derived();
        let unit = project(derived, feature)?;
        let mut sims = vec![0f32; self.set.len()];
        kernel::dots(&derived.rows, self.set.dim(), &unit, &mut sims);
        let (mut best, mut best_sim) = (0usize, f32::NEG_INFINITY);
        for (j, &s) in sims.iter().enumerate() {
            if s >= best_sim {
                best = j;
                best_sim = s;
            }
        }
        let name = self.set.vocabulary()[self.set.labels()[best] as usize].clone();
        if best_sim < derived.threshold {
            let reason = NoIdea::BelowThreshold {
                nearest: name,
                confidence: best_sim,
                threshold: derived.threshold,
            };
            return Ok(Answer::NoIdea { reason });
        }
        Ok(Answer::Name {
            name,
            confidence: best_sim,
        })
    }

    fn forget(&mut self, name: &str) -> usize {
        let removed = self.set.remove_name(name);
        if removed > 0 {
            self.changed();
        }
        removed
    }

    fn forget_all(&mut self) {
        self.set.clear();
        self.changed();
    }

    fn associations(&self) -> &Associations {
        &self.set
    }
}

#[cfg(test)]
mod tests {
    use super::normal_quantile;

    #[test]
    fn normal_quantiles() {
        assert!((normal_quantile(0.975) - 1.959964).abs() < 1e-5);
        assert!((normal_quantile(0.5)).abs() < 1e-12);
        assert!((normal_quantile(1e-7) + 5.199338).abs() < 1e-4);
    }
}
