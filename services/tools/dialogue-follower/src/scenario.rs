//! The replay scenario (`scenario.json`, written by `scripts/make-scenario`), read here for every tool that uses
//! it (this one and chaos), and the judgement of a followed dialogue against it: the k-th exchange answers the
//! k-th step, so an exchange the scenario did not ask for (the robot reacting to its own voice, or one utterance
//! heard as two) shows as a wrong or extra reply.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::exchange::Exchange;

/// In `expect`: any answer naming a taught object, or [`NO_IDEA`] (the object was never named).
pub const ANY_NAME: &str = "any_name";

/// The robot's reply to a question about an object it was never told the name of.
pub const NO_IDEA: &str = "I have no idea.";

/// One step of the scenario: what is shown and said, and which replies count as right.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct Step {
    /// The utterance played.
    pub say: String,
    /// The replies that count as right.
    pub expect: Vec<String>,
    /// The photo shown, for messages.
    #[serde(default)]
    pub photo: String,
    /// Its view (plain, flip, crop, rotate).
    #[serde(default)]
    pub view: String,
    /// The image shown, in the scenario's `images/`.
    pub image: String,
    /// The sound played, in the scenario's `audio/`.
    pub wav: String,
}

/// The whole scenario.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct Scenario {
    /// Seconds each step lasts.
    pub step_seconds: f64,
    /// Seconds of silence before each utterance.
    #[serde(default)]
    pub lead_seconds: f64,
    /// The steps in order.
    pub steps: Vec<Step>,
}

/// Why a scenario file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// It cannot be read.
    #[error("cannot read the scenario {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// It is not a scenario.
    #[error("{path} is not a scenario file (run scripts/make-scenario): {source}")]
    Parse {
        /// The file.
        path: String,
        /// Why.
        source: serde_json::Error,
    },
    /// It has nothing to play.
    #[error("{path}: the scenario has no steps, or a step length that is not positive")]
    Empty {
        /// The file.
        path: String,
    },
}

impl Scenario {
    /// Reads `path`.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses `text`, the content of the file `path` (named in errors).
    pub fn parse(text: &str, path: &Path) -> Result<Self, ScenarioError> {
        let shown = path.display().to_string();
        let scenario: Scenario =
            serde_json::from_str(text).map_err(|source| ScenarioError::Parse {
                path: shown.clone(),
                source,
            })?;
        if scenario.steps.is_empty()
            || scenario.step_seconds.is_nan()
            || scenario.step_seconds <= 0.0
        {
            return Err(ScenarioError::Empty { path: shown });
        }
        Ok(scenario)
    }

    /// Seconds the whole scenario plays.
    pub fn duration_s(&self) -> f64 {
        self.step_seconds * self.steps.len() as f64
    }

    /// Judges the exchanges observed, in order, against the steps.
    pub fn judge(&self, exchanges: &[Exchange]) -> Judgement {
        let steps = self
            .steps
            .iter()
            .enumerate()
            .map(|(i, step)| {
                let got = exchanges.get(i).map(|e| e.replied.clone());
                let right = got.as_deref().is_some_and(|r| accepts(&step.expect, r));
                StepVerdict {
                    step: i,
                    say: step.say.clone(),
                    expect: step.expect.clone(),
                    heard: exchanges.get(i).map(|e| e.heard.clone()),
                    got,
                    right,
                }
            })
            .collect::<Vec<_>>();
        let extra = exchanges
            .iter()
            .skip(self.steps.len())
            .cloned()
            .collect::<Vec<_>>();
        let passed = extra.is_empty() && steps.iter().all(|s| s.right);
        Judgement {
            steps,
            extra,
            passed,
        }
    }
}

/// Whether `reply` is one of `expect`, compared as the user hears it: case, punctuation, a/an and the spaces
/// between words aside, since the robot speaks "motor cycle" (Whisper's spelling of a taught "motorcycle") just
/// as it speaks "motorcycle".
pub fn accepts(expect: &[String], reply: &str) -> bool {
    let reply_n = normalise(reply);
    let spoken = |s: &str| s.replace(' ', "");
    expect.iter().any(|e| {
        if e == ANY_NAME {
            reply_n == normalise(NO_IDEA) || reply_n.starts_with("this is ")
        } else {
            spoken(&normalise(e)) == spoken(&reply_n)
        }
    })
}

fn normalise(s: &str) -> String {
    let lower: String = s
        .chars()
        .map(|c| {
            if c.is_alphanumeric() || c.is_whitespace() {
                c.to_ascii_lowercase()
            } else {
                ' '
            }
        })
        .collect();
    lower
        .split_whitespace()
        .map(|w| if w == "an" { "a" } else { w })
        .collect::<Vec<_>>()
        .join(" ")
}

/// How one step went.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct StepVerdict {
    /// Its index.
    pub step: usize,
    /// What was said.
    pub say: String,
    /// What would have been right.
    pub expect: Vec<String>,
    /// What the robot heard, if it answered at all.
    pub heard: Option<String>,
    /// What it replied.
    pub got: Option<String>,
    /// Whether that was right.
    pub right: bool,
}

/// The verdict on a whole run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Judgement {
    /// Step by step.
    pub steps: Vec<StepVerdict>,
    /// Exchanges beyond the scenario's steps.
    pub extra: Vec<Exchange>,
    /// Every step right and nothing extra.
    pub passed: bool,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exchange::Times;

    fn step(say: &str, expect: &[&str]) -> Step {
        Step {
            say: say.into(),
            expect: expect.iter().map(|s| s.to_string()).collect(),
            photo: String::new(),
            view: String::new(),
            image: String::new(),
            wav: String::new(),
        }
    }

    fn exchange(heard: &str, replied: &str) -> Exchange {
        Exchange {
            heard: heard.into(),
            replied: replied.into(),
            at: Times {
                speech_end_ns: None,
                text_ns: None,
                decided_ns: 0,
                speaking_ns: None,
            },
        }
    }

    fn scenario() -> Scenario {
        Scenario {
            step_seconds: 7.0,
            lead_seconds: 1.0,
            steps: vec![
                step("What is this?", &["I have no idea."]),
                step("This is an apple.", &["O.K."]),
                step("What is this?", &[ANY_NAME]),
            ],
        }
    }

    #[test]
    fn replies_compare_as_heard() {
        let e = vec!["This is an apple.".to_string()];
        assert!(accepts(&e, "this is a apple"));
        assert!(!accepts(&e, "This is a pear."));
        let compound = vec!["This is a motorcycle.".to_string()];
        assert!(accepts(&compound, "This is a motor cycle."));
        assert!(!accepts(&compound, "This is a motor."));
        let any = vec![ANY_NAME.to_string()];
        assert!(accepts(&any, "I have no idea."));
        assert!(accepts(&any, "This is a cup."));
        assert!(!accepts(&any, "O.K."));
        assert!(!accepts(&any, ""));
    }

    #[test]
    fn every_step_right_passes_and_an_extra_exchange_fails() {
        let s = scenario();
        let mut seen = vec![
            exchange("What is this?", "I have no idea."),
            exchange("This is an apple.", "O.K."),
            exchange("What is this?", "This is an apple."),
        ];
        assert!(s.judge(&seen).passed);
        seen.push(exchange("This is an apple.", ""));
        let j = s.judge(&seen);
        assert!(!j.passed);
        assert_eq!(j.extra.len(), 1);
    }

    #[test]
    fn a_missing_or_wrong_reply_fails_at_its_step() {
        let s = scenario();
        let j = s.judge(&[exchange("What is this?", "O.K.")]);
        assert!(!j.passed);
        assert!(!j.steps[0].right);
        assert_eq!(j.steps[1].got, None);
    }

    #[test]
    fn bad_files_are_reported() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("none.json");
        assert!(matches!(
            Scenario::load(&missing),
            Err(ScenarioError::Read { .. })
        ));
        let bad = dir.path().join("bad.json");
        std::fs::write(&bad, "{ not json").unwrap();
        assert!(matches!(
            Scenario::load(&bad),
            Err(ScenarioError::Parse { .. })
        ));
        let empty = dir.path().join("empty.json");
        std::fs::write(&empty, r#"{"step_seconds": 7, "steps": []}"#).unwrap();
        assert!(matches!(
            Scenario::load(&empty),
            Err(ScenarioError::Empty { .. })
        ));
    }
}
