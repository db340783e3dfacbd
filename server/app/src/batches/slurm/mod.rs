//! The Slurm backend (DESIGN §7): a batch's runs become one job array per library, each array
//! task running `hrl-server run --spec … --index $SLURM_ARRAY_TASK_ID --out …` on a node (with
//! `runs_per_task` K > 1, task T runs up to K runs in turn, T being the first of them); the
//! server stays the coordinator. It submits with `sbatch`, follows with `squeue`, cancels with
//! `scancel`, and ingests each task's outcome document from the shared directory into SQLite
//! through the same guarded updates as a local run, so a run is reported exactly once.
//!
//! Everything a node needs is in `batches.slurm.shared_dir` (the cluster's shared file system):
//!
//! ```text
//! libraries/<sha256>/            a library with its dynamics/, copied once, by content
//! batches/<batch>/spec.json      the batch spec as stored, with the server's limits (`server_limits`)
//! batches/<batch>/run.sh         the array task's script
//! batches/<batch>/logs/<i>.log   run i's stdout and stderr
//! batches/<batch>/logs/task-<t>.log   the script's own output, when runs are packed
//! batches/<batch>/results/<i>.json   run i's outcome (RunOutcome, temp file then rename)
//! ```
//!
//! Restart safety: the array job id of every submitted run is in SQLite before the coordinator
//! moves on, and the start-up recovery leaves Slurm runs alone, so a restarted server simply
//! follows its jobs again and ingests what finished meanwhile. Should it die between `sbatch`
//! and recording the id, the job is found by its name (`hrl-<batch>`) and cancelled before
//! the runs are submitted again, so that no run executes twice.

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use hrl_agent::tasks::TaskProgress;

use super::run::RunOutcome;
use super::shared::{LiveRun, RunKey, Shared, lock, record_success};
use crate::error::ServerError;
use crate::operation::now_ms;
use crate::store::batches::{Backend, RunRecord, RunState};
use crate::store::{ArtefactStorage, LocalDirStorage};

mod cli;
mod config;

pub(crate) use cli::{SlurmCli, StateClass, TaskState, index_list};
pub use config::SlurmConfig;

/// How many polls in a row a submitted run may be unknown to Slurm (or COMPLETED without an
/// outcome document, which a shared file system can show late) before it is FAILED.
const MISSING_POLLS: u32 = 3;

/// `indices` (sorted) in packs of at most `per_task`, each run by one array task.
fn packs(indices: &[u32], per_task: usize) -> Vec<Vec<u32>> {
    let mut sorted = indices.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    sorted
        .chunks(per_task.max(1))
        .map(<[u32]>::to_vec)
        .collect()
}

/// Single-quotes `s` for `sh`.
pub(crate) fn sh_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// Copies the directory tree `from` into the existing directory `to`.
fn copy_tree(from: &Path, to: &Path) -> Result<(), ServerError> {
    let entries = std::fs::read_dir(from)
        .map_err(|e| ServerError::io(format!("reading {}", from.display()), e))?;
    for entry in entries {
        let entry = entry.map_err(|e| ServerError::io(format!("reading {}", from.display()), e))?;
        let (src, dst) = (entry.path(), to.join(entry.file_name()));
        if src.is_dir() {
            std::fs::create_dir_all(&dst)
                .map_err(|e| ServerError::io(format!("creating {}", dst.display()), e))?;
            copy_tree(&src, &dst)?;
        } else {
            std::fs::copy(&src, &dst).map_err(|e| {
                ServerError::io(format!("copying {} to {}", src.display(), dst.display()), e)
            })?;
        }
    }
    Ok(())
}

/// `error`, with the end of the run's log at `log` when it has one.
fn with_log(error: String, log: &Path) -> String {
    match log_tail(log) {
        Some(tail) => format!("{error}; its log ends: {tail}"),
        None => error,
    }
}

/// The end of a run's log, for its error: the last few non-empty lines.
fn log_tail(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let tail = lines[lines.len().saturating_sub(3)..].join(" | ");
    let tail: String = tail
        .chars()
        .rev()
        .take(600)
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect();
    (!tail.is_empty()).then_some(tail)
}

/// The Slurm side of the batch manager: the shared directory, the commands, and what the
/// coordinator remembers between polls.
#[derive(Debug)]
pub(super) struct SlurmBackend {
    cfg: SlurmConfig,
    cli: SlurmCli,
    shared_dir: PathBuf,
    storage: LocalDirStorage,
    server_path: PathBuf,
    throttle: usize,
    max_runs_per_batch: usize,
    /// Libraries (by sha256) known to be in the shared directory already.
    staged: Mutex<HashSet<String>>,
    /// Polls in a row each run was unknown to Slurm (or COMPLETED without an outcome).
    missing: Mutex<HashMap<RunKey, u32>>,
    /// Set to wake the coordinator before its poll interval is up.
    wake: (Mutex<bool>, Condvar),
}

impl SlurmBackend {
    /// The backend for `cfg`, or `None` when `cfg.shared_dir` is not set (then batches cannot
    /// use Slurm, and say so). Creates the shared directory.
    pub(super) fn new(
        cfg: &SlurmConfig,
        default_throttle: usize,
        max_runs_per_batch: usize,
    ) -> Result<Option<Self>, ServerError> {
        cfg.validate()?;
        let Some(shared_dir) = cfg.shared_dir.clone() else {
            return Ok(None);
        };
        let server_path = match &cfg.server_path {
            Some(p) => p.clone(),
            None => std::env::current_exe()
                .map_err(|e| ServerError::io("finding this server's executable", e))?,
        };
        Ok(Some(Self {
            cli: SlurmCli::new(cfg.bin_dir.as_deref()),
            storage: LocalDirStorage::new(&shared_dir)?,
            shared_dir,
            server_path,
            throttle: cfg.max_concurrent_runs.unwrap_or(default_throttle),
            max_runs_per_batch,
            staged: Mutex::new(HashSet::new()),
            missing: Mutex::new(HashMap::new()),
            wake: (Mutex::new(false), Condvar::new()),
            cfg: cfg.clone(),
        }))
    }

    /// Makes the coordinator look at the jobs now (a submit, cancel, retry or stop).
    pub(super) fn wake(&self) {
        *lock(&self.wake.0) = true;
        self.wake.1.notify_all();
    }

    /// Waits until woken or the poll interval is up.
    fn sleep(&self) {
        let mut woken = lock(&self.wake.0);
        if !*woken {
            woken = self
                .wake
                .1
                .wait_timeout(woken, Duration::from_millis(self.cfg.poll_interval_ms))
                .map(|(g, _)| g)
                .unwrap_or_else(|e| e.into_inner().0);
        }
        *woken = false;
    }

    fn batch_dir(&self, batch: &str) -> PathBuf {
        self.shared_dir.join("batches").join(batch)
    }

    /// Removes what a deleted batch left on the shared file system (spec, scripts, logs,
    /// outcomes). `batch` is the id of a record just deleted, so it is one of ours. A failure
    /// is logged, not returned: the record is gone either way, and the files hold nothing the
    /// server reads again.
    pub(crate) fn remove_batch_dir(&self, batch: &str) {
        let dir = self.batch_dir(batch);
        match std::fs::remove_dir_all(&dir) {
            Ok(()) => tracing::debug!(batch, dir = %dir.display(), "batch directory removed"),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                tracing::warn!(batch, dir = %dir.display(), error = %e, "cannot remove a deleted batch's directory");
            }
        }
    }

    fn outcome_path(&self, batch: &str, index: u32) -> PathBuf {
        self.batch_dir(batch)
            .join("results")
            .join(format!("{index}.json"))
    }

    fn progress_path(&self, batch: &str, index: u32) -> PathBuf {
        self.batch_dir(batch)
            .join("progress")
            .join(format!("{index}.json"))
    }

    /// Shows a running run's latest progress file (`hrl-server run --progress`) in GetBatch
    /// and WatchBatch, as a local run's observer does; `true` when it moved.
    fn show_progress(&self, shared: &Shared, batch: &str, index: u32) -> bool {
        let Some(progress) = std::fs::read(self.progress_path(batch, index))
            .ok()
            .and_then(|b| serde_json::from_slice::<TaskProgress>(&b).ok())
        else {
            return false;
        };
        let mut live = lock(&shared.live);
        let entry = live
            .entry((batch.to_owned(), index))
            .or_insert_with(|| LiveRun {
                progress: None,
                cancel: Arc::new(AtomicBool::new(false)),
            });
        let moved = entry.progress.as_ref() != Some(&progress);
        entry.progress = Some(progress);
        moved
    }

    fn job_name(batch: &str) -> String {
        format!("hrl-{batch}")
    }

    /// `scancel` for the jobs of a batch being cancelled.
    pub(super) fn cancel(&self, jobs: &[String]) -> Result<(), ServerError> {
        self.cli.cancel(jobs)
    }

    /// The coordinator: polls until the server stops.
    pub(super) fn coordinate(&self, shared: &Shared) {
        tracing::info!(shared_dir = %self.shared_dir.display(), "slurm backend started");
        while !shared.queue.is_stopping() {
            if let Err(e) = self.poll(shared) {
                tracing::warn!(error = %e, "slurm backend: this poll failed; trying again");
            }
            self.sleep();
        }
    }

    /// One look: submits the runs not yet submitted, then follows every submitted one.
    fn poll(&self, shared: &Shared) -> Result<(), ServerError> {
        let active = shared.store.active_runs_on(Backend::Slurm)?;
        if active.is_empty() {
            lock(&self.missing).clear();
            return Ok(());
        }
        let tasks = self.cli.tasks();
        let mut groups: BTreeMap<(&str, &str), Vec<&RunRecord>> = BTreeMap::new();
        for (r, cancelled) in &active {
            if r.backend_job.is_none() && r.state == RunState::Queued && !cancelled {
                groups
                    .entry((r.batch_id.as_str(), r.library_id.as_str()))
                    .or_default()
                    .push(r);
            }
        }
        for ((batch, library), runs) in groups {
            let indices: Vec<u32> = runs.iter().map(|r| r.index).collect();
            let span = tracing::info_span!("slurm_submit", batch = %batch, runs = indices.len());
            let _entered = span.enter();
            let known = tasks.as_ref().ok();
            match self.submit(shared, batch, library, &indices, known) {
                Ok(job) => tracing::info!(job = %job, "submitted the runs as a job array"),
                Err(e) if SlurmCli::is_transient(&e) => {
                    tracing::warn!(error = %e, "cannot submit now; trying again at the next poll");
                }
                Err(e) => {
                    tracing::warn!(error = %e, "submitting failed; the runs fail");
                    let message = format!("could not be submitted to Slurm: {e}");
                    for run in runs {
                        self.end_run(shared, run, RunState::Failed, &message)?;
                    }
                }
            }
            shared.notify(batch);
        }
        let tasks = tasks?;
        let mut to_cancel = BTreeSet::new();
        let mut seen = HashSet::new();
        for (run, cancelled) in &active {
            let Some(job) = run.backend_job.as_deref() else {
                continue;
            };
            let key = (run.batch_id.clone(), run.index);
            let task = tasks.get(&(job.to_owned(), run.task_id()));
            if *cancelled
                && task
                    .is_some_and(|t| matches!(t.class(), StateClass::Queued | StateClass::Running))
            {
                to_cancel.insert(job.to_owned());
            }
            seen.insert(key.clone());
            if self.follow(shared, run, *cancelled, job, task)? {
                lock(&self.missing).remove(&key);
                shared.notify(&run.batch_id);
            }
        }
        lock(&self.missing).retain(|k, _| seen.contains(k));
        if !to_cancel.is_empty() {
            let jobs: Vec<String> = to_cancel.into_iter().collect();
            if let Err(e) = self.cli.cancel(&jobs) {
                tracing::warn!(error = %e, jobs = ?jobs, "scancel of a cancelled batch's jobs failed; trying again at the next poll");
            }
        }
        Ok(())
    }

    /// Moves one submitted run on by its outcome document or Slurm's word; `true` when its
    /// state changed.
    fn follow(
        &self,
        shared: &Shared,
        run: &RunRecord,
        cancelled: bool,
        job: &str,
        task: Option<&TaskState>,
    ) -> Result<bool, ServerError> {
        let (batch, index) = (run.batch_id.as_str(), run.index);
        let path = self.outcome_path(batch, index);
        let outcome = RunOutcome::read(&path).unwrap_or_else(|e| {
            Some(RunOutcome::Error {
                code: "DataLoss".into(),
                message: e.to_string(),
            })
        });
        match outcome {
            Some(RunOutcome::Result(result)) => {
                if run.state == RunState::Queued
                    && shared.store.claim_run(batch, index, now_ms())?.is_none()
                {
                    return Ok(true);
                }
                record_success(&shared.store, batch, index, &result, now_ms())?;
                crate::tensorboard::write_batch_run(&shared.data_dir, batch, index, &result);
                lock(&shared.live).remove(&(batch.to_owned(), index));
                tracing::info!(batch = %batch, run = index, job = %job, env_steps = result.env_steps, "run succeeded on slurm");
                return Ok(true);
            }
            Some(RunOutcome::Error { message, .. }) => {
                self.end_run(shared, run, RunState::Failed, &message)?;
                return Ok(true);
            }
            None => {}
        }
        let task_id = format!("{job}_{}", run.task_id());
        let log = self
            .batch_dir(batch)
            .join("logs")
            .join(format!("{index}.log"));
        match task.map(TaskState::class) {
            Some(StateClass::Queued) if run.state == RunState::Running => {
                let state = task.map_or("", |t| t.state.as_str());
                shared.store.requeue_run(
                    batch,
                    index,
                    &format!("run {index}: Slurm put task {task_id} back in its queue ({state}); it runs again from the start"),
                    now_ms(),
                )?;
                lock(&shared.live).remove(&(batch.to_owned(), index));
                Ok(true)
            }
            Some(StateClass::Queued) => Ok(false),
            // A run packed behind others waits in its running task until they are done; it
            // has started once it wrote progress.
            Some(StateClass::Running)
                if run.backend_task.is_some_and(|t| t != index)
                    && run.state == RunState::Queued
                    && !self.progress_path(batch, index).exists() =>
            {
                Ok(false)
            }
            Some(StateClass::Running) => {
                let claimed = run.state == RunState::Queued
                    && shared.store.claim_run(batch, index, now_ms())?.is_some();
                Ok(self.show_progress(shared, batch, index) || claimed)
            }
            Some(StateClass::Cancelled) => {
                let why = if cancelled {
                    "cancelled while running".to_owned()
                } else {
                    format!("Slurm task {task_id} was cancelled outside hrl (scancel)")
                };
                self.end_run(shared, run, RunState::Cancelled, &why)?;
                Ok(true)
            }
            Some(StateClass::Failed) => {
                let state = task.map(TaskState::describe).unwrap_or_default();
                let why = format!("Slurm task {task_id} ended {state}");
                self.end_run(shared, run, RunState::Failed, &with_log(why, &log))?;
                Ok(true)
            }
            Some(StateClass::Completed) | None => {
                let polls = {
                    let mut missing = lock(&self.missing);
                    let n = missing.entry((batch.to_owned(), index)).or_insert(0);
                    *n += 1;
                    *n
                };
                if polls < MISSING_POLLS {
                    return Ok(false);
                }
                let why = match task {
                    Some(_) => format!(
                        "Slurm task {task_id} COMPLETED but wrote no outcome to {}",
                        path.display()
                    ),
                    None => format!(
                        "Slurm no longer knows task {task_id} (it ended longer ago than the \
                         cluster's MinJobAge, or the controller lost it) and it wrote no outcome \
                         to {}",
                        path.display()
                    ),
                };
                self.end_run(shared, run, RunState::Failed, &with_log(why, &log))?;
                Ok(true)
            }
        }
    }

    /// Ends `run` in state `to` with `error` (a QUEUED run is claimed first, so that the
    /// guarded update applies).
    fn end_run(
        &self,
        shared: &Shared,
        run: &RunRecord,
        to: RunState,
        error: &str,
    ) -> Result<(), ServerError> {
        let (batch, index) = (run.batch_id.as_str(), run.index);
        if run.state == RunState::Queued
            && shared.store.claim_run(batch, index, now_ms())?.is_none()
        {
            return Ok(());
        }
        shared
            .store
            .finish_run(batch, index, to, Some(error), None, 0, 0.0, now_ms())?;
        lock(&shared.live).remove(&(batch.to_owned(), index));
        tracing::warn!(batch = %batch, run = index, state = to.as_str(), error = %error, "slurm run ended without a result");
        Ok(())
    }

    /// Stages what the runs need in the shared directory and submits them as one array;
    /// returns the job id (recorded for the runs before this returns).
    fn submit(
        &self,
        shared: &Shared,
        batch: &str,
        library: &str,
        indices: &[u32],
        tasks: Option<&HashMap<(String, u32), TaskState>>,
    ) -> Result<String, ServerError> {
        let dir = self.batch_dir(batch);
        for sub in ["results", "logs", "progress"] {
            let d = dir.join(sub);
            std::fs::create_dir_all(&d)
                .map_err(|e| ServerError::io(format!("creating {}", d.display()), e))?;
        }
        let record = shared
            .store
            .get_batch(batch)?
            .ok_or_else(|| ServerError::BatchNotFound {
                id: batch.to_owned(),
            })?;
        let spec = dir.join("spec.json");
        let write = |path: &Path, bytes: &[u8]| {
            hrl_agent::write_atomic(path, bytes)
                .map_err(|e| ServerError::io(format!("writing {}", path.display()), e))
        };
        let spec_json = super::spec::with_server_limits(
            &record.spec_json,
            &shared.limits,
            self.max_runs_per_batch,
        )?;
        write(&spec, spec_json.as_bytes())?;
        let library_dir = self.stage_library(shared, library)?;
        let packs = packs(indices, self.cfg.runs_per_task);
        let script = self.task_script(batch, &dir, &spec, &packs);
        let script_path = dir.join("run.sh");
        write(&script_path, script.as_bytes())?;

        // A job of this batch that SQLite does not know was submitted by a server that died
        // before recording its id: cancel it, or its runs would execute twice.
        let name = Self::job_name(batch);
        if let Some(tasks) = tasks {
            let known: HashSet<String> = shared.store.backend_jobs(batch)?.into_iter().collect();
            let orphans: Vec<String> = tasks
                .iter()
                .filter(|((job, _), t)| {
                    t.name == name
                        && !known.contains(job)
                        && matches!(t.class(), StateClass::Queued | StateClass::Running)
                })
                .map(|((job, _), _)| job.clone())
                .collect::<BTreeSet<_>>()
                .into_iter()
                .collect();
            if !orphans.is_empty() {
                tracing::warn!(jobs = ?orphans, "cancelling jobs of this batch that were submitted but never recorded (a crash)");
                self.cli.cancel(&orphans)?;
            }
        }
        // An outcome (or progress) of an earlier attempt (a retry) must not count for this one.
        for &i in indices {
            for p in [self.outcome_path(batch, i), self.progress_path(batch, i)] {
                match std::fs::remove_file(&p) {
                    Ok(()) => {}
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(e) => return Err(ServerError::io(format!("removing {}", p.display()), e)),
                }
            }
        }

        let c = &self.cfg;
        let firsts: Vec<u32> = packs.iter().map(|p| p[0]).collect();
        let task_log = if self.cfg.runs_per_task > 1 {
            "task-%a.log"
        } else {
            "%a.log"
        };
        let mut args: Vec<OsString> = vec![
            format!("--job-name={name}").into(),
            format!("--array={}", index_list(&firsts, self.throttle)).into(),
            format!("--output={}", dir.join("logs").join(task_log).display()).into(),
            format!("--chdir={}", dir.display()).into(),
        ];
        args.extend(c.sbatch_args());
        args.push(script_path.into());
        args.push(library_dir.into());
        let job = self.cli.submit(&args)?;
        let runs: Vec<(u32, u32)> = packs
            .iter()
            .flat_map(|p| p.iter().map(|&i| (i, p[0])))
            .collect();
        shared.store.set_backend_job(batch, &runs, &job)?;
        Ok(job)
    }

    /// The array task's script. One run per task: task N execs run N. Packed: task T runs the
    /// runs of its pack in turn (T is the first of them), each logging to `logs/<i>.log`, and
    /// skips those with an outcome already, so that a requeued task does not run them again;
    /// it fails when any run failed.
    fn task_script(&self, batch: &str, dir: &Path, spec: &Path, packs: &[Vec<u32>]) -> String {
        let q = |p: &Path| sh_quote(&p.to_string_lossy());
        let (server, spec) = (sh_quote(&self.server_path.to_string_lossy()), q(spec));
        let (results, progress, logs) = (
            q(&dir.join("results")),
            q(&dir.join("progress")),
            q(&dir.join("logs")),
        );
        let header = format!(
            "#!/bin/sh\n\
             # hrl batch {batch}: Slurm array task N runs run N of the batch, or the pack of \
             runs that starts at N (DESIGN §7).\n\
             # $1: the library directory, in the shared directory. The server's limits are in \
             the spec file.\n",
        );
        let run = |i: &str| {
            format!(
                "{server} run --spec {spec} --index \"{i}\" --library-dir \"$1\" \
                 --out {results}/\"{i}\".json --progress {progress}/\"{i}\".json"
            )
        };
        if self.cfg.runs_per_task <= 1 {
            return format!("{header}exec {}\n", run("$SLURM_ARRAY_TASK_ID"));
        }
        let cases: String = packs
            .iter()
            .map(|p| {
                let runs: Vec<String> = p.iter().map(u32::to_string).collect();
                format!("  {}) runs='{}' ;;\n", p[0], runs.join(" "))
            })
            .collect();
        format!(
            "{header}\
             # Packed: task T runs the runs listed for it, in turn.\n\
             case \"$SLURM_ARRAY_TASK_ID\" in\n\
             {cases}  \
             *) echo \"hrl: array task $SLURM_ARRAY_TASK_ID has no runs in this job\" >&2; exit 2 ;;\n\
             esac\n\
             status=0\n\
             for i in $runs; do\n  \
             if [ -e {results}/\"$i\".json ]; then continue; fi\n  \
             echo \"hrl: run $i\"\n  \
             {} >>{logs}/\"$i\".log 2>&1 || status=$?\n\
             done\n\
             exit $status\n",
            run("$i")
        )
    }

    /// The library's directory in the shared directory, copied there (and checked against
    /// its recorded sha256) the first time a batch needs it.
    fn stage_library(&self, shared: &Shared, id: &str) -> Result<PathBuf, ServerError> {
        let record = shared
            .store
            .get_artefact(id)?
            .ok_or_else(|| ServerError::LibraryNotFound { id: id.to_owned() })?;
        let sha = record.digest.sha256.clone();
        let key = format!("libraries/{sha}");
        if lock(&self.staged).contains(&sha) {
            return self.storage.local_path(&key);
        }
        let present = self.storage.digest(&key)?.is_some_and(|d| d.sha256 == sha);
        if !present {
            let source = shared.libraries.verified_dir(id)?;
            let staged = self.storage.staging_dir(&key)?;
            copy_tree(&source, &staged)?;
            let copied = self.storage.put_dir(&key, &staged)?;
            if copied.sha256 != sha {
                return Err(ServerError::DataLoss {
                    message: format!(
                        "library '{id}' copied to the shared directory has sha256 {}, not {sha}",
                        copied.sha256
                    ),
                });
            }
            tracing::info!(library = %id, sha256 = %sha, "library copied to the shared directory");
        }
        lock(&self.staged).insert(sha);
        self.storage.local_path(&key)
    }
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::PermissionsExt;
    use std::process::Command;

    use super::*;

    #[test]
    fn runs_are_packed_in_index_order() {
        assert_eq!(packs(&[7, 4, 5, 6, 5], 3), vec![vec![4, 5, 6], vec![7]]);
        assert_eq!(packs(&[2, 0], 1), vec![vec![0], vec![2]]);
    }

    /// Writes the task script for `packs` with a stand-in `hrl-server` that records each run it
    /// is asked for, fails run 5 and writes the others' outcomes; returns (dir, script).
    fn script_with_fake_server(
        runs_per_task: usize,
        packs: &[Vec<u32>],
    ) -> (tempfile::TempDir, PathBuf) {
        let root = tempfile::tempdir().expect("tempdir");
        let server = root.path().join("fake-hrl-server");
        // Arguments: run --spec S --index I --library-dir L --out O --progress P.
        std::fs::write(
            &server,
            "#!/bin/sh\necho \"$5 $7\" >> \"$CALLS\"\n[ \"$5\" = 5 ] && exit 3\necho '{}' > \"$9\"\n",
        )
        .expect("write");
        std::fs::set_permissions(&server, std::fs::Permissions::from_mode(0o755)).expect("chmod");
        let cfg = SlurmConfig {
            shared_dir: Some(root.path().join("shared")),
            server_path: Some(server),
            runs_per_task,
            ..SlurmConfig::default()
        };
        let backend = SlurmBackend::new(&cfg, 2, 50)
            .expect("backend")
            .expect("a shared directory");
        let dir = backend.batch_dir("b");
        for sub in ["results", "logs", "progress"] {
            std::fs::create_dir_all(dir.join(sub)).expect("mkdir");
        }
        let script = dir.join("run.sh");
        std::fs::write(
            &script,
            backend.task_script("b", &dir, &dir.join("spec.json"), packs),
        )
        .expect("write");
        (root, script)
    }

    /// Runs the script as array task `task`; returns its exit code and the runs it started.
    fn run_task(root: &Path, script: &Path, task: u32) -> (i32, String) {
        let calls = root.join(format!("calls-{task}"));
        let status = Command::new("sh")
            .arg(script)
            .arg("/lib/dir")
            .env("SLURM_ARRAY_TASK_ID", task.to_string())
            .env("CALLS", &calls)
            .status()
            .expect("sh");
        let started = std::fs::read_to_string(&calls).unwrap_or_default();
        (status.code().unwrap_or(-1), started)
    }

    #[test]
    fn a_packed_task_runs_its_runs_in_turn_skipping_those_with_an_outcome() {
        let (root, script) = script_with_fake_server(3, &[vec![4, 5, 6], vec![7]]);
        let results = script.with_file_name("results");
        // Run 6 ended before Slurm requeued the task: it is not run again.
        std::fs::write(results.join("6.json"), "{}").expect("write");
        let (code, started) = run_task(root.path(), &script, 4);
        assert_eq!(started, "4 /lib/dir\n5 /lib/dir\n");
        assert_eq!(code, 3, "the task fails when one of its runs failed");
        assert!(results.join("4.json").exists());
        assert!(script.with_file_name("logs").join("5.log").exists());
        assert_eq!(
            run_task(root.path(), &script, 7),
            (0, "7 /lib/dir\n".into())
        );
        let (code, started) = run_task(root.path(), &script, 5);
        assert_eq!(
            (code, started.as_str()),
            (2, ""),
            "5 is not a task of this job"
        );
    }

    #[test]
    fn one_run_per_task_execs_the_run_of_the_task_id() {
        let (root, script) = script_with_fake_server(1, &[vec![0], vec![5]]);
        assert_eq!(
            run_task(root.path(), &script, 0),
            (0, "0 /lib/dir\n".into())
        );
        assert_eq!(
            run_task(root.path(), &script, 5),
            (3, "5 /lib/dir\n".into())
        );
    }
}
