//! Placeholder until ported.

use crate::record::Run;

/// Runs the benchmark with its own command-line options.
pub fn run(_args: &[String]) -> anyhow::Result<Run> {
    anyhow::bail!("not ported yet")
}
