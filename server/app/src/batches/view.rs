//! A batch as clients see it: its state from its runs' counts, the views, the summary.

use std::collections::BTreeMap;

use hrl_agent::tasks::{TaskProgress, TaskResult};
use serde::Serialize;

use crate::store::batches::{BatchRecord, RunCounts, RunRecord, RunState};

/// The state of a batch, derived from its runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatchState {
    /// No run started.
    Queued,
    /// Some run is running, or some are done and others queued.
    Running,
    /// Every run succeeded.
    Succeeded,
    /// Every run is done, at least one failed.
    Failed,
    /// Cancelled (finished runs keep their results).
    Cancelled,
}

/// A batch's state from its run counts and cancel flag.
pub fn batch_state(counts: &RunCounts, cancel_requested: bool) -> BatchState {
    let n = |s| counts.get(&s).copied().unwrap_or(0);
    let (queued, running) = (n(RunState::Queued), n(RunState::Running));
    if queued + running > 0 {
        let started = running + n(RunState::Succeeded) + n(RunState::Failed) > 0;
        return if started {
            BatchState::Running
        } else {
            BatchState::Queued
        };
    }
    if cancel_requested || n(RunState::Cancelled) > 0 {
        BatchState::Cancelled
    } else if n(RunState::Failed) > 0 {
        BatchState::Failed
    } else {
        BatchState::Succeeded
    }
}

/// One run as a client sees it: its record and, while it runs, its latest progress.
#[derive(Debug, Clone, PartialEq)]
pub struct RunView {
    /// The stored record (without the result).
    pub record: RunRecord,
    /// The latest progress report (running runs only).
    pub progress: Option<TaskProgress>,
}

impl RunView {
    /// 0..=1: done runs 1, running ones their own estimate, queued ones 0.
    pub fn fraction(&self) -> f64 {
        if self.record.state.is_done() {
            1.0
        } else {
            self.progress
                .as_ref()
                .map_or(0.0, |p| p.fraction.clamp(0.0, 1.0))
        }
    }
}

/// A batch as a client sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchView {
    /// The stored record.
    pub record: BatchRecord,
    /// Runs per state.
    pub counts: RunCounts,
    /// Every run, in index order (empty in listings).
    pub runs: Vec<RunView>,
    /// Mean completion over runs.
    pub fraction: f64,
}

impl BatchView {
    /// The derived state.
    pub fn state(&self) -> BatchState {
        batch_state(&self.counts, self.record.cancel_requested)
    }

    /// Every run is done.
    pub fn done(&self) -> bool {
        !matches!(self.state(), BatchState::Queued | BatchState::Running)
    }

    /// Runs in all.
    pub fn total(&self) -> u64 {
        self.counts.values().sum()
    }
}

/// Mean, standard deviation and range of one metric over one task's finished runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MetricSummary {
    /// Task name.
    pub task: String,
    /// Metric name.
    pub metric: String,
    /// Runs that reported it.
    pub runs: u32,
    /// Mean.
    pub mean: f64,
    /// Population standard deviation (ddof 0, as the paper table; 0 for one run).
    pub std: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

/// Per task and metric summaries, sorted by task then metric.
pub fn summarise(results: &[TaskResult]) -> Vec<MetricSummary> {
    let mut by: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    for r in results {
        for (metric, v) in &r.metrics {
            by.entry((r.task.as_str().to_owned(), metric.clone()))
                .or_default()
                .push(*v);
        }
    }
    by.into_iter()
        .map(|((task, metric), vs)| {
            // Never empty: each entry holds at least the value that created it.
            let (mean, std) = hrl_agent::tasks::mean_std(&vs).unwrap_or((0.0, 0.0));
            MetricSummary {
                task,
                metric,
                runs: u32::try_from(vs.len()).unwrap_or(u32::MAX),
                mean,
                std,
                min: vs.iter().copied().fold(f64::INFINITY, f64::min),
                max: vs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            }
        })
        .collect()
}

/// The results of a batch's finished runs.
#[derive(Debug, Clone)]
pub struct BatchResults {
    /// The batch now (without its runs).
    pub batch: BatchView,
    /// (record with its result JSON, parsed result) of every SUCCEEDED run, index order.
    pub runs: Vec<(RunRecord, TaskResult)>,
    /// Per task and metric.
    pub summary: Vec<MetricSummary>,
    /// The paper table, text.
    pub table_text: String,
    /// The paper table, CSV.
    pub table_csv: String,
    /// One CSV row per run.
    pub runs_csv: String,
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrl_agent::tasks::TaskName;

    fn counts(q: u64, r: u64, s: u64, f: u64, c: u64) -> RunCounts {
        RunState::ALL.into_iter().zip([q, r, s, f, c]).collect()
    }

    #[test]
    fn state_from_counts() {
        assert_eq!(
            batch_state(&counts(2, 0, 0, 0, 0), false),
            BatchState::Queued
        );
        assert_eq!(
            batch_state(&counts(1, 0, 1, 0, 0), false),
            BatchState::Running
        );
        assert_eq!(
            batch_state(&counts(0, 1, 0, 0, 0), false),
            BatchState::Running
        );
        assert_eq!(
            batch_state(&counts(0, 0, 2, 0, 0), false),
            BatchState::Succeeded
        );
        assert_eq!(
            batch_state(&counts(0, 0, 1, 1, 0), false),
            BatchState::Failed
        );
        assert_eq!(
            batch_state(&counts(0, 0, 1, 0, 1), true),
            BatchState::Cancelled
        );
        // A cancel with a run still stopping is not done yet.
        assert_eq!(
            batch_state(&counts(0, 1, 1, 0, 1), true),
            BatchState::Running
        );
    }

    #[test]
    fn summaries() {
        let r = |v: f64| TaskResult {
            task: TaskName::FreeSpace,
            seed: 0,
            metrics: [("normalised_distance".to_owned(), v)]
                .into_iter()
                .collect(),
            curve: vec![],
            graph: None,
            trajectory: vec![],
            env_steps: 1,
            falls: 0,
            wall_secs: 0.0,
        };
        let s = summarise(&[r(1.0), r(3.0)]);
        assert_eq!(s.len(), 1);
        assert_eq!(
            (s[0].runs, s[0].mean, s[0].min, s[0].max),
            (2, 2.0, 1.0, 3.0)
        );
        // Population standard deviation (ddof 0), as the paper table's.
        assert!((s[0].std - 1.0).abs() < 1e-12);
        assert_eq!(summarise(&[r(5.0)])[0].std, 0.0);
    }
}
