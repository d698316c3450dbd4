//! The zero-copy subscriber process: wakes on each key's trigger, takes the newest frame from shared memory and
//! records how long after the publisher stamped it (`tag.written_ns`) the frame was in hand.

use std::time::Duration;

use anyhow::Context;
use blackboard::{Flow, PayloadReader, Space, Waiter, Wake};
use shared::{clock, FeatureHeader, Features, Frame};

use crate::histograms::{histogram, Report};

/// `stress subscribe` options.
#[derive(clap::Args, Debug)]
pub struct SubscribeArgs {
    /// Keys to read, comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    pub keys: Vec<String>,
    /// Payload kind on those keys: frames (from cameras) or features (from perception).
    #[arg(long, value_enum, default_value = "frame")]
    pub kind: Kind,
    /// Start of the measured window, monotonic ns: frames stamped earlier are warm-up.
    #[arg(long)]
    pub start_ns: u64,
    /// End of the window, monotonic ns; the process reports and exits shortly after.
    #[arg(long)]
    pub end_ns: u64,
}

/// What a subscriber reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Kind {
    /// `shared::Frame`: latency from the frame's `tag.written_ns`.
    Frame,
    /// `shared::Features`: latency from the source frame's `frame_captured_ns` (frame → features).
    Features,
    /// `shared::Frame`: latency from the frame's `captured_ns`, which a bridge carries to another domain (its
    /// `tag` is the last publisher's, the bridge's).
    Captured,
}

/// How long past the window's end a subscriber keeps listening for frames stamped inside it.
const TAIL: Duration = Duration::from_millis(300);

/// Runs the subscriber; prints `{"ready":true}` once listening and one [`Report`] line at the end.
pub fn run(space: &Space, a: &SubscribeArgs) -> anyhow::Result<()> {
    match a.kind {
        Kind::Frame => listen::<Frame>(space, a, "frame", |v, key| {
            let h = v.header();
            (stamp_key(key, h.tag.origin), h.frame_seq, h.tag.written_ns)
        }),
        Kind::Captured => listen::<Frame>(space, a, "frame", |v, key| {
            let h = v.header();
            (stamp_key(key, h.tag.origin), h.frame_seq, h.captured_ns)
        }),
        Kind::Features => listen::<Features>(space, a, "feature", |v, key| {
            let h: &FeatureHeader = v.header();
            (
                stamp_key(key, h.tag.origin),
                h.frame_seq,
                h.frame_captured_ns,
            )
        }),
    }
}

/// Names the stream a sample belongs to: its key and writer, so the publishers sharing one key in priorities
/// mode are counted apart.
fn stamp_key(key: &str, origin: u64) -> String {
    format!("{key}/{origin:016x}")
}

/// Reads the `what` payloads of every key, stamping each sample (its stream, sequence number and the time the
/// latency counts from) with `stamp`.
fn listen<P: shared::payload::PayloadType>(
    space: &Space,
    a: &SubscribeArgs,
    what: &str,
    stamp: impl Fn(&blackboard::PayloadView<'_, P>, &str) -> (String, u64, u64),
) -> anyhow::Result<()> {
    let mut readers = a
        .keys
        .iter()
        .map(|k| space.payload_reader::<P>(k))
        .collect::<Result<Vec<PayloadReader<'_, P>>, _>>()
        .with_context(|| format!("open the {what} readers"))?;
    let mut waiter = Waiter::new();
    for r in &readers {
        waiter.add_trigger(r.trigger()?);
    }
    let tick = waiter.add_timer(Duration::from_millis(50));
    let mut hist = histogram()?;
    let mut report = Report::default();
    let mut last_tag = vec![(0u64, 0u64); readers.len()];
    let stop_ns = a.end_ns + TAIL.as_nanos() as u64;
    let mut failure = None;
    println!("{}", serde_json::json!({"ready": true}));
    waiter.run(|wake| match wake {
        Wake::Trigger(i, _) => {
            let key = readers[i].key().to_owned();
            match readers[i].latest() {
                Ok(Some(v)) => {
                    let now = clock::now_ns();
                    let t = P::tag(v.header());
                    if (t.origin, t.seq) != last_tag[i] {
                        last_tag[i] = (t.origin, t.seq);
                        let (stream, seq, stamped) = stamp(&v, &key);
                        if (a.start_ns..a.end_ns).contains(&stamped) {
                            report.record(&mut hist, &stream, seq, now.saturating_sub(stamped));
                        }
                    }
                }
                Ok(None) => report.empty_wakes += 1,
                Err(e) => {
                    failure = Some(e);
                    return Flow::Stop;
                }
            }
            Flow::Continue
        }
        Wake::Timer(t) if t == tick && clock::now_ns() >= stop_ns => Flow::Stop,
        Wake::Timer(_) => Flow::Continue,
    })?;
    if let Some(e) = failure {
        return Err(e).context("read a sample");
    }
    println!("{}", serde_json::to_string(&report.finish(&hist))?);
    Ok(())
}
