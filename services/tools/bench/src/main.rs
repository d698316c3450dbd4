//! `bench`: the benchmark runner behind `scripts/bench`.
//!
//! ```text
//! bench NAME [ARGS...] [--no-record]   run one benchmark, print its report, keep it in docs/bench/NAME.jsonl
//! bench all [--no-record]              run every benchmark
//! bench --list                         list them
//! bench table                          rewrite docs/benchmarks.md from docs/bench/ (runs nothing)
//! bench record --benchmark NAME ...    keep a run a shell script measured (scripts/fuzz)
//! bench record-stress --out DIR ...    keep the stress sweep in DIR (scripts/stress --issue-sweep --record)
//! bench speech-sets DIR [--snr ...]     write the speech benchmark's recordings as speech sets (runs nothing)
//! ```
//!
//! A run is data (one JSON line per run, [`record::Run`]); docs/benchmarks.md is only ever written from that
//! data, so the summary at its top always shows the newest figure of every benchmark.

mod benches;
mod history;
mod machine;
mod record;
mod record_cmd;
mod repo;
mod stress;
mod summary;

use std::process::ExitCode;

use anyhow::Context;

const USAGE: &str = "usage: bench NAME [ARGS...] [--no-record] | all [--no-record] | --list | table \
                     | record --benchmark NAME --title T --command C --report FILE [--figure F ...] \
                     | record-stress --out DIR --load-start L [--suffix S] [--command C] \
                     | speech-sets DIR [--voices V] [--rates R] [--snr S]";

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => match e.downcast::<clap::Error>() {
            // --help and --version of a benchmark's own options end here too.
            Ok(clap_error) => clap_error.exit(),
            Err(e) => {
                eprintln!("[bench] error: {e:#}");
                ExitCode::FAILURE
            }
        },
    }
}

fn run(args: &[String]) -> anyhow::Result<()> {
    let Some(first) = args.first() else {
        eprintln!("{USAGE}");
        eprintln!("benchmarks: {}", benches::names().join(" "));
        anyhow::bail!("no benchmark named");
    };
    let rest = &args[1..];
    match first.as_str() {
        "--list" | "-l" => {
            for name in benches::names() {
                println!("{name}");
            }
            Ok(())
        }
        "--help" | "-h" => {
            println!("{USAGE}");
            println!("benchmarks: {}", benches::names().join(" "));
            Ok(())
        }
        "table" => write_table(),
        // With --benchmark it keeps a run measured elsewhere; without, `record` is the recording benchmark.
        "record" if rest.iter().any(|a| a.starts_with("--benchmark")) => {
            record_cmd::record(rest).and_then(|run| keep(&run))
        }
        "record-stress" => stress::record(rest),
        "speech-sets" => benches::speech::write_sets(rest),
        "all" => {
            let (record, rest) = without_no_record(rest);
            anyhow::ensure!(
                rest.is_empty(),
                "`bench all` takes no options but --no-record"
            );
            for name in benches::names() {
                eprintln!("[bench] == {name} ==");
                run_one(name, &[], record)?;
            }
            Ok(())
        }
        name => {
            let (record, rest) = without_no_record(rest);
            run_one(name, &rest, record)
        }
    }
}

/// Whether to record, and the arguments without `--no-record` (every benchmark takes it; the runner handles it).
fn without_no_record(args: &[String]) -> (bool, Vec<String>) {
    let rest: Vec<String> = args
        .iter()
        .filter(|a| *a != "--no-record")
        .cloned()
        .collect();
    (rest.len() == args.len(), rest)
}

fn run_one(name: &str, args: &[String], record: bool) -> anyhow::Result<()> {
    let bench = benches::find(name).with_context(|| {
        format!(
            "no benchmark called '{name}' (have: {})",
            benches::names().join(" ")
        )
    })?;
    let run = (bench.run)(args).with_context(|| format!("benchmark {name}"))?;
    println!("{}", run.report);
    if record {
        keep(&run)?;
    }
    Ok(())
}

/// Appends the run to its history and rewrites docs/benchmarks.md.
fn keep(run: &record::Run) -> anyhow::Result<()> {
    let root = repo::root()?;
    let file = history::append(&root, run)?;
    eprintln!("[bench] appended to {}", file.display());
    write_table()
}

fn write_table() -> anyhow::Result<()> {
    let root = repo::root()?;
    let runs = history::load(&root)?;
    let doc = root.join("docs/benchmarks.md");
    std::fs::write(&doc, summary::document(&runs))
        .with_context(|| format!("cannot write {}", doc.display()))?;
    eprintln!("[bench] wrote {}", doc.display());
    Ok(())
}
