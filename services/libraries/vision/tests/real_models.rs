//! Tests against the real models, runtime and photos that `scripts/fetch-models` puts into the cache directory.
//! They fail (never skip) when those files are missing, saying which script to run. A test of a CPU-specific
//! engine (bf16 through OpenVINO, int8) runs where this CPU offers it and otherwise prints
//! `skipped: <engine> not available on this CPU (<reason>)`; everything else runs on `auto`.

use std::path::{Path, PathBuf};
use std::process::Command;

use vision::engine::{availability, Int8Check};
use vision::{
    CpuFeatures, Embedder, EmbedderOptions, Execution, FeatureSelect, ModelRegistry, ModelSpec,
    RgbFrame, RgbImage, VisionError, FETCH_SCRIPT,
};

const MODELS: [&str; 6] = [
    "dinov2-s14",
    "dinov2-s14-int8",
    "dinov2-s14-bf16",
    "efficientnet-lite0",
    "efficientnet-lite0-int8",
    "efficientnet-lite0-bf16",
];

fn require(path: PathBuf) -> PathBuf {
    assert!(
        path.exists(),
        "{} is missing — run `{FETCH_SCRIPT}` first",
        path.display()
    );
    path
}

fn photo(name: &str) -> RgbImage {
    let path = require(shared::paths::images_dir().join("skimage").join(name));
    RgbImage::open(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// Whether the engine `model` names runs on this CPU; prints why not when it does not. What setup always makes
/// (an int8 file's check verdict; the OpenVINO plugin on a CPU with bf16 units) must be there all the same.
fn runs_here(model: &str) -> bool {
    let spec = spec(model);
    let cpu = CpuFeatures::detect();
    match spec.execution {
        Execution::CpuInt8 => {
            let file = spec
                .resolved_int8_path()
                .expect("an int8 model has an int8 file");
            require(Int8Check::path_for(&file));
        }
        Execution::OpenvinoBf16 if cpu.has_bf16() => {
            require(vision::runtime::default_openvino_plugin());
        }
        _ => {}
    }
    match availability(&spec, spec.execution, &cpu) {
        Ok(()) => true,
        Err(reason) => {
            eprintln!(
                "skipped: {} not available on this CPU ({reason})",
                spec.execution
            );
            false
        }
    }
}

/// `model` loaded, where its engine runs on this CPU and gives finite features; otherwise prints why it is
/// skipped. An engine that gives NaN (OpenVINO's bf16 for DINOv2 on some CPUs) is refused at load, never returned:
/// the comparison with Python onnxruntime checks that the engine, not this crate, is the cause.
fn load_variant(model: &str) -> Option<Embedder> {
    if !runs_here(model) {
        return None;
    }
    match Embedder::load(spec(model), &EmbedderOptions::default()) {
        Ok(embedder) => Some(embedder),
        Err(e @ VisionError::NonFinite { .. }) => {
            eprintln!("skipped: {model} gives non-finite features on this CPU ({e})");
            None
        }
        Err(e) => panic!("{e}"),
    }
}

fn spec(name: &str) -> ModelSpec {
    ModelRegistry::builtin()
        .select(name)
        .unwrap_or_else(|e| panic!("{e}"))
}

fn load(spec: ModelSpec) -> Embedder {
    load_with(spec, &EmbedderOptions::default())
}

fn load_with(spec: ModelSpec, options: &EmbedderOptions) -> Embedder {
    Embedder::load(spec, options).unwrap_or_else(|e| panic!("{e}"))
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../..")
}

fn write_f32(path: &Path, values: &[f32]) {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
}

fn read_f32(path: &Path) -> Vec<f32> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// Python onnxruntime's output `output` of `model` for the raw NCHW tensor `input` (batch 1), with graph
/// optimisation `optimization` (`disable` or `all`); through the OpenVINO plugin with the crate's settings when
/// `execution` says so.
fn python_reference(
    model: &Path,
    output: &str,
    input: &[f32],
    size: u32,
    optimization: &str,
    execution: Execution,
) -> Vec<f32> {
    let python = require(shared::paths::cache_dir().join("venv/bin/python"));
    let script = repo_root().join("scripts/models/reference_embed.py");
    assert!(
        script.is_file(),
        "{} is missing from the checkout",
        script.display()
    );
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    let (in_path, out_path) = (dir.path().join("in.f32"), dir.path().join("out.f32"));
    write_f32(&in_path, input);
    let mut command = Command::new(&python);
    command.arg(&script);
    if execution.is_openvino() {
        let plugin = require(vision::runtime::default_openvino_plugin());
        let precision = if execution == Execution::OpenvinoF32 {
            "f32"
        } else {
            "bf16"
        };
        let threads = EmbedderOptions::default().threads.to_string();
        command.arg("--openvino").arg(plugin).args([
            "--precision",
            precision,
            "--threads",
            &threads,
            "--fixed-batch",
        ]);
    }
    let result = command
        .arg("--model")
        .arg(model)
        .args(["--output", output, "--shape", &format!("1,3,{size},{size}")])
        .args(["--optimization", optimization])
        .arg("--input")
        .arg(&in_path)
        .arg("--out")
        .arg(&out_path)
        .output()
        .unwrap_or_else(|e| panic!("running {}: {e}", python.display()));
    assert!(
        result.status.success(),
        "reference_embed.py failed: {}",
        String::from_utf8_lossy(&result.stderr)
    );
    read_f32(&out_path)
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| f64::from(*x) * f64::from(*y))
        .sum();
    let norm = |v: &[f32]| v.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
    dot / (norm(a) * norm(b))
}

/// The Rust feature of a real photo equals Python onnxruntime's on the same preprocessed tensor within 1e-4.
/// `optimization` is the Python side's graph optimisation: a float graph is compared with the plain,
/// unoptimised graph; a quantised one with the graph optimised as the Rust side runs it, because fusing its
/// dynamic quantisation changes the rounding (by up to 0.2 on a feature of magnitude 6, in Python alone).
fn matches_python(model: &str, feature: FeatureSelect, optimization: &str) {
    matches_python_with(model, feature, optimization, &EmbedderOptions::default());
}

fn matches_python_with(
    model: &str,
    feature: FeatureSelect,
    optimization: &str,
    options: &EmbedderOptions,
) {
    let spec = spec(model).with_feature(feature);
    let output = spec.selected_output().to_owned();
    let image = photo("chelsea.png");
    let mut embedder = match Embedder::load(spec.clone(), options) {
        Ok(embedder) => embedder,
        Err(e @ VisionError::NonFinite { .. }) => {
            // The engine's own failure, not this crate's: Python onnxruntime through the same engine, on the same
            // tensor (preprocessed on the CPU engine, whose preprocessing is the same), must fail alike.
            let mut cpu = load_with(spec.clone().with_engine(Execution::Cpu), options);
            let mut input = vec![0.0; cpu.input_len()];
            cpu.preprocess(image.frame(), &mut input)
                .unwrap_or_else(|e| panic!("{e}"));
            let raw = python_reference(
                &spec.resolved_path(),
                &output,
                &input,
                spec.input_size,
                optimization,
                spec.execution,
            );
            assert!(
                raw.iter().any(|v| !v.is_finite()),
                "{model}: the embedder refused {} ({e}) but Python onnxruntime through it gives finite features \
                 (first values {:?})",
                spec.execution,
                &raw[..raw.len().min(4)]
            );
            eprintln!(
                "skipped: {} gives non-finite features for {model} on this CPU, in Python onnxruntime too ({e})",
                spec.execution
            );
            return;
        }
        Err(e) => panic!("{e}"),
    };
    let mut input = vec![0.0; embedder.input_len()];
    embedder
        .preprocess(image.frame(), &mut input)
        .unwrap_or_else(|e| panic!("{e}"));
    let mut rust = vec![0.0; embedder.dim()];
    embedder
        .embed_preprocessed(&input, 1, &mut rust)
        .unwrap_or_else(|e| panic!("{e}"));

    let raw = python_reference(
        &embedder.spec().resolved_path(),
        &output,
        &input,
        embedder.spec().input_size,
        optimization,
        embedder.spec().execution,
    );
    let dim = embedder.dim();
    let python = match feature {
        FeatureSelect::Cls => raw,
        FeatureSelect::MeanPatch => {
            let tokens = raw.len() / dim;
            (0..dim)
                .map(|d| {
                    (1..tokens)
                        .map(|t| f64::from(raw[t * dim + d]))
                        .sum::<f64>()
                        / (tokens - 1) as f64
                })
                .map(|v| v as f32)
                .collect()
        }
        FeatureSelect::Token(n) => raw[n * dim..(n + 1) * dim].to_vec(),
    };
    let diff = max_abs_diff(&rust, &python);
    let scale = python.iter().map(|v| v.abs()).fold(0.0, f32::max);
    eprintln!("{model} {feature}: max |rust - python| = {diff:.3e} (max |value| {scale:.2})");
    assert!(
        diff <= 1e-4,
        "{model} {feature}: max abs diff {diff} > 1e-4"
    );

    // The one-call path (preprocess + model) gives the very same numbers.
    let direct = embedder
        .embed_rgb(&image.data, image.width, image.height)
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(direct, rust);
}

#[test]
fn dinov2_cls_matches_python_onnxruntime() {
    matches_python("dinov2-s14@cpu", FeatureSelect::Cls, "disable");
}

#[test]
fn dinov2_mean_patch_matches_python_onnxruntime() {
    matches_python("dinov2-s14@cpu", FeatureSelect::MeanPatch, "disable");
}

#[test]
fn efficientnet_lite0_matches_python_onnxruntime() {
    matches_python("efficientnet-lite0@cpu", FeatureSelect::Cls, "disable");
}

/// Every feature choice a built-in file ships besides the ones above — GeM, the `-384` projections, DINOv2's
/// intermediate blocks, and the whole of Lite1, Lite2 and MobileNetV2 — loads (its declared dim, finite values)
/// and equals Python onnxruntime's on the same tensor.
fn every_feature_choice_matches_python(base: &str) {
    let registry = ModelRegistry::builtin();
    let family: Vec<&ModelSpec> = registry
        .specs()
        .iter()
        .filter(|s| s.path == spec(base).path && s.execution == Execution::Auto)
        .filter(|s| !matches!(s.name.as_str(), "dinov2-s14" | "efficientnet-lite0"))
        .collect();
    assert!(!family.is_empty(), "{base}: no feature choices built in");
    for s in family {
        matches_python(&format!("{}@cpu", s.name), FeatureSelect::Cls, "disable");
    }
}

#[test]
fn dinov2_intermediate_blocks_match_python_onnxruntime() {
    every_feature_choice_matches_python("dinov2-s14");
}

#[test]
fn efficientnet_lite0_gem_and_384_match_python_onnxruntime() {
    every_feature_choice_matches_python("efficientnet-lite0");
}

#[test]
fn efficientnet_lite1_matches_python_onnxruntime() {
    every_feature_choice_matches_python("efficientnet-lite1");
}

#[test]
fn efficientnet_lite2_matches_python_onnxruntime() {
    every_feature_choice_matches_python("efficientnet-lite2");
}

#[test]
fn mobilenetv2_matches_python_onnxruntime() {
    every_feature_choice_matches_python("mobilenetv2");
}

/// The fixed projection keeps what the full width says: on the two views of the motorcycle and on a different
/// photo, each `-384` feature's cosines are within 0.05 of its full-width source's, and the views stay closer to
/// each other than to the other photo. An intermediate block is another feature, not the final one again.
#[test]
fn projections_to_384_keep_the_full_widths_cosines() {
    let photos = ["motorcycle_left.png", "motorcycle_right.png", "chelsea.png"].map(photo);
    let cosines = |model: &str| {
        let mut embedder = load(spec(model));
        let f: Vec<Vec<f32>> = photos
            .iter()
            .map(|p| {
                embedder
                    .embed_rgb(&p.data, p.width, p.height)
                    .unwrap_or_else(|e| panic!("{e}"))
            })
            .collect();
        [cosine(&f[0], &f[1]), cosine(&f[0], &f[2])]
    };
    for (full, projected) in [
        ("efficientnet-lite1", "efficientnet-lite1-384"),
        ("efficientnet-lite2-gem", "efficientnet-lite2-gem-384"),
        ("mobilenetv2", "mobilenetv2-384"),
        ("dinov2-s14-cat8-11", "dinov2-s14-cat8-11-384"),
    ] {
        let (a, b) = (cosines(full), cosines(projected));
        eprintln!("{full} {a:?} -> {projected} {b:?}");
        assert!(
            (a[0] - b[0]).abs() < 0.05 && (a[1] - b[1]).abs() < 0.05,
            "{projected}: cosines {b:?}, full width {a:?}"
        );
        assert!(
            b[0] > b[1],
            "{projected}: the two views are not the closest"
        );
    }
    let chelsea = &photos[2];
    let [last, block8] = ["dinov2-s14", "dinov2-s14-l8"].map(|m| {
        load(spec(m))
            .embed_rgb(&chelsea.data, chelsea.width, chelsea.height)
            .unwrap_or_else(|e| panic!("{e}"))
    });
    let same = cosine(&last, &block8);
    assert!(
        same < 0.99,
        "block 8's CLS is the final CLS again (cosine {same})"
    );
}

#[test]
fn dinov2_int8_matches_python_onnxruntime() {
    if !runs_here("dinov2-s14-int8") {
        return;
    }
    matches_python("dinov2-s14-int8", FeatureSelect::Cls, "all");
}

#[test]
fn efficientnet_lite0_int8_matches_python_onnxruntime() {
    if !runs_here("efficientnet-lite0-int8") {
        return;
    }
    matches_python("efficientnet-lite0-int8", FeatureSelect::Cls, "all");
}

#[test]
fn dinov2_bf16_matches_python_onnxruntime_with_openvino() {
    if !runs_here("dinov2-s14-bf16") {
        return;
    }
    matches_python("dinov2-s14-bf16", FeatureSelect::Cls, "all");
}

#[test]
fn efficientnet_lite0_bf16_matches_python_onnxruntime_with_openvino() {
    if !runs_here("efficientnet-lite0-bf16") {
        return;
    }
    matches_python("efficientnet-lite0-bf16", FeatureSelect::Cls, "all");
}

/// `ort` lets ONNX Runtime choose a device by policy unless a session names one, and once the OpenVINO plugin is
/// registered that choice was OpenVINO (in bf16) for every later "cpu" model of the process: its features then
/// differed from the reference by 0.09. A cpu model loaded after an OpenVINO one must still match exactly.
#[test]
fn a_cpu_model_loaded_after_an_openvino_one_still_runs_on_onnx_runtime_cpu() {
    if !runs_here("efficientnet-lite0-bf16") {
        return;
    }
    let image = photo("coffee.png");
    let mut openvino = load(spec("efficientnet-lite0-bf16"));
    openvino
        .embed_rgb(&image.data, image.width, image.height)
        .unwrap_or_else(|e| panic!("{e}"));
    // Without the saved optimised graph: that one holds ONNX Runtime's own fused CPU operators, which OpenVINO
    // declines, so it would hide the wrong choice.
    let options = EmbedderOptions {
        graph_cache: None,
        ..EmbedderOptions::default()
    };
    matches_python_with(
        "efficientnet-lite0@cpu",
        FeatureSelect::Cls,
        "disable",
        &options,
    );
}

#[test]
fn dinov2_int8_features_stay_close_to_fp32() {
    variant_features_stay_close_to_fp32("dinov2-s14", "dinov2-s14-int8", 0.98);
}

#[test]
fn efficientnet_lite0_int8_features_stay_close_to_fp32() {
    variant_features_stay_close_to_fp32("efficientnet-lite0", "efficientnet-lite0-int8", 0.95);
}

/// bfloat16 keeps 8 bits of mantissa; through a whole network that must stay a rounding error, far below
/// int8's (measured: DINOv2 ≥ 0.9999, EfficientNet-Lite0 ≥ 0.9988; int8 0.98 and 0.94).
#[test]
fn bf16_features_stay_close_to_fp32() {
    variant_features_stay_close_to_fp32("dinov2-s14", "dinov2-s14-bf16", 0.999);
    variant_features_stay_close_to_fp32("efficientnet-lite0", "efficientnet-lite0-bf16", 0.995);
}

/// A variant's features (int8 file, bf16 execution) stay close to the fp32 model's on every sample photo (the
/// cost of its rounding; what it costs in recognition is the evaluation tool's question).
fn variant_features_stay_close_to_fp32(fp32_model: &str, variant_model: &str, bound: f64) {
    let Some(mut variant) = load_variant(variant_model) else {
        return;
    };
    let names = [
        "astronaut.png",
        "chelsea.png",
        "coffee.png",
        "motorcycle_left.png",
        "motorcycle_right.png",
        "rocket.jpg",
    ];
    let mut fp32 = load(spec(fp32_model).with_engine(Execution::Cpu));
    let mut lowest = (f64::MAX, "");
    for name in names {
        let p = photo(name);
        let a = fp32
            .embed_rgb(&p.data, p.width, p.height)
            .unwrap_or_else(|e| panic!("{e}"));
        let b = variant
            .embed_rgb(&p.data, p.width, p.height)
            .unwrap_or_else(|e| panic!("{e}"));
        let c = cosine(&a, &b);
        eprintln!("cos({fp32_model}, {variant_model}) of {name} = {c:.4}");
        if c < lowest.0 {
            lowest = (c, name);
        }
    }
    assert!(
        lowest.0 >= bound,
        "{variant_model} features of {} have cosine {:.4} < {bound} to {fp32_model}",
        lowest.1,
        lowest.0
    );
}

/// The same scene seen from two sides is closer than any two different scenes: for each model on `auto`, and
/// for each variant this CPU can run.
#[test]
fn two_views_of_a_scene_are_closer_than_different_scenes() {
    let names = [
        "motorcycle_left.png",
        "motorcycle_right.png",
        "astronaut.png",
        "chelsea.png",
        "coffee.png",
        "rocket.jpg",
    ];
    let photos: Vec<RgbImage> = names.iter().map(|n| photo(n)).collect();
    for model in MODELS {
        let Some(mut embedder) = load_variant(model) else {
            continue;
        };
        let features: Vec<Vec<f32>> = photos
            .iter()
            .map(|p| {
                embedder
                    .embed_rgb(&p.data, p.width, p.height)
                    .unwrap_or_else(|e| panic!("{e}"))
            })
            .collect();
        let same = cosine(&features[0], &features[1]);
        let mut worst = (f64::MIN, "");
        for (i, other) in names.iter().enumerate().skip(2) {
            for view in &features[..2] {
                let c = cosine(view, &features[i]);
                if c > worst.0 {
                    worst = (c, other);
                }
            }
        }
        eprintln!(
            "{model}: cos(left, right) = {same:.3}; highest to another scene = {:.3} ({})",
            worst.0, worst.1
        );
        assert!(
            same > worst.0,
            "{model}: the two motorcycle views ({same:.3}) are not closer than {} ({:.3})",
            worst.1,
            worst.0
        );
    }
}

#[test]
fn batch_gives_the_same_features_as_single_frames() {
    let photos = [
        photo("coffee.png"),
        photo("rocket.jpg"),
        photo("astronaut.png"),
    ];
    let frames: Vec<RgbFrame<'_>> = photos.iter().map(RgbImage::frame).collect();
    let mut single = load(spec("efficientnet-lite0"));
    let want: Vec<Vec<f32>> = frames
        .iter()
        .map(|f| {
            single
                .embed_rgb(f.data, f.width, f.height)
                .unwrap_or_else(|e| panic!("{e}"))
        })
        .collect();
    // Dynamic batch: one run of 3; fixed batch 2: a full chunk and a zero-padded one.
    for batch in [None, Some(2)] {
        let options = EmbedderOptions {
            batch,
            ..EmbedderOptions::default()
        };
        let mut embedder =
            Embedder::load(spec("efficientnet-lite0"), &options).unwrap_or_else(|e| panic!("{e}"));
        let got = embedder
            .embed_batch(&frames)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(got.len(), 3);
        for (g, w) in got.iter().zip(&want) {
            assert!(
                max_abs_diff(g, w) < 1e-4,
                "batch {batch:?}: {}",
                max_abs_diff(g, w)
            );
        }
    }
}

#[test]
fn a_wrong_dimension_is_refused_at_load() {
    let wrong = ModelSpec {
        dim: 512,
        ..spec("dinov2-s14")
    };
    match Embedder::load(wrong, &EmbedderOptions::default()) {
        Err(VisionError::ModelMismatch { message, .. }) => {
            assert!(
                message.contains("384") && message.contains("512"),
                "{message}"
            )
        }
        Err(other) => panic!("unexpected error: {other}"),
        Ok(_) => panic!("a 384-d model loaded as 512-d"),
    }
}

#[test]
fn wrong_names_and_shapes_are_refused_at_load() {
    let no_output = ModelSpec {
        output: "pooled".into(),
        ..spec("efficientnet-lite0")
    };
    let tokens_of_a_cnn = spec("efficientnet-lite0").with_feature(FeatureSelect::MeanPatch);
    let no_input = ModelSpec {
        input: "pixel_values".into(),
        ..spec("efficientnet-lite0")
    };
    let wrong_size = ModelSpec {
        input_size: 256,
        ..spec("dinov2-s14")
    };
    for (bad, needle) in [
        (no_output, "features"),
        (tokens_of_a_cnn, "[B, T, D]"),
        (no_input, "input_image"),
        (wrong_size, "256"),
    ] {
        let name = format!("{bad:?}");
        match Embedder::load(bad, &EmbedderOptions::default()) {
            Err(VisionError::ModelMismatch { message, .. }) => {
                assert!(message.contains(needle), "{message}")
            }
            Err(other) => panic!("{name}: unexpected error: {other}"),
            Ok(_) => panic!("{name}: loaded"),
        }
    }
}

#[test]
fn a_corrupt_model_file_is_a_clear_error() {
    require(shared::paths::lib_dir().join(vision::runtime::RUNTIME_LIBRARY_FILE));
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    let path = dir.path().join("truncated.onnx");
    let original = std::fs::read(require(spec("efficientnet-lite0").resolved_path()))
        .unwrap_or_else(|e| panic!("{e}"));
    std::fs::write(&path, &original[..original.len() / 3]).unwrap_or_else(|e| panic!("{e}"));
    let corrupt = ModelSpec {
        path: path.clone(),
        ..spec("efficientnet-lite0")
    };
    match Embedder::load(corrupt, &EmbedderOptions::default()) {
        Err(e @ VisionError::ModelLoad { .. }) => {
            let text = e.to_string();
            assert!(
                text.contains("truncated.onnx") && text.contains(FETCH_SCRIPT),
                "{text}"
            );
        }
        Err(other) => panic!("unexpected error: {other}"),
        Ok(_) => panic!("a truncated model loaded"),
    }
}

/// A load saves its optimised graph; the next load uses it and gives the very same features; a corrupt saved
/// graph is discarded and the model loaded as if there were none. ONNX Runtime's CPU engine is the one that
/// saves a rewritten graph (OpenVINO, which `auto` picks on a CPU with bf16 units, keeps its own compiled cache).
#[test]
fn the_saved_optimised_graph_gives_the_same_features_and_a_corrupt_one_is_replaced() {
    let cache = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let with_cache = EmbedderOptions {
        graph_cache: Some(cache.path().to_owned()),
        ..EmbedderOptions::default()
    };
    let without = EmbedderOptions {
        graph_cache: None,
        ..EmbedderOptions::default()
    };
    let p = photo("coffee.png");
    let embed = |options: &EmbedderOptions| {
        load_with(
            spec("efficientnet-lite0").with_engine(Execution::Cpu),
            options,
        )
        .embed_rgb(&p.data, p.width, p.height)
        .unwrap_or_else(|e| panic!("{e}"))
    };
    let saved = || -> Vec<PathBuf> {
        std::fs::read_dir(cache.path())
            .unwrap_or_else(|e| panic!("{e}"))
            .map(|e| e.unwrap_or_else(|e| panic!("{e}")).path())
            .collect()
    };
    let reference = embed(&without);
    assert!(saved().is_empty());
    assert_eq!(
        embed(&with_cache),
        reference,
        "first load, saving the graph"
    );
    let files = saved();
    assert_eq!(files.len(), 1, "{files:?}");
    let modified = std::fs::metadata(&files[0]).and_then(|m| m.modified()).ok();
    assert_eq!(embed(&with_cache), reference, "from the saved graph");
    assert_eq!(
        std::fs::metadata(&files[0]).and_then(|m| m.modified()).ok(),
        modified,
        "the saved graph was used, not written again"
    );
    std::fs::write(&files[0], b"not an onnx graph").unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(embed(&with_cache), reference, "after a corrupt saved graph");
    assert!(
        std::fs::metadata(&files[0]).map(|m| m.len()).unwrap_or(0) > 1000,
        "saved again"
    );
}

/// OpenVINO keeps its compiled model in the graph cache and fails the whole load when it cannot write there; the
/// embedder then loads without that cache, with the same features.
#[test]
fn an_openvino_model_loads_when_its_model_cache_cannot_be_written() {
    if !runs_here("efficientnet-lite0-bf16") {
        return;
    }
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    let not_a_dir = dir.path().join("file");
    std::fs::write(&not_a_dir, b"x").unwrap_or_else(|e| panic!("{e}"));
    let image = photo("coffee.png");
    let mut usual = load(spec("efficientnet-lite0-bf16"));
    let mut uncached = load_with(
        spec("efficientnet-lite0-bf16"),
        &EmbedderOptions {
            graph_cache: Some(not_a_dir),
            ..EmbedderOptions::default()
        },
    );
    let embed = |e: &mut Embedder| {
        e.embed_rgb(&image.data, image.width, image.height)
            .unwrap_or_else(|e| panic!("{e}"))
    };
    assert_eq!(embed(&mut usual), embed(&mut uncached));
}
