//! Experiment batches: many (task, seed, overrides) runs of the paper's experiments against a
//! behaviour library and its dynamics models, on a pool of worker threads of their own (never
//! the RPC runtime), `batches.max_concurrent_runs` at once, or on a Slurm cluster as job arrays
//! (`slurm/`, `"backend": "slurm"`); [`BatchManager::export_kubernetes`] writes a batch as a
//! Kubernetes Indexed Job instead.
//!
//! - [`BatchSpec`] — what a client submits: explicit `runs`, and/or a `grid` of tasks ×
//!   overrides × seeds. [`BatchSpec::expand`] turns it into [`TaskSpec`]s, checking the size
//!   limit before expanding and every run with [`TaskSpec::validate`]; the error names the run
//!   index and the field.
//! - [`execute_run`] — one run, self-contained: a library directory (with `dynamics/`) and a
//!   spec in, a [`TaskResult`] out. The queue and `hrl-server run --spec FILE --index N` both
//!   call it (DESIGN §7: a batch can be fanned out as one run per pod).
//! - [`BatchManager`] — submit, get, list, cancel, retry, watch, results. Records live in SQLite
//!   ([`crate::store::batches`]); only the progress of running runs is in memory. A worker claims
//!   a run (QUEUED → RUNNING) in a guarded update, runs it, and records its result with its
//!   final state in one statement, so a finished run is never run or reported twice.
//!
//! Restart safety: at start-up, runs left RUNNING by a crash, a `kill -9` or a stop are queued
//! again (`batches.on_restart = "requeue"`, the default) and run from the start — runs are
//! seeded, so the result is the same — or marked FAILED (`"fail"`). On a graceful stop the
//! running runs are interrupted (their observer says stop) and put back in the queue.
//! Cancelling a batch cancels its queued runs at once and stops its running ones at their next
//! progress report; runs that finished keep their results.

use std::collections::HashMap;
use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hrl_agent::tasks::{ResultsTable, TaskName, TaskObserver, TaskProgress, TaskResult, TaskSpec};
use tokio::sync::watch;

use crate::bounds::Limits;
use crate::error::ServerError;
use crate::libraries::Libraries;
use crate::operation::now_ms;
use crate::store::Store;
use crate::store::batches::{Backend, BatchRecord, RunCounts, RunRecord, RunState};
use crate::videos::{VideoFilter, VideoSpec, VideoSubject, Videos};
use crate::workers::{WorkQueue, WorkerPool};

mod config;
mod kubernetes;
mod run;
mod shared;
pub(crate) mod slurm;
mod spec;
mod view;

pub use config::{BatchesConfig, OnRestart};
pub use kubernetes::{ExportLayout, INDEX_ENV, KubernetesConfig};
use shared::{LiveRun, RunKey, Shared, lock, record_success};
use slurm::SlurmBackend;
pub use slurm::SlurmConfig;

pub use run::{
    DYNAMICS_DIR, LogObserver, RunOutcome, execute_run, library_dir_in_data_dir, run_of_spec,
    run_once,
};
pub use spec::{BatchSpec, BatchVideo, GridSpec, Seeds};
pub use view::{
    BatchResults, BatchState, BatchView, MetricSummary, RunView, batch_state, summarise,
};

/// Prefix of batch ids.
pub const BATCH_ID_PREFIX: &str = "batch-";

/// What to export: a submitted batch, or a spec that was never submitted.
#[derive(Debug, Clone)]
pub enum ExportSource {
    /// A batch id.
    Batch(String),
    /// A batch spec, JSON.
    Spec(String),
}

/// A batch exported as a Kubernetes Job.
#[derive(Debug, Clone)]
pub struct KubernetesExport {
    /// The Job, JSON (which `kubectl apply -f` and every YAML tool read).
    pub manifest_json: String,
    /// How many runs (indices) it has.
    pub runs: u32,
    /// Where the spec, the library and the outcomes are.
    pub layout: ExportLayout,
}

fn not_found(id: &str) -> ServerError {
    ServerError::BatchNotFound { id: id.to_owned() }
}

/// Accepts `batch-...` or `batches/batch-...`.
pub fn parse_batch_name(name: &str) -> Result<&str, ServerError> {
    let id = name.strip_prefix("batches/").unwrap_or(name);
    if id.is_empty() {
        return Err(ServerError::invalid(
            "id",
            "is empty; pass the batch's id (batch-...) from SubmitBatch or ListBatches",
        ));
    }
    Ok(id)
}

/// Reports a run's progress to the manager and tells the run to stop on a cancel or shutdown.
struct RunObserver<'a> {
    shared: &'a Shared,
    key: RunKey,
    cancel: Arc<AtomicBool>,
    last_notify: Option<Instant>,
    /// Set once the observer has told the run to stop.
    stopped: bool,
}

impl TaskObserver for RunObserver<'_> {
    fn progress(&mut self, p: &TaskProgress) -> bool {
        if let Some(l) = lock(&self.shared.live).get_mut(&self.key) {
            l.progress = Some(p.clone());
        }
        let every = Duration::from_millis(self.shared.cfg.progress_interval_ms);
        if self.last_notify.is_none_or(|t| t.elapsed() >= every) {
            self.last_notify = Some(Instant::now());
            self.shared.notify(&self.key.0);
        }
        let go_on = !self.cancel.load(Ordering::Acquire) && !self.shared.queue.is_stopping();
        self.stopped |= !go_on;
        go_on
    }
}

/// Runs `write` (a store update a run's bookkeeping needs) until it succeeds; a failure (a full
/// disk, most likely) is logged and tried again, waiting from 1 s doubling to 30 s, so that a
/// batch never hangs on a write that failed once. Gives up, with the last error, only when the
/// server stops: the run is then still QUEUED or RUNNING in the store and recovered at start.
fn retry_write<T>(
    shared: &Shared,
    what: &str,
    mut write: impl FnMut() -> Result<T, ServerError>,
) -> Result<T, ServerError> {
    let mut wait = Duration::from_secs(1);
    loop {
        match write() {
            Ok(v) => return Ok(v),
            Err(e) if shared.queue.is_stopping() => return Err(e),
            Err(e) => {
                tracing::error!(error = %e, retry_in_s = wait.as_secs(), "cannot {what}; trying again");
                let deadline = Instant::now() + wait;
                while Instant::now() < deadline && !shared.queue.is_stopping() {
                    std::thread::sleep(Duration::from_millis(50));
                }
                wait = (wait * 2).min(Duration::from_secs(30));
            }
        }
    }
}

fn run_one(shared: &Shared, key: RunKey) {
    let span = tracing::info_span!("batch_run", batch = %key.0, run = key.1);
    let _entered = span.enter();
    if let Err(e) = run_queued(shared, &key) {
        tracing::error!(error = %e, "batch run bookkeeping failed");
    }
    shared.notify(&key.0);
}

/// Claims, runs and records one queued run (a run no longer QUEUED is skipped).
fn run_queued(shared: &Shared, key: &RunKey) -> Result<(), ServerError> {
    let (batch, index) = (key.0.as_str(), key.1);
    let Some(run) = retry_write(shared, "claim the run", || {
        shared.store.claim_run(batch, index, now_ms())
    })?
    else {
        return Ok(());
    };
    let cancel = Arc::new(AtomicBool::new(false));
    lock(&shared.live).insert(
        key.clone(),
        LiveRun {
            progress: None,
            cancel: Arc::clone(&cancel),
        },
    );
    // A cancel that committed before the run was registered above set no flag: look again.
    // (A store that cannot be read here leaves the flag to a later cancel, which sets it.)
    if shared
        .store
        .get_batch(batch)
        .ok()
        .flatten()
        .is_some_and(|b| b.cancel_requested)
    {
        cancel.store(true, Ordering::Release);
    }
    shared.notify(batch);
    tracing::info!(task = %run.task, seed = run.seed, attempt = run.attempts, library = %run.library_id, "run started");
    let started = Instant::now();
    let mut observer = RunObserver {
        shared,
        key: key.clone(),
        cancel: Arc::clone(&cancel),
        last_notify: None,
        stopped: false,
    };
    let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| {
        let spec: TaskSpec = serde_json::from_str(&run.spec_json)
            .map_err(|e| ServerError::Store(format!("run {index}'s stored spec: {e}")))?;
        let video = run_video(shared, batch, index)?;
        let dir = shared.libraries.verified_dir(&run.library_id)?;
        let max_frames = shared.videos.max_frames();
        let options = video.as_ref().map(|v| v.options(max_frames));
        let (result, recording) = execute_run(&spec, &dir, &mut observer, options)?;
        Ok((result, video.zip(recording)))
    }))
    .unwrap_or_else(|panic| Err(ServerError::panicked("running a task", "the run", &*panic)));
    let stopped = observer.stopped;
    lock(&shared.live).remove(key);
    let wall = started.elapsed().as_secs_f64();
    let now = now_ms();
    match outcome {
        Ok((result, video)) => {
            if let Some(video) = video {
                let subject = VideoSubject {
                    source: "run".to_owned(),
                    batch_id: Some(batch.to_owned()),
                    run_index: Some(index),
                    ..VideoSubject::default()
                };
                // The result is kept whatever happens to the video.
                if let Err(e) = shared.videos.save(subject, None, video, result.env_steps) {
                    tracing::warn!(error = %e, "the run's video could not be saved");
                }
            }
            retry_write(shared, "record the run's end", || {
                record_success(&shared.store, batch, index, &result, now)
            })?;
            crate::tensorboard::write_batch_run(&shared.data_dir, batch, index, &result);
            tracing::info!(
                env_steps = result.env_steps,
                wall_secs = result.wall_secs,
                "run succeeded"
            );
        }
        // The observer asked the run to stop: whatever error it returned is that stop.
        Err(_) if stopped && cancel.load(Ordering::Acquire) => {
            retry_write(shared, "record the run's end", || {
                shared.store.finish_run(
                    batch,
                    index,
                    RunState::Cancelled,
                    Some("cancelled while running"),
                    None,
                    0,
                    wall,
                    now,
                )
            })?;
            tracing::info!("run cancelled");
        }
        Err(_) if stopped => {
            retry_write(shared, "requeue the run", || {
                shared.store.requeue_run(
                    batch,
                    index,
                    &format!(
                        "run {index} was interrupted by a server stop; requeued to run again \
                         from the start"
                    ),
                    now,
                )
            })?;
            tracing::info!("run interrupted by the server stopping; requeued");
        }
        Err(e) => {
            let message = e.to_string();
            retry_write(shared, "record the run's end", || {
                shared.store.finish_run(
                    batch,
                    index,
                    RunState::Failed,
                    Some(&message),
                    None,
                    0,
                    wall,
                    now,
                )
            })?;
            tracing::warn!(error = %message, "run failed");
        }
    }
    Ok(())
}

/// The video run `index` of `batch` asks for (its batch spec's `"video"`), if any.
fn run_video(shared: &Shared, batch: &str, index: u32) -> Result<Option<VideoSpec>, ServerError> {
    let Some(record) = shared.store.get_batch(batch)? else {
        return Ok(None);
    };
    // Most batches film nothing: skip parsing their (possibly large) spec once per run.
    if !record.spec_json.contains("\"video\"") {
        return Ok(None);
    }
    match BatchSpec::parse(&record.spec_json)?.video {
        Some(v) => v.for_run(index, &shared.limits),
        None => Ok(None),
    }
}

/// Batches: records in SQLite, queued runs on worker threads or on a Slurm cluster.
pub struct BatchManager {
    shared: Arc<Shared>,
    /// The Slurm backend, when `batches.slurm.shared_dir` is set.
    slurm: Option<Arc<SlurmBackend>>,
    workers: WorkerPool,
    /// The Slurm coordinator's thread.
    slurm_thread: Mutex<Option<std::thread::JoinHandle<()>>>,
}

impl std::fmt::Debug for BatchManager {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BatchManager")
            .field("cfg", &self.shared.cfg)
            .finish_non_exhaustive()
    }
}

impl BatchManager {
    /// Hands QUEUED runs to their backend: the worker threads' queue, or a wake-up of the
    /// Slurm coordinator, which submits them.
    fn enqueue(&self, backend: Backend, batch: &str, indices: impl Iterator<Item = u32>) {
        match (backend, &self.slurm) {
            (Backend::Slurm, Some(slurm)) => slurm.wake(),
            // A Slurm batch on a server without the Slurm backend waits for one.
            (Backend::Slurm, None) => {}
            (Backend::Local, _) => self
                .shared
                .queue
                .extend(indices.map(|i| (batch.to_owned(), i))),
        }
    }

    /// Recovers runs a crash or stop left RUNNING (per `cfg.on_restart`), queues every QUEUED
    /// run and starts `cfg.max_concurrent_runs` workers. Blocking (SQLite).
    pub fn start(
        cfg: &BatchesConfig,
        limits: &Limits,
        store: Arc<Store>,
        libraries: Arc<Libraries>,
        videos: Arc<Videos>,
        data_dir: &std::path::Path,
    ) -> Result<Self, ServerError> {
        cfg.validate()?;
        let recovery = store.recover_batch_runs(
            cfg.on_restart == OnRestart::Requeue,
            cfg.max_crashes,
            now_ms(),
        )?;
        for (batch, run) in &recovery.requeued {
            tracing::info!(batch = %batch, run, "requeued a run interrupted by a restart");
        }
        for (batch, run) in &recovery.failed {
            tracing::warn!(batch = %batch, run, "a run interrupted by a restart is marked FAILED (batches.on_restart = fail, or batches.max_crashes reached)");
        }
        let queued = store.queued_runs()?;
        let slurm = SlurmBackend::new(&cfg.slurm, cfg.max_concurrent_runs, cfg.max_runs_per_batch)?
            .map(Arc::new);
        let shared = Arc::new(Shared {
            store,
            libraries,
            videos,
            data_dir: data_dir.to_path_buf(),
            cfg: cfg.clone(),
            limits: limits.clone(),
            queue: WorkQueue::new(queued),
            live: Mutex::new(HashMap::new()),
            watchers: Mutex::new(HashMap::new()),
        });
        tracing::info!(queued = shared.queue.len(), "batch runs queued");
        let workers = WorkerPool::start(
            "batch",
            cfg.max_concurrent_runs,
            &shared,
            |s| &s.queue,
            run_one,
        )?;
        let slurm_thread = match &slurm {
            None => None,
            Some(backend) => {
                let s = Arc::clone(&shared);
                let backend = Arc::clone(backend);
                let spawned = std::thread::Builder::new()
                    .name("hrl-slurm".into())
                    .spawn(move || backend.coordinate(&s))
                    .map_err(|e| ServerError::io("starting the slurm coordinator thread", e))?;
                Some(spawned)
            }
        };
        Ok(Self {
            shared,
            slurm,
            workers,
            slurm_thread: Mutex::new(slurm_thread),
        })
    }

    /// Validates, records and queues a batch; returns it QUEUED. `may_use` refuses a library
    /// the submitter may not use, before anything is recorded. Blocking (SQLite).
    pub fn submit(
        &self,
        spec_json: String,
        may_use: &dyn Fn(&str) -> Result<(), ServerError>,
    ) -> Result<BatchView, ServerError> {
        let s = &self.shared;
        if s.queue.is_stopping() {
            return Err(ServerError::ShuttingDown);
        }
        s.limits.check_spec_size("spec_json", &spec_json)?;
        BatchSpec::check_explicit_runs(&spec_json, s.cfg.max_runs_per_batch)?;
        let spec = BatchSpec::parse(&spec_json)?;
        spec.check_from_client()?;
        let spec_json = s.limits.canonical_spec("spec_json", &spec_json)?;
        let backend = spec.backend.unwrap_or(s.cfg.backend);
        if backend == Backend::Slurm && self.slurm.is_none() {
            return Err(ServerError::precondition(
                "this batch asks for the slurm backend, but the server has no \
                 batches.slurm.shared_dir (the directory every node shares): set it in the \
                 server's config, or submit with \"backend\": \"local\"",
            ));
        }
        if spec.video.is_some() && backend != Backend::Local {
            return Err(ServerError::invalid(
                "spec_json.video",
                format!(
                    "videos are recorded by the server's own workers, and this batch runs on                      the {} backend; submit it with \"backend\": \"local\" or without                      \"video\"",
                    backend.as_str()
                ),
            ));
        }
        let runs = spec.expand(s.cfg.max_runs_per_batch, &s.limits)?;
        s.store.check_room_for_new_work("a batch")?;
        let unfinished = s.store.unfinished_run_count()?;
        if unfinished + runs.len() as u64 > s.cfg.max_unfinished_runs as u64 {
            return Err(ServerError::LimitExceeded {
                message: format!(
                    "{unfinished} runs are queued or running and this batch adds {}, above the \
                     limit of {} (batches.max_unfinished_runs); wait for some to finish or \
                     cancel a batch",
                    runs.len(),
                    s.cfg.max_unfinished_runs
                ),
            });
        }
        let mut by_task: HashMap<TaskName, String> = HashMap::new();
        let id = format!(
            "{BATCH_ID_PREFIX}{}",
            &uuid::Uuid::new_v4().simple().to_string()[..12]
        );
        let mut records = Vec::with_capacity(runs.len());
        for (i, run) in runs.iter().enumerate() {
            let library_id = match by_task.get(&run.task) {
                Some(l) => l.clone(),
                None => {
                    let l = run::resolve_library(&s.libraries, spec.library.as_deref(), run.task)?;
                    may_use(&l)?;
                    by_task.insert(run.task, l.clone());
                    l
                }
            };
            records.push(RunRecord {
                batch_id: id.clone(),
                index: u32::try_from(i).unwrap_or(u32::MAX),
                task: run.task.as_str().to_owned(),
                seed: run.seed,
                spec_json: serde_json::to_string(run)
                    .map_err(|e| ServerError::Store(format!("serialising run {i}: {e}")))?,
                library_id,
                state: RunState::Queued,
                attempts: 0,
                error: None,
                result_json: None,
                env_steps: 0,
                wall_secs: 0.0,
                started_ms: None,
                finished_ms: None,
                backend_job: None,
                backend_task: None,
            });
        }
        let now = now_ms();
        let record = BatchRecord {
            id: id.clone(),
            name: spec.name.clone(),
            backend,
            spec_json,
            cancel_requested: false,
            created_ms: now,
            updated_ms: now,
            notes: Vec::new(),
        };
        s.store.insert_batch(&record, &records)?;
        tracing::info!(batch = %id, name = %spec.name, runs = records.len(), backend = backend.as_str(), "batch queued");
        // The snapshot first: the caller gets the batch as submitted (QUEUED), not whatever a
        // worker made of it a moment later.
        let view = s.view(record);
        self.enqueue(backend, &id, records.iter().map(|r| r.index));
        view
    }

    /// The TensorBoard event files of batch `id` (one run per finished batch run), as
    /// [`crate::tensorboard::operation_files`] gives them. Blocking.
    pub fn tensorboard_files(&self, id: &str) -> Result<Vec<(String, Vec<u8>)>, ServerError> {
        self.shared
            .store
            .get_batch(id)?
            .ok_or_else(|| not_found(id))?;
        crate::tensorboard::operation_files(&self.shared.data_dir, id)
    }

    /// One batch with its runs and their live progress. Blocking (SQLite).
    pub fn get(&self, id: &str) -> Result<BatchView, ServerError> {
        let record = self
            .shared
            .store
            .get_batch(id)?
            .ok_or_else(|| not_found(id))?;
        self.shared.view(record)
    }

    /// Every batch, oldest first, with counts (no runs). Blocking (SQLite: two queries).
    pub fn list(&self) -> Result<Vec<BatchView>, ServerError> {
        let s = &self.shared;
        let mut counts = s.store.run_counts_by_batch()?;
        let live = lock(&s.live);
        let mut progress: HashMap<&str, f64> = HashMap::new();
        for ((batch, _), l) in live.iter() {
            *progress.entry(batch.as_str()).or_default() += l
                .progress
                .as_ref()
                .map_or(0.0, |p| p.fraction.clamp(0.0, 1.0));
        }
        let views = s
            .store
            .list_batches()?
            .into_iter()
            .map(|record| {
                let counts = counts.remove(&record.id).unwrap_or_default();
                let total: u64 = counts.values().sum();
                let done: u64 = counts
                    .iter()
                    .filter(|(st, _)| st.is_done())
                    .map(|(_, n)| n)
                    .sum();
                let running = progress.get(record.id.as_str()).copied().unwrap_or(0.0);
                let fraction = if total == 0 {
                    0.0
                } else {
                    (done as f64 + running) / total as f64
                };
                BatchView {
                    record,
                    counts,
                    runs: Vec::new(),
                    fraction,
                }
            })
            .collect();
        Ok(views)
    }

    /// Deletes a finished batch with its runs and results; an unfinished one is
    /// FAILED_PRECONDITION. Blocking (SQLite).
    pub fn delete(&self, id: &str) -> Result<(), ServerError> {
        let s = &self.shared;
        let live = lock(&s.live).keys().any(|(batch, _)| batch == id);
        let deleted = if live {
            Some(false)
        } else {
            s.store.delete_finished_batch(id)?
        };
        match deleted {
            None => Err(not_found(id)),
            Some(false) => Err(ServerError::precondition(format!(
                "batch '{id}' has runs queued or running; cancel it first (hrl batch cancel {id})"
            ))),
            Some(true) => {
                lock(&s.watchers).remove(id);
                let videos = VideoFilter {
                    batch: Some(id),
                    ..VideoFilter::default()
                };
                if let Err(e) = s.videos.delete_all(videos) {
                    tracing::warn!(batch = %id, error = %e, "cannot delete the batch's videos");
                }
                let events = crate::tensorboard::operation_dir(&s.data_dir, id);
                if let Err(e) = std::fs::remove_dir_all(&events)
                    && e.kind() != std::io::ErrorKind::NotFound
                {
                    tracing::warn!(batch = %id, error = %e, "cannot delete the batch's TensorBoard events");
                }
                if let Some(slurm) = &self.slurm {
                    slurm.remove_batch_dir(id);
                }
                tracing::info!(batch = %id, "batch deleted");
                Ok(())
            }
        }
    }

    /// Cancels a batch: queued runs at once, running ones at their next progress report.
    /// A done batch is returned as it is. Blocking (SQLite).
    pub fn cancel(&self, id: &str) -> Result<BatchView, ServerError> {
        let s = &self.shared;
        // The Slurm jobs of the runs not done yet, read before the cancel marks them.
        let jobs: Vec<String> = match &self.slurm {
            Some(_) => s
                .store
                .batch_runs(id, false)?
                .into_iter()
                .filter(|r| !r.state.is_done())
                .filter_map(|r| r.backend_job)
                .collect::<std::collections::BTreeSet<_>>()
                .into_iter()
                .collect(),
            None => Vec::new(),
        };
        let cancelled = s
            .store
            .cancel_batch(id, now_ms())?
            .ok_or_else(|| not_found(id))?;
        if let Some(slurm) = &self.slurm
            && !jobs.is_empty()
        {
            // A failure here is retried by the coordinator, which cancels the jobs of a
            // cancelled batch that are still queued or running.
            if let Err(e) = slurm.cancel(&jobs) {
                tracing::warn!(batch = %id, error = %e, "scancel failed; the coordinator tries again");
            }
            slurm.wake();
        }
        let mut running = 0;
        for ((batch, _), l) in lock(&s.live).iter() {
            if batch == id {
                l.cancel.store(true, Ordering::Release);
                running += 1;
            }
        }
        tracing::info!(batch = %id, queued_cancelled = cancelled, running, "batch cancel requested");
        s.notify(id);
        self.get(id)
    }

    /// Queues the batch's FAILED runs again, on the batch's backend (`hrl batch retry`); the
    /// other runs keep their states and results. Blocking (SQLite).
    pub fn retry(&self, id: &str) -> Result<BatchView, ServerError> {
        let s = &self.shared;
        if s.queue.is_stopping() {
            return Err(ServerError::ShuttingDown);
        }
        let record = s.store.get_batch(id)?.ok_or_else(|| not_found(id))?;
        let indices = s
            .store
            .retry_failed_runs(id, now_ms())?
            .ok_or_else(|| not_found(id))?;
        tracing::info!(batch = %id, runs = indices.len(), "failed runs queued again");
        self.enqueue(record.backend, id, indices.into_iter());
        s.notify(id);
        self.get(id)
    }

    /// Exports a batch or a spec as one Kubernetes Indexed Job: uploads the spec and its
    /// library to `batches.kubernetes.store` and returns the Job. Blocking (SQLite, hashing,
    /// uploads).
    pub fn export_kubernetes(
        &self,
        source: ExportSource,
        image: Option<String>,
    ) -> Result<KubernetesExport, ServerError> {
        let s = &self.shared;
        let k = &s.cfg.kubernetes;
        let store = k.store.as_deref().ok_or_else(|| {
            ServerError::precondition(
                "batches.kubernetes.store is not set: name the s3://bucket/prefix the pods read \
                 the spec and the library from and write their outcomes to",
            )
        })?;
        let store = crate::store::s3::S3Url::parse(store).ok_or_else(|| {
            ServerError::Config(format!(
                "batches.kubernetes.store must be an s3:// URL, not {store:?}"
            ))
        })??;
        let (name, spec_json, libraries, runs) = match source {
            ExportSource::Batch(id) => {
                let record = s.store.get_batch(&id)?.ok_or_else(|| not_found(&id))?;
                let runs = s.store.batch_runs(&id, false)?;
                let libraries: std::collections::BTreeSet<String> =
                    runs.iter().map(|r| r.library_id.clone()).collect();
                (id, record.spec_json, libraries, runs.len())
            }
            ExportSource::Spec(text) => {
                s.limits.check_spec_size("spec_json", &text)?;
                let spec = BatchSpec::parse(&text)?;
                spec.check_from_client()?;
                let text = s.limits.canonical_spec("spec_json", &text)?;
                let runs = spec.expand(s.cfg.max_runs_per_batch, &s.limits)?;
                let mut libraries = std::collections::BTreeSet::new();
                for run in &runs {
                    libraries.insert(run::resolve_library(
                        &s.libraries,
                        spec.library.as_deref(),
                        run.task,
                    )?);
                }
                let digest = crate::store::artefacts::sha256_hex(text.as_bytes());
                (
                    format!("spec-{}", &digest[..12]),
                    text,
                    libraries,
                    runs.len(),
                )
            }
        };
        let library = match libraries.len() {
            1 => libraries.into_iter().next().unwrap_or_default(),
            n => {
                return Err(ServerError::precondition(format!(
                    "the runs use {n} libraries; one Job runs one library: export one spec per \
                     library (or gear), or name one in the spec's \"library\""
                )));
            }
        };
        let record =
            s.store
                .get_artefact(&library)?
                .ok_or_else(|| ServerError::LibraryNotFound {
                    id: library.clone(),
                })?;
        let layout = ExportLayout::new(&store, &name, &record.digest.sha256);
        let dir = s.libraries.verified_dir(&library)?;
        let bucket = crate::store::s3::S3Bucket::from_env(&store.bucket)?;
        bucket.upload_dir(&layout.library.key, &dir)?;
        let spec_json = spec::with_server_limits(&spec_json, &s.limits, s.cfg.max_runs_per_batch)?;
        bucket.put(&layout.spec.key, spec_json.into_bytes())?;
        let mut cfg = k.clone();
        if let Some(image) = image.filter(|i| !i.is_empty()) {
            cfg.image = image;
        }
        let runs = u32::try_from(runs).unwrap_or(u32::MAX);
        let parallelism = k
            .parallelism
            .unwrap_or(u32::try_from(s.cfg.max_concurrent_runs).unwrap_or(u32::MAX));
        let job =
            kubernetes::indexed_job(&cfg, &layout, runs, parallelism, s.cfg.max_runs_per_batch)?;
        let manifest_json = serde_json::to_string_pretty(&job)
            .map_err(|e| ServerError::Store(format!("serialising the Job: {e}")))?;
        tracing::info!(name = %name, runs, library = %library, store = %store, "exported as a Kubernetes Indexed Job");
        Ok(KubernetesExport {
            manifest_json,
            runs,
            layout,
        })
    }

    /// A change counter for `id`: it moves whenever a run of the batch changes state or
    /// reports progress (coalesced per `batches.progress_interval_ms`). Blocking (SQLite).
    pub fn watch(&self, id: &str) -> Result<watch::Receiver<u64>, ServerError> {
        let s = &self.shared;
        if s.store.get_batch(id)?.is_none() {
            return Err(not_found(id));
        }
        let mut w = lock(&s.watchers);
        Ok(w.entry(id.to_owned())
            .or_insert_with(|| watch::channel(0).0)
            .subscribe())
    }

    /// Results of a batch's SUCCEEDED runs with summaries and the paper table. Blocking.
    pub fn results(&self, id: &str) -> Result<BatchResults, ServerError> {
        let s = &self.shared;
        let record = s.store.get_batch(id)?.ok_or_else(|| not_found(id))?;
        let mut batch = s.view(record)?;
        batch.runs.clear();
        let mut runs = Vec::new();
        for r in s.store.batch_runs(id, true)? {
            if r.state != RunState::Succeeded {
                continue;
            }
            let Some(text) = r.result_json.as_deref() else {
                continue;
            };
            let result: TaskResult = serde_json::from_str(text).map_err(|e| {
                ServerError::Store(format!("batch {id} run {}: stored result: {e}", r.index))
            })?;
            runs.push((r, result));
        }
        let results: Vec<TaskResult> = runs.iter().map(|(_, t)| t.clone()).collect();
        let table = ResultsTable::from_results(&results);
        Ok(BatchResults {
            batch,
            summary: summarise(&results),
            table_text: table.to_text(),
            table_csv: table.to_csv(),
            runs_csv: hrl_agent::tasks::results_csv(&results),
            runs,
        })
    }

    /// Tells the workers to stop (running runs at their next progress report, requeued)
    /// without waiting for them; [`BatchManager::shutdown`] then joins them. New submissions
    /// are refused from here on.
    pub fn begin_shutdown(&self) {
        self.shared.queue.stop();
        if let Some(slurm) = &self.slurm {
            slurm.wake();
        }
    }

    /// Stops the workers: running runs are interrupted and requeued (they run again from the
    /// start on the next start-up). Blocking: joins the threads.
    pub fn shutdown(&self) {
        self.begin_shutdown();
        self.workers.join();
        if let Some(t) = lock(&self.slurm_thread).take()
            && t.join().is_err()
        {
            tracing::error!("the slurm coordinator thread panicked");
        }
    }

    /// Runs per state over all batches (the metrics endpoint's count query). Blocking.
    pub fn run_state_counts(&self) -> Result<RunCounts, ServerError> {
        self.shared.store.run_state_counts()
    }
}
