//! `batches.slurm`: the Slurm backend's settings and the `sbatch` arguments they give.

use std::ffi::OsString;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::error::ServerError;

/// `batches.slurm`: how batches with `backend = "slurm"` are submitted.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SlurmConfig {
    /// A directory every node sees at the same path (the cluster's shared file system) for the
    /// libraries, specs, scripts, logs and results of the runs. Required for the slurm backend.
    pub shared_dir: Option<PathBuf>,
    /// `--partition` (absent: the cluster's default partition).
    pub partition: Option<String>,
    /// `--account` (absent: the user's default account).
    pub account: Option<String>,
    /// `--time` per run, in Slurm's formats ("30", "2:00:00", "1-00:00:00"); absent: the
    /// partition's default.
    pub time_limit: Option<String>,
    /// `--mem` per run ("4G"); absent: the partition's default.
    pub mem_per_run: Option<String>,
    /// `--cpus-per-task` (a run is single-threaded: 1).
    pub cpus_per_task: u32,
    /// The `%N` of `--array`: most runs of one array at once; absent:
    /// `batches.max_concurrent_runs`.
    pub max_concurrent_runs: Option<usize>,
    /// Runs one array task runs in turn. Slurm leaves a slot idle for about a second between
    /// two tasks, which for runs of a few seconds is a large part of their time; packing
    /// several runs into one task pays that once per pack. 1: one task per run.
    pub runs_per_task: usize,
    /// More `sbatch` arguments, as given (e.g. `["--qos=short", "--requeue"]`).
    pub extra_args: Vec<String>,
    /// `hrl-server` on the nodes (libmujoco beside it); absent: this server's own executable,
    /// right where the nodes share its file system.
    pub server_path: Option<PathBuf>,
    /// Directory of `sbatch`, `squeue` and `scancel`; absent: the PATH.
    pub bin_dir: Option<PathBuf>,
    /// Milliseconds between two looks at the jobs.
    pub poll_interval_ms: u64,
}

impl Default for SlurmConfig {
    fn default() -> Self {
        Self {
            shared_dir: None,
            partition: None,
            account: None,
            time_limit: None,
            mem_per_run: None,
            cpus_per_task: 1,
            max_concurrent_runs: None,
            runs_per_task: 1,
            extra_args: Vec::new(),
            server_path: None,
            bin_dir: None,
            poll_interval_ms: 2000,
        }
    }
}

impl SlurmConfig {
    /// The `sbatch` arguments every hrl job gets from these settings: `--cpus-per-task`,
    /// `--partition`, `--account`, `--time`, `--mem` (those set), then `extra_args`.
    pub(crate) fn sbatch_args(&self) -> Vec<OsString> {
        let mut args: Vec<OsString> =
            vec![format!("--cpus-per-task={}", self.cpus_per_task).into()];
        for (flag, value) in [
            ("--partition", &self.partition),
            ("--account", &self.account),
            ("--time", &self.time_limit),
            ("--mem", &self.mem_per_run),
        ] {
            if let Some(v) = value {
                args.push(format!("{flag}={v}").into());
            }
        }
        args.extend(self.extra_args.iter().map(OsString::from));
        args
    }

    /// Checks what serde cannot; the message names the key.
    pub fn validate(&self) -> Result<(), ServerError> {
        if self.cpus_per_task == 0 {
            return Err(ServerError::Config(
                "batches.slurm.cpus_per_task must be at least 1".into(),
            ));
        }
        if self.max_concurrent_runs == Some(0) {
            return Err(ServerError::Config(
                "batches.slurm.max_concurrent_runs must be at least 1 (or absent)".into(),
            ));
        }
        if self.runs_per_task == 0 {
            return Err(ServerError::Config(
                "batches.slurm.runs_per_task must be at least 1".into(),
            ));
        }
        if self.poll_interval_ms == 0 {
            return Err(ServerError::Config(
                "batches.slurm.poll_interval_ms must be at least 1".into(),
            ));
        }
        if let Some(d) = &self.shared_dir
            && !d.is_absolute()
        {
            return Err(ServerError::Config(format!(
                "batches.slurm.shared_dir must be an absolute path (the nodes resolve it), not \
                 {}",
                d.display()
            )));
        }
        Ok(())
    }
}
