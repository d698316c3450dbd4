//! `bb`: the blackboard inspector, like `ros2 topic` for our blackboard (and `ros2 bag` for its recordings).
//! `bb get` prints the value alone on stdout so scripts can use it; everything else is for people, or `--json`
//! for machines.

mod entry;
mod info;
mod mcap_file;
mod play;
mod protobuf;
mod record;
mod show;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use blackboard::{agent, AgentArgs, Space, WriteOptions, WriteOutcome};
use clap::{Parser, Subcommand};
use shared::value::{Value, ValueKind};
use shared::{clock, keys};

/// Inspect and write the whatisthis blackboard.
#[derive(Parser, Debug)]
#[command(
    version,
    about,
    after_help = "Exit status: 0 ok, 1 error, 3 write refused by the priority rule, 4 a recording that missed \
                  entries (it is complete, but not every accepted write is in it)."
)]
struct Args {
    #[command(flatten)]
    common: AgentArgs,
    /// Seconds to wait for the daemon before giving up.
    #[arg(long, global = true, default_value_t = 2.0, value_parser = positive_secs)]
    wait: f64,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Every entry: key, type, age, validity left, priority, writer, rate.
    List {
        /// One JSON object instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// The value of KEY alone (a summary for frames, features and audio); the default (or "none") if invalid.
    Get {
        /// Key name.
        key: String,
        /// Printed instead of "none" when the entry is invalid.
        #[arg(long, allow_hyphen_values = true)]
        default: Option<String>,
    },
    /// Writes a small value and says whether it was accepted.
    Put {
        /// Key name.
        key: String,
        /// The value: true/false, an integer, a float, or text (see --type).
        #[arg(allow_hyphen_values = true)]
        value: String,
        /// Seconds the value stays valid (default: no expiry).
        #[arg(long, allow_hyphen_values = true, value_parser = positive_secs)]
        validity: Option<f64>,
        /// Write priority.
        #[arg(long, default_value_t = 1.0, allow_hyphen_values = true, value_parser = finite)]
        priority: f64,
        /// Force the kind: bool, int, float, text, face.
        #[arg(long = "type", value_parser = small_kind)]
        kind: Option<ValueKind>,
    },
    /// Writes "nothing": invalidates KEY (under the priority rule).
    Invalidate {
        /// Key name.
        key: String,
        /// Write priority.
        #[arg(long, default_value_t = 1.0, allow_hyphen_values = true, value_parser = finite)]
        priority: f64,
    },
    /// One line per accepted write of KEY.
    Watch {
        /// Key name.
        key: String,
        /// Stop after this many writes.
        #[arg(long)]
        count: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long, value_parser = positive_secs)]
        duration: Option<f64>,
    },
    /// Rate of accepted writes of KEY, printed every second.
    Hz {
        /// Key name.
        key: String,
        /// Stop after this many seconds.
        #[arg(long, value_parser = positive_secs)]
        duration: Option<f64>,
    },
    /// Records every accepted write of KEYS (default: every key) with its header into an MCAP file, until
    /// Ctrl-C, --duration or --max-size.
    Record(record::Options),
    /// Writes a recording's entries into the domain with their priorities and validities, at the recorded pace.
    Play(play::Options),
    /// Summarises a recording: keys, kinds, entries, rates, duration, whether it is complete.
    Info {
        /// The MCAP file.
        file: PathBuf,
        /// One JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Every entry instead, one JSON line each (key, kind, priority, validity, writer, value or digest).
        #[arg(long, conflicts_with = "json")]
        entries: bool,
    },
}

/// A size in bytes: a number with an optional K, M or G (powers of 1024).
fn byte_size(s: &str) -> Result<u64, String> {
    let (digits, unit) = match s.char_indices().find(|(_, c)| !c.is_ascii_digit()) {
        Some((i, _)) => s.split_at(i),
        None => (s, ""),
    };
    let shift = match unit {
        "" | "B" => 0,
        "K" | "KiB" | "k" => 10,
        "M" | "MiB" => 20,
        "G" | "GiB" => 30,
        _ => return Err(format!("{s:?}: a size is a number of bytes with K, M or G")),
    };
    digits
        .parse::<u64>()
        .ok()
        .filter(|&n| n > 0)
        .and_then(|n| n.checked_mul(1 << shift))
        .ok_or_else(|| format!("{s:?} is not a positive size"))
}

fn positive_secs(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!("{s:?} is not a positive number of seconds")),
    }
}

fn finite(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        _ => Err(format!("{s:?} is not a finite number")),
    }
}

fn small_kind(s: &str) -> Result<ValueKind, String> {
    ValueKind::parse_small(s)
        .ok_or_else(|| format!("{s:?} is not one of bool, int, float, text, face"))
}

fn main() -> ExitCode {
    agent::exit("bb", run(Args::parse()))
}

fn run(args: Args) -> anyhow::Result<u8> {
    if let Command::Info {
        file,
        json,
        entries,
    } = &args.command
    {
        return info(file, *json, *entries);
    }
    let wait = Duration::from_secs_f64(args.wait);
    let space = agent::start("bb", &args.common)?
        .connect_with(|b| {
            b.wait_for_daemon(Some(wait))
                .request_timeout(wait.max(Duration::from_millis(500)))
        })?
        // A command asked to stop has not done what it was asked: that is not success.
        .ok_or(blackboard::Error::Interrupted)?;
    match args.command {
        Command::List { json } => {
            let entries = space.list();
            if json {
                println!("{}", show::list_json(&entries, clock::now_ns()));
            } else {
                print!("{}", show::list_table(&entries, clock::now_ns()));
            }
            Ok(0)
        }
        Command::Get { key, default } => get(&space, &key, default),
        Command::Put {
            key,
            value,
            validity,
            priority,
            kind,
        } => {
            let kind = kind.or_else(|| declared_small_kind(&key));
            let value = Value::parse_cli(&value, kind)?;
            let outcome = space.write_opts(&key, &value, WriteOptions { validity, priority })?;
            Ok(report(&outcome))
        }
        Command::Invalidate { key, priority } => {
            let outcome = space.with(None, priority).invalidate(&key)?;
            Ok(report(&outcome))
        }
        Command::Hz { key, duration } => hz(&space, &key, duration),
        Command::Watch {
            key,
            count,
            duration,
        } => watch(&space, &key, count, duration),
        Command::Record(options) => record::record(&space, &options),
        Command::Play(options) => play::play(&space, &options),
        Command::Info {
            file,
            json,
            entries,
        } => info(&file, json, entries),
    }
}

/// `bb info`: a file, not a domain, so it needs no daemon.
fn info(file: &std::path::Path, json: bool, entries: bool) -> anyhow::Result<u8> {
    blackboard::logging::init_at("bb", "warn");
    if entries {
        let complete = info::entries(file, &mut std::io::stdout().lock())?;
        if !complete {
            eprintln!(
                "bb: {} ends inside a record (its recorder was killed or the disk filled): every entry before is listed",
                file.display()
            );
        }
        return Ok(0);
    }
    let summary = info::summarise(file)?;
    if json {
        println!("{}", summary.json());
    } else {
        print!("{}", summary.table(file));
    }
    Ok(0)
}

/// Declared text keys must not have "2" turned into an integer.
fn declared_small_kind(key: &str) -> Option<ValueKind> {
    keys::spec(key).map(|s| s.kind).filter(|k| !k.is_payload())
}

fn report(outcome: &WriteOutcome) -> u8 {
    match outcome {
        WriteOutcome::Accepted { seq, .. } => {
            println!("accepted (seq {seq})");
            0
        }
        WriteOutcome::Refused { held_priority, .. } => {
            println!("refused: a valid entry of priority {held_priority} holds the key");
            3
        }
    }
}

fn get(space: &Space, key: &str, default: Option<String>) -> anyhow::Result<u8> {
    shared::KeyName::new(key)?;
    let now = clock::now_ns();
    let slot = space.entry(key);
    if let Some(s) = slot.filter(|s| s.header.is_valid(now)) {
        let line = if s.header.kind().is_payload() {
            show::payload_summary(space, key, s.header.kind())?
        } else {
            match s.small_value(now) {
                Some(v) => v.to_string(),
                None => bail!(
                    "entry {key:?} holds bytes that do not decode as {}",
                    s.header.kind().name()
                ),
            }
        };
        println!("{line}");
        return Ok(0);
    }
    if let Some(d) = default {
        println!("{d}");
        return Ok(0);
    }
    println!("none");
    if slot.is_none() && keys::spec(key).is_none() {
        // The paper's read of an unknown key gives "none"; a script still learns that nothing by that name exists.
        eprintln!(
            "bb: unknown key {key:?}: never written in domain {} and not a system key",
            space.domain()
        );
        return Ok(1);
    }
    Ok(0)
}

fn watch(
    space: &Space,
    key: &str,
    count: Option<u64>,
    duration: Option<f64>,
) -> anyhow::Result<u8> {
    let trigger = space.trigger(key)?;
    let until = duration.map(|d| Instant::now() + Duration::from_secs_f64(d));
    let mut seen = space.entry(key).map_or(0, |s| s.header.seq);
    let mut printed = 0u64;
    loop {
        if count.is_some_and(|c| printed >= c) || until.is_some_and(|u| Instant::now() >= u) {
            return Ok(0);
        }
        let n = trigger
            .wait(Duration::from_millis(200))
            .context("watch interrupted")?;
        if n == 0 {
            continue;
        }
        let Some(slot) = space.entry(key) else {
            continue;
        };
        let missed = slot.header.seq.saturating_sub(seen).saturating_sub(1);
        seen = slot.header.seq;
        println!("{}", show::watch_line(space, key, &slot, missed)?);
        printed += 1;
    }
}

fn hz(space: &Space, key: &str, duration: Option<f64>) -> anyhow::Result<u8> {
    let trigger = space.trigger(key)?;
    let start = Instant::now();
    let mut window_start = Instant::now();
    let mut in_window = 0u64;
    let mut total = 0u64;
    loop {
        if duration.is_some_and(|d| start.elapsed().as_secs_f64() >= d) {
            let secs = start.elapsed().as_secs_f64();
            println!(
                "average rate: {:.2} Hz over {secs:.1} s ({total} writes)",
                total as f64 / secs
            );
            return Ok(0);
        }
        let n = trigger
            .wait(Duration::from_millis(100))
            .context("hz interrupted")?;
        in_window += n;
        total += n;
        let el = window_start.elapsed().as_secs_f64();
        if el >= 1.0 {
            println!(
                "{key}: {:.2} Hz ({in_window} writes in {el:.2} s)",
                in_window as f64 / el
            );
            window_start = Instant::now();
            in_window = 0;
        }
    }
}
