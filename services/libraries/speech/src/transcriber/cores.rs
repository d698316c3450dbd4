//! How many CPU cores other processes leave free, so Whisper takes only those.
//!
//! whisper.cpp's worker threads wait for each other at every step of the model by spinning: when another
//! process takes the core of one of them, the others spin until it is back. On an idle 2-core machine two
//! threads halve the time of a command (≈ 220 ms against ≈ 400 ms on an AVX2-only EPYC); beside an evaluation
//! keeping both cores busy they took 0.33–5.5 s, four commands of ten over 1.5 s. So the transcriber asks, before each transcription,
//! how busy the machine's cores were over the last second without it, and uses a thread per core left free.
//!
//! A background thread reads Linux's `/proc/stat` (all processes' CPU time) and `/proc/self/stat` (ours)
//! twice a second. Time spent at a positive niceness does not count as busy: such a process (perception, at
//! nice 10) gives way to ours at once. Where `/proc` cannot be read, no core is taken to be free beyond the
//! first (one thread: the safe choice).

use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::thread;
use std::time::Duration;

/// How often the load is sampled; a transcription sees the load of the last one or two periods.
const PERIOD: Duration = Duration::from_millis(500);
/// Other processes' share of a core below which that core still counts as free (the agents' own light work:
/// the daemon, the listener's voice detector, the camera).
const FREE_BELOW: f64 = 0.25;

/// The number of cores free for our threads, kept up to date by a sampling thread.
#[derive(Debug, Clone)]
pub struct FreeCores {
    free: Arc<AtomicU32>,
}

impl FreeCores {
    /// Starts sampling. `cores` is how many cores this process may use (its affinity mask).
    pub fn start(cores: u32) -> Self {
        let free = Arc::new(AtomicU32::new(1));
        let shared = Arc::clone(&free);
        let spawned = thread::Builder::new()
            .name("free-cores".to_owned())
            .spawn(move || {
                let mut last = Sample::read();
                if last.is_none() {
                    tracing::warn!(
                        "cannot read /proc/stat: Whisper runs on one thread whatever the machine's load"
                    );
                    return;
                }
                // The sampler holds a clone; when every other holder is gone, it stops.
                while Arc::strong_count(&shared) > 1 {
                    thread::sleep(PERIOD);
                    let now = Sample::read();
                    if let (Some(a), Some(b)) = (last, now) {
                        shared.store(free_cores(cores, a.others_busy(&b)), Ordering::Relaxed);
                    }
                    last = now;
                }
            });
        if let Err(e) = spawned {
            tracing::warn!("cannot start the CPU load sampler ({e}): Whisper runs on one thread");
        }
        Self { free }
    }

    /// Cores free now (at least 1).
    pub fn now(&self) -> u32 {
        self.free.load(Ordering::Relaxed).max(1)
    }
}

/// Cores left for us out of `cores` when other processes keep `others` cores busy (at least 1).
fn free_cores(cores: u32, others: f64) -> u32 {
    let taken = (others - FREE_BELOW).ceil().max(0.0) as u32;
    cores.saturating_sub(taken).max(1)
}

/// CPU time counters at one moment, in clock ticks.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Sample {
    /// Every process's time not at a positive niceness and not idle, over all cores.
    busy: u64,
    /// Every core's time, idle included.
    total: u64,
    /// Cores counted in `total`.
    cores: u32,
    /// This process's own time (all its threads).
    own: u64,
}

impl Sample {
    fn read() -> Option<Self> {
        let stat = std::fs::read_to_string("/proc/stat").ok()?;
        let own = std::fs::read_to_string("/proc/self/stat").ok()?;
        Self::parse(&stat, &own)
    }

    fn parse(stat: &str, own: &str) -> Option<Self> {
        let line = stat.lines().find(|l| l.starts_with("cpu "))?;
        let v: Vec<u64> = line
            .split_whitespace()
            .skip(1)
            .map(|f| f.parse().ok())
            .collect::<Option<_>>()?;
        // user nice system idle iowait irq softirq steal [guest guest_nice]: guest time is already in user.
        let field = |i: usize| v.get(i).copied().unwrap_or(0);
        let busy = field(0) + field(2) + field(5) + field(6) + field(7);
        let total = busy + field(1) + field(3) + field(4);
        let cores = stat
            .lines()
            .filter(|l| l.starts_with("cpu") && l.as_bytes().get(3).is_some_and(u8::is_ascii_digit))
            .count() as u32;
        // /proc/self/stat: "pid (comm) state ..." where comm may hold spaces; utime and stime are the 14th and
        // 15th fields, the 12th and 13th after the closing parenthesis.
        let after = own.rsplit_once(')')?.1;
        let f: Vec<&str> = after.split_whitespace().collect();
        let own = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
        Some(Self {
            busy,
            total,
            cores: cores.max(1),
            own,
        })
    }

    /// Cores other processes kept busy on average from `self` to `later`.
    fn others_busy(&self, later: &Sample) -> f64 {
        let total = later.total.saturating_sub(self.total);
        if total == 0 {
            return 0.0;
        }
        let busy = later.busy.saturating_sub(self.busy);
        let own = later.own.saturating_sub(self.own);
        busy.saturating_sub(own) as f64 / total as f64 * f64::from(later.cores)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OWN: &str =
        "4242 (tran scriber) S 1 4242 4242 0 -1 4194560 100 0 0 0 250 50 0 0 20 0 3 0 1 0 0";

    fn stat(user: u64, nice: u64, idle: u64) -> String {
        format!(
            "cpu  {user} {nice} 0 {idle} 0 0 0 0 0 0\ncpu0 0 0 0 0 0 0 0 0 0 0\ncpu1 0 0 0 0 0 0 0 0 0 0\nintr 1\n"
        )
    }

    #[test]
    fn parses_the_counters_and_our_own_time() {
        let s = Sample::parse(&stat(1000, 500, 3000), OWN).unwrap();
        assert_eq!(
            s,
            Sample {
                busy: 1000,
                total: 4500,
                cores: 2,
                own: 300
            }
        );
        assert_eq!(Sample::parse("nonsense", OWN), None);
        assert_eq!(Sample::parse(&stat(1, 1, 1), "4242 (x) S"), None);
    }

    #[test]
    fn others_exclude_our_time_and_niced_time() {
        let a = Sample::parse(&stat(1000, 0, 1000), OWN).unwrap();
        // One second on two cores (200 ticks): 100 ticks busy, all of them ours; 100 niced (perception).
        let own_later = OWN.replace(" 250 50 ", " 350 50 ");
        let b = Sample::parse(&stat(1100, 100, 1000), &own_later).unwrap();
        assert_eq!(a.others_busy(&b), 0.0);
        // A build keeping both cores busy, ourselves idle.
        let c = Sample::parse(&stat(1200, 0, 1000), OWN).unwrap();
        assert!((a.others_busy(&c) - 2.0).abs() < 1e-9);
    }

    #[test]
    fn a_core_counts_as_free_under_light_load() {
        assert_eq!(free_cores(2, 0.0), 2);
        assert_eq!(free_cores(2, 0.2), 2);
        assert_eq!(free_cores(2, 0.4), 1);
        assert_eq!(free_cores(2, 1.9), 1);
        assert_eq!(free_cores(4, 1.1), 3);
        assert_eq!(free_cores(4, 1.3), 2);
        assert_eq!(free_cores(1, 0.0), 1);
    }
}
