//! How both binaries log: `tracing` events on standard error, filtered by `RUST_LOG` (default
//! `info`; e.g. `RUST_LOG=server::recorder=debug,zenoh=warn`), as text for a person or as one
//! JSON object per line (`--log-format json`) for a log collector. Standard output stays for
//! what a binary tells its user (the server's URL, the simulator's summary).

use std::str::FromStr;
use tracing_subscriber::EnvFilter;

/// The filter used when `RUST_LOG` is not set: our own crates at `info`, Zenoh's only when it
/// warns (its `info` lines are about its own start-up, many per session).
pub const DEFAULT_FILTER: &str = "info,zenoh=warn,zenoh_transport=warn";

/// How log lines are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LogFormat {
    /// One line of text per event.
    #[default]
    Text,
    /// One JSON object per event: `timestamp`, `level`, `target`, `fields` (the message and
    /// every field), `spans` (each with its fields, such as `robot` and `session`).
    Json,
}

impl FromStr for LogFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "text" => Ok(Self::Text),
            "json" => Ok(Self::Json),
            other => Err(format!(
                "unknown log format `{other}` (expected text or json)"
            )),
        }
    }
}

/// A `RUST_LOG` that cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("RUST_LOG is not a valid filter: {0}")]
pub struct LogFilterError(String);

/// Installs the global subscriber: `RUST_LOG`, or [`DEFAULT_FILTER`], in `format`. Call once,
/// first thing in `main`; a second call leaves the first subscriber in place.
pub fn init(format: LogFormat) -> Result<(), LogFilterError> {
    let filter = match std::env::var("RUST_LOG") {
        Ok(spec) if !spec.trim().is_empty() => {
            EnvFilter::try_new(spec).map_err(|e| LogFilterError(e.to_string()))?
        }
        _ => EnvFilter::new(DEFAULT_FILTER),
    };
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    // Already installed (a test harness, a second call): keep that one.
    let _ = match format {
        LogFormat::Text => builder.try_init(),
        LogFormat::Json => builder
            .json()
            .flatten_event(false)
            .with_current_span(false)
            .with_span_list(true)
            .try_init(),
    };
    Ok(())
}
