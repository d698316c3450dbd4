//! The set of vision models selectable by name: the built-in specs, plus the `[[model]]` tables of a TOML file
//! (config/models.toml documents the fields), which add models or replace built-ins of the same name.

use std::path::Path;

use serde::Deserialize;

use crate::error::{Result, VisionError};
use crate::model_spec::ModelSpec;

/// The set of models that can be selected by name: the built-ins plus any loaded from TOML.
#[derive(Debug, Clone)]
pub struct ModelRegistry {
    specs: Vec<ModelSpec>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RegistryFile {
    #[serde(default)]
    model: Vec<ModelSpec>,
}

impl Default for ModelRegistry {
    fn default() -> Self {
        Self::builtin()
    }
}

impl ModelRegistry {
    /// The models `scripts/fetch-models` provides: each file with every feature choice it ships, and the int8
    /// and bf16 variants of the two first backbones.
    pub fn builtin() -> Self {
        let mut specs = vec![
            ModelSpec::dinov2_s14(),
            ModelSpec::dinov2_s14_int8(),
            ModelSpec::dinov2_s14_bf16(),
        ];
        specs.extend(ModelSpec::dinov2_s14_layers());
        specs.push(ModelSpec::efficientnet_lite0_int8());
        specs.push(ModelSpec::efficientnet_lite0_bf16());
        for cnn in [
            ModelSpec::efficientnet_lite0(),
            ModelSpec::efficientnet_lite1(),
            ModelSpec::efficientnet_lite2(),
            ModelSpec::mobilenetv2(),
        ] {
            specs.extend(ModelSpec::cnn_features(cnn));
        }
        ModelRegistry { specs }
    }

    /// The built-ins, with the `[[model]]` tables of a TOML file added or replacing those of the same name.
    pub fn with_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| VisionError::Config {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        let mut registry = Self::builtin();
        let added = registry
            .add_toml(&text)
            .map_err(|message| VisionError::Config {
                path: path.to_owned(),
                message,
            })?;
        if added.is_empty() {
            return Err(VisionError::Config {
                path: path.to_owned(),
                message: "no `[[model]]` table in the file".to_owned(),
            });
        }
        Ok(registry)
    }

    /// Adds the `[[model]]` tables of a TOML text; returns their names in file order. Specs are validated.
    pub fn add_toml(&mut self, text: &str) -> Result<Vec<String>, String> {
        let file: RegistryFile = toml::from_str(text).map_err(|e| e.to_string())?;
        let mut names = Vec::with_capacity(file.model.len());
        for spec in file.model {
            spec.validate().map_err(|e| e.to_string())?;
            if names.contains(&spec.name) {
                return Err(format!("model `{}` is defined twice", spec.name));
            }
            names.push(spec.name.clone());
            self.insert(spec);
        }
        Ok(names)
    }

    /// Adds a spec, replacing one with the same name.
    pub fn insert(&mut self, spec: ModelSpec) {
        match self.specs.iter_mut().find(|s| s.name == spec.name) {
            Some(slot) => *slot = spec,
            None => self.specs.push(spec),
        }
    }

    /// The spec called `name`.
    pub fn get(&self, name: &str) -> Result<&ModelSpec> {
        self.specs
            .iter()
            .find(|s| s.name == name)
            .ok_or_else(|| VisionError::UnknownModel {
                name: name.to_owned(),
                known: self.names().join(", "),
            })
    }

    /// The spec a selector names: `NAME` (the model with its own engine, `auto` for the built-ins) or
    /// `NAME@ENGINE` (the same model run by `cpu`, `cpu-int8`, `openvino-bf16`, `openvino-f32` or `auto`).
    pub fn select(&self, selector: &str) -> Result<ModelSpec> {
        let (name, engine) = match selector.rsplit_once('@') {
            Some((name, engine)) => {
                let engine = engine.parse().map_err(|message| VisionError::InvalidSpec {
                    model: name.to_owned(),
                    message,
                })?;
                (name, Some(engine))
            }
            None => (selector, None),
        };
        let spec = self.get(name)?.clone();
        let spec = match engine {
            Some(engine) => spec.with_engine(engine),
            None => spec,
        };
        spec.validate()?;
        Ok(spec)
    }

    /// Names of all known models.
    pub fn names(&self) -> Vec<&str> {
        self.specs.iter().map(|s| s.name.as_str()).collect()
    }

    /// All known specs.
    pub fn specs(&self) -> &[ModelSpec] {
        &self.specs
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;
    use crate::model_spec::{Execution, FeatureSelect, ResizeFilter, DEFAULT_MODEL};

    #[test]
    fn builtins_are_valid() {
        for spec in ModelRegistry::builtin().specs() {
            spec.validate().unwrap();
        }
        assert_eq!(
            ModelRegistry::builtin().get(DEFAULT_MODEL).unwrap().dim,
            384
        );
    }

    #[test]
    fn every_builtin_file_offers_its_feature_choices_by_name() {
        let registry = ModelRegistry::builtin();
        for name in [
            "efficientnet-lite0",
            "efficientnet-lite1",
            "efficientnet-lite2",
            "mobilenetv2",
        ] {
            let base = registry.get(name).unwrap();
            for (suffix, dim) in [("gem", 1280), ("384", 384), ("gem-384", 384)] {
                let variant = registry.get(&format!("{name}-{suffix}")).unwrap();
                assert_eq!(variant.dim, dim, "{name}-{suffix}");
                assert_eq!(
                    (&variant.path, variant.input_size),
                    (&base.path, base.input_size)
                );
                assert_eq!(variant.int8_path, None, "{name}-{suffix}");
            }
        }
        assert_eq!(registry.get("efficientnet-lite2").unwrap().input_size, 260);
        let cat = registry.get("dinov2-s14-cat8-11").unwrap();
        assert_eq!((cat.output.as_str(), cat.dim), ("cls_cat8_11", 1536));
        assert_eq!(registry.get("dinov2-s14-cat8-11-384").unwrap().dim, 384);
        let mut names = registry.names();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), registry.names().len(), "a built-in name twice");
    }

    #[test]
    fn toml_adds_and_replaces_models() {
        let mut registry = ModelRegistry::builtin();
        let names = registry
            .add_toml(
                r#"
                [[model]]
                name = "dino-vits16"
                path = "/opt/dino.onnx"
                mean = [0.485, 0.456, 0.406]
                std = [0.229, 0.224, 0.225]
                output = "last_hidden_state"
                feature = "token:0"
                short_side = 256
                filter = "bicubic"
                dim = 384

                # A built-in model replaced: another file, another engine.
                [[model]]
                name = "efficientnet-lite0"
                path = "elsewhere.onnx"
                execution = "openvino-bf16"
                output = "features"
                dim = 1280
                mean = [0.5, 0.5, 0.5]
                std = [0.5, 0.5, 0.5]
                "#,
            )
            .unwrap();
        assert_eq!(names, ["dino-vits16", "efficientnet-lite0"]);
        let dino = registry.get("dino-vits16").unwrap();
        assert_eq!(dino.input, "input_image");
        assert_eq!(dino.input_size, 224);
        assert_eq!(dino.effective_short_side(), 256);
        assert_eq!(dino.feature, FeatureSelect::Token(0));
        assert_eq!(dino.filter, ResizeFilter::Bicubic);
        assert_eq!(dino.resolved_path(), PathBuf::from("/opt/dino.onnx"));
        let lite = registry.get("efficientnet-lite0").unwrap();
        assert_eq!(
            lite.resolved_path(),
            shared::paths::models_dir().join("elsewhere.onnx")
        );
        assert_eq!(dino.execution, Execution::Auto);
        assert_eq!(lite.execution, Execution::OpenvinoBf16);
        assert_eq!(
            registry.names().len(),
            ModelRegistry::builtin().names().len() + 1
        );
    }

    #[test]
    fn a_selector_may_name_the_engine() {
        let registry = ModelRegistry::builtin();
        assert_eq!(
            registry.select("dinov2-s14").unwrap().execution,
            Execution::Auto
        );
        let pinned = registry.select("dinov2-s14@openvino-bf16").unwrap();
        assert_eq!(
            (pinned.name.as_str(), pinned.execution),
            ("dinov2-s14", Execution::OpenvinoBf16)
        );
        assert_eq!(
            registry.select("dinov2-s14-bf16@auto").unwrap().execution,
            Execution::Auto
        );
        let int8 = registry.select("efficientnet-lite0@cpu-int8").unwrap();
        assert!(int8
            .resolved_path()
            .ends_with("efficientnet-lite0-int8.onnx"));
        let err = registry.select("dinov2-s14@gpu").unwrap_err().to_string();
        assert!(
            err.contains("gpu") && err.contains("openvino-bf16"),
            "{err}"
        );
        assert!(registry.select("nope@cpu").is_err());
    }

    #[test]
    fn config_file_repeats_the_builtins() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../config/models.toml");
        let from_file = ModelRegistry::with_file(&path).unwrap();
        // Every table of the file repeats its built-in exactly (the file may leave a built-in out).
        let builtin = ModelRegistry::builtin();
        for spec in from_file.specs() {
            assert_eq!(Some(spec), builtin.get(&spec.name).ok(), "{}", spec.name);
        }
        assert_eq!(from_file.specs().len(), builtin.specs().len());
    }

    #[test]
    fn toml_errors_are_reported() {
        let mut registry = ModelRegistry::builtin();
        let unknown_field = registry
            .add_toml("[[model]]\nname='a'\npath='a.onnx'\nmean=[0,0,0]\nstd=[1,1,1]\noutput='o'\ndim=3\nsize=2\n")
            .unwrap_err();
        assert!(unknown_field.contains("size"), "{unknown_field}");
        let bad_feature = registry
            .add_toml("[[model]]\nname='a'\npath='a.onnx'\nmean=[0,0,0]\nstd=[1,1,1]\noutput='o'\ndim=3\nfeature='max'\n")
            .unwrap_err();
        assert!(bad_feature.contains("max"), "{bad_feature}");
        let zero_std = registry
            .add_toml("[[model]]\nname='a'\npath='a.onnx'\nmean=[0,0,0]\nstd=[1,0,1]\noutput='o'\ndim=3\n")
            .unwrap_err();
        assert!(zero_std.contains("std"), "{zero_std}");
        let err = registry.get("nope").unwrap_err().to_string();
        assert!(
            err.contains("dinov2-s14") && err.contains("efficientnet-lite0"),
            "{err}"
        );
    }
}
