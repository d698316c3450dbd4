//! `camera`: the camera agent. Writes frames from a V4L2 device, a folder of images or a synthetic pattern to
//! the blackboard (`camera`, zero-copy, validity 0.1 s), paced in real time. Exits 0 on SIGINT/SIGTERM.

use std::process::ExitCode;
use std::time::Duration;

use blackboard::{agent, AgentArgs};
use camera::{FrameSize, RunOptions, SourceSpec};
use clap::Parser;
use shared::keys;

/// The camera agent: frames in real time to the blackboard's `camera` key.
#[derive(Parser, Debug)]
#[command(name = "camera", version)]
struct Args {
    /// Where frames come from: `v4l:INDEX` (a V4L2 camera, /dev/videoINDEX), `folder:PATH` (images in
    /// name order), `video:FILE` (any video ffmpeg reads, resampled to --fps) or `synthetic` (a moving
    /// pattern with the frame number and time drawn in).
    #[arg(long)]
    source: SourceSpec,
    /// Frames per second, at most (late frames skip ahead rather than drift).
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Frame size WIDTHxHEIGHT; images and camera frames are centre-cropped to its aspect and resized.
    #[arg(long, default_value = "640x480")]
    size: FrameSize,
    /// Key written.
    #[arg(long, default_value = keys::CAMERA)]
    key: String,
    /// Write priority.
    #[arg(long, default_value_t = 1.0)]
    priority: f64,
    /// Seconds each frame stays valid.
    #[arg(long, default_value_t = const { keys::declared_validity(keys::CAMERA) })]
    validity: f64,
    /// Start again after the last image of a folder or the end of a video (the default).
    #[arg(long = "loop", conflicts_with = "once")]
    looped: bool,
    /// Play a folder's images or a video once (a device or the pattern: one frame), then exit.
    #[arg(long)]
    once: bool,
    /// With a folder: show each image for SECONDS (frames still come at --fps, repeating it), counted from the
    /// first frame, so image k is on from k·SECONDS to (k+1)·SECONDS. Default: the next image every frame.
    #[arg(long, value_name = "SECONDS", value_parser = parse_hold)]
    hold: Option<f64>,
    /// Stop after this many frames.
    #[arg(long, value_name = "N")]
    frames: Option<u64>,
    /// Seconds between frame-rate log lines.
    #[arg(long, default_value_t = 5.0)]
    report_every: f64,
    #[command(flatten)]
    common: AgentArgs,
}

fn parse_hold(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && (0.001..=86_400.0).contains(&v) => Ok(v),
        _ => Err(format!(
            "{s:?} is not a number of seconds in [0.001, 86400]"
        )),
    }
}

fn main() -> ExitCode {
    agent::exit("camera", run(&Args::parse()))
}

fn run(args: &Args) -> anyhow::Result<()> {
    let program = agent::start("camera", &args.common)?;
    // The source first: a missing device or an empty folder is reported without waiting for the daemon.
    let hold = args.hold.map(Duration::from_secs_f64);
    let mut source = camera::open(&args.source, args.size, args.fps, args.once, hold)?;
    let max_frames = match (&args.source, args.once) {
        (SourceSpec::Folder(_) | SourceSpec::Video(_), _) | (_, false) => args.frames,
        (_, true) => Some(1),
    };
    let Some(space) = program.connect()? else {
        return Ok(());
    };
    let options = RunOptions {
        key: args.key.clone(),
        fps: args.fps,
        validity: args.validity,
        priority: args.priority,
        max_frames,
        report_every: Duration::from_secs_f64(args.report_every.max(0.1)),
    };
    let report = camera::run(&space, source.as_mut(), &options)?;
    tracing::info!(
        "stopped: {} frames written, {} refused, {} unanswered, {} slots skipped, {} source errors",
        report.written,
        report.refused,
        report.unanswered,
        report.skipped_slots,
        report.source_errors
    );
    Ok(())
}
