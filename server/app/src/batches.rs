//! Experiment batches: many (task, seed, overrides) runs of the paper's experiments against a
//! behaviour library and its dynamics models, on a pool of worker threads of their own (never
//! the RPC runtime), `batches.max_concurrent_runs` at once.
//!
//! - [`BatchSpec`] — what a client submits: explicit `runs`, and/or a `grid` of tasks ×
//!   overrides × seeds. [`BatchSpec::expand`] turns it into [`TaskSpec`]s, checking the size
//!   limit before expanding and every run with [`TaskSpec::validate`]; the error names the run
//!   index and the field.
//! - [`execute_run`] — one run, self-contained: a library directory (with `dynamics/`) and a
//!   spec in, a [`TaskResult`] out. The queue and `hrl-server run --spec FILE --index N` both
//!   call it (DESIGN §7: a batch can be fanned out as one run per pod).
//! - [`BatchManager`] — submit, get, list, cancel, watch, results. Records live in SQLite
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

use std::collections::{BTreeMap, HashMap};
use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use hrl_agent::tasks::{ResultsTable, TaskName, TaskObserver, TaskProgress, TaskResult, TaskSpec};
use hrl_agent::{BehaviourLibrary, DynamicsSet};
use serde::{Deserialize, Serialize};
use tokio::sync::watch;

use crate::config::Limits;
use crate::error::ServerError;
use crate::libraries::{Libraries, meta};
use crate::operation::now_ms;
use crate::store::batches::{BatchRecord, RunCounts, RunRecord, RunState};
use crate::store::{ArtefactState, Store};
use crate::workers::{WorkQueue, WorkerPool};

/// Prefix of batch ids.
pub const BATCH_ID_PREFIX: &str = "batch-";

/// Name of the directory, inside a library's directory, that holds its dynamics models
/// (`DynamicsSet::save` / `load`).
pub const DYNAMICS_DIR: &str = "dynamics";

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
        Ok(())
    }
}

/// Seeds of a grid: a count N (seeds 0..N) or an explicit list.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Seeds {
    /// Seeds 0, 1, ..., N-1.
    Count(u64),
    /// These seeds, in order.
    List(Vec<u64>),
}

impl Default for Seeds {
    fn default() -> Self {
        Self::Count(1)
    }
}

impl Seeds {
    fn len(&self) -> u64 {
        match self {
            Self::Count(n) => *n,
            Self::List(l) => l.len() as u64,
        }
    }

    fn iter(&self) -> Box<dyn Iterator<Item = u64> + '_> {
        match self {
            Self::Count(n) => Box::new(0..*n),
            Self::List(l) => Box::new(l.iter().copied()),
        }
    }
}

/// A grid of runs: every task × overrides × seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    /// Task names (`free_space`, `waypoints`, `cross_fixed`, `cross_random`, `skull_random`,
    /// `complex`, `maze`).
    pub tasks: Vec<TaskName>,
    /// A count N (seeds 0..N) or a list of seeds (default: 1, i.e. seed 0).
    #[serde(default)]
    pub seeds: Seeds,
    /// Override sets, each merged over the task's default config; every set makes its own
    /// runs. Empty (the default) means one run set with no overrides.
    #[serde(default)]
    pub overrides: Vec<serde_json::Map<String, serde_json::Value>>,
}

/// A batch as submitted (SubmitBatch's `spec_json`, `hrl batch submit FILE`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct BatchSpec {
    /// A name for people (listed with the batch).
    #[serde(default)]
    pub name: String,
    /// The library every run uses: an id (`lib-...`) or a library name (the newest usable one
    /// of that name). Absent: each run uses the newest usable library with its task's gear.
    #[serde(default)]
    pub library: Option<String>,
    /// Explicit runs (first in the batch's run order).
    #[serde(default)]
    pub runs: Vec<TaskSpec>,
    /// A grid expanded after `runs`: task-major, then override set, then seed.
    #[serde(default)]
    pub grid: Option<GridSpec>,
}

/// Where an expanded run came from, for error messages.
fn origin(spec: &BatchSpec, index: usize) -> String {
    if index < spec.runs.len() {
        return format!("spec_json.runs[{index}]");
    }
    let Some(grid) = &spec.grid else {
        return format!("run {index}");
    };
    let k = (index - spec.runs.len()) as u64;
    let seeds = grid.seeds.len().max(1);
    let sets = grid.overrides.len().max(1) as u64;
    let task = k / (seeds * sets);
    let set = k / seeds % sets;
    let mut at = format!("spec_json.grid (run {index}: tasks[{task}]");
    if !grid.overrides.is_empty() {
        at.push_str(&format!(", overrides[{set}]"));
    }
    at.push_str(&format!(", seeds[{}])", k % seeds));
    at
}

impl BatchSpec {
    /// Parses a spec; a bad one is INVALID_ARGUMENT naming the field's path
    /// (`spec_json.runs[2].task: unknown variant ...`).
    pub fn parse(json: &str) -> Result<Self, ServerError> {
        if json.trim().is_empty() {
            return Err(ServerError::invalid(
                "spec_json",
                "is empty; send a batch spec such as {\"grid\": {\"tasks\": [\"free_space\"], \
                 \"seeds\": 3}}",
            ));
        }
        let de = &mut serde_json::Deserializer::from_str(json);
        serde_path_to_error::deserialize::<_, Self>(de).map_err(|e| {
            let path = e.path().to_string();
            let field = if path == "." || path.is_empty() {
                "spec_json".to_owned()
            } else {
                format!("spec_json.{path}")
            };
            let mut reason = e.into_inner().to_string();
            if field.ends_with(".seeds") {
                reason = format!(
                    "{reason}; seeds is a count N (seeds 0..N) or a list of seeds, e.g. 5 or \
                     [0, 7, 42]"
                );
            }
            ServerError::invalid(field, reason)
        })
    }

    /// The number of runs the spec expands to (computed, not expanded).
    pub fn run_count(&self) -> u64 {
        let grid = self.grid.as_ref().map_or(0, |g| {
            (g.tasks.len() as u64)
                .saturating_mul(g.overrides.len().max(1) as u64)
                .saturating_mul(g.seeds.len())
        });
        (self.runs.len() as u64).saturating_add(grid)
    }

    /// Every run in order: `runs`, then the grid (task-major, then override set, then seed).
    /// More than `max_runs` is LIMIT_EXCEEDED (checked before expanding); no runs, or a run
    /// that does not validate, is INVALID_ARGUMENT naming the run and the field.
    /// Each run's sizes and the batch's names are checked against `limits`.
    pub fn expand(&self, max_runs: usize, limits: &Limits) -> Result<Vec<TaskSpec>, ServerError> {
        limits.check_name("spec_json.name", &self.name)?;
        if let Some(library) = &self.library {
            limits.check_name("spec_json.library", library)?;
        }
        let n = self.run_count();
        if n > max_runs as u64 {
            return Err(ServerError::LimitExceeded {
                message: format!(
                    "the batch expands to {n} runs, above the limit of {max_runs} \
                     (batches.max_runs_per_batch); split it into smaller batches"
                ),
            });
        }
        if n == 0 {
            return Err(ServerError::invalid(
                "spec_json",
                "the batch has no runs: give \"runs\" (a list of {\"task\", \"seed\", \
                 \"overrides\"}) or a \"grid\" with at least one task and one seed",
            ));
        }
        let mut out = self.runs.clone();
        if let Some(grid) = &self.grid {
            let none = [serde_json::Map::new()];
            let sets: &[serde_json::Map<String, serde_json::Value>] = if grid.overrides.is_empty() {
                &none
            } else {
                &grid.overrides
            };
            for task in &grid.tasks {
                for set in sets {
                    for seed in grid.seeds.iter() {
                        out.push(TaskSpec {
                            task: *task,
                            seed,
                            overrides: set.clone(),
                        });
                    }
                }
            }
        }
        for (i, run) in out.iter().enumerate() {
            run.validate()
                .map_err(|e| ServerError::invalid(origin(self, i), e.to_string()))?;
            limits.check_task(&origin(self, i), run)?;
        }
        Ok(out)
    }
}

/// Parses a batch spec file's text and returns its run `index` (for `hrl-server run`).
pub fn run_of_spec(
    json: &str,
    index: usize,
    max_runs: usize,
    limits: &Limits,
) -> Result<TaskSpec, ServerError> {
    let spec = BatchSpec::parse(json)?;
    let runs = spec.expand(max_runs, limits)?;
    let n = runs.len();
    runs.into_iter().nth(index).ok_or_else(|| {
        ServerError::invalid(
            "--index",
            format!("{index} is out of range: the batch has {n} runs (indices 0..{n})"),
        )
    })
}

/// Runs one task against the library in `library_dir` and the dynamics models in its
/// `dynamics/` directory. The single code path of the batch queue and `hrl-server run`.
/// Blocking and CPU-bound: call it on a worker thread.
pub fn execute_run(
    spec: &TaskSpec,
    library_dir: &Path,
    observer: &mut dyn TaskObserver,
) -> Result<TaskResult, ServerError> {
    let dynamics_dir = library_dir.join(DYNAMICS_DIR);
    if !dynamics_dir.is_dir() {
        return Err(ServerError::precondition(format!(
            "the library at {} has no {DYNAMICS_DIR}/ directory (its mid-level dynamics \
             models); train them first (hrl agent train-dynamics LIBRARY, or the train-library \
             binary, which writes them) and submit again",
            library_dir.display()
        )));
    }
    let library = BehaviourLibrary::load(library_dir)?;
    let dynamics = DynamicsSet::load(&dynamics_dir)?;
    Ok(hrl_agent::tasks::run_task(
        spec, &library, &dynamics, observer,
    )?)
}

/// The state of a batch, derived from its runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatchState {
    /// No run started.
    Queued,
    /// Some run is running, or some are done and others queued.
    Running,
    /// Every run succeeded.
    Succeeded,
    /// Every run is done, at least one failed.
    Failed,
    /// Cancelled (finished runs keep their results).
    Cancelled,
}

/// A batch's state from its run counts and cancel flag.
pub fn batch_state(counts: &RunCounts, cancel_requested: bool) -> BatchState {
    let n = |s| counts.get(&s).copied().unwrap_or(0);
    let (queued, running) = (n(RunState::Queued), n(RunState::Running));
    if queued + running > 0 {
        let started = running + n(RunState::Succeeded) + n(RunState::Failed) > 0;
        return if started {
            BatchState::Running
        } else {
            BatchState::Queued
        };
    }
    if cancel_requested || n(RunState::Cancelled) > 0 {
        BatchState::Cancelled
    } else if n(RunState::Failed) > 0 {
        BatchState::Failed
    } else {
        BatchState::Succeeded
    }
}

/// One run as a client sees it: its record and, while it runs, its latest progress.
#[derive(Debug, Clone, PartialEq)]
pub struct RunView {
    /// The stored record (without the result).
    pub record: RunRecord,
    /// The latest progress report (running runs only).
    pub progress: Option<TaskProgress>,
}

impl RunView {
    /// 0..=1: done runs 1, running ones their own estimate, queued ones 0.
    pub fn fraction(&self) -> f64 {
        if self.record.state.is_done() {
            1.0
        } else {
            self.progress
                .as_ref()
                .map_or(0.0, |p| p.fraction.clamp(0.0, 1.0))
        }
    }
}

/// A batch as a client sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchView {
    /// The stored record.
    pub record: BatchRecord,
    /// Runs per state.
    pub counts: RunCounts,
    /// Every run, in index order (empty in listings).
    pub runs: Vec<RunView>,
    /// Mean completion over runs.
    pub fraction: f64,
}

impl BatchView {
    /// The derived state.
    pub fn state(&self) -> BatchState {
        batch_state(&self.counts, self.record.cancel_requested)
    }

    /// Every run is done.
    pub fn done(&self) -> bool {
        !matches!(self.state(), BatchState::Queued | BatchState::Running)
    }

    /// Runs in all.
    pub fn total(&self) -> u64 {
        self.counts.values().sum()
    }
}

/// Mean, standard deviation and range of one metric over one task's finished runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MetricSummary {
    /// Task name.
    pub task: String,
    /// Metric name.
    pub metric: String,
    /// Runs that reported it.
    pub runs: u32,
    /// Mean.
    pub mean: f64,
    /// Population standard deviation (ddof 0, as the paper table; 0 for one run).
    pub std: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

/// Per task and metric summaries, sorted by task then metric.
pub fn summarise(results: &[TaskResult]) -> Vec<MetricSummary> {
    let mut by: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    for r in results {
        for (metric, v) in &r.metrics {
            by.entry((r.task.as_str().to_owned(), metric.clone()))
                .or_default()
                .push(*v);
        }
    }
    by.into_iter()
        .map(|((task, metric), vs)| {
            // Never empty: each entry holds at least the value that created it.
            let (mean, std) = hrl_agent::tasks::mean_std(&vs).unwrap_or((0.0, 0.0));
            MetricSummary {
                task,
                metric,
                runs: u32::try_from(vs.len()).unwrap_or(u32::MAX),
                mean,
                std,
                min: vs.iter().copied().fold(f64::INFINITY, f64::min),
                max: vs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            }
        })
        .collect()
}

/// The results of a batch's finished runs.
#[derive(Debug, Clone)]
pub struct BatchResults {
    /// The batch now (without its runs).
    pub batch: BatchView,
    /// (record with its result JSON, parsed result) of every SUCCEEDED run, index order.
    pub runs: Vec<(RunRecord, TaskResult)>,
    /// Per task and metric.
    pub summary: Vec<MetricSummary>,
    /// The paper table, text.
    pub table_text: String,
    /// The paper table, CSV.
    pub table_csv: String,
    /// One CSV row per run.
    pub runs_csv: String,
}

/// The latest progress of a running run and its stop flag.
struct LiveRun {
    progress: Option<TaskProgress>,
    cancel: Arc<AtomicBool>,
}

type RunKey = (String, u32);

struct Shared {
    store: Arc<Store>,
    libraries: Arc<Libraries>,
    cfg: BatchesConfig,
    limits: Limits,
    queue: WorkQueue<RunKey>,
    live: Mutex<HashMap<RunKey, LiveRun>>,
    /// One change counter per watched batch; watchers rebuild their snapshot on a change.
    watchers: Mutex<HashMap<String, watch::Sender<u64>>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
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

impl Shared {
    /// Tells the watchers of `batch` that something changed; forgets counters nobody watches.
    fn notify(&self, batch: &str) {
        let mut w = lock(&self.watchers);
        if let Some(tx) = w.get(batch) {
            if tx.receiver_count() == 0 {
                w.remove(batch);
            } else {
                tx.send_modify(|n| *n = n.wrapping_add(1));
            }
        }
    }

    fn view(&self, record: BatchRecord) -> Result<BatchView, ServerError> {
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

    /// The library a run uses: `wanted` (an id or a name), else the newest usable library
    /// with the task's gear.
    fn resolve_library(&self, wanted: Option<&str>, task: TaskName) -> Result<String, ServerError> {
        let libs = self.libraries.list()?;
        let usable = |state: ArtefactState| state == ArtefactState::Ok;
        match wanted {
            // An id (`lib-...`, or an imported library's directory name) first, then a name.
            Some(w) if libs.iter().any(|l| l.id == w) => {
                let rec = libs
                    .iter()
                    .find(|l| l.id == w)
                    .ok_or_else(|| ServerError::LibraryNotFound { id: w.to_owned() })?;
                if !usable(rec.state) {
                    return Err(ServerError::precondition(format!(
                        "library '{w}' is {} ({}); train it again or name another one in \
                         \"library\"",
                        rec.state.as_str(),
                        rec.state_reason
                    )));
                }
                Ok(rec.id.clone())
            }
            Some(name) => libs
                .iter()
                .rev()
                .find(|l| usable(l.state) && meta(l).name == name)
                .map(|l| l.id.clone())
                .ok_or_else(|| ServerError::LibraryNotFound {
                    id: name.to_owned(),
                }),
            None => {
                let gear = task.gear();
                libs.iter()
                    .rev()
                    .find(|l| usable(l.state) && meta(l).gear == gear)
                    .map(|l| l.id.clone())
                    .ok_or_else(|| {
                        ServerError::precondition(format!(
                            "no usable library with gear {gear} (the gear of task {}): train \
                             one (hrl behaviours train) or name one in the spec's \"library\"",
                            task.as_str()
                        ))
                    })
            }
        }
    }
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
        let dir = shared.libraries.verified_dir(&run.library_id)?;
        execute_run(&spec, &dir, &mut observer)
    }))
    .unwrap_or_else(|panic| Err(ServerError::panicked("running a task", "the run", &*panic)));
    let stopped = observer.stopped;
    lock(&shared.live).remove(key);
    let wall = started.elapsed().as_secs_f64();
    let now = now_ms();
    match outcome {
        Ok(result) => {
            let json = serde_json::to_string(&result).map_err(|e| {
                ServerError::Store(format!("serialising run {index}'s result: {e}"))
            })?;
            retry_write(shared, "record the run's end", || {
                shared.store.finish_run(
                    batch,
                    index,
                    RunState::Succeeded,
                    None,
                    Some(&json),
                    result.env_steps,
                    result.wall_secs,
                    now,
                )
            })?;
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

/// Batches: records in SQLite, queued runs on worker threads.
pub struct BatchManager {
    shared: Arc<Shared>,
    workers: WorkerPool,
}

impl std::fmt::Debug for BatchManager {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BatchManager")
            .field("cfg", &self.shared.cfg)
            .finish_non_exhaustive()
    }
}

impl BatchManager {
    /// Recovers runs a crash or stop left RUNNING (per `cfg.on_restart`), queues every QUEUED
    /// run and starts `cfg.max_concurrent_runs` workers. Blocking (SQLite).
    pub fn start(
        cfg: &BatchesConfig,
        limits: &Limits,
        store: Arc<Store>,
        libraries: Arc<Libraries>,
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
        let shared = Arc::new(Shared {
            store,
            libraries,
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
        Ok(Self { shared, workers })
    }

    /// Validates, records and queues a batch; returns it QUEUED. Blocking (SQLite).
    pub fn submit(&self, spec_json: String) -> Result<BatchView, ServerError> {
        let s = &self.shared;
        if s.queue.is_stopping() {
            return Err(ServerError::ShuttingDown);
        }
        let spec = BatchSpec::parse(&spec_json)?;
        let runs = spec.expand(s.cfg.max_runs_per_batch, &s.limits)?;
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
                    let l = s.resolve_library(spec.library.as_deref(), run.task)?;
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
            });
        }
        let now = now_ms();
        let record = BatchRecord {
            id: id.clone(),
            name: spec.name.clone(),
            spec_json,
            cancel_requested: false,
            created_ms: now,
            updated_ms: now,
            notes: Vec::new(),
        };
        s.store.insert_batch(&record, &records)?;
        tracing::info!(batch = %id, name = %spec.name, runs = records.len(), "batch queued");
        // The snapshot first: the caller gets the batch as submitted (QUEUED), not whatever a
        // worker made of it a moment later.
        let view = s.view(record);
        s.queue
            .extend(records.iter().map(|r| (id.clone(), r.index)));
        view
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
                tracing::info!(batch = %id, "batch deleted");
                Ok(())
            }
        }
    }

    /// Cancels a batch: queued runs at once, running ones at their next progress report.
    /// A done batch is returned as it is. Blocking (SQLite).
    pub fn cancel(&self, id: &str) -> Result<BatchView, ServerError> {
        let s = &self.shared;
        let cancelled = s
            .store
            .cancel_batch(id, now_ms())?
            .ok_or_else(|| not_found(id))?;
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
    }

    /// Stops the workers: running runs are interrupted and requeued (they run again from the
    /// start on the next start-up). Blocking: joins the threads.
    pub fn shutdown(&self) {
        self.begin_shutdown();
        self.workers.join();
    }

    /// Runs per state over all batches (the metrics endpoint's count query). Blocking.
    pub fn run_state_counts(&self) -> Result<RunCounts, ServerError> {
        self.shared.store.run_state_counts()
    }
}

/// The library directory `hrl-server run` uses without `--library-dir`: the spec's library
/// (or the newest usable one with the task's gear) in `data_dir`, checksums verified.
pub fn library_dir_in_data_dir(
    data_dir: &Path,
    wanted: Option<&str>,
    task: TaskName,
) -> Result<PathBuf, ServerError> {
    let store = Arc::new(Store::open(&data_dir.join(crate::store::DATABASE_FILE))?);
    let storage: Arc<dyn crate::store::ArtefactStorage> =
        Arc::new(crate::store::LocalDirStorage::new(data_dir)?);
    let libraries = Arc::new(Libraries::new(store.clone(), storage, 1, 1));
    let shared = Shared {
        store,
        libraries: Arc::clone(&libraries),
        cfg: BatchesConfig::default(),
        limits: Limits::default(),
        queue: WorkQueue::new([]),
        live: Mutex::new(HashMap::new()),
        watchers: Mutex::new(HashMap::new()),
    };
    let id = shared.resolve_library(wanted, task)?;
    libraries.verified_dir(&id)
}

/// Observer of `hrl-server run`: logs progress now and then, never stops the run.
#[derive(Debug, Default)]
pub struct LogObserver {
    last: Option<Instant>,
}

impl TaskObserver for LogObserver {
    fn progress(&mut self, p: &TaskProgress) -> bool {
        if self
            .last
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(5))
        {
            self.last = Some(Instant::now());
            tracing::info!(env_steps = p.env_steps, phase = %p.phase, fraction = p.fraction, "progress");
        }
        true
    }
}

/// `hrl-server run --spec FILE --index N [--library-dir DIR]`: run `index` of the batch spec in
/// `spec_path`, once, with [`execute_run`] (the queue's code path). Without `library_dir` the
/// spec's library is looked up in `data_dir`.
pub fn run_once(
    spec_path: &Path,
    index: usize,
    library_dir: Option<&Path>,
    data_dir: &Path,
    cfg: &BatchesConfig,
    limits: &Limits,
) -> Result<TaskResult, ServerError> {
    let text = std::fs::read_to_string(spec_path)
        .map_err(|e| ServerError::io(format!("reading --spec {}", spec_path.display()), e))?;
    let spec = BatchSpec::parse(&text)?;
    let run = run_of_spec(&text, index, cfg.max_runs_per_batch, limits)?;
    let dir = match library_dir {
        Some(d) => d.to_path_buf(),
        None => library_dir_in_data_dir(data_dir, spec.library.as_deref(), run.task)?,
    };
    let span = tracing::info_span!("batch_run", spec = %spec_path.display(), run = index);
    let _entered = span.enter();
    tracing::info!(task = run.task.as_str(), seed = run.seed, library = %dir.display(), "run started");
    execute_run(&run, &dir, &mut LogObserver::default())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts(q: u64, r: u64, s: u64, f: u64, c: u64) -> RunCounts {
        RunState::ALL.into_iter().zip([q, r, s, f, c]).collect()
    }

    #[test]
    fn state_from_counts() {
        assert_eq!(
            batch_state(&counts(2, 0, 0, 0, 0), false),
            BatchState::Queued
        );
        assert_eq!(
            batch_state(&counts(1, 0, 1, 0, 0), false),
            BatchState::Running
        );
        assert_eq!(
            batch_state(&counts(0, 1, 0, 0, 0), false),
            BatchState::Running
        );
        assert_eq!(
            batch_state(&counts(0, 0, 2, 0, 0), false),
            BatchState::Succeeded
        );
        assert_eq!(
            batch_state(&counts(0, 0, 1, 1, 0), false),
            BatchState::Failed
        );
        assert_eq!(
            batch_state(&counts(0, 0, 1, 0, 1), true),
            BatchState::Cancelled
        );
        // A cancel with a run still stopping is not done yet.
        assert_eq!(
            batch_state(&counts(0, 1, 1, 0, 1), true),
            BatchState::Running
        );
    }

    #[test]
    fn grid_expands_in_order_with_limits() {
        let spec = BatchSpec::parse(
            r#"{"name": "g", "runs": [{"task": "free_space", "seed": 9}],
                "grid": {"tasks": ["free_space", "waypoints"], "seeds": [3, 4],
                         "overrides": [{}, {"gear": 150}]}}"#,
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(spec.run_count(), 9);
        assert!(matches!(
            spec.expand(8, &Limits::default()),
            Err(ServerError::LimitExceeded { message }) if message.contains("9 runs")
                && message.contains("batches.max_runs_per_batch")
        ));
        let runs = spec
            .expand(9, &Limits::default())
            .unwrap_or_else(|e| panic!("{e}"));
        let got: Vec<(TaskName, u64, usize)> = runs
            .iter()
            .map(|r| (r.task, r.seed, r.overrides.len()))
            .collect();
        use TaskName::{FreeSpace, Waypoints};
        assert_eq!(
            got,
            [
                (FreeSpace, 9, 0),
                (FreeSpace, 3, 0),
                (FreeSpace, 4, 0),
                (FreeSpace, 3, 1),
                (FreeSpace, 4, 1),
                (Waypoints, 3, 0),
                (Waypoints, 4, 0),
                (Waypoints, 3, 1),
                (Waypoints, 4, 1),
            ]
        );
        assert_eq!(origin(&spec, 0), "spec_json.runs[0]");
        assert_eq!(
            origin(&spec, 4),
            "spec_json.grid (run 4: tasks[0], overrides[1], seeds[1])"
        );
        let n =
            BatchSpec::parse(r#"{"grid": {"tasks": ["maze"], "seeds": 4}}"#).map(|s| s.run_count());
        assert_eq!(n.ok(), Some(4));
    }

    #[test]
    fn bad_specs_name_the_field() {
        let field = |json: &str| match BatchSpec::parse(json)
            .and_then(|s| s.expand(100, &Limits::default()))
        {
            Err(ServerError::InvalidArgument { field, reason }) => format!("{field}: {reason}"),
            other => panic!("{other:?}"),
        };
        let e =
            field(r#"{"runs": [{"task": "free_space", "seed": 0}, {"task": "nope", "seed": 1}]}"#);
        assert!(
            e.starts_with("spec_json.runs[1].task: unknown variant `nope`"),
            "{e}"
        );
        let e = field(r#"{"grid": {"tasks": ["free_space"]}, "colour": 1}"#);
        assert!(e.contains("colour"), "{e}");
        let e = field(r#"{"grid": {"tasks": ["free_space"], "seeds": "x"}}"#);
        assert!(
            e.starts_with("spec_json.grid.seeds") && e.contains("count N"),
            "{e}"
        );
        let e = field(r#"{"name": "empty"}"#);
        assert!(e.contains("no runs"), "{e}");
        let e = field("");
        assert!(e.starts_with("spec_json: is empty"), "{e}");
        let e = field(
            r#"{"runs": [{"task": "free_space", "seed": 0, "overrides": {"no_such_key": 1}}]}"#,
        );
        assert!(
            e.starts_with("spec_json.runs[0]:") && e.contains("no_such_key"),
            "{e}"
        );
        assert!(matches!(
            run_of_spec(
                r#"{"grid": {"tasks": ["free_space"], "seeds": 2}}"#,
                2,
                10,
                &Limits::default()
            ),
            Err(ServerError::InvalidArgument { field, .. }) if field == "--index"
        ));
    }

    #[test]
    fn summaries() {
        let r = |v: f64| TaskResult {
            task: TaskName::FreeSpace,
            seed: 0,
            metrics: [("normalised_distance".to_owned(), v)]
                .into_iter()
                .collect(),
            curve: vec![],
            graph: None,
            trajectory: vec![],
            env_steps: 1,
            falls: 0,
            wall_secs: 0.0,
        };
        let s = summarise(&[r(1.0), r(3.0)]);
        assert_eq!(s.len(), 1);
        assert_eq!(
            (s[0].runs, s[0].mean, s[0].min, s[0].max),
            (2, 2.0, 1.0, 3.0)
        );
        // Population standard deviation (ddof 0), as the paper table's.
        assert!((s[0].std - 1.0).abs() < 1e-12);
        assert_eq!(summarise(&[r(5.0)])[0].std, 0.0);
    }
}
