//! TD3 (Fujimoto et al. 2018) as Spinning Up implements it: deterministic tanh policy, twin Q
//! networks with clipped double-Q targets, target policy smoothing, delayed policy and target
//! updates, Polyak-averaged target networks, Adam.

use std::collections::HashMap;
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::error::{AgentError, Result, check_len};
use crate::low::adam::Adam;
use crate::low::mlp::{Groups, Head, Mlp};
use crate::low::replay::Batch;
use crate::low::td3_config::Td3Config;
use crate::low::tensor::{Kernel, from_vec, read, to_vec, vectorized, write};
use crate::persist::{Data, TensorFile, replace_file, rng_from_meta, rng_to_meta, tensor_bytes};

/// What one [`Td3::update`] measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateStats {
    /// `mean((Q1 - y)^2) + mean((Q2 - y)^2)` before the step.
    pub critic_loss: f32,
    /// `-mean(Q1(s, pi(s)))` before the policy step, on updates that step the policy.
    pub actor_loss: Option<f32>,
    /// Mean of Q1 over the batch (Spinning Up's `Q1Vals`).
    pub q1_mean: f32,
    /// Mean of Q2 over the batch (Spinning Up's `Q2Vals`).
    pub q2_mean: f32,
}

/// A TD3 learner: policy, twin critics, their targets and optimisers.
///
/// Weights are stored `(in, out)` per layer (PyTorch's `Linear.weight` transposed); the twin
/// critics are stacked as `(2, in, out)`. Everything is seeded: the same seed and config give
/// bit-identical weights after the same updates.
#[derive(Debug)]
pub struct Td3 {
    cfg: Td3Config,
    obs_dim: usize,
    act_dim: usize,
    seed: u64,
    actor: Mlp,
    actor_target: Mlp,
    critic: Mlp,
    critic_target: Mlp,
    actor_opt: Adam,
    critic_opt: Adam,
    updates: u64,
    noise_rng: ChaCha8Rng,
}

const FORMAT: &str = "hrl-agent/td3-v1";
const NETS: [&str; 4] = ["actor", "actor_target", "critic", "critic_target"];
const MOMENTS: [&str; 2] = ["exp_avg", "exp_avg_sq"];

/// Concatenates rows of `a` (width `wa`) and `b` (width `wb`): PyTorch's `cat([a, b], -1)`.
fn cat_rows(a: &[f32], wa: usize, b: &[f32], wb: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(a.len() + b.len());
    for (ra, rb) in a.chunks_exact(wa).zip(b.chunks_exact(wb)) {
        out.extend_from_slice(ra);
        out.extend_from_slice(rb);
    }
    out
}

/// `t = keep * t + take * o`, element-wise.
struct Polyak<'a> {
    t: &'a mut [f32],
    o: &'a [f32],
    keep: f32,
    take: f32,
}

impl Kernel for Polyak<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        for (t, &o) in self.t.iter_mut().zip(self.o) {
            *t = *t * self.keep + self.take * o;
        }
    }
}

/// `target = polyak * target + (1 - polyak) * online`, in place, as
/// `p_targ.mul_(polyak); p_targ.add_((1 - polyak) * p)`.
fn polyak_update(target: &Mlp, online: &Mlp, polyak: f64) -> Result<()> {
    let keep = polyak as f32;
    let take = (1.0 - polyak) as f32;
    for (t, o) in target
        .weights
        .iter()
        .chain(&target.biases)
        .zip(online.weights.iter().chain(&online.biases))
    {
        read(o, |o| write(t, |t| vectorized(Polyak { t, o, keep, take })))??;
    }
    Ok(())
}

/// Logs once per process when candle's matmuls would use rayon: with more than one thread each
/// small matmul of an update pays ~35 µs of thread hand-off (measured here), several times the
/// arithmetic.
fn warn_unless_single_threaded() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let threads = std::env::var("RAYON_NUM_THREADS").ok();
        if threads.as_deref() != Some("1") {
            tracing::warn!(
                RAYON_NUM_THREADS = threads.as_deref().unwrap_or("unset"),
                "TD3 updates run several times slower unless the process starts with RAYON_NUM_THREADS=1"
            );
        }
    });
}

impl Td3 {
    /// A fresh learner for `obs_dim`-dimensional observations and `act_dim`-dimensional actions.
    /// Initial weights come from a ChaCha8 RNG seeded with `seed` (policy first, then the twin
    /// critics); the targets start as copies.
    pub fn new(obs_dim: usize, act_dim: usize, cfg: &Td3Config, seed: u64) -> Result<Self> {
        cfg.validate()?;
        warn_unless_single_threaded();
        for (field, v) in [("obs_dim", obs_dim), ("act_dim", act_dim)] {
            if v == 0 {
                return Err(AgentError::BadInput {
                    field,
                    expected: "a positive size".into(),
                    got: "0".into(),
                });
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut actor_sizes = vec![obs_dim];
        actor_sizes.extend(&cfg.hidden_sizes);
        actor_sizes.push(act_dim);
        let mut critic_sizes = vec![obs_dim + act_dim];
        critic_sizes.extend(&cfg.hidden_sizes);
        critic_sizes.push(1);
        let head = Head::Tanh {
            scale: cfg.action_limit,
        };
        let actor = Mlp::new(1, &actor_sizes, head, &mut rng)?;
        let critic = Mlp::new(2, &critic_sizes, Head::Identity, &mut rng)?;
        let (b1, b2, eps) = (cfg.adam_beta1, cfg.adam_beta2, cfg.adam_eps);
        let mut noise_rng = ChaCha8Rng::seed_from_u64(seed);
        noise_rng.set_stream(1);
        Ok(Self {
            actor_target: actor.deep_copy()?,
            critic_target: critic.deep_copy()?,
            actor_opt: Adam::new(cfg.pi_lr, b1, b2, eps, &actor)?,
            critic_opt: Adam::new(cfg.q_lr, b1, b2, eps, &critic)?,
            actor,
            critic,
            cfg: cfg.clone(),
            obs_dim,
            act_dim,
            seed,
            updates: 0,
            noise_rng,
        })
    }

    /// The configuration this learner was built with.
    pub fn config(&self) -> &Td3Config {
        &self.cfg
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action width.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// The seed the learner was created with.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Updates done so far (critic steps; the policy stepped on every `policy_delay`-th,
    /// starting with the first).
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The deterministic policy action `action_limit * tanh(...)` for one observation.
    pub fn act(&self, obs: &[f32]) -> Result<Vec<f32>> {
        check_len("obs", self.obs_dim, obs.len())?;
        self.act_batch(obs)
    }

    /// Policy actions for `n` observations given row-major (`n * obs_dim` values); returns
    /// `n * act_dim` values.
    pub fn act_batch(&self, obs: &[f32]) -> Result<Vec<f32>> {
        if obs.is_empty() || !obs.len().is_multiple_of(self.obs_dim) {
            return Err(AgentError::BadInput {
                field: "obs",
                expected: format!("a positive multiple of obs_dim = {} values", self.obs_dim),
                got: obs.len().to_string(),
            });
        }
        let x = from_vec(obs.to_vec(), &[obs.len() / self.obs_dim, self.obs_dim])?;
        to_vec(&self.actor.forward(&x, Groups::All)?.out)
    }

    /// One TD3 update on `batch`: a critic step, and on every `policy_delay`-th update (the
    /// first included) a policy step followed by the Polyak update of both targets. The target
    /// smoothing noise is drawn from the learner's own seeded RNG.
    pub fn update(&mut self, batch: &Batch) -> Result<UpdateStats> {
        batch.validate(self.obs_dim, self.act_dim)?;
        let noise: Vec<f32> = (0..batch.len() * self.act_dim)
            .map(|_| self.noise_rng.sample::<f32, _>(StandardNormal))
            .collect();
        self.update_with_noise(batch, &noise)
    }

    /// [`Td3::update`] with the target-smoothing draws supplied: `noise` holds
    /// `batch.len() * act_dim` standard-normal values, which are scaled by `target_noise` and
    /// clipped to `noise_clip` here. For reference tests against other implementations.
    pub fn update_with_noise(&mut self, batch: &Batch, noise: &[f32]) -> Result<UpdateStats> {
        let (o, a) = (self.obs_dim, self.act_dim);
        batch.validate(o, a)?;
        let b = batch.len();
        check_len("noise", b * a, noise.len())?;
        let cfg = &self.cfg;
        let (limit, clip, sigma, gamma) = (
            cfg.action_limit,
            cfg.noise_clip,
            cfg.target_noise,
            cfg.gamma,
        );

        // Bootstrap target y = r + gamma (1 - d) min(Q1', Q2')(s', clip(pi'(s') + eps)).
        let next_obs = from_vec(batch.next_obs.clone(), &[b, o])?;
        let pi_next = self.actor_target.forward(&next_obs, Groups::All)?;
        let x_next = read(&pi_next.out, |pi| {
            let a2: Vec<f32> = pi
                .iter()
                .zip(noise)
                .map(|(&p, &z)| (p + (z * sigma).clamp(-clip, clip)).clamp(-limit, limit))
                .collect();
            cat_rows(&batch.next_obs, o, &a2, a)
        })?;
        let q_next = self
            .critic_target
            .forward(&from_vec(x_next, &[b, o + a])?, Groups::All)?;
        let y: Vec<f32> = read(&q_next.out, |q| {
            (0..b)
                .map(|r| batch.rew[r] + (gamma * (1.0 - batch.done[r])) * q[r].min(q[b + r]))
                .collect()
        })?;

        // Critic step on mean((Q1 - y)^2) + mean((Q2 - y)^2).
        let x = from_vec(cat_rows(&batch.obs, o, &batch.act, a), &[b, o + a])?;
        let q = self.critic.forward(&x, Groups::All)?;
        let inv_b = 1.0 / b as f32;
        let (critic_loss, q1_mean, q2_mean, dq) = read(&q.out, |q| {
            let mut dq = Vec::with_capacity(2 * b);
            let mut loss = 0.0;
            for g in 0..2 {
                let mut sq = 0.0_f32;
                for r in 0..b {
                    let diff = q[g * b + r] - y[r];
                    sq += diff * diff;
                    dq.push(inv_b * (2.0 * diff));
                }
                loss += sq / b as f32;
            }
            let mean = |g: usize| q[g * b..(g + 1) * b].iter().sum::<f32>() / b as f32;
            (loss, mean(0), mean(1), dq)
        })?;
        let (grads, _) = self.critic.backward(&q, dq, true, None)?;
        let grads =
            grads.ok_or_else(|| candle_core::Error::Msg("critic gradients missing".into()))?;
        self.critic_opt.step(&self.critic, &grads)?;

        let mut actor_loss = None;
        if self.updates.is_multiple_of(self.cfg.policy_delay) {
            // Policy step on -mean(Q1(s, pi(s))) through the just-updated critic, whose own
            // parameters are left alone (Spinning Up freezes them for this step).
            let obs = from_vec(batch.obs.clone(), &[b, o])?;
            let pi = self.actor.forward(&obs, Groups::All)?;
            let x_pi = read(&pi.out, |p| cat_rows(&batch.obs, o, p, a))?;
            let q1 = self
                .critic
                .forward(&from_vec(x_pi, &[b, o + a])?, Groups::One(0))?;
            actor_loss = Some(read(&q1.out, |q| -(q.iter().sum::<f32>() / b as f32))?);
            let (_, d_act) =
                self.critic
                    .backward(&q1, vec![-1.0 / b as f32; b], false, Some((o, a)))?;
            let d_act =
                d_act.ok_or_else(|| candle_core::Error::Msg("action gradient missing".into()))?;
            let (grads, _) = self.actor.backward(&pi, to_vec(&d_act)?, true, None)?;
            let grads =
                grads.ok_or_else(|| candle_core::Error::Msg("policy gradients missing".into()))?;
            self.actor_opt.step(&self.actor, &grads)?;
            polyak_update(&self.actor_target, &self.actor, self.cfg.polyak)?;
            polyak_update(&self.critic_target, &self.critic, self.cfg.polyak)?;
        }
        self.updates += 1;
        Ok(UpdateStats {
            critic_loss,
            actor_loss,
            q1_mean,
            q2_mean,
        })
    }

    fn net(&self, name: &str) -> Option<&Mlp> {
        match name {
            "actor" => Some(&self.actor),
            "actor_target" => Some(&self.actor_target),
            "critic" => Some(&self.critic),
            "critic_target" => Some(&self.critic_target),
            _ => None,
        }
    }

    /// Names of every state tensor, as [`Td3::tensor`] and checkpoints know them:
    /// `{actor,actor_target,critic,critic_target}.{layer}.{weight,bias}` and, for the two
    /// optimised networks, `{actor,critic}.{layer}.{weight,bias}.{exp_avg,exp_avg_sq}`.
    pub fn tensor_names(&self) -> Vec<String> {
        let mut names = Vec::new();
        for net in NETS {
            if let Some(m) = self.net(net) {
                names.extend(m.named(net).into_iter().map(|(n, _)| n));
            }
        }
        for net in ["actor", "critic"] {
            if let Some(m) = self.net(net) {
                for (n, _) in m.named(net) {
                    names.extend(MOMENTS.iter().map(|s| format!("{n}.{s}")));
                }
            }
        }
        names
    }

    /// Locates a named tensor: (net, parameter index, moment index or None).
    fn locate(&self, name: &str) -> Result<(&'static str, usize, Option<usize>)> {
        let unknown = || AgentError::BadInput {
            field: "name",
            expected: "a name from Td3::tensor_names".into(),
            got: name.to_string(),
        };
        let (base, moment) = match MOMENTS
            .iter()
            .position(|s| name.ends_with(&format!(".{s}")))
        {
            // ".exp_avg_sq" also ends with "_sq", never with ".exp_avg": positions are exact.
            Some(k) => (&name[..name.len() - MOMENTS[k].len() - 1], Some(k)),
            None => (name, None),
        };
        let net = NETS
            .into_iter()
            .find(|n| base.split('.').next() == Some(*n))
            .ok_or_else(unknown)?;
        if moment.is_some() && !matches!(net, "actor" | "critic") {
            return Err(unknown());
        }
        let m = self.net(net).ok_or_else(unknown)?;
        let idx = m
            .named(net)
            .iter()
            .position(|(n, _)| n == base)
            .ok_or_else(unknown)?;
        Ok((net, idx, moment))
    }

    /// The shape of a named tensor.
    pub fn tensor_shape(&self, name: &str) -> Result<Vec<usize>> {
        let (net, idx, _) = self.locate(name)?;
        let m = self
            .net(net)
            .ok_or_else(|| candle_core::Error::Msg("net".into()))?;
        Ok(m.named(net)[idx].1.dims().to_vec())
    }

    /// A copy of a named tensor's data (row-major; see [`Td3::tensor_names`]).
    pub fn tensor(&self, name: &str) -> Result<Vec<f32>> {
        let (net, idx, moment) = self.locate(name)?;
        let opt = |net| {
            if net == "actor" {
                &self.actor_opt
            } else {
                &self.critic_opt
            }
        };
        match moment {
            Some(0) => Ok(opt(net).m[idx].clone()),
            Some(_) => Ok(opt(net).v[idx].clone()),
            None => {
                let m = self
                    .net(net)
                    .ok_or_else(|| candle_core::Error::Msg("net".into()))?;
                to_vec(m.named(net)[idx].1)
            }
        }
    }

    /// Overwrites a named tensor's data; `data` must have the tensor's element count.
    pub fn set_tensor(&mut self, name: &str, data: &[f32]) -> Result<()> {
        let (net, idx, moment) = self.locate(name)?;
        let n: usize = self.tensor_shape(name)?.iter().product();
        check_len("data", n, data.len())?;
        let opt = if net == "actor" {
            &mut self.actor_opt
        } else {
            &mut self.critic_opt
        };
        match moment {
            Some(0) => opt.m[idx].copy_from_slice(data),
            Some(_) => opt.v[idx].copy_from_slice(data),
            None => {
                let m = self
                    .net(net)
                    .ok_or_else(|| candle_core::Error::Msg("net".into()))?;
                write(m.named(net)[idx].1, |t| t.copy_from_slice(data))?;
            }
        }
        Ok(())
    }

    /// Adam step counts (policy, critics), PyTorch's `state["step"]`.
    pub fn adam_steps(&self) -> (u64, u64) {
        (self.actor_opt.step, self.critic_opt.step)
    }

    /// Writes weights, targets, Adam moments, step counters, config and the noise RNG's state
    /// to a safetensors file, atomically. [`Td3::load`] restores it bit-exactly.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let names = self.tensor_names();
        let data = names
            .iter()
            .map(|n| self.tensor(n))
            .collect::<Result<Vec<_>>>()?;
        let shapes = names
            .iter()
            .map(|n| self.tensor_shape(n))
            .collect::<Result<Vec<_>>>()?;
        let tensors: Vec<(String, Vec<usize>, Data<'_>)> = names
            .into_iter()
            .zip(shapes)
            .zip(&data)
            .map(|((n, s), d)| (n, s, Data::F32(d)))
            .collect();
        let mut meta = HashMap::new();
        let config = serde_json::to_string(&self.cfg)
            .map_err(|e| candle_core::Error::Msg(format!("config to json: {e}")))?;
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert("config".to_string(), config);
        meta.insert("obs_dim".to_string(), self.obs_dim.to_string());
        meta.insert("act_dim".to_string(), self.act_dim.to_string());
        meta.insert("seed".to_string(), self.seed.to_string());
        meta.insert("updates".to_string(), self.updates.to_string());
        meta.insert(
            "actor_adam_step".to_string(),
            self.actor_opt.step.to_string(),
        );
        meta.insert(
            "critic_adam_step".to_string(),
            self.critic_opt.step.to_string(),
        );
        rng_to_meta(&self.noise_rng, &mut meta, "noise_rng");
        let path = path.as_ref();
        replace_file(path, &tensor_bytes(path, &tensors, meta)?)
    }

    /// Reads a learner written by [`Td3::save`].
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let ck = TensorFile::read(path.as_ref())?;
        ck.expect_format(FORMAT)?;
        let cfg: Td3Config = serde_json::from_str(ck.meta_str("config")?)
            .map_err(|e| ck.error(format!("metadata `config`: {e}")))?;
        let mut td3 = Self::new(
            ck.meta_parse("obs_dim")?,
            ck.meta_parse("act_dim")?,
            &cfg,
            ck.meta_parse("seed")?,
        )?;
        for name in td3.tensor_names() {
            let shape = td3.tensor_shape(&name)?;
            let data = ck.f32_data(&name, Some(&shape))?;
            td3.set_tensor(&name, &data)?;
        }
        td3.updates = ck.meta_parse("updates")?;
        td3.actor_opt.step = ck.meta_parse("actor_adam_step")?;
        td3.critic_opt.step = ck.meta_parse("critic_adam_step")?;
        td3.noise_rng = rng_from_meta(ck.meta(), "noise_rng").map_err(|e| ck.error(e))?;
        Ok(td3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::low::replay::ReplayBuffer;

    fn small() -> Td3Config {
        Td3Config {
            hidden_sizes: vec![16, 16],
            batch_size: 32,
            ..Td3Config::default()
        }
    }

    fn buffer(seed: u64) -> ReplayBuffer {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut rb = ReplayBuffer::new(6, 2, 500, seed).expect("buffer");
        for i in 0..300 {
            let o: Vec<f32> = (0..6).map(|_| rng.random_range(-1.0..1.0)).collect();
            let a: Vec<f32> = (0..2).map(|_| rng.random_range(-1.0..1.0)).collect();
            let o2: Vec<f32> = (0..6).map(|_| rng.random_range(-1.0..1.0)).collect();
            rb.push(&o, &a, o[0] - a[1], &o2, i % 50 == 49)
                .expect("push");
        }
        rb
    }

    fn train(td3: &mut Td3, rb: &mut ReplayBuffer, n: usize) -> Vec<UpdateStats> {
        (0..n)
            .map(|_| {
                let batch = rb.sample(td3.config().batch_size).expect("sample");
                td3.update(&batch).expect("update")
            })
            .collect()
    }

    fn all_tensors(td3: &Td3) -> Vec<(String, Vec<u32>)> {
        td3.tensor_names()
            .into_iter()
            .map(|n| {
                let bits = td3
                    .tensor(&n)
                    .expect("tensor")
                    .iter()
                    .map(|v| v.to_bits())
                    .collect();
                (n, bits)
            })
            .collect()
    }

    #[test]
    fn same_seed_gives_bit_identical_training_and_another_seed_does_not() {
        let run = |seed| {
            let mut td3 = Td3::new(6, 2, &small(), seed).expect("td3");
            let mut rb = buffer(1);
            let stats = train(&mut td3, &mut rb, 20);
            (all_tensors(&td3), stats)
        };
        let (a, sa) = run(3);
        let (b, sb) = run(3);
        assert_eq!(a, b);
        assert_eq!(sa, sb);
        assert!(sa.iter().step_by(2).all(|s| s.actor_loss.is_some()));
        assert!(sa.iter().skip(1).step_by(2).all(|s| s.actor_loss.is_none()));
        let (c, _) = run(4);
        assert_ne!(a, c);
    }

    #[test]
    fn initialisation_follows_pytorch_linear_bounds_and_targets_start_equal() {
        let td3 = Td3::new(6, 2, &small(), 0).expect("td3");
        let w = td3.tensor("critic.0.weight").expect("w");
        assert_eq!(
            td3.tensor_shape("critic.0.weight").expect("shape"),
            vec![2, 8, 16]
        );
        let bound = 1.0 / 8.0_f32.sqrt();
        assert!(w.iter().all(|v| v.abs() <= bound));
        assert!(w.iter().any(|v| v.abs() > 0.9 * bound));
        assert_eq!(
            td3.tensor("actor.2.bias").expect("b"),
            td3.tensor("actor_target.2.bias").expect("t")
        );
        let a = td3.act(&[0.1; 6]).expect("act");
        assert_eq!(a.len(), 2);
        assert!(a.iter().all(|v| v.abs() < 1.0));
        assert_eq!(td3.act_batch(&[0.1; 12]).expect("batch")[..2], a[..]);
    }

    #[test]
    fn save_and_load_restore_everything_bit_exactly() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("td3.safetensors");
        let mut td3 = Td3::new(6, 2, &small(), 9).expect("td3");
        let mut rb = buffer(2);
        train(&mut td3, &mut rb, 7);
        td3.save(&path).expect("save");
        let mut back = Td3::load(&path).expect("load");
        assert_eq!(all_tensors(&back), all_tensors(&td3));
        assert_eq!(back.updates(), 7);
        assert_eq!(back.adam_steps(), td3.adam_steps());
        assert_eq!(back.config(), td3.config());
        // Training continues identically: the noise RNG and the policy-delay phase were saved.
        let mut rb2 = rb.clone();
        let s1 = train(&mut td3, &mut rb, 5);
        let s2 = train(&mut back, &mut rb2, 5);
        assert_eq!(s1, s2);
        assert_eq!(all_tensors(&back), all_tensors(&td3));
        assert!(
            std::fs::read_dir(dir.path()).expect("dir").count() == 1,
            "temporary file left behind"
        );
    }

    #[test]
    fn bad_inputs_are_errors_naming_the_field() {
        let mut td3 = Td3::new(6, 2, &small(), 0).expect("td3");
        let err = td3.act(&[0.0; 5]).expect_err("short obs");
        assert!(err.to_string().contains("`obs`"), "{err}");
        let mut batch = buffer(0).sample(4).expect("sample");
        batch.done.pop();
        let err = td3.update(&batch).expect_err("short done");
        assert!(err.to_string().contains("batch.done"), "{err}");
        let batch = buffer(0).sample(4).expect("sample");
        let err = td3
            .update_with_noise(&batch, &[0.0; 3])
            .expect_err("short noise");
        assert!(err.to_string().contains("noise"), "{err}");
        assert!(td3.tensor("actor_target.0.weight.exp_avg").is_err());
        assert!(td3.set_tensor("actor.0.bias", &[0.0; 3]).is_err());
        let cfg = Td3Config {
            noise_clip: f32::NAN,
            ..small()
        };
        let err = Td3::new(6, 2, &cfg, 0).expect_err("nan");
        assert!(err.to_string().contains("noise_clip"), "{err}");
    }

    #[test]
    fn critic_loss_falls_on_a_fixed_batch() {
        let mut td3 = Td3::new(6, 2, &small(), 5).expect("td3");
        let batch = buffer(3).sample(64).expect("sample");
        let first = td3.update(&batch).expect("update").critic_loss;
        let mut last = first;
        for _ in 0..200 {
            last = td3.update(&batch).expect("update").critic_loss;
        }
        assert!(last < 0.5 * first, "critic loss {first} -> {last}");
    }
}
