//! Exit codes with a meaning between an agent and its supervisor.

/// The exit code by which an agent says its configuration is wrong (a port taken, an option refused, a memory
/// file held by another controller): sysexits' `EX_CONFIG`. Starting it again with the same command line would
/// fail the same way, so the supervisor reports such an agent as failed with the reason, whatever its restart
/// policy, instead of restarting it; `restart`/`swap` start it again.
pub const CONFIG_EXIT: u8 = 78;
