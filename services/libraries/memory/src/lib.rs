//! Association memories of whatisthis: they link feature vectors (what the camera sees) to names (what the user
//! said), answer "what is this?" for a new feature, and keep what they learned in a crash-safe file.
//!
//! Two memories sit behind one trait, [`AssociationMemory`], chosen by [`MemoryConfig`]:
//! - [`PaperMemory`] (`kind = "paper"`): exactly the mechanism of Lucny & Petrovič, with its limits;
//! - [`CosineMemory`] (`kind = "default"`): ours — nearest stored key by cosine similarity, any number of names
//!   and keys per name, and a calibrated "I have no idea".
//!
//! [`MemoryStore`] saves and loads the shared [`Associations`] (vocabulary and key–value pairs) with
//! write-then-rename and fsync, and reports a damaged file instead of replacing it.
//!
//! This crate is pure logic plus one file: it must never talk to the blackboard, spawn threads or processes,
//! read the clock except to name a quarantined file, or lose a stored association silently.

mod associations;
mod calibration;
mod cosine;
mod kernel;
mod paper;
mod store;
mod views;
mod whiten;

pub use associations::{Associations, MAX_NAME_BYTES};
pub use cosine::{CosineConfig, CosineMemory, NoIdeaRule};
pub use paper::{decodable_names, PaperConfig, PaperMemory};
pub use store::{MemoryStore, StoreError, FORMAT_VERSION};
pub use views::{select_views, teach_views, ViewSelection, ViewsTaught};

use serde::{Deserialize, Serialize};

/// What a memory says about a feature.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer {
    /// "This is a `name`."
    Name {
        /// The name, as taught.
        name: String,
        /// How sure the memory is, in its own units: `max(q·k)/n` for the paper's memory, the cosine
        /// similarity of the nearest key for ours.
        confidence: f32,
    },
    /// "I have no idea."
    NoIdea {
        /// Why.
        reason: NoIdea,
    },
}

impl Answer {
    /// The name, if there is one.
    pub fn name(&self) -> Option<&str> {
        match self {
            Answer::Name { name, .. } => Some(name),
            Answer::NoIdea { .. } => None,
        }
    }
}

/// Why a memory has no idea.
#[derive(Debug, Clone, PartialEq)]
pub enum NoIdea {
    /// Nothing has been taught.
    Empty,
    /// The paper's decoded index is not a vocabulary index (negative, or past the last name).
    OutsideVocabulary {
        /// The decoded index.
        index: i64,
        /// The confidence, as in [`Answer::Name`].
        confidence: f32,
    },
    /// The confidence is below the memory's threshold: the object looks like nothing taught.
    BelowThreshold {
        /// The name that would have been said.
        nearest: String,
        /// The confidence, as in [`Answer::Name`].
        confidence: f32,
        /// The threshold it missed.
        threshold: f32,
    },
}

/// Errors of the memories. Every failing call leaves the memory exactly as it was.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MemoryError {
    /// The feature has the wrong number of floats (e.g. the vision model was changed).
    #[error(
        "feature has {got} values but this memory holds features of dimension {expected}; was the vision \
         model changed? Use a memory file made with this model or forget everything"
    )]
    WrongDimension {
        /// The memory's dimension.
        expected: usize,
        /// The feature's length.
        got: usize,
    },
    /// The feature holds NaN or infinity.
    #[error("feature value {index} is not a finite number")]
    NonFinite {
        /// The first bad element.
        index: usize,
    },
    /// The feature cannot be normalised (all zeros, or equal to the centre).
    #[error("feature has zero length and cannot be compared by angle")]
    ZeroFeature,
    /// A memory for zero-length features was asked for.
    #[error("feature dimension must be at least 1")]
    ZeroDimension,
    /// Empty, padded, over-long or control-character name (the first 40 characters are shown).
    #[error("invalid name {0:?}: names must be 1 to {MAX_NAME_BYTES} bytes, trimmed, without control characters")]
    InvalidName(String),
    /// A configuration value is out of range.
    #[error("invalid memory configuration: {0}")]
    InvalidConfig(String),
    /// Parts of a stored set do not fit together.
    #[error("inconsistent associations: {0}")]
    Inconsistent(String),
}

/// Which mechanism a memory uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MemoryKind {
    /// [`PaperMemory`].
    Paper,
    /// [`CosineMemory`].
    Default,
}

/// An association memory: teach names for features, ask for the name of a feature.
///
/// Names are stored exactly as given; the caller normalises them (the `grammar` crate does).
pub trait AssociationMemory: Send + Sync {
    /// Which mechanism this is.
    fn kind(&self) -> MemoryKind;
    /// Floats per feature.
    fn dim(&self) -> usize {
        self.associations().dim()
    }
    /// Associates `name` with `feature` ("This is a cup.").
    fn teach(&mut self, name: &str, feature: &[f32]) -> Result<(), MemoryError>;
    /// Associates `name` with `feature` after a wrong answer ("No, this is a bottle."); unless a memory says
    /// otherwise, exactly as it would be taught.
    fn correct(&mut self, name: &str, feature: &[f32]) -> Result<(), MemoryError> {
        self.teach(name, feature)
    }
    /// The name for `feature`, or no idea.
    fn ask(&self, feature: &[f32]) -> Result<Answer, MemoryError>;
    /// Removes every key of `name`; returns how many keys went (0 for an unknown name).
    fn forget(&mut self, name: &str) -> usize;
    /// Removes everything.
    fn forget_all(&mut self);
    /// What is stored, for saving and inspection.
    fn associations(&self) -> &Associations;
    /// Known names, in vocabulary order.
    fn names(&self) -> &[String] {
        self.associations().vocabulary()
    }
    /// Number of stored key–value pairs.
    fn len(&self) -> usize {
        self.associations().len()
    }
    /// True when nothing is stored.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Which memory to build and its settings; in TOML, e.g. `kind = "paper"` with `phi = 0.1`, or
/// `kind = "default"` with `centre = true`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum MemoryConfig {
    /// The paper's memory.
    Paper(PaperConfig),
    /// Ours.
    Default(CosineConfig),
}

impl Default for MemoryConfig {
    fn default() -> Self {
        MemoryConfig::Default(CosineConfig::default())
    }
}

impl MemoryConfig {
    /// The mechanism this configuration selects.
    pub fn kind(&self) -> MemoryKind {
        match self {
            MemoryConfig::Paper(_) => MemoryKind::Paper,
            MemoryConfig::Default(_) => MemoryKind::Default,
        }
    }

    /// Builds the configured memory holding `associations` (e.g. loaded by [`MemoryStore::load`]).
    pub fn build(
        &self,
        associations: Associations,
    ) -> Result<Box<dyn AssociationMemory>, MemoryError> {
        Ok(match self {
            MemoryConfig::Paper(c) => Box::new(PaperMemory::new(c.clone(), associations)?),
            MemoryConfig::Default(c) => Box::new(CosineMemory::new(c.clone(), associations)?),
        })
    }

    /// Builds the configured memory, empty, for features of `dim` floats.
    pub fn build_empty(&self, dim: usize) -> Result<Box<dyn AssociationMemory>, MemoryError> {
        self.build(Associations::new(dim)?)
    }
}

#[cfg(test)]
mod tests;
