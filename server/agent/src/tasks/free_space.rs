//! Free-space navigation (paper §5.1, after DADS): reach an x-y goal drawn uniformly from
//! `[-15, 15]²`; the metric is the normalised distance `Σ_{t=1}^{T} ||s_t - g|| / (T ||g||)`
//! over `T = 200` steps, averaged over episodes. Paper: 0.49 (0.17); DADS about 0.35.
//!
//! Every episode starts at rest at the origin and the agent keeps control for all `T` steps:
//! reaching the goal does not end the episode (the distance at every step counts, as in DADS).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::mid::dynamics::DynamicsSet;
use crate::mid::environment::{BehaviourPolicies, Environment};
use crate::mid::mpc::{MpcConfig, Sampler};
use crate::mid::navigation::{NavigationConfig, Navigator, StepRecord};
use crate::seeds::seed_for;
use crate::tasks::settings::{PROGRESS_EVERY, check_gear};

/// The free-space task; defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FreeSpaceConfig {
    /// Episodes, each with its own goal (paper: 10).
    pub episodes: usize,
    /// T, control steps per episode (paper: 200).
    pub episode_steps: u64,
    /// Goals are uniform in `[-goal_range, goal_range]²` (paper: 15).
    pub goal_range: f64,
    /// Seed of the goal sampler. Episode `i` seeds its MPC sampler with
    /// `navigation.mpc.seed + i`.
    pub seed: u64,
    /// MPC and threshold; `stop_at_goal` is ignored (control goes on for all T steps).
    pub navigation: NavigationConfig,
}

impl Default for FreeSpaceConfig {
    fn default() -> Self {
        Self {
            episodes: 10,
            episode_steps: 200,
            goal_range: 15.0,
            seed: 0,
            navigation: NavigationConfig::default(),
        }
    }
}

impl FreeSpaceConfig {
    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        if self.episodes == 0 {
            return Err(AgentError::InvalidConfig {
                field: "episodes",
                reason: "must be at least 1 (paper: 10)".into(),
            });
        }
        if self.episode_steps == 0 {
            return Err(AgentError::InvalidConfig {
                field: "episode_steps",
                reason: "must be at least 1 (paper: 200)".into(),
            });
        }
        // Beyond the arena limit a goal is unreachable, and near f64::MAX the width of
        // [-r, r] overflows to infinity, which the uniform sampler cannot draw from.
        if !(self.goal_range > 0.0 && self.goal_range <= hrl_sim::MAX_COORD) {
            return Err(AgentError::InvalidConfig {
                field: "goal_range",
                reason: format!(
                    "must be positive and at most the arena limit {} (paper: 15), got {}",
                    hrl_sim::MAX_COORD,
                    self.goal_range
                ),
            });
        }
        if self.navigation.mpc.cost_dims.len() != 2 {
            return Err(AgentError::InvalidConfig {
                field: "navigation.mpc.cost_dims",
                reason: "free_space scores x-y goals: needs exactly two cost dims".into(),
            });
        }
        self.navigation.validate()
    }
}

/// One episode of the free-space task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FreeSpaceEpisode {
    /// The goal.
    pub goal: [f64; 2],
    /// `Σ_t ||s_t - g|| / (T ||g||)`.
    pub normalized_distance: f64,
    /// Distance to the goal after the last step.
    pub final_distance: f64,
    /// Smallest distance to the goal over the episode.
    pub min_distance: f64,
    /// First step after which the agent was within the threshold of the goal.
    pub reached_at: Option<u64>,
    /// Falls (recovered in place).
    pub falls: u64,
    /// How often each behaviour ran.
    pub behaviour_counts: Vec<u64>,
}

/// The task's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FreeSpaceResult {
    /// Every episode, in order.
    pub episodes: Vec<FreeSpaceEpisode>,
    /// Mean normalised distance over the episodes.
    pub mean: f64,
    /// Its population standard deviation (numpy's default, ddof 0).
    pub std: f64,
}

/// Runs the free-space task in `env` (which must be a free arena whose start is the origin)
/// with the library's `policies` and their `dynamics`.
pub fn free_space<E, P>(
    env: &mut E,
    policies: &P,
    dynamics: &DynamicsSet,
    cfg: &FreeSpaceConfig,
) -> Result<FreeSpaceResult>
where
    E: Environment + ?Sized,
    P: BehaviourPolicies + ?Sized,
{
    free_space_observed(env, policies, dynamics, cfg, &mut |_| Ok(()))
}

/// What [`free_space_observed`] reports as it goes.
#[derive(Debug)]
pub enum FreeSpaceEvent<'a> {
    /// An episode begins (0-based index) with the agent at rest at `start`.
    EpisodeStart {
        /// Index of the episode.
        episode: usize,
        /// Where the agent stands (x, y).
        start: [f64; 2],
    },
    /// One control step was taken.
    Step(&'a StepRecord),
    /// An episode ended.
    EpisodeEnd(&'a FreeSpaceEpisode),
}

/// [`free_space`] with a callback on every episode start, step and episode end; an error from
/// the callback (e.g. [`AgentError::Cancelled`]) stops the run and is returned.
pub fn free_space_observed<E, P>(
    env: &mut E,
    policies: &P,
    dynamics: &DynamicsSet,
    cfg: &FreeSpaceConfig,
    on_event: &mut dyn FnMut(FreeSpaceEvent<'_>) -> Result<()>,
) -> Result<FreeSpaceResult>
where
    E: Environment + ?Sized,
    P: BehaviourPolicies + ?Sized,
{
    cfg.validate()?;
    let mut goal_rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let r = cfg.goal_range;
    let mut episodes = Vec::with_capacity(cfg.episodes);
    for i in 0..cfg.episodes {
        let goal = loop {
            let g = [goal_rng.random_range(-r..=r), goal_rng.random_range(-r..=r)];
            // ||g|| divides the metric; a goal at the origin (probability 0) is redrawn.
            if g[0] != 0.0 || g[1] != 0.0 {
                break g;
            }
        };
        let norm = goal[0].hypot(goal[1]);
        let obs = env.reset_at_rest()?;
        on_event(FreeSpaceEvent::EpisodeStart {
            episode: i,
            start: [
                obs.mid.first().copied().unwrap_or(0.0),
                obs.mid.get(1).copied().unwrap_or(0.0),
            ],
        })?;
        let mut nav_cfg = cfg.navigation.clone();
        nav_cfg.stop_at_goal = false;
        nav_cfg.record = false;
        nav_cfg.mpc.seed = cfg.navigation.mpc.seed.wrapping_add(i as u64);
        let mut nav = Navigator::new(env, &goal, cfg.episode_steps, &nav_cfg)?;
        let mut sum = 0.0;
        let mut min_distance = nav.distance();
        while !nav.is_done() {
            let rec = nav.step(env, policies, dynamics)?;
            on_event(FreeSpaceEvent::Step(&rec))?;
            sum += rec.distance;
            min_distance = min_distance.min(rec.distance);
        }
        let result = nav.finish();
        let normalized_distance = sum / (cfg.episode_steps as f64 * norm);
        tracing::info!(
            episode = i,
            goal_x = goal[0],
            goal_y = goal[1],
            normalized_distance,
            final_distance = result.final_distance,
            falls = result.falls,
            "free_space episode"
        );
        let episode = FreeSpaceEpisode {
            goal,
            normalized_distance,
            final_distance: result.final_distance,
            min_distance,
            reached_at: result.reached_at,
            falls: result.falls,
            behaviour_counts: result.behaviour_counts,
        };
        on_event(FreeSpaceEvent::EpisodeEnd(&episode))?;
        episodes.push(episode);
    }
    let n = episodes.len() as f64;
    let mean = episodes.iter().map(|e| e.normalized_distance).sum::<f64>() / n;
    let var = episodes
        .iter()
        .map(|e| (e.normalized_distance - mean).powi(2))
        .sum::<f64>()
        / n;
    Ok(FreeSpaceResult {
        episodes,
        mean,
        std: var.sqrt(),
    })
}

/// The free-space task's config; defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FreeSpaceTaskConfig {
    /// Motor gear (paper: 150).
    pub gear: u32,
    /// Episodes, each with its own goal (paper: 10).
    pub episodes: usize,
    /// T, control steps per episode (paper: 200).
    pub episode_steps: u64,
    /// Goals are uniform in `[-goal_range, goal_range]²` (paper: 15).
    pub goal_range: f64,
    /// An episode counts as a success when the agent came closer than this to the goal
    /// (reported beside the paper's metric; ours: 0.5, the paper's T).
    pub threshold: f64,
    /// How the MPC picks candidate behaviour sequences (paper: uniform; or exhaustive).
    pub sampler: Sampler,
    /// H: behaviours per MPC candidate sequence (paper: 2).
    pub horizon: usize,
    /// K: sequences the uniform sampler draws per decision (paper: 16).
    pub mpc_samples: usize,
    /// The uniform sampler also scores the previous decision's best sequence (ours: true;
    /// false: K fresh samples only, the paper).
    pub mpc_warm_start: bool,
    /// Environment steps between progress reports (and cancellation checks).
    pub progress_every: u64,
}

impl Default for FreeSpaceTaskConfig {
    fn default() -> Self {
        let fs = FreeSpaceConfig::default();
        Self {
            gear: 150,
            episodes: fs.episodes,
            episode_steps: fs.episode_steps,
            goal_range: fs.goal_range,
            threshold: fs.navigation.threshold,
            sampler: Sampler::Uniform,
            horizon: 2,
            mpc_samples: 16,
            mpc_warm_start: true,
            progress_every: PROGRESS_EVERY,
        }
    }
}

impl FreeSpaceTaskConfig {
    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        check_gear(self.gear)?;
        if self.mpc_samples == 0 {
            return Err(AgentError::InvalidConfig {
                field: "mpc_samples",
                reason: "must be at least 1 (paper: 16)".into(),
            });
        }
        if self.progress_every == 0 {
            return Err(AgentError::InvalidConfig {
                field: "progress_every",
                reason: "must be at least 1 step".into(),
            });
        }
        self.free_space(0).validate()
    }

    /// The wrapped task's config with goal seed `seed`.
    pub(crate) fn free_space(&self, seed: u64) -> FreeSpaceConfig {
        FreeSpaceConfig {
            episodes: self.episodes,
            episode_steps: self.episode_steps,
            goal_range: self.goal_range,
            seed,
            navigation: NavigationConfig {
                threshold: self.threshold,
                stop_at_goal: false,
                record: false,
                mpc: MpcConfig {
                    horizon: self.horizon,
                    sampler: self.sampler,
                    samples: self.mpc_samples,
                    seed: seed_for(seed, 1),
                    cost_dims: vec![0, 1],
                    warm_start: self.mpc_warm_start,
                },
            },
        }
    }
}
