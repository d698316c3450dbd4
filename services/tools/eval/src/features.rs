//! Feature vectors of image files through the `vision` crate (the agent's own code), computed once and cached.
//!
//! One file per (image, model, feature choice): `CACHE/<model>/<feature>/<hash>.f32`. The hash covers the
//! image file's content (SHA-256) and size, the model file's size and modification time, the engine that runs
//! it here and the whole model spec (preprocessing included), so a changed image, model or setting is computed again, while a data set that
//! was copied, moved or unpacked again (new paths, new modification times) is still found. The file repeats the
//! text that was hashed, so a hash collision of the file name reads as a miss, never as another image's
//! feature.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use sha2::{Digest, Sha256};
use vision::{Embedder, EmbedderOptions, ModelSpec, RgbImage, VisionError};

const MAGIC: &[u8; 8] = b"WITFEAT1";

/// Features of one model and feature choice, from the cache or the model.
pub struct FeatureSource {
    spec: ModelSpec,
    /// The engine `auto` takes on this CPU: bf16 features differ from fp32 ones by rounding, so it is part of
    /// the key. (A load that falls back further, which is rare, writes under this key all the same.)
    engine: vision::Execution,
    dir: PathBuf,
    model_stamp: String,
    embedder: Option<Embedder>,
    known: HashMap<PathBuf, Vec<f32>>,
    unreadable: HashMap<PathBuf, String>,
    /// Images embedded by the model in this run (cache misses).
    pub computed: usize,
    /// Images found in the cache.
    pub cached: usize,
}

impl FeatureSource {
    /// Features of `spec`, cached under `cache_root`.
    pub fn new(spec: ModelSpec, cache_root: &Path) -> Result<Self> {
        let dir = cache_root
            .join(sanitize(&spec.name))
            .join(sanitize(&spec.feature.to_string()));
        let engine = vision::engine::preferred(&spec, &vision::CpuFeatures::detect());
        let path = spec.clone().with_engine(engine).resolved_path();
        let mut source = FeatureSource {
            engine,
            model_stamp: String::new(),
            dir,
            embedder: None,
            known: HashMap::new(),
            unreadable: HashMap::new(),
            computed: 0,
            cached: 0,
            spec,
        };
        match std::fs::metadata(&path) {
            Ok(meta) => source.model_stamp = format!("{}|{}", meta.len(), mtime_ns(&meta)),
            // Loading gives the vision crate's own message (which script fetches the model).
            Err(_) => {
                source.embedder()?;
            }
        }
        Ok(source)
    }

    /// The model spec.
    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    fn embedder(&mut self) -> Result<&mut Embedder> {
        if self.embedder.is_none() {
            let options = EmbedderOptions {
                // Other programs share this small machine; idle threads should not spin.
                spinning: false,
                ..EmbedderOptions::default()
            };
            let embedder = Embedder::load(self.spec.clone(), &options)
                .with_context(|| format!("cannot load vision model `{}`", self.spec.name))?;
            self.embedder = Some(embedder);
        }
        self.embedder
            .as_mut()
            .context("vision model was not loaded")
    }

    /// Makes sure the features of `paths` are known, computing the missing ones with a progress bar.
    pub fn prepare(&mut self, paths: &[&Path]) -> Result<()> {
        let mut missing = Vec::new();
        for &path in paths {
            if self.known.contains_key(path) || self.unreadable.contains_key(path) {
                continue;
            }
            // The key reads and hashes the whole file: once per image, for the lookup and the write after a miss.
            let key = self.key(path);
            match key.as_deref().and_then(|k| self.read_file(k)) {
                Some(feature) => {
                    self.cached += 1;
                    self.known.insert(path.to_owned(), feature);
                }
                None => missing.push((path, key)),
            }
        }
        if missing.is_empty() {
            return Ok(());
        }
        let bar = ProgressBar::new(missing.len() as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{msg} [{bar:30}] {pos}/{len} images, {per_sec}, eta {eta}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        bar.set_message(format!("{} {}", self.spec.name, self.spec.feature));
        for (path, key) in missing {
            self.compute(path, key.as_deref())?;
            bar.inc(1);
        }
        bar.finish_and_clear();
        Ok(())
    }

    /// The feature of `path`, `None` when the image cannot be read (the reason is kept for the report).
    pub fn get(&mut self, path: &Path) -> Result<Option<&[f32]>> {
        self.prepare(&[path])?;
        Ok(self.known.get(path).map(Vec::as_slice))
    }

    /// The feature of `path` mirrored left to right (computed on demand, cached like the others); `None` when
    /// the image cannot be read.
    pub fn mirrored(&mut self, path: &Path) -> Result<Option<Vec<f32>>> {
        let Some(key) = self.key(path).map(|k| format!("{k}|mirrored")) else {
            return Ok(None);
        };
        if let Some(f) = self.read_file(&key) {
            return Ok(Some(f));
        }
        let Ok(mut image) = RgbImage::open(path) else {
            return Ok(None);
        };
        let row = image.width as usize * 3;
        for line in image.data.chunks_exact_mut(row) {
            let pixels: Vec<[u8; 3]> = line
                .chunks_exact(3)
                .rev()
                .map(|p| [p[0], p[1], p[2]])
                .collect();
            line.copy_from_slice(pixels.as_flattened());
        }
        let feature = self
            .embedder()?
            .embed_rgb(&image.data, image.width, image.height)
            .with_context(|| format!("embedding {} mirrored", path.display()))?;
        if let Err(e) = self.write_file(&key, &feature) {
            tracing::warn!(path = %path.display(), error = %e, "cannot cache feature; continuing without");
        }
        Ok(Some(feature))
    }

    /// Images that could not be read, with the reason, sorted by path.
    pub fn unreadable(&self) -> Vec<(PathBuf, String)> {
        let mut list: Vec<_> = self
            .unreadable
            .iter()
            .map(|(p, m)| (p.clone(), m.clone()))
            .collect();
        list.sort();
        list
    }

    /// Embeds `path` and caches its feature under `key` (none: the file could not be read for its key).
    fn compute(&mut self, path: &Path, key: Option<&str>) -> Result<()> {
        let image = match RgbImage::open(path) {
            Ok(image) => image,
            Err(e) => return self.skip(path, e),
        };
        let result = self
            .embedder()?
            .embed_rgb(&image.data, image.width, image.height);
        let feature = match result {
            Ok(f) => f,
            Err(e @ VisionError::InvalidFrame(_)) => return self.skip(path, e),
            Err(e) => return Err(e).with_context(|| format!("embedding {}", path.display())),
        };
        if let Some(Err(e)) = key.map(|k| self.write_file(k, &feature)) {
            tracing::warn!(path = %path.display(), error = %e, "cannot cache feature; continuing without");
        }
        self.computed += 1;
        self.known.insert(path.to_owned(), feature);
        Ok(())
    }

    fn skip(&mut self, path: &Path, error: VisionError) -> Result<()> {
        tracing::warn!(path = %path.display(), error = %error, "unreadable image skipped");
        self.unreadable.insert(path.to_owned(), error.to_string());
        Ok(())
    }

    /// The text hashed for the cache file of `path`, or `None` when the file cannot be read.
    fn key(&self, path: &Path) -> Option<String> {
        let bytes = std::fs::read(path).ok()?;
        let digest = Sha256::digest(&bytes);
        let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
        Some(format!(
            "sha256:{hex}|{}|{}|{}|{}|{}",
            bytes.len(),
            self.spec.name,
            self.engine,
            self.model_stamp,
            format_args!("{:?}", self.spec),
        ))
    }

    fn cache_file(&self, key: &str) -> PathBuf {
        self.dir.join(format!("{:016x}.f32", fnv1a(key.as_bytes())))
    }

    fn read_file(&self, key: &str) -> Option<Vec<f32>> {
        let bytes = std::fs::read(self.cache_file(key)).ok()?;
        decode(&bytes, key, self.spec.dim)
    }

    fn write_file(&self, key: &str, feature: &[f32]) -> Result<()> {
        std::fs::create_dir_all(&self.dir)
            .with_context(|| format!("cannot create {}", self.dir.display()))?;
        let file = self.cache_file(key);
        let tmp = file.with_extension(format!("tmp{}", std::process::id()));
        let mut out = std::fs::File::create(&tmp)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        out.write_all(&encode(key, feature))?;
        drop(out);
        std::fs::rename(&tmp, &file).with_context(|| format!("cannot write {}", file.display()))?;
        Ok(())
    }
}

fn encode(key: &str, feature: &[f32]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(16 + key.len() + feature.len() * 4);
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&(key.len() as u32).to_le_bytes());
    bytes.extend_from_slice(&(feature.len() as u32).to_le_bytes());
    bytes.extend_from_slice(key.as_bytes());
    for x in feature {
        bytes.extend_from_slice(&x.to_le_bytes());
    }
    bytes
}

/// The feature in a cache file, if the file is whole and was written for `key` with `dim` floats.
fn decode(bytes: &[u8], key: &str, dim: usize) -> Option<Vec<f32>> {
    let rest = bytes.strip_prefix(MAGIC.as_slice())?;
    let key_len = u32::from_le_bytes(rest.get(0..4)?.try_into().ok()?) as usize;
    let len = u32::from_le_bytes(rest.get(4..8)?.try_into().ok()?) as usize;
    let rest = &rest[8..];
    if len != dim || rest.get(..key_len)? != key.as_bytes() || rest.len() != key_len + 4 * len {
        return None;
    }
    let feature: Vec<f32> = rest[key_len..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    feature.iter().all(|x| x.is_finite()).then_some(feature)
}

fn mtime_ns(meta: &std::fs::Metadata) -> u128 {
    meta.modified()
        .ok()
        .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos())
}

/// FNV-1a, 64 bits: stable across Rust versions (unlike `DefaultHasher`), enough to spread file names.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cache_files_round_trip_and_refuse_other_keys() {
        let feature = [1.0f32, -2.5, 3.25];
        let bytes = encode("a|b", &feature);
        assert_eq!(decode(&bytes, "a|b", 3).unwrap(), feature);
        assert!(decode(&bytes, "a|c", 3).is_none());
        assert!(decode(&bytes, "a|b", 4).is_none());
        assert!(decode(&bytes[..bytes.len() - 1], "a|b", 3).is_none());
        assert!(decode(b"junk", "a|b", 3).is_none());
        assert_ne!(fnv1a(b"a"), fnv1a(b"b"));
        assert_eq!(sanitize("token:3"), "token_3");
    }
}
