//! Shrinkage whitening estimated from the stored keys: the directions along which the stored objects vary most
//! are mostly what every image of a backbone shares (background, lighting, the backbone's own dominant
//! components), so comparing angles after damping them separates objects better.
//!
//! With unit-length keys x₁…xₙ, mean μ and covariance S, the metric is Σ = (1 − λ)·S + λ·τ·I (τ = trace S / D,
//! λ the shrinkage), and a feature is compared as Σ^(−1/2)(x − μ). With few keys S is a poor estimate and
//! λ keeps Σ near a multiple of the identity (plain centred cosine at λ = 1). Only the largest principal
//! directions are kept (at most [`MAX_COMPONENTS`]): along the others the gain is close to 1 anyway.
//!
//! Whether to whiten, and which scatter S is, is decided from the keys alone ([`Whitening::choose`]):
//! - only where different names' keys point mostly the same way (median cosine ≥ [`WHITEN_COSINE`]: DINOv2's
//!   CLS tokens, 0.79 on COIL's turntable, 0.90 in shops; MobileNetV2 in shops, 0.75–0.79; EfficientNet-Lite0
//!   in shops, 0.63). Where they are further apart (EfficientNet-Lite0 on COIL: 0.27, MobileNetV2 there:
//!   0.52–0.58) the nearest key as it is was already as good as or better than any whitening measured — one
//!   key per name or several — and the keys are compared as they are;
//! - where names have several keys (corrections, repeated teaching: at least [`WITHIN_KEYS`] keys of names
//!   with two or more), S is the scatter of each name's keys around their own name's mean: the memory has
//!   seen how views of one object vary, and damps exactly that (as linear discriminant analysis does);
//! - with one key per name it can only damp what the keys share.

use crate::{kernel, Associations};

/// At most this many keys (spread evenly over the stored ones) estimate the covariance.
pub const FIT_SAMPLE: usize = 64;
/// At most this many principal directions are reweighted.
pub const MAX_COMPONENTS: usize = 32;
/// Keys of names with two or more keys needed before their own spread is what is damped.
pub const WITHIN_KEYS: usize = 8;
/// Keys of different names with at least this median cosine (60°) "point the same way": features that tell
/// objects apart by small margins, which the no-idea rule takes into account ([`crate::calibration`]).
pub const SHARED_COSINE: f64 = 0.5;
/// Whitening only where different names' keys have at least this median cosine (53°). Measured with
/// `scripts/eval` on the development sets: whitening gained 3.1–9.8 points of one-shot accuracy at medians of
/// 0.63–0.90 and lost 1.3–1.8 at 0.52–0.58 (MobileNetV2 on COIL), with one key per name and with several.
pub const WHITEN_COSINE: f64 = 0.6;

/// The transform x ↦ (x − μ) + Σᵢ gᵢ·((x − μ)·vᵢ)·vᵢ, proportional to Σ^(−1/2)(x − μ).
#[derive(Debug, Clone)]
pub struct Whitening {
    mean: Vec<f32>,
    /// Orthonormal principal directions, row-major (components × dim).
    basis: Vec<f32>,
    /// Gain minus one along each direction (negative: damped).
    gains: Vec<f32>,
}

/// Indices of at most `max` of `of`, spread evenly.
pub fn spread(of: &[usize], max: usize) -> Vec<usize> {
    if of.len() <= max {
        return of.to_vec();
    }
    (0..max).map(|t| of[t * of.len() / max]).collect()
}

impl Whitening {
    /// The whitening for the keys of `set` numbered in `keys` (see the module documentation), `None` where the
    /// keys are better compared as they are.
    pub fn choose(set: &Associations, keys: &[usize], shrinkage: f32) -> Option<Self> {
        if median_cross_cosine(set, keys)? < WHITEN_COSINE {
            return None;
        }
        Self::fit_within(set, keys, shrinkage).or_else(|| Self::fit_sampled(set, keys, shrinkage))
    }

    /// Fits the transform on the spread of each name's keys around their name's mean, with the mean of all
    /// `keys` as the centre; `None` with fewer than [`WITHIN_KEYS`] keys of names that have two or more.
    fn fit_within(set: &Associations, keys: &[usize], shrinkage: f32) -> Option<Self> {
        let dim = set.dim();
        let labels = set.labels();
        let names = set.vocabulary().len();
        let mut counts = vec![0usize; names];
        let mut sums = vec![0f64; names * dim];
        let mut total = vec![0f64; dim];
        for &j in keys {
            let unit = kernel::unit(set.key(j).to_vec());
            let l = labels[j] as usize;
            counts[l] += 1;
            for ((s, t), x) in sums[l * dim..(l + 1) * dim]
                .iter_mut()
                .zip(total.iter_mut())
                .zip(&unit)
            {
                *s += *x as f64;
                *t += *x as f64;
            }
        }
        let multi: Vec<usize> = keys
            .iter()
            .copied()
            .filter(|&j| counts[labels[j] as usize] >= 2)
            .collect();
        if multi.len() < WITHIN_KEYS {
            return None;
        }
        let mean: Vec<f32> = total
            .iter()
            .map(|t| (t / keys.len() as f64) as f32)
            .collect();
        let sample = spread(&multi, FIT_SAMPLE);
        let mut x = Vec::with_capacity(sample.len() * dim);
        for &j in &sample {
            let l = labels[j] as usize;
            let unit = kernel::unit(set.key(j).to_vec());
            let n = counts[l] as f64;
            x.extend(
                unit.iter()
                    .zip(&sums[l * dim..(l + 1) * dim])
                    .map(|(v, s)| v - (s / n) as f32),
            );
        }
        Self::from_rows(x, sample.len(), mean, dim, shrinkage)
    }

    /// Fits the transform on at most [`FIT_SAMPLE`] of the keys of `set` numbered in `keys`, spread evenly.
    pub fn fit_sampled(set: &Associations, keys: &[usize], shrinkage: f32) -> Option<Self> {
        let sample = spread(keys, FIT_SAMPLE);
        Self::fit(sample.iter().map(|&j| set.key(j)), set.dim(), shrinkage)
    }

    /// Fits the transform on `keys` (each of `dim` floats; normalised to unit length here). `None` with fewer
    /// than two keys or when all keys are equal.
    pub fn fit<'a>(
        keys: impl Iterator<Item = &'a [f32]>,
        dim: usize,
        shrinkage: f32,
    ) -> Option<Self> {
        let mut x: Vec<f32> = Vec::new();
        let mut n = 0usize;
        for key in keys {
            let norm = kernel::dot(key, key).sqrt();
            if norm > 0.0 && norm.is_finite() {
                x.extend(key.iter().map(|v| v / norm));
                n += 1;
            }
        }
        if n < 2 {
            return None;
        }
        let mut mean = vec![0f32; dim];
        for row in x.chunks_exact(dim) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += v / n as f32;
            }
        }
        for row in x.chunks_exact_mut(dim) {
            for (v, m) in row.iter_mut().zip(&mean) {
                *v -= m;
            }
        }
        Self::from_rows(x, n, mean, dim, shrinkage)
    }

    /// The transform from `n` centred rows `x` (row-major, `dim` wide) whose scatter is to be damped, and the
    /// centre `mean` subtracted from every feature.
    fn from_rows(
        x: Vec<f32>,
        n: usize,
        mean: Vec<f32>,
        dim: usize,
        shrinkage: f32,
    ) -> Option<Self> {
        if n < 2 {
            return None;
        }
        // The covariance's eigenvectors from the n × n Gram matrix (n ≤ FIT_SAMPLE ≪ dim).
        let mut gram = vec![0f64; n * n];
        for a in 0..n {
            for b in a..n {
                let d = kernel::dot(&x[a * dim..(a + 1) * dim], &x[b * dim..(b + 1) * dim]) as f64;
                gram[a * n + b] = d;
                gram[b * n + a] = d;
            }
        }
        let trace: f64 = (0..n).map(|i| gram[i * n + i]).sum();
        if trace <= 0.0 {
            return None;
        }
        let (values, vectors) = jacobi_eigen(gram, n);
        let tau = trace / n as f64 / dim as f64;
        let lambda = f64::from(shrinkage.clamp(1e-3, 1.0));
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| values[b].total_cmp(&values[a]));
        let mut basis = Vec::new();
        let mut gains = Vec::new();
        for &i in order.iter().take(MAX_COMPONENTS) {
            let g = values[i];
            if g <= trace * 1e-9 {
                break;
            }
            // v = Xᵀu / √g is a unit eigenvector of XᵀX with eigenvalue g; the covariance's is g / n.
            let mut v = vec![0f32; dim];
            for (a, row) in x.chunks_exact(dim).enumerate() {
                let w = (vectors[a * n + i] / g.sqrt()) as f32;
                for (vj, xj) in v.iter_mut().zip(row) {
                    *vj += w * xj;
                }
            }
            let variance = g / n as f64;
            let gain = (lambda * tau / ((1.0 - lambda) * variance + lambda * tau)).sqrt();
            basis.extend(v);
            gains.push((gain - 1.0) as f32);
        }
        Some(Self { mean, basis, gains })
    }

    /// The transformed feature (unit length first, as the keys were), not normalised afterwards.
    pub fn apply(&self, feature: &[f32]) -> Vec<f32> {
        let norm = kernel::dot(feature, feature).sqrt();
        let scale = if norm > 0.0 { 1.0 / norm } else { 0.0 };
        let mut out: Vec<f32> = feature
            .iter()
            .zip(&self.mean)
            .map(|(x, m)| x * scale - m)
            .collect();
        let dim = self.mean.len();
        let centred = out.clone();
        for (v, g) in self.basis.chunks_exact(dim).zip(&self.gains) {
            let w = g * kernel::dot(&centred, v);
            for (o, vj) in out.iter_mut().zip(v) {
                *o += w * vj;
            }
        }
        out
    }
}

/// The median cosine between (at most [`FIT_SAMPLE`], spread evenly) keys of different names among `keys`;
/// `None` without such a pair.
pub(crate) fn median_cross_cosine(set: &Associations, keys: &[usize]) -> Option<f64> {
    let sample = spread(keys, FIT_SAMPLE);
    let labels = set.labels();
    let units: Vec<Vec<f32>> = sample
        .iter()
        .map(|&j| kernel::unit(set.key(j).to_vec()))
        .collect();
    let mut sims = Vec::new();
    for (a, &ja) in sample.iter().enumerate() {
        for (b, &jb) in sample.iter().enumerate().skip(a + 1) {
            if labels[ja] != labels[jb] {
                sims.push(kernel::dot(&units[a], &units[b]) as f64);
            }
        }
    }
    stats::median(&sims)
}

/// Eigenvalues and eigenvectors (columns of the returned row-major n × n matrix) of the symmetric matrix `a`,
/// by cyclic Jacobi rotations: exact enough and simple for the small matrices here.
fn jacobi_eigen(mut a: Vec<f64>, n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut v = vec![0f64; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    let total: f64 = a.iter().map(|x| x * x).sum();
    for _sweep in 0..30 {
        let off: f64 = (0..n)
            .flat_map(|p| (0..n).filter(move |&q| q != p).map(move |q| (p, q)))
            .map(|(p, q)| a[p * n + q] * a[p * n + q])
            .sum();
        if off <= total * 1e-22 {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq.abs() <= f64::MIN_POSITIVE {
                    continue;
                }
                let theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let (akp, akq) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
                for k in 0..n {
                    let (vkp, vkq) = (v[k * n + p], v[k * n + q]);
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ((0..n).map(|i| a[i * n + i]).collect(), v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobi_finds_the_eigenpairs_of_a_small_matrix() {
        let (values, vectors) = jacobi_eigen(vec![2.0, 1.0, 1.0, 2.0], 2);
        let mut sorted = values.clone();
        sorted.sort_by(f64::total_cmp);
        assert!((sorted[0] - 1.0).abs() < 1e-9 && (sorted[1] - 3.0).abs() < 1e-9);
        for i in 0..2 {
            let (x, y) = (vectors[i], vectors[2 + i]);
            assert!(((2.0 * x + y) - values[i] * x).abs() < 1e-9);
        }
    }

    #[test]
    fn the_dominant_shared_direction_is_damped() {
        // Keys that differ mostly along axis 0 and a little along axes 1 and 2.
        let keys: Vec<Vec<f32>> = (0..8)
            .map(|i| {
                let s = if i % 2 == 0 { 1.0 } else { -1.0 };
                vec![
                    1.0 + 0.5 * s,
                    0.1 * ((i % 3) as f32 - 1.0),
                    0.1 * ((i % 4) as f32 - 1.5),
                    1.0,
                ]
            })
            .collect();
        let w = Whitening::fit(keys.iter().map(Vec::as_slice), 4, 0.5).unwrap();
        assert!(w.gains.iter().all(|g| *g <= 0.0 && *g > -1.0));
        assert!(Whitening::fit(keys[..1].iter().map(Vec::as_slice), 4, 0.5).is_none());
    }

    fn set_of(keys: &[(&str, Vec<f32>)]) -> Associations {
        let mut set = Associations::new(keys[0].1.len()).unwrap();
        for (name, key) in keys {
            set.push(name, key).unwrap();
        }
        set
    }

    /// One key per name along its own axis, plus `shared` times a direction common to all.
    fn one_key_per_name(shared: f32) -> Associations {
        let keys: Vec<(String, Vec<f32>)> = (0..6)
            .map(|i| {
                let mut key = vec![shared; 8];
                key[i] += 1.0;
                (format!("n{i}"), key)
            })
            .collect();
        let refs: Vec<(&str, Vec<f32>)> =
            keys.iter().map(|(n, k)| (n.as_str(), k.clone())).collect();
        set_of(&refs)
    }

    #[test]
    fn keys_far_apart_are_compared_as_they_are_and_alike_ones_whitened() {
        let all: Vec<usize> = (0..6).collect();
        // Orthogonal keys (cosine 0): nothing shared to damp.
        let apart = one_key_per_name(0.0);
        assert!(median_cross_cosine(&apart, &all).unwrap() < WHITEN_COSINE);
        assert!(Whitening::choose(&apart, &all, 0.5).is_none());
        // A common direction three times as long as each key's own (cosine ≈ 0.95).
        let alike = one_key_per_name(1.0);
        assert!(median_cross_cosine(&alike, &all).unwrap() > WHITEN_COSINE);
        assert!(Whitening::choose(&alike, &all, 0.5).is_some());
    }

    #[test]
    fn several_keys_per_name_damp_the_spread_of_their_views() {
        // Two names on axes 0 and 1, their views spread along axis 2 — which tells nothing apart — and both
        // along axis 3, which all features share (so the keys of the two names point mostly the same way).
        let mut keys = Vec::new();
        for i in 0..6 {
            let jitter = i as f32 - 2.5;
            keys.push(("a", vec![1.0, 0.0, jitter, 4.0]));
            keys.push(("b", vec![0.0, 1.0, jitter, 4.0]));
        }
        let set = set_of(&keys);
        let all: Vec<usize> = (0..set.len()).collect();
        let w = Whitening::choose(&set, &all, 0.5).expect("whitened by the views' spread");
        let along = |v: &[f32]| {
            let out = kernel::unit(w.apply(v));
            out[2].abs()
        };
        // After whitening, a view's offset along axis 2 weighs less than after centring alone.
        let view = [1.0, 0.0, 2.0, 4.0];
        let unit = kernel::unit(view.to_vec());
        let centred: Vec<f32> = unit.iter().zip(&w.mean).map(|(x, m)| x - m).collect();
        assert!(along(&view) < kernel::unit(centred)[2].abs());
        // Too few views of one name: not within-name whitening (and orthogonal keys: none at all).
        let few = set_of(&keys[..4]);
        assert!(Whitening::fit_within(&few, &[0, 1, 2, 3], 0.5).is_none());
    }
}
