//! The walker: one leg of path following, shared by [`PathFollower`](crate::PathFollower) and
//! exploration.
//!
//! Two rules beyond Algorithm 1, both about an agent that is *in* a node's cell (that node
//! is its nearest) without being within T of it: if that node lies further along the path
//! than the subgoal (on goal legs: or is an intermediate subgoal itself), it and the
//! subgoals before it count as passed (only the last node needs T); if the M steps run out
//! while it is in the subgoal's cell, the edge is not blocked (the move into the cell just
//! proved it feasible): an intermediate subgoal counts as passed, the last ends the leg
//! without blame. Without the goal legs' cell rule the MPC, whose cost is the distance to a
//! subgoal at most one spacing ahead, spends steps on sideways corrections to hit each
//! node's T-disc (cross maze, exhaustive sampler, 4 seeds x 30 episodes: 331 steps with T
//! per node, 296 with the cell rule); without the second rule a stall at a wall corner would
//! block the edge the agent had just crossed. See `SubgoalRule` for why exploration keeps
//! T per subgoal.
//!
//! Pinned agents are stepped free: when a leg ends blocked with the agent having moved under
//! 0.1 m in its last 50 steps (legs against a wall that the dynamics models know nothing of),
//! short MPC moves back and to either side come before the next plan (see `Escape`).
//! Without them the ant stayed pinned, every later leg failed, and the edges around it were
//! blocked until it stood on an island: complex seed 6 declared its exploration complete
//! after 25 460 steps with 226 of ~390 nodes visited; with them it explored all 393 in 75 665.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::mid::dynamics::DynamicsSet;
use crate::mid::environment::{BehaviourPolicies, Environment};
use crate::mid::navigation::{NavigationConfig, NavigationStatus, Navigator, StepRecord};
use crate::top::graph::{Edge, EdgeState, GraphChange, GridGraph, NodeId};
use crate::top::paths::step_direction;

/// One control step taken by the top level (exploration or path following).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraphStep {
    /// The mid level's record of the step (behaviour, position, distance to the subgoal, fall).
    pub record: StepRecord,
    /// The agent's nearest node after the step.
    pub node: NodeId,
    /// What the step changed in the graph.
    pub changes: Vec<GraphChange>,
    /// The subgoal being approached after the step (`None` between legs or at the end).
    pub subgoal: Option<NodeId>,
    /// The end node of the current leg (exploration target or goal node), if any.
    pub target: Option<NodeId>,
}

/// How one leg of path following ended, or that it goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum WalkEvent {
    /// The leg goes on.
    Moving,
    /// The last node of the path was reached within T.
    Arrived,
    /// A subgoal was not reached within M steps; this edge is now blocked. `was_feasible`:
    /// it had been crossed before, so a stumble, not a wall, may have blocked it (and with
    /// [`SubgoalRule::keep_crossed_edges`] it stays feasible).
    Blocked { edge: Edge, was_feasible: bool },
    /// The last node was not reached within M steps with no edge to blame: the agent is in
    /// its cell (or the path had one node) but never came within T.
    Failed,
    /// The agent's nearest node left the remaining path.
    Deviated,
}

/// The mid-level settings used for subgoals: the caller's MPC, with the graph's T as the
/// threshold and stopping at each subgoal.
fn subgoal_navigation(nav: &NavigationConfig, graph: &GridGraph) -> Result<NavigationConfig> {
    if nav.mpc.cost_dims.len() != 2 {
        return Err(AgentError::InvalidConfig {
            field: "navigation.mpc.cost_dims",
            reason: format!(
                "the graph lives in (x, y): needs exactly two cost dims, got {:?}",
                nav.mpc.cost_dims
            ),
        });
    }
    let mut cfg = nav.clone();
    cfg.threshold = graph.config().threshold;
    cfg.stop_at_goal = true;
    cfg.validate()?;
    Ok(cfg)
}

/// Where plans start: the agent's nearest node `node`, or, when that node has no feasible edge
/// (the agent got into its cell diagonally or by bumping along a wall, which records no
/// edge), the visited node with a feasible edge nearest to `position` within 1.5 spacings,
/// but never a neighbour across a blocked edge (that hop has just failed: planning over it again
/// would retry it until the budget is spent). Planning from an isolated node would find nothing
/// to explore and no path to any goal.
pub(crate) fn planning_node(graph: &GridGraph, node: NodeId, position: [f64; 2]) -> NodeId {
    let connected = |n: NodeId| {
        graph
            .neighbours(n)
            .any(|m| graph.edge_state(n, m) == Some(EdgeState::Feasible))
    };
    if connected(node) {
        return node;
    }
    let reach = 1.5 * graph.config().spacing[0].max(graph.config().spacing[1]);
    graph
        .visited_nodes()
        .into_iter()
        .filter(|&n| connected(n) && graph.edge_state(node, n) != Some(EdgeState::Blocked))
        .map(|n| {
            let p = graph.position(n);
            ((p[0] - position[0]).hypot(p[1] - position[1]), n)
        })
        .filter(|(d, _)| *d <= reach)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map_or(node, |(_, n)| n)
}

/// Follows one path at a time through a [`Navigator`] and keeps the graph up to date with the
/// agent's motion; shared by [`PathFollower`] and [`crate::top::explore::Explorer`].
#[derive(Debug, Clone)]
pub(crate) struct Walker {
    nav: Navigator,
    max_subgoal_steps: u64,
    node: NodeId,
    path: Vec<NodeId>,
    /// Index in `path` of the subgoal being approached.
    next: usize,
    active: bool,
    /// Recent x-y displacement per step, averaged over a few steps (a gait sways from step
    /// to step); `None` before the first step.
    motion: Option<[f64; 2]>,
    rule: SubgoalRule,
    /// The agent's x-y over the last [`PIN_WINDOW`] steps, oldest first.
    trail: VecDeque<[f64; 2]>,
    /// Set while stepping a pinned agent free (see [`Escape`]).
    escape: Option<Escape>,
    /// Consecutive steps the agent has been off its path (see [`SWAY_STEPS`]).
    off_path: u32,
}

/// With [`SubgoalRule::deviation_slack`], the steps an agent may spend off its path, in cells
/// beside the edge being walked, before the leg counts as deviated: a sway comes back within
/// a few steps; an agent sliding along a wall it pushes into does not.
const SWAY_STEPS: u32 = 5;

/// A leg that ends with the agent having moved less than [`PINNED_DISTANCE`] over its last
/// [`PIN_WINDOW`] steps left it pinned: legs against a wall, which the dynamics models know
/// nothing of, so the MPC keeps choosing behaviours that push into it. Seen in maze corners and
/// along walls, where every later leg then failed too and blocked the edges around the agent
/// until it stood on an island of blocked edges.
const PIN_WINDOW: usize = 50;
/// See [`PIN_WINDOW`] (m).
const PINNED_DISTANCE: f64 = 0.1;
/// Steps for each escape move.
const ESCAPE_STEPS: u64 = 25;
/// Half-width of the uniform action noise during an escape (see [`Navigator::set_action_noise`]).
/// The policies are deterministic, so an ant wedged still gets the same actions for as long as
/// the MPC picks the same behaviour: a gear-30 ant in a corner of the complex maze stood still
/// to 1e-10 m through 144 escapes, with fresh MPC samples too; shaken by ±0.5, it came free.
/// Shaking does not free every wedge: with `deviation_slack` on, complex seeds still wedged
/// for good at ±0.5 and at ±1.0 (notes/SESSION-13.md).
const ESCAPE_ACTION_NOISE: f64 = 0.5;
/// Distance (m) from where an escape started at which the agent counts as free.
const ESCAPE_FREED: f64 = 0.3;

/// Stepping a pinned agent free before its failed leg is reported: short MPC moves towards a
/// point 1 m away, first straight back from the failed edge, then to either side, until the
/// agent has moved [`ESCAPE_FREED`], with fresh MPC samples and the actions shaken by
/// [`ESCAPE_ACTION_NOISE`]. Ordinary environment steps (counted, never a reset); the graph
/// keeps learning from them.
#[derive(Debug, Clone)]
struct Escape {
    /// The edge the pinned leg blocked, reported when the escape ends.
    blocked: Edge,
    /// Whether that edge was feasible before.
    was_feasible: bool,
    origin: [f64; 2],
    /// Unit x-y directions still to try, the next one last.
    directions: Vec<[f64; 2]>,
}

/// How a [`Walker`] hands out subgoals. Exploration uses the paper's rule (`exploring`); goal
/// legs pass intermediate subgoals in their cells and aim ahead (`goal_leg`), see the module
/// docs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct SubgoalRule {
    /// An intermediate subgoal counts as passed once the agent is in its cell.
    pass_in_cell: bool,
    /// See [`FollowConfig::lookahead`].
    lookahead: usize,
    /// See [`FollowConfig::sight`].
    sight: usize,
    /// See [`crate::ExploreConfig::deviation_slack`].
    deviation_slack: bool,
    /// See [`crate::ExploreConfig::keep_crossed_edges`].
    keep_crossed_edges: bool,
}

impl SubgoalRule {
    /// Exploration: every subgoal is aimed at and needs T. With the cell rule the complex maze
    /// left 4 of 10 explorations unfinished at the 200K budget (seeds 3 and 4 then finished
    /// in 75K and 77K steps without it), so exploration keeps the paper's rule.
    pub(crate) fn exploring(deviation_slack: bool, keep_crossed_edges: bool) -> Self {
        Self {
            pass_in_cell: false,
            lookahead: 0,
            sight: 0,
            deviation_slack,
            keep_crossed_edges,
        }
    }

    /// Goal legs.
    pub(crate) fn goal_leg(lookahead: usize, sight: usize) -> Self {
        Self {
            pass_in_cell: true,
            lookahead,
            sight,
            deviation_slack: false,
            keep_crossed_edges: false,
        }
    }
}

impl Walker {
    /// Associates the agent with its nearest node (marked visited).
    pub(crate) fn new<E: Environment + ?Sized>(
        env: &E,
        graph: &mut GridGraph,
        nav: &NavigationConfig,
        rule: SubgoalRule,
        changes: &mut Vec<GraphChange>,
    ) -> Result<Self> {
        let cfg = subgoal_navigation(nav, graph)?;
        // An idle navigator (budget 0) that only knows where the agent is; every leg gives it
        // a subgoal with `set_goal`, which keeps its MPC sampler and counters.
        let nav = Navigator::new(env, &[0.0, 0.0], 0, &cfg)?;
        let p = [nav.position()[0], nav.position()[1]];
        let node = graph.nearest_node(p);
        if graph.mark_visited(node)? {
            changes.push(GraphChange::Visited(node));
        }
        Ok(Self {
            nav,
            max_subgoal_steps: graph.config().max_subgoal_steps,
            node,
            path: Vec::new(),
            next: 0,
            active: false,
            motion: None,
            rule,
            trail: VecDeque::with_capacity(PIN_WINDOW + 1),
            escape: None,
            off_path: 0,
        })
    }

    /// Gives the legs that follow [`SubgoalRule::deviation_slack`].
    pub(crate) fn be_patient(&mut self) {
        self.rule.deviation_slack = true;
    }

    pub(crate) fn position(&self) -> [f64; 2] {
        let p = self.nav.position();
        [p[0], p[1]]
    }

    pub(crate) fn node(&self) -> NodeId {
        self.node
    }

    /// The agent's recent motion (x-y per step), if it has taken a step.
    pub(crate) fn motion(&self) -> Option<[f64; 2]> {
        self.motion
    }

    pub(crate) fn steps(&self) -> u64 {
        self.nav.steps()
    }

    pub(crate) fn falls(&self) -> u64 {
        self.nav.falls()
    }

    pub(crate) fn navigator(&self) -> &Navigator {
        &self.nav
    }

    pub(crate) fn into_navigator(self) -> Navigator {
        self.nav
    }

    /// The subgoal being approached, while a leg is active.
    pub(crate) fn subgoal(&self) -> Option<NodeId> {
        self.active.then(|| self.path[self.next])
    }

    /// The last node of the active leg.
    pub(crate) fn target(&self) -> Option<NodeId> {
        self.active.then(|| self.path.last().copied()).flatten()
    }

    /// The remaining path of the active leg: the last node reached, then the subgoals.
    pub(crate) fn remaining(&self) -> &[NodeId] {
        if self.active {
            &self.path[self.next.saturating_sub(1)..]
        } else {
            &[]
        }
    }

    /// Starts a leg along `path` (which starts at the agent's node). The first subgoal is the
    /// second node, or the only node of a one-node path. Returns `true` when the whole path is
    /// already reached (nothing to step).
    pub(crate) fn begin<E: Environment + ?Sized>(
        &mut self,
        env: &E,
        graph: &GridGraph,
        path: Vec<NodeId>,
    ) -> Result<bool> {
        if path.is_empty() {
            return Err(AgentError::InvalidState("empty path".into()));
        }
        self.next = usize::from(path.len() > 1);
        self.path = path;
        self.active = true;
        self.off_path = 0;
        self.set_subgoal(env, graph)?;
        self.settle(env, graph)
    }

    /// Hands the mid level `path[next]` with M steps, and aims (see [`Self::aim`]).
    fn set_subgoal<E: Environment + ?Sized>(&mut self, env: &E, graph: &GridGraph) -> Result<()> {
        self.nav.set_goal(
            env,
            &graph.position(self.path[self.next]),
            self.max_subgoal_steps,
        )?;
        self.aim(graph)
    }

    /// Points the MPC at the furthest node of the path, at most `sight` nodes past the
    /// subgoal, that a straight line from the agent reaches over feasible edges
    /// ([`GridGraph::clear_line`]); with none in sight, up to `lookahead` nodes further while
    /// the path runs straight on past the subgoal; else at the subgoal.
    fn aim(&mut self, graph: &GridGraph) -> Result<()> {
        if self.next == 0 {
            return Ok(());
        }
        let p = self.position();
        let furthest = (self.next + self.rule.sight).min(self.path.len() - 1);
        let mut aim = (self.next + 1..=furthest)
            .rev()
            .find(|&k| graph.clear_line(p, self.path[k]))
            .unwrap_or(self.next);
        if aim == self.next {
            let dir = step_direction(self.path[self.next - 1], self.path[self.next]);
            while aim + 1 < self.path.len()
                && aim < self.next + self.rule.lookahead
                && step_direction(self.path[aim], self.path[aim + 1]) == dir
            {
                aim += 1;
            }
        }
        self.nav.set_aim(&graph.position(self.path[aim]))
    }

    /// Moves on past every subgoal already within T; `true` when the path is done.
    fn settle<E: Environment + ?Sized>(&mut self, env: &E, graph: &GridGraph) -> Result<bool> {
        while self.nav.status() == NavigationStatus::Reached {
            self.next += 1;
            if self.next >= self.path.len() {
                self.active = false;
                return Ok(true);
            }
            self.set_subgoal(env, graph)?;
        }
        Ok(false)
    }

    /// One control step towards the current subgoal, then the graph update and the leg's fate.
    pub(crate) fn step<E, P>(
        &mut self,
        env: &mut E,
        policies: &P,
        dynamics: &DynamicsSet,
        graph: &mut GridGraph,
        changes: &mut Vec<GraphChange>,
    ) -> Result<(StepRecord, WalkEvent)>
    where
        E: Environment + ?Sized,
        P: BehaviourPolicies + ?Sized,
    {
        if !self.active {
            return Err(AgentError::InvalidState(
                "no path to follow: the run is over".into(),
            ));
        }
        if self.rule.sight > 0 && self.escape.is_none() {
            // What is in sight changes with every step.
            self.aim(graph)?;
        }
        let record = self.advance(env, policies, dynamics, graph, changes)?;
        if self.escape.is_some() {
            let event = self.escape_progress(env)?;
            return Ok((record, event));
        }
        let node = self.node;
        let event = match self.nav.status() {
            NavigationStatus::Reached => {
                if self.settle(env, graph)? {
                    WalkEvent::Arrived
                } else {
                    WalkEvent::Moving
                }
            }
            // M steps without coming within T of the subgoal.
            NavigationStatus::BudgetExhausted if node == self.path[self.next] => {
                // It is in the subgoal's cell, so it did move along the edge (which the move
                // just marked feasible): blocking it would contradict that. An intermediate
                // subgoal counts as passed, as when the agent gets ahead of the path; the last
                // node still needs T, so that leg ends without blame.
                if self.next + 1 < self.path.len() {
                    self.next += 1;
                    self.set_subgoal(env, graph)?;
                    if self.settle(env, graph)? {
                        WalkEvent::Arrived
                    } else {
                        WalkEvent::Moving
                    }
                } else {
                    self.active = false;
                    WalkEvent::Failed
                }
            }
            NavigationStatus::BudgetExhausted => {
                self.active = false;
                if self.next == 0 {
                    WalkEvent::Failed
                } else {
                    let (a, b) = (self.path[self.next - 1], self.path[self.next]);
                    if !graph.neighbours(a).any(|n| n == b) {
                        // The hop from an isolated node to the planning node (see
                        // `planning_node`) is no grid edge: nothing to block.
                        return Ok((record, WalkEvent::Failed));
                    }
                    let blocked = GridGraph::edge_of(a, b, EdgeState::Blocked);
                    let was_feasible = graph.edge_state(a, b) == Some(EdgeState::Feasible);
                    if !(was_feasible && self.rule.keep_crossed_edges)
                        && graph.mark_edge(a, b, EdgeState::Blocked)? != EdgeState::Blocked
                    {
                        changes.push(GraphChange::Edge(blocked));
                    }
                    if self.is_pinned() {
                        // The leg stays active until the escape reports the blocked edge.
                        self.active = true;
                        self.start_escape(env, graph, a, b, was_feasible)?;
                        WalkEvent::Moving
                    } else {
                        WalkEvent::Blocked {
                            edge: blocked,
                            was_feasible,
                        }
                    }
                }
            }
            NavigationStatus::Running => {
                let from = self.next.saturating_sub(1);
                let on_path = self.path[from..].iter().position(|&n| n == node);
                self.off_path = if on_path.is_some() {
                    0
                } else {
                    self.off_path + 1
                };
                match on_path {
                    // A sway into a cell beside the edge being walked.
                    None if self.rule.deviation_slack
                        && self.off_path <= SWAY_STEPS
                        && self.path[from..=self.next].iter().any(|&n| {
                            n.ix.abs_diff(node.ix) <= 1 && n.iy.abs_diff(node.iy) <= 1
                        }) =>
                    {
                        WalkEvent::Moving
                    }
                    None => {
                        self.active = false;
                        WalkEvent::Deviated
                    }
                    // In the cell of an intermediate subgoal, or ahead of the subgoal: that
                    // node and the ones behind it count as passed (see the module docs).
                    Some(off)
                        if from + off > self.next
                            || (self.rule.pass_in_cell
                                && from + off == self.next
                                && self.next + 1 < self.path.len()) =>
                    {
                        self.next = (from + off + 1).min(self.path.len() - 1);
                        self.set_subgoal(env, graph)?;
                        if self.settle(env, graph)? {
                            WalkEvent::Arrived
                        } else {
                            WalkEvent::Moving
                        }
                    }
                    Some(_) => WalkEvent::Moving,
                }
            }
        };
        Ok((record, event))
    }

    /// One MPC step, the agent's recent motion, and the graph update for a change of node.
    fn advance<E, P>(
        &mut self,
        env: &mut E,
        policies: &P,
        dynamics: &DynamicsSet,
        graph: &mut GridGraph,
        changes: &mut Vec<GraphChange>,
    ) -> Result<StepRecord>
    where
        E: Environment + ?Sized,
        P: BehaviourPolicies + ?Sized,
    {
        let record = self.nav.step(env, policies, dynamics)?;
        let d = [record.displacement[0], record.displacement[1]];
        self.motion = Some(match self.motion {
            Some(m) => [0.7 * m[0] + 0.3 * d[0], 0.7 * m[1] + 0.3 * d[1]],
            None => d,
        });
        let node = graph.nearest_node([record.position[0], record.position[1]]);
        if node != self.node {
            graph.record_move(self.node, node, changes)?;
            self.node = node;
        }
        if self.trail.len() > PIN_WINDOW {
            self.trail.pop_front();
        }
        self.trail
            .push_back([record.position[0], record.position[1]]);
        Ok(record)
    }

    /// Whether the agent moved less than [`PINNED_DISTANCE`] over the last [`PIN_WINDOW`] steps.
    fn is_pinned(&self) -> bool {
        match (self.trail.front(), self.trail.back()) {
            (Some(a), Some(b)) if self.trail.len() > PIN_WINDOW => {
                (b[0] - a[0]).hypot(b[1] - a[1]) < PINNED_DISTANCE
            }
            _ => false,
        }
    }

    /// Starts an [`Escape`] after the leg from `a` to `b` left the agent pinned.
    fn start_escape<E: Environment + ?Sized>(
        &mut self,
        env: &E,
        graph: &GridGraph,
        a: NodeId,
        b: NodeId,
        was_feasible: bool,
    ) -> Result<()> {
        let blocked = GridGraph::edge_of(a, b, EdgeState::Blocked);
        let (pa, pb) = (graph.position(a), graph.position(b));
        let len = (pb[0] - pa[0]).hypot(pb[1] - pa[1]);
        let d = [(pb[0] - pa[0]) / len, (pb[1] - pa[1]) / len];
        let origin = self.position();
        tracing::debug!(x = origin[0], y = origin[1], edge = %blocked.a, "pinned: escaping");
        // The warm start would keep choosing the sequence that pinned the agent.
        self.nav.set_warm_start(false);
        self.nav.set_action_noise(ESCAPE_ACTION_NOISE);
        // Popped from the end: back first, then the two sides.
        self.escape = Some(Escape {
            blocked,
            was_feasible,
            origin,
            directions: vec![[d[1], -d[0]], [-d[1], d[0]], [-d[0], -d[1]]],
        });
        self.next_escape_move(env)?;
        Ok(())
    }

    /// Hands the navigator the next escape move; `false` when none is left.
    fn next_escape_move<E: Environment + ?Sized>(&mut self, env: &E) -> Result<bool> {
        let Some(esc) = self.escape.as_mut() else {
            return Ok(false);
        };
        let Some(dir) = esc.directions.pop() else {
            return Ok(false);
        };
        let p = self.position();
        self.nav
            .set_goal(env, &[p[0] + dir[0], p[1] + dir[1]], ESCAPE_STEPS)?;
        Ok(true)
    }

    /// After an escape step: the blocked edge once the agent is free or every move is spent.
    /// An agent every move left where it was is wedged, and its deterministic policies would
    /// keep it so: it is set upright in place, as after a fall (and counted as one).
    fn escape_progress<E: Environment + ?Sized>(&mut self, env: &mut E) -> Result<WalkEvent> {
        let Some(origin) = self.escape.as_ref().map(|e| e.origin) else {
            return Ok(WalkEvent::Moving);
        };
        let p = self.position();
        let freed = (p[0] - origin[0]).hypot(p[1] - origin[1]) >= ESCAPE_FREED;
        if !freed
            && (self.nav.status() == NavigationStatus::Running || self.next_escape_move(env)?)
        {
            return Ok(WalkEvent::Moving);
        }
        let stood_up = !freed && self.nav.stand_up(env)?;
        tracing::debug!(freed, stood_up, x = p[0], y = p[1], "escape over");
        self.nav.set_warm_start(true);
        self.nav.set_action_noise(0.0);
        self.active = false;
        Ok(self
            .escape
            .take()
            .map_or(WalkEvent::Moving, |e| WalkEvent::Blocked {
                edge: e.blocked,
                was_feasible: e.was_feasible,
            }))
    }
}
