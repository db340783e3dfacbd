//! The maze tasks (paper §5.3-5.5): the cross maze with a fixed goal found under a sparse
//! reward ([`CrossFixedConfig`]), and the random-goal mazes — cross, skull, complex, D4RL's
//! three AntMazes and any user map — explored reward-free and then navigated to goals drawn by
//! seed ([`RandomGoalConfig`], [`AntMazeConfig`], [`MazeConfig`]).
//!
//! Every goal episode also reports its path efficiency: the shortest path from where the
//! episode starts to the goal on the arena's true walls ([`free_path_length`]) over the
//! distance the library covers in free space in the episode's steps (`free_space_speed` per
//! step). 1 would be a straight run at free-space speed along the best possible line.
//!
//! Every phase runs from where the last one left the ant: exploration ([`Explorer`](crate::Explorer)) from the
//! start, then each goal episode plans on the learnt graph and follows the plan with
//! Algorithm 1 ([`PathFollower`](crate::PathFollower)) from where the ant stands. With `return_to_start` (default)
//! the ant first walks back to the start node, also with Algorithm 1, so that every goal
//! episode starts where the paper's do (its episodes reset the ant to the start; ours never
//! teleport it); those steps are reported as `return_steps`, not as goal steps.

use std::collections::BTreeMap;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{AgentError, Result};
use crate::mid::dynamics::DynamicsSet;
use crate::mid::environment::{BehaviourPolicies, Environment};
use crate::seeds::seed_for;
use crate::tasks::free_path::free_path_length;
use crate::tasks::name::TaskName;
use crate::tasks::report::{TaskObserver, TaskResult};
use crate::tasks::results::mean_std;
use crate::tasks::run::{Run, explore_phase, follow_phase, graph_counters, position};
use crate::tasks::settings::{Common, graph_task_config};
use crate::top::graph::GridGraph;
use hrl_sim::{Arena, CROSS_GOALS, MazeMap, WallBox};

graph_task_config! {
    /// The fixed-goal cross maze (after SAC-LSP): the goal is unknown; the agent explores until
    /// the sparse reward fires, then goes to the node where it fired. Defaults are the paper's
    /// where it gives them.
    pub struct CrossFixedConfig {
        /// Motor gear (paper: 150).
        pub gear: u32 = 150,
        /// The goal (paper: (12, 0), the end of the cross's right arm).
        pub goal: [f64; 2] = CROSS_GOALS[2],
        /// The sparse reward is 1 while the ant is closer than this to the goal, else 0 (ours:
        /// 1.0, the waypoint task's radius).
        pub reward_radius: f64 = 1.0,
        /// Environment steps the search may take (the paper explores the whole cross in about
        /// 21 000).
        pub explore_budget: u64 = 200_000,
        /// Environment steps allowed to go to the goal node once it is found.
        pub goal_budget: u64 = 10_000,
    }
}

graph_task_config! {
    /// The random-goal mazes (cross, skull, complex): explore reward-free until no frontier is
    /// left, then `episodes` goal episodes, each to a goal drawn by seed. Defaults are the
    /// paper's where it gives them.
    pub struct RandomGoalConfig {
        /// Motor gear (paper: 150 for cross and skull, 30 for complex).
        pub gear: u32 = 150,
        /// Environment steps the exploration may take (paper: about 21 000 for the cross,
        /// 31 000 for the skull, 96 000 for the complex maze).
        pub explore_budget: u64 = 200_000,
        /// Goal episodes after the exploration (ours: 10).
        pub episodes: usize = 10,
        /// Environment steps allowed per goal episode (paper: goal reaching takes about 200 to
        /// 1000).
        pub goal_budget: u64 = 10_000,
        /// Walk back to the start node before each goal episode (steps reported as
        /// `return_steps`), so episodes start where the paper's do; false: each episode starts
        /// where the last ended.
        pub return_to_start: bool = true,
        /// Goal candidates (x, y); `null`: the task's own (cross: (6, -6), (6, 6), (12, 0);
        /// skull: its 4 `g` cells; complex: every free cell but the start's).
        pub goals: Option<Vec<[f64; 2]>> = None,
    }
}

/// The complex maze's `wall_cost`. The four-direction gear-30 ant walks a plan at its
/// free-space speed but cannot cut corners, so a shortest plan only puts it half a metre from
/// the walls, where it walks between two rows of nodes and replans every few steps. Keeping
/// it in the corridors' middle: seeds 0–4, 969.4 → 917.7 goal steps (2.0: 920.3 on seeds
/// 0–3 against 921.2). The eight-direction gear-150 library cuts corners itself, and the
/// cost made it slower (seeds 0–9: cross 146.1 → 158.2, skull 164.0 → 171.2), so the other
/// tasks keep [`WALL_COST`](crate::top::planner::WALL_COST).
pub const COMPLEX_WALL_COST: f64 = 1.0;

impl RandomGoalConfig {
    /// The defaults for `task` (its paper gear; the complex maze's wall cost).
    pub fn for_task(task: TaskName) -> Self {
        let mut c = Self {
            gear: task.gear(),
            ..Self::default()
        };
        if task == TaskName::Complex {
            c.wall_cost = COMPLEX_WALL_COST;
        }
        c
    }

    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        check_budgets(self.explore_budget, self.goal_budget)?;
        if self.episodes == 0 {
            return Err(invalid("episodes", "must be at least 1 (ours: 10)"));
        }
        self.common().validate()
    }

    /// The run plan for `task` in `arena`: goal candidates checked against the arena and the
    /// graph.
    pub(crate) fn resolve(&self, task: TaskName, arena: &Arena) -> Result<GoalTask> {
        self.validate()?;
        let candidates = match (&self.goals, task, arena) {
            (Some(g), _, _) => g.clone(),
            (None, TaskName::CrossRandom, _) => CROSS_GOALS.to_vec(),
            (None, TaskName::Complex, Arena::Maze(map)) => free_cells_but_start(map),
            (None, _, Arena::Maze(map)) => map.goal_positions(),
            (None, _, _) => {
                return Err(invalid(
                    "goals",
                    format!("task {task} has no goals of its own: give some"),
                ));
            }
        };
        GoalTask::new(
            arena.clone(),
            candidates,
            self.common(),
            Budgets {
                explore: self.explore_budget,
                goal: self.goal_budget,
                episodes: self.episodes,
                return_to_start: self.return_to_start,
            },
        )
    }
}

graph_task_config! {
    /// D4RL's AntMaze tasks (`antmaze_umaze`, `antmaze_medium`, `antmaze_large`: the
    /// `*_TEST` maps of `d4rl/locomotion/maze_env.py`, 4 m cells): explore reward-free from
    /// D4RL's start, then `episodes` goal episodes to D4RL's evaluation goal (the map's `g`
    /// cell's centre), each from the start. Success is reported twice: ours (the goal reached
    /// within `goal_budget`) and D4RL's (within `d4rl_radius` of the goal within `d4rl_limit`
    /// steps of the episode's start).
    pub struct AntMazeConfig {
        /// Motor gear (150; 30 runs the gear-30 library).
        pub gear: u32 = 150,
        /// Environment steps the exploration may take.
        pub explore_budget: u64 = 200_000,
        /// Goal episodes after the exploration.
        pub episodes: usize = 10,
        /// Environment steps allowed per goal episode (our success criterion).
        pub goal_budget: u64 = 10_000,
        /// Walk back to the start before each goal episode (D4RL resets there).
        pub return_to_start: bool = true,
        /// D4RL's episode length (umaze 700, medium and large 1000).
        pub d4rl_limit: u64 = 1000,
        /// D4RL's success radius around the goal, metres (its sparse reward's: 0.5).
        pub d4rl_radius: f64 = 0.5,
    }
}

impl AntMazeConfig {
    /// The defaults for `task`: D4RL's episode limit for its map.
    pub fn for_task(task: TaskName) -> Self {
        Self {
            d4rl_limit: if task == TaskName::AntmazeUmaze {
                700
            } else {
                1000
            },
            ..Self::default()
        }
    }

    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        check_budgets(self.explore_budget, self.goal_budget)?;
        if self.episodes == 0 {
            return Err(invalid("episodes", "must be at least 1"));
        }
        if self.d4rl_limit == 0 {
            return Err(invalid("d4rl_limit", "must be at least 1 step"));
        }
        if !(self.d4rl_radius.is_finite() && self.d4rl_radius > 0.0) {
            return Err(invalid(
                "d4rl_radius",
                format!("must be positive and finite, got {}", self.d4rl_radius),
            ));
        }
        self.common().validate()
    }

    /// The run plan in `arena` (the task's D4RL map): its goal, D4RL's criterion.
    pub(crate) fn resolve(&self, arena: &Arena) -> Result<GoalTask> {
        self.validate()?;
        let Arena::Maze(map) = arena else {
            return Err(invalid("map", "an AntMaze task runs on its D4RL map"));
        };
        let mut task = GoalTask::new(
            arena.clone(),
            map.goal_positions(),
            self.common(),
            Budgets {
                explore: self.explore_budget,
                goal: self.goal_budget,
                episodes: self.episodes,
                return_to_start: self.return_to_start,
            },
        )?;
        task.d4rl = Some(D4rlCriterion {
            limit: self.d4rl_limit,
            radius: self.d4rl_radius,
        });
        Ok(task)
    }
}

graph_task_config! {
    /// A user map run like the random-goal mazes: `map` in the Gymnasium-Robotics format (one
    /// string per row, top row first: `1` wall, `0` free, `r` the start, `g` a goal), then
    /// reward-free exploration and goal episodes.
    pub struct MazeConfig {
        /// Motor gear (150 or 30).
        pub gear: u32 = 150,
        /// The map rows (required), e.g. `["11111", "1r001", "11101", "1g001", "11111"]`.
        pub map: Vec<String> = Vec::new(),
        /// Cell size in metres (Gymnasium-Robotics' `maze_size_scaling`; antmaze: 4).
        pub scale: f64 = 4.0,
        /// Wall height in metres; `null`: half the cell size (the Gymnasium-Robotics ratio).
        pub wall_height: Option<f64> = None,
        /// Goal candidates (x, y); `null`: the map's `g` (and `c`) cells, or every free cell
        /// but the start's when it has none.
        pub goals: Option<Vec<[f64; 2]>> = None,
        /// Environment steps the exploration may take.
        pub explore_budget: u64 = 200_000,
        /// Goal episodes after the exploration.
        pub episodes: usize = 10,
        /// Environment steps allowed per goal episode.
        pub goal_budget: u64 = 10_000,
        /// Walk back to the start node before each goal episode (see [`RandomGoalConfig`]).
        pub return_to_start: bool = true,
    }
}

impl MazeConfig {
    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        check_budgets(self.explore_budget, self.goal_budget)?;
        if self.episodes == 0 {
            return Err(invalid("episodes", "must be at least 1"));
        }
        self.common().validate()?;
        self.map()?;
        Ok(())
    }

    /// The parsed map.
    pub fn map(&self) -> Result<MazeMap> {
        if self.map.is_empty() {
            return Err(invalid(
                "map",
                "the maze task needs a map: one string per row, e.g. [\"11111\", \"1r001\", \
                 \"11101\", \"1g001\", \"11111\"]",
            ));
        }
        let height = self.wall_height.unwrap_or(0.5 * self.scale);
        Ok(MazeMap::parse(&self.map, self.scale, height)?)
    }

    /// The run plan: the map's arena and goal candidates.
    pub(crate) fn resolve(&self) -> Result<GoalTask> {
        self.validate()?;
        let map = self.map()?;
        let candidates = match &self.goals {
            Some(g) => g.clone(),
            None if !map.goal_cells().is_empty() => map.goal_positions(),
            None => free_cells_but_start(&map),
        };
        GoalTask::new(
            Arena::Maze(map),
            candidates,
            self.common(),
            Budgets {
                explore: self.explore_budget,
                goal: self.goal_budget,
                episodes: self.episodes,
                return_to_start: self.return_to_start,
            },
        )
    }
}

impl CrossFixedConfig {
    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        check_budgets(self.explore_budget, self.goal_budget)?;
        if !(self.reward_radius.is_finite() && self.reward_radius > 0.0) {
            return Err(invalid(
                "reward_radius",
                format!("must be positive and finite, got {}", self.reward_radius),
            ));
        }
        if self.goal.iter().any(|v| !v.is_finite()) {
            return Err(invalid(
                "goal",
                format!("must be finite, got {:?}", self.goal),
            ));
        }
        self.common().validate()
    }
}

fn invalid(field: &'static str, reason: impl Into<String>) -> AgentError {
    AgentError::InvalidConfig {
        field,
        reason: reason.into(),
    }
}

fn check_budgets(explore: u64, goal: u64) -> Result<()> {
    if explore == 0 {
        return Err(invalid("explore_budget", "must be at least 1 step"));
    }
    if goal == 0 {
        return Err(invalid("goal_budget", "must be at least 1 step"));
    }
    Ok(())
}

fn free_cells_but_start(map: &MazeMap) -> Vec<[f64; 2]> {
    let start = map.reset_cell();
    map.free_cells()
        .into_iter()
        .filter(|&c| c != start)
        .map(|(r, c)| map.cell_center(r, c))
        .collect()
}

/// Step budgets and episode count of a random-goal run.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Budgets {
    explore: u64,
    goal: u64,
    episodes: usize,
    return_to_start: bool,
}

/// D4RL's success criterion: within `radius` of the goal within `limit` steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct D4rlCriterion {
    limit: u64,
    radius: f64,
}

/// A random-goal run, resolved: arena, graph, goal candidates, budgets.
#[derive(Debug, Clone)]
pub(crate) struct GoalTask {
    graph: GridGraph,
    candidates: Vec<[f64; 2]>,
    common: Common,
    budgets: Budgets,
    start: [f64; 2],
    free_area_m2: Option<f64>,
    /// The arena's walls, for the true shortest paths.
    walls: Vec<WallBox>,
    d4rl: Option<D4rlCriterion>,
}

impl GoalTask {
    /// Uses `speed` (metres per step) for the path efficiency unless the config gave one.
    pub(crate) fn with_library_speed(mut self, speed: Option<f64>) -> Self {
        if self.common.free_space_speed.is_none() {
            self.common.free_space_speed = speed;
        }
        self
    }

    /// The shortest path on the true walls from `from` to `goal`, within the graph's grid.
    fn shortest_path(&self, from: [f64; 2], goal: [f64; 2]) -> Option<f64> {
        let (o, shape, sp) = (
            self.graph.origin(),
            self.graph.shape(),
            self.graph.spacing(),
        );
        let max = [
            o[0] + (shape[0].saturating_sub(1)) as f64 * sp[0],
            o[1] + (shape[1].saturating_sub(1)) as f64 * sp[1],
        ];
        free_path_length(&self.walls, o, max, from, goal)
    }
}

impl GoalTask {
    fn new(
        arena: Arena,
        candidates: Vec<[f64; 2]>,
        common: Common,
        budgets: Budgets,
    ) -> Result<Self> {
        let graph = GridGraph::for_arena(&arena, &common.graph(None))?;
        if candidates.is_empty() {
            return Err(invalid("goals", "no goal candidates"));
        }
        let walls = arena.walls();
        for (i, g) in candidates.iter().enumerate() {
            if g.iter().any(|v| !v.is_finite()) || !graph.covers(*g) {
                return Err(invalid(
                    "goals",
                    format!("goal {i} {g:?} lies outside the arena's grid"),
                ));
            }
            if let Some(w) = walls.iter().position(|w| w.contains(*g, 0.0)) {
                return Err(invalid(
                    "goals",
                    format!("goal {i} {g:?} lies inside wall {w}"),
                ));
            }
        }
        let free_area_m2 = match &arena {
            Arena::Maze(m) => Some(m.free_cells().len() as f64 * m.scale() * m.scale()),
            _ => None,
        };
        Ok(Self {
            graph,
            candidates,
            common,
            budgets,
            start: arena.start(),
            free_area_m2,
            walls,
            d4rl: None,
        })
    }
}

/// Explore, then goal episodes (see the module docs).
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_random<E, P>(
    task: TaskName,
    seed: u64,
    t: &GoalTask,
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
    let mut run = Run::new(observer, t.common.progress_every);
    let mut rng = ChaCha8Rng::seed_from_u64(seed_for(seed, 2));
    run.point(0.0);
    let explored = explore_phase(
        env,
        policies,
        dynamics,
        t.graph.clone(),
        t.common.explore(t.budgets.explore, seed_for(seed, 1)),
        &mut run,
        (0.0, 0.6),
        &mut |_, _| false,
    )?;
    let explore_steps = explored.steps;
    let mut graph = explored.graph;
    run.point(0.0);
    tracing::info!(
        %task,
        seed,
        explore_steps,
        complete = explored.complete,
        visited = graph.counts().visited,
        "exploration done"
    );

    let start_node = graph.nearest_node(t.start);
    let start_pos = graph.position(start_node);
    let episodes = t.budgets.episodes;
    let (mut goal_steps, mut return_steps) = (Vec::new(), Vec::new());
    let (mut efficiency, mut d4rl_steps) = (Vec::new(), Vec::new());
    let mut reached = 0usize;
    let mut replans = 0usize;
    run.phase("goal", position(env))?;
    for i in 0..episodes {
        run.set_fraction(0.6 + 0.4 * i as f64 / episodes as f64);
        let leg_seed = |k: u64| seed_for(seed, 100 + 2 * i as u64 + k);
        if t.budgets.return_to_start && graph.nearest_node(position(env)) != start_node {
            let before = run.env_steps;
            let (r, g, _) = follow_phase(
                env,
                policies,
                dynamics,
                graph,
                start_pos,
                t.common.follow(t.budgets.goal, leg_seed(0)),
                &mut run,
                &mut |_, _| false,
            )?;
            graph = g;
            return_steps.push((run.env_steps - before) as f64);
            if !r.reached {
                tracing::warn!(episode = i, status = ?r.status, "return to the start failed");
            }
        }
        // The goal is drawn among candidates away from the agent's node, so that no episode
        // is over before it starts.
        let here = graph.nearest_node(position(env));
        let away: Vec<[f64; 2]> = t
            .candidates
            .iter()
            .copied()
            .filter(|&g| graph.nearest_node(g) != here)
            .collect();
        let pool = if away.is_empty() {
            &t.candidates
        } else {
            &away
        };
        let goal = pool[rng.random_range(0..pool.len())];
        let shortest = t.shortest_path(position(env), goal);
        // Steps of the leg so far, and the first at which the ant was within D4RL's radius.
        let (mut steps, mut within) = (0_u64, None);
        let (r, g, _) = follow_phase(
            env,
            policies,
            dynamics,
            graph,
            goal,
            t.common.follow(t.budgets.goal, leg_seed(1)),
            &mut run,
            &mut |_, p| {
                steps += 1;
                if let Some(c) = t.d4rl
                    && within.is_none()
                    && (p[0] - goal[0]).hypot(p[1] - goal[1]) <= c.radius
                {
                    within = Some(steps);
                }
                false
            },
        )?;
        graph = g;
        replans += r.plans.len().saturating_sub(1);
        let mut leg_efficiency = None;
        if r.reached {
            reached += 1;
            goal_steps.push(r.steps as f64);
            if let (Some(len), Some(speed)) = (shortest, t.common.free_space_speed)
                && r.steps > 0
            {
                leg_efficiency = Some(len / (r.steps as f64 * speed));
                efficiency.extend(leg_efficiency);
            }
        }
        if let (Some(c), Some(s)) = (t.d4rl, within)
            && s <= c.limit
        {
            d4rl_steps.push(s as f64);
        }
        tracing::info!(
            %task,
            seed,
            episode = i,
            goal_x = goal[0],
            goal_y = goal[1],
            reached = r.reached,
            steps = r.steps,
            falls = r.falls,
            replans = r.plans.len().saturating_sub(1),
            deviations = r.deviations,
            blocked = r.blocked.len(),
            status = ?r.status,
            shortest_path = ?shortest,
            travelled = r
                .trajectory
                .windows(2)
                .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
                .sum::<f64>(),
            path_efficiency = ?leg_efficiency,
            d4rl_within = ?within,
            "goal episode"
        );
        run.set("episodes_done", (i + 1) as f64);
        run.set("goals_reached", reached as f64);
        graph_counters(&mut run, &graph);
        run.point(reached as f64 / (i + 1) as f64);
        run.report()?;
    }

    let c = graph.counts();
    let mut m = BTreeMap::new();
    m.insert("explore_steps".into(), explore_steps as f64);
    m.insert("explored".into(), f64::from(u8::from(explored.complete)));
    if let Some((mean, std)) = mean_std(&goal_steps) {
        m.insert("goal_steps".into(), mean);
        m.insert("goal_steps_std".into(), std);
    }
    if let Some((mean, _)) = mean_std(&return_steps) {
        m.insert("return_steps".into(), mean);
    }
    m.insert("success_rate".into(), reached as f64 / episodes as f64);
    if let Some((mean, _)) = mean_std(&efficiency) {
        m.insert("path_efficiency".into(), mean);
    }
    if t.d4rl.is_some() {
        m.insert(
            "d4rl_success_rate".into(),
            d4rl_steps.len() as f64 / episodes as f64,
        );
        if let Some((mean, _)) = mean_std(&d4rl_steps) {
            m.insert("d4rl_steps".into(), mean);
        }
    }
    m.insert("episodes".into(), episodes as f64);
    m.insert("replans".into(), replans as f64);
    m.insert("nodes_visited".into(), c.visited as f64);
    m.insert("edges_feasible".into(), c.feasible as f64);
    m.insert("edges_blocked".into(), c.blocked as f64);
    if let Some(a) = t.free_area_m2 {
        m.insert("free_area_m2".into(), a);
        m.insert("explore_steps_per_m2".into(), explore_steps as f64 / a);
    }
    run.finish(task, seed, m, Some(graph), started)
}

/// The fixed-goal cross maze: explore until the sparse reward fires, then go to that node.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_fixed<E, P>(
    task: TaskName,
    seed: u64,
    c: &CrossFixedConfig,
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
    let common = c.common();
    let arena = Arena::builtin("cross")?;
    let graph = GridGraph::for_arena(&arena, &common.graph(None))?;
    let mut run = Run::new(observer, common.progress_every);
    run.point(0.0);
    let (goal, radius) = (c.goal, c.reward_radius);
    let mut found_at: Option<[f64; 2]> = None;
    let explored = explore_phase(
        env,
        policies,
        dynamics,
        graph,
        common.explore(c.explore_budget, seed_for(seed, 1)),
        &mut run,
        (0.0, 0.9),
        &mut |_, p| {
            let hit = (p[0] - goal[0]).hypot(p[1] - goal[1]) < radius;
            if hit {
                found_at = Some(p);
            }
            hit
        },
    )?;
    let search_steps = explored.steps;
    let mut graph = explored.graph;
    let mut m = BTreeMap::new();
    m.insert("explore_steps".into(), search_steps as f64);
    m.insert("explored".into(), f64::from(u8::from(explored.complete)));
    m.insert("found".into(), f64::from(u8::from(found_at.is_some())));
    let mut success = false;
    if let Some(p) = found_at {
        run.point(0.0);
        let node = graph.nearest_node(p);
        let target = graph.position(node);
        run.phase("goal", position(env))?;
        let (r, g, _) = follow_phase(
            env,
            policies,
            dynamics,
            graph,
            target,
            common.follow(c.goal_budget, seed_for(seed, 100)),
            &mut run,
            &mut |_, _| false,
        )?;
        graph = g;
        success = r.reached;
        m.insert("goal_steps".into(), r.steps as f64);
        if success {
            m.insert("success_steps".into(), run.env_steps as f64);
            run.point(1.0);
        }
    } else {
        tracing::warn!(
            %task,
            seed,
            steps = search_steps,
            "the sparse reward never fired: goal not found"
        );
        run.point(0.0);
    }
    m.insert("success".into(), f64::from(u8::from(success)));
    m.insert("success_rate".into(), f64::from(u8::from(success)));
    let cts = graph.counts();
    m.insert("nodes_visited".into(), cts.visited as f64);
    m.insert("edges_feasible".into(), cts.feasible as f64);
    m.insert("edges_blocked".into(), cts.blocked as f64);
    run.set("goals_reached", f64::from(u8::from(success)));
    run.finish(task, seed, m, Some(graph), started)
}
