//! Logging set-up shared by every binary: `tracing` to stderr, filtered by `RUST_LOG` (default `info`, `warn` for
//! the one-shot tools), and iceoryx2's own log quietened to errors (`IOX2_LOG_LEVEL` overrides) since its
//! warnings about expected situations — a daemon not yet up, a peer that died — are reported by us in words a
//! user can act on.

use iceoryx2::prelude::{set_log_level, LogLevel};

/// Initialises logging for the binary `name`. Safe to call more than once.
pub fn init(name: &str) {
    init_at(name, "info");
}

/// [`init`] with `default` as the level when `RUST_LOG` does not say: `warn` for a one-shot tool, whose result is
/// its output and whose progress nobody reads.
pub fn init_at(name: &str, default: &str) {
    let level = match std::env::var("IOX2_LOG_LEVEL").as_deref() {
        Ok("trace") => LogLevel::Trace,
        Ok("debug") => LogLevel::Debug,
        Ok("info") => LogLevel::Info,
        Ok("warn") => LogLevel::Warn,
        _ => LogLevel::Error,
    };
    set_log_level(level);
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
    tracing::debug!("{name} logging initialised");
}
