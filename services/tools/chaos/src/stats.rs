//! Small statistics for the chaos test's report.

use std::time::Duration;

/// The `q`-quantile (0..=1) of `samples` by nearest rank; `None` when there are none.
pub fn quantile(samples: &[Duration], q: f64) -> Option<Duration> {
    if samples.is_empty() {
        return None;
    }
    let mut v = samples.to_vec();
    v.sort();
    let rank = ((q.clamp(0.0, 1.0) * v.len() as f64).ceil() as usize).clamp(1, v.len());
    Some(v[rank - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank() {
        let ms = Duration::from_millis;
        let v = [ms(5), ms(1), ms(3), ms(2), ms(4)];
        assert_eq!(quantile(&v, 0.5), Some(ms(3)));
        assert_eq!(quantile(&v, 1.0), Some(ms(5)));
        assert_eq!(quantile(&v, 0.0), Some(ms(1)));
        assert_eq!(quantile(&[], 0.5), None);
    }
}
