//! The benchmark history: docs/bench/<benchmark>.jsonl, one [`Run`] a line, oldest first.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::record::Run;

/// The folder of the history files.
pub fn dir(root: &Path) -> PathBuf {
    root.join("docs/bench")
}

/// Appends `run` as one line to its benchmark's file; returns the file.
pub fn append(root: &Path, run: &Run) -> anyhow::Result<PathBuf> {
    anyhow::ensure!(
        !run.benchmark.is_empty()
            && run
                .benchmark
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_'),
        "benchmark name {:?}: use letters, digits, '-' or '_' (it names a file under docs/bench/)",
        run.benchmark
    );
    let dir = dir(root);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let file = dir.join(format!("{}.jsonl", run.benchmark));
    let line = serde_json::to_string(run)?;
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&file)
        .and_then(|mut f| writeln!(f, "{line}"))
        .with_context(|| format!("cannot append to {}", file.display()))?;
    Ok(file)
}

/// Every benchmark's runs, oldest first by date, by benchmark name.
pub fn load(root: &Path) -> anyhow::Result<BTreeMap<String, Vec<Run>>> {
    let dir = dir(root);
    let mut all = BTreeMap::new();
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Ok(all);
    };
    for entry in entries {
        let path = entry?.path();
        if path.extension().is_none_or(|e| e != "jsonl") {
            continue;
        }
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let mut runs = parse(&text).with_context(|| format!("in {}", path.display()))?;
        // Dates are written so that their order as text is their order in time; a stable sort keeps runs of the
        // same minute in the order they were appended.
        runs.sort_by(|a, b| a.date.cmp(&b.date));
        if let Some(name) = path.file_stem().and_then(|s| s.to_str()) {
            all.insert(name.to_owned(), runs);
        }
    }
    Ok(all)
}

fn parse(text: &str) -> anyhow::Result<Vec<Run>> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| serde_json::from_str(l).with_context(|| format!("line {}", i + 1)))
        .collect()
}
