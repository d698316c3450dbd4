//! One measured point, twice: through the blackboard (daemon, `camera` publishers, subscriber processes) and
//! through the copying transport (socket publishers and subscribers) — the same sizes, rates and counts, one
//! after the other so they do not disturb each other. Every child is stopped and the domain's shared memory
//! removed after each phase, whether it succeeded, failed or was interrupted.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use serde::Serialize;
use shared::{clock, Domain};

use crate::histograms::{histogram, Report, Summary};
use crate::plan::{Mode, Point, SubscriberKind};
use harness::children::{self, Children};

/// Where the binaries are and where a run writes.
pub struct Setup {
    /// The domain every blackboard process of the run joins.
    pub domain: Domain,
    /// The folder holding `blackboardd`, `camera`, `perception` and `stress`.
    pub bin_dir: PathBuf,
    /// Seconds publishers run before the window opens.
    pub warmup: f64,
    /// Child logs and sockets.
    pub work: PathBuf,
    /// Skip the copying transport.
    pub no_copy: bool,
}

impl Setup {
    /// The path of binary `name`, or an error saying how to build it.
    pub fn bin(&self, name: &str) -> anyhow::Result<PathBuf> {
        let p = self.bin_dir.join(name);
        if !p.is_file() {
            bail!(
                "{name} not found at {}: build it with `cargo build --release --bin {}` (scripts/stress builds \
                 everything it needs), or point --bin-dir at the folder holding it",
                p.display(),
                package_of(name)
            );
        }
        Ok(p)
    }
}

fn package_of(bin: &str) -> &str {
    match bin {
        "perception" => "perception",
        other => other,
    }
}

/// CPU use of one process over the window.
#[derive(Clone, Debug, Serialize)]
pub struct Cpu {
    /// Which process.
    pub name: String,
    /// Daemon, publisher, subscriber or perception.
    pub role: String,
    /// Percent of one core.
    pub percent: f64,
}

/// What one subscriber process saw.
#[derive(Clone, Debug, Serialize)]
pub struct SubscriberResult {
    /// Frames received in the window.
    pub frames: u64,
    /// Frames lost (gaps in the counted publishers' frame counters).
    pub dropped: u64,
    /// Publisher streams seen.
    pub streams: usize,
    /// Wake-ups without a valid sample.
    pub empty_wakes: u64,
}

/// One transport's measurement of a point.
#[derive(Clone, Debug, Serialize)]
pub struct Phase {
    /// Latency percentiles over every frame every subscriber received.
    pub latency: Summary,
    /// Frames received, due and lost; flattened, so each count is a key of the phase's own JSON.
    #[serde(flatten)]
    pub frames: FrameCounts,
    /// Per subscriber.
    pub subscribers: Vec<SubscriberResult>,
    /// Per process.
    pub cpu: Vec<Cpu>,
    /// Seconds the window lasted.
    pub window_s: f64,
}

/// A phase's frames, all subscribers together.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct FrameCounts {
    /// Frames received.
    #[serde(rename = "frames")]
    pub received: u64,
    /// Frames the publishers were due to deliver in the window.
    pub expected: u64,
    /// Frames lost.
    pub dropped: u64,
}

impl Phase {
    /// Total CPU percent of the processes with `role`.
    pub fn cpu_of(&self, role: &str) -> f64 {
        self.cpu
            .iter()
            .filter(|c| c.role == role)
            .map(|c| c.percent)
            .sum()
    }
}

/// How long the perception agent may take to load its model.
const PERCEPTION_START: Duration = Duration::from_secs(180);

/// Runs both phases of `p`.
pub fn measure(setup: &Setup, p: &Point) -> anyhow::Result<(Phase, Option<Phase>)> {
    let zero = guarded(setup, || zero_copy(setup, p))?;
    let copy = if setup.no_copy || p.subscriber == SubscriberKind::Perception {
        None
    } else {
        Some(copying(setup, p)?)
    };
    Ok((zero, copy))
}

/// Runs `f` with the domain cleaned before and after, even when it fails.
fn guarded<T>(setup: &Setup, f: impl FnOnce() -> anyhow::Result<T>) -> anyhow::Result<T> {
    clean_domain(&setup.domain);
    let r = f();
    clean_domain(&setup.domain);
    r
}

/// Removes what the domain's processes left: shared memory (once none is alive) and the daemon's snapshot,
/// so each point starts from an empty blackboard and the run leaves nothing behind.
pub fn clean_domain(domain: &Domain) {
    blackboard::ipc::remove_leftovers_if_unused(domain);
    let _ = std::fs::remove_dir_all(domain.root());
}

/// The instant at which the monotonic clock reads `ns`.
fn instant_at(ns: u64) -> Instant {
    let now = clock::now_ns();
    Instant::now() + Duration::from_nanos(ns.saturating_sub(now))
}

fn window(setup: &Setup, p: &Point) -> (u64, u64) {
    let t0 = clock::now_ns() + (setup.warmup * 1e9) as u64;
    (t0, t0 + (p.duration * 1e9) as u64)
}

fn zero_copy(setup: &Setup, p: &Point) -> anyhow::Result<Phase> {
    let daemon = setup.bin("blackboardd")?;
    let camera = setup.bin("camera")?;
    let me = setup.bin("stress")?;
    let perception = match p.subscriber {
        SubscriberKind::Perception => {
            if p.mode == Mode::Keys && p.publishers > 1 {
                bail!(
                    "--subscriber perception reads the one `camera` key: use --publishers 1, or --mode priorities"
                );
            }
            Some(setup.bin("perception")?)
        }
        SubscriberKind::Reader => None,
    };
    let d = setup.domain.name().to_owned();
    let mut kids = Children::new(&setup.work.join("logs"))?;
    kids.spawn("daemon", "daemon", &daemon, &args(&[], &[("--domain", &d)]))?;
    let keys: Vec<String> = match (p.subscriber, p.mode) {
        (SubscriberKind::Perception, _) => vec![shared::keys::CAMERA.to_owned()],
        (_, Mode::Keys) => (0..p.publishers).map(|i| format!("stress/{i}")).collect(),
        (_, Mode::Priorities) => vec!["stress/0".to_owned()],
    };
    // Long enough that the top publisher's entry never lapses between two of its frames.
    let validity = (3.0 / p.fps).max(0.1);
    spawn_each(
        &mut kids,
        p.publishers,
        ("camera", "publisher"),
        &camera,
        |i| {
            let priority = match p.mode {
                Mode::Keys => 1.0,
                Mode::Priorities => (i + 1) as f64,
            };
            args(
                &[],
                &[
                    ("--source", "synthetic"),
                    ("--key", &keys[i.min(keys.len() - 1)]),
                    ("--size", &p.size.to_string()),
                    ("--fps", &p.fps.to_string()),
                    ("--priority", &priority.to_string()),
                    ("--validity", &validity.to_string()),
                    ("--report-every", "60"),
                    ("--domain", &d),
                ],
            )
        },
    )?;
    let (read_keys, kind) = match &perception {
        Some(bin) => {
            // Its info log says when the model is loaded and it reads frames; the window opens after that, so
            // the model's loading time is not counted as lost frames.
            let k = kids.spawn_with_env(
                "perception",
                "perception",
                bin,
                &args(&[], &[("--domain", &d)]),
                &[("RUST_LOG", "info")],
            )?;
            kids.wait_for_log(k, "perception: `", Instant::now() + PERCEPTION_START)?;
            (vec![shared::keys::FEATURES.to_owned()], "features")
        }
        None => (keys.clone(), "frame"),
    };
    let (t0, t1) = window(setup, p);
    let subs = spawn_each(
        &mut kids,
        p.subscribers,
        ("subscriber", "subscriber"),
        &me,
        |_| {
            args(
                &["subscribe"],
                &[
                    ("--domain", &d),
                    ("--keys", &read_keys.join(",")),
                    ("--kind", kind),
                    ("--start-ns", &t0.to_string()),
                    ("--end-ns", &t1.to_string()),
                ],
            )
        },
    )?;
    let reports = watch(&mut kids, &subs, t0, t1)?;
    kids.stop_all(Duration::from_secs(3));
    let counted = match (p.subscriber, p.mode) {
        (SubscriberKind::Reader, Mode::Keys) => Counted::All,
        _ => Counted::Busiest,
    };
    let per_sub = match (p.subscriber, p.mode) {
        (SubscriberKind::Reader, Mode::Keys) => p.publishers as f64,
        _ => 1.0,
    };
    phase(
        &mut kids,
        reports,
        counted,
        per_sub * p.fps * p.duration * p.subscribers as f64,
    )
}

fn copying(setup: &Setup, p: &Point) -> anyhow::Result<Phase> {
    let me = setup.bin("stress")?;
    let sockets = setup.work.join("sockets");
    std::fs::create_dir_all(&sockets).with_context(|| format!("create {}", sockets.display()))?;
    let mut kids = Children::new(&setup.work.join("logs"))?;
    let (t0, t1) = window(setup, p);
    let paths: Vec<PathBuf> = (0..p.publishers)
        .map(|i| sockets.join(format!("p{i}.sock")))
        .collect();
    let pubs = spawn_each(
        &mut kids,
        p.publishers,
        ("copy publisher", "publisher"),
        &me,
        |i| {
            args(
                &["copy-publish"],
                &[
                    ("--socket", &paths[i].display().to_string()),
                    ("--size", &p.size.to_string()),
                    ("--fps", &p.fps.to_string()),
                    ("--subscribers", &p.subscribers.to_string()),
                    ("--index", &i.to_string()),
                    ("--end-ns", &t1.to_string()),
                ],
            )
        },
    )?;
    kids.one_line_each(
        &pubs,
        instant_at(t0) + Duration::from_secs(10),
        "that it listens",
        is_ready,
    )?;
    let joined: Vec<String> = paths.iter().map(|x| x.display().to_string()).collect();
    let subs = spawn_each(
        &mut kids,
        p.subscribers,
        ("copy subscriber", "subscriber"),
        &me,
        |_| {
            args(
                &["copy-subscribe"],
                &[
                    ("--sockets", &joined.join(",")),
                    ("--start-ns", &t0.to_string()),
                    ("--end-ns", &t1.to_string()),
                ],
            )
        },
    )?;
    let reports = watch(&mut kids, &subs, t0, t1);
    kids.stop_all(Duration::from_secs(3));
    let _ = std::fs::remove_dir_all(&sockets);
    let expected = p.publishers as f64 * p.fps * p.duration * p.subscribers as f64;
    phase(&mut kids, reports?, Counted::All, expected)
}

/// Starts `n` children of `program`, the i-th named "NAME i" in `role` with the command line `command(i)`;
/// returns their indices.
fn spawn_each(
    kids: &mut Children,
    n: usize,
    (name, role): (&str, &'static str),
    program: &Path,
    command: impl Fn(usize) -> Vec<String>,
) -> anyhow::Result<Vec<usize>> {
    (0..n)
        .map(|i| Ok(kids.spawn(&format!("{name} {i}"), role, program, &command(i))?))
        .collect()
}

/// A command line: `words`, then each `--flag value` of `options`.
fn args(words: &[&str], options: &[(&str, &str)]) -> Vec<String> {
    let options = options.iter().flat_map(|(flag, value)| [flag, value]);
    words
        .iter()
        .chain(options)
        .map(|s| (*s).to_owned())
        .collect()
}

fn is_ready(line: &str) -> bool {
    line.contains("\"ready\"")
}

/// Reports of the subscribers and the CPU seconds of every child at the window's start and end.
struct Watched {
    reports: Vec<Report>,
    cpu: (Vec<f64>, Vec<f64>),
    window_s: f64,
}

/// Waits for the subscribers to listen, samples CPU over the window, checks nobody died and collects the
/// subscribers' reports.
fn watch(kids: &mut Children, subs: &[usize], t0: u64, t1: u64) -> anyhow::Result<Watched> {
    let ready_by = instant_at(t0) + Duration::from_secs(10);
    kids.one_line_each(subs, ready_by, "that it listens", is_ready)?;
    if clock::now_ns() > t0 {
        tracing::warn!("the subscribers became ready after the window opened; raise --warmup on a loaded machine");
    }
    children::sleep_until(instant_at(t0))?;
    let start = Instant::now();
    let cpu0 = kids.cpu_seconds();
    children::sleep_until(instant_at(t1))?;
    let cpu1 = kids.cpu_seconds();
    let window_s = start.elapsed().as_secs_f64();
    kids.check_alive()?;
    let lines = kids.one_line_each(
        subs,
        instant_at(t1) + Duration::from_secs(15),
        "its results",
        |l| l.contains("\"frames\""),
    )?;
    let reports = lines
        .iter()
        .map(|l| {
            serde_json::from_str::<Report>(l)
                .with_context(|| format!("a subscriber's report {l:?}"))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok(Watched {
        reports,
        cpu: (cpu0, cpu1),
        window_s,
    })
}

/// Which streams count for drops.
#[derive(Clone, Copy, PartialEq)]
enum Counted {
    /// Every publisher's.
    All,
    /// Only the stream with most frames: in priorities mode the others are refused by design, and perception
    /// writes one stream.
    Busiest,
}

fn phase(
    kids: &mut Children,
    w: Watched,
    counted: Counted,
    expected: f64,
) -> anyhow::Result<Phase> {
    let mut hist = histogram()?;
    let mut subscribers = Vec::new();
    for r in &w.reports {
        r.add_to(&mut hist);
        let dropped = match counted {
            Counted::All => r.publishers.values().map(|s| s.dropped()).sum(),
            Counted::Busiest => r
                .publishers
                .values()
                .max_by_key(|s| s.seen)
                .map(|s| s.dropped())
                .unwrap_or(0),
        };
        subscribers.push(SubscriberResult {
            frames: r.frames,
            dropped,
            streams: r.publishers.len(),
            empty_wakes: r.empty_wakes,
        });
    }
    let cpu = kids
        .children()
        .iter()
        .zip(w.cpu.0.iter().zip(&w.cpu.1))
        .map(|(k, (a, b))| Cpu {
            name: k.name.clone(),
            role: k.role.to_owned(),
            percent: 100.0 * (b - a) / w.window_s,
        })
        .collect();
    Ok(Phase {
        latency: Summary::of(&hist),
        frames: FrameCounts {
            received: subscribers.iter().map(|s| s.frames).sum(),
            expected: expected.round() as u64,
            dropped: subscribers.iter().map(|s| s.dropped).sum(),
        },
        subscribers,
        cpu,
        window_s: w.window_s,
    })
}

/// Folder for this run's logs and sockets.
pub fn work_dir(domain: &Domain) -> PathBuf {
    Path::new("/tmp").join(format!("wit-{}", domain.name()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_phase_keeps_its_frame_counts_as_keys_of_its_own() {
        let phase = Phase {
            latency: Summary::of(&histogram().expect("histogram")),
            frames: FrameCounts {
                received: 9,
                expected: 10,
                dropped: 1,
            },
            subscribers: Vec::new(),
            cpu: Vec::new(),
            window_s: 1.0,
        };
        let json = serde_json::to_string(&phase).expect("serialisable");
        assert!(
            json.starts_with(r#"{"latency":{"#)
                && json.ends_with(
                    r#"},"frames":9,"expected":10,"dropped":1,"subscribers":[],"cpu":[],"window_s":1.0}"#
                ),
            "{json}"
        );
    }
}
