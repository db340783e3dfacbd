//! Reward-free exploration that learns the graph (paper §2.4: "selecting the closest unexplored
//! node outside of our connected component").
//!
//! The explored component is the set of nodes reachable from the agent's nearest node over
//! feasible edges. Its frontier is every node outside it that shares an *unknown* edge with a
//! node inside it. The target is the frontier node that is closest *by path*: the length of the
//! shortest feasible path to its neighbour inside the component plus the one hop across the
//! unknown edge (the paper cites online graph exploration, where "we must account for the cost
//! of traversing to the node we want to explore"; with Euclidean distance the agent would walk
//! back and forth through a maze for targets behind a wall). Ties go to the target nearer to
//! the agent in a straight line, then to the lower node (row, then column).
//!
//! The path is followed node by node with the mid level ([`crate::Navigator`]): subgoal = the
//! next node's position, reached within T, at most M steps each (the graph's
//! [`crate::GraphConfig`]). Every step re-associates the agent with its nearest node: a new node
//! is marked visited and a move to a neighbouring node marks that edge feasible (also when it
//! happens incidentally, off the planned path). A subgoal not reached within M steps marks the
//! edge it was attempted along blocked (a pinned agent is first stepped free, see
//! [`crate::top::planner`]), unless the agent has crossed that edge before: then the way is
//! known to be open and the edge stays feasible (`keep_crossed_edges`). A leg is left when the
//! agent's nearest node leaves the path (with `deviation_slack`, not for a sway of up to 5
//! steps into a cell beside the edge being walked). After a leg ends (target reached, subgoal
//! missed, or the agent left the path) the next target is chosen from where the agent is. A
//! target whose legs ended `max_target_attempts` times without reaching it is given up (ours:
//! a node on a wall's face can be approached from several sides and over edges an incidental
//! move re-opened, so without a cap the agent keeps bumping into the same wall). When the rest of the frontier is
//! exhausted, the given-up nodes still on it get another `retry_legs` legs each, for at most
//! `retry_rounds` rounds, and with `patient_retries` those legs go on through sways as with
//! `deviation_slack`: the graph is fuller by then, so the plan to them often differs (a
//! region behind a once-missed doorway is otherwise lost for good), and most targets are
//! given up because a sway ended their legs. Exploration ends when the
//! frontier (less the given-up nodes) is empty after the last round, or the step budget is
//! spent. The environment is only ever stepped, never reset or teleported; the one exception is
//! a wedged agent that no escape move freed, which is set upright in place as after a fall
//! ([`crate::Environment::stand_up`]).

use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::mid::dynamics::DynamicsSet;
use crate::mid::environment::{BehaviourPolicies, Environment};
use crate::mid::navigation::NavigationConfig;
use crate::top::graph::{GraphChange, GraphCounts, GridGraph, NodeId};
use crate::top::paths::shortest_paths;
use crate::top::walker::{GraphStep, SubgoalRule, WalkEvent, Walker, planning_node};

/// Exploration settings; M and T come from the graph's [`crate::GraphConfig`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExploreConfig {
    /// Environment steps the exploration may take (ours: 200 000; the paper explores until no
    /// frontier is left: about 21 000 steps in the cross maze, 96 000 in the complex maze).
    pub budget: u64,
    /// The mid level. Its `threshold` and `stop_at_goal` are replaced by the graph's T and
    /// `true`; `record` defaults to false here (a long exploration need not keep every step).
    pub navigation: NavigationConfig,
    /// Legs that may end without reaching a target before it is given up (ours: 6; `0`: never
    /// give up, the paper's rule).
    pub max_target_attempts: u32,
    /// Rounds in which the given-up targets get `retry_legs` more legs each, once the rest
    /// of the frontier is exhausted (ours: 1; 0: a target given up stays given up). With
    /// patient legs one round of one leg kept every goal region on skull and AntMaze medium
    /// seeds 0–19 for a fifth more exploration steps (notes/SESSION-14.md).
    pub retry_rounds: u32,
    /// A leg that fails on an edge the agent has crossed before leaves it feasible (ours:
    /// true; false: it is blocked like any other, the paper). The crossing showed the way is
    /// open, so the failure was a stumble; blocking it can cut the agent off from the places it
    /// came from (complex seed 0 ended pinned on an island of such edges after 9046 steps).
    /// The failed leg still counts against its target, which bounds the retries.
    pub keep_crossed_edges: bool,
    /// A leg goes on while the agent's nearest node has been off its path for at most 5
    /// steps, next to (or diagonal to) an end of the edge being walked (default false: any
    /// node off the path ends the leg). A gait sways, and each leg that ended in a sway
    /// counts against its target: skull seed 2 gave 62 targets up, all by such legs, 24 of
    /// them free cells, among them a goal's corner. With the slack skull keeps every corner,
    /// but every exploration takes longer (walls are probed until M runs out) and more
    /// gear-30 complex explorations end with the ant wedged (notes/SESSION-13.md).
    pub deviation_slack: bool,
    /// Legs in a retry round go on through sways as with `deviation_slack` (ours: true). Most
    /// targets are given up because a sway ended their legs, and a patient leg is costly only
    /// where it is needed: at the end, for the targets that are left.
    pub patient_retries: bool,
    /// Legs each given-up target gets again per retry round (ours: 1; at least 1). Two legs
    /// kept no more goals on skull and cost a seventh more exploration steps.
    pub retry_legs: u32,
}

impl Default for ExploreConfig {
    fn default() -> Self {
        Self {
            budget: 200_000,
            max_target_attempts: 6,
            retry_rounds: 1,
            keep_crossed_edges: true,
            deviation_slack: false,
            patient_retries: true,
            retry_legs: 1,
            navigation: NavigationConfig {
                record: false,
                ..NavigationConfig::default()
            },
        }
    }
}

impl ExploreConfig {
    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        if self.retry_legs == 0 {
            return Err(AgentError::InvalidConfig {
                field: "retry_legs",
                reason: "must be at least 1 leg".into(),
            });
        }
        if self.budget == 0 {
            return Err(AgentError::InvalidConfig {
                field: "budget",
                reason: "must be at least 1 step".into(),
            });
        }
        self.navigation.validate()
    }
}

/// Where an exploration stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExploreStatus {
    /// Following a path to a frontier node.
    Running,
    /// No frontier left: every node reachable from the agent's component is visited and every
    /// edge out of the component is known.
    Explored,
    /// The step budget is spent.
    BudgetExhausted,
}

/// The next exploration target and how to get there.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrontierTarget {
    /// The frontier node to explore.
    pub target: NodeId,
    /// Its neighbour inside the explored component, where the unknown edge starts.
    pub via: NodeId,
    /// Path length to `via` over feasible edges plus the hop to `target`.
    pub cost: f64,
    /// The plan: the start node, ..., `via`, `target`.
    pub path: Vec<NodeId>,
    /// Number of frontier nodes there were to choose from.
    pub frontier: usize,
}

/// The closest frontier node from `from` (the agent's nearest node; `position` is the agent's
/// x-y, for ties), by the rule in the module docs; `None` when the frontier is empty.
pub fn closest_frontier(
    graph: &GridGraph,
    from: NodeId,
    position: [f64; 2],
) -> Result<Option<FrontierTarget>> {
    closest_frontier_excluding(graph, from, position, &|_| false)
}

/// [`closest_frontier`] ignoring the nodes for which `skip` is true.
pub fn closest_frontier_excluding(
    graph: &GridGraph,
    from: NodeId,
    position: [f64; 2],
    skip: &dyn Fn(NodeId) -> bool,
) -> Result<Option<FrontierTarget>> {
    let sp = shortest_paths(graph, from)?;
    let mut frontier = vec![false; graph.counts().nodes];
    let mut count = 0;
    // (cost, straight-line distance, target index, via)
    let mut best: Option<(f64, f64, usize, NodeId)> = None;
    for a in graph.nodes() {
        let Some(da) = sp.distance(a) else { continue };
        for b in graph.neighbours(a) {
            if graph.edge_state(a, b) != Some(crate::top::graph::EdgeState::Unknown)
                || sp.distance(b).is_some()
                || skip(b)
            {
                continue;
            }
            let bi = graph.index(b);
            if !frontier[bi] {
                frontier[bi] = true;
                count += 1;
            }
            let pb = graph.position(b);
            let key = (
                da + graph.edge_length(a, b),
                (pb[0] - position[0]).hypot(pb[1] - position[1]),
                bi,
                a,
            );
            let better = match &best {
                None => true,
                Some(k) => key
                    .0
                    .total_cmp(&k.0)
                    .then(key.1.total_cmp(&k.1))
                    .then(key.2.cmp(&k.2))
                    .then((key.3.iy, key.3.ix).cmp(&(k.3.iy, k.3.ix)))
                    .is_lt(),
            };
            if better {
                best = Some(key);
            }
        }
    }
    Ok(best.and_then(|(cost, _, bi, via)| {
        let target = graph.node_at(bi);
        let mut path = sp.path_to(via)?;
        path.push(target);
        Some(FrontierTarget {
            target,
            via,
            cost,
            path,
            frontier: count,
        })
    }))
}

/// Counters of an exploration, cheap to copy for streaming.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExploreProgress {
    /// Where it stands.
    pub status: ExploreStatus,
    /// Environment steps taken.
    pub env_steps: u64,
    /// Falls (each recovered in place by the environment).
    pub falls: u64,
    /// Nodes visited, edges feasible and blocked, and the grid's sizes.
    pub graph: GraphCounts,
    /// Frontier nodes when the current target was chosen (0 once explored).
    pub frontier: usize,
    /// Targets chosen so far.
    pub targets_chosen: u64,
    /// Targets reached within T.
    pub targets_reached: u64,
    /// Subgoals not reached within M steps (each blocked an edge).
    pub failed_attempts: u64,
    /// Legs abandoned because the agent left the path.
    pub deviations: u64,
    /// Frontier nodes given up after `max_target_attempts` unsuccessful legs (each time, also
    /// again after a retry round).
    pub targets_given_up: u64,
    /// Retry rounds started for given-up targets.
    #[serde(default)]
    pub retry_rounds: u32,
    /// The agent's position (x, y).
    pub position: [f64; 2],
    /// The agent's nearest node.
    pub node: NodeId,
    /// The frontier node being explored.
    pub target: Option<NodeId>,
    /// The node being approached.
    pub subgoal: Option<NodeId>,
}

/// An exploration in progress; [`step`](Self::step) takes the environment, policies and
/// dynamics, so the explorer can live on a worker thread and stream each step.
#[derive(Debug, Clone)]
pub struct Explorer {
    budget: u64,
    graph: GridGraph,
    walker: Walker,
    status: ExploreStatus,
    frontier: usize,
    targets_chosen: u64,
    targets_reached: u64,
    failed_attempts: u64,
    deviations: u64,
    max_target_attempts: u32,
    /// Unsuccessful legs per target node (grid index).
    attempts: Vec<u32>,
    targets_given_up: u64,
    max_retry_rounds: u32,
    retry_rounds: u32,
    patient_retries: bool,
    retry_legs: u32,
}

impl Explorer {
    /// Starts exploring `graph` (fresh or partly learnt) from the agent's position in `env`:
    /// marks its nearest node visited and chooses the first target. With nothing to explore the
    /// explorer starts [`ExploreStatus::Explored`].
    pub fn new<E: Environment + ?Sized>(
        env: &E,
        mut graph: GridGraph,
        cfg: &ExploreConfig,
    ) -> Result<Self> {
        cfg.validate()?;
        let mut changes = Vec::new();
        let walker = Walker::new(
            env,
            &mut graph,
            &cfg.navigation,
            SubgoalRule::exploring(cfg.deviation_slack, cfg.keep_crossed_edges),
            &mut changes,
        )?;
        let mut e = Self {
            budget: cfg.budget,
            graph,
            walker,
            status: ExploreStatus::Running,
            frontier: 0,
            targets_chosen: 0,
            targets_reached: 0,
            failed_attempts: 0,
            deviations: 0,
            max_target_attempts: cfg.max_target_attempts,
            attempts: Vec::new(),
            targets_given_up: 0,
            max_retry_rounds: cfg.retry_rounds,
            retry_rounds: 0,
            patient_retries: cfg.patient_retries,
            retry_legs: cfg.retry_legs,
        };
        e.attempts = vec![0; e.graph.counts().nodes];
        e.plan(env)?;
        Ok(e)
    }

    /// Chooses the next target and starts the leg there, or ends the exploration.
    fn plan<E: Environment + ?Sized>(&mut self, env: &E) -> Result<()> {
        // Each pass either starts a leg, resolves one frontier node without a step, or starts
        // a retry round, so the loop ends within one pass per node and round.
        for _ in 0..=self.graph.counts().nodes + self.max_retry_rounds as usize {
            if self.walker.steps() >= self.budget {
                self.status = ExploreStatus::BudgetExhausted;
                return Ok(());
            }
            let node = self.walker.node();
            let from = planning_node(&self.graph, node, self.walker.position());
            let target = {
                let (graph, attempts, cap) =
                    (&self.graph, &self.attempts, self.max_target_attempts);
                let given_up = |n: NodeId| cap > 0 && attempts[graph.index(n)] >= cap;
                closest_frontier_excluding(graph, from, self.walker.position(), &given_up)?
            };
            let Some(mut t) = target else {
                if self.retry_given_up(from)? {
                    continue;
                }
                self.frontier = 0;
                self.status = ExploreStatus::Explored;
                tracing::debug!(
                    steps = self.walker.steps(),
                    visited = self.graph.counts().visited,
                    node = %node,
                    from = %from,
                    x = self.walker.position()[0],
                    y = self.walker.position()[1],
                    given_up = self.targets_given_up,
                    frontier = ?self.graph.frontier(from),
                    "exploration complete: no frontier left"
                );
                return Ok(());
            };
            self.frontier = t.frontier;
            self.targets_chosen += 1;
            tracing::trace!(from = %node, target = %t.target, cost = t.cost, steps = self.walker.steps(), "exploration target");
            if from != node {
                t.path.insert(0, node);
            }
            let (via, target) = (t.via, t.target);
            if !self.walker.begin(env, &self.graph, t.path)? {
                return Ok(());
            }
            // Already within T of the target although its neighbour `via` is the nearest node:
            // the agent stands on the boundary between the two. With T <= spacing / 2 only a
            // tie does this; count the target as reached from `via`, so it leaves the frontier.
            self.targets_reached += 1;
            let mut changes = Vec::new();
            self.graph.record_move(via, target, &mut changes)?;
        }
        Err(AgentError::InvalidState(
            "exploration chose targets that were already reached without moving".into(),
        ))
    }

    /// Where the exploration stands.
    pub fn status(&self) -> ExploreStatus {
        self.status
    }

    /// Whether no more steps will be taken.
    pub fn is_done(&self) -> bool {
        self.status != ExploreStatus::Running
    }

    /// The frontier node being walked to, if any.
    pub fn target(&self) -> Option<NodeId> {
        self.walker.target()
    }

    /// The subgoal being approached.
    pub fn subgoal(&self) -> Option<NodeId> {
        self.walker.subgoal()
    }

    /// The rest of the current leg's plan: the last node reached, then the subgoals to come.
    pub fn remaining_path(&self) -> &[NodeId] {
        self.walker.remaining()
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.walker.steps()
    }

    /// The graph learnt so far.
    pub fn graph(&self) -> &GridGraph {
        &self.graph
    }

    /// The counters.
    pub fn progress(&self) -> ExploreProgress {
        ExploreProgress {
            status: self.status,
            env_steps: self.walker.steps(),
            falls: self.walker.falls(),
            graph: self.graph.counts(),
            frontier: self.frontier,
            targets_chosen: self.targets_chosen,
            targets_reached: self.targets_reached,
            failed_attempts: self.failed_attempts,
            deviations: self.deviations,
            targets_given_up: self.targets_given_up,
            retry_rounds: self.retry_rounds,
            position: self.walker.position(),
            node: self.walker.node(),
            target: self.walker.target(),
            subgoal: self.walker.subgoal(),
        }
    }

    /// One control step towards the current subgoal, the graph update, and the next target
    /// when the leg ended. Errors once the exploration is over.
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
                "exploration is over ({:?} after {} steps)",
                self.status,
                self.steps()
            )));
        }
        let mut changes: Vec<GraphChange> = Vec::new();
        let target = self.walker.target();
        let (record, event) =
            self.walker
                .step(env, policies, dynamics, &mut self.graph, &mut changes)?;
        match event {
            WalkEvent::Moving => {
                if self.walker.steps() >= self.budget {
                    self.status = ExploreStatus::BudgetExhausted;
                }
            }
            WalkEvent::Arrived => {
                self.targets_reached += 1;
                self.plan(env)?;
            }
            // An exploration path always has an edge before its subgoal, so `Failed` (no edge
            // to blame) cannot happen; it is counted with the failures all the same.
            WalkEvent::Blocked { .. } | WalkEvent::Failed => {
                tracing::trace!(target = ?target, node = %self.walker.node(), event = ?event, "exploration leg failed");
                self.failed_attempts += 1;
                self.count_attempt(target);
                self.plan(env)?;
            }
            WalkEvent::Deviated => {
                tracing::trace!(target = ?target, node = %self.walker.node(), steps = self.walker.steps(), "exploration leg left its path");
                self.deviations += 1;
                self.count_attempt(target);
                self.plan(env)?;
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

    /// Starts a retry round when given-up targets are still on the frontier and rounds are
    /// left: each of them gets `retry_legs` more legs, patient ones with `patient_retries` (for
    /// the rest of the exploration). False when there is nothing to retry.
    fn retry_given_up(&mut self, from: NodeId) -> Result<bool> {
        let cap = self.max_target_attempts;
        if cap == 0 || self.retry_rounds >= self.max_retry_rounds {
            return Ok(false);
        }
        if closest_frontier(&self.graph, from, self.walker.position())?.is_none() {
            return Ok(false);
        }
        self.retry_rounds += 1;
        if self.patient_retries {
            self.walker.be_patient();
        }
        let mut retried = 0;
        for a in &mut self.attempts {
            if *a >= cap {
                *a = cap.saturating_sub(self.retry_legs);
                retried += 1;
            }
        }
        tracing::debug!(
            round = self.retry_rounds,
            retried,
            steps = self.walker.steps(),
            "frontier exhausted but for given-up targets: retrying them"
        );
        Ok(true)
    }

    /// Counts a leg that ended without reaching `target`. Visited targets count too: a node the
    /// agent got into diagonally or along a wall is visited without a feasible edge, so it
    /// stays on the frontier (cross seed 9 chose one 1004 times while it went uncounted).
    fn count_attempt(&mut self, target: Option<NodeId>) {
        let Some(t) = target else {
            return;
        };
        let a = &mut self.attempts[self.graph.index(t)];
        *a += 1;
        if *a == self.max_target_attempts {
            self.targets_given_up += 1;
            tracing::debug!(target = %t, attempts = *a, "exploration target given up");
        }
    }

    /// The final counters and the learnt graph, consuming the explorer.
    pub fn finish(self) -> ExploreResult {
        ExploreResult {
            progress: self.progress(),
            graph: self.graph,
        }
    }
}

/// The outcome of an exploration: its counters and the learnt graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExploreResult {
    /// The final counters.
    pub progress: ExploreProgress,
    /// The learnt graph.
    pub graph: GridGraph,
}

/// Runs an [`Explorer`] to the end from the agent's position in `env`.
pub fn explore<E, P>(
    env: &mut E,
    policies: &P,
    dynamics: &DynamicsSet,
    graph: GridGraph,
    cfg: &ExploreConfig,
) -> Result<ExploreResult>
where
    E: Environment + ?Sized,
    P: BehaviourPolicies + ?Sized,
{
    let mut e = Explorer::new(env, graph, cfg)?;
    while !e.is_done() {
        e.step(env, policies, dynamics)?;
    }
    let r = e.finish();
    tracing::debug!(
        steps = r.progress.env_steps,
        visited = r.progress.graph.visited,
        feasible = r.progress.graph.feasible,
        blocked = r.progress.graph.blocked,
        status = ?r.progress.status,
        "exploration finished"
    );
    Ok(r)
}
