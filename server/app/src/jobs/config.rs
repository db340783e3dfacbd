//! `jobs`: the training workers' settings.

use serde::{Deserialize, Serialize};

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
