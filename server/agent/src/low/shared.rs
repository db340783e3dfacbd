//! Shared-buffer training of a whole library ([`Training::Shared`]): one replay buffer fed by
//! every behaviour's rollouts, each minibatch relabelled for the behaviour it updates.
//!
//! A round: every behaviour collects `td3.update_every` steps of its own episode (in parallel,
//! each with its own environment), the steps go into the buffer in behaviour order, then every
//! behaviour runs `update_every × updates_per_step` TD3 updates (in parallel, each drawing from
//! the read-only buffer with its own RNG). Nothing depends on the thread count or timing, so a
//! library trains bit-identically on any number of threads, and resumes bit-identically from
//! [`SharedTrainer::checkpoint`].
//!
//! The buffer keeps, beside each transition, the change of s^m over the step: that, the action
//! and a behaviour's v are all [`RewardKind::reward_of_change`](crate::RewardKind) needs.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use hrl_sim::ACTION_DIM;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::low::behaviour::{
    BehaviourTrainer, Collected, EvaluationRecord, LibrarySpec, MID_DIM, TrainProgress,
    TrainedBehaviour, Training,
};
use crate::low::evaluate::BehaviourEvaluation;
use crate::low::fpu::enable_flush_denormals;
use crate::low::replay::{Batch, ReplayBuffer};
use crate::persist::{Data, Staging, TensorFile, read_json, settle, write_json, write_tensors};

/// Format tag of a shared-training checkpoint's `shared.json`.
pub const SHARED_CHECKPOINT_FORMAT: &str = "hrl-agent/shared-checkpoint-v1";
const MANIFEST: &str = "shared.json";
const REPLAY_FILE: &str = "replay.safetensors";
const CHANGES_FILE: &str = "changes.safetensors";

/// The shared replay buffer: the transitions, and the change of s^m of each, slot for slot.
#[derive(Debug, Clone)]
pub(crate) struct SharedReplay {
    buffer: ReplayBuffer,
    /// `len * MID_DIM` values, row `i` belonging to the buffer's slot `i`.
    changes: Vec<f32>,
}

impl SharedReplay {
    fn new(obs_dim: usize, capacity: usize, seed: u64) -> Result<Self> {
        Ok(Self {
            buffer: ReplayBuffer::new(obs_dim, ACTION_DIM, capacity, seed)?,
            changes: Vec::new(),
        })
    }

    fn push(&mut self, c: &Collected) -> Result<()> {
        let slot = self.buffer.next_slot();
        // The stored reward is the collector's; every draw recomputes it.
        self.buffer
            .push(&c.obs, &c.act, c.reward, &c.next_obs, c.terminated)?;
        if slot * MID_DIM == self.changes.len() {
            self.changes.extend_from_slice(&c.change);
        } else {
            self.changes[slot * MID_DIM..(slot + 1) * MID_DIM].copy_from_slice(&c.change);
        }
        Ok(())
    }

    /// Transitions stored.
    pub(crate) fn len(&self) -> usize {
        self.buffer.len()
    }

    /// A minibatch drawn with `rng`, its rewards those of behaviour `v` under `spec`'s reward.
    pub(crate) fn sample_relabelled(
        &self,
        rng: &mut ChaCha8Rng,
        batch_size: usize,
        batch: &mut Batch,
        slots: &mut Vec<usize>,
        spec: &LibrarySpec,
        v: &[f64],
    ) -> Result<()> {
        self.buffer
            .sample_with(rng, batch_size, batch, Some(&mut *slots))?;
        for (k, &i) in slots.iter().enumerate() {
            let mut change = [0.0; MID_DIM];
            for (d, &s) in change
                .iter_mut()
                .zip(&self.changes[i * MID_DIM..(i + 1) * MID_DIM])
            {
                *d = f64::from(s);
            }
            let act = &batch.act[k * ACTION_DIM..(k + 1) * ACTION_DIM];
            let fell = batch.done[k] > 0.5;
            batch.rew[k] = spec
                .reward
                .reward_of_change(&change, v, &spec.reward_weights, act, fell)
                as f32;
        }
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        self.buffer.save(dir.join(REPLAY_FILE))?;
        let n = self.len();
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), SHARED_CHECKPOINT_FORMAT.to_string());
        write_tensors(
            &dir.join(CHANGES_FILE),
            &[("changes".into(), vec![n, MID_DIM], Data::F32(&self.changes))],
            meta,
        )
    }

    fn load(dir: &Path) -> Result<Self> {
        let buffer = ReplayBuffer::load(dir.join(REPLAY_FILE))?;
        let tf = TensorFile::read(&dir.join(CHANGES_FILE))?;
        tf.expect_format(SHARED_CHECKPOINT_FORMAT)?;
        let changes = tf.f32_data("changes", Some(&[buffer.len(), MID_DIM]))?;
        Ok(Self { buffer, changes })
    }
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SharedManifest {
    format: String,
    spec: LibrarySpec,
    /// Environment steps collected by all behaviours together.
    collected: u64,
    /// Seconds spent training before this checkpoint, over all sessions (informational).
    train_secs: f64,
}

/// Trains every behaviour of a [`Training::Shared`] library from one relabelled buffer.
pub struct SharedTrainer {
    spec: LibrarySpec,
    learners: Vec<BehaviourTrainer>,
    replay: SharedReplay,
    collected: u64,
    threads: usize,
    /// Training seconds of earlier sessions (from the checkpoint) plus this one's so far.
    train_secs: f64,
}

impl std::fmt::Debug for SharedTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SharedTrainer")
            .field("library", &self.spec.name)
            .field("behaviours", &self.learners.len())
            .field("collected", &self.collected)
            .finish_non_exhaustive()
    }
}

fn updates_per_step(spec: &LibrarySpec) -> Result<u64> {
    match spec.training {
        Training::Shared { updates_per_step } => Ok(u64::from(updates_per_step)),
        Training::Independent => Err(AgentError::InvalidConfig {
            field: "training",
            reason: "shared-buffer training needs `training.kind = \"shared\"`; an independent \
                     library trains one BehaviourTrainer per behaviour"
                .into(),
        }),
    }
}

/// Runs `f(index, learner)` for every learner on `threads` threads, results in learner order.
/// Every thread flushes denormals (MXCSR is per thread), so the arithmetic is the same whatever
/// the thread count.
fn each_learner<R: Send>(
    learners: &mut [BehaviourTrainer],
    threads: usize,
    f: impl Fn(usize, &mut BehaviourTrainer) -> Result<R> + Sync,
) -> Result<Vec<R>> {
    let n = learners.len();
    let per_thread = n.div_ceil(threads.max(1));
    let f = &f;
    std::thread::scope(|scope| {
        let handles: Vec<_> = learners
            .chunks_mut(per_thread)
            .enumerate()
            .map(|(c, chunk)| {
                scope.spawn(move || {
                    enable_flush_denormals();
                    chunk
                        .iter_mut()
                        .enumerate()
                        .map(|(k, t)| f(c * per_thread + k, t))
                        .collect::<Result<Vec<R>>>()
                })
            })
            .collect();
        let mut out = Vec::with_capacity(n);
        for h in handles {
            // A panic in a learner is a bug: let it reach the caller as one.
            out.extend(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p))?);
        }
        Ok(out)
    })
}

impl SharedTrainer {
    /// [`BehaviourTrainer::interrupt_when`] for every behaviour's learner.
    pub fn interrupt_when(&mut self, flag: &Arc<AtomicBool>) {
        for learner in &mut self.learners {
            learner.interrupt_when(Arc::clone(flag));
        }
    }

    /// A fresh trainer for every behaviour of `spec` (errors: invalid spec, or not
    /// [`Training::Shared`]). Runs its rounds on one thread until [`SharedTrainer::set_threads`].
    pub fn new(spec: &LibrarySpec) -> Result<Self> {
        spec.validate()?;
        updates_per_step(spec)?;
        let learners = (0..spec.behaviours().len())
            .map(|i| BehaviourTrainer::with_replay_capacity(spec, i, 1))
            .collect::<Result<Vec<_>>>()?;
        let obs_dim = learners[0].td3().obs_dim();
        // The buffer's own sampling stream is never drawn from: each learner draws with its own.
        let replay = SharedReplay::new(obs_dim, spec.td3.replay_size, spec.seed)?;
        Ok(Self {
            spec: spec.clone(),
            learners,
            replay,
            collected: 0,
            threads: 1,
            train_secs: 0.0,
        })
    }

    /// Threads for the rounds' collection and updates (at most one per behaviour). Results do
    /// not depend on it.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.clamp(1, self.learners.len());
    }

    /// Environment steps collected by all behaviours together.
    pub fn env_steps(&self) -> u64 {
        self.collected
    }

    /// Environment steps to collect in all: `td3.total_steps` per behaviour.
    pub fn total_steps(&self) -> u64 {
        self.spec.td3.total_steps * self.learners.len() as u64
    }

    /// Seconds spent in [`SharedTrainer::train_steps`], over every session since the start.
    pub fn train_secs(&self) -> f64 {
        self.train_secs
    }

    /// Transitions in the shared buffer.
    pub fn replay_len(&self) -> usize {
        self.replay.len()
    }

    /// Whether every behaviour has collected its `td3.total_steps`.
    pub fn is_done(&self) -> bool {
        self.learners.iter().all(BehaviourTrainer::is_done)
    }

    /// Each behaviour's progress (its own environment steps and episodes, its updates).
    pub fn progress(&self) -> Vec<TrainProgress> {
        self.learners
            .iter()
            .map(BehaviourTrainer::progress)
            .collect()
    }

    /// The behaviours' trainers (read-only: weights, curves).
    pub fn learners(&self) -> &[BehaviourTrainer] {
        &self.learners
    }

    /// Evaluates behaviour `index`'s current deterministic policy as [`crate::evaluate`] does.
    pub fn evaluate(
        &self,
        index: usize,
        rollouts: usize,
        steps: usize,
        seed: u64,
    ) -> Result<BehaviourEvaluation> {
        let t = self
            .learners
            .get(index)
            .ok_or_else(|| AgentError::BadInput {
                field: "index",
                expected: format!("a behaviour index below {}", self.learners.len()),
                got: index.to_string(),
            })?;
        t.evaluate(rollouts, steps, seed)
    }

    /// Evaluates every behaviour's current policy (in parallel) and adds the results to their
    /// learning curves.
    pub fn record_evaluations(
        &mut self,
        rollouts: usize,
        steps: usize,
        seed: u64,
    ) -> Result<Vec<EvaluationRecord>> {
        let (collected, secs) = (self.collected, self.train_secs);
        each_learner(&mut self.learners, self.threads, |_, t| {
            t.record_evaluation(rollouts, steps, seed, collected, secs)
        })
    }

    /// Runs whole rounds until at least `n` more environment steps (all behaviours together)
    /// are collected, or the library is done; returns each behaviour's progress.
    pub fn train_steps(&mut self, n: u64) -> Result<Vec<TrainProgress>> {
        let started = Instant::now();
        let target = self.collected.saturating_add(n);
        let mut update_secs = vec![0.0; self.learners.len()];
        let (steps0, updates0): (Vec<u64>, Vec<u64>) = self
            .learners
            .iter()
            .map(|t| (t.progress().env_steps, t.td3().updates()))
            .unzip();
        while self.collected < target && !self.is_done() {
            for (s, r) in update_secs.iter_mut().zip(self.round()?) {
                *s += r;
            }
        }
        let secs = started.elapsed().as_secs_f64();
        self.train_secs += secs;
        for (i, t) in self.learners.iter_mut().enumerate() {
            let p = t.progress();
            if p.env_steps > steps0[i] && secs > 0.0 {
                t.timing.env_steps_per_sec = (p.env_steps - steps0[i]) as f64 / secs;
            }
            if p.updates > updates0[i] && update_secs[i] > 0.0 {
                t.timing.updates_per_sec = (p.updates - updates0[i]) as f64 / update_secs[i];
            }
        }
        Ok(self.progress())
    }

    /// One round: collection by every behaviour, then every behaviour's updates; returns each
    /// behaviour's seconds of updating.
    fn round(&mut self) -> Result<Vec<f64>> {
        let cfg = &self.spec.td3;
        let per = cfg
            .update_every
            .min(cfg.total_steps - self.learners[0].progress().env_steps);
        let (start_steps, base) = (cfg.start_steps, self.collected);
        let collected = each_learner(&mut self.learners, self.threads, |i, t| {
            let first = base + i as u64 * per;
            (0..per)
                .map(|j| t.collect(first + j < start_steps))
                .collect::<Result<Vec<_>>>()
        })?;
        for c in collected.iter().flatten() {
            self.replay.push(c)?;
        }
        let before = self.collected;
        self.collected += per * self.learners.len() as u64;
        let cfg = &self.spec.td3;
        let updates = if self.collected >= cfg.update_after {
            per * updates_per_step(&self.spec)?
        } else {
            0
        };
        let curve_every = self.spec.curve_every;
        let replay = &self.replay;
        let own_before = before / self.learners.len() as u64;
        each_learner(&mut self.learners, self.threads, |_, t| {
            let secs = if updates > 0 {
                t.update_round(updates, Some(replay))?
            } else {
                0.0
            };
            let own = t.progress().env_steps;
            if own / curve_every > own_before / curve_every {
                t.flush_losses();
            }
            Ok(secs)
        })
    }

    /// The trained behaviours, in library order (allowed before the end: a cancelled training
    /// keeps what it has).
    pub fn finish(self) -> Result<Vec<TrainedBehaviour>> {
        self.learners
            .into_iter()
            .map(BehaviourTrainer::finish)
            .collect()
    }

    /// Writes everything needed to continue bit-identically into `dir`, replaced as a whole
    /// and atomically: `shared.json`, the buffer, and one `behaviour-<i>/` per learner.
    pub fn checkpoint(&self, dir: &Path) -> Result<()> {
        let staging = Staging::new(dir)?;
        let p = staging.path();
        self.replay.save(p)?;
        for (i, t) in self.learners.iter().enumerate() {
            t.checkpoint(&p.join(format!("behaviour-{i}")))?;
        }
        write_json(
            &p.join(MANIFEST),
            &SharedManifest {
                format: SHARED_CHECKPOINT_FORMAT.into(),
                spec: self.spec.clone(),
                collected: self.collected,
                train_secs: self.train_secs,
            },
        )?;
        staging.commit()?;
        tracing::debug!(library = %self.spec.name, collected = self.collected, dir = %dir.display(), "shared checkpoint written");
        Ok(())
    }

    /// Whether `dir` holds a shared-training checkpoint (after repairing an interrupted
    /// replace).
    pub fn checkpoint_exists(dir: &Path) -> bool {
        let _ = settle(dir);
        dir.join(MANIFEST).is_file()
    }

    /// Continues exactly where [`SharedTrainer::checkpoint`] stopped. `spec` must match the one
    /// trained with except `td3.total_steps` (may grow), `checkpoint_every` and `name`.
    pub fn resume(spec: &LibrarySpec, dir: &Path) -> Result<Self> {
        settle(dir)?;
        let man: SharedManifest = read_json(&dir.join(MANIFEST))?;
        if man.format != SHARED_CHECKPOINT_FORMAT {
            return Err(AgentError::Checkpoint {
                path: dir.join(MANIFEST),
                reason: format!(
                    "format {:?}, expected {SHARED_CHECKPOINT_FORMAT:?}",
                    man.format
                ),
            });
        }
        spec.validate()?;
        updates_per_step(spec)?;
        let n = spec.behaviours().len();
        if man.spec.behaviours().len() != n {
            return Err(AgentError::InvalidConfig {
                field: "behaviours",
                reason: format!(
                    "the checkpoint trains {} behaviours, the spec {n}; resume with the spec the \
                     checkpoint was trained with",
                    man.spec.behaviours().len()
                ),
            });
        }
        let learners = (0..n)
            .map(|i| BehaviourTrainer::resume(spec, i, &dir.join(format!("behaviour-{i}"))))
            .collect::<Result<Vec<_>>>()?;
        let replay = SharedReplay::load(dir)?;
        let own: u64 = learners.iter().map(|t| t.progress().env_steps).sum();
        if own != man.collected
            || replay.len() as u64 != man.collected.min(replay.buffer.capacity() as u64)
        {
            return Err(AgentError::Checkpoint {
                path: dir.join(MANIFEST),
                reason: format!(
                    "{} steps collected, but the behaviours hold {own} and the buffer {}",
                    man.collected,
                    replay.len()
                ),
            });
        }
        Ok(Self {
            spec: spec.clone(),
            learners,
            replay,
            collected: man.collected,
            threads: 1,
            train_secs: man.train_secs,
        })
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;
    use crate::low::behaviour::RewardKind;

    fn collected(i: usize) -> Collected {
        let x = i as f32;
        Collected {
            obs: vec![x, -x],
            act: vec![0.05 * x; ACTION_DIM],
            reward: -99.0,
            next_obs: vec![x + 1.0, -x - 1.0],
            terminated: i.is_multiple_of(3),
            change: [0.01 * x, -0.02 * x, 0.001, 0.0, 0.0, 0.0, 0.003 * x],
        }
    }

    #[test]
    fn draws_are_relabelled_for_the_behaviour_being_updated_falls_included() {
        let spec = LibrarySpec {
            reward: RewardKind::Progress {
                healthy: 1.0,
                forward_weight: 4.0,
                max_speed: Some(2.0),
                lateral_weight: 2.0,
                ctrl_cost_weight: 0.5,
                fall_penalty: 10.0,
            },
            ..LibrarySpec::default()
        };
        // A ring of 10 slots after 25 pushes: the changes must follow their transitions.
        let mut replay = SharedReplay::new(2, 10, 0).expect("new");
        for i in 0..25 {
            replay.push(&collected(i)).expect("push");
        }
        assert_eq!(replay.len(), 10);
        let behaviours = spec.behaviours();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut batch, mut slots) = (Batch::default(), Vec::new());
        let mut rewards = Vec::new();
        for b in &behaviours {
            replay
                .sample_relabelled(&mut rng, 64, &mut batch, &mut slots, &spec, &b.v)
                .expect("sample");
            for (k, &slot) in slots.iter().enumerate() {
                let i = batch.obs[2 * k] as usize;
                assert!((15..25).contains(&i), "row {i} was overwritten");
                let c = collected(i);
                let change = c.change.map(f64::from);
                let fall = if c.terminated { 10.0 } else { 0.0 };
                let expect = (spec.reward.reward_of_change(
                    &change,
                    &b.v,
                    &spec.reward_weights,
                    &c.act,
                    false,
                ) - fall) as f32;
                assert_eq!(batch.rew[k], expect, "behaviour {}, row {i}", b.name);
                assert_eq!(
                    &replay.changes[slot * MID_DIM..(slot + 1) * MID_DIM],
                    &c.change
                );
            }
            rewards.push(batch.rew[0]);
        }
        // The same transition pays differently for +x and -x.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        replay
            .sample_relabelled(&mut rng, 1, &mut batch, &mut slots, &spec, &behaviours[0].v)
            .expect("sample");
        let plus = batch.rew[0];
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        replay
            .sample_relabelled(&mut rng, 1, &mut batch, &mut slots, &spec, &behaviours[1].v)
            .expect("sample");
        assert!(plus > batch.rew[0], "+x {plus} vs -x {}", batch.rew[0]);
        assert!(rewards.iter().all(|&r| r != -99.0));
    }

    #[test]
    fn an_independent_spec_is_refused() {
        let err = SharedTrainer::new(&LibrarySpec::default()).expect_err("independent");
        assert!(err.to_string().contains("training"), "{err}");
    }
}
