//! The dialogue without a blackboard: replies, persistence, damaged files, other feature dimensions.

use super::*;
use grammar::parse;

const DIM: usize = 384;

/// A distinct unit-ish direction per object: a block of ones of its own, plus a little of a shared part.
fn object(i: usize, dim: usize) -> Vec<f32> {
    (0..dim)
        .map(|j| {
            if j / 16 == i {
                1.0
            } else {
                0.01 * ((j * 7 + i) % 5) as f32
            }
        })
        .collect()
}

fn open(path: &std::path::Path) -> (Replies, Loaded) {
    Replies::open(MemoryConfig::default(), MemoryStore::new(path), false).unwrap()
}

fn say(d: &mut Replies, text: &str, seen: Option<&[f32]>) -> Option<String> {
    d.handle(&parse(text), seen).say
}

#[test]
fn teach_ask_correct_forget() {
    let dir = tempfile::tempdir().unwrap();
    let (mut d, loaded) = open(&dir.path().join("m.mem"));
    assert_eq!(loaded, Loaded::Fresh);
    let (cup, bottle) = (object(0, DIM), object(1, DIM));
    assert_eq!(
        say(&mut d, "What is this?", Some(&cup)).as_deref(),
        Some(phrases::NO_IDEA)
    );
    assert_eq!(
        say(&mut d, "This is a cup.", Some(&cup)).as_deref(),
        Some("O.K.")
    );
    assert_eq!(
        say(&mut d, "this is an apple", Some(&bottle)).as_deref(),
        Some("O.K.")
    );
    assert_eq!(
        say(&mut d, "What is this?", Some(&cup)).as_deref(),
        Some("This is a cup.")
    );
    assert_eq!(
        say(&mut d, "what's this", Some(&bottle)).as_deref(),
        Some("This is an apple.")
    );
    assert_eq!(
        say(&mut d, "No, this is a bottle.", Some(&bottle)).as_deref(),
        Some("O.K.")
    );
    assert_eq!(
        say(&mut d, "What is this?", Some(&bottle)).as_deref(),
        Some("This is a bottle.")
    );
    assert_eq!(
        say(&mut d, "Forget the cup.", None).as_deref(),
        Some("O.K. I have forgotten the cup.")
    );
    assert_eq!(
        say(&mut d, "Forget the cup.", None).as_deref(),
        Some("I do not know any cup.")
    );
    assert_eq!(
        say(&mut d, "Forget everything.", None).as_deref(),
        Some(phrases::FORGOT_ALL)
    );
    assert!(d.memory().is_empty());
}

#[test]
fn no_features_means_it_cannot_see() {
    let dir = tempfile::tempdir().unwrap();
    let (mut d, _) = open(&dir.path().join("m.mem"));
    let r = d.handle(&parse("This is a cup."), None);
    assert_eq!(r.say.as_deref(), Some(phrases::CANNOT_SEE));
    assert_eq!(r.saved, None);
    assert!(d.memory().is_empty());
    assert!(
        !d.store().path().exists(),
        "nothing changed, nothing written"
    );
    let zeros = vec![0.0; DIM];
    assert_eq!(
        say(&mut d, "This is a cup.", Some(&zeros)).as_deref(),
        Some(phrases::CANNOT_SEE)
    );
    let mut nan = object(0, DIM);
    nan[3] = f32::NAN;
    assert_eq!(
        say(&mut d, "This is a cup.", Some(&nan)).as_deref(),
        Some(phrases::CANNOT_SEE)
    );
    assert!(d.memory().is_empty());
}

#[test]
fn every_change_is_on_disk_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.mem");
    let (cup, mug) = (object(0, DIM), object(2, DIM));
    {
        let (mut d, _) = open(&path);
        say(&mut d, "This is a cup.", Some(&cup));
        say(&mut d, "It's a coffee mug", Some(&mug));
        // Dropped without any shutdown step, like a killed process.
    }
    let (mut d, loaded) = open(&path);
    assert_eq!(
        loaded,
        Loaded::Restored {
            names: 2,
            keys: 2,
            dim: DIM
        }
    );
    assert_eq!(
        say(&mut d, "What is this?", Some(&mug)).as_deref(),
        Some("This is a coffee mug.")
    );
    say(&mut d, "Forget the coffee mug.", None);
    let (d, _) = open(&path);
    assert_eq!(d.memory().names(), ["cup"]);
}

#[test]
fn a_damaged_file_is_kept_aside_and_the_memory_starts_empty() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.mem");
    {
        let (mut d, _) = open(&path);
        say(&mut d, "This is a cup.", Some(&object(0, DIM)));
    }
    let mut bytes = std::fs::read(&path).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0xff;
    std::fs::write(&path, &bytes).unwrap();
    let (mut d, loaded) = open(&path);
    let Loaded::Quarantined { moved_to, detail } = loaded else {
        panic!("not quarantined: {loaded:?}");
    };
    assert!(detail.contains("checksum"), "{detail}");
    assert_eq!(
        std::fs::read(&moved_to).unwrap(),
        bytes,
        "the damaged file is kept byte for byte"
    );
    assert!(d.memory().is_empty());
    assert_eq!(
        say(&mut d, "What is this?", Some(&object(0, DIM))).as_deref(),
        Some(phrases::NO_IDEA)
    );
    say(&mut d, "This is a bottle.", Some(&object(1, DIM)));
    assert_eq!(
        std::fs::read(&moved_to).unwrap(),
        bytes,
        "a new save does not touch it"
    );
    let (d, _) = open(&path);
    assert_eq!(d.memory().names(), ["bottle"]);
}

#[test]
fn garbage_and_empty_files_are_damaged_files() {
    for contents in [&b""[..], b"not a memory", &[0xffu8; 5000][..]] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.mem");
        std::fs::write(&path, contents).unwrap();
        let (_, loaded) = open(&path);
        assert!(
            matches!(loaded, Loaded::Quarantined { .. }),
            "{contents:?}: {loaded:?}"
        );
        assert!(!path.exists());
    }
}

#[test]
fn features_of_another_dimension_are_refused_and_nothing_is_lost() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.mem");
    let (mut d, _) = open(&path);
    let cup = object(0, DIM);
    say(&mut d, "This is a cup.", Some(&cup));
    let before = std::fs::read(&path).unwrap();
    let big = object(0, 1280);
    let r = d.handle(&parse("This is a bottle."), Some(&big));
    assert_eq!(r.say.as_deref(), Some(phrases::OTHER_MODEL));
    assert_eq!(
        r.event,
        Event::OtherModel {
            memory_dim: DIM,
            seen_dim: 1280
        }
    );
    assert_eq!(
        say(&mut d, "What is this?", Some(&big)).as_deref(),
        Some(phrases::OTHER_MODEL)
    );
    assert_eq!(std::fs::read(&path).unwrap(), before);
    assert_eq!(
        say(&mut d, "What is this?", Some(&cup)).as_deref(),
        Some("This is a cup.")
    );
}

#[test]
fn a_memory_file_of_another_dimension_loads_with_its_own() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.mem");
    let (mut d, _) = open(&path);
    // An empty memory adopts the dimension of the model in use.
    assert_eq!(
        say(&mut d, "This is a cup.", Some(&object(0, 1280))).as_deref(),
        Some("O.K.")
    );
    assert_eq!(d.memory().dim(), 1280);
    let (mut d, loaded) = open(&path);
    assert_eq!(
        loaded,
        Loaded::Restored {
            names: 1,
            keys: 1,
            dim: 1280
        }
    );
    assert_eq!(
        say(&mut d, "What is this?", Some(&object(0, 1280))).as_deref(),
        Some("This is a cup.")
    );
    assert_eq!(
        say(&mut d, "What is this?", Some(&object(0, DIM))).as_deref(),
        Some(phrases::OTHER_MODEL)
    );
}

#[test]
fn bad_input_gets_a_clear_reply_or_none() {
    let dir = tempfile::tempdir().unwrap();
    let (mut d, _) = open(&dir.path().join("m.mem"));
    let cup = object(0, DIM);
    let long_name = format!("This is a {}.", "x".repeat(1000));
    assert_eq!(
        say(&mut d, &long_name, Some(&cup)).as_deref(),
        Some(phrases::NAME_TOO_LONG)
    );
    let many = format!("This is a {}.", ["cup"; 300].join(" and "));
    assert!(say(&mut d, &many, Some(&cup)).is_some());
    assert_eq!(say(&mut d, "", Some(&cup)), None);
    assert_eq!(say(&mut d, &"word ".repeat(100_000), Some(&cup)), None);
    let r = d.handle(&grammar::parse_bytes(b"this is a \xff\xfe cup"), Some(&cup));
    assert!(r.say.is_some(), "{r:?}");
    assert_eq!(
        say(&mut d, "This is a cup and this is a bottle.", Some(&cup)).as_deref(),
        Some(phrases::ONE_AT_A_TIME)
    );
    assert_eq!(say(&mut d, "It's raining.", Some(&cup)), None);
    assert!(d.memory().len() <= 1);
}

#[test]
fn a_failed_save_is_said_and_the_change_kept() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.mem");
    let (mut d, _) = open(&path);
    // A directory where the file should be: the rename over it fails.
    std::fs::create_dir(&path).unwrap();
    std::fs::write(path.join("keep"), b"x").unwrap();
    let r = d.handle(&parse("This is a cup."), Some(&object(0, DIM)));
    assert!(matches!(r.saved, Some(Err(_))), "{r:?}");
    assert!(r.say.unwrap().ends_with(phrases::NOT_SAVED));
    assert_eq!(
        d.memory().len(),
        1,
        "the change is kept in the running memory"
    );
    assert!(
        path.join("keep").exists(),
        "nothing in the way was destroyed"
    );
}

#[test]
fn articles() {
    assert_eq!(phrases::this_is("cup"), "This is a cup.");
    assert_eq!(phrases::this_is("orange"), "This is an orange.");
}
