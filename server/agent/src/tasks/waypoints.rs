//! Waypoint navigation (paper §5.2): in free space (gear 30), reach (5, 0), (5, 5), (-5, 5),
//! (-5, 0) and (5, 0) again, in order. The reward is sparse: 1 only while the ant is within
//! 1.0 of the *next* waypoint, which then becomes the one after. The agent is not told where
//! the waypoints are.
//!
//! The agent explores the region `[-8, 8]²` with its graph (reward-free exploration, watching
//! the reward), remembering where each reward fired. What exploration did not find it then
//! searches for: it walks (Algorithm 1) to the closest visited node, by path, that it has not
//! stood nearest to since the current waypoint became the next one; with waypoints on grid
//! nodes, standing nearest to a waypoint's node puts the ant within 1.0 of it, so the search
//! finds every reachable waypoint. With `laps` above 1 the series is repeated, each waypoint
//! first sought where its reward fired before, then (should that node miss the reward's
//! radius) at the nodes around that place, nearest first. The metric is the number of waypoints reached
//! against environment steps (the curve), and in all.

use std::collections::{BTreeMap, HashSet};
use std::time::Instant;

use crate::error::{AgentError, Result};
use crate::mid::dynamics::DynamicsSet;
use crate::mid::environment::{BehaviourPolicies, Environment};
use crate::seeds::seed_for;
use crate::tasks::name::TaskName;
use crate::tasks::report::{TaskObserver, TaskResult};
use crate::tasks::run::{Run, explore_phase, follow_phase, position};
use crate::tasks::settings::graph_task_config;
use crate::top::graph::{GridBounds, GridGraph, NodeId};
use crate::top::paths::shortest_paths;
use crate::top::planner::FollowStatus;

/// The paper's waypoints, in order.
pub const PAPER_WAYPOINTS: [[f64; 2]; 5] =
    [[5.0, 0.0], [5.0, 5.0], [-5.0, 5.0], [-5.0, 0.0], [5.0, 0.0]];

graph_task_config! {
    /// The waypoint task; defaults are the paper's where it gives them.
    pub struct WaypointsConfig {
        /// Motor gear (paper: 30).
        pub gear: u32 = 30,
        /// The waypoints, in order (paper: (5, 0), (5, 5), (-5, 5), (-5, 0), then (5, 0)
        /// again).
        pub waypoints: Vec<[f64; 2]> = PAPER_WAYPOINTS.to_vec(),
        /// The reward fires within this distance of the next waypoint (paper: 1.0).
        pub reward_radius: f64 = 1.0,
        /// The region the graph covers and exploration maps (paper: [-8, 8]²).
        pub region: GridBounds = GridBounds { min: [-8.0, -8.0], max: [8.0, 8.0] },
        /// Environment steps the exploration may take (ours: 200 000).
        pub explore_budget: u64 = 200_000,
        /// Environment steps allowed per leg of the search (to one node).
        pub leg_budget: u64 = 5_000,
        /// Environment steps of the whole run, exploration included (ours: 400 000).
        pub budget: u64 = 400_000,
        /// Times the series is run (ours: 1, the paper's single series of 5).
        pub laps: usize = 1,
    }
}

fn invalid(field: &'static str, reason: impl Into<String>) -> AgentError {
    AgentError::InvalidConfig {
        field,
        reason: reason.into(),
    }
}

impl WaypointsConfig {
    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        self.common().validate()?;
        if self.waypoints.is_empty() {
            return Err(invalid("waypoints", "needs at least one waypoint"));
        }
        let r = &self.region;
        for (i, w) in self.waypoints.iter().enumerate() {
            let inside = (0..2).all(|d| w[d].is_finite() && r.min[d] <= w[d] && w[d] <= r.max[d]);
            if !inside {
                return Err(invalid(
                    "waypoints",
                    format!("waypoint {i} {w:?} lies outside the region {r:?}"),
                ));
            }
        }
        if !(self.reward_radius.is_finite() && self.reward_radius > 0.0) {
            return Err(invalid(
                "reward_radius",
                format!(
                    "must be positive and finite (paper: 1.0), got {}",
                    self.reward_radius
                ),
            ));
        }
        for (field, v) in [
            ("explore_budget", self.explore_budget),
            ("leg_budget", self.leg_budget),
            ("budget", self.budget),
        ] {
            if v == 0 {
                return Err(invalid(field, "must be at least 1 step"));
            }
        }
        if self.laps == 0 {
            return Err(invalid("laps", "must be at least 1 (paper: 1)"));
        }
        // Builds the grid once: checks the region against the spacing and the node limit.
        GridGraph::new(&self.common().graph(Some(self.region)))?;
        Ok(())
    }
}

/// The reward and what the agent remembers of it.
struct Reward {
    waypoints: Vec<[f64; 2]>,
    radius: f64,
    /// Index into the repeated series (`laps * n`) of the next waypoint.
    next: usize,
    total: usize,
    /// Where each waypoint's reward last fired.
    remembered: Vec<Option<[f64; 2]>>,
    /// Nodes the agent stood nearest to since the next waypoint became the next.
    swept: HashSet<NodeId>,
    /// Environment step of each reward.
    times: Vec<u64>,
    /// A copy of the grid for nearest-node lookups (geometry only).
    grid: GridGraph,
}

impl Reward {
    /// Books the position after a step; `true` when the reward fired.
    fn observe(&mut self, run: &mut Run<'_>, p: [f64; 2]) -> bool {
        self.swept.insert(self.grid.nearest_node(p));
        if self.next >= self.total {
            return false;
        }
        let k = self.next % self.waypoints.len();
        let w = self.waypoints[k];
        if (p[0] - w[0]).hypot(p[1] - w[1]) >= self.radius {
            return false;
        }
        self.remembered[k] = Some(p);
        self.next += 1;
        self.swept.clear();
        self.swept.insert(self.grid.nearest_node(p));
        self.times.push(run.env_steps);
        run.point(self.next as f64);
        run.set("waypoints_reached", self.next as f64);
        run.set_fraction(self.next as f64 / self.total as f64);
        tracing::debug!(waypoint = k, env_steps = run.env_steps, "waypoint reached");
        true
    }

    fn done(&self) -> bool {
        self.next >= self.total
    }
}

/// The next node to search: among the visited, unswept nodes reachable from `from`, the one
/// closest to `near` (where this waypoint's reward fired before) when given, else the closest
/// by path; ties go to the shorter path, then the lower node index.
fn next_search_node(
    graph: &GridGraph,
    from: NodeId,
    swept: &HashSet<NodeId>,
    near: Option<[f64; 2]>,
) -> Result<Option<NodeId>> {
    let sp = shortest_paths(graph, from)?;
    let mut best: Option<(f64, f64, usize, NodeId)> = None;
    for n in graph.visited_nodes() {
        if swept.contains(&n) {
            continue;
        }
        let Some(d) = sp.distance(n) else { continue };
        let first = near.map_or(d, |q| {
            let p = graph.position(n);
            (p[0] - q[0]).hypot(p[1] - q[1])
        });
        let key = (first, d, graph.index(n), n);
        if best.as_ref().is_none_or(|b| {
            key.0
                .total_cmp(&b.0)
                .then(key.1.total_cmp(&b.1))
                .then(key.2.cmp(&b.2))
                .is_lt()
        }) {
            best = Some(key);
        }
    }
    Ok(best.map(|b| b.3))
}

/// Runs the waypoint task (see the module docs).
#[allow(clippy::too_many_arguments)]
pub(crate) fn run<E, P>(
    task: TaskName,
    seed: u64,
    c: &WaypointsConfig,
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
    let graph = GridGraph::new(&common.graph(Some(c.region)))?;
    let n = c.waypoints.len();
    let mut reward = Reward {
        waypoints: c.waypoints.clone(),
        radius: c.reward_radius,
        next: 0,
        total: n * c.laps,
        remembered: vec![None; n],
        swept: HashSet::new(),
        times: Vec::new(),
        grid: graph.clone(),
    };
    let mut run = Run::new(observer, common.progress_every);
    run.point(0.0);
    run.set("waypoints_reached", 0.0);
    let explored = explore_phase(
        env,
        policies,
        dynamics,
        graph,
        common.explore(c.explore_budget.min(c.budget), seed_for(seed, 1)),
        &mut run,
        (0.0, 0.0),
        &mut |run, p| {
            reward.observe(run, p);
            reward.done()
        },
    )?;
    let explore_steps = explored.steps;
    let mut graph = explored.graph;
    tracing::info!(
        seed,
        explore_steps,
        complete = explored.complete,
        reached = reward.next,
        "waypoint exploration done"
    );

    run.phase("search", position(env))?;
    let mut lap = reward.next / n;
    // Whether the remembered place of the current next waypoint was already tried.
    let mut tried_memory = false;
    let mut legs = 0u64;
    while !reward.done() && run.env_steps < c.budget {
        if reward.next / n != lap {
            lap = reward.next / n;
            run.phase(&format!("lap {}", lap + 1), position(env))?;
        }
        let next_before = reward.next;
        // Standing within the radius already (e.g. the series ends where it starts).
        if reward.observe(&mut run, position(env)) {
            tried_memory = false;
            continue;
        }
        let k = reward.next % n;
        let here = graph.nearest_node(position(env));
        let (target, sweeping) = match reward.remembered[k] {
            Some(p) if !tried_memory => {
                tried_memory = true;
                (graph.position(graph.nearest_node(p)), None)
            }
            remembered => match next_search_node(&graph, here, &reward.swept, remembered)? {
                Some(node) => (graph.position(node), Some(node)),
                None => {
                    tracing::warn!(
                        waypoint = k,
                        "every reachable node was searched without the reward firing"
                    );
                    break;
                }
            },
        };
        let budget = c.leg_budget.min(c.budget - run.env_steps);
        legs += 1;
        let (r, g, _) = follow_phase(
            env,
            policies,
            dynamics,
            graph,
            target,
            common.follow(budget, seed_for(seed, 100 + legs)),
            &mut run,
            &mut |run, p| reward.observe(run, p),
        )?;
        graph = g;
        if reward.next != next_before {
            tried_memory = false;
        } else if let Some(node) = sweeping {
            // Reached or not, the node is not tried again for this waypoint: a leg that could
            // not get there would only fail again.
            reward.swept.insert(node);
            if r.status == FollowStatus::Unreachable {
                tracing::debug!(%node, "search node unreachable");
            }
        }
        run.set_fraction(run.env_steps as f64 / c.budget as f64);
    }

    let mut m = BTreeMap::new();
    m.insert("waypoints_reached".into(), reward.next as f64);
    m.insert("waypoints_total".into(), reward.total as f64);
    m.insert(
        "waypoints_reached_first_lap".into(),
        reward.next.min(n) as f64,
    );
    m.insert("explore_steps".into(), explore_steps as f64);
    m.insert("explored".into(), f64::from(u8::from(explored.complete)));
    m.insert(
        "success_rate".into(),
        reward.next as f64 / reward.total as f64,
    );
    if reward.times.len() >= n {
        m.insert("first_lap_steps".into(), reward.times[n - 1] as f64);
    }
    let lap_ends: Vec<u64> = (1..=c.laps)
        .filter_map(|l| reward.times.get(l * n - 1).copied())
        .collect();
    if lap_ends.len() >= 2 {
        let later: Vec<f64> = lap_ends.windows(2).map(|w| (w[1] - w[0]) as f64).collect();
        m.insert(
            "lap_steps".into(),
            later.iter().sum::<f64>() / later.len() as f64,
        );
    }
    let cts = graph.counts();
    m.insert("nodes_visited".into(), cts.visited as f64);
    m.insert("edges_feasible".into(), cts.feasible as f64);
    m.insert("edges_blocked".into(), cts.blocked as f64);
    run.finish(task, seed, m, Some(graph), started)
}
