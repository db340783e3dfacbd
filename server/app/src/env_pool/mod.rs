//! Live environments, each on its own OS thread.
//!
//! A worker thread owns one [`AntEnv`] and serves `Command`s from a channel in order, so
//! physics never runs on the tokio runtime and calls on one environment are serialised without
//! locks. Handlers send a command and await a tokio oneshot reply.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, PoisonError, RwLock};
use std::time::Instant;

use hrl_sim::{ACTION_DIM, AntEnv, EnvConfig, Frame, FrameRequest, Overlay, SimError};
use tokio::sync::oneshot;

use crate::error::ServerError;
use crate::metrics;

mod claim;
mod state;
mod worker;

pub use claim::EnvClaim;
pub use state::{
    Action, Counters, EnvInfo, EnvSnapshot, EnvSpec, EnvSummary, FrameEvery, RawState, StepBatch,
    StepOptions, StepTransition, StopReason,
};
use worker::{
    CancelOnDrop, Command, Published, Reply, StopSignal, Worker, join_worker, run_worker,
};
pub use worker::{RunContext, RunJob};

/// All live environments.
pub struct EnvPool {
    workers: RwLock<HashMap<String, Arc<Worker>>>,
    /// Live plus being-created environments, so that the limit holds under concurrent creates.
    reserved: AtomicUsize,
    max_environments: usize,
    /// `limits.environment_idle_secs`: an environment nobody has called on for this long, with
    /// no stream open and no agent work, is deleted (None: never).
    idle_after: Option<std::time::Duration>,
    /// When each lease was last renewed (ms since `epoch`): a call on any of its environments
    /// or RenewLease. An environment's idle time counts from its own last call or its lease's
    /// renewal, whichever is later.
    leases: Mutex<HashMap<String, u64>>,
    /// The origin of `Worker::touched_ms`.
    epoch: Instant,
    sequence: AtomicU64,
    shutting_down: AtomicBool,
}

impl std::fmt::Debug for EnvPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EnvPool")
            .field("reserved", &self.reserved.load(Ordering::Relaxed))
            .field("max_environments", &self.max_environments)
            .finish_non_exhaustive()
    }
}

/// Releases a reserved slot unless the environment made it into the pool.
struct SlotGuard<'a> {
    reserved: &'a AtomicUsize,
    armed: bool,
}

impl Drop for SlotGuard<'_> {
    fn drop(&mut self) {
        if self.armed {
            self.reserved.fetch_sub(1, Ordering::AcqRel);
        }
    }
}

/// When `w` was last used: its own last call, or its lease's renewal if later.
fn last_renewed(w: &Worker, leases: &HashMap<String, u64>) -> u64 {
    let own = w.touched_ms.load(Ordering::Acquire);
    w.info
        .lease
        .as_ref()
        .and_then(|l| leases.get(l))
        .map_or(own, |&l| own.max(l))
}

fn new_id() -> String {
    let u = uuid::Uuid::new_v4().simple().to_string();
    format!("env-{}", &u[..12])
}

impl EnvPool {
    /// An empty pool holding at most `max_environments` environments, deleting those idle for
    /// `idle_after` when [`EnvPool::reap_idle`] runs.
    pub fn new(max_environments: usize, idle_after: Option<std::time::Duration>) -> Self {
        Self {
            workers: RwLock::new(HashMap::new()),
            reserved: AtomicUsize::new(0),
            max_environments,
            idle_after,
            leases: Mutex::new(HashMap::new()),
            epoch: Instant::now(),
            sequence: AtomicU64::new(0),
            shutting_down: AtomicBool::new(false),
        }
    }

    fn reserve(&self) -> Result<SlotGuard<'_>, ServerError> {
        let max = self.max_environments;
        self.reserved
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
                (n < max).then_some(n + 1)
            })
            .map_err(|n| ServerError::LimitExceeded {
                message: format!(
                    "cannot create another environment: {n} exist or are being created, the limit \
                     is {max} (limits.max_environments){}; delete some first (hrl env list, hrl \
                     env delete ID)",
                    self.who_holds()
                ),
            })?;
        Ok(SlotGuard {
            reserved: &self.reserved,
            armed: true,
        })
    }

    /// Who created the live environments and when idle ones go, for the limit's message.
    fn who_holds(&self) -> String {
        let workers = self.workers.read().unwrap_or_else(PoisonError::into_inner);
        let mut by_holder: std::collections::BTreeMap<String, usize> = Default::default();
        for w in workers.values() {
            let holder = match &w.info.lease {
                Some(lease) => format!("{} (lease '{lease}')", w.info.created_by),
                None => w.info.created_by.clone(),
            };
            *by_holder.entry(holder).or_default() += 1;
        }
        let peers: Vec<String> = by_holder
            .iter()
            .map(|(holder, n)| format!("{n} created from {holder}"))
            .collect();
        let leases = self.leases.lock().unwrap_or_else(PoisonError::into_inner);
        let idle = match self.idle_after {
            None => "; idle environments are kept (limits.environment_idle_secs is 0)".to_owned(),
            Some(after) => {
                let now = self.now_ms();
                let next = workers
                    .values()
                    .filter(|w| w.streams.load(Ordering::Acquire) == 0)
                    .map(|w| last_renewed(w, &leases))
                    .min()
                    .map(|t| {
                        let due = t + after.as_millis() as u64;
                        format!(", the next in {} s", due.saturating_sub(now) / 1000)
                    })
                    .unwrap_or_default();
                format!(
                    "; environments nobody calls on for {} s are deleted \
                     (limits.environment_idle_secs){next}",
                    after.as_secs()
                )
            }
        };
        if peers.is_empty() {
            idle
        } else {
            format!(": {}{idle}", peers.join(", "))
        }
    }

    fn now_ms(&self) -> u64 {
        self.epoch.elapsed().as_millis() as u64
    }

    /// Builds the environment on a new worker thread (model compilation runs there too) and
    /// returns its description once it is ready.
    pub async fn create(&self, spec: EnvSpec) -> Result<EnvSummary, ServerError> {
        if self.shutting_down.load(Ordering::Acquire) {
            return Err(ServerError::ShuttingDown);
        }
        let mut slot = self.reserve()?;
        let id = {
            let map = self.workers.read().unwrap_or_else(PoisonError::into_inner);
            let mut id = new_id();
            while map.contains_key(&id) {
                id = new_id();
            }
            id
        };
        let (tx, rx) = mpsc::channel::<Command>();
        let (ready_tx, ready_rx) = oneshot::channel::<Result<EnvInfo, SimError>>();
        let steps = Arc::new(AtomicU64::new(0));
        let falls = Arc::new(AtomicU64::new(0));
        let busy = Arc::new(Mutex::new(None));
        let abort = Arc::new(AtomicBool::new(false));
        let sequence = self.sequence.fetch_add(1, Ordering::Relaxed);
        let thread = {
            let (id, steps, falls) = (id.clone(), Arc::clone(&steps), Arc::clone(&falls));
            let (busy, abort) = (Arc::clone(&busy), Arc::clone(&abort));
            std::thread::Builder::new()
                .name(format!("hrl-{id}"))
                .spawn(move || {
                    let _span = tracing::info_span!("env_worker", env = %id).entered();
                    let env = match AntEnv::new(spec.config) {
                        Ok(env) => env,
                        Err(e) => {
                            let _ = ready_tx.send(Err(e));
                            return;
                        }
                    };
                    let wid = id.clone();
                    let info = EnvInfo {
                        id,
                        arena_name: spec.arena_name,
                        gear: env.config().gear.value(),
                        seed: env.config().seed,
                        contact_forces: env.config().contact_forces,
                        recover_falls: env.config().recover_falls,
                        health: env.config().health,
                        ant_v5_reward: env.config().ant_v5_reward,
                        layout: env.layout().clone(),
                        start: env.config().arena.start(),
                        arena: env.config().arena.clone(),
                        sequence,
                        created_by: spec.created_by,
                        lease: spec.lease,
                        owner: spec.owner,
                    };
                    // The caller gave up (cancelled RPC): nobody will ever talk to this env.
                    if ready_tx.send(Ok(info)).is_err() {
                        return;
                    }
                    let published = Published {
                        steps: &steps,
                        falls: &falls,
                        busy: &busy,
                        abort: &abort,
                    };
                    run_worker(env, &wid, &rx, &published);
                })
                .map_err(|e| ServerError::io("spawning an environment worker thread", e))?
        };
        let info = match ready_rx.await {
            Ok(Ok(info)) => Arc::new(info),
            Ok(Err(e)) => {
                join_worker(&id, thread);
                return Err(ServerError::Sim(e));
            }
            Err(_) => {
                join_worker(&id, thread);
                return Err(ServerError::WorkerStopped { id });
            }
        };
        let worker = Arc::new(Worker {
            info: Arc::clone(&info),
            tx,
            steps,
            falls,
            busy,
            abort,
            touched_ms: AtomicU64::new(self.now_ms()),
            streams: AtomicUsize::new(0),
            thread: Mutex::new(Some(thread)),
        });
        {
            let mut map = self.workers.write().unwrap_or_else(PoisonError::into_inner);
            // Checked under the lock that shutdown() drains with, so no env outlives shutdown.
            if self.shutting_down.load(Ordering::Acquire) {
                drop(map);
                if let Some(h) = worker.stop() {
                    join_worker(&id, h);
                }
                return Err(ServerError::ShuttingDown);
            }
            map.insert(id.clone(), Arc::clone(&worker));
        }
        slot.armed = false;
        metrics::environment_opened();
        tracing::info!(env = %id, arena = %info.arena_name, gear = info.gear, seed = info.seed, "environment created");
        Ok(worker.summary())
    }

    fn worker(&self, id: &str) -> Result<Arc<Worker>, ServerError> {
        self.workers
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .get(id)
            .cloned()
            .ok_or_else(|| ServerError::EnvironmentNotFound { id: id.to_owned() })
    }

    /// Reserves `id` for agent work described by `holder` (e.g. "agent ag-1 exploring
    /// (operation op-2)"); FAILED_PRECONDITION when someone else holds it.
    pub fn claim(&self, id: &str, holder: String) -> Result<EnvClaim, ServerError> {
        let worker = self.worker(id)?;
        {
            let mut busy = worker.busy.lock().unwrap_or_else(PoisonError::into_inner);
            if let Some(h) = busy.as_ref() {
                return Err(busy_message(id, h));
            }
            *busy = Some(holder);
        }
        Ok(EnvClaim {
            worker,
            armed: true,
        })
    }

    /// Who holds `id` for agent work now (None: free, or no such environment).
    pub fn busy_with(&self, id: &str) -> Option<String> {
        let worker = self.worker(id).ok()?;
        let busy = worker.busy.lock().unwrap_or_else(PoisonError::into_inner);
        busy.clone()
    }

    /// The fixed description of `id`.
    pub fn info(&self, id: &str) -> Result<Arc<EnvInfo>, ServerError> {
        Ok(Arc::clone(&self.worker(id)?.info))
    }

    async fn call<T>(
        &self,
        id: &str,
        make: impl FnOnce(Reply<T>) -> Command,
    ) -> Result<T, ServerError> {
        let worker = self.worker(id)?;
        busy_error(&worker)?;
        self.touch(&worker);
        let (tx, rx) = oneshot::channel();
        let stopped = || ServerError::WorkerStopped { id: id.to_owned() };
        worker.tx.send(make(tx)).map_err(|_| stopped())?;
        rx.await.map_err(|_| stopped())?.map_err(ServerError::Sim)
    }

    /// Seeded random reset (`state` None) or reset to `(qpos, qvel)`.
    pub async fn reset(
        &self,
        id: &str,
        state: Option<RawState>,
    ) -> Result<EnvSnapshot, ServerError> {
        self.reset_seeded(id, state, None).await
    }

    /// Like [`EnvPool::reset`], reseeding the reset noise with `seed` first when given.
    pub async fn reset_seeded(
        &self,
        id: &str,
        state: Option<RawState>,
        seed: Option<u64>,
    ) -> Result<EnvSnapshot, ServerError> {
        self.call(id, |reply| Command::Reset { state, seed, reply })
            .await
    }

    /// Applies `actions` in order (already validated).
    pub async fn step(
        &self,
        id: &str,
        actions: Vec<Action>,
        options: StepOptions,
    ) -> Result<StepBatch, ServerError> {
        self.step_until(id, actions, options, None).await
    }

    /// Like [`EnvPool::step`], but the worker stops between actions once `deadline` passes
    /// (DEADLINE_EXCEEDED) or once this future is dropped (the caller went away). Steps already
    /// taken stay taken: the environment's counters include them.
    pub async fn step_until(
        &self,
        id: &str,
        actions: Vec<Action>,
        options: StepOptions,
        deadline: Option<Instant>,
    ) -> Result<StepBatch, ServerError> {
        let total = actions.len();
        let stop = StopSignal {
            cancelled: Arc::new(AtomicBool::new(false)),
            deadline,
            shutdown: None,
        };
        let mut guard = CancelOnDrop {
            flag: Arc::clone(&stop.cancelled),
            armed: true,
        };
        let batch = self
            .call(id, |reply| Command::Step {
                actions,
                options,
                stop,
                reply,
            })
            .await;
        guard.armed = false;
        let batch = batch?;
        let (done, steps) = (batch.done, batch.counters.steps);
        match batch.stopped {
            None => Ok(batch),
            Some(StopReason::Deadline) => Err(ServerError::DeadlineExceeded {
                message: format!(
                    "environment '{id}': the call's deadline passed after {done} of {total} \
                     actions; the environment keeps those steps (it is at step {steps}); send \
                     smaller batches or a longer deadline"
                ),
            }),
            Some(StopReason::Cancelled) => Err(ServerError::CallCancelled {
                message: format!(
                    "environment '{id}': the call was cancelled after {done} of {total} actions"
                ),
            }),
            Some(StopReason::ShuttingDown) => Err(ServerError::ShuttingDown),
        }
    }

    /// The current state of `id`.
    pub async fn state(&self, id: &str) -> Result<EnvSnapshot, ServerError> {
        self.call(id, |reply| Command::State { reply }).await
    }

    /// A frame of the current state (already validated), with `overlay`'s marks drawn, and the
    /// episode's step count then.
    pub async fn render(
        &self,
        id: &str,
        request: FrameRequest,
        overlay: Option<Overlay>,
    ) -> Result<(Frame, u64), ServerError> {
        self.call(id, |reply| Command::Render {
            request,
            overlay,
            reply,
        })
        .await
    }

    /// Marks `id` held by an open stream until the guard drops (touched then too).
    pub fn hold(&self, id: &str) -> Result<StreamHold, ServerError> {
        let worker = self.worker(id)?;
        worker.streams.fetch_add(1, Ordering::AcqRel);
        self.touch(&worker);
        Ok(StreamHold {
            epoch: self.epoch,
            worker,
        })
    }

    /// Deletes every environment idle for `limits.environment_idle_secs` (no call, no stream
    /// open, no agent work) that `keep` does not claim; returns their ids.
    pub async fn reap_idle(&self, keep: impl Fn(&str) -> bool) -> Vec<String> {
        let Some(after) = self.idle_after else {
            return Vec::new();
        };
        let now = self.now_ms();
        let idle: Vec<String> = {
            let workers = self.workers.read().unwrap_or_else(PoisonError::into_inner);
            let mut leases = self.leases.lock().unwrap_or_else(PoisonError::into_inner);
            // Leases with no environment left are forgotten here.
            leases.retain(|l, _| workers.values().any(|w| w.info.lease.as_ref() == Some(l)));
            workers
                .values()
                .filter(|w| {
                    w.streams.load(Ordering::Acquire) == 0
                        && w.busy
                            .lock()
                            .unwrap_or_else(PoisonError::into_inner)
                            .is_none()
                        && now.saturating_sub(last_renewed(w, &leases)) >= after.as_millis() as u64
                })
                .map(|w| w.info.id.clone())
                .filter(|id| !keep(id))
                .collect()
        };
        let mut deleted = Vec::new();
        for id in idle {
            if self.delete(&id).await.is_ok() {
                tracing::info!(env = %id, idle_secs = after.as_secs(), "idle environment deleted (limits.environment_idle_secs)");
                deleted.push(id);
            }
        }
        deleted
    }

    /// Marks `worker` (and its lease) as used now.
    fn touch(&self, worker: &Worker) {
        let now = self.now_ms();
        worker.touched_ms.store(now, Ordering::Release);
        if let Some(lease) = &worker.info.lease {
            self.leases
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .insert(lease.clone(), now);
        }
    }

    /// The ids of `lease`'s environments that `mine` accepts, in creation order.
    fn lease_ids(&self, lease: &str, mine: &(dyn Fn(&EnvInfo) -> bool + Sync)) -> Vec<String> {
        self.list()
            .into_iter()
            .filter(|s| s.info.lease.as_deref() == Some(lease) && mine(&s.info))
            .map(|s| s.info.id.clone())
            .collect()
    }

    /// Renews `lease` (its environments that `mine` accepts): they count as used now.
    /// Returns their ids; LeaseNotFound when there are none.
    pub fn renew_lease(
        &self,
        lease: &str,
        mine: &(dyn Fn(&EnvInfo) -> bool + Sync),
    ) -> Result<Vec<String>, ServerError> {
        let ids = self.lease_ids(lease, mine);
        if ids.is_empty() {
            return Err(ServerError::LeaseNotFound {
                lease: lease.to_owned(),
            });
        }
        self.leases
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .insert(lease.to_owned(), self.now_ms());
        Ok(ids)
    }

    /// Deletes `lease`'s environments that `mine` accepts; those an agent is working on are
    /// kept. Returns the deleted and the kept ids.
    pub async fn release_lease(
        &self,
        lease: &str,
        mine: &(dyn Fn(&EnvInfo) -> bool + Sync),
    ) -> (Vec<String>, Vec<String>) {
        let (mut deleted, mut kept) = (Vec::new(), Vec::new());
        for id in self.lease_ids(lease, mine) {
            match self.delete(&id).await {
                Ok(()) => deleted.push(id),
                // Deleted meanwhile by someone else: gone all the same.
                Err(ServerError::EnvironmentNotFound { .. }) => {}
                Err(_) => kept.push(id),
            }
        }
        (deleted, kept)
    }

    /// `limits.environment_idle_secs`, when idle environments are deleted.
    pub fn idle_after(&self) -> Option<std::time::Duration> {
        self.idle_after
    }

    /// Every live environment, in creation order.
    pub fn list(&self) -> Vec<EnvSummary> {
        let mut out: Vec<EnvSummary> = self
            .workers
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .values()
            .map(|w| w.summary())
            .collect();
        out.sort_by_key(|s| s.info.sequence);
        out
    }

    /// Removes `id`, lets its queued commands finish, and joins its thread (off the runtime).
    pub async fn delete(&self, id: &str) -> Result<(), ServerError> {
        busy_error(&*self.worker(id)?)?;
        let worker = self
            .workers
            .write()
            .unwrap_or_else(PoisonError::into_inner)
            .remove(id)
            .ok_or_else(|| ServerError::EnvironmentNotFound { id: id.to_owned() })?;
        self.reserved.fetch_sub(1, Ordering::AcqRel);
        metrics::environments_closed(1);
        if let Some(handle) = worker.stop() {
            let id = id.to_owned();
            crate::runtime::blocking_quiet("joining a worker thread", move || {
                join_worker(&id, handle);
            })
            .await;
        }
        tracing::info!(env = id, "environment deleted");
        Ok(())
    }

    /// Refuses new environments, stops every worker and joins them. Blocking: call it from a
    /// plain thread or `spawn_blocking`.
    pub fn shutdown(&self) {
        let drained: Vec<Arc<Worker>> = {
            let mut map = self.workers.write().unwrap_or_else(PoisonError::into_inner);
            self.shutting_down.store(true, Ordering::Release);
            map.drain().map(|(_, w)| w).collect()
        };
        let n = drained.len();
        let handles: Vec<_> = drained
            .iter()
            .filter_map(|w| w.stop().map(|h| (w.info.id.clone(), h)))
            .collect();
        for (id, h) in handles {
            join_worker(&id, h);
        }
        self.reserved.fetch_sub(n, Ordering::AcqRel);
        metrics::environments_closed(n);
        if n > 0 {
            tracing::info!(stopped = n, "environment workers stopped");
        }
    }
}

/// An open stream's hold on an environment (see [`EnvPool::hold`]).
pub struct StreamHold {
    /// The pool's epoch, the origin of `touched_ms`.
    epoch: Instant,
    worker: Arc<Worker>,
}

impl std::fmt::Debug for StreamHold {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StreamHold")
            .field("env", &self.worker.info.id)
            .finish()
    }
}

impl Drop for StreamHold {
    fn drop(&mut self) {
        self.worker
            .touched_ms
            .store(self.epoch.elapsed().as_millis() as u64, Ordering::Release);
        self.worker.streams.fetch_sub(1, Ordering::AcqRel);
    }
}

fn busy_message(id: &str, holder: &str) -> ServerError {
    ServerError::precondition(format!(
        "environment '{id}' is busy: {holder}; wait until that is done or cancel it (hrl op \
         cancel), or use another environment"
    ))
}

/// FAILED_PRECONDITION when agent work holds the environment.
fn busy_error(worker: &Worker) -> Result<(), ServerError> {
    let busy = worker.busy.lock().unwrap_or_else(PoisonError::into_inner);
    match busy.as_ref() {
        Some(h) => Err(busy_message(&worker.info.id, h)),
        None => Ok(()),
    }
}

/// Builds one Ant and steps it once: proves MuJoCo loads and the model compiles, so the server
/// can report SERVING honestly.
pub fn self_check() -> Result<(), ServerError> {
    let mut env =
        AntEnv::new(EnvConfig::default()).map_err(|e| ServerError::Startup(e.to_string()))?;
    let out = env
        .step(&[0.0; ACTION_DIM])
        .map_err(|e| ServerError::Startup(e.to_string()))?;
    if out.observation.low.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(ServerError::Startup(
            "one step of the default Ant gave a non-finite observation".to_owned(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(seed: u64) -> EnvSpec {
        EnvSpec {
            config: EnvConfig {
                seed,
                ..EnvConfig::default()
            },
            arena_name: "free".to_owned(),
            created_by: "test".to_owned(),
            lease: None,
            owner: None,
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn limit_holds_under_concurrent_creates() {
        let pool = Arc::new(EnvPool::new(3, None));
        let tasks: Vec<_> = (0..8)
            .map(|i| {
                let pool = Arc::clone(&pool);
                tokio::spawn(async move { pool.create(spec(i)).await })
            })
            .collect();
        let mut ok = 0;
        let mut exhausted = 0;
        for t in tasks {
            match t.await {
                Ok(Ok(_)) => ok += 1,
                Ok(Err(ServerError::LimitExceeded { .. })) => exhausted += 1,
                other => panic!("unexpected {other:?}"),
            }
        }
        assert_eq!((ok, exhausted), (3, 5));
        assert_eq!(pool.list().len(), 3);
        pool.shutdown();
        assert!(pool.list().is_empty());
        assert!(matches!(
            pool.create(spec(0)).await,
            Err(ServerError::ShuttingDown)
        ));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn step_delete_and_counters() {
        let pool = EnvPool::new(2, None);
        let id = match pool.create(spec(1)).await {
            Ok(s) => s.info.id.clone(),
            Err(e) => panic!("{e}"),
        };
        let opts = StepOptions {
            include_raw: true,
            last_only: true,
            frames: None,
        };
        let batch = pool.step(&id, vec![[0.0; ACTION_DIM]; 7], opts).await;
        let batch = batch.unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(batch.transitions.len(), 1);
        assert_eq!(batch.counters.steps, 7);
        assert!(batch.transitions[0].raw.is_some());
        assert_eq!(
            pool.list()[0].steps,
            7,
            "listing sees the published counters"
        );
        assert!(pool.delete(&id).await.is_ok());
        assert!(matches!(
            pool.state(&id).await,
            Err(ServerError::EnvironmentNotFound { .. })
        ));
        // The slot was released: two more fit.
        assert!(pool.create(spec(2)).await.is_ok());
        assert!(pool.create(spec(3)).await.is_ok());
        pool.shutdown();
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn idle_environments_go_unless_held_kept_or_called_on() {
        let pool = Arc::new(EnvPool::new(3, Some(std::time::Duration::from_millis(300))));
        let mut ids = Vec::new();
        for seed in 0..3 {
            ids.push(match pool.create(spec(seed)).await {
                Ok(s) => s.info.id.clone(),
                Err(e) => panic!("{e}"),
            });
        }
        let e = pool.create(spec(9)).await.err().map(|e| e.to_string());
        let m = e.unwrap_or_default();
        assert!(
            m.contains("3 created from test") && m.contains("limits.environment_idle_secs"),
            "{m}"
        );
        let held = pool.hold(&ids[1]).unwrap_or_else(|e| panic!("{e}"));
        tokio::time::sleep(std::time::Duration::from_millis(400)).await;
        // A call renews: ids[2] was called on just now.
        assert!(pool.state(&ids[2]).await.is_ok());
        let gone = pool.reap_idle(|id| id == ids[0]).await;
        assert!(gone.is_empty(), "kept, held and fresh ones stay: {gone:?}");
        drop(held);
        tokio::time::sleep(std::time::Duration::from_millis(400)).await;
        let mut gone = pool.reap_idle(|_| false).await;
        gone.sort();
        let mut want = ids.clone();
        want.sort();
        assert_eq!(gone, want);
        assert!(pool.list().is_empty());
        pool.shutdown();
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn deadline_and_cancellation_stop_a_batch_early() {
        const N: usize = 200_000;
        let pool = EnvPool::new(1, None);
        let id = match pool.create(spec(4)).await {
            Ok(s) => s.info.id.clone(),
            Err(e) => panic!("{e}"),
        };
        let opts = StepOptions {
            include_raw: false,
            last_only: true,
            frames: None,
        };
        let deadline = Instant::now() + std::time::Duration::from_millis(100);
        let r = pool
            .step_until(
                &id,
                vec![[0.0; ACTION_DIM]; N],
                opts.clone(),
                Some(deadline),
            )
            .await;
        let msg = match r {
            Err(ServerError::DeadlineExceeded { message }) => message,
            other => panic!("expected DeadlineExceeded, got {other:?}"),
        };
        assert!(msg.contains(&format!("of {N} actions")), "{msg}");
        async fn steps(pool: &EnvPool, id: &str) -> u64 {
            pool.state(id)
                .await
                .map(|s| s.counters.steps)
                .unwrap_or_else(|e| panic!("reading the state: {e}"))
        }
        let after_deadline = steps(&pool, &id).await;
        assert!(
            after_deadline > 0 && after_deadline < N as u64,
            "{after_deadline}"
        );

        // Dropping the call's future (what tonic does when a client goes away) stops it too.
        let pool = Arc::new(pool);
        let task = {
            let (pool, id) = (Arc::clone(&pool), id.clone());
            tokio::spawn(async move { pool.step(&id, vec![[0.0; ACTION_DIM]; N], opts).await })
        };
        // The worker answers nothing while it steps, so there is no "under way" to wait for:
        // abort it ~100 ms into the batch (far from its end: MuJoCo runs under 1M steps/s).
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        task.abort();
        let started = Instant::now();
        let after_cancel = steps(&pool, &id).await;
        assert!(
            after_cancel > after_deadline && after_cancel - after_deadline < N as u64 / 2,
            "the aborted batch did not stop early: {after_deadline} steps before it, \
             {after_cancel} after"
        );
        assert!(started.elapsed() < std::time::Duration::from_secs(2));
        pool.shutdown();
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn claimed_env_refuses_plain_calls_and_shutdown_stops_its_work() {
        let pool = EnvPool::new(1, None);
        let id = match pool.create(spec(5)).await {
            Ok(s) => s.info.id.clone(),
            Err(e) => panic!("{e}"),
        };
        // An unused claim is released when dropped.
        drop(pool.claim(&id, "test holder".into()));
        assert!(pool.busy_with(&id).is_none());
        let claim = pool
            .claim(&id, "agent ag-1 exploring".into())
            .unwrap_or_else(|e| panic!("{e}"));
        let again = pool.claim(&id, "another".into()).err();
        assert!(
            matches!(&again, Some(ServerError::FailedPrecondition { message }) if message.contains("agent ag-1 exploring")),
            "{again:?}"
        );
        let (tx, rx) = std::sync::mpsc::channel();
        let (started_tx, started_rx) = std::sync::mpsc::channel();
        claim
            .run(Box::new(move |env: &mut AntEnv, ctx: &RunContext| {
                let mut n = 0u64;
                while !ctx.stopping() && n < 10_000_000 {
                    let _ = env.step(&[0.0; ACTION_DIM]);
                    n += 1;
                    if n == 1 {
                        let _ = started_tx.send(());
                    }
                }
                let _ = tx.send(n);
            }))
            .unwrap_or_else(|e| panic!("{e}"));
        let step = pool
            .step(&id, vec![[0.0; ACTION_DIM]], StepOptions::default())
            .await
            .err();
        assert!(
            matches!(&step, Some(ServerError::FailedPrecondition { message }) if message.contains("busy")),
            "{step:?}"
        );
        assert!(matches!(
            pool.delete(&id).await,
            Err(ServerError::FailedPrecondition { .. })
        ));
        started_rx
            .recv_timeout(std::time::Duration::from_secs(10))
            .unwrap_or_else(|e| panic!("the claimed run never stepped: {e}"));
        let started = Instant::now();
        let pool = Arc::new(pool);
        let p2 = Arc::clone(&pool);
        tokio::task::spawn_blocking(move || p2.shutdown())
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        let n = rx
            .recv()
            .unwrap_or_else(|e| panic!("the claimed run ended without a count: {e}"));
        assert!(
            n > 0 && n < 10_000_000,
            "the shutdown did not stop the claimed run early: {n} steps"
        );
        assert!(started.elapsed() < std::time::Duration::from_secs(5));
    }

    #[test]
    fn self_check_passes() {
        if let Err(e) = self_check() {
            panic!("self check failed: {e}");
        }
    }
}
