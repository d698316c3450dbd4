//! The paper's association memory, reproduced exactly (Lucny & Petrovič, and the authors' code).
//!
//! Keys K (l×n) are raw features; the value of a key is (cos iφ, sin iφ) for the vocabulary index i of its
//! name. An answer is o = softmax(q·Kᵀ/√n)·V, decoded as i = round(atan2(o_y, o_x)/φ). Every teaching phrase,
//! correction included, appends one key–value pair.
//!
//! Its limits are kept on purpose, because the evaluation compares against them: atan2 lies in (−π, π], so
//! only indices with iφ ≤ π decode to themselves — 16 names at φ = 0.2 (indices 0…15), 32 at φ = 0.1. A
//! later name is stored like any other, but its own key decodes to a negative index (no idea) or, once iφ is
//! within φ/2 of 2π or beyond, to the index of another name (a wrong name); see [`decodable_names`].

use crate::{kernel, Answer, AssociationMemory, Associations, MemoryError, MemoryKind, NoIdea};
use serde::{Deserialize, Serialize};

/// Settings of the paper's memory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PaperConfig {
    /// Angle between the values of consecutive names, radians: 0.2 in the paper, 0.1 in a later version.
    pub phi: f32,
    /// Optional unknown-object check: no idea when max(q·kᵢ)/n is below this (authors: off by default; 9 in
    /// one version, 6.2 later, for features of norm ≈ 60).
    pub threshold: Option<f32>,
}

impl Default for PaperConfig {
    fn default() -> Self {
        Self {
            phi: 0.2,
            threshold: None,
        }
    }
}

/// The paper's memory; see the module documentation.
#[derive(Debug, Clone)]
pub struct PaperMemory {
    config: PaperConfig,
    set: Associations,
}

impl PaperMemory {
    /// A memory holding `set`.
    pub fn new(config: PaperConfig, set: Associations) -> Result<Self, MemoryError> {
        if !(config.phi.is_finite() && config.phi > 0.0) {
            return Err(MemoryError::InvalidConfig(format!(
                "phi must be a positive angle, not {}",
                config.phi
            )));
        }
        if config.threshold.is_some_and(|t| !t.is_finite()) {
            return Err(MemoryError::InvalidConfig(
                "threshold must be a finite number".into(),
            ));
        }
        Ok(Self { config, set })
    }

    /// The settings.
    pub fn config(&self) -> &PaperConfig {
        &self.config
    }
}

/// The index that the value of index `i` decodes to at angle step `phi`, exactly as an answer is decoded.
fn decode(angle: f64, phi: f64) -> i64 {
    (angle / phi).round() as i64
}

/// How many of the first vocabulary indices decode back to themselves at angle step `phi` — the paper's
/// name capacity (16 at φ = 0.2, 32 at φ = 0.1). Names after these can never be answered.
pub fn decodable_names(phi: f32) -> usize {
    let phi = phi as f64;
    (0..)
        .take_while(|&i| {
            let angle = i as f64 * phi;
            decode(angle.sin().atan2(angle.cos()), phi) == i
        })
        .count()
}

impl AssociationMemory for PaperMemory {
    fn kind(&self) -> MemoryKind {
        MemoryKind::Paper
    }

    fn teach(&mut self, name: &str, feature: &[f32]) -> Result<(), MemoryError> {
        self.set.push(name, feature).map(|_| ())
    }

    fn ask(&self, feature: &[f32]) -> Result<Answer, MemoryError> {
        self.set.check_feature(feature)?;
        if self.set.is_empty() {
            return Ok(Answer::NoIdea {
                reason: NoIdea::Empty,
            });
        }
        let n = self.set.dim();
        let mut dots = vec![0f32; self.set.len()];
        kernel::dots(self.set.keys(), n, feature, &mut dots);
        let max = dots.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let confidence = max / n as f32;
        let phi = self.config.phi as f64;
        // Softmax shifted by its maximum: the same weights, without overflow at raw dot products of thousands.
        // Its normalising sum is left out because atan2 does not change when both coordinates are scaled.
        let scale = 1.0 / (n as f64).sqrt();
        let (mut ox, mut oy) = (0f64, 0f64);
        for (&d, &label) in dots.iter().zip(self.set.labels()) {
            let w = ((d as f64 - max as f64) * scale).exp();
            let angle = label as f64 * phi;
            ox += w * angle.cos();
            oy += w * angle.sin();
        }
        let index = decode(oy.atan2(ox), phi);
        let vocabulary = self.set.vocabulary();
        let Some(name) = usize::try_from(index).ok().and_then(|i| vocabulary.get(i)) else {
            return Ok(Answer::NoIdea {
                reason: NoIdea::OutsideVocabulary { index, confidence },
            });
        };
        if let Some(threshold) = self.config.threshold {
            if confidence < threshold {
                let reason = NoIdea::BelowThreshold {
                    nearest: name.clone(),
                    confidence,
                    threshold,
                };
                return Ok(Answer::NoIdea { reason });
            }
        }
        Ok(Answer::Name {
            name: name.clone(),
            confidence,
        })
    }

    fn forget(&mut self, name: &str) -> usize {
        self.set.remove_name(name)
    }

    fn forget_all(&mut self) {
        self.set.clear();
    }

    fn associations(&self) -> &Associations {
        &self.set
    }
}
