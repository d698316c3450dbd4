//! Behaviour of both memories and the store on synthetic features: a "view" of object k is its prototype plus
//! noise, with a component common to all objects, like the raw CLS features of a vision backbone.

use super::*;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const DIM: usize = 384;

/// Synthetic objects: random prototypes sharing one common direction.
struct World {
    rng: StdRng,
    common: Vec<f32>,
    prototypes: Vec<Vec<f32>>,
}

impl World {
    fn new(objects: usize, seed: u64) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let common = gaussian(&mut rng, DIM, 2.0);
        let prototypes = (0..objects)
            .map(|_| {
                let own = gaussian(&mut rng, DIM, 2.5);
                own.iter().zip(&common).map(|(a, b)| a + b).collect()
            })
            .collect();
        Self {
            rng,
            common,
            prototypes,
        }
    }

    /// A new view of object `k` (norm ≈ 60, like DINO's CLS features).
    fn view(&mut self, k: usize) -> Vec<f32> {
        let noise = gaussian(&mut self.rng, DIM, 1.2);
        self.prototypes[k]
            .iter()
            .zip(noise)
            .map(|(p, n)| p + n)
            .collect()
    }

    /// A view of something that shares nothing with the objects of this world (not even their common
    /// direction): less like every taught object than they are like each other.
    fn unrelated(&mut self) -> Vec<f32> {
        let own = gaussian(&mut self.rng, DIM, 2.5);
        let noise = gaussian(&mut self.rng, DIM, 1.2);
        own.iter().zip(noise).map(|(a, n)| a + n).collect()
    }

    /// A view of an object never taught.
    fn stranger(&mut self) -> Vec<f32> {
        let own = gaussian(&mut self.rng, DIM, 2.5);
        let noise = gaussian(&mut self.rng, DIM, 1.2);
        own.iter()
            .zip(&self.common)
            .zip(noise)
            .map(|((a, b), n)| a + b + n)
            .collect()
    }
}

fn gaussian(rng: &mut StdRng, n: usize, sd: f32) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let u1: f32 = rng.random::<f32>().max(1e-9);
            let u2: f32 = rng.random();
            sd * (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
        })
        .collect()
}

fn both() -> Vec<Box<dyn AssociationMemory>> {
    vec![
        MemoryConfig::Paper(PaperConfig::default())
            .build_empty(DIM)
            .unwrap(),
        MemoryConfig::default().build_empty(DIM).unwrap(),
    ]
}

fn name(k: usize) -> String {
    format!("object {k}")
}

#[test]
fn one_shot_naming() {
    for mut memory in both() {
        let mut world = World::new(10, 1);
        for k in 0..10 {
            let view = world.view(k);
            memory.teach(&name(k), &view).unwrap();
        }
        for k in 0..10 {
            let view = world.view(k);
            assert_eq!(
                memory.ask(&view).unwrap().name(),
                Some(name(k).as_str()),
                "{:?}",
                memory.kind()
            );
        }
        assert_eq!(memory.len(), 10);
        assert_eq!(memory.names().len(), 10);
    }
}

#[test]
fn correction_fixes_a_wrong_answer_at_once() {
    for mut memory in both() {
        let mut world = World::new(2, 2);
        let cup = world.view(0);
        memory.teach("cup", &cup).unwrap();
        memory.teach("pen", &world.view(1)).unwrap();
        // A bottle that looks much like the cup, with the same feature norm (see the next test for why).
        let bottle = like(&cup, &world.stranger());
        assert_eq!(
            memory.ask(&bottle).unwrap().name(),
            Some("cup"),
            "{:?}",
            memory.kind()
        );
        memory.correct("bottle", &bottle).unwrap();
        assert_eq!(
            memory.ask(&bottle).unwrap().name(),
            Some("bottle"),
            "{:?}",
            memory.kind()
        );
        assert_eq!(
            memory.ask(&cup).unwrap().name(),
            Some("cup"),
            "{:?}",
            memory.kind()
        );
        assert_eq!(memory.len(), 3, "a correction appends one pair");
    }
}

/// Three parts `near` and one part `other`, scaled to the norm of `near`.
fn like(near: &[f32], other: &[f32]) -> Vec<f32> {
    let mixed: Vec<f32> = near
        .iter()
        .zip(other)
        .map(|(a, b)| 0.75 * a + 0.25 * b)
        .collect();
    let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
    let scale = norm(near) / norm(&mixed);
    mixed.iter().map(|x| x * scale).collect()
}

/// A limit of the paper's raw dot products, kept on purpose: a correction taught from a view with a smaller
/// feature norm than the wrong key does not win its own view back. Ours compares angles and does.
#[test]
fn paper_correction_fails_for_a_weaker_view() {
    let mut world = World::new(1, 12);
    let cup = world.view(0);
    let bottle: Vec<f32> = like(&cup, &world.stranger())
        .iter()
        .map(|x| 0.8 * x)
        .collect();
    for mut memory in both() {
        memory.teach("cup", &cup).unwrap();
        memory.correct("bottle", &bottle).unwrap();
        let want = match memory.kind() {
            MemoryKind::Paper => "cup",
            MemoryKind::Default => "bottle",
        };
        assert_eq!(memory.ask(&bottle).unwrap().name(), Some(want));
    }
}

#[test]
fn correction_replaces_a_duplicate_view_in_ours_only() {
    let mut world = World::new(1, 3);
    let view = world.view(0);
    let mut ours = MemoryConfig::default().build_empty(DIM).unwrap();
    ours.teach("cup", &view).unwrap();
    ours.correct("mug", &view).unwrap();
    assert_eq!(ours.ask(&view).unwrap().name(), Some("mug"));
    assert_eq!(ours.names(), ["mug"]);
    let mut paper = MemoryConfig::Paper(PaperConfig::default())
        .build_empty(DIM)
        .unwrap();
    paper.teach("cup", &view).unwrap();
    paper.correct("mug", &view).unwrap();
    assert_eq!(paper.len(), 2, "the paper's memory only appends");
}

#[test]
fn no_idea_for_an_unrelated_feature() {
    let mut world = World::new(12, 4);
    let mut memory = MemoryConfig::default().build_empty(DIM).unwrap();
    for k in 0..12 {
        for _ in 0..2 {
            let view = world.view(k);
            memory.teach(&name(k), &view).unwrap();
        }
    }
    let mut no_idea = 0;
    for _ in 0..50 {
        let stranger = world.unrelated();
        if let Answer::NoIdea { reason } = memory.ask(&stranger).unwrap() {
            assert!(matches!(reason, NoIdea::BelowThreshold { .. }));
            no_idea += 1;
        }
    }
    assert!(
        no_idea >= 42,
        "only {no_idea} of 50 unknown objects got no idea"
    );
    for k in 0..12 {
        let view = world.view(k);
        assert_eq!(memory.ask(&view).unwrap().name(), Some(name(k).as_str()));
    }
}

#[test]
fn fixed_and_disabled_thresholds() {
    let mut world = World::new(3, 5);
    let config = |no_idea| {
        MemoryConfig::Default(CosineConfig {
            no_idea,
            ..CosineConfig::default()
        })
    };
    let mut off = config(NoIdeaRule::Off).build_empty(DIM).unwrap();
    let mut strict = config(NoIdeaRule::Fixed {
        min_similarity: 0.999,
    })
    .build_empty(DIM)
    .unwrap();
    for k in 0..3 {
        let view = world.view(k);
        off.teach(&name(k), &view).unwrap();
        strict.teach(&name(k), &view).unwrap();
    }
    let stranger = world.stranger();
    assert!(off.ask(&stranger).unwrap().name().is_some());
    assert!(strict.ask(&world.view(0)).unwrap().name().is_none());
}

#[test]
fn paper_memory_names_only_sixteen_at_phi_0_2() {
    assert_eq!(decodable_names(0.2), 16);
    assert_eq!(decodable_names(0.1), 32);
    let mut world = World::new(40, 6);
    let mut memory =
        PaperMemory::new(PaperConfig::default(), Associations::new(DIM).unwrap()).unwrap();
    let views: Vec<Vec<f32>> = (0..40).map(|k| world.view(k)).collect();
    for (k, view) in views.iter().enumerate() {
        memory.teach(&name(k), view).unwrap();
    }
    assert_eq!(memory.names().len(), 40, "every name is stored");
    for (k, view) in views.iter().enumerate() {
        let answer = memory.ask(view).unwrap();
        match k {
            0..=15 => assert_eq!(answer.name(), Some(name(k).as_str())),
            // iφ beyond π: atan2 wraps to a negative angle, a negative index.
            16..=30 => assert!(
                matches!(answer, Answer::NoIdea { reason: NoIdea::OutsideVocabulary { index, .. } } if index < 0),
                "{k}: {answer:?}"
            ),
            // iφ = 6.2 wraps to −0.08 ≈ index 0; later ones alias other names.
            _ => assert_ne!(answer.name(), Some(name(k).as_str()), "{k}"),
        }
    }
}

#[test]
fn paper_threshold_says_no_idea() {
    let mut world = World::new(2, 7);
    let config = PaperConfig {
        threshold: Some(1e6),
        ..PaperConfig::default()
    };
    let mut memory = MemoryConfig::Paper(config).build_empty(DIM).unwrap();
    let view = world.view(0);
    memory.teach("cup", &view).unwrap();
    assert!(matches!(
        memory.ask(&view).unwrap(),
        Answer::NoIdea {
            reason: NoIdea::BelowThreshold { .. }
        }
    ));
}

#[test]
fn wrong_dimension_and_bad_values_store_nothing() {
    for mut memory in both() {
        let mut world = World::new(1, 8);
        memory.teach("cup", &world.view(0)).unwrap();
        let short = vec![1.0; DIM - 1];
        let want = MemoryError::WrongDimension {
            expected: DIM,
            got: DIM - 1,
        };
        assert_eq!(memory.teach("mug", &short), Err(want.clone()));
        assert_eq!(memory.correct("mug", &short), Err(want.clone()));
        assert_eq!(memory.ask(&short), Err(want));
        let mut nan = world.view(0);
        nan[7] = f32::NAN;
        assert_eq!(
            memory.teach("mug", &nan),
            Err(MemoryError::NonFinite { index: 7 })
        );
        assert!(memory.teach("", &world.view(0)).is_err());
        assert_eq!(memory.len(), 1);
        assert_eq!(memory.names(), ["cup"]);
    }
    let mut ours = MemoryConfig::default().build_empty(DIM).unwrap();
    assert_eq!(
        ours.teach("cup", &[0.0; DIM]),
        Err(MemoryError::ZeroFeature)
    );
    assert!(MemoryConfig::default().build_empty(0).is_err());
}

#[test]
fn empty_memory_has_no_idea() {
    for memory in both() {
        assert_eq!(
            memory.ask(&[1.0; DIM]).unwrap(),
            Answer::NoIdea {
                reason: NoIdea::Empty
            }
        );
    }
}

#[test]
fn forget_a_name_and_everything() {
    for mut memory in both() {
        let mut world = World::new(3, 9);
        for k in 0..3 {
            for _ in 0..2 {
                let view = world.view(k);
                memory.teach(&name(k), &view).unwrap();
            }
        }
        assert_eq!(memory.forget(&name(0)), 2);
        assert_eq!(memory.forget("never taught"), 0);
        assert_eq!(memory.names(), [name(1), name(2)]);
        let view = world.view(2);
        assert_eq!(
            memory.ask(&view).unwrap().name(),
            Some(name(2).as_str()),
            "{:?}",
            memory.kind()
        );
        let view = world.view(0);
        assert_ne!(memory.ask(&view).unwrap().name(), Some(name(0).as_str()));
        memory.forget_all();
        assert!(memory.is_empty() && memory.names().is_empty());
    }
}

#[test]
fn any_dimension_works() {
    for dim in [2usize, 3, 1280] {
        let mut memory = MemoryConfig::default().build_empty(dim).unwrap();
        memory.teach("a", &vec![1.0; dim]).unwrap();
        let mut other = vec![-1.0; dim];
        other[0] = 1.0;
        memory.teach("b", &other).unwrap();
        assert_eq!(memory.ask(&vec![1.0; dim]).unwrap().name(), Some("a"));
    }
}

#[test]
fn config_reads_from_toml() {
    let paper: MemoryConfig =
        toml::from_str("kind = \"paper\"\nphi = 0.1\nthreshold = 6.2\n").unwrap();
    assert_eq!(
        paper,
        MemoryConfig::Paper(PaperConfig {
            phi: 0.1,
            threshold: Some(6.2)
        })
    );
    let ours: MemoryConfig = toml::from_str(
        "kind = \"default\"\ncentre = true\nno_idea = { rule = \"adaptive\", false_accept = 0.01, floor = 0.2 }\n",
    )
    .unwrap();
    assert_eq!(ours.kind(), MemoryKind::Default);
    let plain: MemoryConfig = toml::from_str("kind = \"default\"\n").unwrap();
    assert_eq!(plain, MemoryConfig::default());
    assert!(
        toml::from_str::<MemoryConfig>("kind = \"paper\"\nphi = -1.0\n")
            .map_err(|e| e.to_string())
            .and_then(|c| c.build_empty(4).map(|_| ()).map_err(|e| e.to_string()))
            .is_err()
    );
}

#[test]
fn centring_keeps_answers_right() {
    let mut world = World::new(8, 10);
    let config = CosineConfig {
        centre: true,
        ..CosineConfig::default()
    };
    let mut memory = CosineMemory::new(config, Associations::new(DIM).unwrap()).unwrap();
    // Two views per name: the memory sees how close views of one object are, so it can refuse a stranger.
    for k in 0..8 {
        for _ in 0..2 {
            let view = world.view(k);
            memory.teach(&name(k), &view).unwrap();
        }
    }
    for k in 0..8 {
        let view = world.view(k);
        assert_eq!(memory.ask(&view).unwrap().name(), Some(name(k).as_str()));
    }
    let stranger = world.stranger();
    assert!(memory.ask(&stranger).unwrap().name().is_none());
    assert!(memory.threshold() > 0.0);
}

#[test]
fn one_key_per_name_refuses_few_taught_objects() {
    // One view per name: nothing shows how far views of one object spread, so the threshold may refuse at
    // most a share β (0.1) of what never-taught objects reach, and new views of taught objects are named.
    let mut world = World::new(12, 7);
    let mut memory = MemoryConfig::default().build_empty(DIM).unwrap();
    for k in 0..12 {
        let view = world.view(k);
        memory.teach(&name(k), &view).unwrap();
    }
    let mut refused = 0;
    for k in 0..12 {
        for _ in 0..4 {
            let view = world.view(k);
            match memory.ask(&view).unwrap().name() {
                Some(n) => assert_eq!(n, name(k)),
                None => refused += 1,
            }
        }
    }
    assert!(
        refused <= 5,
        "{refused} of 48 views of taught objects refused"
    );
}

mod store {
    use super::*;

    fn taught(n: usize) -> Associations {
        let mut world = World::new(n, 11);
        let mut memory = MemoryConfig::default().build_empty(DIM).unwrap();
        for k in 0..n {
            let view = world.view(k);
            memory.teach(&format!("café {k}"), &view).unwrap();
        }
        memory.associations().clone()
    }

    #[test]
    fn round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let store = MemoryStore::new(dir.path().join("sub").join("memory.bin"));
        assert_eq!(
            store.load(DIM).unwrap(),
            None,
            "no file yet is an empty start"
        );
        let set = taught(5);
        store.save(&set).unwrap();
        let loaded = store.load(DIM).unwrap().unwrap();
        assert_eq!(loaded, set);
        let memory = MemoryConfig::default().build(loaded).unwrap();
        assert_eq!(memory.names().len(), 5);
        store.save(&Associations::new(DIM).unwrap()).unwrap();
        assert!(
            store.load(DIM).unwrap().unwrap().is_empty(),
            "saving replaces the file"
        );
        let leftovers: Vec<_> = std::fs::read_dir(dir.path().join("sub")).unwrap().collect();
        assert_eq!(leftovers.len(), 1, "no temporary file is left behind");
    }

    #[test]
    fn corrupt_file_is_reported_and_quarantined() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("memory.bin");
        let store = MemoryStore::new(&path);
        store.save(&taught(3)).unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        let middle = bytes.len() / 2;
        bytes[middle] ^= 0x40;
        std::fs::write(&path, &bytes).unwrap();
        let err = store.load(DIM).unwrap_err();
        assert!(matches!(err, StoreError::Corrupt { .. }), "{err}");
        assert!(path.exists(), "a corrupt file is never removed by loading");
        let aside = store.quarantine().unwrap();
        assert!(aside.to_string_lossy().contains("memory.bin.corrupt-"));
        assert_eq!(std::fs::read(&aside).unwrap(), bytes, "kept as it was");
        assert_eq!(store.load(DIM).unwrap(), None);
        std::fs::write(&path, b"x").unwrap();
        let second = store.quarantine().unwrap();
        assert_ne!(second, aside);
    }

    #[test]
    fn truncated_and_foreign_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("memory.bin");
        let store = MemoryStore::new(&path);
        store.save(&taught(3)).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        for cut in [0, 5, 30, bytes.len() / 2, bytes.len() - 1] {
            std::fs::write(&path, &bytes[..cut]).unwrap();
            let err = store.load(DIM).unwrap_err();
            assert!(
                matches!(err, StoreError::Corrupt { .. }),
                "cut at {cut}: {err}"
            );
        }
        std::fs::write(&path, b"{\"json\": true, \"not\": \"ours at all\"}").unwrap();
        assert!(matches!(store.load(DIM), Err(StoreError::Corrupt { .. })));
        let mut newer = bytes.clone();
        newer[8] = 9;
        std::fs::write(&path, &newer).unwrap();
        assert!(matches!(
            store.load(DIM),
            Err(StoreError::UnsupportedVersion { version: 9, .. })
        ));
    }

    #[test]
    fn dimension_is_stored_and_checked() {
        let dir = tempfile::tempdir().unwrap();
        let store = MemoryStore::new(dir.path().join("memory.bin"));
        store.save(&taught(2)).unwrap();
        let err = store.load(1280).unwrap_err();
        assert!(
            matches!(
                err,
                StoreError::WrongDimension {
                    found: DIM,
                    expected: 1280,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("vision model"));
    }
}

#[test]
fn a_correction_of_a_jittered_view_replaces_the_wrong_name_with_whitening() {
    // The same view seen twice a moment apart (camera jitter only): "This is a dog." then "No, this is a cat.".
    let mut world = World::new(3, 9);
    let mut rng = StdRng::seed_from_u64(10);
    let base = world.view(0);
    let jittered = |rng: &mut StdRng| -> Vec<f32> {
        let n = gaussian(rng, DIM, 0.05);
        base.iter().zip(n).map(|(a, b)| a + b).collect()
    };
    let mut memory = MemoryConfig::default().build_empty(DIM).unwrap();
    memory.teach("dog", &jittered(&mut rng)).unwrap();
    memory.correct("cat", &jittered(&mut rng)).unwrap();
    assert_eq!(
        memory.len(),
        1,
        "the wrong name's key of the same view is gone"
    );
    memory.teach("cup", &world.view(1)).unwrap();
    memory.teach("pot", &world.view(2)).unwrap();
    for _ in 0..5 {
        assert_eq!(memory.ask(&jittered(&mut rng)).unwrap().name(), Some("cat"));
    }
}

/// The lowest similarity of any stored key to its nearest key of another name: with one key per name, what
/// the lowest left-out name's best similarity is before whitening.
fn lowest_best_other(keys: &[Vec<f32>]) -> f32 {
    let unit = |v: &[f32]| {
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter().map(|x| x / n).collect::<Vec<f32>>()
    };
    let units: Vec<Vec<f32>> = keys.iter().map(|k| unit(k)).collect();
    (0..units.len())
        .map(|a| {
            (0..units.len())
                .filter(|&b| b != a)
                .map(|b| {
                    units[a]
                        .iter()
                        .zip(&units[b])
                        .map(|(x, y)| x * y)
                        .sum::<f32>()
                })
                .fold(f32::NEG_INFINITY, f32::max)
        })
        .fold(f32::INFINITY, f32::min)
}

#[test]
fn few_names_refuse_only_what_is_less_alike_than_every_taught_object_is_to_the_rest() {
    let mut rng = StdRng::seed_from_u64(21);
    let common = gaussian(&mut rng, DIM, 1.0);
    for (shared, alike) in [(3.0f32, true), (0.6, false)] {
        // Three names; with a common direction three times their own, their keys point the same way (cosine
        // ≈ 0.9); at 0.6 times, they are far apart (≈ 0.26), but the least alike still reaches well above 0.
        let keys: Vec<Vec<f32>> = (0..3)
            .map(|_| {
                let own = gaussian(&mut rng, DIM, 1.0);
                own.iter()
                    .zip(&common)
                    .map(|(a, c)| a + shared * c)
                    .collect()
            })
            .collect();
        let mut memory =
            CosineMemory::new(CosineConfig::default(), Associations::new(DIM).unwrap()).unwrap();
        for (i, key) in keys.iter().enumerate() {
            memory.teach(&format!("n{i}"), key).unwrap();
        }
        let lowest = lowest_best_other(&keys);
        let threshold = memory.threshold();
        if alike {
            // Nothing yet says how much less like its key than the others a new view may be: it is named,
            // however far below what other objects reach (the default floor, cosine 0).
            assert!(
                threshold <= 0.0,
                "alike: {threshold} (lowest other {lowest})"
            );
        } else {
            // Far apart: never above what the least alike taught object reaches against the others (a new view
            // of a taught object is taken to be at least that alike), nor below the floor (cosine 0).
            assert!(lowest > 0.1, "the keys share something: {lowest}");
            assert!(threshold <= lowest + 1e-6, "apart: {threshold} > {lowest}");
        }
    }
}

#[test]
fn views_taught_together_do_not_raise_the_threshold_above_other_objects() {
    // Each name taught from three neighbouring views (as from the frames of one sentence): their keys are
    // far more like each other than a later view from another side is like them. The threshold stays at
    // most the lowest best similarity of a left-out name to the others, so such a view is still named.
    let mut world = World::new(12, 31);
    let mut memory =
        CosineMemory::new(CosineConfig::default(), Associations::new(DIM).unwrap()).unwrap();
    let mut rng = StdRng::seed_from_u64(32);
    for k in 0..12 {
        for _ in 0..3 {
            let near: Vec<f32> = world.prototypes[k]
                .iter()
                .zip(gaussian(&mut rng, DIM, 0.3))
                .map(|(p, n)| p + n)
                .collect();
            memory.teach(&name(k), &near).unwrap();
        }
    }
    let keys: Vec<Vec<f32>> = world.prototypes.clone();
    let lowest = lowest_best_other(&keys);
    assert!(
        memory.threshold() <= lowest + 0.02,
        "threshold {} above the lowest other-object similarity {lowest}",
        memory.threshold()
    );
    let mut refused = 0;
    for k in 0..12 {
        for _ in 0..4 {
            // Another side of the object: its own part changed as much as the noise of a view in this world.
            let far = world.view(k);
            match memory.ask(&far).unwrap().name() {
                Some(n) => assert_eq!(n, name(k)),
                None => refused += 1,
            }
        }
    }
    assert!(refused <= 2, "{refused} of 48 other views refused");
}
