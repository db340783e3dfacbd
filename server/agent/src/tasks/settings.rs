//! The settings every graph task shares (MPC, graph, planner, retries): `Common`, and the
//! macro that declares them on each task's config.

use hrl_sim::Gear;

use crate::error::{AgentError, Result};
use crate::mid::mpc::{MpcConfig, Sampler};
use crate::mid::navigation::NavigationConfig;
use crate::top::explore::ExploreConfig;
use crate::top::graph::{GraphConfig, GridBounds};
use crate::top::planner::FollowConfig;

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
            pub(crate) fn common(&self) -> $crate::tasks::settings::Common {
                $crate::tasks::settings::Common {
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
                    progress_every: $crate::tasks::settings::PROGRESS_EVERY,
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
