//! Measures the association memories: question → answer time for 10 to 100,000 stored keys of dimension
//! 384, the time the first question after a change takes (ours derives its normalised matrix and threshold
//! then), and the memory file's save and load times. Prints a markdown table.
//!
//! `cargo run --release -p memory --example bench_memory [-- --dim 384 --file-dir /tmp]`

use memory::{AssociationMemory, Associations, MemoryConfig, MemoryStore, PaperConfig};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::time::{Duration, Instant};

const SIZES: [usize; 4] = [10, 1_000, 10_000, 100_000];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let dim: usize = value("--dim").map_or(Ok(384), |v| v.parse())?;
    let dir = value("--file-dir").map_or_else(std::env::temp_dir, Into::into);
    let mut rng = StdRng::seed_from_u64(7);
    println!("Association memory, dimension {dim}, one thread (median of repeated calls)\n");
    println!("| stored keys | names | paper ask | default ask | default first ask after a change | save | load | file size |");
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|");
    for keys in SIZES {
        let names = (keys / 10).max(2);
        let set = synthetic(&mut rng, keys, names, dim)?;
        let queries: Vec<Vec<f32>> = (0..32)
            .map(|_| (0..dim).map(|_| rng.random::<f32>() - 0.5).collect())
            .collect();
        let paper = MemoryConfig::Paper(PaperConfig::default()).build(set.clone())?;
        let ours = MemoryConfig::default().build(set.clone())?;
        let first = Instant::now();
        ours.ask(&queries[0])?;
        let first = first.elapsed();
        let paper_ask = median_call(&*paper, &queries)?;
        let ours_ask = median_call(&*ours, &queries)?;
        let store = MemoryStore::new(dir.join(format!(
            "whatisthis-bench-memory-{}.bin",
            std::process::id()
        )));
        let save = median_of(3, || store.save(&set).map(|_| ()))?;
        let load = median_of(3, || store.load(dim).map(|_| ()))?;
        let size = std::fs::metadata(store.path())?.len();
        std::fs::remove_file(store.path())?;
        println!(
            "| {keys} | {names} | {} | {} | {} | {} | {} | {:.1} MB |",
            show(paper_ask),
            show(ours_ask),
            show(first),
            show(save),
            show(load),
            size as f64 / 1e6
        );
    }
    Ok(())
}

/// `keys` random keys spread over `names` names.
fn synthetic(
    rng: &mut StdRng,
    keys: usize,
    names: usize,
    dim: usize,
) -> Result<Associations, memory::MemoryError> {
    let vocabulary = (0..names).map(|i| format!("object {i}")).collect();
    let labels = (0..keys).map(|j| (j % names) as u32).collect();
    let floats = (0..keys * dim)
        .map(|_| rng.random::<f32>() * 4.0 - 1.0)
        .collect();
    Associations::from_parts(dim, vocabulary, floats, labels)
}

fn median_call(
    memory: &dyn AssociationMemory,
    queries: &[Vec<f32>],
) -> Result<Duration, memory::MemoryError> {
    let rounds = (2_000_000 / memory.len().max(1)).clamp(5, 2_000);
    let mut i = 0;
    median_of(rounds, || {
        i += 1;
        memory.ask(&queries[i % queries.len()]).map(|_| ())
    })
}

fn median_of<E>(rounds: usize, mut f: impl FnMut() -> Result<(), E>) -> Result<Duration, E> {
    let mut times = Vec::with_capacity(rounds);
    for _ in 0..rounds {
        let t = Instant::now();
        f()?;
        times.push(t.elapsed());
    }
    times.sort();
    Ok(times[times.len() / 2])
}

fn show(d: Duration) -> String {
    let us = d.as_secs_f64() * 1e6;
    if us < 1000.0 {
        format!("{us:.1} µs")
    } else {
        format!("{:.2} ms", us / 1000.0)
    }
}
