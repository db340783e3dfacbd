//! The job manager: long-running operations on a pool of worker threads (never the RPC
//! runtime).
//!
//! A TrainLibrary operation is one [`BehaviourTrainer`] per behaviour. Each behaviour is a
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
//! behaviours: a [`SharedTrainer`] on one worker, checkpointed under
//! `<data_dir>/jobs/<op-id>/shared/`.
//!
//! When the last behaviour is done, the worker builds the library, saves it through the
//! artefact storage (`libraries/<lib-id>/`) and records the artefact and SUCCEEDED in one
//! SQLite transaction. Restart safety: operations left QUEUED or RUNNING (by a crash, a
//! `kill -9`, or a stop) are resumed at start-up; every behaviour continues from its last
//! checkpoint (one that finished resumes as done), so the step counts stay exact.

use std::collections::HashMap;
use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError, RwLock};
use std::time::{Duration, Instant};

use hrl_agent::{
    AgentError, BehaviourLibrary, BehaviourTrainer, LibrarySpec, SharedTrainer, TrainProgress,
    TrainedBehaviour, Training,
};
use serde::{Deserialize, Serialize};
use tokio::sync::watch;

use crate::error::ServerError;
use crate::operation::{
    BehaviourProgress, BehaviourState, OpState, OperationKind, OperationRecord, Outcome,
    TrainingProgress, library_id_for, new_operation_id, now_ms,
};
use crate::slurm_training::{SlurmTraining, Waited, finished_trainer};
use crate::store::{
    ArtefactKind, ArtefactRecord, ArtefactState, ArtefactStorage, LibraryMeta, Store, library_key,
};
use crate::workers::{WorkQueue, WorkerPool};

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

/// One behaviour of one operation (all of them for shared-buffer training), waiting for a
/// worker.
struct Unit {
    job: Arc<Job>,
    index: usize,
}

/// A queued or running operation.
struct Job {
    id: String,
    spec: LibrarySpec,
    /// Set by CancelOperation, or by a failing behaviour to stop the others.
    /// Set by a cancel; the trainers stop between two updates when it is.
    cancel: Arc<AtomicBool>,
    state: Mutex<JobState>,
    tx: watch::Sender<OperationRecord>,
}

struct JobState {
    record: OperationRecord,
    trained: Vec<Option<TrainedBehaviour>>,
    /// Units a worker is on now.
    running: usize,
    /// No unit may start any more (finishing, or done).
    finished: bool,
    /// The first behaviour failure (its gRPC code and message), which ends the operation as
    /// FAILED.
    failure: Option<(tonic::Code, String)>,
    last_persist: Instant,
    /// When the first unit started in this process, and what was trained here since: the
    /// wall-clock rates and the ETA.
    origin: Option<Instant>,
    steps_here: u64,
    updates_here: u64,
}

/// How a worker left a unit.
enum Stop {
    /// Trained: the unit's behaviours by index.
    Done(Vec<(usize, TrainedBehaviour)>),
    Cancelled,
    ShuttingDown,
}

struct Shared {
    store: Arc<Store>,
    storage: Arc<dyn ArtefactStorage>,
    /// With `jobs.backend = "slurm"`: behaviours train as Slurm array tasks.
    slurm: Option<SlurmTraining>,
    jobs_dir: PathBuf,
    cfg: JobsConfig,
    queue: WorkQueue<Unit>,
    active: RwLock<HashMap<String, Arc<Job>>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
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

/// The progress of a spec before any training: every behaviour pending.
fn initial_progress(spec: &LibrarySpec) -> TrainingProgress {
    TrainingProgress {
        behaviours: spec
            .behaviours()
            .into_iter()
            .enumerate()
            .map(|(index, b)| BehaviourProgress {
                index,
                name: b.name,
                total_steps: spec.td3.total_steps,
                ..BehaviourProgress::default()
            })
            .collect(),
        ..TrainingProgress::default()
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
            cfg: cfg.clone(),
            queue: WorkQueue::new([]),
            active: RwLock::new(HashMap::new()),
        });
        let mut manager = Self {
            tracked: crate::tracked::Registry::new(
                Arc::clone(&shared.store),
                Duration::from_secs(cfg.progress_persist_secs),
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
                // Checkpoints kept by jobs.keep_checkpoints go with the record.
                let dir = self.shared.jobs_dir.join(id);
                if let Err(e) = std::fs::remove_dir_all(&dir)
                    && e.kind() != std::io::ErrorKind::NotFound
                {
                    tracing::warn!(op = %id, error = %e, "cannot remove the operation's checkpoints");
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

/// Environment steps a training worker takes between two looks at the cancel and stop flags
/// (at the paper's sizes a step with its share of updates takes about 1 ms).
const SLICE_STEPS: u64 = 10;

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

impl Shared {
    fn checkpoint_dir(&self, op: &str, index: usize) -> PathBuf {
        self.jobs_dir.join(op).join(format!("behaviour-{index}"))
    }

    /// Where a shared-buffer training checkpoints (all behaviours in one directory).
    fn shared_checkpoint_dir(&self, op: &str) -> PathBuf {
        self.jobs_dir.join(op).join("shared")
    }

    /// Forgets a finished operation and deletes its checkpoints (unless configured to keep
    /// them). Call with no lock held, after the final record was stored and published.
    fn retire(&self, job: &Job) {
        self.active
            .write()
            .unwrap_or_else(PoisonError::into_inner)
            .remove(&job.id);
        if self.cfg.keep_checkpoints {
            return;
        }
        let dir = self.jobs_dir.join(&job.id);
        match std::fs::remove_dir_all(&dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                tracing::warn!(op = %job.id, dir = %dir.display(), error = %e, "cannot delete checkpoints");
            }
        }
    }
}

/// Waits out a full disk before `what` is tried again: from 2 s doubling to 60 s, noted in
/// the operation. False when the server stops or the operation is cancelled meanwhile.
fn wait_for_space(
    shared: &Shared,
    job: &Job,
    what: &str,
    e: &ServerError,
    wait: &mut Duration,
) -> bool {
    let prefix = format!("{what} failed, the disk is full");
    let note = format!(
        "{prefix} ({e}); trying again in {} s, from the last checkpoint",
        wait.as_secs()
    );
    tracing::error!(op = %job.id, "{note}");
    {
        let mut st = lock(&job.state);
        // One note per thing that waits, brought up to date at each retry (the notes used to
        // grow by one per behaviour per retry).
        let notes = &mut st.record.notes;
        match notes.iter_mut().find(|n| n.starts_with(&prefix)) {
            Some(old) => {
                let retries = old
                    .rsplit_once(" (retry ")
                    .and_then(|(_, n)| n.trim_end_matches(')').parse::<u32>().ok())
                    .unwrap_or(0);
                *old = format!("{note} (retry {})", retries + 1);
            }
            None => notes.push(note),
        }
        st.record.updated_ms = now_ms();
        job.persist_locked(shared, &mut st);
        job.tx.send_replace(st.record.clone());
    }
    let deadline = Instant::now() + *wait;
    *wait = (*wait * 2).min(Duration::from_secs(60));
    while Instant::now() < deadline {
        if shared.queue.is_stopping() || job.cancel.load(Ordering::Acquire) {
            return false;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    true
}

fn run_unit(shared: &Shared, job: &Arc<Job>, index: usize) {
    if !job.begin_unit(shared, index) {
        return;
    }
    let span = tracing::info_span!("train", op = %job.id, behaviour = index);
    let _entered = span.enter();
    let mut wait = Duration::from_secs(2);
    let outcome = loop {
        let outcome =
            std::panic::catch_unwind(AssertUnwindSafe(|| train_behaviour(shared, job, index)))
                .unwrap_or_else(|panic| {
                    Err(ServerError::panicked("training", "the trainer", &*panic))
                });
        // A checkpoint that found the disk full left the previous one in place: train on
        // from it once there is room, instead of failing (and deleting) the job.
        match outcome {
            Err(e) if e.is_disk_full() => {
                if !wait_for_space(
                    shared,
                    job,
                    &format!("training behaviour {index}"),
                    &e,
                    &mut wait,
                ) {
                    break if job.cancel.load(Ordering::Acquire) {
                        Ok(Stop::Cancelled)
                    } else {
                        Ok(Stop::ShuttingDown)
                    };
                }
            }
            other => break other,
        }
    };
    match outcome {
        Ok(Stop::Done(trained)) => {
            if let Some(trained) = job.unit_done(shared, trained) {
                let mut wait = Duration::from_secs(2);
                let result = loop {
                    match finalize(shared, job, trained.clone()) {
                        Err(e)
                            if e.is_disk_full()
                                && wait_for_space(
                                    shared,
                                    job,
                                    "saving the library",
                                    &e,
                                    &mut wait,
                                ) => {}
                        other => break other,
                    }
                };
                let mut st = lock(&job.state);
                match result {
                    Ok(()) => {}
                    Err(e) if e.is_disk_full() && shared.queue.is_stopping() => {
                        // Still RUNNING in the store with every final checkpoint kept: the
                        // next start saves the library from them.
                        tracing::warn!("the library was not saved before the stop (disk full)");
                        return;
                    }
                    Err(e) if e.is_disk_full() && job.cancel.load(Ordering::Acquire) => {
                        job.finish_locked(shared, &mut st);
                    }
                    Err(e) => {
                        let msg = format!("saving the library failed: {e}");
                        tracing::error!("{msg}");
                        st.failure = Some((e.code(), msg));
                        job.finish_locked(shared, &mut st);
                    }
                }
                drop(st);
                shared.retire(job);
            }
        }
        Ok(Stop::Cancelled) => job.unit_left(shared, index, None),
        Ok(Stop::ShuttingDown) => job.unit_paused(shared, index),
        Err(e) => job.unit_left(shared, index, Some(e)),
    }
}

/// Trains behaviour `index` of `job` to its end, or until cancel or shutdown.
fn train_behaviour(shared: &Shared, job: &Job, index: usize) -> Result<Stop, ServerError> {
    if job.is_shared() {
        return train_shared_library(shared, job);
    }
    if let Some(slurm) = &shared.slurm {
        return train_behaviour_on_slurm(shared, slurm, job, index);
    }
    let dir = shared.checkpoint_dir(&job.id, index);
    let resumed = BehaviourTrainer::checkpoint_exists(&dir);
    let mut t = if resumed {
        BehaviourTrainer::resume(&job.spec, index, &dir)?
    } else {
        BehaviourTrainer::new(&job.spec, index)?
    };
    t.interrupt_when(Arc::clone(&job.cancel));
    let every = job.spec.checkpoint_every;
    let mut progress = t.progress();
    let mut checkpoint_step = if resumed { progress.env_steps } else { 0 };
    job.started(shared, index, &progress, resumed);
    while !t.is_done() {
        if job.cancel.load(Ordering::Acquire) {
            return Ok(Stop::Cancelled);
        }
        if shared.queue.is_stopping() {
            if progress.env_steps > checkpoint_step {
                t.checkpoint(&dir)?;
                checkpoint_step = progress.env_steps;
            }
            job.update(shared, index, &progress, &progress, checkpoint_step, true);
            tracing::info!(env_steps = progress.env_steps, "paused for shutdown");
            return Ok(Stop::ShuttingDown);
        }
        let done = progress.env_steps;
        let n = shared.cfg.chunk_steps.min(every - done % every);
        let before = progress.clone();
        // The chunk in slices of a few steps, so that a cancel or a stop is seen within
        // milliseconds rather than at the chunk's end (the same steps, so bit-identical).
        let end = done + n;
        while progress.env_steps < end && !t.is_done() {
            if job.cancel.load(Ordering::Acquire) || shared.queue.is_stopping() {
                break;
            }
            progress = match t.train_steps(SLICE_STEPS.min(end - progress.env_steps)) {
                Ok(p) => p,
                // Stopped between two updates: mid-round, so never checkpointed.
                Err(AgentError::Cancelled) => return Ok(Stop::Cancelled),
                Err(e) => return Err(e.into()),
            };
        }
        let checkpointed = progress.env_steps.is_multiple_of(every) || t.is_done();
        if checkpointed {
            t.checkpoint(&dir)?;
            checkpoint_step = progress.env_steps;
        }
        job.update(
            shared,
            index,
            &before,
            &progress,
            checkpoint_step,
            checkpointed,
        );
    }
    Ok(Stop::Done(vec![(index, t.finish()?)]))
}

/// Trains every behaviour of a shared-buffer job to the end, or until cancel or shutdown: the
/// loop of [`train_behaviour`] over one [`SharedTrainer`], whose steps count all behaviours.
fn train_shared_library(shared: &Shared, job: &Job) -> Result<Stop, ServerError> {
    let dir = shared.shared_checkpoint_dir(&job.id);
    let resumed = SharedTrainer::checkpoint_exists(&dir);
    let mut t = if resumed {
        SharedTrainer::resume(&job.spec, &dir)?
    } else {
        SharedTrainer::new(&job.spec)?
    };
    t.interrupt_when(&job.cancel);
    let every = job.spec.checkpoint_every;
    let mut progress = t.progress();
    let mut checkpoint_step = if resumed { t.env_steps() } else { 0 };
    for (i, p) in progress.iter().enumerate() {
        job.started(shared, i, p, resumed);
    }
    let publish = |before: &[TrainProgress], now: &[TrainProgress], ck: u64, persist: bool| {
        let own_ck = ck / now.len().max(1) as u64;
        for (i, (b, p)) in before.iter().zip(now).enumerate() {
            job.update(shared, i, b, p, own_ck, persist);
        }
    };
    while !t.is_done() {
        if job.cancel.load(Ordering::Acquire) {
            return Ok(Stop::Cancelled);
        }
        if shared.queue.is_stopping() {
            if t.env_steps() > checkpoint_step {
                t.checkpoint(&dir)?;
                checkpoint_step = t.env_steps();
            }
            publish(&progress, &progress, checkpoint_step, true);
            tracing::info!(env_steps = t.env_steps(), "paused for shutdown");
            return Ok(Stop::ShuttingDown);
        }
        let done = t.env_steps();
        let end = done + shared.cfg.chunk_steps.min(every - done % every);
        let before = progress.clone();
        // One round at a time (each behaviour's `update_every` steps and updates), so that a
        // cancel or a stop is seen between rounds.
        while t.env_steps() < end && !t.is_done() {
            if job.cancel.load(Ordering::Acquire) || shared.queue.is_stopping() {
                break;
            }
            progress = match t.train_steps(1) {
                Ok(p) => p,
                Err(AgentError::Cancelled) => return Ok(Stop::Cancelled),
                Err(e) => return Err(e.into()),
            };
        }
        let checkpointed = t.env_steps() / every > done / every || t.is_done();
        if checkpointed {
            t.checkpoint(&dir)?;
            checkpoint_step = t.env_steps();
        }
        publish(&before, &progress, checkpoint_step, checkpointed);
    }
    Ok(Stop::Done(t.finish()?.into_iter().enumerate().collect()))
}

/// Follows behaviour `index`'s Slurm array task (submitting the operation's array first if
/// nobody has), mirrors its progress, and hands on the finished behaviour from its final
/// checkpoint.
fn train_behaviour_on_slurm(
    shared: &Shared,
    slurm: &SlurmTraining,
    job: &Job,
    index: usize,
) -> Result<Stop, ServerError> {
    let array = slurm.ensure_submitted(&job.id, &job.spec)?;
    let every = job.spec.checkpoint_every.max(1);
    let mut last: Option<TrainProgress> = None;
    let dir = shared.checkpoint_dir(&job.id, index);
    let waited = slurm.wait(
        &job.id,
        &array,
        index,
        |p| {
            match &last {
                None => job.started(shared, index, p, p.env_steps > 0),
                Some(before) => {
                    job.update(
                        shared,
                        index,
                        before,
                        p,
                        p.env_steps - p.env_steps % every,
                        false,
                    );
                }
            }
            last = Some(p.clone());
        },
        || {
            if job.cancel.load(Ordering::Acquire) {
                Some(Waited::Cancelled)
            } else if shared.queue.is_stopping() {
                Some(Waited::ShuttingDown)
            } else {
                None
            }
        },
    );
    // A task Slurm has forgotten (a server down longer than MinJobAge) or that failed after its
    // final checkpoint has still done its work.
    let waited = match waited {
        Err(e) if finished_trainer(&job.spec, index, &dir).is_ok() => {
            tracing::info!(error = %e, "the behaviour's final checkpoint is complete; using it");
            Waited::Done
        }
        other => other?,
    };
    match waited {
        Waited::Cancelled => Ok(Stop::Cancelled),
        Waited::ShuttingDown => Ok(Stop::ShuttingDown),
        Waited::Done => {
            let t = finished_trainer(&job.spec, index, &dir)?;
            let p = t.progress();
            match &last {
                Some(before) => job.update(shared, index, before, &p, p.env_steps, true),
                None => job.started(shared, index, &p, true),
            }
            Ok(Stop::Done(vec![(index, t.finish()?)]))
        }
    }
}

/// Saves the library of a fully trained job and records it with the SUCCEEDED operation.
fn finalize(shared: &Shared, job: &Job, trained: Vec<TrainedBehaviour>) -> Result<(), ServerError> {
    let library = BehaviourLibrary::from_trained(&job.spec, trained)?;
    let id = library_id_for(&job.id);
    let key = library_key(&id);
    let staged = shared.storage.staging_dir(&key)?;
    let digest = library
        .save(&staged)
        .map_err(ServerError::from)
        .and_then(|()| shared.storage.put_dir(&key, &staged))
        .inspect_err(|_| {
            // A half-written copy would only take more of a disk that may be full already.
            let _ = std::fs::remove_dir_all(&staged);
        })?;
    let meta = LibraryMeta::from(library.manifest());
    let artefact = ArtefactRecord {
        id: id.clone(),
        kind: ArtefactKind::Library,
        path: key,
        meta: serde_json::to_value(&meta)
            .map_err(|e| ServerError::Store(format!("serialising library meta: {e}")))?,
        state: ArtefactState::Ok,
        state_reason: String::new(),
        created_ms: now_ms(),
        operation_id: Some(job.id.clone()),
        digest,
    };
    let mut st = lock(&job.state);
    let mut record = st.record.clone();
    record.finish(Outcome::Succeeded { result: id.clone() });
    record.notes.push(format!(
        "library {id} saved ({} bytes, sha256 {})",
        artefact.digest.size, artefact.digest.sha256
    ));
    record.updated_ms = now_ms();
    // Only once both are recorded is the operation done (else the caller marks it FAILED).
    shared
        .store
        .put_operation_with_artefact(&record, &artefact)?;
    st.record = record;
    job.tx.send_replace(st.record.clone());
    tracing::info!(op = %job.id, library = %id, bytes = artefact.digest.size, "library saved");
    Ok(())
}

fn fill(b: &mut BehaviourProgress, p: &TrainProgress) {
    b.env_steps = p.env_steps;
    b.total_steps = p.total_steps;
    b.episodes = p.episodes;
    b.falls = p.falls;
    b.last_episode_return = p.last_episode_return;
    b.mean_return_10 = p.mean_return_10;
    b.critic_loss = p.critic_loss;
    b.actor_loss = p.actor_loss;
    b.updates = p.updates;
    b.updates_per_sec = p.updates_per_sec;
    b.env_steps_per_sec = p.env_steps_per_sec;
}

impl Job {
    /// Whether the behaviours train together from one buffer (one unit for all).
    fn is_shared(&self) -> bool {
        matches!(self.spec.training, Training::Shared { .. })
    }

    /// The behaviours unit `index` trains.
    fn unit_behaviours(&self, index: usize) -> std::ops::Range<usize> {
        if self.is_shared() {
            0..self.spec.behaviours().len()
        } else {
            index..index + 1
        }
    }

    /// Claims a unit for a worker; `false` when the operation is finishing or cancelled.
    fn begin_unit(&self, shared: &Shared, index: usize) -> bool {
        let mut st = lock(&self.state);
        if st.finished || self.cancel.load(Ordering::Acquire) {
            return false;
        }
        st.running += 1;
        st.origin.get_or_insert_with(Instant::now);
        if st.record.state == OpState::Queued {
            st.record.state = OpState::Running;
            tracing::info!(op = %self.id, "training started");
        }
        for i in self.unit_behaviours(index) {
            if let Some(b) = st.record.progress.behaviours.get_mut(i) {
                b.state = BehaviourState::Training;
            }
        }
        st.record.updated_ms = now_ms();
        self.persist_locked(shared, &mut st);
        self.tx.send_replace(st.record.clone());
        true
    }

    /// The trainer is built (fresh or from its checkpoint).
    fn started(&self, shared: &Shared, index: usize, p: &TrainProgress, resumed: bool) {
        let mut st = lock(&self.state);
        let restarted = st.record.resume_count > 0;
        let b = &mut st.record.progress.behaviours[index];
        fill(b, p);
        let name = b.name.clone();
        if resumed {
            b.resumed_from_step = Some(p.env_steps);
            b.checkpoint_step = p.env_steps;
            tracing::info!(behaviour = %name, env_steps = p.env_steps, "resumed from its checkpoint");
            st.record.notes.push(format!(
                "behaviour {index} ({name}) resumed from step {} (its last checkpoint)",
                p.env_steps
            ));
        } else if restarted {
            b.checkpoint_step = 0;
            st.record.notes.push(format!(
                "behaviour {index} ({name}) had no checkpoint; started from step 0"
            ));
        }
        st.record.updated_ms = now_ms();
        self.persist_locked(shared, &mut st);
        self.tx.send_replace(st.record.clone());
    }

    /// A chunk is done: publish, and persist when due (always after a checkpoint).
    fn update(
        &self,
        shared: &Shared,
        index: usize,
        before: &TrainProgress,
        p: &TrainProgress,
        checkpoint_step: u64,
        persist_now: bool,
    ) {
        crate::metrics::record_training_steps(p.env_steps.saturating_sub(before.env_steps));
        crate::metrics::record_updates(p.updates.saturating_sub(before.updates));
        let mut st = lock(&self.state);
        st.steps_here += p.env_steps.saturating_sub(before.env_steps);
        st.updates_here += p.updates.saturating_sub(before.updates);
        let b = &mut st.record.progress.behaviours[index];
        fill(b, p);
        b.checkpoint_step = checkpoint_step;
        let secs = st.origin.map_or(0.0, |o| o.elapsed().as_secs_f64());
        let (steps_here, updates_here) = (st.steps_here, st.updates_here);
        let progress = &mut st.record.progress;
        if secs > 0.0 {
            progress.env_steps_per_sec = steps_here as f64 / secs;
            progress.updates_per_sec = updates_here as f64 / secs;
        }
        let left = progress.total_steps().saturating_sub(progress.env_steps());
        progress.eta_seconds = (progress.env_steps_per_sec > 0.0 && secs >= 1.0)
            .then(|| left as f64 / progress.env_steps_per_sec);
        st.record.updated_ms = now_ms();
        let due =
            st.last_persist.elapsed() >= Duration::from_secs(shared.cfg.progress_persist_secs);
        if persist_now || due {
            self.persist_locked(shared, &mut st);
        }
        self.tx.send_replace(st.record.clone());
    }

    /// Writes the record; a failing database is logged, not fatal to training (the next write
    /// or the checkpoints carry the state).
    fn persist_locked(&self, shared: &Shared, st: &mut JobState) {
        st.last_persist = Instant::now();
        if let Err(e) = shared.store.put_operation(&st.record) {
            tracing::error!(op = %self.id, error = %e, "cannot record progress");
        }
    }

    /// Marks the operation done (FAILED with the first failure if there was one, else
    /// CANCELLED), stores and publishes it. The caller then retires the job.
    fn finish_locked(&self, shared: &Shared, st: &mut JobState) {
        st.finished = true;
        let outcome = match st.failure.take() {
            Some((code, message)) => Outcome::Failed { code, message },
            None => Outcome::Cancelled {
                result: None,
                reason: "cancelled by request".to_owned(),
            },
        };
        st.record.finish(outcome);
        for b in &mut st.record.progress.behaviours {
            if b.state == BehaviourState::Training {
                b.state = BehaviourState::Pending;
            }
        }
        self.persist_locked(shared, st);
        self.tx.send_replace(st.record.clone());
    }

    /// A unit finished training its behaviours. Returns every trained behaviour when it was
    /// the last, with the job marked finishing (no unit starts any more).
    fn unit_done(
        &self,
        shared: &Shared,
        trained: Vec<(usize, TrainedBehaviour)>,
    ) -> Option<Vec<TrainedBehaviour>> {
        let mut st = lock(&self.state);
        st.running -= 1;
        for (index, t) in trained {
            st.record.progress.behaviours[index].state = BehaviourState::Done;
            st.trained[index] = Some(t);
        }
        if self.cancel.load(Ordering::Acquire) {
            if st.running == 0 && !st.finished {
                self.finish_locked(shared, &mut st);
                drop(st);
                shared.retire(self);
            }
            return None;
        }
        st.record.updated_ms = now_ms();
        self.persist_locked(shared, &mut st);
        self.tx.send_replace(st.record.clone());
        if st.finished || st.trained.iter().any(Option::is_none) {
            return None;
        }
        st.finished = true;
        Some(st.trained.iter_mut().filter_map(Option::take).collect())
    }

    /// A worker left a behaviour because of a cancel (`error` None) or an error.
    fn unit_left(&self, shared: &Shared, index: usize, error: Option<ServerError>) {
        let mut st = lock(&self.state);
        st.running -= 1;
        if let Some(e) = error {
            let what = if self.is_shared() {
                "shared-buffer training".to_owned()
            } else {
                let name = &st.record.progress.behaviours[index].name;
                format!("behaviour {index} ({name})")
            };
            tracing::error!(error = %e, "{what} failed");
            if st.failure.is_none() {
                st.failure = Some((e.code(), format!("{what}: {e}")));
            }
            // Stop the other behaviours: the library cannot be completed.
            self.cancel.store(true, Ordering::Release);
        }
        if st.running == 0 && !st.finished {
            self.finish_locked(shared, &mut st);
            drop(st);
            shared.retire(self);
        }
    }

    /// A worker stopped for shutdown after checkpointing; the record stays unfinished.
    fn unit_paused(&self, shared: &Shared, index: usize) {
        let mut st = lock(&self.state);
        st.running -= 1;
        for i in self.unit_behaviours(index) {
            st.record.progress.behaviours[i].state = BehaviourState::Pending;
        }
        st.record.updated_ms = now_ms();
        self.persist_locked(shared, &mut st);
        self.tx.send_replace(st.record.clone());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::{DATABASE_FILE, LocalDirStorage};

    /// A spec that trains in well under a second per behaviour.
    fn tiny_spec(total_steps: u64, checkpoint_every: u64) -> LibrarySpec {
        let mut spec = LibrarySpec {
            name: "tiny".into(),
            checkpoint_every,
            dynamics_samples: 50,
            curve_every: 50,
            ..LibrarySpec::default()
        };
        spec.behaviours = spec.behaviours()[..2].to_vec();
        spec.td3.hidden_sizes = vec![16, 16];
        spec.td3.total_steps = total_steps;
        spec.td3.start_steps = 50;
        spec.td3.update_after = 50;
        spec.td3.update_every = 25;
        spec.td3.batch_size = 16;
        spec.td3.replay_size = 1000;
        spec
    }

    struct Fixture {
        dir: tempfile::TempDir,
        store: Arc<Store>,
        storage: Arc<LocalDirStorage>,
    }

    fn fixture() -> Fixture {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let store = Arc::new(
            Store::open(&dir.path().join(DATABASE_FILE)).unwrap_or_else(|e| panic!("{e}")),
        );
        let storage = Arc::new(LocalDirStorage::new(dir.path()).unwrap_or_else(|e| panic!("{e}")));
        Fixture {
            dir,
            store,
            storage,
        }
    }

    fn manager(f: &Fixture, cfg: &JobsConfig) -> JobManager {
        JobManager::start(
            cfg,
            Arc::clone(&f.store),
            Arc::clone(&f.storage) as Arc<dyn ArtefactStorage>,
            f.dir.path(),
            None,
        )
        .unwrap_or_else(|e| panic!("{e}"))
    }

    fn cfg(workers: usize) -> JobsConfig {
        JobsConfig {
            workers,
            chunk_steps: 25,
            progress_persist_secs: 0,
            ..JobsConfig::default()
        }
    }

    fn wait_done(m: &JobManager, id: &str) -> OperationRecord {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let r = m.get(id).unwrap_or_else(|e| panic!("{e}"));
            if r.state.is_done() {
                return r;
            }
            assert!(Instant::now() < deadline, "operation never finished: {r:?}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// An unfinished TrainLibrary operation as a dying server leaves it in the store.
    fn interrupted_operation(f: &Fixture, spec: &LibrarySpec) -> String {
        let spec_json = serde_json::to_string(spec).unwrap_or_else(|e| panic!("{e}"));
        let mut record = OperationRecord::new(
            new_operation_id(),
            OperationKind::TrainLibrary,
            spec_json,
            initial_progress(spec),
        );
        record.state = OpState::Running;
        f.store
            .put_operation(&record)
            .unwrap_or_else(|e| panic!("{e}"));
        record.id
    }

    #[test]
    fn an_operation_the_server_died_under_is_failed_at_max_crashes() {
        let f = fixture();
        // A clean stop leaves its marker: the next start does not count a crash.
        manager(&f, &cfg(1)).shutdown();
        let id = interrupted_operation(&f, &tiny_spec(150, 50));
        let crashy = JobsConfig {
            max_crashes: 1,
            ..cfg(1)
        };
        let m = manager(&f, &crashy);
        let r = wait_done(&m, &id);
        assert_eq!(
            r.state,
            OpState::Succeeded,
            "resumed after a clean stop: {r:?}"
        );
        assert_eq!((r.resume_count, r.crash_count), (1, 0));
        // No marker (this manager is never shut down): the start after it counts a crash and,
        // at jobs.max_crashes, fails the operation instead of resuming it.
        let id = interrupted_operation(&f, &tiny_spec(150, 50));
        let m2 = manager(&f, &crashy);
        let r = m2.get(&id).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(r.state, OpState::Failed, "{r:?}");
        assert_eq!(r.crash_count, 1);
        let (code, message) = r.error.unwrap_or_default();
        assert_eq!(code, tonic::Code::Internal as i32);
        assert!(
            message.contains("died 1 times") && message.contains("jobs.max_crashes"),
            "{message}"
        );
        m2.shutdown();
        m.shutdown();
    }

    /// A cancel stops a training between two TD3 updates. Here a round of updates (300 of
    /// minibatch 512 through 256-wide networks) takes seconds and nearly all the time is
    /// spent in rounds; a cancel used to wait for the round to end.
    #[test]
    fn a_cancel_stops_a_round_between_two_updates() {
        let f = fixture();
        let m = manager(&f, &cfg(1));
        let mut spec = tiny_spec(100_000, 50_000);
        spec.behaviours.truncate(1);
        spec.td3.hidden_sizes = vec![256, 256];
        spec.td3.batch_size = 512;
        spec.td3.start_steps = 300;
        spec.td3.update_after = 300;
        spec.td3.update_every = 300;
        let a = m
            .submit_training(spec, "{}".into())
            .unwrap_or_else(|e| panic!("{e}"));
        // Past the first round, then well into the second.
        let deadline = Instant::now() + Duration::from_secs(120);
        while m.get(&a.id).map(|r| r.progress.env_steps()).unwrap_or(0) <= 300 {
            assert!(Instant::now() < deadline, "the first round never ended");
            std::thread::sleep(Duration::from_millis(5));
        }
        std::thread::sleep(Duration::from_millis(300));
        let asked = Instant::now();
        m.cancel(&a.id).unwrap_or_else(|e| panic!("{e}"));
        let done = wait_done(&m, &a.id);
        let took = asked.elapsed();
        assert_eq!(done.state, OpState::Cancelled, "{done:?}");
        assert!(
            took < Duration::from_secs(1),
            "the cancel took {took:?} to take effect"
        );
        m.shutdown();
    }

    /// A cancel is in the store before its answer, and a server that restarts before the
    /// workers stopped ends the operation CANCELLED instead of resuming it (it used to resume).
    #[test]
    fn a_cancel_is_recorded_at_once_and_survives_a_restart() {
        let f = fixture();
        let m = manager(&f, &cfg(1));
        let a = m
            .submit_training(tiny_spec(100_000, 50_000), "{}".into())
            .unwrap_or_else(|e| panic!("{e}"));
        let deadline = Instant::now() + Duration::from_secs(30);
        while m.get(&a.id).map(|r| r.progress.env_steps()).unwrap_or(0) == 0 {
            assert!(Instant::now() < deadline, "never started");
            std::thread::sleep(Duration::from_millis(5));
        }
        m.cancel(&a.id).unwrap_or_else(|e| panic!("{e}"));
        let stored = f
            .store
            .get_operation(&a.id)
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(
            stored.is_some_and(|r| r.cancel_requested),
            "not recorded at once"
        );
        m.shutdown();

        // The record as a server killed between the cancel and the workers' stop leaves it.
        let id = interrupted_operation(&f, &tiny_spec(150, 50));
        let mut record = f
            .store
            .get_operation(&id)
            .unwrap_or_else(|e| panic!("{e}"))
            .unwrap_or_else(|| panic!("no record"));
        record.cancel_requested = true;
        f.store
            .put_operation(&record)
            .unwrap_or_else(|e| panic!("{e}"));
        let m = manager(&f, &cfg(1));
        let r = m.get(&id).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(r.state, OpState::Cancelled, "resumed after a cancel: {r:?}");
        assert_eq!(r.resume_count, 0);
        m.shutdown();
    }

    #[test]
    fn queued_running_succeeded_with_library_and_no_checkpoints_left() {
        let f = fixture();
        let m = manager(&f, &cfg(2));
        let spec = tiny_spec(150, 50);
        let r = m
            .submit_training(spec, "{}".into())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(r.state, OpState::Queued);
        assert_eq!(r.progress.total_steps(), 300);
        let rx = match m.watch(&r.id) {
            Ok(Watch::Live(rx)) => rx,
            other => panic!("{other:?}"),
        };
        // The live channel sees the states in order (polled: this is a plain thread).
        let mut seen = vec![OpState::Queued];
        let deadline = Instant::now() + Duration::from_secs(60);
        while !seen.last().is_some_and(|s| s.is_done()) && Instant::now() < deadline {
            let s = rx.borrow().state;
            if seen.last() != Some(&s) {
                seen.push(s);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        assert_eq!(seen.first(), Some(&OpState::Queued));
        assert_eq!(seen.last(), Some(&OpState::Succeeded), "{seen:?}");
        let done = wait_done(&m, &r.id);
        assert_eq!(done.state, OpState::Succeeded, "{done:?}");
        assert_eq!(done.progress.env_steps(), 300);
        let lib = done.result.clone().unwrap_or_default();
        assert_eq!(lib, library_id_for(&r.id));
        let art = f.store.get_artefact(&lib).unwrap_or_else(|e| panic!("{e}"));
        let art = art.unwrap_or_else(|| panic!("no artefact for {lib}"));
        assert!(
            art.digest.size > 0 && art.digest.files.len() == 3,
            "{art:?}"
        );
        if let Err(e) = BehaviourLibrary::load(&f.dir.path().join(&art.path)) {
            panic!("the saved library does not load: {e}");
        }
        // The job is retired (checkpoints deleted) right after its final snapshot.
        let ckpts = f.dir.path().join(JOBS_DIR).join(&r.id);
        let deadline = Instant::now() + Duration::from_secs(10);
        while ckpts.exists() {
            assert!(Instant::now() < deadline, "checkpoints never deleted");
            std::thread::sleep(Duration::from_millis(5));
        }
        // Finished operations come from the store.
        assert!(matches!(m.watch(&r.id), Ok(Watch::Finished(_))));
        assert!(matches!(
            m.cancel(&r.id),
            Err(ServerError::FailedPrecondition { .. })
        ));
        m.shutdown();
    }

    #[test]
    fn cancel_queued_and_running() {
        let f = fixture();
        let m = manager(&f, &cfg(1));
        // The first job occupies the only worker; the second stays queued.
        let a = m
            .submit_training(tiny_spec(100_000, 50_000), "{}".into())
            .unwrap_or_else(|e| panic!("{e}"));
        let b = m
            .submit_training(tiny_spec(100, 50), "{}".into())
            .unwrap_or_else(|e| panic!("{e}"));
        let deadline = Instant::now() + Duration::from_secs(30);
        while m.get(&a.id).map(|r| r.progress.env_steps()).unwrap_or(0) == 0 {
            assert!(Instant::now() < deadline, "job a never started");
            std::thread::sleep(Duration::from_millis(10));
        }
        let cb = m.cancel(&b.id).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(cb.state, OpState::Cancelled, "queued → cancelled at once");
        assert_eq!(
            cb.error.as_ref().map(|e| e.0),
            Some(tonic::Code::Cancelled as i32)
        );
        let started = Instant::now();
        let ca = m.cancel(&a.id).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(ca.state, OpState::Running, "running: stops after its chunk");
        let done = wait_done(&m, &a.id);
        assert_eq!(done.state, OpState::Cancelled);
        assert!(started.elapsed() < Duration::from_secs(10));
        assert!(done.result.is_none());
        let artefacts = f
            .store
            .list_artefacts(None)
            .unwrap_or_else(|e| panic!("listing artefacts: {e}"));
        assert!(artefacts.is_empty(), "artefacts left: {artefacts:?}");
        // Cancelling again is a no-op; unknown ids are NOT_FOUND.
        assert_eq!(
            m.cancel(&a.id).map(|r| r.state).ok(),
            Some(OpState::Cancelled)
        );
        assert!(matches!(
            m.get("op-nope"),
            Err(ServerError::OperationNotFound { .. })
        ));
        m.shutdown();
    }

    /// Submits `spec`, waits until it has trained `steps` environment steps, shuts the
    /// manager down and returns the operation id.
    fn train_then_shut_down(f: &Fixture, spec: &LibrarySpec, steps: u64) -> String {
        let m = manager(f, &cfg(2));
        let r = m
            .submit_training(
                spec.clone(),
                serde_json::to_string(spec).unwrap_or_default(),
            )
            .unwrap_or_else(|e| panic!("{e}"));
        let deadline = Instant::now() + Duration::from_secs(30);
        while m.get(&r.id).map(|r| r.progress.env_steps()).unwrap_or(0) < steps {
            assert!(Instant::now() < deadline, "never trained {steps} steps");
            std::thread::sleep(Duration::from_millis(5));
        }
        m.shutdown();
        r.id
    }

    #[test]
    fn shutdown_checkpoints_and_restart_resumes_exactly() {
        let f = fixture();
        let spec = tiny_spec(600, 100);
        let id = train_then_shut_down(&f, &spec, 100);
        let stored = f.store.get_operation(&id).unwrap_or_default();
        let stored = stored.unwrap_or_else(|| panic!("no record"));
        assert!(!stored.state.is_done(), "{stored:?}");
        let at_stop = stored.progress.env_steps();
        assert!(at_stop < 1200, "it was stopped before the end: {stored:?}");

        let m = manager(&f, &cfg(2));
        let done = wait_done(&m, &id);
        assert_eq!(done.state, OpState::Succeeded, "{done:?}");
        assert_eq!(done.resume_count, 1);
        assert!(
            done.notes.iter().any(|n| n.contains("resumed from step")),
            "{:?}",
            done.notes
        );
        assert_eq!(done.progress.env_steps(), 1200, "exact, not double-counted");
        let lib = f
            .store
            .get_artefact(done.result.as_deref().unwrap_or_default())
            .unwrap_or_default()
            .unwrap_or_else(|| panic!("no library"));
        let lib =
            BehaviourLibrary::load(&f.dir.path().join(&lib.path)).unwrap_or_else(|e| panic!("{e}"));
        for b in &lib.manifest().behaviours {
            assert_eq!(b.env_steps, 600);
        }
        m.shutdown();
    }

    #[test]
    fn a_shared_buffer_library_is_one_unit_and_resumes_bit_exactly() {
        let f = fixture();
        let spec = LibrarySpec {
            training: Training::Shared {
                updates_per_step: 2,
            },
            ..tiny_spec(300, 200)
        };
        let id = train_then_shut_down(&f, &spec, 200);
        let stored = f.store.get_operation(&id).unwrap_or_default();
        let stored = stored.unwrap_or_else(|| panic!("no record"));
        assert!(!stored.state.is_done(), "{stored:?}");
        // Both behaviours advance together: one unit trains them round by round.
        let steps: Vec<u64> = stored
            .progress
            .behaviours
            .iter()
            .map(|b| b.env_steps)
            .collect();
        assert_eq!(steps[0], steps[1], "{stored:?}");

        let m = manager(&f, &cfg(2));
        let done = wait_done(&m, &id);
        assert_eq!(done.state, OpState::Succeeded, "{done:?}");
        assert_eq!(done.progress.env_steps(), 600, "exact, not double-counted");
        let lib = f
            .store
            .get_artefact(done.result.as_deref().unwrap_or_default())
            .unwrap_or_default()
            .unwrap_or_else(|| panic!("no library"));
        let lib =
            BehaviourLibrary::load(&f.dir.path().join(&lib.path)).unwrap_or_else(|e| panic!("{e}"));
        // The stopped and resumed training equals one straight run.
        let mut straight = SharedTrainer::new(&spec).unwrap_or_else(|e| panic!("{e}"));
        straight
            .train_steps(u64::MAX)
            .unwrap_or_else(|e| panic!("{e}"));
        let straight = BehaviourLibrary::from_trained(
            &spec,
            straight.finish().unwrap_or_else(|e| panic!("{e}")),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        for b in 0..2 {
            assert_eq!(
                lib.actor(b).unwrap_or_default(),
                straight.actor(b).unwrap_or_default(),
                "behaviour {b}"
            );
        }
        m.shutdown();
    }
}
