//! The agent kit: how every agent and blackboard program starts and ends, written once — the arguments they
//! all take (`--domain`), logging, connecting to the domain's blackboard, the stop signal and the exit status.
//!
//! A binary flattens [`AgentArgs`] into its arguments and begins its run with [`start`]. It opens first what
//! can fail without a daemon (a device, a model), so that is reported at once instead of after the wait, then
//! [`Agent::connect`]s; its `main` returns [`exit`] of the run. A SIGINT or SIGTERM while it waits for the daemon
//! is a normal end (`connect` gives `None`), as it is later: every wait of this crate returns on it, and
//! [`termination_requested`] says whether it came.
//!
//! The validity and size an agent writes a system key with are the key's declaration (`shared::keys::validity`,
//! `shared::keys::max_len`), never a constant of the agent's own.
//!
//! This module must never do a program's own work or choose its exit status for it: it only starts programs,
//! connects them and reports how they ended.

use std::fmt::Display;
use std::process::ExitCode;

use shared::domain::DomainError;
use shared::Domain;

use crate::{Error, Space, SpaceBuilder};

pub use crate::signals::termination_requested;

/// The arguments every agent and blackboard program takes; a binary's own arguments flatten it
/// (`#[command(flatten)]`).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct AgentArgs {
    /// Isolation domain; default: $WHATISTHIS_DOMAIN or "default".
    // Global, so a program with subcommands takes it before or after the subcommand.
    #[arg(long, global = true)]
    pub domain: Option<String>,
}

/// Why a program could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// `--domain` (or `$WHATISTHIS_DOMAIN`) is not a domain name.
    #[error(transparent)]
    Domain(#[from] DomainError),
    /// The domain's blackboard could not be reached.
    #[error("cannot connect to the blackboard of {domain}")]
    Connect {
        /// The domain.
        domain: Domain,
        /// Why not.
        #[source]
        source: Error,
    },
}

/// A program started through the kit: logging on, its domain resolved.
#[derive(Debug, Clone)]
pub struct Agent {
    name: String,
    domain: Domain,
}

/// Starts the program `name`: logging to stderr ([`crate::logging`]), then the domain of `args` — `--domain`,
/// else `$WHATISTHIS_DOMAIN`, else `default` — resolved once, here.
pub fn start(name: &str, args: &AgentArgs) -> Result<Agent, StartError> {
    crate::logging::init(name);
    Ok(Agent {
        name: name.to_owned(),
        domain: Domain::resolve(args.domain.as_deref())?,
    })
}

impl Agent {
    /// The program's name, which is also its name on the blackboard.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The domain it runs in.
    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    /// Connects to the domain's blackboard, waiting for its daemon as long as it takes. `None` when SIGINT or
    /// SIGTERM came first: the program was asked to stop and ends normally.
    pub fn connect(&self) -> Result<Option<Space>, StartError> {
        self.connect_with(|builder| builder)
    }

    /// [`Agent::connect`] with the connection set up by `adjust` first (a bounded wait for the daemon, a request
    /// timeout).
    pub fn connect_with(
        &self,
        adjust: impl FnOnce(SpaceBuilder) -> SpaceBuilder,
    ) -> Result<Option<Space>, StartError> {
        match adjust(Space::builder(&self.name).domain(self.domain.clone())).open() {
            Ok(space) => Ok(Some(space)),
            Err(Error::Interrupted) => Ok(None),
            Err(source) => Err(StartError::Connect {
                domain: self.domain.clone(),
                source,
            }),
        }
    }
}

/// What a program's run gives when it did not fail, and the exit status that stands for it.
pub trait Outcome {
    /// The process's exit status.
    fn exit_code(self) -> ExitCode;
}

impl Outcome for () {
    fn exit_code(self) -> ExitCode {
        ExitCode::SUCCESS
    }
}

/// A verdict: whether what the program checked passed (1 when it did not).
impl Outcome for bool {
    fn exit_code(self) -> ExitCode {
        if self {
            ExitCode::SUCCESS
        } else {
            ExitCode::FAILURE
        }
    }
}

/// A status of the program's own (`bb`'s 3 for a refused write).
impl Outcome for u8 {
    fn exit_code(self) -> ExitCode {
        ExitCode::from(self)
    }
}

/// How the program `name` ends after `run`: the outcome's status, or — on an error — one line
/// `name: error: its causes` on stderr and status 1.
pub fn exit<T: Outcome, E: Display>(name: &str, run: Result<T, E>) -> ExitCode {
    exit_with(name, run, |_| 1)
}

/// [`exit`] where the status of an error is `status`'s (e.g. `shared::exit::CONFIG_EXIT` for a configuration that
/// cannot work, which a supervisor does not restart); `status` runs before the line is printed, so what it logs
/// comes first.
pub fn exit_with<T: Outcome, E: Display>(
    name: &str,
    run: Result<T, E>,
    status: impl FnOnce(&E) -> u8,
) -> ExitCode {
    match run {
        Ok(outcome) => outcome.exit_code(),
        Err(e) => {
            let code = status(&e);
            // One line: a supervisor shows the last line of an agent's log as the reason it ended.
            eprintln!("{name}: {e:#}");
            ExitCode::from(code)
        }
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser, Debug)]
    struct Program {
        #[command(flatten)]
        common: AgentArgs,
        #[command(subcommand)]
        command: Option<Sub>,
    }

    #[derive(clap::Subcommand, Debug)]
    enum Sub {
        Run,
    }

    #[test]
    fn domain_is_taken_before_or_after_a_subcommand() {
        let before = Program::parse_from(["p", "--domain", "a", "run"]);
        let after = Program::parse_from(["p", "run", "--domain", "b"]);
        assert_eq!(before.common.domain.as_deref(), Some("a"));
        assert_eq!(after.common.domain.as_deref(), Some("b"));
        assert!(Program::parse_from(["p"]).common.domain.is_none());
    }

    #[test]
    fn a_bad_domain_is_refused_at_start() {
        let args = AgentArgs {
            domain: Some("no/slashes".into()),
        };
        assert!(matches!(
            start("kit-test", &args),
            Err(StartError::Domain(_))
        ));
        let args = AgentArgs {
            domain: Some("kit-test".into()),
        };
        let agent = start("kit-test", &args).expect("a good domain name");
        assert_eq!(agent.domain().name(), "kit-test");
        assert_eq!(agent.name(), "kit-test");
    }

    #[test]
    fn an_unreachable_blackboard_names_its_domain() {
        let agent = start(
            "kit-test",
            &AgentArgs {
                domain: Some(format!("kit-unreachable-{}", std::process::id())),
            },
        )
        .expect("a good domain name");
        let connected =
            agent.connect_with(|b| b.wait_for_daemon(Some(std::time::Duration::from_millis(50))));
        let Err(err) = connected else {
            panic!("no daemon serves this domain, yet it connected");
        };
        // The failed connection left iceoryx2's node counter in /dev/shm (Space::open does not remove it); nothing
        // of the test may stay there.
        crate::ipc::remove_leftovers_if_unused(agent.domain());
        let left = std::fs::read_dir("/dev/shm")
            .into_iter()
            .flatten()
            .flatten()
            .filter(|f| agent.domain().owns_file(&f.file_name().to_string_lossy()))
            .count();
        assert_eq!(left, 0, "files of {} left in /dev/shm", agent.domain());
        let text = one_line(&err);
        assert!(
            text.starts_with(&format!(
                "cannot connect to the blackboard of {}",
                agent.domain()
            )),
            "{text}"
        );
        assert!(text.contains("is not running"), "{text}");
    }

    /// The error and its causes on one line, as a binary's `{e:#}` prints them.
    fn one_line(e: &dyn std::error::Error) -> String {
        let mut text = e.to_string();
        let mut cause = e.source();
        while let Some(c) = cause {
            text.push_str(&format!(": {c}"));
            cause = c.source();
        }
        text
    }

    #[test]
    fn outcomes_are_exit_statuses() {
        assert_eq!(exit::<(), String>("t", Ok(())), ExitCode::SUCCESS);
        assert_eq!(exit::<bool, String>("t", Ok(false)), ExitCode::FAILURE);
        assert_eq!(exit::<u8, String>("t", Ok(3)), ExitCode::from(3));
        assert_eq!(exit::<(), _>("t", Err("boom")), ExitCode::FAILURE);
        assert_eq!(
            exit_with::<(), _>("t", Err("held"), |e| if *e == "held" { 78 } else { 1 }),
            ExitCode::from(78)
        );
    }
}
