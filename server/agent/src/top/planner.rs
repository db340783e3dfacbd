//! Planning on the learnt graph and following the plan (paper §2.4, Algorithm 1).
//!
//! - [`PathFollower`] — Algorithm 1: plan a path from the agent's nearest node to the goal node,
//!   give the path's nodes one by one to the mid level ([`Navigator`](crate::Navigator)) as subgoals, each reached
//!   when closer than T and allowed M steps. Where the paper returns `false` after M steps, we
//!   mark that edge blocked and replan; we also replan when the agent leaves the path (its
//!   nearest node is not on the remaining path), as the paper's text says. The run ends when
//!   the goal node is reached, when no feasible path is left, or when the step budget is spent.
//!   Motion along the way keeps updating the graph exactly as in exploration.
//!   The walking itself (subgoal rules, stepping a pinned agent free) is in
//!   [`walker`](super::walker); the paths in [`paths`](super::paths).
//!
//! The follower owns the graph while it runs (it learns from the run) and hands it back from
//! [`PathFollower::finish`]; it holds no borrow of the environment, the policies or the
//! dynamics, so it can be stepped from a worker that streams progress.

use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::mid::dynamics::DynamicsSet;
use crate::mid::environment::{BehaviourPolicies, Environment};
use crate::mid::navigation::{NavigationConfig, StepRecord};
use crate::top::graph::{Edge, EdgeState, GraphChange, GridGraph, NodeId};
use crate::top::paths::straightest_path;
use crate::top::walker::{GraphStep, SubgoalRule, WalkEvent, Walker, planning_node};

/// Settings of [`PathFollower`]; M and T come from the graph's [`crate::GraphConfig`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FollowConfig {
    /// Environment steps allowed in all (ours: 10 000; the paper's goal phase takes about 200
    /// to 1000 steps).
    pub budget: u64,
    /// The mid level. Its `threshold` and `stop_at_goal` are replaced by the graph's T and
    /// `true`: every subgoal ends when reached.
    pub navigation: NavigationConfig,
    /// Also plan over unknown edges between two visited nodes, at this multiple of their
    /// length (ours: 1.5; `null` = feasible edges only, the paper). See [`shortest_paths_over`](crate::shortest_paths_over).
    pub unknown_edge_cost: Option<f64>,
    /// Each change of direction along a plan counts as this many spacings of extra length,
    /// the first step compared with the agent's motion (ours: [`TURN_COST`]; 0: any shortest path,
    /// the paper). See [`straightest_path`].
    pub turn_cost: f64,
    /// Each edge into a node beside a wall counts this many times its length on top (default
    /// [`WALL_COST`], 0: no clearance, the paper; the complex maze task uses 1). See
    /// [`straightest_path`].
    pub wall_cost: f64,
    /// While the path runs straight on past a subgoal, the MPC aims at the node up to this
    /// many nodes further (ours: [`LOOKAHEAD`]; 0: at the subgoal, the paper).
    pub lookahead: usize,
    /// Before every step the MPC aims at the furthest node of the plan, at most this many
    /// nodes past the subgoal, that a straight line from the ant reaches through cells joined
    /// by feasible edges, cutting the plan's corners across known ground (default [`SIGHT`],
    /// 0: off, as the paper; it helped cross and hurt skull and the U-maze with the
    /// four-direction `gear150`). Where none is in sight, `lookahead` applies.
    pub sight: usize,
}

/// [`FollowConfig::turn_cost`]'s default.
pub const TURN_COST: f64 = 1.0;

/// [`FollowConfig::wall_cost`]'s default (the gear-150 tasks'; see
/// [`crate::tasks::maze::COMPLEX_WALL_COST`]).
pub const WALL_COST: f64 = 0.0;

/// [`FollowConfig::lookahead`]'s default.
pub const LOOKAHEAD: usize = 2;

/// [`FollowConfig::sight`]'s default.
pub const SIGHT: usize = 0;

impl Default for FollowConfig {
    fn default() -> Self {
        Self {
            budget: 10_000,
            navigation: NavigationConfig::default(),
            unknown_edge_cost: Some(1.5),
            turn_cost: TURN_COST,
            wall_cost: WALL_COST,
            lookahead: LOOKAHEAD,
            sight: SIGHT,
        }
    }
}

impl FollowConfig {
    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        if self.budget == 0 {
            return Err(AgentError::InvalidConfig {
                field: "budget",
                reason: "must be at least 1 step".into(),
            });
        }
        if self
            .unknown_edge_cost
            .is_some_and(|c| !(c.is_finite() && c >= 1.0))
        {
            return Err(AgentError::InvalidConfig {
                field: "unknown_edge_cost",
                reason: "must be a finite factor >= 1 (or null)".into(),
            });
        }
        if !(self.turn_cost.is_finite() && self.turn_cost >= 0.0) {
            return Err(AgentError::InvalidConfig {
                field: "turn_cost",
                reason: format!("must be finite and >= 0, got {}", self.turn_cost),
            });
        }
        if !(self.wall_cost.is_finite() && self.wall_cost >= 0.0) {
            return Err(AgentError::InvalidConfig {
                field: "wall_cost",
                reason: format!("must be finite and >= 0, got {}", self.wall_cost),
            });
        }
        self.navigation.validate()
    }
}

/// Where a path following stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FollowStatus {
    /// On the way.
    Running,
    /// The goal node was reached within T.
    Reached,
    /// No feasible path from the agent's node to the goal node (at the start: the goal is not
    /// in the explored component; later: the edges that led there turned out blocked).
    Unreachable,
    /// The step budget is spent.
    BudgetExhausted,
}

/// The outcome of a path following.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FollowResult {
    /// The goal asked for (x, y).
    pub goal: [f64; 2],
    /// The goal node: the node nearest to `goal`.
    pub goal_node: NodeId,
    /// Why it ended (or `running`).
    pub status: FollowStatus,
    /// Whether the goal node was reached.
    pub reached: bool,
    /// Environment steps taken.
    pub steps: u64,
    /// Falls (each recovered in place by the environment).
    pub falls: u64,
    /// Position at the start.
    pub start: [f64; 2],
    /// Position at the end.
    pub final_position: [f64; 2],
    /// Distance from the final position to the goal node.
    pub final_distance: f64,
    /// Every path planned, in order (the first plan, then each replan).
    pub plans: Vec<Vec<NodeId>>,
    /// Edges found blocked on the way (a subgoal not reached within M steps).
    pub blocked: Vec<Edge>,
    /// Replans because the agent left the path.
    pub deviations: u64,
    /// Positions: the start, then after every step.
    pub trajectory: Vec<[f64; 2]>,
    /// How often each behaviour ran.
    pub behaviour_counts: Vec<u64>,
    /// The mid level's per-step records (empty when `navigation.record` is off).
    pub records: Vec<StepRecord>,
}

/// Algorithm 1 with replanning, one environment step at a time. See the module docs.
#[derive(Debug, Clone)]
pub struct PathFollower {
    budget: u64,
    unknown_edge_cost: Option<f64>,
    turn_cost: f64,
    wall_cost: f64,
    graph: GridGraph,
    walker: Walker,
    goal: [f64; 2],
    goal_node: NodeId,
    status: FollowStatus,
    start: [f64; 2],
    plans: Vec<Vec<NodeId>>,
    blocked: Vec<Edge>,
    /// Edges this run blocked that had been crossed before, latest last (see [`Self::plan`]).
    stumbled: Vec<Edge>,
    /// Edges given back once already: a second failure on one stands.
    given_back: Vec<Edge>,
    deviations: u64,
    trajectory: Vec<[f64; 2]>,
}

impl PathFollower {
    /// Plans from the agent's nearest node in `env` to the node nearest `goal` (x, y) on
    /// `graph`'s feasible edges. `goal` must lie in the grid's area. With no feasible path the
    /// follower starts (and stays) [`FollowStatus::Unreachable`], having taken no step.
    pub fn new<E: Environment + ?Sized>(
        env: &E,
        mut graph: GridGraph,
        goal: [f64; 2],
        cfg: &FollowConfig,
    ) -> Result<Self> {
        cfg.validate()?;
        if !graph.covers(goal) {
            let o = graph.origin();
            let far = graph.position(NodeId::new(graph.shape()[0] - 1, graph.shape()[1] - 1));
            return Err(AgentError::BadInput {
                field: "goal",
                expected: format!(
                    "a finite point in the graph's area (nodes from {o:?} to {far:?}, give or \
                     take half a spacing)"
                ),
                got: format!("{goal:?}"),
            });
        }
        let mut changes = Vec::new();
        let walker = Walker::new(
            env,
            &mut graph,
            &cfg.navigation,
            SubgoalRule::goal_leg(cfg.lookahead, cfg.sight),
            &mut changes,
        )?;
        let start = walker.position();
        let mut f = Self {
            budget: cfg.budget,
            unknown_edge_cost: cfg.unknown_edge_cost,
            turn_cost: cfg.turn_cost,
            wall_cost: cfg.wall_cost,
            goal_node: graph.nearest_node(goal),
            graph,
            walker,
            goal,
            status: FollowStatus::Running,
            start,
            plans: Vec::new(),
            blocked: Vec::new(),
            stumbled: Vec::new(),
            given_back: Vec::new(),
            deviations: 0,
            trajectory: vec![start],
        };
        f.plan(env, &mut changes)?;
        Ok(f)
    }

    /// Plans from the agent's node and starts the leg, or ends the run.
    ///
    /// With no path left, an edge that this run blocked though the ant had crossed it before
    /// is given back (the latest first, each once) and the plan tried again: a stumble or a
    /// pinned leg next to a wall blocks such an edge, and when it was the only way between the
    /// ant and the goal the run would end unreachable. Seen on skull seed 4, where a pinned leg
    /// cut the ant's corner off and two episodes ended unreachable.
    fn plan<E: Environment + ?Sized>(
        &mut self,
        env: &E,
        changes: &mut Vec<GraphChange>,
    ) -> Result<()> {
        if self.walker.steps() >= self.budget {
            self.status = FollowStatus::BudgetExhausted;
            return Ok(());
        }
        let node = self.walker.node();
        loop {
            // Again after each edge given back: the agent's own node may be joined up now.
            let from = planning_node(&self.graph, node, self.walker.position());
            let Some(mut path) = straightest_path(
                &self.graph,
                from,
                self.goal_node,
                self.unknown_edge_cost,
                self.turn_cost,
                self.wall_cost,
                self.walker.motion(),
            )?
            else {
                if let Some(e) = self.stumbled.pop() {
                    tracing::debug!(a = %e.a, b = %e.b, "no path left: giving an edge back");
                    self.graph.mark_edge(e.a, e.b, EdgeState::Feasible)?;
                    changes.push(GraphChange::Edge(GridGraph::edge_of(
                        e.a,
                        e.b,
                        EdgeState::Feasible,
                    )));
                    self.given_back.push(e);
                    continue;
                }
                tracing::debug!(%from, to = %self.goal_node, "no feasible path to the goal");
                self.status = FollowStatus::Unreachable;
                return Ok(());
            };
            if from != node {
                path.insert(0, node);
            }
            tracing::trace!(
                step = self.walker.steps(),
                path = %path.iter().map(ToString::to_string).collect::<Vec<_>>().join(" "),
                "plan"
            );
            self.plans.push(path.clone());
            if self.walker.begin(env, &self.graph, path)? {
                self.status = FollowStatus::Reached;
            }
            return Ok(());
        }
    }

    /// Where the run stands.
    pub fn status(&self) -> FollowStatus {
        self.status
    }

    /// Whether no more steps will be taken.
    pub fn is_done(&self) -> bool {
        self.status != FollowStatus::Running
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.walker.steps()
    }

    /// The agent's position (x, y) as of the last step.
    pub fn position(&self) -> [f64; 2] {
        self.walker.position()
    }

    /// The agent's nearest node.
    pub fn node(&self) -> NodeId {
        self.walker.node()
    }

    /// The subgoal being approached.
    pub fn subgoal(&self) -> Option<NodeId> {
        self.walker.subgoal()
    }

    /// The rest of the current plan: the last node reached, then the subgoals to come.
    pub fn remaining_path(&self) -> &[NodeId] {
        self.walker.remaining()
    }

    /// The graph as updated by the run so far.
    pub fn graph(&self) -> &GridGraph {
        &self.graph
    }

    /// One control step (Algorithm 1's loop body), then replanning if the leg ended. Errors
    /// once the run is over.
    pub fn step<E, P>(
        &mut self,
        env: &mut E,
        policies: &P,
        dynamics: &DynamicsSet,
    ) -> Result<GraphStep>
    where
        E: Environment + ?Sized,
        P: BehaviourPolicies + ?Sized,
    {
        if self.is_done() {
            return Err(AgentError::InvalidState(format!(
                "path following is over ({:?} after {} steps)",
                self.status,
                self.steps()
            )));
        }
        let mut changes = Vec::new();
        let (record, event) =
            self.walker
                .step(env, policies, dynamics, &mut self.graph, &mut changes)?;
        self.trajectory.push(self.walker.position());
        match event {
            WalkEvent::Moving => {
                if self.walker.steps() >= self.budget {
                    self.status = FollowStatus::BudgetExhausted;
                }
            }
            WalkEvent::Arrived => self.status = FollowStatus::Reached,
            WalkEvent::Blocked { edge, was_feasible } => {
                tracing::debug!(a = %edge.a, b = %edge.b, "edge blocked; replanning");
                if was_feasible && !self.given_back.contains(&edge) {
                    self.stumbled.push(edge);
                }
                self.blocked.push(edge);
                self.plan(env, &mut changes)?;
            }
            WalkEvent::Failed => self.plan(env, &mut changes)?,
            WalkEvent::Deviated => {
                let [x, y] = self.walker.position();
                tracing::debug!(
                    step = self.walker.steps(),
                    x,
                    y,
                    node = %self.walker.node(),
                    "left the path; replanning"
                );
                self.deviations += 1;
                self.plan(env, &mut changes)?;
            }
        }
        Ok(GraphStep {
            record,
            node: self.walker.node(),
            changes,
            subgoal: self.walker.subgoal(),
            target: self.walker.target(),
        })
    }

    /// The result so far (the run may go on).
    pub fn result(&self) -> FollowResult {
        let nav = self.walker.navigator().result();
        let mut r = self.summary();
        r.behaviour_counts = nav.behaviour_counts;
        r.records = nav.records;
        r
    }

    /// The result without the mid level's counts and records.
    fn summary(&self) -> FollowResult {
        let final_position = self.walker.position();
        let g = self.graph.position(self.goal_node);
        FollowResult {
            goal: self.goal,
            goal_node: self.goal_node,
            status: self.status,
            reached: self.status == FollowStatus::Reached,
            steps: self.walker.steps(),
            falls: self.walker.falls(),
            start: self.start,
            final_position,
            final_distance: (final_position[0] - g[0]).hypot(final_position[1] - g[1]),
            plans: self.plans.clone(),
            blocked: self.blocked.clone(),
            deviations: self.deviations,
            trajectory: self.trajectory.clone(),
            behaviour_counts: Vec::new(),
            records: Vec::new(),
        }
    }

    /// The result and the graph, consuming the follower (no copy of the step records).
    pub fn finish(self) -> (FollowResult, GridGraph) {
        let mut r = self.summary();
        let nav = self.walker.into_navigator().finish();
        r.behaviour_counts = nav.behaviour_counts;
        r.records = nav.records;
        (r, self.graph)
    }
}

/// Runs a [`PathFollower`] to the end: from the agent's position in `env` to the node nearest
/// `goal` on `graph`. Returns the result and the graph as updated by the run.
pub fn follow_to<E, P>(
    env: &mut E,
    policies: &P,
    dynamics: &DynamicsSet,
    graph: GridGraph,
    goal: [f64; 2],
    cfg: &FollowConfig,
) -> Result<(FollowResult, GridGraph)>
where
    E: Environment + ?Sized,
    P: BehaviourPolicies + ?Sized,
{
    let mut f = PathFollower::new(env, graph, goal, cfg)?;
    while !f.is_done() {
        f.step(env, policies, dynamics)?;
    }
    let (result, graph) = f.finish();
    tracing::debug!(
        steps = result.steps,
        reached = result.reached,
        replans = result.plans.len().saturating_sub(1),
        "path following finished"
    );
    Ok((result, graph))
}
