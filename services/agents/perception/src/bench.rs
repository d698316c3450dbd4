//! Timing the agent's model call in-process, with the options the agent runs with — for `scripts/bench
//! perception` (`perception --bench N`). Two numbers: the model alone on an already preprocessed input (what a
//! Python onnxruntime `session.run` measures) and the agent's whole call, preprocessing of a camera frame included.

use std::time::Instant;

use vision::{Embedder, RgbFrame, VisionError};

/// Order statistics of a set of timings, ms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// Mean.
    pub mean: f64,
    /// Fastest.
    pub min: f64,
}

impl Summary {
    /// Summarises `ms` (not empty).
    pub fn of(mut ms: Vec<f64>) -> Summary {
        ms.sort_by(f64::total_cmp);
        let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
        Summary {
            p50: at(0.5),
            p90: at(0.9),
            mean: ms.iter().sum::<f64>() / ms.len() as f64,
            min: ms[0],
        }
    }
}

/// Result of [`time_model`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelTiming {
    /// Calls timed in each measurement.
    pub n: usize,
    /// The session run alone, batch 1.
    pub model_only: Summary,
    /// `embed_into` on the frame: preprocessing plus the session run.
    pub call: Summary,
}

/// Times `n` model calls (after 2 untimed ones) on `frame`: first the session alone on the frame's preprocessed
/// input, then the full `embed_into`.
pub fn time_model(
    embedder: &mut Embedder,
    frame: RgbFrame<'_>,
    n: usize,
) -> Result<ModelTiming, VisionError> {
    let n = n.max(1);
    let mut input = vec![0.0; embedder.input_len()];
    embedder.preprocess(frame, &mut input)?;
    let mut out = vec![0.0; embedder.dim()];
    let mut model_only = Vec::with_capacity(n);
    for i in 0..n + 2 {
        let t = Instant::now();
        embedder.embed_preprocessed(&input, 1, &mut out)?;
        if i >= 2 {
            model_only.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let mut call = Vec::with_capacity(n);
    for i in 0..n + 2 {
        let t = Instant::now();
        embedder.embed_into(frame, &mut out)?;
        if i >= 2 {
            call.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok(ModelTiming {
        n,
        model_only: Summary::of(model_only),
        call: Summary::of(call),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_orders() {
        let s = Summary::of(vec![3.0, 1.0, 2.0, 10.0, 4.0]);
        assert_eq!(s.p50, 3.0);
        assert_eq!(s.min, 1.0);
        assert_eq!(s.p90, 10.0);
        assert!((s.mean - 4.0).abs() < 1e-9);
    }
}
