//! Our association memory: the nearest stored key by cosine similarity, with a calibrated "no idea".
//!
//! - Every teaching adds a key; a name has as many keys (views) as it was taught, and there is no cap on names.
//! - Features are compared by angle (L2-normalised), optionally after subtracting the mean of all stored keys
//!   (`centre`), which removes what all features of a backbone share (background, lighting) once at least two
//!   names are known. The answer is the name of the most similar key; on a tie the newest key wins, so the
//!   latest thing the user said about a view counts.
//! - "No idea" ([`NoIdeaRule::Adaptive`]): below a threshold calibrated on the stored keys themselves, so that
//!   an object never taught is named with probability about α (`false_accept`) and a new view of a taught
//!   object is refused with probability at most about β (`false_reject`); see [`crate::calibration`].
//! - Whitening (`whiten = λ`, on by default): once four names are known, features are compared after a
//!   shrinkage whitening estimated from the stored keys where the keys say it helps (see [`crate::whiten`]):
//!   it damps how views of one name vary where names have several keys, and otherwise the few directions
//!   that dominate every feature of a backbone, if its keys of different names point mostly the same way; it
//!   subsumes centring. With `whiten` set the threshold is calibrated out of sample, whitened or not.
//! - Corrections add the new key like a teaching, and remove keys of other names that are near duplicates of
//!   it (similarity ≥ `duplicate_similarity`): the same view cannot be two things, and the user's latest word
//!   wins. Keys of other names further away stay; the new key is nearer to the corrected view than any of
//!   them, so the correction holds at once without erasing another object taught from a similar view.

use crate::whiten::Whitening;
use crate::{
    calibration, kernel, Answer, AssociationMemory, Associations, MemoryError, MemoryKind, NoIdea,
};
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
    /// The threshold calibrated on the stored keys (the module documentation says how).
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

/// Whitening starts with this many names: with fewer, what they share cannot be told from what tells them apart
/// (three centred keys are always 120° apart), and leaving one out to calibrate the threshold would leave too
/// few; until then features are compared as they are.
const WHITEN_NAMES: usize = 4;

/// What is computed from the stored keys, once after every change.
#[derive(Debug, Clone)]
pub(crate) struct Derived {
    /// Subtracted from every feature before normalising (zeros when centring is off or not yet possible).
    pub(crate) centre: Vec<f32>,
    /// The keys, centred and L2-normalised, row-major; a key of zero length stays zeros.
    pub(crate) rows: Vec<f32>,
    /// The current no-idea threshold on cosine similarity.
    threshold: f32,
    /// The whitening in use (replaces the centre), once [`WHITEN_NAMES`] names are known.
    pub(crate) whitening: Option<Whitening>,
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
        derived.threshold = calibration::threshold(&self.config, derived, &self.set);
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
            let unit = kernel::unit(feature.to_vec());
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

fn derive(config: &CosineConfig, set: &Associations) -> Derived {
    let dim = set.dim();
    if let Some(shrinkage) = config
        .whiten
        .filter(|_| set.vocabulary().len() >= WHITEN_NAMES)
    {
        let all: Vec<usize> = (0..set.len()).collect();
        if let Some(whitening) = Whitening::choose(set, &all, shrinkage) {
            let mut rows = Vec::with_capacity(set.len() * dim);
            for j in 0..set.len() {
                rows.extend(kernel::unit(whitening.apply(set.key(j))));
            }
            let mut derived = Derived {
                centre: vec![0f32; dim],
                rows,
                threshold: f32::NEG_INFINITY,
                whitening: Some(whitening),
            };
            derived.threshold = calibration::threshold(config, &derived, set);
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
    derived.threshold = calibration::threshold(config, &derived, set);
    derived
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

    fn teach(&mut self, name: &str, feature: &[f32]) -> Result<(), MemoryError> {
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
