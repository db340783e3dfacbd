//! The paper's tasks through `run_task_with` on the wall-respecting point mass (exact, fast):
//! exploration finds the goals and Algorithm 1 reaches them; config overrides, cancellation,
//! the results table; and one short run of the loop on the real MuJoCo Ant.

mod common;

use std::collections::BTreeSet;

use anyhow::{Result, ensure};
use common::{Compass, PointMass, Sinusoids, constant_models};
use hrl_agent::{
    AgentError, BehaviourPolicies, DynamicsSet, Environment, ResultsTable, TaskName, TaskProgress,
    TaskResult, TaskSpec, render_svg, results_csv, run_task_with,
};
use hrl_sim::{AntEnv, Arena, CROSS_GOALS, EnvConfig, Gear, Observation, StepOutcome};
use serde_json::json;

/// Counts the steps and resets of an environment: a task must never reset (teleport) it.
struct Counting<E> {
    inner: E,
    steps: u64,
    resets: u64,
}

impl<E: Environment> Environment for Counting<E> {
    fn observation(&self) -> Observation {
        self.inner.observation()
    }

    fn step(&mut self, action: &[f64]) -> hrl_agent::Result<StepOutcome> {
        self.steps += 1;
        self.inner.step(action)
    }

    fn reset_at_rest(&mut self) -> hrl_agent::Result<Observation> {
        self.resets += 1;
        self.inner.reset_at_rest()
    }
}

fn point_mass_for(spec: &TaskSpec) -> Result<Counting<PointMass>> {
    let arena = spec.arena()?;
    Ok(Counting {
        inner: PointMass::among(arena.walls(), arena.start()),
        steps: 0,
        resets: 0,
    })
}

fn compass() -> Result<(Compass, DynamicsSet)> {
    Ok((Compass { speed: 0.1 }, constant_models(0.1, 3)?))
}

/// Runs `spec` on the point mass, collecting every progress report.
fn run_point_mass(spec: &TaskSpec) -> Result<(TaskResult, Vec<TaskProgress>, Counting<PointMass>)> {
    let mut env = point_mass_for(spec)?;
    let (policies, dynamics) = compass()?;
    let mut reports = Vec::new();
    let result = run_task_with(
        spec,
        &mut env,
        &policies,
        &dynamics,
        &mut |p: &TaskProgress| {
            reports.push(p.clone());
            true
        },
    )?;
    Ok((result, reports, env))
}

fn metric(r: &TaskResult, name: &str) -> Result<f64> {
    r.metrics
        .get(name)
        .copied()
        .ok_or_else(|| anyhow::anyhow!("no metric {name} in {:?}", r.metrics))
}

/// Reports arrive in step order, the fraction never goes back, and the last says done.
fn check_reports(reports: &[TaskProgress], result: &TaskResult) -> Result<()> {
    ensure!(reports.len() >= 3, "only {} reports", reports.len());
    for w in reports.windows(2) {
        ensure!(w[1].env_steps >= w[0].env_steps, "steps went back");
        ensure!(w[1].fraction >= w[0].fraction, "fraction went back");
    }
    let last = reports.last().expect("reports");
    ensure!(last.fraction == 1.0 && last.phase == "done");
    ensure!(last.env_steps == result.env_steps);
    Ok(())
}

fn umaze_spec(seed: u64) -> TaskSpec {
    TaskSpec::new(TaskName::Maze, seed)
        .with_override("map", json!(["11111", "1r001", "11101", "1g001", "11111"]))
        .with_override("scale", 2.0)
        .with_override("wall_height", 1.0)
        .with_override("sampler", "exhaustive")
        .with_override("explore_budget", 20_000)
        .with_override("episodes", 3)
        .with_override("goal_budget", 3_000)
        .with_override("progress_every", 100)
}

#[test]
fn maze_task_explores_a_u_maze_and_reaches_its_goal() -> Result<()> {
    let spec = umaze_spec(7);
    spec.validate()?;
    let (r, reports, env) = run_point_mass(&spec)?;
    check_reports(&reports, &r)?;
    let phases: BTreeSet<&str> = reports.iter().map(|p| p.phase.as_str()).collect();
    ensure!(
        phases.contains("explore") && phases.contains("goal"),
        "{phases:?}"
    );

    // Exploration mapped the whole U: the 45 nodes in (the closure of) its free cells (see
    // tests/explore.rs), and nothing inside the inner wall.
    ensure!(metric(&r, "explored")? == 1.0);
    ensure!(metric(&r, "nodes_visited")? == 45.0, "{:?}", r.metrics);
    let explore = metric(&r, "explore_steps")?;
    ensure!(explore > 100.0 && explore < 20_000.0);
    // Every goal episode (the one `g` cell, at (-2, -2)) reached it, from the start.
    ensure!(metric(&r, "success_rate")? == 1.0, "{:?}", r.metrics);
    let goal = metric(&r, "goal_steps")?;
    // The U's shortest grid path from start (-2, 2) to goal (-2, -2) is 10 m of 1 m edges
    // (round the inner wall's end at x = 1); at 0.1 m per step that is about 100 steps (less
    // a little where T = 0.5 lets corners be cut), and a sane follower needs well under 3x.
    ensure!((80.0..300.0).contains(&goal), "goal steps {goal}");
    ensure!(metric(&r, "return_steps")? > 0.0);
    ensure!(metric(&r, "free_area_m2")? == 7.0 * 4.0);

    // Never teleported; every step counted; the result ends where the ant is.
    ensure!(env.resets == 0);
    ensure!(env.steps == r.env_steps && r.falls == 0);
    let last = *r.trajectory.last().expect("trajectory");
    ensure!(last == env.inner.pos, "{last:?} vs {:?}", env.inner.pos);
    let end = r.curve.last().expect("curve");
    ensure!(end.value == 1.0 && end.env_steps == r.env_steps);
    let graph = r.graph.as_ref().expect("graph");
    ensure!(graph.counts().visited == 45);

    // Same seed, same run.
    let (again, _, _) = run_point_mass(&spec)?;
    ensure!(again.metrics == r.metrics && again.curve == r.curve);

    // The picture of the run: one rect per wall, valid-looking SVG.
    let arena = spec.arena()?;
    let svg = render_svg(&hrl_agent::Picture {
        walls: arena.walls(),
        graph: r.graph.as_ref(),
        trajectory: &r.trajectory,
        goals: &[[-2.0, -2.0]],
        title: "umaze".into(),
    });
    ensure!(svg.matches("class=\"wall\"").count() == arena.walls().len());
    ensure!(svg.matches("class=\"node visited\"").count() == 45);
    Ok(())
}

#[test]
fn cross_random_explores_the_cross_and_reaches_drawn_goals() -> Result<()> {
    let spec = TaskSpec::new(TaskName::CrossRandom, 3)
        .with_override("sampler", "exhaustive")
        .with_override("explore_budget", 30_000)
        .with_override("episodes", 4)
        .with_override("goal_budget", 4_000);
    let (r, reports, env) = run_point_mass(&spec)?;
    check_reports(&reports, &r)?;
    ensure!(env.resets == 0 && env.steps == r.env_steps);
    ensure!(metric(&r, "explored")? == 1.0, "{:?}", r.metrics);
    ensure!(metric(&r, "success_rate")? == 1.0, "{:?}", r.metrics);
    // Start to a goal is 12 m along the arms (Manhattan): at least about 110 steps at 0.1 m
    // per step. The point mass moves along the axes only, so the learnt graph is a spanning
    // tree of the arena's nodes (feasible edges = visited nodes - 1) and plans follow its
    // branches: several times the straight path, still far below the episode budget.
    let goal = metric(&r, "goal_steps")?;
    ensure!((100.0..1500.0).contains(&goal), "goal steps {goal}");
    // The ant ends at one of the cross's goals.
    let p = env.inner.pos;
    ensure!(
        CROSS_GOALS
            .iter()
            .any(|g| (g[0] - p[0]).hypot(g[1] - p[1]) < 0.5),
        "ended at {p:?}"
    );
    // Nothing outside the cross was visited: every visited node is within a free arm.
    let graph = r.graph.as_ref().expect("graph");
    let walls = Arena::builtin("cross")?.walls();
    for n in graph.visited_nodes() {
        let q = graph.position(n);
        ensure!(
            !walls.iter().any(|w| w.contains(q, -0.3)),
            "visited {q:?} in a wall"
        );
        ensure!(
            (-2.0..=13.5).contains(&q[0]) && q[1].abs() <= 7.5,
            "outside: {q:?}"
        );
    }

    // The table shows the paper's cross numbers beside ours.
    let table = ResultsTable::from_results(std::slice::from_ref(&r));
    let text = table.to_text();
    ensure!(text.contains("20704.8 (6043.8)") && text.contains("208.8 (16.9)"));
    let ours = format!("{:.1} (0.00)", metric(&r, "explore_steps")?);
    ensure!(text.contains(&ours), "{ours} not in\n{text}");
    let csv = results_csv(std::slice::from_ref(&r));
    ensure!(
        csv.lines()
            .nth(1)
            .expect("row")
            .starts_with("cross_random,3,")
    );
    Ok(())
}

#[test]
fn cross_fixed_finds_the_goal_by_its_sparse_reward() -> Result<()> {
    let spec = TaskSpec::new(TaskName::CrossFixed, 1)
        .with_override("sampler", "exhaustive")
        .with_override("explore_budget", 30_000);
    let (r, reports, env) = run_point_mass(&spec)?;
    check_reports(&reports, &r)?;
    ensure!(metric(&r, "found")? == 1.0 && metric(&r, "success")? == 1.0);
    let found = metric(&r, "explore_steps")?;
    let success = metric(&r, "success_steps")?;
    ensure!(success >= found && success == r.env_steps as f64);
    // Within 1.0 of (12, 0) when the reward fired, then within T = 0.5 of the node nearest to
    // that point (at most 0.71 from it).
    let p = env.inner.pos;
    ensure!(
        (p[0] - 12.0).hypot(p[1]) < 1.0 + 0.71 + 0.5,
        "ended at {p:?}"
    );
    // The sample-efficiency curve: 0 until success, then 1.
    ensure!(r.curve.first().expect("curve").value == 0.0);
    let end = r.curve.last().expect("curve");
    ensure!(end.value == 1.0 && end.env_steps as f64 == success);
    Ok(())
}

#[test]
fn waypoints_are_found_in_order_and_revisited_from_memory() -> Result<()> {
    // A smaller region than the paper's [-8, 8]² keeps the test fast; the waypoints fit.
    let spec = TaskSpec::new(TaskName::Waypoints, 2)
        .with_override("sampler", "exhaustive")
        .with_override("region", json!({"min": [-6.0, -6.0], "max": [6.0, 6.0]}))
        .with_override("laps", 2)
        .with_override("explore_budget", 20_000)
        .with_override("budget", 40_000);
    let (r, reports, env) = run_point_mass(&spec)?;
    check_reports(&reports, &r)?;
    ensure!(env.resets == 0);
    ensure!(metric(&r, "waypoints_reached")? == 10.0, "{:?}", r.metrics);
    ensure!(metric(&r, "waypoints_reached_first_lap")? == 5.0);
    // The second lap plans to remembered places: quicker than the first (which explored and
    // searched), and no quicker than the 30 m the series spans at 0.1 m per step (less the
    // 1.0 radii).
    let first = metric(&r, "first_lap_steps")?;
    let lap = metric(&r, "lap_steps")?;
    ensure!(lap < first, "lap {lap} vs first {first}: {:?}", r.curve);
    eprintln!("first lap {first} steps, later laps {lap}");
    ensure!(lap > 200.0, "lap {lap}");
    // The curve counts the waypoints one by one.
    let values: Vec<f64> = r.curve.iter().map(|p| p.value).collect();
    ensure!(
        values == (0..=10).map(f64::from).collect::<Vec<_>>(),
        "{values:?}"
    );
    Ok(())
}

#[test]
fn free_space_runs_its_episodes_from_rest() -> Result<()> {
    let spec = TaskSpec::new(TaskName::FreeSpace, 5)
        .with_override("episodes", 3)
        .with_override("episode_steps", 150)
        .with_override("goal_range", 5.0)
        .with_override("sampler", "exhaustive");
    let (r, reports, env) = run_point_mass(&spec)?;
    check_reports(&reports, &r)?;
    // Free space is the one task whose episodes start from rest at the origin (DADS's).
    ensure!(env.resets == 3 && r.env_steps == 450);
    let d = metric(&r, "normalised_distance")?;
    // Goals within 5 m, 0.1 m per step: each is reached within 71 of 150 steps, so the mean
    // distance is well below the start's (1.0) yet above 0.
    ensure!(d > 0.05 && d < 0.5, "normalised distance {d}");
    ensure!(metric(&r, "success_rate")? == 1.0);
    ensure!(r.graph.is_none());
    Ok(())
}

#[test]
fn overrides_are_checked_key_by_key() -> Result<()> {
    let unknown = TaskSpec::new(TaskName::CrossRandom, 0).with_override("explore_budgett", 5);
    match unknown.validate() {
        Err(AgentError::InvalidConfig { field, reason }) => {
            ensure!(field == "overrides");
            ensure!(reason.contains("`explore_budgett`"), "{reason}");
            ensure!(
                reason.contains("explore_budget"),
                "known keys listed: {reason}"
            );
        }
        other => anyhow::bail!("expected InvalidConfig, got {other:?}"),
    }
    let wrong_type = TaskSpec::new(TaskName::Complex, 0).with_override("episodes", "ten");
    match wrong_type.validate() {
        Err(AgentError::InvalidConfig { reason, .. }) => {
            ensure!(reason.contains("`episodes`"), "{reason}");
        }
        other => anyhow::bail!("expected InvalidConfig, got {other:?}"),
    }
    // A map is for the maze task only.
    let map_elsewhere = TaskSpec::new(TaskName::SkullRandom, 0).with_override("map", json!([]));
    ensure!(matches!(
        map_elsewhere.validate(),
        Err(AgentError::InvalidConfig { .. })
    ));
    // Range checks name the field.
    let zero = TaskSpec::new(TaskName::SkullRandom, 0).with_override("episodes", 0);
    ensure!(matches!(
        zero.validate(),
        Err(AgentError::InvalidConfig {
            field: "episodes",
            ..
        })
    ));
    let gear = TaskSpec::new(TaskName::CrossFixed, 0).with_override("gear", 70);
    ensure!(matches!(
        gear.validate(),
        Err(AgentError::InvalidConfig { field: "gear", .. })
    ));
    let no_map = TaskSpec::new(TaskName::Maze, 0);
    ensure!(matches!(
        no_map.validate(),
        Err(AgentError::InvalidConfig { field: "map", .. })
    ));
    let in_wall = umaze_spec(0).with_override("goals", json!([[0.0, 0.0]]));
    ensure!(matches!(
        in_wall.validate(),
        Err(AgentError::InvalidConfig { field: "goals", .. })
    ));
    let bad_map = umaze_spec(0).with_override("map", json!(["111", "1x1", "111"]));
    ensure!(matches!(bad_map.validate(), Err(AgentError::Sim(_))));

    // Defaults are the paper's; overrides land where they say.
    let c = TaskSpec::new(TaskName::Complex, 0).config_json()?;
    ensure!(c["gear"] == 30 && c["max_subgoal_steps"] == 100 && c["threshold"] == 0.5);
    ensure!(c["spacing"] == 1.0 && c["sampler"] == "uniform" && c["mpc_samples"] == 16);
    let w = TaskSpec::new(TaskName::Waypoints, 0).config_json()?;
    ensure!(w["gear"] == 30 && w["reward_radius"] == 1.0);
    ensure!(
        w["waypoints"] == json!([[5.0, 0.0], [5.0, 5.0], [-5.0, 5.0], [-5.0, 0.0], [5.0, 0.0]])
    );
    let f = TaskSpec::new(TaskName::FreeSpace, 0)
        .with_override("sampler", "exhaustive")
        .config_json()?;
    ensure!(f["sampler"] == "exhaustive" && f["episode_steps"] == 200 && f["episodes"] == 10);
    ensure!(TaskSpec::new(TaskName::CrossFixed, 0).config_json()?["goal"] == json!([12.0, 0.0]));
    Ok(())
}

#[test]
fn an_observer_cancels_the_run() -> Result<()> {
    let spec = umaze_spec(0);
    let mut env = point_mass_for(&spec)?;
    let (policies, dynamics) = compass()?;
    let mut calls = 0;
    let err = run_task_with(
        &spec,
        &mut env,
        &policies,
        &dynamics,
        &mut |p: &TaskProgress| {
            calls += 1;
            p.env_steps < 300
        },
    )
    .expect_err("cancelled");
    ensure!(matches!(err, AgentError::Cancelled), "{err}");
    // Stopped at the first report at or after step 300 (reports every 100 steps).
    ensure!(env.steps == 300, "{} steps", env.steps);
    ensure!(calls >= 3);
    Ok(())
}

#[test]
fn antmaze_umaze_is_explored_and_its_d4rl_goal_reached_within_the_limit() -> Result<()> {
    let spec = TaskSpec::new(TaskName::AntmazeUmaze, 1)
        .with_override("sampler", "exhaustive")
        .with_override("explore_budget", 40_000)
        .with_override("episodes", 2)
        .with_override("goal_budget", 3_000)
        .with_override("free_space_speed", 0.1);
    let cfg = spec.config_json()?;
    ensure!(
        cfg["d4rl_limit"] == 700 && cfg["d4rl_radius"] == 0.5,
        "{cfg}"
    );
    let medium = TaskSpec::new(TaskName::AntmazeMedium, 0).config_json()?;
    ensure!(medium["d4rl_limit"] == 1000);
    let (r, reports, env) = run_point_mass(&spec)?;
    check_reports(&reports, &r)?;
    ensure!(env.resets == 0 && env.steps == r.env_steps);
    ensure!(metric(&r, "explored")? == 1.0, "{:?}", r.metrics);
    ensure!(metric(&r, "success_rate")? == 1.0, "{:?}", r.metrics);
    // The goal is the `g` cell's centre, 8 m from the start across the U's inner wall: round
    // the wall the shortest path is 16.65 m, 167 steps at the point mass's 0.1 m per step;
    // its axis-only moves take longer (Manhattan 24 m) but well within D4RL's 700.
    let goal = metric(&r, "goal_steps")?;
    ensure!((160.0..700.0).contains(&goal), "goal steps {goal}");
    ensure!(metric(&r, "d4rl_success_rate")? == 1.0, "{:?}", r.metrics);
    ensure!(metric(&r, "d4rl_steps")? <= goal, "{:?}", r.metrics);
    // Path efficiency: the shortest path over the distance the steps cover at free speed.
    let eff = metric(&r, "path_efficiency")?;
    ensure!(eff > 0.2 && eff < 1.0, "efficiency {eff}");
    // A limit below what the ant needs counts as no D4RL success, ours unchanged.
    let tight = spec.clone().with_override("d4rl_limit", 50);
    let (r, _, _) = run_point_mass(&tight)?;
    ensure!(metric(&r, "d4rl_success_rate")? == 0.0 && metric(&r, "success_rate")? == 1.0);
    ensure!(!r.metrics.contains_key("d4rl_steps"));
    let table = ResultsTable::from_results(std::slice::from_ref(&r)).to_text();
    ensure!(
        table.contains("d4rl_success_rate") && table.contains("path_efficiency"),
        "{table}"
    );
    Ok(())
}

#[test]
fn preset_paper_sets_the_papers_planner_values_and_explicit_keys_win() -> Result<()> {
    let ours = TaskSpec::new(TaskName::SkullRandom, 0).config_json()?;
    let paper = TaskSpec::new(TaskName::SkullRandom, 0)
        .with_override("preset", "paper")
        .config_json()?;
    ensure!(ours["turn_cost"] != 0.0 && ours["lookahead"] != 0 && ours["max_target_attempts"] != 0);
    ensure!(
        paper["turn_cost"] == 0.0 && paper["lookahead"] == 0,
        "{paper}"
    );
    ensure!(paper["unknown_edge_cost"].is_null() && paper["max_target_attempts"] == 0);
    ensure!(ours["keep_crossed_edges"] == true && paper["keep_crossed_edges"] == false);
    ensure!(paper["sampler"] == ours["sampler"] && paper["spacing"] == ours["spacing"]);
    let mixed = TaskSpec::new(TaskName::SkullRandom, 0)
        .with_override("preset", "paper")
        .with_override("lookahead", 3)
        .config_json()?;
    ensure!(mixed["lookahead"] == 3 && mixed["turn_cost"] == 0.0);
    // The wall cost is the complex maze's own default; the paper has none.
    let complex = |preset: &str| {
        TaskSpec::new(TaskName::Complex, 0)
            .with_override("preset", preset)
            .config_json()
    };
    ensure!(complex("ours")?["wall_cost"] == 1.0 && complex("paper")?["wall_cost"] == 0.0);
    ensure!(ours["wall_cost"] == 0.0);
    ensure!(
        TaskSpec::new(TaskName::FreeSpace, 0)
            .with_override("preset", "ours")
            .config_json()?
            == TaskSpec::new(TaskName::FreeSpace, 0).config_json()?
    );
    // Free space has none of the four keys: the paper preset changes nothing there.
    ensure!(
        TaskSpec::new(TaskName::FreeSpace, 0)
            .with_override("preset", "paper")
            .config()
            .is_ok()
    );
    let err = TaskSpec::new(TaskName::CrossRandom, 0)
        .with_override("preset", "fast")
        .config()
        .expect_err("unknown preset")
        .to_string();
    ensure!(err.contains("preset") && err.contains("paper"), "{err}");
    Ok(())
}

#[test]
fn task_names_round_trip() -> Result<()> {
    ensure!(TaskName::all().len() == 10);
    for &t in TaskName::all() {
        ensure!(t.as_str().parse::<TaskName>()? == t);
        ensure!(serde_json::to_string(&t)? == format!("\"{}\"", t.as_str()));
        ensure!(serde_json::from_str::<TaskName>(&format!("\"{t}\""))? == t);
        ensure!(
            t.gear()
                == if matches!(t, TaskName::Waypoints | TaskName::Complex) {
                    30
                } else {
                    150
                }
        );
        // Every task's defaults are valid (the maze needs its map).
        let spec = TaskSpec::new(t, 0);
        if t == TaskName::Maze {
            umaze_spec(0).validate()?;
        } else {
            spec.validate()?;
        }
    }
    match "cross".parse::<TaskName>() {
        Err(AgentError::BadInput {
            field, expected, ..
        }) => {
            ensure!(field == "task" && expected.contains("cross_random, skull_random"));
        }
        other => anyhow::bail!("expected BadInput, got {other:?}"),
    }
    let spec = umaze_spec(9);
    let text = serde_json::to_string(&spec)?;
    ensure!(serde_json::from_str::<TaskSpec>(&text)? == spec);
    ensure!(serde_json::from_str::<TaskSpec>(r#"{"task":"maze","seed":1,"x":2}"#).is_err());
    let bare: TaskSpec = serde_json::from_str(r#"{"task":"complex","seed":4}"#)?;
    ensure!(bare.overrides.is_empty());
    Ok(())
}

#[test]
fn maze_task_runs_on_the_real_ant() -> Result<()> {
    // The loop on MuJoCo: open-loop gaits (they ignore the MPC's choice of state) and constant
    // models, a few hundred steps. Checks plumbing only: budgets, fall counts, no teleport.
    let spec = TaskSpec::new(TaskName::Maze, 0)
        .with_override("map", json!(["11111", "1r001", "11101", "1g001", "11111"]))
        .with_override("explore_budget", 300)
        .with_override("episodes", 1)
        .with_override("return_to_start", false)
        .with_override("goal_budget", 200);
    let mut env = AntEnv::new(EnvConfig {
        arena: spec.arena()?,
        gear: Gear::Gear150,
        seed: 0,
        recover_falls: true,
        ..EnvConfig::default()
    })?;
    let policies = Sinusoids::new();
    ensure!(policies.len() == 4);
    let dynamics = constant_models(0.05, 3)?;
    let r = run_task_with(
        &spec,
        &mut env,
        &policies,
        &dynamics,
        &mut |_: &TaskProgress| true,
    )?;
    ensure!(r.env_steps <= 300 + 200 && r.env_steps >= 1);
    ensure!(
        env.total_steps() == r.env_steps,
        "{} vs {}",
        env.total_steps(),
        r.env_steps
    );
    ensure!(env.total_falls() == r.falls);
    let p = env.observation().high;
    let last = r.trajectory.last().expect("trajectory");
    ensure!((last[0] - p[0]).abs() < 1e-12 && (last[1] - p[1]).abs() < 1e-12);
    Ok(())
}

#[test]
fn the_pretrained_library_explores_a_u_maze_and_reaches_its_goal() -> Result<()> {
    // End to end on MuJoCo with the committed gear-150 library and its dynamics models: the
    // U-maze (scale 4, D4RL's antmaze-umaze layout) explored reward-free, then its goal
    // reached from the start twice, within small budgets.
    let lib_dir =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/libraries/gear150");
    let library = hrl_agent::BehaviourLibrary::load(&lib_dir)?;
    let dynamics = DynamicsSet::load(lib_dir.join("dynamics"))?;
    let spec = TaskSpec::new(TaskName::Maze, 3)
        .with_override("map", json!(["11111", "1r001", "11101", "1g001", "11111"]))
        .with_override("scale", 4.0)
        .with_override("explore_budget", 15_000)
        .with_override("episodes", 2)
        .with_override("goal_budget", 2_000);
    let r = hrl_agent::run_task(&spec, &library, &dynamics, &mut |_: &TaskProgress| true)?;
    eprintln!("{:?}", r.metrics);
    ensure!(metric(&r, "explored")? == 1.0, "{:?}", r.metrics);
    ensure!(metric(&r, "success_rate")? == 1.0, "{:?}", r.metrics);
    // Start to goal is about 16 m around the U (less T), at most 0.07 m per step at full
    // speed; 764 steps when this test was written (seeded: the same on every run here).
    let goal_steps = metric(&r, "goal_steps")?;
    ensure!(
        goal_steps > 15.0 / 0.07 && goal_steps < 1500.0,
        "{goal_steps}"
    );
    Ok(())
}
