//! Counts of what the bridge carried per key and direction, and its complaints: a problem is logged when it
//! first happens and then at most every few seconds with how often it recurred, so a peer that floods the link
//! with bad messages cannot flood the log.

use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Shortest time between two log lines of one complaint.
const QUIET: Duration = Duration::from_secs(5);

#[derive(Default)]
struct Counts {
    done: u64,
    bytes: u64,
    stale: u64,
    failed: u64,
    refused: u64,
    /// Failures since the last line about them, and when that was.
    unsaid: u64,
    said: Option<Instant>,
}

/// What one key's half of the bridge did.
pub struct Counter {
    key: String,
    verb: &'static str,
    counts: Mutex<Counts>,
}

impl Counter {
    /// Counts for `key`, carried as `verb` ("sent", "imported").
    pub fn new(key: &str, verb: &'static str) -> Self {
        Self {
            key: key.to_owned(),
            verb,
            counts: Mutex::new(Counts::default()),
        }
    }

    fn with<T>(&self, f: impl FnOnce(&mut Counts) -> T) -> T {
        let mut c = self.counts.lock().unwrap_or_else(|p| p.into_inner());
        f(&mut c)
    }

    /// One write carried.
    pub fn done(&self) {
        self.with(|c| c.done += 1);
    }

    /// One write carried in a message of `bytes`.
    pub fn sent(&self, bytes: usize) {
        self.with(|c| {
            c.done += 1;
            c.bytes += bytes as u64;
        });
    }

    /// One write whose validity ran out before it could be carried.
    pub fn stale(&self) {
        self.with(|c| c.stale += 1);
    }

    /// One write refused by the priority rule on arrival.
    pub fn refused(&self) {
        self.with(|c| c.refused += 1);
    }

    /// One write that could not be carried, and why; logged as [`complain`] does.
    pub fn fail(&self, why: &str) {
        let say = self.with(|c| {
            c.failed += 1;
            c.unsaid += 1;
            let due = c.said.is_none_or(|t| t.elapsed() >= QUIET);
            if due {
                c.said = Some(Instant::now());
                let n = std::mem::take(&mut c.unsaid);
                Some(n)
            } else {
                None
            }
        });
        if let Some(n) = say {
            tracing::warn!("{} {}: {why}{}", self.verb, self.key, again(n));
        }
    }

    /// The counts so far, at debug level.
    pub fn report(&self) {
        let line = self.line();
        tracing::debug!("{line}");
    }

    /// The counts at the end.
    pub fn summary(&self) {
        let line = self.line();
        tracing::info!("{line}");
    }

    fn line(&self) -> String {
        self.with(|c| {
            let size = if c.bytes > 0 && c.done > 0 {
                format!(" ({} bytes a message)", c.bytes / c.done)
            } else {
                String::new()
            };
            format!(
                "{}: {} {}{size}, {} stale, {} refused, {} failed",
                self.key, c.done, self.verb, c.stale, c.refused, c.failed
            )
        })
    }
}

/// " (and n−1 more times since the last line)" for a complaint said again.
fn again(n: u64) -> String {
    if n > 1 {
        format!(" ({} more since the last line)", n - 1)
    } else {
        String::new()
    }
}

/// Complaints that belong to no key (a message too malformed to name one), by kind.
pub struct Complaints {
    said: Mutex<Vec<(String, Instant, u64)>>,
}

impl Complaints {
    /// None yet.
    pub const fn new() -> Self {
        Self {
            said: Mutex::new(Vec::new()),
        }
    }

    /// Logs `why` under `kind` when first seen and then at most every few seconds, with the count between.
    pub fn complain(&self, kind: &str, why: &str) {
        let n = {
            let mut said = self.said.lock().unwrap_or_else(|p| p.into_inner());
            match said.iter_mut().find(|(k, ..)| k == kind) {
                Some((_, at, unsaid)) => {
                    *unsaid += 1;
                    if at.elapsed() < QUIET {
                        return;
                    }
                    *at = Instant::now();
                    std::mem::take(unsaid)
                }
                None => {
                    said.push((kind.to_owned(), Instant::now(), 0));
                    1
                }
            }
        };
        tracing::warn!("{why}{}", again(n));
    }
}
