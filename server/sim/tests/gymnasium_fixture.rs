//! Replays a trajectory recorded from Gymnasium Ant-v5 (tests/fixtures/make_ant_fixture.py) in our
//! own model and requires agreement to 1e-9 on every step.

use hrl_sim::{AntEnv, EnvConfig, Gear, HealthRule, NQ, NV};
use serde::Deserialize;

#[derive(Deserialize)]
struct Fixture {
    mujoco: String,
    frame_skip: usize,
    timestep: f64,
    qpos0: Vec<f64>,
    qvel0: Vec<f64>,
    actions: Vec<Vec<f64>>,
    qpos: Vec<Vec<f64>>,
    qvel: Vec<Vec<f64>>,
    healthy: Vec<bool>,
    upright: Vec<bool>,
    obs0: Vec<f64>,
    obs: Vec<Vec<f64>>,
    reward: Vec<f64>,
    reward_forward: Vec<f64>,
    reward_ctrl: Vec<f64>,
    reward_contact: Vec<f64>,
    reward_survive: Vec<f64>,
    terminated: Vec<bool>,
}

const TOL: f64 = 1e-9;

fn load() -> anyhow::Result<Fixture> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/ant_v5_fixture.json"
    );
    Ok(serde_json::from_str(&std::fs::read_to_string(path)?)?)
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn replays_gymnasium_ant_v5_to_1e_9() -> anyhow::Result<()> {
    let fx = load()?;
    assert_eq!(fx.mujoco, "3.17.0");
    assert_eq!(fx.frame_skip, hrl_sim::FRAME_SKIP);
    assert_eq!(fx.timestep, hrl_sim::TIMESTEP);
    assert_eq!(fx.actions.len(), 1000);
    // Recovery off: the comparison is about physics only.
    let mut env = AntEnv::new(EnvConfig {
        recover_falls: false,
        ..EnvConfig::default()
    })?;
    env.reset_to(&fx.qpos0, &fx.qvel0)?;
    let mut worst: f64 = 0.0;
    for (t, a) in fx.actions.iter().enumerate() {
        env.step(a)?;
        assert_eq!(fx.qpos[t].len(), NQ);
        assert_eq!(fx.qvel[t].len(), NV);
        let dq = max_abs_diff(env.qpos(), &fx.qpos[t]);
        let dv = max_abs_diff(env.qvel(), &fx.qvel[t]);
        worst = worst.max(dq).max(dv);
        assert!(
            dq <= TOL && dv <= TOL,
            "step {t}: max |qpos diff| {dq:e}, max |qvel diff| {dv:e} exceed {TOL:e}"
        );
    }
    eprintln!("worst difference over 1000 steps: {worst:e}");
    // The ant must actually have moved, or the comparison proves little.
    let last = &fx.qpos[fx.qpos.len() - 1];
    assert!((last[0] - fx.qpos0[0]).hypot(last[1] - fx.qpos0[1]) > 0.1);
    Ok(())
}

/// Ant-v5's reward, its four terms and its termination, step for step over the whole run
/// (through its terminations: the fixture steps the raw physics).
#[test]
fn ant_v5_rewards_and_terminations_match_gymnasium() -> anyhow::Result<()> {
    let fx = load()?;
    let mut env = AntEnv::new(EnvConfig {
        recover_falls: false,
        health: HealthRule::Gymnasium,
        ant_v5_reward: true,
        ..EnvConfig::default()
    })?;
    env.reset_to(&fx.qpos0, &fx.qvel0)?;
    let mut worst: f64 = 0.0;
    for (t, a) in fx.actions.iter().enumerate() {
        let out = env.step(a)?;
        let r = out
            .ant_v5_reward
            .ok_or_else(|| anyhow::anyhow!("no reward with ant_v5_reward on"))?;
        let got = [
            r.reward,
            r.reward_forward,
            r.reward_ctrl,
            r.reward_contact,
            r.reward_survive,
        ];
        let want = [
            fx.reward[t],
            fx.reward_forward[t],
            fx.reward_ctrl[t],
            fx.reward_contact[t],
            fx.reward_survive[t],
        ];
        let d = max_abs_diff(&got, &want);
        worst = worst.max(d);
        assert!(
            d <= TOL,
            "step {t}: reward terms {got:?}, Gymnasium {want:?}"
        );
        assert_eq!(out.terminated, fx.terminated[t], "step {t}: terminated");
        // Under Gymnasium's health rule a fall is exactly an Ant-v5 termination.
        assert_eq!(out.fell, fx.terminated[t], "step {t}: fell");
    }
    eprintln!("worst reward difference over 1000 steps: {worst:e}");
    assert!(
        fx.terminated.iter().any(|t| *t),
        "the fixture never terminates"
    );
    assert!(
        fx.reward_contact.iter().any(|c| *c != 0.0),
        "no contact cost to compare"
    );
    Ok(())
}

#[test]
fn recovery_matches_until_the_first_fall_then_recovers_in_place() -> anyhow::Result<()> {
    let fx = load()?;
    // hrl's fall test = Gymnasium's is_healthy and torso upright (both recorded by the script).
    let first_fall = fx
        .healthy
        .iter()
        .zip(&fx.upright)
        .position(|(h, u)| !(*h && *u))
        .ok_or_else(|| anyhow::anyhow!("fixture has no fall; this test needs one"))?;
    let mut env = AntEnv::new(EnvConfig::default())?;
    env.reset_to(&fx.qpos0, &fx.qvel0)?;
    for t in 0..first_fall {
        let out = env.step(&fx.actions[t])?;
        assert!(
            !out.fell,
            "step {t}: fall reported before Gymnasium's state shows one"
        );
        assert!(max_abs_diff(env.qpos(), &fx.qpos[t]) <= TOL, "step {t}");
    }
    let out = env.step(&fx.actions[first_fall])?;
    assert!(out.fell, "step {first_fall}: the fall was not detected");
    assert_eq!(env.falls(), 1);
    let q = env.qpos();
    let fallen = &fx.qpos[first_fall];
    // In place: the x-y of the fallen state, upright at the initial height, joints at rest.
    assert!((q[0] - fallen[0]).abs() <= TOL && (q[1] - fallen[1]).abs() <= TOL);
    assert_eq!(q[2], hrl_sim::INIT_TORSO_Z);
    assert_eq!((q[4], q[5]), (0.0, 0.0));
    assert!(q[7..].iter().all(|j| *j == 0.0));
    assert!(env.qvel().iter().all(|v| *v == 0.0));
    Ok(())
}

#[test]
fn contact_force_observation_matches_gymnasium() -> anyhow::Result<()> {
    let fx = load()?;
    let mut env = AntEnv::new(EnvConfig {
        contact_forces: true,
        recover_falls: false,
        ..EnvConfig::default()
    })?;
    assert_eq!(env.layout().low.len(), 105);
    let obs = env.reset_to(&fx.qpos0, &fx.qvel0)?;
    assert_eq!(obs.low.len(), fx.obs0.len());
    // At reset Gymnasium has not called mj_rnePostConstraint yet; we have, so compare only the
    // 27 positions and velocities there.
    assert!(max_abs_diff(&obs.low[..27], &fx.obs0[..27]) <= TOL);
    let mut nonzero = 0;
    for (t, want) in fx.obs.iter().enumerate() {
        let out = env.step(&fx.actions[t])?;
        let d = max_abs_diff(&out.observation.low, want);
        assert!(d <= TOL, "step {t}: max |obs diff| {d:e}");
        nonzero += want[27..].iter().filter(|f| **f != 0.0).count();
        assert_eq!(out.observation.mid, env.qpos()[..7].to_vec());
        assert_eq!(out.observation.high, env.qpos()[..2].to_vec());
    }
    // The contact forces must actually have been exercised.
    assert!(nonzero > 20, "only {nonzero} non-zero contact forces");
    Ok(())
}

#[test]
fn gear_30_loads_and_steps_weaker() -> anyhow::Result<()> {
    let fx = load()?;
    let mut strong = AntEnv::new(EnvConfig {
        recover_falls: false,
        ..EnvConfig::default()
    })?;
    let mut weak = AntEnv::new(EnvConfig {
        gear: Gear::Gear30,
        recover_falls: false,
        ..EnvConfig::default()
    })?;
    strong.reset_to(&fx.qpos0, &fx.qvel0)?;
    weak.reset_to(&fx.qpos0, &fx.qvel0)?;
    for a in fx.actions.iter().take(100) {
        strong.step(a)?;
        let out = weak.step(a)?;
        assert!(out.observation.low.iter().all(|v| v.is_finite()));
    }
    // Same inputs, a fifth of the torque: the trajectories must differ.
    assert!(max_abs_diff(strong.qpos(), weak.qpos()) > 1e-3);
    assert_eq!(weak.steps(), 100);
    Ok(())
}
