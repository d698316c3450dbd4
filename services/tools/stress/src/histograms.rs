//! Latency histograms and frame-loss counting, and the JSON a measuring process reports them in.

use std::collections::BTreeMap;

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Latencies in nanoseconds, 1 ns to 100 s, 3 significant digits.
pub fn histogram() -> anyhow::Result<Histogram<u64>> {
    Ok(Histogram::new_with_bounds(1, 100_000_000_000, 3)?)
}

/// Counts frames of one publisher as a subscriber saw them: gaps in the publisher's frame counter are drops.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct SeqCount {
    /// First frame counter seen in the window.
    pub first: u64,
    /// Last frame counter seen in the window.
    pub last: u64,
    /// Distinct frames seen.
    pub seen: u64,
}

impl SeqCount {
    /// Records frame `seq` (frames arrive in order; a repeat is not counted twice).
    pub fn see(&mut self, seq: u64) {
        if self.seen == 0 {
            self.first = seq;
            self.last = seq;
            self.seen = 1;
        } else if seq > self.last {
            self.last = seq;
            self.seen += 1;
        }
    }

    /// Frames between the first and the last seen that never arrived.
    pub fn dropped(&self) -> u64 {
        if self.seen == 0 {
            0
        } else {
            (self.last - self.first + 1).saturating_sub(self.seen)
        }
    }
}

/// What one measuring process reports when it ends: one JSON line on stdout.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Report {
    /// Frames received inside the window.
    pub frames: u64,
    /// Frames per publisher (key, or writer id in priorities mode).
    pub publishers: BTreeMap<String, SeqCount>,
    /// Latency histogram as (ns, count) pairs.
    pub hist: Vec<(u64, u64)>,
    /// Wake-ups that found no valid sample (expired, or not yet accepted).
    pub empty_wakes: u64,
}

impl Report {
    /// Records one frame's latency.
    pub fn record(
        &mut self,
        hist: &mut Histogram<u64>,
        publisher: &str,
        seq: u64,
        latency_ns: u64,
    ) {
        // A value beyond the histogram's range is clamped rather than lost.
        hist.saturating_record(latency_ns.max(1));
        self.frames += 1;
        self.publishers
            .entry(publisher.to_owned())
            .or_default()
            .see(seq);
    }

    /// Stores `hist` in the report.
    pub fn finish(mut self, hist: &Histogram<u64>) -> Self {
        self.hist = hist
            .iter_recorded()
            .map(|v| (v.value_iterated_to(), v.count_at_value()))
            .collect();
        self
    }

    /// Adds the histogram of this report to `into`.
    pub fn add_to(&self, into: &mut Histogram<u64>) {
        for &(v, c) in &self.hist {
            let _ = into.record_n(v.max(1), c);
        }
    }
}

/// Percentiles of a histogram in microseconds.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Summary {
    /// Frames.
    pub frames: u64,
    /// Median, µs.
    pub p50_us: f64,
    /// 90th percentile, µs.
    pub p90_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th percentile, µs.
    pub p999_us: f64,
    /// Largest, µs.
    pub max_us: f64,
    /// Mean, µs.
    pub mean_us: f64,
}

impl Summary {
    /// Summarises `h`.
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
        Self {
            frames: h.len(),
            p50_us: us(0.5),
            p90_us: us(0.9),
            p99_us: us(0.99),
            p999_us: us(0.999),
            max_us: h.max() as f64 / 1e3,
            mean_us: h.mean() / 1e3,
        }
    }

    /// p50, p90, p99, p99.9 and the largest, µs: the latency columns of the reports, in their order.
    pub fn percentiles(&self) -> [f64; 5] {
        [
            self.p50_us,
            self.p90_us,
            self.p99_us,
            self.p999_us,
            self.max_us,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_are_drops() {
        let mut s = SeqCount::default();
        for q in [5, 6, 8, 8, 11] {
            s.see(q);
        }
        assert_eq!((s.first, s.last, s.seen, s.dropped()), (5, 11, 4, 3));
    }

    #[test]
    fn reports_round_trip_their_histogram() {
        let mut h = histogram().unwrap();
        let mut r = Report::default();
        for (i, lat) in [1000u64, 2000, 3000, 1_000_000].iter().enumerate() {
            r.record(&mut h, "k", i as u64, *lat);
        }
        let r = r.finish(&h);
        let json = serde_json::to_string(&r).unwrap();
        let back: Report = serde_json::from_str(&json).unwrap();
        let mut merged = histogram().unwrap();
        back.add_to(&mut merged);
        assert_eq!(merged.len(), 4);
        assert_eq!(Summary::of(&merged).max_us.round(), 1000.0);
    }
}
