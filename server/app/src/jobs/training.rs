//! A worker on one unit: training a behaviour (or a shared-buffer library) in slices,
//! checkpointing, waiting out a full disk, on Slurm when `jobs.backend` says so, and building
//! the library when the last unit is done.

use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use hrl_agent::{
    AgentError, BehaviourLibrary, BehaviourTrainer, SharedTrainer, TrainProgress, TrainedBehaviour,
};

use crate::error::ServerError;
use crate::operation::{Outcome, library_id_for, now_ms};
use crate::slurm_training::{SlurmTraining, Waited, finished_trainer};
use crate::store::{ArtefactKind, ArtefactRecord, ArtefactState, LibraryMeta, library_key};

use super::state::{Job, JobState, Shared, Stop, lock};

/// Environment steps a training worker takes between two looks at the cancel and stop flags
/// (at the paper's sizes a step with its share of updates takes about 1 ms).
pub(super) const SLICE_STEPS: u64 = 10;

/// Waits out a full disk before `what` is tried again: from 2 s doubling to 60 s, noted in
/// the operation. False when the server stops or the operation is cancelled meanwhile.
pub(super) fn wait_for_space(
    shared: &Shared,
    job: &Job,
    what: &str,
    e: &ServerError,
    wait: &mut Duration,
) -> bool {
    let prefix = format!("{what} failed, the disk is full");
    let note = format!(
        "{prefix} ({e}); trying again in {} s, from the last checkpoint",
        wait.as_secs()
    );
    tracing::error!(op = %job.id, "{note}");
    {
        let mut st = lock(&job.state);
        // One note per thing that waits, brought up to date at each retry (the notes used to
        // grow by one per behaviour per retry).
        let notes = &mut st.record.notes;
        match notes.iter_mut().find(|n| n.starts_with(&prefix)) {
            Some(old) => {
                let retries = old
                    .rsplit_once(" (retry ")
                    .and_then(|(_, n)| n.trim_end_matches(')').parse::<u32>().ok())
                    .unwrap_or(0);
                *old = format!("{note} (retry {})", retries + 1);
            }
            None => notes.push(note),
        }
        st.record.updated_ms = now_ms();
        job.persist_locked(shared, &mut st);
        job.tx.send_replace(st.record.clone());
    }
    let deadline = Instant::now() + *wait;
    *wait = (*wait * 2).min(Duration::from_secs(60));
    while Instant::now() < deadline {
        if shared.queue.is_stopping() || job.cancel.load(Ordering::Acquire) {
            return false;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    true
}

pub(super) fn run_unit(shared: &Shared, job: &Arc<Job>, index: usize) {
    if !job.begin_unit(shared, index) {
        return;
    }
    let span = tracing::info_span!("train", op = %job.id, behaviour = index);
    let _entered = span.enter();
    let mut wait = Duration::from_secs(2);
    let outcome = loop {
        let outcome =
            std::panic::catch_unwind(AssertUnwindSafe(|| train_behaviour(shared, job, index)))
                .unwrap_or_else(|panic| {
                    Err(ServerError::panicked("training", "the trainer", &*panic))
                });
        // A checkpoint that found the disk full left the previous one in place: train on
        // from it once there is room, instead of failing (and deleting) the job.
        match outcome {
            Err(e) if e.is_disk_full() => {
                if !wait_for_space(
                    shared,
                    job,
                    &format!("training behaviour {index}"),
                    &e,
                    &mut wait,
                ) {
                    break if job.cancel.load(Ordering::Acquire) {
                        Ok(Stop::Cancelled)
                    } else {
                        Ok(Stop::ShuttingDown)
                    };
                }
            }
            other => break other,
        }
    };
    match outcome {
        Ok(Stop::Done(trained)) => {
            if let Some(trained) = job.unit_done(shared, trained) {
                let mut wait = Duration::from_secs(2);
                let result = loop {
                    match finalize(shared, job, trained.clone()) {
                        Err(e)
                            if e.is_disk_full()
                                && wait_for_space(
                                    shared,
                                    job,
                                    "saving the library",
                                    &e,
                                    &mut wait,
                                ) => {}
                        other => break other,
                    }
                };
                let mut st = lock(&job.state);
                match result {
                    Ok(()) => {}
                    Err(e) if e.is_disk_full() && shared.queue.is_stopping() => {
                        // Still RUNNING in the store with every final checkpoint kept: the
                        // next start saves the library from them.
                        tracing::warn!("the library was not saved before the stop (disk full)");
                        return;
                    }
                    Err(e) if e.is_disk_full() && job.cancel.load(Ordering::Acquire) => {
                        job.finish_locked(shared, &mut st);
                    }
                    Err(e) => {
                        let msg = format!("saving the library failed: {e}");
                        tracing::error!("{msg}");
                        st.failure = Some((e.code(), msg));
                        job.finish_locked(shared, &mut st);
                    }
                }
                drop(st);
                shared.retire(job);
            }
        }
        Ok(Stop::Cancelled) => job.unit_left(shared, index, None),
        Ok(Stop::ShuttingDown) => job.unit_paused(shared, index),
        Err(e) => job.unit_left(shared, index, Some(e)),
    }
}

/// Trains behaviour `index` of `job` to its end, or until cancel or shutdown.
pub(super) fn train_behaviour(
    shared: &Shared,
    job: &Job,
    index: usize,
) -> Result<Stop, ServerError> {
    if job.is_shared() {
        return train_shared_library(shared, job);
    }
    if let Some(slurm) = &shared.slurm {
        return train_behaviour_on_slurm(shared, slurm, job, index);
    }
    let dir = shared.checkpoint_dir(&job.id, index);
    let resumed = BehaviourTrainer::checkpoint_exists(&dir);
    let mut t = if resumed {
        BehaviourTrainer::resume(&job.spec, index, &dir)?
    } else {
        BehaviourTrainer::new(&job.spec, index)?
    };
    t.interrupt_when(Arc::clone(&job.cancel));
    let every = job.spec.checkpoint_every;
    let mut progress = t.progress();
    let mut checkpoint_step = if resumed { progress.env_steps } else { 0 };
    job.started(shared, index, &progress, resumed);
    while !t.is_done() {
        if job.cancel.load(Ordering::Acquire) {
            return Ok(Stop::Cancelled);
        }
        if shared.queue.is_stopping() {
            if progress.env_steps > checkpoint_step {
                t.checkpoint(&dir)?;
                checkpoint_step = progress.env_steps;
            }
            job.update(shared, index, &progress, &progress, checkpoint_step, true);
            tracing::info!(env_steps = progress.env_steps, "paused for shutdown");
            return Ok(Stop::ShuttingDown);
        }
        let done = progress.env_steps;
        let n = shared.cfg.chunk_steps.min(every - done % every);
        let before = progress.clone();
        // The chunk in slices of a few steps, so that a cancel or a stop is seen within
        // milliseconds rather than at the chunk's end (the same steps, so bit-identical).
        let end = done + n;
        while progress.env_steps < end && !t.is_done() {
            if job.cancel.load(Ordering::Acquire) || shared.queue.is_stopping() {
                break;
            }
            progress = match t.train_steps(SLICE_STEPS.min(end - progress.env_steps)) {
                Ok(p) => p,
                // Stopped between two updates: mid-round, so never checkpointed.
                Err(AgentError::Cancelled) => return Ok(Stop::Cancelled),
                Err(e) => return Err(e.into()),
            };
        }
        let checkpointed = progress.env_steps.is_multiple_of(every) || t.is_done();
        if checkpointed {
            t.checkpoint(&dir)?;
            checkpoint_step = progress.env_steps;
        }
        job.update(
            shared,
            index,
            &before,
            &progress,
            checkpoint_step,
            checkpointed,
        );
    }
    Ok(Stop::Done(vec![(index, t.finish()?)]))
}

/// Trains every behaviour of a shared-buffer job to the end, or until cancel or shutdown: the
/// loop of [`train_behaviour`] over one [`SharedTrainer`], whose steps count all behaviours.
pub(super) fn train_shared_library(shared: &Shared, job: &Job) -> Result<Stop, ServerError> {
    let dir = shared.shared_checkpoint_dir(&job.id);
    let resumed = SharedTrainer::checkpoint_exists(&dir);
    let mut t = if resumed {
        SharedTrainer::resume(&job.spec, &dir)?
    } else {
        SharedTrainer::new(&job.spec)?
    };
    t.interrupt_when(&job.cancel);
    let every = job.spec.checkpoint_every;
    let mut progress = t.progress();
    let mut checkpoint_step = if resumed { t.env_steps() } else { 0 };
    for (i, p) in progress.iter().enumerate() {
        job.started(shared, i, p, resumed);
    }
    let publish = |before: &[TrainProgress], now: &[TrainProgress], ck: u64, persist: bool| {
        let own_ck = ck / now.len().max(1) as u64;
        for (i, (b, p)) in before.iter().zip(now).enumerate() {
            job.update(shared, i, b, p, own_ck, persist);
        }
    };
    while !t.is_done() {
        if job.cancel.load(Ordering::Acquire) {
            return Ok(Stop::Cancelled);
        }
        if shared.queue.is_stopping() {
            if t.env_steps() > checkpoint_step {
                t.checkpoint(&dir)?;
                checkpoint_step = t.env_steps();
            }
            publish(&progress, &progress, checkpoint_step, true);
            tracing::info!(env_steps = t.env_steps(), "paused for shutdown");
            return Ok(Stop::ShuttingDown);
        }
        let done = t.env_steps();
        let end = done + shared.cfg.chunk_steps.min(every - done % every);
        let before = progress.clone();
        // One round at a time (each behaviour's `update_every` steps and updates), so that a
        // cancel or a stop is seen between rounds.
        while t.env_steps() < end && !t.is_done() {
            if job.cancel.load(Ordering::Acquire) || shared.queue.is_stopping() {
                break;
            }
            progress = match t.train_steps(1) {
                Ok(p) => p,
                Err(AgentError::Cancelled) => return Ok(Stop::Cancelled),
                Err(e) => return Err(e.into()),
            };
        }
        let checkpointed = t.env_steps() / every > done / every || t.is_done();
        if checkpointed {
            t.checkpoint(&dir)?;
            checkpoint_step = t.env_steps();
        }
        publish(&before, &progress, checkpoint_step, checkpointed);
    }
    Ok(Stop::Done(t.finish()?.into_iter().enumerate().collect()))
}

/// Follows behaviour `index`'s Slurm array task (submitting the operation's array first if
/// nobody has), mirrors its progress, and hands on the finished behaviour from its final
/// checkpoint.
pub(super) fn train_behaviour_on_slurm(
    shared: &Shared,
    slurm: &SlurmTraining,
    job: &Job,
    index: usize,
) -> Result<Stop, ServerError> {
    let array = slurm.ensure_submitted(&job.id, &job.spec)?;
    let every = job.spec.checkpoint_every.max(1);
    let mut last: Option<TrainProgress> = None;
    let dir = shared.checkpoint_dir(&job.id, index);
    let waited = slurm.wait(
        &job.id,
        &array,
        index,
        |p| {
            match &last {
                None => job.started(shared, index, p, p.env_steps > 0),
                Some(before) => {
                    job.update(
                        shared,
                        index,
                        before,
                        p,
                        p.env_steps - p.env_steps % every,
                        false,
                    );
                }
            }
            last = Some(p.clone());
        },
        || {
            if job.cancel.load(Ordering::Acquire) {
                Some(Waited::Cancelled)
            } else if shared.queue.is_stopping() {
                Some(Waited::ShuttingDown)
            } else {
                None
            }
        },
    );
    // A task Slurm has forgotten (a server down longer than MinJobAge) or that failed after its
    // final checkpoint has still done its work.
    let waited = match waited {
        Err(e) if finished_trainer(&job.spec, index, &dir).is_ok() => {
            tracing::info!(error = %e, "the behaviour's final checkpoint is complete; using it");
            Waited::Done
        }
        other => other?,
    };
    match waited {
        Waited::Cancelled => Ok(Stop::Cancelled),
        Waited::ShuttingDown => Ok(Stop::ShuttingDown),
        Waited::Done => {
            let t = finished_trainer(&job.spec, index, &dir)?;
            let p = t.progress();
            match &last {
                Some(before) => job.update(shared, index, before, &p, p.env_steps, true),
                None => job.started(shared, index, &p, true),
            }
            Ok(Stop::Done(vec![(index, t.finish()?)]))
        }
    }
}

/// Saves the library of a fully trained job and records it with the SUCCEEDED operation.
pub(super) fn finalize(
    shared: &Shared,
    job: &Job,
    trained: Vec<TrainedBehaviour>,
) -> Result<(), ServerError> {
    let library = BehaviourLibrary::from_trained(&job.spec, trained)?;
    let id = library_id_for(&job.id);
    let key = library_key(&id);
    let staged = shared.storage.staging_dir(&key)?;
    let digest = library
        .save(&staged)
        .map_err(ServerError::from)
        .and_then(|()| shared.storage.put_dir(&key, &staged))
        .inspect_err(|_| {
            // A half-written copy would only take more of a disk that may be full already.
            let _ = std::fs::remove_dir_all(&staged);
        })?;
    let meta = LibraryMeta::from(library.manifest());
    let artefact = ArtefactRecord {
        id: id.clone(),
        kind: ArtefactKind::Library,
        path: key,
        meta: serde_json::to_value(&meta)
            .map_err(|e| ServerError::Store(format!("serialising library meta: {e}")))?,
        state: ArtefactState::Ok,
        state_reason: String::new(),
        created_ms: now_ms(),
        operation_id: Some(job.id.clone()),
        digest,
    };
    let mut st = lock(&job.state);
    let mut record = st.record.clone();
    record.finish(Outcome::Succeeded { result: id.clone() });
    record.notes.push(format!(
        "library {id} saved ({} bytes, sha256 {})",
        artefact.digest.size, artefact.digest.sha256
    ));
    record.updated_ms = now_ms();
    // Only once both are recorded is the operation done (else the caller marks it FAILED).
    shared
        .store
        .put_operation_with_artefact(&record, &artefact)?;
    st.record = record;
    let JobState { record, log, .. } = &mut *st;
    log.write(record);
    job.tx.send_replace(st.record.clone());
    tracing::info!(op = %job.id, library = %id, bytes = artefact.digest.size, "library saved");
    Ok(())
}
