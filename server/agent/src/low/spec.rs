//! What a behaviour library trains ([`LibrarySpec`], `configs/behaviours-gear*.json`) and how
//! it is checked.

use hrl_sim::{EnvConfig, Gear};
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::low::reward::{MID_DIM, RewardKind};
use crate::low::td3_config::Td3Config;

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
