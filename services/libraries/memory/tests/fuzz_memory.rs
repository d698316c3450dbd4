//! Fuzz target of the memory file: `MemoryStore::load` reads whatever is on disk (a crash, a full disk, another
//! program or a hostile user may have left anything there), so no file may panic it, and what it accepts must
//! be exactly what `Associations::from_parts` accepts, usable by every memory the controller can build.
//! Cases: `PROPTEST_CASES` (256 by default; `scripts/fuzz` runs 1,000,000).

use memory::{
    Associations, CosineConfig, MemoryConfig, MemoryStore, PaperConfig, StoreError, FORMAT_VERSION,
};
use proptest::prelude::*;

/// The file's contents, before encoding: what a writer meant to store.
#[derive(Debug, Clone)]
struct Contents {
    dim: usize,
    vocabulary: Vec<String>,
    labels: Vec<u32>,
    keys: Vec<f32>,
}

/// A change to an encoded file, each one a way files get damaged (or forged).
#[derive(Debug, Clone)]
enum Damage {
    None,
    /// One header field overwritten: byte offset of the field, its width, the new value.
    Field(usize, usize, u64),
    /// One byte changed; with `true` the checksum is made to match again, so the damage reaches the body.
    Byte(usize, u8, bool),
    /// The file cut short.
    Truncate(usize),
    /// Bytes added at the end (before the checksum when `true`).
    Append(Vec<u8>, bool),
}

/// Encodes `c` in the memory file format (the layout documented in `memory::store`).
fn encode(c: &Contents) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend_from_slice(b"WITMEMv\0");
    b.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    b.extend_from_slice(&(c.dim as u32).to_le_bytes());
    b.extend_from_slice(&(c.vocabulary.len() as u32).to_le_bytes());
    b.extend_from_slice(&(c.labels.len() as u64).to_le_bytes());
    for name in &c.vocabulary {
        b.extend_from_slice(&(name.len() as u32).to_le_bytes());
        b.extend_from_slice(name.as_bytes());
    }
    for l in &c.labels {
        b.extend_from_slice(&l.to_le_bytes());
    }
    for k in &c.keys {
        b.extend_from_slice(&k.to_le_bytes());
    }
    seal(&mut b);
    b
}

/// Appends the CRC-32 of everything so far.
fn seal(b: &mut Vec<u8>) {
    let crc = crc32fast::hash(b);
    b.extend_from_slice(&crc.to_le_bytes());
}

fn damage(mut b: Vec<u8>, d: &Damage) -> Vec<u8> {
    let reseal = |mut body: Vec<u8>| {
        body.truncate(body.len().saturating_sub(4));
        seal(&mut body);
        body
    };
    match d {
        Damage::None => b,
        Damage::Field(at, width, value) => {
            let end = (at + width).min(b.len());
            if let Some(field) = b.get_mut(*at..end) {
                field.copy_from_slice(&value.to_le_bytes()[..end - at]);
            }
            reseal(b)
        }
        Damage::Byte(at, value, sealed) => {
            let n = b.len();
            b[at % n] = *value;
            if *sealed {
                reseal(b)
            } else {
                b
            }
        }
        Damage::Truncate(at) => {
            b.truncate(at % (b.len() + 1));
            b
        }
        Damage::Append(extra, sealed) => {
            if *sealed {
                b.truncate(b.len() - 4);
                b.extend_from_slice(extra);
                seal(&mut b);
            } else {
                b.extend_from_slice(extra);
            }
            b
        }
    }
}

/// Names as a memory holds them, and some it must refuse (control characters, spaces around, empty, long).
fn name() -> impl Strategy<Value = String> {
    prop_oneof![
        6 => "[a-z][a-z '-]{0,12}[a-z]",
        1 => "\\PC{0,8}",
        1 => any::<String>(),
        1 => Just(" cup".to_owned()),
        1 => "x{250,300}",
    ]
}

fn float() -> impl Strategy<Value = f32> {
    prop_oneof![8 => -10.0f32..10.0, 1 => any::<f32>(), 1 => Just(0.0f32)]
}

fn contents() -> impl Strategy<Value = Contents> {
    (1usize..6, proptest::collection::vec(name(), 0..5))
        .prop_flat_map(|(dim, vocabulary)| {
            let n = vocabulary.len() as u32;
            let label = prop_oneof![9 => 0..n.max(1), 1 => any::<u32>()];
            let labels = proptest::collection::vec(label, 0..8);
            (Just(dim), Just(vocabulary), labels)
        })
        .prop_flat_map(|(dim, vocabulary, labels)| {
            let keys = proptest::collection::vec(float(), labels.len() * dim);
            (Just(dim), Just(vocabulary), Just(labels), keys)
        })
        .prop_map(|(dim, vocabulary, labels, keys)| Contents {
            dim,
            vocabulary,
            labels,
            keys,
        })
}

fn damages() -> impl Strategy<Value = Damage> {
    // The header's fields: version (8, 4 bytes), dimension (12, 4), name count (16, 4), key count (20, 8).
    let field = prop_oneof![
        Just((8usize, 4usize)),
        Just((12, 4)),
        Just((16, 4)),
        Just((20, 8)),
        (28usize..40, Just(4)),
    ];
    let value = prop_oneof![
        any::<u64>(),
        0u64..10,
        Just(u32::MAX as u64),
        Just(u64::MAX),
        Just(1 << 62),
    ];
    prop_oneof![
        3 => Just(Damage::None),
        3 => (field, value).prop_map(|((at, width), v)| Damage::Field(at, width, v)),
        2 => (any::<usize>(), any::<u8>(), any::<bool>()).prop_map(|(a, v, s)| Damage::Byte(a, v, s)),
        1 => any::<usize>().prop_map(Damage::Truncate),
        1 => (proptest::collection::vec(any::<u8>(), 1..16), any::<bool>())
            .prop_map(|(e, s)| Damage::Append(e, s)),
    ]
}

thread_local! {
    /// One directory per test thread, kept for all its cases, in memory where there is a tmpfs: rewriting a
    /// file on ext4 flushes it to the disk (auto_da_alloc), which costs a thousand times the load itself.
    static DIR: tempfile::TempDir = tempfile::Builder::new()
        .prefix("fuzz-memory-")
        .tempdir_in("/dev/shm")
        .or_else(|_| tempfile::tempdir())
        .expect("a temporary directory");
}

/// Writes `bytes` as the memory file and loads it with dimension `dim`.
fn load(bytes: &[u8], dim: usize) -> Result<Option<Associations>, StoreError> {
    let path = DIR.with(|d| d.path().join("memory.mem"));
    std::fs::write(&path, bytes).expect("the test's own directory is writable");
    MemoryStore::new(&path).load(dim)
}

/// A loaded memory is whole, and every memory the controller can build from it answers without panicking.
fn check_loaded(set: &Associations, dim: usize) -> Result<(), TestCaseError> {
    prop_assert_eq!(set.dim(), dim);
    prop_assert_eq!(set.keys().len(), set.len() * dim);
    prop_assert!(set
        .labels()
        .iter()
        .all(|&l| (l as usize) < set.vocabulary().len()));
    prop_assert!(set.keys().iter().all(|x| x.is_finite()));
    let mut queries = vec![vec![1.0; dim], vec![0.0; dim]];
    if let Some(first) = set.keys().get(..dim) {
        queries.push(first.to_vec());
    }
    let configs = [
        MemoryConfig::default(),
        MemoryConfig::Default(CosineConfig {
            centre: true,
            ..CosineConfig::default()
        }),
        MemoryConfig::Paper(PaperConfig::default()),
    ];
    for config in configs {
        let memory = config.build(set.clone());
        prop_assert!(
            memory.is_ok(),
            "a loaded set refused by {:?}",
            config.kind()
        );
        if let Ok(memory) = memory {
            for q in &queries {
                // Ok or a clean error: either is fine; what may not happen is a panic.
                let _ = memory.ask(q);
            }
        }
    }
    Ok(())
}

proptest! {
    #[test]
    fn arbitrary_bytes_never_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..200),
        dim in prop_oneof![1usize..8, Just(384)],
    ) {
        if let Ok(Some(set)) = load(&bytes, dim) {
            check_loaded(&set, dim)?;
        }
    }

    #[test]
    fn a_file_loads_exactly_when_its_parts_fit(c in contents(), d in damages(), other_dim in any::<bool>()) {
        let bytes = damage(encode(&c), &d);
        let dim = if other_dim { c.dim + 1 } else { c.dim };
        let loaded = load(&bytes, dim);
        if let Ok(Some(set)) = &loaded {
            check_loaded(set, dim)?;
        }
        if matches!(d, Damage::None) {
            let parts =
                Associations::from_parts(c.dim, c.vocabulary.clone(), c.keys.clone(), c.labels.clone());
            match (parts, loaded) {
                (Ok(_), Err(StoreError::WrongDimension { found, .. })) => prop_assert!(other_dim && found == c.dim),
                (Ok(_), Ok(Some(set))) => {
                    prop_assert!(!other_dim);
                    prop_assert_eq!(set.vocabulary(), &c.vocabulary[..]);
                    prop_assert_eq!(set.labels(), &c.labels[..]);
                    prop_assert_eq!(set.keys(), &c.keys[..]);
                }
                (Err(_), Err(StoreError::Corrupt { .. })) => {}
                // The dimension is checked before the contents.
                (Err(_), Err(StoreError::WrongDimension { .. })) => prop_assert!(other_dim),
                (parts, loaded) => prop_assert!(false, "parts {:?} but load {:?}", parts.err(), loaded.err()),
            }
        }
    }
}

/// The test's encoder writes what `MemoryStore::save` writes, so the cases above are files the controller
/// could have made.
#[test]
fn the_encoder_matches_the_writer() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let c = Contents {
        dim: 2,
        vocabulary: vec!["cup".into(), "red mug".into()],
        labels: vec![0, 1, 0],
        keys: vec![1.0, 0.0, 0.5, -0.5, 2.0, 0.25],
    };
    let set = Associations::from_parts(
        c.dim,
        c.vocabulary.clone(),
        c.keys.clone(),
        c.labels.clone(),
    )
    .expect("valid parts");
    let path = dir.path().join("saved.mem");
    MemoryStore::new(&path).save(&set).expect("saved");
    assert_eq!(std::fs::read(&path).expect("read back"), encode(&c));
}
