//! The paper's experiments by name ([`TaskName`]).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};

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
