//! Small statistics over a handful to a few tens of thousands of samples: the memory's no-idea calibration,
//! the latency reports of the tools and tests.
//!
//! Every function takes a slice and leaves it as it is (it works on a copy), so a caller's samples keep their
//! order. Samples are assumed free of NaN: they are similarities and durations the caller computed, and a NaN
//! among them is a fault upstream. They are ordered by [`f64::total_cmp`], so a NaN gives a wrong answer,
//! never a panic.
//!
//! This crate must stay free of dependencies and of I/O: it is arithmetic, tested here.

/// The `q`-quantile of `samples` by nearest rank, or `None` when there are none.
///
/// Nearest rank: the smallest sample with at least a share `q` of the samples at or below it, i.e. the
/// ⌈q·n⌉-th smallest, counting from one (the smallest for `q` = 0). `q` is clamped to 0..=1. The answer is
/// always one of the samples, never an interpolation between two.
pub fn quantile(samples: &[f64], q: f64) -> Option<f64> {
    if samples.is_empty() {
        return None;
    }
    let mut sorted = samples.to_vec();
    sorted.sort_by(f64::total_cmp);
    Some(sorted[nearest_rank(q, sorted.len()) - 1])
}

/// The rank (1..=n) of the `q`-quantile by nearest rank among `n` > 0 sorted samples; see [`quantile`].
///
/// Public for samples that are not `f64` (durations, counts): sort them, then take element `rank - 1`.
pub fn nearest_rank(q: f64, n: usize) -> usize {
    ((q.clamp(0.0, 1.0) * n as f64).ceil() as usize).clamp(1, n)
}

/// The median of `samples` (the mean of the two middle ones when their number is even), or `None` when there
/// are none.
pub fn median(samples: &[f64]) -> Option<f64> {
    if samples.is_empty() {
        return None;
    }
    let mut values = samples.to_vec();
    let mid = values.len() / 2;
    let (lower_half, upper, _) = values.select_nth_unstable_by(mid, f64::total_cmp);
    let upper = *upper;
    if samples.len() % 2 == 1 {
        return Some(upper);
    }
    let lower = lower_half.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some((lower + upper) / 2.0)
}

/// 1.4826 times the median absolute deviation from the median: an estimate of σ that holds where samples
/// are normally distributed, and that a few outliers cannot lift. `None` when there are no samples.
pub fn scaled_mad(samples: &[f64]) -> Option<f64> {
    let centre = median(samples)?;
    let deviations: Vec<f64> = samples.iter().map(|s| (s - centre).abs()).collect();
    // 1/Φ⁻¹(3/4): the factor that makes the MAD of a normal distribution its σ.
    median(&deviations).map(|mad| 1.4826 * mad)
}

/// A one-sided lower tolerance bound: a value below which, with confidence `confidence`, at most a share `share`
/// of the distribution the samples were drawn from lies, taking it to be normal (median and scaled MAD for its
/// mean and σ, so a few outliers do not move it). `None` with fewer than three samples or parameters outside
/// (0, 1).
///
/// It is mean − k·σ with Natrella's approximation of the tolerance factor k, which grows as the samples get
/// fewer (with 10 samples, 10 % and 90 % confidence: k ≈ 2.0 where the 10 % point itself is at 1.28 σ).
pub fn lower_tolerance_bound(samples: &[f64], share: f64, confidence: f64) -> Option<f64> {
    let n = samples.len();
    if n < 3 || !(share > 0.0 && share < 1.0) || !(confidence > 0.0 && confidence < 1.0) {
        return None;
    }
    let centre = median(samples)?;
    let sd = scaled_mad(samples)?;
    let zp = -normal_quantile(share);
    let zg = normal_quantile(confidence);
    let nf = n as f64;
    let a = 1.0 - zg * zg / (2.0 * (nf - 1.0));
    let b = zp * zp - zg * zg / nf;
    let disc = zp * zp - a * b;
    if a <= 0.0 || disc < 0.0 {
        return None;
    }
    let k = (zp + disc.sqrt()) / a;
    Some(centre - k * sd)
}

/// Φ⁻¹(p), the standard normal quantile, for 0 < p < 1 (P. J. Acklam's rational approximation, relative
/// error below 1.2e-9). Outside (0, 1) the result means nothing (NaN or infinite).
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    // Below this (and above 1 − LOW) the central approximation loses accuracy and the tail one takes over.
    const LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - LOW {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tolerance_bound_widens_as_samples_get_fewer() {
        // Samples whose median is 0.5 and scaled MAD 1.4826 · 0.1.
        let ten: Vec<f64> = (0..10).map(|i| if i < 5 { 0.4 } else { 0.6 }).collect();
        let sd = 1.4826 * 0.1;
        let k10 = (0.5 - lower_tolerance_bound(&ten, 0.1, 0.9).unwrap()) / sd;
        // Tables of one-sided normal tolerance factors give 2.07 for n = 10, p = 0.9, γ = 0.9.
        assert!((k10 - 2.07).abs() < 0.08, "k = {k10}");
        let forty: Vec<f64> = (0..40).map(|i| if i < 20 { 0.4 } else { 0.6 }).collect();
        let k40 = (0.5 - lower_tolerance_bound(&forty, 0.1, 0.9).unwrap()) / sd;
        assert!(k40 < k10 && k40 > 1.2816, "k = {k40}");
        assert_eq!(lower_tolerance_bound(&[1.0, 2.0], 0.1, 0.9), None);
        assert_eq!(lower_tolerance_bound(&ten, 0.0, 0.9), None);
    }

    #[test]
    fn quantiles_by_nearest_rank() {
        let v = [5.0, 1.0, 3.0, 2.0, 4.0];
        assert_eq!(quantile(&v, 0.0), Some(1.0));
        assert_eq!(quantile(&v, 0.5), Some(3.0));
        assert_eq!(quantile(&v, 0.9), Some(5.0));
        assert_eq!(quantile(&v, 1.0), Some(5.0));
        assert_eq!(quantile(&[], 0.5), None);
        // Where q·n is a whole number the quantile is that sample, not the next one: 5 of 10 are at or
        // below the 5th.
        let ten: Vec<f64> = (1..=10).map(f64::from).collect();
        assert_eq!(quantile(&ten, 0.5), Some(5.0));
        assert_eq!(quantile(&ten, 0.9), Some(9.0));
        assert_eq!(quantile(&ten, 0.91), Some(10.0));
        assert_eq!(quantile(&[7.0], 0.1), Some(7.0));
    }

    #[test]
    fn out_of_range_q_is_clamped() {
        let v = [2.0, 1.0];
        assert_eq!(quantile(&v, -1.0), Some(1.0));
        assert_eq!(quantile(&v, 2.0), Some(2.0));
    }

    #[test]
    fn the_samples_are_left_in_their_order() {
        let v = vec![3.0, 1.0, 2.0];
        let _ = quantile(&v, 0.5);
        let _ = scaled_mad(&v);
        assert_eq!(v, [3.0, 1.0, 2.0]);
    }

    #[test]
    fn nearest_ranks() {
        assert_eq!(nearest_rank(0.0, 4), 1);
        assert_eq!(nearest_rank(0.25, 4), 1);
        assert_eq!(nearest_rank(0.26, 4), 2);
        assert_eq!(nearest_rank(1.0, 4), 4);
    }

    #[test]
    fn medians() {
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[4.0]), Some(4.0));
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(2.5));
    }

    #[test]
    fn scaled_mad_estimates_sigma_and_ignores_outliers() {
        assert_eq!(scaled_mad(&[]), None);
        assert_eq!(scaled_mad(&[5.0, 5.0, 5.0]), Some(0.0));
        // Deviations from the median 3 are 2, 1, 0, 1, 2: their median is 1.
        assert_eq!(scaled_mad(&[1.0, 2.0, 3.0, 4.0, 5.0]), Some(1.4826));
        assert_eq!(scaled_mad(&[1.0, 2.0, 3.0, 4.0, 500.0]), Some(1.4826));
        // Normal quantiles of evenly spaced probabilities: a sample of N(0, 2) without noise.
        let n = 2001;
        let sample: Vec<f64> = (1..=n)
            .map(|i| 2.0 * normal_quantile(i as f64 / (n + 1) as f64))
            .collect();
        let sigma = scaled_mad(&sample).unwrap_or(f64::NAN);
        assert!((sigma - 2.0).abs() < 0.01, "{sigma}");
    }

    #[test]
    fn normal_quantiles() {
        assert!((normal_quantile(0.975) - 1.959964).abs() < 1e-5);
        assert!((normal_quantile(0.5)).abs() < 1e-12);
        assert!((normal_quantile(1e-7) + 5.199338).abs() < 1e-4);
        assert!((normal_quantile(1.0 - 1e-7) - 5.199338).abs() < 1e-4);
        assert!((normal_quantile(0.01) + 2.326348).abs() < 1e-5);
    }
}
