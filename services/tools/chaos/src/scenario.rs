//! The replay scenario as the chaos test uses it (`scenario.json`, written by `scripts/scenario/make_scenario.py`,
//! read by [`dialogue_follower::Scenario`]): the question-only replay made of its steps, and which reply is right
//! for each question once the whole dialogue has been taught.
//!
//! After the whole scenario has been taught, a question's right reply is its own `expect` when that names the
//! object; a question whose `expect` is "I have no idea." or `any_name` (asked before the object was named) is
//! right with the reply of a later question about the same photo, and unchecked when there is none.

use std::path::{Path, PathBuf};

use dialogue_follower::scenario::{Scenario, ScenarioError, Step, ANY_NAME, NO_IDEA};

/// Why the question-only replay cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The scenario cannot be read.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The question-only replay cannot be written.
    #[error("write the question replay in {path}: {source}")]
    Write {
        /// The folder.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The scenario asks nothing.
    #[error("{0} holds no question (\"What is this?\" step)")]
    NoQuestion(PathBuf),
}

/// A scenario and the folder that holds it with its `images/` and `audio/`.
#[derive(Debug, Clone)]
pub struct ScenarioFolder {
    /// The folder holding `scenario.json`, `images/` and `audio/`.
    pub dir: PathBuf,
    /// The scenario.
    pub scenario: Scenario,
}

/// A question of the question-only replay and the reply that is right once everything is taught.
#[derive(Debug, Clone, PartialEq)]
pub struct Question {
    /// Index of the step in the scenario.
    pub step: usize,
    /// The photo shown.
    pub photo: String,
    /// The right reply (`None`: any reply counts).
    pub right: Option<String>,
}

impl ScenarioFolder {
    /// Reads `scenario.json` (its folder holds the images and sounds).
    pub fn load(path: &Path) -> Result<Self, ReplayError> {
        Ok(Self::of(path, Scenario::load(path)?))
    }

    /// The scenario read from the file `path`.
    fn of(path: &Path, scenario: Scenario) -> Self {
        Self {
            dir: path.parent().map(Path::to_path_buf).unwrap_or_default(),
            scenario,
        }
    }

    /// The "What is this?" steps in order, each with the reply that is right after the whole dialogue.
    pub fn questions(&self) -> Vec<Question> {
        let is_question = |s: &Step| s.say.trim().to_lowercase().starts_with("what is this");
        let names = |s: &Step| -> Option<String> {
            s.expect
                .iter()
                .find(|e| e.as_str() != NO_IDEA && e.as_str() != ANY_NAME)
                .cloned()
        };
        let steps = &self.scenario.steps;
        steps
            .iter()
            .enumerate()
            .filter(|(_, s)| is_question(s))
            .map(|(i, s)| {
                let right = names(s).or_else(|| {
                    steps[i + 1..]
                        .iter()
                        .filter(|l| is_question(l) && l.photo == s.photo)
                        .find_map(names)
                });
                Question {
                    step: i,
                    photo: s.photo.clone(),
                    right,
                }
            })
            .collect()
    }

    /// Writes `dir/images/` and `dir/audio/` with links to the questions' images and sounds, numbered in order,
    /// so a camera folder source and a listener wav list replay only the questions. Returns the questions.
    pub fn write_question_replay(&self, dir: &Path) -> Result<Vec<Question>, ReplayError> {
        let questions = self.questions();
        if questions.is_empty() {
            return Err(ReplayError::NoQuestion(self.dir.join("scenario.json")));
        }
        let err = |source| ReplayError::Write {
            path: dir.to_owned(),
            source,
        };
        for sub in ["images", "audio"] {
            let d = dir.join(sub);
            if d.exists() {
                std::fs::remove_dir_all(&d).map_err(err)?;
            }
            std::fs::create_dir_all(&d).map_err(err)?;
        }
        for (n, q) in questions.iter().enumerate() {
            let step = &self.scenario.steps[q.step];
            for (sub, file) in [("images", &step.image), ("audio", &step.wav)] {
                let ext = Path::new(file)
                    .extension()
                    .and_then(|e| e.to_str())
                    .unwrap_or("");
                let link = dir.join(sub).join(format!("q{n:02}.{ext}"));
                std::os::unix::fs::symlink(self.dir.join(sub).join(file), link).map_err(err)?;
            }
        }
        Ok(questions)
    }
}

/// The name in a reply "This is a cup." (`None` for any other reply).
pub fn named(reply: &str) -> Option<&str> {
    let r = reply.trim().strip_prefix("This is ")?;
    let r = r
        .strip_prefix("a ")
        .or_else(|| r.strip_prefix("an "))
        .unwrap_or(r);
    Some(r.trim_end_matches('.'))
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = r#"{"step_seconds": 7.0, "lead_seconds": 1.0, "steps": [
      {"photo": "cat.png", "say": "What is this?", "expect": ["I have no idea."], "image": "s0.png", "wav": "s0.wav"},
      {"photo": "cat.png", "say": "This is a cat.", "expect": ["O.K."], "image": "s1.png", "wav": "s1.wav"},
      {"photo": "cat.png", "say": "What is this?", "expect": ["This is a cat."], "image": "s2.png", "wav": "s2.wav"},
      {"photo": "rocket.jpg", "say": "What is this?", "expect": ["any_name"], "image": "s3.jpg", "wav": "s3.wav"},
      {"photo": "bike.png", "say": "What is this?", "expect": ["I have no idea."], "image": "s4.png", "wav": "s4.wav"}
    ]}"#;

    fn parse(text: &str, path: &Path) -> Result<ScenarioFolder, ScenarioError> {
        Scenario::parse(text, path).map(|s| ScenarioFolder::of(path, s))
    }

    #[test]
    fn questions_get_the_reply_right_after_the_whole_dialogue() {
        let s = parse(TEXT, Path::new("/x/scenario.json")).unwrap();
        let q = s.questions();
        let right: Vec<_> = q.iter().map(|q| (q.step, q.right.as_deref())).collect();
        assert_eq!(
            right,
            [
                (0, Some("This is a cat.")),
                (2, Some("This is a cat.")),
                (3, None),
                (4, None)
            ]
        );
        assert_eq!(s.dir, Path::new("/x"));
    }

    #[test]
    fn the_question_replay_links_images_and_sounds_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let s = parse(TEXT, &dir.path().join("scenario.json")).unwrap();
        let out = dir.path().join("q");
        s.write_question_replay(&out).unwrap();
        let target = std::fs::read_link(out.join("images/q02.jpg")).unwrap();
        assert_eq!(target, dir.path().join("images/s3.jpg"));
        assert!(std::fs::read_link(out.join("audio/q00.wav")).is_ok());
        // Written again (a second run in the same folder) it starts over.
        s.write_question_replay(&out).unwrap();
        assert_eq!(std::fs::read_dir(out.join("audio")).unwrap().count(), 4);
    }

    #[test]
    fn bad_files_are_named() {
        let e = parse("{", Path::new("/x/s.json")).unwrap_err();
        assert!(
            e.to_string().contains("/x/s.json is not a scenario file"),
            "{e}"
        );
    }

    #[test]
    fn names_are_read_from_replies() {
        assert_eq!(named("This is a cup."), Some("cup"));
        assert_eq!(named("This is an apple."), Some("apple"));
        assert_eq!(named("I have no idea."), None);
    }
}
