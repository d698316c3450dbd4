//! Speech, real recordings: the word error rate of `scripts/transcribe` (the transcriber agent's code and
//! settings) on a speech set (`--data DIR`, a folder with `clips.tsv`), beside whisper.cpp with its own defaults
//! (`transcribe --defaults`) on the same clips with the same model file in the same run: the reference the
//! project's settings must not fall below. Also each clip's transcription time with each.

use std::path::Path;
use std::process::Command;

use anyhow::Context;
use serde::Deserialize;

use crate::record::{Figure, Run};

/// One clip as `transcribe --data DIR --json` prints it.
#[derive(Deserialize)]
struct Clip {
    file: String,
    reference: String,
    text: String,
    errors: usize,
    words: usize,
    transcribe_ms: f64,
}

/// The clips of one transcriber setting.
struct Side {
    clips: Vec<Clip>,
}

impl Side {
    fn errors(&self) -> (usize, usize) {
        self.clips
            .iter()
            .fold((0, 0), |(e, w), c| (e + c.errors, w + c.words))
    }

    fn wer_pct(&self) -> f64 {
        let (errors, words) = self.errors();
        100.0 * errors as f64 / words.max(1) as f64
    }

    fn median_ms(&self) -> f64 {
        let times: Vec<f64> = self.clips.iter().map(|c| c.transcribe_ms).collect();
        stats::median(&times).unwrap_or(0.0)
    }
}

/// Adds the real-speech section to `run`: measured on `data`, or, without it, a line saying how to get it.
pub fn append(run: &mut Run, data: Option<&Path>) -> anyhow::Result<()> {
    let Some(data) = data else {
        eprintln!(
            "[bench] real speech skipped: pass --data DIR (a folder with clips.tsv and its wavs)"
        );
        run.report += "\n### Real speech\n\nSkipped: `scripts/bench speech --data DIR` measures it on a folder \
                       of recordings with `clips.tsv` (columns `file` and `text`).\n";
        return Ok(());
    };
    super::system::build_release(&["transcribe"])?;
    eprintln!("[bench] real speech: the project's transcriber…");
    let project = transcribe(data, &[])?;
    eprintln!("[bench] real speech: whisper.cpp defaults…");
    let reference = transcribe(data, &["--defaults"])?;
    anyhow::ensure!(
        project.clips.len() == reference.clips.len(),
        "the two runs transcribed {} and {} clips of {}",
        project.clips.len(),
        reference.clips.len(),
        data.display()
    );
    report(run, data, &project, &reference);
    Ok(())
}

/// Runs `transcribe --data DATA --json EXTRA…` and reads its clips.
fn transcribe(data: &Path, extra: &[&str]) -> anyhow::Result<Side> {
    let bin = harness::bin_dir().join("transcribe");
    let out = Command::new(&bin)
        .arg("--data")
        .arg(data)
        .arg("--json")
        .args(extra)
        .output()
        .with_context(|| format!("cannot run {}", bin.display()))?;
    if !out.status.success() {
        let why = String::from_utf8_lossy(&out.stderr);
        anyhow::bail!(
            "transcribe --data {} {}: {}",
            data.display(),
            extra.join(" "),
            why.trim()
        );
    }
    let clips = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| !l.starts_with("{\"total\""))
        .map(|l| serde_json::from_str(l).with_context(|| format!("transcribe printed {l:?}")))
        .collect::<anyhow::Result<Vec<Clip>>>()?;
    Ok(Side { clips })
}

/// The figures and the per-clip table.
fn report(run: &mut Run, data: &Path, project: &Side, reference: &Side) {
    let (p_errors, words) = project.errors();
    let (r_errors, _) = reference.errors();
    let mut md = format!(
        "\n### Real speech\n\n{} clips, {words} words from `{}`; WER after `speech::wer`'s normalisation \
         (numbers in words or digits alike), whisper.cpp's defaults on the same model file as the reference.\n\n\
         | clip | words | project errors | project ms | reference errors | reference ms |\n\
         |---|---:|---:|---:|---:|---:|\n",
        project.clips.len(),
        data.display()
    );
    for (p, r) in project.clips.iter().zip(&reference.clips) {
        md += &format!(
            "| {} | {} | {} | {:.0} | {} | {:.0} |\n",
            p.file, p.words, p.errors, p.transcribe_ms, r.errors, r.transcribe_ms
        );
    }
    md += &format!(
        "| **all** | {words} | **{p_errors} ({:.1} %)** | median {:.0} | **{r_errors} ({:.1} %)** | median {:.0} |\n",
        project.wer_pct(),
        project.median_ms(),
        reference.wer_pct(),
        reference.median_ms()
    );
    let wrong: Vec<String> = project
        .clips
        .iter()
        .zip(&reference.clips)
        .filter(|(p, r)| p.errors + r.errors > 0)
        .map(|(p, r)| {
            format!(
                "- {}: \"{}\" → project \"{}\", reference \"{}\"\n",
                p.file, p.reference, p.text, r.text
            )
        })
        .collect();
    if !wrong.is_empty() {
        md += "\nClips with errors:\n\n";
        md += &wrong.concat();
    }
    run.report += &md;
    run.figures.push(Figure::with_goal(
        "real speech WER",
        project.wer_pct(),
        "%",
        &format!("≤ whisper.cpp defaults ({:.1} %)", reference.wer_pct()),
        p_errors <= r_errors,
    ));
    run.figures.push(Figure::plain(
        "real speech WER, whisper.cpp defaults",
        reference.wer_pct(),
        "%",
    ));
    run.figures.push(Figure::plain(
        "real speech transcription p50",
        project.median_ms(),
        "ms",
    ));
}
