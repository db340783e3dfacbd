//! Operations that run outside the training queue (train_dynamics on its own thread, explore on
//! an environment's worker thread), tracked so that OperationService can get, list, cancel and
//! watch them like training jobs.
//!
//! The code running the work owns an [`Arc<Tracked>`]: it publishes progress with
//! [`Tracked::update`] (watchers see every update, SQLite gets one write per
//! `progress_persist_secs`), looks at [`Tracked::is_cancelled`] between steps, and ends with
//! [`Tracked::finish`], which stores the final record and retires the operation from the
//! registry. One left unfinished by a crash or a stop is queued again under its own id at the next
//! start ([`Registry::restart`]): a dynamics training starts over, an exploration goes on from
//! the graph and pose it saved last (`Agents::restart_dynamics`, `Agents::restart_explorations`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError, RwLock, Weak};
use std::time::{Duration, Instant};

use tokio::sync::watch;

use crate::error::ServerError;
use crate::operation::{
    OpState, OperationKind, OperationRecord, Outcome, TrainingProgress, new_operation_id, now_ms,
};
use crate::store::Store;
use crate::tensorboard::OperationLog;

struct Inner {
    record: OperationRecord,
    last_persist: Instant,
    /// Its TensorBoard events, written with every stored record.
    log: OperationLog,
}

/// One running operation.
pub struct Tracked {
    id: String,
    cancel: AtomicBool,
    inner: Mutex<Inner>,
    tx: watch::Sender<OperationRecord>,
    store: Arc<Store>,
    persist_every: Duration,
    registry: Weak<RegistryInner>,
}

impl std::fmt::Debug for Tracked {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tracked").field("id", &self.id).finish()
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Tracked {
    /// The operation id (`op-...`).
    pub fn id(&self) -> &str {
        &self.id
    }

    /// Whether a cancel was requested.
    pub fn is_cancelled(&self) -> bool {
        self.cancel.load(Ordering::Acquire)
    }

    /// Whether the server is stopping: the work should end with [`Outcome::Interrupted`].
    pub fn is_stopping(&self) -> bool {
        self.registry
            .upgrade()
            .is_none_or(|r| r.stopping.load(Ordering::Acquire))
    }

    /// The record as it stands.
    pub fn record(&self) -> OperationRecord {
        lock(&self.inner).record.clone()
    }

    /// Changes the record (RUNNING from QUEUED on the first call), publishes it to watchers and
    /// persists it when `progress_persist_secs` have passed since the last write.
    pub fn update(&self, f: impl FnOnce(&mut OperationRecord)) {
        let mut st = lock(&self.inner);
        if st.record.state.is_done() {
            return;
        }
        f(&mut st.record);
        if st.record.state == OpState::Queued {
            st.record.state = OpState::Running;
            st.last_persist = Instant::now() - self.persist_every;
        }
        st.record.updated_ms = now_ms();
        if st.last_persist.elapsed() >= self.persist_every {
            st.last_persist = Instant::now();
            if let Err(e) = self.store.put_operation(&st.record) {
                tracing::error!(op = %self.id, error = %e, "cannot record progress");
            }
            let Inner { record, log, .. } = &mut *st;
            log.write(record);
        }
        self.tx.send_replace(st.record.clone());
    }

    /// Ends the operation: stores and publishes the final record and retires it. Only the first
    /// call counts.
    pub fn finish(&self, outcome: Outcome) -> OperationRecord {
        let mut st = lock(&self.inner);
        if st.record.state.is_done() {
            return st.record.clone();
        }
        let Inner { record: r, log, .. } = &mut *st;
        r.finish(outcome);
        if let Err(e) = self.store.put_operation(r) {
            tracing::error!(op = %self.id, error = %e, "cannot record the final state");
        }
        log.write(r);
        let record = r.clone();
        self.tx.send_replace(record.clone());
        drop(st);
        if let Some(reg) = self.registry.upgrade() {
            reg.active
                .write()
                .unwrap_or_else(PoisonError::into_inner)
                .remove(&self.id);
        }
        record
    }
}

struct RegistryInner {
    active: RwLock<HashMap<String, Arc<Tracked>>>,
    store: Arc<Store>,
    data_dir: PathBuf,
    persist_every: Duration,
    /// Set once the server starts stopping ([`Registry::stop_all`]).
    stopping: AtomicBool,
}

/// The tracked operations of one server.
#[derive(Clone)]
pub struct Registry {
    inner: Arc<RegistryInner>,
}

impl std::fmt::Debug for Registry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Registry").finish_non_exhaustive()
    }
}

impl Registry {
    /// An empty registry writing to `store`, progress at most every `persist_every`.
    /// `data_dir` holds the operations' TensorBoard events ([`crate::tensorboard`]).
    pub fn new(store: Arc<Store>, persist_every: Duration, data_dir: &Path) -> Self {
        Self {
            inner: Arc::new(RegistryInner {
                active: RwLock::new(HashMap::new()),
                store,
                data_dir: data_dir.to_path_buf(),
                persist_every,
                stopping: AtomicBool::new(false),
            }),
        }
    }

    /// Records a new QUEUED operation and registers it. Blocking (SQLite).
    pub fn start(
        &self,
        kind: OperationKind,
        spec_json: String,
        progress: TrainingProgress,
    ) -> Result<Arc<Tracked>, ServerError> {
        self.inner
            .store
            .check_room_for_new_work(&format!("an operation ({})", kind.as_str()))?;
        let record = OperationRecord::new(new_operation_id(), kind, spec_json, progress);
        self.register(record)
    }

    /// Registers an operation a restart interrupted, QUEUED again under its own id, with a
    /// note saying how it goes on (`how`). Blocking (SQLite).
    pub fn restart(
        &self,
        mut record: OperationRecord,
        how: &str,
    ) -> Result<Arc<Tracked>, ServerError> {
        record.resume_count += 1;
        record.notes.push(format!(
            "server restarted while {}; {how} (restart {})",
            record.state.as_str(),
            record.resume_count
        ));
        record.state = OpState::Queued;
        record.error = None;
        record.updated_ms = now_ms();
        self.register(record)
    }

    fn register(&self, record: OperationRecord) -> Result<Arc<Tracked>, ServerError> {
        self.inner.store.put_operation(&record)?;
        let kind = record.kind;
        let (tx, _) = watch::channel(record.clone());
        let t = Arc::new(Tracked {
            id: record.id.clone(),
            cancel: AtomicBool::new(false),
            inner: Mutex::new(Inner {
                log: OperationLog::new(&self.inner.data_dir, &record.id),
                record,
                last_persist: Instant::now(),
            }),
            tx,
            store: Arc::clone(&self.inner.store),
            persist_every: self.inner.persist_every,
            registry: Arc::downgrade(&self.inner),
        });
        self.inner
            .active
            .write()
            .unwrap_or_else(PoisonError::into_inner)
            .insert(t.id.clone(), Arc::clone(&t));
        tracing::info!(op = %t.id, kind = kind.as_str(), "operation started");
        Ok(t)
    }

    /// The live operation `id`, if it is one of ours and still running.
    pub fn get(&self, id: &str) -> Option<Arc<Tracked>> {
        self.inner
            .active
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .get(id)
            .cloned()
    }

    /// Asks `id` to stop (its runner ends it as CANCELLED at its next check); `None` when it is
    /// not a live tracked operation.
    pub fn cancel(&self, id: &str) -> Option<OperationRecord> {
        let t = self.get(id)?;
        if !t.cancel.swap(true, Ordering::AcqRel) {
            tracing::info!(op = %id, "cancel requested");
            t.update(|r| r.notes.push("cancellation requested".to_owned()));
        }
        Some(t.record())
    }

    /// A live view of `id`.
    pub fn subscribe(&self, id: &str) -> Option<watch::Receiver<OperationRecord>> {
        self.get(id).map(|t| t.tx.subscribe())
    }

    /// Tells every running operation that the server is stopping: each ends with
    /// [`Outcome::Interrupted`] at its next check and goes on at the next start.
    pub fn stop_all(&self) {
        self.inner.stopping.store(true, Ordering::Release);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::DATABASE_FILE;

    #[test]
    fn start_update_cancel_finish() -> Result<(), ServerError> {
        let dir = tempfile::tempdir().map_err(|e| ServerError::io("tempdir", e))?;
        let store = Arc::new(Store::open(&dir.path().join(DATABASE_FILE))?);
        let reg = Registry::new(Arc::clone(&store), Duration::from_secs(3600), dir.path());
        let t = reg.start(
            OperationKind::Explore,
            "{}".into(),
            TrainingProgress::default(),
        )?;
        let mut rx = reg
            .subscribe(t.id())
            .ok_or_else(|| ServerError::Store("no subscription".into()))?;
        t.update(|r| {
            r.progress.counters.insert("env_steps".into(), 5.0);
        });
        assert_eq!(rx.borrow_and_update().state, OpState::Running);
        // The first update (QUEUED → RUNNING) is persisted at once.
        let stored = store.get_operation(t.id())?.map(|r| r.state);
        assert_eq!(stored, Some(OpState::Running));
        assert!(!t.is_cancelled());
        assert!(reg.cancel(t.id()).is_some() && t.is_cancelled());
        let done = t.finish(Outcome::Cancelled {
            result: None,
            reason: "cancelled by request".into(),
        });
        assert_eq!(done.state, OpState::Cancelled);
        assert!(reg.get(t.id()).is_none(), "retired");
        let stored = store.get_operation(t.id())?;
        assert_eq!(stored.map(|r| r.progress.counters["env_steps"]), Some(5.0));
        // A second finish changes nothing.
        let again = t.finish(Outcome::Succeeded { result: "x".into() });
        assert_eq!(again.state, OpState::Cancelled);
        Ok(())
    }
}
