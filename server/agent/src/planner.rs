//! Planning on the learnt graph and following the plan (paper §2.4, Algorithm 1).
//!
//! - [`shortest_paths`] / [`shortest_path`] — Dijkstra over feasible edges only (edge length =
//!   the spacing along its axis; ties broken by node order, so plans are reproducible).
//! - [`PathFollower`] — Algorithm 1: plan a path from the agent's nearest node to the goal node,
//!   give the path's nodes one by one to the mid level ([`Navigator`]) as subgoals, each reached
//!   when closer than T and allowed M steps. Where the paper returns `false` after M steps, we
//!   mark that edge blocked and replan; we also replan when the agent leaves the path (its
//!   nearest node is not on the remaining path), as the paper's text says. The run ends when
//!   the goal node is reached, when no feasible path is left, or when the step budget is spent.
//!   Motion along the way keeps updating the graph exactly as in exploration.
//! - Two rules beyond Algorithm 1, both about an agent that is *in* a node's cell (that node
//!   is its nearest) without being within T of it: if that node lies further along the path
//!   than the subgoal (on goal legs: or is an intermediate subgoal itself), it and the
//!   subgoals before it count as passed (only the last node needs T); if the M steps run out
//!   while it is in the subgoal's cell, the edge is not blocked (the move into the cell just
//!   proved it feasible): an intermediate subgoal counts as passed, the last ends the leg
//!   without blame. Without the goal legs' cell rule the MPC, whose cost is the distance to a
//!   subgoal at most one spacing ahead, spends steps on sideways corrections to hit each
//!   node's T-disc (cross maze, exhaustive sampler, 4 seeds x 30 episodes: 331 steps with T
//!   per node, 296 with the cell rule); without the second rule a stall at a wall corner would
//!   block the edge the agent had just crossed. See [`SubgoalRule`] for why exploration keeps
//!   T per subgoal.
//! - Pinned agents are stepped free: when a leg ends blocked with the agent having moved under
//!   0.1 m in its last 50 steps (legs against a wall that the dynamics models know nothing of),
//!   short MPC moves back and to either side come before the next plan (see `Escape`).
//!   Without them the ant stayed pinned, every later leg failed, and the edges around it were
//!   blocked until it stood on an island: complex seed 6 declared its exploration complete
//!   after 25 460 steps with 226 of ~390 nodes visited; with them it explored all 393 in 75 665.
//!
//! The follower owns the graph while it runs (it learns from the run) and hands it back from
//! [`PathFollower::finish`]; it holds no borrow of the environment, the policies or the
//! dynamics, so it can be stepped from a worker that streams progress.

use std::cmp::Ordering as CmpOrdering;
use std::collections::{BinaryHeap, VecDeque};

use serde::{Deserialize, Serialize};

use crate::dynamics::DynamicsSet;
use crate::environment::{BehaviourPolicies, Environment};
use crate::error::{AgentError, Result};
use crate::graph::{Edge, EdgeState, GraphChange, GridGraph, NodeId};
use crate::navigation::{NavigationConfig, NavigationStatus, Navigator, StepRecord};

/// Distances and predecessors from one node over feasible edges.
#[derive(Debug, Clone)]
pub struct ShortestPaths {
    from: NodeId,
    shape: [usize; 2],
    dist: Vec<f64>,
    prev: Vec<usize>,
}

impl ShortestPaths {
    /// The source node.
    pub fn source(&self) -> NodeId {
        self.from
    }

    fn index(&self, n: NodeId) -> Option<usize> {
        (n.ix < self.shape[0] && n.iy < self.shape[1]).then(|| n.iy * self.shape[0] + n.ix)
    }

    /// Path length from the source to `node` over feasible edges; `None` when unreachable.
    pub fn distance(&self, node: NodeId) -> Option<f64> {
        self.index(node)
            .map(|i| self.dist[i])
            .filter(|d| d.is_finite())
    }

    /// The shortest path from the source to `node`, both included; `None` when unreachable.
    pub fn path_to(&self, node: NodeId) -> Option<Vec<NodeId>> {
        let mut i = self.index(node)?;
        if !self.dist[i].is_finite() {
            return None;
        }
        let nx = self.shape[0];
        let mut path = vec![node];
        while self.prev[i] != usize::MAX {
            i = self.prev[i];
            path.push(NodeId::new(i % nx, i / nx));
        }
        path.reverse();
        Some(path)
    }
}

/// A heap entry ordered so that `BinaryHeap` pops the smallest distance, then the smallest
/// node index.
#[derive(PartialEq)]
struct Entry(f64, usize);

impl Eq for Entry {}

impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<CmpOrdering> {
        Some(self.cmp(other))
    }
}

impl Ord for Entry {
    fn cmp(&self, other: &Self) -> CmpOrdering {
        other.0.total_cmp(&self.0).then(other.1.cmp(&self.1))
    }
}

/// Dijkstra from `from` over the feasible edges of `graph`.
pub fn shortest_paths(graph: &GridGraph, from: NodeId) -> Result<ShortestPaths> {
    shortest_paths_over(graph, from, None)
}

/// Dijkstra from `from` over the feasible edges of `graph` and, when `unknown_edge_cost` is
/// set, also over the unknown edges between two visited nodes at that multiple of their length.
///
/// Exploration records only the edges the agent walked, so the feasible graph of an explored
/// maze is close to a spanning tree; paths over it zigzag along its branches. An unknown edge
/// between two visited nodes is usually open floor; trying it costs at most M steps (it is then
/// blocked and the path replanned).
pub fn shortest_paths_over(
    graph: &GridGraph,
    from: NodeId,
    unknown_edge_cost: Option<f64>,
) -> Result<ShortestPaths> {
    if !graph.contains(from) {
        return Err(AgentError::BadInput {
            field: "from",
            expected: format!("a node of the {:?} grid", graph.shape()),
            got: from.to_string(),
        });
    }
    let n = graph.counts().nodes;
    let mut dist = vec![f64::INFINITY; n];
    let mut prev = vec![usize::MAX; n];
    let mut heap = BinaryHeap::new();
    let s = graph.index(from);
    dist[s] = 0.0;
    heap.push(Entry(0.0, s));
    while let Some(Entry(d, i)) = heap.pop() {
        if d > dist[i] {
            continue;
        }
        let a = graph.node_at(i);
        for b in graph.neighbours(a) {
            let Some(factor) = edge_factor(graph, a, b, unknown_edge_cost) else {
                continue;
            };
            let j = graph.index(b);
            let nd = d + factor * graph.edge_length(a, b);
            if nd < dist[j] {
                dist[j] = nd;
                prev[j] = i;
                heap.push(Entry(nd, j));
            }
        }
    }
    Ok(ShortestPaths {
        from,
        shape: graph.shape(),
        dist,
        prev,
    })
}

/// The length factor of edge `a`-`b` in plans: 1 when feasible, `unknown_edge_cost` when
/// unknown between two visited nodes (see [`shortest_paths_over`]); `None` when plans may not
/// use it.
fn edge_factor(
    graph: &GridGraph,
    a: NodeId,
    b: NodeId,
    unknown_edge_cost: Option<f64>,
) -> Option<f64> {
    match graph.edge_state(a, b) {
        Some(EdgeState::Feasible) => Some(1.0),
        Some(EdgeState::Unknown) if graph.is_visited(a) && graph.is_visited(b) => unknown_edge_cost,
        _ => None,
    }
}

/// Grid directions: +x, -x, +y, -y.
const DIRECTIONS: usize = 4;

/// The direction of the step from `a` to its grid neighbour `b`.
fn step_direction(a: NodeId, b: NodeId) -> usize {
    match (b.ix.cmp(&a.ix), b.iy.cmp(&a.iy)) {
        (CmpOrdering::Greater, _) => 0,
        (CmpOrdering::Less, _) => 1,
        (_, CmpOrdering::Greater) => 2,
        _ => 3,
    }
}

/// The grid direction nearest to a motion `(dx, dy)`; `None` when it has no length.
fn heading_direction(motion: [f64; 2]) -> Option<usize> {
    let [dx, dy] = motion;
    if !(dx.is_finite() && dy.is_finite()) || dx.hypot(dy) < 1e-9 {
        return None;
    }
    Some(if dx.abs() >= dy.abs() {
        usize::from(dx < 0.0)
    } else {
        2 + usize::from(dy < 0.0)
    })
}

/// The cheapest path from `from` to `to` (both included) over [`shortest_paths_over`]'s
/// edges when every change of direction adds `turn_cost` to the path's length, the first step
/// compared with `heading` (the agent's motion, x-y; `None`: no turn is charged for the first
/// step). `None` when `to` is not in `from`'s component.
///
/// Among grid paths of equal length, plain Dijkstra's pick is arbitrary, often a staircase or
/// a sideways first step; each turn costs the ant a change of behaviour, and a sideways step
/// after a replan sends it back across the corridor it drifted into. With `turn_cost` 0 the
/// path is a shortest one.
pub fn straightest_path(
    graph: &GridGraph,
    from: NodeId,
    to: NodeId,
    unknown_edge_cost: Option<f64>,
    turn_cost: f64,
    heading: Option<[f64; 2]>,
) -> Result<Option<Vec<NodeId>>> {
    for (field, n) in [("from", from), ("to", to)] {
        if !graph.contains(n) {
            return Err(AgentError::BadInput {
                field,
                expected: format!("a node of the {:?} grid", graph.shape()),
                got: n.to_string(),
            });
        }
    }
    // States: node x arrival direction, with one more "no direction" state per node for the
    // start.
    let per_node = DIRECTIONS + 1;
    let states = graph.counts().nodes * per_node;
    let mut dist = vec![f64::INFINITY; states];
    let mut prev = vec![usize::MAX; states];
    let mut heap = BinaryHeap::new();
    let s =
        graph.index(from) * per_node + heading.and_then(heading_direction).unwrap_or(DIRECTIONS);
    dist[s] = 0.0;
    heap.push(Entry(0.0, s));
    let target = graph.index(to);
    let mut end = None;
    while let Some(Entry(d, state)) = heap.pop() {
        if d > dist[state] {
            continue;
        }
        let (i, arrived) = (state / per_node, state % per_node);
        if i == target {
            end = Some(state);
            break;
        }
        let a = graph.node_at(i);
        for b in graph.neighbours(a) {
            let Some(factor) = edge_factor(graph, a, b, unknown_edge_cost) else {
                continue;
            };
            let dir = step_direction(a, b);
            let turn = if arrived != DIRECTIONS && arrived != dir {
                turn_cost
            } else {
                0.0
            };
            let next = graph.index(b) * per_node + dir;
            let nd = d + factor * graph.edge_length(a, b) + turn;
            if nd < dist[next] {
                dist[next] = nd;
                prev[next] = state;
                heap.push(Entry(nd, next));
            }
        }
    }
    Ok(end.map(|mut state| {
        let mut path = vec![graph.node_at(state / per_node)];
        while prev[state] != usize::MAX {
            state = prev[state];
            path.push(graph.node_at(state / per_node));
        }
        path.reverse();
        path
    }))
}

/// The shortest path from `from` to `to` over feasible edges (both ends included), or `None`
/// when `to` is not in `from`'s component.
pub fn shortest_path(graph: &GridGraph, from: NodeId, to: NodeId) -> Result<Option<Vec<NodeId>>> {
    shortest_path_over(graph, from, to, None)
}

/// [`shortest_path`] over [`shortest_paths_over`]'s edges.
pub fn shortest_path_over(
    graph: &GridGraph,
    from: NodeId,
    to: NodeId,
    unknown_edge_cost: Option<f64>,
) -> Result<Option<Vec<NodeId>>> {
    if !graph.contains(to) {
        return Err(AgentError::BadInput {
            field: "to",
            expected: format!("a node of the {:?} grid", graph.shape()),
            got: to.to_string(),
        });
    }
    Ok(shortest_paths_over(graph, from, unknown_edge_cost)?.path_to(to))
}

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
    /// A subgoal was not reached within M steps; this edge is now blocked.
    Blocked(Edge),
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
/// edge), the visited node with a feasible edge nearest to `position` within 1.5 spacings.
/// Planning from an isolated node would find nothing to explore and no path to any goal.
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
        .filter(|&n| connected(n))
        .map(|n| {
            let p = graph.position(n);
            ((p[0] - position[0]).hypot(p[1] - position[1]), n)
        })
        .filter(|(d, _)| *d <= reach)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map_or(node, |(_, n)| n)
}

/// Follows one path at a time through a [`Navigator`] and keeps the graph up to date with the
/// agent's motion; shared by [`PathFollower`] and [`crate::explore::Explorer`].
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
}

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
/// Distance (m) from where an escape started at which the agent counts as free.
const ESCAPE_FREED: f64 = 0.3;

/// Stepping a pinned agent free before its failed leg is reported: short MPC moves towards a
/// point 1 m away, first straight back from the failed edge, then to either side, until the
/// agent has moved [`ESCAPE_FREED`]. Ordinary environment steps (counted, never a reset); the
/// graph keeps learning from them.
#[derive(Debug, Clone)]
struct Escape {
    /// The edge the pinned leg blocked, reported when the escape ends.
    blocked: Edge,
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
}

impl SubgoalRule {
    /// Exploration: every subgoal is aimed at and needs T. With the cell rule the complex maze
    /// left 4 of 10 explorations unfinished at the 200K budget (seeds 3 and 4 then finished
    /// in 75K and 77K steps without it), so exploration keeps the paper's rule.
    pub(crate) const EXPLORING: Self = Self {
        pass_in_cell: false,
        lookahead: 0,
    };

    /// Goal legs.
    pub(crate) fn goal_leg(lookahead: usize) -> Self {
        Self {
            pass_in_cell: true,
            lookahead,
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
        })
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
        self.set_subgoal(env, graph)?;
        self.settle(env, graph)
    }

    /// Hands the mid level `path[next]` with M steps, aimed up to `lookahead` nodes further
    /// while the path runs straight on past it.
    fn set_subgoal<E: Environment + ?Sized>(&mut self, env: &E, graph: &GridGraph) -> Result<()> {
        self.nav.set_goal(
            env,
            &graph.position(self.path[self.next]),
            self.max_subgoal_steps,
        )?;
        if self.next == 0 {
            return Ok(());
        }
        let dir = step_direction(self.path[self.next - 1], self.path[self.next]);
        let mut aim = self.next;
        while aim + 1 < self.path.len()
            && aim < self.next + self.rule.lookahead
            && step_direction(self.path[aim], self.path[aim + 1]) == dir
        {
            aim += 1;
        }
        if aim > self.next {
            self.nav.set_aim(&graph.position(self.path[aim]))?;
        }
        Ok(())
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
                    if graph.mark_edge(a, b, EdgeState::Blocked)? != EdgeState::Blocked {
                        changes.push(GraphChange::Edge(blocked));
                    }
                    if self.is_pinned() {
                        // The leg stays active until the escape reports the blocked edge.
                        self.active = true;
                        self.start_escape(env, graph, a, b)?;
                        WalkEvent::Moving
                    } else {
                        WalkEvent::Blocked(blocked)
                    }
                }
            }
            NavigationStatus::Running => {
                let from = self.next.saturating_sub(1);
                match self.path[from..].iter().position(|&n| n == node) {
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
    ) -> Result<()> {
        let blocked = GridGraph::edge_of(a, b, EdgeState::Blocked);
        let (pa, pb) = (graph.position(a), graph.position(b));
        let len = (pb[0] - pa[0]).hypot(pb[1] - pa[1]);
        let d = [(pb[0] - pa[0]) / len, (pb[1] - pa[1]) / len];
        let origin = self.position();
        tracing::debug!(x = origin[0], y = origin[1], edge = %blocked.a, "pinned: escaping");
        // Popped from the end: back first, then the two sides.
        self.escape = Some(Escape {
            blocked,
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
    fn escape_progress<E: Environment + ?Sized>(&mut self, env: &E) -> Result<WalkEvent> {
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
        tracing::debug!(freed, x = p[0], y = p[1], "escape over");
        self.active = false;
        Ok(self
            .escape
            .take()
            .map_or(WalkEvent::Moving, |e| WalkEvent::Blocked(e.blocked)))
    }
}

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
    /// length (ours: 1.5; `null` = feasible edges only, the paper). See [`shortest_paths_over`].
    pub unknown_edge_cost: Option<f64>,
    /// Each change of direction along a plan counts as this many spacings of extra length,
    /// the first step compared with the agent's motion (ours: [`TURN_COST`]; 0: any shortest path,
    /// the paper). See [`straightest_path`].
    pub turn_cost: f64,
    /// While the path runs straight on past a subgoal, the MPC aims at the node up to this
    /// many nodes further (ours: [`LOOKAHEAD`]; 0: at the subgoal, the paper).
    pub lookahead: usize,
}

/// [`FollowConfig::turn_cost`]'s default.
pub const TURN_COST: f64 = 1.0;

/// [`FollowConfig::lookahead`]'s default.
pub const LOOKAHEAD: usize = 2;

impl Default for FollowConfig {
    fn default() -> Self {
        Self {
            budget: 10_000,
            navigation: NavigationConfig::default(),
            unknown_edge_cost: Some(1.5),
            turn_cost: TURN_COST,
            lookahead: LOOKAHEAD,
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
    graph: GridGraph,
    walker: Walker,
    goal: [f64; 2],
    goal_node: NodeId,
    status: FollowStatus,
    start: [f64; 2],
    plans: Vec<Vec<NodeId>>,
    blocked: Vec<Edge>,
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
            SubgoalRule::goal_leg(cfg.lookahead),
            &mut changes,
        )?;
        let start = walker.position();
        let mut f = Self {
            budget: cfg.budget,
            unknown_edge_cost: cfg.unknown_edge_cost,
            turn_cost: cfg.turn_cost,
            goal_node: graph.nearest_node(goal),
            graph,
            walker,
            goal,
            status: FollowStatus::Running,
            start,
            plans: Vec::new(),
            blocked: Vec::new(),
            deviations: 0,
            trajectory: vec![start],
        };
        f.plan(env)?;
        Ok(f)
    }

    /// Plans from the agent's node and starts the leg, or ends the run.
    fn plan<E: Environment + ?Sized>(&mut self, env: &E) -> Result<()> {
        if self.walker.steps() >= self.budget {
            self.status = FollowStatus::BudgetExhausted;
            return Ok(());
        }
        let node = self.walker.node();
        let from = planning_node(&self.graph, node, self.walker.position());
        match straightest_path(
            &self.graph,
            from,
            self.goal_node,
            self.unknown_edge_cost,
            self.turn_cost,
            self.walker.motion(),
        )? {
            None => {
                tracing::debug!(%from, to = %self.goal_node, "no feasible path to the goal");
                self.status = FollowStatus::Unreachable;
            }
            Some(mut path) => {
                if from != node {
                    path.insert(0, node);
                }
                self.plans.push(path.clone());
                if self.walker.begin(env, &self.graph, path)? {
                    self.status = FollowStatus::Reached;
                }
            }
        }
        Ok(())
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
            WalkEvent::Blocked(edge) => {
                tracing::debug!(a = %edge.a, b = %edge.b, "edge blocked; replanning");
                self.blocked.push(edge);
                self.plan(env)?;
            }
            WalkEvent::Failed => self.plan(env)?,
            WalkEvent::Deviated => {
                self.deviations += 1;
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
