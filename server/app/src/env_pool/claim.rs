//! Exclusive use of one environment by long work (explore, navigate) on its thread.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use hrl_sim::AntEnv;

use super::*;
use crate::error::ServerError;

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

/// An environment reserved for one piece of agent work: while held (and while the work runs),
/// every other call on the environment is FAILED_PRECONDITION naming the holder. Dropping an
/// unused claim releases it.
pub struct EnvClaim {
    pub(super) worker: Arc<Worker>,
    pub(super) armed: bool,
}

impl std::fmt::Debug for EnvClaim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EnvClaim")
            .field("env", &self.worker.info.id)
            .finish_non_exhaustive()
    }
}

impl EnvClaim {
    /// The claimed environment's description.
    pub fn info(&self) -> &Arc<EnvInfo> {
        &self.worker.info
    }

    /// Queues `job` on the environment's worker thread; the claim is released when the job
    /// returns (or panics).
    pub fn run(mut self, job: RunJob) -> Result<(), ServerError> {
        self.worker
            .tx
            .send(Command::Run { job })
            .map_err(|_| ServerError::WorkerStopped {
                id: self.worker.info.id.clone(),
            })?;
        self.armed = false;
        Ok(())
    }
}

impl Drop for EnvClaim {
    fn drop(&mut self) {
        if self.armed {
            *self
                .worker
                .busy
                .lock()
                .unwrap_or_else(PoisonError::into_inner) = None;
        }
    }
}
