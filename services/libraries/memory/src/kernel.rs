//! The one hot loop: dot products of a query with every row of a contiguous row-major matrix (and the
//! L2 normalisation built on the same dot product).
//!
//! Plain Rust, written with 32 independent accumulators so the compiler can keep them in vector registers;
//! on x86-64 the same code is also compiled for AVX2+FMA and for AVX-512, and the best one the CPU has is
//! chosen at run time.

/// Lanes summed independently: enough to hide the latency of vector additions on current CPUs.
const LANES: usize = 32;

/// Dot product of two equally long slices; `fused` uses `mul_add`, worthwhile only where the CPU has FMA.
#[inline(always)]
fn dot_lanes(a: &[f32], b: &[f32], fused: bool) -> f32 {
    let mut acc = [0f32; LANES];
    let (chunks_a, chunks_b) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f32 = chunks_a
        .remainder()
        .iter()
        .zip(chunks_b.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in chunks_a.zip(chunks_b) {
        for ((s, x), y) in acc.iter_mut().zip(x).zip(y) {
            *s = if fused { x.mul_add(*y, *s) } else { *s + x * y };
        }
    }
    acc.iter().sum::<f32>() + tail
}

#[inline(always)]
fn dots_lanes(matrix: &[f32], dim: usize, query: &[f32], out: &mut [f32], fused: bool) {
    for (row, o) in matrix.chunks_exact(dim).zip(out.iter_mut()) {
        *o = dot_lanes(row, query, fused);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn dots_avx2(matrix: &[f32], dim: usize, query: &[f32], out: &mut [f32]) {
    dots_lanes(matrix, dim, query, out, true);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn dots_avx512(matrix: &[f32], dim: usize, query: &[f32], out: &mut [f32]) {
    dots_lanes(matrix, dim, query, out, true);
}

/// Writes `out[j] = matrix[j] · query` for every row `j` of the `dim`-wide row-major `matrix`.
/// `out` must have one element per row and `query` `dim` elements (callers check dimensions first).
pub(crate) fn dots(matrix: &[f32], dim: usize, query: &[f32], out: &mut [f32]) {
    debug_assert_eq!(query.len(), dim);
    debug_assert_eq!(matrix.len(), dim * out.len());
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        if has!("avx512f") && has!("avx2") && has!("fma") {
            // SAFETY: the CPU was just checked for every feature `dots_avx512` is compiled for.
            unsafe { dots_avx512(matrix, dim, query, out) };
            return;
        }
        if has!("avx2") && has!("fma") {
            // SAFETY: the CPU was just checked for every feature `dots_avx2` is compiled for.
            unsafe { dots_avx2(matrix, dim, query, out) };
            return;
        }
    }
    dots_lanes(matrix, dim, query, out, false);
}

/// Dot product of two equally long slices.
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    dot_lanes(a, b, false)
}

/// `v` scaled to unit length; zeros when its length is zero or not finite (such a key matches nothing).
pub(crate) fn unit(mut v: Vec<f32>) -> Vec<f32> {
    let norm = dot(&v, &v).sqrt();
    let scale = if norm > 0.0 && norm.is_finite() {
        1.0 / norm
    } else {
        0.0
    };
    v.iter_mut().for_each(|x| *x *= scale);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_a_plain_sum() {
        for dim in [1usize, 3, 16, 17, 384, 1280] {
            let a: Vec<f32> = (0..dim).map(|i| (i as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..dim).map(|i| (i as f32 * 0.11).cos()).collect();
            let want: f64 = a.iter().zip(&b).map(|(x, y)| *x as f64 * *y as f64).sum();
            assert!((dot(&a, &b) as f64 - want).abs() < 1e-3, "dim {dim}");
            let matrix: Vec<f32> = a.iter().chain(&b).copied().collect();
            let mut out = [0f32; 2];
            dots(&matrix, dim, &b, &mut out);
            let bb: f64 = b.iter().map(|x| *x as f64 * *x as f64).sum();
            assert!((out[0] as f64 - want).abs() < 1e-3 && (out[1] as f64 - bb).abs() < 1e-3);
        }
    }
}
