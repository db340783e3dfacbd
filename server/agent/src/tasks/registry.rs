//! The paper's experiments by name: [`TaskName`], a run's [`TaskSpec`] (task, seed, config
//! overrides), what a run reports while it goes ([`TaskProgress`] to a [`TaskObserver`], which
//! can cancel it) and what it returns ([`TaskResult`]).
//!
//! [`run_task`] runs a spec on the real MuJoCo Ant with a trained [`BehaviourLibrary`];
//! [`run_task_with`] runs it in any [`Environment`] with any [`BehaviourPolicies`] (the tests'
//! point mass). The ant is never reset or teleported during a maze or waypoint task: every
//! phase starts where the last one ended, and falls are recovered in place by the environment
//! (and counted). Only free space starts each episode from rest at the origin, as the paper's
//! (DADS's) free-space evaluation does.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;
use std::time::Instant;

use hrl_sim::{AntEnv, Arena, EnvConfig, Gear};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::error::{AgentError, Result};
use crate::low::library::BehaviourLibrary;
use crate::mid::dynamics::DynamicsSet;
use crate::mid::environment::{BehaviourPolicies, Environment};
use crate::mid::mpc::{MpcConfig, Sampler};
use crate::mid::navigation::NavigationConfig;
use crate::seeds::seed_for;
use crate::tasks::free_space::{FreeSpaceConfig, free_space_observed};
use crate::tasks::maze::{AntMazeConfig, CrossFixedConfig, MazeConfig, RandomGoalConfig};
use crate::tasks::run::Run;
use crate::tasks::waypoints::WaypointsConfig;
use crate::top::explore::ExploreConfig;
use crate::top::graph::{GraphConfig, GridBounds, GridGraph};
use crate::top::planner::FollowConfig;

/// The experiments of the paper's section 5 (DESIGN.md §3), plus `maze` for any user map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskName {
    /// Reach x-y goals uniform in `[-15, 15]²` in free space; normalised distance (paper 0.49).
    FreeSpace,
    /// Free space explored within `[-8, 8]²`, five waypoints in order, reward only for the next.
    Waypoints,
    /// Cross maze, one fixed goal (12, 0) found by exploring with a sparse reward.
    CrossFixed,
    /// Cross maze explored reward-free, then one of its 3 goals per episode.
    CrossRandom,
    /// Skull maze explored reward-free, then one of its 4 goals per episode.
    SkullRandom,
    /// Complex maze (gear 30) explored reward-free, then a free cell revealed as the goal.
    Complex,
    /// D4RL's antmaze-umaze: explored reward-free, then its goal from its start (700 steps).
    AntmazeUmaze,
    /// D4RL's antmaze-medium: explored reward-free, then its goal from its start (1000 steps).
    AntmazeMedium,
    /// D4RL's antmaze-large: explored reward-free, then its goal from its start (1000 steps).
    AntmazeLarge,
    /// A user map (overrides `map`, `scale`, `goals`) run like the random-goal mazes.
    Maze,
}

const ALL_TASKS: [TaskName; 10] = [
    TaskName::FreeSpace,
    TaskName::Waypoints,
    TaskName::CrossFixed,
    TaskName::CrossRandom,
    TaskName::SkullRandom,
    TaskName::Complex,
    TaskName::AntmazeUmaze,
    TaskName::AntmazeMedium,
    TaskName::AntmazeLarge,
    TaskName::Maze,
];

impl TaskName {
    /// Every task, in the paper's order.
    pub fn all() -> &'static [TaskName] {
        &ALL_TASKS
    }

    /// The snake_case name (`"free_space"`, `"cross_random"`, ...), as in JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            TaskName::FreeSpace => "free_space",
            TaskName::Waypoints => "waypoints",
            TaskName::CrossFixed => "cross_fixed",
            TaskName::CrossRandom => "cross_random",
            TaskName::SkullRandom => "skull_random",
            TaskName::Complex => "complex",
            TaskName::AntmazeUmaze => "antmaze_umaze",
            TaskName::AntmazeMedium => "antmaze_medium",
            TaskName::AntmazeLarge => "antmaze_large",
            TaskName::Maze => "maze",
        }
    }

    /// The paper's motor gear for the task: 30 for waypoints and the complex maze, else 150.
    pub fn gear(self) -> u32 {
        match self {
            TaskName::Waypoints | TaskName::Complex => 30,
            _ => 150,
        }
    }

    /// One line on what the task is and what it measures.
    pub fn description(self) -> &'static str {
        match self {
            TaskName::FreeSpace => {
                "free arena, gear 150: x-y goals uniform in [-15,15]^2, T = 200 steps; metric \
                 normalised distance (paper 0.49 (0.17))"
            }
            TaskName::Waypoints => {
                "free arena explored within [-8,8]^2, gear 30: waypoints (5,0) (5,5) (-5,5) \
                 (-5,0) (5,0), reward only for the next within 1.0; waypoints reached vs steps"
            }
            TaskName::CrossFixed => {
                "cross maze, gear 150: one fixed goal (12,0), sparse reward; explore until found, \
                 then go there; success vs steps"
            }
            TaskName::CrossRandom => {
                "cross maze, gear 150: explore reward-free, then one of 3 goals per episode; \
                 explore steps, goal steps, success"
            }
            TaskName::SkullRandom => {
                "skull maze, gear 150: explore reward-free, then one of its 4 goal cells per \
                 episode; explore steps, goal steps, success"
            }
            TaskName::Complex => {
                "complex maze, gear 30: explore reward-free, then a free cell revealed as the \
                 goal; explore steps, goal steps"
            }
            TaskName::AntmazeUmaze => {
                "D4RL antmaze-umaze (5x5 map, 4 m cells), gear 150: explore reward-free, then \
                 D4RL's goal from its start; success within 0.5 m in 700 steps beside ours"
            }
            TaskName::AntmazeMedium => {
                "D4RL antmaze-medium (8x8 map, 4 m cells), gear 150: explore reward-free, then \
                 D4RL's goal from its start; success within 0.5 m in 1000 steps beside ours"
            }
            TaskName::AntmazeLarge => {
                "D4RL antmaze-large (9x12 map, 4 m cells), gear 150: explore reward-free, then \
                 D4RL's goal from its start; success within 0.5 m in 1000 steps beside ours"
            }
            TaskName::Maze => {
                "user map (overrides map, scale, goals): explore reward-free, then goals in turn"
            }
        }
    }
}

impl fmt::Display for TaskName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for TaskName {
    type Err = AgentError;

    fn from_str(s: &str) -> Result<Self> {
        ALL_TASKS
            .iter()
            .copied()
            .find(|t| t.as_str() == s)
            .ok_or_else(|| AgentError::BadInput {
                field: "task",
                expected: format!(
                    "one of {}",
                    ALL_TASKS
                        .iter()
                        .map(|t| t.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                got: format!("{s:?}"),
            })
    }
}

/// One run of one task. `overrides` is merged as JSON over the task's default config (e.g.
/// `{"explore_budget": 20000, "sampler": "exhaustive", "episodes": 3}`); an unknown key is
/// [`AgentError::InvalidConfig`] naming it. `Maze` takes its map from overrides (`{"map":
/// ["1111", "1r01", ...], "scale": 4.0, "goals": [[x, y], ...]}`), so any user map works.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    /// Which experiment.
    pub task: TaskName,
    /// Seeds the environment's start noise, the MPC sampler and the goal draws.
    pub seed: u64,
    /// Top-level keys of the task's config to replace (a key's whole value is replaced).
    #[serde(default)]
    pub overrides: Map<String, Value>,
}

impl TaskSpec {
    /// The task with its default (paper) config.
    pub fn new(task: TaskName, seed: u64) -> Self {
        Self {
            task,
            seed,
            overrides: Map::new(),
        }
    }

    /// The spec with `key` overridden by `value`.
    pub fn with_override(mut self, key: &str, value: impl Into<Value>) -> Self {
        self.overrides.insert(key.to_owned(), value.into());
        self
    }

    /// Cheap check: resolves the overrides, checks every range and builds the arena (no
    /// MuJoCo model is compiled).
    pub fn validate(&self) -> Result<()> {
        let cfg = self.config()?;
        let arena = cfg.arena()?;
        // Goal candidates are checked against the arena and its grid.
        match &cfg {
            TaskConfig::CrossRandom(c) | TaskConfig::SkullRandom(c) | TaskConfig::Complex(c) => {
                c.resolve(self.task, &arena)?;
            }
            TaskConfig::Maze(c) => {
                c.resolve()?;
            }
            TaskConfig::AntmazeUmaze(c)
            | TaskConfig::AntmazeMedium(c)
            | TaskConfig::AntmazeLarge(c) => {
                c.resolve(&arena)?;
            }
            TaskConfig::FreeSpace(_) | TaskConfig::Waypoints(_) | TaskConfig::CrossFixed(_) => {}
        }
        Ok(())
    }

    /// The task's config: its defaults with the overrides merged in, validated.
    pub fn config(&self) -> Result<TaskConfig> {
        let cfg = match self.task {
            TaskName::FreeSpace => TaskConfig::FreeSpace(merge(self.task, &self.overrides)?),
            TaskName::Waypoints => TaskConfig::Waypoints(merge(self.task, &self.overrides)?),
            TaskName::CrossFixed => TaskConfig::CrossFixed(merge(self.task, &self.overrides)?),
            TaskName::CrossRandom => TaskConfig::CrossRandom(merge_random(self)?),
            TaskName::SkullRandom => TaskConfig::SkullRandom(merge_random(self)?),
            TaskName::Complex => TaskConfig::Complex(merge_random(self)?),
            TaskName::AntmazeUmaze => TaskConfig::AntmazeUmaze(merge_antmaze(self)?),
            TaskName::AntmazeMedium => TaskConfig::AntmazeMedium(merge_antmaze(self)?),
            TaskName::AntmazeLarge => TaskConfig::AntmazeLarge(merge_antmaze(self)?),
            TaskName::Maze => TaskConfig::Maze(merge(self.task, &self.overrides)?),
        };
        cfg.validate()?;
        Ok(cfg)
    }

    /// The resolved config as JSON (every key with its value), for APIs that show it.
    pub fn config_json(&self) -> Result<Value> {
        self.config()?.to_json()
    }

    /// The arena the task runs in.
    pub fn arena(&self) -> Result<Arena> {
        self.config()?.arena()
    }
}

fn merge_random(spec: &TaskSpec) -> Result<RandomGoalConfig> {
    let defaults = RandomGoalConfig::for_task(spec.task);
    merge_over(defaults, spec.task, &spec.overrides)
}

fn merge_antmaze(spec: &TaskSpec) -> Result<AntMazeConfig> {
    merge_over(
        AntMazeConfig::for_task(spec.task),
        spec.task,
        &spec.overrides,
    )
}

fn merge<T>(task: TaskName, overrides: &Map<String, Value>) -> Result<T>
where
    T: Default + Serialize + serde::de::DeserializeOwned,
{
    merge_over(T::default(), task, overrides)
}

/// The override key that selects a preset of settings (`"paper"` or `"ours"`).
pub const PRESET_KEY: &str = "preset";

/// The settings where the paper's planner and MPC differ from ours (`"preset": "paper"`):
/// an MPC that scores K fresh samples only, shortest paths without a turn or wall cost, subgoals at
/// the next node without corner cutting, feasible edges only, and an exploration that blocks
/// every edge a leg fails on and never gives a target up. Keys a task does not have are
/// skipped.
pub fn paper_preset() -> [(&'static str, Value); 8] {
    [
        ("mpc_warm_start", Value::from(false)),
        ("keep_crossed_edges", Value::from(false)),
        ("turn_cost", Value::from(0.0)),
        ("wall_cost", Value::from(0.0)),
        ("lookahead", Value::from(0)),
        ("sight", Value::from(0)),
        ("unknown_edge_cost", Value::Null),
        ("max_target_attempts", Value::from(0)),
    ]
}

/// Merges `overrides` over `defaults` key by key. An unknown key, or a value of the wrong
/// type, is an error naming the key. `"preset": "paper"` first applies [`paper_preset`]
/// (explicit overrides still win); `"preset": "ours"` is the defaults.
fn merge_over<T>(defaults: T, task: TaskName, overrides: &Map<String, Value>) -> Result<T>
where
    T: Serialize + serde::de::DeserializeOwned,
{
    let bad = |reason: String| AgentError::InvalidConfig {
        field: "overrides",
        reason,
    };
    let Value::Object(mut base) =
        serde_json::to_value(&defaults).map_err(|e| bad(format!("defaults: {e}")))?
    else {
        return Err(bad("a task config serialises as a JSON object".into()));
    };
    match overrides.get(PRESET_KEY).map(|v| (v, v.as_str())) {
        None | Some((_, Some("ours"))) => {}
        Some((_, Some("paper"))) => {
            for (key, value) in paper_preset() {
                if base.contains_key(key) {
                    base.insert(key.to_owned(), value);
                }
            }
        }
        Some((v, _)) => {
            return Err(bad(format!(
                "`{PRESET_KEY}` must be \"paper\" or \"ours\", got {v}"
            )));
        }
    }
    for (key, value) in overrides.iter().filter(|(k, _)| *k != PRESET_KEY) {
        if !base.contains_key(key) {
            let known: Vec<&str> = std::iter::once(PRESET_KEY)
                .chain(base.keys().map(String::as_str))
                .collect();
            return Err(bad(format!(
                "unknown key `{key}` for task {task}; known keys: {}",
                known.join(", ")
            )));
        }
        // One key at a time over the defaults, so that a type error names its key.
        let mut trial = base.clone();
        trial.insert(key.clone(), value.clone());
        if let Err(e) = serde_json::from_value::<T>(Value::Object(trial)) {
            return Err(bad(format!("`{key}` for task {task}: {e}")));
        }
        base.insert(key.clone(), value.clone());
    }
    serde_json::from_value(Value::Object(base)).map_err(|e| bad(format!("task {task}: {e}")))
}

/// A task's resolved config (defaults with the overrides merged in).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum TaskConfig {
    /// [`TaskName::FreeSpace`].
    FreeSpace(FreeSpaceTaskConfig),
    /// [`TaskName::Waypoints`].
    Waypoints(WaypointsConfig),
    /// [`TaskName::CrossFixed`].
    CrossFixed(CrossFixedConfig),
    /// [`TaskName::CrossRandom`].
    CrossRandom(RandomGoalConfig),
    /// [`TaskName::SkullRandom`].
    SkullRandom(RandomGoalConfig),
    /// [`TaskName::Complex`].
    Complex(RandomGoalConfig),
    /// [`TaskName::AntmazeUmaze`].
    AntmazeUmaze(AntMazeConfig),
    /// [`TaskName::AntmazeMedium`].
    AntmazeMedium(AntMazeConfig),
    /// [`TaskName::AntmazeLarge`].
    AntmazeLarge(AntMazeConfig),
    /// [`TaskName::Maze`].
    Maze(MazeConfig),
}

impl TaskConfig {
    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        match self {
            TaskConfig::FreeSpace(c) => c.validate(),
            TaskConfig::Waypoints(c) => c.validate(),
            TaskConfig::CrossFixed(c) => c.validate(),
            TaskConfig::CrossRandom(c) | TaskConfig::SkullRandom(c) | TaskConfig::Complex(c) => {
                c.validate()
            }
            TaskConfig::AntmazeUmaze(c)
            | TaskConfig::AntmazeMedium(c)
            | TaskConfig::AntmazeLarge(c) => c.validate(),
            TaskConfig::Maze(c) => c.validate(),
        }
    }

    /// The motor gear the task runs at.
    pub fn gear(&self) -> u32 {
        match self {
            TaskConfig::FreeSpace(c) => c.gear,
            TaskConfig::Waypoints(c) => c.gear,
            TaskConfig::CrossFixed(c) => c.gear,
            TaskConfig::CrossRandom(c) | TaskConfig::SkullRandom(c) | TaskConfig::Complex(c) => {
                c.gear
            }
            TaskConfig::AntmazeUmaze(c)
            | TaskConfig::AntmazeMedium(c)
            | TaskConfig::AntmazeLarge(c) => c.gear,
            TaskConfig::Maze(c) => c.gear,
        }
    }

    /// The arena the task runs in.
    pub fn arena(&self) -> Result<Arena> {
        Ok(match self {
            TaskConfig::FreeSpace(_) | TaskConfig::Waypoints(_) => Arena::Free,
            TaskConfig::CrossFixed(_) | TaskConfig::CrossRandom(_) => Arena::builtin("cross")?,
            TaskConfig::SkullRandom(_) => Arena::builtin("skull")?,
            TaskConfig::Complex(_) => Arena::builtin("complex")?,
            TaskConfig::AntmazeUmaze(_) => Arena::builtin("antmaze-umaze")?,
            TaskConfig::AntmazeMedium(_) => Arena::builtin("antmaze-medium")?,
            TaskConfig::AntmazeLarge(_) => Arena::builtin("antmaze-large")?,
            TaskConfig::Maze(c) => Arena::Maze(c.map()?),
        })
    }

    /// The config as JSON.
    pub fn to_json(&self) -> Result<Value> {
        serde_json::to_value(self).map_err(|e| AgentError::InvalidState(format!("config: {e}")))
    }
}

/// Checks a gear value: the simulator knows 150 and 30.
pub(crate) fn check_gear(gear: u32) -> Result<Gear> {
    Gear::try_from(gear).map_err(|_| AgentError::InvalidConfig {
        field: "gear",
        reason: format!("must be 150 or 30, got {gear}"),
    })
}

/// The MPC and top-level settings every graph task shares, gathered from its flat config.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Common {
    pub(crate) gear: u32,
    pub(crate) spacing: f64,
    pub(crate) max_subgoal_steps: u64,
    pub(crate) threshold: f64,
    pub(crate) sampler: Sampler,
    pub(crate) horizon: usize,
    pub(crate) mpc_samples: usize,
    pub(crate) mpc_warm_start: bool,
    pub(crate) progress_every: u64,
    pub(crate) unknown_edge_cost: Option<f64>,
    pub(crate) turn_cost: f64,
    pub(crate) wall_cost: f64,
    pub(crate) lookahead: usize,
    pub(crate) sight: usize,
    pub(crate) max_target_attempts: u32,
    pub(crate) retry_rounds: u32,
    pub(crate) keep_crossed_edges: bool,
    pub(crate) deviation_slack: bool,
    pub(crate) patient_retries: bool,
    pub(crate) retry_legs: u32,
    pub(crate) free_space_speed: Option<f64>,
}

impl Common {
    pub(crate) fn validate(&self) -> Result<()> {
        check_gear(self.gear)?;
        self.follow(1, 0).validate()?;
        self.explore(1, 0).validate()?;
        if self.mpc_samples == 0 {
            return Err(AgentError::InvalidConfig {
                field: "mpc_samples",
                reason: "must be at least 1 (paper: 16)".into(),
            });
        }
        if self.progress_every == 0 {
            return Err(AgentError::InvalidConfig {
                field: "progress_every",
                reason: "must be at least 1 step".into(),
            });
        }
        if let Some(v) = self.free_space_speed
            && !(v.is_finite() && v > 0.0)
        {
            return Err(AgentError::InvalidConfig {
                field: "free_space_speed",
                reason: format!("must be a positive number of metres per step, got {v}"),
            });
        }
        self.graph(None).validate()?;
        self.navigation(0).validate()
    }

    /// The mid level: MPC with this seed, threshold T, stopping at each subgoal, no records.
    pub(crate) fn navigation(&self, seed: u64) -> NavigationConfig {
        NavigationConfig {
            threshold: self.threshold,
            stop_at_goal: true,
            record: false,
            mpc: MpcConfig {
                horizon: self.horizon,
                sampler: self.sampler,
                samples: self.mpc_samples,
                seed,
                cost_dims: vec![0, 1],
                warm_start: self.mpc_warm_start,
            },
        }
    }

    /// Exploration settings for at most `budget` steps.
    pub(crate) fn explore(&self, budget: u64, seed: u64) -> ExploreConfig {
        ExploreConfig {
            budget,
            navigation: self.navigation(seed),
            max_target_attempts: self.max_target_attempts,
            retry_rounds: self.retry_rounds,
            keep_crossed_edges: self.keep_crossed_edges,
            deviation_slack: self.deviation_slack,
            patient_retries: self.patient_retries,
            retry_legs: self.retry_legs,
        }
    }

    /// Algorithm 1's settings for a goal leg of at most `budget` steps.
    pub(crate) fn follow(&self, budget: u64, seed: u64) -> FollowConfig {
        FollowConfig {
            budget,
            navigation: self.navigation(seed),
            unknown_edge_cost: self.unknown_edge_cost,
            turn_cost: self.turn_cost,
            wall_cost: self.wall_cost,
            lookahead: self.lookahead,
            sight: self.sight,
        }
    }

    /// The graph: spacing, M, T; bounds given or from the arena; a node on the start.
    pub(crate) fn graph(&self, bounds: Option<GridBounds>) -> GraphConfig {
        GraphConfig {
            spacing: [self.spacing; 2],
            bounds,
            anchor: None,
            max_subgoal_steps: self.max_subgoal_steps,
            threshold: self.threshold,
        }
    }
}

/// Defines a graph task's config struct: its own fields, then the fields shared by every graph
/// task (MPC and graph settings), with serde defaults and [`Common`].
macro_rules! graph_task_config {
    (
        $(#[$meta:meta])*
        pub struct $name:ident {
            $( $(#[$fmeta:meta])* pub $field:ident : $ty:ty = $default:expr, )*
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
        #[serde(default, deny_unknown_fields)]
        pub struct $name {
            $( $(#[$fmeta])* pub $field: $ty, )*
            /// Grid interval along x and y, in metres (paper: 1.0).
            pub spacing: f64,
            /// M: steps allowed per subgoal before its edge counts as blocked (paper: 100).
            pub max_subgoal_steps: u64,
            /// T: a subgoal (and a goal node) counts as reached closer than this (paper: 0.5).
            pub threshold: f64,
            /// How the MPC picks candidate behaviour sequences (paper: uniform; or exhaustive).
            pub sampler: $crate::mid::mpc::Sampler,
            /// H: behaviours per MPC candidate sequence (paper: 2).
            pub horizon: usize,
            /// K: sequences the uniform sampler draws per decision (paper: 16).
            pub mpc_samples: usize,
            /// The uniform sampler also scores the previous decision's best sequence (ours:
            /// true; false: K fresh samples only, the paper).
            pub mpc_warm_start: bool,
            /// Environment steps between progress reports (and cancellation checks).
            pub progress_every: u64,
            /// Goal legs also plan over unknown edges between visited nodes, at this multiple
            /// of their length (ours: 1.5; `null`: feasible edges only, as the paper).
            pub unknown_edge_cost: Option<f64>,
            /// Goal legs count each change of direction as this many spacings of extra
            /// length (ours: 1.0; 0: any shortest path, the paper).
            pub turn_cost: f64,
            /// Goal legs count each edge into a node beside a wall this many times its length
            /// on top, keeping the ant off the walls (ours: 1.0 in the complex maze, else 0;
            /// 0: shortest paths, the paper).
            pub wall_cost: f64,
            /// Goal legs aim up to this many nodes past a subgoal on a straight run (ours: 2;
            /// 0: at the subgoal, the paper).
            pub lookahead: usize,
            /// Goal legs aim at the furthest node of the plan, up to this many past the
            /// subgoal, that a straight line reaches over feasible edges (default 0: off, as the
            /// paper).
            pub sight: usize,
            /// Exploration gives a frontier node up after this many legs that did not reach
            /// it (ours: 6; 0: never, the paper).
            pub max_target_attempts: u32,
            /// Once the rest of the frontier is exhausted, given-up nodes get `retry_legs`
            /// more legs each, for this many rounds (ours: 1; 0: given up for good).
            pub retry_rounds: u32,
            /// Exploration leaves an edge feasible when a leg fails on it after the agent has
            /// crossed it (ours: true; false: blocked, the paper).
            pub keep_crossed_edges: bool,
            /// Exploration legs go on through a sway of up to 5 steps into a cell next to the
            /// edge being walked (default false: any cell off the path ends the leg; true
            /// costs exploration steps, see the README).
            pub deviation_slack: bool,
            /// Legs in a retry round go on through sways as with `deviation_slack` (ours:
            /// true).
            pub patient_retries: bool,
            /// Legs each given-up node gets per retry round (ours: 1).
            pub retry_legs: u32,
            /// The library's speed in free space, metres per step, for each goal episode's
            /// path efficiency (shortest path on the true maze over goal steps times this);
            /// `null`: measured from the library's training samples when run on the Ant.
            pub free_space_speed: Option<f64>,
        }

        impl $name {
            /// The shared MPC and graph settings.
            pub(crate) fn common(&self) -> $crate::tasks::registry::Common {
                $crate::tasks::registry::Common {
                    gear: self.gear,
                    spacing: self.spacing,
                    max_subgoal_steps: self.max_subgoal_steps,
                    threshold: self.threshold,
                    sampler: self.sampler,
                    horizon: self.horizon,
                    mpc_samples: self.mpc_samples,
                    mpc_warm_start: self.mpc_warm_start,
                    progress_every: self.progress_every,
                    unknown_edge_cost: self.unknown_edge_cost,
                    turn_cost: self.turn_cost,
                    wall_cost: self.wall_cost,
                    lookahead: self.lookahead,
                    sight: self.sight,
                    max_target_attempts: self.max_target_attempts,
                    retry_rounds: self.retry_rounds,
                    keep_crossed_edges: self.keep_crossed_edges,
                    deviation_slack: self.deviation_slack,
                    patient_retries: self.patient_retries,
                    retry_legs: self.retry_legs,
                    free_space_speed: self.free_space_speed,
                }
            }

            /// The config with the paper's shared settings and these task fields.
            #[allow(clippy::too_many_arguments)]
            fn with_defaults($($field: $ty),*) -> Self {
                Self {
                    $($field,)*
                    spacing: 1.0,
                    max_subgoal_steps: 100,
                    threshold: 0.5,
                    sampler: $crate::mid::mpc::Sampler::Uniform,
                    horizon: 2,
                    mpc_samples: 16,
                    mpc_warm_start: true,
                    progress_every: $crate::tasks::registry::PROGRESS_EVERY,
                    unknown_edge_cost: Some(1.5),
                    turn_cost: $crate::top::planner::TURN_COST,
                    wall_cost: $crate::top::planner::WALL_COST,
                    lookahead: $crate::top::planner::LOOKAHEAD,
                    sight: $crate::top::planner::SIGHT,
                    max_target_attempts: 6,
                    retry_rounds: 1,
                    keep_crossed_edges: true,
                    deviation_slack: false,
                    patient_retries: true,
                    retry_legs: 1,
                    free_space_speed: None,
                }
            }
        }

        impl Default for $name {
            fn default() -> Self {
                Self::with_defaults($($default),*)
            }
        }
    };
}
pub(crate) use graph_task_config;

/// Default environment steps between progress reports.
pub(crate) const PROGRESS_EVERY: u64 = 250;

/// The free-space task's config; defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FreeSpaceTaskConfig {
    /// Motor gear (paper: 150).
    pub gear: u32,
    /// Episodes, each with its own goal (paper: 10).
    pub episodes: usize,
    /// T, control steps per episode (paper: 200).
    pub episode_steps: u64,
    /// Goals are uniform in `[-goal_range, goal_range]²` (paper: 15).
    pub goal_range: f64,
    /// An episode counts as a success when the agent came closer than this to the goal
    /// (reported beside the paper's metric; ours: 0.5, the paper's T).
    pub threshold: f64,
    /// How the MPC picks candidate behaviour sequences (paper: uniform; or exhaustive).
    pub sampler: Sampler,
    /// H: behaviours per MPC candidate sequence (paper: 2).
    pub horizon: usize,
    /// K: sequences the uniform sampler draws per decision (paper: 16).
    pub mpc_samples: usize,
    /// The uniform sampler also scores the previous decision's best sequence (ours: true;
    /// false: K fresh samples only, the paper).
    pub mpc_warm_start: bool,
    /// Environment steps between progress reports (and cancellation checks).
    pub progress_every: u64,
}

impl Default for FreeSpaceTaskConfig {
    fn default() -> Self {
        let fs = FreeSpaceConfig::default();
        Self {
            gear: 150,
            episodes: fs.episodes,
            episode_steps: fs.episode_steps,
            goal_range: fs.goal_range,
            threshold: fs.navigation.threshold,
            sampler: Sampler::Uniform,
            horizon: 2,
            mpc_samples: 16,
            mpc_warm_start: true,
            progress_every: PROGRESS_EVERY,
        }
    }
}

impl FreeSpaceTaskConfig {
    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        check_gear(self.gear)?;
        if self.mpc_samples == 0 {
            return Err(AgentError::InvalidConfig {
                field: "mpc_samples",
                reason: "must be at least 1 (paper: 16)".into(),
            });
        }
        if self.progress_every == 0 {
            return Err(AgentError::InvalidConfig {
                field: "progress_every",
                reason: "must be at least 1 step".into(),
            });
        }
        self.free_space(0).validate()
    }

    /// The wrapped task's config with goal seed `seed`.
    pub(crate) fn free_space(&self, seed: u64) -> FreeSpaceConfig {
        FreeSpaceConfig {
            episodes: self.episodes,
            episode_steps: self.episode_steps,
            goal_range: self.goal_range,
            seed,
            navigation: NavigationConfig {
                threshold: self.threshold,
                stop_at_goal: false,
                record: false,
                mpc: MpcConfig {
                    horizon: self.horizon,
                    sampler: self.sampler,
                    samples: self.mpc_samples,
                    seed: seed_for(seed, 1),
                    cost_dims: vec![0, 1],
                    warm_start: self.mpc_warm_start,
                },
            },
        }
    }
}

/// Progress every few hundred environment steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskProgress {
    /// Environment steps taken so far.
    pub env_steps: u64,
    /// "explore", "goal", "return", "search", "episode", ...
    pub phase: String,
    /// 0..=1, best estimate of the whole run's completion.
    pub fraction: f64,
    /// Live counters: "nodes_visited", "edges_known", "falls", "goals_reached", ...
    pub counters: BTreeMap<String, f64>,
}

/// Called on the running thread; returning false cancels the run (it then returns
/// [`AgentError::Cancelled`]).
pub trait TaskObserver {
    /// Takes one progress report; `false` stops the run.
    fn progress(&mut self, p: &TaskProgress) -> bool;
}

/// Any `FnMut(&TaskProgress) -> bool` is an observer (`&mut |_| true` runs to the end).
impl<F: FnMut(&TaskProgress) -> bool> TaskObserver for F {
    fn progress(&mut self, p: &TaskProgress) -> bool {
        self(p)
    }
}

/// One point of a sample-efficiency curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Environment steps taken when the value was measured.
    pub env_steps: u64,
    /// Success so far (or waypoints reached).
    pub value: f64,
}

/// What a run returns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskResult {
    /// Which task ran.
    pub task: TaskName,
    /// Its seed.
    pub seed: u64,
    /// Named scalar results, e.g. "explore_steps", "goal_steps", "success_rate",
    /// "waypoints_reached", "normalised_distance"; the paper's metric of the task among them.
    pub metrics: BTreeMap<String, f64>,
    /// Sample-efficiency curve: success (or waypoints reached) against environment steps.
    pub curve: Vec<CurvePoint>,
    /// Graph at the end (maze and waypoint tasks), for pictures and the API.
    pub graph: Option<GridGraph>,
    /// x-y of the ant over the run's last phase (for pictures), at most a few thousand points.
    pub trajectory: Vec<[f64; 2]>,
    /// Environment steps of the whole run.
    pub env_steps: u64,
    /// Falls over the whole run (each recovered in place).
    pub falls: u64,
    /// Wall-clock seconds the run took.
    pub wall_secs: f64,
}

/// Most trajectory points a result keeps; longer phases are thinned evenly.
pub const MAX_TRAJECTORY_POINTS: usize = 4000;

/// Runs `spec` on the real MuJoCo Ant with `library`'s policies and their `dynamics`.
///
/// The ant is built for the task's arena and gear (the library must have been trained at that
/// gear; override `gear` to run a task at another), seeded with `spec.seed`, with fall
/// recovery in place. See [`run_task_with`].
pub fn run_task(
    spec: &TaskSpec,
    library: &BehaviourLibrary,
    dynamics: &DynamicsSet,
    observer: &mut dyn TaskObserver,
) -> Result<TaskResult> {
    let cfg = spec.config()?;
    let gear = cfg.gear();
    if library.manifest().gear() != gear {
        return Err(AgentError::InvalidConfig {
            field: "gear",
            reason: format!(
                "task {} runs the gear-{gear} ant but library `{}` was trained at gear {}; use a \
                 gear-{gear} library or override \"gear\": {}",
                spec.task,
                library.manifest().name(),
                library.manifest().gear(),
                library.manifest().gear()
            ),
        });
    }
    let env_cfg = EnvConfig {
        arena: cfg.arena()?,
        gear: check_gear(gear)?,
        seed: spec.seed,
        contact_forces: library.manifest().spec.contact_forces,
        recover_falls: true,
        ..EnvConfig::default()
    };
    // `AntEnv::new` resets once with the seeded Gymnasium start noise: every seed starts from
    // its own pose at the arena's start.
    let mut env = AntEnv::new(env_cfg)?;
    let speed = library.free_space_speed();
    run_configured(spec, &cfg, &mut env, library, dynamics, speed, observer)
}

/// Runs `spec` in `env`, which must stand at the task's arena start ([`TaskSpec::arena`]):
/// the generic form of [`run_task`], for test doubles and other simulators.
pub fn run_task_with<E, P>(
    spec: &TaskSpec,
    env: &mut E,
    policies: &P,
    dynamics: &DynamicsSet,
    observer: &mut dyn TaskObserver,
) -> Result<TaskResult>
where
    E: Environment + ?Sized,
    P: BehaviourPolicies + ?Sized,
{
    let cfg = spec.config()?;
    run_configured(spec, &cfg, env, policies, dynamics, None, observer)
}

/// `library_speed` (metres per step in free space) is used for the path efficiency where the
/// config gives no `free_space_speed`.
fn run_configured<E, P>(
    spec: &TaskSpec,
    cfg: &TaskConfig,
    env: &mut E,
    policies: &P,
    dynamics: &DynamicsSet,
    library_speed: Option<f64>,
    observer: &mut dyn TaskObserver,
) -> Result<TaskResult>
where
    E: Environment + ?Sized,
    P: BehaviourPolicies + ?Sized,
{
    if policies.len() != dynamics.len() {
        return Err(AgentError::InvalidState(format!(
            "the behaviour library has {} behaviours but the dynamics set {} models",
            policies.len(),
            dynamics.len()
        )));
    }
    let started = Instant::now();
    tracing::info!(task = %spec.task, seed = spec.seed, "task started");
    let result = match cfg {
        TaskConfig::FreeSpace(c) => {
            run_free_space(spec, c, env, policies, dynamics, observer, started)
        }
        TaskConfig::Waypoints(c) => crate::tasks::waypoints::run(
            spec.task, spec.seed, c, env, policies, dynamics, observer, started,
        ),
        TaskConfig::CrossFixed(c) => crate::tasks::maze::run_fixed(
            spec.task, spec.seed, c, env, policies, dynamics, observer, started,
        ),
        TaskConfig::CrossRandom(c) | TaskConfig::SkullRandom(c) | TaskConfig::Complex(c) => {
            let arena = cfg.arena()?;
            let goal_task = c
                .resolve(spec.task, &arena)?
                .with_library_speed(library_speed);
            crate::tasks::maze::run_random(
                spec.task, spec.seed, &goal_task, env, policies, dynamics, observer, started,
            )
        }
        TaskConfig::AntmazeUmaze(c)
        | TaskConfig::AntmazeMedium(c)
        | TaskConfig::AntmazeLarge(c) => {
            let goal_task = c.resolve(&cfg.arena()?)?.with_library_speed(library_speed);
            crate::tasks::maze::run_random(
                spec.task, spec.seed, &goal_task, env, policies, dynamics, observer, started,
            )
        }
        TaskConfig::Maze(c) => {
            let goal_task = c.resolve()?.with_library_speed(library_speed);
            crate::tasks::maze::run_random(
                spec.task, spec.seed, &goal_task, env, policies, dynamics, observer, started,
            )
        }
    }?;
    tracing::info!(
        task = %spec.task,
        seed = spec.seed,
        env_steps = result.env_steps,
        falls = result.falls,
        wall_secs = result.wall_secs,
        metrics = ?result.metrics,
        "task finished"
    );
    Ok(result)
}

fn run_free_space<E, P>(
    spec: &TaskSpec,
    c: &FreeSpaceTaskConfig,
    env: &mut E,
    policies: &P,
    dynamics: &DynamicsSet,
    observer: &mut dyn TaskObserver,
    started: Instant,
) -> Result<TaskResult>
where
    E: Environment + ?Sized,
    P: BehaviourPolicies + ?Sized,
{
    let fs = c.free_space(spec.seed);
    let mut run = Run::new(observer, c.progress_every);
    let total = (fs.episodes as u64 * fs.episode_steps).max(1) as f64;
    let mut reached = 0usize;
    let mut episodes_done = 0usize;
    run.point(0.0);
    let result = free_space_observed(env, policies, dynamics, &fs, &mut |event| {
        match event {
            FreeSpaceEvent::EpisodeStart { episode, start } => {
                run.phase(&format!("episode {}", episode + 1), start)?;
            }
            FreeSpaceEvent::Step(rec) => {
                if run.step(rec) {
                    run.set_fraction(run.env_steps as f64 / total);
                    run.report()?;
                }
            }
            FreeSpaceEvent::EpisodeEnd(ep) => {
                episodes_done += 1;
                if ep.reached_at.is_some() {
                    reached += 1;
                }
                run.set("episodes_done", episodes_done as f64);
                run.set("goals_reached", reached as f64);
                run.point(reached as f64 / episodes_done as f64);
            }
        }
        Ok(())
    })?;
    let n = result.episodes.len().max(1) as f64;
    let mut metrics = BTreeMap::new();
    metrics.insert("normalised_distance".into(), result.mean);
    metrics.insert("normalised_distance_std".into(), result.std);
    metrics.insert("success_rate".into(), reached as f64 / n);
    metrics.insert(
        "final_distance".into(),
        result
            .episodes
            .iter()
            .map(|e| e.final_distance)
            .sum::<f64>()
            / n,
    );
    metrics.insert("episodes".into(), result.episodes.len() as f64);
    run.finish(spec.task, spec.seed, metrics, None, started)
}

pub(crate) use crate::tasks::free_space::FreeSpaceEvent;
