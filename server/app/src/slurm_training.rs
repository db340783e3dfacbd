//! Behaviour-library training on Slurm (`jobs.backend = "slurm"`, with `batches.slurm`'s
//! settings): a TrainLibrary operation is one job array with one task per behaviour
//! (`--requeue`), each running `hrl-server train --spec … --behaviour $SLURM_ARRAY_TASK_ID
//! --checkpoint-dir …` with its checkpoints in the shared directory, so that a task Slurm
//! requeues (preemption, a node failure) resumes from its last checkpoint, bit-exactly.
//!
//! The job manager keeps its queue, progress and finish logic: a worker that takes a behaviour
//! of such an operation waits for its array task instead of training, mirrors the task's
//! progress file into the operation, and, once the task is COMPLETED, resumes the finished
//! trainer from the final checkpoint (no step left to take) to hand the behaviour on; the
//! library is then assembled, digested and recorded exactly as after a local training. The
//! array job id is kept in `<shared>/trainings/<op>/slurm-job` (written before anything waits
//! on it), so a restarted server follows the same tasks.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use hrl_agent::{BehaviourTrainer, LibrarySpec, TrainProgress};

use crate::batches::SlurmConfig;
use crate::batches::slurm::{SlurmCli, StateClass, index_list, sh_quote};
use crate::error::ServerError;

/// Directory (under `batches.slurm.shared_dir`) of the trainings' checkpoints and files.
pub const TRAININGS_DIR: &str = "trainings";

/// Polls in a row a task may be unknown to Slurm before its behaviour fails.
const MISSING_POLLS: u32 = 5;

/// What a wait for an array task ended with.
#[derive(Debug)]
pub enum Waited {
    /// The task is COMPLETED: the behaviour's final checkpoint is there.
    Done,
    /// The operation was cancelled (the task is scancel'ed).
    Cancelled,
    /// The server is stopping (the task goes on in Slurm).
    ShuttingDown,
}

/// The Slurm side of library training.
#[derive(Debug)]
pub struct SlurmTraining {
    cfg: SlurmConfig,
    cli: SlurmCli,
    server_path: PathBuf,
    throttle: usize,
    /// The trainings' directory in the shared directory.
    dir: PathBuf,
    /// Serialises submissions (the workers of one operation race to submit its array).
    submitting: Mutex<()>,
}

impl SlurmTraining {
    /// The Slurm side for `cfg` (whose `shared_dir` must be set), `default_throttle` behaviours
    /// of one operation at once unless `cfg.max_concurrent_runs` says otherwise.
    pub fn new(cfg: &SlurmConfig, default_throttle: usize) -> Result<Self, ServerError> {
        cfg.validate()?;
        let shared = cfg.shared_dir.clone().ok_or_else(|| {
            ServerError::Config(
                "jobs.backend is \"slurm\" but batches.slurm.shared_dir is not set: name the \
                 directory every node of the cluster shares"
                    .into(),
            )
        })?;
        let dir = shared.join(TRAININGS_DIR);
        std::fs::create_dir_all(&dir)
            .map_err(|e| ServerError::io(format!("creating {}", dir.display()), e))?;
        let server_path = match &cfg.server_path {
            Some(p) => p.clone(),
            None => std::env::current_exe()
                .map_err(|e| ServerError::io("finding this server's executable", e))?,
        };
        Ok(Self {
            cli: SlurmCli::new(cfg.bin_dir.as_deref()),
            server_path,
            throttle: cfg.max_concurrent_runs.unwrap_or(default_throttle).max(1),
            dir,
            submitting: Mutex::new(()),
            cfg: cfg.clone(),
        })
    }

    /// Where the operations' checkpoints go (`<shared>/trainings`).
    pub fn jobs_dir(&self) -> &Path {
        &self.dir
    }

    fn progress_path(&self, op: &str, index: usize) -> PathBuf {
        self.dir
            .join(op)
            .join("progress")
            .join(format!("{index}.json"))
    }

    /// The array job of operation `op`, submitted now unless it was before (its id is in
    /// `<op>/slurm-job`).
    pub fn ensure_submitted(&self, op: &str, spec: &LibrarySpec) -> Result<String, ServerError> {
        let _one = self
            .submitting
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let op_dir = self.dir.join(op);
        let job_file = op_dir.join("slurm-job");
        if let Ok(job) = std::fs::read_to_string(&job_file) {
            return Ok(job.trim().to_owned());
        }
        for sub in ["logs", "progress"] {
            let d = op_dir.join(sub);
            std::fs::create_dir_all(&d)
                .map_err(|e| ServerError::io(format!("creating {}", d.display()), e))?;
        }
        let write = |path: &Path, bytes: &[u8]| {
            hrl_agent::write_atomic(path, bytes)
                .map_err(|e| ServerError::io(format!("writing {}", path.display()), e))
        };
        let spec_path = op_dir.join("spec.json");
        let json = serde_json::to_vec(spec)
            .map_err(|e| ServerError::Store(format!("serialising the library spec: {e}")))?;
        write(&spec_path, &json)?;
        let script = format!(
            "#!/bin/sh\n\
             # hrl training {op}: Slurm array task N trains behaviour N (checkpoints beside).\n\
             exec {server} train --spec {spec} --behaviour \"$SLURM_ARRAY_TASK_ID\" \
             --checkpoint-dir {dir}/behaviour-\"$SLURM_ARRAY_TASK_ID\" \
             --progress {dir}/progress/\"$SLURM_ARRAY_TASK_ID\".json\n",
            server = sh_quote(&self.server_path.to_string_lossy()),
            spec = sh_quote(&spec_path.to_string_lossy()),
            dir = sh_quote(&op_dir.to_string_lossy()),
        );
        let script_path = op_dir.join("train.sh");
        write(&script_path, script.as_bytes())?;
        let n = u32::try_from(spec.behaviours().len()).unwrap_or(u32::MAX);
        let indices: Vec<u32> = (0..n).collect();
        let c = &self.cfg;
        let mut args: Vec<OsString> = vec![
            format!("--job-name=hrl-{op}").into(),
            format!("--array={}", index_list(&indices, self.throttle)).into(),
            format!("--output={}", op_dir.join("logs").join("%a.log").display()).into(),
            format!("--chdir={}", op_dir.display()).into(),
            // A preempted or failed node's task goes back in the queue and resumes from its
            // checkpoint.
            "--requeue".into(),
            // A requeued task's log goes on after the first attempt's.
            "--open-mode=append".into(),
        ];
        args.extend(c.sbatch_args());
        args.push(script_path.into());
        let job = self.cli.submit(&args)?;
        write(&job_file, job.as_bytes())?;
        tracing::info!(op = %op, job = %job, behaviours = n, "training submitted as a job array");
        Ok(job)
    }

    /// Waits for behaviour `index`'s task of `job`: `progress` gets each new progress report,
    /// `stop` says whether to stop waiting (`Some(Waited::Cancelled)` scancels the array).
    pub fn wait(
        &self,
        op: &str,
        job: &str,
        index: usize,
        mut progress: impl FnMut(&TrainProgress),
        stop: impl Fn() -> Option<Waited>,
    ) -> Result<Waited, ServerError> {
        let task = format!("{job}_{index}");
        let poll = Duration::from_millis(self.cfg.poll_interval_ms);
        let mut last: Option<TrainProgress> = None;
        let mut missing = 0;
        let mut next_look = Instant::now();
        loop {
            match stop() {
                Some(Waited::Cancelled) => {
                    // The whole array: the operation is cancelled (or one behaviour failed),
                    // and tasks no worker follows yet must stop too.
                    if let Err(e) = self.cli.cancel(&[job.to_owned()]) {
                        tracing::warn!(job = %job, error = %e, "scancel failed");
                    }
                    return Ok(Waited::Cancelled);
                }
                Some(other) => return Ok(other),
                None => {}
            }
            if Instant::now() < next_look {
                std::thread::sleep(Duration::from_millis(50));
                continue;
            }
            next_look = Instant::now() + poll;
            if let Some(p) = std::fs::read(self.progress_path(op, index))
                .ok()
                .and_then(|b| serde_json::from_slice::<TrainProgress>(&b).ok())
                && last.as_ref() != Some(&p)
            {
                progress(&p);
                last = Some(p);
            }
            let tasks = match self.cli.tasks() {
                Ok(t) => t,
                Err(e) => {
                    tracing::warn!(error = %e, "squeue failed; trying again");
                    continue;
                }
            };
            let Some(state) = tasks.get(&(job.to_owned(), u32::try_from(index).unwrap_or(0)))
            else {
                missing += 1;
                if missing >= MISSING_POLLS {
                    return Err(ServerError::Cluster {
                        engine: "slurm".into(),
                        message: format!(
                            "Slurm no longer knows task {task} of training {op} (it ended \
                             longer ago than the cluster's MinJobAge, or the controller lost it)"
                        ),
                    });
                }
                continue;
            };
            missing = 0;
            match state.class() {
                StateClass::Queued | StateClass::Running => {}
                StateClass::Completed => return Ok(Waited::Done),
                StateClass::Cancelled => {
                    return Err(ServerError::Cluster {
                        engine: "slurm".into(),
                        message: format!("Slurm task {task} was cancelled outside hrl (scancel)"),
                    });
                }
                StateClass::Failed => {
                    return Err(ServerError::Cluster {
                        engine: "slurm".into(),
                        message: format!("Slurm task {task} ended {}", state.describe()),
                    });
                }
            }
        }
    }
}

/// `hrl-server train --spec FILE --behaviour I --checkpoint-dir DIR [--progress FILE]`: trains
/// behaviour `index` of the library spec to its end, resuming from `checkpoint_dir` when it
/// holds a checkpoint, checkpointing every `checkpoint_every` steps and at the end, and
/// writing its progress to `progress_file` after every checkpoint interval's slice.
pub fn train_one(
    spec_path: &Path,
    index: usize,
    checkpoint_dir: &Path,
    progress_file: Option<&Path>,
) -> Result<(), ServerError> {
    let text = std::fs::read_to_string(spec_path)
        .map_err(|e| ServerError::io(format!("reading --spec {}", spec_path.display()), e))?;
    let spec: LibrarySpec = serde_json::from_str(&text).map_err(|e| {
        ServerError::invalid(
            "--spec",
            format!("{} is not a library spec: {e}", spec_path.display()),
        )
    })?;
    spec.validate()?;
    let n = spec.behaviours().len();
    if index >= n {
        return Err(ServerError::invalid(
            "--behaviour",
            format!("{index} is out of range: the spec has {n} behaviours"),
        ));
    }
    let resumed = BehaviourTrainer::checkpoint_exists(checkpoint_dir);
    let mut t = if resumed {
        BehaviourTrainer::resume(&spec, index, checkpoint_dir)?
    } else {
        BehaviourTrainer::new(&spec, index)?
    };
    let every = spec.checkpoint_every;
    let write_progress = |p: &TrainProgress| {
        if let Some(file) = progress_file {
            let written = serde_json::to_vec(p)
                .map_err(std::io::Error::other)
                .and_then(|json| hrl_agent::write_atomic(file, &json));
            if let Err(e) = written {
                tracing::warn!(file = %file.display(), error = %e, "cannot write the progress file");
            }
        }
    };
    let mut p = t.progress();
    tracing::info!(
        behaviour = index,
        env_steps = p.env_steps,
        resumed,
        "training started"
    );
    write_progress(&p);
    while !t.is_done() {
        // Slices of at most 1000 steps, ending on checkpoint boundaries.
        let n = 1000.min(every - p.env_steps % every);
        p = t.train_steps(n)?;
        if p.env_steps.is_multiple_of(every) || t.is_done() {
            t.checkpoint(checkpoint_dir)?;
        }
        write_progress(&p);
    }
    tracing::info!(behaviour = index, env_steps = p.env_steps, "training done");
    Ok(())
}

/// The finished behaviour at `checkpoint_dir` (its task COMPLETED): the trainer resumed from
/// the final checkpoint, with no step left to take.
pub fn finished_trainer(
    spec: &LibrarySpec,
    index: usize,
    checkpoint_dir: &Path,
) -> Result<BehaviourTrainer, ServerError> {
    let t = BehaviourTrainer::resume(spec, index, checkpoint_dir)?;
    if !t.is_done() {
        return Err(ServerError::Cluster {
            engine: "slurm".into(),
            message: format!(
                "the task of behaviour {index} COMPLETED but its checkpoint in {} is at step {} \
                 of {}",
                checkpoint_dir.display(),
                t.progress().env_steps,
                t.progress().total_steps
            ),
        });
    }
    Ok(t)
}
