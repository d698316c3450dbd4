//! `bench record`: a run measured by a shell script (scripts/fuzz), kept like any other.

use anyhow::Context;
use clap::Parser;

use crate::record::{Figure, Goal, Run};

/// Keep a run measured elsewhere in docs/bench/NAME.jsonl and rewrite docs/benchmarks.md.
#[derive(Parser, Debug)]
#[command(name = "bench record")]
struct Args {
    /// The benchmark (the file name under docs/bench/).
    #[arg(long)]
    benchmark: String,
    /// Its title, e.g. "Fuzz targets of the parsers of outside input".
    #[arg(long)]
    title: String,
    /// The command line that measured it.
    #[arg(long)]
    command: String,
    /// A markdown file: the run's report.
    #[arg(long)]
    report: std::path::PathBuf,
    /// A headline figure: 'NAME=VALUE UNIT [GOAL TEXT;met|not met]', e.g. 'panics=0 [0 in every target;met]'.
    #[arg(long = "figure")]
    figures: Vec<String>,
}

/// The run the arguments describe, dated now on this machine.
pub fn record(args: &[String]) -> anyhow::Result<Run> {
    let a = Args::try_parse_from(
        std::iter::once("bench record".to_owned()).chain(args.iter().cloned()),
    )?;
    let report = std::fs::read_to_string(&a.report)
        .with_context(|| format!("cannot read the report {}", a.report.display()))?;
    let mut run = Run::begin(&a.benchmark, &a.title, a.command);
    run.figures = a
        .figures
        .iter()
        .map(|f| parse_figure(f))
        .collect::<anyhow::Result<_>>()?;
    run.report = report;
    Ok(run)
}

/// 'NAME=VALUE UNIT [GOAL TEXT;met|not met]' → a figure.
fn parse_figure(spec: &str) -> anyhow::Result<Figure> {
    let bad = |why: &str| {
        anyhow::anyhow!("--figure {spec:?}: {why} (form: 'NAME=VALUE UNIT [GOAL;met|not met]')")
    };
    let (name, rest) = spec.split_once('=').ok_or_else(|| bad("no '='"))?;
    let (measure, goal) = match rest.split_once('[') {
        Some((measure, goal)) => {
            let goal = goal
                .strip_suffix(']')
                .ok_or_else(|| bad("the goal has no closing ']'"))?;
            let (text, verdict) = goal
                .rsplit_once(';')
                .ok_or_else(|| bad("the goal has no ';met' or ';not met'"))?;
            let met = match verdict.trim() {
                "met" => true,
                "not met" => false,
                _ => return Err(bad("the goal must end with ';met' or ';not met'")),
            };
            (
                measure,
                Some(Goal {
                    text: text.trim().to_owned(),
                    met,
                }),
            )
        }
        None => (rest, None),
    };
    let mut words = measure.split_whitespace();
    let value: f64 = words
        .next()
        .ok_or_else(|| bad("no value"))?
        .replace(',', "")
        .parse()
        .map_err(|_| bad("the value is not a number"))?;
    let unit = words.collect::<Vec<_>>().join(" ");
    Ok(Figure {
        name: name.trim().to_owned(),
        value,
        unit,
        goal,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_with_and_without_goals() {
        let f = parse_figure("panics=0 [0 in every target;met]").unwrap();
        assert_eq!(
            (f.name.as_str(), f.value, f.unit.as_str()),
            ("panics", 0.0, "")
        );
        let g = f.goal.unwrap();
        assert_eq!((g.text.as_str(), g.met), ("0 in every target", true));
        let f = parse_figure("cases per property=1,000,000").unwrap();
        assert_eq!(f.value, 1e6);
        assert!(f.goal.is_none());
        let f = parse_figure("p99 back=675 ms [≤ 1 s;not met]").unwrap();
        assert_eq!(f.unit, "ms");
        assert!(!f.goal.unwrap().met);
    }

    #[test]
    fn malformed_figures_are_refused() {
        assert!(parse_figure("panics 0").is_err());
        assert!(parse_figure("panics=zero").is_err());
        assert!(parse_figure("panics=0 [0;maybe]").is_err());
        assert!(parse_figure("panics=0 [0;met").is_err());
    }
}
