//! The copying transport the zero-copy blackboard is compared with: a Unix domain socket stream per
//! publisher–subscriber pair, standing in for a serialising middleware. The publisher draws the same synthetic
//! frame as the `camera` agent into its own buffer, copies it into a message (header + pixels) and writes the
//! message to every subscriber's socket; each subscriber reads it into a buffer of its own.
//!
//! The timestamp is taken where the blackboard's writer takes it (before the pixels are drawn), so both
//! transports' latencies include the same drawing.

use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use camera::{FrameSource, SyntheticSource};
use hdrhistogram::Histogram;
use shared::clock;

use crate::histograms::{histogram, Report};

/// Bytes of a message header: frame counter, publish time, pixel bytes, publisher index (little-endian u64s).
const HEADER: usize = 32;

/// How long past the window's end publishers keep sending and subscribers keep reading.
const TAIL: Duration = Duration::from_millis(300);

/// `stress copy-publish` options.
#[derive(clap::Args, Debug)]
pub struct PublishArgs {
    /// Socket to listen on.
    #[arg(long)]
    pub socket: PathBuf,
    /// Frame size, WxH.
    #[arg(long)]
    pub size: camera::FrameSize,
    /// Frames per second.
    #[arg(long)]
    pub fps: f64,
    /// Subscribers to wait for before sending.
    #[arg(long)]
    pub subscribers: usize,
    /// This publisher's number, carried in each message.
    #[arg(long, default_value_t = 0)]
    pub index: u64,
    /// End of the measured window, monotonic ns; the publisher stops shortly after.
    #[arg(long)]
    pub end_ns: u64,
}

/// `stress copy-subscribe` options.
#[derive(clap::Args, Debug)]
pub struct SubscribeArgs {
    /// Publisher sockets to connect to, comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    pub sockets: Vec<PathBuf>,
    /// Start of the measured window, monotonic ns.
    #[arg(long)]
    pub start_ns: u64,
    /// End of the window, monotonic ns.
    #[arg(long)]
    pub end_ns: u64,
}

/// Serves frames to `subscribers` connections at `fps` until the window ends.
pub fn publish(a: &PublishArgs) -> anyhow::Result<()> {
    if !(a.fps.is_finite() && a.fps > 0.0) {
        bail!("--fps must be above 0 (got {})", a.fps);
    }
    let _ = std::fs::remove_file(&a.socket);
    let listener = UnixListener::bind(&a.socket)
        .with_context(|| format!("listen on {}", a.socket.display()))?;
    println!("{}", serde_json::json!({"ready": true}));
    let mut outs: Vec<SyncSender<Arc<Vec<u8>>>> = Vec::new();
    for _ in 0..a.subscribers {
        let (stream, _) = listener.accept().context("accept a subscriber")?;
        // One slot: a subscriber that has not taken the previous frame misses this one, as a reader of the
        // blackboard that is still busy misses the frames it skips.
        let (tx, rx) = sync_channel::<Arc<Vec<u8>>>(1);
        std::thread::spawn(move || {
            let mut stream = stream;
            for msg in rx {
                if stream.write_all(&msg).is_err() {
                    break;
                }
            }
        });
        outs.push(tx);
    }
    let _ = std::fs::remove_file(&a.socket);
    let mut source = SyntheticSource::new(a.size);
    let bytes = a.size.bytes();
    let mut frame = vec![0u8; bytes];
    let period = Duration::from_secs_f64(1.0 / a.fps);
    let stop_ns = a.end_ns + TAIL.as_nanos() as u64;
    let mut next = Instant::now();
    let mut seq = 0u64;
    while clock::now_ns() < stop_ns {
        seq += 1;
        let written_ns = clock::now_ns();
        source.prepare(seq)?;
        source.fill(&mut frame);
        // The serialisation: a fresh message holding a copy of the frame.
        let mut msg = Vec::with_capacity(HEADER + bytes);
        for v in [seq, written_ns, bytes as u64, a.index] {
            msg.extend_from_slice(&v.to_le_bytes());
        }
        msg.extend_from_slice(&frame);
        let msg = Arc::new(msg);
        // A subscriber whose window is over hangs up; the others go on.
        outs.retain(|tx| {
            !matches!(
                tx.try_send(Arc::clone(&msg)),
                Err(TrySendError::Disconnected(_))
            )
        });
        if outs.is_empty() {
            break;
        }
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            // Late: skip ahead rather than burst to catch up, as the camera does.
            next = now;
        }
    }
    Ok(())
}

/// Reads every publisher's frames until the window ends; prints `{"ready":true}` once connected to all and one
/// [`Report`] line at the end.
pub fn subscribe(a: &SubscribeArgs) -> anyhow::Result<()> {
    let mut streams = Vec::new();
    for path in &a.sockets {
        streams.push(connect(path)?);
    }
    println!("{}", serde_json::json!({"ready": true}));
    let window = (a.start_ns, a.end_ns);
    let threads: Vec<_> = streams
        .into_iter()
        .enumerate()
        .map(|(i, s)| std::thread::spawn(move || read_stream(s, i, window)))
        .collect();
    let mut report = Report::default();
    let mut hist = histogram()?;
    for t in threads {
        let (r, h) = t
            .join()
            .map_err(|_| anyhow::anyhow!("a reader thread panicked"))??;
        report.frames += r.frames;
        report.publishers.extend(r.publishers);
        hist.add(&h).context("merge latency histograms")?;
    }
    println!("{}", serde_json::to_string(&report.finish(&hist))?);
    Ok(())
}

fn connect(path: &PathBuf) -> anyhow::Result<UnixStream> {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        match UnixStream::connect(path) {
            Ok(s) => return Ok(s),
            Err(e) if Instant::now() >= deadline => {
                return Err(e).with_context(|| format!("connect to {}", path.display()))
            }
            Err(_) => std::thread::sleep(Duration::from_millis(10)),
        }
    }
}

fn read_stream(
    mut s: UnixStream,
    index: usize,
    (start_ns, end_ns): (u64, u64),
) -> anyhow::Result<(Report, Histogram<u64>)> {
    let mut report = Report::default();
    let mut hist = histogram()?;
    let stream = format!("copy-{index}");
    let mut head = [0u8; HEADER];
    let mut buf = Vec::new();
    loop {
        match s.read_exact(&mut head) {
            Ok(()) => {}
            Err(e) if e.kind() == ErrorKind::UnexpectedEof => break,
            Err(e) => return Err(e).context("read a message header"),
        }
        let field = |i: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&head[i * 8..i * 8 + 8]);
            u64::from_le_bytes(b)
        };
        let (seq, written_ns, len) = (field(0), field(1), field(2));
        let len = usize::try_from(len).context("message length")?;
        if len > crate::plan::MAX_FRAME_BYTES {
            bail!("a message of {len} bytes: the stream is corrupt");
        }
        buf.resize(len, 0);
        s.read_exact(&mut buf).context("read a frame")?;
        let now = clock::now_ns();
        if written_ns >= end_ns {
            break;
        }
        if written_ns >= start_ns {
            report.record(&mut hist, &stream, seq, now.saturating_sub(written_ns));
        }
    }
    Ok((report, hist))
}
