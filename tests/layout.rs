//! The folder map of docs/ARCHITECTURE.md holds: every folder it names exists, and no crate depends on one its
//! row does not allow (the layers shared ← blackboard ← libraries ← agents/supervisor ← tools/tests).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The first column of the folder map's table: the folders it names.
fn mapped_folders() -> Vec<String> {
    let text = std::fs::read_to_string(root().join("docs/ARCHITECTURE.md"))
        .unwrap_or_else(|e| panic!("docs/ARCHITECTURE.md: {e}"));
    let map = text
        .split("## Folder map")
        .nth(1)
        .expect("docs/ARCHITECTURE.md has a \"Folder map\" section");
    let map = map.split("\n## ").next().unwrap_or(map);
    map.lines()
        .filter_map(|line| line.strip_prefix("| `"))
        .filter_map(|rest| rest.split('`').next())
        .map(str::to_owned)
        .collect()
}

#[test]
fn architecture_opens_with_the_folder_map_and_every_folder_in_it_exists() {
    let text = std::fs::read_to_string(root().join("docs/ARCHITECTURE.md"))
        .unwrap_or_else(|e| panic!("docs/ARCHITECTURE.md: {e}"));
    let first_section = text.lines().find(|l| l.starts_with("## "));
    assert_eq!(first_section, Some("## Folder map"), "the map comes first");
    let folders = mapped_folders();
    assert!(
        folders.len() >= 10,
        "the map names the folders: {folders:?}"
    );
    for folder in &folders {
        assert!(
            root().join(folder).is_dir(),
            "docs/ARCHITECTURE.md names {folder}, which does not exist"
        );
    }
    // And every folder that holds crates is on the map.
    for parent in ["services", "blackboard"] {
        for entry in std::fs::read_dir(root().join(parent)).unwrap_or_else(|e| panic!("{e}")) {
            let path = entry.unwrap_or_else(|e| panic!("{e}")).path();
            if !path.is_dir() || path.file_name().is_some_and(|n| n == "src" || n == "tests") {
                continue;
            }
            let relative = format!("{}/", path.strip_prefix(root()).unwrap_or(&path).display());
            assert!(
                folders.contains(&relative),
                "{relative} is not on the folder map"
            );
        }
    }
}

/// Which layer a crate's folder is in, and the layers it may use.
fn layer(manifest_dir: &Path) -> (&'static str, &'static [&'static str]) {
    let relative = manifest_dir
        .strip_prefix(root())
        .unwrap_or(manifest_dir)
        .to_string_lossy()
        .into_owned();
    match relative.as_str() {
        "shared" => ("shared", &[]),
        "blackboard" => ("blackboard", &["shared"]),
        "blackboard/daemon" | "blackboard/inspector" => {
            ("blackboard program", &["shared", "blackboard"])
        }
        "services/supervisor" => ("supervisor", &["shared", "blackboard"]),
        "python" => ("python package", &["shared", "blackboard"]),
        "" => ("tests", &["*"]),
        r if r.starts_with("services/libraries/") => ("library", &["shared", "library"]),
        r if r.starts_with("services/agents/") => ("agent", &["shared", "blackboard", "library"]),
        r if r.starts_with("services/tools/") => ("tool", &["*"]),
        other => panic!("crate folder {other} is not on the folder map"),
    }
}

#[test]
fn no_crate_depends_on_a_layer_its_folder_may_not_use() {
    let out = Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(root())
        .output()
        .unwrap_or_else(|e| panic!("cargo metadata: {e}"));
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let metadata: serde_json::Value =
        serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("cargo metadata: {e}"));
    let packages = metadata["packages"].as_array().expect("packages");
    let dir_of = |p: &serde_json::Value| {
        Path::new(p["manifest_path"].as_str().expect("manifest_path"))
            .parent()
            .expect("a manifest has a folder")
            .to_owned()
    };
    let layers: BTreeMap<&str, (&str, PathBuf)> = packages
        .iter()
        .map(|p| {
            let dir = dir_of(p);
            (p["name"].as_str().expect("name"), (layer(&dir).0, dir))
        })
        .collect();
    let mut wrong = Vec::new();
    for p in packages {
        let name = p["name"].as_str().expect("name");
        let (own, allowed) = layer(&dir_of(p));
        for dep in p["dependencies"].as_array().expect("dependencies") {
            let Some((dep_layer, _)) = dep["name"].as_str().and_then(|d| layers.get(d)) else {
                continue; // not one of ours
            };
            // Dev-dependencies are tests' business: a test may start anything.
            if dep["kind"].as_str() == Some("dev") || allowed.contains(&"*") {
                continue;
            }
            if !allowed.contains(dep_layer) {
                wrong.push(format!(
                    "{name} ({own}) depends on {} ({dep_layer})",
                    dep["name"]
                ));
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "dependencies against the folder map: {wrong:#?}"
    );
}
