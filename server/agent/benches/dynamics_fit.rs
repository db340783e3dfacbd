//! Fitting one dynamics model (paper §2.3): the hand-written MLP and Adam that
//! `DynamicsModel::train` uses, against the same network and the same number of minibatch
//! updates in candle-nn (`Linear`, `VarMap`, `AdamW` with no weight decay, i.e. Adam, and
//! candle's autograd), in the same process, one thread. It decides whether candle-nn serves the
//! dynamics models (ARCHITECTURE.md; issue 29).
//!
//! `cargo bench -p hrl-agent --bench dynamics_fit` (release). Without `--bench` on the command
//! line (as under `cargo test --all-targets`) it runs one epoch, as a smoke test.
#![allow(clippy::print_stdout)]

use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Module, Optimizer, ParamsAdamW, VarBuilder, VarMap, linear};
use hrl_agent::{DynamicsConfig, DynamicsModel, MidTrajectory};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A walk of s^m states (x, y, z, unit quaternion) in segments, like a behaviour's samples.
fn trajectory(states: usize) -> anyhow::Result<MidTrajectory> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut t = MidTrajectory::new(7);
    let (mut x, mut y, mut yaw) = (0.0_f64, 0.0_f64, 0.0_f64);
    for i in 0..states {
        yaw += rng.random_range(-0.05..0.05);
        x += 0.05 * yaw.cos();
        y += 0.05 * yaw.sin();
        let z = 0.55 + rng.random_range(-0.02..0.02);
        let (w, qz) = ((yaw / 2.0).cos(), (yaw / 2.0).sin());
        t.push(&[x, y, z, w, 0.0, 0.0, qz], i % 1000 == 0)?;
    }
    Ok(t)
}

fn candle_nn_updates(cfg: &DynamicsConfig, updates: usize) -> anyhow::Result<f64> {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let mut sizes = vec![cfg.input_dims.len()];
    sizes.extend(&cfg.hidden_sizes);
    sizes.push(7);
    let layers = sizes
        .windows(2)
        .enumerate()
        .map(|(i, w)| linear(w[0], w[1], vb.pp(format!("l{i}"))))
        .collect::<Result<Vec<_>, _>>()?;
    let mut opt = AdamW::new(
        varmap.all_vars(),
        ParamsAdamW {
            lr: cfg.lr,
            beta1: cfg.adam_beta1,
            beta2: cfg.adam_beta2,
            eps: cfg.adam_eps,
            weight_decay: 0.0,
        },
    )?;
    let b = cfg.batch_size;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let data: Vec<f32> = (0..b * (sizes[0] + 7))
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let x = Tensor::from_slice(&data[..b * sizes[0]], (b, sizes[0]), &dev)?;
    let y = Tensor::from_slice(&data[b * sizes[0]..], (b, 7), &dev)?;
    let start = Instant::now();
    for _ in 0..updates {
        let mut h = x.clone();
        for (i, l) in layers.iter().enumerate() {
            h = l.forward(&h)?;
            if i + 1 < layers.len() {
                h = h.relu()?;
            }
        }
        let loss = (h - &y)?.sqr()?.mean_all()?;
        opt.backward_step(&loss)?;
    }
    Ok(updates as f64 / start.elapsed().as_secs_f64())
}

fn main() -> anyhow::Result<()> {
    let full = std::env::args().any(|a| a == "--bench");
    let cfg = DynamicsConfig {
        epochs: if full { 20 } else { 1 },
        ..DynamicsConfig::default()
    };
    let traj = trajectory(20_000)?;
    let start = Instant::now();
    let model = DynamicsModel::train("+x", &traj, &cfg, 0)?;
    let secs = start.elapsed().as_secs_f64();
    let updates = model.report().updates;
    let ours = updates as f64 / secs;
    let theirs = candle_nn_updates(&cfg, updates)?;
    println!(
        "dynamics fit: MLP {:?}, batch {}, {updates} updates",
        cfg.hidden_sizes, cfg.batch_size
    );
    println!(
        "hand-written (DynamicsModel::train, data prep and held-out check included): {ours:.0} updates/s"
    );
    println!(
        "candle-nn Linear + AdamW + autograd (updates only):                  {theirs:.0} updates/s"
    );
    println!("ratio hand-written / candle-nn: {:.2}", ours / theirs);
    Ok(())
}
