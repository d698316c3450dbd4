//! The memories under test, seen through one small interface: teach a class, correct a class, ask.
//!
//! `paper` and `default` are the `memory` crate's own implementations (the agent's code, unchanged); `1nn` is
//! the plain baseline, written here so that it cannot drift with the memory crate: cosine similarity of the
//! same features, nearest stored key wins, never "no idea". The other variants are the memory crate's
//! configuration options (φ = 0.1, centring) that the evaluation measures before any becomes a default.

use std::collections::HashMap;
use std::fmt;
use std::str::FromStr;

use anyhow::{Context, Result};
use memory::{
    Answer, AssociationMemory, CosineConfig, MemoryConfig, NoIdea, NoIdeaRule, PaperConfig,
};

/// A memory the evaluation can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum MemoryChoice {
    /// Our memory with its default configuration.
    Default,
    /// The paper's memory, φ = 0.2, no threshold (the paper's settings).
    Paper,
    /// Plain cosine 1-nearest-neighbour.
    OneNn,
    /// Our memory without whitening (plain cosine on the features as they are).
    DefaultPlain,
    /// Our memory with `centre = true` and no whitening (subtract the mean of the stored keys).
    DefaultCentre,
    /// The paper's memory with φ = 0.1 (its later version: 32 names).
    PaperPhi01,
    /// Prototype: our memory on signed-square-rooted features (x → sign(x)·√|x|).
    DefaultSqrt,
    /// Prototype: our memory with a second key per name, the mirrored named image.
    DefaultFlip,
    /// Prototype: both of the above.
    DefaultSqrtFlip,
    /// Prototype: our memory's adaptive no-idea rule computed on Fisher-z (atanh) similarities.
    DefaultFisher,
    /// Prototype: no idea below the median similarity of a stored key to its nearest key of another name.
    DefaultNearestOther,
    /// Our memory with "no idea" off: its nearest key (after whitening) always named — the most any "no idea"
    /// rule on top of it can reach where every question is about a taught object.
    DefaultAlways,
}

impl MemoryChoice {
    /// All choices, in report order.
    pub const ALL: [MemoryChoice; 12] = [
        MemoryChoice::Default,
        MemoryChoice::Paper,
        MemoryChoice::OneNn,
        MemoryChoice::DefaultPlain,
        MemoryChoice::DefaultCentre,
        MemoryChoice::PaperPhi01,
        MemoryChoice::DefaultSqrt,
        MemoryChoice::DefaultFlip,
        MemoryChoice::DefaultSqrtFlip,
        MemoryChoice::DefaultFisher,
        MemoryChoice::DefaultNearestOther,
        MemoryChoice::DefaultAlways,
    ];

    /// The name used on the command line, in tables and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            MemoryChoice::Default => "default",
            MemoryChoice::Paper => "paper",
            MemoryChoice::OneNn => "1nn",
            MemoryChoice::DefaultPlain => "default-plain",
            MemoryChoice::DefaultCentre => "default-centre",
            MemoryChoice::PaperPhi01 => "paper-phi0.1",
            MemoryChoice::DefaultSqrt => "default-sqrt",
            MemoryChoice::DefaultFlip => "default-flip",
            MemoryChoice::DefaultSqrtFlip => "default-sqrt-flip",
            MemoryChoice::DefaultFisher => "default-fisher",
            MemoryChoice::DefaultNearestOther => "default-nearest-other",
            MemoryChoice::DefaultAlways => "default-always",
        }
    }

    /// Whether a named image also teaches its mirror image as a second key.
    pub fn teaches_mirror(self) -> bool {
        matches!(
            self,
            MemoryChoice::DefaultFlip | MemoryChoice::DefaultSqrtFlip
        )
    }

    /// What it is, for the report.
    pub fn describe(self) -> &'static str {
        match self {
            MemoryChoice::Default => {
                "memory crate `default` (cosine after shrinkage whitening λ = 0.5, no-idea threshold α = 0.05 bounded to refuse ≤ β = 0.1 of taught objects)"
            }
            MemoryChoice::DefaultPlain => "memory crate `default` with `whiten` off (plain cosine)",
            MemoryChoice::Paper => "memory crate `paper` (φ = 0.2, no threshold: 16 names decodable)",
            MemoryChoice::OneNn => "plain cosine 1-nearest-neighbour, never says no idea",
            MemoryChoice::DefaultCentre => {
                "memory crate `default` with `whiten` off and `centre = true`"
            }
            MemoryChoice::PaperPhi01 => "memory crate `paper` with φ = 0.1 (32 names decodable)",
            MemoryChoice::DefaultSqrt => {
                "prototype: `default` on signed square roots of the features, sign(x)·√|x|"
            }
            MemoryChoice::DefaultFlip => {
                "prototype: `default`, each naming also teaches the mirrored image (2 keys per name)"
            }
            MemoryChoice::DefaultSqrtFlip => "prototype: `default-sqrt` and `default-flip` together",
            MemoryChoice::DefaultFisher => {
                "prototype: `default`'s rule (median + z·MAD, α = 0.05) on atanh of the similarities"
            }
            MemoryChoice::DefaultNearestOther => {
                "prototype: no idea below the median of each key's similarity to its nearest other-name key"
            }
            MemoryChoice::DefaultAlways => {
                "memory crate `default` with `no_idea` off: the nearest key after whitening, always named"
            }
        }
    }

    /// A fresh, empty memory of this kind for features of `dim` floats.
    pub fn build(self, dim: usize) -> Result<Box<dyn Judge>> {
        let config = match self {
            MemoryChoice::OneNn => return Ok(Box::new(NearestNeighbour::new(dim))),
            MemoryChoice::Default | MemoryChoice::DefaultFlip => {
                MemoryConfig::Default(CosineConfig::default())
            }
            MemoryChoice::DefaultFisher | MemoryChoice::DefaultNearestOther => {
                let config = CosineConfig {
                    no_idea: NoIdeaRule::Off,
                    ..CosineConfig::default()
                };
                let memory = MemoryConfig::Default(config).build_empty(dim)?;
                let rule = if self == MemoryChoice::DefaultFisher {
                    Rule::Fisher
                } else {
                    Rule::NearestOther
                };
                return Ok(Box::new(Calibrated::new(Crate::new(memory), dim, rule)));
            }
            MemoryChoice::DefaultSqrt | MemoryChoice::DefaultSqrtFlip => {
                let memory = MemoryConfig::Default(CosineConfig::default()).build_empty(dim)?;
                return Ok(Box::new(SignedSqrt(Crate::new(memory))));
            }
            MemoryChoice::DefaultPlain => MemoryConfig::Default(CosineConfig {
                whiten: None,
                ..CosineConfig::default()
            }),
            MemoryChoice::DefaultCentre => MemoryConfig::Default(CosineConfig {
                centre: true,
                whiten: None,
                ..CosineConfig::default()
            }),
            MemoryChoice::DefaultAlways => MemoryConfig::Default(CosineConfig {
                no_idea: NoIdeaRule::Off,
                ..CosineConfig::default()
            }),
            MemoryChoice::Paper => MemoryConfig::Paper(PaperConfig::default()),
            MemoryChoice::PaperPhi01 => MemoryConfig::Paper(PaperConfig {
                phi: 0.1,
                ..PaperConfig::default()
            }),
        };
        let memory = config
            .build_empty(dim)
            .with_context(|| format!("cannot build memory `{}`", self.name()))?;
        Ok(Box::new(Crate::new(memory)))
    }
}

impl fmt::Display for MemoryChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for MemoryChoice {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        MemoryChoice::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| {
                let known: Vec<&str> = MemoryChoice::ALL.iter().map(|c| c.name()).collect();
                format!("unknown memory `{s}`; known: {}", known.join(", "))
            })
    }
}

/// What a memory said about one image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reply {
    /// The class it named, `None` for "I have no idea".
    pub answer: Option<usize>,
    /// The class it would have named without its no-idea threshold (`None` when it has no name at all, e.g.
    /// the paper's decoded index is outside the vocabulary).
    pub nearest: Option<usize>,
    /// Its confidence in its own units (higher = surer); −∞ when it has none.
    pub confidence: f32,
}

/// A memory under test; classes are indices, names are the memory's business.
pub trait Judge {
    /// "This is a `class`."
    fn teach(&mut self, class: usize, name: &str, feature: &[f32]) -> Result<()>;
    /// "No, this is a `class`."
    fn correct(&mut self, class: usize, name: &str, feature: &[f32]) -> Result<()>;
    /// "What is this?"
    fn ask(&self, feature: &[f32]) -> Result<Reply>;
}

/// A memory of the `memory` crate, used exactly as the controller uses it.
struct Crate {
    memory: Box<dyn AssociationMemory>,
    names: Vec<usize>,
    index: HashMap<String, usize>,
}

impl Crate {
    fn new(memory: Box<dyn AssociationMemory>) -> Self {
        Crate {
            memory,
            names: Vec::new(),
            index: HashMap::new(),
        }
    }

    fn remember(&mut self, class: usize, name: &str) {
        if self.index.insert(name.to_owned(), class).is_none() {
            self.names.push(class);
        }
    }

    fn class_of(&self, name: &str) -> Option<usize> {
        self.index.get(name).copied()
    }
}

impl Judge for Crate {
    fn teach(&mut self, class: usize, name: &str, feature: &[f32]) -> Result<()> {
        self.remember(class, name);
        self.memory
            .teach(name, feature)
            .with_context(|| format!("teaching `{name}`"))
    }

    fn correct(&mut self, class: usize, name: &str, feature: &[f32]) -> Result<()> {
        self.remember(class, name);
        self.memory
            .correct(name, feature)
            .with_context(|| format!("correcting to `{name}`"))
    }

    fn ask(&self, feature: &[f32]) -> Result<Reply> {
        let answer = self.memory.ask(feature).context("asking the memory")?;
        Ok(match answer {
            Answer::Name { name, confidence } => {
                let class = self.class_of(&name);
                Reply {
                    answer: class,
                    nearest: class,
                    confidence,
                }
            }
            Answer::NoIdea { reason } => match reason {
                NoIdea::Empty => Reply {
                    answer: None,
                    nearest: None,
                    confidence: f32::NEG_INFINITY,
                },
                NoIdea::OutsideVocabulary { confidence, .. } => Reply {
                    answer: None,
                    nearest: None,
                    confidence,
                },
                NoIdea::BelowThreshold {
                    nearest,
                    confidence,
                    ..
                } => Reply {
                    answer: None,
                    nearest: self.class_of(&nearest),
                    confidence,
                },
            },
        })
    }
}

/// A memory fed signed square roots of the features: a power normalisation that damps the few large
/// activations dominating a cosine (known from image retrieval as the Hellinger / "root" kernel).
struct SignedSqrt(Crate);

fn signed_sqrt(feature: &[f32]) -> Vec<f32> {
    feature
        .iter()
        .map(|x| x.signum() * x.abs().sqrt())
        .collect()
}

impl Judge for SignedSqrt {
    fn teach(&mut self, class: usize, name: &str, feature: &[f32]) -> Result<()> {
        self.0.teach(class, name, &signed_sqrt(feature))
    }

    fn correct(&mut self, class: usize, name: &str, feature: &[f32]) -> Result<()> {
        self.0.correct(class, name, &signed_sqrt(feature))
    }

    fn ask(&self, feature: &[f32]) -> Result<Reply> {
        self.0.ask(&signed_sqrt(feature))
    }
}

/// How a prototype threshold is derived from the stored keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rule {
    /// μ + z·σ (median, scaled MAD) of atanh(similarity) between keys of different names, mapped back
    /// with tanh, z for the maximum over m names at α = 0.05 (the memory crate's rule, on a scale where a
    /// normal model fits a bounded similarity and the threshold can never exceed 1).
    Fisher,
    /// Median over keys of the similarity to the most similar key of another name: the empirical "best
    /// match of a different object", without a distribution model.
    NearestOther,
}

/// Keys sampled for a prototype threshold, as in the memory crate.
const SAMPLE: usize = 256;

/// Our memory (without its own threshold) plus a prototype no-idea threshold.
struct Calibrated {
    inner: Crate,
    dim: usize,
    rule: Rule,
    rows: Vec<f32>,
    labels: Vec<usize>,
    threshold: f32,
}

impl Calibrated {
    fn new(inner: Crate, dim: usize, rule: Rule) -> Self {
        Calibrated {
            inner,
            dim,
            rule,
            rows: Vec::new(),
            labels: Vec::new(),
            threshold: f32::NEG_INFINITY,
        }
    }

    fn add(&mut self, class: usize, feature: &[f32]) {
        self.rows.extend(unit(feature));
        self.labels.push(class);
        self.threshold = self.derive().unwrap_or(f32::NEG_INFINITY);
    }

    fn derive(&self) -> Option<f32> {
        let len = self.labels.len();
        let sample: Vec<usize> = (0..len.min(SAMPLE))
            .map(|t| t * len / len.min(SAMPLE))
            .collect();
        let row = |j: usize| &self.rows[j * self.dim..(j + 1) * self.dim];
        let sim = |a: usize, b: usize| -> f64 {
            row(a).iter().zip(row(b)).map(|(x, y)| x * y).sum::<f32>() as f64
        };
        let mut names: Vec<usize> = self.labels.clone();
        names.sort_unstable();
        names.dedup();
        if names.len() < 2 {
            return None;
        }
        let mut values = Vec::new();
        match self.rule {
            Rule::Fisher => {
                for (i, &a) in sample.iter().enumerate() {
                    for &b in &sample[i + 1..] {
                        if self.labels[a] != self.labels[b] {
                            values.push(sim(a, b).clamp(-0.999_999, 0.999_999).atanh());
                        }
                    }
                }
                let centre = stats::median(&values)?;
                let sd = stats::scaled_mad(&values)?;
                let tail = -((0.95f64).ln() / names.len() as f64).exp_m1();
                Some((centre + stats::normal_quantile(1.0 - tail) * sd).tanh() as f32)
            }
            Rule::NearestOther => {
                for &a in &sample {
                    let best = (0..len)
                        .filter(|&b| self.labels[b] != self.labels[a])
                        .map(|b| sim(a, b))
                        .fold(f64::NEG_INFINITY, f64::max);
                    values.push(best);
                }
                stats::median(&values).map(|m| m as f32)
            }
        }
    }
}

impl Judge for Calibrated {
    fn teach(&mut self, class: usize, name: &str, feature: &[f32]) -> Result<()> {
        self.inner.teach(class, name, feature)?;
        self.add(class, feature);
        Ok(())
    }

    fn correct(&mut self, class: usize, name: &str, feature: &[f32]) -> Result<()> {
        self.inner.correct(class, name, feature)?;
        self.add(class, feature);
        Ok(())
    }

    fn ask(&self, feature: &[f32]) -> Result<Reply> {
        let mut reply = self.inner.ask(feature)?;
        if reply.confidence < self.threshold {
            reply.answer = None;
        }
        Ok(reply)
    }
}

/// The baseline: cosine similarity with every stored key, the most similar wins (the newest on a tie).
pub struct NearestNeighbour {
    dim: usize,
    rows: Vec<f32>,
    labels: Vec<usize>,
}

impl NearestNeighbour {
    /// An empty baseline for features of `dim` floats.
    pub fn new(dim: usize) -> Self {
        NearestNeighbour {
            dim,
            rows: Vec::new(),
            labels: Vec::new(),
        }
    }

    fn add(&mut self, class: usize, feature: &[f32]) -> Result<()> {
        anyhow::ensure!(
            feature.len() == self.dim,
            "feature has {} values, expected {}",
            feature.len(),
            self.dim
        );
        self.rows.extend(unit(feature));
        self.labels.push(class);
        Ok(())
    }
}

impl Judge for NearestNeighbour {
    fn teach(&mut self, class: usize, _name: &str, feature: &[f32]) -> Result<()> {
        self.add(class, feature)
    }

    fn correct(&mut self, class: usize, _name: &str, feature: &[f32]) -> Result<()> {
        self.add(class, feature)
    }

    fn ask(&self, feature: &[f32]) -> Result<Reply> {
        let q = unit(feature);
        let mut best = None;
        let mut best_sim = f32::NEG_INFINITY;
        for (row, &label) in self.rows.chunks_exact(self.dim).zip(&self.labels) {
            let sim: f32 = row.iter().zip(&q).map(|(a, b)| a * b).sum();
            if sim >= best_sim {
                best_sim = sim;
                best = Some(label);
            }
        }
        Ok(Reply {
            answer: best,
            nearest: best,
            confidence: best_sim,
        })
    }
}

/// `v / |v|`; a zero vector stays zero.
pub fn unit(v: &[f32]) -> Vec<f32> {
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    let scale = if norm > 0.0 { 1.0 / norm } else { 0.0 };
    v.iter().map(|x| x * scale).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_choice_builds_and_names_what_it_was_taught() {
        for choice in MemoryChoice::ALL {
            assert_eq!(choice.name().parse::<MemoryChoice>().unwrap(), choice);
            let mut judge = choice.build(3).unwrap();
            judge.teach(7, "cup", &[10.0, 0.0, 0.0]).unwrap();
            judge.teach(2, "pen", &[0.0, 10.0, 0.0]).unwrap();
            judge.teach(4, "box", &[0.0, 0.0, 10.0]).unwrap();
            let reply = judge.ask(&[9.0, 1.0, 0.5]).unwrap();
            assert_eq!(reply.nearest, Some(7), "{choice}");
            judge.correct(2, "pen", &[9.0, 1.0, 0.5]).unwrap();
            let corrected = judge.ask(&[9.0, 1.0, 0.5]).unwrap().nearest;
            // The paper's memory weighs raw dot products: the longer `cup` key still outweighs the correction.
            let want = if matches!(choice, MemoryChoice::Paper | MemoryChoice::PaperPhi01) {
                7
            } else {
                2
            };
            assert_eq!(corrected, Some(want), "{choice}");
        }
        assert!("nope".parse::<MemoryChoice>().unwrap_err().contains("1nn"));
    }

    #[test]
    fn default_always_names_the_nearest_key_where_default_has_no_idea() {
        let (mut default, mut always) = (
            MemoryChoice::Default.build(3).unwrap(),
            MemoryChoice::DefaultAlways.build(3).unwrap(),
        );
        for judge in [&mut default, &mut always] {
            judge.teach(0, "cup", &[1.0, 0.1, 0.0]).unwrap();
            judge.teach(1, "pen", &[0.1, 1.0, 0.0]).unwrap();
        }
        // Far from both keys (cosine ≈ 0.1): below any calibrated threshold.
        let far = [0.1, 0.0, 1.0];
        let (d, a) = (default.ask(&far).unwrap(), always.ask(&far).unwrap());
        assert_eq!(d.answer, None, "default has no idea: {d:?}");
        assert_eq!(
            a.answer, d.nearest,
            "default-always says what default would have"
        );
        assert!(a.answer.is_some());
    }
}
