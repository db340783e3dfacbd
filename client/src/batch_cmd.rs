//! `hrl batch ...` and `hrl experiment run ...`: experiment batches (ExperimentService).
//!
//! ```text
//! hrl batch submit FILE [--watch] | watch ID | results ID [--csv FILE] | list | show ID | cancel ID
//! hrl experiment run TASK [--seeds N] [--library ID] [--csv FILE] [--override KEY=VALUE ...]
//! ```
//! `experiment run` submits a one-task grid batch, watches it and prints its results.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::{Args, Subcommand};
use hrl_client::{Client, batch_state_name, json, proto, run_state_name};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde_json::{Map, Value, json};

use crate::table::{Align, Table};

/// `hrl batch ...`.
#[derive(Debug, Subcommand)]
pub enum BatchCommand {
    /// Submit a batch spec; prints the batch id (with --watch: waits with a progress bar on
    /// stderr, prints the results, and exits non-zero unless every run SUCCEEDED).
    Submit {
        /// Batch spec, JSON: {"name", "library", "runs": [...], "grid": {...}} (`-` reads stdin).
        file: String,
        /// Follow the batch until it is done, then print its results.
        #[arg(long)]
        watch: bool,
    },
    /// Follow a batch until it is done (progress bar on stderr); exits non-zero unless every
    /// run SUCCEEDED.
    Watch {
        /// Batch id (batch-...).
        id: String,
    },
    /// The results of a batch's finished runs: per task mean and std of every metric, and the
    /// paper table.
    Results {
        /// Batch id (batch-...).
        id: String,
        /// Also write one CSV row per finished run (task, seed, metrics...) to FILE.
        #[arg(long, value_name = "FILE")]
        csv: Option<PathBuf>,
    },
    /// List every batch, oldest first.
    List,
    /// Show one batch and its runs.
    Show {
        /// Batch id (batch-...).
        id: String,
    },
    /// Cancel a batch (queued runs at once, running ones at their next progress report) and
    /// wait until it has stopped.
    Cancel {
        /// Batch id (batch-...).
        id: String,
        /// Return right after the request instead of waiting for the running runs to stop.
        #[arg(long)]
        no_wait: bool,
    },
    /// Delete a finished batch with its runs and results.
    Delete {
        /// Batch id (batch-...).
        id: String,
    },
}

/// `hrl experiment ...`.
#[derive(Debug, Subcommand)]
pub enum ExperimentCommand {
    /// Run one of the paper's tasks over seeds 0..N as a batch, watch it, print the results.
    Run(ExperimentRunArgs),
}

/// `hrl experiment run`.
#[derive(Debug, Args)]
pub struct ExperimentRunArgs {
    /// Task: free_space, waypoints, cross_fixed, cross_random, skull_random, complex or maze.
    task: String,
    /// Seeds 0..N, one run each.
    #[arg(long, default_value_t = 1)]
    seeds: u64,
    /// Library id (lib-...) or name; default: the newest usable library with the task's gear.
    #[arg(long)]
    library: Option<String>,
    /// Also write one CSV row per run (task, seed, metrics...) to FILE.
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
    /// Task config override KEY=VALUE (repeatable); VALUE is JSON when it parses (numbers,
    /// lists, objects), else a string; a dotted KEY (a.b=1) sets a nested field.
    #[arg(long = "override", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
}

/// Parses `--override KEY=VALUE` flags into an overrides object.
pub fn parse_overrides(flags: &[String]) -> anyhow::Result<Map<String, Value>> {
    let mut out = Map::new();
    for flag in flags {
        let Some((key, raw)) = flag.split_once('=') else {
            bail!("--override {flag}: expected KEY=VALUE, e.g. episodes=3");
        };
        let key = key.trim();
        if key.is_empty() || key.split('.').any(str::is_empty) {
            bail!("--override {flag}: the key is empty");
        }
        let value = serde_json::from_str::<Value>(raw).unwrap_or_else(|_| Value::from(raw));
        let parts: Vec<&str> = key.split('.').collect();
        let mut obj = &mut out;
        for p in &parts[..parts.len() - 1] {
            let entry = obj
                .entry((*p).to_owned())
                .or_insert_with(|| Value::Object(Map::new()));
            obj = match entry {
                Value::Object(m) => m,
                _ => bail!("--override {flag}: {p} is already set to a non-object value"),
            };
        }
        obj.insert(parts[parts.len() - 1].to_owned(), value);
    }
    Ok(out)
}

/// The spec `hrl experiment run` submits.
pub fn experiment_spec(args: &ExperimentRunArgs) -> anyhow::Result<Value> {
    if args.seeds == 0 {
        bail!("--seeds 0: give at least one seed");
    }
    let overrides = parse_overrides(&args.overrides)?;
    let mut spec = json!({
        "name": format!("experiment {}", args.task),
        "grid": {
            "tasks": [args.task],
            "seeds": args.seeds,
            "overrides": if overrides.is_empty() { vec![] } else { vec![Value::Object(overrides)] },
        },
    });
    if let Some(lib) = &args.library {
        spec["library"] = Value::from(lib.clone());
    }
    Ok(spec)
}

fn counts_json(c: Option<&proto::RunCounts>) -> Value {
    let c = c.copied().unwrap_or_default();
    json!({
        "queued": c.queued,
        "running": c.running,
        "succeeded": c.succeeded,
        "failed": c.failed,
        "cancelled": c.cancelled,
        "total": c.total,
    })
}

/// A batch as JSON; `state` is `QUEUED`, `RUNNING`, `SUCCEEDED`, `FAILED` or `CANCELLED`.
pub fn batch_json(b: &proto::Batch) -> Value {
    json!({
        "id": b.id,
        "name": b.name,
        "display_name": b.display_name,
        "state": batch_state_name(b),
        "done": b.done,
        "counts": counts_json(b.counts.as_ref()),
        "fraction": b.fraction,
        "cancel_requested": b.cancel_requested,
        "create_time": json::timestamp(b.create_time.as_ref()),
        "update_time": json::timestamp(b.update_time.as_ref()),
        "notes": b.notes,
        "spec_json": b.spec_json,
        "runs": b.runs.iter().map(|r| json!({
            "index": r.index,
            "task": r.task,
            "seed": r.seed,
            "overrides": serde_json::from_str::<Value>(&r.overrides_json).unwrap_or(Value::Null),
            "library_id": r.library_id,
            "state": run_state_name(r.state),
            "fraction": r.fraction,
            "phase": r.phase,
            "env_steps": r.env_steps,
            "counters": r.counters,
            "error": r.error,
            "attempts": r.attempts,
            "start_time": json::timestamp(r.start_time.as_ref()),
            "finish_time": json::timestamp(r.finish_time.as_ref()),
            "wall_secs": r.wall_secs,
        })).collect::<Vec<_>>(),
    })
}

/// Batch results as JSON.
pub fn results_json(r: &proto::BatchResults) -> Value {
    json!({
        "batch_id": r.batch_id,
        "batch": r.batch.as_ref().map(batch_json),
        "runs": r.runs.iter().map(|x| json!({
            "index": x.index,
            "task": x.task,
            "seed": x.seed,
            "metrics": x.metrics,
            "env_steps": x.env_steps,
            "falls": x.falls,
            "wall_secs": x.wall_secs,
        })).collect::<Vec<_>>(),
        "summary": r.summary.iter().map(|s| json!({
            "task": s.task,
            "metric": s.metric,
            "runs": s.runs,
            "mean": s.mean,
            "std": s.std,
            "min": s.min,
            "max": s.max,
        })).collect::<Vec<_>>(),
        "table_text": r.table_text,
        "table_csv": r.table_csv,
        "runs_csv": r.runs_csv,
    })
}

fn counts_line(c: Option<&proto::RunCounts>) -> String {
    let c = c.copied().unwrap_or_default();
    format!(
        "{}/{} done: {} succeeded, {} failed, {} cancelled; {} running, {} queued",
        c.succeeded + c.failed + c.cancelled,
        c.total,
        c.succeeded,
        c.failed,
        c.cancelled,
        c.running,
        c.queued
    )
}

/// indicatif bars fed with batch snapshots: one for the whole batch (runs' completion), one per
/// running run. Drawn on stderr, and only when it is a terminal.
pub struct BatchBar {
    multi: MultiProgress,
    total: Option<ProgressBar>,
    runs: Vec<(u32, ProgressBar)>,
}

fn style(template: &str) -> ProgressStyle {
    ProgressStyle::with_template(template)
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ")
}

/// Bar resolution: positions are fractions × this.
const STEPS: u64 = 1000;

impl BatchBar {
    /// No bars until the first snapshot.
    pub fn new() -> Self {
        Self {
            multi: MultiProgress::with_draw_target(ProgressDrawTarget::stderr()),
            total: None,
            runs: Vec::new(),
        }
    }

    /// Shows a snapshot.
    pub fn update(&mut self, b: &proto::Batch) {
        let total = self.total.get_or_insert_with(|| {
            let bar = self.multi.add(ProgressBar::new(STEPS));
            bar.set_style(style("{prefix:<9} [{bar:30}] {percent:>3}% {wide_msg}"));
            bar
        });
        total.set_prefix(batch_state_name(b));
        total.set_position((b.fraction.clamp(0.0, 1.0) * STEPS as f64) as u64);
        total.set_message(counts_line(b.counts.as_ref()));
        let running: Vec<&proto::BatchRun> = b
            .runs
            .iter()
            .filter(|r| r.state == proto::RunState::Running as i32)
            .collect();
        // Bars of runs that stopped running go.
        self.runs.retain(|(i, bar)| {
            let keep = running.iter().any(|r| r.index == *i);
            if !keep {
                bar.finish_and_clear();
            }
            keep
        });
        for r in running {
            let bar = match self.runs.iter().find(|(i, _)| *i == r.index) {
                Some((_, bar)) => bar.clone(),
                None => {
                    let bar = self.multi.add(ProgressBar::new(STEPS));
                    bar.set_style(style("  {prefix:<24} [{bar:30}] {percent:>3}% {wide_msg}"));
                    bar.set_prefix(format!("#{} {} seed {}", r.index, r.task, r.seed));
                    self.runs.push((r.index, bar.clone()));
                    bar
                }
            };
            bar.set_position((r.fraction.clamp(0.0, 1.0) * STEPS as f64) as u64);
            bar.set_message(format!("{} {} steps", r.phase, r.env_steps));
        }
    }

    /// Leaves the final state on screen.
    pub fn finish(&mut self, b: &proto::Batch) {
        self.update(b);
        for (_, bar) in self.runs.drain(..) {
            bar.finish_and_clear();
        }
        if let Some(t) = &self.total {
            t.abandon();
        }
    }
}

fn read_file(source: &str) -> anyhow::Result<String> {
    if source == "-" {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut std::io::stdin(), &mut s)
            .context("batch spec -: cannot read stdin")?;
        Ok(s)
    } else {
        std::fs::read_to_string(source).with_context(|| format!("{source}: cannot read"))
    }
}

fn write_csv(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("--csv {}: cannot write", path.display()))
}

fn print_batch(b: &proto::Batch) {
    outln!("batch       {}", b.id);
    if !b.display_name.is_empty() {
        outln!(
            "name        {}",
            crate::table::escape_controls(&b.display_name)
        );
    }
    outln!("state       {}", batch_state_name(b));
    outln!("runs        {}", counts_line(b.counts.as_ref()));
    outln!("progress    {:.1}%", b.fraction * 100.0);
    for n in &b.notes {
        outln!("note        {}", crate::table::escape_controls(n));
    }
    if b.runs.is_empty() {
        return;
    }
    let mut t = Table::new(
        &[
            "RUN", "TASK", "SEED", "STATE", "DONE", "STEPS", "ATTEMPTS", "LIBRARY", "ERROR",
        ],
        &[
            Align::Right,
            Align::Left,
            Align::Right,
            Align::Left,
            Align::Right,
            Align::Right,
            Align::Right,
        ],
    );
    for r in &b.runs {
        t.row(vec![
            r.index.to_string(),
            r.task.clone(),
            r.seed.to_string(),
            run_state_name(r.state).to_owned(),
            format!("{:.0}%", r.fraction * 100.0),
            r.env_steps.to_string(),
            r.attempts.to_string(),
            r.library_id.clone(),
            r.error.clone(),
        ]);
    }
    out!("{}", t.render());
}

fn print_results(r: &proto::BatchResults) {
    if let Some(b) = &r.batch {
        outln!(
            "batch {} {}: {}",
            r.batch_id,
            batch_state_name(b),
            counts_line(b.counts.as_ref())
        );
    }
    if r.runs.is_empty() {
        outln!("no finished runs yet");
        return;
    }
    let mut t = Table::new(
        &["TASK", "METRIC", "RUNS", "MEAN", "STD", "MIN", "MAX"],
        &[
            Align::Left,
            Align::Left,
            Align::Right,
            Align::Right,
            Align::Right,
            Align::Right,
            Align::Right,
        ],
    );
    for s in &r.summary {
        t.row(vec![
            s.task.clone(),
            s.metric.clone(),
            s.runs.to_string(),
            format!("{:.4}", s.mean),
            format!("{:.4}", s.std),
            format!("{:.4}", s.min),
            format!("{:.4}", s.max),
        ]);
    }
    out!("{}", t.render());
    if !r.table_text.trim().is_empty() && r.table_text != t.render() {
        outln!();
        out!("{}", r.table_text);
        if !r.table_text.ends_with('\n') {
            outln!();
        }
    }
}

/// Watches to the end with a bar on stderr; returns the final batch.
async fn watch(client: &Client, id: &str) -> anyhow::Result<proto::Batch> {
    let mut bar = BatchBar::new();
    let b = client
        .wait_batch(id, |b| bar.update(b))
        .await
        .with_context(|| format!("watching batch {id}"))?;
    bar.finish(&b);
    Ok(b)
}

fn exit_for(b: &proto::Batch) -> ExitCode {
    if b.state == proto::BatchState::Succeeded as i32 {
        ExitCode::SUCCESS
    } else {
        eprintln!(
            "error: batch {} {}: {}",
            b.id,
            batch_state_name(b),
            counts_line(b.counts.as_ref())
        );
        for r in &b.runs {
            if r.state == proto::RunState::Failed as i32 {
                eprintln!(
                    "  run {} ({} seed {}): {}",
                    r.index, r.task, r.seed, r.error
                );
            }
        }
        ExitCode::FAILURE
    }
}

/// Watches a batch, then prints (or, with `--json`, emits) its final state and results.
async fn watch_and_report(
    client: &Client,
    id: &str,
    csv: Option<&Path>,
    as_json: bool,
) -> anyhow::Result<ExitCode> {
    let b = watch(client, id).await?;
    let r = client.batch_results(id, false).await?;
    if let Some(path) = csv {
        write_csv(path, &r.runs_csv)?;
    }
    if as_json {
        crate::print_json(&json!({ "batch": batch_json(&b), "results": results_json(&r) }));
    } else {
        print_results(&r);
    }
    Ok(exit_for(&b))
}

/// Runs `hrl batch ...`.
pub async fn batch_command(
    client: &Client,
    cmd: BatchCommand,
    as_json: bool,
) -> anyhow::Result<ExitCode> {
    match cmd {
        BatchCommand::Submit { file, watch } => {
            let text = read_file(&file)?;
            let b = client
                .submit_batch(&text)
                .await
                .with_context(|| format!("batch spec {file}"))?;
            if watch {
                if !as_json {
                    eprintln!("batch {}", b.id);
                }
                return watch_and_report(client, &b.id, None, as_json).await;
            }
            if as_json {
                crate::print_json(&batch_json(&b));
            } else {
                outln!("{}", b.id);
            }
        }
        BatchCommand::Watch { id } => {
            let b = watch(client, &id).await?;
            if as_json {
                crate::print_json(&batch_json(&b));
            } else {
                print_batch(&b);
            }
            return Ok(exit_for(&b));
        }
        BatchCommand::Results { id, csv } => {
            let r = client.batch_results(&id, false).await?;
            if let Some(path) = &csv {
                write_csv(path, &r.runs_csv)?;
            }
            if as_json {
                crate::print_json(&results_json(&r));
            } else {
                print_results(&r);
            }
        }
        BatchCommand::List => {
            let list = client.list_batches().await?;
            if as_json {
                let list: Vec<Value> = list.iter().map(batch_json).collect();
                crate::print_json(&json!({ "batches": list }));
            } else if list.is_empty() {
                outln!("no batches");
            } else {
                let mut t = Table::new(
                    &["ID", "NAME", "STATE", "RUNS", "DONE", "FAILED", "CREATED"],
                    &[
                        Align::Left,
                        Align::Left,
                        Align::Left,
                        Align::Right,
                        Align::Right,
                        Align::Right,
                    ],
                );
                for b in &list {
                    let c = b.counts.unwrap_or_default();
                    t.row(vec![
                        b.id.clone(),
                        b.display_name.clone(),
                        batch_state_name(b).to_owned(),
                        c.total.to_string(),
                        format!("{:.0}%", b.fraction * 100.0),
                        c.failed.to_string(),
                        b.create_time
                            .as_ref()
                            .map(json::rfc3339)
                            .unwrap_or_default(),
                    ]);
                }
                out!("{}", t.render());
            }
        }
        BatchCommand::Show { id } => {
            let b = client.get_batch(&id).await?;
            if as_json {
                crate::print_json(&batch_json(&b));
            } else {
                print_batch(&b);
            }
        }
        BatchCommand::Cancel { id, no_wait } => {
            let mut b = client.cancel_batch(&id).await?;
            if !no_wait && !b.done {
                b = client
                    .wait_batch(&id, |_| {})
                    .await
                    .with_context(|| format!("waiting for batch {id} to stop"))?;
            }
            if as_json {
                crate::print_json(&batch_json(&b));
            } else {
                outln!("{} {}", b.id, batch_state_name(&b));
            }
        }
        BatchCommand::Delete { id } => {
            client.delete_batch(&id).await?;
            if as_json {
                crate::print_json(&serde_json::json!({ "id": id, "deleted": true }));
            } else {
                outln!("{id} deleted");
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs `hrl experiment ...`.
pub async fn experiment_command(
    client: &Client,
    cmd: ExperimentCommand,
    as_json: bool,
) -> anyhow::Result<ExitCode> {
    match cmd {
        ExperimentCommand::Run(args) => {
            let spec = experiment_spec(&args)?;
            let b = client
                .submit_batch(&spec.to_string())
                .await
                .with_context(|| format!("experiment {}", args.task))?;
            if !as_json {
                eprintln!("batch {} ({} runs)", b.id, b.counts.map_or(0, |c| c.total));
            }
            watch_and_report(client, &b.id, args.csv.as_deref(), as_json).await
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_parse_json_strings_and_nesting() {
        let flags = [
            "episodes=3".to_owned(),
            "sampler=exhaustive".to_owned(),
            "map=[\"111\",\"1r1\"]".to_owned(),
            "navigation.mpc.samples=16".to_owned(),
            "navigation.threshold=0.5".to_owned(),
        ];
        let m = parse_overrides(&flags).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            Value::Object(m),
            json!({
                "episodes": 3,
                "sampler": "exhaustive",
                "map": ["111", "1r1"],
                "navigation": {"mpc": {"samples": 16}, "threshold": 0.5},
            })
        );
        assert!(parse_overrides(&["episodes".to_owned()]).is_err());
        assert!(parse_overrides(&["=1".to_owned()]).is_err());
        assert!(parse_overrides(&["a=1".to_owned(), "a.b=2".to_owned()]).is_err());
    }
}
