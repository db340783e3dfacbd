//! Shortest paths on the learnt graph: Dijkstra over feasible edges only (edge length = the
//! spacing along its axis; ties broken by node order, so plans are reproducible), with an
//! optional cost per turn ([`straightest_path`]) and an optional cost for unknown edges.

use std::cmp::Ordering as CmpOrdering;
use std::collections::BinaryHeap;

use crate::error::{AgentError, Result};
use crate::top::graph::{EdgeState, GridGraph, NodeId};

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
pub(crate) struct Entry(pub(crate) f64, pub(crate) usize);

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
pub(crate) fn step_direction(a: NodeId, b: NodeId) -> usize {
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

/// Whether `n` is beside a wall as far as `graph` knows: one of its grid neighbours is
/// missing (the grid's border), unvisited, or across a blocked edge.
pub fn beside_wall(graph: &GridGraph, n: NodeId) -> bool {
    let mut neighbours = 0;
    for m in graph.neighbours(n) {
        if !graph.is_visited(m) || graph.edge_state(n, m) == Some(EdgeState::Blocked) {
            return true;
        }
        neighbours += 1;
    }
    neighbours < DIRECTIONS
}

/// The cheapest path from `from` to `to` (both included) over [`shortest_paths_over`]'s
/// edges when every change of direction adds `turn_cost` to the path's length, the first step
/// compared with `heading` (the agent's motion, x-y; `None`: no turn is charged for the first
/// step), and every edge into a node [`beside_wall`] counts `1 + wall_cost` times its length.
/// `None` when `to` is not in `from`'s component.
///
/// Among grid paths of equal length, plain Dijkstra's pick is arbitrary, often a staircase or
/// a sideways first step; each turn costs the ant a change of behaviour, and a sideways step
/// after a replan sends it back across the corridor it drifted into. A shortest path hugs the
/// walls round every corner, on nodes half a metre from the wall in the paper's mazes (3 m
/// cells, 1 m spacing, nodes on the cell centres): closer than the ant's legs let it walk, so
/// it walks between two rows of nodes and leaves the path every few steps. With `turn_cost`
/// and `wall_cost` 0 the path is a shortest one.
#[allow(clippy::too_many_arguments)]
pub fn straightest_path(
    graph: &GridGraph,
    from: NodeId,
    to: NodeId,
    unknown_edge_cost: Option<f64>,
    turn_cost: f64,
    wall_cost: f64,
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
    let walled: Vec<bool> = if wall_cost > 0.0 {
        (0..graph.counts().nodes)
            .map(|i| beside_wall(graph, graph.node_at(i)))
            .collect()
    } else {
        Vec::new()
    };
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
            let j = graph.index(b);
            let wall = if walled.get(j) == Some(&true) {
                wall_cost
            } else {
                0.0
            };
            let next = j * per_node + dir;
            let nd = d + (factor + wall) * graph.edge_length(a, b) + turn;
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
