//! Two TD3 updates against PyTorch (Spinning Up's update, `fixtures/td3_reference.py`).
//!
//! The fixture fixes the initial weights, batches and target-smoothing draws; after each update
//! the losses, every online and target weight and both Adam moments must agree with PyTorch's.
//!
//! Tolerance: for each tensor, `|ours - torch| <= 1e-5 * max|torch|` element-wise, i.e. relative
//! to the tensor's scale. Both sides compute in f32 but sum in different orders (gemm blocking,
//! MKL vs gemm, vectorised vs scalar reductions, FMA in PyTorch's lerp), which moves results by
//! a few ulps; the observed maximum is printed by the test. Genuine mistakes are far larger:
//! one Adam step moves every weight by ~lr = 1e-3 (relative ~3e-3 here), a swapped Polyak factor
//! or a missing bias correction by more, and a wrong gradient changes the loss of update 1.

use std::collections::BTreeMap;

use anyhow::{Context, Result, bail, ensure};
use hrl_agent::{Batch, Td3, Td3Config};
use serde_json::Value;

const FIXTURE: &str = include_str!("fixtures/td3_reference.json");
const TOL: f32 = 1e-5;

fn data(v: &Value) -> Result<(Vec<usize>, Vec<f32>)> {
    let shape = v["shape"]
        .as_array()
        .context("shape")?
        .iter()
        .map(|d| d.as_u64().map(|d| d as usize).context("dim"))
        .collect::<Result<Vec<_>>>()?;
    // The JSON holds the exact f32 values as decimal doubles, so `as f32` is exact.
    let data = v["data"]
        .as_array()
        .context("data")?
        .iter()
        .map(|x| x.as_f64().map(|x| x as f32).context("number"))
        .collect::<Result<Vec<_>>>()?;
    Ok((shape, data))
}

/// PyTorch `Linear.weight` (out, in) -> our (in, out).
fn transpose(shape: &[usize], w: &[f32]) -> Vec<f32> {
    let (out, inp) = (shape[0], shape[1]);
    let mut t = vec![0.0; w.len()];
    for o in 0..out {
        for i in 0..inp {
            t[i * out + o] = w[o * inp + i];
        }
    }
    t
}

/// Maps a PyTorch-named parameter set (`pi.0.weight`, `q1.2.bias`, ...) onto our tensors of
/// the network `prefix` (`actor` / `critic` or their targets) with an optional `suffix` (Adam
/// moments): `pi.l` -> `{actor}.l`, and `q1.l`, `q2.l` stacked -> `{critic}.l`.
fn ours(
    torch: &Value,
    actor: &str,
    critic: &str,
    suffix: &str,
    layers: usize,
) -> Result<BTreeMap<String, Vec<f32>>> {
    let mut out = BTreeMap::new();
    for l in 0..layers {
        let get = |k: String| data(&torch[&k]).with_context(|| k.clone());
        let (ws, w) = get(format!("pi.{l}.weight"))?;
        out.insert(format!("{actor}.{l}.weight{suffix}"), transpose(&ws, &w));
        out.insert(
            format!("{actor}.{l}.bias{suffix}"),
            get(format!("pi.{l}.bias"))?.1,
        );
        let (s1, w1) = get(format!("q1.{l}.weight"))?;
        let (s2, w2) = get(format!("q2.{l}.weight"))?;
        let mut w = transpose(&s1, &w1);
        w.extend(transpose(&s2, &w2));
        out.insert(format!("{critic}.{l}.weight{suffix}"), w);
        let mut b = get(format!("q1.{l}.bias"))?.1;
        b.extend(get(format!("q2.{l}.bias"))?.1);
        out.insert(format!("{critic}.{l}.bias{suffix}"), b);
    }
    Ok(out)
}

/// Largest error relative to the reference tensor's scale.
fn rel_err(ours: &[f32], theirs: &[f32]) -> f32 {
    let scale = theirs
        .iter()
        .fold(0.0_f32, |m, v| m.max(v.abs()))
        .max(f32::MIN_POSITIVE);
    ours.iter()
        .zip(theirs)
        .fold(0.0_f32, |m, (a, b)| m.max((a - b).abs()))
        / scale
}

fn check_all(
    td3: &Td3,
    expected: &BTreeMap<String, Vec<f32>>,
    what: &str,
    worst: &mut f32,
) -> Result<()> {
    for (name, theirs) in expected {
        let mine = td3.tensor(name)?;
        ensure!(
            mine.len() == theirs.len(),
            "{what}: {name}: {} vs {} values",
            mine.len(),
            theirs.len()
        );
        let err = rel_err(&mine, theirs);
        *worst = worst.max(err);
        ensure!(
            err <= TOL,
            "{what}: {name}: error {err:e} relative to scale exceeds {TOL:e}"
        );
    }
    Ok(())
}

#[test]
fn two_updates_match_pytorch() -> Result<()> {
    let fix: Value = serde_json::from_str(FIXTURE)?;
    let c = &fix["config"];
    let hidden: Vec<usize> = serde_json::from_value(c["hidden_sizes"].clone())?;
    let layers = hidden.len() + 1;
    let num = |k: &str| c[k].as_f64().with_context(|| k.to_string());
    let cfg = Td3Config {
        hidden_sizes: hidden,
        action_limit: num("action_limit")? as f32,
        gamma: num("gamma")? as f32,
        polyak: num("polyak")?,
        pi_lr: num("lr")?,
        q_lr: num("lr")?,
        target_noise: num("target_noise")? as f32,
        noise_clip: num("noise_clip")? as f32,
        policy_delay: c["policy_delay"].as_u64().context("policy_delay")?,
        batch_size: 8,
        ..Td3Config::default()
    };
    let obs_dim = c["obs_dim"].as_u64().context("obs_dim")? as usize;
    let act_dim = c["act_dim"].as_u64().context("act_dim")? as usize;
    let mut td3 = Td3::new(obs_dim, act_dim, &cfg, 0)?;

    // Online and target networks start equal (deepcopy in PyTorch).
    let initial = ours(&fix["initial"], "actor", "critic", "", layers)?;
    for (name, v) in &initial {
        td3.set_tensor(name, v)?;
        td3.set_tensor(
            &name
                .replacen("actor", "actor_target", 1)
                .replacen("critic", "critic_target", 1),
            v,
        )?;
    }

    let mut worst = 0.0_f32;
    let updates = fix["updates"].as_array().context("updates")?;
    ensure!(updates.len() == 2, "fixture has {} updates", updates.len());
    for (k, u) in updates.iter().enumerate() {
        let b = &u["batch"];
        let batch = Batch {
            obs: data(&b["obs"])?.1,
            act: data(&b["act"])?.1,
            rew: data(&b["rew"])?.1,
            next_obs: data(&b["obs2"])?.1,
            done: data(&b["done"])?.1,
        };
        let stats = td3.update_with_noise(&batch, &data(&u["noise"])?.1)?;
        let what = format!("update {k}");

        let critic_loss = u["critic_loss"].as_f64().context("critic_loss")? as f32;
        let err = (stats.critic_loss - critic_loss).abs() / critic_loss.abs();
        worst = worst.max(err);
        ensure!(
            err <= TOL,
            "{what}: critic loss {} vs {critic_loss}",
            stats.critic_loss
        );
        match (stats.actor_loss, u["actor_loss"].as_f64()) {
            (Some(ours), Some(theirs)) => {
                let theirs = theirs as f32;
                let err = (ours - theirs).abs() / theirs.abs();
                worst = worst.max(err);
                ensure!(err <= TOL, "{what}: actor loss {ours} vs {theirs}");
            }
            (None, None) => {}
            (ours, theirs) => bail!("{what}: actor loss {ours:?} vs {theirs:?}"),
        }

        check_all(
            &td3,
            &ours(&u["online"], "actor", "critic", "", layers)?,
            &what,
            &mut worst,
        )?;
        check_all(
            &td3,
            &ours(&u["target"], "actor_target", "critic_target", "", layers)?,
            &what,
            &mut worst,
        )?;
        check_all(
            &td3,
            &ours(&u["exp_avg"], "actor", "critic", ".exp_avg", layers)?,
            &what,
            &mut worst,
        )?;
        check_all(
            &td3,
            &ours(&u["exp_avg_sq"], "actor", "critic", ".exp_avg_sq", layers)?,
            &what,
            &mut worst,
        )?;
        let steps = &u["adam_steps"];
        ensure!(
            td3.adam_steps()
                == (
                    steps["pi"].as_u64().context("pi")?,
                    steps["q"].as_u64().context("q")?
                ),
            "{what}: adam steps {:?}",
            td3.adam_steps()
        );
    }
    eprintln!("largest error relative to tensor scale: {worst:e} (tolerance {TOL:e})");
    Ok(())
}
