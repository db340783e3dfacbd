//! Behaviour dynamics (paper §2.3.1): one MLP `f^i` per behaviour predicting the change of the
//! external state s^m over `L` environment steps of running that behaviour.
//!
//! - [`DynamicsConfig`] — network, `L`, input dimensions, frame and training hyperparameters.
//! - [`MidTrajectory`] — a recorded run of s^m with its segment (episode) boundaries; training
//!   pairs `(s_t, s_{t+L} - s_t)` never cross a boundary.
//! - [`DynamicsModel`] — one trained model with its [`DynamicsReport`] (held-out x-y error).
//! - [`DynamicsSet`] — one model per behaviour, evaluated for all behaviours at once (one
//!   batched matmul per layer) and saved as safetensors + JSON manifest.
//!
//! s^m is hrl-sim's 7-dim external state: torso x, y, z, qw, qx, qy, qz. The network sees the
//! dims listed in [`DynamicsConfig::input_dims`] (default z and the quaternion: the change of
//! s^m cannot depend on absolute x-y in free space, and leaving x-y out means a model learnt
//! near the origin is valid anywhere) and predicts the change of all 7 dims, so a prediction can
//! be fed back in for the next MPC step.

use std::collections::HashMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use crate::adam::Adam;
use crate::behavior::DynamicsSamples;
use crate::error::{AgentError, Result};
use crate::library::BehaviorLibrary;
use crate::mlp::{Groups, Head, Mlp};
use crate::tensor::{from_vec, read, to_vec, write};

/// Width of s^m (hrl-sim's layout: x, y, z, qw, qx, qy, qz).
pub const MID_DIM: usize = 7;
/// Where the torso quaternion (w, x, y, z) starts in s^m.
const QUAT: usize = 3;

const FORMAT: &str = "hrl-agent/dynamics-v1";
const WEIGHTS_FILE: &str = "dynamics.safetensors";
const MANIFEST_FILE: &str = "manifest.json";
/// Numerical guard for the output scale of a target dimension that never changed.
const OUT_STD_FLOOR: f64 = 1e-6;

/// The frame in which a model learns the change of s^m.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TranslationFrame {
    /// World frame: the target is `s_{t+L} - s_t` as recorded (the paper).
    World,
    /// The frame of the torso's heading at `t`: the x-y change is rotated by `-yaw_t`, the
    /// orientations at `t` and `t+L` are taken relative to the yaw at `t`, and the prediction is
    /// rotated back. A behaviour that walks the same way relative to its body whatever its
    /// heading then has one constant target instead of one per heading.
    Heading,
}

/// Hyperparameters of the behaviour dynamics models. Network shape and `L` are the paper's
/// table "Model Learning Parameters"; the training values are ours (the paper lists none).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DynamicsConfig {
    /// Hidden layer sizes, ReLU after each; the output layer is linear (paper: [256, 256]).
    pub hidden_sizes: Vec<usize>,
    /// L, the prediction time scale: a model predicts the change of s^m over this many
    /// environment steps of its behaviour (paper: 3).
    pub time_scale: usize,
    /// Indices into s^m (x 0, y 1, z 2, qw 3, qx 4, qy 5, qz 6) fed to the network (ours:
    /// [2, 3, 4, 5, 6], i.e. s^m without absolute x-y, which the change cannot depend on in free
    /// space; the paper feeds all of s^m).
    pub input_dims: Vec<usize>,
    /// Frame of the learnt change (paper: world).
    pub translation_frame: TranslationFrame,
    /// Adam learning rate (ours: 1e-3).
    pub lr: f64,
    /// Adam beta1 (PyTorch default 0.9).
    pub adam_beta1: f64,
    /// Adam beta2 (PyTorch default 0.999).
    pub adam_beta2: f64,
    /// Adam epsilon (PyTorch default 1e-8).
    pub adam_eps: f64,
    /// Minibatch size (ours: 256).
    pub batch_size: usize,
    /// Passes over the training pairs (ours: 100).
    pub epochs: usize,
    /// Fraction of the pairs held out to measure the error, taken from the end of the recording
    /// (ours: 0.1). Neighbouring pairs share L-1 steps, so a random split would leak; the L
    /// pairs just before the held-out block are dropped for the same reason.
    pub holdout_fraction: f64,
    /// Standardise inputs and targets with their training mean and std (ours: true). The
    /// scales are folded into the first and last layers for inference.
    pub normalize: bool,
    /// Smallest input std used for standardising (ours: 0.01): a dimension that barely varied
    /// in training must not turn small unseen deviations into huge network inputs.
    pub input_std_floor: f64,
    /// Seed of the weight initialisation and of the minibatch shuffling (ours: 0).
    pub seed: u64,
}

impl Default for DynamicsConfig {
    fn default() -> Self {
        Self {
            hidden_sizes: vec![256, 256],
            time_scale: 3,
            input_dims: vec![2, 3, 4, 5, 6],
            translation_frame: TranslationFrame::World,
            lr: 1e-3,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            batch_size: 256,
            epochs: 100,
            holdout_fraction: 0.1,
            normalize: true,
            input_std_floor: 0.01,
            seed: 0,
        }
    }
}

fn invalid(field: &'static str, reason: impl Into<String>) -> AgentError {
    AgentError::InvalidConfig {
        field,
        reason: reason.into(),
    }
}

impl DynamicsConfig {
    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        if self.hidden_sizes.contains(&0) {
            return Err(invalid("hidden_sizes", "layer sizes must be positive"));
        }
        if self.time_scale == 0 {
            return Err(invalid("time_scale", "must be at least 1 (paper: 3)"));
        }
        if self.input_dims.is_empty() {
            return Err(invalid("input_dims", "needs at least one s^m index"));
        }
        if let Some(&d) = self.input_dims.iter().find(|&&d| d >= MID_DIM) {
            return Err(invalid(
                "input_dims",
                format!("index {d} is outside s^m (0..{MID_DIM}: x y z qw qx qy qz)"),
            ));
        }
        let mut sorted = self.input_dims.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != self.input_dims.len() {
            return Err(invalid("input_dims", "indices must not repeat"));
        }
        let positive = |field, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!("must be positive and finite, got {v}"),
                ))
            }
        };
        positive("lr", self.lr)?;
        positive("adam_eps", self.adam_eps)?;
        for (field, v) in [
            ("adam_beta1", self.adam_beta1),
            ("adam_beta2", self.adam_beta2),
        ] {
            if !(v.is_finite() && (0.0..1.0).contains(&v)) {
                return Err(invalid(field, format!("must be in [0, 1), got {v}")));
            }
        }
        if self.batch_size == 0 {
            return Err(invalid("batch_size", "must be at least 1"));
        }
        if self.epochs == 0 {
            return Err(invalid("epochs", "must be at least 1"));
        }
        let h = self.holdout_fraction;
        if !(h.is_finite() && (0.0..0.9).contains(&h)) {
            return Err(invalid(
                "holdout_fraction",
                format!("must be in [0, 0.9), got {h}"),
            ));
        }
        positive("input_std_floor", self.input_std_floor)?;
        Ok(())
    }
}

/// One recorded transition of s^m, as the behaviour trainer keeps them.
#[derive(Debug, Clone, Copy)]
pub struct MidTransition<'a> {
    /// s^m before the step.
    pub mid: &'a [f64],
    /// s^m after the step.
    pub next_mid: &'a [f64],
    /// The episode ended at `next_mid` (terminated or truncated): the next transition, if any,
    /// starts a new segment.
    pub done: bool,
    /// The ant fell during this step and `next_mid` is the state after the in-place recovery:
    /// the transition is not the behaviour's doing, so it is dropped and a new segment starts at
    /// `next_mid`.
    pub fell: bool,
}

/// A recorded sequence of s^m states of one behaviour, split into segments of consecutive
/// steps (episodes, or runs between falls). Training pairs are taken within segments only.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MidTrajectory {
    dim: usize,
    /// Row-major states, `len * dim` values.
    states: Vec<f64>,
    /// `starts[i]`: state `i` begins a new segment (state 0 always does).
    starts: Vec<bool>,
}

impl MidTrajectory {
    /// An empty trajectory of `dim`-dimensional states (s^m: [`MID_DIM`]).
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            states: Vec::new(),
            starts: Vec::new(),
        }
    }

    /// Appends a state. `new_segment` marks a break: the state does not follow the previous one
    /// by one step of the behaviour (a reset, a recovered fall, a gap in the recording).
    pub fn push(&mut self, mid: &[f64], new_segment: bool) -> Result<()> {
        if mid.len() != self.dim {
            return Err(AgentError::BadInput {
                field: "mid",
                expected: format!("{} values", self.dim),
                got: mid.len().to_string(),
            });
        }
        if let Some(v) = mid.iter().find(|v| !v.is_finite()) {
            return Err(AgentError::BadInput {
                field: "mid",
                expected: "finite values".into(),
                got: v.to_string(),
            });
        }
        self.states.extend_from_slice(mid);
        self.starts.push(new_segment || self.starts.is_empty());
        Ok(())
    }

    /// Builds a trajectory from transitions in recording order. A new segment starts at the
    /// first transition, after a `done`, after a `fell` (whose transition is dropped), and
    /// wherever a transition's `mid` is not bit-identical to the previous `next_mid` (a gap).
    pub fn from_transitions<'a>(
        dim: usize,
        transitions: impl IntoIterator<Item = MidTransition<'a>>,
    ) -> Result<Self> {
        let mut traj = Self::new(dim);
        // Whether the last pushed state may be continued by the next transition.
        let mut open = false;
        for tr in transitions {
            let continues = open && traj.last() == Some(tr.mid);
            if tr.fell {
                traj.push(tr.next_mid, true)?;
            } else {
                if !continues {
                    traj.push(tr.mid, true)?;
                }
                traj.push(tr.next_mid, false)?;
            }
            open = !tr.done;
        }
        Ok(traj)
    }

    /// The trajectory of the s^m samples a [`BehaviorTrainer`](crate::BehaviorTrainer) kept
    /// from the end of training: episodes end at `episode_end`, and a transition that ended its
    /// episode by a fall (`terminated`) is dropped.
    pub fn from_samples(samples: &DynamicsSamples) -> Result<Self> {
        samples.check()?;
        let mid: Vec<f64> = samples.mid.iter().map(|&v| f64::from(v)).collect();
        let next: Vec<f64> = samples.next_mid.iter().map(|&v| f64::from(v)).collect();
        Self::from_transitions(
            MID_DIM,
            (0..samples.len()).map(|i| MidTransition {
                mid: &mid[i * MID_DIM..(i + 1) * MID_DIM],
                next_mid: &next[i * MID_DIM..(i + 1) * MID_DIM],
                done: samples.episode_end[i],
                fell: samples.terminated[i],
            }),
        )
    }

    fn last(&self) -> Option<&[f64]> {
        self.len().checked_sub(1).map(|i| self.state(i))
    }

    /// Width of a state.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of states.
    pub fn len(&self) -> usize {
        self.starts.len()
    }

    /// Whether no state was recorded.
    pub fn is_empty(&self) -> bool {
        self.starts.is_empty()
    }

    /// State `i` (panics if `i >= len()`, like slice indexing).
    pub fn state(&self, i: usize) -> &[f64] {
        &self.states[i * self.dim..(i + 1) * self.dim]
    }

    /// Whether state `i` begins a segment.
    pub fn starts_segment(&self, i: usize) -> bool {
        self.starts[i]
    }

    /// Number of segments.
    pub fn segments(&self) -> usize {
        self.starts.iter().filter(|&&s| s).count()
    }

    /// The `(t, t + l)` index pairs with both states in the same segment, in time order.
    pub fn pairs(&self, l: usize) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        let n = self.len();
        let mut seg_start = 0;
        for i in 0..=n {
            if i == n || (i > 0 && self.starts[i]) {
                // Segment [seg_start, i).
                if i - seg_start > l {
                    out.extend((seg_start..i - l).map(|t| (t, t + l)));
                }
                seg_start = i;
            }
        }
        out
    }
}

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
    name: String,
    cfg: DynamicsConfig,
    seed: u64,
    net: Mlp,
    in_mean: Vec<f32>,
    in_std: Vec<f32>,
    out_mean: Vec<f32>,
    out_std: Vec<f32>,
    report: DynamicsReport,
}

/// Yaw (heading about world z) of a quaternion (w, x, y, z).
fn yaw_of(q: &[f64]) -> f64 {
    let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Hamilton product `a ⊗ b` of quaternions (w, x, y, z).
fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [w1, x1, y1, z1] = a;
    let [w2, x2, y2, z2] = b;
    [
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ]
}

fn quat(s: &[f64]) -> [f64; 4] {
    [s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3]]
}

/// The heading frame of a state: its yaw's cosine and sine.
#[derive(Clone, Copy)]
struct Heading {
    c: f64,
    s: f64,
    /// The yaw rotation as a quaternion, `(cos ψ/2, 0, 0, sin ψ/2)`.
    q: [f64; 4],
}

impl Heading {
    fn of(state: &[f64]) -> Self {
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
    fn to_local(self, origin: &[f64], state: &[f64]) -> [f64; MID_DIM] {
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
    fn to_world(self, origin: &[f64], local: &[f64]) -> [f64; MID_DIM] {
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
fn normalise_quat(s: &mut [f64]) {
    let n = s[QUAT..QUAT + 4].iter().map(|v| v * v).sum::<f64>().sqrt();
    if n > 1e-12 {
        for v in &mut s[QUAT..QUAT + 4] {
            *v /= n;
        }
    }
}

/// The network input of `state` (the configured dims, in the model's frame).
fn input_of(cfg: &DynamicsConfig, state: &[f64], out: &mut Vec<f32>) {
    match cfg.translation_frame {
        TranslationFrame::World => out.extend(cfg.input_dims.iter().map(|&d| state[d] as f32)),
        TranslationFrame::Heading => {
            let local = Heading::of(state).to_local(state, state);
            out.extend(cfg.input_dims.iter().map(|&d| local[d] as f32));
        }
    }
}

/// The training target of the pair `(s, s_l)` in the model's frame.
fn target_of(cfg: &DynamicsConfig, s: &[f64], s_l: &[f64]) -> [f64; MID_DIM] {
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
fn apply_change(cfg: &DynamicsConfig, state: &[f64], delta: &[f32], out: &mut [f64]) {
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

fn mean_std(rows: &[f64], width: usize, floor: f64) -> (Vec<f64>, Vec<f64>) {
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

fn percentile(sorted: &[f64], p: f64) -> f64 {
    // Linear interpolation between closest ranks (numpy's default).
    let pos = p * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

fn net_sizes(cfg: &DynamicsConfig) -> Vec<usize> {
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
struct Stacked {
    groups: usize,
    sizes: Vec<usize>,
    /// Layer `l`: `(groups, sizes[l], sizes[l + 1])`.
    weights: Vec<candle_core::Tensor>,
    /// Layer `l`: `groups * sizes[l + 1]` values.
    biases: Vec<Vec<f32>>,
}

impl Stacked {
    fn new(models: &[DynamicsModel]) -> Result<Self> {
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
    fn forward(&self, x: Vec<f32>, m: usize) -> Result<Vec<f32>> {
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
    fn predict_all(&self, cfg: &DynamicsConfig, states: &[f64]) -> Result<Vec<f64>> {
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

/// One dynamics model per behaviour, in behaviour order, evaluated together.
#[derive(Debug)]
pub struct DynamicsSet {
    models: Vec<DynamicsModel>,
    stacked: Stacked,
}

/// The JSON manifest of a saved [`DynamicsSet`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicsManifest {
    /// File format tag, `hrl-agent/dynamics-v1`.
    pub format: String,
    /// FNV-1a 64 of `dynamics.safetensors`, hex: a manifest and weights written by different
    /// saves (a crash between the two renames) are refused at load.
    pub weights_hash: String,
    /// The shared configuration.
    pub config: DynamicsConfig,
    /// Per model, in behaviour order.
    pub models: Vec<ModelEntry>,
}

/// One model in a [`DynamicsManifest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelEntry {
    /// The behaviour's name.
    pub name: String,
    /// Training seed.
    pub seed: u64,
    /// What training measured.
    pub report: DynamicsReport,
}

fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

fn io_err(path: &Path, source: std::io::Error) -> AgentError {
    AgentError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `bytes` to `path` atomically: temp file in the same directory, fsync, rename.
fn atomic_write(path: &Path, bytes: &[u8]) -> Result<()> {
    let name = path
        .file_name()
        .ok_or_else(|| io_err(path, std::io::Error::other("path has no file name")))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".tmp-{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let result = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)?;
        // Make the rename itself durable.
        if let Some(dir) = path.parent() {
            fs::File::open(if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            })?
            .sync_all()?;
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result.map_err(|e| io_err(path, e))
}

impl DynamicsSet {
    /// Wraps trained models (behaviour order). They must share one configuration's shape:
    /// hidden sizes, L, input dims and frame.
    pub fn new(models: Vec<DynamicsModel>) -> Result<Self> {
        if let Some(first) = models.first() {
            for m in &models[1..] {
                let (a, b) = (&first.cfg, &m.cfg);
                if a.hidden_sizes != b.hidden_sizes
                    || a.time_scale != b.time_scale
                    || a.input_dims != b.input_dims
                    || a.translation_frame != b.translation_frame
                {
                    return Err(AgentError::BadInput {
                        field: "models",
                        expected: "models sharing hidden_sizes, time_scale, input_dims and \
                                   translation_frame"
                            .into(),
                        got: format!("`{}` differs from `{}`", m.name, first.name),
                    });
                }
            }
        }
        let stacked = Stacked::new(&models)?;
        Ok(Self { models, stacked })
    }

    /// Trains one model per trajectory (behaviour order; names from `names`), model `i` seeded
    /// with `cfg.seed + i`.
    pub fn train(
        names: &[String],
        trajectories: &[MidTrajectory],
        cfg: &DynamicsConfig,
    ) -> Result<Self> {
        if names.len() != trajectories.len() {
            return Err(AgentError::BadInput {
                field: "names",
                expected: format!("one name per trajectory ({})", trajectories.len()),
                got: names.len().to_string(),
            });
        }
        let models = names
            .iter()
            .zip(trajectories)
            .enumerate()
            .map(|(i, (n, t))| DynamicsModel::train(n, t, cfg, cfg.seed.wrapping_add(i as u64)))
            .collect::<Result<Vec<_>>>()?;
        Self::new(models)
    }

    /// Trains one model per behaviour of `library` on the s^m samples it kept from the end of
    /// each behaviour's training (no new environment steps, as in the paper).
    pub fn train_from_library(library: &BehaviorLibrary, cfg: &DynamicsConfig) -> Result<Self> {
        let mut names = Vec::with_capacity(library.len());
        let mut trajectories = Vec::with_capacity(library.len());
        for (i, entry) in library.manifest().behaviours.iter().enumerate() {
            names.push(entry.name.clone());
            trajectories.push(MidTrajectory::from_samples(library.dynamics(i)?)?);
        }
        Self::train(&names, &trajectories, cfg)
    }

    /// Number of models (behaviours).
    pub fn len(&self) -> usize {
        self.models.len()
    }

    /// Whether the set is empty (never, once built).
    pub fn is_empty(&self) -> bool {
        self.models.is_empty()
    }

    /// The models, in behaviour order.
    pub fn models(&self) -> &[DynamicsModel] {
        &self.models
    }

    /// The shared configuration (that of the first model).
    pub fn config(&self) -> &DynamicsConfig {
        &self.models[0].cfg
    }

    /// L, the steps one prediction spans.
    pub fn time_scale(&self) -> usize {
        self.config().time_scale
    }

    /// Predicted s^m after L steps of behaviour `behaviour` from `mid`.
    pub fn predict(&self, behaviour: usize, mid: &[f64]) -> Result<Vec<f64>> {
        if behaviour >= self.len() {
            return Err(AgentError::BadInput {
                field: "behaviour",
                expected: format!("an index below {}", self.len()),
                got: behaviour.to_string(),
            });
        }
        let all = self.predict_all(mid)?;
        Ok(all[behaviour * MID_DIM..(behaviour + 1) * MID_DIM].to_vec())
    }

    /// Predictions of every model from each of `m` states (row-major `m * 7` values): returns
    /// `(len(), m, 7)` next states, model-major. One batched forward pass.
    pub fn predict_all(&self, states: &[f64]) -> Result<Vec<f64>> {
        self.stacked.predict_all(self.config(), states)
    }

    /// The manifest that [`save`](Self::save) writes (its hash is filled in there).
    pub fn manifest(&self) -> DynamicsManifest {
        DynamicsManifest {
            format: FORMAT.to_owned(),
            weights_hash: String::new(),
            config: self.config().clone(),
            models: self
                .models
                .iter()
                .map(|m| ModelEntry {
                    name: m.name.clone(),
                    seed: m.seed,
                    report: m.report.clone(),
                })
                .collect(),
        }
    }

    /// Writes `dir/dynamics.safetensors` and `dir/manifest.json` (creating `dir`), each
    /// atomically (temp file, fsync, rename), weights first; the manifest carries the weights'
    /// hash, so a mismatched pair is refused by [`load`](Self::load).
    pub fn save(&self, dir: impl AsRef<Path>) -> Result<()> {
        let dir = dir.as_ref();
        fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
        let mut tensors = Vec::new();
        for (i, m) in self.models.iter().enumerate() {
            for (name, shape, data) in m.parameters()? {
                let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
                tensors.push((format!("model.{i}.{name}"), shape, bytes));
            }
        }
        let views = tensors
            .iter()
            .map(|(n, s, b)| Ok((n.clone(), TensorView::new(Dtype::F32, s.clone(), b)?)))
            .collect::<Result<Vec<_>>>()?;
        let meta = HashMap::from([
            ("format".to_owned(), FORMAT.to_owned()),
            ("models".to_owned(), self.len().to_string()),
        ]);
        let bytes = safetensors::serialize(views, Some(meta))?;
        let mut manifest = self.manifest();
        manifest.weights_hash = format!("{:016x}", fnv1a64(&bytes));
        atomic_write(&dir.join(WEIGHTS_FILE), &bytes)?;
        let json = serde_json::to_vec_pretty(&manifest).map_err(|e| AgentError::Checkpoint {
            path: dir.join(MANIFEST_FILE),
            reason: format!("manifest does not serialise: {e}"),
        })?;
        atomic_write(&dir.join(MANIFEST_FILE), &json)
    }

    /// Loads a set written by [`save`](Self::save); weights and statistics come back bit for
    /// bit.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let mpath = dir.join(MANIFEST_FILE);
        let wpath = dir.join(WEIGHTS_FILE);
        let bad = |path: &PathBuf, reason: String| AgentError::Checkpoint {
            path: path.clone(),
            reason,
        };
        let mbytes = fs::read(&mpath).map_err(|e| io_err(&mpath, e))?;
        let manifest: DynamicsManifest = serde_json::from_slice(&mbytes)
            .map_err(|e| bad(&mpath, format!("not a dynamics manifest: {e}")))?;
        if manifest.format != FORMAT {
            return Err(bad(
                &mpath,
                format!("format {:?}, expected {FORMAT:?}", manifest.format),
            ));
        }
        manifest.config.validate()?;
        let bytes = fs::read(&wpath).map_err(|e| io_err(&wpath, e))?;
        let hash = format!("{:016x}", fnv1a64(&bytes));
        if hash != manifest.weights_hash {
            return Err(bad(
                &wpath,
                format!(
                    "hash {hash} does not match the manifest's {} (files from different saves)",
                    manifest.weights_hash
                ),
            ));
        }
        let st = SafeTensors::deserialize(&bytes)?;
        let cfg = &manifest.config;
        let sizes = net_sizes(cfg);
        let get = |name: &str, shape: &[usize]| -> Result<Vec<f32>> {
            let view = st
                .tensor(name)
                .map_err(|_| bad(&wpath, format!("tensor `{name}` missing")))?;
            if view.dtype() != Dtype::F32 || view.shape() != shape {
                return Err(bad(
                    &wpath,
                    format!(
                        "tensor `{name}` is {:?} {:?}, expected F32 {shape:?}",
                        view.dtype(),
                        view.shape()
                    ),
                ));
            }
            Ok(view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect())
        };
        let mut models = Vec::with_capacity(manifest.models.len());
        for (i, entry) in manifest.models.iter().enumerate() {
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            let net = Mlp::new(1, &sizes, Head::Identity, &mut rng)?;
            for l in 0..net.layers() {
                let w = get(
                    &format!("model.{i}.layer.{l}.weight"),
                    &[sizes[l], sizes[l + 1]],
                )?;
                let b = get(&format!("model.{i}.layer.{l}.bias"), &[sizes[l + 1]])?;
                write(&net.weights[l], |t| t.copy_from_slice(&w))?;
                write(&net.biases[l], |t| t.copy_from_slice(&b))?;
            }
            let (ni, no) = (cfg.input_dims.len(), MID_DIM);
            models.push(DynamicsModel {
                name: entry.name.clone(),
                cfg: cfg.clone(),
                seed: entry.seed,
                in_mean: get(&format!("model.{i}.in_mean"), &[ni])?,
                in_std: get(&format!("model.{i}.in_std"), &[ni])?,
                out_mean: get(&format!("model.{i}.out_mean"), &[no])?,
                out_std: get(&format!("model.{i}.out_std"), &[no])?,
                net,
                report: entry.report.clone(),
            });
        }
        Self::new(models)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn yaw_quat(yaw: f64) -> [f64; 4] {
        [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()]
    }

    #[test]
    fn heading_frame_round_trips_and_removes_yaw() {
        let tilt = quat_mul(yaw_quat(1.1), [0.99, 0.1, -0.05, 0.0]);
        let n = tilt.iter().map(|v| v * v).sum::<f64>().sqrt();
        let s = [
            3.0,
            -2.0,
            0.6,
            tilt[0] / n,
            tilt[1] / n,
            tilt[2] / n,
            tilt[3] / n,
        ];
        let other = [3.5, -1.0, 0.55, 1.0, 0.0, 0.0, 0.0];
        let h = Heading::of(&s);
        let local = h.to_local(&s, &s);
        assert!(
            yaw_of(&local[3..7]).abs() < 1e-12,
            "local yaw {}",
            yaw_of(&local[3..7])
        );
        assert_eq!((local[0], local[1]), (0.0, 0.0));
        let back = h.to_world(&s, &h.to_local(&s, &other));
        for (a, b) in back.iter().zip(&other) {
            assert!((a - b).abs() < 1e-12, "{back:?} vs {other:?}");
        }
    }

    #[test]
    fn pairs_stay_inside_segments() {
        let mut t = MidTrajectory::new(MID_DIM);
        let s = [0.0; MID_DIM];
        for i in 0..10 {
            t.push(&s, i == 4 || i == 5).expect("push");
        }
        // Segments [0,4) [4,5) [5,10): pairs 1 + 0 + 2 for L = 3.
        assert_eq!(t.pairs(3), vec![(0, 3), (5, 8), (6, 9)]);
        assert_eq!(t.segments(), 3);
    }

    #[test]
    fn percentile_matches_numpy_linear() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(percentile(&v, 0.95), 4.8);
        assert_eq!(percentile(&v, 0.0), 1.0);
    }
}
