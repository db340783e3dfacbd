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

use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};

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

mod model;
mod set;
mod trajectory;

pub use model::{DynamicsModel, DynamicsReport, NamedTensor};
pub use set::{DynamicsManifest, DynamicsSet, ModelEntry};
pub use trajectory::{MidTrajectory, MidTransition};

#[cfg(test)]
mod tests {
    use super::model::{Heading, percentile, quat_mul, yaw_of};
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
