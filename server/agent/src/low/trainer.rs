//! The TD3 loop of one behaviour (paper §2.2): [`BehaviourTrainer`], rewarded for changing the
//! external state s^m by its v per environment step ([`crate::RewardKind`]), resumable
//! bit-exactly from [`BehaviourTrainer::checkpoint`], ending in a
//! [`TrainedBehaviour`]: its actor, learning curve and the s^m samples for the dynamics models.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use hrl_sim::{ACTION_DIM, AntEnv, NQ, NV};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::low::evaluate::{BehaviourEvaluation, evaluate_policy, meets_bar};
use crate::low::library::actor_tensors;
use crate::low::records::{
    ActorTensor, DynamicsRing, DynamicsSamples, EpisodeRecord, EvaluationRecord, LearningCurve,
    LossRecord, TrainProgress, TrainedBehaviour,
};
use crate::low::replay::{Batch, ReplayBuffer};
use crate::low::reward::mid_change;
use crate::low::shared_replay::Collected;
use crate::low::shared_replay::SharedReplay;
use crate::low::spec::{BehaviourSpec, LibrarySpec};
use crate::low::td3::Td3;
use crate::seeds::derive_seed;

impl EvaluationRecord {
    /// The record of evaluation `e`, run at `env_step` of this behaviour.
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
/// Observations are s^l in f32; the reward is [`crate::behaviour_reward`] on s^m. Owns its [`AntEnv`]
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
    fn derived_seeds_differ_per_index_and_tag() {
        let a = Seeds::new(0, 0);
        let b = Seeds::new(0, 1);
        assert_ne!(a.behaviour, b.behaviour);
        assert_ne!(a.td3, a.replay);
        assert_ne!(a.episode(0), a.episode(1));
        assert_eq!(Seeds::new(0, 0), a);
    }
}
