//! Slurm's own command-line tools, the only way hrl talks to a Slurm cluster: `sbatch
//! --parsable` to submit, `squeue --json --states=all` to watch, `scancel` to cancel (no
//! `sacct`: accounting is often not there). Parsing accepts the JSON of Slurm 22.05 (plain
//! numbers and strings) and of 23.02 and later (`{"set": .., "number": ..}` numbers, state
//! lists, structured exit codes).

use std::collections::HashMap;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

use crate::error::ServerError;

/// What Slurm reports about one array task.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TaskState {
    /// Slurm's state name: `PENDING`, `RUNNING`, `COMPLETED`, `FAILED`, `TIMEOUT`, ...
    pub state: String,
    /// Slurm's reason (`NonZeroExitCode`, `JobArrayTaskLimit`, ...); `None` as Slurm writes it.
    pub reason: String,
    /// The batch script's exit code, once it ended.
    pub exit_code: Option<i64>,
    /// The signal that ended it, if one did.
    pub signal: Option<i64>,
    /// The job's name (hrl names its jobs `hrl-<batch>`).
    pub name: String,
}

/// Where a run stands by its Slurm state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateClass {
    /// Waiting for resources (PENDING, REQUEUED, ...).
    Queued,
    /// Has resources (RUNNING, COMPLETING, SUSPENDED, ...).
    Running,
    /// Ended with exit code 0.
    Completed,
    /// Cancelled (scancel).
    Cancelled,
    /// Ended any other way: FAILED, TIMEOUT, OUT_OF_MEMORY, NODE_FAIL, PREEMPTED, ...
    Failed,
}

impl TaskState {
    /// Which of hrl's run states this Slurm state means.
    pub fn class(&self) -> StateClass {
        match self.state.as_str() {
            "PENDING" | "REQUEUED" | "REQUEUE_FED" | "REQUEUE_HOLD" | "RESV_DEL_HOLD" => {
                StateClass::Queued
            }
            "RUNNING" | "CONFIGURING" | "COMPLETING" | "SUSPENDED" | "STOPPED" | "RESIZING"
            | "SIGNALING" | "STAGE_OUT" | "POWER_UP_NODE" | "UPDATE_DB" => StateClass::Running,
            "COMPLETED" => StateClass::Completed,
            "CANCELLED" => StateClass::Cancelled,
            _ => StateClass::Failed,
        }
    }

    /// `FAILED (reason NonZeroExitCode, exit code 4)`, for a run's error.
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if !self.reason.is_empty() && self.reason != "None" {
            parts.push(format!("reason {}", self.reason));
        }
        if let Some(c) = self.exit_code.filter(|&c| c != 0) {
            parts.push(format!("exit code {c}"));
        }
        if let Some(s) = self.signal.filter(|&s| s != 0) {
            parts.push(format!("signal {s}"));
        }
        if parts.is_empty() {
            self.state.clone()
        } else {
            format!("{} ({})", self.state, parts.join(", "))
        }
    }
}

/// Every array task in `squeue --json` output by (array job id, task index). A pending
/// remainder (`"array_task_string": "2-11%4"`) gives each of its indices the remainder's state.
pub fn parse_squeue(json: &str) -> Result<HashMap<(String, u32), TaskState>, ServerError> {
    let bad = |why: String| ServerError::Cluster {
        engine: "squeue".into(),
        message: format!("its --json output {why}"),
    };
    let doc: Value = serde_json::from_str(json).map_err(|e| bad(format!("is not JSON: {e}")))?;
    let jobs = doc
        .get("jobs")
        .and_then(Value::as_array)
        .ok_or_else(|| bad("has no \"jobs\" list".into()))?;
    let mut out = HashMap::new();
    for job in jobs {
        let Some(array_job) = job.get("array_job_id").and_then(number).filter(|&n| n != 0) else {
            continue; // not an array job: not one of ours
        };
        let (exit_code, signal) = exit_status(job.get("exit_code"));
        let state = TaskState {
            state: job_state(job.get("job_state")),
            reason: job
                .get("state_reason")
                .and_then(Value::as_str)
                .unwrap_or_default()
                .to_owned(),
            exit_code,
            signal,
            name: job
                .get("name")
                .and_then(Value::as_str)
                .unwrap_or_default()
                .to_owned(),
        };
        let indices = match job.get("array_task_id").and_then(number) {
            Some(i) => u32::try_from(i).into_iter().collect(),
            None => job
                .get("array_task_string")
                .and_then(Value::as_str)
                .map(parse_index_list)
                .unwrap_or_default(),
        };
        for i in indices {
            out.insert((array_job.to_string(), i), state.clone());
        }
    }
    Ok(out)
}

/// A number as Slurm writes it: `7`, or `{"set": true, "infinite": false, "number": 7}`.
fn number(v: &Value) -> Option<i64> {
    match v {
        Value::Number(n) => n.as_i64(),
        Value::Object(o) => {
            if o.get("set").and_then(Value::as_bool) == Some(false) {
                None
            } else {
                o.get("number").and_then(Value::as_i64)
            }
        }
        _ => None,
    }
}

/// `"RUNNING"` or `["RUNNING", "COMPLETING"]` (the first is the base state).
fn job_state(v: Option<&Value>) -> String {
    match v {
        Some(Value::String(s)) => s.clone(),
        Some(Value::Array(a)) => a
            .first()
            .and_then(Value::as_str)
            .unwrap_or("UNKNOWN")
            .to_owned(),
        _ => "UNKNOWN".to_owned(),
    }
}

/// (exit code, signal) from a wait status number (22.05) or
/// `{"return_code": .., "signal": {"id": ..}}` (23.02 and later).
fn exit_status(v: Option<&Value>) -> (Option<i64>, Option<i64>) {
    match v {
        Some(Value::Number(n)) => match n.as_i64() {
            Some(status) => (Some((status >> 8) & 0xff), Some(status & 0x7f)),
            None => (None, None),
        },
        Some(Value::Object(o)) => {
            let code = o.get("return_code").and_then(number);
            let signal = o
                .get("signal")
                .and_then(|s| s.get("id").or_else(|| s.get("signal_id")).and_then(number));
            (code, signal)
        }
        _ => (None, None),
    }
}

/// Indices of an `--array` list: `0-3,7,9-15:2%4` → 0 1 2 3 7 9 11 13 15.
pub fn parse_index_list(list: &str) -> Vec<u32> {
    let list = list.split('%').next().unwrap_or_default();
    let mut out = Vec::new();
    for part in list.split(',').filter(|p| !p.is_empty()) {
        let (range, step) = match part.split_once(':') {
            Some((r, s)) => (r, s.parse::<u32>().unwrap_or(1).max(1)),
            None => (part, 1),
        };
        let (a, b) = match range.split_once('-') {
            Some((a, b)) => (a.parse::<u32>(), b.parse::<u32>()),
            None => (range.parse::<u32>(), range.parse::<u32>()),
        };
        if let (Ok(a), Ok(b)) = (a, b) {
            out.extend((a..=b).step_by(step as usize));
        }
    }
    out
}

/// An `--array` list for these indices (sorted, runs of consecutive indices as ranges),
/// with `%throttle`: `[0, 1, 2, 5]`, 2 → `0-2,5%2`.
pub fn index_list(indices: &[u32], throttle: usize) -> String {
    let mut sorted = indices.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < sorted.len() {
        let start = sorted[i];
        let mut end = start;
        while i + 1 < sorted.len() && sorted[i + 1] == end + 1 {
            i += 1;
            end = sorted[i];
        }
        parts.push(if end == start {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    format!("{}%{throttle}", parts.join(","))
}

/// The Slurm commands, from `bin_dir` or the PATH.
#[derive(Debug, Clone)]
pub struct SlurmCli {
    bin_dir: Option<PathBuf>,
}

impl SlurmCli {
    /// The commands in `bin_dir`, or on the PATH when `None`.
    pub fn new(bin_dir: Option<&Path>) -> Self {
        Self {
            bin_dir: bin_dir.map(Path::to_path_buf),
        }
    }

    fn run(&self, program: &str, args: &[OsString]) -> Result<String, ServerError> {
        let exe = match &self.bin_dir {
            Some(d) => d.join(program),
            None => PathBuf::from(program),
        };
        let out = Command::new(&exe)
            .args(args)
            .output()
            .map_err(|e| ServerError::Cluster {
                engine: program.into(),
                message: format!(
                    "cannot run {}: {e} (is Slurm installed here? see batches.slurm.bin_dir)",
                    exe.display()
                ),
            })?;
        if !out.status.success() {
            return Err(ServerError::Cluster {
                engine: program.into(),
                message: format!(
                    "exited with {}: {}",
                    out.status,
                    String::from_utf8_lossy(&out.stderr).trim()
                ),
            });
        }
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    }

    /// `sbatch --parsable ARGS`: the job id.
    pub fn submit(&self, args: &[OsString]) -> Result<String, ServerError> {
        let mut all: Vec<OsString> = vec!["--parsable".into()];
        all.extend_from_slice(args);
        let out = self.run("sbatch", &all)?;
        // `--parsable` prints `JOBID` or `JOBID;CLUSTER`.
        let id = out.trim().split(';').next().unwrap_or_default().to_owned();
        if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
            return Err(ServerError::Cluster {
                engine: "sbatch".into(),
                message: format!("printed {:?}, not a job id", out.trim()),
            });
        }
        Ok(id)
    }

    /// This user's jobs in every state Slurm still remembers (finished ones for
    /// `MinJobAge`), by (array job id, task index).
    pub fn tasks(&self) -> Result<HashMap<(String, u32), TaskState>, ServerError> {
        parse_squeue(&self.run(
            "squeue",
            &["--json".into(), "--states=all".into(), "--me".into()],
        )?)
    }

    /// `scancel JOB...`.
    pub fn cancel(&self, jobs: &[String]) -> Result<(), ServerError> {
        if jobs.is_empty() {
            return Ok(());
        }
        let args: Vec<OsString> = jobs.iter().map(OsString::from).collect();
        self.run("scancel", &args).map(drop)
    }

    /// Whether a failed command is worth trying again later (the controller did not answer)
    /// rather than a refusal (a bad partition, an account it does not know).
    pub fn is_transient(err: &ServerError) -> bool {
        let ServerError::Cluster { message, .. } = err else {
            return false;
        };
        let m = message.to_ascii_lowercase();
        [
            "unable to contact",
            "timed out",
            "try again",
            "connection refused",
            "temporarily",
        ]
        .iter()
        .any(|s| m.contains(s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_lists_round_trip() {
        assert_eq!(index_list(&[5, 0, 1, 2, 2], 2), "0-2,5%2");
        assert_eq!(parse_index_list("0-2,5%2"), vec![0, 1, 2, 5]);
        assert_eq!(parse_index_list("9-15:2"), vec![9, 11, 13, 15]);
        assert_eq!(parse_index_list("7"), vec![7]);
        assert_eq!(parse_index_list(""), Vec::<u32>::new());
    }

    // Trimmed from `squeue --json --states=all` of Slurm 22.05.8 on the test cluster: two
    // tasks ran, one failed with exit code 4, the rest are pending behind the %2 throttle.
    const SQUEUE_22_05: &str = r#"{"meta": {"Slurm": {"release": "22.05.8"}}, "errors": [],
      "jobs": [
        {"job_id": 2, "array_job_id": 1, "array_task_id": 0, "array_task_string": "",
         "job_state": "COMPLETED", "state_reason": "None", "exit_code": 0, "name": "hrl-b"},
        {"job_id": 5, "array_job_id": 1, "array_task_id": 3, "array_task_string": "",
         "job_state": "FAILED", "state_reason": "NonZeroExitCode", "exit_code": 1024,
         "name": "hrl-b"},
        {"job_id": 1, "array_job_id": 1, "array_task_id": null, "array_task_string": "4-5%2",
         "job_state": "PENDING", "state_reason": "JobArrayTaskLimit", "exit_code": 0,
         "name": "hrl-b"},
        {"job_id": 9, "array_job_id": 0, "job_state": "RUNNING", "name": "not-an-array"}
      ]}"#;

    // The same shapes as Slurm 23.11 writes them.
    const SQUEUE_23_11: &str = r#"{"jobs": [
        {"job_id": 12, "array_job_id": {"set": true, "infinite": false, "number": 11},
         "array_task_id": {"set": true, "infinite": false, "number": 2},
         "job_state": ["OUT_OF_MEMORY"], "state_reason": "OutOfMemory",
         "exit_code": {"status": ["SIGNALED"], "return_code": {"set": true, "number": 0},
                       "signal": {"id": {"set": true, "number": 9}, "name": "KILL"}},
         "name": "hrl-c"},
        {"job_id": 11, "array_job_id": {"set": true, "number": 11},
         "array_task_id": {"set": false, "number": 0}, "array_task_string": "3,5",
         "job_state": ["PENDING"], "state_reason": "Priority", "name": "hrl-c"}
      ]}"#;

    #[test]
    fn squeue_json_of_22_05() {
        let t = parse_squeue(SQUEUE_22_05).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(t.len(), 4, "{t:?}");
        assert_eq!(t[&("1".into(), 0)].class(), StateClass::Completed);
        let failed = &t[&("1".into(), 3)];
        assert_eq!(failed.class(), StateClass::Failed);
        assert_eq!(
            failed.describe(),
            "FAILED (reason NonZeroExitCode, exit code 4)"
        );
        for i in [4, 5] {
            assert_eq!(t[&("1".into(), i)].class(), StateClass::Queued);
        }
    }

    #[test]
    fn squeue_json_of_23_11() {
        let t = parse_squeue(SQUEUE_23_11).unwrap_or_else(|e| panic!("{e}"));
        let oom = &t[&("11".into(), 2)];
        assert_eq!(oom.class(), StateClass::Failed);
        assert_eq!(
            oom.describe(),
            "OUT_OF_MEMORY (reason OutOfMemory, signal 9)"
        );
        assert_eq!(t[&("11".into(), 3)].class(), StateClass::Queued);
        assert_eq!(t[&("11".into(), 5)].name, "hrl-c");
        assert_eq!(t.len(), 3);
    }

    #[test]
    fn bad_squeue_output_is_a_cluster_error() {
        assert!(matches!(
            parse_squeue("Slurm is down"),
            Err(ServerError::Cluster { .. })
        ));
        assert!(matches!(
            parse_squeue("{}"),
            Err(ServerError::Cluster { .. })
        ));
    }

    #[test]
    fn transient_errors_are_told_apart() {
        let e = |m: &str| ServerError::Cluster {
            engine: "sbatch".into(),
            message: m.into(),
        };
        assert!(SlurmCli::is_transient(&e(
            "error: Unable to contact slurm controller (connect failure)"
        )));
        assert!(!SlurmCli::is_transient(&e(
            "error: invalid partition specified: gpu"
        )));
    }
}
