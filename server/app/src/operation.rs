//! Long-running operations as the server records them (domain types; `grpc/convert/operations.rs` maps
//! them to `hrl.v1.Operation`). The store persists them, the job manager updates them.

use serde::{Deserialize, Serialize};

use crate::error::ServerError;

/// How an operation ended, or that the server stopped under it.
#[derive(Debug)]
pub enum Outcome {
    /// Done; `result` is what `OperationRecord.result` holds (a library id, a JSON document).
    Succeeded {
        /// The result.
        result: String,
    },
    /// Stopped by a cancel request (or the server stopping); `result` holds what was done.
    Cancelled {
        /// What was done before it stopped, when there is something to say.
        result: Option<String>,
        /// Why it stopped.
        reason: String,
    },
    /// Stopped by an error, recorded with its gRPC code.
    Failed {
        /// [`ServerError::code`] of the error.
        code: tonic::Code,
        /// What went wrong.
        message: String,
    },
    /// Stopped because the server is stopping: the record stays unfinished (with `note`), so
    /// that the next start goes on with it.
    Interrupted {
        /// What was done and where the next start goes on from.
        note: String,
    },
}

impl Outcome {
    /// Failed with `error`'s code and message.
    pub fn failed(error: impl Into<ServerError>) -> Self {
        let error = error.into();
        Self::Failed {
            code: error.code(),
            message: error.to_string(),
        }
    }
}

/// Prefix of operation ids.
pub const OPERATION_ID_PREFIX: &str = "op-";
/// Prefix of library ids.
pub const LIBRARY_ID_PREFIX: &str = "lib-";

/// A new random operation id, `op-` and 12 hex digits.
pub fn new_operation_id() -> String {
    let u = uuid::Uuid::new_v4().simple().to_string();
    format!("{OPERATION_ID_PREFIX}{}", &u[..12])
}

/// The id of the library operation `op_id` produces (`op-X` → `lib-X`): deterministic, so a
/// job resumed after a crash between saving its library and recording it writes the same one.
pub fn library_id_for(op_id: &str) -> String {
    let suffix = op_id.strip_prefix(OPERATION_ID_PREFIX).unwrap_or(op_id);
    format!("{LIBRARY_ID_PREFIX}{suffix}")
}

/// Milliseconds since the Unix epoch, now.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_millis()).unwrap_or(i64::MAX))
}

/// Where an operation stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OpState {
    /// Accepted, waiting for a worker.
    Queued,
    /// A worker has started on it.
    Running,
    /// Finished with a result.
    Succeeded,
    /// Stopped by an error.
    Failed,
    /// Stopped by a cancel request.
    Cancelled,
}

impl OpState {
    /// Whether nothing will change any more.
    pub fn is_done(self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed | Self::Cancelled)
    }

    /// The name stored in SQLite and shown in messages.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Queued => "QUEUED",
            Self::Running => "RUNNING",
            Self::Succeeded => "SUCCEEDED",
            Self::Failed => "FAILED",
            Self::Cancelled => "CANCELLED",
        }
    }

    /// Parses [`OpState::as_str`].
    pub fn parse(s: &str) -> Result<Self, ServerError> {
        Ok(match s {
            "QUEUED" => Self::Queued,
            "RUNNING" => Self::Running,
            "SUCCEEDED" => Self::Succeeded,
            "FAILED" => Self::Failed,
            "CANCELLED" => Self::Cancelled,
            other => {
                return Err(ServerError::Store(format!(
                    "operation state {other:?} in the database is not one this server knows"
                )));
            }
        })
    }
}

/// What an operation does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OperationKind {
    /// BehaviourService.TrainLibrary.
    TrainLibrary,
    /// AgentService.TrainDynamics.
    TrainDynamics,
    /// AgentService.Explore.
    Explore,
}

impl OperationKind {
    /// The name stored in SQLite and sent as `Operation.kind`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::TrainLibrary => "train_library",
            Self::TrainDynamics => "train_dynamics",
            Self::Explore => "explore",
        }
    }

    /// Parses [`OperationKind::as_str`].
    pub fn parse(s: &str) -> Result<Self, ServerError> {
        match s {
            "train_library" => Ok(Self::TrainLibrary),
            "train_dynamics" => Ok(Self::TrainDynamics),
            "explore" => Ok(Self::Explore),
            other => Err(ServerError::Store(format!(
                "operation kind {other:?} in the database is not one this server knows"
            ))),
        }
    }
}

/// Where one behaviour of a training job stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BehaviourState {
    /// Waiting for a worker.
    #[default]
    Pending,
    /// A worker is training it.
    Training,
    /// All its steps are done.
    Done,
}

/// One behaviour's progress (persisted as JSON inside the operation's progress).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct BehaviourProgress {
    /// Index in the library.
    pub index: usize,
    /// Behaviour name.
    pub name: String,
    /// Pending, training or done.
    pub state: BehaviourState,
    /// Environment steps done.
    pub env_steps: u64,
    /// Environment steps to do.
    pub total_steps: u64,
    /// Finished episodes.
    pub episodes: u64,
    /// Episodes that ended by a fall.
    pub falls: u64,
    /// Return of the last finished episode.
    pub last_episode_return: Option<f64>,
    /// Mean return of the last 10 episodes.
    pub mean_return_10: Option<f64>,
    /// Critic loss of the last update round.
    pub critic_loss: Option<f64>,
    /// Actor loss of the last update round.
    pub actor_loss: Option<f64>,
    /// TD3 updates done.
    pub updates: u64,
    /// Updates per second of update time (last chunk).
    pub updates_per_sec: f64,
    /// Environment steps per wall-clock second (last chunk).
    pub env_steps_per_sec: f64,
    /// Step of the last checkpoint (0: none).
    pub checkpoint_step: u64,
    /// Step it resumed from after the last restart.
    pub resumed_from_step: Option<u64>,
}

/// A training job's progress.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct TrainingProgress {
    /// Per behaviour, in index order.
    pub behaviours: Vec<BehaviourProgress>,
    /// Wall-clock environment steps per second since the job (re)started here.
    pub env_steps_per_sec: f64,
    /// Wall-clock updates per second since the job (re)started here.
    pub updates_per_sec: f64,
    /// Estimated seconds left.
    pub eta_seconds: Option<f64>,
    /// Operations other than library training (train_dynamics, explore): named live counters
    /// ("models_done", "env_steps", "nodes_visited", ...); `work_done` / `work_total` name the
    /// two that give the overall fraction. Empty for train_library.
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub counters: std::collections::BTreeMap<String, f64>,
}

impl TrainingProgress {
    /// Environment steps done over all behaviours.
    pub fn env_steps(&self) -> u64 {
        self.behaviours.iter().map(|b| b.env_steps).sum()
    }

    /// Environment steps to do over all behaviours.
    pub fn total_steps(&self) -> u64 {
        self.behaviours
            .iter()
            .fold(0, |sum: u64, b| sum.saturating_add(b.total_steps))
    }

    /// Updates done over all behaviours.
    pub fn updates(&self) -> u64 {
        self.behaviours.iter().map(|b| b.updates).sum()
    }

    /// Sum of the steps the behaviours resumed from after the last restart.
    pub fn resumed_from_steps(&self) -> u64 {
        self.behaviours
            .iter()
            .filter_map(|b| b.resumed_from_step)
            .sum()
    }
}

/// Everything recorded about one operation (one row of the `operations` table).
#[derive(Debug, Clone, PartialEq)]
pub struct OperationRecord {
    /// `op-...`.
    pub id: String,
    /// What it does.
    pub kind: OperationKind,
    /// Where it stands.
    pub state: OpState,
    /// The request (train_library: the spec JSON as sent).
    pub spec_json: String,
    /// Progress.
    pub progress: TrainingProgress,
    /// gRPC code and message when failed or cancelled.
    pub error: Option<(i32, String)>,
    /// What it produced (train_library: the library id).
    pub result: Option<String>,
    /// Creation time, ms since the epoch.
    pub created_ms: i64,
    /// Last change, ms since the epoch.
    pub updated_ms: i64,
    /// Restarts it was resumed after.
    pub resume_count: u32,
    /// Of those restarts, the ones after an unclean stop (a crash, kill -9) while it was
    /// unfinished; at `jobs.max_crashes` it is failed instead of resumed again.
    pub crash_count: u32,
    /// A cancel was asked for (recorded at once: a restart ends the operation CANCELLED
    /// rather than resuming it).
    pub cancel_requested: bool,
    /// Notable events, oldest first.
    pub notes: Vec<String>,
}

impl OperationRecord {
    /// Applies how the operation ended (state, result, error with its gRPC code, ETA), stamps
    /// it and logs it. The one way every kind of operation finishes; the caller persists and
    /// publishes the record.
    pub fn finish(&mut self, outcome: Outcome) {
        self.progress.eta_seconds = None;
        match outcome {
            Outcome::Succeeded { result } => {
                self.state = OpState::Succeeded;
                self.result = Some(result);
                self.progress.eta_seconds = Some(0.0);
            }
            Outcome::Cancelled { result, reason } => {
                self.state = OpState::Cancelled;
                self.result = result;
                self.error = Some((tonic::Code::Cancelled as i32, reason));
            }
            Outcome::Failed { code, message } => {
                self.state = OpState::Failed;
                self.error = Some((code as i32, message));
            }
            Outcome::Interrupted { note } => {
                self.notes.push(note);
                tracing::info!(op = %self.id, "operation interrupted by the stop");
            }
        }
        self.updated_ms = now_ms();
        match self.state {
            OpState::Failed => {
                tracing::error!(op = %self.id, error = ?self.error, "operation failed")
            }
            s if s.is_done() => {
                tracing::info!(op = %self.id, state = s.as_str(), "operation finished")
            }
            _ => {}
        }
    }

    /// A new QUEUED operation.
    pub fn new(
        id: String,
        kind: OperationKind,
        spec_json: String,
        progress: TrainingProgress,
    ) -> Self {
        let now = now_ms();
        Self {
            id,
            kind,
            state: OpState::Queued,
            spec_json,
            progress,
            error: None,
            result: None,
            created_ms: now,
            updated_ms: now,
            resume_count: 0,
            crash_count: 0,
            cancel_requested: false,
            notes: Vec::new(),
        }
    }
}

/// Accepts `operations/op-...` or `op-...` (the `name` field of operation requests).
pub fn parse_operation_name(name: &str) -> Result<&str, ServerError> {
    let id = name.strip_prefix("operations/").unwrap_or(name);
    if id.is_empty() {
        return Err(ServerError::invalid(
            "name",
            "is empty; pass the operation's id (op-...) or name (operations/op-...)",
        ));
    }
    Ok(id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_and_names() {
        let id = new_operation_id();
        assert!(id.starts_with("op-") && id.len() == 15, "{id}");
        assert_eq!(library_id_for("op-abc"), "lib-abc");
        assert_eq!(parse_operation_name("operations/op-1").ok(), Some("op-1"));
        assert_eq!(parse_operation_name("op-1").ok(), Some("op-1"));
        assert!(parse_operation_name("operations/").is_err());
    }

    #[test]
    fn states_round_trip() -> Result<(), ServerError> {
        for s in [
            OpState::Queued,
            OpState::Running,
            OpState::Succeeded,
            OpState::Failed,
            OpState::Cancelled,
        ] {
            assert_eq!(OpState::parse(s.as_str())?, s);
        }
        assert!(OpState::parse("DONE").is_err());
        assert!(!OpState::Running.is_done() && OpState::Cancelled.is_done());
        Ok(())
    }
}
