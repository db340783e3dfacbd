//! Exploration: Algorithm 1's reward-free graph learning on the agent's environment,
//! checkpointed and resumed after a restart.

use super::videos::{Filming, walk_overlay};
use super::*;

impl Agents {
    /// Starts an exploration of `budget` steps (validated) on the agent's environment and
    /// returns its operation. Blocking (SQLite, loading the library).
    pub fn explore(
        self: &Arc<Self>,
        id: &str,
        budget: u64,
        video: Option<VideoSpec>,
    ) -> Result<OperationRecord, ServerError> {
        let record = self.record(id)?;
        if let Some(v) = &video {
            self.videos.check_frames(v, budget)?;
        }
        let progress = TrainingProgress {
            counters: BTreeMap::from([
                ("env_steps".to_owned(), 0.0),
                ("work_done".to_owned(), 0.0),
                ("work_total".to_owned(), budget as f64),
            ]),
            ..TrainingProgress::default()
        };
        let spec = json!({ "agent_id": id, "budget": budget, "video": video }).to_string();
        let leg = ExploreLeg {
            budget,
            done: 0,
            video,
        };
        self.start_explore(&record, leg, |tracked| {
            tracked.start(OperationKind::Explore, spec, progress)
        })
    }

    /// Claims the agent's environment, registers the operation (`register`) and runs `leg`
    /// of an exploration on the environment's thread.
    fn start_explore(
        self: &Arc<Self>,
        record: &AgentRecord,
        leg: ExploreLeg,
        register: impl FnOnce(&crate::tracked::Registry) -> Result<Arc<Tracked>, ServerError>,
    ) -> Result<OperationRecord, ServerError> {
        let id = record.id.as_str();
        let brain = self.load_brain(&record.library_id)?;
        let graph = self.load_graph(record)?;
        let cfg = ExploreConfig {
            budget: leg.budget - leg.done,
            navigation: navigation_config(),
            ..ExploreConfig::default()
        };
        cfg.validate().map_err(|e| config_error(e, "explore"))?;
        // The claim first, so that a busy environment is an error before any record exists.
        let (claim, guard) = self.begin_work(record, "exploring".to_owned())?;
        let t = register(self.jobs.tracked())?;
        let what = format!("exploring (operation {})", t.id());
        lock(&self.working).insert(id.to_owned(), what);
        let op = t.record();
        let this = Arc::clone(self);
        let agent = id.to_owned();
        let tt = Arc::clone(&t);
        let job = Box::new(move |env: &mut AntEnv, ctx: &RunContext| {
            let work = guard;
            hrl_agent::enable_flush_denormals();
            let span = tracing::info_span!("explore", op = %tt.id(), agent = %agent);
            let _entered = span.enter();
            let outcome = this.run_explore(env, ctx, &tt, &agent, brain, graph, &cfg, &leg);
            // Free the agent and its environment before watchers hear of the end.
            drop(work);
            ctx.release();
            tt.finish(outcome);
        });
        if let Err(e) = claim.run(job) {
            t.finish(Outcome::failed(ServerError::WorkerStopped {
                id: record.env_id.clone(),
            }));
            return Err(e);
        }
        Ok(op)
    }

    /// Goes on with the explorations a restart interrupted, each under its own id: a new
    /// environment like the agent's, the ant put back where the last checkpoint saw it, the
    /// graph as saved then, and the budget that was left. One that cannot go on is FAILED with
    /// what was kept. Called once at start-up, after the job manager has counted crashes.
    pub async fn restart_explorations(self: &Arc<Self>) -> Result<(), ServerError> {
        let this = Arc::clone(self);
        let ops = crate::runtime::blocking(move || this.store.unfinished_operations()).await?;
        for op in ops.into_iter().filter(|o| o.kind == OperationKind::Explore) {
            let id = op.id.clone();
            if let Err(e) = self.restart_exploration(op.clone()).await {
                let counter = |k: &str| op.progress.counters.get(k).copied().unwrap_or(0.0);
                let message = format!(
                    "interrupted by a server restart at step {} of {} and could not go on ({e}); \
                     the agent keeps the graph learnt up to step {} (saved every \
                     agents.explore_checkpoint_steps): attach an environment (hrl agent attach \
                     AGENT --env ENV) and explore again",
                    counter("env_steps"),
                    counter("work_total"),
                    counter("graph_saved_at_step"),
                );
                tracing::warn!(op = %id, "{message}");
                let this = Arc::clone(self);
                crate::runtime::blocking(move || {
                    this.jobs
                        .tracked()
                        .restart(op, "cannot go on")?
                        .finish(Outcome::failed(ServerError::precondition(message)));
                    Ok(())
                })
                .await?;
            }
        }
        Ok(())
    }

    async fn restart_exploration(
        self: &Arc<Self>,
        mut op: OperationRecord,
    ) -> Result<(), ServerError> {
        #[derive(Deserialize)]
        struct Spec {
            agent_id: String,
            budget: u64,
            #[serde(default)]
            video: Option<VideoSpec>,
        }
        let spec: Spec = serde_json::from_str(&op.spec_json)
            .map_err(|e| ServerError::Store(format!("the stored spec: {e}")))?;
        let this = Arc::clone(self);
        let agent = spec.agent_id.clone();
        // The new environment belongs to the agent's owner, as the old one did.
        let (mut record, owner) = crate::runtime::blocking(move || {
            let owner = crate::owners::Owners::new(Arc::clone(&this.store))
                .owner(crate::owners::Resource::Agent, &agent)?;
            Ok((this.record(&agent)?, owner))
        })
        .await?;
        let pose = record.explore_pose.clone().ok_or_else(|| {
            ServerError::precondition("no checkpoint of the ant's pose was saved")
        })?;
        // The pose is saved with the graph; the operation's counters are persisted less often,
        // so after a crash they can be older than the graph (they said step 0 before).
        let done = pose.op_steps.unwrap_or_else(|| {
            op.progress
                .counters
                .get("graph_saved_at_step")
                .copied()
                .unwrap_or(0.0) as u64
        });
        for key in ["graph_saved_at_step", "env_steps", "work_done"] {
            op.progress.counters.insert(key.to_owned(), done as f64);
        }
        let env = self
            .pool
            .create(crate::env_pool::EnvSpec {
                config: pose.env.clone(),
                arena_name: record.arena_name.clone(),
                created_by: format!("the server (resuming agent {})", record.id),
                lease: None,
                owner,
            })
            .await?;
        let env_id = env.info.id.clone();
        self.pool
            .reset(
                &env_id,
                Some(crate::env_pool::RawState {
                    qpos: pose.qpos,
                    qvel: pose.qvel,
                }),
            )
            .await?;
        record.env_id = env_id.clone();
        record.updated_ms = now_ms();
        let this = Arc::clone(self);
        crate::runtime::blocking(move || {
            this.store.put_agent(&record)?;
            let leg = ExploreLeg {
                budget: spec.budget,
                done: done.min(spec.budget),
                video: spec.video,
            };
            let how = format!(
                "went on from step {} in a new environment {env_id}, with the ant where the \
                 last checkpoint saw it",
                leg.done
            );
            this.start_explore(&record, leg, |tracked| tracked.restart(op, &how))
                .map(|_| ())
        })
        .await
    }

    #[allow(clippy::too_many_arguments)]
    fn run_explore(
        &self,
        env: &mut AntEnv,
        ctx: &RunContext,
        t: &Tracked,
        id: &str,
        brain: Brain,
        graph: GridGraph,
        cfg: &ExploreConfig,
        leg: &ExploreLeg,
    ) -> Outcome {
        let mut explorer = match Explorer::new(env, graph, cfg) {
            Ok(e) => e,
            Err(e) => return Outcome::failed(e),
        };
        let draw = |e: &Explorer| {
            let target = e.target().map(|n| e.graph().position(n));
            walk_overlay(e.graph(), e.remaining_path(), e.subgoal(), target)
        };
        let mut filming = match leg
            .video
            .as_ref()
            .map(|v| Filming::start(env, v, self.videos.max_frames(), || draw(&explorer)))
            .transpose()
        {
            Ok(f) => f,
            Err(e) => return Outcome::failed(e),
        };
        let started = std::time::Instant::now();
        let publish = |e: &Explorer| {
            let p = e.progress();
            let g = p.graph;
            let secs = started.elapsed().as_secs_f64();
            let rate = if secs > 0.0 {
                p.env_steps as f64 / secs
            } else {
                0.0
            };
            // An upper bound: the maze may be explored before the budget is spent.
            let left = cfg.budget.saturating_sub(p.env_steps) as f64;
            let eta = (rate > 0.0 && secs >= 1.0).then(|| left / rate);
            let counters = BTreeMap::from([
                ("env_steps".to_owned(), (leg.done + p.env_steps) as f64),
                ("work_done".to_owned(), (leg.done + p.env_steps) as f64),
                ("work_total".to_owned(), leg.budget as f64),
                ("nodes".to_owned(), g.nodes as f64),
                ("nodes_visited".to_owned(), g.visited as f64),
                ("edges_known".to_owned(), (g.feasible + g.blocked) as f64),
                ("edges_feasible".to_owned(), g.feasible as f64),
                ("edges_blocked".to_owned(), g.blocked as f64),
                ("falls".to_owned(), p.falls as f64),
                ("frontier".to_owned(), p.frontier as f64),
                ("targets_reached".to_owned(), p.targets_reached as f64),
                ("failed_attempts".to_owned(), p.failed_attempts as f64),
                ("x".to_owned(), p.position[0]),
                ("y".to_owned(), p.position[1]),
            ]);
            t.update(|r| {
                r.progress.env_steps_per_sec = rate;
                r.progress.eta_seconds = eta;
                // Merged, not replaced: checkpoints set graph_saved_at_step.
                r.progress.counters.extend(counters);
            });
            lock(&self.positions).insert(id.to_owned(), p.position);
        };
        publish(&explorer);
        let mut stop: Option<&'static str> = None;
        let mut error: Option<ServerError> = None;
        // What the agent's record holds of this exploration: each checkpoint adds what the
        // exploration did since the one before.
        // A checkpoint also saves where the ant is, for a restart to go on from (`going_on`);
        // the last one clears it.
        let mut saved = (0_u64, 0_u64);
        let mut checkpoint =
            |explorer: &Explorer, env: &AntEnv, going_on: bool| -> Result<(), ServerError> {
                let p = explorer.progress();
                self.persist_after_work(id, explorer.graph(), p.position, |r| {
                    r.explore_steps += p.env_steps - saved.0;
                    r.falls += p.falls - saved.1;
                    r.explore_pose = going_on.then(|| SavedPose {
                        env: env.config().clone(),
                        qpos: env.qpos().to_vec(),
                        qvel: env.qvel().to_vec(),
                        op_steps: Some(leg.done + p.env_steps),
                    });
                })?;
                saved = (p.env_steps, p.falls);
                t.update(|r| {
                    r.progress.counters.insert(
                        "graph_saved_at_step".to_owned(),
                        (leg.done + p.env_steps) as f64,
                    );
                });
                Ok(())
            };
        let every = self.cfg.explore_checkpoint_steps.max(1);
        while !explorer.is_done() {
            if t.is_cancelled() {
                stop = Some("cancelled by request");
                break;
            }
            if ctx.stopping() || t.is_stopping() {
                stop = Some(SHUTTING_DOWN);
                break;
            }
            if let Err(e) = explorer.step(env, &brain.library, &brain.dynamics) {
                error = Some(e.into());
                break;
            }
            if let Some(rec) = filming.as_mut() {
                rec.step(env, || draw(&explorer));
            }
            if explorer.steps() % 100 == 0 {
                publish(&explorer);
            }
            if explorer.steps() % every == 0
                && let Err(e) = checkpoint(&explorer, env, true)
            {
                error = Some(e);
                break;
            }
        }
        publish(&explorer);
        let p = explorer.progress();
        if p.status == ExploreStatus::Explored {
            // Done before the budget ran out: all the work there was is done.
            t.update(|r| {
                let total = r
                    .progress
                    .counters
                    .get("work_total")
                    .copied()
                    .unwrap_or(0.0);
                r.progress.counters.insert("work_done".to_owned(), total);
            });
        }
        // A stop for shutdown leaves the pose, so that the next start goes on from here.
        let saved = checkpoint(&explorer, env, stop == Some(SHUTTING_DOWN));
        let status = match p.status {
            ExploreStatus::Running => "stopped",
            ExploreStatus::Explored => "explored",
            ExploreStatus::BudgetExhausted => "budget_exhausted",
        };
        let video = filming.map(|f| {
            f.finish().and_then(|recording| {
                self.videos.save(
                    VideoSubject::of_agent(id, "explore"),
                    Some(t.id()),
                    recording,
                    p.env_steps,
                )
            })
        });
        let video_id = match video.transpose() {
            Ok(v) => v.map(|v| v.record.id),
            Err(e) => return Outcome::failed(e),
        };
        let result = json!({
            "agent_id": id,
            "video_id": video_id,
            "status": status,
            "env_steps": leg.done + p.env_steps,
            "falls": p.falls,
            "nodes_visited": p.graph.visited,
            "edges_feasible": p.graph.feasible,
            "edges_blocked": p.graph.blocked,
            "targets_reached": p.targets_reached,
            "failed_attempts": p.failed_attempts,
            "position": p.position,
        })
        .to_string();
        if let Err(e) = saved {
            return Outcome::failed(e);
        }
        match (error, stop) {
            (Some(e), _) => Outcome::failed(e),
            (None, Some(SHUTTING_DOWN)) => Outcome::Interrupted {
                note: format!(
                    "the server stopped at step {}; the graph is saved and the next start goes \
                     on from here",
                    leg.done + p.env_steps
                ),
            },
            (None, Some(why)) => Outcome::Cancelled {
                result: Some(result),
                reason: format!("{why}; the graph learnt so far is saved"),
            },
            (None, None) => Outcome::Succeeded { result },
        }
    }
}
