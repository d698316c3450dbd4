//! Percentiles of a handful of latencies (tens of exchanges), by nearest rank ([`stats::quantile`]).

use serde::Serialize;

/// p50/p90/max of a set of measurements, ms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    /// How many measurements.
    pub n: usize,
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// Largest.
    pub max: f64,
}

impl Summary {
    /// The summary of `values`; `None` when there are none.
    pub fn of(values: &[f64]) -> Option<Self> {
        Some(Self {
            n: values.len(),
            p50: stats::quantile(values, 0.5)?,
            p90: stats::quantile(values, 0.9)?,
            max: stats::quantile(values, 1.0)?,
        })
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "p50 {:.0} ms, p90 {:.0} ms, max {:.0} ms (n = {})",
            self.p50, self.p90, self.max, self.n
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        assert_eq!(Summary::of(&[]), None);
        let s = Summary::of(&[5.0, 1.0, 3.0, 2.0, 4.0]).unwrap();
        assert_eq!((s.n, s.p50, s.p90, s.max), (5, 3.0, 5.0, 5.0));
        let one = Summary::of(&[7.0]).unwrap();
        assert_eq!((one.p50, one.p90, one.max), (7.0, 7.0, 7.0));
        let ten: Vec<f64> = (1..=10).map(f64::from).collect();
        let s = Summary::of(&ten).unwrap();
        assert_eq!((s.p50, s.p90), (5.0, 9.0));
    }
}
