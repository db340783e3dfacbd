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
    ExploreStatus, Explorer, FollowConfig, FollowStatus, GraphConfig, GridGraph, MidTrajectory,
    MpcConfig, NavigationConfig, NavigationStatus, Navigator, PathFollower, StepRecord,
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
    ArtefactKind, ArtefactRecord, ArtefactState, ArtefactStorage, Digest, FileDigest, LibraryMeta,
    Store, library_key,
};
use crate::tracked::Tracked;
use crate::videos::{VideoFilter, VideoSpec, VideoSubject, VideoView, Videos};

/// The mid level of the agent RPCs: ours, as in the tasks (the uniform sampler keeps its last
/// best sequence), without per-step records.
fn navigation_config() -> NavigationConfig {
    NavigationConfig {
        record: false,
        mpc: MpcConfig {
            warm_start: true,
            ..MpcConfig::default()
        },
        ..NavigationConfig::default()
    }
}

mod dynamics;
mod explore;
mod import;
mod navigate;
mod videos;

pub use import::import_libraries;
pub use navigate::{NavEvent, NavStep, NavSummary, NavigateParams};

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
    /// Most frames one video may have (an exploration's or a navigation's steps / stride + 1);
    /// a video is held in memory until it is saved, about 4 MB per 1,000 frames at 480×480.
    pub max_video_frames: u64,
}

impl Default for AgentsConfig {
    fn default() -> Self {
        Self {
            default_explore_budget: 20_000,
            max_explore_budget: 1_000_000,
            default_navigate_steps: 2_000,
            max_navigate_steps: 100_000,
            explore_checkpoint_steps: 1000,
            max_video_frames: 10_000,
        }
    }
}

/// Why an exploration stopped when the server did.
const SHUTTING_DOWN: &str = "the server is shutting down";

/// The part of an exploration one run does: `done` of `budget` steps were done before (by the
/// run a restart interrupted), and the video it records.
#[derive(Debug, Clone)]
struct ExploreLeg {
    budget: u64,
    done: u64,
    video: Option<VideoSpec>,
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
    videos: Arc<Videos>,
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
        videos: Arc<Videos>,
        cfg: AgentsConfig,
    ) -> Self {
        Self {
            store,
            storage,
            libraries,
            pool,
            jobs,
            videos,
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

    /// The videos of explorations, navigations and batch runs.
    pub fn videos(&self) -> &Videos {
        &self.videos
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

    /// The environments agents are attached to: they stay while their agent does, however
    /// long nobody calls on them. Blocking (SQLite).
    pub fn attached_environments(&self) -> Result<std::collections::HashSet<String>, ServerError> {
        Ok(self
            .store
            .list_agents()?
            .into_iter()
            .map(|a| a.env_id)
            .collect())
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
            self.videos.delete_all(VideoFilter {
                agent: Some(id),
                ..VideoFilter::default()
            })?;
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
}
