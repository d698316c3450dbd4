//! Which engine runs a model on this machine: what the CPU can do, which engines are available and why not, and
//! the order `auto` tries them in.
//!
//! A choice that is right on one CPU must not be the only path: bfloat16 through OpenVINO is two to three times
//! faster where the CPU has AMX or AVX-512 BF16 and unusable elsewhere (the plugin offers no CPU device on an AMD
//! EPYC), and an int8 file whose u8·s8 kernels saturate on a CPU without VNNI is no longer the model it was
//! checked as. So an engine is *available* only when this CPU can run it as measured, and `auto` (the default)
//! takes the first available engine of the spec's [`ModelSpec::auto`] list that also loads, ending with `cpu`,
//! which runs everywhere ONNX Runtime does.
//!
//! [`CpuFeatures`] reads `/proc/cpuinfo`; `WHATISTHIS_CPU_FEATURES` hides features from the selection, so that a
//! machine with AMX runs the suite and the demo exactly as an AVX2-only one would.

use std::collections::BTreeSet;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::model_spec::{Execution, ModelSpec};

/// Environment variable listing the CPU features the engine selection may see (comma- or space-separated
/// `/proc/cpuinfo` flag names, e.g. `avx2,fma`): every feature that matters to the selection
/// ([`SELECTION_FEATURES`]) and is not listed is hidden. Unset or empty: the CPU's own features.
pub const CPU_FEATURES_ENV: &str = "WHATISTHIS_CPU_FEATURES";

/// The `/proc/cpuinfo` flags the selection looks at; the only ones [`CPU_FEATURES_ENV`] can hide.
pub const SELECTION_FEATURES: [&str; 9] = [
    "avx2",
    "fma",
    "avx512f",
    "avx512_bf16",
    "avx512_vnni",
    "avx_vnni",
    "amx_tile",
    "amx_bf16",
    "amx_int8",
];

/// The CPU's features as the engine selection sees them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CpuFeatures {
    visible: BTreeSet<String>,
    hidden: BTreeSet<String>,
    /// The [`CPU_FEATURES_ENV`] list in force, if any.
    mask: Option<String>,
}

impl CpuFeatures {
    /// This machine's features (the first `flags` line of `/proc/cpuinfo`), less those [`CPU_FEATURES_ENV`]
    /// hides. A machine without `/proc/cpuinfo` flags has none: only `cpu` is available there.
    pub fn detect() -> Self {
        let flags = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|text| {
                text.lines()
                    .find(|l| l.starts_with("flags"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, list)| list.to_owned())
            })
            .unwrap_or_default();
        let mask = std::env::var(CPU_FEATURES_ENV).ok();
        Self::from_flags(&flags, mask.as_deref())
    }

    /// Features from a `/proc/cpuinfo` flags list, with the [`CPU_FEATURES_ENV`] mask `mask` applied.
    pub fn from_flags(flags: &str, mask: Option<&str>) -> Self {
        let all: BTreeSet<String> = flags.split_whitespace().map(str::to_owned).collect();
        let mask = mask.map(str::trim).filter(|m| !m.is_empty());
        let allowed: Option<BTreeSet<&str>> = mask
            .map(|m| {
                m.split(|c: char| c == ',' || c.is_whitespace())
                    .filter(|s| !s.is_empty())
                    .collect::<BTreeSet<&str>>()
            })
            .filter(|set| !set.is_empty());
        let (mut visible, mut hidden) = (BTreeSet::new(), BTreeSet::new());
        for flag in all {
            let masked = allowed.as_ref().is_some_and(|allowed| {
                SELECTION_FEATURES.contains(&flag.as_str()) && !allowed.contains(flag.as_str())
            });
            if masked {
                hidden.insert(flag);
            } else {
                visible.insert(flag);
            }
        }
        CpuFeatures {
            visible,
            hidden,
            mask: mask.map(str::to_owned),
        }
    }

    /// Whether the selection sees `flag`.
    pub fn has(&self, flag: &str) -> bool {
        self.visible.contains(flag)
    }

    /// bfloat16 arithmetic units: AMX-BF16 or AVX-512 BF16.
    pub fn has_bf16(&self) -> bool {
        self.has("amx_bf16") || self.has("avx512_bf16")
    }

    /// int8 dot-product instructions (AVX-512 VNNI, AVX-VNNI or AMX-INT8), without which ONNX Runtime's u8·s8
    /// kernels saturate.
    pub fn has_vnni(&self) -> bool {
        self.has("avx512_vnni") || self.has("avx_vnni") || self.has("amx_int8")
    }

    /// The selection's features this CPU shows, e.g. `avx2 fma avx512f avx512_vnni`.
    pub fn summary(&self) -> String {
        let shown: Vec<&str> = SELECTION_FEATURES
            .iter()
            .copied()
            .filter(|f| self.has(f))
            .collect();
        let mut text = if shown.is_empty() {
            "none of avx2/avx512/amx".to_owned()
        } else {
            shown.join(" ")
        };
        if let Some(mask) = &self.mask {
            text.push_str(&format!("; {CPU_FEATURES_ENV}={mask}"));
            if !self.hidden.is_empty() {
                let hidden: Vec<&str> = self.hidden.iter().map(String::as_str).collect();
                text.push_str(&format!(" hides {}", hidden.join(" ")));
            }
        }
        text
    }
}

/// What `scripts/fetch-models` wrote beside an int8 file about its accuracy check on this machine: passed or not,
/// its worst photo, and whether the CPU it ran on had VNNI (the kernels the check measured).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Int8Check {
    /// Whether every photo's features kept the bound.
    pub passed: bool,
    /// The lowest cosine to the fp32 features over the photos.
    pub worst_cosine: f64,
    /// The photo that had it.
    pub worst_input: String,
    /// The bound.
    pub bound: f64,
    /// Whether the CPU the check ran on had VNNI.
    pub vnni: bool,
}

impl Int8Check {
    /// The check file of the int8 model `model`: `model` with `.check.json` appended.
    pub fn path_for(model: &Path) -> PathBuf {
        let mut name = model.file_name().unwrap_or_default().to_os_string();
        name.push(".check.json");
        model.with_file_name(name)
    }

    /// Reads the check file of `model`; `None` when there is none or it cannot be read.
    pub fn read(model: &Path) -> Option<Self> {
        let text = std::fs::read_to_string(Self::path_for(model)).ok()?;
        serde_json::from_str(&text).ok()
    }
}

/// Why an engine cannot run a model here (`Err`), or `Ok` when it can be tried. Cheap: looks at the CPU and the
/// files only; whether the engine then loads is the embedder's test.
pub fn availability(spec: &ModelSpec, engine: Execution, cpu: &CpuFeatures) -> Result<(), String> {
    match engine {
        Execution::Auto => Ok(()),
        Execution::Cpu => Ok(()),
        Execution::CpuInt8 => {
            let Some(path) = spec.resolved_int8_path() else {
                return Err("the model has no int8 file (`int8_path`)".to_owned());
            };
            let check = Int8Check::read(&path);
            if let Some(check) = check.as_ref().filter(|c| !c.passed) {
                return Err(format!(
                    "its accuracy check failed on this machine (worst cosine {:.4} on {} < {})",
                    check.worst_cosine, check.worst_input, check.bound
                ));
            }
            if !path.is_file() {
                return Err(format!(
                    "{} is not there (`{}` makes the built-in int8 files where their check passes)",
                    path.display(),
                    crate::FETCH_SCRIPT,
                ));
            }
            match check {
                None => Err(format!(
                    "{} has no accuracy check for this machine ({} missing)",
                    path.display(),
                    Int8Check::path_for(&path).display()
                )),
                Some(check) if check.vnni != cpu.has_vnni() => Err(format!(
                    "its accuracy check ran on a CPU {} VNNI and this one shows {}",
                    if check.vnni { "with" } else { "without" },
                    if cpu.has_vnni() { "VNNI" } else { "none" },
                )),
                Some(_) => Ok(()),
            }
        }
        Execution::OpenvinoBf16 if !cpu.has_bf16() => {
            Err("the CPU has neither AMX-BF16 nor AVX512-BF16".to_owned())
        }
        Execution::OpenvinoBf16 | Execution::OpenvinoF32 => {
            let plugin = crate::runtime::default_openvino_plugin();
            if plugin.is_file() {
                Ok(())
            } else {
                Err(format!(
                    "the OpenVINO plugin was not found at {} (`{} --only openvino-ep` fetches it)",
                    plugin.display(),
                    crate::FETCH_SCRIPT
                ))
            }
        }
    }
}

/// The engines `auto` would try for `spec` on this CPU, in order, each with why it cannot run (`Err`).
pub fn plan(spec: &ModelSpec, cpu: &CpuFeatures) -> Vec<(Execution, Result<(), String>)> {
    candidates(spec)
        .into_iter()
        .map(|engine| (engine, availability(spec, engine, cpu)))
        .collect()
}

/// The engine a load of `spec` asks for first: the requested one, or `auto`'s first available candidate. The
/// evaluation's feature cache is keyed by it (a load that then fails falls back further, which is rare).
pub fn preferred(spec: &ModelSpec, cpu: &CpuFeatures) -> Execution {
    if spec.execution != Execution::Auto {
        return spec.execution;
    }
    plan(spec, cpu)
        .into_iter()
        .find(|(_, available)| available.is_ok())
        .map_or(Execution::Cpu, |(engine, _)| engine)
}

/// `auto`'s candidates: the spec's list, without `auto` and duplicates, always ending with `cpu`.
pub(crate) fn candidates(spec: &ModelSpec) -> Vec<Execution> {
    let mut list: Vec<Execution> = Vec::new();
    for &engine in spec.auto.iter().chain([Execution::Cpu].iter()) {
        if engine != Execution::Auto && !list.contains(&engine) {
            list.push(engine);
        }
    }
    list
}

/// What a load chose and why, for the agent's one log line.
#[derive(Debug, Clone, PartialEq)]
pub struct EngineChoice {
    /// The engine that runs the model.
    pub engine: Execution,
    /// Whether `auto` chose it (rather than the spec naming it).
    pub by_auto: bool,
    /// The engines passed over, each with why.
    pub passed_over: Vec<(Execution, String)>,
    /// The CPU's features as the selection saw them.
    pub cpu: String,
}

impl fmt::Display for EngineChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if !self.by_auto {
            return write!(
                f,
                "engine {} (asked for by name; CPU: {})",
                self.engine, self.cpu
            );
        }
        write!(f, "engine auto chose {}", self.engine)?;
        if self.passed_over.is_empty() {
            write!(f, ", its first choice")?;
        } else {
            let why: Vec<String> = self
                .passed_over
                .iter()
                .map(|(engine, reason)| format!("{engine} unavailable: {reason}"))
                .collect();
            write!(f, " because {}", why.join("; "))?;
        }
        write!(f, " (CPU: {})", self.cpu)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const AMX: &str =
        "fpu sse2 avx2 fma avx512f avx512_bf16 avx512_vnni amx_tile amx_bf16 amx_int8";
    const EPYC: &str = "fpu sse2 avx avx2 fma sha_ni";

    #[test]
    fn features_come_from_the_flags_and_the_mask_hides_them() {
        let amx = CpuFeatures::from_flags(AMX, None);
        assert!(amx.has_bf16() && amx.has_vnni());
        let masked = CpuFeatures::from_flags(AMX, Some("avx2,fma"));
        assert!(!masked.has_bf16() && !masked.has_vnni());
        assert!(masked.has("avx2") && masked.has("sse2"), "{masked:?}");
        assert_eq!(
            masked.summary(),
            "avx2 fma; WHATISTHIS_CPU_FEATURES=avx2,fma hides amx_bf16 amx_int8 amx_tile avx512_bf16 avx512_vnni avx512f"
        );
        // The mask cannot add what the CPU lacks, and an empty one hides nothing.
        let epyc = CpuFeatures::from_flags(EPYC, Some("avx2 amx_bf16"));
        assert!(!epyc.has_bf16() && epyc.has("avx2") && !epyc.has("fma"));
        assert_eq!(CpuFeatures::from_flags(AMX, Some(" ")), amx);
        assert_eq!(
            CpuFeatures::from_flags(EPYC, Some("avx2,fma")).summary(),
            "avx2 fma; WHATISTHIS_CPU_FEATURES=avx2,fma"
        );
        assert_eq!(
            CpuFeatures::from_flags("", None).summary(),
            "none of avx2/avx512/amx"
        );
    }

    #[test]
    fn auto_tries_the_spec_list_then_cpu() {
        let spec = ModelSpec::dinov2_s14();
        assert_eq!(candidates(&spec), [Execution::OpenvinoBf16, Execution::Cpu]);
        let odd = ModelSpec {
            auto: vec![
                Execution::Cpu,
                Execution::Auto,
                Execution::CpuInt8,
                Execution::Cpu,
            ],
            ..ModelSpec::dinov2_s14()
        };
        assert_eq!(candidates(&odd), [Execution::Cpu, Execution::CpuInt8]);
    }

    #[test]
    fn bf16_needs_bf16_units_and_auto_then_prefers_cpu() {
        let spec = ModelSpec::dinov2_s14();
        let epyc = CpuFeatures::from_flags(EPYC, None);
        let why = availability(&spec, Execution::OpenvinoBf16, &epyc).unwrap_err();
        assert!(why.contains("AMX-BF16"), "{why}");
        assert_eq!(preferred(&spec, &epyc), Execution::Cpu);
        let pinned = ModelSpec {
            execution: Execution::OpenvinoBf16,
            ..spec
        };
        assert_eq!(preferred(&pinned, &epyc), Execution::OpenvinoBf16);
    }

    #[test]
    fn int8_needs_a_passed_check_from_a_cpu_like_this_one() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("m-int8.onnx");
        let spec = ModelSpec {
            int8_path: Some(file.clone()),
            ..ModelSpec::dinov2_s14()
        };
        let epyc = CpuFeatures::from_flags(EPYC, None);
        let amx = CpuFeatures::from_flags(AMX, None);
        let masked = CpuFeatures::from_flags(AMX, Some("avx2,fma"));
        assert!(availability(&spec, Execution::CpuInt8, &epyc)
            .unwrap_err()
            .contains("not there"));
        std::fs::write(&file, b"x").unwrap();
        assert!(availability(&spec, Execution::CpuInt8, &epyc)
            .unwrap_err()
            .contains("no accuracy check"));
        let check = |passed: bool, vnni: bool| {
            let text = format!(
                r#"{{"passed": {passed}, "worst_cosine": 0.8322, "worst_input": "coffee.png", "bound": 0.95, "vnni": {vnni}}}"#
            );
            std::fs::write(Int8Check::path_for(&file), text).unwrap();
        };
        check(false, false);
        let why = availability(&spec, Execution::CpuInt8, &epyc).unwrap_err();
        assert!(
            why.contains("0.8322") && why.contains("coffee.png"),
            "{why}"
        );
        check(true, true);
        assert_eq!(availability(&spec, Execution::CpuInt8, &amx), Ok(()));
        // A check made with VNNI kernels says nothing about a CPU without them, real or masked.
        assert!(availability(&spec, Execution::CpuInt8, &masked)
            .unwrap_err()
            .contains("with VNNI"));
        assert!(availability(&spec, Execution::CpuInt8, &epyc).is_err());
    }

    #[test]
    fn the_choice_says_what_was_passed_over() {
        let choice = EngineChoice {
            engine: Execution::Cpu,
            by_auto: true,
            passed_over: vec![(Execution::OpenvinoBf16, "no AMX".to_owned())],
            cpu: "avx2 fma".to_owned(),
        };
        assert_eq!(
            choice.to_string(),
            "engine auto chose cpu because openvino-bf16 unavailable: no AMX (CPU: avx2 fma)"
        );
    }
}
