//! `train-library`: trains every behaviour of a library spec, one learner thread per behaviour,
//! with checkpoints and automatic resume, then saves the library, its learning curves (CSV and
//! SVG) and an evaluation table.
//!
//! ```text
//! cargo run --release -p hrl-agent --bin train-library -- \
//!     --spec configs/behaviours-gear150.json --out assets/libraries/gear150 [--threads 2]
//! ```
//!
//! After the policies it trains the behaviour dynamics models on the kept s^m samples
//! (`<out>/dynamics/`, skip with `--skip-dynamics`).
//!
//! A spec with `training.kind = "shared"` trains all behaviours together from one relabelled
//! replay buffer ([`SharedTrainer`]) on `--threads` threads; otherwise each behaviour trains
//! alone, one learner thread per behaviour.
//!
//! Checkpoints go to `--checkpoint-dir` (default `<out>.checkpoints`): one `behaviour-<i>/`
//! each (independent) or one `shared/` (shared), every `checkpoint_every` steps (shared: of
//! all behaviours together); rerunning the same command continues from them.
//!
//! `--eval-every N` evaluates each policy during training (every N of its own steps, or of the
//! library's steps when shared) against the bar, logs when each behaviour first clears it, and
//! writes the evaluations to `curves_evaluations.csv`. These evaluations use `--train-eval-seed`,
//! the final one (`evaluation.json`) `--eval-seed`.
//!
//! `--keep-best` (with `--eval-every`) keeps each behaviour's policies from its best
//! `--keep-candidates` evaluations that met the bar ([`KeptCandidates`], in
//! `<checkpoint-dir>/kept/behaviour-<i>/`), and the library holds the best of them instead of
//! the last policy: best during training, or with `--validate-rollouts` best on resets of
//! `--validate-seed`. The final evaluation then judges it on resets of its own.
//! Progress lines go to stderr (`RUST_LOG` filters them, default `info,mujoco=warn`); the table
//! to stdout.

mod common;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Parser;
use hrl_agent::drawing::curves::{episodes_csv, evaluations_csv, losses_csv, returns_svg};
use hrl_agent::{
    BehaviourEvaluation, BehaviourLibrary, BehaviourSpec, BehaviourTrainer, DynamicsConfig,
    DynamicsSet, EvaluationRecord, KeptCandidates, KeptPolicy, LearningCurve, LibrarySpec,
    SharedTrainer, TrainProgress, TrainedBehaviour, Training, enable_flush_denormals, evaluate,
    meets_bar,
};
use serde::Serialize;

// Each TD3 update allocates a few hundred kB of activations; glibc malloc serves them with page
// faults (TD3-NOTES.md: mimalloc took an update from 9.2 to 5.7 ms).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Trains a behaviour library (paper §2.2) and saves it.
#[derive(Debug, Clone, Parser)]
#[command(version, about)]
struct Args {
    /// Library spec, JSON (see configs/behaviours-gear150.json).
    #[arg(long)]
    spec: PathBuf,
    /// Library directory to write (manifest.json, library.safetensors, dynamics.safetensors,
    /// curves_*.csv, returns.svg, evaluation.json); replaced as a whole.
    #[arg(long)]
    out: PathBuf,
    /// Checkpoint directory, one `behaviour-<i>/` per behaviour (default: `<out>.checkpoints`).
    /// Behaviours with a checkpoint there resume from it.
    #[arg(long)]
    checkpoint_dir: Option<PathBuf>,
    /// Learner threads, one behaviour each (default: available cores).
    #[arg(long)]
    threads: Option<usize>,
    /// A progress line per behaviour every this many environment steps.
    #[arg(long, default_value_t = 5000)]
    log_every: u64,
    /// Override `td3.total_steps` of the spec (e.g. for a short smoke run).
    #[arg(long)]
    total_steps: Option<u64>,
    /// Override `td3.start_steps` of the spec.
    #[arg(long)]
    start_steps: Option<u64>,
    /// Train only the first N behaviours of the spec (the library then holds those N).
    #[arg(long)]
    max_behaviours: Option<usize>,
    /// Evaluation rollouts per behaviour (0 skips the evaluation).
    #[arg(long, default_value_t = 10)]
    eval_rollouts: usize,
    /// Steps per evaluation rollout (100 steps = 5 s).
    #[arg(long, default_value_t = 100)]
    eval_steps: usize,
    /// Seed of the evaluation's resets.
    #[arg(long, default_value_t = 1)]
    eval_seed: u64,
    /// Do not train the behaviour dynamics models (`<out>/dynamics/`, paper §2.3).
    #[arg(long)]
    skip_dynamics: bool,
    /// Evaluate every policy (`--eval-rollouts` x `--eval-steps`) every this many environment
    /// steps during training (0: only at the end).
    #[arg(long, default_value_t = 0)]
    eval_every: u64,
    /// Stop a behaviour (shared: the library) as soon as it meets the bar at an evaluation:
    /// for measuring how fast a spec gets there, not for libraries to ship.
    #[arg(long, requires = "eval_every")]
    stop_at_bar: bool,
    /// Seed of the evaluations during training (`--eval-every`); kept apart from `--eval-seed`,
    /// so that the final evaluation judges a kept policy on resets it was not chosen on.
    #[arg(long, default_value_t = 2)]
    train_eval_seed: u64,
    /// Ship each behaviour's policy from its evaluation during training that met the bar with
    /// the fewest falls (ties: the most progress) instead of the last policy; a behaviour that
    /// never met the bar keeps its last one.
    #[arg(long, requires = "eval_every")]
    keep_best: bool,
    /// With `--keep-best`, keep this many of each behaviour's best evaluated policies as
    /// candidates; the library holds the best (by `--validate-rollouts` when given).
    #[arg(long, default_value_t = 1, requires = "keep_best")]
    keep_candidates: usize,
    /// With `--keep-best`, evaluate every candidate again on this many rollouts of
    /// `--validate-seed`'s resets and ship the one that does best there (0: the one whose
    /// evaluation during training was best; a behaviour with one candidate ships it). The
    /// best of many noisy evaluations is often a lucky one; `validation.json` lists what each
    /// candidate did.
    #[arg(long, default_value_t = 0, requires = "keep_best")]
    validate_rollouts: usize,
    /// Seed of the resets that `--validate-rollouts` chooses on, apart from `--eval-seed` and
    /// `--train-eval-seed`.
    #[arg(long, default_value_t = 3)]
    validate_seed: u64,
}

/// When the training loop next has something to do besides training.
fn next_stop(done: u64, periods: &[u64]) -> u64 {
    periods
        .iter()
        .filter(|&&p| p > 0)
        .map(|&p| p - done % p)
        .min()
        .unwrap_or(u64::MAX)
}

/// Where `--keep-best` keeps behaviour `index`'s candidate policies.
fn kept_candidates(args: &Args, ck_root: &Path, index: usize) -> KeptCandidates {
    KeptCandidates::new(
        ck_root.join("kept").join(format!("behaviour-{index}")),
        args.keep_candidates,
    )
}

/// With `--keep-best`, offers `t`'s current policy, which evaluation `r` judged, as a candidate.
fn offer_candidate(
    args: &Args,
    ck_root: &Path,
    t: &BehaviourTrainer,
    r: &EvaluationRecord,
) -> Result<()> {
    if args.keep_best && kept_candidates(args, ck_root, t.index()).offer(r, || t.actor())? {
        tracing::info!(
            behaviour = %t.behaviour().name,
            env_step = r.env_step,
            falls = r.falls,
            progress = format!("{:.2}", r.progress),
            "policy kept as a candidate"
        );
    }
    Ok(())
}

/// What one candidate policy did on `--validate-seed`'s resets (`validation.json`).
#[derive(Debug, Serialize)]
struct Validation {
    behaviour: String,
    /// The behaviour's own environment step the policy is from.
    env_step: u64,
    /// Falls and rollouts of its evaluation during training, which made it a candidate.
    training_falls: u64,
    training_rollouts: usize,
    /// Its validation: mean progress and drift (m), falls over `rollouts`, and the bar.
    progress: f64,
    drift: f64,
    falls: u64,
    rollouts: usize,
    meets_bar: bool,
    /// Whether the library holds it.
    chosen: bool,
}

/// Of `candidates` (best first by their training evaluations), the one to ship: the first,
/// or with `--validate-rollouts` the best on the validation resets (meeting the bar first).
fn choose(
    args: &Args,
    spec: &LibrarySpec,
    behaviour: &BehaviourSpec,
    candidates: Vec<KeptPolicy>,
    validations: &mut Vec<Validation>,
) -> Result<Option<KeptPolicy>> {
    if args.validate_rollouts == 0 || candidates.len() < 2 {
        return Ok(candidates.into_iter().next());
    }
    let mut judged = Vec::with_capacity(candidates.len());
    for c in candidates {
        let e = c.evaluate(
            spec,
            behaviour,
            args.validate_rollouts,
            args.eval_steps.max(1),
            args.validate_seed,
        )?;
        judged.push((meets_bar(&e), e, c));
    }
    // Meeting the bar first, then the fewest falls, then the most progress.
    let best = judged
        .iter()
        .enumerate()
        .min_by(|(_, (bar_a, a, _)), (_, (bar_b, b, _))| {
            bar_b
                .cmp(bar_a)
                .then(a.falls.cmp(&b.falls))
                .then(b.progress_mean.total_cmp(&a.progress_mean))
        })
        .map_or(0, |(i, _)| i);
    for (i, (bar, e, c)) in judged.iter().enumerate() {
        tracing::info!(
            behaviour = %behaviour.name,
            env_step = c.evaluation.env_step,
            training_falls = c.evaluation.falls,
            falls = e.falls,
            progress = format!("{:.2}", e.progress_mean),
            meets_bar = bar,
            chosen = i == best,
            "candidate validated"
        );
        validations.push(Validation {
            behaviour: behaviour.name.clone(),
            env_step: c.evaluation.env_step,
            training_falls: c.evaluation.falls,
            training_rollouts: c.evaluation.rollouts,
            progress: e.progress_mean,
            drift: e.drift_mean,
            falls: e.falls,
            rollouts: e.rollouts,
            meets_bar: *bar,
            chosen: i == best,
        });
    }
    Ok(Some(judged.swap_remove(best).2))
}

/// With `--keep-best`, each behaviour with a candidate policy gets the chosen one instead of its
/// last; also returns what each candidate did on validation (with `--validate-rollouts`).
fn use_kept(
    args: &Args,
    spec: &LibrarySpec,
    ck_root: &Path,
    trained: Vec<TrainedBehaviour>,
) -> Result<(Vec<TrainedBehaviour>, Vec<Validation>)> {
    let mut validations = Vec::new();
    if !args.keep_best {
        return Ok((trained, validations));
    }
    let trained = trained
        .into_iter()
        .map(|t| {
            let candidates = kept_candidates(args, ck_root, t.index).load()?;
            match choose(args, spec, &t.spec, candidates, &mut validations)? {
                Some(k) => {
                    tracing::info!(behaviour = %t.spec.name, env_step = k.evaluation.env_step, "library holds the kept policy");
                    Ok(t.with_kept(k))
                }
                None => {
                    tracing::warn!(behaviour = %t.spec.name, "no evaluation met the bar: the library holds the last policy");
                    Ok(t)
                }
            }
        })
        .collect::<Result<_>>()?;
    Ok((trained, validations))
}

/// Whether any evaluation on the curve met the bar.
fn met_bar(curve: &LearningCurve) -> bool {
    curve.evaluations.iter().any(|e| e.meets_bar)
}

fn log_evaluation(name: &str, r: &EvaluationRecord, first_time: bool) {
    if first_time {
        tracing::info!(
            behaviour = name,
            env_step = r.env_step,
            library_env_steps = r.library_env_steps,
            train_secs = format!("{:.0}", r.train_secs),
            progress = format!("{:.2}", r.progress),
            drift = format!("{:.2}", r.drift),
            falls = r.falls,
            "meets the bar"
        );
    } else {
        tracing::debug!(
            behaviour = name,
            env_step = r.env_step,
            progress = r.progress,
            drift = r.drift,
            falls = r.falls,
            meets_bar = r.meets_bar,
            "evaluated"
        );
    }
}

fn log_progress(name: &str, p: &TrainProgress, rate: f64, eta: f64) {
    let opt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
    tracing::info!(
        behaviour = name,
        steps = format!("{}/{}", p.env_steps, p.total_steps),
        episodes = p.episodes,
        falls = p.falls,
        last_return = opt(p.last_episode_return),
        mean_return_10 = opt(p.mean_return_10),
        critic_loss = opt(p.critic_loss),
        actor_loss = opt(p.actor_loss),
        updates = p.updates,
        updates_per_s = format!("{:.0}", p.updates_per_sec),
        steps_per_s = format!("{rate:.0}"),
        eta = fmt_duration(eta),
        "progress"
    );
}

fn load_spec(args: &Args) -> Result<LibrarySpec> {
    let text = std::fs::read_to_string(&args.spec)
        .with_context(|| format!("reading {}", args.spec.display()))?;
    let mut spec: LibrarySpec =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", args.spec.display()))?;
    if let Some(n) = args.total_steps {
        spec.td3.total_steps = n;
    }
    if let Some(n) = args.start_steps {
        spec.td3.start_steps = n;
    }
    if let Some(n) = args.max_behaviours {
        let all = spec.behaviours();
        if n == 0 || n > all.len() {
            bail!("--max-behaviours must be in 1..={}, got {n}", all.len());
        }
        spec.behaviours = all[..n].to_vec();
    }
    spec.validate()?;
    Ok(spec)
}

fn fmt_duration(secs: f64) -> String {
    if !secs.is_finite() {
        return "?".into();
    }
    let s = secs.round() as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

/// Trains behaviour `index` to the end (or until `abort`), checkpointing on the way.
fn train_one(
    spec: &LibrarySpec,
    index: usize,
    ck_root: &Path,
    args: &Args,
    abort: &AtomicBool,
) -> Result<Option<TrainedBehaviour>> {
    let log_every = args.log_every.max(1);
    let dir = &ck_root.join(format!("behaviour-{index}"));
    let mut t = if BehaviourTrainer::checkpoint_exists(dir) {
        BehaviourTrainer::resume(spec, index, dir)
            .with_context(|| format!("resuming from {}", dir.display()))?
    } else {
        BehaviourTrainer::new(spec, index)?
    };
    let name = t.behaviour().name.clone();
    let every = spec.checkpoint_every;
    let started = Instant::now();
    let steps0 = t.progress().env_steps;
    // On a resume too: a behaviour checkpointed at its bar is finished.
    let finished = |t: &BehaviourTrainer| t.is_done() || (args.stop_at_bar && met_bar(t.curve()));
    while !finished(&t) {
        if abort.load(Ordering::Relaxed) {
            t.checkpoint(dir)?;
            tracing::warn!(behaviour = %name, "stopping early: another behaviour failed");
            return Ok(None);
        }
        let done = t.progress().env_steps;
        let chunk = next_stop(done, &[every, log_every, args.eval_every]);
        let p = t.train_steps(chunk)?;
        if args.eval_every > 0 && p.env_steps.is_multiple_of(args.eval_every) {
            let met = met_bar(t.curve());
            let secs = t.train_secs();
            let r = t.record_evaluation(
                args.eval_rollouts.max(1),
                args.eval_steps.max(1),
                args.train_eval_seed,
                p.env_steps,
                secs,
            )?;
            log_evaluation(&name, &r, r.meets_bar && !met);
            offer_candidate(args, ck_root, &t, &r)?;
            if r.meets_bar && args.stop_at_bar {
                t.checkpoint(dir)?;
                break;
            }
        }
        if p.env_steps.is_multiple_of(every) || t.is_done() {
            t.checkpoint(dir)?;
        }
        if p.env_steps.is_multiple_of(log_every) || t.is_done() {
            let rate = (p.env_steps - steps0) as f64 / started.elapsed().as_secs_f64();
            let eta = (p.total_steps - p.env_steps) as f64 / rate;
            log_progress(&name, &p, rate, eta);
        }
    }
    Ok(Some(t.finish()?))
}

/// Trains a shared-buffer library to the end, checkpointing into `<root>/shared/`.
fn train_shared(
    spec: &LibrarySpec,
    root: &Path,
    threads: usize,
    args: &Args,
) -> Result<Vec<TrainedBehaviour>> {
    let dir = root.join("shared");
    let mut t = if SharedTrainer::checkpoint_exists(&dir) {
        SharedTrainer::resume(spec, &dir)
            .with_context(|| format!("resuming from {}", dir.display()))?
    } else {
        SharedTrainer::new(spec)?
    };
    t.set_threads(threads);
    let names: Vec<String> = spec.behaviours().into_iter().map(|b| b.name).collect();
    let (every, log_every) = (spec.checkpoint_every, args.log_every.max(1));
    let started = Instant::now();
    let steps0 = t.env_steps();
    let all_met = |t: &SharedTrainer| t.learners().iter().all(|l| met_bar(l.curve()));
    let finished = |t: &SharedTrainer| t.is_done() || (args.stop_at_bar && all_met(t));
    while !finished(&t) {
        let done = t.env_steps();
        let p = t.train_steps(next_stop(done, &[every, log_every, args.eval_every]))?;
        let now = t.env_steps();
        let crossed = |period: u64| period > 0 && now / period > done / period;
        if crossed(args.eval_every) {
            let met: Vec<bool> = t.learners().iter().map(|l| met_bar(l.curve())).collect();
            let records = t.record_evaluations(
                args.eval_rollouts.max(1),
                args.eval_steps.max(1),
                args.train_eval_seed,
            )?;
            for (((name, r), met), l) in names.iter().zip(&records).zip(met).zip(t.learners()) {
                log_evaluation(name, r, r.meets_bar && !met);
                offer_candidate(args, root, l, r)?;
            }
            if args.stop_at_bar && all_met(&t) {
                t.checkpoint(&dir)?;
                break;
            }
        }
        if crossed(every) || t.is_done() {
            t.checkpoint(&dir)?;
        }
        if crossed(log_every) || t.is_done() {
            let rate = (now - steps0) as f64 / started.elapsed().as_secs_f64();
            let eta = (t.total_steps() - now) as f64 / rate;
            tracing::info!(
                steps = format!("{now}/{}", t.total_steps()),
                buffer = t.replay_len(),
                steps_per_s = format!("{rate:.0}"),
                eta = fmt_duration(eta),
                "shared progress"
            );
            for (name, p) in names.iter().zip(&p) {
                log_progress(name, p, rate / names.len() as f64, eta);
            }
        }
    }
    Ok(t.finish()?)
}

#[allow(clippy::print_stdout)]
fn print_table(lib: &BehaviourLibrary, evals: &[BehaviourEvaluation]) {
    let m = lib.manifest();
    println!(
        "library {} (gear {}), {} rollouts x {} steps ({:.1} s) per behaviour:",
        m.name(),
        m.gear(),
        evals.first().map_or(0, |e| e.rollouts),
        evals.first().map_or(0, |e| e.steps),
        evals.first().map_or(0.0, |e| e.steps as f64 * hrl_sim::DT)
    );
    println!(
        "{:<10} {:>11} {:>8} {:>9} {:>11} {:>12} {:>6} {:>14}",
        "behaviour",
        "progress m",
        "std m",
        "drift m",
        "heading deg",
        "|heading| deg",
        "falls",
        "commanded m"
    );
    for e in evals {
        println!(
            "{:<10} {:>11.3} {:>8.3} {:>9.3} {:>11.1} {:>12.1} {:>6} {:>14.2}",
            e.name,
            e.progress_mean,
            e.progress_std,
            e.drift_mean,
            e.heading_change_mean_deg,
            e.heading_change_abs_mean_deg,
            e.falls,
            e.commanded_distance
        );
    }
}

fn write_outputs(out: &Path, lib: &BehaviourLibrary) -> Result<()> {
    let m = lib.manifest();
    let curves: Vec<(&str, &LearningCurve)> = m
        .behaviours
        .iter()
        .map(|b| (b.name.as_str(), &b.curve))
        .collect();
    let write = |name: &str, text: String| {
        let path = out.join(name);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
    };
    write("curves_episodes.csv", episodes_csv(&curves))?;
    write("curves_losses.csv", losses_csv(&curves))?;
    if curves.iter().any(|(_, c)| !c.evaluations.is_empty()) {
        write("curves_evaluations.csv", evaluations_csv(&curves))?;
    }
    let title = format!("behaviour library {} (gear {})", m.name(), m.gear());
    write("returns.svg", returns_svg(&title, &curves, 10))?;
    Ok(())
}

/// Trains every behaviour on its own, `threads` at a time, checkpointing into
/// `<root>/behaviour-<i>/`.
fn train_independent(
    args: &Args,
    spec: &Arc<LibrarySpec>,
    ck_root: &Path,
    threads: usize,
) -> Result<Vec<TrainedBehaviour>> {
    let n = spec.behaviours().len();
    let next = Arc::new(AtomicUsize::new(0));
    let abort = Arc::new(AtomicBool::new(false));
    let results: Arc<Mutex<Vec<Option<TrainedBehaviour>>>> = Arc::new(Mutex::new(vec![None; n]));
    let handles: Vec<_> = (0..threads)
        .map(|w| {
            let (spec, next, abort, results, root) = (
                spec.clone(),
                next.clone(),
                abort.clone(),
                results.clone(),
                ck_root.to_path_buf(),
            );
            let args = args.clone();
            std::thread::Builder::new()
                .name(format!("learner-{w}"))
                .spawn(move || -> Result<()> {
                    // MXCSR is per thread: every learner thread flushes denormals itself.
                    enable_flush_denormals();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= spec.behaviours().len() || abort.load(Ordering::Relaxed) {
                            return Ok(());
                        }
                        match train_one(&spec, i, &root, &args, &abort) {
                            Ok(Some(t)) => {
                                results
                                    .lock()
                                    .map_err(|_| anyhow::anyhow!("results lock poisoned"))?[i] =
                                    Some(t);
                            }
                            Ok(None) => return Ok(()),
                            Err(e) => {
                                abort.store(true, Ordering::Relaxed);
                                return Err(e.context(format!("behaviour {i}")));
                            }
                        }
                    }
                })
                .context("spawning a learner thread")
        })
        .collect::<Result<_>>()?;
    let mut failures = Vec::new();
    for h in handles {
        match h.join() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => failures.push(format!("{e:#}")),
            Err(_) => failures.push("a learner thread panicked".into()),
        }
    }
    if !failures.is_empty() {
        bail!(
            "training failed (checkpoints kept in {}): {}",
            ck_root.display(),
            failures.join("; ")
        );
    }
    let trained: Vec<TrainedBehaviour> =
        std::mem::take(&mut *results.lock().map_err(|_| anyhow::anyhow!("lock"))?)
            .into_iter()
            .enumerate()
            .map(|(i, t)| t.with_context(|| format!("behaviour {i} has no result")))
            .collect::<Result<_>>()?;
    Ok(trained)
}

fn main() -> Result<()> {
    common::reexec_with_one_rayon_thread()?;
    common::init_tracing();
    let args = Args::parse();
    let spec = Arc::new(load_spec(&args)?);
    if args.validate_rollouts > 0
        && [args.eval_seed, args.train_eval_seed].contains(&args.validate_seed)
    {
        bail!(
            "--validate-seed {} must differ from --eval-seed and --train-eval-seed: a policy \
             chosen on the resets that judge it looks better than it is",
            args.validate_seed
        );
    }
    let n = spec.behaviours().len();
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, n);
    let ck_root = args.checkpoint_dir.clone().unwrap_or_else(|| {
        let mut s = args.out.clone().into_os_string();
        s.push(".checkpoints");
        PathBuf::from(s)
    });
    tracing::info!(
        library = %spec.name,
        gear = spec.gear,
        behaviours = n,
        total_steps = spec.td3.total_steps,
        threads,
        checkpoints = %ck_root.display(),
        "training"
    );
    let started = Instant::now();
    let trained = match spec.training {
        Training::Independent => train_independent(&args, &spec, &ck_root, threads)?,
        Training::Shared { .. } => train_shared(&spec, &ck_root, threads, &args)?,
    };
    let (trained, validations) = use_kept(&args, &spec, &ck_root, trained)?;
    let lib = BehaviourLibrary::from_trained(&spec, trained)?;
    lib.save(&args.out)?;
    write_outputs(&args.out, &lib)?;
    if !validations.is_empty() {
        let path = args.out.join("validation.json");
        std::fs::write(&path, serde_json::to_string_pretty(&validations)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    tracing::info!(out = %args.out.display(), wall = fmt_duration(started.elapsed().as_secs_f64()), "library saved");
    if !args.skip_dynamics {
        let started = Instant::now();
        let dynamics =
            DynamicsSet::train_from_library_on(&lib, &DynamicsConfig::default(), threads)?;
        dynamics.save(args.out.join("dynamics"))?;
        for m in dynamics.models() {
            let r = m.report();
            tracing::info!(
                behaviour = m.name(),
                train_pairs = r.train_pairs,
                heldout_xy_error_mean = ?r.heldout_xy_error_mean,
                heldout_xy_error_p95 = ?r.heldout_xy_error_p95,
                baseline_mean = ?r.heldout_xy_baseline_mean,
                "dynamics model"
            );
        }
        tracing::info!(
            wall = fmt_duration(started.elapsed().as_secs_f64()),
            "dynamics models saved"
        );
    }
    if args.eval_rollouts > 0 {
        let evals = evaluate(
            &lib,
            args.eval_rollouts,
            args.eval_steps.max(1),
            args.eval_seed,
        )?;
        let path = args.out.join("evaluation.json");
        std::fs::write(&path, serde_json::to_string_pretty(&evals)?)
            .with_context(|| format!("writing {}", path.display()))?;
        print_table(&lib, &evals);
    }
    Ok(())
}
