//! What a live environment is and reports: its spec and info, snapshots, counters, and the
//! transitions of a batch of steps.

use std::sync::Arc;

use hrl_sim::{
    ACTION_DIM, AntEnv, Arena, EnvConfig, Frame, FrameRequest, Observation, StateLayout,
};

/// One validated control vector.
pub type Action = [f64; ACTION_DIM];

/// What to build: a validated sim config plus the arena's display name.
#[derive(Debug, Clone)]
pub struct EnvSpec {
    /// The simulation config.
    pub config: EnvConfig,
    /// The built-in name, or `custom-maze` / `custom-walls`.
    pub arena_name: String,
    /// Who asked for it: the client's IP address (or "in-process").
    pub created_by: String,
    /// The client's lease (validated), renewed with all its environments together.
    pub lease: Option<String>,
    /// The user it belongs to (None: everybody's, see [`crate::owners`]).
    pub owner: Option<String>,
}

/// The fixed description of a live environment.
#[derive(Debug, Clone)]
pub struct EnvInfo {
    /// Server-assigned id.
    pub id: String,
    /// Built-in arena name, or `custom-maze` / `custom-walls`.
    pub arena_name: String,
    /// Motor gear (150 or 30).
    pub gear: u32,
    /// Reset-noise seed.
    pub seed: u64,
    /// Whether s^l carries contact forces.
    pub contact_forces: bool,
    /// Falls are recovered in place (else left as they are, Gymnasium's way).
    pub recover_falls: bool,
    /// What counts as a fall.
    pub health: hrl_sim::HealthRule,
    /// Transitions carry Gymnasium Ant-v5's reward.
    pub ant_v5_reward: bool,
    /// Names of the s^l, s^m, s^h dimensions.
    pub layout: StateLayout,
    /// Arena reset position (x, y).
    pub start: [f64; 2],
    /// The arena (walls and maze map), for agents' graphs and pictures.
    pub arena: Arena,
    /// Creation order, for stable listings.
    pub(super) sequence: u64,
    /// [`EnvSpec::created_by`].
    pub created_by: String,
    /// [`EnvSpec::lease`].
    pub lease: Option<String>,
    /// [`EnvSpec::owner`].
    pub owner: Option<String>,
}

/// A live environment's description with its current counters.
#[derive(Debug, Clone)]
pub struct EnvSummary {
    /// The fixed description.
    pub info: Arc<EnvInfo>,
    /// Environment steps since creation.
    pub steps: u64,
    /// Falls since creation.
    pub falls: u64,
}

/// Current state of an environment (after a reset or on request).
#[derive(Debug, Clone)]
pub struct EnvSnapshot {
    /// Environment id.
    pub id: String,
    /// s^l, s^m, s^h.
    pub observation: Observation,
    /// MuJoCo qpos.
    pub qpos: Vec<f64>,
    /// MuJoCo qvel.
    pub qvel: Vec<f64>,
    /// Counters after the call.
    pub counters: Counters,
}

/// Step and fall counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Steps since creation.
    pub steps: u64,
    /// Falls since creation.
    pub falls: u64,
    /// Steps since the last reset.
    pub episode_steps: u64,
    /// Falls since the last reset.
    pub episode_falls: u64,
}

impl Counters {
    pub(super) fn of(env: &AntEnv) -> Self {
        Self {
            steps: env.total_steps(),
            falls: env.total_falls(),
            episode_steps: env.steps(),
            episode_falls: env.falls(),
        }
    }
}

/// MuJoCo's generalised positions and velocities.
#[derive(Debug, Clone, PartialEq)]
pub struct RawState {
    /// qpos, length nq.
    pub qpos: Vec<f64>,
    /// qvel, length nv.
    pub qvel: Vec<f64>,
}

/// What one action did.
#[derive(Debug, Clone)]
pub struct StepTransition {
    /// State after the step.
    pub observation: Observation,
    /// The ant fell (and was set upright in place).
    pub fell: bool,
    /// qpos and qvel after the step, when asked for.
    pub raw: Option<RawState>,
    /// Gymnasium Ant-v5 would end the episode here.
    pub terminated: bool,
    /// Ant-v5's reward and its terms, when the environment computes it.
    pub reward: Option<hrl_sim::AntV5Reward>,
}

/// The result of a batch of steps.
#[derive(Debug, Clone)]
pub struct StepBatch {
    /// One per action, or only the last with `last_only`.
    pub transitions: Vec<StepTransition>,
    /// Counters after the batch.
    pub counters: Counters,
    /// Actions applied (all of them unless `stopped` is set).
    pub done: usize,
    /// Why the batch stopped before its last action, if it did.
    pub stopped: Option<StopReason>,
    /// The frames `StepOptions::frames` asked for, each with its episode step count.
    pub frames: Vec<(u64, Frame)>,
}

/// Why a batch stopped before its last action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The call's deadline passed.
    Deadline,
    /// The caller went away (its RPC was cancelled or its deadline fired first).
    Cancelled,
    /// The server is stopping and its grace period for in-flight calls is over.
    ShuttingDown,
}

/// How to report a batch.
#[derive(Debug, Clone, Default)]
pub struct StepOptions {
    /// Add qpos/qvel to each reported transition.
    pub include_raw: bool,
    /// Report only the last transition.
    pub last_only: bool,
    /// Frames to render during the batch.
    pub frames: Option<FrameEvery>,
}

/// A frame after every `every`-th step of an episode (`every` ≥ 1).
#[derive(Debug, Clone)]
pub struct FrameEvery {
    /// What to render.
    pub request: FrameRequest,
    /// The episode step counts that get a frame are its multiples.
    pub every: u64,
}
