//! The navigation loop and the free-space task: on a point-mass double (exact, fast) and on
//! the real MuJoCo Ant (the loop runs, records, counts falls, never teleports).

mod common;

use anyhow::{Result, ensure};
use common::{Compass, PointMass, Sinusoids, constant_models};
use hrl_agent::MID_DIM;
use hrl_agent::{
    AgentError, DynamicsConfig, DynamicsModel, DynamicsSet, Environment, FreeSpaceConfig,
    NavigationConfig, NavigationStatus, Navigator, free_space, go_to, record_behaviour,
};
use hrl_sim::{AntEnv, EnvConfig};

#[test]
fn go_to_reaches_a_goal_and_records_the_trajectory() -> Result<()> {
    let mut env = PointMass::new(0.0);
    let policies = Compass { speed: 0.1 };
    let dynamics = constant_models(0.1, 3)?;
    // Exhaustive MPC: no sampling luck, so no step in a useless direction.
    let mut cfg = NavigationConfig::default();
    cfg.mpc.sampler = hrl_agent::Sampler::Exhaustive;
    let r = go_to(&mut env, &policies, &dynamics, &[3.0, -2.0], 200, &cfg)?;
    assert_eq!(r.status, NavigationStatus::Reached);
    assert!(r.reached && r.final_distance < 0.5, "{r:?}");
    // Moving 0.1 m along an axis per step, the goal's 0.5 m disc is at least 29 steps away
    // (3.6 m of Manhattan distance less 0.5 * sqrt(2)).
    ensure!(
        (29..=60).contains(&r.steps),
        "{} steps: {:?}",
        r.steps,
        r.records.iter().map(|s| s.behaviour).collect::<Vec<_>>()
    );
    assert_eq!(r.records.len() as u64, r.steps);
    assert_eq!(r.reached_at, Some(r.steps));
    assert_eq!(r.falls, 0);
    assert_eq!(r.behaviour_counts.iter().sum::<u64>(), r.steps);
    // Only +x and -y help.
    assert_eq!(
        r.behaviour_counts[1] + r.behaviour_counts[2],
        0,
        "{:?}",
        r.behaviour_counts
    );
    // Positions chain up by the recorded displacements.
    let mut p = r.start.clone();
    for rec in &r.records {
        p[0] += rec.displacement[0];
        p[1] += rec.displacement[1];
        ensure!((p[0] - rec.position[0]).abs() < 1e-12 && (p[1] - rec.position[1]).abs() < 1e-12);
    }
    // The point mass does exactly what the models predict.
    let errs = r.prediction_errors(3);
    ensure!(
        !errs.is_empty() && errs.iter().all(|e| *e < 1e-6),
        "{errs:?}"
    );
    Ok(())
}

#[test]
fn models_learnt_from_recorded_runs_drive_the_point_mass() -> Result<()> {
    // A heading of 0.7 rad; the behaviours move in world axes, as the Ant's are trained to.
    let mut env = PointMass::new(0.7);
    let policies = Compass { speed: 0.1 };
    let cfg = DynamicsConfig {
        hidden_sizes: vec![32, 32],
        epochs: 30,
        ..DynamicsConfig::default()
    };
    let trajs = (0..4)
        .map(|b| record_behaviour(&mut env, &policies, b, 200, 50))
        .collect::<hrl_agent::Result<Vec<_>>>()?;
    assert_eq!(trajs[0].len(), 204);
    assert_eq!(trajs[0].segments(), 4);
    let names: Vec<String> = ["+x", "-x", "+y", "-y"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let dynamics = DynamicsSet::train(&names, &trajs, &cfg)?;
    for m in dynamics.models() {
        let e = m.report().heldout_xy_error_mean.expect("held out");
        ensure!(e < 0.02, "{}: held-out error {e}", m.name());
    }
    env.reset_at_rest()?;
    let r = go_to(
        &mut env,
        &policies,
        &dynamics,
        &[-2.0, 2.5],
        200,
        &NavigationConfig::default(),
    )?;
    ensure!(r.reached, "{:?}", (r.final_distance, r.steps));
    Ok(())
}

#[test]
fn budget_ends_a_navigation_and_stepping_after_the_end_is_an_error() -> Result<()> {
    let mut env = PointMass::new(0.0);
    let policies = Compass { speed: 0.1 };
    let dynamics = constant_models(0.1, 3)?;
    let cfg = NavigationConfig::default();
    let mut nav = Navigator::new(&env, &[100.0, 0.0], 20, &cfg)?;
    let mut streamed = Vec::new();
    while !nav.is_done() {
        streamed.push(nav.step(&mut env, &policies, &dynamics)?);
    }
    assert_eq!(nav.status(), NavigationStatus::BudgetExhausted);
    assert!(matches!(
        nav.step(&mut env, &policies, &dynamics),
        Err(AgentError::InvalidState(_))
    ));
    let r = nav.finish();
    assert_eq!((r.steps, r.reached), (20, false));
    assert_eq!(r.records, streamed);
    assert!(
        (r.final_position[0] - 2.0).abs() < 1e-9,
        "{:?}",
        r.final_position
    );

    // Step by step and go_to agree (same seed).
    let mut a = PointMass::new(0.0);
    let mut b = PointMass::new(0.0);
    let ra = go_to(&mut a, &policies, &dynamics, &[1.0, 1.5], 100, &cfg)?;
    let mut nav = Navigator::new(&b, &[1.0, 1.5], 100, &cfg)?;
    while !nav.is_done() {
        nav.step(&mut b, &policies, &dynamics)?;
    }
    assert_eq!(ra, nav.finish());

    // A new goal continues the same navigator (the top level's next subgoal).
    let mut nav = Navigator::new(&a, &[a.pos[0] + 1.0, a.pos[1]], 50, &cfg)?;
    while !nav.is_done() {
        nav.step(&mut a, &policies, &dynamics)?;
    }
    let first = nav.steps();
    nav.set_goal(&a, &[a.pos[0], a.pos[1] - 1.0], 50)?;
    assert_eq!(nav.status(), NavigationStatus::Running);
    while !nav.is_done() {
        nav.step(&mut a, &policies, &dynamics)?;
    }
    assert_eq!(nav.status(), NavigationStatus::Reached);
    assert!(nav.steps() > first);
    Ok(())
}

#[test]
fn an_aim_steers_the_mpc_while_the_goal_decides_arrival() -> Result<()> {
    let mut env = PointMass::new(0.0);
    let policies = Compass { speed: 0.1 };
    let dynamics = constant_models(0.1, 3)?;
    let mut cfg = NavigationConfig::default();
    cfg.mpc.sampler = hrl_agent::Sampler::Exhaustive;
    // Goal 1 m along +x, aim 3 m along +x: the run goes straight and stops at the goal.
    let mut nav = Navigator::new(&env, &[1.0, 0.0], 100, &cfg)?;
    nav.set_aim(&[3.0, 0.0])?;
    while !nav.is_done() {
        let r = nav.step(&mut env, &policies, &dynamics)?;
        assert_eq!(r.behaviour, 0, "{r:?}");
    }
    assert_eq!(nav.status(), NavigationStatus::Reached);
    ensure!((env.pos[0] - 0.6).abs() < 1e-9, "stopped at {:?}", env.pos);
    // Aimed sideways, the MPC goes sideways; a new goal drops the aim.
    nav.set_goal(&env, &[5.0, 0.0], 10)?;
    nav.set_aim(&[0.6, 3.0])?;
    assert_eq!(nav.step(&mut env, &policies, &dynamics)?.behaviour, 2);
    nav.set_goal(&env, &[5.0, 0.0], 10)?;
    assert_eq!(nav.step(&mut env, &policies, &dynamics)?.behaviour, 0);
    for bad in [vec![f64::NAN, 0.0], vec![1.0]] {
        assert!(matches!(
            nav.set_aim(&bad),
            Err(AgentError::BadInput { field: "aim", .. })
        ));
    }
    Ok(())
}

#[test]
fn action_noise_shakes_every_action_repeatably_and_zero_leaves_them_alone() -> Result<()> {
    let policies = Compass { speed: 0.1 };
    let dynamics = constant_models(0.1, 3)?;
    let mut cfg = NavigationConfig::default();
    cfg.mpc.sampler = hrl_agent::Sampler::Exhaustive;
    let run = |noise: f64| -> Result<Vec<[f64; 2]>> {
        let mut env = PointMass::new(0.0);
        let mut nav = Navigator::new(&env, &[10.0, 0.0], 20, &cfg)?;
        nav.set_action_noise(noise);
        let mut moves = Vec::new();
        while !nav.is_done() {
            let r = nav.step(&mut env, &policies, &dynamics)?;
            moves.push([r.displacement[0], r.displacement[1]]);
        }
        Ok(moves)
    };
    let quiet = run(0.0)?;
    ensure!(
        quiet
            .iter()
            .all(|d| (d[0] - 0.1).abs() < 1e-12 && d[1].abs() < 1e-12),
        "{quiet:?}"
    );
    let shaken = run(0.05)?;
    ensure!(shaken.len() == 20);
    // Every component moves by at most the half-width, and the noise is not all zero.
    ensure!(
        shaken
            .iter()
            .all(|d| (d[0] - 0.1).abs() <= 0.05 + 1e-12 && d[1].abs() <= 0.05 + 1e-12),
        "{shaken:?}"
    );
    ensure!(
        shaken.iter().filter(|d| d[1].abs() > 1e-3).count() >= 10,
        "{shaken:?}"
    );
    ensure!(
        shaken == run(0.05)?,
        "the noise does not repeat with the seed"
    );
    Ok(())
}

#[test]
fn navigation_state_can_live_on_a_worker_thread() {
    // The server keeps these on worker threads and shares the dynamics between them.
    fn send_sync<T: Send + Sync>() {}
    send_sync::<Navigator>();
    send_sync::<DynamicsSet>();
    send_sync::<hrl_agent::NavigationResult>();
}

#[test]
fn edge_cases_are_handled() -> Result<()> {
    let mut env = PointMass::new(0.0);
    let policies = Compass { speed: 0.1 };
    let dynamics = constant_models(0.1, 3)?;
    let cfg = NavigationConfig::default();
    // Already there: nothing to do.
    let r = go_to(&mut env, &policies, &dynamics, &[0.2, 0.1], 10, &cfg)?;
    assert_eq!(
        (r.steps, r.reached_at, r.status),
        (0, Some(0), NavigationStatus::Reached)
    );
    // A library and dynamics of different sizes.
    let three = DynamicsSet::new(
        (0..3)
            .map(|_| DynamicsModel::constant("c", &[0.0; MID_DIM], dynamics.config()))
            .collect::<hrl_agent::Result<Vec<_>>>()?,
    )?;
    let e = go_to(&mut env, &policies, &three, &[5.0, 0.0], 10, &cfg).expect_err("size mismatch");
    assert!(matches!(e, AgentError::InvalidState(_)), "{e}");
    // Bad goal and threshold name the field.
    assert!(matches!(
        Navigator::new(&env, &[1.0], 10, &cfg),
        Err(AgentError::BadInput { field: "goal", .. })
    ));
    let bad = NavigationConfig {
        threshold: 0.0,
        ..cfg.clone()
    };
    assert!(matches!(
        Navigator::new(&env, &[1.0, 1.0], 10, &bad),
        Err(AgentError::InvalidConfig {
            field: "threshold",
            ..
        })
    ));
    Ok(())
}

#[test]
fn free_space_metric_is_the_normalised_distance() -> Result<()> {
    let dynamics = constant_models(0.1, 3)?;
    let cfg = FreeSpaceConfig {
        episodes: 4,
        episode_steps: 50,
        ..FreeSpaceConfig::default()
    };
    // Standing still: the distance is ||g|| at every step, so the metric is exactly 1.
    let mut env = PointMass::new(0.0);
    let still = free_space(&mut env, &Compass { speed: 0.0 }, &dynamics, &cfg)?;
    assert_eq!(still.episodes.len(), 4);
    for e in &still.episodes {
        assert!((e.normalized_distance - 1.0).abs() < 1e-12, "{e:?}");
        assert!(e.goal.iter().all(|g| g.abs() <= 15.0));
    }
    assert!((still.mean - 1.0).abs() < 1e-12 && still.std < 1e-12);
    // Moving: strictly better, reproducible, and each episode starts from the origin.
    let moving = free_space(&mut env, &Compass { speed: 0.1 }, &dynamics, &cfg)?;
    let again = free_space(&mut env, &Compass { speed: 0.1 }, &dynamics, &cfg)?;
    assert_eq!(moving, again);
    let goals: Vec<_> = moving.episodes.iter().map(|e| e.goal).collect();
    assert_eq!(
        goals,
        still.episodes.iter().map(|e| e.goal).collect::<Vec<_>>()
    );
    for e in &moving.episodes {
        // 50 steps of 0.1 m straight at the goal would give 1 - 2.55 / ||g||; Manhattan moves
        // are slower, but every step that moves helps.
        let n = e.goal[0].hypot(e.goal[1]);
        ensure!(
            e.normalized_distance < 1.0 && e.normalized_distance > 1.0 - 2.6 / n,
            "{e:?}"
        );
    }
    Ok(())
}

#[test]
fn go_to_on_the_real_ant_runs_records_and_counts_falls() -> Result<()> {
    let mut env = AntEnv::new(EnvConfig::default())?;
    env.reset_at_rest()?;
    let policies = Sinusoids::new();
    let dynamics = constant_models(0.05, 3)?;
    let before = env.total_falls();
    let r = go_to(
        &mut env,
        &policies,
        &dynamics,
        &[3.0, 0.0],
        150,
        &NavigationConfig::default(),
    )?;
    assert_eq!(r.steps, 150);
    assert_eq!(r.status, NavigationStatus::BudgetExhausted);
    assert_eq!(r.records.len(), 150);
    assert_eq!(r.falls, env.total_falls() - before);
    assert_eq!(r.falls, r.records.iter().filter(|s| s.fell).count() as u64);
    for rec in &r.records {
        ensure!(rec.position.iter().all(|v| v.is_finite()), "{rec:?}");
        // Never teleported: one env step moves the torso by centimetres, never metres.
        let d = rec.displacement[0].hypot(rec.displacement[1]);
        ensure!(d < 0.5, "step {}: moved {d} m", rec.step);
    }
    let pos = env.observation().high;
    assert_eq!(pos, r.final_position);
    eprintln!(
        "ant: {} steps, {} falls, final position {:?}, counts {:?}",
        r.steps, r.falls, r.final_position, r.behaviour_counts
    );

    // The free-space task on the Ant: starts at rest at the origin, runs T steps per episode.
    let cfg = FreeSpaceConfig {
        episodes: 2,
        episode_steps: 20,
        ..FreeSpaceConfig::default()
    };
    let fs = free_space(&mut env, &policies, &dynamics, &cfg)?;
    assert_eq!(fs.episodes.len(), 2);
    for e in &fs.episodes {
        ensure!(
            e.normalized_distance.is_finite() && e.normalized_distance > 0.0,
            "{e:?}"
        );
        assert_eq!(e.behaviour_counts.iter().sum::<u64>(), 20);
    }
    Ok(())
}
