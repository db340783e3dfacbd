//! The behaviour library's training (paper §2.2): one TD3 learner per behaviour, rewarded for
//! changing the external state s^m by a fixed vector v per environment step.
//!
//! - [`LibrarySpec`] / [`BehaviourSpec`] — what to train (`configs/behaviours-gear*.json`).
//! - [`behaviour_reward`] — `R_v = 1 - ||(s^m_{t+1} - s^m_t) - v||_1`.
//! - [`BehaviourTrainer`] — the TD3 loop of Spinning Up for one behaviour, resumable bit-exactly
//!   from [`BehaviourTrainer::checkpoint`].
//! - [`TrainedBehaviour`] — its actor, learning curve and the s^m samples for the dynamics models.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use hrl_sim::{ACTION_DIM, AntEnv, DT, EnvConfig, Gear, NQ, NV};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::low::evaluate::{BehaviourEvaluation, evaluate_policy, meets_bar};
use crate::low::kept::KeptPolicy;
use crate::low::library::actor_tensors;
use crate::low::replay::{Batch, ReplayBuffer};
use crate::low::shared::SharedReplay;
use crate::low::td3::Td3;
use crate::low::td3_config::Td3Config;
use crate::seeds::derive_seed;

/// Width of s^m: torso x, y, z, qw, qx, qy, qz.
pub const MID_DIM: usize = 7;

/// One behaviour: the desired per-step change of s^m.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BehaviourSpec {
    /// A short unique name (e.g. `+x`).
    pub name: String,
    /// Desired change of s^m per environment step (7 values: x y z qw qx qy qz; metres and
    /// quaternion units per step of [`hrl_sim::DT`] = 0.05 s).
    pub v: Vec<f64>,
}

/// A behaviour library to train: `configs/behaviours-gear150.json` and `-gear30.json`
/// deserialize into this. Defaults are the paper's values (gear 150, four cardinal directions).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LibrarySpec {
    /// Library name, recorded in the manifest (e.g. `gear150`).
    pub name: String,
    /// Motor gear of the ant: 150 (Gymnasium Ant-v5) or 30 (paper: waypoints, complex maze).
    pub gear: u32,
    /// Master seed; every behaviour derives its own seeds from it and its index.
    pub seed: u64,
    /// Metres per environment step of the default four behaviours (0.05 = 1 m/s at gear 150;
    /// the gear-30 config uses 0.025). The L1 reward pays +1 per metre of progress up to this
    /// speed and penalises going faster, so it is a speed cap, not a difficulty knob.
    pub speed: f64,
    /// The behaviours; empty means `directions` directions at `speed`.
    pub behaviours: Vec<BehaviourSpec>,
    /// How many directions an empty `behaviours` stands for: 4 (the paper's +x, -x, +y, -y) or
    /// 8 (those four, then the diagonals +x+y, +x-y, -x+y, -x-y, each at `speed` too).
    pub directions: u32,
    /// Where each behaviour's training data comes from: its own rollouts (the paper), or one
    /// buffer shared by all behaviours and relabelled for each.
    pub training: Training,
    /// Include Gymnasium's 78 clipped contact forces in s^l (105 dims instead of 27).
    pub contact_forces: bool,
    /// TD3 hyperparameters and schedule (paper table; `total_steps` 400K per behaviour).
    pub td3: Td3Config,
    /// Environment steps between checkpoints of each behaviour (training binary and server).
    pub checkpoint_every: u64,
    /// How many of the last training transitions' s^m to keep for the behaviour dynamics models
    /// (paper §2.3 reuses "the samples from the final epochs of training").
    pub dynamics_samples: usize,
    /// Environment steps between points of the loss curve (averages over that window).
    pub curve_every: u64,
    /// Weight of each s^m dimension (x y z qw qx qy qz) in the reward's L1 norm:
    /// `R_v = 1 - sum_k w_k |(s^m_{t+1} - s^m_t)_k - v_k|`. The paper weighs all seven equally
    /// (all 1); zeros make the reward ignore a dimension (e.g. torso bounce and rocking).
    /// Used by the `paper` reward only.
    pub reward_weights: Vec<f64>,
    /// Which reward trains the behaviours: the paper's `R_v` (default) or Gymnasium-style
    /// `progress` along v.
    pub reward: RewardKind,
}

/// The training reward of a behaviour.
///
/// The paper's `R_v` caps the pay for progress at |v| per step and pays ~0.95 for standing
/// still, which TD3 settles on (session-1 runs: 0.007-0.44 m per 100 steps after 400K steps).
/// `Progress` is Gymnasium Ant-v5's reward turned towards v, which TD3 is known to learn from:
/// standing earns only `healthy`, every metre along v pays more.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RewardKind {
    /// `R_v = 1 - sum_k w_k |(s^m_{t+1} - s^m_t)_k - v_k|` with `reward_weights` (paper eq. 1).
    #[default]
    Paper,
    /// `healthy + forward_weight min(u·d, max_speed) - lateral_weight |u×d|
    /// - ctrl_cost_weight ||a||²`, where `u` is the torso's x-y velocity over the step (m/s) and
    /// `d` the unit x-y direction of v.
    Progress {
        /// Reward per step for not having fallen (Gymnasium: 1).
        healthy: f64,
        /// Reward per m/s of velocity along v (Gymnasium: 1).
        #[serde(default = "one")]
        forward_weight: f64,
        /// Velocity along v above this (m/s) earns nothing more; `null`: no cap (Gymnasium).
        /// A cap stops the policy trading stability for speed it does not need.
        #[serde(default)]
        max_speed: Option<f64>,
        /// Penalty per m/s of sideways velocity, so that the gait keeps its line.
        lateral_weight: f64,
        /// Weight of the squared action norm (Gymnasium: 0.5).
        ctrl_cost_weight: f64,
        /// Subtracted on the step the ant falls, which ends the episode (Gymnasium: 0). The
        /// lost future reward alone left eight-direction behaviours whose falls swung between
        /// 0 and 12 in 40 rollouts from one evaluation to the next.
        #[serde(default)]
        fall_penalty: f64,
    },
}

fn one() -> f64 {
    1.0
}

fn one_u32() -> u32 {
    1
}

/// How the behaviours of a library get their training data.
///
/// A behaviour's reward depends only on the change of s^m over a step, the action and the
/// behaviour's v ([`RewardKind::reward_of_change`]), so a transition any behaviour collected can
/// train every other behaviour once its reward is recomputed for it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Training {
    /// Each behaviour learns from its own `td3.total_steps` transitions only (paper §2.2),
    /// with its own replay buffer.
    #[default]
    Independent,
    /// One replay buffer of `td3.replay_size` fed by every behaviour's rollouts, the behaviours
    /// collecting `td3.update_every` steps each in turn; every minibatch's rewards are
    /// recomputed for the behaviour being updated ([`crate::SharedTrainer`]). The first
    /// `td3.start_steps` transitions of the whole buffer are uniformly random, and updates start
    /// once it holds `td3.update_after`.
    Shared {
        /// TD3 updates of each behaviour per environment step it collects itself (1: as many
        /// updates in all as independent training).
        #[serde(default = "one_u32")]
        updates_per_step: u32,
    },
}

impl RewardKind {
    /// The reward of one step of behaviour `v` that took s^m from `mid` to `next_mid` with
    /// `action` and did not end in a fall; `weights` are [`LibrarySpec::reward_weights`].
    pub fn reward(
        &self,
        mid: &[f64],
        next_mid: &[f64],
        v: &[f64],
        weights: &[f64],
        action: &[f32],
    ) -> f64 {
        self.reward_of_change(&mid_change(mid, next_mid), v, weights, action, false)
    }

    /// The reward of a step from the change of s^m over it (`next_mid - mid`) and whether it
    /// ended in a fall, which is all the reward depends on: what the shared buffer keeps to
    /// relabel a transition for any behaviour. A fall costs [`RewardKind::Progress`]'s
    /// `fall_penalty` (the paper's reward has none).
    pub fn reward_of_change(
        &self,
        change: &[f64; MID_DIM],
        v: &[f64],
        weights: &[f64],
        action: &[f32],
        fell: bool,
    ) -> f64 {
        match *self {
            Self::Paper => {
                let l1: f64 = change
                    .iter()
                    .zip(v)
                    .zip(weights)
                    .map(|((d, v), w)| w * (d - v).abs())
                    .sum();
                1.0 - l1
            }
            Self::Progress {
                healthy,
                forward_weight,
                max_speed,
                lateral_weight,
                ctrl_cost_weight,
                fall_penalty,
            } => {
                let norm = v[0].hypot(v[1]);
                let (dx, dy) = (v[0] / norm, v[1] / norm);
                let (ux, uy) = (change[0] / DT, change[1] / DT);
                let ctrl: f64 = action.iter().map(|&a| f64::from(a).powi(2)).sum();
                let along = (ux * dx + uy * dy).min(max_speed.unwrap_or(f64::INFINITY));
                healthy + forward_weight * along
                    - lateral_weight * (ux * dy - uy * dx).abs()
                    - ctrl_cost_weight * ctrl
                    - if fell { fall_penalty } else { 0.0 }
            }
        }
    }
}

/// `next_mid - mid`, per s^m dimension.
pub(crate) fn mid_change(mid: &[f64], next_mid: &[f64]) -> [f64; MID_DIM] {
    let mut d = [0.0; MID_DIM];
    for ((d, a), b) in d.iter_mut().zip(mid).zip(next_mid) {
        *d = b - a;
    }
    d
}

impl Default for LibrarySpec {
    fn default() -> Self {
        Self {
            name: "gear150".into(),
            gear: 150,
            seed: 0,
            speed: 0.05,
            behaviours: Vec::new(),
            directions: 4,
            training: Training::Independent,
            contact_forces: false,
            td3: Td3Config::default(),
            checkpoint_every: 10_000,
            dynamics_samples: 50_000,
            curve_every: 1000,
            reward_weights: vec![1.0; MID_DIM],
            reward: RewardKind::Paper,
        }
    }
}

fn invalid(field: &'static str, reason: impl Into<String>) -> AgentError {
    AgentError::InvalidConfig {
        field,
        reason: reason.into(),
    }
}

/// Largest |v| component accepted: 1 m (or quaternion unit) per 0.05 s step is already 20 m/s.
const MAX_V: f64 = 1.0;

/// Most TD3 updates per collected step a shared library may ask for.
const MAX_UPDATES_PER_STEP: u32 = 16;

impl LibrarySpec {
    /// Checks every field; the error names the first one out of range.
    pub fn validate(&self) -> Result<()> {
        if self.name.trim().is_empty() {
            return Err(invalid("name", "must not be empty"));
        }
        self.sim_gear()?;
        if !(self.speed.is_finite() && self.speed > 0.0 && self.speed <= MAX_V) {
            return Err(invalid(
                "speed",
                format!(
                    "must be in (0, {MAX_V}] metres per step, got {}",
                    self.speed
                ),
            ));
        }
        for (i, b) in self.behaviours.iter().enumerate() {
            if b.name.trim().is_empty() {
                return Err(invalid(
                    "behaviours.name",
                    format!("behaviour {i} has an empty name"),
                ));
            }
            if self.behaviours[..i].iter().any(|o| o.name == b.name) {
                return Err(invalid(
                    "behaviours.name",
                    format!("name {:?} is used twice", b.name),
                ));
            }
            if b.v.len() != MID_DIM {
                return Err(invalid(
                    "behaviours.v",
                    format!(
                        "behaviour {:?} has {} values, expected {MID_DIM} (x y z qw qx qy qz)",
                        b.name,
                        b.v.len()
                    ),
                ));
            }
            if let Some(x) = b.v.iter().find(|x| !(x.is_finite() && x.abs() <= MAX_V)) {
                return Err(invalid(
                    "behaviours.v",
                    format!(
                        "behaviour {:?}: {x} is not a finite number within ±{MAX_V}",
                        b.name
                    ),
                ));
            }
            if b.v.iter().all(|x| *x == 0.0) {
                return Err(invalid(
                    "behaviours.v",
                    format!("behaviour {:?}: v is all zeros", b.name),
                ));
            }
        }
        if self.behaviours.is_empty() && !matches!(self.directions, 4 | 8) {
            return Err(invalid(
                "directions",
                format!("must be 4 or 8, got {}", self.directions),
            ));
        }
        if let Training::Shared { updates_per_step } = self.training
            && !(1..=MAX_UPDATES_PER_STEP).contains(&updates_per_step)
        {
            return Err(invalid(
                "training.updates_per_step",
                format!("must be in 1..={MAX_UPDATES_PER_STEP}, got {updates_per_step}"),
            ));
        }
        self.td3.validate()?;
        if self.td3.total_steps == 0 {
            return Err(invalid("td3.total_steps", "must be at least 1"));
        }
        if self.checkpoint_every == 0 {
            return Err(invalid("checkpoint_every", "must be at least 1"));
        }
        if self.curve_every == 0 {
            return Err(invalid("curve_every", "must be at least 1"));
        }
        if self.reward_weights.len() != MID_DIM
            || self
                .reward_weights
                .iter()
                .any(|w| !(w.is_finite() && *w >= 0.0))
        {
            return Err(invalid(
                "reward_weights",
                format!(
                    "must be {MID_DIM} finite numbers >= 0 (x y z qw qx qy qz), got {:?}",
                    self.reward_weights
                ),
            ));
        }
        if let RewardKind::Progress {
            healthy,
            forward_weight,
            max_speed,
            lateral_weight,
            ctrl_cost_weight,
            fall_penalty,
        } = self.reward
        {
            if max_speed.is_some_and(|m| !(m.is_finite() && m > 0.0)) {
                return Err(invalid(
                    "reward.max_speed",
                    "must be a finite speed > 0 (m/s)",
                ));
            }
            if ![
                healthy,
                forward_weight,
                lateral_weight,
                ctrl_cost_weight,
                fall_penalty,
            ]
            .iter()
            .all(|w| w.is_finite() && *w >= 0.0)
            {
                return Err(invalid(
                    "reward",
                    "healthy, forward_weight, lateral_weight, ctrl_cost_weight and fall_penalty \
                     must be finite and >= 0",
                ));
            }
            if let Some(b) = self
                .behaviours()
                .iter()
                .find(|b| b.v[0] == 0.0 && b.v[1] == 0.0)
            {
                return Err(invalid(
                    "reward",
                    format!(
                        "the progress reward needs an x-y direction, behaviour {:?} has none",
                        b.name
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The behaviours to train: `behaviours`, or when empty the cardinal directions
    /// `+x, -x, +y, -y` at `speed` metres per step, followed for `directions = 8` by the
    /// diagonals `+x+y, +x-y, -x+y, -x-y` at the same speed.
    pub fn behaviours(&self) -> Vec<BehaviourSpec> {
        if !self.behaviours.is_empty() {
            return self.behaviours.clone();
        }
        let s = self.speed;
        let d = s * std::f64::consts::FRAC_1_SQRT_2;
        let cardinal = [
            ("+x", s, 0.0),
            ("-x", -s, 0.0),
            ("+y", 0.0, s),
            ("-y", 0.0, -s),
        ];
        let diagonal = [
            ("+x+y", d, d),
            ("+x-y", d, -d),
            ("-x+y", -d, d),
            ("-x-y", -d, -d),
        ];
        let diagonals = if self.directions == 8 { 4 } else { 0 };
        cardinal
            .into_iter()
            .chain(diagonal.into_iter().take(diagonals))
            .map(|(name, x, y)| BehaviourSpec {
                name: name.into(),
                v: vec![x, y, 0.0, 0.0, 0.0, 0.0, 0.0],
            })
            .collect()
    }

    /// The simulator's gear for `gear`.
    pub fn sim_gear(&self) -> Result<Gear> {
        Gear::try_from(self.gear)
            .map_err(|_| invalid("gear", format!("must be 150 or 30, got {}", self.gear)))
    }

    /// The environment behaviour `index` trains in (free arena). Training turns fall recovery
    /// off, so that a fall ends the episode as Gymnasium's Ant does.
    pub fn env_config(&self, seed: u64, recover_falls: bool) -> Result<EnvConfig> {
        Ok(EnvConfig {
            gear: self.sim_gear()?,
            seed,
            contact_forces: self.contact_forces,
            recover_falls,
            ..EnvConfig::default()
        })
    }
}

/// The behaviour reward `R_v = 1 - ||(s^m_{t+1} - s^m_t) - v||_1` (paper eq. 1).
pub fn behaviour_reward(mid: &[f64], next_mid: &[f64], v: &[f64]) -> f64 {
    weighted_behaviour_reward(mid, next_mid, v, &[1.0; MID_DIM])
}

/// `1 - sum_k w_k |(s^m_{t+1} - s^m_t)_k - v_k|`: [`behaviour_reward`] with per-dimension
/// weights ([`LibrarySpec::reward_weights`]).
pub fn weighted_behaviour_reward(mid: &[f64], next_mid: &[f64], v: &[f64], w: &[f64]) -> f64 {
    RewardKind::Paper.reward(mid, next_mid, v, w, &[])
}

/// One finished training episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeRecord {
    /// Environment steps done (this behaviour) when the episode ended.
    pub env_step: u64,
    /// Undiscounted sum of `R_v` over the episode.
    #[serde(rename = "return")]
    pub ret: f64,
    /// Steps in the episode.
    pub length: u64,
    /// It ended by a fall (termination) rather than the episode cap (truncation).
    pub terminated: bool,
}

/// Loss averages over one window of `curve_every` environment steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossRecord {
    /// Environment steps done at the end of the window.
    pub env_step: u64,
    /// TD3 updates done at the end of the window.
    pub updates: u64,
    /// Mean critic loss `mean((Q1-y)^2) + mean((Q2-y)^2)` over the window's updates.
    pub critic_loss: f64,
    /// Mean policy loss `-mean(Q1(s, pi(s)))` over the window's policy updates.
    pub actor_loss: Option<f64>,
    /// Mean of Q1 over the window's batches.
    pub q_mean: f64,
}

/// An evaluation of the policy during training (`train-library --eval-every`), as
/// [`crate::evaluate`] runs it, against the bar of [`crate::meets_bar`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationRecord {
    /// Environment steps this behaviour had collected.
    pub env_step: u64,
    /// Environment steps of the whole library so far: all behaviours' together for shared
    /// training, this behaviour's own for independent training (it learns from nothing else).
    pub library_env_steps: u64,
    /// Seconds of training so far (this behaviour's for independent training, the library's
    /// for shared training).
    pub train_secs: f64,
    /// Mean progress along v, metres.
    pub progress: f64,
    /// Mean sideways drift, metres.
    pub drift: f64,
    /// Falls over all rollouts.
    pub falls: u64,
    /// Rollouts run.
    pub rollouts: usize,
    /// Whether it cleared the bar.
    pub meets_bar: bool,
}

impl EvaluationRecord {
    fn new(e: &BehaviourEvaluation, env_step: u64, library_env_steps: u64, secs: f64) -> Self {
        Self {
            env_step,
            library_env_steps,
            train_secs: secs,
            progress: e.progress_mean,
            drift: e.drift_mean,
            falls: e.falls,
            rollouts: e.rollouts,
            meets_bar: meets_bar(e),
        }
    }
}

/// A behaviour's learning curve: every episode, and loss averages every `curve_every` steps.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearningCurve {
    /// Finished episodes in order.
    pub episodes: Vec<EpisodeRecord>,
    /// Loss averages in order.
    pub losses: Vec<LossRecord>,
    /// Evaluations during training, in order (none unless asked for).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub evaluations: Vec<EvaluationRecord>,
}

impl LearningCurve {
    /// Mean return of the last `n` episodes (None before the first episode ends).
    pub fn mean_return(&self, n: usize) -> Option<f64> {
        let k = self.episodes.len().min(n);
        (k > 0).then(|| {
            self.episodes[self.episodes.len() - k..]
                .iter()
                .map(|e| e.ret)
                .sum::<f64>()
                / k as f64
        })
    }
}

/// The last transitions of a behaviour's training as s^m (issue 4 fits the behaviour dynamics
/// on them), in chronological order. Row `i` is the transition `mid[i] -> next_mid[i]`;
/// consecutive rows of one episode chain (`next_mid[i] == mid[i + 1]`).
///
/// s^m is stored in f32 (what the dynamics networks consume): within an episode of at most
/// 1000 steps from the origin |x|, |y| stay below ~100 m, where f32 resolves 8e-6 m.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DynamicsSamples {
    /// s^m before each transition, row-major `(n, 7)`.
    pub mid: Vec<f32>,
    /// s^m after each transition, row-major `(n, 7)`.
    pub next_mid: Vec<f32>,
    /// The transition ended its episode by a fall.
    pub terminated: Vec<bool>,
    /// The transition was the last of its episode (fall or episode cap); the next row starts a
    /// new episode from a reset.
    pub episode_end: Vec<bool>,
    /// Index of the training episode the transition belongs to.
    pub episode: Vec<u64>,
    /// Environment step index of the transition (0-based, this behaviour's counter).
    pub env_step: Vec<u64>,
}

impl DynamicsSamples {
    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.episode.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.episode.is_empty()
    }

    /// Checks that every column has the same length.
    pub(crate) fn check(&self) -> Result<()> {
        let n = self.len();
        let ok = self.mid.len() == n * MID_DIM
            && self.next_mid.len() == n * MID_DIM
            && self.terminated.len() == n
            && self.episode_end.len() == n
            && self.env_step.len() == n;
        if ok {
            Ok(())
        } else {
            Err(AgentError::BadInput {
                field: "dynamics",
                expected: format!(
                    "columns of {n} rows (mid and next_mid {} values)",
                    n * MID_DIM
                ),
                got: format!(
                    "mid {}, next_mid {}, terminated {}, episode_end {}, env_step {}",
                    self.mid.len(),
                    self.next_mid.len(),
                    self.terminated.len(),
                    self.episode_end.len(),
                    self.env_step.len()
                ),
            })
        }
    }
}

/// Fixed-capacity ring of the most recent transitions' s^m.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct DynamicsRing {
    pub(crate) capacity: usize,
    /// Rows in chronological order once [`DynamicsRing::ordered`]; `head` is the oldest row
    /// when the ring is full.
    pub(crate) rows: DynamicsSamples,
    pub(crate) head: usize,
}

impl DynamicsRing {
    pub(crate) fn new(capacity: usize) -> Self {
        Self {
            capacity,
            ..Self::default()
        }
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn push(
        &mut self,
        mid: &[f64],
        next_mid: &[f64],
        terminated: bool,
        episode_end: bool,
        episode: u64,
        env_step: u64,
    ) {
        if self.capacity == 0 {
            return;
        }
        let r = &mut self.rows;
        let m = mid.iter().map(|&x| x as f32);
        let n = next_mid.iter().map(|&x| x as f32);
        if r.len() < self.capacity {
            r.mid.extend(m);
            r.next_mid.extend(n);
            r.terminated.push(terminated);
            r.episode_end.push(episode_end);
            r.episode.push(episode);
            r.env_step.push(env_step);
        } else {
            let i = self.head;
            for (d, s) in r.mid[i * MID_DIM..(i + 1) * MID_DIM].iter_mut().zip(m) {
                *d = s;
            }
            for (d, s) in r.next_mid[i * MID_DIM..(i + 1) * MID_DIM].iter_mut().zip(n) {
                *d = s;
            }
            r.terminated[i] = terminated;
            r.episode_end[i] = episode_end;
            r.episode[i] = episode;
            r.env_step[i] = env_step;
            self.head = (self.head + 1) % self.capacity;
        }
    }

    /// The rows oldest first.
    pub(crate) fn ordered(&self) -> DynamicsSamples {
        let r = &self.rows;
        let h = self.head;
        let rot = |v: &[f32]| [&v[h * MID_DIM..], &v[..h * MID_DIM]].concat();
        fn rot1<T: Clone>(v: &[T], h: usize) -> Vec<T> {
            [&v[h..], &v[..h]].concat()
        }
        DynamicsSamples {
            mid: rot(&r.mid),
            next_mid: rot(&r.next_mid),
            terminated: rot1(&r.terminated, h),
            episode_end: rot1(&r.episode_end, h),
            episode: rot1(&r.episode, h),
            env_step: rot1(&r.env_step, h),
        }
    }

    /// A ring holding `samples` (oldest first), keeping the newest `capacity` of them.
    pub(crate) fn from_ordered(capacity: usize, samples: DynamicsSamples) -> Self {
        let n = samples.len();
        let skip = n.saturating_sub(capacity);
        let rows = DynamicsSamples {
            mid: samples.mid[skip * MID_DIM..].to_vec(),
            next_mid: samples.next_mid[skip * MID_DIM..].to_vec(),
            terminated: samples.terminated[skip..].to_vec(),
            episode_end: samples.episode_end[skip..].to_vec(),
            episode: samples.episode[skip..].to_vec(),
            env_step: samples.env_step[skip..].to_vec(),
        };
        Self {
            capacity,
            rows,
            head: 0,
        }
    }
}

/// Where a [`BehaviourTrainer`] stands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainProgress {
    /// Environment steps done.
    pub env_steps: u64,
    /// Environment steps to do in all (`td3.total_steps`).
    pub total_steps: u64,
    /// Finished episodes.
    pub episodes: u64,
    /// Return of the last finished episode.
    pub last_episode_return: Option<f64>,
    /// Mean return of the last 10 finished episodes.
    pub mean_return_10: Option<f64>,
    /// Mean critic loss of the last round of `update_every` updates.
    pub critic_loss: Option<f64>,
    /// Mean policy loss of the last round of updates.
    pub actor_loss: Option<f64>,
    /// TD3 updates done.
    pub updates: u64,
    /// Updates per second of time spent updating, over the last `train_steps` call (0 before).
    pub updates_per_sec: f64,
    /// Environment steps per wall-clock second (updates included), over the last call.
    pub env_steps_per_sec: f64,
    /// Episodes that ended by a fall.
    pub falls: u64,
}

/// A TD3 actor layer as the library stores it.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorTensor {
    /// `l{layer}.weight` (shape `(in, out)`: `y = x @ W + b`, PyTorch's `Linear.weight`
    /// transposed) or `l{layer}.bias` (shape `(out,)`).
    pub name: String,
    /// Its shape.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: Vec<f32>,
}

/// A behaviour after training: what the library and the dynamics models need.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainedBehaviour {
    /// Index in the library.
    pub index: usize,
    /// Name and v.
    pub spec: BehaviourSpec,
    /// The behaviour's own seed (derived from the library seed and the index).
    pub seed: u64,
    /// s^l width the actor takes.
    pub obs_dim: usize,
    /// Action width (8).
    pub act_dim: usize,
    /// Actor layers in order: `l0.weight`, `l0.bias`, `l1.weight`, ...
    pub actor: Vec<ActorTensor>,
    /// Learning curve.
    pub curve: LearningCurve,
    /// The last `dynamics_samples` transitions' s^m.
    pub dynamics: DynamicsSamples,
    /// Environment steps trained.
    pub env_steps: u64,
    /// TD3 updates done.
    pub updates: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Episodes that ended by a fall.
    pub falls: u64,
    /// The environment step of the evaluation whose policy `actor` is
    /// ([`TrainedBehaviour::with_kept`]); None: the policy at the end of training.
    pub policy_env_step: Option<u64>,
}

impl TrainedBehaviour {
    /// The same behaviour with the actor of `kept` instead of the last one.
    pub fn with_kept(self, kept: KeptPolicy) -> Self {
        Self {
            actor: kept.actor,
            policy_env_step: Some(kept.evaluation.env_step),
            ..self
        }
    }
}

/// Running sums of the update statistics.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct LossWindow {
    pub(crate) critic_sum: f64,
    pub(crate) actor_sum: f64,
    pub(crate) q_sum: f64,
    pub(crate) n: u64,
    pub(crate) actor_n: u64,
}

impl LossWindow {
    fn add(&mut self, critic: f32, actor: Option<f32>, q: f32) {
        self.critic_sum += f64::from(critic);
        self.q_sum += f64::from(q);
        self.n += 1;
        if let Some(a) = actor {
            self.actor_sum += f64::from(a);
            self.actor_n += 1;
        }
    }

    fn critic(&self) -> Option<f64> {
        (self.n > 0).then(|| self.critic_sum / self.n as f64)
    }

    fn actor(&self) -> Option<f64> {
        (self.actor_n > 0).then(|| self.actor_sum / self.actor_n as f64)
    }
}

/// Everything of a trainer's progress that is plain data (counters, the running episode's
/// scalars, loss sums, the curve); checkpointed as JSON.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct TrainerState {
    pub(crate) env_steps: u64,
    pub(crate) episodes: u64,
    pub(crate) falls: u64,
    pub(crate) episode_return: f64,
    pub(crate) episode_len: u64,
    /// Loss sums since the last curve point.
    pub(crate) window: LossWindow,
    /// Means of the last round of updates.
    pub(crate) last_critic_loss: Option<f64>,
    pub(crate) last_actor_loss: Option<f64>,
    pub(crate) curve: LearningCurve,
    /// Seconds spent in `train_steps`, over every session.
    #[serde(default)]
    pub(crate) train_secs: f64,
}

/// The seeds of one behaviour's random streams.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Seeds {
    pub(crate) behaviour: u64,
    pub(crate) td3: u64,
    pub(crate) replay: u64,
    pub(crate) explore: u64,
    pub(crate) env: u64,
}

impl Seeds {
    pub(crate) fn new(library_seed: u64, index: usize) -> Self {
        let behaviour = derive_seed(library_seed, index as u64);
        Self {
            behaviour,
            td3: derive_seed(behaviour, 1),
            replay: derive_seed(behaviour, 2),
            explore: derive_seed(behaviour, 3),
            env: derive_seed(behaviour, 4),
        }
    }

    /// Reset-noise seed of training episode `episode`: each episode reseeds the env, so a
    /// resumed trainer needs no simulator RNG state.
    pub(crate) fn episode(&self, episode: u64) -> u64 {
        derive_seed(self.env, episode)
    }
}

/// The running episode as the checkpoint needs it: its start state and its actions so far.
/// Resuming replays the actions from the start state, which reproduces the simulator's full
/// internal state (solver warm start included) bit for bit.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct EpisodeLog {
    pub(crate) start_qpos: Vec<f64>,
    pub(crate) start_qvel: Vec<f64>,
    /// `episode_len * ACTION_DIM` actions as applied (f32; the env receives them widened).
    pub(crate) actions: Vec<f32>,
}

/// Wall-clock measurements of the last `train_steps` call (not checkpointed).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Timing {
    pub(crate) updates_per_sec: f64,
    pub(crate) env_steps_per_sec: f64,
}

/// Trains one behaviour with TD3 as Spinning Up's `td3()` loop does: the first `start_steps`
/// actions uniform in [-1, 1], then the policy plus N(0, act_noise) clipped to [-1, 1]; from
/// step `update_after` on, every `update_every` steps, `update_every` updates of batch
/// `batch_size`; episodes end by a fall (terminal, masked in the TD target) or after
/// `max_episode_len` steps (truncated, bootstrapped), then the ant is reset at the origin.
///
/// Observations are s^l in f32; the reward is [`behaviour_reward`] on s^m. Owns its [`AntEnv`]
/// (free arena, fall recovery off), [`Td3`], [`ReplayBuffer`] and exploration RNG; `Send`, so
/// each can run on its own thread. The same spec and index give bit-identical training.
pub struct BehaviourTrainer {
    pub(crate) spec: LibrarySpec,
    pub(crate) index: usize,
    pub(crate) behaviour: BehaviourSpec,
    pub(crate) seeds: Seeds,
    pub(crate) env: AntEnv,
    pub(crate) td3: Td3,
    pub(crate) replay: ReplayBuffer,
    /// Uniform actions of the first phase and the exploration noise after it.
    pub(crate) rng: ChaCha8Rng,
    pub(crate) state: TrainerState,
    pub(crate) episode: EpisodeLog,
    pub(crate) dynamics: DynamicsRing,
    /// Current s^l (network input) and s^m (reward).
    pub(crate) obs_low: Vec<f32>,
    pub(crate) obs_mid: Vec<f64>,
    batch: Batch,
    /// Slots of the last minibatch drawn from a shared buffer.
    slots: Vec<usize>,
    pub(crate) timing: Timing,
    /// Set by the caller to stop a round of updates between two updates (see
    /// [`BehaviourTrainer::interrupt_when`]).
    interrupt: Option<Arc<AtomicBool>>,
}

/// One environment step as a replay buffer stores it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Collected {
    pub(crate) obs: Vec<f32>,
    pub(crate) act: Vec<f32>,
    /// The reward of the behaviour that collected it.
    pub(crate) reward: f32,
    pub(crate) next_obs: Vec<f32>,
    pub(crate) terminated: bool,
    /// `next_mid - mid`: what any behaviour's reward is recomputed from.
    pub(crate) change: [f32; MID_DIM],
}

impl std::fmt::Debug for BehaviourTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BehaviourTrainer")
            .field("library", &self.spec.name)
            .field("index", &self.index)
            .field("behaviour", &self.behaviour.name)
            .field("env_steps", &self.state.env_steps)
            .finish_non_exhaustive()
    }
}

/// `f64` view of an f32 action for the simulator.
fn widen(a: &[f32]) -> [f64; ACTION_DIM] {
    let mut out = [0.0; ACTION_DIM];
    for (o, &x) in out.iter_mut().zip(a) {
        *o = f64::from(x);
    }
    out
}

fn to_f32(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

impl BehaviourTrainer {
    /// A fresh trainer for behaviour `index` of `spec` (errors: invalid spec, index out of range).
    pub fn new(spec: &LibrarySpec, index: usize) -> Result<Self> {
        Self::with_replay_capacity(spec, index, spec.td3.replay_size)
    }

    /// As [`BehaviourTrainer::new`] with an own replay buffer of `capacity`: a learner of a
    /// shared buffer keeps an empty one of capacity 1, whose RNG draws its minibatches.
    pub(crate) fn with_replay_capacity(
        spec: &LibrarySpec,
        index: usize,
        capacity: usize,
    ) -> Result<Self> {
        let (behaviour, seeds, env) = Self::prepare(spec, index)?;
        let obs_dim = env.layout().low.len();
        let td3 = Td3::new(obs_dim, ACTION_DIM, &spec.td3, seeds.td3)?;
        let replay = ReplayBuffer::new(obs_dim, ACTION_DIM, capacity, seeds.replay)?;
        let rng = ChaCha8Rng::seed_from_u64(seeds.explore);
        let mut t = Self::assemble(spec, index, behaviour, seeds, env, td3, replay, rng);
        t.start_episode();
        Ok(t)
    }

    /// Validates and builds the parts a new and a resumed trainer share.
    pub(crate) fn prepare(
        spec: &LibrarySpec,
        index: usize,
    ) -> Result<(BehaviourSpec, Seeds, AntEnv)> {
        spec.validate()?;
        let behaviours = spec.behaviours();
        let behaviour = behaviours
            .get(index)
            .cloned()
            .ok_or_else(|| AgentError::BadInput {
                field: "index",
                expected: format!("a behaviour index below {}", behaviours.len()),
                got: index.to_string(),
            })?;
        let seeds = Seeds::new(spec.seed, index);
        let env = AntEnv::new(spec.env_config(seeds.episode(0), false)?)?;
        Ok((behaviour, seeds, env))
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn assemble(
        spec: &LibrarySpec,
        index: usize,
        behaviour: BehaviourSpec,
        seeds: Seeds,
        env: AntEnv,
        td3: Td3,
        replay: ReplayBuffer,
        rng: ChaCha8Rng,
    ) -> Self {
        let obs = env.observation();
        Self {
            spec: spec.clone(),
            index,
            behaviour,
            seeds,
            td3,
            replay,
            rng,
            state: TrainerState::default(),
            episode: EpisodeLog::default(),
            dynamics: DynamicsRing::new(spec.dynamics_samples),
            obs_low: to_f32(&obs.low),
            obs_mid: obs.mid,
            env,
            batch: Batch::default(),
            slots: Vec::new(),
            timing: Timing::default(),
            interrupt: None,
        }
    }

    /// Makes [`BehaviourTrainer::train_steps`] stop between two TD3 updates once `flag` is
    /// set, with [`AgentError::Cancelled`], so that a cancel need not wait for a whole round
    /// (`td3.update_every` updates). The trainer is then mid-round: drop it, never checkpoint
    /// it (a stop that must resume bit for bit leaves the flag alone).
    pub fn interrupt_when(&mut self, flag: Arc<AtomicBool>) {
        self.interrupt = Some(flag);
    }

    /// Resets the ant at the origin with this episode's reset-noise seed.
    fn start_episode(&mut self) {
        self.env.reseed(self.seeds.episode(self.state.episodes));
        let obs = self.env.reset();
        self.episode = EpisodeLog {
            start_qpos: self.env.qpos().to_vec(),
            start_qvel: self.env.qvel().to_vec(),
            actions: Vec::with_capacity(ACTION_DIM * 1000),
        };
        debug_assert_eq!(
            (self.episode.start_qpos.len(), self.episode.start_qvel.len()),
            (NQ, NV)
        );
        self.obs_low = to_f32(&obs.low);
        self.obs_mid = obs.mid;
        self.state.episode_return = 0.0;
        self.state.episode_len = 0;
    }

    /// Runs up to `n` more environment steps, with the updates the schedule calls for; stops
    /// early when `total_steps` is reached.
    pub fn train_steps(&mut self, n: u64) -> Result<TrainProgress> {
        let started = Instant::now();
        let (steps0, updates0) = (self.state.env_steps, self.td3.updates());
        let mut update_secs = 0.0;
        for _ in 0..n {
            if self.is_done() {
                break;
            }
            update_secs += self.step()?;
        }
        let secs = started.elapsed().as_secs_f64();
        self.state.train_secs += secs;
        let (steps, updates) = (self.state.env_steps - steps0, self.td3.updates() - updates0);
        if steps > 0 && secs > 0.0 {
            self.timing.env_steps_per_sec = steps as f64 / secs;
        }
        if updates > 0 && update_secs > 0.0 {
            self.timing.updates_per_sec = updates as f64 / update_secs;
        }
        Ok(self.progress())
    }

    /// One environment step and, when due, one round of updates; returns seconds spent updating.
    fn step(&mut self) -> Result<f64> {
        let cfg = &self.spec.td3;
        let t = self.state.env_steps;
        let random = t < cfg.start_steps;
        let c = self.collect(random)?;
        self.replay
            .push(&c.obs, &c.act, c.reward, &c.next_obs, c.terminated)?;
        let cfg = &self.spec.td3;
        let mut update_secs = 0.0;
        if t >= cfg.update_after && t.is_multiple_of(cfg.update_every) {
            update_secs = self.update_round(cfg.update_every, None)?;
        }
        if self.state.env_steps.is_multiple_of(self.spec.curve_every) {
            self.flush_losses();
        }
        Ok(update_secs)
    }

    /// One environment step of this behaviour's episode, without storing or learning from it:
    /// uniform actions when `random`, else the policy plus exploration noise. Keeps the
    /// episode's bookkeeping (return, curve, s^m samples, reset after a fall or the cap).
    pub(crate) fn collect(&mut self, random: bool) -> Result<Collected> {
        let cfg = &self.spec.td3;
        let t = self.state.env_steps;
        let limit = cfg.action_limit;
        let action: Vec<f32> = if random {
            (0..ACTION_DIM)
                .map(|_| self.rng.random_range(-limit..limit))
                .collect()
        } else {
            let mut a = self.td3.act(&self.obs_low)?;
            for x in &mut a {
                let z: f32 = self.rng.sample(StandardNormal);
                *x = (*x + cfg.act_noise * z).clamp(-limit, limit);
            }
            a
        };
        let out = self.env.step(&widen(&action))?;
        let next_low = to_f32(&out.observation.low);
        let next_mid = out.observation.mid;
        let change = mid_change(&self.obs_mid, &next_mid);
        // Gymnasium semantics: a fall terminates (no bootstrap, even on the cap's last step);
        // the cap only truncates.
        let terminated = out.fell;
        let reward = self.spec.reward.reward_of_change(
            &change,
            &self.behaviour.v,
            &self.spec.reward_weights,
            &action,
            terminated,
        );
        if !reward.is_finite() {
            return Err(AgentError::Diverged {
                env_step: t,
                what: "reward",
                value: reward,
            });
        }
        let s = &mut self.state;
        s.env_steps += 1;
        s.episode_len += 1;
        s.episode_return += reward;
        let truncated = !terminated && s.episode_len >= cfg.max_episode_len;
        self.dynamics.push(
            &self.obs_mid,
            &next_mid,
            terminated,
            terminated || truncated,
            s.episodes,
            t,
        );
        self.episode.actions.extend_from_slice(&action);
        let obs = std::mem::replace(&mut self.obs_low, next_low.clone());
        self.obs_mid = next_mid;
        if terminated || truncated {
            s.curve.episodes.push(EpisodeRecord {
                env_step: s.env_steps,
                ret: s.episode_return,
                length: s.episode_len,
                terminated,
            });
            s.episodes += 1;
            s.falls += u64::from(terminated);
            self.start_episode();
        }
        Ok(Collected {
            obs,
            act: action,
            reward: reward as f32,
            next_obs: next_low,
            terminated,
            change: change.map(|d| d as f32),
        })
    }

    /// `n` TD3 updates, from the own replay buffer or from `shared` (relabelled for this
    /// behaviour, drawn with the own buffer's RNG); returns the seconds they took.
    pub(crate) fn update_round(&mut self, n: u64, shared: Option<&SharedReplay>) -> Result<f64> {
        let started = Instant::now();
        let batch_size = self.spec.td3.batch_size;
        let mut round = LossWindow::default();
        for _ in 0..n {
            if self
                .interrupt
                .as_ref()
                .is_some_and(|f| f.load(Ordering::Acquire))
            {
                return Err(AgentError::Cancelled);
            }
            match shared {
                None => self.replay.sample_into(batch_size, &mut self.batch)?,
                Some(buffer) => buffer.sample_relabelled(
                    self.replay.rng_mut(),
                    batch_size,
                    &mut self.batch,
                    &mut self.slots,
                    &self.spec,
                    &self.behaviour.v,
                )?,
            }
            let st = self.td3.update(&self.batch)?;
            if !st.critic_loss.is_finite() {
                return Err(AgentError::Diverged {
                    env_step: self.state.env_steps,
                    what: "critic_loss",
                    value: f64::from(st.critic_loss),
                });
            }
            round.add(st.critic_loss, st.actor_loss, st.q1_mean);
            self.state
                .window
                .add(st.critic_loss, st.actor_loss, st.q1_mean);
        }
        self.state.last_critic_loss = round.critic();
        self.state.last_actor_loss = round.actor();
        Ok(started.elapsed().as_secs_f64())
    }

    /// Closes the current loss window into a curve point (if it saw any update).
    pub(crate) fn flush_losses(&mut self) {
        let s = &mut self.state;
        if let Some(critic_loss) = s.window.critic() {
            s.curve.losses.push(LossRecord {
                env_step: s.env_steps,
                updates: self.td3.updates(),
                critic_loss,
                actor_loss: s.window.actor(),
                q_mean: s.window.q_sum / s.window.n as f64,
            });
        }
        s.window = LossWindow::default();
    }

    /// Where training stands; the rates are those of the last [`BehaviourTrainer::train_steps`].
    pub fn progress(&self) -> TrainProgress {
        let s = &self.state;
        TrainProgress {
            env_steps: s.env_steps,
            total_steps: self.spec.td3.total_steps,
            episodes: s.episodes,
            last_episode_return: s.curve.episodes.last().map(|e| e.ret),
            mean_return_10: s.curve.mean_return(10),
            critic_loss: s.last_critic_loss,
            actor_loss: s.last_actor_loss,
            updates: self.td3.updates(),
            updates_per_sec: self.timing.updates_per_sec,
            env_steps_per_sec: self.timing.env_steps_per_sec,
            falls: s.falls,
        }
    }

    /// Evaluates the current deterministic policy as [`crate::evaluate`] evaluates a library's.
    pub fn evaluate(
        &self,
        rollouts: usize,
        steps: usize,
        seed: u64,
    ) -> Result<BehaviourEvaluation> {
        evaluate_policy(
            &self.spec,
            &self.behaviour.name,
            &self.behaviour.v,
            |low| Ok(widen(&self.td3.act(&to_f32(low))?).to_vec()),
            rollouts,
            steps,
            seed,
        )
    }

    /// Evaluates the current policy and adds the result to the learning curve; the library had
    /// collected `library_env_steps` after `train_secs` seconds of training.
    pub fn record_evaluation(
        &mut self,
        rollouts: usize,
        steps: usize,
        seed: u64,
        library_env_steps: u64,
        train_secs: f64,
    ) -> Result<EvaluationRecord> {
        let e = self.evaluate(rollouts, steps, seed)?;
        let r = EvaluationRecord::new(&e, self.state.env_steps, library_env_steps, train_secs);
        self.state.curve.evaluations.push(r.clone());
        Ok(r)
    }

    /// Seconds spent training this behaviour so far, over every session.
    pub fn train_secs(&self) -> f64 {
        self.state.train_secs
    }

    /// Whether `total_steps` environment steps are done.
    pub fn is_done(&self) -> bool {
        self.state.env_steps >= self.spec.td3.total_steps
    }

    /// Behaviour index in the library.
    pub fn index(&self) -> usize {
        self.index
    }

    /// The behaviour being trained.
    pub fn behaviour(&self) -> &BehaviourSpec {
        &self.behaviour
    }

    /// The learning curve so far.
    pub fn curve(&self) -> &LearningCurve {
        &self.state.curve
    }

    /// The TD3 learner (read-only: weights, update count).
    pub fn td3(&self) -> &Td3 {
        &self.td3
    }

    /// The replay buffer (read-only).
    pub fn replay(&self) -> &ReplayBuffer {
        &self.replay
    }

    /// The training environment (read-only: qpos, qvel).
    pub fn env(&self) -> &AntEnv {
        &self.env
    }

    /// The kept s^m samples so far, oldest first.
    pub fn dynamics_samples(&self) -> DynamicsSamples {
        self.dynamics.ordered()
    }

    /// The trained behaviour: actor weights, curve (the open loss window closed) and the kept
    /// s^m samples. Works before `total_steps` too (e.g. a cancelled job keeps what it has).
    pub fn finish(mut self) -> Result<TrainedBehaviour> {
        if !self.is_done() {
            tracing::warn!(
                behaviour = %self.behaviour.name,
                env_steps = self.state.env_steps,
                total_steps = self.spec.td3.total_steps,
                "finishing a behaviour before its total_steps"
            );
        }
        self.flush_losses();
        let actor = self.actor()?;
        Ok(TrainedBehaviour {
            index: self.index,
            spec: self.behaviour.clone(),
            seed: self.seeds.behaviour,
            obs_dim: self.td3.obs_dim(),
            act_dim: self.td3.act_dim(),
            actor,
            dynamics: self.dynamics.ordered(),
            curve: std::mem::take(&mut self.state.curve),
            env_steps: self.state.env_steps,
            updates: self.td3.updates(),
            episodes: self.state.episodes,
            falls: self.state.falls,
            policy_env_step: None,
        })
    }

    /// The actor's layers as the library stores them: `l0.weight`, `l0.bias`, `l1.weight`, ...
    pub fn actor(&self) -> Result<Vec<ActorTensor>> {
        actor_tensors(&self.spec, &self.td3)
    }

    /// Restores the running episode after a resume by replaying its actions from its start
    /// state; `expect` is the state the checkpoint recorded, compared bit for bit.
    pub(crate) fn replay_episode(
        &mut self,
        expect_qpos: &[f64],
        expect_qvel: &[f64],
    ) -> Result<()> {
        let log = std::mem::take(&mut self.episode);
        let mut obs = self.env.reset_to(&log.start_qpos, &log.start_qvel)?;
        for a in log.actions.chunks_exact(ACTION_DIM) {
            obs = self.env.step(&widen(a))?.observation;
        }
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        if bits(self.env.qpos()) != bits(expect_qpos) || bits(self.env.qvel()) != bits(expect_qvel)
        {
            // Another MuJoCo build or CPU: continue from the recorded state (close, not exact).
            tracing::warn!(
                behaviour = %self.behaviour.name,
                "replaying the checkpointed episode did not reproduce its state bit for bit; \
                 continuing from the recorded state"
            );
            obs = self.env.reset_to(expect_qpos, expect_qvel)?;
        }
        self.obs_low = to_f32(&obs.low);
        self.obs_mid = obs.mid;
        self.episode = log;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reward_is_one_minus_l1_error_of_the_step() {
        let mid = [1.0, 2.0, 0.5, 1.0, 0.0, 0.0, 0.0];
        let next = [1.05, 2.01, 0.49, 1.0, 0.0, 0.0, 0.02];
        let v = [0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let r = behaviour_reward(&mid, &next, &v);
        assert!((r - (1.0 - (0.01 + 0.01 + 0.02))).abs() < 1e-12, "{r}");
        assert_eq!(behaviour_reward(&mid, &mid, &[0.0; 7]), 1.0);
        let w = [1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.5];
        let r = weighted_behaviour_reward(&mid, &next, &v, &w);
        assert!((r - (1.0 - (0.01 + 0.01))).abs() < 1e-12, "{r}");
    }

    #[test]
    fn progress_reward_pays_velocity_along_v_and_penalises_sideways_and_effort() {
        let progress = RewardKind::Progress {
            healthy: 1.0,
            forward_weight: 1.0,
            max_speed: None,
            lateral_weight: 2.0,
            ctrl_cost_weight: 0.5,
            fall_penalty: 0.0,
        };
        let mid = [1.0, 2.0, 0.5, 1.0, 0.0, 0.0, 0.0];
        // 0.1 m along -y (behaviour direction) and 0.02 m along +x in one 0.05 s step.
        let next = [1.02, 1.9, 0.4, 1.0, 0.0, 0.0, 0.3];
        let v = [0.0, -0.05, 0.0, 0.0, 0.0, 0.0, 0.0];
        let action = [0.5_f32, -0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let r = progress.reward(&mid, &next, &v, &[1.0; MID_DIM], &action);
        let expect = 1.0 + 0.1 / DT - 2.0 * 0.02 / DT - 0.5 * 1.5;
        assert!((r - expect).abs() < 1e-9, "{r} vs {expect}");
        // A speed cap: 2 m/s along v pays as 1 m/s.
        let capped = RewardKind::Progress {
            healthy: 1.0,
            forward_weight: 4.0,
            max_speed: Some(1.0),
            lateral_weight: 2.0,
            ctrl_cost_weight: 0.5,
            fall_penalty: 0.0,
        };
        let r = capped.reward(&mid, &next, &v, &[1.0; MID_DIM], &action);
        let expect = 1.0 + 4.0 * 1.0 - 2.0 * 0.02 / DT - 0.5 * 1.5;
        assert!((r - expect).abs() < 1e-9, "{r} vs {expect}");
        // Standing still earns only the healthy term, walking along v beats it.
        let still = progress.reward(&mid, &mid, &v, &[1.0; MID_DIM], &[0.0; 8]);
        assert_eq!(still, 1.0);
        // The paper variant is R_v, whatever the action.
        let paper = RewardKind::Paper.reward(&mid, &next, &v, &[1.0; MID_DIM], &action);
        assert_eq!(paper, behaviour_reward(&mid, &next, &v));
    }

    #[test]
    fn progress_reward_needs_an_xy_direction() {
        let spec = LibrarySpec {
            behaviours: vec![BehaviourSpec {
                name: "up".into(),
                v: vec![0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0],
            }],
            reward: RewardKind::Progress {
                healthy: 1.0,
                forward_weight: 1.0,
                max_speed: None,
                lateral_weight: 1.0,
                ctrl_cost_weight: 0.5,
                fall_penalty: 0.0,
            },
            ..LibrarySpec::default()
        };
        let err = spec.validate().expect_err("no x-y direction").to_string();
        assert!(err.contains("reward") && err.contains("\"up\""), "{err}");
    }

    #[test]
    fn default_spec_is_four_cardinal_behaviours_and_validates() {
        let spec = LibrarySpec::default();
        spec.validate().expect("valid");
        let b = spec.behaviours();
        assert_eq!(
            b.iter().map(|b| b.name.as_str()).collect::<Vec<_>>(),
            ["+x", "-x", "+y", "-y"]
        );
        assert_eq!(b[1].v, vec![-0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(b[2].v[1], 0.05);
    }

    #[test]
    fn bad_specs_name_their_field() {
        let cases: Vec<(LibrarySpec, &str)> = vec![
            (
                LibrarySpec {
                    gear: 100,
                    ..Default::default()
                },
                "gear",
            ),
            (
                LibrarySpec {
                    speed: 0.0,
                    ..Default::default()
                },
                "speed",
            ),
            (
                LibrarySpec {
                    name: " ".into(),
                    ..Default::default()
                },
                "name",
            ),
            (
                LibrarySpec {
                    behaviours: vec![BehaviourSpec {
                        name: "a".into(),
                        v: vec![0.1; 3],
                    }],
                    ..Default::default()
                },
                "behaviours.v",
            ),
            (
                LibrarySpec {
                    behaviours: vec![
                        BehaviourSpec {
                            name: "a".into(),
                            v: vec![0.1; 7],
                        },
                        BehaviourSpec {
                            name: "a".into(),
                            v: vec![0.2; 7],
                        },
                    ],
                    ..Default::default()
                },
                "behaviours.name",
            ),
            (
                LibrarySpec {
                    checkpoint_every: 0,
                    ..Default::default()
                },
                "checkpoint_every",
            ),
            (
                LibrarySpec {
                    reward_weights: vec![1.0; 6],
                    ..Default::default()
                },
                "reward_weights",
            ),
            (
                LibrarySpec {
                    reward: RewardKind::Progress {
                        healthy: 1.0,
                        forward_weight: 1.0,
                        max_speed: None,
                        lateral_weight: 0.0,
                        ctrl_cost_weight: 0.0,
                        fall_penalty: -1.0,
                    },
                    ..Default::default()
                },
                "fall_penalty",
            ),
            (
                LibrarySpec {
                    td3: Td3Config {
                        batch_size: 0,
                        ..Default::default()
                    },
                    ..Default::default()
                },
                "batch_size",
            ),
        ];
        for (spec, field) in cases {
            let err = spec.validate().expect_err(field);
            assert!(err.to_string().contains(field), "{field}: {err}");
        }
        assert!(serde_json::from_str::<LibrarySpec>(r#"{"sped": 1}"#).is_err());
    }

    #[test]
    fn dynamics_ring_keeps_the_newest_rows_in_order() {
        let mut ring = DynamicsRing::new(3);
        for i in 0..5_u64 {
            let m = [i as f64; 7];
            ring.push(&m, &[i as f64 + 0.5; 7], i == 2, i == 2, i / 3, i);
        }
        let s = ring.ordered();
        assert_eq!(s.env_step, vec![2, 3, 4]);
        assert_eq!(s.mid[0], 2.0);
        assert_eq!(s.next_mid[7 * 2], 4.5);
        assert_eq!(s.terminated, vec![true, false, false]);
        s.check().expect("consistent");
        let back = DynamicsRing::from_ordered(2, s.clone());
        assert_eq!(back.ordered().env_step, vec![3, 4]);
        assert_eq!(DynamicsRing::from_ordered(3, s.clone()).ordered(), s);
    }

    #[test]
    fn derived_seeds_differ_per_index_and_tag() {
        let a = Seeds::new(0, 0);
        let b = Seeds::new(0, 1);
        assert_ne!(a.behaviour, b.behaviour);
        assert_ne!(a.td3, a.replay);
        assert_ne!(a.episode(0), a.episode(1));
        assert_eq!(Seeds::new(0, 0), a);
    }
}
