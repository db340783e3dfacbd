//! Throughput helpers shared by the `sim_throughput` benchmark and the server's benchmarks.

use std::time::Instant;

use mujoco_rs::prelude::MjData;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::env::{FRAME_SKIP, compile_model};
use crate::{ACTION_DIM, AntEnv, EnvConfig, SimError};

/// Number of distinct random actions the loops cycle through (pre-generated, so that drawing
/// random numbers is not part of what is measured).
const N_ACTIONS: usize = 1024;

/// A fixed table of uniform random actions in [−1, 1].
pub fn random_actions(seed: u64) -> Vec<[f64; ACTION_DIM]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..N_ACTIONS)
        .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..=1.0)))
        .collect()
}

/// Environment steps per second of a bare physics loop on the model `cfg` compiles to:
/// per environment step, copy 8 controls and call `mj_step` [`FRAME_SKIP`] times. No health
/// checks, no observation: the upper bound for [`AntEnv::step`]. Runs `n` environment steps.
///
/// It starts from the same reset state and applies the same actions as [`env_steps_per_sec`]
/// with the same `cfg`, so with `recover_falls: false` both loops simulate the identical
/// trajectory and their ratio measures only the env's own overhead.
pub fn raw_physics_steps_per_sec(cfg: &EnvConfig, n: u64) -> Result<f64, SimError> {
    let reset = AntEnv::new(cfg.clone())?;
    let model = compile_model(cfg)?;
    let mut data = MjData::new(model);
    data.reset();
    data.qpos_mut().copy_from_slice(reset.qpos());
    data.qvel_mut().copy_from_slice(reset.qvel());
    data.forward();
    let actions = random_actions(cfg.seed);
    let t0 = Instant::now();
    for i in 0..n {
        data.ctrl_mut()
            .copy_from_slice(&actions[i as usize % actions.len()]);
        for _ in 0..FRAME_SKIP {
            data.step();
        }
    }
    let secs = t0.elapsed().as_secs_f64();
    // Keeps the loop from being optimised away.
    std::hint::black_box(data.qpos()[0]);
    Ok(n as f64 / secs.max(f64::MIN_POSITIVE))
}

/// Environment steps per second of [`AntEnv::step`] (with observations, health checks and
/// fall recovery) on a fresh env built from `cfg`. Runs `n` environment steps.
pub fn env_steps_per_sec(cfg: &EnvConfig, n: u64) -> Result<f64, SimError> {
    let mut env = AntEnv::new(cfg.clone())?;
    let actions = random_actions(cfg.seed);
    let t0 = Instant::now();
    for i in 0..n {
        let out = env.step(&actions[i as usize % actions.len()])?;
        std::hint::black_box(&out);
    }
    let secs = t0.elapsed().as_secs_f64();
    Ok(n as f64 / secs.max(f64::MIN_POSITIVE))
}

/// Aggregate environment steps per second of `threads` envs, one per OS thread, each running
/// `n_per_thread` [`AntEnv::step`] calls (seeds `cfg.seed + thread index`).
pub fn parallel_env_steps_per_sec(
    cfg: &EnvConfig,
    threads: usize,
    n_per_thread: u64,
) -> Result<f64, SimError> {
    let threads = threads.max(1);
    // Build every env first so that model compilation is not timed.
    let mut envs = Vec::with_capacity(threads);
    for t in 0..threads {
        let mut c = cfg.clone();
        c.seed = cfg.seed.wrapping_add(t as u64);
        envs.push(AntEnv::new(c)?);
    }
    let t0 = Instant::now();
    let results: Vec<Result<(), SimError>> = std::thread::scope(|s| {
        let handles: Vec<_> = envs
            .into_iter()
            .map(|mut env| {
                s.spawn(move || -> Result<(), SimError> {
                    let actions = random_actions(env.config().seed);
                    for i in 0..n_per_thread {
                        std::hint::black_box(env.step(&actions[i as usize % actions.len()])?);
                    }
                    Ok(())
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(SimError::invalid("bench", "a benchmark thread panicked"))
                })
            })
            .collect()
    });
    let secs = t0.elapsed().as_secs_f64();
    for r in results {
        r?;
    }
    Ok((threads as u64 * n_per_thread) as f64 / secs.max(f64::MIN_POSITIVE))
}
