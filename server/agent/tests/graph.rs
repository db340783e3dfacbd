//! The top level's graph on its own: grid layout from arenas, node association, frontier,
//! closest-frontier choice, shortest paths around blocked edges, and the JSON form.

use anyhow::{Result, ensure};
use hrl_agent::{
    AgentError, EdgeState, GRAPH_FORMAT_VERSION, GraphConfig, GridBounds, GridGraph, NodeId,
    NodeState, beside_wall, closest_frontier, closest_frontier_excluding, shortest_path,
    straightest_path,
};
use hrl_sim::Arena;

fn n(ix: usize, iy: usize) -> NodeId {
    NodeId::new(ix, iy)
}

/// A `w` x `h` grid with nodes at integer (x, y) from the origin.
fn grid(w: usize, h: usize) -> Result<GridGraph> {
    Ok(GridGraph::new(&GraphConfig {
        bounds: Some(GridBounds {
            min: [0.0, 0.0],
            max: [w as f64 - 1.0, h as f64 - 1.0],
        }),
        ..GraphConfig::default()
    })?)
}

/// Every node visited, every edge feasible.
fn open_grid(w: usize, h: usize) -> Result<GridGraph> {
    let mut g = grid(w, h)?;
    for node in g.nodes().collect::<Vec<_>>() {
        g.mark_visited(node)?;
    }
    for e in g.edges().collect::<Vec<_>>() {
        g.mark_edge(e.a, e.b, EdgeState::Feasible)?;
    }
    Ok(g)
}

fn uses_edge(path: &[NodeId], a: NodeId, b: NodeId) -> bool {
    path.windows(2)
        .any(|w| (w[0] == a && w[1] == b) || (w[0] == b && w[1] == a))
}

#[test]
fn grid_layout_follows_the_arena_and_has_a_node_on_the_start() -> Result<()> {
    let cfg = GraphConfig::default();
    // Cross: the walls' bounding box x [-2.5, 14], y [-8, 8]; integer nodes through (0, 0).
    let cross = GridGraph::for_arena(&Arena::builtin("cross")?, &cfg)?;
    assert_eq!(cross.shape(), [17, 17]);
    assert_eq!(cross.origin(), [-2.0, -8.0]);
    let s = cross.nearest_node([0.0, 0.0]);
    assert_eq!(cross.position(s), [0.0, 0.0]);
    for goal in hrl_sim::CROSS_GOALS {
        assert_eq!(cross.position(cross.nearest_node(goal)), goal);
    }
    let c = cross.counts();
    assert_eq!((c.nodes, c.visited, c.feasible, c.blocked), (289, 0, 0, 0));
    assert_eq!(c.edges, 2 * 16 * 17);
    assert_eq!(c.unknown(), c.edges);

    // Complex: 10 x 11 cells of 3 m; the start cell's centre (-10.5, 12) is not on the integer
    // lattice, so the grid is anchored on it. Free cells span x [-12, 12], y [-13.5, 13.5].
    let complex = Arena::builtin("complex")?;
    let g = GridGraph::for_arena(&complex, &cfg)?;
    let start = complex.start();
    assert_eq!(start, [-10.5, 12.0]);
    assert_eq!(g.position(g.nearest_node(start)), start);
    assert_eq!(g.origin(), [-11.5, -13.0]);
    assert_eq!(g.shape(), [24, 27]);
    let Arena::Maze(m) = &complex else {
        anyhow::bail!("the complex arena is not a maze: {complex:?}");
    };
    for p in m.free_positions() {
        ensure!(g.covers(p), "free cell centre {p:?} outside the grid");
        assert_eq!(g.position(g.nearest_node(p)), p);
    }

    // Nearest node: rounding inside, clamping outside.
    let g = grid(5, 4)?;
    assert_eq!(g.nearest_node([1.4, 2.6]), n(1, 3));
    assert_eq!(g.nearest_node([-7.0, 1.2]), n(0, 1));
    assert_eq!(g.nearest_node([99.0, -0.4]), n(4, 0));
    assert_eq!(g.nearest_node([f64::NAN, 9.0]), n(0, 3));
    assert!(g.covers([-0.49, 3.49]) && !g.covers([-0.51, 0.0]) && !g.covers([f64::NAN, 0.0]));
    Ok(())
}

#[test]
fn bad_configs_name_the_field() -> Result<()> {
    let field_of = |r: hrl_agent::Result<GridGraph>| match r {
        Err(AgentError::InvalidConfig { field, .. }) => field,
        other => panic!("expected an InvalidConfig error, got {other:?}"),
    };
    let free = Arena::Free;
    assert_eq!(
        field_of(GridGraph::for_arena(&free, &GraphConfig::default())),
        "bounds"
    );
    assert_eq!(field_of(GridGraph::new(&GraphConfig::default())), "bounds");
    let bounds = Some(GridBounds {
        min: [-8.0, -8.0],
        max: [8.0, 8.0],
    });
    let ok = GraphConfig {
        bounds,
        ..GraphConfig::default()
    };
    assert_eq!(GridGraph::for_arena(&free, &ok)?.shape(), [17, 17]);
    let cases: [(GraphConfig, &str); 6] = [
        (
            GraphConfig {
                spacing: [1.0, 0.0],
                ..ok.clone()
            },
            "spacing",
        ),
        (
            GraphConfig {
                threshold: 0.6,
                ..ok.clone()
            },
            "threshold",
        ),
        (
            GraphConfig {
                max_subgoal_steps: 0,
                ..ok.clone()
            },
            "max_subgoal_steps",
        ),
        (
            GraphConfig {
                bounds: Some(GridBounds {
                    min: [1.0, 0.0],
                    max: [0.0, 0.0],
                }),
                ..ok.clone()
            },
            "bounds",
        ),
        (
            GraphConfig {
                spacing: [0.001, 0.001],
                threshold: 0.0005,
                ..ok.clone()
            },
            "bounds",
        ),
        (
            GraphConfig {
                anchor: Some([f64::INFINITY, 0.0]),
                ..ok.clone()
            },
            "anchor",
        ),
    ];
    for (cfg, field) in cases {
        assert_eq!(
            field_of(GridGraph::for_arena(&free, &cfg)),
            field,
            "{cfg:?}"
        );
    }
    // Non-neighbours have no edge.
    let mut g = grid(3, 3)?;
    assert_eq!(g.edge_state(n(0, 0), n(1, 1)), None);
    assert!(matches!(
        g.mark_edge(n(0, 0), n(1, 1), EdgeState::Feasible),
        Err(AgentError::BadInput { field: "b", .. })
    ));
    assert!(matches!(
        g.mark_visited(n(3, 0)),
        Err(AgentError::BadInput { field: "node", .. })
    ));
    Ok(())
}

#[test]
fn marking_keeps_the_counts_and_the_latest_evidence_wins() -> Result<()> {
    let mut g = grid(3, 2)?;
    assert_eq!(g.counts().edges, 2 * 2 + 3);
    assert!(g.mark_visited(n(0, 0))?);
    assert!(!g.mark_visited(n(0, 0))?);
    assert_eq!(g.node_state(n(0, 0))?, NodeState::Visited);
    assert_eq!(g.node_state(n(1, 0))?, NodeState::Unknown);
    assert_eq!(
        g.mark_edge(n(1, 0), n(0, 0), EdgeState::Feasible)?,
        EdgeState::Unknown
    );
    // The same edge whichever way round it is named.
    assert_eq!(g.edge_state(n(0, 0), n(1, 0)), Some(EdgeState::Feasible));
    g.mark_edge(n(1, 0), n(1, 1), EdgeState::Blocked)?;
    let c = g.counts();
    assert_eq!(
        (c.visited, c.feasible, c.blocked, c.unknown()),
        (1, 1, 1, 5)
    );
    // A traversal after a failure: feasible again.
    let mut changes = Vec::new();
    g.record_move(n(1, 0), n(1, 1), &mut changes)?;
    assert_eq!(g.edge_state(n(1, 0), n(1, 1)), Some(EdgeState::Feasible));
    assert_eq!(changes.len(), 2, "{changes:?}");
    // A diagonal jump visits the node and marks no edge.
    let mut changes = Vec::new();
    g.record_move(n(1, 1), n(2, 0), &mut changes)?;
    assert_eq!(changes, vec![hrl_agent::GraphChange::Visited(n(2, 0))]);
    let c = g.counts();
    assert_eq!((c.visited, c.feasible, c.blocked), (3, 2, 0));
    Ok(())
}

#[test]
fn frontier_is_the_unknown_neighbourhood_of_the_explored_component() -> Result<()> {
    // y
    // 2  .   .   .   .
    // 1  .   .   .   .
    // 0  V - V - V x .      V visited, - feasible, x blocked
    //    0   1   2   3  x
    let mut g = grid(4, 3)?;
    for x in 0..3 {
        g.mark_visited(n(x, 0))?;
    }
    g.mark_edge(n(0, 0), n(1, 0), EdgeState::Feasible)?;
    g.mark_edge(n(1, 0), n(2, 0), EdgeState::Feasible)?;
    g.mark_edge(n(2, 0), n(3, 0), EdgeState::Blocked)?;
    assert_eq!(g.component(n(0, 0)), vec![n(0, 0), n(1, 0), n(2, 0)]);
    assert_eq!(g.frontier(n(0, 0)), vec![n(0, 1), n(1, 1), n(2, 1)]);
    // From a node elsewhere the component is that node alone.
    assert_eq!(g.frontier(n(3, 2)), vec![n(3, 1), n(2, 2)]);

    // Closest by path: (0, 1) is one hop away.
    let t = closest_frontier(&g, n(0, 0), [0.0, 0.0])?.expect("frontier");
    assert_eq!(
        (t.target, t.via, t.cost, t.frontier),
        (n(0, 1), n(0, 0), 1.0, 3)
    );
    assert_eq!(t.path, vec![n(0, 0), n(0, 1)]);

    // With (0,0)-(0,1) blocked, (0, 1) leaves the frontier (its other edges lead outside the
    // component) and (1, 1) is closest, two hops away.
    g.mark_edge(n(0, 0), n(0, 1), EdgeState::Blocked)?;
    assert_eq!(g.frontier(n(0, 0)), vec![n(1, 1), n(2, 1)]);
    let t = closest_frontier(&g, n(0, 0), [0.0, 0.0])?.expect("frontier");
    assert_eq!(t.target, n(1, 1));
    assert_eq!(t.path, vec![n(0, 0), n(1, 0), n(1, 1)]);

    // Equal path costs: the straight-line distance from the agent decides.
    g.mark_edge(n(2, 0), n(3, 0), EdgeState::Unknown)?;
    g.mark_edge(n(1, 0), n(1, 1), EdgeState::Blocked)?;
    // (2, 1) and (3, 0) both cost 2 from (1, 0).
    let near_21 = closest_frontier(&g, n(1, 0), [1.4, 0.3])?.expect("frontier");
    assert_eq!((near_21.target, near_21.cost), (n(2, 1), 2.0));
    let near_30 = closest_frontier(&g, n(1, 0), [2.45, -0.45])?.expect("frontier");
    assert_eq!((near_30.target, near_30.cost), (n(3, 0), 2.0));
    assert_eq!(near_30.path, vec![n(1, 0), n(2, 0), n(3, 0)]);
    // A given-up node is skipped: the other one of the tie wins, and the count drops.
    let skip_21 =
        closest_frontier_excluding(&g, n(1, 0), [1.4, 0.3], &|b| b == n(2, 1))?.expect("frontier");
    assert_eq!(
        (skip_21.target, skip_21.frontier),
        (n(3, 0), near_21.frontier - 1)
    );
    let all = |_: NodeId| true;
    assert!(closest_frontier_excluding(&g, n(1, 0), [1.4, 0.3], &all)?.is_none());

    // Everything known: no frontier.
    let done = open_grid(3, 3)?;
    assert!(done.frontier(n(1, 1)).is_empty());
    assert!(closest_frontier(&done, n(1, 1), [1.0, 1.0])?.is_none());
    Ok(())
}

#[test]
fn shortest_path_detours_around_blocked_edges() -> Result<()> {
    let mut g = open_grid(3, 3)?;
    let straight = shortest_path(&g, n(0, 0), n(2, 0))?.expect("path");
    assert_eq!(straight, vec![n(0, 0), n(1, 0), n(2, 0)]);

    g.mark_edge(n(0, 0), n(1, 0), EdgeState::Blocked)?;
    let detour = shortest_path(&g, n(0, 0), n(2, 0))?.expect("path");
    assert_eq!(detour.len(), 5, "{detour:?}");
    assert_eq!((detour[0], detour[4]), (n(0, 0), n(2, 0)));
    assert!(!uses_edge(&detour, n(0, 0), n(1, 0)), "{detour:?}");
    for w in detour.windows(2) {
        assert_eq!(g.edge_state(w[0], w[1]), Some(EdgeState::Feasible));
    }

    // Block the middle row's way through too: the path goes over the top row.
    g.mark_edge(n(0, 1), n(1, 1), EdgeState::Blocked)?;
    // Column 0 now connects to column 1 only along the top row; several 6-edge routes tie.
    let around = shortest_path(&g, n(0, 0), n(2, 0))?.expect("path");
    assert_eq!(around.len(), 7, "{around:?}");
    assert_eq!(&around[..4], &[n(0, 0), n(0, 1), n(0, 2), n(1, 2)]);
    assert_eq!(around[6], n(2, 0));
    for w in around.windows(2) {
        assert_eq!(g.edge_state(w[0], w[1]), Some(EdgeState::Feasible));
    }

    // Unknown edges are not planned over either; cut (2, 0) off entirely.
    g.mark_edge(n(1, 0), n(2, 0), EdgeState::Unknown)?;
    g.mark_edge(n(2, 1), n(2, 0), EdgeState::Blocked)?;
    assert_eq!(shortest_path(&g, n(0, 0), n(2, 0))?, None);
    assert_eq!(shortest_path(&g, n(2, 0), n(2, 0))?, Some(vec![n(2, 0)]));
    assert!(matches!(
        shortest_path(&g, n(0, 0), n(5, 0)),
        Err(AgentError::BadInput { field: "to", .. })
    ));
    Ok(())
}

#[test]
fn a_clear_line_crosses_only_feasible_edges() -> Result<()> {
    let mut g = open_grid(4, 4)?;
    ensure!(g.clear_line([0.0, 0.0], n(3, 3)), "open ground, diagonal");
    ensure!(g.clear_line([0.2, 0.1], n(3, 0)), "along a row");
    // A wall between columns 1 and 2 in rows 0 and 1: the diagonal crosses it, the top row
    // does not.
    g.mark_edge(n(1, 0), n(2, 0), EdgeState::Blocked)?;
    g.mark_edge(n(1, 1), n(2, 1), EdgeState::Blocked)?;
    ensure!(!g.clear_line([0.0, 0.0], n(3, 0)), "through the wall");
    ensure!(
        !g.clear_line([0.0, 0.0], n(3, 1)),
        "through the wall, slanted"
    );
    ensure!(g.clear_line([0.0, 3.0], n(3, 2)), "above the wall");
    // An unknown edge is not known ground either.
    g.mark_edge(n(2, 3), n(3, 3), EdgeState::Unknown)?;
    ensure!(!g.clear_line([0.0, 3.0], n(3, 3)), "over an unknown edge");
    // Exactly through a cell corner: one way round it must be feasible on both edges.
    let mut c = open_grid(2, 2)?;
    ensure!(c.clear_line([0.0, 0.0], n(1, 1)));
    c.mark_edge(n(0, 0), n(1, 0), EdgeState::Blocked)?;
    ensure!(c.clear_line([0.0, 0.0], n(1, 1)), "round by (0, 1)");
    c.mark_edge(n(0, 1), n(1, 1), EdgeState::Blocked)?;
    ensure!(
        !c.clear_line([0.0, 0.0], n(1, 1)),
        "both ways round are blocked"
    );
    ensure!(c.clear_line([1.0, 0.0], n(1, 0)), "a point in its own cell");
    Ok(())
}

/// A corridor three nodes wide along x (rows 1 to 3 of a 12 x 5 grid, every edge between
/// them feasible) between walls: rows 0 and 4 never visited.
fn corridor() -> Result<GridGraph> {
    let mut g = grid(12, 5)?;
    for node in g
        .nodes()
        .filter(|m| (1..=3).contains(&m.iy))
        .collect::<Vec<_>>()
    {
        g.mark_visited(node)?;
    }
    for e in g.edges().collect::<Vec<_>>() {
        if g.is_visited(e.a) && g.is_visited(e.b) {
            g.mark_edge(e.a, e.b, EdgeState::Feasible)?;
        }
    }
    Ok(g)
}

#[test]
fn a_wall_cost_keeps_plans_in_the_middle_of_a_corridor() -> Result<()> {
    let mut g = corridor()?;
    // Beside a wall: an unvisited neighbour, the grid's border, or a blocked edge.
    assert!(beside_wall(&g, n(5, 1)) && beside_wall(&g, n(5, 3)) && beside_wall(&g, n(0, 2)));
    assert!(!beside_wall(&g, n(5, 2)));
    // Along the wall without the cost; with it, one step out to the middle row, along it,
    // and back in at the end (11 edges, 2 turns: 14 against 18 along the wall).
    let hug = straightest_path(&g, n(1, 1), n(10, 1), None, 1.0, 0.0, None)?.expect("path");
    assert!(hug.iter().all(|m| m.iy == 1), "{hug:?}");
    let mid = straightest_path(&g, n(1, 1), n(10, 1), None, 1.0, 1.0, None)?.expect("path");
    let mut want = vec![n(1, 1)];
    want.extend((1..=10).map(|ix| n(ix, 2)));
    want.push(n(10, 1));
    assert_eq!(mid, want);
    // A short hop is not worth the detour: two edges along the wall cost 4, out and back 7.
    let short = straightest_path(&g, n(1, 1), n(3, 1), None, 1.0, 1.0, None)?.expect("path");
    assert_eq!(short, vec![n(1, 1), n(2, 1), n(3, 1)]);
    g.mark_edge(n(5, 2), n(6, 2), EdgeState::Blocked)?;
    assert!(beside_wall(&g, n(5, 2)) && beside_wall(&g, n(6, 2)));
    Ok(())
}

/// Direction changes along a path.
fn turns(path: &[NodeId]) -> usize {
    let step = |a: NodeId, b: NodeId| (b.ix as i64 - a.ix as i64, b.iy as i64 - a.iy as i64);
    path.windows(3)
        .filter(|w| step(w[0], w[1]) != step(w[1], w[2]))
        .count()
}

#[test]
fn straightest_path_prefers_few_turns_and_the_current_heading() -> Result<()> {
    let g = open_grid(5, 5)?;
    // Corner to corner: 8 edges whatever the route; with turns charged, one turn.
    for cost in [0.5, 1.0] {
        let p = straightest_path(&g, n(0, 0), n(4, 4), None, cost, 0.0, None)?.expect("path");
        assert_eq!((p.len(), turns(&p)), (9, 1), "{p:?}");
    }
    // The first step follows the heading: moving +y, the L starts up the y axis.
    let up =
        straightest_path(&g, n(0, 0), n(4, 4), None, 1.0, 0.0, Some([0.01, 0.1]))?.expect("up");
    assert_eq!(up[1], n(0, 1), "{up:?}");
    let right =
        straightest_path(&g, n(0, 0), n(4, 4), None, 1.0, 0.0, Some([0.1, 0.0]))?.expect("x");
    assert_eq!(right[1], n(1, 0), "{right:?}");
    // One row off a straight run (a drift to the side): carry on along the row and step back
    // at the end, rather than stepping back first and turning twice.
    let drift =
        straightest_path(&g, n(1, 1), n(4, 0), None, 1.0, 0.0, Some([0.1, 0.0]))?.expect("p");
    assert_eq!(drift, vec![n(1, 1), n(2, 1), n(3, 1), n(4, 1), n(4, 0)]);
    // Around a blocked edge of the bottom row: of the 6-edge detours, the one with two turns
    // (up at the start, down at the end), not the 4-turn hop around the blocked edge.
    let mut walled = open_grid(5, 3)?;
    walled.mark_edge(n(2, 0), n(3, 0), EdgeState::Blocked)?;
    let p = straightest_path(&walled, n(0, 0), n(4, 0), None, 1.0, 0.0, None)?.expect("p");
    assert_eq!((p.len(), turns(&p)), (7, 2), "{p:?}");
    assert!(!uses_edge(&p, n(2, 0), n(3, 0)));
    // Edge and goal errors as for the shortest path; a one-node path at the goal.
    assert_eq!(
        straightest_path(&g, n(2, 2), n(2, 2), None, 1.0, 0.0, Some([1.0, 0.0]))?,
        Some(vec![n(2, 2)])
    );
    assert!(matches!(
        straightest_path(&g, n(0, 0), n(9, 0), None, 1.0, 0.0, None),
        Err(AgentError::BadInput { field: "to", .. })
    ));
    let mut cut = open_grid(2, 1)?;
    cut.mark_edge(n(0, 0), n(1, 0), EdgeState::Blocked)?;
    assert_eq!(
        straightest_path(&cut, n(0, 0), n(1, 0), None, 1.0, 0.0, None)?,
        None
    );
    // Unknown edges between visited nodes count only when priced.
    cut.mark_edge(n(0, 0), n(1, 0), EdgeState::Unknown)?;
    assert_eq!(
        straightest_path(&cut, n(0, 0), n(1, 0), None, 1.0, 0.0, None)?,
        None
    );
    assert_eq!(
        straightest_path(&cut, n(0, 0), n(1, 0), Some(1.5), 1.0, 0.0, None)?,
        Some(vec![n(0, 0), n(1, 0)])
    );
    Ok(())
}

#[test]
fn graph_json_round_trips_and_saves_atomically() -> Result<()> {
    let mut g = GridGraph::for_arena(&Arena::builtin("cross")?, &GraphConfig::default())?;
    let s = g.nearest_node([0.0, 0.0]);
    g.mark_visited(s)?;
    let mut changes = Vec::new();
    g.record_move(s, NodeId::new(s.ix + 1, s.iy), &mut changes)?;
    g.mark_edge(s, NodeId::new(s.ix - 1, s.iy), EdgeState::Blocked)?;
    g.mark_edge(s, NodeId::new(s.ix, s.iy + 1), EdgeState::Blocked)?;

    let json = g.to_json()?;
    let value: serde_json::Value = serde_json::from_str(&json)?;
    assert_eq!(value["format_version"], GRAPH_FORMAT_VERSION);
    assert_eq!(value["visited"].as_array().map(Vec::len), Some(2));
    assert_eq!(value["edges"].as_array().map(Vec::len), Some(3));
    let back = GridGraph::from_json(&json)?;
    assert_eq!(back, g);
    assert_eq!(back.counts(), g.counts());
    // serde directly (how other structs embed it) gives the same.
    assert_eq!(serde_json::from_value::<GridGraph>(value.clone())?, g);

    let dir = tempfile::tempdir()?;
    let path = dir.path().join("graph.json");
    g.save(&path)?;
    g.mark_visited(NodeId::new(0, 0))?;
    g.save(&path)?;
    assert_eq!(GridGraph::load(&path)?, g);
    let names: Vec<String> = std::fs::read_dir(dir.path())?
        .map(|e| e.map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect::<std::io::Result<_>>()?;
    assert_eq!(
        names,
        vec!["graph.json".to_string()],
        "temp files left behind"
    );

    // Tampered data is refused with the field named.
    let tamper = |f: &dyn Fn(&mut serde_json::Value)| -> String {
        let mut v = value.clone();
        f(&mut v);
        match GridGraph::from_json(&v.to_string()) {
            Err(e) => e.to_string(),
            Ok(_) => "accepted".into(),
        }
    };
    let e = tamper(&|v| v["format_version"] = 2.into());
    ensure!(e.contains("format_version"), "{e}");
    let e = tamper(&|v| v["visited"][0] = serde_json::json!({"ix": 17, "iy": 0}));
    ensure!(e.contains("visited[0]"), "{e}");
    let e = tamper(&|v| v["edges"][0]["b"] = serde_json::json!({"ix": 9, "iy": 9}));
    ensure!(e.contains("edges[0]"), "{e}");
    let e = tamper(&|v| v["edges"][1] = v["edges"][0].clone());
    ensure!(e.contains("edges[1]"), "{e}");
    let e = tamper(&|v| v["config"]["threshold"] = 2.0.into());
    ensure!(e.contains("threshold"), "{e}");
    let e = tamper(&|v| v["colour"] = "red".into());
    ensure!(e.contains("colour"), "{e}");
    let e = tamper(&|v| v["shape"] = serde_json::json!([4096, 4096]));
    ensure!(e.contains("shape"), "{e}");

    std::fs::write(&path, "{ not json")?;
    assert!(matches!(
        GridGraph::load(&path),
        Err(AgentError::Checkpoint { .. })
    ));
    assert!(matches!(
        GridGraph::load(dir.path().join("missing.json")),
        Err(AgentError::Io { .. })
    ));
    Ok(())
}
