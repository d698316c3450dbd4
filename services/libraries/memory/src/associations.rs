//! The stored facts both memories share: the vocabulary and the key–value pairs.

use crate::MemoryError;

/// The longest name a memory stores, in bytes. The grammar's names are far shorter; this only keeps a
/// faulty caller from filling the file with one huge string.
pub const MAX_NAME_BYTES: usize = 256;

/// Vocabulary and key–value pairs: every key is a feature vector of `dim` floats, its value the index of a
/// name in the vocabulary. Names are in the order they were first taught (the paper's index `i`); a name with
/// no key left is removed and later names move down one place.
#[derive(Debug, Clone, PartialEq)]
pub struct Associations {
    dim: usize,
    vocabulary: Vec<String>,
    keys: Vec<f32>,
    labels: Vec<u32>,
}

impl Associations {
    /// An empty set for features of `dim` floats; `dim` must be at least 1.
    pub fn new(dim: usize) -> Result<Self, MemoryError> {
        if dim == 0 {
            return Err(MemoryError::ZeroDimension);
        }
        Ok(Self {
            dim,
            vocabulary: Vec::new(),
            keys: Vec::new(),
            labels: Vec::new(),
        })
    }

    /// Builds a set from its parts (as read from a file), checking that they fit together: `keys` holds
    /// `labels.len()` rows of `dim` finite floats, every label indexes `vocabulary`, every name is valid,
    /// unique and has at least one key.
    pub fn from_parts(
        dim: usize,
        vocabulary: Vec<String>,
        keys: Vec<f32>,
        labels: Vec<u32>,
    ) -> Result<Self, MemoryError> {
        let mut set = Self::new(dim)?;
        if keys.len() != labels.len().saturating_mul(dim) {
            return Err(MemoryError::Inconsistent(format!(
                "{} key floats for {} keys of dimension {dim}",
                keys.len(),
                labels.len()
            )));
        }
        let mut used = vec![false; vocabulary.len()];
        let mut seen = std::collections::HashSet::with_capacity(vocabulary.len());
        for name in &vocabulary {
            check_name(name)?;
            if !seen.insert(name.as_str()) {
                return Err(MemoryError::Inconsistent(format!(
                    "name {name:?} appears twice"
                )));
            }
        }
        for &label in &labels {
            match used.get_mut(label as usize) {
                Some(u) => *u = true,
                None => {
                    return Err(MemoryError::Inconsistent(format!(
                        "label {label} outside a vocabulary of {} names",
                        vocabulary.len()
                    )))
                }
            }
        }
        if let Some(i) = used.iter().position(|u| !u) {
            return Err(MemoryError::Inconsistent(format!(
                "name {:?} has no key",
                vocabulary[i]
            )));
        }
        if let Some(i) = keys.iter().position(|x| !x.is_finite()) {
            return Err(MemoryError::NonFinite { index: i % dim });
        }
        set.vocabulary = vocabulary;
        set.keys = keys;
        set.labels = labels;
        Ok(set)
    }

    /// Floats per feature.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Names, in vocabulary order.
    pub fn vocabulary(&self) -> &[String] {
        &self.vocabulary
    }

    /// Number of key–value pairs.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// True when nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// All keys, row-major (`len() × dim()`).
    pub fn keys(&self) -> &[f32] {
        &self.keys
    }

    /// Key `j`.
    pub fn key(&self, j: usize) -> &[f32] {
        &self.keys[j * self.dim..(j + 1) * self.dim]
    }

    /// The vocabulary index of every key.
    pub fn labels(&self) -> &[u32] {
        &self.labels
    }

    /// The vocabulary index of `name`, if it is known.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.vocabulary.iter().position(|n| n == name)
    }

    /// Checks `feature` against this set's dimension and for non-finite values.
    pub fn check_feature(&self, feature: &[f32]) -> Result<(), MemoryError> {
        if feature.len() != self.dim {
            return Err(MemoryError::WrongDimension {
                expected: self.dim,
                got: feature.len(),
            });
        }
        match feature.iter().position(|x| !x.is_finite()) {
            Some(index) => Err(MemoryError::NonFinite { index }),
            None => Ok(()),
        }
    }

    /// Appends one key–value pair, adding `name` to the vocabulary if it is new; returns the name's index.
    pub(crate) fn push(&mut self, name: &str, feature: &[f32]) -> Result<usize, MemoryError> {
        check_name(name)?;
        self.check_feature(feature)?;
        let index = match self.index_of(name) {
            Some(i) => i,
            None => {
                self.vocabulary.push(name.to_string());
                self.vocabulary.len() - 1
            }
        };
        let label = u32::try_from(index)
            .map_err(|_| MemoryError::Inconsistent("vocabulary full".into()))?;
        self.keys.extend_from_slice(feature);
        self.labels.push(label);
        Ok(index)
    }

    /// Removes the keys for which `remove(j)` is true, then every name left without a key; returns how many
    /// keys went.
    pub(crate) fn remove_keys(&mut self, mut remove: impl FnMut(usize) -> bool) -> usize {
        let dim = self.dim;
        let mut kept = 0;
        for j in 0..self.labels.len() {
            if remove(j) {
                continue;
            }
            if kept != j {
                self.labels[kept] = self.labels[j];
                self.keys.copy_within(j * dim..(j + 1) * dim, kept * dim);
            }
            kept += 1;
        }
        let removed = self.labels.len() - kept;
        self.labels.truncate(kept);
        self.keys.truncate(kept * dim);
        self.prune_vocabulary();
        removed
    }

    /// Removes every key of `name`; returns how many.
    pub(crate) fn remove_name(&mut self, name: &str) -> usize {
        let Some(target) = self.index_of(name) else {
            return 0;
        };
        let labels = self.labels.clone();
        self.remove_keys(|j| labels[j] as usize == target)
    }

    /// Removes everything.
    pub(crate) fn clear(&mut self) {
        self.vocabulary.clear();
        self.keys.clear();
        self.labels.clear();
    }

    fn prune_vocabulary(&mut self) {
        let mut used = vec![false; self.vocabulary.len()];
        for &l in &self.labels {
            used[l as usize] = true;
        }
        if used.iter().all(|u| *u) {
            return;
        }
        let mut new_index = vec![0u32; used.len()];
        let mut next = 0u32;
        for (i, u) in used.iter().enumerate() {
            new_index[i] = next;
            next += u32::from(*u);
        }
        for l in &mut self.labels {
            *l = new_index[*l as usize];
        }
        let mut i = 0;
        self.vocabulary.retain(|_| {
            i += 1;
            used[i - 1]
        });
    }
}

/// A name the memory accepts: not empty, no surrounding white space, at most [`MAX_NAME_BYTES`] bytes, no
/// control characters.
pub(crate) fn check_name(name: &str) -> Result<(), MemoryError> {
    let bad = name.is_empty()
        || name.len() > MAX_NAME_BYTES
        || name.trim() != name
        || name.chars().any(char::is_control);
    if bad {
        let shown: String = name.chars().take(40).collect();
        return Err(MemoryError::InvalidName(shown));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn removing_a_name_reindexes_later_names() {
        let mut set = Associations::new(2).unwrap();
        set.push("cup", &[1.0, 0.0]).unwrap();
        set.push("mug", &[0.0, 1.0]).unwrap();
        set.push("pen", &[1.0, 1.0]).unwrap();
        set.push("cup", &[2.0, 0.0]).unwrap();
        assert_eq!(set.remove_name("mug"), 1);
        assert_eq!(set.vocabulary(), ["cup", "pen"]);
        assert_eq!(set.labels(), [0, 1, 0]);
        assert_eq!(set.key(2), [2.0, 0.0]);
        assert_eq!(set.remove_name("nothing"), 0);
    }

    #[test]
    fn parts_that_do_not_fit_are_rejected() {
        let names = vec!["cup".to_string()];
        assert!(Associations::from_parts(2, names.clone(), vec![1.0, 2.0], vec![0]).is_ok());
        assert!(Associations::from_parts(2, names.clone(), vec![1.0], vec![0]).is_err());
        assert!(Associations::from_parts(2, names.clone(), vec![1.0, 2.0], vec![1]).is_err());
        assert!(Associations::from_parts(2, names.clone(), vec![], vec![]).is_err());
        assert!(Associations::from_parts(2, names, vec![f32::NAN, 2.0], vec![0]).is_err());
        assert!(Associations::from_parts(0, vec![], vec![], vec![]).is_err());
    }

    #[test]
    fn bad_names_are_rejected() {
        let mut set = Associations::new(1).unwrap();
        for name in ["", " cup", "a\nb", &"x".repeat(MAX_NAME_BYTES + 1)] {
            assert!(
                matches!(set.push(name, &[1.0]), Err(MemoryError::InvalidName(_))),
                "{name:?}"
            );
        }
        assert!(set.is_empty());
    }
}
