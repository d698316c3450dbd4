//! The camera loop: one frame per time slot of `1/fps`, prepared by the source, written zero-copy into a loaned
//! shared-memory sample and offered to the blackboard. A frame that takes longer than its slot makes the loop
//! skip the slots it missed instead of running late forever.

use std::time::{Duration, Instant};

use blackboard::{Space, WriteOptions};
use shared::payload::{Frame, FrameHeader};

use crate::{FrameSource, SourceError};

/// How the loop writes.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Key written (`camera`, or e.g. `camera/3` in the stress test).
    pub key: String,
    /// Frames per second, at most.
    pub fps: f64,
    /// Seconds each frame stays valid.
    pub validity: f64,
    /// Write priority.
    pub priority: f64,
    /// Stop after this many frames (`None`: until the source ends or a termination signal).
    pub max_frames: Option<u64>,
    /// How often the frame rate is logged.
    pub report_every: Duration,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            key: shared::keys::CAMERA.to_owned(),
            fps: 30.0,
            validity: const { shared::keys::declared_validity(shared::keys::CAMERA) },
            priority: 1.0,
            max_frames: None,
            report_every: Duration::from_secs(5),
        }
    }
}

/// What a run did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunReport {
    /// Frames the daemon accepted.
    pub written: u64,
    /// Frames refused (a writer of higher priority held the key).
    pub refused: u64,
    /// Frames lost because the daemon did not answer (restarting).
    pub unanswered: u64,
    /// Time slots skipped because a frame came late.
    pub skipped_slots: u64,
    /// Frames the source failed to give (and were retried).
    pub source_errors: u64,
}

/// Why the loop stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Options that cannot work (checked before the first frame).
    #[error("{0}")]
    Options(String),
    /// The source failed for good.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// The blackboard failed in a way that retrying does not fix.
    #[error(transparent)]
    Blackboard(#[from] blackboard::Error),
}

/// Consecutive failed grabs after which a device is given up.
const MAX_GRAB_FAILURES: u32 = 30;

/// Runs the camera loop on `space` until the source ends, `max_frames` are written or SIGINT/SIGTERM arrives.
pub fn run(
    space: &Space,
    source: &mut dyn FrameSource,
    options: &RunOptions,
) -> Result<RunReport, RunError> {
    if !(options.fps.is_finite() && options.fps > 0.0 && options.fps <= 10_000.0) {
        return Err(RunError::Options(format!(
            "--fps {} must be a number in (0, 10000]",
            options.fps
        )));
    }
    let size = source.size();
    let len = size.bytes();
    let write_options = WriteOptions {
        validity: Some(options.validity),
        priority: options.priority,
    };
    let mut writer = space.payload_writer::<Frame>(&options.key)?;
    tracing::info!(
        "writing {} to `{}` at up to {} fps ({} bytes a frame, validity {} s)",
        source.describe(),
        options.key,
        options.fps,
        len,
        options.validity
    );
    let period = 1.0 / options.fps;
    let start = Instant::now();
    let mut report = RunReport::default();
    let mut window = (Instant::now(), 0u64);
    let mut last_unanswered_warning: Option<Instant> = None;
    let mut grab_failures = 0u32;
    let mut slot = 0u64;
    let mut frame_seq = 0u64;
    loop {
        if options.max_frames.is_some_and(|m| frame_seq >= m) {
            break;
        }
        let due = start + Duration::from_secs_f64(slot as f64 * period);
        let wait = due.saturating_duration_since(Instant::now());
        if space.sleep(wait).is_err() {
            break;
        }
        slot += 1;
        let captured_ns = match source.prepare(frame_seq + 1) {
            Ok(t) => {
                grab_failures = 0;
                t
            }
            Err(SourceError::Exhausted) => break,
            Err(e @ SourceError::Grab { .. }) => {
                report.source_errors += 1;
                grab_failures += 1;
                if grab_failures >= MAX_GRAB_FAILURES {
                    return Err(e.into());
                }
                tracing::warn!("{e}; retrying");
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        frame_seq += 1;
        let seq = frame_seq;
        let outcome = writer.write_with(len, write_options, |header, pixels| {
            *header = FrameHeader::rgb(size.width, size.height, seq, captured_ns);
            source.fill(pixels);
        });
        match outcome {
            Ok(o) if o.accepted() => {
                report.written += 1;
                window.1 += 1;
            }
            Ok(_) => report.refused += 1,
            Err(blackboard::Error::Interrupted) => break,
            Err(e @ blackboard::Error::DaemonUnavailable { .. }) => {
                report.unanswered += 1;
                if last_unanswered_warning.is_none_or(|t| t.elapsed() >= options.report_every) {
                    tracing::warn!("{e}; still sending frames");
                    last_unanswered_warning = Some(Instant::now());
                }
            }
            Err(e) => return Err(e.into()),
        }
        let late = start.elapsed().as_secs_f64() - slot as f64 * period;
        if late > 0.0 {
            let skip = (late / period) as u64 + 1;
            slot += skip;
            report.skipped_slots += skip;
        }
        let since = window.0.elapsed();
        if since >= options.report_every {
            tracing::info!(
                "{} frames in {:.1} s ({:.1}/s); total {} written, {} refused, {} unanswered, {} slots skipped",
                window.1,
                since.as_secs_f64(),
                window.1 as f64 / since.as_secs_f64(),
                report.written,
                report.refused,
                report.unanswered,
                report.skipped_slots
            );
            window = (Instant::now(), 0);
        }
    }
    Ok(report)
}
