//! The worker thread of one environment: its command loop and the stepping of a batch.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Instant;

use hrl_sim::{AntEnv, Frame, FrameRequest, Observation, Overlay, Renderer, SimError};
use tokio::sync::oneshot;

use super::state::{
    Action, Counters, EnvInfo, EnvSnapshot, EnvSummary, RawState, StepBatch, StepOptions,
    StepTransition, StopReason,
};
use crate::metrics;

/// What agent work running on an environment's worker thread can look at.
#[derive(Debug, Clone)]
pub struct RunContext {
    pub(super) stop: Arc<AtomicBool>,
    pub(super) busy: Arc<Mutex<Option<String>>>,
}

impl RunContext {
    /// Whether the pool is shutting down: the work should stop at its next step.
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Acquire)
    }

    /// Releases the claim before the job returns, for work that is done with the environment
    /// and is about to report its end: a caller acting on that report finds the environment
    /// free. The job must not touch the environment after this.
    pub fn release(&self) {
        *self.busy.lock().unwrap_or_else(PoisonError::into_inner) = None;
    }
}

/// Agent work run on an environment's worker thread with the environment itself, so that an
/// exploration or a navigation steps MuJoCo without a channel round trip per step. It reports
/// through channels of its own.
pub type RunJob = Box<dyn FnOnce(&mut AntEnv, &RunContext) + Send>;

/// What a worker looks at between actions to stop a batch early.
#[derive(Debug, Clone, Default)]
pub(super) struct StopSignal {
    /// Set when the caller's future is dropped.
    pub(super) cancelled: Arc<AtomicBool>,
    /// The caller's deadline.
    pub(super) deadline: Option<Instant>,
    /// The worker's shutdown flag (set by the worker thread when it takes the command).
    pub(super) shutdown: Option<Arc<AtomicBool>>,
}

impl StopSignal {
    pub(super) fn check(&self) -> Option<StopReason> {
        if self
            .shutdown
            .as_ref()
            .is_some_and(|s| s.load(Ordering::Relaxed))
        {
            Some(StopReason::ShuttingDown)
        } else if self.cancelled.load(Ordering::Relaxed) {
            Some(StopReason::Cancelled)
        } else if self.deadline.is_some_and(|d| Instant::now() >= d) {
            Some(StopReason::Deadline)
        } else {
            None
        }
    }
}

/// Sets the flag when dropped while armed: an RPC future dropped mid-await (client gone,
/// deadline passed) thereby tells its worker to stop instead of finishing work nobody wants.
pub(super) struct CancelOnDrop {
    pub(super) flag: Arc<AtomicBool>,
    pub(super) armed: bool,
}

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        if self.armed {
            self.flag.store(true, Ordering::Relaxed);
        }
    }
}

pub(super) type Reply<T> = oneshot::Sender<Result<T, SimError>>;

/// Messages to a worker thread.
pub(super) enum Command {
    Reset {
        state: Option<RawState>,
        seed: Option<u64>,
        reply: Reply<EnvSnapshot>,
    },
    Step {
        actions: Vec<Action>,
        options: StepOptions,
        stop: StopSignal,
        reply: Reply<StepBatch>,
    },
    State {
        reply: Reply<EnvSnapshot>,
    },
    Render {
        request: FrameRequest,
        overlay: Option<Overlay>,
        reply: Reply<(Frame, u64)>,
    },
    /// Agent work that drives the environment itself (see [`super::EnvPool::claim`]).
    Run {
        job: RunJob,
    },
    Stop,
}

/// A handle on one worker thread.
pub(super) struct Worker {
    pub(super) info: Arc<EnvInfo>,
    pub(super) tx: mpsc::Sender<Command>,
    /// Creation totals, published by the worker after every command so that listing never
    /// waits behind a long batch.
    pub(super) steps: Arc<AtomicU64>,
    pub(super) falls: Arc<AtomicU64>,
    /// Who holds the environment for agent work (None: free for plain calls).
    pub(super) busy: Arc<Mutex<Option<String>>>,
    /// Set at shutdown so that running agent work stops at its next step.
    pub(super) abort: Arc<AtomicBool>,
    /// When a client last called on it, ms since the pool's epoch.
    pub(super) touched_ms: AtomicU64,
    /// StepStream calls bound to it now: an open stream holds the environment.
    pub(super) streams: std::sync::atomic::AtomicUsize,
    pub(super) thread: Mutex<Option<JoinHandle<()>>>,
}

impl Worker {
    /// Asks the thread to stop after the commands already queued, and hands back its handle.
    pub(super) fn stop(&self) -> Option<JoinHandle<()>> {
        self.abort.store(true, Ordering::Release);
        // A send error means the thread is already gone; joining still reaps it.
        let _ = self.tx.send(Command::Stop);
        self.thread
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take()
    }

    pub(super) fn summary(&self) -> EnvSummary {
        EnvSummary {
            info: Arc::clone(&self.info),
            steps: self.steps.load(Ordering::Relaxed),
            falls: self.falls.load(Ordering::Relaxed),
        }
    }
}

/// Joins a worker thread, logging (not propagating) a panic: the env is gone either way.
pub(super) fn join_worker(id: &str, handle: JoinHandle<()>) {
    if handle.join().is_err() {
        tracing::error!(env = id, "environment worker thread had panicked");
    }
}

/// What a worker publishes for readers on other threads.
#[derive(Clone, Copy)]
pub(super) struct Published<'a> {
    pub(super) steps: &'a AtomicU64,
    pub(super) falls: &'a AtomicU64,
    pub(super) busy: &'a Arc<Mutex<Option<String>>>,
    pub(super) abort: &'a Arc<AtomicBool>,
}

pub(super) fn snapshot(env: &AntEnv, observation: Observation, id: &str) -> EnvSnapshot {
    EnvSnapshot {
        id: id.to_owned(),
        observation,
        qpos: env.qpos().to_vec(),
        qvel: env.qvel().to_vec(),
        counters: Counters::of(env),
    }
}

/// The worker loop: serve commands until `Stop` or until every sender is gone.
pub(super) fn run_worker(
    mut env: AntEnv,
    id: &str,
    rx: &mpsc::Receiver<Command>,
    published: &Published<'_>,
) {
    let Published {
        steps,
        falls,
        busy,
        abort,
    } = *published;
    // Its GL context is made at the first frame: an environment that never renders pays nothing.
    let mut renderer = Renderer::new();
    while let Ok(cmd) = rx.recv() {
        match cmd {
            Command::Reset { state, seed, reply } => {
                if let Some(seed) = seed {
                    env.reseed(seed);
                }
                let result = match state {
                    None => Ok(env.reset()),
                    Some(s) => env.reset_to(&s.qpos, &s.qvel),
                }
                .map(|obs| snapshot(&env, obs, id));
                // The caller may have gone (cancelled RPC); the reset happened regardless.
                let _ = reply.send(result);
            }
            Command::Step {
                actions,
                options,
                stop,
                reply,
            } => {
                let before = env.total_steps();
                // A batch still running when the grace period ends stops at its next action.
                let stop = StopSignal {
                    shutdown: Some(Arc::clone(abort)),
                    ..stop
                };
                let result = step_batch(&mut env, &mut renderer, &actions, &options, &stop);
                metrics::add_env_steps(env.total_steps().saturating_sub(before));
                if let Ok(StepBatch {
                    stopped: Some(why),
                    done,
                    ..
                }) = &result
                {
                    tracing::info!(reason = ?why, done, total = actions.len(), "step batch stopped early");
                }
                steps.store(env.total_steps(), Ordering::Relaxed);
                falls.store(env.total_falls(), Ordering::Relaxed);
                let _ = reply.send(result);
            }
            Command::State { reply } => {
                let obs = env.observation();
                let _ = reply.send(Ok(snapshot(&env, obs, id)));
            }
            Command::Render {
                request,
                overlay,
                reply,
            } => {
                let frame = renderer.render_with(&mut env, &request, overlay.as_ref());
                let _ = reply.send(frame.map(|f| (f, env.steps())));
            }
            Command::Run { job } => {
                let before = env.total_steps();
                let ctx = RunContext {
                    stop: Arc::clone(abort),
                    busy: Arc::clone(busy),
                };
                let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    job(&mut env, &ctx);
                }));
                if ran.is_err() {
                    tracing::error!("agent work panicked on this environment's worker");
                }
                metrics::add_env_steps(env.total_steps().saturating_sub(before));
                steps.store(env.total_steps(), Ordering::Relaxed);
                falls.store(env.total_falls(), Ordering::Relaxed);
                *busy.lock().unwrap_or_else(PoisonError::into_inner) = None;
            }
            Command::Stop => break,
        }
    }
}

pub(super) fn step_batch(
    env: &mut AntEnv,
    renderer: &mut Renderer,
    actions: &[Action],
    options: &StepOptions,
    stop: &StopSignal,
) -> Result<StepBatch, SimError> {
    let n = actions.len();
    let mut transitions = Vec::with_capacity(if options.last_only { 1 } else { n });
    let mut frames = Vec::new();
    for (i, a) in actions.iter().enumerate() {
        // Checked before every action: an atomic load and a clock read, ~1% of a step.
        if let Some(why) = stop.check() {
            return Ok(StepBatch {
                transitions,
                counters: Counters::of(env),
                done: i,
                stopped: Some(why),
                frames,
            });
        }
        let out = env.step(a)?;
        if let Some(f) = &options.frames
            && env.steps().is_multiple_of(f.every)
        {
            frames.push((env.steps(), renderer.render(env, &f.request)?));
        }
        if options.last_only && i + 1 < n {
            continue;
        }
        let raw = options.include_raw.then(|| RawState {
            qpos: env.qpos().to_vec(),
            qvel: env.qvel().to_vec(),
        });
        transitions.push(StepTransition {
            observation: out.observation,
            fell: out.fell,
            raw,
            terminated: out.terminated,
            reward: out.ant_v5_reward,
        });
    }
    Ok(StepBatch {
        transitions,
        counters: Counters::of(env),
        done: n,
        stopped: None,
        frames,
    })
}
