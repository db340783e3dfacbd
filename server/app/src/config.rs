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
use crate::error::ServerError;
pub use crate::metrics::MetricsConfig;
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
        }
    }
}

/// Caps on requests. Hitting one is an error that names the key, never a crash.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    /// Most live environments (each holds one OS thread and one MuJoCo model).
    pub max_environments: usize,
    /// Most actions in one StepEnvironment call.
    pub max_actions_per_step: usize,
    /// Most cells (rows × columns) of a user maze map (hrl-sim caps it at 64 × 64 as well).
    pub max_maze_cells: usize,
    /// Most wall boxes in a user wall list.
    pub max_walls: usize,
    /// Most environment steps one EvaluateLibrary call may run (rollouts × steps × behaviours).
    pub max_evaluation_steps: u64,
    /// Longest name (library, behaviour, batch) a client may give, in bytes.
    pub max_name_bytes: usize,
    /// Most hidden layers of a network (TD3 policy and critics, dynamics models).
    pub max_hidden_layers: usize,
    /// Widest hidden layer of a network (1024: about 350 MB for a TD3 behaviour at 8 layers).
    pub max_hidden_width: usize,
    /// Largest minibatch (`td3.batch_size`, the dynamics `batch_size`).
    pub max_batch_size: usize,
    /// Largest replay buffer in transitions (`td3.replay_size`, `dynamics_samples`).
    pub max_replay_size: usize,
    /// Most environment steps of a training count (`td3.total_steps` per behaviour,
    /// `start_steps`, `update_after`, `max_episode_len`, `checkpoint_every`).
    pub max_train_steps: u64,
    /// Most TD3 updates run back to back (`td3.update_every`); a cancel waits for them.
    pub max_update_every: u64,
    /// Most behaviours in one library.
    pub max_behaviours: usize,
    /// Most points of one learning curve (`td3.total_steps / curve_every`).
    pub max_curve_points: u64,
    /// Most epochs of dynamics training (TrainDynamics `epochs`).
    pub max_dynamics_epochs: u64,
    /// Most sequences the MPC's uniform sampler draws per decision (`mpc_samples`).
    pub max_mpc_samples: usize,
    /// Longest MPC horizon H (`horizon`); the exhaustive sampler scores N^H sequences.
    pub max_mpc_horizon: usize,
    /// Most environment steps of a task budget or episode (`explore_budget`, `goal_budget`,
    /// `leg_budget`, `budget`, `episode_steps`, `max_subgoal_steps`).
    pub max_task_steps: u64,
    /// Most episodes (or laps) of one task run.
    pub max_episodes: u64,
    /// Most goals or waypoints listed for one task run.
    pub max_goals: usize,
    /// Most environment steps between two progress reports of a run (`progress_every`),
    /// which are also its cancellation checks.
    pub max_progress_every: u64,
    /// Most nodes a goal leg may aim past its subgoal (`lookahead`).
    pub max_lookahead: usize,
    /// Largest spec (TrainLibrary, SubmitBatch) in bytes once its insignificant whitespace is
    /// removed, as the server stores and returns it. The request itself may hold up to four
    /// times as much (a pretty-printed spec).
    pub max_spec_bytes: usize,
    /// Largest batch in bytes: the sum of its runs' specs (task, seed, overrides), checked
    /// before the grid is expanded, so that GetBatch's answer stays within
    /// `server.max_message_bytes`.
    pub max_batch_bytes: usize,
    /// Most work in one round of TD3 updates, in multiply-adds (about 4 x minibatch x the
    /// actor's and both critics' weights per update, times `td3.update_every`, times the
    /// behaviours and `updates_per_step` of shared training). A cancel or a stop is seen
    /// between rounds. The largest shipped spec (gear150-shared8-fp) needs 7.2e10.
    pub max_work_per_round: u64,
    /// Most work in one TD3 update, in multiply-adds (about 4 x minibatch x the actor's and
    /// both critics' weights). A cancel takes effect between two updates: 1.5e10 is about a
    /// second on a 2-core machine (an update of minibatch 512 through [256, 256] networks,
    /// 4.6e8, took 32 ms).
    pub max_work_per_update: u64,
    /// Most bytes one training's checkpoints may take on disk, estimated from its replay
    /// buffers (about 1 KiB per transition, more with contact forces).
    pub max_checkpoint_bytes: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_environments: 64,
            max_actions_per_step: 10_000,
            max_maze_cells: hrl_sim::MAX_MAZE_CELLS,
            max_walls: 1024,
            max_evaluation_steps: 200_000,
            max_name_bytes: 256,
            max_hidden_layers: 8,
            max_hidden_width: 1024,
            max_batch_size: 4096,
            max_replay_size: 2_000_000,
            max_train_steps: 10_000_000,
            max_update_every: 1000,
            max_behaviours: 32,
            max_curve_points: 100_000,
            max_dynamics_epochs: 10_000,
            max_mpc_samples: 4096,
            max_mpc_horizon: 4,
            max_task_steps: 10_000_000,
            max_episodes: 1000,
            max_goals: 1024,
            max_progress_every: 1000,
            max_lookahead: 64,
            max_spec_bytes: 1 << 20,
            max_batch_bytes: 4 << 20,
            max_work_per_round: 100_000_000_000,
            max_work_per_update: 15_000_000_000,
            max_checkpoint_bytes: 32 << 30,
        }
    }
}

/// Training jobs: a pool of worker threads (never the RPC runtime) that train the behaviours of
/// queued operations, one behaviour per thread at a time, in chunks.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JobsConfig {
    /// Worker threads training behaviours; 0 means one per available core.
    pub workers: usize,
    /// Most operations queued or running at once; TrainLibrary beyond it is RESOURCE_EXHAUSTED.
    pub max_queued: usize,
    /// Environment steps per training chunk: cancellation, shutdown and progress updates are
    /// looked at between chunks (checkpoints also end a chunk). At the paper's sizes a step
    /// with its update costs a few ms, so 250 steps keep a cancel or a SIGTERM to ~1-2 s.
    pub chunk_steps: u64,
    /// Seconds between progress writes to SQLite while a job runs (state changes and
    /// checkpoints are written at once; watchers see every chunk regardless).
    pub progress_persist_secs: u64,
    /// Keep `<data_dir>/jobs/<op-id>/` (one checkpoint per behaviour, replay buffer included:
    /// ~100 MB per behaviour at 400K steps) after an operation ends, instead of deleting it.
    pub keep_checkpoints: bool,
    /// Most EvaluateLibrary calls running at once (each on its own thread); more wait.
    pub max_evaluations: usize,
    /// A training operation that was running when the server died (crashed, was killed) this
    /// many times is FAILED at the next start instead of resumed: work that takes the server
    /// down must not take it down at every start. Clean stops (SIGTERM) do not count.
    pub max_crashes: u32,
    /// Where behaviours train: `local` (these worker threads) or `slurm` (one array task per
    /// behaviour, with `batches.slurm`'s settings; a worker then follows a task instead).
    pub backend: crate::store::batches::Backend,
}

impl Default for JobsConfig {
    fn default() -> Self {
        Self {
            workers: 0,
            max_queued: 16,
            chunk_steps: 250,
            progress_persist_secs: 5,
            keep_checkpoints: false,
            max_evaluations: 2,
            max_crashes: 3,
            backend: crate::store::batches::Backend::Local,
        }
    }
}

impl JobsConfig {
    /// The number of worker threads `workers` asks for (0 → available cores, at least 1).
    pub fn worker_threads(&self) -> usize {
        if self.workers > 0 {
            self.workers
        } else {
            std::thread::available_parallelism().map_or(1, std::num::NonZero::get)
        }
    }
}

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
