//! The paper's table beside ours ([`ResultsTable`]), one CSV row per run ([`results_csv`]),
//! and sample-efficiency curves as CSV ([`curves_csv`]) and SVG ([`curves_svg`]).
//!
//! Means and standard deviations are over runs (seeds); the standard deviation is the
//! population one (ddof 0, numpy's default), as free_space reports it. The paper does not say
//! which it used.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write;

use serde::{Deserialize, Serialize};

use crate::drawing::curves::csv_field;
use crate::drawing::svg::line_chart_svg;
use crate::tasks::name::TaskName;
use crate::tasks::report::TaskResult;

/// The paper's numbers (mean, std over 10 runs) for a task's metric, where it reports one.
pub fn paper_value(task: TaskName, metric: &str) -> Option<(f64, f64)> {
    match (task, metric) {
        (TaskName::CrossRandom, "explore_steps") => Some((20704.8, 6043.8)),
        (TaskName::SkullRandom, "explore_steps") => Some((30846.8, 560.7)),
        (TaskName::Complex, "explore_steps") => Some((95830.6, 15830.6)),
        (TaskName::CrossRandom, "goal_steps") => Some((208.8, 16.9)),
        (TaskName::SkullRandom, "goal_steps") => Some((229.6, 37.9)),
        (TaskName::Complex, "goal_steps") => Some((991.8, 152.7)),
        (TaskName::FreeSpace, "normalised_distance") => Some((0.49, 0.17)),
        _ => None,
    }
}

/// The metrics the table shows for a task, in order.
fn table_metrics(task: TaskName) -> &'static [&'static str] {
    match task {
        TaskName::FreeSpace => &["normalised_distance", "success_rate"],
        TaskName::Waypoints => &["waypoints_reached", "explore_steps", "first_lap_steps"],
        TaskName::CrossFixed => &["explore_steps", "success_rate", "success_steps"],
        TaskName::CrossRandom | TaskName::Maze => &[
            "explore_steps",
            "goal_steps",
            "success_rate",
            "path_efficiency",
        ],
        TaskName::SkullRandom | TaskName::Complex => &[
            "explore_steps",
            "goal_steps",
            "success_rate",
            "path_efficiency",
            "explore_steps_per_m2",
        ],
        TaskName::AntmazeUmaze | TaskName::AntmazeMedium | TaskName::AntmazeLarge => &[
            "explore_steps",
            "goal_steps",
            "success_rate",
            "d4rl_success_rate",
            "d4rl_steps",
            "path_efficiency",
        ],
    }
}

/// One line of the table: a task's metric over its runs, beside the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TableRow {
    /// The task.
    pub task: TaskName,
    /// The metric's name in [`TaskResult::metrics`].
    pub metric: String,
    /// Runs of the task.
    pub runs: usize,
    /// Runs that have the metric (e.g. `goal_steps` needs at least one goal reached).
    pub with_metric: usize,
    /// Mean over the runs that have it (`None` when none has).
    pub mean: Option<f64>,
    /// Population standard deviation over those runs.
    pub std: Option<f64>,
    /// The paper's mean and standard deviation, where it reports them.
    pub paper: Option<(f64, f64)>,
}

/// The paper's table (explore steps and goal steps for cross, skull and complex; free space's
/// normalised distance) with ours beside it, plus rows for the other tasks present.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultsTable {
    /// The rows, tasks in [`TaskName::all`] order.
    pub rows: Vec<TableRow>,
}

/// Mean and population standard deviation (ddof 0) of `v`; `None` when it is empty. The one
/// convention of every table and summary (the paper's table, batch summaries, task metrics).
pub fn mean_std(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    Some((mean, var.sqrt()))
}

/// One decimal from 10 up, two below: the paper's own precision (20704.8, 16.9, 0.49).
fn fmt_num(v: f64) -> String {
    if v.abs() >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

fn fmt_pair(m: Option<f64>, s: Option<f64>) -> String {
    match (m, s) {
        (Some(m), Some(s)) => format!("{} ({})", fmt_num(m), fmt_num(s)),
        _ => "-".into(),
    }
}

impl ResultsTable {
    /// Groups `results` by task and summarises each task's metrics over its runs. The paper's
    /// rows (cross_random, skull_random, complex explore and goal steps) are there even
    /// without runs, so the table always shows what is to be met.
    pub fn from_results(results: &[TaskResult]) -> Self {
        let mut by_task: BTreeMap<TaskName, Vec<&TaskResult>> = BTreeMap::new();
        for r in results {
            by_task.entry(r.task).or_default().push(r);
        }
        let mut rows = Vec::new();
        for &task in TaskName::all() {
            let runs = by_task.get(&task).map(Vec::as_slice).unwrap_or(&[]);
            let paper_task = matches!(
                task,
                TaskName::CrossRandom | TaskName::SkullRandom | TaskName::Complex
            );
            if runs.is_empty() && !paper_task {
                continue;
            }
            for &metric in table_metrics(task) {
                let values: Vec<f64> = runs
                    .iter()
                    .filter_map(|r| r.metrics.get(metric).copied())
                    .filter(|v| v.is_finite())
                    .collect();
                let paper = paper_value(task, metric);
                if runs.is_empty() && paper.is_none() {
                    continue;
                }
                let ms = mean_std(&values);
                rows.push(TableRow {
                    task,
                    metric: metric.to_owned(),
                    runs: runs.len(),
                    with_metric: values.len(),
                    mean: ms.map(|m| m.0),
                    std: ms.map(|m| m.1),
                    paper,
                });
            }
        }
        Self { rows }
    }

    /// An aligned text table: task, metric, runs, ours mean (std), paper mean (std), and
    /// ours / paper.
    pub fn to_text(&self) -> String {
        let header = [
            "task".to_owned(),
            "metric".to_owned(),
            "runs".to_owned(),
            "ours mean (std)".to_owned(),
            "paper mean (std)".to_owned(),
            "ours/paper".to_owned(),
        ];
        let mut lines: Vec<[String; 6]> = vec![header];
        for r in &self.rows {
            let runs = if r.with_metric == r.runs {
                r.runs.to_string()
            } else {
                format!("{}/{}", r.with_metric, r.runs)
            };
            let ratio = match (r.mean, r.paper) {
                (Some(m), Some((p, _))) if p != 0.0 => format!("{:.2}", m / p),
                _ => "-".into(),
            };
            lines.push([
                r.task.as_str().to_owned(),
                r.metric.clone(),
                runs,
                fmt_pair(r.mean, r.std),
                fmt_pair(r.paper.map(|p| p.0), r.paper.map(|p| p.1)),
                ratio,
            ]);
        }
        let mut widths = [0usize; 6];
        for l in &lines {
            for (w, c) in widths.iter_mut().zip(l) {
                *w = (*w).max(c.chars().count());
            }
        }
        let mut s = String::new();
        for (i, l) in lines.iter().enumerate() {
            let mut line = String::new();
            for (k, (c, w)) in l.iter().zip(widths).enumerate() {
                // Text columns left-aligned, numbers right-aligned.
                if k < 2 {
                    let _ = write!(line, "{c:<w$}  ");
                } else {
                    let _ = write!(line, "{c:>w$}  ");
                }
            }
            let _ = writeln!(s, "{}", line.trim_end());
            if i == 0 {
                let total: usize = widths.iter().sum::<usize>() + 2 * (widths.len() - 1);
                let _ = writeln!(s, "{}", "-".repeat(total));
            }
        }
        s
    }

    /// `task,metric,runs,with_metric,mean,std,paper_mean,paper_std`, empty cells where there
    /// is no value.
    pub fn to_csv(&self) -> String {
        let opt = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_default();
        let mut s = String::from("task,metric,runs,with_metric,mean,std,paper_mean,paper_std\n");
        for r in &self.rows {
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{}",
                r.task,
                csv_field(&r.metric),
                r.runs,
                r.with_metric,
                opt(r.mean),
                opt(r.std),
                opt(r.paper.map(|p| p.0)),
                opt(r.paper.map(|p| p.1))
            );
        }
        s
    }
}

/// One row per run: `task,seed,env_steps,falls,wall_secs`, then every metric any run has
/// (sorted by name; empty where a run lacks it).
pub fn results_csv(results: &[TaskResult]) -> String {
    let names: BTreeSet<&str> = results
        .iter()
        .flat_map(|r| r.metrics.keys().map(String::as_str))
        .collect();
    let mut s = String::from("task,seed,env_steps,falls,wall_secs");
    for n in &names {
        s.push(',');
        s.push_str(&csv_field(n));
    }
    s.push('\n');
    for r in results {
        let _ = write!(
            s,
            "{},{},{},{},{}",
            r.task, r.seed, r.env_steps, r.falls, r.wall_secs
        );
        for n in &names {
            s.push(',');
            if let Some(v) = r.metrics.get(*n) {
                let _ = write!(s, "{v}");
            }
        }
        s.push('\n');
    }
    s
}

/// Every curve point: `task,seed,env_steps,value`.
pub fn curves_csv(results: &[TaskResult]) -> String {
    let mut s = String::from("task,seed,env_steps,value\n");
    for r in results {
        for p in &r.curve {
            let _ = writeln!(s, "{},{},{},{}", r.task, r.seed, p.env_steps, p.value);
        }
    }
    s
}

/// A run's curve as a step function: the value of its last point at or before `x` (0 before
/// the first point); after its last point a run keeps its final value.
fn value_at(r: &TaskResult, x: f64) -> f64 {
    r.curve
        .iter()
        .take_while(|p| p.env_steps as f64 <= x)
        .last()
        .map_or(0.0, |p| p.value)
}

/// The mean over `runs` of their step-function curves at `points` evenly spaced step counts
/// from 0 to the longest run.
pub fn mean_curve(runs: &[&TaskResult], points: usize) -> Vec<(f64, f64)> {
    let x_max = runs
        .iter()
        .flat_map(|r| r.curve.iter().map(|p| p.env_steps))
        .chain(runs.iter().map(|r| r.env_steps))
        .max()
        .unwrap_or(0) as f64;
    if runs.is_empty() {
        return Vec::new();
    }
    let points = points.max(2);
    (0..points)
        .map(|i| {
            let x = x_max * i as f64 / (points - 1) as f64;
            let y = runs.iter().map(|r| value_at(r, x)).sum::<f64>() / runs.len() as f64;
            (x, y)
        })
        .collect()
}

/// An SVG chart of `task`'s curves in `results`: one line per seed and their mean.
pub fn curves_svg(task: TaskName, results: &[TaskResult]) -> String {
    let runs: Vec<&TaskResult> = results.iter().filter(|r| r.task == task).collect();
    let mut series: Vec<(String, Vec<(f64, f64)>)> = runs
        .iter()
        .map(|r| {
            // Steps: each value holds until the next point.
            let mut pts = Vec::with_capacity(2 * r.curve.len() + 1);
            let mut last: Option<f64> = None;
            for p in &r.curve {
                let x = p.env_steps as f64;
                if let Some(y) = last {
                    pts.push((x, y));
                }
                pts.push((x, p.value));
                last = Some(p.value);
            }
            if let Some(y) = last {
                pts.push((r.env_steps as f64, y));
            }
            (format!("seed {}", r.seed), pts)
        })
        .collect();
    if runs.len() > 1 {
        series.push((format!("mean of {}", runs.len()), mean_curve(&runs, 200)));
    }
    let y_label = match task {
        TaskName::Waypoints => "waypoints reached",
        _ => "success rate",
    };
    line_chart_svg(
        &format!("{task}: {y_label} against environment steps"),
        "environment steps",
        y_label,
        &series,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::report::CurvePoint;

    fn result(task: TaskName, seed: u64, metrics: &[(&str, f64)]) -> TaskResult {
        TaskResult {
            task,
            seed,
            metrics: metrics.iter().map(|(k, v)| ((*k).to_owned(), *v)).collect(),
            curve: vec![
                CurvePoint {
                    env_steps: 0,
                    value: 0.0,
                },
                CurvePoint {
                    env_steps: 100 * (seed + 1),
                    value: 1.0,
                },
            ],
            graph: None,
            trajectory: Vec::new(),
            env_steps: 100 * (seed + 1),
            falls: 0,
            wall_secs: 0.5,
        }
    }

    #[test]
    fn table_shows_paper_and_our_means() {
        let results = vec![
            result(
                TaskName::CrossRandom,
                0,
                &[("explore_steps", 10000.0), ("goal_steps", 200.0)],
            ),
            result(
                TaskName::CrossRandom,
                1,
                &[("explore_steps", 14000.0), ("goal_steps", 300.0)],
            ),
            result(TaskName::FreeSpace, 0, &[("normalised_distance", 0.4)]),
        ];
        let t = ResultsTable::from_results(&results);
        let text = t.to_text();
        for paper in [
            "20704.8 (6043.8)",
            "30846.8 (560.7)",
            "95830.6 (15830.6)",
            "208.8 (16.9)",
            "229.6 (37.9)",
            "991.8 (152.7)",
            "0.49 (0.17)",
        ] {
            assert!(text.contains(paper), "missing {paper} in\n{text}");
        }
        // Ours: mean (population std) over the two cross seeds.
        assert!(text.contains("12000.0 (2000.0)"), "{text}");
        assert!(text.contains("250.0 (50.0)"), "{text}");
        assert!(text.contains("0.40 (0.00)"), "{text}");
        let row = t
            .rows
            .iter()
            .find(|r| r.task == TaskName::CrossRandom && r.metric == "goal_steps")
            .expect("row");
        assert_eq!((row.runs, row.with_metric), (2, 2));
        // Skull and complex rows are shown with no runs.
        let skull = t
            .rows
            .iter()
            .find(|r| r.task == TaskName::SkullRandom && r.metric == "explore_steps")
            .expect("skull row");
        assert_eq!((skull.runs, skull.mean), (0, None));
        // Waypoints had no run and has no paper number: no row.
        assert!(t.rows.iter().all(|r| r.task != TaskName::Waypoints));
        let csv = t.to_csv();
        assert!(csv.contains("cross_random,explore_steps,2,2,12000,2000,20704.8,6043.8"));
        // Every text line after the header rule has the same column structure.
        assert!(text.lines().nth(1).expect("rule").starts_with("---"));
    }

    #[test]
    fn runs_csv_has_a_column_per_metric() {
        let results = vec![
            result(TaskName::CrossRandom, 3, &[("explore_steps", 1.5)]),
            result(TaskName::Complex, 4, &[("goal_steps", 2.0)]),
        ];
        let csv = results_csv(&results);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "task,seed,env_steps,falls,wall_secs,explore_steps,goal_steps"
        );
        assert_eq!(lines[1], "cross_random,3,400,0,0.5,1.5,");
        assert_eq!(lines[2], "complex,4,500,0,0.5,,2");
        let c = curves_csv(&results);
        assert_eq!(c.lines().count(), 5);
    }

    #[test]
    fn mean_curve_is_the_mean_of_step_functions() {
        let a = result(TaskName::CrossFixed, 0, &[]); // 1.0 from step 100
        let b = result(TaskName::CrossFixed, 2, &[]); // 1.0 from step 300
        let m = mean_curve(&[&a, &b], 4); // x = 0, 100, 200, 300
        assert_eq!(
            m,
            vec![(0.0, 0.0), (100.0, 0.5), (200.0, 0.5), (300.0, 1.0)]
        );
        let svg = curves_svg(TaskName::CrossFixed, &[a, b]);
        assert_eq!(svg.matches("<polyline").count(), 3);
        crate::drawing::svg::check_tags(&svg).expect("well formed");
    }
}
