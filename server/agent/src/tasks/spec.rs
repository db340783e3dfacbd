//! A run's [`TaskSpec`] (task, seed, config overrides) and the [`TaskConfig`] it resolves to:
//! the task's defaults, the paper's preset, and the overrides merged over them.

use hrl_sim::Arena;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::error::{AgentError, Result};
use crate::tasks::free_space::FreeSpaceTaskConfig;
use crate::tasks::maze::{AntMazeConfig, CrossFixedConfig, MazeConfig, RandomGoalConfig};
use crate::tasks::name::TaskName;
use crate::tasks::waypoints::WaypointsConfig;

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
