//! Navigation to a goal over the learnt graph, streamed step by step.

use super::videos::{Filming, walk_overlay};
use super::*;
use hrl_sim::Overlay;

/// One step of a navigation, for the stream.
#[derive(Debug, Clone, PartialEq)]
pub struct NavStep {
    /// The mid level's record of the step.
    pub record: StepRecord,
    /// The name of the behaviour that ran.
    pub behaviour_name: String,
}

/// How a navigation ended.
#[derive(Debug, Clone, PartialEq)]
pub struct NavSummary {
    /// "reached", "unreachable" or "budget_exhausted".
    pub status: &'static str,
    /// Whether the goal (graph mode: its node) was reached.
    pub reached: bool,
    /// Environment steps taken.
    pub steps: u64,
    /// Falls.
    pub falls: u64,
    /// Distance from the final position to the goal (graph mode: its node).
    pub final_distance: f64,
    /// Final position.
    pub final_position: [f64; 2],
    /// The goal asked for.
    pub goal: [f64; 2],
    /// Plans made (graph mode).
    pub plans: u32,
    /// Edges found blocked (graph mode).
    pub blocked_edges: u32,
    /// SVG picture of the graph, the path taken and the goal.
    pub svg: String,
    /// The video, when one was asked for.
    pub video: Option<VideoView>,
}

/// What a navigation stream carries.
#[derive(Debug, Clone, PartialEq)]
pub enum NavEvent {
    /// One environment step.
    Step(NavStep),
    /// The end (always the last event of a navigation that was not stopped by an error).
    Done(Box<NavSummary>),
}

/// What a Navigate call asks for (validated).
#[derive(Debug, Clone, PartialEq)]
pub struct NavigateParams {
    /// Goal (x, y).
    pub goal: [f64; 2],
    /// Step budget.
    pub max_steps: u64,
    /// Ignore the graph and go straight with the mid level.
    pub direct: bool,
    /// The call's deadline (`grpc-timeout`): the work stops there.
    pub deadline: Option<Instant>,
    /// A video to record.
    pub video: Option<VideoSpec>,
}

impl Agents {
    /// Starts a navigation and returns its event stream (a bounded channel: the work waits for
    /// a slow reader and stops when the receiver is dropped). Blocking (loading the library).
    pub fn navigate(
        self: &Arc<Self>,
        id: &str,
        params: NavigateParams,
    ) -> Result<mpsc::Receiver<Result<NavEvent, ServerError>>, ServerError> {
        let record = self.record(id)?;
        if let Some(v) = &params.video {
            self.videos.check_frames(v, params.max_steps)?;
        }
        let brain = self.load_brain(&record.library_id)?;
        let graph = self.load_graph(&record)?;
        if !params.direct && !graph.covers(params.goal) {
            let o = graph.origin();
            let s = graph.shape();
            let sp = graph.spacing();
            let far = [
                o[0] + (s[0].saturating_sub(1)) as f64 * sp[0],
                o[1] + (s[1].saturating_sub(1)) as f64 * sp[1],
            ];
            return Err(ServerError::invalid(
                "goal",
                format!(
                    "({}, {}) lies outside the agent's graph (nodes from ({}, {}) to ({}, {})); \
                     pick a goal inside it, or set direct to go straight with the mid level",
                    params.goal[0], params.goal[1], o[0], o[1], far[0], far[1]
                ),
            ));
        }
        let (claim, guard) = self.begin_work(&record, "navigating".to_owned())?;
        let (tx, rx) = mpsc::channel(256);
        let this = Arc::clone(self);
        let agent = id.to_owned();
        let job = Box::new(move |env: &mut AntEnv, ctx: &RunContext| {
            let work = guard;
            hrl_agent::enable_flush_denormals();
            let span = tracing::info_span!("navigate", agent = %agent, goal = ?params.goal, direct = params.direct);
            let _entered = span.enter();
            let result = this.run_navigate(env, ctx, &agent, &brain, graph, &params, &tx);
            // Free the agent and its environment before the caller hears of the end.
            drop(work);
            ctx.release();
            let last = match result {
                Ok(Some(summary)) => Ok(NavEvent::Done(Box::new(summary))),
                Ok(None) => return,
                Err(e) => {
                    tracing::warn!(error = %e, "navigation failed");
                    Err(e)
                }
            };
            let _ = tx.blocking_send(last);
        });
        claim.run(job)?;
        Ok(rx)
    }

    #[allow(clippy::too_many_arguments)]
    fn run_navigate(
        &self,
        env: &mut AntEnv,
        ctx: &RunContext,
        id: &str,
        brain: &Brain,
        graph: GridGraph,
        params: &NavigateParams,
        tx: &mpsc::Sender<Result<NavEvent, ServerError>>,
    ) -> Result<Option<NavSummary>, ServerError> {
        let names: Vec<String> = brain
            .library
            .manifest()
            .behaviours
            .iter()
            .map(|b| b.name.clone())
            .collect();
        let nav = navigation_config();
        let send = |record: StepRecord| -> bool {
            let behaviour_name = names.get(record.behaviour).cloned().unwrap_or_default();
            tx.blocking_send(Ok(NavEvent::Step(NavStep {
                record,
                behaviour_name,
            })))
            .is_ok()
        };
        let mut gone = false;
        let late = || params.deadline.is_some_and(|d| Instant::now() >= d);
        let mut path = vec![xy(&env.observation().mid)];
        let mut send = |record: StepRecord| -> bool {
            let at = xy(&record.position);
            path.push(at);
            lock(&self.positions).insert(id.to_owned(), at);
            send(record)
        };
        let film = |env: &AntEnv, first: &dyn Fn() -> Overlay| {
            params
                .video
                .as_ref()
                .map(|v| Filming::start(env, v, self.videos.max_frames(), first))
                .transpose()
        };
        let goal = Some(params.goal);
        let mut filming;
        let (mut summary, graph) = if params.direct {
            let mut n = Navigator::new(env, &params.goal, params.max_steps, &nav)?;
            let draw = || walk_overlay(&graph, &[], None, goal);
            filming = film(env, &draw)?;
            while !n.is_done() && !ctx.stopping() && !late() {
                let r = n.step(env, &brain.library, &brain.dynamics)?;
                if let Some(f) = filming.as_mut() {
                    f.step(env, draw);
                }
                if !send(r) {
                    gone = true;
                    break;
                }
            }
            let r = n.finish();
            let status = match r.status {
                NavigationStatus::Reached => "reached",
                NavigationStatus::BudgetExhausted | NavigationStatus::Running => "budget_exhausted",
            };
            let s = NavSummary {
                status,
                reached: r.reached,
                steps: r.steps,
                falls: r.falls,
                final_distance: r.final_distance,
                final_position: xy(&r.final_position),
                goal: params.goal,
                plans: 0,
                blocked_edges: 0,
                svg: String::new(),
                video: None,
            };
            (s, graph)
        } else {
            let cfg = FollowConfig {
                budget: params.max_steps,
                navigation: nav,
                ..FollowConfig::default()
            };
            let mut f = PathFollower::new(env, graph, params.goal, &cfg)?;
            let draw =
                |f: &PathFollower| walk_overlay(f.graph(), f.remaining_path(), f.subgoal(), goal);
            filming = film(env, &|| draw(&f))?;
            while !f.is_done() && !ctx.stopping() && !late() {
                let step = f.step(env, &brain.library, &brain.dynamics)?;
                if let Some(rec) = filming.as_mut() {
                    rec.step(env, || draw(&f));
                }
                if !send(step.record) {
                    gone = true;
                    break;
                }
            }
            let (r, graph) = f.finish();
            let status = match r.status {
                FollowStatus::Reached => "reached",
                FollowStatus::Unreachable => "unreachable",
                FollowStatus::BudgetExhausted | FollowStatus::Running => "budget_exhausted",
            };
            let s = NavSummary {
                status,
                reached: r.reached,
                steps: r.steps,
                falls: r.falls,
                final_distance: r.final_distance,
                final_position: r.final_position,
                goal: params.goal,
                plans: u32::try_from(r.plans.len()).unwrap_or(u32::MAX),
                blocked_edges: u32::try_from(r.blocked.len()).unwrap_or(u32::MAX),
                svg: String::new(),
                video: None,
            };
            (s, graph)
        };
        self.persist_after_work(id, &graph, summary.final_position, |r| {
            r.navigate_steps += summary.steps;
            r.falls += summary.falls;
        })?;
        let record = self.record(id)?;
        summary.svg = picture(&record, &graph, &thin(&path), &[params.goal]);
        if let Some(f) = filming.filter(|_| !gone) {
            summary.video = Some(self.videos.save(
                VideoSubject::of_agent(id, "navigate"),
                None,
                f.finish()?,
                summary.steps,
            )?);
        }
        if gone {
            tracing::info!(
                steps = summary.steps,
                "the caller went away; navigation stopped"
            );
            return Ok(None);
        }
        if ctx.stopping() {
            return Err(ServerError::ShuttingDown);
        }
        if summary.status == "budget_exhausted" && summary.steps < params.max_steps && late() {
            return Err(ServerError::DeadlineExceeded {
                message: format!(
                    "agent '{id}': the call's deadline passed after {} of at most {} navigation \
                     steps; the ant stays where it got to and the graph is saved; ask for fewer \
                     steps or a longer deadline",
                    summary.steps, params.max_steps
                ),
            });
        }
        tracing::info!(
            status = summary.status,
            steps = summary.steps,
            final_distance = summary.final_distance,
            "navigation finished"
        );
        Ok(Some(summary))
    }
}
