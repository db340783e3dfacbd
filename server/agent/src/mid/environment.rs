//! The two seams of the mid level: what it steps ([`Environment`]) and what it commands
//! ([`BehaviourPolicies`]).
//!
//! The MPC and the navigation loop are generic over both, so they run on the real MuJoCo Ant
//! ([`hrl_sim::AntEnv`]) and on small test doubles alike, and so the behaviour library (built
//! elsewhere in this crate) only has to implement one method to be driven.

use hrl_sim::{AntEnv, INIT_TORSO_Z, NQ, NV, Observation, StepOutcome};

use crate::error::{AgentError, Result};
use crate::low::library::BehaviourLibrary;
use crate::low::td3::Td3;
use crate::mid::dynamics::MidTrajectory;

/// Something the agent can act in: the split state of [`hrl_sim::Observation`] and one control
/// step at a time.
pub trait Environment {
    /// The current state, split into s^l, s^m and s^h.
    fn observation(&self) -> Observation;

    /// One control step with `action` (for the Ant: 8 motor controls in [-1, 1]).
    fn step(&mut self, action: &[f64]) -> Result<StepOutcome>;

    /// Puts the agent at rest at the arena's start position (free space: the origin), with no
    /// reset noise, and returns the new state. Used by tasks that start every episode from rest.
    fn reset_at_rest(&mut self) -> Result<Observation>;

    /// Sets an agent that its own actions no longer move upright in place, as after a fall,
    /// and counts it as one; `None` where the environment has no such recovery (the default,
    /// for test doubles), else the new state.
    fn stand_up(&mut self) -> Option<Observation> {
        None
    }
}

impl Environment for AntEnv {
    fn observation(&self) -> Observation {
        AntEnv::observation(self)
    }

    fn step(&mut self, action: &[f64]) -> Result<StepOutcome> {
        Ok(AntEnv::step(self, action)?)
    }

    /// The model's initial pose (torso upright at [`INIT_TORSO_Z`], identity orientation, every
    /// joint at 0) placed at the arena start, all velocities zero.
    fn reset_at_rest(&mut self) -> Result<Observation> {
        let start = self.config().arena.start();
        let mut qpos = [0.0; NQ];
        qpos[0] = start[0];
        qpos[1] = start[1];
        qpos[2] = INIT_TORSO_Z;
        qpos[3] = 1.0;
        Ok(self.reset_to(&qpos, &[0.0; NV])?)
    }

    fn stand_up(&mut self) -> Option<Observation> {
        Some(AntEnv::stand_up(self))
    }
}

/// A library of behaviours: policy `i` maps the proprioceptive state s^l to an action.
///
/// The behaviour library implements it; tests implement it with hand-made controllers.
pub trait BehaviourPolicies {
    /// Number of behaviours.
    fn len(&self) -> usize;

    /// `true` when there are no behaviours.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The deterministic action of behaviour `behaviour` in proprioceptive state `low` (s^l).
    fn act(&self, behaviour: usize, low: &[f64]) -> Result<Vec<f64>>;
}

/// A trained library's deterministic policies.
impl BehaviourPolicies for BehaviourLibrary {
    fn len(&self) -> usize {
        BehaviourLibrary::len(self)
    }

    fn act(&self, behaviour: usize, low: &[f64]) -> Result<Vec<f64>> {
        BehaviourLibrary::act(self, behaviour, low)
    }
}

fn td3_act(policies: &[Td3], behaviour: usize, low: &[f64]) -> Result<Vec<f64>> {
    let policy = policies
        .get(behaviour)
        .ok_or_else(|| AgentError::BadInput {
            field: "behaviour",
            expected: format!("an index below {}", policies.len()),
            got: behaviour.to_string(),
        })?;
    let obs: Vec<f32> = low.iter().map(|&v| v as f32).collect();
    Ok(policy.act(&obs)?.into_iter().map(f64::from).collect())
}

/// TD3 learners as behaviours: their deterministic policies, in order.
impl BehaviourPolicies for [Td3] {
    fn len(&self) -> usize {
        <[Td3]>::len(self)
    }

    fn act(&self, behaviour: usize, low: &[f64]) -> Result<Vec<f64>> {
        td3_act(self, behaviour, low)
    }
}

/// TD3 learners as behaviours: their deterministic policies, in order.
impl BehaviourPolicies for Vec<Td3> {
    fn len(&self) -> usize {
        <[Td3]>::len(self)
    }

    fn act(&self, behaviour: usize, low: &[f64]) -> Result<Vec<f64>> {
        td3_act(self, behaviour, low)
    }
}

/// Runs behaviour `behaviour` for `steps` environment steps and records s^m: every
/// `episode_steps` steps (and at the start) the agent is put at rest with
/// [`Environment::reset_at_rest`], which starts a new segment; a fall also starts one (the
/// recovered state is not the behaviour's doing). For dynamics data when no training run left
/// any, and for tests.
pub fn record_behaviour<E, P>(
    env: &mut E,
    policies: &P,
    behaviour: usize,
    steps: usize,
    episode_steps: usize,
) -> Result<MidTrajectory>
where
    E: Environment + ?Sized,
    P: BehaviourPolicies + ?Sized,
{
    if episode_steps == 0 {
        return Err(AgentError::BadInput {
            field: "episode_steps",
            expected: "at least 1".into(),
            got: "0".into(),
        });
    }
    let mut obs = env.reset_at_rest()?;
    let mut traj = MidTrajectory::new(obs.mid.len());
    traj.push(&obs.mid, true)?;
    for t in 0..steps {
        if t > 0 && t % episode_steps == 0 {
            obs = env.reset_at_rest()?;
            traj.push(&obs.mid, true)?;
        }
        let action = policies.act(behaviour, &obs.low)?;
        let out = env.step(&action)?;
        traj.push(&out.observation.mid, out.fell)?;
        obs = out.observation;
    }
    Ok(traj)
}
