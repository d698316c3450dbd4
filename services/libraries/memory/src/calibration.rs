//! The no-idea threshold of our memory ([`NoIdeaRule::Adaptive`]), calibrated on the stored keys themselves.
//!
//! - The similarity between keys of *different* names in this memory is the memory's own sample of "a
//!   different object"; modelling it as a normal distribution N(μ, σ) (robustly: median and scaled median
//!   absolute deviation), an unknown object's best similarity over m names stays below μ + z·σ with
//!   probability 1 − α when z = Φ⁻¹((1 − α)^(1/m)), capped at (1 + μ)/2 so a few names cannot lift it past a
//!   new view of a taught object. Below that the answer is no idea. So the threshold follows the backbone,
//!   the feature normalisation and the number of names, with one setting α (the accepted rate of unknown
//!   objects named wrongly), instead of a constant tuned for one model.
//! - With `whiten` set the threshold is calibrated out of sample, leaving one name out at a time (the
//!   whitening, where the memory whitens, fitted without it; its keys asked against the others'), since keys
//!   compared in a transform fitted on themselves look more different from each other than a new object looks
//!   from them. That threshold is then lowered so that few new views of taught objects are refused: never
//!   above the lowest best similarity a left-out name reaches against the others (in the worst case of
//!   features that tell nothing apart, a new view of a taught object is that alike), and, where names have
//!   several keys, never above the β-quantile (`false_reject`) of their own keys' similarities to each other.
//!   Where the keys of different names point the same way, no "no idea" with fewer than 1/β names, and from
//!   there a bound that allows for how few they are (see [`known_refusal_bound`]).
//!
//! It only reads the stored keys and what the memory derived from them; it never changes the memory.

use crate::cosine::{CosineConfig, Derived, NoIdeaRule};
use crate::whiten::{self, spread, Whitening, FIT_SAMPLE};
use crate::{kernel, Associations};

/// Keys of different names sampled for the adaptive threshold: enough pairs (≈ 32,000) for a stable mean
/// and deviation, few enough to cost a few milliseconds at any memory size.
const THRESHOLD_SAMPLE: usize = 256;
/// With whitening, at most this many names are left out in turn to calibrate the threshold.
const CALIBRATION_NAMES: usize = 12;
/// Confidence that the bound on refusals of taught objects' new views, estimated from few samples, is not above
/// the β-quantile it estimates (see [`known_refusal_bound`]); the customary 95 %.
const CONFIDENCE: f64 = 0.95;
/// Same-name pairs needed before their spread, rather than the worst case, bounds the refusals of taught objects.
const KNOWN_SAMPLES: usize = 8;

/// The cosine similarity below which the memory has no idea, for the keys of `set` as `derived` compares them.
pub(crate) fn threshold(config: &CosineConfig, derived: &Derived, set: &Associations) -> f32 {
    match config.no_idea {
        NoIdeaRule::Off => f32::NEG_INFINITY,
        NoIdeaRule::Fixed { min_similarity } => min_similarity,
        NoIdeaRule::Adaptive {
            false_accept,
            floor,
            false_reject,
        } => {
            let t = match config.whiten {
                Some(shrinkage) => leave_one_out_threshold(
                    set,
                    derived.whitening.is_some().then_some(shrinkage),
                    false_accept as f64,
                    false_reject as f64,
                ),
                None => adaptive_threshold(derived, set, false_accept as f64),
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
    let sims = if centred {
        centred_sims(&derived.centre, set, &sample)
    } else {
        let dim = set.dim();
        let row = |j: usize| &derived.rows[j * dim..(j + 1) * dim];
        let labels = set.labels();
        let mut sims = Vec::new();
        for (a, &ja) in sample.iter().enumerate() {
            for &jb in &sample[a + 1..] {
                if labels[ja] != labels[jb] {
                    sims.push(kernel::dot(row(ja), row(jb)) as f64);
                }
            }
        }
        sims
    };
    tail_threshold(&sims, names, false_accept)
}

/// The similarities of the sampled keys of different names, each pair both ways, centred on the mean `c`
/// of all keys without the "asking" one.
fn centred_sims(c: &[f32], set: &Associations, sample: &[usize]) -> Vec<f64> {
    let labels = set.labels();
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
    let n = set.len() as f64;
    let (g, d) = (n / (n - 1.0), 1.0 / (n - 1.0));
    let mut sims = Vec::new();
    for (a, &ja) in sample.iter().enumerate() {
        for (b, &jb) in sample.iter().enumerate().skip(a + 1) {
            if labels[ja] == labels[jb] {
                continue;
            }
            let ab = kernel::dot(set.key(ja), set.key(jb)) as f64;
            for ((kk, kc), (qq, qc)) in [(norms[a], norms[b]), (norms[b], norms[a])] {
                // Key k and "question" q, centred on u = g·c − d·q (the mean without q).
                let dot =
                    (1.0 + d) * ab - g * kc - g * (1.0 + d) * qc + g * g * cc + d * (1.0 + d) * qq
                        - d * g * qc;
                let k2 =
                    kk + g * g * cc + d * d * qq - 2.0 * g * kc + 2.0 * d * ab - 2.0 * g * d * qc;
                let q2 = (1.0 + d) * (1.0 + d) * qq - 2.0 * g * (1.0 + d) * qc + g * g * cc;
                if k2 > 0.0 && q2 > 0.0 {
                    sims.push(dot / (k2 * q2).sqrt());
                }
            }
        }
    }
    sims
}

/// The adaptive threshold with whitening, out of sample: in turn, each of up to [`CALIBRATION_NAMES`] names is
/// left out, the whitening is fitted on the (sampled) keys of the others, and the left-out name's keys are
/// asked against theirs — exactly "an object never taught against this memory", one name smaller.
///
/// That gives the α threshold (an unknown object is named with probability about α), which is then lowered so
/// that at most a share β of new views of *taught* objects is refused ([`known_refusal_bound`]).
fn leave_one_out_threshold(
    set: &Associations,
    shrinkage: Option<f32>,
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
    // Unwhitened, leaving a name out costs one pass over the keys, so every name is left out: the lowest of
    // their best similarities bounds the threshold, and more names make it the true lowest.
    let calibration_names = if shrinkage.is_some() {
        CALIBRATION_NAMES
    } else {
        names
    };
    for left_out in spread(&all_names, calibration_names) {
        let (asked, stored): (Vec<usize>, Vec<usize>) =
            (0..set.len()).partition(|&j| labels[j] as usize == left_out);
        // The memory's own choice for the other names' keys; without whitening they are compared as they are.
        let whitening = shrinkage.and_then(|l| Whitening::choose(set, &stored, l));
        let project = |j: usize| match &whitening {
            Some(w) => kernel::unit(w.apply(set.key(j))),
            None => kernel::unit(set.key(j).to_vec()),
        };
        let rows: Vec<Vec<f32>> = spread(&stored, FIT_SAMPLE)
            .iter()
            .map(|&j| project(j))
            .collect();
        let own: Vec<Vec<f32>> = spread(&asked, 8).iter().map(|&j| project(j)).collect();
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
    let unknown_rule = tail_threshold(&sims, set.len().max(names), false_accept)?;
    let all: Vec<usize> = (0..set.len()).collect();
    let alike = whiten::median_cross_cosine(set, &all).is_some_and(|c| c >= whiten::SHARED_COSINE);
    let bound = known_refusal_bound(&known_best, &unknown_best, false_reject, alike);
    Some(bound.map_or(unknown_rule, |b| unknown_rule.min(b)))
}

/// The highest threshold at which few new views of taught objects are expected to be refused.
///
/// - Where (almost) every name has one key, the memory has no evidence of how far views of one object spread.
///   It then assumes only that a taught object's new view is at least as similar to the memory as a
///   never-taught object is (the worst case: features that cannot tell objects apart), and the threshold is at
///   most the lowest of the never-taught objects' best similarities (`unknown_best`: each left-out name
///   against the others). "No idea" is kept for what is less like this memory than every taught object is
///   like the rest — a photo unlike anything taught. (The β-quantile there, as before, refused up to β of the
///   taught objects' views where the nearest key was right: on COIL with keys compared as they are, `default`
///   fell 0.5–0.8 points below its own nearest neighbour.)
/// - Where names have several keys, each such key is also a new view of a taught object as seen from the
///   others: its similarity to the nearest other key of its own name (`known_best`, out of sample: the name
///   left out of the whitening), and the threshold is also at most its β-quantile. Both bounds hold: views
///   taught from one sentence are neighbours, more alike than a later view of the object is to them.
/// - Where the keys of different names point the same way (`alike`: median cosine ≥
///   [`whiten::SHARED_COSINE`]), a new view of a taught object is often less like its key than taught objects
///   are like each other, so the worst case is the one that matters and its bound must not be guessed from too
///   few samples. With fewer than 1/β names (ten at β = 0.1) there is no "no idea" at all; from there on the
///   bound is also at most a lower tolerance bound of those best similarities (taken as normal: at most β of
///   them below it, with [`CONFIDENCE`]), which lies below their lowest while they are few. (With ten names,
///   the lowest of ten similarities alone refused two views of COIL objects that the nearest key named right:
///   `default` 0.02 points below its own 1nn over the incremental protocol, MobileNetV2-384.)
/// - Where the keys are far apart (different photos), the lowest best similarity bounds it at any number of
///   names, as with many: "no idea" is kept for what is less like the memory than every taught object is like
///   the rest (the Hubble deep field among a cat, a cup and a motorcycle is still refused:
///   tests/controller_dialogue.rs). Below ten names the α rule used to decide alone there, and it refused COIL
///   views that their own key named right with six and seven names (EfficientNet-Lite0: 0.449 against 0.467).
///
/// The β-quantile is by nearest rank ([`stats::quantile`]).
fn known_refusal_bound(
    known_best: &[f64],
    unknown_best: &[f64],
    false_reject: f64,
    alike: bool,
) -> Option<f32> {
    // A β-quantile cannot be told from fewer than 1/β samples (with 5 names, the lowest of 5 is the
    // 20 % point at best).
    let needed = (1.0 / false_reject).ceil() as usize;
    let known = if known_best.len() >= needed.max(KNOWN_SAMPLES) {
        stats::quantile(known_best, false_reject)
    } else {
        None
    };
    let lowest = unknown_best.iter().copied().reduce(f64::min);
    let unknown = if !alike {
        lowest
    } else if unknown_best.len() >= needed {
        let tolerance = stats::lower_tolerance_bound(unknown_best, false_reject, CONFIDENCE);
        lowest.map(|l| tolerance.map_or(l, |t| l.min(t)))
    } else {
        // Keys of different names that point the same way (shop shelves, one turntable) say that these
        // features tell objects apart by small margins: a new view of a taught object is often less like its
        // key than the few taught objects are like each other (grocery: the lowest of them refused 17 % of
        // the questions with two names taught), and nothing yet says by how much. Until 1/β names are known
        // the nearest key is named.
        Some(f64::NEG_INFINITY)
    };
    match (known, unknown) {
        (Some(k), Some(u)) => Some(k.min(u) as f32),
        (k, u) => k.or(u).map(|b| b as f32),
    }
}

/// μ + z·σ (median and scaled MAD of `sims`) for the best of `names` draws, capped; `None` without samples.
fn tail_threshold(sims: &[f64], names: usize, false_accept: f64) -> Option<f32> {
    let median = stats::median(sims)?;
    let sd = stats::scaled_mad(sims)?;
    // Upper tail of the maximum of `names` independent draws: 1 − (1 − α)^(1/m), computed without
    // cancellation for large m.
    let tail = -((1.0 - false_accept).ln() / names as f64).exp_m1();
    let z = -stats::normal_quantile(tail);
    // With a handful of names the sample is a few pairs and its spread says little (three names give three
    // pairs, and μ + z·σ came out at 0.99, refusing even a mirrored view of a taught object). A new view of a
    // taught object is taken to be nearer its key than halfway from "a different object" (μ) to "the same
    // image" (1): the threshold never goes above that midpoint.
    let ceiling = (median + 1.0) / 2.0;
    Some((median + z * sd).min(ceiling) as f32)
}
