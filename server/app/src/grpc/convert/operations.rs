//! BehaviourService and OperationService: library specs, libraries, operations.

use hrl_agent::{AgentError, BehaviourEvaluation, LibrarySpec};
use hrl_proto::v1 as pb;

use super::timestamp;
use crate::error::ServerError;
use crate::libraries::{self, EvalParams};
use crate::operation::{BehaviourState, OpState, OperationKind, OperationRecord, TrainingProgress};
use crate::store::{ArtefactRecord, ArtefactState};

/// Rollouts per behaviour when EvaluateLibrary sends 0.
pub const DEFAULT_EVAL_ROLLOUTS: usize = 10;
/// Steps per rollout when EvaluateLibrary sends 0 (5 simulated seconds).
pub const DEFAULT_EVAL_STEPS: usize = 100;

/// An agent config error as a request error under `spec_json.` (`prefix` is the path of the
/// struct that was validated, e.g. `td3.`).
fn spec_error(e: AgentError, prefix: &str) -> ServerError {
    match e {
        AgentError::InvalidConfig { field, reason } => {
            ServerError::invalid(format!("spec_json.{prefix}{field}"), reason)
        }
        other => ServerError::Agent(other),
    }
}

/// TrainLibraryRequest.spec_json as a validated [`LibrarySpec`]: any subset of its keys (the
/// rest are the paper's defaults), unknown keys refused; every error names the field.
pub fn library_spec(spec_json: &str) -> Result<LibrarySpec, ServerError> {
    if spec_json.trim().is_empty() {
        return Err(ServerError::invalid(
            "spec_json",
            "is empty; send a library spec as JSON, e.g. {\"name\": \"gear150\"} for the \
             paper's defaults (see configs/behaviours-gear150.json)",
        ));
    }
    let mut de = serde_json::Deserializer::from_str(spec_json);
    let spec: LibrarySpec = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let field = if path == "." || path.is_empty() {
            "spec_json".to_owned()
        } else {
            format!("spec_json.{path}")
        };
        ServerError::invalid(field, e.into_inner().to_string())
    })?;
    de.end()
        .map_err(|e| ServerError::invalid("spec_json", format!("trailing characters: {e}")))?;
    // The TD3 block first, so that its errors carry their `td3.` prefix.
    spec.td3.validate().map_err(|e| spec_error(e, "td3."))?;
    spec.validate().map_err(|e| spec_error(e, ""))?;
    Ok(spec)
}

/// Checks a library id field.
pub fn library_id(id: &str) -> Result<&str, ServerError> {
    if id.is_empty() {
        return Err(ServerError::invalid(
            "id",
            "is empty; pass a library id (lib-...) from ListLibraries or a TrainLibrary result",
        ));
    }
    Ok(id)
}

/// The evaluation an EvaluateLibrary request asks for (0 → the defaults).
pub fn eval_params(req: &pb::EvaluateLibraryRequest) -> EvalParams {
    let or = |v: u32, default: usize| if v == 0 { default } else { v as usize };
    EvalParams {
        rollouts: or(req.rollouts, DEFAULT_EVAL_ROLLOUTS),
        steps: or(req.steps, DEFAULT_EVAL_STEPS),
        seed: req.seed,
    }
}

/// The wire enum of an operation state.
pub fn operation_state(s: OpState) -> pb::OperationState {
    match s {
        OpState::Queued => pb::OperationState::Queued,
        OpState::Running => pb::OperationState::Running,
        OpState::Succeeded => pb::OperationState::Succeeded,
        OpState::Failed => pb::OperationState::Failed,
        OpState::Cancelled => pb::OperationState::Cancelled,
    }
}

fn behaviour_state(s: BehaviourState) -> pb::BehaviourTrainingState {
    match s {
        BehaviourState::Pending => pb::BehaviourTrainingState::Pending,
        BehaviourState::Training => pb::BehaviourTrainingState::Training,
        BehaviourState::Done => pb::BehaviourTrainingState::Done,
    }
}

/// The progress message of a training operation.
pub fn training_progress(p: &TrainingProgress) -> pb::TrainingProgress {
    let (done, total) = if p.behaviours.is_empty() && !p.counters.is_empty() {
        // Operations without behaviours count their own work (models, environment steps).
        let get = |k: &str| p.counters.get(k).copied().unwrap_or(0.0).max(0.0) as u64;
        (get("work_done"), get("work_total"))
    } else {
        (p.env_steps(), p.total_steps())
    };
    pb::TrainingProgress {
        env_steps: done,
        total_steps: total,
        fraction: if total == 0 {
            0.0
        } else {
            done as f64 / total as f64
        },
        env_steps_per_sec: p.env_steps_per_sec,
        updates_per_sec: p.updates_per_sec,
        eta_seconds: p.eta_seconds,
        behaviours: p
            .behaviours
            .iter()
            .map(|b| pb::BehaviourProgress {
                index: b.index as u32,
                name: b.name.clone(),
                state: behaviour_state(b.state) as i32,
                env_steps: b.env_steps,
                total_steps: b.total_steps,
                episodes: b.episodes,
                falls: b.falls,
                last_episode_return: b.last_episode_return,
                mean_return_10: b.mean_return_10,
                critic_loss: b.critic_loss,
                actor_loss: b.actor_loss,
                updates: b.updates,
                updates_per_sec: b.updates_per_sec,
                env_steps_per_sec: b.env_steps_per_sec,
                checkpoint_step: b.checkpoint_step,
                resumed_from_step: b.resumed_from_step,
            })
            .collect(),
        resumed_from_steps: p.resumed_from_steps(),
        counters: p.counters.iter().map(|(k, v)| (k.clone(), *v)).collect(),
    }
}

/// The Operation message of a record.
pub fn operation(r: &OperationRecord) -> pb::Operation {
    let library_id = match (r.kind, r.state, &r.result) {
        (OperationKind::TrainLibrary, OpState::Succeeded, Some(id)) => id.clone(),
        _ => String::new(),
    };
    // Other kinds keep a JSON result that names what they worked on.
    let (resource, result_json) = match (r.kind, &r.result) {
        (OperationKind::TrainLibrary, _) | (_, None) => (None, String::new()),
        (_, Some(json)) => {
            let v: serde_json::Value = serde_json::from_str(json).unwrap_or_default();
            let name = match (v["library_id"].as_str(), v["agent_id"].as_str()) {
                (_, Some(agent)) => Some(format!("agents/{agent}")),
                (Some(lib), None) => Some(format!("libraries/{lib}")),
                (None, None) => None,
            };
            (name, json.clone())
        }
    };
    pb::Operation {
        // Filled in by the handlers, which know the owners.
        owner: String::new(),
        name: format!("operations/{}", r.id),
        id: r.id.clone(),
        kind: r.kind.as_str().to_owned(),
        done: r.state.is_done(),
        state: operation_state(r.state) as i32,
        progress: Some(training_progress(&r.progress)),
        error: r.error.as_ref().map(|(code, message)| pb::OperationError {
            code: *code,
            message: super::text(message),
        }),
        result: match resource {
            Some(name) => name,
            None if library_id.is_empty() => String::new(),
            None => format!("libraries/{library_id}"),
        },
        library_id,
        create_time: Some(timestamp(r.created_ms)),
        update_time: Some(timestamp(r.updated_ms)),
        resume_count: r.resume_count,
        notes: super::notes(&r.notes),
        spec_json: r.spec_json.clone(),
        result_json,
    }
}

fn library_state(s: ArtefactState) -> pb::LibraryState {
    match s {
        ArtefactState::Ok => pb::LibraryState::Ok,
        ArtefactState::Quarantined => pb::LibraryState::Quarantined,
        ArtefactState::Missing => pb::LibraryState::Missing,
    }
}

/// The Library message of a record, with its manifest for GetLibrary.
pub fn library(r: &ArtefactRecord, manifest_json: Option<String>) -> pb::Library {
    let meta = libraries::meta(r);
    pb::Library {
        // Filled in by the handlers, which know the owners and what is shared.
        owner: String::new(),
        shared: false,
        id: r.id.clone(),
        name: meta.name,
        gear: meta.gear,
        behaviours: meta
            .behaviours
            .into_iter()
            .map(|b| pb::LibraryBehaviour {
                name: b.name,
                v: b.v,
                env_steps: b.env_steps,
                episodes: b.episodes,
                falls: b.falls,
                updates: b.updates,
            })
            .collect(),
        state: library_state(r.state) as i32,
        state_reason: super::text(&r.state_reason),
        operation_id: r.operation_id.clone().unwrap_or_default(),
        path: r.path.clone(),
        size_bytes: r.digest.size,
        sha256: r.digest.sha256.clone(),
        create_time: Some(timestamp(r.created_ms)),
        manifest_json: manifest_json.unwrap_or_default(),
        obs_dim: meta.obs_dim as u32,
    }
}

/// The EvaluateLibrary response.
pub fn evaluation(
    library_id: &str,
    params: EvalParams,
    evals: Vec<BehaviourEvaluation>,
) -> pb::EvaluateLibraryResponse {
    pb::EvaluateLibraryResponse {
        library_id: library_id.to_owned(),
        rollouts: params.rollouts as u32,
        steps: params.steps as u32,
        seed: params.seed,
        behaviours: evals
            .into_iter()
            .map(|e| pb::BehaviourEvaluation {
                name: e.name,
                progress_mean: e.progress_mean,
                progress_std: e.progress_std,
                drift_mean: e.drift_mean,
                heading_change_mean_deg: e.heading_change_mean_deg,
                heading_change_abs_mean_deg: e.heading_change_abs_mean_deg,
                falls: e.falls,
                commanded_distance: e.commanded_distance,
                speed_mean: e.speed_mean,
                per_rollout: e
                    .per_rollout
                    .into_iter()
                    .map(|r| pb::RolloutMetrics {
                        progress: r.progress,
                        drift: r.drift,
                        heading_change_deg: r.heading_change_deg,
                        displacement_x: r.displacement[0],
                        displacement_y: r.displacement[1],
                        falls: r.falls,
                    })
                    .collect(),
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msg(r: Result<impl std::fmt::Debug, ServerError>) -> String {
        match r {
            Ok(v) => panic!("expected an error, got {v:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn library_spec_errors_name_the_field() {
        let m = msg(library_spec(""));
        assert!(m.starts_with("spec_json: is empty"), "{m}");
        let m = msg(library_spec("{\"td3\": {\"total_steps\": \"many\"}}"));
        assert!(
            m.starts_with("spec_json.td3.total_steps: invalid type"),
            "{m}"
        );
        let m = msg(library_spec("{\"td3\": {\"gama\": 0.9}}"));
        assert!(m.starts_with("spec_json.td3") && m.contains("gama"), "{m}");
        let m = msg(library_spec("{\"td3\": {\"hidden_sizes\": []}}"));
        assert!(m.starts_with("spec_json.td3.hidden_sizes:"), "{m}");
        let m = msg(library_spec("{\"td3\": {\"total_steps\": 0}}"));
        assert!(m.starts_with("spec_json.td3.total_steps:"), "{m}");
        let m = msg(library_spec("{\"gear\": 77}"));
        assert!(
            m.starts_with("spec_json.gear:") && m.contains("150 or 30"),
            "{m}"
        );
        let m = msg(library_spec("{\"checkpoint_every\": 0}"));
        assert!(m.starts_with("spec_json.checkpoint_every:"), "{m}");
        let m = msg(library_spec("{} x"));
        assert!(m.starts_with("spec_json: trailing"), "{m}");
        let spec = library_spec("{\"name\": \"t\", \"td3\": {\"total_steps\": 400}}");
        let spec = spec.unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(spec.td3.total_steps, 400);
        assert_eq!(spec.td3.hidden_sizes, vec![256, 256], "defaults fill in");
    }

    #[test]
    fn operations_convert() {
        let mut r = OperationRecord::new(
            "op-1".into(),
            OperationKind::TrainLibrary,
            "{}".into(),
            TrainingProgress::default(),
        );
        r.created_ms = 1_500;
        let op = operation(&r);
        assert_eq!(op.name, "operations/op-1");
        assert_eq!(op.state, pb::OperationState::Queued as i32);
        assert!(!op.done && op.library_id.is_empty() && op.result.is_empty());
        assert_eq!(
            op.create_time,
            Some(prost_types::Timestamp {
                seconds: 1,
                nanos: 500_000_000
            })
        );
        r.state = OpState::Succeeded;
        r.result = Some("lib-1".into());
        let op = operation(&r);
        assert!(op.done);
        assert_eq!(op.result, "libraries/lib-1");
        assert_eq!(op.library_id, "lib-1");
        let p = eval_params(&pb::EvaluateLibraryRequest {
            id: "lib-1".into(),
            rollouts: 0,
            steps: 7,
            seed: 3,
        });
        assert_eq!((p.rollouts, p.steps, p.seed), (10, 7, 3));
    }
}
