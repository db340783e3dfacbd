//! What training a behaviour records: its episodes, losses and evaluations (the learning
//! curve), its progress, its actor, and the s^m transitions its dynamics model is fitted to.

use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::low::reward::MID_DIM;
use crate::low::spec::BehaviourSpec;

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

/// Where a [`BehaviourTrainer`](crate::BehaviourTrainer) stands.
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
