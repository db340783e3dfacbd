//! `batches`: the batch manager's settings.

use serde::{Deserialize, Serialize};

use super::kubernetes::KubernetesConfig;
use super::slurm::SlurmConfig;
use crate::error::ServerError;
use crate::store::batches::Backend;

/// What to do at start-up with runs a crash or a stop left RUNNING.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum OnRestart {
    /// Queue them again; they run from the start (seeded, so with the same result).
    #[default]
    Requeue,
    /// Mark them FAILED with a note.
    Fail,
}

/// Batches of task runs and their worker threads.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BatchesConfig {
    /// Runs executing at once, each on its own worker thread (a run is single-threaded:
    /// physics, MPC and planning).
    pub max_concurrent_runs: usize,
    /// Most runs one batch may expand to; a bigger SubmitBatch is RESOURCE_EXHAUSTED.
    pub max_runs_per_batch: usize,
    /// Most runs queued or running over all batches; a SubmitBatch that would pass it is
    /// RESOURCE_EXHAUSTED.
    pub max_unfinished_runs: usize,
    /// `requeue` (default) or `fail`: what happens at start-up to runs a crash or a stop left
    /// RUNNING.
    pub on_restart: OnRestart,
    /// Least milliseconds between two progress notifications of one run to its watchers.
    pub progress_interval_ms: u64,
    /// A run the server died under this many times is FAILED at the next start instead of
    /// requeued (a run that crashes the server must not crash it at every start).
    pub max_crashes: u32,
    /// Where runs execute unless a batch spec says otherwise (`"backend"`): `local` (the
    /// server's worker threads) or `slurm` (a job array; see `batches.slurm`).
    pub backend: Backend,
    /// The Slurm backend's settings.
    pub slurm: SlurmConfig,
    /// How batches are exported as Kubernetes Indexed Jobs.
    pub kubernetes: KubernetesConfig,
}

impl Default for BatchesConfig {
    fn default() -> Self {
        Self {
            max_concurrent_runs: 1,
            max_runs_per_batch: 1000,
            max_unfinished_runs: 10_000,
            on_restart: OnRestart::Requeue,
            progress_interval_ms: 250,
            max_crashes: 3,
            backend: Backend::Local,
            slurm: SlurmConfig::default(),
            kubernetes: KubernetesConfig::default(),
        }
    }
}

impl BatchesConfig {
    /// Checks what serde cannot; the message names the key.
    pub fn validate(&self) -> Result<(), ServerError> {
        for (key, v) in [
            ("batches.max_concurrent_runs", self.max_concurrent_runs),
            ("batches.max_runs_per_batch", self.max_runs_per_batch),
            ("batches.max_unfinished_runs", self.max_unfinished_runs),
            ("batches.max_crashes", self.max_crashes as usize),
        ] {
            if v == 0 {
                return Err(ServerError::Config(format!("{key} must be at least 1")));
            }
        }
        if self.backend == Backend::Slurm && self.slurm.shared_dir.is_none() {
            return Err(ServerError::Config(
                "batches.backend is \"slurm\" but batches.slurm.shared_dir is not set: name the \
                 directory every node of the cluster shares"
                    .into(),
            ));
        }
        self.slurm.validate()
    }
}
