//! `controller`: the agent that answers "This is a cup." / "What is this?" (see the `controller` library).
//!
//! It must never start over a damaged memory file without moving it aside, and must exit 0 on SIGINT/SIGTERM.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use blackboard::{agent, AgentArgs};
use clap::{Parser, ValueEnum};
use controller::{Agent, Loaded, Replies, RobotVoice, VoiceChoice};
use memory::{CosineConfig, MemoryConfig, MemoryStore, PaperConfig, StoreError};

/// The exit code of a controller that cannot run as configured (its memory file held by another one).
use shared::exit::CONFIG_EXIT;

/// Which association memory to use.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum Kind {
    /// Ours: nearest key by cosine similarity, calibrated "I have no idea".
    Default,
    /// The paper's: softmax over raw dot products, angle-coded names (φ = 0.2).
    Paper,
}

/// The controller agent: hears commands on `text`, reads `features`, answers aloud.
#[derive(Debug, Parser)]
#[command(name = "controller", version)]
struct Args {
    #[command(flatten)]
    common: AgentArgs,
    /// Memory file, locked while the controller runs [default: $CACHE/memory/controller.mem in the default
    /// domain, $CACHE/memory/controller-<domain>.mem in any other].
    #[arg(long)]
    memory: Option<PathBuf>,
    /// Which memory mechanism.
    #[arg(long, value_enum, default_value_t = Kind::Default)]
    memory_kind: Kind,
    /// Memory settings as TOML (e.g. `kind = "paper"` and `phi = 0.1`); overrides --memory-kind.
    #[arg(long)]
    memory_config: Option<PathBuf>,
    /// Most keys one teaching stores, chosen among the frames seen from the start of the sentence to its
    /// transcript (the frame in view always; 1: that frame only) [default: 5 with the default memory, 1 with
    /// the paper's].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=64))]
    teach_views: Option<u16>,
    /// Forget every name on start (the emptied memory is saved).
    #[arg(long)]
    forget_all: bool,
    /// Where the voice goes: `espeak` (the sound device; discarded without one), `none` (synthesized for its
    /// length, not played), `file:DIR` (one wav per reply).
    #[arg(long, default_value = "espeak")]
    voice: VoiceChoice,
}

fn main() -> ExitCode {
    agent::exit_with("controller", run(Args::parse()), |e| {
        tracing::error!("{e:#}");
        // Another controller on the same memory file: starting again cannot help until the configuration
        // changes, which the supervisor reads from this exit code (sysexits' EX_CONFIG).
        let in_use = e
            .downcast_ref::<StoreError>()
            .is_some_and(|e| matches!(e, StoreError::InUse { .. }));
        if in_use {
            CONFIG_EXIT
        } else {
            1
        }
    })
}

fn memory_config(args: &Args) -> anyhow::Result<MemoryConfig> {
    if let Some(path) = &args.memory_config {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read --memory-config {}", path.display()))?;
        return toml::from_str(&text).with_context(|| {
            format!(
                "--memory-config {}: not a memory configuration",
                path.display()
            )
        });
    }
    Ok(match args.memory_kind {
        Kind::Default => MemoryConfig::Default(CosineConfig::default()),
        Kind::Paper => MemoryConfig::Paper(PaperConfig::default()),
    })
}

fn run(args: Args) -> anyhow::Result<()> {
    let program = agent::start("controller", &args.common)?;
    let domain = program.domain();
    let config = memory_config(&args)?;
    let voice = RobotVoice::new(args.voice.clone());
    voice
        .check()
        .context("the controller cannot speak; use --voice none only to skip the sound device, espeak-ng is still needed")?;
    let path = args
        .memory
        .clone()
        .unwrap_or_else(|| controller::default_memory_path(domain));
    let store = MemoryStore::new(&path);
    // Held until the process ends: a second controller on this file stops here, before reading it.
    let _lock = store.lock()?;
    let (mut replies, loaded) = Replies::open(config, store, args.forget_all)
        .with_context(|| format!("cannot open the memory {}", path.display()))?;
    if let Some(n) = args.teach_views {
        let views = memory::ViewSelection {
            max_keys: usize::from(n),
            ..replies.view_selection().clone()
        };
        replies.set_view_selection(views);
    }
    report(&replies, &loaded, args.forget_all);
    let Some(space) = program.connect()? else {
        return Ok(());
    };
    let mut agent = Agent::new(&space, replies, voice)?;
    agent.run()?;
    tracing::info!("stopped; the memory {} is saved", path.display());
    Ok(())
}

fn report(replies: &Replies, loaded: &Loaded, forgot_all: bool) {
    let path = replies.store().path().display();
    let memory = replies.memory();
    match loaded {
        Loaded::Fresh => tracing::info!("no memory file at {path} yet: starting with an empty memory"),
        Loaded::Restored { names, keys, dim } => {
            tracing::info!("memory {path}: {names} names, {keys} keys of dimension {dim}")
        }
        Loaded::Quarantined { moved_to, detail } => tracing::error!(
            "THE MEMORY FILE {path} IS DAMAGED ({detail}). It was moved aside to {} and kept there unchanged; \
             the controller starts with an EMPTY memory. Move the file back once it is repaired, or delete it.",
            moved_to.display()
        ),
    }
    if forgot_all {
        tracing::warn!(
            "--forget-all: every name was forgotten and the empty memory saved to {path}"
        );
    }
    tracing::info!(kind = ?memory.kind(), names = memory.names().len(), keys = memory.len(),
        teach_views = replies.view_selection().max_keys, "memory ready");
}
