//! The hierarchical agent of Gothoskar et al., "From proprioception to long-horizon planning in
//! novel environments", one folder per level of the paper, the levels above generic over the
//! ones below. The public API is re-exported here.
//!
//! - [`low`] (§2.2): [`BehaviourTrainer`] trains one behaviour from a [`LibrarySpec`] with
//!   [`Td3`] (Spinning Up's TD3, a hand-written backward pass over candle matmuls, checked
//!   against PyTorch), checkpointing and resuming bit-exactly; [`BehaviourLibrary`] holds the
//!   trained policies, [`evaluate()`] measures them. The `train-library` binary trains a whole
//!   library (`configs/behaviours-gear150.json`, `-gear30.json`).
//! - [`mid`] (§2.3): [`DynamicsSet`], one [`DynamicsModel`] per behaviour predicting the L-step
//!   change of s^m; [`Mpc`], behaviour-sequence MPC batched over all candidates;
//!   [`Navigator`] / [`go_to`]; all generic over [`Environment`] and [`BehaviourPolicies`].
//! - [`top`] (§2.4, Algorithm 1): [`GridGraph`]; shortest paths ([`shortest_paths`]);
//!   [`PathFollower`] / [`follow_to`]; [`Explorer`] / [`explore()`].
//! - [`tasks`] (§5): the paper's experiments by name ([`TaskName`], [`TaskSpec`]);
//!   [`run_task`] on the Ant, [`run_task_with`] in any environment, progress and cancellation
//!   through a [`TaskObserver`]; [`ResultsTable`] puts our numbers beside the paper's. The
//!   `run-experiments` binary runs them over seeds.
//! - [`drawing`]: [`render_svg`] (arena, graph, trajectory, goals) and learning-curve charts.
//! - `persist`: the one atomic file writer, safetensors and JSON files, directories replaced
//!   whole.
//!
//! Matrix products run through candle's gemm, which starts rayon threads unless
//! `RAYON_NUM_THREADS=1` is set in the process environment; one thread per learner was the
//! fastest here (TD3-NOTES.md). Binaries should also install mimalloc as the global allocator:
//! each update allocates a few hundred kB of activations, which glibc serves with page faults.

pub mod drawing;
mod error;
pub mod low;
pub mod mid;
mod persist;
mod seeds;
pub mod tasks;
pub mod top;

pub use drawing::svg::{Picture, line_chart_svg, render_svg};
pub use error::{AgentError, Result};
pub use low::checkpoint::CHECKPOINT_FORMAT;
pub use low::evaluate::{BehaviourEvaluation, RolloutMetrics, RolloutTracker, evaluate, meets_bar};
pub use low::fpu::enable_flush_denormals;
pub use low::kept::{KeptCandidates, KeptPolicy};
pub use low::library::{
    BehaviourEntry, BehaviourLibrary, LIBRARY_FORMAT, LIBRARY_FORMAT_VERSION, LibraryManifest,
};
pub use low::records::{
    ActorTensor, DynamicsSamples, EpisodeRecord, EvaluationRecord, LearningCurve, LossRecord,
    TrainProgress, TrainedBehaviour,
};
pub use low::replay::{Batch, ReplayBuffer};
pub use low::reward::{MID_DIM, RewardKind, behaviour_reward, weighted_behaviour_reward};
pub use low::shared::SharedTrainer;
pub use low::shared_replay::SHARED_CHECKPOINT_FORMAT;
pub use low::spec::{BehaviourSpec, LibrarySpec, Training};
pub use low::td3::{Td3, UpdateStats};
pub use low::td3_config::Td3Config;
pub use low::trainer::BehaviourTrainer;
pub use mid::dynamics::{
    DynamicsConfig, DynamicsManifest, DynamicsModel, DynamicsReport, DynamicsSet, MidTrajectory,
    MidTransition, TranslationFrame,
};
pub use mid::environment::{BehaviourPolicies, Environment, record_behaviour};
pub use mid::mpc::{Mpc, MpcConfig, MpcDecision, Sampler};
pub use mid::navigation::{
    NavigationConfig, NavigationResult, NavigationStatus, Navigator, StepRecord, go_to,
};
pub use persist::write_atomic;
pub use tasks::free_space::{
    FreeSpaceConfig, FreeSpaceEpisode, FreeSpaceEvent, FreeSpaceResult, free_space,
    free_space_observed,
};
pub use tasks::{
    AntMazeConfig, CrossFixedConfig, CurvePoint, FreeSpaceTaskConfig, MazeConfig, RandomGoalConfig,
    ResultsTable, TableRow, TaskConfig, TaskName, TaskObserver, TaskProgress, TaskResult, TaskSpec,
    WaypointsConfig, curves_csv, curves_svg, results_csv, run_task, run_task_filmed, run_task_with,
};
pub use top::explore::{
    ExploreConfig, ExploreProgress, ExploreResult, ExploreStatus, Explorer, FrontierTarget,
    closest_frontier, closest_frontier_excluding, explore,
};
pub use top::graph::{
    Edge, EdgeState, GRAPH_FORMAT_VERSION, GraphChange, GraphConfig, GraphCounts, GridBounds,
    GridGraph, NodeId, NodeState,
};
pub use top::paths::{
    ShortestPaths, beside_wall, shortest_path, shortest_path_over, shortest_paths,
    shortest_paths_over, straightest_path,
};
pub use top::planner::{
    FollowConfig, FollowResult, FollowStatus, LOOKAHEAD, PathFollower, TURN_COST, WALL_COST,
    follow_to,
};
pub use top::walker::GraphStep;
