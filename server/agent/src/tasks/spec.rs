//! A run's [`TaskSpec`] (task, seed, config overrides) and the [`TaskConfig`] it resolves to:
//! the task's defaults, the paper's preset, and the overrides merged over them.

use std::collections::BTreeMap;

use hrl_sim::Arena;
use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;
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
    pub overrides: Overrides,
}

/// Config overrides by key, each value kept as the JSON text it came as. They are parsed only
/// into the task's typed config, never into a `serde_json::Value` tree, which would cost
/// about 16 times the text (32 bytes for each `0,` of a list).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Overrides(pub BTreeMap<String, Box<RawValue>>);

impl Overrides {
    /// No overrides.
    pub fn new() -> Self {
        Self::default()
    }
}

impl std::ops::Deref for Overrides {
    type Target = BTreeMap<String, Box<RawValue>>;
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

impl std::ops::DerefMut for Overrides {
    fn deref_mut(&mut self) -> &mut Self::Target {
        &mut self.0
    }
}

/// Equal when the same keys have the same text.
impl PartialEq for Overrides {
    fn eq(&self, other: &Self) -> bool {
        self.len() == other.len()
            && self
                .iter()
                .zip(other.iter())
                .all(|((k, v), (l, w))| k == l && v.get() == w.get())
    }
}

impl TaskSpec {
    /// The task with its default (paper) config.
    pub fn new(task: TaskName, seed: u64) -> Self {
        Self {
            task,
            seed,
            overrides: Overrides::new(),
        }
    }

    /// The spec with `key` overridden by `value`.
    pub fn with_override(mut self, key: &str, value: impl Into<Value>) -> Self {
        let raw = serde_json::value::to_raw_value(&value.into())
            .unwrap_or_else(|_| RawValue::NULL.to_owned());
        self.overrides.insert(key.to_owned(), raw);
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

fn merge<T>(task: TaskName, overrides: &Overrides) -> Result<T>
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
///
/// The merge is done in JSON text: the defaults' values, with each overridden key's text in
/// their place, parsed straight into `T`, so that an override's value is never held as a
/// `Value` tree.
fn merge_over<T>(defaults: T, task: TaskName, overrides: &Overrides) -> Result<T>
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
    if let Some(preset) = overrides.get(PRESET_KEY) {
        match serde_json::from_str::<&str>(preset.get()) {
            Ok("ours") => {}
            Ok("paper") => {
                for (key, value) in paper_preset() {
                    if base.contains_key(key) {
                        base.insert(key.to_owned(), value);
                    }
                }
            }
            _ => {
                return Err(bad(format!(
                    "`{PRESET_KEY}` must be \"paper\" or \"ours\", got {}",
                    shortened(preset.get())
                )));
            }
        }
    }
    let given: Vec<(&str, &RawValue)> = overrides
        .iter()
        .filter(|(k, _)| *k != PRESET_KEY)
        .map(|(k, v)| (k.as_str(), &**v))
        .collect();
    if let Some((key, _)) = given.iter().find(|(k, _)| !base.contains_key(*k)) {
        let known: Vec<&str> = std::iter::once(PRESET_KEY)
            .chain(base.keys().map(String::as_str))
            .collect();
        return Err(bad(format!(
            "unknown key `{key}` for task {task}; known keys: {}",
            known.join(", ")
        )));
    }
    match serde_json::from_str::<T>(&merged_text(&base, &given)) {
        Ok(config) => Ok(config),
        // One key at a time over the defaults, so that the error names its key.
        Err(all) => {
            for (key, value) in &given {
                if let Err(e) = serde_json::from_str::<T>(&merged_text(&base, &[(key, value)])) {
                    return Err(bad(format!(
                        "`{key}` for task {task}: {}",
                        without_place(&e)
                    )));
                }
            }
            Err(bad(format!("task {task}: {}", without_place(&all))))
        }
    }
}

/// `base` as a JSON object, with the keys of `given` taking its values' text.
fn merged_text(base: &Map<String, Value>, given: &[(&str, &RawValue)]) -> String {
    let extra: usize = given.iter().map(|(_, v)| v.get().len()).sum();
    let mut text = String::with_capacity(extra + 64 * base.len());
    text.push('{');
    for (i, (key, default)) in base.iter().enumerate() {
        if i > 0 {
            text.push(',');
        }
        text.push_str(&Value::from(key.as_str()).to_string());
        text.push(':');
        match given.iter().find(|(k, _)| k == key) {
            Some((_, raw)) => text.push_str(raw.get()),
            None => text.push_str(&default.to_string()),
        }
    }
    text.push('}');
    text
}

/// A serde_json error without its "at line … column …", which would point into the merged
/// text rather than into anything the user wrote.
fn without_place(e: &serde_json::Error) -> String {
    let text = e.to_string();
    match text.rsplit_once(" at line ") {
        Some((message, _)) if e.line() > 0 => message.to_owned(),
        _ => text,
    }
}

/// At most 64 characters of `text`, for error messages.
fn shortened(text: &str) -> String {
    match text.char_indices().nth(64) {
        Some((end, _)) => format!("{}…", &text[..end]),
        None => text.to_owned(),
    }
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
