//! `swapcheck`: measures what a live `swap` or `restart` costs the rest of a running system. A reader thread
//! notes every accepted write of the watched payload keys (default `camera` and `features`) while the actions
//! run one after another; for each action it prints the longest silence of each key around it, the writes
//! missed in it (the silence over the key's usual interval, less one), and every agent other than the action's
//! own whose process or restart count changed.
//!
//!   swapcheck --domain D --action "swap camera=camera --source synthetic --fps 30" --action "restart perception"

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{bail, Context};
use clap::Parser;
use serde_json::json;
use shared::{clock, Domain};
use supervisor::control::{self, Request, Status};

/// Measure frames missed and other agents disturbed by live swaps and restarts.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    agent: blackboard::AgentArgs,
    /// `swap NAME=SPEC` or `restart NAME`; run in order.
    #[arg(long = "action", required = true)]
    actions: Vec<String>,
    /// Payload keys watched.
    #[arg(long = "key", default_values_t = ["camera".to_owned(), "features".to_owned()])]
    keys: Vec<String>,
    /// Seconds watched before the first action and after each.
    #[arg(long, default_value_t = 4.0)]
    settle: f64,
    /// Print one JSON line with the results.
    #[arg(long)]
    json: bool,
}

/// Accepted writes of one key: (written_ns, writer pid).
type Writes = Vec<(u64, u32)>;

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    blackboard::agent::exit("swapcheck", run(&args))
}

fn status(domain: &Domain) -> anyhow::Result<Status> {
    let r = control::send(domain, &Request::Status, Duration::from_secs(5))?;
    r.status
        .with_context(|| format!("no status: {}", r.message))
}

fn parse_action(a: &str) -> anyhow::Result<(String, Request)> {
    if let Some(rest) = a.strip_prefix("swap ") {
        let (name, spec) = rest
            .split_once('=')
            .with_context(|| format!("{a:?}: write `swap NAME=SPEC`"))?;
        let name = name.trim().to_owned();
        return Ok((
            name.clone(),
            Request::Swap {
                name,
                spec: spec.trim().to_owned(),
            },
        ));
    }
    if let Some(name) = a.strip_prefix("restart ") {
        let name = name.trim().to_owned();
        return Ok((name.clone(), Request::Restart { name }));
    }
    bail!("{a:?}: an action is `swap NAME=SPEC` or `restart NAME`")
}

/// Notes every new write of `keys` until `stop`.
fn read_loop(
    domain: Domain,
    keys: Vec<String>,
    stop: Arc<AtomicBool>,
    out: Arc<Mutex<Vec<Writes>>>,
) {
    let space = match blackboard::Space::builder("swapcheck")
        .domain(domain)
        .wait_for_daemon(Some(Duration::from_secs(5)))
        .open()
    {
        Ok(s) => s,
        Err(e) => {
            eprintln!("swapcheck: open the blackboard: {e}");
            return;
        }
    };
    let mut last = vec![0u64; keys.len()];
    while !stop.load(Ordering::SeqCst) {
        for (i, k) in keys.iter().enumerate() {
            if let Some(e) = space.entry(k) {
                if e.header.written_ns > last[i] {
                    last[i] = e.header.written_ns;
                    if let Ok(mut o) = out.lock() {
                        o[i].push((e.header.written_ns, e.header.writer_pid));
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn median_interval(w: &[(u64, u32)], before: u64) -> Option<f64> {
    let mut d: Vec<u64> = w
        .windows(2)
        .filter(|p| p[1].0 < before)
        .map(|p| p[1].0 - p[0].0)
        .collect();
    d.sort_unstable();
    d.get(d.len() / 2).map(|v| *v as f64)
}

fn run(args: &Args) -> anyhow::Result<bool> {
    let domain = blackboard::agent::start("swapcheck", &args.agent)?
        .domain()
        .clone();
    let actions = args
        .actions
        .iter()
        .map(|a| parse_action(a))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let stop = Arc::new(AtomicBool::new(false));
    let writes = Arc::new(Mutex::new(vec![Writes::new(); args.keys.len()]));
    let reader = {
        let (d, k, s, w) = (
            domain.clone(),
            args.keys.clone(),
            stop.clone(),
            writes.clone(),
        );
        std::thread::spawn(move || read_loop(d, k, s, w))
    };
    let settle = Duration::from_secs_f64(args.settle);
    std::thread::sleep(settle);
    let mut spans = Vec::new();
    let mut ok = true;
    for (name, request) in &actions {
        let before = status(&domain)?;
        let t0 = clock::now_ns();
        let r = control::send(&domain, request, Duration::from_secs(60))?;
        let t1 = clock::now_ns();
        println!("{}: {}", if r.ok { "ok" } else { "FAILED" }, r.message);
        ok &= r.ok;
        std::thread::sleep(settle);
        let after = status(&domain)?;
        spans.push((name.clone(), t0, t1, before, after));
    }
    stop.store(true, Ordering::SeqCst);
    let _ = reader.join();
    let writes = writes
        .lock()
        .map(|w| w.clone())
        .map_err(|_| anyhow::anyhow!("the reader thread failed"))?;
    let mut results = Vec::new();
    for (i, (name, t0, t1, before, after)) in spans.iter().enumerate() {
        let label = &args.actions[i];
        println!(
            "{label}  ({:.0} ms until the new process ran)",
            (t1 - t0) as f64 / 1e6
        );
        let mut per_key = Vec::new();
        for (k, w) in args.keys.iter().zip(&writes) {
            // The silence around the action: the longest gap between writes that ends after it began, up
            // to the settle time after it.
            let end = t1 + settle.as_nanos() as u64;
            let gap = w
                .windows(2)
                .filter(|p| p[1].0 > *t0 && p[0].0 < end)
                .map(|p| p[1].0 - p[0].0)
                .max();
            let usual = median_interval(w, *t0);
            let missed = match (gap, usual) {
                (Some(g), Some(u)) if u > 0.0 => Some(((g as f64 / u).round() as i64 - 1).max(0)),
                _ => None,
            };
            let n_before = w.iter().filter(|x| x.0 < *t0).count();
            let n_after = w.iter().filter(|x| x.0 > *t1 && x.0 < end).count();
            println!(
                "  {k:<10} usual interval {} ms, longest silence {} ms, missed {}; {n_before} writes before, \
                 {n_after} in the {:.0} s after",
                usual.map_or("-".into(), |u| format!("{:.1}", u / 1e6)),
                gap.map_or("-".into(), |g| format!("{:.1}", g as f64 / 1e6)),
                missed.map_or("-".into(), |m| m.to_string()),
                settle.as_secs_f64()
            );
            per_key.push(json!({"key": k, "usual_ms": usual.map(|u| u / 1e6),
                "silence_ms": gap.map(|g| g as f64 / 1e6), "missed": missed,
                "writes_before": n_before, "writes_after": n_after}));
        }
        let mut disturbed = Vec::new();
        for a in &after.agents {
            if &a.name == name {
                continue;
            }
            if let Some(b) = before.agent(&a.name) {
                if b.pid != a.pid || b.restarts != a.restarts {
                    disturbed.push(a.name.clone());
                }
            }
        }
        if disturbed.is_empty() {
            println!("  no other agent restarted");
        } else {
            ok = false;
            println!("  OTHER AGENTS RESTARTED: {disturbed:?}");
        }
        results.push(
            json!({"action": label, "new_process_ms": (t1 - t0) as f64 / 1e6,
            "keys": per_key, "others_restarted": disturbed}),
        );
    }
    if args.json {
        println!("{}", json!({"ok": ok, "actions": results}));
    }
    Ok(ok)
}
