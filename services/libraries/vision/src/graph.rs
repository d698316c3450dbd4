//! What the embedder checks and builds around an ONNX Runtime session: the model file, the session options,
//! the graph's signature against the spec, and picking the feature out of an output tensor.

use std::path::{Path, PathBuf};

use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::{TensorElementType, ValueType};

use crate::embedder::{EmbedderOptions, Optimization};
use crate::error::{Result, VisionError};
use crate::model_spec::{Execution, FeatureSelect, ModelSpec};
pub(crate) fn check_model_file(spec: &ModelSpec, path: &Path) -> Result<()> {
    match std::fs::metadata(path) {
        Ok(meta) if meta.is_file() && meta.len() > 0 => Ok(()),
        Ok(meta) if meta.is_file() => Err(VisionError::ModelLoad {
            model: spec.name.clone(),
            path: path.to_owned(),
            message: "the file is empty".to_owned(),
        }),
        Ok(_) => Err(VisionError::ModelLoad {
            model: spec.name.clone(),
            path: path.to_owned(),
            message: "not a regular file".to_owned(),
        }),
        Err(_) => Err(VisionError::ModelMissing {
            model: spec.name.clone(),
            path: path.to_owned(),
        }),
    }
}

/// ONNX Runtime's own CPU execution provider, as its device reports it.
const CPU_EP: &str = "CPUExecutionProvider";

pub(crate) fn build_session(
    environment: &ort::environment::Environment,
    options: &EmbedderOptions,
    execution: Execution,
) -> Result<ort::session::builder::SessionBuilder, String> {
    let level = match options.optimization {
        Optimization::Disable => GraphOptimizationLevel::Disable,
        Optimization::Basic => GraphOptimizationLevel::Level1,
        Optimization::Extended => GraphOptimizationLevel::Level2,
        Optimization::All => GraphOptimizationLevel::All,
    };
    let text = |e: ort::Error<ort::session::builder::SessionBuilder>| e.to_string();
    let builder = Session::builder(environment).map_err(|e| e.to_string())?;
    let builder = builder.with_optimization_level(level).map_err(text)?;
    let builder = builder
        .with_intra_threads(options.threads.max(1))
        .map_err(text)?;
    let builder = builder.with_inter_threads(1).map_err(text)?;
    let builder = builder.with_parallel_execution(false).map_err(text)?;
    let builder = builder
        .with_memory_pattern(options.memory_pattern)
        .map_err(text)?;
    let builder = builder
        .with_intra_op_spinning(options.spinning)
        .map_err(text)?;
    if !execution.is_openvino() {
        // `ort` lets ONNX Runtime pick a device by policy unless one is named; once this process has registered
        // the OpenVINO plugin, that pick is OpenVINO's CPU device (in bf16), so name ONNX Runtime's own CPU.
        return match environment
            .devices()
            .find(|d| d.ep().is_ok_and(|ep| ep == CPU_EP))
        {
            Some(cpu) => builder.with_devices([cpu], None).map_err(text),
            None => Ok(builder),
        };
    }
    let device = crate::runtime::openvino_device(environment).map_err(|e| e.to_string())?;
    builder
        .with_devices([device], Some(&openvino_options(options, execution)))
        .map_err(text)
}

/// OpenVINO's CPU settings for one model call at a time on a machine shared with other agents: lowest latency
/// of a single request, `threads` threads, and no pinning of them to cores (pinned threads would fight the other
/// agents' for the same cores instead of moving to an idle one). With a graph cache, OpenVINO keeps its compiled
/// model there: a restarted agent then loads DINOv2 in about 0.6 s instead of 3 s.
/// Where OpenVINO keeps its compiled models inside the graph cache `dir`.
pub(crate) fn openvino_cache_dir(dir: &Path) -> PathBuf {
    dir.join("openvino")
}

fn openvino_options(options: &EmbedderOptions, execution: Execution) -> Vec<(String, String)> {
    let precision = match execution {
        Execution::OpenvinoF32 => "f32",
        _ => "bf16",
    };
    let mut cpu = serde_json::json!({
        "INFERENCE_PRECISION_HINT": precision,
        "PERFORMANCE_HINT": "LATENCY",
        "NUM_STREAMS": "1",
        "INFERENCE_NUM_THREADS": options.threads.max(1).to_string(),
        "ENABLE_CPU_PINNING": "NO",
    });
    if let Some(dir) = &options.graph_cache {
        cpu["CACHE_DIR"] = openvino_cache_dir(dir)
            .to_string_lossy()
            .into_owned()
            .into();
    }
    vec![(
        format!("{}.load_config", crate::runtime::OPENVINO_EP),
        serde_json::json!({ "CPU": cpu }).to_string(),
    )]
}

/// The batch dimension of a graph's image input.
pub(crate) struct BatchDim {
    /// Its size, when fixed.
    pub(crate) fixed: Option<usize>,
    /// Its symbolic name, when dynamic and named.
    pub(crate) symbol: Option<String>,
}

/// Compares the graph's input and selected output with the spec; returns what the batch dimension is.
pub(crate) fn check_signature(spec: &ModelSpec, session: &Session) -> Result<BatchDim> {
    let mismatch = |message: String| VisionError::ModelMismatch {
        model: spec.name.clone(),
        message,
    };
    let names = |outlets: &[ort::value::Outlet]| {
        outlets
            .iter()
            .map(|o| format!("`{}`", o.name()))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let input = session
        .inputs()
        .iter()
        .find(|o| o.name() == spec.input)
        .ok_or_else(|| {
            mismatch(format!(
                "the graph has no input `{}`; its inputs are {} (set `input` in the model config)",
                spec.input,
                names(session.inputs())
            ))
        })?;
    let size = i64::from(spec.input_size);
    let (input_shape, symbols) = float_tensor_shape(input.dtype())
        .ok_or_else(|| mismatch(format!("input `{}` is not a float32 tensor", spec.input)))?;
    let fits = |dim: i64, want: i64| dim < 0 || dim == want;
    if input_shape.len() != 4
        || !fits(input_shape[1], 3)
        || !fits(input_shape[2], size)
        || !fits(input_shape[3], size)
    {
        return Err(mismatch(format!(
            "input `{}` has shape {input_shape:?}; the spec needs [B, 3, {size}, {size}] (NCHW, RGB)",
            spec.input
        )));
    }
    let output_name = spec.selected_output();
    let output = session
        .outputs()
        .iter()
        .find(|o| o.name() == output_name)
        .ok_or_else(|| {
            mismatch(format!(
                "the graph has no output `{output_name}`; its outputs are {}",
                names(session.outputs())
            ))
        })?;
    let (output_shape, _) = float_tensor_shape(output.dtype())
        .ok_or_else(|| mismatch(format!("output `{output_name}` is not a float32 tensor")))?;
    let rank = if spec.feature.uses_tokens() { 3 } else { 2 };
    if output_shape.len() != rank {
        return Err(mismatch(format!(
            "output `{output_name}` has shape {output_shape:?}, but feature `{}` needs {}",
            spec.feature,
            if rank == 2 { "[B, D]" } else { "[B, T, D]" }
        )));
    }
    if let Some(&d) = output_shape.last().filter(|d| **d >= 0) {
        if d as usize != spec.dim {
            return Err(mismatch(format!(
                "output `{output_name}` has {d} values per feature, the spec says dim = {}",
                spec.dim
            )));
        }
    }
    Ok(BatchDim {
        fixed: usize::try_from(input_shape[0]).ok(),
        symbol: symbols.into_iter().next().filter(|s| !s.is_empty()),
    })
}

/// Shape and dimension names of a float32 tensor type.
fn float_tensor_shape(dtype: &ValueType) -> Option<(Vec<i64>, Vec<String>)> {
    match dtype {
        ValueType::Tensor {
            ty: TensorElementType::Float32,
            shape,
            dimension_symbols,
        } => Some((
            shape.to_vec(),
            dimension_symbols.iter().map(|s| s.to_string()).collect(),
        )),
        _ => None,
    }
}

/// Copies the chosen feature of each batch item from a model output into `out` (`batch × dim`).
pub fn select_features(
    feature: FeatureSelect,
    shape: &[i64],
    data: &[f32],
    batch: usize,
    dim: usize,
    out: &mut [f32],
) -> std::result::Result<(), String> {
    let dims: Vec<usize> = shape
        .iter()
        .map(|&d| usize::try_from(d).unwrap_or(0))
        .collect();
    if dims.iter().product::<usize>() != data.len() {
        return Err(format!(
            "shape {shape:?} does not match its {} values",
            data.len()
        ));
    }
    if out.len() != batch * dim {
        return Err(format!(
            "output buffer holds {} floats, want {}",
            out.len(),
            batch * dim
        ));
    }
    match (feature, dims.as_slice()) {
        (FeatureSelect::Cls, &[b, d]) if b == batch && d == dim => {
            out.copy_from_slice(data);
            Ok(())
        }
        (FeatureSelect::MeanPatch, &[b, t, d]) if b == batch && d == dim && t >= 2 => {
            for (tokens, feat) in data.chunks_exact(t * d).zip(out.chunks_exact_mut(d)) {
                // f64 sums: 256 patch tokens of magnitude ~10 lose digits in f32.
                let mut sum = vec![0.0f64; d];
                for token in tokens.chunks_exact(d).skip(1) {
                    for (s, v) in sum.iter_mut().zip(token) {
                        *s += f64::from(*v);
                    }
                }
                for (f, s) in feat.iter_mut().zip(&sum) {
                    *f = (*s / (t - 1) as f64) as f32;
                }
            }
            Ok(())
        }
        (FeatureSelect::Token(n), &[b, t, d]) if b == batch && d == dim && n < t => {
            for (tokens, feat) in data.chunks_exact(t * d).zip(out.chunks_exact_mut(d)) {
                feat.copy_from_slice(&tokens[n * d..(n + 1) * d]);
            }
            Ok(())
        }
        _ => Err(format!(
            "shape {shape:?} does not fit feature `{feature}` with batch {batch} and dim {dim} \
             (`cls` needs [B, dim], `mean-patch` [B, T ≥ 2, dim], `token:N` [B, T > N, dim])"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cls_copies_the_output() {
        let data = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let mut out = [0.0; 6];
        select_features(FeatureSelect::Cls, &[2, 3], &data, 2, 3, &mut out).unwrap();
        assert_eq!(out, data);
    }

    #[test]
    fn mean_patch_skips_token_zero() {
        // batch 2, 3 tokens, dim 2
        let data = [
            100.0, 100.0, 1.0, 2.0, 3.0, 4.0, -7.0, -7.0, 0.0, 1.0, 2.0, 5.0,
        ];
        let mut out = [0.0; 4];
        select_features(FeatureSelect::MeanPatch, &[2, 3, 2], &data, 2, 2, &mut out).unwrap();
        assert_eq!(out, [2.0, 3.0, 1.0, 3.0]);
    }

    #[test]
    fn token_n_picks_one_token() {
        let data = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5];
        let mut out = [0.0; 2];
        select_features(FeatureSelect::Token(2), &[1, 3, 2], &data, 1, 2, &mut out).unwrap();
        assert_eq!(out, [2.0, 2.5]);
        assert!(
            select_features(FeatureSelect::Token(3), &[1, 3, 2], &data, 1, 2, &mut out).is_err()
        );
    }

    #[test]
    fn wrong_shapes_are_errors() {
        let data = [0.0; 6];
        let mut out = [0.0; 6];
        let err =
            select_features(FeatureSelect::Cls, &[1, 6], &data, 1, 3, &mut out[..3]).unwrap_err();
        assert!(err.contains("dim 3"), "{err}");
        assert!(
            select_features(FeatureSelect::Cls, &[1, 2, 3], &data, 1, 3, &mut out[..3]).is_err()
        );
        assert!(select_features(FeatureSelect::MeanPatch, &[1, 6], &data, 1, 6, &mut out).is_err());
        assert!(select_features(FeatureSelect::Cls, &[1, 5], &data, 1, 5, &mut out[..5]).is_err());
    }
}
