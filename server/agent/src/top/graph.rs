//! The top level's map (paper §2.4): a grid of potential nodes over the dimensions of interest
//! (x, y), learnt from the agent's own motion.
//!
//! - Nodes sit on a regular grid with spacing 1.0 (paper: "Grid Interval along x / y axis"),
//!   anchored so that one node lies on the arena's start position. A node is *unknown* until the
//!   agent has been associated with it (it was the nearest node to the agent), then *visited*.
//! - Edges join 4-neighbours only (no diagonals: the paper's top level selects "one of the
//!   finite number of nearby vertices", and axis edges of length 1 keep every edge a short,
//!   checkable move). An edge is *unknown*, *feasible* (the agent moved between its two nodes)
//!   or *blocked* (an attempt to move along it failed within M steps). The latest evidence wins:
//!   a traversal makes a blocked edge feasible again, a failed attempt blocks a feasible one.
//! - The graph is data: [`GridGraph`] serialises to JSON (with a `format_version`), saves
//!   atomically and loads back exactly; deserialising validates every index.
//!
//! [`mod@crate::top::explore`] grows the graph; [`crate::top::planner`] plans on its feasible edges.

use std::collections::HashSet;
use std::fs;
use std::path::Path;

use hrl_sim::Arena;
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::persist::{io_err, replace_file};

/// Version of the JSON form of a [`GridGraph`]; bumped on any incompatible change.
pub const GRAPH_FORMAT_VERSION: u32 = 1;
/// Largest number of nodes a graph may have (a 1024 × 1024 grid): a bound on what a config or a
/// file can make the process allocate.
pub const MAX_GRAPH_NODES: usize = 1 << 20;
/// Largest |coordinate| of bounds and anchor, in metres (hrl-sim's arena limit is 1e4).
const MAX_COORD: f64 = 1.0e6;
/// Slack when deciding whether a grid point lies within the bounds (rounding of `k * spacing`).
const BOUNDS_EPS: f64 = 1e-9;

/// An axis-aligned rectangle in (x, y).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridBounds {
    /// Smallest x and y, in metres.
    pub min: [f64; 2],
    /// Largest x and y, in metres (each at least the matching `min`).
    pub max: [f64; 2],
}

/// The graph's hyperparameters; defaults are the paper's table "Graph Learning Parameters".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraphConfig {
    /// Grid interval along x and along y, in metres (paper: 1.0 and 1.0).
    pub spacing: [f64; 2],
    /// The region the grid covers. `None`: taken from the arena — the bounding box of a maze
    /// map's free cells, of a wall arena's boxes and start; free space has no extent and needs
    /// explicit bounds.
    pub bounds: Option<GridBounds>,
    /// A point that lies on a node. `None`: the arena's start position (so the agent starts on
    /// a node), or the origin for a graph built without an arena.
    pub anchor: Option<[f64; 2]>,
    /// M: steps allowed to reach each subgoal before the attempt counts as failed and its edge
    /// as blocked (paper: 100).
    pub max_subgoal_steps: u64,
    /// T: a subgoal counts as reached when the agent is closer than this to its node (paper:
    /// 0.5). At most half the smaller spacing, so a reached node is also the nearest node.
    pub threshold: f64,
}

impl Default for GraphConfig {
    fn default() -> Self {
        Self {
            spacing: [1.0, 1.0],
            bounds: None,
            anchor: None,
            max_subgoal_steps: 100,
            threshold: 0.5,
        }
    }
}

fn invalid(field: &'static str, reason: impl Into<String>) -> AgentError {
    AgentError::InvalidConfig {
        field,
        reason: reason.into(),
    }
}

fn finite_coord(v: f64) -> bool {
    v.is_finite() && v.abs() <= MAX_COORD
}

impl GraphConfig {
    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        if self.spacing.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(invalid(
                "spacing",
                format!(
                    "both intervals must be positive and finite (paper: [1.0, 1.0]), got {:?}",
                    self.spacing
                ),
            ));
        }
        if let Some(b) = &self.bounds {
            if b.min.iter().chain(&b.max).any(|v| !finite_coord(*v)) {
                return Err(invalid(
                    "bounds",
                    format!("coordinates must be finite and within ±{MAX_COORD}, got {b:?}"),
                ));
            }
            if b.min[0] > b.max[0] || b.min[1] > b.max[1] {
                return Err(invalid(
                    "bounds",
                    format!("min must not exceed max on either axis, got {b:?}"),
                ));
            }
        }
        if let Some(a) = &self.anchor
            && a.iter().any(|v| !finite_coord(*v))
        {
            return Err(invalid(
                "anchor",
                format!("must be finite and within ±{MAX_COORD}, got {a:?}"),
            ));
        }
        if self.max_subgoal_steps == 0 {
            return Err(invalid(
                "max_subgoal_steps",
                "must be at least 1 (paper: 100)",
            ));
        }
        let half = 0.5 * self.spacing[0].min(self.spacing[1]);
        if !(self.threshold.is_finite() && self.threshold > 0.0 && self.threshold <= half) {
            return Err(invalid(
                "threshold",
                format!(
                    "must be positive and at most half the smaller spacing ({half}) so that a \
                     reached node is the nearest node (paper: 0.5), got {}",
                    self.threshold
                ),
            ));
        }
        Ok(())
    }
}

/// A node by its grid indices: `ix` along x (column), `iy` along y (row), from the grid's
/// smallest corner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct NodeId {
    /// Index along x, 0 at the smallest x.
    pub ix: usize,
    /// Index along y, 0 at the smallest y.
    pub iy: usize,
}

impl NodeId {
    /// The node with indices (`ix`, `iy`).
    pub fn new(ix: usize, iy: usize) -> Self {
        Self { ix, iy }
    }

    /// Whether `other` is one of this node's four grid neighbours.
    pub fn is_neighbour(self, other: NodeId) -> bool {
        self.ix.abs_diff(other.ix) + self.iy.abs_diff(other.iy) == 1
    }
}

impl std::fmt::Display for NodeId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "({}, {})", self.ix, self.iy)
    }
}

/// What is known about a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NodeState {
    /// The agent has never been nearest to it.
    Unknown,
    /// The agent has been nearest to it at least once.
    Visited,
}

/// What is known about an edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EdgeState {
    /// Never traversed or attempted.
    Unknown,
    /// The agent moved between its two nodes.
    Feasible,
    /// An attempt to move along it failed within M steps.
    Blocked,
}

/// An edge between two neighbouring nodes and its state; `a` is the node with the smaller
/// indices.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Edge {
    /// The endpoint with the smaller indices (left or lower).
    pub a: NodeId,
    /// The other endpoint.
    pub b: NodeId,
    /// What is known about it.
    pub state: EdgeState,
}

/// A change the agent made to the graph (for streaming progress and drawing its evolution).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GraphChange {
    /// A node was visited for the first time.
    Visited(NodeId),
    /// An edge changed state.
    Edge(Edge),
}

/// Sizes of a graph and of what is known about it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct GraphCounts {
    /// All nodes of the grid.
    pub nodes: usize,
    /// Visited nodes.
    pub visited: usize,
    /// All 4-neighbour edges of the grid.
    pub edges: usize,
    /// Edges known to be feasible.
    pub feasible: usize,
    /// Edges known to be blocked.
    pub blocked: usize,
}

impl GraphCounts {
    /// Edges in neither known state.
    pub fn unknown(&self) -> usize {
        self.edges - self.feasible - self.blocked
    }
}

/// A grid graph over (x, y): node states, edge states and the running counts.
///
/// Serialises as `{ format_version, config, origin, shape, visited: [{ix, iy}, ...],
/// edges: [{ a: {ix, iy}, b: {ix, iy}, state }, ...] }` with only the visited nodes and the
/// known edges listed; deserialising checks every index.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "GraphFile", into = "GraphFile")]
pub struct GridGraph {
    cfg: GraphConfig,
    /// Position of node (0, 0): the grid's smallest corner.
    origin: [f64; 2],
    /// Nodes along x and along y.
    shape: [usize; 2],
    visited: Vec<bool>,
    /// Edge (ix, iy)-(ix + 1, iy) at `iy * (nx - 1) + ix`.
    horizontal: Vec<EdgeState>,
    /// Edge (ix, iy)-(ix, iy + 1) at `iy * nx + ix`.
    vertical: Vec<EdgeState>,
    counts: GraphCounts,
}

/// Which edge array and slot an edge lives in.
#[derive(Clone, Copy)]
enum Slot {
    H(usize),
    V(usize),
}

/// Grid indices `k` with `anchor + k * spacing` inside `[lo, hi]`: (first k, count).
fn axis_range(lo: f64, hi: f64, anchor: f64, spacing: f64) -> (f64, usize) {
    let first = ((lo - anchor) / spacing - BOUNDS_EPS).ceil();
    let last = ((hi - anchor) / spacing + BOUNDS_EPS).floor();
    let count = if last >= first {
        // Bounded by MAX_COORD / spacing; the caller checks the node total.
        (last - first + 1.0).min(1e12) as usize
    } else {
        0
    };
    (first, count)
}

/// The bounding box of `boxes` (each (centre, half size)) and of `extra` points.
fn bounding_box(
    boxes: impl Iterator<Item = ([f64; 2], [f64; 2])>,
    extra: &[[f64; 2]],
) -> Option<GridBounds> {
    let mut b: Option<GridBounds> = None;
    let mut grow = |lo: [f64; 2], hi: [f64; 2]| {
        let g = b.get_or_insert(GridBounds { min: lo, max: hi });
        for d in 0..2 {
            g.min[d] = g.min[d].min(lo[d]);
            g.max[d] = g.max[d].max(hi[d]);
        }
    };
    for (c, h) in boxes {
        grow([c[0] - h[0], c[1] - h[1]], [c[0] + h[0], c[1] + h[1]]);
    }
    for p in extra {
        grow(*p, *p);
    }
    b
}

impl GridGraph {
    /// An all-unknown graph over `cfg.bounds` (required here), with a node on `cfg.anchor`
    /// (default: the origin).
    pub fn new(cfg: &GraphConfig) -> Result<Self> {
        cfg.validate()?;
        let bounds = cfg.bounds.ok_or_else(|| {
            invalid(
                "bounds",
                "needed when the graph is not built for an arena (give min and max x-y)",
            )
        })?;
        Self::build(cfg, bounds, cfg.anchor.unwrap_or([0.0, 0.0]))
    }

    /// An all-unknown graph for `arena`: bounds and anchor from `cfg` where given, else from the
    /// arena (see [`GraphConfig::bounds`] and [`GraphConfig::anchor`]).
    pub fn for_arena(arena: &Arena, cfg: &GraphConfig) -> Result<Self> {
        cfg.validate()?;
        let start = arena.start();
        let bounds = match (cfg.bounds, arena) {
            (Some(b), _) => b,
            (None, Arena::Free) => {
                return Err(invalid(
                    "bounds",
                    "free space has no extent: give the region to explore (e.g. min [-8, -8], \
                     max [8, 8])",
                ));
            }
            (None, Arena::Walls { walls, start }) => {
                bounding_box(walls.iter().map(|w| (w.center, w.half_size)), &[*start]).unwrap_or(
                    GridBounds {
                        min: *start,
                        max: *start,
                    },
                )
            }
            (None, Arena::Maze(map)) => {
                let h = [map.scale() / 2.0; 2];
                bounding_box(
                    map.free_cells()
                        .into_iter()
                        .map(|(r, c)| (map.cell_center(r, c), h)),
                    &[start],
                )
                .unwrap_or(GridBounds {
                    min: start,
                    max: start,
                })
            }
        };
        Self::build(cfg, bounds, cfg.anchor.unwrap_or(start))
    }

    fn build(cfg: &GraphConfig, bounds: GridBounds, anchor: [f64; 2]) -> Result<Self> {
        let mut origin = [0.0; 2];
        let mut shape = [0usize; 2];
        for d in 0..2 {
            let (first, count) =
                axis_range(bounds.min[d], bounds.max[d], anchor[d], cfg.spacing[d]);
            if count == 0 {
                return Err(invalid(
                    "bounds",
                    format!(
                        "no grid point with spacing {} through the anchor {anchor:?} lies inside \
                         {bounds:?} along {}",
                        cfg.spacing[d],
                        ["x", "y"][d]
                    ),
                ));
            }
            origin[d] = anchor[d] + first * cfg.spacing[d];
            shape[d] = count;
        }
        let mut stored = cfg.clone();
        stored.bounds = Some(bounds);
        stored.anchor = Some(anchor);
        Self::empty(stored, origin, shape)
    }

    fn empty(cfg: GraphConfig, origin: [f64; 2], shape: [usize; 2]) -> Result<Self> {
        let nodes = shape[0]
            .checked_mul(shape[1])
            .filter(|&n| n > 0 && n <= MAX_GRAPH_NODES)
            .ok_or_else(|| {
                invalid(
                    "bounds",
                    format!(
                        "the grid would have {} x {} nodes; at most {MAX_GRAPH_NODES} are allowed \
                         (shrink the bounds or widen the spacing)",
                        shape[0], shape[1]
                    ),
                )
            })?;
        let (nx, ny) = (shape[0], shape[1]);
        let h = (nx - 1) * ny;
        let v = nx * (ny - 1);
        Ok(Self {
            cfg,
            origin,
            shape,
            visited: vec![false; nodes],
            horizontal: vec![EdgeState::Unknown; h],
            vertical: vec![EdgeState::Unknown; v],
            counts: GraphCounts {
                nodes,
                edges: h + v,
                ..GraphCounts::default()
            },
        })
    }

    /// The configuration, with the bounds and anchor actually used filled in.
    pub fn config(&self) -> &GraphConfig {
        &self.cfg
    }

    /// Position of node (0, 0), the grid's smallest corner.
    pub fn origin(&self) -> [f64; 2] {
        self.origin
    }

    /// Nodes along x and along y.
    pub fn shape(&self) -> [usize; 2] {
        self.shape
    }

    /// Grid intervals along x and y.
    pub fn spacing(&self) -> [f64; 2] {
        self.cfg.spacing
    }

    /// Sizes and known states.
    pub fn counts(&self) -> GraphCounts {
        self.counts
    }

    /// Whether `node` is a node of this grid.
    pub fn contains(&self, node: NodeId) -> bool {
        node.ix < self.shape[0] && node.iy < self.shape[1]
    }

    fn check(&self, field: &'static str, node: NodeId) -> Result<()> {
        if self.contains(node) {
            Ok(())
        } else {
            Err(AgentError::BadInput {
                field,
                expected: format!("a node of the {} x {} grid", self.shape[0], self.shape[1]),
                got: node.to_string(),
            })
        }
    }

    /// Flat index of a node (row-major from the smallest corner).
    pub(crate) fn index(&self, node: NodeId) -> usize {
        node.iy * self.shape[0] + node.ix
    }

    /// The node at a flat index.
    pub(crate) fn node_at(&self, index: usize) -> NodeId {
        NodeId::new(index % self.shape[0], index / self.shape[0])
    }

    /// Every node, row by row from the smallest corner.
    pub fn nodes(&self) -> impl Iterator<Item = NodeId> + '_ {
        (0..self.counts.nodes).map(|i| self.node_at(i))
    }

    /// The (x, y) of a node (any indices; outside the grid too).
    pub fn position(&self, node: NodeId) -> [f64; 2] {
        [
            self.origin[0] + node.ix as f64 * self.cfg.spacing[0],
            self.origin[1] + node.iy as f64 * self.cfg.spacing[1],
        ]
    }

    /// The node nearest to `p` (x, y); points outside the grid go to the nearest border node.
    ///
    /// Per axis the two lattice points around `p` are compared by `|p - position|`, computed
    /// exactly as [`position`](Self::position) and the navigator's distance are: a node the
    /// navigator finds within T <= spacing / 2 is then always the nearest node, also when
    /// rounding puts `p` a hair off the midpoint between two nodes.
    pub fn nearest_node(&self, p: [f64; 2]) -> NodeId {
        let axis = |d: usize| {
            let (o, s, n) = (self.origin[d], self.cfg.spacing[d], self.shape[d]);
            // NaN and negatives clamp to 0 (`max` drops NaN, `as` saturates), large values to
            // the last node.
            let k = (((p[d] - o) / s).floor().max(0.0) as usize).min(n - 1);
            let at = |k: usize| o + k as f64 * s;
            if k + 1 < n && (at(k + 1) - p[d]).abs() < (p[d] - at(k)).abs() {
                k + 1
            } else {
                k
            }
        };
        NodeId::new(axis(0), axis(1))
    }

    /// Whether `p` lies in the grid's area: within half a spacing of some node.
    pub fn covers(&self, p: [f64; 2]) -> bool {
        (0..2).all(|d| {
            let k = (p[d] - self.origin[d]) / self.cfg.spacing[d];
            k.is_finite() && k >= -0.5 && k <= self.shape[d] as f64 - 0.5
        })
    }

    /// Whether `node` is visited (false outside the grid).
    pub fn is_visited(&self, node: NodeId) -> bool {
        self.contains(node) && self.visited[self.index(node)]
    }

    /// The state of `node`.
    pub fn node_state(&self, node: NodeId) -> Result<NodeState> {
        self.check("node", node)?;
        Ok(if self.visited[self.index(node)] {
            NodeState::Visited
        } else {
            NodeState::Unknown
        })
    }

    /// Marks `node` visited; `true` if it was not before.
    pub fn mark_visited(&mut self, node: NodeId) -> Result<bool> {
        self.check("node", node)?;
        let i = self.index(node);
        let new = !self.visited[i];
        if new {
            self.visited[i] = true;
            self.counts.visited += 1;
        }
        Ok(new)
    }

    /// The visited nodes, row by row.
    pub fn visited_nodes(&self) -> Vec<NodeId> {
        (0..self.counts.nodes)
            .filter(|&i| self.visited[i])
            .map(|i| self.node_at(i))
            .collect()
    }

    fn slot(&self, a: NodeId, b: NodeId) -> Option<Slot> {
        if !(self.contains(a) && self.contains(b) && a.is_neighbour(b)) {
            return None;
        }
        let (lo, hi) = if (a.iy, a.ix) < (b.iy, b.ix) {
            (a, b)
        } else {
            (b, a)
        };
        Some(if lo.iy == hi.iy {
            Slot::H(lo.iy * (self.shape[0] - 1) + lo.ix)
        } else {
            Slot::V(lo.iy * self.shape[0] + lo.ix)
        })
    }

    fn state_at(&self, slot: Slot) -> EdgeState {
        match slot {
            Slot::H(i) => self.horizontal[i],
            Slot::V(i) => self.vertical[i],
        }
    }

    /// The state of the edge between `a` and `b`, or `None` when they are not neighbouring
    /// nodes of the grid.
    pub fn edge_state(&self, a: NodeId, b: NodeId) -> Option<EdgeState> {
        self.slot(a, b).map(|s| self.state_at(s))
    }

    /// Sets the edge between neighbours `a` and `b` to `state`; returns the previous state.
    pub fn mark_edge(&mut self, a: NodeId, b: NodeId, state: EdgeState) -> Result<EdgeState> {
        self.check("a", a)?;
        self.check("b", b)?;
        let slot = self.slot(a, b).ok_or_else(|| AgentError::BadInput {
            field: "b",
            expected: format!("a grid neighbour of {a}"),
            got: b.to_string(),
        })?;
        let old = self.state_at(slot);
        let count = |c: &mut GraphCounts, s: EdgeState, up: bool| {
            let n = match s {
                EdgeState::Unknown => return,
                EdgeState::Feasible => &mut c.feasible,
                EdgeState::Blocked => &mut c.blocked,
            };
            if up {
                *n += 1;
            } else {
                *n -= 1;
            }
        };
        count(&mut self.counts, old, false);
        count(&mut self.counts, state, true);
        match slot {
            Slot::H(i) => self.horizontal[i] = state,
            Slot::V(i) => self.vertical[i] = state,
        }
        Ok(old)
    }

    /// The grid neighbours of `node` (up to four: -x, +x, -y, +y).
    pub fn neighbours(&self, node: NodeId) -> impl Iterator<Item = NodeId> + '_ {
        let [nx, ny] = self.shape;
        let (x, y) = (node.ix, node.iy);
        [
            (x > 0).then(|| NodeId::new(x - 1, y)),
            (x + 1 < nx).then(|| NodeId::new(x + 1, y)),
            (y > 0).then(|| NodeId::new(x, y - 1)),
            (y + 1 < ny).then(|| NodeId::new(x, y + 1)),
        ]
        .into_iter()
        .flatten()
        .filter(move |_| self.contains(node))
    }

    /// Whether the straight segment from `from` to node `to` runs only through cells joined by
    /// feasible edges: walking it crosses no cell boundary that the agent has not crossed
    /// before. Where it passes a cell corner diagonally, one of the two ways round the corner
    /// must be feasible on both of its edges.
    pub fn clear_line(&self, from: [f64; 2], to: NodeId) -> bool {
        let end = self.position(to);
        let (dx, dy) = (end[0] - from[0], end[1] - from[1]);
        let spacing = self.cfg.spacing[0].min(self.cfg.spacing[1]);
        // Samples a tenth of a spacing apart see every cell the segment enters.
        let samples = ((dx.hypot(dy) / (0.1 * spacing)).ceil() as usize).max(1);
        let feasible = |a: NodeId, b: NodeId| self.edge_state(a, b) == Some(EdgeState::Feasible);
        let mut cell = self.nearest_node(from);
        for i in 1..=samples {
            let t = i as f64 / samples as f64;
            let next = self.nearest_node([from[0] + t * dx, from[1] + t * dy]);
            if next == cell {
                continue;
            }
            let ok = match (cell.ix.abs_diff(next.ix), cell.iy.abs_diff(next.iy)) {
                (1, 0) | (0, 1) => feasible(cell, next),
                (1, 1) => {
                    let (via_x, via_y) =
                        (NodeId::new(next.ix, cell.iy), NodeId::new(cell.ix, next.iy));
                    (feasible(cell, via_x) && feasible(via_x, next))
                        || (feasible(cell, via_y) && feasible(via_y, next))
                }
                _ => false,
            };
            if !ok {
                return false;
            }
            cell = next;
        }
        true
    }

    /// Length of the edge between neighbours `a` and `b` (the spacing along its axis).
    pub fn edge_length(&self, a: NodeId, b: NodeId) -> f64 {
        if a.iy == b.iy {
            self.cfg.spacing[0]
        } else {
            self.cfg.spacing[1]
        }
    }

    /// Every edge in a known state (feasible or blocked), horizontal ones first.
    pub fn known_edges(&self) -> Vec<Edge> {
        self.edges()
            .filter(|e| e.state != EdgeState::Unknown)
            .collect()
    }

    /// Every edge of the grid with its state, horizontal ones first, row by row.
    pub fn edges(&self) -> impl Iterator<Item = Edge> + '_ {
        let nx = self.shape[0];
        let h = self.horizontal.iter().enumerate().map(move |(i, &state)| {
            let (x, y) = (i % (nx - 1).max(1), i / (nx - 1).max(1));
            Edge {
                a: NodeId::new(x, y),
                b: NodeId::new(x + 1, y),
                state,
            }
        });
        let v = self
            .vertical
            .iter()
            .enumerate()
            .map(move |(i, &state)| Edge {
                a: NodeId::new(i % nx, i / nx),
                b: NodeId::new(i % nx, i / nx + 1),
                state,
            });
        h.chain(v)
    }

    /// The agent's association moved from `from` to `to` (its nearest node before and after a
    /// step): `to` becomes visited and, if the two are neighbours, their edge feasible (paper:
    /// "when the Ant moves between two nodes, it records this as a feasible edge"). A jump to a
    /// node that is not a neighbour (a diagonal corner cut) marks no edge: which of the two
    /// routes around the corner was open is not known. The changes are appended to `changes`.
    pub fn record_move(
        &mut self,
        from: NodeId,
        to: NodeId,
        changes: &mut Vec<GraphChange>,
    ) -> Result<()> {
        if self.mark_visited(to)? {
            changes.push(GraphChange::Visited(to));
        }
        if from.is_neighbour(to) {
            let old = self.mark_edge(from, to, EdgeState::Feasible)?;
            if old != EdgeState::Feasible {
                changes.push(GraphChange::Edge(Self::edge_of(
                    from,
                    to,
                    EdgeState::Feasible,
                )));
            }
        }
        Ok(())
    }

    /// The [`Edge`] value for `a`-`b` (endpoints ordered).
    pub(crate) fn edge_of(a: NodeId, b: NodeId, state: EdgeState) -> Edge {
        let (a, b) = if (a.iy, a.ix) <= (b.iy, b.ix) {
            (a, b)
        } else {
            (b, a)
        };
        Edge { a, b, state }
    }

    /// The nodes reachable from `from` over feasible edges (its connected component, `from`
    /// included), row by row.
    pub fn component(&self, from: NodeId) -> Vec<NodeId> {
        let mut seen = vec![false; self.counts.nodes];
        if !self.contains(from) {
            return Vec::new();
        }
        let mut stack = vec![from];
        seen[self.index(from)] = true;
        while let Some(n) = stack.pop() {
            for m in self.neighbours(n) {
                let i = self.index(m);
                if !seen[i] && self.edge_state(n, m) == Some(EdgeState::Feasible) {
                    seen[i] = true;
                    stack.push(m);
                }
            }
        }
        (0..self.counts.nodes)
            .filter(|&i| seen[i])
            .map(|i| self.node_at(i))
            .collect()
    }

    /// The frontier of the explored component of `from`: the nodes outside the component that
    /// share an unknown edge with a node in it, row by row. (Nodes outside are normally
    /// unvisited; a node visited only through a diagonal jump is outside too until an edge to
    /// it is known.) Empty when exploration from `from` is complete.
    pub fn frontier(&self, from: NodeId) -> Vec<NodeId> {
        let inside: HashSet<NodeId> = self.component(from).into_iter().collect();
        let mut out: Vec<NodeId> = inside
            .iter()
            .flat_map(|&a| {
                self.neighbours(a)
                    .filter(move |&b| self.edge_state(a, b) == Some(EdgeState::Unknown))
                    .collect::<Vec<_>>()
            })
            .filter(|b| !inside.contains(b))
            .collect();
        out.sort_by_key(|n| (n.iy, n.ix));
        out.dedup();
        out
    }

    /// The graph as pretty JSON.
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self)
            .map_err(|e| AgentError::InvalidState(format!("graph does not serialise to JSON: {e}")))
    }

    /// A graph from JSON written by [`to_json`](Self::to_json) (or sent by a client); every
    /// index and state is checked, errors name the field.
    pub fn from_json(text: &str) -> Result<Self> {
        let file: GraphFile = serde_json::from_str(text).map_err(|e| AgentError::BadInput {
            field: "graph",
            expected: format!("a graph in JSON, format_version {GRAPH_FORMAT_VERSION}"),
            got: e.to_string(),
        })?;
        Self::try_from(file)
    }

    /// Writes the graph as JSON to `path` atomically: a temporary file beside it, fsync,
    /// rename, fsync of the directory. A crash leaves the old file or the new one.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let mut text = self.to_json()?;
        text.push('\n');
        replace_file(path, text.as_bytes())
    }

    /// Reads a graph written by [`save`](Self::save).
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = fs::read_to_string(path).map_err(|e| io_err(path, e))?;
        let file: GraphFile = serde_json::from_str(&text).map_err(|e| AgentError::Checkpoint {
            path: path.to_path_buf(),
            reason: format!("not a graph file: {e}"),
        })?;
        Self::try_from(file).map_err(|e| AgentError::Checkpoint {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })
    }
}

/// The wire and file form of a [`GridGraph`]: the grid, the visited nodes and the known edges.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphFile {
    /// [`GRAPH_FORMAT_VERSION`].
    pub format_version: u32,
    /// The configuration, bounds and anchor filled in.
    pub config: GraphConfig,
    /// Position of node (0, 0).
    pub origin: [f64; 2],
    /// Nodes along x and along y.
    pub shape: [usize; 2],
    /// Visited nodes.
    pub visited: Vec<NodeId>,
    /// Edges in a known state.
    pub edges: Vec<Edge>,
}

impl From<GridGraph> for GraphFile {
    fn from(g: GridGraph) -> Self {
        GraphFile {
            format_version: GRAPH_FORMAT_VERSION,
            visited: g.visited_nodes(),
            edges: g.known_edges(),
            config: g.cfg,
            origin: g.origin,
            shape: g.shape,
        }
    }
}

fn bad(field: String, expected: &str, got: String) -> AgentError {
    // BadInput wants a static field name; graph fields carry an index, so the index goes into
    // the message and the field names the list.
    AgentError::BadInput {
        field: "graph",
        expected: format!("{field}: {expected}"),
        got,
    }
}

impl TryFrom<GraphFile> for GridGraph {
    type Error = AgentError;

    fn try_from(f: GraphFile) -> Result<Self> {
        if f.format_version != GRAPH_FORMAT_VERSION {
            return Err(bad(
                "format_version".into(),
                &format!("{GRAPH_FORMAT_VERSION}"),
                f.format_version.to_string(),
            ));
        }
        f.config.validate()?;
        if f.origin.iter().any(|v| !finite_coord(*v)) {
            return Err(bad(
                "origin".into(),
                "finite coordinates",
                format!("{:?}", f.origin),
            ));
        }
        if f.shape[0]
            .checked_mul(f.shape[1])
            .is_none_or(|n| n == 0 || n > MAX_GRAPH_NODES)
        {
            return Err(bad(
                "shape".into(),
                &format!("nodes along x and y, at least 1 each and {MAX_GRAPH_NODES} in all"),
                format!("{:?}", f.shape),
            ));
        }
        let mut g = Self::empty(f.config, f.origin, f.shape)?;
        for (i, &n) in f.visited.iter().enumerate() {
            if !g.contains(n) {
                return Err(bad(
                    format!("visited[{i}]"),
                    &format!("a node of the {} x {} grid", g.shape[0], g.shape[1]),
                    n.to_string(),
                ));
            }
            if !g.mark_visited(n)? {
                return Err(bad(format!("visited[{i}]"), "no repeats", n.to_string()));
            }
        }
        for (i, e) in f.edges.iter().enumerate() {
            if e.state == EdgeState::Unknown {
                return Err(bad(
                    format!("edges[{i}].state"),
                    "feasible or blocked (unknown edges are not listed)",
                    "unknown".into(),
                ));
            }
            if g.slot(e.a, e.b).is_none() {
                return Err(bad(
                    format!("edges[{i}]"),
                    "two neighbouring nodes of the grid",
                    format!("{} - {}", e.a, e.b),
                ));
            }
            if g.mark_edge(e.a, e.b, e.state)? != EdgeState::Unknown {
                return Err(bad(
                    format!("edges[{i}]"),
                    "each edge listed once",
                    format!("{} - {}", e.a, e.b),
                ));
            }
        }
        Ok(g)
    }
}
