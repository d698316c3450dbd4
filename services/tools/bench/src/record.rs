//! A benchmark run as data: what `docs/bench/<benchmark>.jsonl` holds, one [`Run`] a line.

use serde::{Deserialize, Serialize};

/// One measured figure of a run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Figure {
    /// What was measured, e.g. "p99 latency".
    pub name: String,
    /// The number.
    pub value: f64,
    /// Its unit, e.g. "ms"; empty for a count.
    pub unit: String,
    /// The goal, where the figure has one.
    pub goal: Option<Goal>,
}

/// What the figure should be, and whether this run met it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Goal {
    /// The goal in words, e.g. "≤ 1 ms".
    pub text: String,
    /// Whether this run's figure met it.
    pub met: bool,
}

/// One run of one benchmark: a line of docs/bench/<benchmark>.jsonl.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Run {
    /// "e2e", "speech", ... (the file name under docs/bench/).
    pub benchmark: String,
    /// "End-to-end latency".
    pub title: String,
    /// "2026-12-17 05:10 UTC".
    pub date: String,
    /// The machine it ran on: [`crate::machine::describe`].
    pub machine: String,
    /// The command line that measured it, e.g. "scripts/bench e2e --fps 10".
    pub command: String,
    /// The headline figures (what the summary table shows).
    pub figures: Vec<Figure>,
    /// This run's full markdown (tables and notes), shown under the summary.
    pub report: String,
}

impl Run {
    /// A run of `benchmark` starting now on this machine, measured by `command`; its figures and report follow.
    pub fn begin(benchmark: &str, title: &str, command: String) -> Self {
        Self {
            benchmark: benchmark.to_owned(),
            title: title.to_owned(),
            date: crate::repo::utc_now(),
            machine: crate::machine::describe(),
            command,
            figures: Vec::new(),
            report: String::new(),
        }
    }
}

impl Figure {
    /// A figure without a goal.
    pub fn plain(name: impl Into<String>, value: f64, unit: &str) -> Self {
        Self {
            name: name.into(),
            value,
            unit: unit.to_owned(),
            goal: None,
        }
    }

    /// A figure with its goal, met or not.
    pub fn with_goal(
        name: impl Into<String>,
        value: f64,
        unit: &str,
        goal: &str,
        met: bool,
    ) -> Self {
        Self {
            goal: Some(Goal {
                text: goal.to_owned(),
                met,
            }),
            ..Self::plain(name, value, unit)
        }
    }
}
