//! The Ant environment: reset, step, state split and fall recovery.

use std::sync::Arc;

use mujoco_rs::prelude::{MjData, MjModel, MjtWarning};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::{Arena, Gear, SimError, mjcf};

/// Number of actuators (controls per environment step), in Gymnasium's order:
/// hip_4, ankle_4, hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3.
pub const ACTION_DIM: usize = 8;
/// Length of `qpos`: free joint (x, y, z, qw, qx, qy, qz) and 8 hinge angles.
pub const NQ: usize = 15;
/// Length of `qvel`: free joint (vx, vy, vz, wx, wy, wz) and 8 hinge velocities.
pub const NV: usize = 14;
/// Bodies whose clipped `cfrc_ext` Gymnasium puts in the observation (all but the world body).
pub const N_CONTACT_BODIES: usize = 13;
/// Number of contact-force dimensions (6 per body).
pub const N_CONTACT: usize = 6 * N_CONTACT_BODIES;
/// Physics steps per environment step (Gymnasium Ant-v5's `frame_skip`).
pub const FRAME_SKIP: usize = 5;
/// Physics timestep in seconds (from the MJCF).
pub const TIMESTEP: f64 = 0.01;
/// Environment step duration in seconds (`FRAME_SKIP * TIMESTEP`).
pub const DT: f64 = FRAME_SKIP as f64 * TIMESTEP;
/// Torso height of the model's initial pose (`qpos0[2]`); fall recovery puts the torso here.
pub const INIT_TORSO_Z: f64 = 0.75;
/// Largest |qpos| or |qvel| element `reset_to` accepts. MuJoCo silently resets any state beyond
/// 1e10, which would teleport the ant; anything near this bound is meaningless anyway.
pub const MAX_STATE_ABS: f64 = 1.0e6;

/// Body names in model order (body 1..=13), used to name contact-force dimensions.
const BODY_NAMES: [&str; N_CONTACT_BODIES] = [
    "torso",
    "front_left_leg",
    "aux_1",
    "front_left_foot",
    "front_right_leg",
    "aux_2",
    "front_right_foot",
    "back_leg",
    "aux_3",
    "back_foot",
    "right_back_leg",
    "aux_4",
    "right_back_foot",
];
/// Hinge joints in qpos order.
const JOINT_NAMES: [&str; 8] = [
    "hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3", "hip_4", "ankle_4",
];

/// Configuration of one [`AntEnv`]. Defaults: free arena, gear 150, seed 0, no contact forces, and
/// Gymnasium Ant-v5's values for everything else.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    /// Where the ant walks (free space, wall boxes, or a maze map).
    pub arena: Arena,
    /// Motor gear: 150 (Gymnasium Ant-v5) or 30 (the paper's waypoint and complex tasks).
    pub gear: Gear,
    /// Seed of the reset-noise generator; the same seed gives the same sequence of resets.
    pub seed: u64,
    /// Append Gymnasium's 78 clipped contact forces (`cfrc_ext` of bodies 1..13) to s^l.
    pub contact_forces: bool,
    /// Gymnasium `reset_noise_scale`: qpos gets U(−s, s) noise and qvel s·N(0, 1) noise (0.1).
    pub reset_noise_scale: f64,
    /// Gymnasium `healthy_z_range`: the torso height must stay inside it, inclusive ((0.2, 1.0)).
    pub healthy_z_range: (f64, f64),
    /// Gymnasium `contact_force_range`: contact forces in s^l are clipped to it ((−1, 1)).
    pub contact_force_range: (f64, f64),
    /// Set a fallen (unhealthy) ant upright in place after the step that made it fall (true).
    /// With false the state is left as it is and [`StepOutcome::fell`] reports it.
    pub recover_falls: bool,
    /// What counts as a fall ([`HealthRule::Paper`]: Gymnasium's test and upside down).
    pub health: HealthRule,
    /// Compute Gymnasium Ant-v5's reward of every step ([`StepOutcome::ant_v5_reward`]); it
    /// needs MuJoCo's contact forces, which cost a little per step (false).
    pub ant_v5_reward: bool,
}

/// What makes the ant unhealthy (a fall).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HealthRule {
    /// Gymnasium's test (a finite state, the torso height inside `healthy_z_range`), and also
    /// the torso upside down: an ant on its back cannot walk (the paper's agent, the default).
    #[default]
    Paper,
    /// Gymnasium Ant-v5's test only, so that episodes end exactly where Ant-v5's do.
    Gymnasium,
}

/// Gymnasium Ant-v5's reward of one step and its terms (Gymnasium's `info` keys), computed from
/// MuJoCo's state as Ant-v5 computes it: the torso body's x velocity over the step, 1 while
/// healthy (Gymnasium's test), 0.5·|a|² and 5e-4·|clip(cfrc_ext, ±1)|².
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AntV5Reward {
    /// `reward_forward + reward_survive + reward_ctrl + reward_contact`.
    pub reward: f64,
    /// The torso's x velocity (its body frame's x change over the step, divided by dt).
    pub reward_forward: f64,
    /// The torso's y velocity, as `reward_forward` is its x velocity (Ant-v5's `info`).
    pub y_velocity: f64,
    /// Minus the control cost.
    pub reward_ctrl: f64,
    /// Minus the contact cost.
    pub reward_contact: f64,
    /// The sum of the squared clipped contact forces that `reward_contact` weighs by 5e-4.
    pub contact_forces_squared: f64,
    /// The healthy reward: 1 while Gymnasium's health test holds, else 0.
    pub reward_survive: f64,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            arena: Arena::Free,
            gear: Gear::Gear150,
            seed: 0,
            contact_forces: false,
            reset_noise_scale: 0.1,
            healthy_z_range: (0.2, 1.0),
            contact_force_range: (-1.0, 1.0),
            recover_falls: true,
            health: HealthRule::Paper,
            ant_v5_reward: false,
        }
    }
}

impl EnvConfig {
    /// Checks every field; errors name the field.
    pub fn validate(&self) -> Result<(), SimError> {
        self.arena.validate()?;
        let s = self.reset_noise_scale;
        if !s.is_finite() || !(0.0..=1.0).contains(&s) {
            return Err(SimError::invalid(
                "reset_noise_scale",
                format!("must be a finite number in [0, 1] (Gymnasium default 0.1), got {s}"),
            ));
        }
        let (lo, hi) = self.healthy_z_range;
        if !lo.is_finite() || !hi.is_finite() || lo >= hi {
            return Err(SimError::invalid(
                "healthy_z_range",
                format!(
                    "must be two finite numbers (min, max) with min < max (Gymnasium default (0.2, 1.0)), got ({lo}, {hi})"
                ),
            ));
        }
        let (lo, hi) = self.contact_force_range;
        if lo.is_nan() || hi.is_nan() || lo > hi {
            return Err(SimError::invalid(
                "contact_force_range",
                format!(
                    "must be two numbers (min, max) with min <= max (Gymnasium default (-1, 1)), got ({lo}, {hi})"
                ),
            ));
        }
        Ok(())
    }
}

/// Names of every dimension of the three state levels (paper §2.1), in order.
///
/// - `low` (s^l, proprioceptive, 27 or 105 dims): Gymnasium Ant-v5's observation without x-y,
///   i.e. `qpos[2..15]` (torso z, torso quaternion w x y z, 8 hinge angles in the order
///   hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3, hip_4, ankle_4) then `qvel[0..14]`
///   (torso linear velocity x y z, torso angular velocity x y z, 8 hinge velocities), then with
///   `contact_forces` the 78 values of `cfrc_ext` for bodies 1..13 (6 each: torque x y z, force
///   x y z, about the centre of mass), clipped to `contact_force_range` — exactly Gymnasium's
///   layout and values after every step. (After a reset Gymnasium reports stale zeros because it
///   has not called `mj_rnePostConstraint` yet; we report the actual forces of the reset state.)
/// - `mid` (s^m, external, 7 dims): torso x, y, z, qw, qx, qy, qz (`qpos[0..7]`).
/// - `high` (s^h, dimensions of interest, 2 dims): torso x, y.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StateLayout {
    /// Names of s^l's dimensions.
    pub low: Vec<String>,
    /// Names of s^m's dimensions.
    pub mid: Vec<String>,
    /// Names of s^h's dimensions.
    pub high: Vec<String>,
}

impl StateLayout {
    /// The layout for an ant with or without contact forces in s^l.
    pub fn new(contact_forces: bool) -> Self {
        let mut low: Vec<String> = ["torso_z", "torso_qw", "torso_qx", "torso_qy", "torso_qz"]
            .iter()
            .map(|s| (*s).to_owned())
            .collect();
        low.extend(JOINT_NAMES.iter().map(|j| format!("{j}_angle")));
        low.extend(
            [
                "torso_vx", "torso_vy", "torso_vz", "torso_wx", "torso_wy", "torso_wz",
            ]
            .iter()
            .map(|s| (*s).to_owned()),
        );
        low.extend(JOINT_NAMES.iter().map(|j| format!("{j}_vel")));
        if contact_forces {
            for b in BODY_NAMES {
                for k in [
                    "torque_x", "torque_y", "torque_z", "force_x", "force_y", "force_z",
                ] {
                    low.push(format!("{b}_cfrc_{k}"));
                }
            }
        }
        let mid = [
            "torso_x", "torso_y", "torso_z", "torso_qw", "torso_qx", "torso_qy", "torso_qz",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        let high = ["torso_x", "torso_y"]
            .iter()
            .map(|s| (*s).to_owned())
            .collect();
        StateLayout { low, mid, high }
    }
}

/// The state split into the paper's three levels; see [`StateLayout`] for the dimensions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// s^l: proprioceptive state.
    pub low: Vec<f64>,
    /// s^m: external state (torso position and orientation).
    pub mid: Vec<f64>,
    /// s^h: torso x-y.
    pub high: Vec<f64>,
}

/// What one [`AntEnv::step`] produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepOutcome {
    /// The state after the step (after recovery, if the ant fell and `recover_falls` is on).
    pub observation: Observation,
    /// The ant was unhealthy at the end of the physics step (non-finite state, torso height out of
    /// `healthy_z_range`, or upside down). With `recover_falls` it has already been set upright.
    pub fell: bool,
    /// Gymnasium Ant-v5 would end the episode here: its health test failed at the end of the
    /// physics step (before any recovery), whatever [`EnvConfig::health`] says.
    pub terminated: bool,
    /// Ant-v5's reward of the step, when [`EnvConfig::ant_v5_reward`] is on.
    pub ant_v5_reward: Option<AntV5Reward>,
}

/// One MuJoCo Ant with its arena. `Send`: keep one per worker thread.
pub struct AntEnv {
    cfg: EnvConfig,
    layout: StateLayout,
    data: MjData<Arc<MjModel>>,
    rng: ChaCha8Rng,
    /// `qpos0` of the compiled model (Gymnasium's `init_qpos`).
    init_qpos: [f64; NQ],
    start: [f64; 2],
    steps: u64,
    falls: u64,
    total_steps: u64,
    total_falls: u64,
    /// Torso x-y and yaw after the last healthy step: where to recover if the state went bad.
    last_good: [f64; 3],
}

impl std::fmt::Debug for AntEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AntEnv")
            .field("cfg", &self.cfg)
            .field("steps", &self.steps)
            .field("falls", &self.falls)
            .finish_non_exhaustive()
    }
}

/// Builds and compiles the MJCF for `cfg` (arena walls, gear). Shared with the benchmark so that
/// both loops step exactly the same model.
pub(crate) fn compile_model(cfg: &EnvConfig) -> Result<Arc<MjModel>, SimError> {
    cfg.validate()?;
    let xml = mjcf::arena_xml(cfg.gear, &cfg.arena.walls());
    let model = mjcf::compile(&xml)?;
    let m = model.ffi();
    // Guards against an edited assets/ant.xml that no longer matches the constants above.
    if m.nq as usize != NQ
        || m.nv as usize != NV
        || m.nu as usize != ACTION_DIM
        || m.nbody as usize != N_CONTACT_BODIES + 1
    {
        return Err(SimError::ModelCompile(format!(
            "model has nq={} nv={} nu={} nbody={}, expected {NQ} {NV} {ACTION_DIM} {}",
            m.nq,
            m.nv,
            m.nu,
            m.nbody,
            N_CONTACT_BODIES + 1
        )));
    }
    Ok(model)
}

/// Yaw (heading about world z) of a unit quaternion (w, x, y, z).
fn yaw_of(q: &[f64]) -> f64 {
    let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Largest x-y distance fall recovery moves the ant to get its rest pose clear of the walls.
pub const MAX_RECOVERY_SHIFT: f64 = 0.5;

/// Recovery poses to try, in order: in place with the heading kept, then turned by 15°, 30°
/// and 45° either way, then the same headings on rings of growing radius (0.05 m steps, 16
/// directions) up to [`MAX_RECOVERY_SHIFT`].
fn recovery_candidates(x: f64, y: f64, yaw: f64) -> impl Iterator<Item = (f64, f64, f64)> {
    const TURNS_DEG: [f64; 6] = [0.0, 15.0, -15.0, 30.0, -30.0, 45.0];
    const RING_STEP: f64 = 0.05;
    const DIRECTIONS: usize = 16;
    let rings = (MAX_RECOVERY_SHIFT / RING_STEP).round() as usize;
    (0..=rings).flat_map(move |ring| {
        let r = ring as f64 * RING_STEP;
        let directions = if ring == 0 { 1 } else { DIRECTIONS };
        TURNS_DEG.iter().flat_map(move |turn| {
            (0..directions).map(move |k| {
                let a = k as f64 * std::f64::consts::TAU / DIRECTIONS as f64;
                (x + r * a.cos(), y + r * a.sin(), yaw + turn.to_radians())
            })
        })
    })
}

impl AntEnv {
    /// Builds the MJCF for `cfg`, compiles it and resets with `cfg.seed`.
    pub fn new(cfg: EnvConfig) -> Result<Self, SimError> {
        let model = compile_model(&cfg)?;
        let data = MjData::new(model);
        let mut init_qpos = [0.0; NQ];
        init_qpos.copy_from_slice(data.qpos());
        let start = cfg.arena.start();
        let mut env = AntEnv {
            layout: StateLayout::new(cfg.contact_forces),
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            cfg,
            data,
            init_qpos,
            start,
            steps: 0,
            falls: 0,
            total_steps: 0,
            total_falls: 0,
            last_good: [start[0], start[1], 0.0],
        };
        env.reset();
        Ok(env)
    }

    /// Restarts the reset-noise generator from `seed` (the next [`reset`](Self::reset) is then the
    /// same as the first reset of a new env with that seed).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// Gymnasium Ant-v5 reset: `mj_resetData`, then qpos = init + U(−s, s) (15 draws), qvel =
    /// s·N(0, 1) (14 draws), placed at the arena start (x-y offset), then `mj_forward`.
    /// Clears the per-episode step and fall counters.
    pub fn reset(&mut self) -> Observation {
        let s = self.cfg.reset_noise_scale;
        let mut qpos = self.init_qpos;
        for q in qpos.iter_mut() {
            // Gymnasium: np_random.uniform(low=-s, high=s)
            *q += if s > 0.0 {
                self.rng.random_range(-s..s)
            } else {
                0.0
            };
        }
        qpos[0] += self.start[0];
        qpos[1] += self.start[1];
        let mut qvel = [0.0; NV];
        for v in qvel.iter_mut() {
            let n: f64 = self.rng.sample(StandardNormal);
            *v = s * n;
        }
        self.set_state(&qpos, &qvel);
        self.steps = 0;
        self.falls = 0;
        self.observation()
    }

    /// Resets to an explicit state (like Gymnasium's `reset` followed by `set_state`):
    /// `mj_resetData`, copy qpos (length [`NQ`]) and qvel (length [`NV`]), `mj_forward`.
    /// Every element must be finite and within ±[`MAX_STATE_ABS`]. Clears the per-episode counters.
    pub fn reset_to(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<Observation, SimError> {
        check_vec("qpos", qpos, NQ)?;
        check_vec("qvel", qvel, NV)?;
        self.set_state(qpos, qvel);
        self.steps = 0;
        self.falls = 0;
        Ok(self.observation())
    }

    fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) {
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        if self.cfg.contact_forces {
            self.data.rne_post_constraint();
        }
        self.remember_if_good();
    }

    fn remember_if_good(&mut self) {
        let q = self.data.qpos();
        if q[..7].iter().all(|v| v.is_finite()) {
            self.last_good = [q[0], q[1], yaw_of(&q[3..7])];
        }
    }

    /// One environment step: set the 8 controls (MuJoCo clamps them to [−1, 1]), run
    /// [`FRAME_SKIP`] physics steps, and check health. An unhealthy ant is counted as a fall and,
    /// with `recover_falls`, set upright in place: same torso x-y, yaw heading kept, torso at
    /// [`INIT_TORSO_Z`], joints at rest (0), all velocities 0; next to walls turned or moved
    /// off them by at most [`MAX_RECOVERY_SHIFT`] (see `recover`). If MuJoCo itself had to
    /// reset a blown-up state, the ant is recovered at its last healthy x-y instead (never
    /// teleported).
    ///
    /// Errors: `action` not of length [`ACTION_DIM`] or with a non-finite element.
    pub fn step(&mut self, action: &[f64]) -> Result<StepOutcome, SimError> {
        if action.len() != ACTION_DIM {
            return Err(SimError::invalid(
                "action",
                format!(
                    "has {} elements, expected {ACTION_DIM} (one per motor)",
                    action.len()
                ),
            ));
        }
        if let Some(i) = action.iter().position(|a| !a.is_finite()) {
            return Err(SimError::invalid(
                format!("action[{i}]"),
                format!("must be a finite number, got {}", action[i]),
            ));
        }
        let bad_before = self.bad_state_warnings();
        let xy_before = self.torso_xy();
        self.data.ctrl_mut().copy_from_slice(action);
        for _ in 0..FRAME_SKIP {
            self.data.step();
        }
        if self.cfg.contact_forces || self.cfg.ant_v5_reward {
            // Gymnasium calls this after every step; cfrc_ext is stale without it.
            self.data.rne_post_constraint();
        }
        self.steps += 1;
        self.total_steps += 1;
        // MuJoCo resets the data (ant back at the origin) when the state blows up; that would be a
        // teleport, so it counts as a fall at the last good position.
        let blew_up = self.bad_state_warnings() != bad_before;
        let gymnasium_healthy = self.gymnasium_healthy();
        let ant_v5_reward = self
            .cfg
            .ant_v5_reward
            .then(|| self.ant_v5_reward(xy_before, action, gymnasium_healthy));
        let fell = blew_up || !self.is_healthy();
        if fell {
            self.falls += 1;
            self.total_falls += 1;
            if self.cfg.recover_falls {
                self.recover(blew_up);
            }
        } else {
            self.remember_if_good();
        }
        Ok(StepOutcome {
            observation: self.observation(),
            fell,
            terminated: !gymnasium_healthy,
            ant_v5_reward,
        })
    }

    /// The torso body's frame position (x, y), as Gymnasium reads `data.body("torso").xpos`.
    fn torso_xy(&self) -> [f64; 2] {
        let p = self.data.xpos()[1];
        [p[0], p[1]]
    }

    /// Ant-v5's `_get_rew` for the step that started at `xy_before` with `action`.
    fn ant_v5_reward(&self, xy_before: [f64; 2], action: &[f64], healthy: bool) -> AntV5Reward {
        let xy = self.torso_xy();
        let reward_forward = (xy[0] - xy_before[0]) / DT;
        let y_velocity = (xy[1] - xy_before[1]) / DT;
        let reward_survive = if healthy { 1.0 } else { 0.0 };
        let reward_ctrl = -0.5 * action.iter().map(|a| a * a).sum::<f64>();
        let (lo, hi) = self.cfg.contact_force_range;
        let contact: f64 = self
            .data
            .cfrc_ext()
            .iter()
            .flatten()
            .map(|f| f.clamp(lo, hi).powi(2))
            .sum();
        let reward_contact = -5e-4 * contact;
        let contact_forces_squared = contact;
        AntV5Reward {
            reward: reward_forward + reward_survive + reward_ctrl + reward_contact,
            reward_forward,
            y_velocity,
            reward_ctrl,
            reward_contact,
            contact_forces_squared,
            reward_survive,
        }
    }

    /// Gymnasium Ant-v5's `is_healthy`: a finite state and the torso height inside
    /// `healthy_z_range`, inclusive.
    fn gymnasium_healthy(&self) -> bool {
        let q = self.data.qpos();
        let (lo, hi) = self.cfg.healthy_z_range;
        q.iter().chain(self.data.qvel()).all(|v| v.is_finite()) && (lo..=hi).contains(&q[2])
    }

    fn bad_state_warnings(&self) -> i64 {
        let w = self.data.warning();
        [
            MjtWarning::mjWARN_BADQPOS,
            MjtWarning::mjWARN_BADQVEL,
            MjtWarning::mjWARN_BADQACC,
        ]
        .iter()
        .map(|k| i64::from(w[*k as usize].number))
        .sum()
    }

    /// The configured health test ([`EnvConfig::health`]): Gymnasium's (the state is finite,
    /// the torso height within `healthy_z_range`, inclusive), and with [`HealthRule::Paper`]
    /// also the torso's z axis pointing up.
    pub fn is_healthy(&self) -> bool {
        if !self.gymnasium_healthy() {
            return false;
        }
        if self.cfg.health == HealthRule::Gymnasium {
            return true;
        }
        let q = self.data.qpos();
        // z component of the torso's z axis in world frame, for a possibly unnormalised quaternion.
        let (w, x, y, z) = (q[3], q[4], q[5], q[6]);
        let zz = w * w - x * x - y * y + z * z;
        zz > 0.0
    }

    /// Sets the ant upright in place: same torso x-y (the last good one if the state is not
    /// finite), yaw heading kept, torso at [`INIT_TORSO_Z`], joints at rest (0, the model's
    /// initial pose), all velocities 0.
    ///
    /// The rest pose spans 0.88 m from the torso in x and y; against a wall, or in a maze corner
    /// where no heading fits, it would put legs inside the wall, and the contact solver then
    /// throws the ant up (a "fall" above `healthy_z_range`) every step or two, for ever. So the
    /// pose is turned (up to ±45°, which covers every heading of the four-legged body) and, if
    /// no heading fits, moved off the walls by the smallest shift that fits, at most
    /// [`MAX_RECOVERY_SHIFT`] (as a real ant standing up against a wall pushes off it). Where
    /// nothing fits the pose stays as it was. In free space it is never moved.
    fn recover(&mut self, use_last_good: bool) {
        let q = self.data.qpos();
        let [mut x, mut y, mut yaw] = self.last_good;
        if !use_last_good && q[..7].iter().all(|v| v.is_finite()) {
            x = q[0];
            y = q[1];
            yaw = yaw_of(&q[3..7]);
        }
        let pose = recovery_candidates(x, y, yaw)
            .find(|&(cx, cy, cyaw)| {
                self.set_rest_pose(cx, cy, cyaw);
                !self.penetrates()
            })
            .unwrap_or_else(|| {
                tracing::debug!(x, y, "no recovery pose clear of the walls; kept in place");
                self.set_rest_pose(x, y, yaw);
                (x, y, yaw)
            });
        if self.cfg.contact_forces {
            self.data.rne_post_constraint();
        }
        self.last_good = [pose.0, pose.1, pose.2];
        tracing::debug!(
            x = pose.0,
            y = pose.1,
            yaw = pose.2,
            shift = (pose.0 - x).hypot(pose.1 - y),
            turn = pose.2 - yaw,
            "ant fell; set upright"
        );
    }

    /// Sets the ant upright in place as fall recovery does (see `recover`), and counts it as a
    /// fall: for an ant that stands wedged, upright but with its legs caught against a wall, so
    /// that its own actions no longer move it. Returns the new state.
    pub fn stand_up(&mut self) -> Observation {
        self.falls += 1;
        self.total_falls += 1;
        self.recover(false);
        self.observation()
    }

    /// The rest pose upright at (x, y) facing `yaw`, all velocities 0, forward kinematics and
    /// collision detection run. Only the state is replaced (not `mj_resetData`): simulated time
    /// and controls carry on.
    fn set_rest_pose(&mut self, x: f64, y: f64, yaw: f64) {
        let mut qpos = self.init_qpos;
        qpos[0] = x;
        qpos[1] = y;
        qpos[2] = INIT_TORSO_Z;
        qpos[3] = (yaw / 2.0).cos();
        qpos[4] = 0.0;
        qpos[5] = 0.0;
        qpos[6] = (yaw / 2.0).sin();
        self.data.qpos_mut().copy_from_slice(&qpos);
        self.data.qvel_mut().copy_from_slice(&[0.0; NV]);
        self.data.forward();
    }

    /// Whether the current pose has a geom inside another. At rest pose height the ant touches
    /// nothing but walls (its feet are off the floor, and its own geoms do not collide).
    fn penetrates(&self) -> bool {
        self.data.contact().iter().any(|c| c.dist < 0.0)
    }

    /// The current state split into s^l, s^m, s^h (see [`StateLayout`]).
    pub fn observation(&self) -> Observation {
        let q = self.data.qpos();
        let v = self.data.qvel();
        let mut low = Vec::with_capacity(self.layout.low.len());
        low.extend_from_slice(&q[2..]);
        low.extend_from_slice(v);
        if self.cfg.contact_forces {
            let (lo, hi) = self.cfg.contact_force_range;
            let cfrc = self.data.cfrc_ext();
            for body in &cfrc[1..] {
                low.extend(body.iter().map(|f| f.clamp(lo, hi)));
            }
        }
        Observation {
            low,
            mid: q[..7].to_vec(),
            high: q[..2].to_vec(),
        }
    }

    /// Generalised positions (length [`NQ`]).
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    /// Generalised velocities (length [`NV`]).
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// Environment steps since the last reset.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Falls (unhealthy steps, recovered or not) since the last reset.
    pub fn falls(&self) -> u64 {
        self.falls
    }

    /// Environment steps since the env was created.
    pub fn total_steps(&self) -> u64 {
        self.total_steps
    }

    /// Falls since the env was created.
    pub fn total_falls(&self) -> u64 {
        self.total_falls
    }

    /// Names of the dimensions of s^l, s^m, s^h.
    pub fn layout(&self) -> &StateLayout {
        &self.layout
    }

    /// The configuration this env was built with.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// The compiled MuJoCo model.
    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    /// The world position of every geom (floor and walls included), as of the last step.
    pub fn geom_positions(&self) -> &[[f64; 3]] {
        self.data.geom_xpos()
    }

    /// The simulation state, for the renderer (which updates its scene from it; MuJoCo's
    /// `mjv_updateScene` takes it mutably, though it changes no physics state).
    pub(crate) fn data_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        &mut self.data
    }

    /// Simulated time in seconds since the last reset.
    pub fn time(&self) -> f64 {
        self.data.time()
    }
}

fn check_vec(field: &str, v: &[f64], len: usize) -> Result<(), SimError> {
    if v.len() != len {
        return Err(SimError::invalid(
            field,
            format!("has {} elements, expected {len}", v.len()),
        ));
    }
    if let Some(i) = v
        .iter()
        .position(|x| !x.is_finite() || x.abs() > MAX_STATE_ABS)
    {
        return Err(SimError::invalid(
            format!("{field}[{i}]"),
            format!(
                "must be a finite number within ±{MAX_STATE_ABS}, got {}",
                v[i]
            ),
        ));
    }
    Ok(())
}
