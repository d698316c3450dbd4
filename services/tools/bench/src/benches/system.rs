//! The real processes of one benchmark case, started as children in an iceoryx2 domain of their own: the release
//! binaries built first, each child's log in a file, and, when the case is dropped, every child stopped before the
//! domain's files are removed, so a case leaves nothing in `/dev/shm`.

use std::path::Path;

use harness::{Children, TestDomain};

/// Builds `bins` in release mode, as the benchmarks measure them, and checks that they are where the children
/// are started from: beside this runner, which `scripts/bench` runs from the release build.
pub fn build_release(bins: &[&str]) -> anyhow::Result<()> {
    let root = crate::repo::root()?;
    let mut args = Vec::new();
    for b in bins {
        args.extend(["--bin", *b]);
    }
    crate::repo::build_release(&root, &args)?;
    crate::repo::need_binaries(&harness::bin_dir(), bins)
}

/// The children of one case and their domain.
pub struct System {
    /// Declared first, so dropped (stopped) first.
    pub procs: Children,
    domain: TestDomain,
}

impl System {
    /// A fresh domain named after `tag`, no children yet; their logs go to `logs/<name>.log`.
    pub fn new(tag: &str, logs: &Path) -> anyhow::Result<Self> {
        Ok(Self {
            procs: Children::new(logs)?,
            domain: TestDomain::new(tag),
        })
    }

    /// Starts the release binary `bin args…` in this domain as `name`, logging at `info` (the readiness lines the
    /// benchmarks wait for); returns its index in [`System::procs`].
    pub fn start(&mut self, name: &str, bin: &str, args: &[&str]) -> anyhow::Result<usize> {
        start_in(&mut self.procs, self.domain.name(), name, bin, args)
    }

    /// [`System::start`] into another set of children, for a child that is stopped before the rest (it is
    /// stopped when `set` is dropped).
    pub fn start_in(
        &self,
        set: &mut Children,
        name: &str,
        bin: &str,
        args: &[&str],
    ) -> anyhow::Result<usize> {
        start_in(set, self.domain.name(), name, bin, args)
    }
}

fn start_in(
    set: &mut Children,
    domain: &str,
    name: &str,
    bin: &str,
    args: &[&str],
) -> anyhow::Result<usize> {
    let args: Vec<String> = args.iter().map(|a| (*a).to_owned()).collect();
    let env = [("WHATISTHIS_DOMAIN", domain), ("RUST_LOG", "info")];
    let program = harness::bin_dir().join(bin);
    Ok(set.spawn_with_env(name, "agent", &program, &args, &env)?)
}

/// The next line child `child` of `procs` prints on stdout, waiting until `deadline` (`None` when it passes); the
/// other children's lines meanwhile are not wanted and dropped.
pub fn line_of(
    procs: &Children,
    child: usize,
    deadline: std::time::Instant,
) -> anyhow::Result<Option<String>> {
    while let Some(line) = procs.next_line(deadline)? {
        if line.child == child {
            return Ok(Some(line.text));
        }
    }
    Ok(None)
}

/// CPU seconds each of `pids` uses in the window `t0..t1` (monotonic ns), waited for here.
pub fn cpu_over(pids: &[u32], t0: u64, t1: u64) -> Vec<f64> {
    let wait_until = |ns: u64| {
        std::thread::sleep(std::time::Duration::from_nanos(
            ns.saturating_sub(shared::clock::now_ns()),
        ))
    };
    wait_until(t0);
    let c0: Vec<f64> = pids
        .iter()
        .map(|&p| harness::children::cpu_seconds(p))
        .collect();
    wait_until(t1);
    pids.iter()
        .zip(c0)
        .map(|(&p, c)| harness::children::cpu_seconds(p) - c)
        .collect()
}

/// The JSON report each of `children` of `procs` prints at its end (not a readiness line), in their order,
/// within 30 s of the monotonic time `end_ns`.
pub fn reports(
    procs: &mut Children,
    children: &[usize],
    end_ns: u64,
) -> anyhow::Result<Vec<serde_json::Value>> {
    let deadline = std::time::Instant::now()
        + std::time::Duration::from_nanos(end_ns.saturating_sub(shared::clock::now_ns()))
        + std::time::Duration::from_secs(30);
    let is_report = |line: &str| {
        serde_json::from_str::<serde_json::Value>(line).is_ok_and(|v| v.get("ready").is_none())
    };
    let lines = procs.one_line_each(children, deadline, "its report", is_report)?;
    Ok(lines
        .iter()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect())
}

/// Adds a `stress subscribe` report's histogram (value, count pairs) to `into`.
pub fn add_hist(into: &mut Vec<(u64, u64)>, report: &serde_json::Value) {
    for pair in report["hist"].as_array().into_iter().flatten() {
        into.push((pair[0].as_u64().unwrap_or(0), pair[1].as_u64().unwrap_or(0)));
    }
}

/// The `q` quantile of a histogram given as (value, count) pairs; NaN when it is empty.
pub fn quantile(hist: &mut [(u64, u64)], q: f64) -> f64 {
    hist.sort_unstable();
    let total: u64 = hist.iter().map(|p| p.1).sum();
    let rank = (q * total as f64).ceil().max(1.0) as u64;
    let mut seen = 0;
    for &(value, count) in hist.iter() {
        seen += count;
        if seen >= rank {
            return value as f64;
        }
    }
    f64::NAN
}
