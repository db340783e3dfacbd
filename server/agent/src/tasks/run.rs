//! What every task run shares: its bookkeeping ([`Run`]: step and fall counts, progress and
//! cancellation, the curve and the thinned trajectory) and the two phases of the graph tasks,
//! reward-free exploration and following a path to a goal.

use std::collections::BTreeMap;
use std::time::Instant;

use crate::error::{AgentError, Result};
use crate::mid::dynamics::DynamicsSet;
use crate::mid::environment::{BehaviourPolicies, Environment};
use crate::mid::navigation::StepRecord;
use crate::tasks::name::TaskName;
use crate::tasks::report::{
    CurvePoint, MAX_TRAJECTORY_POINTS, TaskObserver, TaskProgress, TaskResult,
};
use crate::top::explore::{ExploreConfig, ExploreStatus, Explorer};
use crate::top::graph::GridGraph;
use crate::top::planner::{FollowConfig, FollowResult, PathFollower};

/// Bookkeeping shared by the tasks: step and fall counts, progress reports and cancellation,
/// the curve and the (thinned) trajectory of the current phase.
pub(crate) struct Run<'o> {
    observer: &'o mut dyn TaskObserver,
    every: u64,
    next_report: u64,
    pub(crate) env_steps: u64,
    pub(crate) falls: u64,
    phase: String,
    fraction: f64,
    pub(crate) counters: BTreeMap<String, f64>,
    pub(crate) curve: Vec<CurvePoint>,
    trajectory: Vec<[f64; 2]>,
    stride: u64,
    phase_steps: u64,
}

impl<'o> Run<'o> {
    pub(crate) fn new(observer: &'o mut dyn TaskObserver, every: u64) -> Self {
        Self {
            observer,
            every: every.max(1),
            next_report: every.max(1),
            env_steps: 0,
            falls: 0,
            phase: "start".into(),
            fraction: 0.0,
            counters: BTreeMap::new(),
            curve: Vec::new(),
            trajectory: Vec::new(),
            stride: 1,
            phase_steps: 0,
        }
    }

    /// Starts a phase: a new trajectory beginning at `position`, and a report.
    pub(crate) fn phase(&mut self, name: &str, position: [f64; 2]) -> Result<()> {
        self.phase = name.to_owned();
        self.trajectory.clear();
        self.trajectory.push(position);
        self.stride = 1;
        self.phase_steps = 0;
        self.report()
    }

    /// Raises the completion estimate (it never goes back).
    pub(crate) fn set_fraction(&mut self, f: f64) {
        if f.is_finite() {
            self.fraction = self.fraction.max(f.clamp(0.0, 1.0));
        }
    }

    pub(crate) fn set(&mut self, counter: &str, value: f64) {
        self.counters.insert(counter.to_owned(), value);
    }

    /// Books one environment step; `true` when a report is due (call [`Self::report`] after
    /// updating the counters).
    pub(crate) fn step(&mut self, record: &StepRecord) -> bool {
        self.env_steps += 1;
        self.phase_steps += 1;
        if record.fell {
            self.falls += 1;
        }
        if self.phase_steps.is_multiple_of(self.stride) {
            self.trajectory
                .push([record.position[0], record.position[1]]);
            if self.trajectory.len() >= MAX_TRAJECTORY_POINTS {
                // Keep every other point and double the stride: the phase stays evenly sampled.
                let mut i = 0;
                self.trajectory.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
                self.stride *= 2;
            }
        }
        self.env_steps >= self.next_report
    }

    /// Sends a report; `Err(Cancelled)` when the observer says stop.
    pub(crate) fn report(&mut self) -> Result<()> {
        while self.next_report <= self.env_steps {
            self.next_report += self.every;
        }
        self.counters.insert("falls".into(), self.falls as f64);
        let p = TaskProgress {
            env_steps: self.env_steps,
            phase: self.phase.clone(),
            fraction: self.fraction,
            counters: self.counters.clone(),
        };
        if self.observer.progress(&p) {
            Ok(())
        } else {
            tracing::info!(env_steps = self.env_steps, phase = %self.phase, "task cancelled");
            Err(AgentError::Cancelled)
        }
    }

    pub(crate) fn point(&mut self, value: f64) {
        self.curve.push(CurvePoint {
            env_steps: self.env_steps,
            value,
        });
    }

    /// The result, with the final report (fraction 1).
    pub(crate) fn finish(
        mut self,
        task: TaskName,
        seed: u64,
        metrics: BTreeMap<String, f64>,
        graph: Option<GridGraph>,
        started: Instant,
    ) -> Result<TaskResult> {
        self.phase = "done".into();
        self.fraction = 1.0;
        self.report()?;
        Ok(TaskResult {
            task,
            seed,
            metrics,
            curve: self.curve,
            graph,
            trajectory: self.trajectory,
            env_steps: self.env_steps,
            falls: self.falls,
            wall_secs: started.elapsed().as_secs_f64(),
        })
    }
}

/// The agent's x-y.
pub(crate) fn position<E: Environment + ?Sized>(env: &E) -> [f64; 2] {
    let o = env.observation();
    [
        o.mid.first().copied().unwrap_or(f64::NAN),
        o.mid.get(1).copied().unwrap_or(f64::NAN),
    ]
}

pub(crate) fn graph_counters(run: &mut Run<'_>, graph: &GridGraph) {
    let c = graph.counts();
    run.set("nodes_visited", c.visited as f64);
    run.set("edges_feasible", c.feasible as f64);
    run.set("edges_blocked", c.blocked as f64);
    run.set("edges_known", (c.feasible + c.blocked) as f64);
}

/// How an exploration phase ended.
pub(crate) struct Explored {
    pub(crate) graph: GridGraph,
    pub(crate) steps: u64,
    pub(crate) complete: bool,
}

/// Explores from where the agent stands; after every step `watch` sees the position and may
/// stop the phase (a reward fired). The fraction estimate runs from `f0` to `f1` with the
/// share of visited nodes among visited plus frontier nodes.
#[allow(clippy::too_many_arguments)]
pub(crate) fn explore_phase<E, P>(
    env: &mut E,
    policies: &P,
    dynamics: &DynamicsSet,
    graph: GridGraph,
    cfg: ExploreConfig,
    run: &mut Run<'_>,
    (f0, f1): (f64, f64),
    watch: &mut dyn FnMut(&mut Run<'_>, [f64; 2]) -> bool,
) -> Result<Explored>
where
    E: Environment + ?Sized,
    P: BehaviourPolicies + ?Sized,
{
    run.phase("explore", position(env))?;
    let mut explorer = Explorer::new(env, graph, &cfg)?;
    let mut stopped = false;
    while !explorer.is_done() {
        let s = explorer.step(env, policies, dynamics)?;
        let due = run.step(&s.record);
        if watch(run, [s.record.position[0], s.record.position[1]]) {
            stopped = true;
        }
        if due || stopped || explorer.is_done() {
            let p = explorer.progress();
            graph_counters(run, explorer.graph());
            run.set("frontier", p.frontier as f64);
            let known = (p.graph.visited + p.frontier).max(1) as f64;
            run.set_fraction(f0 + (f1 - f0) * p.graph.visited as f64 / known);
            run.report()?;
        }
        if stopped {
            break;
        }
    }
    let status = explorer.status();
    let steps = explorer.steps();
    let graph = explorer.finish().graph;
    tracing::debug!(steps, ?status, stopped, "exploration phase over");
    Ok(Explored {
        graph,
        steps,
        complete: status == ExploreStatus::Explored,
    })
}

/// Follows the graph from where the agent stands to the node nearest `goal` (Algorithm 1);
/// `watch` may stop the leg after any step. Returns the follower's result, the updated graph
/// and whether `watch` stopped it.
#[allow(clippy::too_many_arguments)]
pub(crate) fn follow_phase<E, P>(
    env: &mut E,
    policies: &P,
    dynamics: &DynamicsSet,
    graph: GridGraph,
    goal: [f64; 2],
    cfg: FollowConfig,
    run: &mut Run<'_>,
    watch: &mut dyn FnMut(&mut Run<'_>, [f64; 2]) -> bool,
) -> Result<(FollowResult, GridGraph, bool)>
where
    E: Environment + ?Sized,
    P: BehaviourPolicies + ?Sized,
{
    let mut follower = PathFollower::new(env, graph, goal, &cfg)?;
    let mut stopped = false;
    while !follower.is_done() {
        let s = follower.step(env, policies, dynamics)?;
        let due = run.step(&s.record);
        if watch(run, [s.record.position[0], s.record.position[1]]) {
            stopped = true;
        }
        if due {
            graph_counters(run, follower.graph());
            run.report()?;
        }
        if stopped {
            break;
        }
    }
    let (result, graph) = follower.finish();
    Ok((result, graph, stopped))
}
