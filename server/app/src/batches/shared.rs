//! The state the batch manager, its worker threads and the Slurm coordinator share
//! ([`Shared`]), and the one way a run's success is recorded.

use std::collections::HashMap;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use hrl_agent::tasks::{TaskProgress, TaskResult};
use tokio::sync::watch;

use super::config::BatchesConfig;
use super::view::{BatchView, RunView};
use crate::bounds::Limits;
use crate::error::ServerError;
use crate::libraries::Libraries;
use crate::store::Store;
use crate::store::batches::{BatchRecord, RunCounts, RunState};
use crate::videos::Videos;
use crate::workers::WorkQueue;

/// The latest progress of a running run and its stop flag.
pub(super) struct LiveRun {
    pub(super) progress: Option<TaskProgress>,
    pub(super) cancel: Arc<AtomicBool>,
}

/// A run: its batch id and index.
pub(super) type RunKey = (String, u32);

/// What the batch manager, its worker threads and the Slurm coordinator share: the records,
/// the live runs' progress and the watchers. Every backend reports a run's end through it.
pub(super) struct Shared {
    pub(super) store: Arc<Store>,
    pub(super) libraries: Arc<Libraries>,
    pub(super) videos: Arc<Videos>,
    /// The data directory (its `tensorboard/` holds the runs' events).
    pub(super) data_dir: std::path::PathBuf,
    pub(super) cfg: BatchesConfig,
    pub(super) limits: Limits,
    pub(super) queue: WorkQueue<RunKey>,
    pub(super) live: Mutex<HashMap<RunKey, LiveRun>>,
    /// One change counter per watched batch; watchers rebuild their snapshot on a change.
    pub(super) watchers: Mutex<HashMap<String, watch::Sender<u64>>>,
}

/// Locks `m`, whatever a panicking holder left (the maps stay consistent per entry).
pub(super) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Shared {
    /// Tells the watchers of `batch` that something changed; forgets counters nobody watches.
    pub(super) fn notify(&self, batch: &str) {
        let mut w = lock(&self.watchers);
        if let Some(tx) = w.get(batch) {
            if tx.receiver_count() == 0 {
                w.remove(batch);
            } else {
                tx.send_modify(|n| *n = n.wrapping_add(1));
            }
        }
    }

    /// The batch of `record` with its runs, live progress and counts.
    pub(super) fn view(&self, record: BatchRecord) -> Result<BatchView, ServerError> {
        let runs = self.store.batch_runs(&record.id, false)?;
        let live = lock(&self.live);
        let runs: Vec<RunView> = runs
            .into_iter()
            .map(|r| {
                let progress = (r.state == RunState::Running)
                    .then(|| {
                        live.get(&(r.batch_id.clone(), r.index))
                            .and_then(|l| l.progress.clone())
                    })
                    .flatten();
                RunView {
                    record: r,
                    progress,
                }
            })
            .collect();
        drop(live);
        let mut counts: RunCounts = RunState::ALL.into_iter().map(|s| (s, 0)).collect();
        for r in &runs {
            *counts.entry(r.record.state).or_default() += 1;
        }
        let fraction = if runs.is_empty() {
            0.0
        } else {
            runs.iter().map(RunView::fraction).sum::<f64>() / runs.len() as f64
        };
        Ok(BatchView {
            record,
            counts,
            runs,
            fraction,
        })
    }
}

/// Ends a RUNNING run as SUCCEEDED with its result, in one statement (`false`: it was not
/// RUNNING). Both backends record a result through here.
pub(super) fn record_success(
    store: &Store,
    batch: &str,
    index: u32,
    result: &TaskResult,
    now: i64,
) -> Result<bool, ServerError> {
    let json = serde_json::to_string(result)
        .map_err(|e| ServerError::Store(format!("serialising run {index}'s result: {e}")))?;
    store.finish_run(
        batch,
        index,
        RunState::Succeeded,
        None,
        Some(&json),
        result.env_steps,
        result.wall_secs,
        now,
    )
}
