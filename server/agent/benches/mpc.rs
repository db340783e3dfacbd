//! Mid-level control latency: one MPC decision (uniform K=16 and exhaustive, N=4 behaviours,
//! H=2, [256, 256] dynamics models; and the same with N=8, the eight-direction library, as a
//! ratio against N=4), one policy action ([256, 256] actor on the 27-dim s^l),
//! and the whole control step (decision + policy + physics, through `Navigator::step`) against
//! physics alone (`AntEnv::step` replaying the actions the control loop took, from the same
//! start, so both sides simulate the same states and contacts), in one run.
//!
//! `cargo bench -p hrl-agent --bench mpc -- [--iters N] [--rounds N]`. One thread
//! (`RAYON_NUM_THREADS=1`, set by re-running itself), mimalloc, FTZ|DAZ on. Medians per call;
//! everything is measured again in each round because this machine's speed drifts. The
//! policies are untrained TD3 actors (the same network and cost as trained ones).

use std::cell::RefCell;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use hrl_agent::{
    BehaviourPolicies, DynamicsConfig, DynamicsSet, Environment, MidTrajectory, Mpc, MpcConfig,
    NavigationConfig, Navigator, Sampler, Td3, Td3Config, enable_flush_denormals,
};
use hrl_sim::{AntEnv, EnvConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

struct Args {
    iters: usize,
    rounds: usize,
}

fn parse_args() -> Result<Args> {
    let mut a = Args {
        iters: 2000,
        rounds: 3,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut num = |name: &str| -> Result<usize> {
            it.next()
                .with_context(|| format!("{name} needs a value"))?
                .parse()
                .with_context(|| format!("{name} needs a number"))
        };
        match arg.as_str() {
            "--iters" => a.iters = num("--iters")?,
            "--rounds" => a.rounds = num("--rounds")?,
            // cargo bench passes --bench to harness = false targets.
            "--bench" => {}
            other => bail!("unknown argument {other}"),
        }
    }
    Ok(a)
}

/// Median of `iters` timed calls of `f` after `iters / 10` untimed ones, in microseconds.
fn median_us(iters: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    for _ in 0..iters / 10 {
        f()?;
    }
    let mut t = Vec::with_capacity(iters);
    for _ in 0..iters {
        let start = Instant::now();
        f()?;
        t.push(start.elapsed().as_secs_f64() * 1e6);
    }
    t.sort_by(f64::total_cmp);
    Ok(t[t.len() / 2])
}

/// `n` [256, 256] dynamics models (walks in `n` directions), trained for one epoch on
/// synthetic walks (the timing does not depend on what they learnt).
fn dynamics(n: usize) -> Result<DynamicsSet> {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let trajectories = (0..n)
        .map(|b| {
            let angle = std::f64::consts::TAU * b as f64 / n as f64;
            let mut t = MidTrajectory::new(7);
            let mut s = [0.0, 0.0, 0.6, 1.0, 0.0, 0.0, 0.0];
            for i in 0..600 {
                t.push(&s, i == 0)?;
                s[0] += 0.05 * angle.cos() + rng.random_range(-0.01..0.01);
                s[1] += 0.05 * angle.sin() + rng.random_range(-0.01..0.01);
                s[2] = 0.6 + rng.random_range(-0.05..0.05);
            }
            Ok(t)
        })
        .collect::<Result<Vec<_>>>()?;
    let cfg = DynamicsConfig {
        epochs: 1,
        ..DynamicsConfig::default()
    };
    let names: Vec<String> = (0..n).map(|b| format!("b{b}")).collect();
    Ok(DynamicsSet::train(&names, &trajectories, &cfg)?)
}

#[allow(clippy::print_stdout)]
fn main() -> Result<()> {
    // candle re-reads RAYON_NUM_THREADS before every matmul; setting it in-process is `unsafe`
    // in edition 2024, so re-run this binary with it set.
    if std::env::var("RAYON_NUM_THREADS").as_deref() != Ok("1") {
        let status = Command::new(std::env::current_exe()?)
            .args(std::env::args_os().skip(1))
            .env("RAYON_NUM_THREADS", "1")
            .status()?;
        std::process::exit(status.code().unwrap_or(1));
    }
    let a = parse_args()?;
    let flushed = enable_flush_denormals();
    println!(
        "mid-level latency: N=4 behaviours, H=2, dynamics and actor [256, 256], 1 thread, \
         mimalloc, FTZ|DAZ {}; medians of {} calls, {} rounds",
        if flushed { "on" } else { "unavailable" },
        a.iters,
        a.rounds
    );
    let set = dynamics(4)?;
    let set8 = dynamics(8)?;
    let mid = [0.3, -0.2, 0.58, 0.99, 0.02, -0.03, 0.1];
    let goal = [5.0, 3.0];
    let mut uniform = Mpc::new(&MpcConfig::default())?;
    let mut exhaustive = Mpc::new(&MpcConfig {
        sampler: Sampler::Exhaustive,
        ..MpcConfig::default()
    })?;
    let u = uniform.decide(&set, &mid, &goal)?;
    let e = exhaustive.decide(&set, &mid, &goal)?;
    let u8 = uniform.decide(&set8, &mid, &goal)?;
    let e8 = exhaustive.decide(&set8, &mid, &goal)?;
    let policies: Vec<Td3> = (0..4)
        .map(|b| Td3::new(27, 8, &Td3Config::default(), b))
        .collect::<hrl_agent::Result<_>>()?;
    let mut env = AntEnv::new(EnvConfig::default())?;
    let low: Vec<f32> = env.observation().low.iter().map(|&v| v as f32).collect();
    let mut nav_cfg = NavigationConfig {
        record: false,
        ..NavigationConfig::default()
    };
    let mut rows = Vec::new();
    for round in 0..a.rounds {
        let t_uni = median_us(a.iters, || {
            uniform.decide(&set, &mid, &goal)?;
            Ok(())
        })?;
        let t_exh = median_us(a.iters, || {
            exhaustive.decide(&set, &mid, &goal)?;
            Ok(())
        })?;
        let t_uni8 = median_us(a.iters, || {
            uniform.decide(&set8, &mid, &goal)?;
            Ok(())
        })?;
        let t_exh8 = median_us(a.iters, || {
            exhaustive.decide(&set8, &mid, &goal)?;
            Ok(())
        })?;
        println!(
            "round {round}: N=8 decision uniform K=16 {t_uni8:.1} us ({} rows) = {:.2}x N=4, \
             exhaustive {t_exh8:.1} us ({} rows) = {:.2}x N=4",
            u8.evaluations,
            t_uni8 / t_uni,
            e8.evaluations,
            t_exh8 / t_exh
        );
        let t_act = median_us(a.iters, || {
            policies[1].act(&low)?;
            Ok(())
        })?;
        // The control step, then physics alone on exactly the same trajectory: the actions
        // the control loop took, replayed from the same start state (the physics is
        // deterministic), so contacts and fall recoveries cost the same on both sides.
        let mut step_times = Vec::new();
        let mut phys_times = Vec::new();
        for sampler in [Sampler::Uniform, Sampler::Exhaustive] {
            nav_cfg.mpc.sampler = sampler;
            nav_cfg.mpc.seed = round as u64;
            let recorder = Recorder {
                inner: &policies,
                actions: RefCell::new(Vec::with_capacity(a.iters + a.iters / 10)),
            };
            env.reset_at_rest()?;
            // A goal too far to reach: every call is a full control step.
            let mut nav = Navigator::new(&env, &[1.0e4, 1.0e4], u64::MAX, &nav_cfg)?;
            step_times.push(median_us(a.iters, || {
                nav.step(&mut env, &recorder, &set)?;
                Ok(())
            })?);
            let actions = recorder.actions.into_inner();
            env.reset_at_rest()?;
            let mut replay = actions.iter();
            phys_times.push(median_us(a.iters, || {
                env.step(replay.next().context("replay ran out of actions")?)?;
                Ok(())
            })?);
        }
        let t_phys = 0.5 * (phys_times[0] + phys_times[1]);
        println!(
            "round {round}: MPC decision uniform K=16 {t_uni:.1} us ({} rows), exhaustive {t_exh:.1} us \
             ({} rows) | policy {t_act:.1} us | control step uniform {:.1} us vs physics {:.1} us \
             ({:.2}x), exhaustive {:.1} us vs physics {:.1} us ({:.2}x)",
            u.evaluations,
            e.evaluations,
            step_times[0],
            phys_times[0],
            step_times[0] / phys_times[0],
            step_times[1],
            phys_times[1],
            step_times[1] / phys_times[1],
        );
        rows.push(Round {
            decision_uniform: t_uni,
            decision_exhaustive: t_exh,
            uniform8_over_4: t_uni8 / t_uni,
            exhaustive8_over_4: t_exh8 / t_exh,
            policy: t_act,
            physics: t_phys,
            step_uniform: step_times[0],
            step_exhaustive: step_times[1],
            ratio_uniform: step_times[0] / phys_times[0],
            ratio_exhaustive: step_times[1] / phys_times[1],
        });
    }
    let med = |f: fn(&Round) -> f64| {
        let mut v: Vec<f64> = rows.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    println!(
        "median over rounds: decision uniform {:.1} us, exhaustive {:.1} us; policy {:.1} us; \
         physics {:.1} us; control step uniform {:.1} us = {:.2}x physics, exhaustive {:.1} us = \
         {:.2}x physics; N=8 decisions uniform {:.2}x, exhaustive {:.2}x N=4",
        med(|r| r.decision_uniform),
        med(|r| r.decision_exhaustive),
        med(|r| r.policy),
        med(|r| r.physics),
        med(|r| r.step_uniform),
        med(|r| r.ratio_uniform),
        med(|r| r.step_exhaustive),
        med(|r| r.ratio_exhaustive),
        med(|r| r.uniform8_over_4),
        med(|r| r.exhaustive8_over_4),
    );
    Ok(())
}

/// One round's medians, microseconds (ratios: control step over physics on the same states).
struct Round {
    decision_uniform: f64,
    decision_exhaustive: f64,
    uniform8_over_4: f64,
    exhaustive8_over_4: f64,
    policy: f64,
    physics: f64,
    step_uniform: f64,
    step_exhaustive: f64,
    ratio_uniform: f64,
    ratio_exhaustive: f64,
}

/// Passes actions through from the real policies and keeps them for the physics replay.
struct Recorder<'a> {
    inner: &'a [Td3],
    actions: RefCell<Vec<Vec<f64>>>,
}

impl BehaviourPolicies for Recorder<'_> {
    fn len(&self) -> usize {
        self.inner.len()
    }

    fn act(&self, behaviour: usize, low: &[f64]) -> hrl_agent::Result<Vec<f64>> {
        let action = self.inner.act(behaviour, low)?;
        self.actions.borrow_mut().push(action.clone());
        Ok(action)
    }
}
