//! docs/benchmarks.md, written from the history alone: one table of the newest figure of every benchmark, then
//! each benchmark's newest report, then where its past runs are.

use std::collections::BTreeMap;
use std::fmt::Write;

use crate::record::{Figure, Run};

/// The whole document for `runs` (by benchmark, oldest first).
pub fn document(runs: &BTreeMap<String, Vec<Run>>) -> String {
    let mut doc = String::new();
    doc.push_str("# Benchmarks\n\n");
    doc.push_str(
        "The newest figure of every benchmark. Below the table, each benchmark's newest report in full; every past \
         run is kept as data, one JSON line a run, in [docs/bench/](bench/). `scripts/bench NAME` runs a benchmark, \
         appends its run there and rewrites this file (`scripts/bench table` rewrites it without running \
         anything), so edit the history, not this file. The development machine is a 2-core VM shared with \
         builds: each run names its load average.\n\n",
    );
    doc.push_str("| benchmark | figure | value | goal | date | machine | command |\n");
    doc.push_str("|---|---|---:|---|---|---|---|\n");
    for (name, history) in runs {
        let Some(newest) = history.last() else {
            continue;
        };
        let link = format!("[{name}](#{})", anchor(&heading(newest)));
        for (figure, run) in current_figures(history) {
            let goal = figure.goal.as_ref().map_or_else(String::new, |g| {
                format!("{}: {}", g.text, if g.met { "met" } else { "**not met**" })
            });
            let _ = writeln!(
                doc,
                "| {link} | {} | {} | {goal} | {} | {} | `{}` |",
                cell(&figure.name),
                value(figure),
                run.date,
                cell(&crate::machine::short(&run.machine)),
                run.command.replace('|', "\\|").replace('`', "'"),
            );
        }
    }
    for (name, history) in runs {
        let Some(newest) = history.last() else {
            continue;
        };
        let _ = write!(
            doc,
            "\n## {}\n\nNewest run: {}, `{}`. Machine: {}.\n\n{}\n\nHistory: {} run{} in \
             [docs/bench/{name}.jsonl](bench/{name}.jsonl).\n",
            heading(newest),
            newest.date,
            newest.command,
            newest.machine.trim_end_matches('.'),
            newest.report.trim(),
            history.len(),
            if history.len() == 1 { "" } else { "s" },
        );
    }
    doc
}

/// Every figure the benchmark has had, each from the newest run that measured it: the newest run's figures in
/// its order, then those only older runs have (a model the newest run skipped keeps its last figure, dated).
fn current_figures(history: &[Run]) -> Vec<(&Figure, &Run)> {
    let mut seen: Vec<(&Figure, &Run)> = Vec::new();
    for run in history.iter().rev() {
        for figure in &run.figures {
            if !seen.iter().any(|(f, _)| f.name == figure.name) {
                seen.push((figure, run));
            }
        }
    }
    seen
}

fn heading(run: &Run) -> String {
    format!("{} ({})", run.title, run.benchmark)
}

/// GitHub's anchor of a heading: lower case, punctuation dropped, spaces as hyphens.
fn anchor(heading: &str) -> String {
    heading
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

fn cell(text: &str) -> String {
    text.replace('|', "\\|")
}

/// The figure's value with its unit, to as many digits as the size of the number deserves.
fn value(figure: &Figure) -> String {
    let number = number(figure.value);
    match figure.unit.as_str() {
        "" => number,
        "%" | "×" => format!("{number}{}", figure.unit),
        unit => format!("{number} {unit}"),
    }
}

fn number(v: f64) -> String {
    if !v.is_finite() {
        return "–".into();
    }
    if v.fract() == 0.0 && v.abs() < 1e15 {
        return thousands(v as i64);
    }
    let a = v.abs();
    let digits = if a >= 100.0 {
        0
    } else if a >= 10.0 {
        1
    } else if a >= 1.0 {
        2
    } else {
        3
    };
    format!("{v:.digits$}")
}

/// 1234567 → "1,234,567".
pub fn thousands(n: i64) -> String {
    let digits = n.unsigned_abs().to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    if n < 0 {
        format!("-{out}")
    } else {
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(date: &str, figures: Vec<Figure>) -> Run {
        Run {
            benchmark: "memory".into(),
            title: "Association memory".into(),
            date: date.into(),
            machine: "AMD EPYC (fma avx2), 2 cores, 24 GiB, Linux 6, load average 1 1 1".into(),
            command: "scripts/bench memory".into(),
            figures,
            report: format!("report of {date}"),
        }
    }

    #[test]
    fn the_table_shows_each_figure_from_the_newest_run_that_has_it() {
        let old = run(
            "2026-12-14 21:54 UTC",
            vec![
                Figure::with_goal("ask", 2.07, "ms", "≤ 1 ms", false),
                Figure::plain("save", 71.2, "ms"),
            ],
        );
        let new = run(
            "2026-12-15 03:57 UTC",
            vec![Figure::with_goal("ask", 0.9666, "ms", "≤ 1 ms", true)],
        );
        let doc = document(&BTreeMap::from([("memory".to_owned(), vec![old, new])]));
        assert!(
            doc.contains(
                "| ask | 0.967 ms | ≤ 1 ms: met | 2026-12-15 03:57 UTC | AMD EPYC, 2 cores |"
            ),
            "{doc}"
        );
        assert!(
            doc.contains("| save | 71.2 ms |  | 2026-12-14 21:54 UTC |"),
            "{doc}"
        );
        assert!(!doc.contains("2.07"), "{doc}");
        assert!(doc.contains("report of 2026-12-15 03:57 UTC"), "{doc}");
        assert!(!doc.contains("report of 2026-12-14"), "{doc}");
        assert!(
            doc.contains("History: 2 runs in [docs/bench/memory.jsonl](bench/memory.jsonl)."),
            "{doc}"
        );
        assert!(
            doc.contains("[memory](#association-memory-memory)"),
            "{doc}"
        );
    }

    #[test]
    fn numbers_keep_the_digits_their_size_deserves() {
        assert_eq!(number(1_000_000.0), "1,000,000");
        assert_eq!(number(675.4), "675");
        assert_eq!(number(35.25), "35.2");
        assert_eq!(number(1.234), "1.23");
        assert_eq!(number(0.0123), "0.012");
    }
}
