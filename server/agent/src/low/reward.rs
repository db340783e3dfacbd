//! The rewards of a behaviour (paper eq. 1 and Ant-v5's, turned towards v), all computed from
//! the change of s^m over one step.

use hrl_sim::DT;
use serde::{Deserialize, Serialize};

/// Width of s^m: torso x, y, z, qw, qx, qy, qz.
pub const MID_DIM: usize = 7;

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

impl RewardKind {
    /// The reward of one step of behaviour `v` that took s^m from `mid` to `next_mid` with
    /// `action` and did not end in a fall; `weights` are [`LibrarySpec::reward_weights`](crate::LibrarySpec::reward_weights).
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

/// The behaviour reward `R_v = 1 - ||(s^m_{t+1} - s^m_t) - v||_1` (paper eq. 1).
pub fn behaviour_reward(mid: &[f64], next_mid: &[f64], v: &[f64]) -> f64 {
    weighted_behaviour_reward(mid, next_mid, v, &[1.0; MID_DIM])
}

/// `1 - sum_k w_k |(s^m_{t+1} - s^m_t)_k - v_k|`: [`behaviour_reward`] with per-dimension
/// weights ([`LibrarySpec::reward_weights`](crate::LibrarySpec::reward_weights)).
pub fn weighted_behaviour_reward(mid: &[f64], next_mid: &[f64], v: &[f64], w: &[f64]) -> f64 {
    RewardKind::Paper.reward(mid, next_mid, v, w, &[])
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
}
