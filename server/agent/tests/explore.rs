//! Exploration and path following (paper §2.4, Algorithm 1) on a point mass that respects
//! walls (exact, fast), and a smoke test of the loop on the real MuJoCo Ant.

mod common;

use std::collections::BTreeSet;

use anyhow::{Result, ensure};
use common::{Compass, PointMass, Sinusoids, constant_models};
use hrl_agent::{
    AgentError, EdgeState, Environment, ExploreConfig, ExploreStatus, Explorer, FollowConfig,
    FollowStatus, GraphChange, GraphConfig, GridBounds, GridGraph, NodeId, PathFollower, Sampler,
    explore, follow_to,
};
use hrl_sim::{AntEnv, Arena, EnvConfig, MazeMap, WallBox};

/// The D4RL U maze (antmaze-umaze's layout) at 2 m cells: a 7 x 7 grid of 1 m nodes over the
/// free cells, the U's inner wall cutting off four of them.
fn umaze() -> Result<MazeMap> {
    let rows: Vec<String> = ["11111", "1r001", "11101", "1g001", "11111"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    Ok(MazeMap::parse(&rows, 2.0, 1.0)?)
}

fn exhaustive<T>(mut cfg: T, nav: impl Fn(&mut T) -> &mut hrl_agent::NavigationConfig) -> T {
    // No sampling luck: every decision is the best of all 16 behaviour pairs.
    nav(&mut cfg).mpc.sampler = Sampler::Exhaustive;
    cfg
}

fn explore_cfg(budget: u64) -> ExploreConfig {
    exhaustive(
        ExploreConfig {
            budget,
            ..ExploreConfig::default()
        },
        |c| &mut c.navigation,
    )
}

/// Algorithm 1 as the paper has it: plans over feasible edges only.
fn follow_cfg(budget: u64) -> FollowConfig {
    exhaustive(
        FollowConfig {
            budget,
            unknown_edge_cost: None,
            ..FollowConfig::default()
        },
        |c| &mut c.navigation,
    )
}

/// A fresh graph over the floor `[min, max]`.
fn floor(min: [f64; 2], max: [f64; 2]) -> Result<GridGraph> {
    Ok(GridGraph::new(&GraphConfig {
        bounds: Some(GridBounds { min, max }),
        ..GraphConfig::default()
    })?)
}

/// Explores `graph` with the four-direction point mass in `env`.
fn explore_scripted(
    env: &mut Scripted,
    graph: GridGraph,
    cfg: &ExploreConfig,
) -> Result<hrl_agent::ExploreResult> {
    let dynamics = constant_models(0.1, 3)?;
    Ok(explore(
        env,
        &Compass { speed: 0.1 },
        &dynamics,
        graph,
        cfg,
    )?)
}

/// A graph over `[0, max]` whose nodes are all visited and edges all feasible.
fn open_graph(max: [f64; 2]) -> Result<GridGraph> {
    let mut g = floor([0.0, 0.0], max)?;
    for n in g.nodes().collect::<Vec<_>>() {
        g.mark_visited(n)?;
    }
    for e in g.edges().collect::<Vec<_>>() {
        g.mark_edge(e.a, e.b, EdgeState::Feasible)?;
    }
    Ok(g)
}

/// Whether the segment between two node positions passes through a wall's interior.
fn crosses_wall(walls: &[WallBox], a: [f64; 2], b: [f64; 2]) -> bool {
    (0..=20).any(|k| {
        let t = k as f64 / 20.0;
        let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
        walls.iter().any(|w| w.contains(p, -0.01))
    })
}

#[test]
fn exploration_maps_a_u_maze_and_the_follower_crosses_it() -> Result<()> {
    let map = umaze()?;
    let walls = map.walls();
    let start = map.reset_position();
    assert_eq!(start, [-2.0, 2.0]);
    let graph = GridGraph::for_arena(&Arena::Maze(map.clone()), &GraphConfig::default())?;
    assert_eq!((graph.shape(), graph.origin()), ([7, 7], [-3.0, -3.0]));

    // Ground truth: a node is reachable when it lies in (the closure of) a free cell — the
    // disc's radius 0.2 lets its centre within T = 0.5 of every such node, wall faces and
    // corners included — and unreachable otherwise (inside the U's inner wall).
    let reachable: BTreeSet<NodeId> = graph
        .nodes()
        .filter(|&n| {
            let p = graph.position(n);
            map.free_positions()
                .iter()
                .any(|c| (p[0] - c[0]).abs() <= 1.0 && (p[1] - c[1]).abs() <= 1.0)
        })
        .collect();
    assert_eq!(reachable.len(), 45);
    let walled: BTreeSet<(NodeId, NodeId)> = graph
        .edges()
        .filter(|e| reachable.contains(&e.a) != reachable.contains(&e.b))
        .map(|e| (e.a, e.b))
        .collect();
    assert_eq!(walled.len(), 9);

    let mut env = PointMass::among(walls.clone(), start);
    let policies = Compass { speed: 0.1 };
    let dynamics = constant_models(0.1, 3)?;
    let cfg = explore_cfg(20_000);

    // Step by step, as a server would stream it; replaying the streamed changes onto the
    // initial graph must rebuild the learnt one.
    let mut replay = graph.clone();
    let mut explorer = Explorer::new(&env, graph, &cfg)?;
    replay.mark_visited(explorer.progress().node)?;
    let mut last = env.pos;
    while !explorer.is_done() {
        let s = explorer.step(&mut env, &policies, &dynamics)?;
        for c in &s.changes {
            match *c {
                GraphChange::Visited(n) => {
                    ensure!(replay.mark_visited(n)?, "{n} reported visited twice");
                }
                GraphChange::Edge(e) => {
                    replay.mark_edge(e.a, e.b, e.state)?;
                }
            }
        }
        // Walking moves 0.1 m a step; an escape shakes the actions, up to the mass's limit.
        let moved = (env.pos[0] - last[0]).hypot(env.pos[1] - last[1]);
        ensure!(moved <= env.max_step + 1e-12, "moved {moved} in one step");
        ensure!(!env.collides(env.pos), "inside a wall at {:?}", env.pos);
        assert_eq!(s.record.position, env.pos.to_vec());
        last = env.pos;
    }
    let p = explorer.progress();
    let learnt = explorer.finish().graph;
    assert_eq!(replay, learnt);
    eprintln!("explore: {p:?}");
    assert_eq!(p.status, ExploreStatus::Explored);
    assert_eq!(p.falls, 0);

    // Every reachable node visited, nothing else.
    let visited: BTreeSet<NodeId> = learnt.visited_nodes().into_iter().collect();
    assert_eq!(visited, reachable);
    // Blocked wherever the wall is; no feasible edge through a wall.
    let blocked: BTreeSet<(NodeId, NodeId)> = learnt
        .known_edges()
        .iter()
        .filter(|e| e.state == EdgeState::Blocked)
        .map(|e| (e.a, e.b))
        .collect();
    ensure!(
        blocked.is_superset(&walled),
        "walled edges not blocked: {:?}",
        walled.difference(&blocked).collect::<Vec<_>>()
    );
    // The rest are false blocks from the M-step rule at a convex wall corner: approaching a
    // node diagonally across the corner, the wall-blind H = 2 MPC's tie-break sends the disc
    // into the wall first, and it stays stuck for M steps. They run along a wall face and are
    // few; they do not cut the map.
    let false_blocks: Vec<_> = blocked.difference(&walled).collect();
    eprintln!("false blocks at wall corners: {false_blocks:?}");
    ensure!(false_blocks.len() <= 2, "{false_blocks:?}");
    for &&(a, b) in &false_blocks {
        let (pa, pb) = (learnt.position(a), learnt.position(b));
        let mid = [(pa[0] + pb[0]) / 2.0, (pa[1] + pb[1]) / 2.0];
        ensure!(
            walls.iter().any(|w| w.contains(mid, 1e-9)),
            "{a} - {b} is not along a wall"
        );
    }
    for e in learnt.known_edges() {
        if e.state == EdgeState::Feasible {
            ensure!(
                !crosses_wall(&walls, learnt.position(e.a), learnt.position(e.b)),
                "feasible edge {} - {} crosses a wall",
                e.a,
                e.b
            );
        }
    }
    // One M-step failure per blocked edge, and the reachable nodes form one component.
    assert_eq!(p.failed_attempts as usize, blocked.len());
    assert_eq!(p.graph.visited, 45);
    assert_eq!(p.graph.blocked, blocked.len());
    assert_eq!(learnt.component(learnt.nearest_node(start)).len(), 45);
    ensure!(
        p.env_steps > 9 * 100 && p.env_steps < 4_000,
        "{} steps",
        p.env_steps
    );
    assert_eq!(p.frontier, 0);

    // The same run end to end gives the same graph (reproducible).
    let mut again = PointMass::among(walls.clone(), start);
    let r = explore(
        &mut again,
        &policies,
        &dynamics,
        GridGraph::for_arena(&Arena::Maze(map.clone()), &GraphConfig::default())?,
        &cfg,
    )?;
    assert_eq!(r.graph, learnt);
    assert_eq!(r.progress, p);

    // Algorithm 1: from the start around the U to the goal cell.
    env.reset_at_rest()?;
    let goal = map.goal_positions()[0];
    assert_eq!(goal, [-2.0, -2.0]);
    let (res, after) = follow_to(
        &mut env,
        &policies,
        &dynamics,
        learnt.clone(),
        goal,
        &follow_cfg(2_000),
    )?;
    eprintln!(
        "follow: {:?} in {} steps, plan {:?}",
        res.status, res.steps, res.plans
    );
    assert_eq!(res.status, FollowStatus::Reached);
    assert!(res.reached && res.final_distance < 0.5);
    assert_eq!(res.goal_node, learnt.nearest_node(goal));
    // The plan runs over feasible edges from the start node to the goal node, around the U
    // (at least 10 edges of 1 m), and was never revised.
    let plan = &res.plans[0];
    assert_eq!(res.plans.len(), 1, "{:?}", res.plans);
    assert_eq!(plan[0], learnt.nearest_node(start));
    assert_eq!(*plan.last().expect("plan"), res.goal_node);
    ensure!(plan.len() > 10, "{plan:?}");
    for w in plan.windows(2) {
        assert_eq!(learnt.edge_state(w[0], w[1]), Some(EdgeState::Feasible));
    }
    // Edges are learnt only by moving along them, and the point mass never strays off its
    // axis moves, so the feasible edges form nearly a spanning tree (44 for 45 nodes; the
    // escapes from the wall stalls step back and sideways and can learn an edge or two more)
    // and the shortest feasible path zigzags. The follower cuts the zigzags where it enters a
    // later node's cell early, so it needs fewer than 0.1 m per step along the plan, never
    // fewer than the 9.5 m around the U.
    let feasible = learnt.counts().feasible;
    ensure!((44..=47).contains(&feasible), "{feasible} feasible edges");
    let metres = (plan.len() - 1) as f64;
    ensure!(
        res.steps >= 95 && (res.steps as f64) <= metres * 10.0 + 40.0,
        "{} steps for a {metres} m plan",
        res.steps
    );
    assert_eq!(res.trajectory.len() as u64, res.steps + 1);
    assert_eq!(res.trajectory[0], start);
    assert_eq!(res.records.len() as u64, res.steps);
    assert!(res.blocked.is_empty() && res.deviations == 0);

    // Ours: also trying unknown edges between visited nodes cuts the zigzags.
    env.reset_at_rest()?;
    let (ours, _) = follow_to(
        &mut env,
        &policies,
        &dynamics,
        learnt.clone(),
        goal,
        &FollowConfig {
            unknown_edge_cost: Some(1.5),
            ..follow_cfg(2_000)
        },
    )?;
    eprintln!(
        "follow with unknown edges: {:?} in {} steps (feasible only: {}), plans {:?}",
        ours.status, ours.steps, res.steps, ours.plans
    );
    assert_eq!(ours.status, FollowStatus::Reached);
    // A plan with fewer nodes, the fewest being 11 (10 edges around the U, along the face of
    // its inner wall, where the disc does not fit unless exploration blocked those edges).
    // Its unknown edges may run into the wall: each such edge costs at most M = 100 steps and
    // a replan, never the run.
    let n = ours.plans[0].len();
    ensure!(n < plan.len() && n >= 11, "{:?}", ours.plans[0]);
    ensure!(
        ours.steps <= res.steps + 100 * ours.blocked.len() as u64,
        "{} steps with {} blocked, feasible-only {}",
        ours.steps,
        ours.blocked.len(),
        res.steps
    );
    assert_eq!(after, learnt, "a clean run learns nothing new");
    Ok(())
}

#[test]
fn the_follower_replans_when_an_edge_turns_out_blocked() -> Result<()> {
    // A 3 x 3 graph believed fully open, but a wall stands between (0, 0) and (1, 0).
    let g = open_graph([2.0, 2.0])?;
    let wall = WallBox {
        center: [0.5, 0.0],
        half_size: [0.05, 0.25],
        height: 1.0,
    };
    let mut env = PointMass::among(vec![wall], [0.0, 0.0]);
    let policies = Compass { speed: 0.1 };
    let dynamics = constant_models(0.1, 3)?;
    let (a, b) = (NodeId::new(0, 0), NodeId::new(1, 0));

    let mut f = PathFollower::new(&env, g, [2.0, 0.0], &follow_cfg(1_000))?;
    assert_eq!(f.remaining_path(), &[a, b, NodeId::new(2, 0)]);
    assert_eq!(f.subgoal(), Some(b));
    let mut streamed = Vec::new();
    // (step, x) when the edge was blocked and when the second plan started.
    let (mut blocked_at, mut replanned_at) = (None, None);
    while !f.is_done() {
        let s = f.step(&mut env, &policies, &dynamics)?;
        if blocked_at.is_none()
            && s.changes
                .iter()
                .any(|c| matches!(c, GraphChange::Edge(e) if e.state == EdgeState::Blocked))
        {
            blocked_at = Some((f.steps(), env.pos[0]));
        }
        if replanned_at.is_none() && f.result().plans.len() == 2 {
            replanned_at = Some((f.steps(), env.pos[0]));
        }
        streamed.extend(s.changes);
        ensure!(!env.collides(env.pos));
    }
    // Pinned against the wall for M steps, the disc is first stepped back, with its actions
    // shaken, until it is 0.3 m from where it stood (at most 0.2 m a step, within the first
    // 25-step escape move), and only then does the follower replan.
    let ((t0, x0), (t1, x1)) = (blocked_at.expect("blocked"), replanned_at.expect("replan"));
    ensure!(
        x0 >= 0.2 - 1e-9 && t0 == 100,
        "blocked at step {t0}, x {x0}"
    );
    ensure!(
        (t0 + 2..=t0 + 25).contains(&t1) && x1 < x0 - 0.1,
        "replanned at step {t1}, x {x1}"
    );
    let (r, graph) = f.finish();
    eprintln!(
        "replan: {:?} in {} steps, plans {:?}",
        r.status, r.steps, r.plans
    );
    assert_eq!(r.status, FollowStatus::Reached);
    // M = 100 steps pushing at the wall, then the blocked edge and a 4-edge detour. Coming
    // down to (1, 0) the disc stalls at the wall's corner (see the U-maze test) for up to
    // another M steps, but inside (1, 0)'s cell: the edge it just crossed stays feasible and
    // it goes on to the goal.
    assert_eq!(r.blocked.len(), 1, "{:?}", r.blocked);
    assert_eq!((r.blocked[0].a, r.blocked[0].b), (a, b));
    assert_eq!(graph.edge_state(a, b), Some(EdgeState::Blocked));
    assert_eq!(r.plans.len(), 2);
    assert_eq!(r.plans[1].len(), 5);
    assert!(!r.plans[1].windows(2).any(|w| w == [a, b]));
    ensure!(r.steps > 100 && r.steps < 2 * 100 + 60, "{} steps", r.steps);
    assert_eq!(
        graph.edge_state(NodeId::new(1, 1), b),
        Some(EdgeState::Feasible)
    );
    assert!(streamed.iter().any(|c| matches!(
        c,
        GraphChange::Edge(e) if e.state == EdgeState::Blocked && (e.a, e.b) == (a, b)
    )));
    // Stepping after the end is an error, not a panic.
    let mut f = PathFollower::new(&env, graph.clone(), [2.0, 0.0], &follow_cfg(10))?;
    assert_eq!((f.status(), f.steps()), (FollowStatus::Reached, 0));
    assert!(matches!(
        f.step(&mut env, &policies, &dynamics),
        Err(AgentError::InvalidState(_))
    ));
    Ok(())
}

#[test]
fn intermediate_subgoals_count_as_passed_in_their_cell() -> Result<()> {
    // One row of nodes (0, 0) .. (3, 0), all open; up to x = 2 walls pin the disc's centre
    // to 0.4 < y < 0.5, inside the row's cells but never within T = 0.5 of a node closer than
    // 0.3 along x.
    let g = open_graph([3.0, 0.0])?;
    let wall = |y: f64| WallBox {
        center: [0.5, y],
        half_size: [1.5, 0.1],
        height: 1.0,
    };
    let mut env = PointMass::among(vec![wall(0.1), wall(0.8)], [0.0, 0.45]);
    let policies = Compass { speed: 0.1 };
    let dynamics = constant_models(0.1, 3)?;
    let t = g.config().threshold;

    let mut f = PathFollower::new(&env, g, [3.0, 0.0], &follow_cfg(1_000))?;
    assert_eq!(f.subgoal(), Some(NodeId::new(1, 0)));
    let mut switched_at = Vec::new();
    while !f.is_done() {
        let before = f.subgoal();
        f.step(&mut env, &policies, &dynamics)?;
        ensure!(
            env.pos[0] > 2.0 || (env.pos[1] > 0.4 && env.pos[1] < 0.5),
            "pinned: {:?}",
            env.pos
        );
        if f.subgoal() != before {
            switched_at.push((before, env.pos));
        }
    }
    let r = f.result();
    assert_eq!(r.status, FollowStatus::Reached, "{:?}", r.final_position);
    // Each intermediate subgoal is handed over on entering its cell (x past its centre - 0.5),
    // farther than T from it; the last node needs T.
    assert_eq!(switched_at.len(), 3, "{switched_at:?}");
    for (k, (subgoal, pos)) in switched_at.iter().take(2).enumerate() {
        let node = (k + 1) as f64;
        assert_eq!(*subgoal, Some(NodeId::new(k + 1, 0)));
        ensure!(
            pos[0] >= node - 0.5 && pos[0] < node - 0.3,
            "subgoal {subgoal:?} handed over at {pos:?}"
        );
        ensure!((pos[0] - node).hypot(pos[1]) > t);
    }
    ensure!(r.final_distance < t);
    // Straight along the row: 3 m at 0.1 m per step, no sideways steps.
    assert_eq!(r.deviations, 0);
    ensure!(r.steps <= 32, "{} steps", r.steps);
    Ok(())
}

#[test]
fn edge_cases_end_cleanly() -> Result<()> {
    let policies = Compass { speed: 0.1 };
    let dynamics = constant_models(0.1, 3)?;
    let open = GraphConfig {
        bounds: Some(GridBounds {
            min: [0.0, 0.0],
            max: [3.0, 0.0],
        }),
        ..GraphConfig::default()
    };
    let mut env = PointMass::new(0.0);
    // A goal off the graph names the field.
    let g = GridGraph::new(&open)?;
    assert!(matches!(
        PathFollower::new(&env, g.clone(), [9.0, 0.0], &follow_cfg(10)),
        Err(AgentError::BadInput { field: "goal", .. })
    ));
    // A goal outside the explored component: unreachable, no step taken.
    let f = PathFollower::new(&env, g.clone(), [3.0, 0.0], &follow_cfg(10))?;
    assert_eq!((f.status(), f.steps()), (FollowStatus::Unreachable, 0));
    // A one-row corridor of 4 nodes in free space: explored in a few dozen steps.
    let r = explore(
        &mut env,
        &policies,
        &dynamics,
        g.clone(),
        &explore_cfg(1_000),
    )?;
    assert_eq!(r.progress.status, ExploreStatus::Explored);
    assert_eq!(
        (r.progress.graph.visited, r.progress.graph.feasible),
        (4, 3)
    );
    ensure!(r.progress.env_steps < 40, "{:?}", r.progress);
    // The budget ends an exploration.
    env.reset_at_rest()?;
    let r = explore(&mut env, &policies, &dynamics, g.clone(), &explore_cfg(7))?;
    assert_eq!(r.progress.status, ExploreStatus::BudgetExhausted);
    assert_eq!(r.progress.env_steps, 7);
    // Nothing to explore: done before any step; stepping then is an error.
    let single = floor([0.0, 0.0], [0.0, 0.0])?;
    env.reset_at_rest()?;
    let mut e = Explorer::new(&env, single, &explore_cfg(10))?;
    assert_eq!((e.status(), e.steps()), (ExploreStatus::Explored, 0));
    assert!(matches!(
        e.step(&mut env, &policies, &dynamics),
        Err(AgentError::InvalidState(_))
    ));
    // Configs name the field.
    assert!(matches!(
        Explorer::new(&env, g.clone(), &explore_cfg(0)),
        Err(AgentError::InvalidConfig {
            field: "budget",
            ..
        })
    ));
    let mut three_d = explore_cfg(10);
    three_d.navigation.mpc.cost_dims = vec![0, 1, 2];
    assert!(matches!(
        Explorer::new(&env, g, &three_d),
        Err(AgentError::InvalidConfig {
            field: "navigation.mpc.cost_dims",
            ..
        })
    ));
    Ok(())
}

/// A point mass whose action `script` replaces at the steps it returns one for (counted from 1).
struct Scripted {
    inner: PointMass,
    steps: u64,
    script: fn(u64, u64) -> Option<[f64; 2]>,
    /// The script's parameter.
    until: u64,
    /// Times [`Environment::stand_up`] was called; `None`: the double has no stand-up.
    stood_up: Option<u32>,
}

impl Scripted {
    /// Does not move for its first `steps` steps (a wedged leg, say).
    fn stuck(steps: u64) -> Self {
        Self {
            inner: PointMass::new(0.0),
            steps: 0,
            script: |t, until| (t <= until).then_some([0.0, 0.0]),
            until: steps,
            stood_up: None,
        }
    }

    /// Stuck until it is stood up ([`Environment::stand_up`]), then free.
    fn wedged() -> Self {
        Self {
            stood_up: Some(0),
            ..Self::stuck(u64::MAX)
        }
    }

    /// Pushed sideways, +y for three steps and back for three, from its third step.
    fn swayed() -> Self {
        Self {
            inner: PointMass::new(0.0),
            steps: 0,
            script: |t, _| match t {
                3..=5 => Some([0.0, 0.2]),
                6..=8 => Some([0.0, -0.2]),
                _ => None,
            },
            until: 0,
            stood_up: None,
        }
    }

    /// Pushed +y for three steps and back for three, every 15 steps, for good.
    fn swaying() -> Self {
        Self {
            inner: PointMass::new(0.0),
            steps: 0,
            script: |t, _| match t % 15 {
                3..=5 => Some([0.0, 0.2]),
                6..=8 => Some([0.0, -0.2]),
                _ => None,
            },
            until: 0,
            stood_up: None,
        }
    }
}

impl Environment for Scripted {
    fn observation(&self) -> hrl_sim::Observation {
        self.inner.observation()
    }

    fn step(&mut self, action: &[f64]) -> hrl_agent::Result<hrl_sim::StepOutcome> {
        self.steps += 1;
        match (self.script)(self.steps, self.until) {
            Some(a) => self.inner.step(&a),
            None => self.inner.step(action),
        }
    }

    fn reset_at_rest(&mut self) -> hrl_agent::Result<hrl_sim::Observation> {
        self.inner.reset_at_rest()
    }

    fn stand_up(&mut self) -> Option<hrl_sim::Observation> {
        *self.stood_up.as_mut()? += 1;
        self.until = 0;
        Some(self.inner.observation())
    }
}

#[test]
fn an_edge_crossed_before_is_given_back_once_when_nothing_else_leads_on() -> Result<()> {
    // A one-row corridor of five nodes, every edge crossed before: the only way on is the
    // next edge. A point mass stuck past M steps blocks it; a wall would stay blocked, so the
    // follower gives the edge back once and goes on when the mass comes free.
    let run = |stuck: u64| -> Result<hrl_agent::FollowResult> {
        let g = open_graph([4.0, 0.0])?;
        let mut env = Scripted::stuck(stuck);
        let dynamics = constant_models(0.1, 3)?;
        let (r, g) = follow_to(
            &mut env,
            &Compass { speed: 0.1 },
            &dynamics,
            g,
            [4.0, 0.0],
            &follow_cfg(2_000),
        )?;
        let (a, b) = (NodeId::new(0, 0), NodeId::new(1, 0));
        ensure!(
            r.blocked.iter().all(|e| (e.a, e.b) == (a, b)),
            "{:?}",
            r.blocked
        );
        if r.reached {
            ensure!(g.edge_state(a, b) == Some(EdgeState::Feasible));
        }
        Ok(r)
    };
    let freed = run(150)?;
    ensure!(
        freed.reached,
        "{:?} {:?} {:?} {} {:?}",
        freed.status,
        freed.plans,
        freed.blocked,
        freed.steps,
        freed.final_position
    );
    ensure!(
        freed.blocked.len() == 1 && freed.plans.len() == 2,
        "{freed:?}"
    );
    // Stuck for good: blocked, given back, blocked again, and then the run ends, long before
    // its budget, instead of retrying the edge until the budget is spent.
    let wedged = run(u64::MAX)?;
    ensure!(
        wedged.status == FollowStatus::Unreachable,
        "{:?}",
        wedged.status
    );
    ensure!(wedged.blocked.len() == 2, "{:?}", wedged.blocked);
    ensure!(wedged.steps < 600, "{} steps", wedged.steps);
    Ok(())
}

/// A one-row corridor of five nodes whose first three are visited and the two edges between
/// them crossed (feasible); the last two edges are unknown.
fn corridor_crossed_to_the_third() -> Result<GridGraph> {
    let mut graph = floor([0.0, 0.0], [4.0, 0.0])?;
    for i in 0..3 {
        graph.mark_visited(NodeId::new(i, 0))?;
    }
    for i in 0..2 {
        graph.mark_edge(
            NodeId::new(i, 0),
            NodeId::new(i + 1, 0),
            EdgeState::Feasible,
        )?;
    }
    Ok(graph)
}

#[test]
fn a_leg_that_fails_on_a_crossed_edge_leaves_it_feasible() -> Result<()> {
    // A one-row corridor of five nodes: the agent, on the first, has crossed the edges to the
    // third; the last two edges are unknown. Stuck past M steps, its first leg fails on the
    // first edge. Blocked, that edge would cut the agent off from all it came from; kept, the
    // next leg goes on and explores the corridor.
    let run = |keep_crossed_edges: bool| -> Result<(hrl_agent::ExploreProgress, GridGraph)> {
        let graph = corridor_crossed_to_the_third()?;
        let mut env = Scripted::stuck(150);
        let cfg = ExploreConfig {
            keep_crossed_edges,
            ..explore_cfg(5_000)
        };
        let r = explore_scripted(&mut env, graph, &cfg)?;
        Ok((r.progress, r.graph))
    };
    let (first, second) = (NodeId::new(0, 0), NodeId::new(1, 0));
    let (kept, g) = run(true)?;
    ensure!(kept.failed_attempts == 1, "{kept:?}");
    ensure!(g.edge_state(first, second) == Some(EdgeState::Feasible));
    ensure!(
        kept.status == ExploreStatus::Explored && kept.graph.visited == 5,
        "{kept:?}"
    );
    let (blocked, g) = run(false)?;
    ensure!(blocked.failed_attempts == 1, "{blocked:?}");
    ensure!(g.edge_state(first, second) == Some(EdgeState::Blocked));
    ensure!(
        blocked.status == ExploreStatus::Explored && blocked.graph.visited == 3,
        "{blocked:?}"
    );
    Ok(())
}

#[test]
fn an_agent_no_escape_moves_is_stood_up_and_counted_as_a_fall() -> Result<()> {
    // A one-row corridor of five nodes, the first two edges crossed before, and a point mass
    // that no action moves until it is stood up: its first leg is pinned on a crossed edge
    // (which stays feasible), every escape move leaves it where it was, and then it is stood
    // up (once, a fall) and explores the corridor.
    let graph = corridor_crossed_to_the_third()?;
    let mut env = Scripted::wedged();
    let r = explore_scripted(&mut env, graph, &explore_cfg(5_000))?;
    let p = r.progress;
    ensure!(env.stood_up == Some(1), "stood up {:?} times", env.stood_up);
    ensure!(p.falls == 1, "{p:?}");
    ensure!(
        p.status == ExploreStatus::Explored && p.graph.visited == 5,
        "{p:?}"
    );
    Ok(())
}

#[test]
fn a_sway_into_the_next_cell_does_not_end_an_exploration_leg() -> Result<()> {
    // A 5 x 2-node floor. The first leg, from (0, 0) to (1, 0), is swayed 0.6 m sideways into
    // the cell of (0, 1) for a step or two. With the slack the leg goes on; without it the leg
    // ends there and counts against its target.
    let run = |deviation_slack: bool| -> Result<hrl_agent::ExploreProgress> {
        let graph = floor([0.0, 0.0], [4.0, 1.0])?;
        let mut env = Scripted::swayed();
        let cfg = ExploreConfig {
            deviation_slack,
            ..explore_cfg(5_000)
        };
        Ok(explore_scripted(&mut env, graph, &cfg)?.progress)
    };
    let slack = run(true)?;
    ensure!(slack.deviations == 0, "with the slack: {slack:?}");
    let strict = run(false)?;
    ensure!(strict.deviations >= 1, "without: {strict:?}");
    for p in [slack, strict] {
        ensure!(
            p.status == ExploreStatus::Explored && p.graph.visited == 10,
            "{p:?}"
        );
    }
    Ok(())
}

#[test]
fn given_up_targets_get_another_try_once_the_rest_is_explored() -> Result<()> {
    // An open 6 x 6-node floor, the start inside it (at a corner, two blocked edges would cut
    // it off for good): the legs of the first 600 steps all fail (the point mass is
    // stuck) and, at one attempt per target, give their targets up.
    let run = |retry_rounds: u32| -> Result<(hrl_agent::ExploreProgress, GridGraph)> {
        let graph = floor([-2.0, -2.0], [3.0, 3.0])?;
        let mut env = Scripted::stuck(600);
        let cfg = ExploreConfig {
            max_target_attempts: 1,
            retry_rounds,
            ..explore_cfg(30_000)
        };
        let r = explore_scripted(&mut env, graph, &cfg)?;
        Ok((r.progress, r.graph))
    };
    let (without, g) = run(0)?;
    ensure!(without.status == ExploreStatus::Explored, "{without:?}");
    ensure!(without.targets_given_up >= 1, "{without:?}");
    ensure!(without.retry_rounds == 0);
    let nodes = g.counts().nodes;
    ensure!(
        without.graph.visited < nodes,
        "given up, yet all {nodes} visited: {without:?}"
    );
    let (with, _) = run(2)?;
    ensure!(with.status == ExploreStatus::Explored, "{with:?}");
    ensure!(with.retry_rounds >= 1, "{with:?}");
    ensure!(
        with.graph.visited > without.graph.visited,
        "retries found nothing more: {} vs {}",
        with.graph.visited,
        without.graph.visited
    );
    Ok(())
}

#[test]
fn retry_legs_go_on_through_sways() -> Result<()> {
    // A 6 x 3-node floor and a point mass that sways into the next row every 15 steps: at
    // one attempt per target, the legs the sways end give their targets up. A retry round
    // whose legs are patient reaches them; one whose legs are not loses them to sways again.
    let run = |patient_retries: bool| -> Result<hrl_agent::ExploreProgress> {
        let graph = floor([0.0, -1.0], [5.0, 1.0])?;
        let mut env = Scripted::swaying();
        let cfg = ExploreConfig {
            max_target_attempts: 1,
            retry_rounds: 1,
            patient_retries,
            ..explore_cfg(30_000)
        };
        Ok(explore_scripted(&mut env, graph, &cfg)?.progress)
    };
    let patient = run(true)?;
    let strict = run(false)?;
    for p in [&patient, &strict] {
        ensure!(
            p.status == ExploreStatus::Explored && p.retry_rounds == 1 && p.deviations >= 1,
            "{p:?}"
        );
    }
    ensure!(patient.graph.visited == 18, "patient: {patient:?}");
    ensure!(
        strict.graph.visited < patient.graph.visited,
        "strict retries lost nothing: {strict:?}"
    );
    Ok(())
}

#[test]
fn exploration_state_can_live_on_a_worker_thread() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<Explorer>();
    send_sync::<PathFollower>();
    send_sync::<GridGraph>();
}

#[test]
fn exploration_loop_runs_on_the_real_ant() -> Result<()> {
    // No trained library yet: open-loop sinusoids and nominal constant models. This checks the
    // loop, the counters and that the ant is only ever stepped, not whether it explores well.
    let arena = Arena::builtin("cross")?;
    let mut env = AntEnv::new(EnvConfig {
        arena: arena.clone(),
        ..EnvConfig::default()
    })?;
    env.reset_at_rest()?;
    let policies = Sinusoids::new();
    let dynamics = constant_models(0.05, 3)?;
    let graph = GridGraph::for_arena(&arena, &GraphConfig::default())?;
    let falls_before = env.total_falls();
    let mut e = Explorer::new(
        &env,
        graph,
        &ExploreConfig {
            budget: 250,
            ..ExploreConfig::default()
        },
    )?;
    let mut last = env.observation().high;
    let mut falls = 0;
    while !e.is_done() {
        let s = e.step(&mut env, &policies, &dynamics)?;
        let pos = env.observation().high;
        assert_eq!(s.record.position, pos);
        let d = (pos[0] - last[0]).hypot(pos[1] - last[1]);
        ensure!(d < 0.5, "step {}: moved {d} m", s.record.step);
        ensure!(pos.iter().all(|v| v.is_finite()));
        falls += u64::from(s.record.fell);
        last = pos;
    }
    let p = e.progress();
    eprintln!("ant explore: {p:?}");
    assert_eq!(p.status, ExploreStatus::BudgetExhausted);
    assert_eq!(p.env_steps, 250);
    assert_eq!(p.falls, falls);
    assert_eq!(p.falls, env.total_falls() - falls_before);
    ensure!(p.graph.visited >= 1 && p.targets_chosen >= 1, "{p:?}");
    let graph = e.finish().graph;
    // The graph it learnt round-trips, and a follower on it ends cleanly.
    assert_eq!(GridGraph::from_json(&graph.to_json()?)?, graph);
    let (r, _) = follow_to(
        &mut env,
        &policies,
        &dynamics,
        graph,
        hrl_sim::CROSS_GOALS[2],
        &FollowConfig {
            budget: 50,
            ..FollowConfig::default()
        },
    )?;
    ensure!(
        matches!(
            r.status,
            FollowStatus::Unreachable | FollowStatus::BudgetExhausted
        ),
        "{:?}",
        r.status
    );
    Ok(())
}
