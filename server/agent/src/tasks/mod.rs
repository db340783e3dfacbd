//! The paper's experiments (section 5), each a seeded, reproducible run with its metric.
//!
//! - [`name`] — [`TaskName`]; [`spec`] — [`TaskSpec`] (task, seed, config overrides) and the
//!   [`TaskConfig`] it resolves to; [`settings`] — what every graph task shares.
//! - [`report`] — progress and cancellation ([`TaskProgress`], [`TaskObserver`]) and
//!   [`TaskResult`]; [`dispatch`] — [`run_task`] on the MuJoCo Ant and [`run_task_with`] in any
//!   environment.
//! - [`free_space`] — goals in free space (normalised distance, paper §5.1).
//! - [`waypoints`] — five waypoints in order under a sparse reward (paper §5.2).
//! - [`maze`] — the cross maze with a fixed goal, and the random-goal mazes (cross, skull,
//!   complex, any user map): reward-free exploration, then goal episodes (paper §5.3-5.5).
//! - [`results`] — the paper's table of explore and goal steps beside ours, CSV and curves.

pub mod dispatch;
pub mod free_path;
pub mod free_space;
pub mod maze;
pub mod name;
pub mod report;
pub mod results;
pub(crate) mod run;
pub mod settings;
pub mod spec;
pub mod waypoints;

pub use dispatch::{run_task, run_task_filmed, run_task_with};
pub use free_space::FreeSpaceTaskConfig;
pub use maze::{AntMazeConfig, CrossFixedConfig, MazeConfig, RandomGoalConfig};
pub use name::TaskName;
pub use report::{CurvePoint, MAX_TRAJECTORY_POINTS, TaskObserver, TaskProgress, TaskResult};
pub use results::{
    ResultsTable, TableRow, curves_csv, curves_svg, mean_curve, mean_std, paper_value, results_csv,
};
pub use spec::{Overrides, TaskConfig, TaskSpec};
pub use waypoints::{PAPER_WAYPOINTS, WaypointsConfig};
