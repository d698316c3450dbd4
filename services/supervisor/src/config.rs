//! The process-set file (`config/whatisthis.toml`): which agents run, with what command line, how they are
//! restarted, and what a profile (`--replay`) changes. Loading checks everything a user can get wrong and says
//! where; it never starts anything.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

use crate::command_line::{self, CommandSpec, SpecError};

/// What can be wrong with a process-set file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("cannot read the process-set file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not TOML, or not the expected shape; the message carries line and column.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The TOML parser's message (with line, column and the offending text).
        message: String,
    },
    /// The content is well-formed but makes no sense.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// An agent's arguments cannot be expanded.
    #[error("{path}: agent {agent}: {source}")]
    Spec {
        /// The file.
        path: PathBuf,
        /// The agent.
        agent: String,
        /// Why.
        source: SpecError,
    },
}

/// When a stopped agent is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Never: an exit is final.
    Never,
    /// When it exits with a non-zero code or is killed by a signal.
    OnFailure,
    /// Whenever it exits.
    Always,
}

/// Restart behaviour of one agent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Policy {
    /// When to restart.
    pub restart: RestartPolicy,
    /// Delay before the first restart after a quick failure; doubled for each further one.
    pub backoff_initial: Duration,
    /// Longest delay between restarts.
    pub backoff_max: Duration,
    /// An agent that ran at least this long before it died is restarted at once and its backoff is reset.
    pub min_uptime: Duration,
    /// At most this many restarts within `window`; one more and the agent is given up.
    pub max_restarts: u32,
    /// The window of `max_restarts`.
    pub window: Duration,
}

/// One agent as it will be run.
#[derive(Debug, Clone)]
pub struct AgentSpec {
    /// Unique name (`restart NAME`, log file name).
    pub name: String,
    /// Its command line (binary name or path, and arguments, expanded).
    pub command: CommandSpec,
    /// Extra environment.
    pub env: BTreeMap<String, String>,
    /// Restart behaviour.
    pub policy: Policy,
    /// Whether this is the blackboard daemon: started first, waited for, stopped last.
    pub daemon: bool,
    /// CPUs the process (and every thread it starts) may run on; empty: wherever the scheduler likes.
    pub cpus: Vec<usize>,
}

/// Settings of the supervisor itself.
#[derive(Debug, Clone)]
pub struct Settings {
    /// Seconds between SIGTERM and SIGKILL when an agent is stopped.
    pub stop_timeout: Duration,
    /// How long to wait for the daemon to serve before starting the other agents anyway.
    pub ready_timeout: Duration,
    /// Where agents' log files go (default: the run directory's `logs/`).
    pub log_dir: Option<PathBuf>,
    /// Folders searched for agent binaries before `PATH`.
    pub bin_dirs: Vec<PathBuf>,
    /// The folder agents run in, against which relative paths in their command lines are taken (default: the
    /// supervisor's own working directory).
    pub workdir: Option<PathBuf>,
}

/// A loaded and checked process set.
#[derive(Debug, Clone)]
pub struct ProcessSet {
    /// The file it came from.
    pub path: PathBuf,
    /// The profile applied, if any.
    pub profile: Option<String>,
    /// Supervisor settings.
    pub settings: Settings,
    /// Agents in start order (the daemon first).
    pub agents: Vec<AgentSpec>,
}

impl ProcessSet {
    /// The agent called `name`, or an error listing the names there are.
    pub fn agent(&self, name: &str) -> Result<&AgentSpec, String> {
        self.agents
            .iter()
            .find(|a| a.name == name)
            .ok_or_else(|| unknown_agent(name, self.agents.iter().map(|a| a.name.as_str())))
    }

    /// The set without the agent `name` (`up --without`: e.g. the camera and the listener while a recording
    /// plays their keys).
    pub fn without(mut self, name: &str) -> Result<Self, String> {
        if self.agent(name)?.daemon {
            return Err(format!(
                "{name} is the blackboard daemon: every other agent needs it"
            ));
        }
        self.agents.retain(|a| a.name != name);
        Ok(self)
    }

    /// The set with one more agent, `recorder`: `bb record -o FILE` of every key, started right after the daemon
    /// so it sees the others' first writes, and never restarted (a new recorder would start the file again).
    pub fn with_recorder(mut self, file: &Path) -> Result<Self, String> {
        let file =
            std::path::absolute(file).map_err(|e| format!("--record {}: {e}", file.display()))?;
        let at = self
            .agents
            .iter()
            .position(|a| a.daemon)
            .map_or(0, |i| i + 1);
        let policy = Policy {
            restart: RestartPolicy::Never,
            backoff_initial: Duration::from_millis(100),
            backoff_max: Duration::from_secs(5),
            min_uptime: Duration::from_secs(1),
            max_restarts: 0,
            window: Duration::from_secs(60),
        };
        let recorder = AgentSpec {
            name: "recorder".into(),
            command: CommandSpec {
                program: "bb".into(),
                args: vec!["record".into(), "-o".into(), file.display().to_string()],
            },
            env: BTreeMap::new(),
            policy,
            daemon: false,
            cpus: Vec::new(),
        };
        if self.agent(&recorder.name).is_ok() {
            return Err("the process set already has an agent called recorder".into());
        }
        self.agents.insert(at, recorder);
        Ok(self)
    }
}

/// "no agent called X (agents: …)".
pub fn unknown_agent<'a>(name: &str, known: impl Iterator<Item = &'a str>) -> String {
    let known: Vec<&str> = known.collect();
    format!(
        "no agent called {name:?} (agents: {})",
        if known.is_empty() {
            "none".to_owned()
        } else {
            known.join(", ")
        }
    )
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    #[serde(default)]
    supervisor: SupervisorSection,
    #[serde(default)]
    defaults: PolicySection,
    #[serde(default)]
    agent: Vec<AgentSection>,
    #[serde(default)]
    profiles: BTreeMap<String, BTreeMap<String, Override>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct SupervisorSection {
    stop_timeout: Option<f64>,
    ready_timeout: Option<f64>,
    log_dir: Option<String>,
    #[serde(default)]
    bin_dirs: Vec<String>,
    workdir: Option<String>,
}

/// A section of the file with the restart-policy keys that `[defaults]` and every `[[agent]]` take, declared
/// once so the two cannot drift apart. They follow the section's own keys, the order serde lists them in when
/// it refuses an unknown one.
macro_rules! section_with_policy {
    ($(#[$meta:meta])* struct $name:ident { $($(#[$field_meta:meta])* $field:ident: $ty:ty,)* }) => {
        $(#[$meta])*
        struct $name {
            $($(#[$field_meta])* $field: $ty,)*
            restart: Option<RestartPolicy>,
            backoff_initial: Option<f64>,
            backoff_max: Option<f64>,
            min_uptime: Option<f64>,
            max_restarts: Option<u32>,
            window: Option<f64>,
        }
    };
}

section_with_policy! {
    #[derive(Debug, Default, Clone, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct PolicySection {}
}

section_with_policy! {
    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct AgentSection {
        name: String,
        binary: String,
        #[serde(default)]
        args: Vec<String>,
        #[serde(default)]
        env: BTreeMap<String, String>,
        daemon: Option<bool>,
        #[serde(default)]
        cpus: Vec<i64>,
        #[serde(default = "yes")]
        enabled: bool,
        /// The agent's own structured settings (the bridge's), handed to it as JSON.
        settings: Option<toml::Table>,
    }
}

impl AgentSection {
    fn policy(&self) -> PolicySection {
        PolicySection {
            restart: self.restart,
            backoff_initial: self.backoff_initial,
            backoff_max: self.backoff_max,
            min_uptime: self.min_uptime,
            max_restarts: self.max_restarts,
            window: self.window,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Override {
    binary: Option<String>,
    args: Option<Vec<String>>,
    #[serde(default)]
    env: BTreeMap<String, String>,
    cpus: Option<Vec<i64>>,
    enabled: Option<bool>,
    settings: Option<toml::Table>,
}

fn yes() -> bool {
    true
}

/// Reads, parses and checks `path`, applying `profile` (e.g. `"replay"`) when given.
pub fn load(path: &Path, profile: Option<&str>) -> Result<ProcessSet, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_owned(),
        source,
    })?;
    parse(&text, path, profile)
}

/// Parses and checks the text of a process-set file; `path` is used in messages and to resolve relative paths.
pub fn parse(text: &str, path: &Path, profile: Option<&str>) -> Result<ProcessSet, ConfigError> {
    let file: File = toml::from_str(text).map_err(|e| ConfigError::Parse {
        path: path.to_owned(),
        message: e.to_string().trim_end().to_owned(),
    })?;
    let invalid = |message: String| ConfigError::Invalid {
        path: path.to_owned(),
        message,
    };
    let base = path
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let settings = settings(&file.supervisor, &base).map_err(invalid)?;

    let mut names = HashSet::new();
    for a in &file.agent {
        check_name(&a.name).map_err(invalid)?;
        if !names.insert(a.name.clone()) {
            return Err(invalid(format!(
                "two agents are called {:?}; names must be unique",
                a.name
            )));
        }
    }
    let overrides = match profile {
        None => BTreeMap::new(),
        Some(p) => {
            let Some(o) = file.profiles.get(p) else {
                let known: Vec<&str> = file.profiles.keys().map(String::as_str).collect();
                return Err(invalid(format!(
                    "no profile [profiles.{p}] (profiles: {})",
                    if known.is_empty() {
                        "none".to_owned()
                    } else {
                        known.join(", ")
                    }
                )));
            };
            o.iter().collect()
        }
    };
    for (pname, prof) in &file.profiles {
        for name in prof.keys() {
            if !names.contains(name) {
                return Err(invalid(format!(
                    "[profiles.{pname}.{name}]: {}",
                    unknown_agent(name, file.agent.iter().map(|a| a.name.as_str()))
                )));
            }
        }
    }

    let mut agents = Vec::new();
    for a in &file.agent {
        let o = overrides.get(&a.name);
        if !o.and_then(|o| o.enabled).unwrap_or(a.enabled) {
            continue;
        }
        let binary = o
            .and_then(|o| o.binary.clone())
            .unwrap_or_else(|| a.binary.clone());
        let args = o
            .and_then(|o| o.args.clone())
            .unwrap_or_else(|| a.args.clone());
        let spec_err = |source| ConfigError::Spec {
            path: path.to_owned(),
            agent: a.name.clone(),
            source,
        };
        let command = CommandSpec::from_parts(&binary, &args).map_err(spec_err)?;
        let mut env = BTreeMap::new();
        for (k, v) in a
            .env
            .iter()
            .chain(o.map(|o| o.env.iter()).into_iter().flatten())
        {
            env.insert(k.clone(), command_line::expand(v).map_err(spec_err)?);
        }
        if let Some(table) = o.and_then(|o| o.settings.as_ref()).or(a.settings.as_ref()) {
            let expanded = expand_settings(&toml::Value::Table(table.clone())).map_err(spec_err)?;
            // A TOML table of strings, numbers, booleans, arrays and tables always has a JSON form.
            let json = serde_json::to_string(&expanded).unwrap_or_default();
            env.insert(shared::domain::AGENT_SETTINGS_ENV.to_owned(), json);
        }
        let policy = policy(&file.defaults, &a.policy())
            .map_err(|m| invalid(format!("agent {}: {m}", a.name)))?;
        let daemon = a
            .daemon
            .unwrap_or_else(|| command_line::file_name(&binary) == "blackboardd");
        let cpus = o.and_then(|o| o.cpus.as_ref()).unwrap_or(&a.cpus);
        let cpus = check_cpus(cpus, &usable_cpus())
            .map_err(|m| invalid(format!("agent {}: {m}", a.name)))?;
        agents.push(AgentSpec {
            name: a.name.clone(),
            command,
            env,
            policy,
            daemon,
            cpus,
        });
    }
    if agents.iter().filter(|a| a.daemon).count() > 1 {
        return Err(invalid(
            "more than one agent is the blackboard daemon (daemon = true); a domain has one".into(),
        ));
    }
    if agents.is_empty() {
        return Err(invalid(
            "no [[agent]] to run: add at least the daemon (name = \"blackboardd\", binary = \"blackboardd\")"
                .into(),
        ));
    }
    // The daemon first, the others in file order.
    agents.sort_by_key(|a| !a.daemon);
    Ok(ProcessSet {
        path: path.to_owned(),
        profile: profile.map(str::to_owned),
        settings,
        agents,
    })
}

/// `settings` with `${VAR}` (and a leading `~`) expanded in every string, as in arguments.
fn expand_settings(v: &toml::Value) -> Result<toml::Value, command_line::SpecError> {
    Ok(match v {
        toml::Value::String(s) => toml::Value::String(command_line::expand(s)?),
        toml::Value::Array(items) => toml::Value::Array(
            items
                .iter()
                .map(expand_settings)
                .collect::<Result<_, _>>()?,
        ),
        toml::Value::Table(t) => toml::Value::Table(
            t.iter()
                .map(|(k, v)| Ok((k.clone(), expand_settings(v)?)))
                .collect::<Result<_, command_line::SpecError>>()?,
        ),
        other => other.clone(),
    })
}

/// The CPUs this process may use (its own affinity, which a child can only narrow), in ascending order.
fn usable_cpus() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set, and sched_getaffinity writes at most its size.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    }
}

/// `cpus = [..]` of an agent: each CPU once, each one this machine lets us use.
fn check_cpus(cpus: &[i64], usable: &[usize]) -> Result<Vec<usize>, String> {
    let list = |cs: &[usize]| {
        cs.iter()
            .map(|c| c.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut out = Vec::with_capacity(cpus.len());
    for &c in cpus {
        let cpu = usize::try_from(c)
            .ok()
            .filter(|c| usable.contains(c))
            .ok_or_else(|| {
                format!(
                    "cpus: CPU {c} is not one this process may use (usable: {})",
                    list(usable)
                )
            })?;
        if out.contains(&cpu) {
            return Err(format!("cpus: CPU {cpu} is listed twice"));
        }
        out.push(cpu);
    }
    out.sort_unstable();
    Ok(out)
}

/// Agent names become file names and command words: keep them plain.
fn check_name(name: &str) -> Result<(), String> {
    let ok = !name.is_empty()
        && name.len() <= 48
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
    if ok {
        Ok(())
    } else {
        Err(format!(
            "agent name {name:?}: use 1 to 48 ASCII letters, digits, '-' or '_'"
        ))
    }
}

/// The longest duration any setting may have: a day. Anything longer is a typo (`stop_timeout = 3e30`), and
/// keeping every duration this short means adding one to an `Instant` can never overflow.
pub const MAX_SECONDS: f64 = 86_400.0;

/// The most restarts a window may allow.
pub const MAX_RESTARTS: u32 = 100_000;

fn secs(what: &str, v: f64) -> Result<Duration, String> {
    if v.is_finite() && (0.0..=MAX_SECONDS).contains(&v) {
        Ok(Duration::from_secs_f64(v))
    } else {
        Err(format!(
            "{what} = {v}: must be a number of seconds from 0 to {MAX_SECONDS} (a day)"
        ))
    }
}

fn settings(s: &SupervisorSection, base: &Path) -> Result<Settings, String> {
    let dir = |d: &str| -> Result<PathBuf, String> {
        let p = PathBuf::from(command_line::expand(d).map_err(|e| e.to_string())?);
        Ok(if p.is_absolute() { p } else { base.join(p) })
    };
    // Checked at load: an agent started in a folder that is not there would fail each start with a less clear
    // error, and `swap` would take paths against it.
    let workdir = |d: &str| -> Result<PathBuf, String> {
        let p = dir(d)?;
        std::path::absolute(&p)
            .ok()
            .filter(|p| p.is_dir())
            .ok_or_else(|| format!("workdir {d:?} ({}) is not a folder", p.display()))
    };
    Ok(Settings {
        stop_timeout: secs("stop_timeout", s.stop_timeout.unwrap_or(3.0))?,
        ready_timeout: secs("ready_timeout", s.ready_timeout.unwrap_or(10.0))?,
        log_dir: s.log_dir.as_deref().map(dir).transpose()?,
        bin_dirs: s
            .bin_dirs
            .iter()
            .map(|d| dir(d))
            .collect::<Result<_, _>>()?,
        workdir: s.workdir.as_deref().map(workdir).transpose()?,
    })
}

fn policy(defaults: &PolicySection, own: &PolicySection) -> Result<Policy, String> {
    let pick = |f: fn(&PolicySection) -> Option<f64>, name: &str, dflt: f64| {
        secs(name, f(own).or(f(defaults)).unwrap_or(dflt))
    };
    let p = Policy {
        restart: own
            .restart
            .or(defaults.restart)
            .unwrap_or(RestartPolicy::OnFailure),
        backoff_initial: pick(|p| p.backoff_initial, "backoff_initial", 0.1)?,
        backoff_max: pick(|p| p.backoff_max, "backoff_max", 5.0)?,
        min_uptime: pick(|p| p.min_uptime, "min_uptime", 1.0)?,
        max_restarts: own.max_restarts.or(defaults.max_restarts).unwrap_or(10),
        window: pick(|p| p.window, "window", 60.0)?,
    };
    if p.max_restarts > MAX_RESTARTS {
        return Err(format!(
            "max_restarts = {}: must be at most {MAX_RESTARTS}",
            p.max_restarts
        ));
    }
    if p.backoff_max < p.backoff_initial {
        return Err("backoff_max must not be smaller than backoff_initial".into());
    }
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[supervisor]
stop_timeout = 2

[defaults]
restart = "on-failure"
max_restarts = 4

[[agent]]
name = "camera"
binary = "camera"
args = ["--source", "v4l:0"]

[[agent]]
name = "blackboardd"
binary = "blackboardd"
restart = "always"

[profiles.replay.camera]
args = ["--source", "folder:/data/images"]
"#;

    fn p(text: &str, profile: Option<&str>) -> Result<ProcessSet, ConfigError> {
        parse(text, Path::new("/etc/x.toml"), profile)
    }

    #[test]
    fn daemon_goes_first_and_defaults_apply() {
        let set = p(GOOD, None).unwrap();
        assert_eq!(set.agents[0].name, "blackboardd");
        assert!(set.agents[0].daemon);
        assert_eq!(set.agents[0].policy.restart, RestartPolicy::Always);
        assert_eq!(set.agents[1].policy.max_restarts, 4);
        assert_eq!(set.agents[1].command.args, ["--source", "v4l:0"]);
        assert_eq!(set.settings.stop_timeout, Duration::from_secs(2));
    }

    #[test]
    fn workdir_is_the_files_folders_and_must_exist() {
        let with = |workdir: &str| {
            GOOD.replacen(
                "[supervisor]\n",
                &format!("[supervisor]\nworkdir = {workdir:?}\n"),
                1,
            )
        };
        assert_eq!(p(GOOD, None).unwrap().settings.workdir, None);
        // Relative to the file's folder (/etc), as the other paths of the section.
        let set = p(&with(".."), None).unwrap();
        assert_eq!(set.settings.workdir.as_deref(), Some(Path::new("/etc/..")));
        let e = p(&with("no-such-folder"), None).unwrap_err().to_string();
        assert!(
            e.contains("workdir") && e.contains("/etc/no-such-folder"),
            "{e}"
        );
    }

    #[test]
    fn a_profile_replaces_the_arguments() {
        let set = p(GOOD, Some("replay")).unwrap();
        assert_eq!(
            set.agent("camera").unwrap().command.args,
            ["--source", "folder:/data/images"]
        );
        let e = p(GOOD, Some("nope")).unwrap_err().to_string();
        assert!(e.contains("no profile [profiles.nope]"), "{e}");
    }

    #[test]
    fn settings_reach_the_agent_as_json_with_variables_expanded() {
        std::env::set_var("WIT_SETTINGS_TEST_PORT", "7501");
        let text = "[[agent]]\nname='bridge'\nbinary='bridge'\n[agent.settings]\nimport=['features']\n\
                    [agent.settings.zenoh]\nlisten.endpoints=['tcp/127.0.0.1:${WIT_SETTINGS_TEST_PORT}']\n\
                    [profiles.other.bridge.settings]\nimport=['name']\n";
        let json = |set: &ProcessSet| -> serde_json::Value {
            let env = &set.agent("bridge").unwrap().env;
            serde_json::from_str(&env[shared::domain::AGENT_SETTINGS_ENV]).unwrap()
        };
        let set = p(text, None).unwrap();
        assert_eq!(
            json(&set),
            serde_json::json!({"import": ["features"], "zenoh": {"listen": {"endpoints": ["tcp/127.0.0.1:7501"]}}})
        );
        assert_eq!(
            json(&p(text, Some("other")).unwrap()),
            serde_json::json!({"import": ["name"]})
        );
        let unset = text.replace("WIT_SETTINGS_TEST_PORT", "WIT_SETTINGS_TEST_UNSET");
        assert!(p(&unset, None).is_err());
        let none = p("[[agent]]\nname='a'\nbinary='x'\n", None).unwrap();
        assert!(!none
            .agent("a")
            .unwrap()
            .env
            .contains_key(shared::domain::AGENT_SETTINGS_ENV));
    }

    #[test]
    fn malformed_toml_says_line_and_column() {
        let e = p("[[agent]]\nname = \"a\"\nbinary = \n", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3"), "{e}");
        assert!(e.contains("column"), "{e}");
    }

    #[test]
    fn mistakes_are_named() {
        let dup = "[[agent]]\nname='a'\nbinary='x'\n[[agent]]\nname='a'\nbinary='y'\n";
        assert!(p(dup, None).unwrap_err().to_string().contains("two agents"));
        let typo = "[[agent]]\nname='a'\nbinary='x'\nrestrat='never'\n";
        assert!(p(typo, None).unwrap_err().to_string().contains("restrat"));
        let prof = "[[agent]]\nname='a'\nbinary='x'\n[profiles.replay.b]\nargs=[]\n";
        let e = p(prof, None).unwrap_err().to_string();
        assert!(e.contains("no agent called \"b\""), "{e}");
        let bad = "[[agent]]\nname='a b'\nbinary='x'\n";
        assert!(p(bad, None).unwrap_err().to_string().contains("agent name"));
        let policy = "[[agent]]\nname='a'\nbinary='x'\nrestart='sometimes'\n";
        assert!(p(policy, None)
            .unwrap_err()
            .to_string()
            .contains("sometimes"));
    }

    #[test]
    fn durations_out_of_range_are_refused_with_their_name() {
        for (key, value) in [
            ("stop_timeout", "1e30"),
            ("stop_timeout", "1e19"),
            ("stop_timeout", "nan"),
            ("stop_timeout", "inf"),
            ("stop_timeout", "-1"),
            ("ready_timeout", "86401"),
        ] {
            let text = format!("[supervisor]\n{key} = {value}\n[[agent]]\nname='a'\nbinary='x'\n");
            let e = p(&text, None).unwrap_err().to_string();
            assert!(
                e.contains(key) && e.contains("a day"),
                "{key} = {value}: {e}"
            );
        }
        for key in ["backoff_initial", "backoff_max", "min_uptime", "window"] {
            let text = format!("[defaults]\n{key} = 1e19\n[[agent]]\nname='a'\nbinary='x'\n");
            let e = p(&text, None).unwrap_err().to_string();
            assert!(e.contains(key), "{key}: {e}");
            let text = format!("[[agent]]\nname='a'\nbinary='x'\n{key} = -0.5\n");
            let e = p(&text, None).unwrap_err().to_string();
            assert!(e.contains(&format!("agent a: {key}")), "{key}: {e}");
        }
        let e = p(
            "[defaults]\nmax_restarts = 4000000000\n[[agent]]\nname='a'\nbinary='x'\n",
            None,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("max_restarts"), "{e}");
        let ok = "[supervisor]\nstop_timeout = 86400\n[[agent]]\nname='a'\nbinary='x'\n";
        assert_eq!(
            p(ok, None).unwrap().settings.stop_timeout,
            Duration::from_secs(86_400)
        );
    }

    #[test]
    fn cpus_pin_an_agent_and_bad_cpus_are_named() {
        let usable = usable_cpus();
        let first = usable[0];
        let text = format!(
            "[[agent]]\nname='blackboardd'\nbinary='blackboardd'\ncpus=[{first}]\n\
             [[agent]]\nname='camera'\nbinary='camera'\n\
             [profiles.pinned.camera]\ncpus=[{first}]\n"
        );
        let set = p(&text, None).unwrap();
        assert_eq!(set.agent("blackboardd").unwrap().cpus, [first]);
        assert!(
            set.agent("camera").unwrap().cpus.is_empty(),
            "no pinning unless asked"
        );
        let set = p(&text, Some("pinned")).unwrap();
        assert_eq!(set.agent("camera").unwrap().cpus, [first]);

        let with = |cpus: &str| format!("[[agent]]\nname='a'\nbinary='x'\ncpus={cpus}\n");
        let e = p(&with("[4096]"), None).unwrap_err().to_string();
        assert!(e.contains("agent a: cpus: CPU 4096 is not one"), "{e}");
        assert!(e.contains(&format!("usable: {first}")), "{e}");
        let e = p(&with("[-1]"), None).unwrap_err().to_string();
        assert!(e.contains("CPU -1"), "{e}");
        let e = p(&with(&format!("[{first}, {first}]")), None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("listed twice"), "{e}");
        let e = p(&with("'0-1'"), None).unwrap_err().to_string();
        assert!(e.contains("cpus"), "{e}");
        assert_eq!(check_cpus(&[3, 1], &[0, 1, 2, 3]).unwrap(), [1, 3]);
    }
}
