//! What the job manager and its workers share: the queued and running operations
//! ([`Job`]), their units of work, and how a unit's progress and end are recorded.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError, RwLock};
use std::time::{Duration, Instant};

use hrl_agent::{LibrarySpec, TrainProgress, TrainedBehaviour, Training};
use tokio::sync::watch;

use crate::error::ServerError;
use crate::operation::{
    BehaviourProgress, BehaviourState, OpState, OperationRecord, Outcome, TrainingProgress, now_ms,
};
use crate::slurm_training::SlurmTraining;
use crate::store::{ArtefactStorage, Store};
use crate::tensorboard::OperationLog;
use crate::workers::WorkQueue;

use super::config::JobsConfig;

/// One behaviour of one operation (all of them for shared-buffer training), waiting for a
/// worker.
pub(super) struct Unit {
    pub(super) job: Arc<Job>,
    pub(super) index: usize,
}

/// A queued or running operation.
pub(super) struct Job {
    pub(super) id: String,
    pub(super) spec: LibrarySpec,
    /// Set by CancelOperation, or by a failing behaviour to stop the others.
    /// Set by a cancel; the trainers stop between two updates when it is.
    pub(super) cancel: Arc<AtomicBool>,
    pub(super) state: Mutex<JobState>,
    pub(super) tx: watch::Sender<OperationRecord>,
}

pub(super) struct JobState {
    pub(super) record: OperationRecord,
    /// Its TensorBoard events, written with every stored record.
    pub(super) log: OperationLog,
    pub(super) trained: Vec<Option<TrainedBehaviour>>,
    /// Units a worker is on now.
    pub(super) running: usize,
    /// No unit may start any more (finishing, or done).
    pub(super) finished: bool,
    /// The first behaviour failure (its gRPC code and message), which ends the operation as
    /// FAILED.
    pub(super) failure: Option<(tonic::Code, String)>,
    pub(super) last_persist: Instant,
    /// When the first unit started in this process, and what was trained here since: the
    /// wall-clock rates and the ETA.
    pub(super) origin: Option<Instant>,
    pub(super) steps_here: u64,
    pub(super) updates_here: u64,
}

/// How a worker left a unit.
pub(super) enum Stop {
    /// Trained: the unit's behaviours by index.
    Done(Vec<(usize, TrainedBehaviour)>),
    Cancelled,
    ShuttingDown,
}

pub(super) struct Shared {
    pub(super) store: Arc<Store>,
    pub(super) storage: Arc<dyn ArtefactStorage>,
    /// With `jobs.backend = "slurm"`: behaviours train as Slurm array tasks.
    pub(super) slurm: Option<SlurmTraining>,
    pub(super) jobs_dir: PathBuf,
    /// The data directory (its `tensorboard/` holds the jobs' events).
    pub(super) data_dir: PathBuf,
    pub(super) cfg: JobsConfig,
    pub(super) queue: WorkQueue<Unit>,
    pub(super) active: RwLock<HashMap<String, Arc<Job>>>,
}

pub(super) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The progress of a spec before any training: every behaviour pending.
pub(super) fn initial_progress(spec: &LibrarySpec) -> TrainingProgress {
    TrainingProgress {
        behaviours: spec
            .behaviours()
            .into_iter()
            .enumerate()
            .map(|(index, b)| BehaviourProgress {
                index,
                name: b.name,
                total_steps: spec.td3.total_steps,
                ..BehaviourProgress::default()
            })
            .collect(),
        ..TrainingProgress::default()
    }
}

impl Shared {
    pub(super) fn checkpoint_dir(&self, op: &str, index: usize) -> PathBuf {
        self.jobs_dir.join(op).join(format!("behaviour-{index}"))
    }

    /// Where a shared-buffer training checkpoints (all behaviours in one directory).
    pub(super) fn shared_checkpoint_dir(&self, op: &str) -> PathBuf {
        self.jobs_dir.join(op).join("shared")
    }

    /// Forgets a finished operation and deletes its checkpoints (unless configured to keep
    /// them). Call with no lock held, after the final record was stored and published.
    pub(super) fn retire(&self, job: &Job) {
        self.active
            .write()
            .unwrap_or_else(PoisonError::into_inner)
            .remove(&job.id);
        if self.cfg.keep_checkpoints {
            return;
        }
        let dir = self.jobs_dir.join(&job.id);
        match std::fs::remove_dir_all(&dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                tracing::warn!(op = %job.id, dir = %dir.display(), error = %e, "cannot delete checkpoints");
            }
        }
    }
}

impl Job {
    /// Whether the behaviours train together from one buffer (one unit for all).
    pub(super) fn is_shared(&self) -> bool {
        matches!(self.spec.training, Training::Shared { .. })
    }

    /// The behaviours unit `index` trains.
    pub(super) fn unit_behaviours(&self, index: usize) -> std::ops::Range<usize> {
        if self.is_shared() {
            0..self.spec.behaviours().len()
        } else {
            index..index + 1
        }
    }

    /// Claims a unit for a worker; `false` when the operation is finishing or cancelled.
    pub(super) fn begin_unit(&self, shared: &Shared, index: usize) -> bool {
        let mut st = lock(&self.state);
        if st.finished || self.cancel.load(Ordering::Acquire) {
            return false;
        }
        st.running += 1;
        st.origin.get_or_insert_with(Instant::now);
        if st.record.state == OpState::Queued {
            st.record.state = OpState::Running;
            tracing::info!(op = %self.id, "training started");
        }
        for i in self.unit_behaviours(index) {
            if let Some(b) = st.record.progress.behaviours.get_mut(i) {
                b.state = BehaviourState::Training;
            }
        }
        st.record.updated_ms = now_ms();
        self.persist_locked(shared, &mut st);
        self.tx.send_replace(st.record.clone());
        true
    }

    /// The trainer is built (fresh or from its checkpoint).
    pub(super) fn started(&self, shared: &Shared, index: usize, p: &TrainProgress, resumed: bool) {
        let mut st = lock(&self.state);
        let restarted = st.record.resume_count > 0;
        let b = &mut st.record.progress.behaviours[index];
        fill(b, p);
        let name = b.name.clone();
        if resumed {
            b.resumed_from_step = Some(p.env_steps);
            b.checkpoint_step = p.env_steps;
            tracing::info!(behaviour = %name, env_steps = p.env_steps, "resumed from its checkpoint");
            st.record.notes.push(format!(
                "behaviour {index} ({name}) resumed from step {} (its last checkpoint)",
                p.env_steps
            ));
        } else if restarted {
            b.checkpoint_step = 0;
            st.record.notes.push(format!(
                "behaviour {index} ({name}) had no checkpoint; started from step 0"
            ));
        }
        st.record.updated_ms = now_ms();
        self.persist_locked(shared, &mut st);
        self.tx.send_replace(st.record.clone());
    }

    /// A chunk is done: publish, and persist when due (always after a checkpoint).
    pub(super) fn update(
        &self,
        shared: &Shared,
        index: usize,
        before: &TrainProgress,
        p: &TrainProgress,
        checkpoint_step: u64,
        persist_now: bool,
    ) {
        crate::metrics::record_training_steps(p.env_steps.saturating_sub(before.env_steps));
        crate::metrics::record_updates(p.updates.saturating_sub(before.updates));
        let mut st = lock(&self.state);
        st.steps_here += p.env_steps.saturating_sub(before.env_steps);
        st.updates_here += p.updates.saturating_sub(before.updates);
        let b = &mut st.record.progress.behaviours[index];
        fill(b, p);
        b.checkpoint_step = checkpoint_step;
        let secs = st.origin.map_or(0.0, |o| o.elapsed().as_secs_f64());
        let (steps_here, updates_here) = (st.steps_here, st.updates_here);
        let progress = &mut st.record.progress;
        if secs > 0.0 {
            progress.env_steps_per_sec = steps_here as f64 / secs;
            progress.updates_per_sec = updates_here as f64 / secs;
        }
        let left = progress.total_steps().saturating_sub(progress.env_steps());
        progress.eta_seconds = (progress.env_steps_per_sec > 0.0 && secs >= 1.0)
            .then(|| left as f64 / progress.env_steps_per_sec);
        st.record.updated_ms = now_ms();
        let due =
            st.last_persist.elapsed() >= Duration::from_secs(shared.cfg.progress_persist_secs);
        if persist_now || due {
            self.persist_locked(shared, &mut st);
        }
        self.tx.send_replace(st.record.clone());
    }

    /// Writes the record; a failing database is logged, not fatal to training (the next write
    /// or the checkpoints carry the state).
    pub(super) fn persist_locked(&self, shared: &Shared, st: &mut JobState) {
        st.last_persist = Instant::now();
        if let Err(e) = shared.store.put_operation(&st.record) {
            tracing::error!(op = %self.id, error = %e, "cannot record progress");
        }
        st.log.write(&st.record);
    }

    /// Marks the operation done (FAILED with the first failure if there was one, else
    /// CANCELLED), stores and publishes it. The caller then retires the job.
    pub(super) fn finish_locked(&self, shared: &Shared, st: &mut JobState) {
        st.finished = true;
        let outcome = match st.failure.take() {
            Some((code, message)) => Outcome::Failed { code, message },
            None => Outcome::Cancelled {
                result: None,
                reason: "cancelled by request".to_owned(),
            },
        };
        st.record.finish(outcome);
        for b in &mut st.record.progress.behaviours {
            if b.state == BehaviourState::Training {
                b.state = BehaviourState::Pending;
            }
        }
        self.persist_locked(shared, st);
        self.tx.send_replace(st.record.clone());
    }

    /// A unit finished training its behaviours. Returns every trained behaviour when it was
    /// the last, with the job marked finishing (no unit starts any more).
    pub(super) fn unit_done(
        &self,
        shared: &Shared,
        trained: Vec<(usize, TrainedBehaviour)>,
    ) -> Option<Vec<TrainedBehaviour>> {
        let mut st = lock(&self.state);
        st.running -= 1;
        for (index, t) in trained {
            st.record.progress.behaviours[index].state = BehaviourState::Done;
            st.trained[index] = Some(t);
        }
        if self.cancel.load(Ordering::Acquire) {
            if st.running == 0 && !st.finished {
                self.finish_locked(shared, &mut st);
                drop(st);
                shared.retire(self);
            }
            return None;
        }
        st.record.updated_ms = now_ms();
        self.persist_locked(shared, &mut st);
        self.tx.send_replace(st.record.clone());
        if st.finished || st.trained.iter().any(Option::is_none) {
            return None;
        }
        st.finished = true;
        Some(st.trained.iter_mut().filter_map(Option::take).collect())
    }

    /// A worker left a behaviour because of a cancel (`error` None) or an error.
    pub(super) fn unit_left(&self, shared: &Shared, index: usize, error: Option<ServerError>) {
        let mut st = lock(&self.state);
        st.running -= 1;
        if let Some(e) = error {
            let what = if self.is_shared() {
                "shared-buffer training".to_owned()
            } else {
                let name = &st.record.progress.behaviours[index].name;
                format!("behaviour {index} ({name})")
            };
            tracing::error!(error = %e, "{what} failed");
            if st.failure.is_none() {
                st.failure = Some((e.code(), format!("{what}: {e}")));
            }
            // Stop the other behaviours: the library cannot be completed.
            self.cancel.store(true, Ordering::Release);
        }
        if st.running == 0 && !st.finished {
            self.finish_locked(shared, &mut st);
            drop(st);
            shared.retire(self);
        }
    }

    /// A worker stopped for shutdown after checkpointing; the record stays unfinished.
    pub(super) fn unit_paused(&self, shared: &Shared, index: usize) {
        let mut st = lock(&self.state);
        st.running -= 1;
        for i in self.unit_behaviours(index) {
            st.record.progress.behaviours[i].state = BehaviourState::Pending;
        }
        st.record.updated_ms = now_ms();
        self.persist_locked(shared, &mut st);
        self.tx.send_replace(st.record.clone());
    }
}

pub(super) fn fill(b: &mut BehaviourProgress, p: &TrainProgress) {
    b.env_steps = p.env_steps;
    b.total_steps = p.total_steps;
    b.episodes = p.episodes;
    b.falls = p.falls;
    b.last_episode_return = p.last_episode_return;
    b.mean_return_10 = p.mean_return_10;
    b.critic_loss = p.critic_loss;
    b.actor_loss = p.actor_loss;
    b.updates = p.updates;
    b.updates_per_sec = p.updates_per_sec;
    b.env_steps_per_sec = p.env_steps_per_sec;
}
