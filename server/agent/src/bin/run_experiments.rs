//! `run-experiments`: runs the paper's tasks over seeds with a trained behaviour library and
//! prints our numbers beside the paper's table.
//!
//! ```text
//! cargo run --release -p hrl-agent --bin run-experiments -- \
//!     --library assets/libraries/gear150 --task all --seeds 10 \
//!     [--override sampler=exhaustive] [--csv runs.csv] [--svg-dir pictures] [--threads 2]
//! ```
//!
//! The library directory holds the policies (`train-library`) and their dynamics models under
//! `dynamics/` (`DynamicsSet::save`); when `dynamics/` is missing they are trained from the
//! samples the library kept (paper §2.3, no new environment steps) and saved there.
//!
//! `--task all` runs every task but `maze` whose gear matches the library's (gear 150:
//! free_space, cross_fixed, cross_random, skull_random and the three AntMazes; gear 30:
//! waypoints, complex) and says which it skipped. `--override key=value` (repeatable; the value is JSON, or else a string) goes to
//! every selected task that has the key. Seeds run in parallel on `--threads` threads.
//! `--svg-dir` receives one picture per run (`TASK-seedN.svg`), a curve chart per task
//! (`TASK-curve.svg`), `curves.csv`, `table.csv` and `results.json`.

mod common;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Parser;
use hrl_agent::{
    BehaviourLibrary, DynamicsConfig, DynamicsSet, Picture, ResultsTable, TaskName, TaskProgress,
    TaskResult, TaskSpec, curves_csv, curves_svg, enable_flush_denormals, render_svg, results_csv,
    run_task,
};

// The MPC's batched forward passes allocate per decision; mimalloc serves them without page
// faults (TD3-NOTES.md).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Runs the paper's tasks over seeds and prints the results table beside the paper's.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Trained library directory (train-library's --out); its dynamics models in `dynamics/`.
    #[arg(long)]
    library: PathBuf,
    /// A task name (free_space, waypoints, cross_fixed, cross_random, skull_random, complex,
    /// antmaze_umaze, antmaze_medium, antmaze_large, maze) or `all` (every task but maze at
    /// the library's gear).
    #[arg(long, default_value = "all")]
    task: String,
    /// Seeds per task: `--seed-start` .. `--seed-start + seeds` (the paper: 10 runs).
    #[arg(long, default_value_t = 10)]
    seeds: u64,
    /// The first seed.
    #[arg(long, default_value_t = 0)]
    seed_start: u64,
    /// Config override `key=value` (value as JSON, else a string), repeatable.
    #[arg(long = "override", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Write one CSV row per run here.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Write pictures, curves, the table and every result as JSON into this directory.
    #[arg(long)]
    svg_dir: Option<PathBuf>,
    /// Worker threads, one run each at a time (default: available cores).
    #[arg(long)]
    threads: Option<usize>,
    /// A progress line every this many progress reports of a run (reports come every
    /// `progress_every` environment steps, 250 by default).
    #[arg(long, default_value_t = 40)]
    log_every: u64,
}

fn parse_overrides(items: &[String]) -> Result<Vec<(String, serde_json::Value)>> {
    items
        .iter()
        .map(|kv| {
            let (k, v) = kv
                .split_once('=')
                .with_context(|| format!("--override {kv:?}: expected KEY=VALUE"))?;
            let value = serde_json::from_str(v).unwrap_or_else(|_| serde_json::Value::from(v));
            Ok((k.trim().to_owned(), value))
        })
        .collect()
}

fn task_keys(task: TaskName) -> BTreeSet<String> {
    let spec = if task == TaskName::Maze {
        // The maze's keys do not depend on its map; any valid map resolves them.
        TaskSpec::new(task, 0).with_override("map", serde_json::json!(["111", "1r1", "111"]))
    } else {
        TaskSpec::new(task, 0)
    };
    spec.config_json()
        .ok()
        .and_then(|v| v.as_object().map(|o| o.keys().cloned().collect()))
        .unwrap_or_default()
}

fn load_dynamics(library_dir: &Path, library: &BehaviourLibrary) -> Result<DynamicsSet> {
    let dir = library_dir.join("dynamics");
    if dir.join("manifest.json").exists() {
        let d = DynamicsSet::load(&dir).with_context(|| format!("loading {}", dir.display()))?;
        tracing::info!(dir = %dir.display(), models = d.len(), "dynamics loaded");
        return Ok(d);
    }
    tracing::warn!(
        dir = %dir.display(),
        "no dynamics models in the library: training them from its kept samples (paper \
         defaults) and saving them there"
    );
    let started = Instant::now();
    let d = DynamicsSet::train_from_library(library, &DynamicsConfig::default())
        .context("training dynamics models from the library")?;
    d.save(&dir)
        .with_context(|| format!("saving dynamics to {}", dir.display()))?;
    tracing::info!(
        dir = %dir.display(),
        secs = started.elapsed().as_secs_f64(),
        "dynamics trained and saved"
    );
    Ok(d)
}

fn goals_of(spec: &TaskSpec) -> Vec<[f64; 2]> {
    let Ok(cfg) = spec.config_json() else {
        return Vec::new();
    };
    let pts = |v: &serde_json::Value| -> Vec<[f64; 2]> {
        serde_json::from_value::<Vec<[f64; 2]>>(v.clone()).unwrap_or_default()
    };
    match spec.task {
        TaskName::Waypoints => pts(&cfg["waypoints"]),
        TaskName::CrossFixed => pts(&serde_json::json!([cfg["goal"]])),
        TaskName::CrossRandom => {
            let g = pts(&cfg["goals"]);
            if g.is_empty() {
                hrl_sim::CROSS_GOALS.to_vec()
            } else {
                g
            }
        }
        _ => {
            let g = pts(&cfg["goals"]);
            if !g.is_empty() {
                return g;
            }
            match spec.arena() {
                Ok(hrl_sim::Arena::Maze(m)) if spec.task != TaskName::Complex => m.goal_positions(),
                _ => Vec::new(),
            }
        }
    }
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn write_pictures(dir: &Path, specs: &[TaskSpec], results: &[TaskResult]) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for r in results {
        let Some(spec) = specs.iter().find(|s| s.task == r.task && s.seed == r.seed) else {
            continue;
        };
        let walls = spec.arena().map(|a| a.walls()).unwrap_or_default();
        let goals = goals_of(spec);
        let svg = render_svg(&Picture {
            walls,
            graph: r.graph.as_ref(),
            trajectory: &r.trajectory,
            goals: &goals,
            title: format!(
                "{} seed {}: {} steps, {} falls",
                r.task, r.seed, r.env_steps, r.falls
            ),
        });
        write(&dir.join(format!("{}-seed{}.svg", r.task, r.seed)), &svg)?;
    }
    let tasks: BTreeSet<TaskName> = results.iter().map(|r| r.task).collect();
    for t in tasks {
        write(&dir.join(format!("{t}-curve.svg")), &curves_svg(t, results))?;
    }
    write(&dir.join("curves.csv"), &curves_csv(results))?;
    write(
        &dir.join("table.csv"),
        &ResultsTable::from_results(results).to_csv(),
    )?;
    write(
        &dir.join("results.json"),
        &serde_json::to_string_pretty(results)?,
    )?;
    Ok(())
}

#[allow(clippy::print_stdout)]
fn main() -> Result<()> {
    common::reexec_with_one_rayon_thread()?;
    common::init_tracing();
    let args = Args::parse();
    let overrides = parse_overrides(&args.overrides)?;
    let library = BehaviourLibrary::load(&args.library)
        .with_context(|| format!("loading library {}", args.library.display()))?;
    let gear = library.manifest().gear();

    let explicit_gear = overrides.iter().any(|(k, _)| k == "gear");
    let tasks: Vec<TaskName> = if args.task == "all" {
        let paper: Vec<TaskName> = TaskName::all()
            .iter()
            .copied()
            .filter(|&t| t != TaskName::Maze)
            .collect();
        let (run, skipped): (Vec<_>, Vec<_>) = paper
            .into_iter()
            .partition(|t| explicit_gear || t.gear() == gear);
        if !skipped.is_empty() {
            tracing::warn!(
                library_gear = gear,
                skipped = %skipped.iter().map(|t| t.as_str()).collect::<Vec<_>>().join(", "),
                "tasks of the other gear skipped (run them with a library of their gear)"
            );
        }
        run
    } else {
        vec![args.task.parse()?]
    };
    if tasks.is_empty() {
        bail!("no task to run");
    }
    for (k, _) in &overrides {
        if !tasks.iter().any(|&t| task_keys(t).contains(k)) {
            bail!("--override {k}: no selected task has that key");
        }
    }
    let mut specs = Vec::new();
    for &t in &tasks {
        let keys = task_keys(t);
        for seed in args.seed_start..args.seed_start + args.seeds {
            let mut spec = TaskSpec::new(t, seed);
            for (k, v) in &overrides {
                if keys.contains(k) {
                    spec = spec.with_override(k, v.clone());
                }
            }
            spec.validate()
                .with_context(|| format!("task {t} seed {seed}"))?;
            specs.push(spec);
        }
    }
    let dynamics = load_dynamics(&args.library, &library)?;
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, specs.len().max(1));
    tracing::info!(
        library = library.manifest().name(),
        gear,
        runs = specs.len(),
        threads,
        "running"
    );
    let started = Instant::now();
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<TaskResult>> = Mutex::new(Vec::new());
    let failures: Mutex<Vec<String>> = Mutex::new(Vec::new());
    let log_every = args.log_every.max(1);
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                // MXCSR is per thread.
                enable_flush_denormals();
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(spec) = specs.get(i) else { return };
                    let mut reports = 0u64;
                    let mut observer = |p: &TaskProgress| {
                        reports += 1;
                        if reports.is_multiple_of(log_every) {
                            tracing::info!(
                                task = %spec.task,
                                seed = spec.seed,
                                steps = p.env_steps,
                                phase = %p.phase,
                                done = format!("{:.0}%", 100.0 * p.fraction),
                                counters = ?p.counters,
                                "progress"
                            );
                        }
                        true
                    };
                    match run_task(spec, &library, &dynamics, &mut observer) {
                        Ok(r) => {
                            if let Ok(mut v) = results.lock() {
                                v.push(r);
                            }
                        }
                        Err(e) => {
                            tracing::error!(task = %spec.task, seed = spec.seed, error = %e, "run failed");
                            if let Ok(mut v) = failures.lock() {
                                v.push(format!("{} seed {}: {e}", spec.task, spec.seed));
                            }
                        }
                    }
                }
            });
        }
    });
    let mut results = results
        .into_inner()
        .map_err(|_| anyhow::anyhow!("results lock poisoned"))?;
    results.sort_by_key(|r| (r.task, r.seed));
    let failures = failures
        .into_inner()
        .map_err(|_| anyhow::anyhow!("failures lock poisoned"))?;
    tracing::info!(
        runs = results.len(),
        failed = failures.len(),
        wall_secs = started.elapsed().as_secs_f64(),
        "done"
    );
    if let Some(path) = &args.csv {
        write(path, &results_csv(&results))?;
    }
    if let Some(dir) = &args.svg_dir {
        write_pictures(dir, &specs, &results)?;
    }
    println!(
        "library {} (gear {}), {} runs:",
        library.manifest().name(),
        gear,
        results.len()
    );
    print!("{}", ResultsTable::from_results(&results).to_text());
    if !failures.is_empty() {
        bail!("{} runs failed: {}", failures.len(), failures.join("; "));
    }
    Ok(())
}
