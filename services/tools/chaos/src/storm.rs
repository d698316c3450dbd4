//! The storm during a replayed dialogue (`chaos --dialogue scenario.json`).
//!
//! Before the storm the replay runs once through the whole scenario, teaching every name; the names in the
//! controller's memory file are then noted. For the storm, camera and listener are swapped to a replay of the
//! questions only: a killed camera or listener starts its replay over, out of step with the other, and a name
//! taught out of step would be a wrong name taught by the test, not one the controller lost. After the storm the
//! memory file must still hold every noted name, and one question pass — camera and listener restarted
//! together, so in step again — must get the right answers.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::scenario::{named, Question, ScenarioFolder};
use anyhow::{bail, Context};
use shared::{clock, Domain, Value};
use supervisor::command_line::{split_words, CommandSpec};
use supervisor::control::{self, Request};

use super::status;

const CAMERA: &str = "camera";
const LISTENER: &str = "listener";
const CONTROLLER: &str = "controller";

fn say(json: bool, line: String) {
    if json {
        eprintln!("{line}");
    } else {
        println!("{line}");
    }
}

/// What the check after the storm needs.
pub struct Replay {
    /// Seconds each step of the replay lasts.
    step_seconds: f64,
    questions: Vec<Question>,
    memory: PathBuf,
    names: Vec<String>,
}

/// One exchange on the `dialogue` key: when it was written, what was heard, what was replied.
struct Exchange {
    written_ns: u64,
    heard: String,
    replied: String,
}

/// Follows the `dialogue` key.
struct Follower {
    last_ns: u64,
}

impl Follower {
    fn new(space: &blackboard::Space) -> Self {
        Self {
            last_ns: space
                .entry(shared::keys::DIALOGUE)
                .map_or(0, |e| e.header.written_ns),
        }
    }

    /// The newest exchange written since the last call, if any.
    fn poll(&mut self, space: &blackboard::Space) -> Option<Exchange> {
        let e = space.entry(shared::keys::DIALOGUE)?;
        if e.header.written_ns <= self.last_ns {
            return None;
        }
        self.last_ns = e.header.written_ns;
        let Some(Value::Text(t)) = e.small_value(clock::now_ns()) else {
            return None;
        };
        let (heard, replied) = t.split_once('\t').unwrap_or(("", t.as_str()));
        Some(Exchange {
            written_ns: e.header.written_ns,
            heard: heard.to_owned(),
            replied: replied.to_owned(),
        })
    }

    /// Every exchange until `until`, printed as it comes.
    fn collect(&mut self, json: bool, space: &blackboard::Space, until: Instant) -> Vec<Exchange> {
        let mut all = Vec::new();
        while Instant::now() < until {
            if let Some(x) = self.poll(space) {
                say(json, format!("  heard {:?} → {:?}", x.heard, x.replied));
                all.push(x);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        all
    }
}

/// The value of `--flag` in an agent's command line.
fn flag_value(command: &str, flag: &str) -> Option<String> {
    let words = split_words(command).ok()?;
    let i = words.iter().position(|w| w == flag)?;
    words.get(i + 1).cloned()
}

/// `command` with the value of `--source` replaced.
fn with_source(command: &str, source: &str) -> anyhow::Result<String> {
    let mut c = CommandSpec::parse(command).with_context(|| format!("parse {command:?}"))?;
    match c.args.iter().position(|a| a == "--source") {
        Some(i) if i + 1 < c.args.len() => c.args[i + 1] = source.to_owned(),
        _ => c.args.extend(["--source".to_owned(), source.to_owned()]),
    }
    Ok(c.to_string())
}

/// Names in a memory file (none when it does not exist yet).
fn names_in(memory: &Path) -> anyhow::Result<Vec<String>> {
    let store = memory::MemoryStore::new(memory);
    // The dimension is the vision model's; the file says which when it is not the default model's.
    let set = match store.load(384) {
        Err(memory::StoreError::WrongDimension { found, .. }) => store.load(found),
        other => other,
    }
    .with_context(|| format!("read the memory {}", memory.display()))?;
    let mut v = set.map(|s| s.vocabulary().to_vec()).unwrap_or_default();
    v.sort();
    Ok(v)
}

fn command_of(domain: &Domain, agent: &str) -> anyhow::Result<String> {
    let s = status(domain)?;
    match s.agent(agent) {
        Some(a) => Ok(a.command.clone()),
        None => bail!("--dialogue needs an agent named {agent} in the process set"),
    }
}

fn send(domain: &Domain, request: Request) -> anyhow::Result<()> {
    let r = control::send(domain, &request, Duration::from_secs(60))?;
    if !r.ok {
        bail!("{request:?}: {}", r.message);
    }
    Ok(())
}

/// The teaching pass and the switch to the question replay.
pub fn before_storm(
    json: bool,
    domain: &Domain,
    space: &blackboard::Space,
    path: &Path,
) -> anyhow::Result<Replay> {
    let folder = ScenarioFolder::load(path)?;
    let scenario = &folder.scenario;
    let memory = flag_value(&command_of(domain, CONTROLLER)?, "--memory")
        .map(PathBuf::from)
        .context("the controller's command line names no --memory file")?;
    let listener = command_of(domain, LISTENER)?;
    let camera = command_of(domain, CAMERA)?;
    let pass = Duration::from_secs_f64(scenario.duration_s());
    say(
        json,
        format!(
            "chaos: teaching pass: {} steps of {:.0} s ({:.0} s)",
            scenario.steps.len(),
            scenario.step_seconds,
            pass.as_secs_f64()
        ),
    );
    // Camera and listener started before the wait for every connection: restarted now, they start the
    // scenario together.
    let mut follow = Follower::new(space);
    send(
        domain,
        Request::Restart {
            name: CAMERA.into(),
        },
    )?;
    send(
        domain,
        Request::Restart {
            name: LISTENER.into(),
        },
    )?;
    let taught = follow.collect(json, space, Instant::now() + pass + Duration::from_secs(3));
    let names = names_in(&memory)?;
    say(
        json,
        format!(
            "chaos: {} exchanges; the memory {} holds {names:?}",
            taught.len(),
            memory.display()
        ),
    );
    let qdir = supervisor::paths::run_dir(domain).join("chaos-questions");
    let questions = folder.write_question_replay(&qdir)?;
    let images = format!("folder:{}", qdir.join("images").display());
    let audio = format!("wav:{}", qdir.join("audio/*.wav").display());
    send(
        domain,
        Request::Swap {
            name: CAMERA.into(),
            spec: with_source(&camera, &images)?,
        },
    )?;
    send(
        domain,
        Request::Swap {
            name: LISTENER.into(),
            spec: with_source(&listener, &audio)?,
        },
    )?;
    say(
        json,
        format!(
            "chaos: camera and listener now replay the {} questions only",
            questions.len()
        ),
    );
    Ok(Replay {
        step_seconds: scenario.step_seconds,
        questions,
        memory,
        names,
    })
}

/// The memory kept every name; one question pass in step gets the right answers.
pub fn after_storm(
    json: bool,
    domain: &Domain,
    space: &blackboard::Space,
    r: &Replay,
) -> Vec<String> {
    let mut problems = Vec::new();
    match names_in(&r.memory) {
        Ok(now) => {
            let lost: Vec<&String> = r.names.iter().filter(|n| !now.contains(n)).collect();
            say(
                json,
                format!("chaos: after the storm the memory holds {now:?}"),
            );
            if r.names.is_empty() {
                problems.push("the teaching pass taught no name".to_owned());
            }
            if !lost.is_empty() {
                problems.push(format!("the controller lost learned names: {lost:?}"));
            }
        }
        Err(e) => problems.push(format!("after the storm: {e:#}")),
    }
    let step = r.step_seconds;
    let mut follow = Follower::new(space);
    let restarted = send(
        domain,
        Request::Restart {
            name: CAMERA.into(),
        },
    )
    .and_then(|()| {
        send(
            domain,
            Request::Restart {
                name: LISTENER.into(),
            },
        )
    });
    if let Err(e) = restarted {
        problems.push(format!("after the storm: {e:#}"));
        return problems;
    }
    let t0 = clock::now_ns();
    say(
        json,
        format!(
            "chaos: question pass after the storm ({} questions)",
            r.questions.len()
        ),
    );
    let until = Instant::now() + Duration::from_secs_f64(step * r.questions.len() as f64 + 1.0);
    let heard = follow.collect(json, space, until);
    let mut right = 0;
    let mut checked = 0;
    for (n, q) in r.questions.iter().enumerate() {
        // The reply to question n comes while its image is shown: within step n of the replay.
        let replies: Vec<&Exchange> = heard
            .iter()
            .filter(|x| {
                x.written_ns >= t0 && ((x.written_ns - t0) as f64 / 1e9 / step) as usize == n
            })
            .collect();
        let Some(want) = &q.right else {
            continue;
        };
        checked += 1;
        match replies.last() {
            Some(x) if &x.replied == want => right += 1,
            Some(x) => problems.push(format!(
                "after the storm, question {n} ({}) got {:?} (heard {:?}), not {want:?}{}",
                q.photo,
                x.replied,
                x.heard,
                named(&x.replied).map_or(String::new(), |_| " (a wrong name)".to_owned())
            )),
            None => problems.push(format!(
                "after the storm, question {n} ({}) got no reply",
                q.photo
            )),
        }
    }
    say(
        json,
        format!("chaos: after the storm {right} of {checked} questions got the right answer"),
    );
    problems
}
