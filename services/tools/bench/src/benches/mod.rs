//! The benchmarks, one module each. Every module's `run(args)` parses its own options (those of its old
//! `scripts/bench.d` script), builds what it needs, measures with the real processes and returns the
//! [`crate::record::Run`]: headline figures for the summary table and the full report.

pub mod blackboard;
pub mod bridge;
pub mod e2e;
pub mod memory;
pub mod perception;
pub mod python;
pub mod record;
pub mod speech;
mod speech_real;
mod system;
pub mod viewer;

use crate::record::Run;

/// A benchmark the runner can start by name.
pub struct Bench {
    /// Its name: `bench NAME`, and docs/bench/NAME.jsonl.
    pub name: &'static str,
    /// Measures it with these options.
    pub run: fn(&[String]) -> anyhow::Result<Run>,
}

/// Every benchmark, in the order `bench all` runs them and `bench --list` shows them.
const ALL: &[Bench] = &[
    Bench {
        name: "blackboard",
        run: blackboard::run,
    },
    Bench {
        name: "bridge",
        run: bridge::run,
    },
    Bench {
        name: "e2e",
        run: e2e::run,
    },
    Bench {
        name: "memory",
        run: memory::run,
    },
    Bench {
        name: "perception",
        run: perception::run,
    },
    Bench {
        name: "python",
        run: python::run,
    },
    Bench {
        name: "record",
        run: record::run,
    },
    Bench {
        name: "speech",
        run: speech::run,
    },
    Bench {
        name: "viewer",
        run: viewer::run,
    },
];

/// The benchmarks' names.
pub fn names() -> Vec<&'static str> {
    let mut names: Vec<_> = ALL.iter().map(|b| b.name).collect();
    names.sort_unstable();
    names
}

/// The benchmark called `name`.
pub fn find(name: &str) -> Option<&'static Bench> {
    ALL.iter().find(|b| b.name == name)
}

/// `args` behind a program name, as clap's `try_parse_from` wants them.
pub fn argv<'a>(program: &'a str, args: &'a [String]) -> impl Iterator<Item = &'a str> {
    std::iter::once(program).chain(args.iter().map(String::as_str))
}
