//! `blackboardd`: the blackboard daemon of one domain. Start it before (or after) the agents; stop it with
//! Ctrl-C or SIGTERM.

use std::process::ExitCode;

use anyhow::Context;
use blackboard::{agent, AgentArgs};
use clap::Parser;

/// The whatisthis blackboard daemon: the single authority over every entry of a domain.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    common: AgentArgs,
    /// Hold a CPU wake-up latency request of this many µs while serving (Linux PM QoS, /dev/cpu_dma_latency; needs
    /// write access to it). Idle CPUs then poll instead of halting: write→trigger latency drops several-fold on a
    /// VM, at the cost of idle CPUs staying busy. 0 asks for the fastest wake-up. Off by default.
    #[arg(long, value_name = "US")]
    cpu_wake_latency_us: Option<u32>,
}

fn main() -> ExitCode {
    agent::exit("blackboardd", run(&Args::parse()))
}

fn run(args: &Args) -> anyhow::Result<()> {
    let program = agent::start("blackboardd", &args.common)?;
    let domain = program.domain();
    // Made before serving and kept to the end: the kernel withdraws it when this process ends, however it ends.
    let _wake_latency = args
        .cpu_wake_latency_us
        .map(|us| {
            let held = blackboard::cpu_latency::CpuLatencyRequest::hold(us)?;
            tracing::info!("holding a CPU wake-up latency request of {us} µs (idle CPUs poll instead of halting)");
            anyhow::Ok(held)
        })
        .transpose()
        .context("--cpu-wake-latency-us")?;
    let daemon = blackboard::Daemon::start(domain).with_context(|| format!("domain {domain}"))?;
    let r = daemon.report();
    tracing::info!(
        "blackboardd serving domain {domain} (pid {}; cleaned {} dead process(es); recovered {} entries from the \
         surviving table, {} from the snapshot)",
        std::process::id(),
        r.dead_cleaned,
        r.recovered_from_table,
        r.recovered_from_snapshot
    );
    daemon.run().context("stopped on an error")?;
    tracing::info!("blackboardd of domain {domain} stopped");
    Ok(())
}
