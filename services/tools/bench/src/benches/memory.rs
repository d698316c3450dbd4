//! Association memory: question → answer time with 10, 1,000, 10,000 and 100,000 stored associations (keys of
//! dimension 384, one name per 10 keys), for the paper's memory and ours, the first question after a change, and
//! the memory file's save and load times and size. Goal: ≤ 1 ms per answer at 10,000 associations.

use anyhow::Context;
use clap::Parser;

use crate::record::{Figure, Run};

/// The association memory's answer, save and load times (memory's `bench_memory` example).
#[derive(Parser, Debug)]
#[command(name = "bench memory")]
struct Args {
    /// Dimension of the keys.
    #[arg(long, default_value_t = 384)]
    dim: u32,
}

/// The goal, in ms per answer at 10,000 associations.
const GOAL_MS: f64 = 1.0;

/// Runs the benchmark with its own command-line options.
pub fn run(args: &[String]) -> anyhow::Result<Run> {
    let a = Args::try_parse_from(super::argv("bench memory", args))?;
    let root = crate::repo::root()?;
    let mut run = Run::begin(
        "memory",
        "Association memory",
        crate::repo::command_line("memory", args),
    );
    crate::repo::build_release(&root, &["-p", "memory", "--example", "bench_memory"])?;
    let bin = crate::repo::release_dir(&root).join("examples/bench_memory");
    let files = crate::repo::tempdir("bench-memory")?;
    eprintln!(
        "[bench] measuring (dimension {}; the 100,000-key file is ~155 MB, written to {})…",
        a.dim,
        files.path.display()
    );
    let out = std::process::Command::new(&bin)
        .args(["--dim", &a.dim.to_string(), "--file-dir"])
        .arg(&files.path)
        .output()
        .with_context(|| format!("cannot run {}", bin.display()))?;
    anyhow::ensure!(
        out.status.success(),
        "{} failed: {}",
        bin.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let table =
        String::from_utf8(out.stdout).context("bench_memory printed something not UTF-8")?;
    let (report, figures) = report(&table);
    run.report = report;
    run.figures = figures;
    Ok(run)
}

/// The example's table with the goal's verdict under it, and the headline figures.
fn report(table: &str) -> (String, Vec<Figure>) {
    let mut report = format!("{}\n\n", table.trim_end());
    let mut figures = Vec::new();
    let row = table
        .lines()
        .map(cells)
        .find(|c| c.first().is_some_and(|k| k == "10000"));
    if let Some(cells) = row {
        let (paper, ours) = (
            cells.get(2).and_then(|c| ms(c)),
            cells.get(3).and_then(|c| ms(c)),
        );
        if let Some(ours) = ours {
            let met = ours <= GOAL_MS;
            let paper = paper.unwrap_or(f64::NAN);
            report.push_str(&format!(
                "Goal ≤ 1 ms per answer at 10,000 associations: default {ours:.3} ms ({}), paper {paper:.3} ms.\n",
                if met { "met" } else { "NOT met" }
            ));
            figures.push(Figure::with_goal(
                "default ask at 10,000 associations",
                ours,
                "ms",
                "≤ 1 ms",
                met,
            ));
            figures.push(Figure::plain(
                "paper ask at 10,000 associations",
                paper,
                "ms",
            ));
            if let Some(save) = cells.get(5).and_then(|c| ms(c)) {
                figures.push(Figure::plain("save at 10,000 associations", save, "ms"));
            }
        }
    }
    report.push_str(
        "The controller answers with the default memory; it loads the file once at start and saves it after every \
         change (write-then-rename, fsync), so the save column is the cost added to each teaching.\n",
    );
    (report, figures)
}

/// The cells of a markdown table row.
pub fn cells(line: &str) -> Vec<String> {
    line.trim()
        .trim_matches('|')
        .split('|')
        .map(|c| c.trim().to_owned())
        .collect()
}

/// "966.6 µs" or "1.06 ms" in ms.
fn ms(cell: &str) -> Option<f64> {
    let (number, unit) = cell.trim().split_once(' ')?;
    let v: f64 = number.parse().ok()?;
    match unit.trim() {
        "µs" => Some(v / 1000.0),
        "ms" => Some(v),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TABLE: &str = "Association memory, dimension 384, one thread (median of repeated calls)

| stored keys | names | paper ask | default ask | default first ask after a change | save | load | file size |
|---:|---:|---:|---:|---:|---:|---:|---:|
| 10 | 2 | 0.6 µs | 0.7 µs | 34.5 µs | 8.02 ms | 7.2 µs | 0.0 MB |
| 10000 | 1000 | 966.6 µs | 1.06 ms | 163.62 ms | 54.45 ms | 37.63 ms | 15.4 MB |
";

    #[test]
    fn the_goal_is_judged_on_the_default_memory_at_ten_thousand() {
        let (report, figures) = report(TABLE);
        assert!(
            report.contains("default 1.060 ms (NOT met), paper 0.967 ms."),
            "{report}"
        );
        assert_eq!(figures[0].value, 1.06);
        assert!(!figures[0].goal.as_ref().unwrap().met);
        assert!((figures[1].value - 0.9666).abs() < 1e-9);
        assert_eq!(figures[2].value, 54.45);
    }
}
