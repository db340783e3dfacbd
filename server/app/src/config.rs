//! Server configuration, layered (later layers win):
//!
//! 1. the embedded default, `configs/server.json` (equal to [`ServerConfig::default`]);
//! 2. `--config FILE` (JSON; any subset of the keys);
//! 3. environment variables `HRL__SECTION__KEY`, e.g. `HRL__SERVER__LISTEN=0.0.0.0:50051`,
//!    `HRL__LIMITS__MAX_ENVIRONMENTS=8`, `HRL__JOBS__WORKERS=2`, `HRL__TELEMETRY__FORMAT=json`;
//! 4. command-line flags `--listen` and `--data-dir`.
//!
//! Unknown keys are errors, so a typo does not silently fall back to a default.

use std::path::{Path, PathBuf};

use figment::Figment;
use figment::providers::{Env, Format as _, Json, Serialized};
use serde::{Deserialize, Serialize};

pub use crate::agents::{AgentsConfig, LibrariesConfig};
pub use crate::auth::AuthConfig;
pub use crate::batches::BatchesConfig;
pub use crate::bounds::Limits;
use crate::error::ServerError;
pub use crate::jobs::JobsConfig;
pub use crate::metrics::MetricsConfig;
pub use crate::telemetry::{LogFormat, TelemetryConfig};
pub use crate::tls::TlsConfig;

/// The embedded default configuration (the file is the documentation users copy from).
pub const DEFAULT_CONFIG_JSON: &str = include_str!("../../../configs/server.json");

/// Prefix of configuration environment variables (`HRL__SECTION__KEY`).
pub const ENV_PREFIX: &str = "HRL__";

/// Everything the server reads at start-up.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// Network and storage.
    pub server: ServerSection,
    /// Caps on what one client can ask for.
    pub limits: Limits,
    /// Training jobs (long-running operations) and their worker threads.
    pub jobs: JobsConfig,
    /// Logging.
    pub telemetry: TelemetryConfig,
    /// Bearer-token authentication (off by default; see [`crate::auth`]).
    pub auth: AuthConfig,
    /// TLS on the gRPC port (off by default; see [`crate::tls`]).
    pub tls: TlsConfig,
    /// The Prometheus metrics endpoint (off by default; see [`crate::metrics`]).
    pub metrics: MetricsConfig,
    /// Experiment batches and their worker threads (see [`crate::batches`]).
    pub batches: BatchesConfig,
    /// Pretrained behaviour libraries imported at start-up (see [`crate::agents`]).
    pub libraries: LibrariesConfig,
    /// Limits and defaults of agent work: exploration and navigation (see [`crate::agents`]).
    pub agents: AgentsConfig,
}

/// Network and storage settings.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServerSection {
    /// Address to listen on, `HOST:PORT` (port 0 picks a free port; the chosen address is
    /// printed as `hrl-server listening on HOST:PORT`).
    pub listen: String,
    /// Directory for everything the server persists (created at start-up if missing).
    pub data_dir: PathBuf,
    /// Where artefacts (libraries, agents' graphs) live: absent, the data directory;
    /// `s3://bucket/prefix`, an S3-compatible store (AWS_* variables), with verified local
    /// copies kept in the data directory.
    pub artefact_store: Option<String>,
    /// Largest gRPC message the server accepts or sends, in bytes (requests and responses).
    pub max_message_bytes: usize,
    /// After SIGTERM/SIGINT, seconds to let in-flight calls finish before stopping anyway.
    pub shutdown_grace_secs: u64,
    /// Most client connections open at once; one more is closed as soon as it is accepted.
    pub max_connections: usize,
    /// Most client connections open at once from one IP address. At this limit, or at
    /// `max_connections`, a new connection takes the place of the one idle longest; only when
    /// every one has a call in flight is the new one closed.
    pub max_connections_per_peer: usize,
    /// Most concurrent calls (HTTP/2 streams) on one connection; a client opening more is
    /// refused those streams (REFUSED_STREAM) and may retry them, as gRPC clients do.
    pub max_streams_per_connection: u32,
    /// A connection with no call in flight, and none started or ended for this many seconds,
    /// is closed (0: never). Keep-alive pings do not count as calls.
    pub idle_timeout_secs: u64,
    /// New work (a batch, a training, an exploration, ...) is refused with RESOURCE_EXHAUSTED
    /// while the data directory's file system has fewer free bytes than this (0: never), so
    /// that work already running keeps the space it needs to save its results.
    pub min_free_disk_bytes: u64,
}

impl ServerSection {
    /// [`ServerSection::idle_timeout_secs`] as a duration (`None` for 0: never).
    pub fn idle_timeout(&self) -> Option<std::time::Duration> {
        (self.idle_timeout_secs > 0).then(|| std::time::Duration::from_secs(self.idle_timeout_secs))
    }
}

impl Default for ServerSection {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:50051".to_owned(),
            data_dir: PathBuf::from("./data"),
            artefact_store: None,
            max_message_bytes: 16 * 1024 * 1024,
            shutdown_grace_secs: 10,
            max_connections: 512,
            max_connections_per_peer: 128,
            max_streams_per_connection: 128,
            idle_timeout_secs: 600,
            min_free_disk_bytes: 64 << 20,
        }
    }
}

/// Values given on the command line; `None` keeps the configured value.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CliOverrides {
    /// `--listen HOST:PORT`.
    pub listen: Option<String>,
    /// `--data-dir DIR`.
    pub data_dir: Option<PathBuf>,
}

impl ServerConfig {
    /// Builds the configuration from every layer (see the module docs), reading environment
    /// variables from the process environment.
    pub fn load(file: Option<&Path>, cli: &CliOverrides) -> Result<Self, ServerError> {
        Self::figment(file, cli)?
            .extract::<Self>()
            .map_err(|e| ServerError::Config(figment_error(&e)))
            .and_then(|c| c.validate().map(|()| c))
    }

    fn figment(file: Option<&Path>, cli: &CliOverrides) -> Result<Figment, ServerError> {
        let mut fig = Figment::from(Json::string(DEFAULT_CONFIG_JSON));
        if let Some(path) = file {
            // figment silently skips a missing file; a mistyped --config must be an error.
            if !path.is_file() {
                return Err(ServerError::Config(format!(
                    "--config {}: no such file",
                    path.display()
                )));
            }
            fig = fig.merge(Json::file_exact(path));
        }
        fig = fig.merge(Env::prefixed(ENV_PREFIX).split("__"));
        if let Some(listen) = &cli.listen {
            fig = fig.merge(Serialized::default("server.listen", listen));
        }
        if let Some(dir) = &cli.data_dir {
            fig = fig.merge(Serialized::default("server.data_dir", dir));
        }
        Ok(fig)
    }

    /// Checks values serde cannot (e.g. that limits are positive).
    pub fn validate(&self) -> Result<(), ServerError> {
        let positive = [
            ("limits.max_environments", self.limits.max_environments),
            (
                "limits.max_actions_per_step",
                self.limits.max_actions_per_step,
            ),
            ("limits.max_maze_cells", self.limits.max_maze_cells),
            ("server.max_message_bytes", self.server.max_message_bytes),
            ("server.max_connections", self.server.max_connections),
            (
                "server.max_connections_per_peer",
                self.server.max_connections_per_peer,
            ),
            (
                "server.max_streams_per_connection",
                self.server.max_streams_per_connection as usize,
            ),
            ("jobs.max_queued", self.jobs.max_queued),
            ("jobs.max_evaluations", self.jobs.max_evaluations),
            ("jobs.max_crashes", self.jobs.max_crashes as usize),
            ("limits.max_name_bytes", self.limits.max_name_bytes),
            ("limits.max_hidden_layers", self.limits.max_hidden_layers),
            ("limits.max_hidden_width", self.limits.max_hidden_width),
            ("limits.max_batch_size", self.limits.max_batch_size),
            ("limits.max_replay_size", self.limits.max_replay_size),
            ("limits.max_behaviours", self.limits.max_behaviours),
            ("limits.max_mpc_samples", self.limits.max_mpc_samples),
            ("limits.max_mpc_horizon", self.limits.max_mpc_horizon),
            ("limits.max_goals", self.limits.max_goals),
            ("limits.max_spec_bytes", self.limits.max_spec_bytes),
            ("limits.max_batch_bytes", self.limits.max_batch_bytes),
            (
                "limits.max_work_per_round",
                usize::try_from(self.limits.max_work_per_round).unwrap_or(usize::MAX),
            ),
            (
                "limits.max_work_per_update",
                usize::try_from(self.limits.max_work_per_update).unwrap_or(usize::MAX),
            ),
            (
                "limits.max_checkpoint_bytes",
                usize::try_from(self.limits.max_checkpoint_bytes).unwrap_or(usize::MAX),
            ),
            (
                "jobs.chunk_steps",
                usize::try_from(self.jobs.chunk_steps).unwrap_or(usize::MAX),
            ),
            (
                "limits.max_evaluation_steps",
                usize::try_from(self.limits.max_evaluation_steps).unwrap_or(usize::MAX),
            ),
        ];
        for (key, v) in positive {
            if v == 0 {
                return Err(ServerError::Config(format!("{key} must be at least 1")));
            }
        }
        for (key, v) in [
            ("limits.max_frame_width", self.limits.max_frame_width),
            ("limits.max_frame_height", self.limits.max_frame_height),
        ] {
            if v == 0 || v > hrl_sim::MAX_FRAME_SIDE {
                return Err(ServerError::Config(format!(
                    "{key} must be 1 to {} (the model's offscreen buffer), not {v}",
                    hrl_sim::MAX_FRAME_SIDE
                )));
            }
        }
        // A listing's page holds up to paging::MAX_PAGE_BYTES of records.
        if self.server.max_message_bytes < 2 * crate::paging::MAX_PAGE_BYTES {
            return Err(ServerError::Config(format!(
                "server.max_message_bytes must be at least {} (twice the bytes of one page of a \
                 listing), not {}",
                2 * crate::paging::MAX_PAGE_BYTES,
                self.server.max_message_bytes
            )));
        }
        // A batch's answer holds its spec and its runs: both must fit one message, with room
        // for the runs' own fields.
        let answer = self
            .limits
            .max_spec_bytes
            .saturating_add(self.limits.max_batch_bytes);
        if answer > self.server.max_message_bytes / 2 {
            return Err(ServerError::Config(format!(
                "limits.max_spec_bytes + limits.max_batch_bytes ({answer}) must be at most half \
                 of server.max_message_bytes ({}), so that a batch's answer fits one message",
                self.server.max_message_bytes
            )));
        }
        if self.server.listen.trim().is_empty() {
            return Err(ServerError::Config(
                "server.listen must be HOST:PORT, e.g. 127.0.0.1:50051".to_owned(),
            ));
        }
        if self.server.data_dir.as_os_str().is_empty() {
            return Err(ServerError::Config(
                "server.data_dir must be a directory path".to_owned(),
            ));
        }
        self.tls.validate()?;
        self.batches.validate()?;
        if self
            .metrics
            .listen
            .as_deref()
            .is_some_and(|l| l.trim().is_empty())
        {
            return Err(ServerError::Config(
                "metrics.listen must be HOST:PORT (e.g. 127.0.0.1:9464) or null for no metrics"
                    .to_owned(),
            ));
        }
        Ok(())
    }
}

/// One line per figment error, each with the key and where its value came from.
fn figment_error(e: &figment::Error) -> String {
    e.clone()
        .into_iter()
        .map(|e| e.to_string())
        .collect::<Vec<_>>()
        .join("; ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn from_json(defaults_then: &str) -> Result<ServerConfig, String> {
        Figment::from(Json::string(DEFAULT_CONFIG_JSON))
            .merge(Json::string(defaults_then))
            .extract::<ServerConfig>()
            .map_err(|e| figment_error(&e))
    }

    #[test]
    fn embedded_default_equals_default() {
        let parsed: ServerConfig = serde_json::from_str(DEFAULT_CONFIG_JSON).unwrap_or_else(|e| {
            panic!("configs/server.json does not parse: {e}");
        });
        assert_eq!(parsed, ServerConfig::default());
        assert_eq!(parsed.server.listen, "127.0.0.1:50051");
    }

    #[test]
    fn embedded_default_names_every_key() {
        // Every field appears in the file, so it documents the full set of keys.
        let file: serde_json::Value = serde_json::from_str(DEFAULT_CONFIG_JSON).unwrap_or_default();
        let full = serde_json::to_value(ServerConfig::default()).unwrap_or_default();
        assert_eq!(file, full);
    }

    #[test]
    fn file_layer_overrides_and_rejects_unknown_keys() {
        let c = from_json(r#"{"limits": {"max_environments": 3}}"#);
        assert_eq!(c.map(|c| c.limits.max_environments), Ok(3));
        let Err(err) = from_json(r#"{"limits": {"max_envs": 3}}"#) else {
            panic!("an unknown key was accepted");
        };
        assert!(err.contains("max_envs"), "{err}");
    }

    #[test]
    #[allow(clippy::result_large_err)] // figment's Jail API returns figment::Error.
    fn env_and_cli_layers() {
        figment::Jail::expect_with(|jail| {
            jail.set_env("HRL__LIMITS__MAX_ENVIRONMENTS", "5");
            jail.set_env("HRL__SERVER__LISTEN", "0.0.0.0:7000");
            jail.set_env("HRL__TELEMETRY__FORMAT", "json");
            let c =
                ServerConfig::load(None, &CliOverrides::default()).map_err(|e| e.to_string())?;
            assert_eq!(c.limits.max_environments, 5);
            assert_eq!(c.server.listen, "0.0.0.0:7000");
            assert_eq!(c.telemetry.format, LogFormat::Json);
            // The CLI beats the environment.
            let cli = CliOverrides {
                listen: Some("127.0.0.1:0".into()),
                data_dir: Some("/tmp/x".into()),
            };
            let c = ServerConfig::load(None, &cli).map_err(|e| e.to_string())?;
            assert_eq!(c.server.listen, "127.0.0.1:0");
            assert_eq!(c.server.data_dir, PathBuf::from("/tmp/x"));
            // A config file sits between the default and the environment.
            jail.create_file(
                "c.json",
                r#"{"limits": {"max_environments": 9, "max_walls": 7}}"#,
            )?;
            let c = ServerConfig::load(Some(Path::new("c.json")), &CliOverrides::default())
                .map_err(|e| e.to_string())?;
            assert_eq!(c.limits.max_environments, 5);
            assert_eq!(c.limits.max_walls, 7);
            Ok(())
        });
    }

    #[test]
    fn missing_file_and_zero_limit_are_errors() {
        let e = ServerConfig::load(
            Some(Path::new("/nonexistent/hrl.json")),
            &CliOverrides::default(),
        );
        assert!(matches!(e, Err(ServerError::Config(m)) if m.contains("/nonexistent/hrl.json")));
        let mut c = ServerConfig::default();
        c.limits.max_actions_per_step = 0;
        assert!(
            matches!(c.validate(), Err(ServerError::Config(m)) if m.contains("limits.max_actions_per_step"))
        );
    }
}
