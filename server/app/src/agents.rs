//! Agents: a behaviour library with its dynamics models, driving one live environment, with the
//! grid graph it learns (paper §2.3–2.4). Domain glue between the store, the libraries, the
//! environment pool and hrl-agent; `grpc/agents.rs` is the thin layer over it.
//!
//! - **Dynamics.** [`Agents::train_dynamics`] trains one model per behaviour on its own thread
//!   (a tracked operation: models done / total), saves the set in a staging directory and swaps
//!   it in as `<library dir>/dynamics/` with one rename, then records the library's new digest.
//!   The new digest is computed from the old record and the staged files *before* the swap and
//!   checked against the disk after it, so a library corrupted meanwhile is never blessed.
//!   Agents' library loads wait while a swap is in progress. (A crash between the rename and
//!   the SQLite write leaves a digest mismatch, which the next start-up quarantines.)
//! - **Import.** [`import_libraries`] copies pretrained library directories (e.g.
//!   `assets/libraries/gear150`) into the data dir at start-up, under their directory name.
//! - **Agents.** Records in SQLite (`store/agents.rs`), graph JSON under
//!   `<data_dir>/agents/<id>/graph.json`, written atomically after every exploration and
//!   navigation and checked against its SHA-256 before it is loaded.
//! - **Work on the environment.** Explore and Navigate claim the agent's environment
//!   ([`EnvPool::claim`]) and run their loop as one job on the environment's own worker thread,
//!   stepping `AntEnv` directly; meanwhile plain calls on that environment are
//!   FAILED_PRECONDITION naming the holder. Exploration reports through its operation (and stops
//!   on cancel or shutdown); navigation streams its steps through a bounded channel and stops
//!   when the receiver is gone (the caller went away).

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Instant;

use hrl_agent::{
    AgentError, BehaviourLibrary, DynamicsConfig, DynamicsModel, DynamicsSet, ExploreConfig,
    ExploreStatus, Explorer, FollowConfig, FollowStatus, GraphConfig, GridGraph, LibraryManifest,
    MidTrajectory, NavigationConfig, NavigationStatus, Navigator, PathFollower, StepRecord,
};
use hrl_sim::AntEnv;
use serde::{Deserialize, Serialize};
use serde_json::json;
use tokio::sync::mpsc;

use crate::env_pool::{EnvPool, RunContext};
use crate::error::ServerError;
use crate::jobs::JobManager;
use crate::libraries::{Libraries, MANIFEST_FILE};
use crate::operation::Outcome;
use crate::operation::{OperationKind, OperationRecord, TrainingProgress, now_ms};
use crate::store::agents::{AgentRecord, SavedPose, graph_key};
use crate::store::artefacts::digest_path;
use crate::store::{
    ArtefactKind, ArtefactRecord, ArtefactState, ArtefactStorage, Digest, FileDigest,
    LibraryBehaviourMeta, LibraryMeta, Store, library_key,
};
use crate::tracked::Tracked;

/// Directory of a library's dynamics models, inside the library's directory.
pub const DYNAMICS_DIR: &str = "dynamics";
/// Prefix of agent ids.
pub const AGENT_ID_PREFIX: &str = "ag-";
/// Largest |coordinate| of a goal, in metres (hrl-sim's arena limit).
pub const MAX_GOAL_COORD: f64 = 1.0e4;

/// Limits and defaults of agent work (config section `agents`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentsConfig {
    /// Environment steps of an exploration when the request says 0.
    pub default_explore_budget: u64,
    /// Most environment steps one Explore may ask for.
    pub max_explore_budget: u64,
    /// Environment steps of a navigation when the request says 0.
    pub default_navigate_steps: u64,
    /// Most environment steps one Navigate may ask for.
    pub max_navigate_steps: u64,
    /// An exploration saves the graph it has learnt (and the agent's counters) every this many
    /// environment steps, so that a crash loses at most that much of it.
    pub explore_checkpoint_steps: u64,
}

impl Default for AgentsConfig {
    fn default() -> Self {
        Self {
            default_explore_budget: 20_000,
            max_explore_budget: 1_000_000,
            default_navigate_steps: 2_000,
            max_navigate_steps: 100_000,
            explore_checkpoint_steps: 1000,
        }
    }
}

/// Why an exploration stopped when the server did.
const SHUTTING_DOWN: &str = "the server is shutting down";

/// The part of an exploration one run does: `done` of `budget` steps were done before (by the
/// run a restart interrupted).
#[derive(Debug, Clone, Copy)]
struct ExploreLeg {
    budget: u64,
    done: u64,
}

/// What a TrainDynamics operation records as its spec (enough to run it again).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct DynamicsSpec {
    library_id: String,
    config: DynamicsConfig,
}

/// Pretrained libraries to import at start-up (config section `libraries`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LibrariesConfig {
    /// Directories (relative to the server's working directory) whose subdirectories are
    /// library directories (manifest.json + library.safetensors [+ dynamics/]); each one not yet
    /// in the store is copied into the data dir and registered under its directory name. A
    /// missing directory is skipped.
    pub import_dirs: Vec<PathBuf>,
}

impl Default for LibrariesConfig {
    fn default() -> Self {
        Self {
            import_dirs: vec![PathBuf::from("assets/libraries")],
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

fn new_agent_id() -> String {
    let u = uuid::Uuid::new_v4().simple().to_string();
    format!("{AGENT_ID_PREFIX}{}", &u[..12])
}

/// The key facts recorded with a library, from its manifest.
pub fn library_meta(m: &LibraryManifest) -> LibraryMeta {
    LibraryMeta {
        name: m.name().to_owned(),
        gear: m.gear(),
        obs_dim: m.obs_dim,
        behaviours: m
            .behaviours
            .iter()
            .map(|b| LibraryBehaviourMeta {
                name: b.name.clone(),
                v: b.v.clone(),
                env_steps: b.env_steps,
                episodes: b.episodes,
                falls: b.falls,
                updates: b.updates,
            })
            .collect(),
    }
}

/// A config-override JSON document (`field` names the request field) merged over the default.
fn overrides<T: Serialize + for<'de> Deserialize<'de> + Default>(
    text: &str,
    field: &str,
) -> Result<T, ServerError> {
    if text.trim().is_empty() {
        return Ok(T::default());
    }
    let mut de = serde_json::Deserializer::from_str(text);
    let v: T = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let f = if path == "." || path.is_empty() {
            field.to_owned()
        } else {
            format!("{field}.{path}")
        };
        ServerError::invalid(f, e.into_inner().to_string())
    })?;
    de.end()
        .map_err(|e| ServerError::invalid(field, format!("trailing characters: {e}")))?;
    Ok(v)
}

/// An agent config error as a request error under `field.`.
fn config_error(e: hrl_agent::AgentError, field: &str) -> ServerError {
    match e {
        hrl_agent::AgentError::InvalidConfig { field: f, reason } => {
            ServerError::invalid(format!("{field}.{f}"), reason)
        }
        other => ServerError::Agent(other),
    }
}

/// TrainDynamicsRequest.config_json as a validated config.
pub fn dynamics_config(text: &str) -> Result<DynamicsConfig, ServerError> {
    let cfg: DynamicsConfig = overrides(text, "config_json")?;
    cfg.validate().map_err(|e| config_error(e, "config_json"))?;
    Ok(cfg)
}

/// CreateAgentRequest.graph_config_json as a validated config.
pub fn graph_config(text: &str) -> Result<GraphConfig, ServerError> {
    let cfg: GraphConfig = overrides(text, "graph_config_json")?;
    cfg.validate()
        .map_err(|e| config_error(e, "graph_config_json"))?;
    Ok(cfg)
}

/// A behaviour library with its dynamics, loaded for driving.
struct Brain {
    library: BehaviourLibrary,
    dynamics: DynamicsSet,
}

/// One step of a navigation, for the stream.
#[derive(Debug, Clone, PartialEq)]
pub struct NavStep {
    /// The mid level's record of the step.
    pub record: StepRecord,
    /// The name of the behaviour that ran.
    pub behaviour_name: String,
}

/// How a navigation ended.
#[derive(Debug, Clone, PartialEq)]
pub struct NavSummary {
    /// "reached", "unreachable" or "budget_exhausted".
    pub status: &'static str,
    /// Whether the goal (graph mode: its node) was reached.
    pub reached: bool,
    /// Environment steps taken.
    pub steps: u64,
    /// Falls.
    pub falls: u64,
    /// Distance from the final position to the goal (graph mode: its node).
    pub final_distance: f64,
    /// Final position.
    pub final_position: [f64; 2],
    /// The goal asked for.
    pub goal: [f64; 2],
    /// Plans made (graph mode).
    pub plans: u32,
    /// Edges found blocked (graph mode).
    pub blocked_edges: u32,
    /// SVG picture of the graph, the path taken and the goal.
    pub svg: String,
}

/// What a navigation stream carries.
#[derive(Debug, Clone, PartialEq)]
pub enum NavEvent {
    /// One environment step.
    Step(NavStep),
    /// The end (always the last event of a navigation that was not stopped by an error).
    Done(NavSummary),
}

/// What a Navigate call asks for (validated).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavigateParams {
    /// Goal (x, y).
    pub goal: [f64; 2],
    /// Step budget.
    pub max_steps: u64,
    /// Ignore the graph and go straight with the mid level.
    pub direct: bool,
    /// The call's deadline (`grpc-timeout`): the work stops there.
    pub deadline: Option<Instant>,
}

/// An agent as shown to callers: its record, whether its environment is live, and what is
/// using it now.
#[derive(Debug, Clone)]
pub struct AgentView {
    /// The record.
    pub record: AgentRecord,
    /// Whether its environment is live on this server.
    pub env_live: bool,
    /// What holds its environment now.
    pub busy_with: Option<String>,
}

/// An agent's graph with the ant's position and a picture.
#[derive(Debug, Clone)]
pub struct GraphView {
    /// The agent.
    pub agent: AgentView,
    /// The graph as last saved.
    pub graph: GridGraph,
    /// The ant's position (live if its environment is idle, else last known).
    pub position: [f64; 2],
    /// SVG picture.
    pub svg: String,
}

/// The agents of one server.
pub struct Agents {
    store: Arc<Store>,
    storage: Arc<dyn ArtefactStorage>,
    libraries: Arc<Libraries>,
    pool: Arc<EnvPool>,
    jobs: Arc<JobManager>,
    cfg: AgentsConfig,
    /// Libraries whose dynamics are being trained now → the operation.
    training: Mutex<HashMap<String, String>>,
    /// Agents with work running now → what.
    working: Mutex<HashMap<String, String>>,
    /// Agents being deleted (no new work may start).
    deleting: Mutex<HashSet<String>>,
    /// Live positions of agents with work running (GetGraph cannot ask a busy environment).
    positions: Mutex<HashMap<String, [f64; 2]>>,
    /// Held for writing while dynamics are swapped into a library directory, for reading while
    /// a library is verified and loaded: a load never sees the swap half done (which would
    /// fail its checksum check and quarantine the library).
    library_io: std::sync::RwLock<()>,
}

impl std::fmt::Debug for Agents {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Agents")
            .field("cfg", &self.cfg)
            .finish_non_exhaustive()
    }
}

/// Clears an agent's "working" entry when dropped (also when its job panics).
struct WorkGuard {
    agents: Arc<Agents>,
    id: String,
}

impl Drop for WorkGuard {
    fn drop(&mut self) {
        lock(&self.agents.working).remove(&self.id);
        lock(&self.agents.positions).remove(&self.id);
    }
}

fn not_found(id: &str) -> ServerError {
    ServerError::AgentNotFound { id: id.to_owned() }
}

fn xy(mid: &[f64]) -> [f64; 2] {
    [
        mid.first().copied().unwrap_or(0.0),
        mid.get(1).copied().unwrap_or(0.0),
    ]
}

impl Agents {
    /// Agents over these parts of the server.
    pub fn new(
        store: Arc<Store>,
        storage: Arc<dyn ArtefactStorage>,
        libraries: Arc<Libraries>,
        pool: Arc<EnvPool>,
        jobs: Arc<JobManager>,
        cfg: AgentsConfig,
    ) -> Self {
        Self {
            store,
            storage,
            libraries,
            pool,
            jobs,
            cfg,
            training: Mutex::new(HashMap::new()),
            working: Mutex::new(HashMap::new()),
            deleting: Mutex::new(HashSet::new()),
            positions: Mutex::new(HashMap::new()),
            library_io: std::sync::RwLock::new(()),
        }
    }

    /// The limits and defaults in use.
    pub fn config(&self) -> &AgentsConfig {
        &self.cfg
    }

    fn library_record(&self, id: &str) -> Result<ArtefactRecord, ServerError> {
        let rec = self
            .store
            .get_artefact(id)?
            .filter(|a| a.kind == ArtefactKind::Library)
            .ok_or_else(|| ServerError::LibraryNotFound { id: id.to_owned() })?;
        if rec.state != ArtefactState::Ok {
            return Err(ServerError::precondition(format!(
                "library '{id}' is {} ({}); it cannot be used — train it again or delete it",
                rec.state.as_str(),
                rec.state_reason
            )));
        }
        Ok(rec)
    }

    fn has_dynamics(&self, rec: &ArtefactRecord) -> bool {
        let prefix = format!("{DYNAMICS_DIR}/");
        rec.digest
            .files
            .iter()
            .any(|f| f.path == format!("{prefix}{MANIFEST_FILE}"))
    }

    fn no_dynamics(id: &str) -> ServerError {
        ServerError::precondition(format!(
            "library '{id}' has no dynamics models: train dynamics first: hrl agent \
             train-dynamics {id}"
        ))
    }

    // ---- dynamics -------------------------------------------------------------------------

    /// Starts training the dynamics of library `library_id` with `cfg` on a new thread and
    /// returns the operation. Blocking (SQLite).
    pub fn train_dynamics(
        self: &Arc<Self>,
        library_id: &str,
        cfg: DynamicsConfig,
    ) -> Result<OperationRecord, ServerError> {
        let rec = self.library_record(library_id)?;
        let total = crate::libraries::meta(&rec).behaviours.len();
        {
            let training = lock(&self.training);
            if let Some(op) = training.get(library_id) {
                return Err(ServerError::precondition(format!(
                    "the dynamics of library '{library_id}' are being trained by operation \
                     {op}; wait for it (hrl op watch {op}) or cancel it"
                )));
            }
        }
        let progress = TrainingProgress {
            counters: BTreeMap::from([
                ("models_done".to_owned(), 0.0),
                ("models_total".to_owned(), total as f64),
                ("work_done".to_owned(), 0.0),
                ("work_total".to_owned(), total as f64),
            ]),
            ..TrainingProgress::default()
        };
        let spec = serde_json::to_string(&DynamicsSpec {
            library_id: library_id.to_owned(),
            config: cfg.clone(),
        })
        .map_err(|e| ServerError::Store(format!("serialising the dynamics spec: {e}")))?;
        let t = self
            .jobs
            .tracked()
            .start(OperationKind::TrainDynamics, spec, progress)?;
        let record = t.record();
        self.run_dynamics_thread(t, library_id, cfg)?;
        Ok(record)
    }

    /// Starts again, from the beginning and under their own ids, the dynamics trainings a
    /// restart interrupted (training them again gives the same models: it is seeded). Called
    /// once at start-up, after the job manager has counted their crashes. Blocking (SQLite).
    pub fn restart_dynamics(self: &Arc<Self>) -> Result<(), ServerError> {
        for record in self.store.unfinished_operations()? {
            if record.kind != OperationKind::TrainDynamics {
                continue;
            }
            let id = record.id.clone();
            let spec = match serde_json::from_str::<DynamicsSpec>(&record.spec_json) {
                Ok(spec) => spec,
                Err(e) => {
                    let t = self.jobs.tracked().restart(record, "cannot go on")?;
                    t.finish(Outcome::failed(ServerError::Store(format!(
                        "cannot restart after a restart: the stored spec: {e}"
                    ))));
                    continue;
                }
            };
            let t = self
                .jobs
                .tracked()
                .restart(record, "started again from the beginning")?;
            tracing::info!(op = %id, library = %spec.library_id, "restarting an interrupted dynamics training");
            self.run_dynamics_thread(t, &spec.library_id, spec.config)?;
        }
        Ok(())
    }

    /// Trains the dynamics of `library_id` for operation `t` on a thread of its own.
    fn run_dynamics_thread(
        self: &Arc<Self>,
        t: Arc<Tracked>,
        library_id: &str,
        cfg: DynamicsConfig,
    ) -> Result<(), ServerError> {
        lock(&self.training).insert(library_id.to_owned(), t.id().to_owned());
        let this = Arc::clone(self);
        let lib = library_id.to_owned();
        let tt = Arc::clone(&t);
        let spawned = crate::workers::spawn_worker(format!("hrl-dyn-{lib}"), move || {
            let span = tracing::info_span!("train_dynamics", op = %tt.id(), library = %lib);
            let _entered = span.enter();
            let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                this.run_train_dynamics(&tt, &lib, &cfg)
            }))
            .unwrap_or_else(|_| {
                Outcome::failed(ServerError::io(
                    "training dynamics",
                    std::io::Error::other("the trainer panicked"),
                ))
            });
            tt.finish(outcome);
            lock(&this.training).remove(&lib);
        });
        if let Err(e) = spawned {
            lock(&self.training).remove(library_id);
            t.finish(Outcome::Failed {
                code: e.code(),
                message: e.to_string(),
            });
            return Err(e);
        }
        Ok(())
    }

    fn run_train_dynamics(&self, t: &Tracked, id: &str, cfg: &DynamicsConfig) -> Outcome {
        match self.train_dynamics_inner(t, id, cfg) {
            Ok(Some(result)) => Outcome::Succeeded { result },
            Ok(None) if t.is_stopping() => Outcome::Interrupted {
                note: "the server stopped; the next start trains the dynamics again".to_owned(),
            },
            Ok(None) => Outcome::Cancelled {
                result: None,
                reason: "cancelled by request; the library's dynamics were left as they were"
                    .to_owned(),
            },
            Err(e) => Outcome::failed(e),
        }
    }

    /// Trains and installs the set; `None` when cancelled.
    fn train_dynamics_inner(
        &self,
        t: &Tracked,
        id: &str,
        cfg: &DynamicsConfig,
    ) -> Result<Option<String>, ServerError> {
        let started = Instant::now();
        let library = {
            let _reading = self
                .library_io
                .read()
                .unwrap_or_else(PoisonError::into_inner);
            BehaviourLibrary::load(&self.libraries.verified_dir(id)?)?
        };
        let entries = library.manifest().behaviours.clone();
        let mut models = Vec::with_capacity(entries.len());
        for (i, entry) in entries.iter().enumerate() {
            if t.is_cancelled() || t.is_stopping() {
                return Ok(None);
            }
            let traj = MidTrajectory::from_samples(library.dynamics(i)?)?;
            let seed = cfg.seed.wrapping_add(i as u64);
            let stop = || t.is_cancelled() || t.is_stopping();
            let m = match DynamicsModel::train_until(&entry.name, &traj, cfg, seed, &stop) {
                Ok(m) => m,
                Err(AgentError::Cancelled) => return Ok(None),
                Err(e) => return Err(e.into()),
            };
            tracing::info!(
                behaviour = %entry.name,
                heldout_mean = ?m.report().heldout_xy_error_mean,
                heldout_p95 = ?m.report().heldout_xy_error_p95,
                "dynamics model trained"
            );
            models.push(m);
            let done = (i + 1) as f64;
            t.update(|r| {
                r.progress.counters.insert("models_done".into(), done);
                r.progress.counters.insert("work_done".into(), done);
            });
        }
        let set = DynamicsSet::new(models)?;
        if t.is_cancelled() || t.is_stopping() {
            return Ok(None);
        }
        let key = library_key(id);
        let staged = self.storage.staging_dir(&format!("{key}/{DYNAMICS_DIR}"))?;
        set.save(&staged)?;
        let models: Vec<serde_json::Value> = set
            .models()
            .iter()
            .map(|m| {
                let r = m.report();
                json!({
                    "behaviour": m.name(),
                    "heldout_xy_error_mean": r.heldout_xy_error_mean,
                    "heldout_xy_error_p95": r.heldout_xy_error_p95,
                    "heldout_xy_baseline_mean": r.heldout_xy_baseline_mean,
                    "train_pairs": r.train_pairs,
                    "heldout_pairs": r.heldout_pairs,
                })
            })
            .collect();
        let summary = json!({
            "config": cfg,
            "models": models,
            "trained_ms": now_ms(),
            "operation_id": t.id(),
        });
        self.install_dynamics(id, &staged, &summary)?;
        let result = json!({
            "library_id": id,
            "models": summary["models"],
            "wall_secs": started.elapsed().as_secs_f64(),
        });
        Ok(Some(result.to_string()))
    }

    /// Swaps `staged` in as the library's `dynamics/` and records the new digest.
    fn install_dynamics(
        &self,
        id: &str,
        staged: &Path,
        summary: &serde_json::Value,
    ) -> Result<(), ServerError> {
        let _swap = self
            .library_io
            .write()
            .unwrap_or_else(PoisonError::into_inner);
        let rec = self.library_record(id)?;
        let dir = self.storage.local_path(&rec.path)?;
        let target = dir.join(DYNAMICS_DIR);
        let prefix = format!("{DYNAMICS_DIR}/");
        let fresh = digest_path(staged)?.ok_or_else(|| {
            ServerError::Store(format!("staged dynamics {} vanished", staged.display()))
        })?;
        let mut files: Vec<FileDigest> = rec
            .digest
            .files
            .iter()
            .filter(|f| !f.path.starts_with(&prefix))
            .cloned()
            .collect();
        files.extend(fresh.files.into_iter().map(|f| FileDigest {
            path: format!("{prefix}{}", f.path),
            ..f
        }));
        let expected = Digest::from_files(files);
        let io = |what: String| move |e: std::io::Error| ServerError::io(what, e);
        // The old set moves into the staging area first (same filesystem: atomic renames).
        let old = if target.exists() {
            let trash = self
                .storage
                .staging_dir(&format!("{}-old-{DYNAMICS_DIR}", rec.path))?;
            let to = trash.join(DYNAMICS_DIR);
            std::fs::rename(&target, &to)
                .map_err(io(format!("moving {} aside", target.display())))?;
            Some(trash)
        } else {
            None
        };
        std::fs::rename(staged, &target).map_err(io(format!(
            "moving {} to {}",
            staged.display(),
            target.display()
        )))?;
        std::fs::File::open(&dir)
            .and_then(|d| d.sync_all())
            .map_err(io(format!("syncing {}", dir.display())))?;
        let now = self.storage.digest(&rec.path)?;
        let diffs = now
            .as_ref()
            .map(|d| d.differences(&expected))
            .unwrap_or_else(|| vec![format!("{} is gone", rec.path)]);
        if !diffs.is_empty() {
            return Err(ServerError::DataLoss {
                message: format!(
                    "library '{id}' changed on disk while its dynamics were trained ({}); run \
                     the server's verification by restarting it",
                    diffs.join("; ")
                ),
            });
        }
        let mut updated = rec.clone();
        updated.digest = expected;
        if let Some(obj) = updated.meta.as_object_mut() {
            obj.insert("dynamics".to_owned(), summary.clone());
        }
        self.store.put_artefact(&updated)?;
        if let Some(trash) = old
            && let Err(e) = std::fs::remove_dir_all(&trash)
        {
            tracing::warn!(dir = %trash.display(), error = %e, "cannot remove the old dynamics");
        }
        tracing::info!(
            library = id,
            bytes = updated.digest.size,
            "dynamics installed"
        );
        Ok(())
    }

    /// The library and its dynamics, after a checksum check. Blocking.
    fn load_brain(&self, library_id: &str) -> Result<Brain, ServerError> {
        let _reading = self
            .library_io
            .read()
            .unwrap_or_else(PoisonError::into_inner);
        let rec = self.library_record(library_id)?;
        if !self.has_dynamics(&rec) {
            return Err(Self::no_dynamics(library_id));
        }
        let dir = self.libraries.verified_dir(library_id)?;
        let library = BehaviourLibrary::load(&dir)?;
        let dynamics = DynamicsSet::load(dir.join(DYNAMICS_DIR))?;
        if dynamics.len() != library.len() {
            return Err(ServerError::precondition(format!(
                "library '{library_id}' has {} behaviours but its dynamics {} models; train \
                 dynamics again: hrl agent train-dynamics {library_id}",
                library.len(),
                dynamics.len()
            )));
        }
        Ok(Brain { library, dynamics })
    }

    // ---- records --------------------------------------------------------------------------

    fn view(&self, record: AgentRecord) -> AgentView {
        let env_live = self.pool.info(&record.env_id).is_ok();
        let busy_with = lock(&self.working)
            .get(&record.id)
            .cloned()
            .or_else(|| self.pool.busy_with(&record.env_id));
        AgentView {
            record,
            env_live,
            busy_with,
        }
    }

    /// FAILED_PRECONDITION when an agent other than `except` drives `env_id`: one ant cannot
    /// be where two agents' graphs and positions say it is.
    fn check_env_unused(&self, env_id: &str, except: Option<&str>) -> Result<(), ServerError> {
        let other = self
            .store
            .list_agents()?
            .into_iter()
            .find(|a| a.env_id == env_id && Some(a.id.as_str()) != except);
        match other {
            Some(a) => Err(ServerError::precondition(format!(
                "environment '{env_id}' is driven by agent '{}'; create another environment for \
                 this agent (or delete that agent)",
                a.id
            ))),
            None => Ok(()),
        }
    }

    fn record(&self, id: &str) -> Result<AgentRecord, ServerError> {
        self.store.get_agent(id)?.ok_or_else(|| not_found(id))
    }

    /// Creates an agent on `library_id` (with dynamics) and the live environment `env_id`, with
    /// a fresh graph over the environment's arena. Blocking (SQLite, files).
    pub fn create(
        &self,
        library_id: &str,
        env_id: &str,
        graph_cfg: GraphConfig,
    ) -> Result<AgentView, ServerError> {
        let rec = self.library_record(library_id)?;
        if !self.has_dynamics(&rec) {
            return Err(Self::no_dynamics(library_id));
        }
        let info = self.pool.info(env_id)?;
        let meta = crate::libraries::meta(&rec);
        if meta.gear != info.gear {
            return Err(ServerError::precondition(format!(
                "library '{library_id}' was trained with gear {} but environment '{env_id}' \
                 has gear {}; create an environment with --gear {}",
                meta.gear, info.gear, meta.gear
            )));
        }
        let low = info.layout.low.len();
        if meta.obs_dim != 0 && meta.obs_dim != low {
            return Err(ServerError::precondition(format!(
                "library '{library_id}' takes a proprioceptive state of {} values but \
                 environment '{env_id}' gives {low} (contact forces on one side only?)",
                meta.obs_dim
            )));
        }
        self.check_env_unused(env_id, None)?;
        let graph = GridGraph::for_arena(&info.arena, &graph_cfg)
            .map_err(|e| config_error(e, "graph_config_json"))?;
        let id = new_agent_id();
        let key = graph_key(&id);
        let digest = self.save_graph(&key, &graph)?;
        let now = now_ms();
        let record = AgentRecord {
            explore_pose: None,
            id: id.clone(),
            library_id: library_id.to_owned(),
            env_id: env_id.to_owned(),
            arena: info.arena.clone(),
            arena_name: info.arena_name.clone(),
            gear: info.gear,
            graph_config: graph.config().clone(),
            graph_key: key,
            graph_sha256: digest.sha256,
            counts: graph.counts(),
            position: info.start,
            explore_steps: 0,
            navigate_steps: 0,
            falls: 0,
            created_ms: now,
            updated_ms: now,
        };
        self.store.put_agent(&record)?;
        tracing::info!(agent = %id, library = library_id, env = env_id, nodes = record.counts.nodes, "agent created");
        Ok(self.view(record))
    }

    /// Points agent `id` at the live environment `env_id`, which must have the agent's arena
    /// and gear; the graph is kept. Blocking (SQLite).
    pub fn attach(&self, id: &str, env_id: &str) -> Result<AgentView, ServerError> {
        let mut record = self.record(id)?;
        if let Some(w) = lock(&self.working).get(id) {
            return Err(ServerError::precondition(format!(
                "agent '{id}' is busy: {w}; wait until that is done or cancel it"
            )));
        }
        let info = self.pool.info(env_id)?;
        self.check_env_unused(env_id, Some(id))?;
        if info.arena != record.arena || info.gear != record.gear {
            return Err(ServerError::precondition(format!(
                "environment '{env_id}' ({}, gear {}) is not the agent's arena and gear ({}, \
                 gear {}); create an environment like the agent's and attach that",
                info.arena_name, info.gear, record.arena_name, record.gear
            )));
        }
        record.env_id = env_id.to_owned();
        record.position = info.start;
        record.updated_ms = now_ms();
        self.store.put_agent(&record)?;
        tracing::info!(agent = id, env = env_id, "agent attached to an environment");
        Ok(self.view(record))
    }

    /// One agent. Blocking (SQLite).
    pub fn get(&self, id: &str) -> Result<AgentView, ServerError> {
        Ok(self.view(self.record(id)?))
    }

    /// Every agent, oldest first. Blocking (SQLite).
    pub fn list(&self) -> Result<Vec<AgentView>, ServerError> {
        Ok(self
            .store
            .list_agents()?
            .into_iter()
            .map(|r| self.view(r))
            .collect())
    }

    /// Deletes an agent's record and graph; FAILED_PRECONDITION while work runs on it.
    /// Blocking.
    pub fn delete(&self, id: &str) -> Result<(), ServerError> {
        let record = self.record(id)?;
        {
            let working = lock(&self.working);
            if let Some(what) = working.get(id) {
                return Err(ServerError::precondition(format!(
                    "agent '{id}' is busy: {what}; cancel it or wait, then delete the agent"
                )));
            }
            lock(&self.deleting).insert(id.to_owned());
        }
        let result = (|| -> Result<(), ServerError> {
            self.store.delete_agent(id)?;
            let dir = format!("{}/{id}", crate::store::agents::AGENTS);
            self.storage.delete(&dir)?;
            Ok(())
        })();
        lock(&self.deleting).remove(id);
        result?;
        tracing::info!(agent = id, library = %record.library_id, "agent deleted");
        Ok(())
    }

    fn save_graph(&self, key: &str, graph: &GridGraph) -> Result<Digest, ServerError> {
        let text = graph.to_json()?;
        self.storage.put_file(key, text.as_bytes())
    }

    /// The agent's graph from disk, after its checksum check. Blocking.
    fn load_graph(&self, record: &AgentRecord) -> Result<GridGraph, ServerError> {
        let now = self.storage.digest(&record.graph_key)?;
        match now {
            Some(d) if d.sha256 == record.graph_sha256 || record.graph_sha256.is_empty() => {}
            other => {
                let why = match other {
                    None => "is missing".to_owned(),
                    Some(_) => "does not match its recorded SHA-256".to_owned(),
                };
                return Err(ServerError::DataLoss {
                    message: format!(
                        "agent '{}': its graph {} {why}; delete the agent and create it again",
                        record.id, record.graph_key
                    ),
                });
            }
        }
        let path = self.storage.local_path(&record.graph_key)?;
        let text = std::fs::read_to_string(&path)
            .map_err(|e| ServerError::io(format!("reading {}", path.display()), e))?;
        GridGraph::from_json(&text).map_err(|e| ServerError::DataLoss {
            message: format!("agent '{}': its graph does not load: {e}", record.id),
        })
    }

    /// Saves the graph and the agent's new counters. Called on the environment's thread when
    /// work ends.
    fn persist_after_work(
        &self,
        id: &str,
        graph: &GridGraph,
        position: [f64; 2],
        update: impl FnOnce(&mut AgentRecord),
    ) -> Result<(), ServerError> {
        let mut record = self.record(id)?;
        let digest = self.save_graph(&record.graph_key, graph)?;
        record.graph_sha256 = digest.sha256;
        record.counts = graph.counts();
        record.position = position;
        update(&mut record);
        record.updated_ms = now_ms();
        self.store.put_agent(&record)
    }

    /// Checks that `record` can start work now and claims its environment for `what`.
    fn begin_work(
        self: &Arc<Self>,
        record: &AgentRecord,
        what: String,
    ) -> Result<(crate::env_pool::EnvClaim, WorkGuard), ServerError> {
        let id = &record.id;
        if self.pool.info(&record.env_id).is_err() {
            return Err(ServerError::precondition(format!(
                "agent '{id}': its environment '{}' no longer exists (environments do not \
                 survive a server restart); create one like it and attach it: hrl agent \
                 attach {id} --env ENV",
                record.env_id
            )));
        }
        {
            let mut working = lock(&self.working);
            if lock(&self.deleting).contains(id) {
                return Err(not_found(id));
            }
            if let Some(w) = working.get(id) {
                return Err(ServerError::precondition(format!(
                    "agent '{id}' is busy: {w}; wait until that is done or cancel it"
                )));
            }
            working.insert(id.clone(), what.clone());
        }
        let guard = WorkGuard {
            agents: Arc::clone(self),
            id: id.clone(),
        };
        let claim = self
            .pool
            .claim(&record.env_id, format!("agent {id} {what}"))?;
        Ok((claim, guard))
    }

    // ---- explore --------------------------------------------------------------------------

    /// Starts an exploration of `budget` steps (validated) on the agent's environment and
    /// returns its operation. Blocking (SQLite, loading the library).
    pub fn explore(
        self: &Arc<Self>,
        id: &str,
        budget: u64,
    ) -> Result<OperationRecord, ServerError> {
        let record = self.record(id)?;
        let progress = TrainingProgress {
            counters: BTreeMap::from([
                ("env_steps".to_owned(), 0.0),
                ("work_done".to_owned(), 0.0),
                ("work_total".to_owned(), budget as f64),
            ]),
            ..TrainingProgress::default()
        };
        let spec = json!({ "agent_id": id, "budget": budget }).to_string();
        self.start_explore(&record, ExploreLeg { budget, done: 0 }, |tracked| {
            tracked.start(OperationKind::Explore, spec, progress)
        })
    }

    /// Claims the agent's environment, registers the operation (`register`) and runs `leg`
    /// of an exploration on the environment's thread.
    fn start_explore(
        self: &Arc<Self>,
        record: &AgentRecord,
        leg: ExploreLeg,
        register: impl FnOnce(&crate::tracked::Registry) -> Result<Arc<Tracked>, ServerError>,
    ) -> Result<OperationRecord, ServerError> {
        let id = record.id.as_str();
        let brain = self.load_brain(&record.library_id)?;
        let graph = self.load_graph(record)?;
        let cfg = ExploreConfig {
            budget: leg.budget - leg.done,
            navigation: NavigationConfig {
                record: false,
                ..NavigationConfig::default()
            },
            ..ExploreConfig::default()
        };
        cfg.validate().map_err(|e| config_error(e, "explore"))?;
        // The claim first, so that a busy environment is an error before any record exists.
        let (claim, guard) = self.begin_work(record, "exploring".to_owned())?;
        let t = register(self.jobs.tracked())?;
        let what = format!("exploring (operation {})", t.id());
        lock(&self.working).insert(id.to_owned(), what);
        let op = t.record();
        let this = Arc::clone(self);
        let agent = id.to_owned();
        let tt = Arc::clone(&t);
        let job = Box::new(move |env: &mut AntEnv, ctx: &RunContext| {
            let work = guard;
            hrl_agent::enable_flush_denormals();
            let span = tracing::info_span!("explore", op = %tt.id(), agent = %agent);
            let _entered = span.enter();
            let outcome = this.run_explore(env, ctx, &tt, &agent, brain, graph, &cfg, leg);
            // Free the agent and its environment before watchers hear of the end.
            drop(work);
            ctx.release();
            tt.finish(outcome);
        });
        if let Err(e) = claim.run(job) {
            t.finish(Outcome::failed(ServerError::WorkerStopped {
                id: record.env_id.clone(),
            }));
            return Err(e);
        }
        Ok(op)
    }

    /// Goes on with the explorations a restart interrupted, each under its own id: a new
    /// environment like the agent's, the ant put back where the last checkpoint saw it, the
    /// graph as saved then, and the budget that was left. One that cannot go on is FAILED with
    /// what was kept. Called once at start-up, after the job manager has counted crashes.
    pub async fn restart_explorations(self: &Arc<Self>) -> Result<(), ServerError> {
        let this = Arc::clone(self);
        let ops = crate::runtime::blocking(move || this.store.unfinished_operations()).await?;
        for op in ops.into_iter().filter(|o| o.kind == OperationKind::Explore) {
            let id = op.id.clone();
            if let Err(e) = self.restart_exploration(op.clone()).await {
                let counter = |k: &str| op.progress.counters.get(k).copied().unwrap_or(0.0);
                let message = format!(
                    "interrupted by a server restart at step {} of {} and could not go on ({e}); \
                     the agent keeps the graph learnt up to step {} (saved every \
                     agents.explore_checkpoint_steps): attach an environment (hrl agent attach \
                     AGENT --env ENV) and explore again",
                    counter("env_steps"),
                    counter("work_total"),
                    counter("graph_saved_at_step"),
                );
                tracing::warn!(op = %id, "{message}");
                let this = Arc::clone(self);
                crate::runtime::blocking(move || {
                    this.jobs
                        .tracked()
                        .restart(op, "cannot go on")?
                        .finish(Outcome::failed(ServerError::precondition(message)));
                    Ok(())
                })
                .await?;
            }
        }
        Ok(())
    }

    async fn restart_exploration(self: &Arc<Self>, op: OperationRecord) -> Result<(), ServerError> {
        #[derive(Deserialize)]
        struct Spec {
            agent_id: String,
            budget: u64,
        }
        let spec: Spec = serde_json::from_str(&op.spec_json)
            .map_err(|e| ServerError::Store(format!("the stored spec: {e}")))?;
        let this = Arc::clone(self);
        let agent = spec.agent_id.clone();
        let mut record = crate::runtime::blocking(move || this.record(&agent)).await?;
        let pose = record.explore_pose.clone().ok_or_else(|| {
            ServerError::precondition("no checkpoint of the ant's pose was saved")
        })?;
        let done = op
            .progress
            .counters
            .get("graph_saved_at_step")
            .copied()
            .unwrap_or(0.0) as u64;
        let env = self
            .pool
            .create(crate::env_pool::EnvSpec {
                config: pose.env.clone(),
                arena_name: record.arena_name.clone(),
            })
            .await?;
        let env_id = env.info.id.clone();
        self.pool
            .reset(
                &env_id,
                Some(crate::env_pool::RawState {
                    qpos: pose.qpos,
                    qvel: pose.qvel,
                }),
            )
            .await?;
        record.env_id = env_id.clone();
        record.updated_ms = now_ms();
        let this = Arc::clone(self);
        crate::runtime::blocking(move || {
            this.store.put_agent(&record)?;
            let leg = ExploreLeg {
                budget: spec.budget,
                done: done.min(spec.budget),
            };
            let how = format!(
                "went on from step {} in a new environment {env_id}, with the ant where the \
                 last checkpoint saw it",
                leg.done
            );
            this.start_explore(&record, leg, |tracked| tracked.restart(op, &how))
                .map(|_| ())
        })
        .await
    }

    #[allow(clippy::too_many_arguments)]
    fn run_explore(
        &self,
        env: &mut AntEnv,
        ctx: &RunContext,
        t: &Tracked,
        id: &str,
        brain: Brain,
        graph: GridGraph,
        cfg: &ExploreConfig,
        leg: ExploreLeg,
    ) -> Outcome {
        let mut explorer = match Explorer::new(env, graph, cfg) {
            Ok(e) => e,
            Err(e) => return Outcome::failed(e),
        };
        let started = std::time::Instant::now();
        let publish = |e: &Explorer| {
            let p = e.progress();
            let g = p.graph;
            let secs = started.elapsed().as_secs_f64();
            let rate = if secs > 0.0 {
                p.env_steps as f64 / secs
            } else {
                0.0
            };
            // An upper bound: the maze may be explored before the budget is spent.
            let left = cfg.budget.saturating_sub(p.env_steps) as f64;
            let eta = (rate > 0.0 && secs >= 1.0).then(|| left / rate);
            let counters = BTreeMap::from([
                ("env_steps".to_owned(), (leg.done + p.env_steps) as f64),
                ("work_done".to_owned(), (leg.done + p.env_steps) as f64),
                ("work_total".to_owned(), leg.budget as f64),
                ("nodes".to_owned(), g.nodes as f64),
                ("nodes_visited".to_owned(), g.visited as f64),
                ("edges_known".to_owned(), (g.feasible + g.blocked) as f64),
                ("edges_feasible".to_owned(), g.feasible as f64),
                ("edges_blocked".to_owned(), g.blocked as f64),
                ("falls".to_owned(), p.falls as f64),
                ("frontier".to_owned(), p.frontier as f64),
                ("targets_reached".to_owned(), p.targets_reached as f64),
                ("failed_attempts".to_owned(), p.failed_attempts as f64),
                ("x".to_owned(), p.position[0]),
                ("y".to_owned(), p.position[1]),
            ]);
            t.update(|r| {
                r.progress.env_steps_per_sec = rate;
                r.progress.eta_seconds = eta;
                // Merged, not replaced: checkpoints set graph_saved_at_step.
                r.progress.counters.extend(counters);
            });
            lock(&self.positions).insert(id.to_owned(), p.position);
        };
        publish(&explorer);
        let mut stop: Option<&'static str> = None;
        let mut error: Option<ServerError> = None;
        // What the agent's record holds of this exploration: each checkpoint adds what the
        // exploration did since the one before.
        // A checkpoint also saves where the ant is, for a restart to go on from (`going_on`);
        // the last one clears it.
        let mut saved = (0_u64, 0_u64);
        let mut checkpoint =
            |explorer: &Explorer, env: &AntEnv, going_on: bool| -> Result<(), ServerError> {
                let p = explorer.progress();
                self.persist_after_work(id, explorer.graph(), p.position, |r| {
                    r.explore_steps += p.env_steps - saved.0;
                    r.falls += p.falls - saved.1;
                    r.explore_pose = going_on.then(|| SavedPose {
                        env: env.config().clone(),
                        qpos: env.qpos().to_vec(),
                        qvel: env.qvel().to_vec(),
                    });
                })?;
                saved = (p.env_steps, p.falls);
                t.update(|r| {
                    r.progress.counters.insert(
                        "graph_saved_at_step".to_owned(),
                        (leg.done + p.env_steps) as f64,
                    );
                });
                Ok(())
            };
        let every = self.cfg.explore_checkpoint_steps.max(1);
        while !explorer.is_done() {
            if t.is_cancelled() {
                stop = Some("cancelled by request");
                break;
            }
            if ctx.stopping() || t.is_stopping() {
                stop = Some(SHUTTING_DOWN);
                break;
            }
            if let Err(e) = explorer.step(env, &brain.library, &brain.dynamics) {
                error = Some(e.into());
                break;
            }
            if explorer.steps() % 100 == 0 {
                publish(&explorer);
            }
            if explorer.steps() % every == 0
                && let Err(e) = checkpoint(&explorer, env, true)
            {
                error = Some(e);
                break;
            }
        }
        publish(&explorer);
        let p = explorer.progress();
        if p.status == ExploreStatus::Explored {
            // Done before the budget ran out: all the work there was is done.
            t.update(|r| {
                let total = r
                    .progress
                    .counters
                    .get("work_total")
                    .copied()
                    .unwrap_or(0.0);
                r.progress.counters.insert("work_done".to_owned(), total);
            });
        }
        // A stop for shutdown leaves the pose, so that the next start goes on from here.
        let saved = checkpoint(&explorer, env, stop == Some(SHUTTING_DOWN));
        let status = match p.status {
            ExploreStatus::Running => "stopped",
            ExploreStatus::Explored => "explored",
            ExploreStatus::BudgetExhausted => "budget_exhausted",
        };
        let result = json!({
            "agent_id": id,
            "status": status,
            "env_steps": p.env_steps,
            "falls": p.falls,
            "nodes_visited": p.graph.visited,
            "edges_feasible": p.graph.feasible,
            "edges_blocked": p.graph.blocked,
            "targets_reached": p.targets_reached,
            "failed_attempts": p.failed_attempts,
            "position": p.position,
        })
        .to_string();
        if let Err(e) = saved {
            return Outcome::failed(e);
        }
        match (error, stop) {
            (Some(e), _) => Outcome::failed(e),
            (None, Some(SHUTTING_DOWN)) => Outcome::Interrupted {
                note: format!(
                    "the server stopped at step {}; the graph is saved and the next start goes \
                     on from here",
                    leg.done + p.env_steps
                ),
            },
            (None, Some(why)) => Outcome::Cancelled {
                result: Some(result),
                reason: format!("{why}; the graph learnt so far is saved"),
            },
            (None, None) => Outcome::Succeeded { result },
        }
    }

    // ---- graph ----------------------------------------------------------------------------

    /// The agent's saved graph with the ant's position and an SVG picture.
    pub async fn graph(self: &Arc<Self>, id: &str) -> Result<GraphView, ServerError> {
        let (view, graph) = {
            let this = Arc::clone(self);
            let id = id.to_owned();
            crate::runtime::blocking(move || {
                let view = this.get(&id)?;
                let graph = this.load_graph(&view.record)?;
                Ok((view, graph))
            })
            .await?
        };
        let mut position = view.record.position;
        if let Some(p) = lock(&self.positions).get(id) {
            position = *p;
        } else if view.env_live && view.busy_with.is_none() {
            // Live position when the environment can answer now; the last known one otherwise.
            if let Ok(s) = self.pool.state(&view.record.env_id).await {
                position = xy(&s.observation.mid);
            }
        }
        let svg = picture(&view.record, &graph, &[position], &[]);
        Ok(GraphView {
            agent: view,
            graph,
            position,
            svg,
        })
    }

    // ---- navigate -------------------------------------------------------------------------

    /// Starts a navigation and returns its event stream (a bounded channel: the work waits for
    /// a slow reader and stops when the receiver is dropped). Blocking (loading the library).
    pub fn navigate(
        self: &Arc<Self>,
        id: &str,
        params: NavigateParams,
    ) -> Result<mpsc::Receiver<Result<NavEvent, ServerError>>, ServerError> {
        let record = self.record(id)?;
        let brain = self.load_brain(&record.library_id)?;
        let graph = self.load_graph(&record)?;
        if !params.direct && !graph.covers(params.goal) {
            let o = graph.origin();
            let s = graph.shape();
            let sp = graph.spacing();
            let far = [
                o[0] + (s[0].saturating_sub(1)) as f64 * sp[0],
                o[1] + (s[1].saturating_sub(1)) as f64 * sp[1],
            ];
            return Err(ServerError::invalid(
                "goal",
                format!(
                    "({}, {}) lies outside the agent's graph (nodes from ({}, {}) to ({}, {})); \
                     pick a goal inside it, or set direct to go straight with the mid level",
                    params.goal[0], params.goal[1], o[0], o[1], far[0], far[1]
                ),
            ));
        }
        let (claim, guard) = self.begin_work(&record, "navigating".to_owned())?;
        let (tx, rx) = mpsc::channel(256);
        let this = Arc::clone(self);
        let agent = id.to_owned();
        let job = Box::new(move |env: &mut AntEnv, ctx: &RunContext| {
            let work = guard;
            hrl_agent::enable_flush_denormals();
            let span = tracing::info_span!("navigate", agent = %agent, goal = ?params.goal, direct = params.direct);
            let _entered = span.enter();
            let result = this.run_navigate(env, ctx, &agent, &brain, graph, params, &tx);
            // Free the agent and its environment before the caller hears of the end.
            drop(work);
            ctx.release();
            let last = match result {
                Ok(Some(summary)) => Ok(NavEvent::Done(summary)),
                Ok(None) => return,
                Err(e) => {
                    tracing::warn!(error = %e, "navigation failed");
                    Err(e)
                }
            };
            let _ = tx.blocking_send(last);
        });
        claim.run(job)?;
        Ok(rx)
    }

    #[allow(clippy::too_many_arguments)]
    fn run_navigate(
        &self,
        env: &mut AntEnv,
        ctx: &RunContext,
        id: &str,
        brain: &Brain,
        graph: GridGraph,
        params: NavigateParams,
        tx: &mpsc::Sender<Result<NavEvent, ServerError>>,
    ) -> Result<Option<NavSummary>, ServerError> {
        let names: Vec<String> = brain
            .library
            .manifest()
            .behaviours
            .iter()
            .map(|b| b.name.clone())
            .collect();
        let nav = NavigationConfig {
            record: false,
            ..NavigationConfig::default()
        };
        let send = |record: StepRecord| -> bool {
            let behaviour_name = names.get(record.behaviour).cloned().unwrap_or_default();
            tx.blocking_send(Ok(NavEvent::Step(NavStep {
                record,
                behaviour_name,
            })))
            .is_ok()
        };
        let mut gone = false;
        let late = || params.deadline.is_some_and(|d| Instant::now() >= d);
        let mut path = vec![xy(&env.observation().mid)];
        let mut send = |record: StepRecord| -> bool {
            let at = xy(&record.position);
            path.push(at);
            lock(&self.positions).insert(id.to_owned(), at);
            send(record)
        };
        let (mut summary, graph) = if params.direct {
            let mut n = Navigator::new(env, &params.goal, params.max_steps, &nav)?;
            while !n.is_done() && !ctx.stopping() && !late() {
                let r = n.step(env, &brain.library, &brain.dynamics)?;
                if !send(r) {
                    gone = true;
                    break;
                }
            }
            let r = n.finish();
            let status = match r.status {
                NavigationStatus::Reached => "reached",
                NavigationStatus::BudgetExhausted | NavigationStatus::Running => "budget_exhausted",
            };
            let s = NavSummary {
                status,
                reached: r.reached,
                steps: r.steps,
                falls: r.falls,
                final_distance: r.final_distance,
                final_position: xy(&r.final_position),
                goal: params.goal,
                plans: 0,
                blocked_edges: 0,
                svg: String::new(),
            };
            (s, graph)
        } else {
            let cfg = FollowConfig {
                budget: params.max_steps,
                navigation: nav,
                ..FollowConfig::default()
            };
            let mut f = PathFollower::new(env, graph, params.goal, &cfg)?;
            while !f.is_done() && !ctx.stopping() && !late() {
                let step = f.step(env, &brain.library, &brain.dynamics)?;
                if !send(step.record) {
                    gone = true;
                    break;
                }
            }
            let (r, graph) = f.finish();
            let status = match r.status {
                FollowStatus::Reached => "reached",
                FollowStatus::Unreachable => "unreachable",
                FollowStatus::BudgetExhausted | FollowStatus::Running => "budget_exhausted",
            };
            let s = NavSummary {
                status,
                reached: r.reached,
                steps: r.steps,
                falls: r.falls,
                final_distance: r.final_distance,
                final_position: r.final_position,
                goal: params.goal,
                plans: u32::try_from(r.plans.len()).unwrap_or(u32::MAX),
                blocked_edges: u32::try_from(r.blocked.len()).unwrap_or(u32::MAX),
                svg: String::new(),
            };
            (s, graph)
        };
        self.persist_after_work(id, &graph, summary.final_position, |r| {
            r.navigate_steps += summary.steps;
            r.falls += summary.falls;
        })?;
        let record = self.record(id)?;
        summary.svg = picture(&record, &graph, &thin(&path), &[params.goal]);
        if gone {
            tracing::info!(
                steps = summary.steps,
                "the caller went away; navigation stopped"
            );
            return Ok(None);
        }
        if ctx.stopping() {
            return Err(ServerError::ShuttingDown);
        }
        if summary.status == "budget_exhausted" && summary.steps < params.max_steps && late() {
            return Err(ServerError::DeadlineExceeded {
                message: format!(
                    "agent '{id}': the call's deadline passed after {} of at most {} navigation \
                     steps; the ant stays where it got to and the graph is saved; ask for fewer \
                     steps or a longer deadline",
                    summary.steps, params.max_steps
                ),
            });
        }
        tracing::info!(
            status = summary.status,
            steps = summary.steps,
            final_distance = summary.final_distance,
            "navigation finished"
        );
        Ok(Some(summary))
    }
}

/// Most trajectory points drawn in a picture.
const MAX_PICTURE_POINTS: usize = 4000;

/// Every k-th point of `path` (and its last), at most [`MAX_PICTURE_POINTS`].
fn thin(path: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let k = path.len().div_ceil(MAX_PICTURE_POINTS).max(1);
    let mut out: Vec<[f64; 2]> = path.iter().step_by(k).copied().collect();
    if let Some(&last) = path.last()
        && out.last() != Some(&last)
    {
        out.push(last);
    }
    out
}

/// An SVG picture of the agent's arena, graph, a trajectory and goals.
pub fn picture(
    record: &AgentRecord,
    graph: &GridGraph,
    trajectory: &[[f64; 2]],
    goals: &[[f64; 2]],
) -> String {
    hrl_agent::render_svg(&hrl_agent::Picture {
        walls: record.arena.walls(),
        graph: Some(graph),
        trajectory,
        goals,
        title: format!("agent {} ({})", record.id, record.arena_name),
    })
}

/// Copies every library directory under `dirs` that the store lacks into the data dir and
/// records it under its directory name; returns the ids imported. A directory that does not
/// exist is skipped; a library that does not load is logged and skipped (start-up goes on).
/// Blocking; run at start-up after [`crate::store::verify_artefacts`].
pub fn import_libraries(
    store: &Store,
    storage: &dyn ArtefactStorage,
    dirs: &[PathBuf],
) -> Result<Vec<String>, ServerError> {
    let mut imported = Vec::new();
    for dir in dirs {
        let entries = match std::fs::read_dir(dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                tracing::debug!(dir = %dir.display(), "no library import directory");
                continue;
            }
            Err(e) => {
                return Err(ServerError::io(
                    format!("listing {} (libraries.import_dirs)", dir.display()),
                    e,
                ));
            }
        };
        let mut paths: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join(MANIFEST_FILE).is_file())
            .collect();
        paths.sort();
        for src in paths {
            let Some(id) = src.file_name().and_then(|n| n.to_str()).map(str::to_owned) else {
                continue;
            };
            if store.get_artefact(&id)?.is_some() {
                continue;
            }
            match import_one(store, storage, &src, &id) {
                Ok(()) => {
                    tracing::info!(library = %id, from = %src.display(), "library imported");
                    imported.push(id);
                }
                Err(e) => {
                    tracing::warn!(library = %id, from = %src.display(), error = %e, "library not imported");
                }
            }
        }
    }
    Ok(imported)
}

fn copy_tree(from: &Path, to: &Path) -> Result<(), ServerError> {
    let io = |what: String| move |e: std::io::Error| ServerError::io(what, e);
    std::fs::create_dir_all(to).map_err(io(format!("creating {}", to.display())))?;
    for e in std::fs::read_dir(from).map_err(io(format!("listing {}", from.display())))? {
        let e = e.map_err(io(format!("listing {}", from.display())))?;
        let kind = e
            .file_type()
            .map_err(io(format!("reading {}", e.path().display())))?;
        let name = e.file_name();
        if name.to_string_lossy().starts_with('.') {
            continue;
        }
        let dest = to.join(&name);
        if kind.is_dir() {
            copy_tree(&e.path(), &dest)?;
        } else if kind.is_file() {
            std::fs::copy(e.path(), &dest)
                .map_err(io(format!("copying {}", e.path().display())))?;
        }
    }
    Ok(())
}

fn import_one(
    store: &Store,
    storage: &dyn ArtefactStorage,
    src: &Path,
    id: &str,
) -> Result<(), ServerError> {
    let key = library_key(id);
    let staged = storage.staging_dir(&key)?;
    copy_tree(src, &staged)?;
    // Verified like any artefact: it must load (its own format checks), dynamics too.
    let library = BehaviourLibrary::load(&staged)?;
    let dyn_dir = staged.join(DYNAMICS_DIR);
    if dyn_dir.exists() {
        let d = DynamicsSet::load(&dyn_dir)?;
        if d.len() != library.len() {
            return Err(ServerError::precondition(format!(
                "{}: {} behaviours but {} dynamics models",
                src.display(),
                library.len(),
                d.len()
            )));
        }
    }
    let digest = storage.put_dir(&key, &staged)?;
    let mut meta = serde_json::to_value(library_meta(library.manifest()))
        .map_err(|e| ServerError::Store(format!("serialising library meta: {e}")))?;
    if let Some(obj) = meta.as_object_mut() {
        obj.insert(
            "imported_from".to_owned(),
            json!(src.to_string_lossy().into_owned()),
        );
    }
    store.put_artefact(&ArtefactRecord {
        id: id.to_owned(),
        kind: ArtefactKind::Library,
        path: key,
        digest,
        meta,
        state: ArtefactState::Ok,
        state_reason: String::new(),
        created_ms: now_ms(),
        operation_id: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_overrides_name_the_field() {
        let e = dynamics_config(r#"{"epochs": "x"}"#)
            .err()
            .map(|e| e.to_string());
        assert!(
            e.as_deref()
                .is_some_and(|m| m.starts_with("config_json.epochs")),
            "{e:?}"
        );
        let e = dynamics_config(r#"{"nope": 1}"#)
            .err()
            .map(|e| e.to_string());
        assert!(e.as_deref().is_some_and(|m| m.contains("nope")), "{e:?}");
        assert_eq!(dynamics_config("").ok(), Some(DynamicsConfig::default()));
        let e = graph_config(r#"{"threshold": -1}"#)
            .err()
            .map(|e| e.to_string());
        assert!(
            e.as_deref()
                .is_some_and(|m| m.starts_with("graph_config_json.threshold")),
            "{e:?}"
        );
    }

    #[test]
    fn pictures_keep_at_most_a_few_thousand_points() {
        let path: Vec<[f64; 2]> = (0..100_001).map(|i| [f64::from(i), 0.0]).collect();
        let t = thin(&path);
        assert!(t.len() <= MAX_PICTURE_POINTS + 1, "{}", t.len());
        assert_eq!(t.first(), path.first());
        assert_eq!(t.last(), path.last());
        assert_eq!(thin(&path[..10]).len(), 10);
    }

    #[test]
    fn import_skips_missing_dirs_and_bad_libraries() -> Result<(), ServerError> {
        let dir = tempfile::tempdir().map_err(|e| ServerError::io("tempdir", e))?;
        let store = Store::open(&dir.path().join(crate::store::DATABASE_FILE))?;
        let storage = crate::store::LocalDirStorage::new(&dir.path().join("data"))?;
        let src = dir.path().join("import");
        let bad = src.join("broken");
        std::fs::create_dir_all(&bad).map_err(|e| ServerError::io("mkdir", e))?;
        std::fs::write(bad.join(MANIFEST_FILE), b"{}").map_err(|e| ServerError::io("write", e))?;
        let got = import_libraries(&store, &storage, &[dir.path().join("does-not-exist"), src])?;
        assert!(got.is_empty());
        assert!(store.get_artefact("broken")?.is_none());
        Ok(())
    }
}
