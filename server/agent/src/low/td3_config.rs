//! TD3 hyperparameters.

use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};

/// TD3 hyperparameters and the training-loop schedule. Defaults are the paper's table "Behavior
/// Learning Parameters" (Spinning Up's TD3 with 1e5 random steps); Adam's constants, which the
/// paper does not list, are PyTorch's defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Td3Config {
    /// Hidden layer sizes of the policy and of each Q network, ReLU after each (paper: [256, 256]).
    pub hidden_sizes: Vec<usize>,
    /// Discount factor gamma (paper: 0.99).
    pub gamma: f32,
    /// Polyak factor: target = polyak * target + (1 - polyak) * online (paper: 0.995).
    pub polyak: f64,
    /// Adam learning rate of the policy (paper: 1e-3).
    pub pi_lr: f64,
    /// Adam learning rate of the twin Q networks (paper: 1e-3).
    pub q_lr: f64,
    /// Adam beta1, the first-moment decay (PyTorch default 0.9).
    pub adam_beta1: f64,
    /// Adam beta2, the second-moment decay (PyTorch default 0.999).
    pub adam_beta2: f64,
    /// Adam epsilon added to the root of the second moment (PyTorch default 1e-8).
    pub adam_eps: f64,
    /// Minibatch size of one update (paper: 100).
    pub batch_size: usize,
    /// Replay buffer capacity in transitions; the oldest are overwritten (paper: 1e6).
    pub replay_size: usize,
    /// Policy and target networks are updated once per this many Q updates (paper: 2).
    pub policy_delay: u64,
    /// Std-dev of the Gaussian target policy smoothing noise, in action units (paper: 0.2).
    pub target_noise: f32,
    /// The smoothing noise is clipped to +-this (paper: 0.5).
    pub noise_clip: f32,
    /// Std-dev of the Gaussian exploration noise added to the policy's action (paper: 0.1).
    pub act_noise: f32,
    /// Actions are in [-action_limit, action_limit]; the tanh head is scaled by it (Ant: 1).
    pub action_limit: f32,
    /// Environment steps with uniformly random actions before the policy acts (paper: 1e5).
    pub start_steps: u64,
    /// Environment steps collected before the first update (paper: 1000).
    pub update_after: u64,
    /// Every this many environment steps, run this many updates (paper: 50).
    pub update_every: u64,
    /// An episode is cut (truncated, not terminated) after this many steps (paper: 1000).
    pub max_episode_len: u64,
    /// Environment steps of training per behaviour (paper: 400K).
    pub total_steps: u64,
}

impl Default for Td3Config {
    fn default() -> Self {
        Self {
            hidden_sizes: vec![256, 256],
            gamma: 0.99,
            polyak: 0.995,
            pi_lr: 1e-3,
            q_lr: 1e-3,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            batch_size: 100,
            replay_size: 1_000_000,
            policy_delay: 2,
            target_noise: 0.2,
            noise_clip: 0.5,
            act_noise: 0.1,
            action_limit: 1.0,
            start_steps: 100_000,
            update_after: 1000,
            update_every: 50,
            max_episode_len: 1000,
            total_steps: 400_000,
        }
    }
}

fn invalid(field: &'static str, reason: impl Into<String>) -> AgentError {
    AgentError::InvalidConfig {
        field,
        reason: reason.into(),
    }
}

impl Td3Config {
    /// Checks every field's range; the error names the first field out of range.
    pub fn validate(&self) -> Result<()> {
        if self.hidden_sizes.is_empty() {
            return Err(invalid("hidden_sizes", "needs at least one hidden layer"));
        }
        if self.hidden_sizes.contains(&0) {
            return Err(invalid("hidden_sizes", "layer sizes must be positive"));
        }
        let unit_open = |field, v: f64| {
            if v.is_finite() && v > 0.0 && v < 1.0 {
                Ok(())
            } else {
                Err(invalid(field, format!("must be in (0, 1), got {v}")))
            }
        };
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
        let non_negative = |field, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(invalid(field, format!("must be >= 0 and finite, got {v}")))
            }
        };
        if !(self.gamma.is_finite() && (0.0..=1.0).contains(&self.gamma)) {
            return Err(invalid(
                "gamma",
                format!("must be in [0, 1], got {}", self.gamma),
            ));
        }
        if !(self.polyak.is_finite() && (0.0..=1.0).contains(&self.polyak)) {
            return Err(invalid(
                "polyak",
                format!("must be in [0, 1], got {}", self.polyak),
            ));
        }
        positive("pi_lr", self.pi_lr)?;
        positive("q_lr", self.q_lr)?;
        unit_open("adam_beta1", self.adam_beta1)?;
        unit_open("adam_beta2", self.adam_beta2)?;
        positive("adam_eps", self.adam_eps)?;
        if self.batch_size == 0 {
            return Err(invalid("batch_size", "must be at least 1"));
        }
        if self.replay_size == 0 {
            return Err(invalid("replay_size", "must be at least 1"));
        }
        if self.policy_delay == 0 {
            return Err(invalid("policy_delay", "must be at least 1"));
        }
        non_negative("target_noise", f64::from(self.target_noise))?;
        non_negative("noise_clip", f64::from(self.noise_clip))?;
        non_negative("act_noise", f64::from(self.act_noise))?;
        positive("action_limit", f64::from(self.action_limit))?;
        if self.update_every == 0 {
            return Err(invalid("update_every", "must be at least 1"));
        }
        if self.max_episode_len == 0 {
            return Err(invalid("max_episode_len", "must be at least 1"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_partial_json_fills_in_defaults() {
        Td3Config::default().validate().expect("defaults");
        let cfg: Td3Config =
            serde_json::from_str(r#"{"hidden_sizes": [8, 8], "batch_size": 10}"#).expect("json");
        assert_eq!(cfg.hidden_sizes, vec![8, 8]);
        assert_eq!(cfg.batch_size, 10);
        assert_eq!(cfg.start_steps, 100_000);
        assert!(serde_json::from_str::<Td3Config>(r#"{"gama": 0.9}"#).is_err());
    }

    #[test]
    fn out_of_range_values_name_their_field() {
        let cfg = Td3Config {
            adam_beta2: 1.0,
            ..Td3Config::default()
        };
        let err = cfg.validate().expect_err("beta2 = 1");
        assert!(err.to_string().contains("adam_beta2"), "{err}");
        let cfg = Td3Config {
            hidden_sizes: vec![],
            ..Td3Config::default()
        };
        assert!(
            cfg.validate()
                .expect_err("empty")
                .to_string()
                .contains("hidden_sizes")
        );
    }
}
