//! The job manager: long-running operations on a pool of worker threads (never the RPC
//! runtime).
//!
//! A TrainLibrary operation is one [`BehaviourTrainer`](hrl_agent::BehaviourTrainer) per behaviour. Each behaviour is a
//! unit of work in one FIFO queue shared by all operations; a worker thread takes a unit and
//! trains that behaviour to the end in chunks of `train_steps(n)` (n ≤ `jobs.chunk_steps`,
//! and chunks end on checkpoint boundaries), then takes the next. So at most `jobs.workers`
//! trainers (each with its replay buffer) are in memory, and the behaviours of one library
//! train in parallel when workers are free.
//!
//! Between chunks a worker publishes progress (a tokio `watch` channel per operation, which
//! WatchOperation streams), persists it to SQLite every `jobs.progress_persist_secs`, and looks
//! at the cancel flag and the shutdown flag. Every `checkpoint_every` environment steps, and
//! when a behaviour is done, it checkpoints under `<data_dir>/jobs/<op-id>/behaviour-<i>/`
//! (atomically: the trainer writes a staging directory and swaps it in).
//!
//! A spec with shared-buffer training (`training.kind = "shared"`) is one unit for all its
//! behaviours: a [`SharedTrainer`](hrl_agent::SharedTrainer) on one worker, checkpointed under
//! `<data_dir>/jobs/<op-id>/shared/`.
//!
//! When the last behaviour is done, the worker builds the library, saves it through the
//! artefact storage (`libraries/<lib-id>/`) and records the artefact and SUCCEEDED in one
//! SQLite transaction. Restart safety: operations left QUEUED or RUNNING (by a crash, a
//! `kill -9`, or a stop) are resumed at start-up; every behaviour continues from its last
//! checkpoint (one that finished resumes as done), so the step counts stay exact.

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError, RwLock};
use std::time::{Duration, Instant};

use hrl_agent::{LibrarySpec, Training};
use tokio::sync::watch;

use crate::error::ServerError;
use crate::operation::{
    BehaviourState, OpState, OperationKind, OperationRecord, Outcome, new_operation_id, now_ms,
};
use crate::slurm_training::SlurmTraining;
use crate::store::{ArtefactStorage, Store};
use crate::tensorboard::OperationLog;
use crate::workers::{WorkQueue, WorkerPool};

use state::{Job, JobState, Shared, Unit, initial_progress, lock};
use training::run_unit;

mod config;
mod state;
#[cfg(test)]
mod tests;
mod training;

pub use config::JobsConfig;

/// Directory (under the data dir) holding each operation's checkpoints.
pub const JOBS_DIR: &str = "jobs";

/// What a watcher gets: a live channel, or the final record of a finished operation.
#[derive(Debug)]
pub enum Watch {
    /// Snapshots of a queued or running operation; the last one has `state.is_done()`.
    Live(watch::Receiver<OperationRecord>),
    /// The operation had already finished (boxed: a record is much larger than a receiver).
    Finished(Box<OperationRecord>),
}

/// Queued and running operations and the worker threads that run them.
pub struct JobManager {
    shared: Arc<Shared>,
    workers: WorkerPool,
    /// Operations run outside the training queue (train_dynamics, explore).
    tracked: crate::tracked::Registry,
}

impl std::fmt::Debug for JobManager {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("JobManager")
            .field("jobs_dir", &self.shared.jobs_dir)
            .field("cfg", &self.shared.cfg)
            .finish_non_exhaustive()
    }
}

impl JobManager {
    /// Starts `cfg.worker_threads()` workers and resumes the operations the store lists as
    /// QUEUED or RUNNING. Blocking (SQLite): call it off the runtime.
    /// With `slurm`, behaviours train on Slurm and their checkpoints are in its shared
    /// directory.
    pub fn start(
        cfg: &JobsConfig,
        store: Arc<Store>,
        storage: Arc<dyn ArtefactStorage>,
        data_dir: &Path,
        slurm: Option<SlurmTraining>,
    ) -> Result<Self, ServerError> {
        let jobs_dir = match &slurm {
            Some(s) => s.jobs_dir().to_path_buf(),
            None => data_dir.join(JOBS_DIR),
        };
        std::fs::create_dir_all(&jobs_dir)
            .map_err(|e| ServerError::io(format!("creating {}", jobs_dir.display()), e))?;
        let shared = Arc::new(Shared {
            store,
            storage,
            slurm,
            jobs_dir,
            data_dir: data_dir.to_path_buf(),
            cfg: cfg.clone(),
            queue: WorkQueue::new([]),
            active: RwLock::new(HashMap::new()),
        });
        let mut manager = Self {
            tracked: crate::tracked::Registry::new(
                Arc::clone(&shared.store),
                Duration::from_secs(cfg.progress_persist_secs),
                data_dir,
            ),
            shared: Arc::clone(&shared),
            workers: WorkerPool::empty("job"),
        };
        let clean = take_clean_stop_marker(&shared.jobs_dir)?;
        manager.resume_interrupted(clean)?;
        manager.workers = WorkerPool::start(
            "job",
            cfg.worker_threads(),
            &shared,
            |s| &s.queue,
            |s, unit| run_unit(s, &unit.job, unit.index),
        )?;
        Ok(manager)
    }

    /// Re-creates every unfinished operation from its record and queues its behaviours; each
    /// continues from its last checkpoint when a worker takes it. After an unclean stop
    /// (`clean_stop` false) each one's crash count goes up first, and one at
    /// `jobs.max_crashes` is failed instead.
    fn resume_interrupted(&self, clean_stop: bool) -> Result<(), ServerError> {
        let s = &self.shared;
        for mut record in s.store.unfinished_operations()? {
            if !clean_stop {
                record.crash_count += 1;
            }
            if record.kind != OperationKind::TrainLibrary && record.crash_count < s.cfg.max_crashes
            {
                // Dynamics trainings and explorations go on when the agents start, after the
                // job manager (crate::agents::Agents::restart_dynamics, restart_explorations).
                s.store.put_operation(&record)?;
                continue;
            }
            if record.cancel_requested {
                tracing::info!(op = %record.id, "cancelled before the restart; not resumed");
                record.finish(Outcome::Cancelled {
                    result: None,
                    reason: "cancelled by request (the server restarted before its workers \
                             stopped)"
                        .to_owned(),
                });
                s.store.put_operation(&record)?;
                continue;
            }
            let spec = match resumable_spec(&record, s.cfg.max_crashes) {
                Ok(spec) => spec,
                Err(msg) => {
                    tracing::error!(op = %record.id, "{msg}");
                    record.finish(Outcome::Failed {
                        code: tonic::Code::Internal,
                        message: msg,
                    });
                    s.store.put_operation(&record)?;
                    continue;
                }
            };
            record.resume_count += 1;
            record.notes.push(format!(
                "server restarted while {}; resuming from the last checkpoints (restart {})",
                record.state.as_str(),
                record.resume_count
            ));
            for b in &mut record.progress.behaviours {
                b.state = BehaviourState::Pending;
                b.resumed_from_step = None;
            }
            record.updated_ms = now_ms();
            s.store.put_operation(&record)?;
            tracing::info!(
                op = %record.id,
                state = record.state.as_str(),
                restart = record.resume_count,
                "resuming an interrupted operation"
            );
            self.activate(record, spec);
        }
        Ok(())
    }

    /// Registers a recorded operation as active and queues all its behaviours.
    fn activate(&self, record: OperationRecord, spec: LibrarySpec) -> OperationRecord {
        let n = spec.behaviours().len();
        let (tx, _) = watch::channel(record.clone());
        let job = Arc::new(Job {
            id: record.id.clone(),
            spec,
            cancel: Arc::new(AtomicBool::new(false)),
            state: Mutex::new(JobState {
                log: OperationLog::new(&self.shared.data_dir, &record.id),
                record: record.clone(),
                trained: (0..n).map(|_| None).collect(),
                running: 0,
                finished: false,
                failure: None,
                last_persist: Instant::now(),
                origin: None,
                steps_here: 0,
                updates_here: 0,
            }),
            tx,
        });
        let s = &self.shared;
        s.active
            .write()
            .unwrap_or_else(PoisonError::into_inner)
            .insert(job.id.clone(), Arc::clone(&job));
        let units = if job.is_shared() { 1 } else { n };
        s.queue.extend((0..units).map(|index| Unit {
            job: Arc::clone(&job),
            index,
        }));
        record
    }

    /// Records and queues a TrainLibrary operation for a validated spec; `spec_json` is the
    /// request compacted (`Limits::canonical_spec`). Blocking (SQLite).
    pub fn submit_training(
        &self,
        spec: LibrarySpec,
        spec_json: String,
    ) -> Result<OperationRecord, ServerError> {
        let s = &self.shared;
        if s.queue.is_stopping() {
            return Err(ServerError::ShuttingDown);
        }
        if s.slurm.is_some() && matches!(spec.training, Training::Shared { .. }) {
            return Err(ServerError::InvalidArgument {
                field: "spec.training".into(),
                reason: "this server trains libraries on Slurm (jobs.backend = \"slurm\"), one \
                         array task per behaviour, which cannot share one replay buffer; send \
                         `\"training\": {\"kind\": \"independent\"}` or train the shared library on \
                         a server with jobs.backend = \"local\" (or with train-library)"
                    .into(),
            });
        }
        let active = s
            .active
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .len();
        if active >= s.cfg.max_queued {
            return Err(ServerError::LimitExceeded {
                message: format!(
                    "{active} operations are queued or running, the limit is {} \
                     (jobs.max_queued); wait for one to finish or cancel one",
                    s.cfg.max_queued
                ),
            });
        }
        s.store.check_room_for_new_work("a training")?;
        let record = OperationRecord::new(
            new_operation_id(),
            OperationKind::TrainLibrary,
            spec_json,
            initial_progress(&spec),
        );
        s.store.put_operation(&record)?;
        tracing::info!(
            op = %record.id,
            library = %spec.name,
            behaviours = record.progress.behaviours.len(),
            total_steps = spec.td3.total_steps,
            "training queued"
        );
        Ok(self.activate(record, spec))
    }

    /// The registry of operations run outside the training queue (train_dynamics, explore).
    pub fn tracked(&self) -> &crate::tracked::Registry {
        &self.tracked
    }

    fn active(&self, id: &str) -> Option<Arc<Job>> {
        self.shared
            .active
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .get(id)
            .cloned()
    }

    /// One operation: the live record when active, else the stored one. Blocking (SQLite).
    pub fn get(&self, id: &str) -> Result<OperationRecord, ServerError> {
        if let Some(t) = self.tracked.get(id) {
            return Ok(t.record());
        }
        if let Some(job) = self.active(id) {
            return Ok(lock(&job.state).record.clone());
        }
        self.shared
            .store
            .get_operation(id)?
            .ok_or_else(|| ServerError::OperationNotFound { id: id.to_owned() })
    }

    /// The TensorBoard event files of operation `id` (name, bytes), oldest first, as far as
    /// they are written. Blocking.
    pub fn tensorboard_files(&self, id: &str) -> Result<Vec<(String, Vec<u8>)>, ServerError> {
        self.get(id)?;
        crate::tensorboard::operation_files(&self.shared.data_dir, id)
    }

    /// Every operation, oldest first, active ones with their live progress. Blocking.
    pub fn list(&self) -> Result<Vec<OperationRecord>, ServerError> {
        let mut all = self.shared.store.list_operations()?;
        for r in &mut all {
            if let Some(job) = self.active(&r.id) {
                *r = lock(&job.state).record.clone();
            } else if let Some(t) = self.tracked.get(&r.id) {
                *r = t.record();
            }
        }
        Ok(all)
    }

    /// Forgets a finished operation: its record and any kept checkpoints (what it produced
    /// stays). An unfinished one is FAILED_PRECONDITION. Blocking (SQLite).
    pub fn delete(&self, id: &str) -> Result<(), ServerError> {
        let unfinished = || {
            ServerError::precondition(format!(
                "operation '{id}' is not finished; cancel it first (hrl op cancel {id})"
            ))
        };
        if self.tracked.get(id).is_some() || self.active(id).is_some() {
            return Err(unfinished());
        }
        match self.shared.store.delete_finished_operation(id)? {
            None => Err(ServerError::OperationNotFound { id: id.to_owned() }),
            Some(false) => Err(unfinished()),
            Some(true) => {
                // Checkpoints kept by jobs.keep_checkpoints and the TensorBoard events go with
                // the record.
                let events = crate::tensorboard::operation_dir(&self.shared.data_dir, id);
                for dir in [self.shared.jobs_dir.join(id), events] {
                    if let Err(e) = std::fs::remove_dir_all(&dir)
                        && e.kind() != std::io::ErrorKind::NotFound
                    {
                        tracing::warn!(op = %id, dir = %dir.display(), error = %e, "cannot remove the operation's files");
                    }
                }
                tracing::info!(op = %id, "operation deleted");
                Ok(())
            }
        }
    }

    /// Asks an operation to stop. Queued: CANCELLED at once. Running: its workers stop after
    /// their current chunk and the last one marks it CANCELLED. Blocking (SQLite).
    pub fn cancel(&self, id: &str) -> Result<OperationRecord, ServerError> {
        if let Some(record) = self.tracked.cancel(id) {
            return Ok(record);
        }
        let Some(job) = self.active(id) else {
            let record = self.get(id)?;
            return match record.state {
                OpState::Cancelled => Ok(record),
                state => Err(ServerError::precondition(format!(
                    "operation '{id}' already {}; only a QUEUED or RUNNING operation can be \
                     cancelled",
                    state.as_str()
                ))),
            };
        };
        let mut st = lock(&job.state);
        if st.record.state.is_done() {
            let state = st.record.state;
            drop(st);
            return match state {
                OpState::Cancelled => Ok(self.get(id)?),
                state => Err(ServerError::precondition(format!(
                    "operation '{id}' already {}; only a QUEUED or RUNNING operation can be \
                     cancelled",
                    state.as_str()
                ))),
            };
        }
        if st.finished {
            return Err(ServerError::precondition(format!(
                "operation '{id}' has trained every behaviour and is saving its library; it can \
                 no longer be cancelled (delete the library instead)"
            )));
        }
        if !job.cancel.swap(true, Ordering::AcqRel) {
            tracing::info!(op = %id, running = st.running, "cancel requested");
            st.record.notes.push("cancellation requested".to_owned());
            // Recorded before the answer: a restart before the workers stop must not resume it.
            st.record.cancel_requested = true;
            st.record.updated_ms = now_ms();
            self.shared.store.put_operation(&st.record)?;
        }
        if st.running == 0 {
            job.finish_locked(&self.shared, &mut st);
            let record = st.record.clone();
            drop(st);
            self.shared.retire(&job);
            return Ok(record);
        }
        st.record.updated_ms = now_ms();
        job.tx.send_replace(st.record.clone());
        Ok(st.record.clone())
    }

    /// A live view of an operation, or its final record. Blocking (SQLite) for finished ones.
    pub fn watch(&self, id: &str) -> Result<Watch, ServerError> {
        if let Some(rx) = self.tracked.subscribe(id) {
            return Ok(Watch::Live(rx));
        }
        if let Some(job) = self.active(id) {
            return Ok(Watch::Live(job.tx.subscribe()));
        }
        Ok(Watch::Finished(Box::new(self.get(id)?)))
    }

    /// Tells the workers to stop after their current chunk without waiting for them, so that
    /// they checkpoint while in-flight calls finish; [`JobManager::shutdown`] then joins them.
    /// New submissions are refused from here on.
    pub fn begin_shutdown(&self) {
        self.shared.queue.stop();
        self.tracked.stop_all();
    }

    /// Stops the workers after their current chunk (each checkpoints what it trained, so the
    /// operation resumes there on the next start) and joins them. Operations stay QUEUED or
    /// RUNNING in the store. Blocking.
    pub fn shutdown(&self) {
        self.begin_shutdown();
        let s = &self.shared;
        self.workers.join();
        let marker = s.jobs_dir.join(CLEAN_STOP_MARKER);
        if let Err(e) = hrl_agent::write_atomic(&marker, b"") {
            tracing::error!(error = %e, "cannot record the clean stop; the next start counts it as a crash");
        }
    }
}

/// The spec to resume an unfinished TrainLibrary operation with, or why it is failed instead
/// (the other kinds are left to the agents unless they reached `max_crashes`).
fn resumable_spec(record: &OperationRecord, max_crashes: u32) -> Result<LibrarySpec, String> {
    if record.crash_count >= max_crashes {
        return Err(format!(
            "the server died {} times while this operation ran (jobs.max_crashes = \
             {max_crashes}); failed rather than resumed again in case it is what brings the \
             server down: check its spec (network, batch and buffer sizes) before submitting it \
             again",
            record.crash_count
        ));
    }
    serde_json::from_str::<LibrarySpec>(&record.spec_json)
        .map_err(|e| e.to_string())
        .and_then(|spec| spec.validate().map(|()| spec).map_err(|e| e.to_string()))
        .map_err(|e| format!("cannot resume after a restart: the stored spec: {e}"))
}

/// Written in the jobs directory when the workers have stopped cleanly, removed at start: its
/// absence at start means the last server died with operations possibly running.
const CLEAN_STOP_MARKER: &str = "stopped-cleanly";

/// Whether the last server stopped cleanly; removes the marker so that this server's own
/// death is seen by the next.
fn take_clean_stop_marker(jobs_dir: &Path) -> Result<bool, ServerError> {
    let marker = jobs_dir.join(CLEAN_STOP_MARKER);
    match std::fs::remove_file(&marker) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(ServerError::io(format!("removing {}", marker.display()), e)),
    }
}
