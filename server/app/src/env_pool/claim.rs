//! Exclusive use of one environment by long work (explore, navigate) on its thread.

use std::sync::{Arc, PoisonError};

use super::state::EnvInfo;
use super::worker::{Command, RunJob, Worker};
use crate::error::ServerError;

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
