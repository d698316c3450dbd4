//! What one stress run measures, parsed from the command line and checked against the limits of the machine and
//! of the domain's iceoryx2 configuration before any process starts.

use anyhow::{bail, Context};
use camera::FrameSize;

/// Most publishers on one payload channel, as the domain configures it (`blackboard::ipc::config`:
/// `max_publishers = 16`). In priorities mode all publishers share one channel, so this is a hard limit; in keys
/// mode the same cap keeps the run within the domain's node and listener maxima.
pub const MAX_PUBLISHERS: usize = 16;

/// Most subscribers on one payload channel (`max_subscribers = 16` in the domain configuration).
pub const MAX_SUBSCRIBERS: usize = 16;

/// Largest payload of an undeclared key (`shared::keys::MAX_PAYLOAD_BYTES`): the stress keys are undeclared.
pub const MAX_FRAME_BYTES: usize = shared::keys::MAX_PAYLOAD_BYTES;

/// Highest frame rate accepted; beyond it the pacing of a sleeping publisher is meaningless.
pub const MAX_FPS: f64 = 1000.0;

/// Samples of one frame size iceoryx2 may hold at once per publisher: each subscriber's queue (4) and borrows
/// (4), the history (1) and the publisher's own loans. An upper bound used to check memory before starting.
pub fn samples_per_publisher(subscribers: usize) -> usize {
    subscribers * 8 + 4
}

/// Parses a frame size: `WxH` (pixels, as the camera takes it) or a byte count `N`, `NK`, `NM` (KiB, MiB), which
/// becomes the smallest 4:3-ish RGB frame holding at least that many bytes.
pub fn parse_size(s: &str) -> anyhow::Result<FrameSize> {
    let t = s.trim();
    if t.contains(['x', 'X', '×']) {
        return t.parse().map_err(anyhow::Error::msg);
    }
    let (num, mult) = match t.chars().last() {
        Some('K' | 'k') => (&t[..t.len() - 1], 1024usize),
        Some('M' | 'm') => (&t[..t.len() - 1], 1024 * 1024),
        _ => (t, 1),
    };
    let n: usize = num.trim().parse().with_context(|| {
        format!("frame size {s:?}: use WxH (e.g. 640x480) or bytes (e.g. 1K, 900K, 8M)")
    })?;
    let bytes = n.saturating_mul(mult);
    if bytes == 0 {
        bail!("frame size {s:?} is 0 bytes: a frame needs at least 1 byte");
    }
    Ok(size_for_bytes(bytes))
}

/// The smallest frame of about 4:3 aspect holding at least `bytes` bytes of RGB.
pub fn size_for_bytes(bytes: usize) -> FrameSize {
    let pixels = bytes.div_ceil(3).max(1);
    let height = ((pixels as f64 * 3.0 / 4.0).sqrt().floor() as usize).max(1);
    let width = pixels.div_ceil(height);
    FrameSize {
        width: width.min(u32::MAX as usize) as u32,
        height: height.min(u32::MAX as usize) as u32,
    }
}

/// How the publishers share the blackboard.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Each publisher writes its own key.
    Keys,
    /// All publishers write one key, each at its own priority (publisher i at priority i + 1): the highest holds it.
    Priorities,
}

/// What receives the frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SubscriberKind {
    /// A plain reader: wakes on the trigger and takes the frame.
    Reader,
    /// The real perception agent; latency is frame capture → features written.
    Perception,
}

/// One measured configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point {
    /// Publishers.
    pub publishers: usize,
    /// Subscribers.
    pub subscribers: usize,
    /// Frames per second of each publisher.
    pub fps: f64,
    /// Frame size.
    pub size: FrameSize,
    /// Measured seconds.
    pub duration: f64,
    /// Sharing mode.
    pub mode: Mode,
    /// Subscriber kind.
    pub subscriber: SubscriberKind,
}

/// Room the machine has, read from the system.
#[derive(Clone, Copy, Debug)]
pub struct Room {
    /// `MemAvailable` of /proc/meminfo, bytes.
    pub mem_available: u64,
    /// Free bytes of /dev/shm.
    pub shm_free: u64,
}

impl Room {
    /// Reads the memory available and the free space of /dev/shm.
    pub fn read() -> anyhow::Result<Self> {
        let meminfo = std::fs::read_to_string("/proc/meminfo").context("read /proc/meminfo")?;
        let mem_available = meminfo
            .lines()
            .find_map(|l| l.strip_prefix("MemAvailable:"))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|kb| kb.parse::<u64>().ok())
            .map(|kb| kb * 1024)
            .context("no MemAvailable in /proc/meminfo")?;
        let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
        let path = c"/dev/shm";
        // SAFETY: a valid NUL-terminated path and a writable statvfs.
        if unsafe { libc::statvfs(path.as_ptr(), &mut st) } != 0 {
            bail!(
                "cannot read the free space of /dev/shm: {}",
                std::io::Error::last_os_error()
            );
        }
        let shm_free = st.f_bavail as u64 * st.f_frsize as u64;
        Ok(Self {
            mem_available,
            shm_free,
        })
    }
}

/// Shared memory one point may use at most: every publisher's samples, rounded up to a power of two as
/// iceoryx2's allocation strategy does, plus the copying transport's buffers.
pub fn shm_needed(p: &Point) -> u64 {
    let sample = (p.size.bytes() as u64).next_power_of_two();
    let zero_copy = p.publishers as u64 * sample * samples_per_publisher(p.subscribers) as u64;
    // The copying run: a buffer and a queued message per connection at the publishers, one buffer per
    // connection at the subscribers.
    let copying = p.publishers as u64 * p.size.bytes() as u64 * (2 + 3 * p.subscribers as u64);
    zero_copy.max(copying)
}

/// Checks a point against the domain's maxima and the machine's memory; the error says what to change.
pub fn check(p: &Point, room: &Room) -> anyhow::Result<()> {
    if !(p.fps.is_finite() && p.fps > 0.0) {
        bail!("--fps must be above 0 (got {})", p.fps);
    }
    if p.fps > MAX_FPS {
        bail!(
            "--fps {} is above the highest rate this test paces, {MAX_FPS}",
            p.fps
        );
    }
    if !(p.duration.is_finite() && p.duration > 0.0) {
        bail!("--duration must be above 0 seconds (got {})", p.duration);
    }
    for (n, what, max) in [
        (p.publishers, "publishers", MAX_PUBLISHERS),
        (p.subscribers, "subscribers", MAX_SUBSCRIBERS),
    ] {
        if n == 0 {
            bail!("--{what} must be at least 1");
        }
        if n > max {
            bail!(
                "{n} {what} is beyond the domain's maximum of {max} {what} per payload channel \
                 (blackboard/src/ipc.rs, max_{what}); use at most {max}"
            );
        }
    }
    let bytes = p.size.bytes();
    if bytes == 0 {
        bail!("frame size {} is 0 bytes", p.size);
    }
    if bytes > MAX_FRAME_BYTES {
        bail!(
            "frame size {} is {} bytes, beyond the blackboard's payload limit of {} bytes ({} MiB) for a key",
            p.size,
            bytes,
            MAX_FRAME_BYTES,
            MAX_FRAME_BYTES >> 20
        );
    }
    let need = shm_needed(p);
    let needs = || {
        format!(
            "{} publishers of {} frames ({bytes} bytes) with {} subscribers may need {} MiB",
            p.publishers,
            p.size,
            p.subscribers,
            need >> 20
        )
    };
    let fewer = "use smaller frames or fewer publishers or subscribers";
    if need > room.shm_free {
        bail!(
            "{} of shared memory, but /dev/shm has {} MiB free: {fewer}",
            needs(),
            room.shm_free >> 20
        );
    }
    if need > room.mem_available / 2 {
        bail!(
            "{} of memory, more than half of the {} MiB available: {fewer}",
            needs(),
            room.mem_available >> 20
        );
    }
    Ok(())
}

/// Parses a comma-separated list with `item`.
pub fn list<T>(s: &str, item: impl Fn(&str) -> anyhow::Result<T>) -> anyhow::Result<Vec<T>> {
    let items: Vec<T> = s
        .split(',')
        .filter(|x| !x.trim().is_empty())
        .map(|x| item(x.trim()))
        .collect::<anyhow::Result<_>>()?;
    if items.is_empty() {
        bail!("empty list {s:?}");
    }
    Ok(items)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point() -> Point {
        Point {
            publishers: 2,
            subscribers: 2,
            fps: 30.0,
            size: FrameSize {
                width: 640,
                height: 480,
            },
            duration: 2.0,
            mode: Mode::Keys,
            subscriber: SubscriberKind::Reader,
        }
    }

    const ROOM: Room = Room {
        mem_available: 8 << 30,
        shm_free: 8 << 30,
    };

    #[test]
    fn parses_sizes() {
        assert_eq!(parse_size("640x480").unwrap().bytes(), 921_600);
        assert_eq!(parse_size("900K").unwrap().bytes(), 921_600);
        for (s, want) in [
            ("1K", 1024),
            ("64K", 64 << 10),
            ("8M", 8 << 20),
            ("1", 1),
            ("1000", 1000),
        ] {
            let f = parse_size(s).unwrap();
            // At least the bytes asked for, and less than one row more.
            let slack = 3 * (f.height as usize + 1);
            assert!(
                (want..want + slack).contains(&f.bytes()),
                "{s}: {f} is {} bytes",
                f.bytes()
            );
        }
        let eight = parse_size("8M").unwrap().bytes();
        assert!((8 << 20..(8 << 20) + 8192).contains(&eight), "{eight}");
        for bad in ["0", "0x480", "640x0", "", "abc", "12Q"] {
            assert!(parse_size(bad).is_err(), "{bad:?} should be refused");
        }
    }

    #[test]
    fn refuses_what_the_domain_or_machine_cannot_hold() {
        assert!(check(&point(), &ROOM).is_ok());
        let bad = [
            Point {
                fps: 0.0,
                ..point()
            },
            Point {
                publishers: 17,
                ..point()
            },
            Point {
                subscribers: 17,
                ..point()
            },
            Point {
                publishers: 0,
                ..point()
            },
            Point {
                size: size_for_bytes(65 << 20),
                ..point()
            },
            Point {
                size: size_for_bytes(32 << 20),
                publishers: 16,
                ..point()
            },
        ];
        for p in bad {
            assert!(check(&p, &ROOM).is_err(), "{p:?} should be refused");
        }
    }
}
