//! What a task run reports while it goes ([`TaskProgress`] to a [`TaskObserver`], which can
//! cancel it) and what it returns ([`TaskResult`]).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::tasks::name::TaskName;
use crate::top::graph::GridGraph;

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
/// [`AgentError::Cancelled`](crate::AgentError::Cancelled)).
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
