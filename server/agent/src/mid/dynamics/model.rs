//! One behaviour's dynamics model: its network, normalisation, training and prediction.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::*;
use crate::error::{AgentError, Result};
use crate::low::adam::Adam;
use crate::low::mlp::{Groups, Head, Mlp};
use crate::low::tensor::{from_vec, read, to_vec, write};

/// A parameter as [`DynamicsModel::parameters`] lists it: name, shape, row-major data.
pub type NamedTensor = (String, Vec<usize>, Vec<f32>);

/// What training a [`DynamicsModel`] measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DynamicsReport {
    /// States in the recording.
    pub states: usize,
    /// Segments in the recording.
    pub segments: usize,
    /// Pairs `(s_t, s_{t+L})` trained on.
    pub train_pairs: usize,
    /// Pairs held out (the end of the recording).
    pub heldout_pairs: usize,
    /// Gradient steps taken.
    pub updates: usize,
    /// Mean training loss (MSE on standardised targets, all s^m dims) of each epoch.
    pub loss_curve: Vec<f64>,
    /// Mean x-y change over L steps in the training pairs (world frame), metres.
    pub mean_xy_change: [f64; 2],
    /// Mean held-out x-y prediction error `||Δxy_pred - Δxy||` over L steps, metres.
    pub heldout_xy_error_mean: Option<f64>,
    /// 95th percentile of the held-out x-y prediction error, metres.
    pub heldout_xy_error_p95: Option<f64>,
    /// Mean held-out x-y error of predicting the training mean change everywhere (in the
    /// model's frame): what the network has to beat to have learnt anything from the state.
    pub heldout_xy_baseline_mean: Option<f64>,
}

/// The behaviour dynamics model `f^i`: s^m (the configured dims) -> change of s^m over L steps.
#[derive(Debug)]
pub struct DynamicsModel {
    pub(super) name: String,
    pub(super) cfg: DynamicsConfig,
    pub(super) seed: u64,
    pub(super) net: Mlp,
    pub(super) in_mean: Vec<f32>,
    pub(super) in_std: Vec<f32>,
    pub(super) out_mean: Vec<f32>,
    pub(super) out_std: Vec<f32>,
    pub(super) report: DynamicsReport,
}

/// Yaw (heading about world z) of a quaternion (w, x, y, z).
pub(super) fn yaw_of(q: &[f64]) -> f64 {
    let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Hamilton product `a ⊗ b` of quaternions (w, x, y, z).
pub(super) fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [w1, x1, y1, z1] = a;
    let [w2, x2, y2, z2] = b;
    [
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ]
}

pub(super) fn quat(s: &[f64]) -> [f64; 4] {
    [s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3]]
}

/// The heading frame of a state: its yaw's cosine and sine.
#[derive(Clone, Copy)]
pub(super) struct Heading {
    c: f64,
    s: f64,
    /// The yaw rotation as a quaternion, `(cos ψ/2, 0, 0, sin ψ/2)`.
    q: [f64; 4],
}

impl Heading {
    pub(super) fn of(state: &[f64]) -> Self {
        let yaw = yaw_of(&state[QUAT..QUAT + 4]);
        let (hs, hc) = (yaw / 2.0).sin_cos();
        Self {
            c: yaw.cos(),
            s: yaw.sin(),
            q: [hc, 0.0, 0.0, hs],
        }
    }

    /// `state` expressed in this heading frame with origin `origin` (x-y rotated by -yaw,
    /// orientation relative to the yaw).
    pub(super) fn to_local(self, origin: &[f64], state: &[f64]) -> [f64; MID_DIM] {
        let (dx, dy) = (state[0] - origin[0], state[1] - origin[1]);
        let conj = [self.q[0], 0.0, 0.0, -self.q[3]];
        let q = quat_mul(conj, quat(state));
        [
            self.c * dx + self.s * dy,
            -self.s * dx + self.c * dy,
            state[2],
            q[0],
            q[1],
            q[2],
            q[3],
        ]
    }

    /// The inverse of [`Heading::to_local`].
    pub(super) fn to_world(self, origin: &[f64], local: &[f64]) -> [f64; MID_DIM] {
        let q = quat_mul(self.q, quat(local));
        [
            origin[0] + self.c * local[0] - self.s * local[1],
            origin[1] + self.s * local[0] + self.c * local[1],
            local[2],
            q[0],
            q[1],
            q[2],
            q[3],
        ]
    }
}

/// Scales the quaternion part of `s` back to unit length (predictions drift off it; the next
/// model in an MPC rollout should see an orientation, as in its training data).
pub(super) fn normalise_quat(s: &mut [f64]) {
    let n = s[QUAT..QUAT + 4].iter().map(|v| v * v).sum::<f64>().sqrt();
    if n > 1e-12 {
        for v in &mut s[QUAT..QUAT + 4] {
            *v /= n;
        }
    }
}

/// The network input of `state` (the configured dims, in the model's frame).
pub(super) fn input_of(cfg: &DynamicsConfig, state: &[f64], out: &mut Vec<f32>) {
    match cfg.translation_frame {
        TranslationFrame::World => out.extend(cfg.input_dims.iter().map(|&d| state[d] as f32)),
        TranslationFrame::Heading => {
            let local = Heading::of(state).to_local(state, state);
            out.extend(cfg.input_dims.iter().map(|&d| local[d] as f32));
        }
    }
}

/// The training target of the pair `(s, s_l)` in the model's frame.
pub(super) fn target_of(cfg: &DynamicsConfig, s: &[f64], s_l: &[f64]) -> [f64; MID_DIM] {
    let mut t = [0.0; MID_DIM];
    match cfg.translation_frame {
        TranslationFrame::World => {
            for (d, t) in t.iter_mut().enumerate() {
                *t = s_l[d] - s[d];
            }
        }
        TranslationFrame::Heading => {
            let h = Heading::of(s);
            let a = h.to_local(s, s);
            let b = h.to_local(s, s_l);
            for (d, t) in t.iter_mut().enumerate() {
                *t = b[d] - a[d];
            }
        }
    }
    t
}

/// The next state from `state` and a predicted change `delta` in the model's frame.
pub(super) fn apply_change(cfg: &DynamicsConfig, state: &[f64], delta: &[f32], out: &mut [f64]) {
    match cfg.translation_frame {
        TranslationFrame::World => {
            for (d, o) in out.iter_mut().enumerate() {
                *o = state[d] + f64::from(delta[d]);
            }
        }
        TranslationFrame::Heading => {
            let h = Heading::of(state);
            let mut local = h.to_local(state, state);
            for (d, l) in local.iter_mut().enumerate() {
                *l += f64::from(delta[d]);
            }
            out.copy_from_slice(&h.to_world(state, &local));
        }
    }
    normalise_quat(out);
}

pub(super) fn mean_std(rows: &[f64], width: usize, floor: f64) -> (Vec<f64>, Vec<f64>) {
    let n = (rows.len() / width) as f64;
    let mut mean = vec![0.0; width];
    for r in rows.chunks_exact(width) {
        for (m, &v) in mean.iter_mut().zip(r) {
            *m += v;
        }
    }
    mean.iter_mut().for_each(|m| *m /= n);
    let mut var = vec![0.0; width];
    for r in rows.chunks_exact(width) {
        for ((s, &v), &m) in var.iter_mut().zip(r).zip(&mean) {
            *s += (v - m) * (v - m);
        }
    }
    let std = var.iter().map(|s| (s / n).sqrt().max(floor)).collect();
    (mean, std)
}

pub(super) fn percentile(sorted: &[f64], p: f64) -> f64 {
    // Linear interpolation between closest ranks (numpy's default).
    let pos = p * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

pub(super) fn net_sizes(cfg: &DynamicsConfig) -> Vec<usize> {
    let mut sizes = vec![cfg.input_dims.len()];
    sizes.extend(&cfg.hidden_sizes);
    sizes.push(MID_DIM);
    sizes
}

impl DynamicsModel {
    /// Trains a model on `trajectory` (s^m states of behaviour `name`), seeded with `seed`.
    ///
    /// Pairs are `(s_t, s_{t+L})` within segments; the last [`DynamicsConfig::holdout_fraction`]
    /// of them (in time) is held out and measured in the returned model's
    /// [`report`](Self::report). Errors when the trajectory has too few pairs.
    pub fn train(
        name: &str,
        trajectory: &MidTrajectory,
        cfg: &DynamicsConfig,
        seed: u64,
    ) -> Result<Self> {
        Self::train_until(name, trajectory, cfg, seed, &|| false)
    }

    /// [`DynamicsModel::train`], asking `stop` before every minibatch update: once it says
    /// true, training ends with [`AgentError::Cancelled`] (a cancel waits for one update, not
    /// for every epoch).
    pub fn train_until(
        name: &str,
        trajectory: &MidTrajectory,
        cfg: &DynamicsConfig,
        seed: u64,
        stop: &dyn Fn() -> bool,
    ) -> Result<Self> {
        cfg.validate()?;
        if trajectory.dim() != MID_DIM {
            return Err(AgentError::BadInput {
                field: "trajectory.dim",
                expected: format!("{MID_DIM} (s^m: x y z qw qx qy qz)"),
                got: trajectory.dim().to_string(),
            });
        }
        let l = cfg.time_scale;
        let pairs = trajectory.pairs(l);
        let n_held = (pairs.len() as f64 * cfg.holdout_fraction).ceil() as usize;
        let gap = if n_held > 0 { l } else { 0 };
        let n_train = pairs.len().saturating_sub(n_held + gap);
        if n_train == 0 {
            return Err(AgentError::BadInput {
                field: "trajectory",
                expected: format!(
                    "enough states for training pairs {l} steps apart within segments, after \
                     holding out {:.0}%",
                    cfg.holdout_fraction * 100.0
                ),
                got: format!(
                    "{} states in {} segments, {} pairs",
                    trajectory.len(),
                    trajectory.segments(),
                    pairs.len()
                ),
            });
        }
        let (train, held) = (&pairs[..n_train], &pairs[pairs.len() - n_held..]);
        let in_dim = cfg.input_dims.len();

        // Inputs and targets of the training pairs, f64, then their standardisation.
        let mut xs = Vec::with_capacity(n_train * in_dim);
        let mut ys = Vec::with_capacity(n_train * MID_DIM);
        let mut buf = Vec::with_capacity(in_dim);
        let mut mean_xy = [0.0; 2];
        for &(t, tl) in train {
            let (s, sl) = (trajectory.state(t), trajectory.state(tl));
            buf.clear();
            input_of(cfg, s, &mut buf);
            xs.extend(buf.iter().map(|&v| f64::from(v)));
            ys.extend(target_of(cfg, s, sl));
            mean_xy[0] += sl[0] - s[0];
            mean_xy[1] += sl[1] - s[1];
        }
        mean_xy.iter_mut().for_each(|m| *m /= n_train as f64);
        let mut mean_target = [0.0_f32; MID_DIM];
        for (d, m) in mean_target.iter_mut().enumerate() {
            *m = (ys.iter().skip(d).step_by(MID_DIM).sum::<f64>() / n_train as f64) as f32;
        }
        let (in_mean, in_std, out_mean, out_std) = if cfg.normalize {
            let (im, is) = mean_std(&xs, in_dim, cfg.input_std_floor);
            let (om, os) = mean_std(&ys, MID_DIM, OUT_STD_FLOOR);
            (im, is, om, os)
        } else {
            (
                vec![0.0; in_dim],
                vec![1.0; in_dim],
                vec![0.0; MID_DIM],
                vec![1.0; MID_DIM],
            )
        };
        let to_f32 = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        let (in_mean, in_std, out_mean, out_std) = (
            to_f32(&in_mean),
            to_f32(&in_std),
            to_f32(&out_mean),
            to_f32(&out_std),
        );
        let xn: Vec<f32> = xs
            .chunks_exact(in_dim)
            .flat_map(|r| {
                r.iter()
                    .zip(&in_mean)
                    .zip(&in_std)
                    .map(|((&v, &m), &s)| (v as f32 - m) / s)
            })
            .collect();
        let yn: Vec<f32> = ys
            .chunks_exact(MID_DIM)
            .flat_map(|r| {
                r.iter()
                    .zip(&out_mean)
                    .zip(&out_std)
                    .map(|((&v, &m), &s)| (v as f32 - m) / s)
            })
            .collect();

        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let net = Mlp::new(1, &net_sizes(cfg), Head::Identity, &mut rng)?;
        let mut adam = Adam::new(cfg.lr, cfg.adam_beta1, cfg.adam_beta2, cfg.adam_eps, &net)?;
        let mut order: Vec<usize> = (0..n_train).collect();
        let mut loss_curve = Vec::with_capacity(cfg.epochs);
        let mut updates = 0;
        let mut bx = Vec::new();
        let mut by = Vec::new();
        for epoch in 0..cfg.epochs {
            order.shuffle(&mut rng);
            let mut loss_sum = 0.0;
            for chunk in order.chunks(cfg.batch_size) {
                if stop() {
                    return Err(AgentError::Cancelled);
                }
                let b = chunk.len();
                bx.clear();
                by.clear();
                for &i in chunk {
                    bx.extend_from_slice(&xn[i * in_dim..(i + 1) * in_dim]);
                    by.extend_from_slice(&yn[i * MID_DIM..(i + 1) * MID_DIM]);
                }
                let x = from_vec(bx.clone(), &[b, in_dim])?;
                let trace = net.forward(&x, Groups::All)?;
                // Loss: mean over the batch and the output dims of the squared error.
                let scale = 2.0 / (b * MID_DIM) as f32;
                let (loss, d_out) = read(&trace.out, |out| {
                    let mut sq = 0.0_f64;
                    let d: Vec<f32> = out
                        .iter()
                        .zip(&by)
                        .map(|(&o, &y)| {
                            let diff = o - y;
                            sq += f64::from(diff * diff);
                            scale * diff
                        })
                        .collect();
                    (sq / (b * MID_DIM) as f64, d)
                })?;
                if !loss.is_finite() {
                    return Err(AgentError::InvalidState(format!(
                        "dynamics training of `{name}` diverged in epoch {epoch}: loss {loss}"
                    )));
                }
                let (grads, _) = net.backward(&trace, d_out, true, None)?;
                let grads = grads
                    .ok_or_else(|| candle_core::Error::Msg("dynamics gradients missing".into()))?;
                adam.step(&net, &grads)?;
                loss_sum += loss * b as f64;
                updates += 1;
            }
            let epoch_loss = loss_sum / n_train as f64;
            tracing::debug!(name, epoch, loss = epoch_loss, "dynamics epoch");
            loss_curve.push(epoch_loss);
        }

        let mut model = Self {
            name: name.to_owned(),
            cfg: cfg.clone(),
            seed,
            net,
            in_mean,
            in_std,
            out_mean,
            out_std,
            report: DynamicsReport {
                states: trajectory.len(),
                segments: trajectory.segments(),
                train_pairs: n_train,
                heldout_pairs: n_held,
                updates,
                loss_curve,
                mean_xy_change: mean_xy,
                heldout_xy_error_mean: None,
                heldout_xy_error_p95: None,
                heldout_xy_baseline_mean: None,
            },
        };
        if !held.is_empty() {
            model.measure_heldout(trajectory, held, &mean_target)?;
        }
        tracing::info!(
            name,
            train_pairs = n_train,
            heldout_pairs = n_held,
            heldout_xy_error_mean = model.report.heldout_xy_error_mean,
            heldout_xy_error_p95 = model.report.heldout_xy_error_p95,
            "dynamics model trained"
        );
        Ok(model)
    }

    /// Fills the held-out part of the report, predicting through the same folded network the
    /// MPC uses.
    fn measure_heldout(
        &mut self,
        traj: &MidTrajectory,
        held: &[(usize, usize)],
        mean_target: &[f32; MID_DIM],
    ) -> Result<()> {
        let stacked = Stacked::new(std::slice::from_ref(self))?;
        let states: Vec<f64> = held
            .iter()
            .flat_map(|&(t, _)| traj.state(t).to_vec())
            .collect();
        let next = stacked.predict_all(&self.cfg, &states)?;
        // The constant-change baseline: the training mean change, in the model's frame.
        let mut errors = Vec::with_capacity(held.len());
        let mut baseline = 0.0;
        let mut base = [0.0; MID_DIM];
        for (i, &(t, tl)) in held.iter().enumerate() {
            let (s, sl) = (traj.state(t), traj.state(tl));
            let p = &next[i * MID_DIM..(i + 1) * MID_DIM];
            errors.push(((p[0] - sl[0]).powi(2) + (p[1] - sl[1]).powi(2)).sqrt());
            apply_change(&self.cfg, s, mean_target, &mut base);
            baseline += ((base[0] - sl[0]).powi(2) + (base[1] - sl[1]).powi(2)).sqrt();
        }
        let n = errors.len() as f64;
        let mean = errors.iter().sum::<f64>() / n;
        errors.sort_by(f64::total_cmp);
        self.report.heldout_xy_error_mean = Some(mean);
        self.report.heldout_xy_error_p95 = Some(percentile(&errors, 0.95));
        self.report.heldout_xy_baseline_mean = Some(baseline / n);
        Ok(())
    }

    /// A model that predicts the same change `delta` (all of s^m, in the model's frame) from
    /// every state: e.g. a behaviour's nominal `L * v`. A baseline, and hand-made models for
    /// tests. Its report records no training.
    pub fn constant(name: &str, delta: &[f64], cfg: &DynamicsConfig) -> Result<Self> {
        cfg.validate()?;
        if delta.len() != MID_DIM || delta.iter().any(|v| !v.is_finite()) {
            return Err(AgentError::BadInput {
                field: "delta",
                expected: format!("{MID_DIM} finite values (a change of s^m)"),
                got: format!("{delta:?}"),
            });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let net = Mlp::new(1, &net_sizes(cfg), Head::Identity, &mut rng)?;
        let last = net.layers() - 1;
        write(&net.weights[last], |w| w.fill(0.0))?;
        write(&net.biases[last], |b| b.fill(0.0))?;
        let in_dim = cfg.input_dims.len();
        Ok(Self {
            name: name.to_owned(),
            cfg: cfg.clone(),
            seed: 0,
            net,
            in_mean: vec![0.0; in_dim],
            in_std: vec![1.0; in_dim],
            out_mean: delta.iter().map(|&v| v as f32).collect(),
            out_std: vec![1.0; MID_DIM],
            report: DynamicsReport {
                states: 0,
                segments: 0,
                train_pairs: 0,
                heldout_pairs: 0,
                updates: 0,
                loss_curve: Vec::new(),
                mean_xy_change: [delta[0], delta[1]],
                heldout_xy_error_mean: None,
                heldout_xy_error_p95: None,
                heldout_xy_baseline_mean: None,
            },
        })
    }

    /// The behaviour's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The configuration it was trained with.
    pub fn config(&self) -> &DynamicsConfig {
        &self.cfg
    }

    /// The seed it was trained with.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// What training measured.
    pub fn report(&self) -> &DynamicsReport {
        &self.report
    }

    /// Predicted s^m after L steps of the behaviour from `mid` (quaternion renormalised).
    /// A convenience that stacks the network on every call; [`DynamicsSet`] is the fast path.
    pub fn predict(&self, mid: &[f64]) -> Result<Vec<f64>> {
        Stacked::new(std::slice::from_ref(self))?.predict_all(&self.cfg, mid)
    }

    /// Every parameter with its name and shape, for inspection and exact comparisons:
    /// `layer.{l}.weight` `(in, out)`, `layer.{l}.bias`, `in_mean`, `in_std`, `out_mean`,
    /// `out_std`.
    pub fn parameters(&self) -> Result<Vec<NamedTensor>> {
        let sizes = net_sizes(&self.cfg);
        let mut out = Vec::new();
        for l in 0..self.net.layers() {
            out.push((
                format!("layer.{l}.weight"),
                vec![sizes[l], sizes[l + 1]],
                to_vec(&self.net.weights[l])?,
            ));
            out.push((
                format!("layer.{l}.bias"),
                vec![sizes[l + 1]],
                to_vec(&self.net.biases[l])?,
            ));
        }
        for (name, v) in [
            ("in_mean", &self.in_mean),
            ("in_std", &self.in_std),
            ("out_mean", &self.out_mean),
            ("out_std", &self.out_std),
        ] {
            out.push((name.to_owned(), vec![v.len()], v.clone()));
        }
        Ok(out)
    }

    /// Weights and biases with the standardisation folded in: the first layer takes raw inputs
    /// (`W' = W / s_in`, `b' = b - (m_in / s_in) W`) and the last gives raw changes
    /// (`W' = W s_out`, `b' = b s_out + m_out`). Computed in f64, rounded once to f32.
    fn folded(&self) -> Result<Vec<(Vec<f32>, Vec<f32>)>> {
        let sizes = net_sizes(&self.cfg);
        let layers = self.net.layers();
        let mut out = Vec::with_capacity(layers);
        for l in 0..layers {
            let (n_in, n_out) = (sizes[l], sizes[l + 1]);
            let mut w: Vec<f64> = to_vec(&self.net.weights[l])?
                .into_iter()
                .map(f64::from)
                .collect();
            let mut b: Vec<f64> = to_vec(&self.net.biases[l])?
                .into_iter()
                .map(f64::from)
                .collect();
            if l == 0 {
                for i in 0..n_in {
                    let (m, s) = (f64::from(self.in_mean[i]), f64::from(self.in_std[i]));
                    for j in 0..n_out {
                        let wij = w[i * n_out + j];
                        b[j] -= m / s * wij;
                        w[i * n_out + j] = wij / s;
                    }
                }
            }
            if l + 1 == layers {
                for j in 0..n_out {
                    let (m, s) = (f64::from(self.out_mean[j]), f64::from(self.out_std[j]));
                    for i in 0..n_in {
                        w[i * n_out + j] *= s;
                    }
                    b[j] = b[j] * s + m;
                }
            }
            out.push((
                w.into_iter().map(|v| v as f32).collect(),
                b.into_iter().map(|v| v as f32).collect(),
            ));
        }
        Ok(out)
    }
}

/// Several models of the same shape stacked as `(models, in, out)` weights, evaluated on a
/// shared input with one batched matmul per layer.
#[derive(Debug)]
pub(super) struct Stacked {
    groups: usize,
    sizes: Vec<usize>,
    /// Layer `l`: `(groups, sizes[l], sizes[l + 1])`.
    weights: Vec<candle_core::Tensor>,
    /// Layer `l`: `groups * sizes[l + 1]` values.
    biases: Vec<Vec<f32>>,
}

impl Stacked {
    pub(super) fn new(models: &[DynamicsModel]) -> Result<Self> {
        let first = models.first().ok_or_else(|| AgentError::BadInput {
            field: "models",
            expected: "at least one dynamics model".into(),
            got: "0".into(),
        })?;
        let sizes = net_sizes(&first.cfg);
        let folded = models
            .iter()
            .map(DynamicsModel::folded)
            .collect::<Result<Vec<_>>>()?;
        let groups = models.len();
        let mut weights = Vec::with_capacity(sizes.len() - 1);
        let mut biases = Vec::with_capacity(sizes.len() - 1);
        for l in 0..sizes.len() - 1 {
            let w: Vec<f32> = folded.iter().flat_map(|f| f[l].0.iter().copied()).collect();
            let b: Vec<f32> = folded.iter().flat_map(|f| f[l].1.iter().copied()).collect();
            weights.push(from_vec(w, &[groups, sizes[l], sizes[l + 1]])?);
            biases.push(b);
        }
        Ok(Self {
            groups,
            sizes,
            weights,
            biases,
        })
    }

    /// Raw changes `(groups, m, MID_DIM)` of every model for `m` network inputs `(m, in)`.
    pub(super) fn forward(&self, x: Vec<f32>, m: usize) -> Result<Vec<f32>> {
        let (g, layers) = (self.groups, self.sizes.len() - 1);
        let x = from_vec(x, &[m, self.sizes[0]])?;
        let mut h = x.unsqueeze(0)?.broadcast_as((g, m, self.sizes[0]))?;
        for l in 0..layers {
            let z = h.matmul(&self.weights[l])?;
            let n = self.sizes[l + 1];
            let relu = l + 1 < layers;
            let bias = &self.biases[l];
            write(&z, |z| {
                for (zg, bg) in z.chunks_exact_mut(m * n).zip(bias.chunks_exact(n)) {
                    for row in zg.chunks_exact_mut(n) {
                        for (v, &b) in row.iter_mut().zip(bg) {
                            let y = *v + b;
                            *v = if relu && y < 0.0 { 0.0 } else { y };
                        }
                    }
                }
            })?;
            h = z;
        }
        to_vec(&h)
    }

    /// Next states `(groups, m, MID_DIM)` for `m` states given row-major in `states`.
    pub(super) fn predict_all(&self, cfg: &DynamicsConfig, states: &[f64]) -> Result<Vec<f64>> {
        if states.is_empty() || !states.len().is_multiple_of(MID_DIM) {
            return Err(AgentError::BadInput {
                field: "mid",
                expected: format!("a positive multiple of {MID_DIM} values (s^m)"),
                got: states.len().to_string(),
            });
        }
        if let Some(v) = states.iter().find(|v| !v.is_finite()) {
            return Err(AgentError::BadInput {
                field: "mid",
                expected: "finite values".into(),
                got: v.to_string(),
            });
        }
        let m = states.len() / MID_DIM;
        let mut x = Vec::with_capacity(m * cfg.input_dims.len());
        for s in states.chunks_exact(MID_DIM) {
            input_of(cfg, s, &mut x);
        }
        let delta = self.forward(x, m)?;
        let mut out = vec![0.0; self.groups * m * MID_DIM];
        for (dg, og) in delta
            .chunks_exact(m * MID_DIM)
            .zip(out.chunks_exact_mut(m * MID_DIM))
        {
            for ((d, o), s) in dg
                .chunks_exact(MID_DIM)
                .zip(og.chunks_exact_mut(MID_DIM))
                .zip(states.chunks_exact(MID_DIM))
            {
                apply_change(cfg, s, d, o);
            }
        }
        Ok(out)
    }
}
