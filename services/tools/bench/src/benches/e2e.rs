//! End-to-end latency of the whole system: from the end of a spoken "What is this?" to the start of the robot's
//! spoken answer (the controller setting `speaking`), over the 20 questions of the latency scenario
//! (scripts/scenario/latency.json: five objects taught, then 20 questions about other views of them), with every
//! real process in release mode: daemon, camera (replayed photos), perception, listener (replayed espeak-ng
//! recordings), transcriber, controller; the dialogue follower times each exchange and judges the replies. Also
//! reports end of speech → transcript, and the replies' accuracy, naming every wrong one. Goal on the 2-core
//! machine: p50 ≤ 450 ms and p90 ≤ 600 ms, every reply right.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use serde::Deserialize;

use super::system::{self, System};
use crate::record::{Figure, Run};

/// How long a child may take to say it is ready: the first model load of a cold cache is the slow part.
const READY_TIMEOUT: Duration = Duration::from_secs(120);

/// The goals of end of speech → start of the answer, p50 and p90, ms.
const GOAL_P50_MS: f64 = 450.0;
const GOAL_P90_MS: f64 = 600.0;

/// End-to-end latency: end of a spoken question → start of the spoken answer.
#[derive(Parser, Debug)]
#[command(name = "bench e2e")]
struct Options {
    /// Perception's model.
    #[arg(long, default_value = vision::DEFAULT_MODEL)]
    model: String,
    /// The camera's frame rate.
    #[arg(long, default_value_t = 10.0)]
    fps: f64,
    /// Perception's niceness (as in config/whatisthis.toml).
    #[arg(long, default_value_t = 10)]
    nice: i32,
}

/// What the dialogue follower's `--json` report holds that this benchmark reads.
#[derive(Deserialize)]
struct Report {
    exchanges: Vec<Exchange>,
    judgement: Option<Judgement>,
}

/// One exchange's timeline (monotonic ns).
#[derive(Deserialize)]
struct Exchange {
    heard: String,
    speech_end_ns: Option<u64>,
    text_ns: Option<u64>,
    decided_ns: Option<u64>,
    speaking_ns: Option<u64>,
}

/// The follower's verdict on the replay.
#[derive(Deserialize)]
struct Judgement {
    steps: Vec<StepVerdict>,
    extra: Vec<serde_json::Value>,
}

#[derive(Deserialize)]
struct StepVerdict {
    step: usize,
    say: String,
    expect: Vec<String>,
    heard: Option<String>,
    got: Option<String>,
    right: bool,
}

impl StepVerdict {
    /// One line of the wrong replies' list.
    fn line(&self) -> String {
        let or_none = |s: &Option<String>| {
            s.as_deref()
                .map_or("nothing".to_owned(), |s| format!("{s:?}"))
        };
        format!(
            "- step {}: said {:?}, heard {}, replied {} (right: {})\n",
            self.step,
            self.say,
            or_none(&self.heard),
            or_none(&self.got),
            self.expect.join(" or ")
        )
    }
}

/// One stage's latencies over the questions.
struct Stage {
    name: &'static str,
    ms: Vec<f64>,
}

impl Stage {
    fn of(name: &'static str, asks: &[&Exchange], later: Ns, earlier: Ns) -> Self {
        let ms = asks
            .iter()
            .filter_map(|e| Some(later(e)?.saturating_sub(earlier(e)?) as f64 / 1e6))
            .collect();
        Self { name, ms }
    }

    fn p(&self, q: f64) -> Option<f64> {
        stats::quantile(&self.ms, q)
    }

    fn max(&self) -> Option<f64> {
        self.ms.iter().copied().reduce(f64::max)
    }
}

/// Which time of an exchange a stage starts or ends at.
type Ns = fn(&Exchange) -> Option<u64>;

/// Runs the benchmark.
pub fn run(args: &[String]) -> anyhow::Result<Run> {
    let opts = Options::try_parse_from(super::argv("bench e2e", args))?;
    let root = crate::repo::root()?;
    let scenario_dir = shared::paths::cache_dir().join("scenario-latency");
    make_scenario(&root, &scenario_dir)?;
    let scenario_file = scenario_dir.join("scenario.json");
    let scenario = dialogue_follower::Scenario::load(&scenario_file)?;
    system::build_release(&[
        "blackboardd",
        "camera",
        "perception",
        "listener",
        "transcriber",
        "controller",
        "dialogue",
    ])?;
    let logs = tempfile::tempdir().context("cannot make a folder for the logs")?;
    let raw = play(&opts, &scenario_dir, &scenario, logs.path())?;
    let report: Report = serde_json::from_str(raw.trim())
        .with_context(|| format!("the follower's report is not its JSON: {raw:?}"))?;
    let judgement = report
        .judgement
        .context("the follower's report has no judgement of the scenario")?;
    Ok(summarise(&opts, args, &report.exchanges, &judgement))
}

/// Builds the latency scenario (idempotent: scripts/make-scenario rebuilds only what changed).
fn make_scenario(root: &Path, out: &Path) -> anyhow::Result<()> {
    let status = Command::new(root.join("scripts/make-scenario"))
        .arg("--steps")
        .arg(root.join("scripts/scenario/latency.json"))
        .arg("--out")
        .arg(out)
        .status()
        .context("cannot run scripts/make-scenario")?;
    anyhow::ensure!(status.success(), "scripts/make-scenario failed ({status})");
    Ok(())
}

/// Starts the system in a domain of its own, plays the scenario and returns the follower's JSON report.
fn play(
    opts: &Options,
    scenario_dir: &Path,
    scenario: &dialogue_follower::Scenario,
    logs: &Path,
) -> anyhow::Result<String> {
    let mut system = System::new("e2e", logs)?;
    let memory = logs.join("memory.json");
    let memory = memory.to_string_lossy();
    let nice = opts.nice.to_string();
    system.start("daemon", "blackboardd", &[])?;
    let perception = system.start(
        "perception",
        "perception",
        &["--model", &opts.model, "--nice", &nice],
    )?;
    let transcriber = system.start("transcriber", "transcriber", &[])?;
    let controller = system.start(
        "controller",
        "controller",
        &["--memory", &memory, "--voice", "none"],
    )?;
    for (child, needle) in [
        (perception, "→ `features`"),
        (transcriber, "transcribing `audio`"),
        (controller, "listening for commands"),
    ] {
        system
            .procs
            .wait_for_log(child, needle, Instant::now() + READY_TIMEOUT)?;
    }
    let scenario_file = scenario_dir.join("scenario.json");
    let follower = system.start(
        "dialogue",
        "dialogue",
        &["--scenario", &scenario_file.to_string_lossy(), "--json"],
    )?;
    system
        .procs
        .wait_for_log(follower, "following", Instant::now() + READY_TIMEOUT)?;
    let wavs = recordings(&scenario_dir.join("audio"))?;
    let images = format!("folder:{}", scenario_dir.join("images").display());
    let hold = scenario.step_seconds.to_string();
    let fps = opts.fps.to_string();
    system.start(
        "camera",
        "camera",
        &["--source", &images, "--hold", &hold, "--fps", &fps],
    )?;
    let wav_source = format!("wav:{}", wavs.join(","));
    system.start(
        "listener",
        "listener",
        &["--source", &wav_source, "--gap", "0"],
    )?;
    eprintln!(
        "[bench] playing {} steps (about {:.0} s)…",
        wavs.len(),
        scenario.duration_s()
    );
    // The follower prints its report and ends by itself once every step is answered, or a minute after the
    // scenario's end; the deadline only guards against a follower that hangs.
    let deadline = Instant::now() + Duration::from_secs_f64(scenario.duration_s() + 120.0);
    match system::line_of(&system.procs, follower, deadline)? {
        Some(report) => Ok(report),
        None => {
            let tail = system.procs.children()[follower].log_tail();
            anyhow::bail!("the follower wrote no report: {tail}")
        }
    }
}

/// The scenario's recordings, in the order they are played.
fn recordings(dir: &Path) -> anyhow::Result<Vec<String>> {
    let mut wavs: Vec<String> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "wav"))
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    wavs.sort();
    anyhow::ensure!(!wavs.is_empty(), "no recordings in {}", dir.display());
    Ok(wavs)
}

/// The table, its notes and the headline figures.
fn summarise(
    opts: &Options,
    args: &[String],
    exchanges: &[Exchange],
    judgement: &Judgement,
) -> Run {
    let asks: Vec<&Exchange> = exchanges
        .iter()
        .filter(|e| e.heard.to_lowercase().starts_with("what"))
        .collect();
    let stages = [
        Stage::of(
            "end of speech → transcript on the blackboard",
            &asks,
            |e| e.text_ns,
            |e| e.speech_end_ns,
        ),
        Stage::of(
            "transcript → reply decided (controller)",
            &asks,
            |e| e.decided_ns,
            |e| e.text_ns,
        ),
        Stage::of(
            "end of speech → start of the spoken answer",
            &asks,
            |e| e.speaking_ns,
            |e| e.speech_end_ns,
        ),
    ];
    let steps = judgement.steps.len();
    let right = judgement.steps.iter().filter(|s| s.right).count();
    let mut md = String::new();
    md += &format!(
        "{} questions (\"What is this?\") in a {steps}-step replay; camera {} fps, perception `{}` (nice {}),\n",
        asks.len(),
        opts.fps,
        opts.model,
        opts.nice
    );
    md += "listener pause 0.3 s (the paper's), Whisper tiny.en (the transcriber's threads: one per core left free),\n";
    md += "release build. \"Start of the spoken answer\" is the controller setting `speaking` when the reply's sound\n";
    md += "starts (synthesised by espeak-ng, ahead of time for the fixed replies and the names learned).\n\n";
    md += "| stage | n | p50 ms | p90 ms | max ms |\n|---|---:|---:|---:|---:|\n";
    for s in &stages {
        md += &format!(
            "| {} | {} | {} | {} | {} |\n",
            s.name,
            s.ms.len(),
            whole(s.p(0.5)),
            whole(s.p(0.9)),
            whole(s.max())
        );
    }
    let extra = if judgement.extra.is_empty() {
        String::new()
    } else {
        format!(", {} extra exchanges", judgement.extra.len())
    };
    md += &format!(
        "\nReplies right: {right}/{steps}{extra}. Goal: end of speech → answer p50 ≤ {GOAL_P50_MS:.0} ms, \
         p90 ≤ {GOAL_P90_MS:.0} ms, every reply right.\n"
    );
    let wrong: String = judgement
        .steps
        .iter()
        .filter(|s| !s.right)
        .map(StepVerdict::line)
        .collect();
    if !wrong.is_empty() {
        md += &format!("\nWrong replies:\n\n{wrong}");
    }
    let [transcript, _, answer] = &stages;
    let mut run = Run::begin(
        "e2e",
        "End-to-end latency",
        crate::repo::command_line("e2e", args),
    );
    for (name, value, goal) in [
        ("end of speech → answer p50", answer.p(0.5), GOAL_P50_MS),
        ("end of speech → answer p90", answer.p(0.9), GOAL_P90_MS),
    ] {
        if let Some(v) = value {
            run.figures.push(Figure::with_goal(
                name,
                v,
                "ms",
                &format!("≤ {goal:.0} ms"),
                v <= goal,
            ));
        }
    }
    if let Some(v) = transcript.p(0.5) {
        run.figures
            .push(Figure::plain("end of speech → transcript p50", v, "ms"));
    }
    run.figures.push(Figure::with_goal(
        format!("replies right (of {steps})"),
        right as f64,
        "",
        &format!("{steps}"),
        right == steps,
    ));
    run.report = md;
    run
}

/// A latency in whole milliseconds; "-" where there were none.
fn whole(ms: Option<f64>) -> String {
    ms.map_or_else(|| "-".to_owned(), |v| format!("{v:.0}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn exchange(
        heard: &str,
        end_ms: u64,
        text_ms: u64,
        speaking_ms: Option<u64>,
    ) -> serde_json::Value {
        serde_json::json!({
            "heard": heard, "replied": "x", "speech_end_ns": end_ms * MS, "text_ns": text_ms * MS,
            "decided_ns": (text_ms + 1) * MS, "speaking_ns": speaking_ms.map(|s| s * MS),
        })
    }

    #[test]
    fn only_questions_are_timed_and_the_goal_is_judged_on_the_answer_p50() {
        let report = serde_json::json!({
            "exchanges": [
                exchange("This is a cat.", 0, 5000, Some(9000)),
                exchange("What is this?", 10_000, 10_700, Some(10_800)),
                exchange("what is this", 20_000, 20_900, Some(21_200)),
                exchange("What is this?", 30_000, 30_600, None),
            ],
            "judgement": {"steps": [
                {"step": 0, "say": "This is a cat.", "expect": ["O.K."], "heard": "This is a cat.", "got": "O.K.", "right": true},
                {"step": 1, "say": "What is this?", "expect": ["This is a cat."], "heard": "What is this?", "got": "This is a cat.", "right": true},
                {"step": 2, "say": "What is this?", "expect": ["This is a cat."], "heard": "What is this?", "got": "This is a dog.", "right": false},
            ], "extra": [{}], "passed": false},
        });
        let report: Report = serde_json::from_value(report).unwrap();
        let judgement = report.judgement.unwrap();
        let opts = Options::try_parse_from(["bench e2e"]).unwrap();
        let run = summarise(&opts, &[], &report.exchanges, &judgement);
        assert!(run.report.starts_with("3 questions"), "{}", run.report);
        for row in [
            // Nearest rank over 700, 900, 600: p50 700, p90 and max 900.
            "| end of speech → transcript on the blackboard | 3 | 700 | 900 | 900 |",
            "| transcript → reply decided (controller) | 3 | 1 | 1 | 1 |",
            // The unanswered question has no answer time: 800 and 1200.
            "| end of speech → start of the spoken answer | 2 | 800 | 1200 | 1200 |",
            "Replies right: 2/3, 1 extra exchanges.",
            "- step 2: said \"What is this?\", heard \"What is this?\", replied \"This is a dog.\" (right: This is a cat.)",
        ] {
            assert!(run.report.contains(row), "{row:?} not in:\n{}", run.report);
        }
        let judged: Vec<(f64, bool)> = run
            .figures
            .iter()
            .filter_map(|f| Some((f.value, f.goal.as_ref()?.met)))
            .collect();
        // p50 800 ms misses 450, p90 1200 misses 600, and one reply of three is wrong.
        assert_eq!(judged, [(800.0, false), (1200.0, false), (2.0, false)]);
    }
}
