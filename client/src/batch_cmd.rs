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
use hrl_client::{Client, batch_state_name, json, proto};
use serde_json::{Map, Value, json};

use crate::input::write_output;
use crate::progress::BatchBar;
use crate::render::{Line, List, Report, counts_line, show};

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
    /// Queue the batch's failed runs again (on the batch's backend) and, unless --no-wait,
    /// follow the batch until it is done, as `watch` does (non-zero unless every run
    /// SUCCEEDED).
    Retry {
        /// Batch id (batch-...).
        id: String,
        /// Return right after the request instead of waiting for the runs.
        #[arg(long)]
        no_wait: bool,
    },
    /// Export a batch, or a spec file, as a Kubernetes Indexed Job: the server uploads the spec
    /// and its library to batches.kubernetes.store; the Job (JSON, which kubectl reads as it
    /// reads YAML) goes to --out, or to stdout.
    Export {
        /// Batch id (batch-...); or give --spec.
        #[arg(required_unless_present = "spec")]
        id: Option<String>,
        /// A batch spec file to export without submitting it (`-` reads stdin).
        #[arg(long, value_name = "FILE", conflicts_with = "id")]
        spec: Option<String>,
        /// The format: a Kubernetes Indexed Job (the only one so far).
        #[arg(long, required = true)]
        kubernetes: bool,
        /// The image the pods run (default: batches.kubernetes.image).
        #[arg(long)]
        image: Option<String>,
        /// Write the Job to FILE instead of stdout.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
    /// Delete a finished batch with its runs and results.
    Delete {
        /// Batch id (batch-...).
        id: String,
    },
    /// Download the TensorBoard event files of a batch's finished runs (one run each).
    Tensorboard {
        /// Batch id (batch-...).
        id: String,
        /// Write the event files into this directory.
        #[arg(long)]
        out: std::path::PathBuf,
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

/// The batch spec (`-` reads stdin).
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

/// Success only when every run SUCCEEDED; else says which runs failed, on stderr.
fn exit_for(b: &proto::Batch) -> ExitCode {
    if b.state == proto::BatchState::Succeeded as i32 {
        return ExitCode::SUCCESS;
    }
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

/// Watches a batch, then shows its results (with `--json`, also its final state).
async fn watch_and_report(
    client: &Client,
    id: &str,
    csv: Option<&Path>,
    as_json: bool,
) -> anyhow::Result<ExitCode> {
    let batch = watch(client, id).await?;
    let results = client.batch_results(id, false).await?;
    if let Some(path) = csv {
        write_output("--csv", path, &results.runs_csv)?;
    }
    let report = Report {
        batch: &batch,
        results: &results,
    };
    show(&report, as_json);
    Ok(exit_for(&batch))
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
            show(&Line(b.id.clone(), json::batch(&b)), as_json);
        }
        BatchCommand::Watch { id } => {
            let b = watch(client, &id).await?;
            show(&b, as_json);
            return Ok(exit_for(&b));
        }
        BatchCommand::Results { id, csv } => {
            let r = client.batch_results(&id, false).await?;
            if let Some(path) = &csv {
                write_output("--csv", path, &r.runs_csv)?;
            }
            show(&r, as_json);
        }
        BatchCommand::List => show(&List(&client.list_batches().await?), as_json),
        BatchCommand::Show { id } => show(&client.get_batch(&id).await?, as_json),
        BatchCommand::Cancel { id, no_wait } => {
            let mut b = client.cancel_batch(&id).await?;
            if !no_wait && !b.done {
                b = client
                    .wait_batch(&id, |_| {})
                    .await
                    .with_context(|| format!("waiting for batch {id} to stop"))?;
            }
            let text = format!("{} {}", b.id, batch_state_name(&b));
            show(&Line(text, json::batch(&b)), as_json);
        }
        BatchCommand::Retry { id, no_wait } => {
            let b = client.retry_batch(&id).await?;
            if no_wait {
                let text = format!("{} {}", b.id, batch_state_name(&b));
                show(&Line(text, json::batch(&b)), as_json);
            } else {
                // As `hrl batch watch`: the progress bar, then success only if all SUCCEEDED.
                let b = watch(client, &id).await?;
                show(&b, as_json);
                return Ok(exit_for(&b));
            }
        }
        BatchCommand::Export {
            id,
            spec,
            kubernetes: _,
            image,
            out,
        } => {
            let source = match (id, spec) {
                (_, Some(file)) => proto::export_batch_request::Source::SpecJson(read_file(&file)?),
                (Some(id), None) => proto::export_batch_request::Source::Id(id),
                (None, None) => bail!("give a batch id or --spec FILE"),
            };
            let e = client
                .export_batch(source, image.unwrap_or_default())
                .await?;
            let summary = json!({
                "runs": e.runs, "spec_url": e.spec_url, "library_url": e.library_url,
                "results_url": e.results_url,
            });
            match &out {
                Some(path) => {
                    write_output("--out", path, &e.manifest_json)?;
                    let text = format!(
                        "{}: an Indexed Job of {} runs; outcomes in {}/<index>.json",
                        path.display(),
                        e.runs,
                        e.results_url
                    );
                    show(&Line(text, summary), as_json);
                }
                None => {
                    #[allow(clippy::print_stdout)]
                    {
                        println!("{}", e.manifest_json);
                    }
                }
            }
        }
        BatchCommand::Tensorboard { id, out } => {
            crate::op_cmd::download_tensorboard(client, &id, &out, as_json).await?;
        }
        BatchCommand::Delete { id } => {
            client.delete_batch(&id).await?;
            let deleted = json!({ "id": id, "deleted": true });
            show(&Line(format!("{id} deleted"), deleted), as_json);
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
