//! Results of a run: a markdown table, a JSON document, a CSV file and PNG plots of latency percentiles against
//! the number of publishers and against the frame size.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use serde::Serialize;

use crate::histograms::Summary;
use crate::orchestrate::Phase;
use crate::plan::{Mode, SubscriberKind};

/// Which sweep a point belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Sweep {
    /// A single point, no sweep.
    Single,
    /// Varying the number of publishers.
    Publishers,
    /// Varying the frame size.
    Sizes,
}

/// One measured point.
#[derive(Clone, Debug, Serialize)]
pub struct PointResult {
    /// The sweep it belongs to.
    pub sweep: Sweep,
    /// Sharing mode.
    pub mode: Mode,
    /// Subscriber kind.
    pub subscriber: SubscriberKind,
    /// Publishers.
    pub publishers: usize,
    /// Subscribers.
    pub subscribers: usize,
    /// Frames per second of each publisher.
    pub fps: f64,
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
    /// Bytes per frame.
    pub bytes: usize,
    /// Measured seconds.
    pub duration: f64,
    /// 1-minute load average before and after the point.
    pub load: (f64, f64),
    /// Through the blackboard.
    pub zero_copy: Phase,
    /// Through the copying transport.
    pub copying: Option<Phase>,
    /// Copying p50 / zero-copy p50.
    pub ratio_p50: Option<f64>,
    /// Copying p99 / zero-copy p99.
    pub ratio_p99: Option<f64>,
}

/// The 1-minute load average.
pub fn load_average() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(f64::NAN)
}

fn size_label(bytes: usize) -> String {
    if bytes >= 1 << 20 {
        format!("{:.1} MiB", bytes as f64 / (1u64 << 20) as f64)
    } else if bytes >= 1 << 10 {
        format!("{:.0} KiB", bytes as f64 / 1024.0)
    } else {
        format!("{bytes} B")
    }
}

/// The markdown table.
pub fn table(points: &[PointResult]) -> String {
    let mut s = String::new();
    s.push_str(
        "| sweep | mode | N | M | frame | fps | frames/expected | dropped | p50 µs | p90 µs | p99 µs | p99.9 µs | \
         max µs | copy p50 µs | copy p99 µs | copy dropped | copy/zero p50 | copy/zero p99 | CPU % pub / sub / daemon | \
         copy CPU % pub / sub | load |\n",
    );
    s.push_str("|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---|\n");
    for p in points {
        let z = &p.zero_copy;
        let (cp50, cp99, cdrop, ccpu) = match &p.copying {
            Some(c) => (
                format!("{:.0}", c.latency.p50_us),
                format!("{:.0}", c.latency.p99_us),
                c.frames.dropped.to_string(),
                format!(
                    "{:.1} / {:.1}",
                    c.cpu_of("publisher"),
                    c.cpu_of("subscriber")
                ),
            ),
            None => ("–".into(), "–".into(), "–".into(), "–".into()),
        };
        let ratio = |r: Option<f64>| r.map(|r| format!("{r:.1}×")).unwrap_or_else(|| "–".into());
        let sub_cpu = z.cpu_of("subscriber") + z.cpu_of("perception");
        let latency = z.latency.percentiles().map(|v| format!("{v:.0}"));
        let _ = writeln!(
            s,
            "| {:?} | {:?} | {} | {} | {}×{} ({}) | {} | {}/{} | {} | {} | {} | {} | {} | {} | {} | \
             {:.1} / {:.1} / {:.1} | {} | {:.1}–{:.1} |",
            p.sweep,
            p.mode,
            p.publishers,
            p.subscribers,
            p.width,
            p.height,
            size_label(p.bytes),
            p.fps,
            z.frames.received,
            z.frames.expected,
            z.frames.dropped,
            latency.join(" | "),
            cp50,
            cp99,
            cdrop,
            ratio(p.ratio_p50),
            ratio(p.ratio_p99),
            z.cpu_of("publisher"),
            sub_cpu,
            z.cpu_of("daemon"),
            ccpu,
            p.load.0,
            p.load.1,
        );
    }
    s
}

/// Writes the CSV file.
pub fn csv(points: &[PointResult], path: &Path) -> anyhow::Result<()> {
    let mut s = String::from(
        "sweep,mode,subscriber,publishers,subscribers,fps,width,height,bytes,duration_s,frames,expected,dropped,\
         p50_us,p90_us,p99_us,p999_us,max_us,mean_us,copy_frames,copy_dropped,copy_p50_us,copy_p90_us,copy_p99_us,\
         copy_p999_us,copy_max_us,ratio_p50,ratio_p99,cpu_publishers,cpu_subscribers,cpu_daemon,copy_cpu_publishers,\
         copy_cpu_subscribers,load_before,load_after\n",
    );
    let opt = |v: Option<f64>| v.map(|v| format!("{v:.3}")).unwrap_or_default();
    // Five columns, empty where the copying phase was skipped.
    let percentiles = |l: Option<&Summary>| match l {
        Some(l) => l.percentiles().map(|v| format!("{v:.3}")).join(","),
        None => [""; 5].join(","),
    };
    for p in points {
        let z = &p.zero_copy;
        let c = p.copying.as_ref();
        let _ = writeln!(
            s,
            "{:?},{:?},{:?},{},{},{},{},{},{},{},{},{},{},{},{:.3},{},{},{},{},{},{:.2},{:.2},{:.2},{},{},{:.2},{:.2}",
            p.sweep,
            p.mode,
            p.subscriber,
            p.publishers,
            p.subscribers,
            p.fps,
            p.width,
            p.height,
            p.bytes,
            p.duration,
            z.frames.received,
            z.frames.expected,
            z.frames.dropped,
            percentiles(Some(&z.latency)),
            z.latency.mean_us,
            c.map(|c| c.frames.received.to_string()).unwrap_or_default(),
            c.map(|c| c.frames.dropped.to_string()).unwrap_or_default(),
            percentiles(c.map(|c| &c.latency)),
            opt(p.ratio_p50),
            opt(p.ratio_p99),
            z.cpu_of("publisher"),
            z.cpu_of("subscriber") + z.cpu_of("perception"),
            z.cpu_of("daemon"),
            opt(c.map(|c| c.cpu_of("publisher"))),
            opt(c.map(|c| c.cpu_of("subscriber"))),
            p.load.0,
            p.load.1,
        );
    }
    std::fs::write(path, s).with_context(|| format!("write {}", path.display()))
}

/// A line of a plot: its name, colour, dashed or not, and (x, µs) points.
struct Series {
    name: &'static str,
    colour: RGBColor,
    dashed: bool,
    points: Vec<(f64, f64)>,
}

fn series(points: &[&PointResult], x: impl Fn(&PointResult) -> f64) -> Vec<Series> {
    let zero = |name, colour, f: fn(&Phase) -> f64| Series {
        name,
        colour,
        dashed: false,
        points: points.iter().map(|p| (x(p), f(&p.zero_copy))).collect(),
    };
    let copy = |name, colour, f: fn(&Phase) -> f64| Series {
        name,
        colour,
        dashed: true,
        points: points
            .iter()
            .filter_map(|p| p.copying.as_ref().map(|c| (x(p), f(c))))
            .collect(),
    };
    vec![
        zero("zero-copy p50", BLUE, |p| p.latency.p50_us),
        zero("zero-copy p90", GREEN, |p| p.latency.p90_us),
        zero("zero-copy p99", RED, |p| p.latency.p99_us),
        zero("zero-copy p99.9", MAGENTA, |p| p.latency.p999_us),
        copy("socket copy p50", RGBColor(0, 150, 200), |p| {
            p.latency.p50_us
        }),
        copy("socket copy p99", RGBColor(230, 120, 0), |p| {
            p.latency.p99_us
        }),
    ]
}

/// Labels 1, 2 and 5 times a power of ten on the log latency axis, and nothing at the other grid lines.
fn y_label(y: &f64) -> String {
    if *y <= 0.0 {
        return String::new();
    }
    let mantissa = y / 10f64.powf(y.log10().floor());
    if [1.0, 2.0, 5.0, 10.0]
        .iter()
        .any(|m| (mantissa - m).abs() < 0.01)
    {
        format!("{y:.0}")
    } else {
        String::new()
    }
}

/// The x axis of a plot.
struct XAxis<'a> {
    /// Its description.
    label: &'a str,
    /// Logarithmic (frame sizes) or linear (publishers).
    log: bool,
    /// How many labels at most.
    ticks: usize,
    /// A label's text.
    format: &'a dyn Fn(&f64) -> String,
}

/// Draws latency percentiles against `x` into `path`.
fn plot(path: &Path, title: &str, x: &XAxis<'_>, lines: &[Series]) -> anyhow::Result<()> {
    let all: Vec<(f64, f64)> = lines
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .collect();
    let (mut x0, mut x1) = all
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &(x, _)| (a.min(x), b.max(x)));
    if x0 >= x1 {
        x0 *= 0.5;
        x1 = x1 * 2.0 + 1.0;
    }
    // From a power of ten: the log axis labels start at the first power of ten inside the range.
    let y0 = 10f64.powf(
        (all.iter().map(|p| p.1).fold(f64::MAX, f64::min).max(0.1) * 0.9)
            .log10()
            .floor(),
    );
    let y1 = all.iter().map(|p| p.1).fold(0.0, f64::max).max(1.0) * 1.5;
    let root = BitMapBackend::new(path, (960, 600)).into_drawing_area();
    root.fill(&WHITE)
        .map_err(|e| anyhow::anyhow!("draw {}: {e}", path.display()))?;
    let mut builder = ChartBuilder::on(&root);
    builder
        .caption(title, ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(72);
    let draw = |e: &dyn std::fmt::Display| anyhow::anyhow!("draw {}: {e}", path.display());
    macro_rules! finish {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(x.label)
                .y_desc("latency, µs (log)")
                .x_labels(x.ticks)
                .y_labels(60)
                .max_light_lines(2)
                .x_label_formatter(x.format)
                .y_label_formatter(&y_label)
                .draw()
                .map_err(|e| draw(&e))?;
            for s in lines {
                let style = ShapeStyle::from(&s.colour).stroke_width(2);
                if s.dashed {
                    chart
                        .draw_series(DashedLineSeries::new(s.points.iter().copied(), 8, 6, style))
                        .map_err(|e| draw(&e))?
                        .label(s.name)
                        .legend(move |(x, y)| {
                            DashedPathElement::new(vec![(x, y), (x + 20, y)], 6, 3, style)
                        });
                } else {
                    chart
                        .draw_series(LineSeries::new(s.points.iter().copied(), style))
                        .map_err(|e| draw(&e))?
                        .label(s.name)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
                }
                chart
                    .draw_series(
                        s.points
                            .iter()
                            .map(|&p| Circle::new(p, 3, s.colour.filled())),
                    )
                    .map_err(|e| draw(&e))?;
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| draw(&e))?;
        }};
    }
    if x.log {
        finish!(builder
            .build_cartesian_2d((x0 * 0.8..x1 * 1.25).log_scale(), (y0..y1).log_scale())
            .map_err(|e| draw(&e))?);
    } else {
        finish!(builder
            .build_cartesian_2d((x0 - 0.5)..(x1 + 0.5), (y0..y1).log_scale())
            .map_err(|e| draw(&e))?);
    }
    root.present().map_err(|e| draw(&e))?;
    Ok(())
}

/// Draws the plots the points allow (a sweep needs two points); returns the files written.
pub fn plots(points: &[PointResult], out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let by_n: Vec<&PointResult> = points
        .iter()
        .filter(|p| p.sweep == Sweep::Publishers)
        .collect();
    if by_n.len() >= 2 {
        let f = &by_n[0];
        let title = format!(
            "Latency vs publishers ({}×{} RGB, {} fps, {} subscribers)",
            f.width, f.height, f.fps, f.subscribers
        );
        // Whole numbers of publishers only.
        let whole = |x: &f64| {
            if (x - x.round()).abs() < 1e-6 {
                format!("{x:.0}")
            } else {
                String::new()
            }
        };
        let x = XAxis {
            label: "publishers",
            log: false,
            ticks: by_n.len().max(2) * 2,
            format: &whole,
        };
        let path = out.join("stress-publishers.png");
        plot(&path, &title, &x, &series(&by_n, |p| p.publishers as f64))?;
        written.push(path);
    }
    let by_size: Vec<&PointResult> = points.iter().filter(|p| p.sweep == Sweep::Sizes).collect();
    if by_size.len() >= 2 {
        let f = &by_size[0];
        let title = format!(
            "Latency vs frame size ({} publishers, {} fps, {} subscribers)",
            f.publishers, f.fps, f.subscribers
        );
        let x = XAxis {
            label: "frame size (log)",
            log: true,
            ticks: 6,
            format: &|x| size_label(*x as usize),
        };
        let path = out.join("stress-sizes.png");
        plot(&path, &title, &x, &series(&by_size, |p| p.bytes as f64))?;
        written.push(path);
    }
    Ok(written)
}
