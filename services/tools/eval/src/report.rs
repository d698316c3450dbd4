//! Markdown tables and PNG plots of an [`Evaluation`].

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;

use crate::judges::MemoryChoice;
use crate::plots::{self, Chart, Series};
use crate::protocols::Curve;
use crate::run::{Evaluation, RunResult};

/// Plot files of one run, relative to the output folder.
#[derive(Debug, Default)]
pub struct RunPlots {
    /// Accuracy against classes named, without and with correction.
    pub incremental: Vec<String>,
    /// Accuracy against view gap.
    pub view_gap: Option<String>,
    /// Unknown-object trade-off.
    pub unknown: Option<String>,
    /// Accuracy against views taught per class.
    pub multi_view: Option<String>,
}

fn pct(x: f64) -> String {
    format!("{:.1}", 100.0 * x)
}

/// Draws every plot of `evaluation` into `out`; returns the file names per run.
pub fn plots(
    evaluation: &Evaluation,
    memories: &[MemoryChoice],
    out: &Path,
) -> Result<Vec<RunPlots>> {
    let mut all = Vec::new();
    for run in &evaluation.runs {
        let stem = format!(
            "{}-{}-{}",
            evaluation.dataset,
            run.model,
            run.feature.replace(':', "_")
        );
        let title = |what: &str| {
            format!(
                "{}: {} {} — {what}",
                evaluation.dataset, run.model, run.feature
            )
        };
        let draw = |suffix: &str, chart: Chart| -> Result<String> {
            let name = format!("{stem}-{suffix}.png");
            plots::draw(&out.join(&name), &chart)?;
            Ok(name)
        };
        let mut files = RunPlots::default();
        if let Some(inc) = &run.incremental {
            for (curves, suffix, how) in [
                (&inc.without_correction, "incremental", "without correction"),
                (
                    &inc.with_correction,
                    "incremental-corrected",
                    "correcting the newest class",
                ),
            ] {
                let series = memories
                    .iter()
                    .filter_map(|m| curves.get(m.name()).map(|c| (m, c)))
                    .map(|(m, c)| Series {
                        label: m.name().to_owned(),
                        points: curve_points(c),
                    })
                    .collect();
                files.incremental.push(draw(
                    suffix,
                    Chart {
                        title: title(how),
                        x_label: "classes named",
                        y_label: "accuracy over their images",
                        x: 0.5..inc.order.len() as f64 + 0.5,
                        series,
                        marks: Vec::new(),
                    },
                )?);
            }
        }
        if let Some(bins) = &run.view_gap {
            let series = per_memory(memories, bins, |b| (b.gap as f64, &b.accuracy));
            files.view_gap = Some(draw(
                "view-gap",
                Chart {
                    title: title("one-shot by view gap"),
                    x_label: "angle from the named view (degrees)",
                    y_label: "accuracy",
                    x: 0.0..185.0,
                    series,
                    marks: Vec::new(),
                },
            )?);
        }
        if let Some(unknown) = &run.unknown {
            let chosen: Vec<_> = memories
                .iter()
                .filter_map(|m| unknown.get(m.name()).map(|u| (m, u)))
                .collect();
            let series = chosen
                .iter()
                .map(|(m, u)| Series {
                    label: format!("{} (AUROC {:.3})", m.name(), u.auroc),
                    points: u
                        .trade_off
                        .iter()
                        .map(|p| (p.unknown_named, p.known_correct))
                        .collect(),
                })
                .collect();
            let marks = chosen
                .iter()
                .map(|(_, u)| {
                    let t = &u.at_threshold;
                    Some((1.0 - t.unknown_rejection(), t.known_accuracy()))
                })
                .collect();
            files.unknown = Some(draw(
                "unknown",
                Chart {
                    title: title("unknown objects"),
                    x_label: "unknown objects given a name (× = the memory's own threshold)",
                    y_label: "known objects named correctly",
                    x: 0.0..1.0,
                    series,
                    marks,
                },
            )?);
        }
        if let Some(mv) = &run.multi_view {
            let series = per_memory(memories, &mv.rows, |r| (r.offered as f64, &r.accuracy));
            files.multi_view = Some(draw(
                "multi-view",
                Chart {
                    title: title("teaching from k views"),
                    x_label: "views offered per class (the named one and the next ones)",
                    y_label: "accuracy",
                    x: 0.5..mv.rows.len() as f64 + 0.5,
                    series,
                    marks: Vec::new(),
                },
            )?);
        }
        all.push(files);
    }
    Ok(all)
}

/// One line per memory through the points of `items`: `point` gives an item's x and its accuracy per memory.
fn per_memory<T>(
    memories: &[MemoryChoice],
    items: &[T],
    point: impl Fn(&T) -> (f64, &std::collections::BTreeMap<String, f64>),
) -> Vec<Series> {
    memories
        .iter()
        .map(|m| Series {
            label: m.name().to_owned(),
            points: items
                .iter()
                .filter_map(|item| {
                    let (x, accuracy) = point(item);
                    accuracy.get(m.name()).map(|a| (x, *a))
                })
                .collect(),
        })
        .collect()
}

fn curve_points(c: &Curve) -> Vec<(f64, f64)> {
    c.accuracy
        .iter()
        .enumerate()
        .filter_map(|(k, a)| a.map(|a| ((k + 1) as f64, a)))
        .collect()
}

/// The whole report as markdown.
pub fn markdown(evaluation: &Evaluation, memories: &[MemoryChoice], plots: &[RunPlots]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Evaluation of `{}`\n", evaluation.dataset);
    let _ = writeln!(s, "- folder: `{}`", evaluation.path);
    let _ = writeln!(s, "- layout: {}", evaluation.layout);
    let _ = writeln!(s, "- classes: {}", evaluation.classes);
    if !evaluation.left_out.classes_without_enrolment.is_empty() {
        let _ = writeln!(
            s,
            "- left out (nothing to name them from): {}",
            evaluation.left_out.classes_without_enrolment.join(", ")
        );
    }
    if evaluation.left_out.ignored_files > 0 {
        let _ = writeln!(
            s,
            "- non-image files ignored: {}",
            evaluation.left_out.ignored_files
        );
    }
    for skipped in &evaluation.skipped {
        let _ = writeln!(s, "- skipped: {skipped}");
    }
    let _ = writeln!(s, "- memories:");
    for m in memories {
        let _ = writeln!(s, "  - `{}`: {}", m.name(), m.describe());
    }
    for (run, files) in evaluation.runs.iter().zip(plots) {
        run_markdown(&mut s, run, memories, files);
    }
    s
}

fn header(s: &mut String, first: &[&str], memories: &[MemoryChoice]) {
    let cols: Vec<&str> = first
        .iter()
        .copied()
        .chain(memories.iter().map(|m| m.name()))
        .collect();
    let _ = writeln!(s, "| {} |", cols.join(" | "));
    let _ = writeln!(s, "|{}", "---|".repeat(cols.len()));
}

fn run_markdown(s: &mut String, run: &RunResult, memories: &[MemoryChoice], files: &RunPlots) {
    let c = &run.counts;
    let _ = writeln!(s, "\n## {} / {} ({}-d)\n", run.model, run.feature, run.dim);
    let _ = writeln!(
        s,
        "{} classes named, {} images asked, {} unreadable images skipped; features: {} computed, {} from cache.",
        c.classes, c.asked, c.unreadable, c.computed, c.cached
    );
    if !c.classes_unreadable.is_empty() {
        let _ = writeln!(
            s,
            "Classes left out (no readable image to name): {}.",
            c.classes_unreadable.join(", ")
        );
    }
    for (path, why) in run.unreadable.iter().take(10) {
        let _ = writeln!(s, "- unreadable: `{path}`: {why}");
    }
    if let Some(one) = &run.one_shot {
        let _ = writeln!(s, "\n### One-shot\n");
        let _ = writeln!(
            s,
            "| memory | accuracy % | wrong % | no idea % | nearest name right % | asked |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|");
        for m in memories {
            if let Some(t) = one.get(m.name()) {
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {} | {} |",
                    m.name(),
                    pct(t.accuracy),
                    pct(crate::metrics::ratio(t.wrong, t.asked)),
                    pct(crate::metrics::ratio(t.no_idea, t.asked)),
                    pct(t.nearest_accuracy),
                    t.asked
                );
            }
        }
    }
    if let Some(inc) = &run.incremental {
        let _ = writeln!(
            s,
            "\n### Incremental (paper Fig. 8), accuracy % after k classes named\n"
        );
        header(s, &["k", "newest class"], memories);
        for k in sample_steps(inc.order.len()) {
            let mut row = format!("| {} | {} |", k + 1, inc.order[k]);
            for m in memories {
                let cell = |curves: &std::collections::BTreeMap<String, Curve>| {
                    curves
                        .get(m.name())
                        .and_then(|c| c.accuracy[k])
                        .map_or("–".to_owned(), pct)
                };
                let _ = write!(
                    row,
                    " {} / {} |",
                    cell(&inc.without_correction),
                    cell(&inc.with_correction)
                );
            }
            let _ = writeln!(s, "{row}");
        }
        let mut row = "| mean | |".to_owned();
        let mut fixes = "| corrections | |".to_owned();
        for m in memories {
            let mean = |curves: &std::collections::BTreeMap<String, Curve>| {
                curves.get(m.name()).map_or("–".to_owned(), |c| pct(c.mean))
            };
            let _ = write!(
                row,
                " **{} / {}** |",
                mean(&inc.without_correction),
                mean(&inc.with_correction)
            );
            let n = inc
                .with_correction
                .get(m.name())
                .map_or(0, |c| c.corrections);
            let _ = write!(fixes, " 0 / {n} |");
        }
        let _ = writeln!(s, "{row}\n{fixes}");
        let _ = writeln!(
            s,
            "\nEach cell: without correction / correcting the newest class.\n"
        );
        for f in &files.incremental {
            let _ = writeln!(s, "![{f}]({f})");
        }
    }
    if let Some(bins) = &run.view_gap {
        let _ = writeln!(
            s,
            "\n### View gap: one-shot accuracy % by angle from the named view\n"
        );
        header(s, &["gap °", "images"], memories);
        for b in bins {
            let cells = cells(memories, |m| b.accuracy.get(m).copied());
            let _ = writeln!(s, "| {} | {} |{cells}", b.gap, b.count);
        }
        let _ = writeln!(s, "| mean over gaps | |{}", mean_gap_cells(bins, memories));
        if let Some(f) = &files.view_gap {
            let _ = writeln!(s, "\n![{f}]({f})");
        }
    }
    if let Some(unknown) = &run.unknown {
        let folds = unknown.values().next().map_or(0, |u| u.folds);
        let _ = writeln!(
            s,
            "\n### Unknown objects ({folds} folds of held-out classes)\n\n\
             | memory | AUROC | known: right % | known: no idea % | unknown: no idea % | balanced % |\n\
             |---|---|---|---|---|---|"
        );
        for m in memories {
            if let Some(u) = unknown.get(m.name()) {
                let t = &u.at_threshold;
                let _ = writeln!(
                    s,
                    "| {} | {:.3} | {} | {} | {} | {} |",
                    m.name(),
                    u.auroc,
                    pct(t.known_accuracy()),
                    pct(crate::metrics::ratio(t.known_no_idea, t.known_asked)),
                    pct(t.unknown_rejection()),
                    pct(t.balanced())
                );
            }
        }
        if let Some(f) = &files.unknown {
            let _ = writeln!(s, "\n![{f}]({f})");
        }
    }
    if let Some(mv) = &run.multi_view {
        multi_view_markdown(s, mv, memories, files.multi_view.as_deref());
    }
    goal_check(s, run);
}

fn multi_view_markdown(
    s: &mut String,
    mv: &crate::protocols::MultiView,
    memories: &[MemoryChoice],
    plot: Option<&str>,
) {
    let _ = writeln!(
        s,
        "\n### Multi-view: accuracy % against views offered per class ({} images asked)\n",
        mv.asked
    );
    header(s, &["views offered", "keys stored per class"], memories);
    for r in &mv.rows {
        let cells = cells(memories, |m| r.accuracy.get(m).copied());
        let _ = writeln!(s, "| {} | {:.2} |{cells}", r.offered, r.keys_per_class);
    }
    let [s0, s10, s50] = mv.same_class_similarity;
    let [o50, o90, o100] = mv.other_class_similarity;
    let _ = writeln!(
        s,
        "\nCosine of a further view to its class's named image: min {s0:.3}, 10 % {s10:.3}, median {s50:.3}; \
         of a named image to another class's: median {o50:.3}, 90 % {o90:.3}, max {o100:.3}."
    );
    if let Some(f) = plot {
        let _ = writeln!(s, "\n![{f}]({f})");
    }
}

fn mean_gap_cells(bins: &[crate::protocols::GapBin], memories: &[MemoryChoice]) -> String {
    cells(memories, |m| mean_gap(bins, m))
}

/// One table cell per memory, ` 12.3 |` each (`–` where `value` of the memory's name has none).
fn cells(memories: &[MemoryChoice], value: impl Fn(&str) -> Option<f64>) -> String {
    let mut cells = String::new();
    for m in memories {
        let _ = write!(cells, " {} |", value(m.name()).map_or("–".to_owned(), pct));
    }
    cells
}

fn mean_gap(bins: &[crate::protocols::GapBin], memory: &str) -> Option<f64> {
    let values: Vec<f64> = bins
        .iter()
        .filter_map(|b| b.accuracy.get(memory).copied())
        .collect();
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// The headline number of every protocol for one memory, in percent.
pub fn headlines(run: &RunResult, memory: &str) -> Vec<(&'static str, Option<f64>)> {
    let inc = |with: bool| {
        run.incremental.as_ref().and_then(|i| {
            let curves = if with {
                &i.with_correction
            } else {
                &i.without_correction
            };
            curves.get(memory).map(|c| c.mean)
        })
    };
    let unknown = run.unknown.as_ref().and_then(|u| u.get(memory));
    vec![
        (
            "one-shot accuracy",
            run.one_shot
                .as_ref()
                .and_then(|o| o.get(memory))
                .map(|t| t.accuracy),
        ),
        ("incremental, mean accuracy", inc(false)),
        ("incremental corrected, mean accuracy", inc(true)),
        (
            "view gap, mean over gaps",
            run.view_gap.as_ref().and_then(|b| mean_gap(b, memory)),
        ),
        (
            "unknown, balanced accuracy",
            unknown.map(|u| u.at_threshold.balanced()),
        ),
        ("unknown, AUROC × 100", unknown.map(|u| u.auroc)),
    ]
}

/// The goal for this run: `default` at least 10 points above `paper` and at or above `1nn`.
fn goal_check(s: &mut String, run: &RunResult) {
    let (d, p, n) = (
        headlines(run, "default"),
        headlines(run, "paper"),
        headlines(run, "1nn"),
    );
    if d.iter().all(|h| h.1.is_none())
        || p.iter().all(|h| h.1.is_none())
        || n.iter().all(|h| h.1.is_none())
    {
        return;
    }
    let _ = writeln!(
        s,
        "\n### Goal: `default` ≥ `paper` + 10 points and ≥ `1nn`\n\n\
         | protocol | default | paper | 1nn | default − paper | default − 1nn | met |\n|---|---|---|---|---|---|---|"
    );
    for ((name, dv), ((_, pv), (_, nv))) in d.iter().zip(p.iter().zip(&n)) {
        let (Some(dv), Some(pv), Some(nv)) = (dv, pv, nv) else {
            continue;
        };
        let (dp, dn) = (100.0 * (dv - pv), 100.0 * (dv - nv));
        let met = if name.contains("AUROC") {
            "(informative)"
        } else if dp >= 10.0 && dn >= -1e-9 {
            "yes"
        } else {
            "**no**"
        };
        let _ = writeln!(
            s,
            "| {name} | {} | {} | {} | {dp:+.1} | {dn:+.1} | {met} |",
            pct(*dv),
            pct(*pv),
            pct(*nv)
        );
    }
}

/// Which steps of an incremental curve to print: the first, about ten evenly spaced, the paper memory's
/// capacity edge (16 and 17 names) and the last.
fn sample_steps(len: usize) -> Vec<usize> {
    let every = len.div_ceil(10).max(1);
    let mut steps: Vec<usize> = (0..len).filter(|k| (k + 1) % every == 0).collect();
    steps.extend(
        [0, 15, 16, len.saturating_sub(1)]
            .into_iter()
            .filter(|&k| k < len),
    );
    steps.sort_unstable();
    steps.dedup();
    steps
}

#[cfg(test)]
mod tests {
    use super::sample_steps;

    #[test]
    fn steps_include_the_ends_and_the_paper_limit() {
        assert_eq!(sample_steps(3), [0, 1, 2]);
        let s = sample_steps(30);
        assert!(s.contains(&0) && s.contains(&15) && s.contains(&16) && s.contains(&29));
        assert!(s.len() <= 14);
    }
}
