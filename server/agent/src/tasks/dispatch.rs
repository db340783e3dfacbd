//! Running a [`TaskSpec`]: the dispatch from its resolved config to the task's runner.
//!
//! [`run_task`] runs a spec on the real MuJoCo Ant with a trained [`BehaviourLibrary`];
//! [`run_task_with`] runs it in any [`Environment`] with any [`BehaviourPolicies`] (the tests'
//! point mass). The ant is never reset or teleported during a maze or waypoint task: every
//! phase starts where the last one ended, and falls are recovered in place by the environment
//! (and counted). Only free space starts each episode from rest at the origin, as the paper's
//! (DADS's) free-space evaluation does.

use std::collections::BTreeMap;
use std::time::Instant;

use hrl_sim::{AntEnv, EnvConfig, Recording, VideoOptions, VideoRecorder};

use crate::error::{AgentError, Result};
use crate::low::library::BehaviourLibrary;
use crate::mid::dynamics::DynamicsSet;
use crate::mid::environment::{BehaviourPolicies, Environment};
use crate::tasks::free_space::free_space_observed;
use crate::tasks::free_space::{FreeSpaceEvent, FreeSpaceTaskConfig};
use crate::tasks::report::{TaskObserver, TaskResult};
use crate::tasks::run::Run;
use crate::tasks::settings::check_gear;
use crate::tasks::spec::{TaskConfig, TaskSpec};

/// Runs `spec` on the real MuJoCo Ant with `library`'s policies and their `dynamics`.
///
/// The ant is built for the task's arena and gear (the library must have been trained at that
/// gear; override `gear` to run a task at another), seeded with `spec.seed`, with fall
/// recovery in place. See [`run_task_with`].
pub fn run_task(
    spec: &TaskSpec,
    library: &BehaviourLibrary,
    dynamics: &DynamicsSet,
    observer: &mut dyn TaskObserver,
) -> Result<TaskResult> {
    let (cfg, mut env) = task_ant(spec, library)?;
    let speed = library.free_space_speed();
    run_configured(spec, &cfg, &mut env, library, dynamics, speed, observer)
}

/// [`run_task`], filmed: a [`VideoRecorder`] follows every step of the run (from the first,
/// with `video`'s camera, size and stride; states beyond `video.max_frames` are left out and
/// counted). Filming only reads the ant, so the result is the one `run_task` gives.
pub fn run_task_filmed(
    spec: &TaskSpec,
    library: &BehaviourLibrary,
    dynamics: &DynamicsSet,
    observer: &mut dyn TaskObserver,
    video: VideoOptions,
) -> Result<(TaskResult, Recording)> {
    let (cfg, env) = task_ant(spec, library)?;
    let recorder = VideoRecorder::start(&env, video, None)?;
    let mut filmed = FilmedAnt { env, recorder };
    let speed = library.free_space_speed();
    let result = run_configured(spec, &cfg, &mut filmed, library, dynamics, speed, observer)?;
    Ok((result, filmed.recorder.finish()?))
}

/// An ant whose every step (and every reset and recovery, through the next step's state) is
/// handed to a recorder.
struct FilmedAnt {
    env: AntEnv,
    recorder: VideoRecorder,
}

impl Environment for FilmedAnt {
    fn observation(&self) -> hrl_sim::Observation {
        Environment::observation(&self.env)
    }

    fn step(&mut self, action: &[f64]) -> Result<hrl_sim::StepOutcome> {
        let outcome = Environment::step(&mut self.env, action)?;
        self.recorder.step(&self.env, || None);
        Ok(outcome)
    }

    fn reset_at_rest(&mut self) -> Result<hrl_sim::Observation> {
        Environment::reset_at_rest(&mut self.env)
    }

    fn stand_up(&mut self) -> Option<hrl_sim::Observation> {
        Environment::stand_up(&mut self.env)
    }
}

/// The task's config and the ant it runs on: its arena and gear, seeded, with fall recovery.
fn task_ant(spec: &TaskSpec, library: &BehaviourLibrary) -> Result<(TaskConfig, AntEnv)> {
    let cfg = spec.config()?;
    let gear = cfg.gear();
    if library.manifest().gear() != gear {
        return Err(AgentError::InvalidConfig {
            field: "gear",
            reason: format!(
                "task {} runs the gear-{gear} ant but library `{}` was trained at gear {}; use a \
                 gear-{gear} library or override \"gear\": {}",
                spec.task,
                library.manifest().name(),
                library.manifest().gear(),
                library.manifest().gear()
            ),
        });
    }
    let env_cfg = EnvConfig {
        arena: cfg.arena()?,
        gear: check_gear(gear)?,
        seed: spec.seed,
        contact_forces: library.manifest().spec.contact_forces,
        recover_falls: true,
        ..EnvConfig::default()
    };
    // `AntEnv::new` resets once with the seeded Gymnasium start noise: every seed starts from
    // its own pose at the arena's start.
    Ok((cfg, AntEnv::new(env_cfg)?))
}

/// Runs `spec` in `env`, which must stand at the task's arena start ([`TaskSpec::arena`]):
/// the generic form of [`run_task`], for test doubles and other simulators.
pub fn run_task_with<E, P>(
    spec: &TaskSpec,
    env: &mut E,
    policies: &P,
    dynamics: &DynamicsSet,
    observer: &mut dyn TaskObserver,
) -> Result<TaskResult>
where
    E: Environment + ?Sized,
    P: BehaviourPolicies + ?Sized,
{
    let cfg = spec.config()?;
    run_configured(spec, &cfg, env, policies, dynamics, None, observer)
}

/// `library_speed` (metres per step in free space) is used for the path efficiency where the
/// config gives no `free_space_speed`.
fn run_configured<E, P>(
    spec: &TaskSpec,
    cfg: &TaskConfig,
    env: &mut E,
    policies: &P,
    dynamics: &DynamicsSet,
    library_speed: Option<f64>,
    observer: &mut dyn TaskObserver,
) -> Result<TaskResult>
where
    E: Environment + ?Sized,
    P: BehaviourPolicies + ?Sized,
{
    if policies.len() != dynamics.len() {
        return Err(AgentError::InvalidState(format!(
            "the behaviour library has {} behaviours but the dynamics set {} models",
            policies.len(),
            dynamics.len()
        )));
    }
    let started = Instant::now();
    tracing::info!(task = %spec.task, seed = spec.seed, "task started");
    let result = match cfg {
        TaskConfig::FreeSpace(c) => {
            run_free_space(spec, c, env, policies, dynamics, observer, started)
        }
        TaskConfig::Waypoints(c) => crate::tasks::waypoints::run(
            spec.task, spec.seed, c, env, policies, dynamics, observer, started,
        ),
        TaskConfig::CrossFixed(c) => crate::tasks::maze::run_fixed(
            spec.task, spec.seed, c, env, policies, dynamics, observer, started,
        ),
        TaskConfig::CrossRandom(c) | TaskConfig::SkullRandom(c) | TaskConfig::Complex(c) => {
            let arena = cfg.arena()?;
            let goal_task = c
                .resolve(spec.task, &arena)?
                .with_library_speed(library_speed);
            crate::tasks::maze::run_random(
                spec.task, spec.seed, &goal_task, env, policies, dynamics, observer, started,
            )
        }
        TaskConfig::AntmazeUmaze(c)
        | TaskConfig::AntmazeMedium(c)
        | TaskConfig::AntmazeLarge(c) => {
            let goal_task = c.resolve(&cfg.arena()?)?.with_library_speed(library_speed);
            crate::tasks::maze::run_random(
                spec.task, spec.seed, &goal_task, env, policies, dynamics, observer, started,
            )
        }
        TaskConfig::Maze(c) => {
            let goal_task = c.resolve()?.with_library_speed(library_speed);
            crate::tasks::maze::run_random(
                spec.task, spec.seed, &goal_task, env, policies, dynamics, observer, started,
            )
        }
    }?;
    tracing::info!(
        task = %spec.task,
        seed = spec.seed,
        env_steps = result.env_steps,
        falls = result.falls,
        wall_secs = result.wall_secs,
        metrics = ?result.metrics,
        "task finished"
    );
    Ok(result)
}

fn run_free_space<E, P>(
    spec: &TaskSpec,
    c: &FreeSpaceTaskConfig,
    env: &mut E,
    policies: &P,
    dynamics: &DynamicsSet,
    observer: &mut dyn TaskObserver,
    started: Instant,
) -> Result<TaskResult>
where
    E: Environment + ?Sized,
    P: BehaviourPolicies + ?Sized,
{
    let fs = c.free_space(spec.seed);
    let mut run = Run::new(observer, c.progress_every);
    let total = (fs.episodes as u64 * fs.episode_steps).max(1) as f64;
    let mut reached = 0usize;
    let mut episodes_done = 0usize;
    run.point(0.0);
    let result = free_space_observed(env, policies, dynamics, &fs, &mut |event| {
        match event {
            FreeSpaceEvent::EpisodeStart { episode, start } => {
                run.phase(&format!("episode {}", episode + 1), start)?;
            }
            FreeSpaceEvent::Step(rec) => {
                if run.step(rec) {
                    run.set_fraction(run.env_steps as f64 / total);
                    run.report()?;
                }
            }
            FreeSpaceEvent::EpisodeEnd(ep) => {
                episodes_done += 1;
                if ep.reached_at.is_some() {
                    reached += 1;
                }
                run.set("episodes_done", episodes_done as f64);
                run.set("goals_reached", reached as f64);
                run.point(reached as f64 / episodes_done as f64);
            }
        }
        Ok(())
    })?;
    let n = result.episodes.len().max(1) as f64;
    let mut metrics = BTreeMap::new();
    metrics.insert("normalised_distance".into(), result.mean);
    metrics.insert("normalised_distance_std".into(), result.std);
    metrics.insert("success_rate".into(), reached as f64 / n);
    metrics.insert(
        "final_distance".into(),
        result
            .episodes
            .iter()
            .map(|e| e.final_distance)
            .sum::<f64>()
            / n,
    );
    metrics.insert("episodes".into(), result.episodes.len() as f64);
    run.finish(spec.task, spec.seed, metrics, None, started)
}
