//! Teaching one name from several views at once: the frames seen while "This is a cup." was said.
//!
//! Consecutive frames of a camera are mostly the same picture; storing each as a key would fill the memory
//! with copies that add nothing and give the name more weight than others only because the sentence was
//! long. [`select_views`] keeps the views that add information: the view in view at the end (the anchor,
//! what a one-view teaching stores) always, then, greedily, the view least like everything kept so far
//! (the name's stored keys included), as long as it is not a near copy of one of them
//! (`duplicate_similarity`) and still looks like the anchor's object (`same_object_similarity`: a hand or
//! the previous object in the first frames of the sentence is not the cup), up to `max_keys` new keys.
//! Similarities are cosines of the features as they are, as the memory's own "same view" check is judged
//! (a whitening fitted on near-identical keys would magnify the camera's jitter into a difference).

use serde::{Deserialize, Serialize};

use crate::{kernel, AssociationMemory, MemoryError};

/// How the views of one teaching are chosen; the defaults are measured (docs/evaluation.md, "Teaching from
/// several views").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ViewSelection {
    /// At most this many keys are added by one teaching (at least 1: the anchor).
    pub max_keys: usize,
    /// A view at least this similar to a kept view or a stored key of the name adds nothing.
    pub duplicate_similarity: f32,
    /// A view less similar than this to the anchor is taken for something else and not kept.
    pub same_object_similarity: f32,
}

impl Default for ViewSelection {
    fn default() -> Self {
        Self {
            max_keys: 5,
            duplicate_similarity: 0.98,
            same_object_similarity: 0.5,
        }
    }
}

impl ViewSelection {
    /// Only the anchor: what teaching from one view stores.
    pub fn one_view() -> Self {
        Self {
            max_keys: 1,
            ..Self::default()
        }
    }

    fn check(&self) -> Result<(), MemoryError> {
        let bad = |what: &str| Err(MemoryError::InvalidConfig(what.to_string()));
        if self.max_keys == 0 {
            return bad("max_keys must be at least 1");
        }
        if !(self.duplicate_similarity.is_finite() && self.same_object_similarity.is_finite()) {
            return bad("duplicate_similarity and same_object_similarity must be finite numbers");
        }
        Ok(())
    }
}

/// What one teaching from several views did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ViewsTaught {
    /// Views offered.
    pub offered: usize,
    /// Keys added (the views kept).
    pub stored: usize,
}

/// The indices into `views` to store, the anchor (`views`' last element, the newest) first; empty when
/// `views` is. `stored` are the keys the name already has. Views of another length than the anchor's, or of
/// zero length, are never kept (the memory would refuse them).
pub fn select_views(stored: &[&[f32]], views: &[&[f32]], selection: &ViewSelection) -> Vec<usize> {
    let Some(anchor_index) = views.len().checked_sub(1) else {
        return Vec::new();
    };
    let dim = views[anchor_index].len();
    let unit = |v: &[f32]| -> Option<Vec<f32>> {
        let norm = kernel::dot(v, v).sqrt();
        (v.len() == dim && norm > 0.0 && norm.is_finite())
            .then(|| v.iter().map(|x| x / norm).collect())
    };
    let units: Vec<Option<Vec<f32>>> = views.iter().map(|v| unit(v)).collect();
    let mut chosen = vec![anchor_index];
    let Some(anchor) = units[anchor_index].clone() else {
        return chosen;
    };
    // For every candidate, its highest similarity to anything kept so far.
    let mut nearest: Vec<f32> = units
        .iter()
        .map(|u| {
            let Some(u) = u else {
                return f32::INFINITY;
            };
            stored
                .iter()
                .filter_map(|k| unit(k))
                .map(|k| kernel::dot(&k, u))
                .fold(kernel::dot(&anchor, u), f32::max)
        })
        .collect();
    nearest[anchor_index] = f32::INFINITY;
    while chosen.len() < selection.max_keys {
        let candidate = units
            .iter()
            .enumerate()
            .filter_map(|(i, u)| u.as_ref().map(|u| (i, u)))
            .filter(|(i, u)| {
                nearest[*i] < selection.duplicate_similarity
                    && kernel::dot(&anchor, u) >= selection.same_object_similarity
            })
            .min_by(|a, b| nearest[a.0].total_cmp(&nearest[b.0]));
        let Some((next, next_unit)) = candidate else {
            break;
        };
        let next_unit = next_unit.clone();
        chosen.push(next);
        nearest[next] = f32::INFINITY;
        for (n, u) in nearest.iter_mut().zip(&units) {
            if let Some(u) = u {
                *n = n.max(kernel::dot(&next_unit, u));
            }
        }
    }
    chosen
}

/// Teaches (or, with `corrected`, corrects) `name` from `views`, oldest first, keeping those
/// [`select_views`] chooses against the name's stored keys. The anchor is taught first, so a failure there
/// (a bad name, a wrong dimension) leaves the memory as it was; a later view that the memory refuses is
/// skipped. Returns what was offered and stored.
pub fn teach_views(
    memory: &mut dyn AssociationMemory,
    name: &str,
    views: &[&[f32]],
    corrected: bool,
    selection: &ViewSelection,
) -> Result<ViewsTaught, MemoryError> {
    selection.check()?;
    let set = memory.associations();
    let own: Vec<&[f32]> = match set.index_of(name) {
        Some(label) => (0..set.len())
            .filter(|&j| set.labels()[j] as usize == label)
            .map(|j| set.key(j))
            .collect(),
        None => Vec::new(),
    };
    let chosen = select_views(&own, views, selection);
    let chosen: Vec<Vec<f32>> = chosen.iter().map(|&i| views[i].to_vec()).collect();
    let mut stored = 0;
    for (n, view) in chosen.iter().enumerate() {
        let result = if corrected {
            memory.correct(name, view)
        } else {
            memory.teach(name, view)
        };
        match result {
            Ok(()) => stored += 1,
            Err(e) if n == 0 => return Err(e),
            Err(e) => tracing::debug!(name, "a further view was not taught: {e}"),
        }
    }
    Ok(ViewsTaught {
        offered: views.len(),
        stored,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{CosineConfig, MemoryConfig};

    fn at(angle_deg: f32) -> Vec<f32> {
        let a = angle_deg.to_radians();
        vec![a.cos(), a.sin(), 0.0]
    }

    #[test]
    fn the_anchor_first_then_the_views_that_differ_most() {
        // A still scene (copies of 0°), then the object turned to 15° and 30°; the anchor is the last, at 0°.
        let views = [at(0.0), at(0.5), at(30.0), at(15.0), at(0.2), at(0.0)];
        let refs: Vec<&[f32]> = views.iter().map(Vec::as_slice).collect();
        let chosen = select_views(&[], &refs, &ViewSelection::default());
        assert_eq!(
            chosen,
            [5, 2, 3],
            "0.5° and 0.2° are copies of what is kept"
        );
        let two = ViewSelection {
            max_keys: 2,
            ..ViewSelection::default()
        };
        assert_eq!(select_views(&[], &refs, &two), [5, 2]);
        assert_eq!(select_views(&[], &refs, &ViewSelection::one_view()), [5]);
        assert!(select_views(&[], &[], &ViewSelection::default()).is_empty());
    }

    #[test]
    fn stored_keys_and_other_objects_add_nothing() {
        let views = [at(100.0), at(30.0), at(0.0)];
        let refs: Vec<&[f32]> = views.iter().map(Vec::as_slice).collect();
        let stored = at(29.0);
        // 30° is a copy of a stored key; 100° (cosine −0.17 to the anchor) is something else.
        assert_eq!(
            select_views(&[&stored], &refs, &ViewSelection::default()),
            [2]
        );
        let odd = [
            vec![0.0, 0.0, 0.0],
            vec![1.0, f32::NAN, 0.0],
            vec![1.0],
            at(0.0),
        ];
        let refs: Vec<&[f32]> = odd.iter().map(Vec::as_slice).collect();
        assert_eq!(select_views(&[], &refs, &ViewSelection::default()), [3]);
    }

    #[test]
    fn teaching_views_adds_only_the_chosen_keys() {
        let mut memory = MemoryConfig::Default(CosineConfig::default())
            .build_empty(3)
            .unwrap();
        let views = [at(20.0), at(0.1), at(0.0)];
        let refs: Vec<&[f32]> = views.iter().map(Vec::as_slice).collect();
        let selection = ViewSelection::default();
        let taught = teach_views(memory.as_mut(), "cup", &refs, false, &selection).unwrap();
        assert_eq!(
            taught,
            ViewsTaught {
                offered: 3,
                stored: 2
            }
        );
        assert_eq!(memory.len(), 2);
        // The same views again add nothing but the anchor: every other view is a stored key now.
        let again = teach_views(memory.as_mut(), "cup", &refs, false, &selection).unwrap();
        assert_eq!(again.stored, 1);
        let bad = teach_views(memory.as_mut(), " cup", &refs, false, &selection);
        assert!(matches!(bad, Err(MemoryError::InvalidName(_))));
        assert_eq!(memory.len(), 3, "a refused teaching changes nothing");
        let zero = ViewSelection {
            max_keys: 0,
            ..ViewSelection::default()
        };
        assert!(teach_views(memory.as_mut(), "cup", &refs, false, &zero).is_err());
    }
}
