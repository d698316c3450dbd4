//! What the viewer costs: its own CPU use, and the perception frame rate beside it. The daemon, the camera
//! (synthetic 640×480 at 30 fps) and perception run in each case; the cases differ only in the viewer: not running,
//! running with nobody watching, and serving 1 and N pages. A "page" here is what the browser opens: the SSE state
//! stream (`/events`) and the MJPEG picture stream (`/stream.mjpg`), read by this runner as fast as the viewer
//! sends. CPU % is of one core, from `/proc/PID/stat` over the measured window (100 % = one core busy); the load
//! average is recorded beside the numbers, since other work on the machine lowers every case's frame rate alike.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use harness::children::cpu_seconds;

use super::system::{self, System};
use crate::record::{Figure, Run};

/// What separates two pictures of the MJPEG stream; counting it counts pictures.
const BOUNDARY: &[u8] = b"--whatisthisframe";

/// The seconds of features perception-latency ignores first, which the CPU window skips too.
const WARMUP_S: u64 = 3;

/// The viewer's CPU use and the perception frame rate beside it.
#[derive(Parser, Debug)]
#[command(name = "bench viewer")]
struct Options {
    /// Seconds per case (at least 3).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(3..))]
    seconds: u64,
    /// Page counts of the served cases, space-separated, each 1–30.
    #[arg(long, default_value = "1 5")]
    clients: String,
    /// Perception's model (dinov2-s14-int8 also fits).
    #[arg(long, default_value = "efficientnet-lite0")]
    model: String,
    /// Perception's threads.
    #[arg(long, default_value_t = 2)]
    threads: u32,
    /// The viewer's picture rate.
    #[arg(long, default_value_t = 10.0)]
    fps: f64,
}

/// What one case measured.
struct Case {
    label: String,
    /// None: no viewer at all.
    pages: Option<usize>,
    secs: f64,
    viewer_cpu_s: f64,
    perception_cpu_s: f64,
    /// The viewer's count of open streams at the start of the window.
    streams: Option<u64>,
    /// JPEGs the first page received.
    pictures: Option<u64>,
    features_per_s: f64,
    p50_ms: f64,
}

/// Runs the benchmark.
pub fn run(args: &[String]) -> anyhow::Result<Run> {
    let opts = Options::try_parse_from(super::argv("bench viewer", args))?;
    let mut clients = Vec::new();
    for n in opts.clients.split_whitespace() {
        let pages: usize = n
            .parse()
            .ok()
            .filter(|p| (1..=30).contains(p))
            .with_context(|| format!("--clients takes page counts 1–30, not {n:?}"))?;
        clients.push(pages);
    }
    let model = shared::paths::models_dir().join(format!("{}.onnx", opts.model));
    anyhow::ensure!(
        model.is_file(),
        "{} is missing: run scripts/fetch-models",
        model.display()
    );
    system::build_release(&[
        "blackboardd",
        "camera",
        "perception",
        "viewer",
        "perception-latency",
    ])?;
    let logs = tempfile::tempdir().context("cannot make a folder for the logs")?;
    let load_start = crate::repo::load_average();
    let mut cases = vec![
        measure(&opts, "no viewer", None, logs.path())?,
        measure(&opts, "viewer, no page open", Some(0), logs.path())?,
    ];
    for n in clients {
        cases.push(measure(
            &opts,
            &format!("viewer, {n} page(s)"),
            Some(n),
            logs.path(),
        )?);
    }
    let load_end = crate::repo::load_average();
    Ok(summarise(&opts, args, &cases, &load_start, &load_end))
}

/// One case: the daemon, camera and perception, and the viewer with `pages` pages open (`None`: no viewer).
fn measure(opts: &Options, label: &str, pages: Option<usize>, logs: &Path) -> anyhow::Result<Case> {
    let mut system = System::new("viewer", logs)?;
    system.start("daemon", "blackboardd", &[])?;
    let threads = opts.threads.to_string();
    let perception = system.start(
        "perception",
        "perception",
        &[
            "--model",
            &opts.model,
            "--threads",
            &threads,
            "--report-every",
            "1000",
        ],
    )?;
    system.start(
        "camera",
        "camera",
        &["--source", "synthetic", "--size", "640x480", "--fps", "30"],
    )?;
    let stop = Arc::new(AtomicBool::new(false));
    let mut readers: Vec<JoinHandle<std::io::Result<u64>>> = Vec::new();
    let mut counter = None;
    let mut viewer = None;
    if let Some(pages) = pages {
        let fps = opts.fps.to_string();
        let v = system.start("viewer", "viewer", &["--port", "0", "--fps", &fps])?;
        let addr = viewer_address(&system, v)?;
        // The first page's pictures are counted for a fixed time, so the count is complete when it stops by
        // itself; the other streams are only read, until the case ends.
        let counted_for = Duration::from_secs(opts.seconds + WARMUP_S);
        for i in 0..pages {
            if i == 0 {
                counter = Some(read_stream(addr, "/stream.mjpg", Some(counted_for), &stop));
            } else {
                readers.push(read_stream(addr, "/stream.mjpg", None, &stop));
            }
            readers.push(read_stream(addr, "/events", None, &stop));
        }
        viewer = Some((v, addr));
    }
    eprintln!("[bench] {label}: {} s…", opts.seconds);
    let seconds = opts.seconds.to_string();
    let warmup = WARMUP_S.to_string();
    let latency = system.start(
        "perception-latency",
        "perception-latency",
        &["--seconds", &seconds, "--warmup", &warmup],
    )?;
    // perception-latency measures after its warm-up; the CPU window starts with it.
    std::thread::sleep(Duration::from_secs(WARMUP_S));
    let pid = |i: usize| system.procs.children()[i].pid();
    let t0 = Instant::now();
    let p0 = cpu_seconds(pid(perception));
    let v0 = viewer.map_or(0.0, |(v, _)| cpu_seconds(pid(v)));
    let streams = match viewer {
        Some((_, addr)) => Some(open_streams(addr)?),
        None => None,
    };
    // perception-latency gives up by itself after a minute without features.
    let deadline = Instant::now() + Duration::from_secs(opts.seconds + 120);
    let report = system::line_of(&system.procs, latency, deadline)?.with_context(|| {
        let tail = system.procs.children()[perception].log_tail();
        format!("no features from perception ({label}): {tail}")
    })?;
    let secs = t0.elapsed().as_secs_f64();
    let perception_cpu_s = cpu_seconds(pid(perception)) - p0;
    let viewer_cpu_s = viewer.map_or(0.0, |(v, _)| cpu_seconds(pid(v)) - v0);
    let pictures = match counter {
        Some(c) => Some(
            c.join()
                .map_err(|_| anyhow::anyhow!("the picture counter panicked"))?
                .context("reading the first page's pictures")?,
        ),
        None => None,
    };
    stop.store(true, Ordering::Relaxed);
    for r in readers {
        // A page that could not be read shows in the viewer's count of open streams.
        let _ = r.join();
    }
    let latency: serde_json::Value = serde_json::from_str(&report)
        .with_context(|| format!("perception-latency printed {report:?}"))?;
    let number = |key: &str| {
        latency[key]
            .as_f64()
            .with_context(|| format!("perception-latency's report has no {key}: {report}"))
    };
    Ok(Case {
        label: label.to_owned(),
        pages,
        secs,
        viewer_cpu_s,
        perception_cpu_s,
        streams,
        pictures,
        features_per_s: number("features_per_s")?,
        p50_ms: number("p50_ms")?,
    })
}

/// The address the viewer printed on its first line of stdout.
fn viewer_address(system: &System, viewer: usize) -> anyhow::Result<SocketAddr> {
    let deadline = Instant::now() + Duration::from_secs(10);
    let Some(url) = system::line_of(&system.procs, viewer, deadline)? else {
        let tail = system.procs.children()[viewer].log_tail();
        anyhow::bail!("the viewer printed no address: {tail}");
    };
    url.trim()
        .strip_prefix("http://")
        .map(|a| a.trim_end_matches('/'))
        .and_then(|a| a.parse().ok())
        .with_context(|| format!("the viewer printed {url:?}, not its address"))
}

/// Reads `path` from the viewer on a thread of its own, as fast as it comes, for `duration` or, without one,
/// until `stop`; returns the MJPEG boundaries it saw.
fn read_stream(
    addr: SocketAddr,
    path: &'static str,
    duration: Option<Duration>,
    stop: &Arc<AtomicBool>,
) -> JoinHandle<std::io::Result<u64>> {
    let stop = Arc::clone(stop);
    std::thread::spawn(move || {
        let until = duration.map(|d| Instant::now() + d);
        let mut socket = request(addr, path)?;
        // Short reads, so the deadline and the stop are seen while the viewer sends nothing.
        socket.set_read_timeout(Some(Duration::from_millis(100)))?;
        let mut buf = vec![0u8; 64 * 1024];
        let mut pictures = Boundaries::default();
        while !stop.load(Ordering::Relaxed) && until.is_none_or(|u| Instant::now() < u) {
            let n = match socket.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => n,
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    continue
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            pictures.feed(&buf[..n]);
        }
        Ok(pictures.seen)
    })
}

/// Counts the MJPEG boundaries in a stream read in pieces.
#[derive(Default)]
struct Boundaries {
    /// The last bytes of the previous piece, too few to hold a boundary, so one split between two reads is
    /// counted once.
    tail: Vec<u8>,
    seen: u64,
}

impl Boundaries {
    fn feed(&mut self, piece: &[u8]) {
        self.tail.extend_from_slice(piece);
        let found = self
            .tail
            .windows(BOUNDARY.len())
            .filter(|w| *w == BOUNDARY)
            .count();
        self.seen += found as u64;
        let keep = self.tail.len().min(BOUNDARY.len() - 1);
        self.tail.drain(..self.tail.len() - keep);
    }
}

/// Sends a GET of `path` to the viewer and returns the connection, its response to come.
fn request(addr: SocketAddr, path: &str) -> std::io::Result<TcpStream> {
    let mut socket = TcpStream::connect_timeout(&addr, Duration::from_secs(5))?;
    write!(
        socket,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )?;
    Ok(socket)
}

/// The viewer's count of open streams (`/status`).
fn open_streams(addr: SocketAddr) -> anyhow::Result<u64> {
    let mut socket = request(addr, "/status").context("asking the viewer for its status")?;
    socket.set_read_timeout(Some(Duration::from_secs(5)))?;
    let mut raw = Vec::new();
    socket
        .read_to_end(&mut raw)
        .context("reading the viewer's status")?;
    let (code, body) = harness::http_response(&raw);
    anyhow::ensure!(code == 200, "the viewer's /status answered {code}: {body}");
    let status: serde_json::Value =
        serde_json::from_str(&body).with_context(|| format!("the viewer's status {body:?}"))?;
    status["streams"]
        .as_u64()
        .with_context(|| format!("the viewer's status has no count of streams: {body}"))
}

/// The table, its notes and the headline figures.
fn summarise(
    opts: &Options,
    args: &[String],
    cases: &[Case],
    load_start: &str,
    load_end: &str,
) -> Run {
    let read_s = opts.seconds + WARMUP_S;
    let mut md = format!(
        "Viewer cost: daemon + camera (synthetic 640×480, 30 fps) + perception ({}, {} threads), {} s per case; \
         the viewer at {} pictures/s (JPEG, quality 75). A page = one `/events` (SSE) and one `/stream.mjpg` \
         (MJPEG) stream, read by the runner. CPU % of one core over the measured window; *streams open* = the \
         viewer's count at the start of the window; *pictures/s* = JPEGs the first page received.\n\n",
        opts.model, opts.threads, opts.seconds, opts.fps
    );
    md += "| case | viewer CPU % | perception CPU % | perception frames/s | frame→features p50 ms | streams open \
           | pictures/s to a page |\n";
    md += "|---|---:|---:|---:|---:|---:|---:|\n";
    for c in cases {
        let viewer = c
            .pages
            .map_or_else(|| "-".to_owned(), |_| format!("{:.1}", c.viewer_percent()));
        let streams = c.streams.map_or_else(|| "-".to_owned(), |s| s.to_string());
        let pictures = c.pictures.map_or_else(
            || "-".to_owned(),
            |p| format!("{:.1}", p as f64 / read_s as f64),
        );
        md += &format!(
            "| {} | {viewer} | {:.0} | {:.1} | {:.1} | {streams} | {pictures} |\n",
            c.label,
            100.0 * c.perception_cpu_s / c.secs,
            c.features_per_s,
            c.p50_ms
        );
    }
    md += &format!(
        "\nLoad average (1, 5, 15 min) at start {load_start}, at end {load_end}. Pictures/s: the first page's JPEGs \
         over its {read_s} s of reading (it starts before perception's first features, so it includes the \
         viewer's start).\n"
    );
    let mut run = Run::begin(
        "viewer",
        "Viewer CPU use and perception frame rate beside it",
        crate::repo::command_line("viewer", args),
    );
    for c in cases {
        if c.pages.is_some_and(|p| p > 0) {
            run.figures.push(Figure::plain(
                format!("viewer CPU, {}", c.label),
                c.viewer_percent(),
                "% of a core",
            ));
        }
    }
    if let (Some(first), Some(last)) = (cases.first(), cases.last()) {
        run.figures.push(Figure::plain(
            format!("perception frames/s, {}", first.label),
            first.features_per_s,
            "/s",
        ));
        run.figures.push(Figure::plain(
            format!("perception frames/s, {}", last.label),
            last.features_per_s,
            "/s",
        ));
    }
    run.report = md;
    run
}

impl Case {
    /// The viewer's CPU use over the window, % of one core.
    fn viewer_percent(&self) -> f64 {
        100.0 * self.viewer_cpu_s / self.secs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_boundary_split_between_reads_is_counted_once() {
        let stream = b"--whatisthisframe\r\njpeg\r\n--whatisthisframe\r\njpeg--whatisthis";
        for cut in 0..stream.len() {
            let mut b = Boundaries::default();
            b.feed(&stream[..cut]);
            b.feed(&stream[cut..]);
            assert_eq!(b.seen, 2, "cut at {cut}");
        }
        let mut bytewise = Boundaries::default();
        for byte in stream {
            bytewise.feed(&[*byte]);
        }
        assert_eq!(bytewise.seen, 2);
    }
}
