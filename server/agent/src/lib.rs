//! The hierarchical agent of Gothoskar et al., "From proprioception to long-horizon planning in
//! novel environments": its low level (behaviour library, TD3) and mid level (dynamics, MPC).
//!
//! - [`BehaviorTrainer`] — trains one behaviour (paper §2.2) from a [`LibrarySpec`]; checkpoints
//!   and resumes bit-exactly. [`BehaviorLibrary`] — the trained policies with their manifest,
//!   saved and loaded atomically; [`evaluate()`] measures them. The `train-library` binary
//!   trains a whole library (`configs/behaviours-gear150.json`, `-gear30.json`).
//! - Mid level (paper §2.3): [`DynamicsSet`] — one [`DynamicsModel`] per behaviour predicting
//!   the L-step change of s^m, trained on a [`MidTrajectory`]; [`Mpc`] — behaviour-sequence
//!   MPC, batched over all candidates; [`Navigator`] / [`go_to`] — plan, run one step of the
//!   chosen behaviour, replan; generic over [`Environment`] and [`BehaviourPolicies`].
//! - [`tasks`] — the paper's experiments by name ([`TaskName`], [`TaskSpec`] with config
//!   overrides): free space, waypoints, the cross maze with a fixed goal, random goals in the
//!   cross, skull and complex mazes, any user maze; [`run_task`] runs one on the Ant with a
//!   library ([`run_task_with`] in any environment), streaming [`TaskProgress`] to a
//!   [`TaskObserver`] that may cancel it; [`ResultsTable`] puts our numbers beside the paper's.
//!   The `run-experiments` binary runs them over seeds.
//! - [`svg`] — [`render_svg`] draws an arena, a learnt graph, a trajectory and goals.
//! - Top level (paper §2.4, Algorithm 1): [`GridGraph`] — grid nodes over x-y, edges unknown /
//!   feasible / blocked, saved as JSON; [`Explorer`] / [`explore()`] — learn it by visiting the
//!   closest frontier node; [`PathFollower`] / [`follow_to`] — shortest feasible path, node by
//!   node through the [`Navigator`], replanning when the agent leaves the path or an edge blocks.
//! - [`Td3`] — policy, twin critics, targets and Adam, updated exactly as Spinning Up's TD3,
//!   with a hand-written backward pass over candle matmuls (see `mlp`).
//! - [`ReplayBuffer`] / [`Batch`] — flat f32 ring buffer with seeded sampling.
//! - [`Td3Config`] — every hyperparameter, defaults from the paper's table.
//! - [`enable_flush_denormals`] — call on each learner thread (FTZ|DAZ).
//!
//! Matrix products run through candle's gemm, which starts rayon threads unless
//! `RAYON_NUM_THREADS=1` is set in the process environment; one thread per learner was the
//! fastest here (TD3-NOTES.md). Binaries should also install mimalloc as the global allocator:
//! each update allocates a few hundred kB of activations, which glibc serves with page faults.

mod adam;
pub mod behavior;
mod checkpoint;
mod config;
pub mod curves;
pub mod dynamics;
pub mod environment;
mod error;
pub mod evaluate;
pub mod explore;
mod fpu;
pub mod graph;
mod io;
pub mod library;
mod mlp;
pub mod mpc;
pub mod navigation;
pub mod planner;
mod replay;
mod store;
pub mod svg;
pub mod tasks;
mod td3;
mod tensor;

pub use behavior::{
    ActorTensor, BehaviorSpec, BehaviorTrainer, DynamicsSamples, EpisodeRecord, LearningCurve,
    LibrarySpec, LossRecord, MID_DIM, RewardKind, TrainProgress, TrainedBehavior, behaviour_reward,
    weighted_behaviour_reward,
};
pub use checkpoint::CHECKPOINT_FORMAT;
pub use config::Td3Config;
pub use dynamics::{
    DynamicsConfig, DynamicsManifest, DynamicsModel, DynamicsReport, DynamicsSet, MidTrajectory,
    MidTransition, TranslationFrame,
};
pub use environment::{BehaviourPolicies, Environment, record_behaviour};
pub use error::{AgentError, Result};
pub use evaluate::{BehaviorEvaluation, RolloutMetrics, RolloutTracker, evaluate};
pub use explore::{
    ExploreConfig, ExploreProgress, ExploreResult, ExploreStatus, Explorer, FrontierTarget,
    closest_frontier, closest_frontier_excluding, explore,
};
pub use fpu::enable_flush_denormals;
pub use graph::{
    Edge, EdgeState, GRAPH_FORMAT_VERSION, GraphChange, GraphConfig, GraphCounts, GridBounds,
    GridGraph, NodeId, NodeState,
};
pub use library::{
    BehaviorLibrary, BehaviourEntry, LIBRARY_FORMAT, LIBRARY_FORMAT_VERSION, LibraryManifest,
};
pub use mpc::{Mpc, MpcConfig, MpcDecision, Sampler};
pub use navigation::{
    NavigationConfig, NavigationResult, NavigationStatus, Navigator, StepRecord, go_to,
};
pub use planner::{
    FollowConfig, FollowResult, FollowStatus, GraphStep, LOOKAHEAD, PathFollower, ShortestPaths,
    TURN_COST, follow_to, shortest_path, shortest_path_over, shortest_paths, shortest_paths_over,
    straightest_path,
};
pub use replay::{Batch, ReplayBuffer};
pub use svg::{Picture, line_chart_svg, render_svg};
pub use tasks::free_space::{
    FreeSpaceConfig, FreeSpaceEpisode, FreeSpaceEvent, FreeSpaceResult, free_space,
    free_space_observed,
};
pub use tasks::{
    CrossFixedConfig, CurvePoint, FreeSpaceTaskConfig, MazeConfig, RandomGoalConfig, ResultsTable,
    TableRow, TaskConfig, TaskName, TaskObserver, TaskProgress, TaskResult, TaskSpec,
    WaypointsConfig, curves_csv, curves_svg, results_csv, run_task, run_task_with,
};
pub use td3::{Td3, UpdateStats};
