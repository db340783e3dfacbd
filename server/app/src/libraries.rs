//! Behaviour libraries the server holds: listing, inspection, deletion and evaluation.
//!
//! Records come from the store, files from the artefact storage. Before a library is loaded
//! its checksums are verified again, so a file corrupted while the server runs is quarantined
//! (DATA_LOSS to the caller), never loaded. Evaluation is CPU work: it runs on its own thread,
//! at most `jobs.max_evaluations` at once.

use std::path::PathBuf;
use std::sync::Arc;

use hrl_agent::{BehaviourEvaluation, BehaviourLibrary};
use tokio::sync::{Semaphore, oneshot};

use crate::error::ServerError;
use crate::store::{
    ArtefactKind, ArtefactRecord, ArtefactState, ArtefactStorage, LibraryMeta, Store,
};

/// Name of a library's manifest inside its directory (hrl-agent's format).
pub const MANIFEST_FILE: &str = "manifest.json";

/// What an evaluation should run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EvalParams {
    /// Rollouts per behaviour.
    pub rollouts: usize,
    /// Steps per rollout.
    pub steps: usize,
    /// Seed of the resets.
    pub seed: u64,
}

/// The libraries of one server.
#[derive(Debug)]
pub struct Libraries {
    store: Arc<Store>,
    storage: Arc<dyn ArtefactStorage>,
    evaluations: Arc<Semaphore>,
    max_evaluation_steps: u64,
}

fn not_found(id: &str) -> ServerError {
    ServerError::LibraryNotFound { id: id.to_owned() }
}

/// The key facts recorded with a library.
pub fn meta(record: &ArtefactRecord) -> LibraryMeta {
    serde_json::from_value(record.meta.clone()).unwrap_or_default()
}

impl Libraries {
    /// Libraries in `store`, files in `storage`; at most `max_evaluations` evaluations at once,
    /// each at most `max_evaluation_steps` environment steps.
    pub fn new(
        store: Arc<Store>,
        storage: Arc<dyn ArtefactStorage>,
        max_evaluations: usize,
        max_evaluation_steps: u64,
    ) -> Self {
        Self {
            store,
            storage,
            evaluations: Arc::new(Semaphore::new(max_evaluations.max(1))),
            max_evaluation_steps,
        }
    }

    /// Every library record, oldest first. Blocking (SQLite).
    pub fn list(&self) -> Result<Vec<ArtefactRecord>, ServerError> {
        self.store.list_artefacts(Some(ArtefactKind::Library))
    }

    fn record(&self, id: &str) -> Result<ArtefactRecord, ServerError> {
        self.store
            .get_artefact(id)?
            .filter(|a| a.kind == ArtefactKind::Library)
            .ok_or_else(|| not_found(id))
    }

    /// One library and its manifest (without the learning curves unless `include_curves`);
    /// the manifest is `None` for a library that is not usable. Blocking (SQLite, a file).
    pub fn get(
        &self,
        id: &str,
        include_curves: bool,
    ) -> Result<(ArtefactRecord, Option<String>), ServerError> {
        let record = self.record(id)?;
        if record.state != ArtefactState::Ok {
            return Ok((record, None));
        }
        let path = self.storage.local_path(&record.path)?.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| ServerError::io(format!("reading {}", path.display()), e))?;
        let mut manifest: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| ServerError::DataLoss {
                message: format!("library '{id}': {MANIFEST_FILE} is not valid JSON: {e}"),
            })?;
        if !include_curves
            && let Some(bs) = manifest
                .get_mut("behaviours")
                .and_then(serde_json::Value::as_array_mut)
        {
            for b in bs {
                if let Some(obj) = b.as_object_mut() {
                    obj.remove("curve");
                }
            }
        }
        Ok((record, Some(manifest.to_string())))
    }

    /// Deletes a library's record, then its files (a crash in between leaves unrecorded files,
    /// which the next start quarantines). Blocking.
    pub fn delete(&self, id: &str) -> Result<(), ServerError> {
        let record = self.record(id)?;
        self.store.delete_artefact(id)?;
        let removed = self.storage.delete(&record.path)?;
        tracing::info!(library = id, files_removed = removed, "library deleted");
        Ok(())
    }

    /// The local directory of a usable library whose files still match their checksums; a
    /// mismatch quarantines it and is DATA_LOSS. Blocking (hashes every file).
    pub fn verified_dir(&self, id: &str) -> Result<PathBuf, ServerError> {
        let record = self.record(id)?;
        if record.state != ArtefactState::Ok {
            return Err(ServerError::precondition(format!(
                "library '{id}' is {} ({}); it cannot be used — train it again or delete it",
                record.state.as_str(),
                record.state_reason
            )));
        }
        let problem = match self.storage.digest(&record.path)? {
            None => Some((ArtefactState::Missing, format!("{} is gone", record.path))),
            Some(now) => {
                let diffs = now.differences(&record.digest);
                (!diffs.is_empty()).then(|| (ArtefactState::Quarantined, diffs.join("; ")))
            }
        };
        match problem {
            None => self.storage.local_path(&record.path),
            Some((state, why)) => {
                let moved = match state {
                    ArtefactState::Quarantined => self.storage.quarantine(&record.path, &why)?,
                    ArtefactState::Ok | ArtefactState::Missing => None,
                };
                let reason = match &moved {
                    Some(to) => format!("checksum verification failed ({why}); moved to {to}"),
                    None => why,
                };
                tracing::warn!(library = id, "library unusable: {reason}");
                self.store.set_artefact_state(id, state, &reason)?;
                Err(ServerError::DataLoss {
                    message: format!("library '{id}': {reason}"),
                })
            }
        }
    }

    /// Evaluates library `id` on its own thread (after a checksum check). Waits for a free
    /// evaluation slot first.
    pub async fn evaluate(
        self: &Arc<Self>,
        id: &str,
        params: EvalParams,
    ) -> Result<Vec<BehaviourEvaluation>, ServerError> {
        let record = {
            let this = Arc::clone(self);
            let id = id.to_owned();
            crate::runtime::blocking(move || this.record(&id)).await?
        };
        let behaviours = meta(&record).behaviours.len().max(1) as u64;
        let steps = (params.rollouts as u64)
            .saturating_mul(params.steps as u64)
            .saturating_mul(behaviours);
        if steps > self.max_evaluation_steps {
            return Err(ServerError::LimitExceeded {
                message: format!(
                    "rollouts × steps × behaviours = {} × {} × {behaviours} = {steps} environment \
                     steps, above the limit of {} (limits.max_evaluation_steps); ask for fewer \
                     rollouts or steps",
                    params.rollouts, params.steps, self.max_evaluation_steps
                ),
            });
        }
        let permit = Arc::clone(&self.evaluations)
            .acquire_owned()
            .await
            .map_err(|_| ServerError::ShuttingDown)?;
        let (tx, rx) = oneshot::channel();
        let this = Arc::clone(self);
        let id = id.to_owned();
        crate::workers::spawn_worker(format!("hrl-eval-{id}"), move || {
            let _permit = permit;
            let result = this.verified_dir(&id).and_then(|dir| {
                let lib = BehaviourLibrary::load(&dir)?;
                Ok(hrl_agent::evaluate(
                    &lib,
                    params.rollouts,
                    params.steps,
                    params.seed,
                )?)
            });
            // The caller may have gone (cancelled RPC); the result is dropped then.
            let _ = tx.send(result);
        })?;
        rx.await.map_err(|_| {
            ServerError::io(
                "evaluating a library",
                std::io::Error::other("the evaluation thread stopped without answering"),
            )
        })?
    }
}
