//! Logging setup: tracing-subscriber to stderr, text or JSON.

use std::io::IsTerminal as _;

use serde::{Deserialize, Serialize};
use tracing_subscriber::EnvFilter;

use crate::error::ServerError;

/// Log output format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LogFormat {
    /// Human-readable lines.
    #[default]
    Text,
    /// One JSON object per line (for log collectors).
    Json,
}

/// Logging settings. Logs go to stderr.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TelemetryConfig {
    /// `text` or `json`.
    pub format: LogFormat,
    /// tracing-subscriber `EnvFilter` directives, e.g. `info` or `info,hrl_server=debug`
    /// (default `info,mujoco=warn`: MuJoCo logs its model compile timings at info);
    /// `RUST_LOG`, when set, takes precedence.
    pub filter: String,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        Self {
            format: LogFormat::Text,
            filter: "info,mujoco=warn".to_owned(),
        }
    }
}

/// Installs the global tracing subscriber. `RUST_LOG`, when set, replaces `cfg.filter`.
/// Calling it twice is an error (the first subscriber stays).
pub fn init(cfg: &TelemetryConfig) -> Result<(), ServerError> {
    let filter = match std::env::var("RUST_LOG") {
        Ok(s) if !s.trim().is_empty() => EnvFilter::try_new(&s)
            .map_err(|e| ServerError::Config(format!("RUST_LOG={s:?}: {e}")))?,
        _ => EnvFilter::try_new(&cfg.filter)
            .map_err(|e| ServerError::Config(format!("telemetry.filter {:?}: {e}", cfg.filter)))?,
    };
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(true);
    let result = match cfg.format {
        LogFormat::Text => builder
            .with_ansi(std::io::stderr().is_terminal())
            .try_init(),
        LogFormat::Json => builder
            .json()
            .flatten_event(true)
            .with_current_span(true)
            .try_init(),
    };
    result.map_err(|e| ServerError::Config(format!("cannot install the logger: {e}")))
}
