//! What a vision model is, as data: file, tensor names, preprocessing and which output becomes the feature.
//!
//! The backbones `scripts/fetch-models` produces are built in ([`crate::ModelRegistry`]); a TOML file with
//! `[[model]]` tables adds models or replaces built-ins of the same name, so a user's own ONNX export needs
//! config only.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

use serde::Deserialize;

use crate::error::{Result, VisionError};

/// Name of the model used when none is asked for: the best 384-float row of `scripts/eval --select` on the
/// development sets (docs/evaluation.md), MobileNetV2's average pool through the projection shipped in its file.
/// The paper's backbone (DINOv2-S/14's CLS, `dinov2-s14`) is the `paper` profile's.
pub const DEFAULT_MODEL: &str = "mobilenetv2-384";

/// ImageNet channel means, RGB order.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations, RGB order.
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// The feature choices every CNN file of `scripts/fetch-models` has besides its average pool `features`:
/// (name suffix, output, dim). GeM is the generalised mean (p = 3) of the same feature map; `_384` outputs are
/// the pooled feature times the fixed projection shipped in the file (scripts/models/projection.py), so that the
/// features on the wire have the paper's 384 floats.
pub const CNN_FEATURES: [(&str, &str, usize); 3] = [
    ("gem", "features_gem", 1280),
    ("384", "features_384", 384),
    ("gem-384", "features_gem_384", 384),
];

/// The DINOv2 file's feature choices besides its final CLS `cls`: (name suffix, output, dim). `lN` is the CLS
/// token after block N (0-based, of 0..11) through the final LayerNorm; `l8-11` the mean of blocks 8..11's,
/// `cat8-11` their concatenation, and `cat8-11-384` that times the fixed projection shipped in the file.
pub const DINOV2_FEATURES: [(&str, &str, usize); 6] = [
    ("l8", "cls_l8", 384),
    ("l9", "cls_l9", 384),
    ("l10", "cls_l10", 384),
    ("l8-11", "cls_l8_11", 384),
    ("cat8-11", "cls_cat8_11", 1536),
    ("cat8-11-384", "cls_cat8_11_384", 384),
];

/// How a frame of any size becomes the model's square input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ResizePolicy {
    /// Scale so the short side is `short_side` (default: the input size), then cut the centre square — the paper's.
    #[default]
    ShortSideCrop,
    /// Scale width and height independently to the input size (distorts the aspect ratio, keeps everything).
    Stretch,
}

/// Interpolation filter of the resize. All are convolutions whose support widens when shrinking (antialiased, as
/// PIL's resize does), so a 640×480 frame is averaged, not point-sampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ResizeFilter {
    /// Triangle filter (PIL `BILINEAR`, torchvision's default with antialiasing).
    #[default]
    Bilinear,
    /// Catmull-Rom cubic (PIL `BICUBIC`).
    Bicubic,
    /// Lanczos with 3 lobes (PIL `LANCZOS`).
    Lanczos3,
}

/// Which engine runs the model's operators.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Execution {
    /// The fastest engine of the spec's [`ModelSpec::auto`] list that this machine can run and that loads, else
    /// `cpu` (see [`crate::engine`]). The default everywhere: it never fails where `cpu` would run.
    #[default]
    Auto,
    /// ONNX Runtime's own CPU kernels on the model file, in its precision (float32 for the built-ins).
    Cpu,
    /// ONNX Runtime's CPU kernels on the model's int8 file ([`ModelSpec::int8_path`]); available only where the
    /// file's accuracy check passed on a CPU like this one.
    CpuInt8,
    /// OpenVINO's CPU plugin through ONNX Runtime's OpenVINO execution provider, computing in bfloat16; available
    /// only where the CPU has bf16 units (AMX, AVX-512 BF16). Same file and outputs; the features differ from
    /// float32 by rounding only (cosine ≥ 0.999 on the sample photos), at a fraction of the time.
    OpenvinoBf16,
    /// OpenVINO's CPU plugin in float32.
    OpenvinoF32,
}

impl Execution {
    /// Every engine, in the order `scripts/embed --engines` lists them.
    pub const ALL: [Execution; 5] = [
        Execution::Auto,
        Execution::Cpu,
        Execution::CpuInt8,
        Execution::OpenvinoBf16,
        Execution::OpenvinoF32,
    ];

    /// Whether the OpenVINO execution provider runs the model.
    pub fn is_openvino(self) -> bool {
        matches!(self, Execution::OpenvinoBf16 | Execution::OpenvinoF32)
    }
}

impl fmt::Display for Execution {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Execution::Auto => "auto",
            Execution::Cpu => "cpu",
            Execution::CpuInt8 => "cpu-int8",
            Execution::OpenvinoBf16 => "openvino-bf16",
            Execution::OpenvinoF32 => "openvino-f32",
        })
    }
}

impl FromStr for Execution {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Execution::ALL
            .into_iter()
            .find(|e| e.to_string() == s.trim())
            .ok_or_else(|| {
                let names: Vec<String> = Execution::ALL.iter().map(|e| e.to_string()).collect();
                format!("unknown engine `{s}`; expected one of {}", names.join(", "))
            })
    }
}

/// The engines `auto` tries when a spec does not list its own: bfloat16 where the CPU has it, else float32.
/// int8 is not among them: on the development sets it cost more than the 1-point budget (docs/evaluation.md).
pub fn default_auto() -> Vec<Execution> {
    vec![Execution::OpenvinoBf16, Execution::Cpu]
}

/// Which part of the selected output tensor becomes the feature vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(try_from = "String")]
pub enum FeatureSelect {
    /// The output as it is, shaped `[B, D]` (a CLS token or pooled feature the graph already selected).
    #[default]
    Cls,
    /// Mean over tokens `1..T` of a `[B, T, D]` output (all patch tokens, token 0 being CLS).
    MeanPatch,
    /// Token `N` of a `[B, T, D]` output.
    Token(usize),
}

impl FeatureSelect {
    /// Whether this selection reads a `[B, T, D]` token tensor rather than a `[B, D]` one.
    pub fn uses_tokens(self) -> bool {
        !matches!(self, FeatureSelect::Cls)
    }
}

impl FromStr for FeatureSelect {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "cls" => Ok(FeatureSelect::Cls),
            "mean-patch" => Ok(FeatureSelect::MeanPatch),
            other => match other.strip_prefix("token:") {
                Some(n) => n.parse().map(FeatureSelect::Token).map_err(|_| {
                    format!(
                        "`{other}`: the token index after `token:` must be a non-negative integer"
                    )
                }),
                None => Err(format!(
                    "unknown feature `{other}`; expected `cls`, `mean-patch` or `token:N`"
                )),
            },
        }
    }
}

impl TryFrom<String> for FeatureSelect {
    type Error = String;

    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl fmt::Display for FeatureSelect {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FeatureSelect::Cls => f.write_str("cls"),
            FeatureSelect::MeanPatch => f.write_str("mean-patch"),
            FeatureSelect::Token(n) => write!(f, "token:{n}"),
        }
    }
}

fn default_input() -> String {
    "input_image".to_owned()
}

fn default_input_size() -> u32 {
    224
}

fn default_scale() -> f32 {
    1.0 / 255.0
}

/// One vision model: where its ONNX file is, how frames are prepared for it and what its feature is.
///
/// In TOML (a `[[model]]` table), fields with defaults may be left out:
/// ```toml
/// [[model]]
/// name = "dino-vits16"
/// path = "/opt/models/dino_vits16.onnx"   # relative paths are resolved against the cache's models/ folder
/// input = "input_image"                   # default
/// input_size = 224                        # default
/// resize = "short-side-crop"              # default; or "stretch"
/// filter = "bilinear"                     # default; or "bicubic", "lanczos3"
/// mean = [0.485, 0.456, 0.406]
/// std = [0.229, 0.224, 0.225]
/// output = "cls"
/// feature = "cls"                         # default; or "mean-patch", "token:N" (with tokens_output)
/// dim = 384
/// execution = "auto"                      # default; or "cpu", "cpu-int8", "openvino-bf16", "openvino-f32"
/// auto = ["openvino-bf16", "cpu"]         # default: what `auto` tries, in order (`cpu` always last)
/// int8_path = "dino_vits16-int8.onnx"     # optional: the int8 file engine "cpu-int8" runs
/// ```
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// Name used to select the model (`--model NAME`); travels with every feature vector.
    pub name: String,
    /// The ONNX file; a relative path is taken relative to [`shared::paths::models_dir`].
    pub path: PathBuf,
    /// Name of the graph's image input, shaped `[B, 3, input_size, input_size]`, float32, RGB, NCHW.
    #[serde(default = "default_input")]
    pub input: String,
    /// Side of the square input in pixels.
    #[serde(default = "default_input_size")]
    pub input_size: u32,
    /// How a frame of another size or aspect becomes the square input.
    #[serde(default)]
    pub resize: ResizePolicy,
    /// With [`ResizePolicy::ShortSideCrop`]: the short side after scaling, before the centre crop (e.g. 256 for
    /// the classic ImageNet "resize 256, crop 224"). Default: `input_size`, the paper's.
    #[serde(default)]
    pub short_side: Option<u32>,
    /// Interpolation filter of the resize.
    #[serde(default)]
    pub filter: ResizeFilter,
    /// Factor applied to the 0–255 pixel values before the mean is subtracted (default 1/255).
    #[serde(default = "default_scale")]
    pub scale: f32,
    /// Per-channel mean subtracted after scaling, RGB order.
    pub mean: [f32; 3],
    /// Per-channel standard deviation divided by after the mean, RGB order.
    pub std: [f32; 3],
    /// Name of the output read for [`FeatureSelect::Cls`], shaped `[B, dim]`.
    pub output: String,
    /// Name of a `[B, T, dim]` token output read for `mean-patch` and `token:N` (default: `output`).
    #[serde(default)]
    pub tokens_output: Option<String>,
    /// Which part of the output is the feature.
    #[serde(default)]
    pub feature: FeatureSelect,
    /// Length of the feature vector; a model whose output differs is refused at load.
    pub dim: usize,
    /// Which engine runs it.
    #[serde(default)]
    pub execution: Execution,
    /// The engines [`Execution::Auto`] tries, in order; `cpu` is tried last in any case.
    #[serde(default = "default_auto")]
    pub auto: Vec<Execution>,
    /// The model's int8 file, run by [`Execution::CpuInt8`] (relative: in the cache's models folder).
    #[serde(default)]
    pub int8_path: Option<PathBuf>,
}

impl ModelSpec {
    /// DINOv2 ViT-S/14 backbone (384-d CLS after the final LayerNorm; `tokens` [B,257,384] for patch features).
    pub fn dinov2_s14() -> Self {
        ModelSpec {
            tokens_output: Some("tokens".to_owned()),
            ..Self::at_224("dinov2-s14", (IMAGENET_MEAN, IMAGENET_STD), "cls", 384)
        }
    }

    /// The DINOv2 ViT-S/14 embedder with int8 MatMul/Gemm weights (dynamic quantisation by `scripts/fetch-models`):
    /// same inputs, outputs and preprocessing as [`Self::dinov2_s14`], about 2.5× faster on CPU, cosine ≥ 0.98 to
    /// the fp32 features (checked when the file is made).
    pub fn dinov2_s14_int8() -> Self {
        Self::dinov2_s14().run_by("int8", Execution::CpuInt8)
    }

    /// The DINOv2 ViT-S/14 file of [`Self::dinov2_s14`] run by OpenVINO in bfloat16 ([`Execution::OpenvinoBf16`]).
    pub fn dinov2_s14_bf16() -> Self {
        Self::dinov2_s14().run_by("bf16", Execution::OpenvinoBf16)
    }

    /// EfficientNet-Lite0 (1280-d global average pool after the head); normalised `(x/255 - 0.5) / 0.5`.
    pub fn efficientnet_lite0() -> Self {
        Self::at_224("efficientnet-lite0", ([0.5; 3], [0.5; 3]), "features", 1280)
    }

    /// EfficientNet-Lite0 with int8 weights and activations (static quantisation, calibrated on the sample photos by
    /// `scripts/fetch-models`): same inputs, outputs and preprocessing as [`Self::efficientnet_lite0`], cosine ≥
    /// 0.95 to the fp32 features (checked when the file is made).
    pub fn efficientnet_lite0_int8() -> Self {
        Self::efficientnet_lite0().run_by("int8", Execution::CpuInt8)
    }

    /// The EfficientNet-Lite0 file of [`Self::efficientnet_lite0`] run by OpenVINO in bfloat16.
    pub fn efficientnet_lite0_bf16() -> Self {
        Self::efficientnet_lite0().run_by("bf16", Execution::OpenvinoBf16)
    }

    /// EfficientNet-Lite1 (240×240 input, 1280-d average pool), normalised like Lite0.
    pub fn efficientnet_lite1() -> Self {
        Self::cnn("efficientnet-lite1", 240, ([0.5; 3], [0.5; 3]))
    }

    /// EfficientNet-Lite2 (260×260 input, 1280-d average pool), normalised like Lite0.
    pub fn efficientnet_lite2() -> Self {
        Self::cnn("efficientnet-lite2", 260, ([0.5; 3], [0.5; 3]))
    }

    /// MobileNetV2 1.0 (224×224 input, 1280-d average pool after the head), ImageNet mean and std.
    pub fn mobilenetv2() -> Self {
        Self::cnn("mobilenetv2", 224, (IMAGENET_MEAN, IMAGENET_STD))
    }

    /// A CNN file of `scripts/fetch-models` and the feature choices it ships (see [`CNN_FEATURES`]): the
    /// average pool as `NAME`, then `NAME-gem`, `NAME-384` and `NAME-gem-384`, all run by `auto`.
    pub fn cnn_features(base: ModelSpec) -> Vec<ModelSpec> {
        let mut out = vec![base.clone()];
        out.extend(
            CNN_FEATURES
                .iter()
                .map(|&(suffix, output, dim)| base.clone().reading(suffix, output, dim)),
        );
        out
    }

    /// The DINOv2 file's other feature choices (see [`DINOV2_FEATURES`]): CLS tokens of intermediate blocks.
    pub fn dinov2_s14_layers() -> Vec<ModelSpec> {
        DINOV2_FEATURES
            .iter()
            .map(|&(suffix, output, dim)| Self::dinov2_s14().reading(suffix, output, dim))
            .collect()
    }

    /// A shipped CNN at its own input size, with the average-pooled `features` [B,1280] and no int8 file (its
    /// int8 accuracy was never checked).
    fn cnn(name: &str, input_size: u32, norm: ([f32; 3], [f32; 3])) -> Self {
        ModelSpec {
            input_size,
            int8_path: None,
            ..Self::at_224(name, norm, "features", 1280)
        }
    }

    /// Another output of the same file as the feature: named `NAME-suffix`, `dim` floats of `output`. No int8
    /// file: the int8 variants' accuracy checks cover the base output only.
    fn reading(self, suffix: &str, output: &str, dim: usize) -> Self {
        ModelSpec {
            name: format!("{}-{suffix}", self.name),
            output: output.to_owned(),
            dim,
            int8_path: None,
            ..self
        }
    }

    /// What the shipped backbones share: files `NAME.onnx` and `NAME-int8.onnx` in the models folder, 224×224
    /// RGB input (short side scaled, centre-cropped, bilinear) normalised by `(mean, std)`, the feature `dim`
    /// floats of `output`, no token output, run by the best engine the machine has.
    fn at_224(name: &str, (mean, std): ([f32; 3], [f32; 3]), output: &str, dim: usize) -> Self {
        ModelSpec {
            name: name.to_owned(),
            path: PathBuf::from(format!("{name}.onnx")),
            input: default_input(),
            input_size: 224,
            resize: ResizePolicy::ShortSideCrop,
            short_side: None,
            filter: ResizeFilter::Bilinear,
            scale: default_scale(),
            mean,
            std,
            output: output.to_owned(),
            tokens_output: None,
            feature: FeatureSelect::Cls,
            dim,
            execution: Execution::Auto,
            auto: default_auto(),
            int8_path: Some(PathBuf::from(format!("{name}-int8.onnx"))),
        }
    }

    /// The same files, named `NAME-suffix` and run by `execution`.
    fn run_by(self, suffix: &str, execution: Execution) -> Self {
        ModelSpec {
            name: format!("{}-{suffix}", self.name),
            execution,
            ..self
        }
    }

    /// The same model with another feature selection (`--feature`).
    pub fn with_feature(mut self, feature: FeatureSelect) -> Self {
        self.feature = feature;
        self
    }

    /// The ONNX file this spec's engine runs (the int8 file for `cpu-int8`, else `path`), with a relative path
    /// resolved against the cache's models folder.
    pub fn resolved_path(&self) -> PathBuf {
        match (self.execution, self.resolved_int8_path()) {
            (Execution::CpuInt8, Some(int8)) => int8,
            _ => in_models_dir(&self.path),
        }
    }

    /// The int8 file, resolved like [`Self::resolved_path`], if the spec has one.
    pub fn resolved_int8_path(&self) -> Option<PathBuf> {
        self.int8_path.as_deref().map(in_models_dir)
    }

    /// The same model run by `engine`.
    pub fn with_engine(mut self, engine: Execution) -> Self {
        self.execution = engine;
        self
    }

    /// Name of the output tensor that the current feature selection reads.
    pub fn selected_output(&self) -> &str {
        match (&self.tokens_output, self.feature.uses_tokens()) {
            (Some(tokens), true) => tokens,
            _ => &self.output,
        }
    }

    /// The short side after scaling, before the centre crop.
    pub fn effective_short_side(&self) -> u32 {
        self.short_side.unwrap_or(self.input_size)
    }

    /// Checks the spec on its own, before any file is opened.
    pub fn validate(&self) -> Result<()> {
        let fail = |message: String| {
            Err(VisionError::InvalidSpec {
                model: self.name.clone(),
                message,
            })
        };
        if self.name.trim().is_empty() {
            return fail("`name` is empty".to_owned());
        }
        if self.path.as_os_str().is_empty() {
            return fail("`path` is empty".to_owned());
        }
        if self.input.is_empty() || self.output.is_empty() {
            return fail("`input` and `output` tensor names must not be empty".to_owned());
        }
        if !(1..=4096).contains(&self.input_size) {
            return fail(format!(
                "`input_size` {} is outside 1..=4096",
                self.input_size
            ));
        }
        if let Some(short) = self.short_side {
            if self.resize == ResizePolicy::Stretch {
                return fail(
                    "`short_side` only applies to resize = \"short-side-crop\"".to_owned(),
                );
            }
            if short < self.input_size {
                return fail(format!(
                    "`short_side` {short} is smaller than `input_size` {}; the centre crop would not fit",
                    self.input_size
                ));
            }
        }
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return fail(format!("`scale` {} must be a positive number", self.scale));
        }
        if self.mean.iter().any(|m| !m.is_finite()) {
            return fail(format!("`mean` {:?} must be finite", self.mean));
        }
        if self.std.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return fail(format!("`std` {:?} must be positive numbers", self.std));
        }
        if self.dim == 0 {
            return fail("`dim` must be at least 1".to_owned());
        }
        if matches!(&self.tokens_output, Some(t) if t.is_empty()) {
            return fail("`tokens_output` is empty".to_owned());
        }
        if self.execution == Execution::CpuInt8 && self.int8_path.is_none() {
            return fail("execution = \"cpu-int8\" needs `int8_path`, the int8 file".to_owned());
        }
        if matches!(&self.int8_path, Some(p) if p.as_os_str().is_empty()) {
            return fail("`int8_path` is empty".to_owned());
        }
        Ok(())
    }
}

fn in_models_dir(path: &std::path::Path) -> PathBuf {
    if path.is_absolute() {
        path.to_owned()
    } else {
        shared::paths::models_dir().join(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn feature_select_parses_and_prints() {
        for (text, want) in [
            ("cls", FeatureSelect::Cls),
            ("mean-patch", FeatureSelect::MeanPatch),
            ("token:0", FeatureSelect::Token(0)),
            ("token:12", FeatureSelect::Token(12)),
        ] {
            let got: FeatureSelect = text.parse().unwrap();
            assert_eq!(got, want);
            assert_eq!(got.to_string(), text);
        }
        assert!("token:-1".parse::<FeatureSelect>().is_err());
        assert!("avg"
            .parse::<FeatureSelect>()
            .unwrap_err()
            .contains("mean-patch"));
    }

    #[test]
    fn selected_output_follows_feature() {
        let spec = ModelSpec::dinov2_s14();
        assert_eq!(spec.selected_output(), "cls");
        assert_eq!(
            spec.clone()
                .with_feature(FeatureSelect::MeanPatch)
                .selected_output(),
            "tokens"
        );
        let lite = ModelSpec::efficientnet_lite0().with_feature(FeatureSelect::Token(0));
        assert_eq!(lite.selected_output(), "features");
    }

    #[test]
    fn validation_rejects_inconsistent_specs() {
        let base = ModelSpec::dinov2_s14();
        let cases = [
            ModelSpec {
                dim: 0,
                ..base.clone()
            },
            ModelSpec {
                input_size: 0,
                ..base.clone()
            },
            ModelSpec {
                short_side: Some(200),
                ..base.clone()
            },
            ModelSpec {
                resize: ResizePolicy::Stretch,
                short_side: Some(256),
                ..base.clone()
            },
            ModelSpec {
                scale: 0.0,
                ..base.clone()
            },
            ModelSpec {
                mean: [f32::NAN, 0.0, 0.0],
                ..base.clone()
            },
            ModelSpec {
                name: " ".into(),
                ..base.clone()
            },
        ];
        for spec in cases {
            assert!(
                matches!(spec.validate(), Err(VisionError::InvalidSpec { .. })),
                "{spec:?}"
            );
        }
    }
}
