//! `bridge`: links this domain's blackboard to other machines' over Zenoh. Every accepted write of an exported
//! key is sent with its header (priority, validity left, writer, sequence, capture time); every write of an
//! imported key that arrives is checked against this domain's declarations and written here under the paper's
//! rule. Settings come from the process set's `[agent.settings]` (docs/ARCHITECTURE.md, "Several machines";
//! config/two-machines/).

mod export;
mod frames;
mod import;
mod settings;
mod stats;

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::Context;
use blackboard::{agent, AgentArgs};
use clap::Parser;
use shared::bridge::Origin;
use zenoh::sample::Locality;
use zenoh::Wait;

use crate::import::Importer;
use crate::settings::{Settings, SettingsError};

/// Links this domain's blackboard to other machines' over Zenoh: exported keys are sent, imported keys written.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    common: AgentArgs,
    /// A TOML file holding the settings table (host, link, export, import, [zenoh]); default: the process set's
    /// [agent.settings], which the supervisor hands over in WHATISTHIS_AGENT_SETTINGS.
    #[arg(long)]
    settings: Option<PathBuf>,
}

fn main() -> ExitCode {
    agent::exit_with("bridge", run(&Args::parse()), |e| {
        if e.downcast_ref::<SettingsError>().is_some() {
            shared::exit::CONFIG_EXIT
        } else {
            1
        }
    })
}

fn run(args: &Args) -> anyhow::Result<()> {
    let agent = agent::start("bridge", &args.common)?;
    let settings = Settings::load(args.settings.as_deref())?;
    // Zenoh first: a link that cannot be opened (an endpoint taken, a certificate missing) is reported before
    // the bridge waits for a daemon.
    let config = settings::zenoh_config(&settings.zenoh)?;
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot open the Zenoh session: {e}"))?;
    let Some(space) = agent.connect()? else {
        return Ok(());
    };
    let own = Origin {
        host: settings.host.clone(),
        domain: space.domain().name().to_owned(),
    };
    let importer = Arc::new(Importer::new(space.domain().clone(), own, &settings.import));
    let mut subscribers = Vec::new();
    for key in &settings.import {
        let importer = Arc::clone(&importer);
        let k = key.clone();
        let sub = session
            .declare_subscriber(settings.key_expr(key))
            // What this bridge sends is never its own input, even where it exports and imports one key.
            .allowed_origin(Locality::Remote)
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                importer.on_message(&k, sample.key_expr().as_str(), &bytes);
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("declare the subscriber of {key}: {e}"))?;
        subscribers.push(sub);
    }
    tracing::info!(
        "bridge {} on link {:?}: exporting [{}], importing [{}]; Zenoh id {}",
        settings.host,
        settings.link,
        settings
            .export
            .iter()
            .map(|e| match e.jpeg {
                Some(q) => format!("{} (JPEG {q})", e.key),
                None => e.key.clone(),
            })
            .collect::<Vec<_>>()
            .join(", "),
        settings.import.join(", "),
        session.zid()
    );
    let sent = export::run(&space, &session, &settings).context("the sending half stopped");
    for sub in subscribers {
        if let Err(e) = sub.undeclare().wait() {
            tracing::debug!("undeclare a subscriber: {e}");
        }
    }
    importer.shutdown();
    if let Err(e) = session.close().wait() {
        tracing::debug!("close the Zenoh session: {e}");
    }
    tracing::info!("bridge: stopped");
    sent
}
