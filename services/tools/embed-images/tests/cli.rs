//! The real `embed` binary on the photos `scripts/fetch-models` puts into the cache directory (fails, naming the
//! script, when they are missing).

use std::path::PathBuf;
use std::process::Command;

fn photo(name: &str) -> PathBuf {
    let path = shared::paths::images_dir().join("skimage").join(name);
    assert!(
        path.is_file(),
        "{} is missing — run `scripts/fetch-models` first",
        path.display()
    );
    path
}

#[test]
fn prints_one_json_line_per_image_and_fails_on_unreadable_ones() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    let broken = dir.path().join("broken.jpg");
    std::fs::write(&broken, b"not a jpeg").unwrap_or_else(|e| panic!("{e}"));
    let (coffee, rocket) = (photo("coffee.png"), photo("rocket.jpg"));
    let out = Command::new(env!("CARGO_BIN_EXE_embed"))
        .args(["--model", "efficientnet-lite0"])
        .arg(&coffee)
        .arg(&broken)
        .arg(&rocket)
        .output()
        .unwrap_or_else(|e| panic!("running embed: {e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr: {stderr}");
    assert!(
        stderr.contains("broken.jpg"),
        "stderr does not name the file: {stderr}"
    );
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect();
    assert_eq!(lines.len(), 2);
    for (line, path) in lines.iter().zip([&coffee, &rocket]) {
        assert_eq!(line["path"], path.to_string_lossy().as_ref());
        assert_eq!(line["model"], "efficientnet-lite0");
        assert_eq!(line["dim"], 1280);
        assert_eq!(line["values"].as_array().map(Vec::len), Some(1280));
    }
}

#[test]
fn an_unknown_model_is_an_error_naming_the_known_ones() {
    let out = Command::new(env!("CARGO_BIN_EXE_embed"))
        .args(["--model", "resnet-9000", "x.png"])
        .output()
        .unwrap_or_else(|e| panic!("running embed: {e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("resnet-9000") && stderr.contains("dinov2-s14"),
        "{stderr}"
    );
    assert!(out.stdout.is_empty());
}

/// A model that runs on OpenVINO without its plugin, or with a file that is not one, fails with a message that
/// says what is missing and how to get it, never a panic.
#[test]
fn a_missing_or_broken_openvino_plugin_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    let junk = dir
        .path()
        .join("libonnxruntime_providers_openvino_plugin.so");
    std::fs::write(&junk, b"not a shared library").unwrap_or_else(|e| panic!("{e}"));
    let coffee = photo("coffee.png");
    for (plugin, says) in [
        (dir.path().join("absent.so"), "not found"),
        (junk, "cannot use the OpenVINO execution provider"),
    ] {
        // float32 through OpenVINO: asked for by name, on any CPU, so that the plugin is what fails.
        let out = Command::new(env!("CARGO_BIN_EXE_embed"))
            .args(["--model", "efficientnet-lite0@openvino-f32"])
            .arg(&coffee)
            .env("WHATISTHIS_OPENVINO_EP", &plugin)
            .output()
            .unwrap_or_else(|e| panic!("running embed: {e}"));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "stderr: {stderr}");
        assert!(
            stderr.contains(says)
                && stderr.contains(&*plugin.to_string_lossy())
                && stderr.contains("fetch-models --only openvino-ep"),
            "{stderr}"
        );
        assert!(
            !stderr.contains("panicked") && !stderr.contains("corrupt"),
            "{stderr}"
        );
        assert!(out.stdout.is_empty());
    }
}

/// The CPU-feature switch: what an AVX2-only machine shows the engine selection.
const AVX2_ONLY: (&str, &str) = ("WHATISTHIS_CPU_FEATURES", "avx2,fma");

fn embed(args: &[&str], env: &[(&str, &str)]) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_embed"))
        .args(args)
        .envs(env.iter().copied())
        .env("RUST_LOG", "info")
        .output()
        .unwrap_or_else(|e| panic!("running embed: {e}"));
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "{stderr}");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr,
    )
}

/// bf16 asked for by name where the CPU has no bf16 units: an error that names the engine, the reason and
/// `auto` — not one blaming the model file or the plugin.
#[test]
fn an_engine_this_cpu_cannot_run_is_a_clear_error_naming_auto() {
    let coffee = photo("coffee.png");
    let coffee = coffee.to_string_lossy();
    let (code, stdout, stderr) = embed(
        &["--model", "efficientnet-lite0-bf16", &coffee],
        &[AVX2_ONLY],
    );
    assert_eq!(code, Some(1), "{stderr}");
    assert!(stdout.is_empty());
    assert!(
        stderr.contains("engine `openvino-bf16` cannot run on this machine")
            && stderr.contains("AMX-BF16")
            && stderr.contains("efficientnet-lite0-bf16@auto"),
        "{stderr}"
    );
    assert!(!stderr.contains("corrupt"), "{stderr}");
}

/// `auto` on a CPU without bf16 units runs fp32 and says, once, in one line, what it chose and why.
#[test]
fn auto_falls_back_to_cpu_and_says_why() {
    let coffee = photo("coffee.png");
    let (code, stdout, stderr) = embed(
        &["--model", "efficientnet-lite0", &coffee.to_string_lossy()],
        &[AVX2_ONLY],
    );
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(stdout.lines().count(), 1);
    let choices: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("engine auto chose"))
        .collect();
    assert_eq!(choices.len(), 1, "{stderr}");
    assert!(
        choices[0].contains("engine auto chose cpu because openvino-bf16 unavailable")
            && choices[0].contains("WHATISTHIS_CPU_FEATURES=avx2,fma"),
        "{stderr}"
    );
}

/// A model config of our own: the real EfficientNet-Lite0 file, with `extra` lines added.
fn lite0_config(dir: &std::path::Path, extra: &str) -> PathBuf {
    let model = shared::paths::models_dir().join("efficientnet-lite0.onnx");
    assert!(
        model.is_file(),
        "{} is missing — run `scripts/fetch-models` first",
        model.display()
    );
    let config = dir.join("models.toml");
    let text = format!(
        "[[model]]\nname = \"lite0\"\npath = \"{}\"\nmean = [0.5, 0.5, 0.5]\nstd = [0.5, 0.5, 0.5]\n\
         output = \"features\"\ndim = 1280\n{extra}\n",
        model.display()
    );
    std::fs::write(&config, text).unwrap_or_else(|e| panic!("{e}"));
    config
}

/// An engine that is there but fails when it is loaded (a broken plugin) counts as unavailable for `auto`,
/// which goes on to the next one.
#[test]
fn auto_passes_over_an_engine_that_fails_to_load() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    let junk = dir.path().join("plugin.so");
    std::fs::write(&junk, b"not a shared library").unwrap_or_else(|e| panic!("{e}"));
    let config = lite0_config(dir.path(), "auto = [\"openvino-f32\", \"cpu\"]");
    let coffee = photo("coffee.png");
    let (code, stdout, stderr) = embed(
        &[
            "--model-config",
            &config.to_string_lossy(),
            &coffee.to_string_lossy(),
        ],
        &[("WHATISTHIS_OPENVINO_EP", &junk.to_string_lossy())],
    );
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(stdout.lines().count(), 1);
    assert!(
        stderr
            .contains("engine auto chose cpu because openvino-f32 unavailable: it failed to load"),
        "{stderr}"
    );
}

/// An int8 file whose accuracy check failed on this machine: asked for by name it is a clear error, and `auto`
/// passes over it; with a passed check from a CPU like this one it runs.
#[test]
fn int8_runs_only_where_its_check_passed_and_auto_falls_back() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    let int8 = dir.path().join("lite0-int8.onnx");
    // Any valid model file will do: what is tested is the choice, not the quantisation.
    std::fs::copy(
        shared::paths::models_dir().join("efficientnet-lite0.onnx"),
        &int8,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let config = lite0_config(
        dir.path(),
        &format!(
            "int8_path = \"{}\"\nauto = [\"cpu-int8\", \"cpu\"]",
            int8.display()
        ),
    );
    let config = config.to_string_lossy().into_owned();
    let coffee = photo("coffee.png");
    let coffee = coffee.to_string_lossy().into_owned();
    let vnni = vision::CpuFeatures::detect().has_vnni();
    let check = |passed: bool| {
        let text = format!(
            "{{\"passed\": {passed}, \"worst_cosine\": 0.7012, \"worst_input\": \"ihc.png\", \"bound\": 0.95, \"vnni\": {vnni}}}"
        );
        std::fs::write(vision::engine::Int8Check::path_for(&int8), text)
            .unwrap_or_else(|e| panic!("{e}"));
    };
    check(false);
    let (code, _, stderr) = embed(
        &[
            "--model-config",
            &config,
            "--model",
            "lite0@cpu-int8",
            &coffee,
        ],
        &[],
    );
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        stderr.contains("engine `cpu-int8` cannot run on this machine")
            && stderr
                .contains("accuracy check failed on this machine (worst cosine 0.7012 on ihc.png"),
        "{stderr}"
    );
    let (code, _, stderr) = embed(&["--model-config", &config, &coffee], &[]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(
        stderr.contains(
            "engine auto chose cpu because cpu-int8 unavailable: its accuracy check failed"
        ),
        "{stderr}"
    );
    check(true);
    let (code, _, stderr) = embed(&["--model-config", &config, &coffee], &[]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(
        stderr.contains("engine auto chose cpu-int8, its first choice"),
        "{stderr}"
    );
}

/// `--engines` lists every built-in model's engines on this machine and what `auto` takes.
#[test]
fn engines_lists_what_this_machine_offers() {
    let (code, stdout, stderr) = embed(&["--engines"], &[AVX2_ONLY]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(
        stdout.starts_with("CPU: ") && stdout.contains("WHATISTHIS_CPU_FEATURES=avx2,fma"),
        "{stdout}"
    );
    for model in ["dinov2-s14", "efficientnet-lite0"] {
        let auto = stdout
            .lines()
            .find(|l| l.starts_with(&format!("{model} ")) && l.contains(" auto "))
            .unwrap_or_else(|| panic!("no auto row for {model}: {stdout}"));
        assert!(auto.contains("→ cpu"), "{auto}");
        assert!(
            stdout.lines().any(|l| l.starts_with(&format!("{model} "))
                && l.contains("openvino-bf16")
                && l.contains("AMX-BF16")),
            "{stdout}"
        );
    }
}
