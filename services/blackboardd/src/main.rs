//! `blackboardd`: the blackboard daemon of one domain. Start it before (or after) the agents; stop it with
//! Ctrl-C or SIGTERM.

use anyhow::Context;
use clap::Parser;
use shared::Domain;

/// The whatisthis blackboard daemon: the single authority over every entry of a domain.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Isolation domain (iceoryx2 prefix and root); default: $WHATISTHIS_DOMAIN or "default".
    #[arg(long)]
    domain: Option<String>,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    blackboard::logging::init("blackboardd");
    let domain = Domain::resolve(args.domain.as_deref())?;
    let daemon = blackboard::Daemon::start(&domain)
        .with_context(|| format!("blackboardd: domain {domain}"))?;
    let r = daemon.report();
    tracing::info!(
        "blackboardd serving domain {domain} (pid {}; cleaned {} dead process(es); recovered {} entries from the \
         surviving table, {} from the snapshot)",
        std::process::id(),
        r.dead_cleaned,
        r.recovered_from_table,
        r.recovered_from_snapshot
    );
    daemon.run().context("blackboardd stopped on an error")?;
    tracing::info!("blackboardd of domain {domain} stopped");
    Ok(())
}
