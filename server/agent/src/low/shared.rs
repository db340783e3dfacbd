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

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::low::evaluate::BehaviourEvaluation;
use crate::low::fpu::enable_flush_denormals;
use crate::low::records::{EvaluationRecord, TrainProgress, TrainedBehaviour};
use crate::low::shared_replay::{SHARED_CHECKPOINT_FORMAT, SharedReplay};
use crate::low::spec::{LibrarySpec, Training};
use crate::low::trainer::BehaviourTrainer;
use crate::persist::{Staging, read_json, settle, write_json};

const MANIFEST: &str = "shared.json";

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
            || replay.len() as u64 != man.collected.min(replay.capacity() as u64)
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
    use super::*;

    #[test]
    fn an_independent_spec_is_refused() {
        let err = SharedTrainer::new(&LibrarySpec::default()).expect_err("independent");
        assert!(err.to_string().contains("training"), "{err}");
    }
}
