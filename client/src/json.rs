//! JSON views of the API messages, as the `hrl --json` commands print them.
//!
//! Field names are the proto field names (snake_case), so a script can read the same keys it
//! would see from grpcurl (which uses lowerCamelCase for the same fields).

use hrl_proto::v1 as pb;
use serde_json::{Value, json};

/// A state layout: names of every s^l, s^m, s^h entry plus the dimensions.
pub fn layout(l: &pb::StateLayout) -> Value {
    json!({
        "low": l.low,
        "mid": l.mid,
        "high": l.high,
        "action_dim": l.action_dim,
        "nq": l.nq,
        "nv": l.nv,
    })
}

/// One environment's description.
pub fn environment(e: &pb::Environment) -> Value {
    json!({
        "id": e.id,
        "arena": e.arena,
        "gear": e.gear,
        "seed": e.seed,
        "layout": e.layout.as_ref().map(layout),
        "steps": e.steps,
        "falls": e.falls,
        "start": [e.start_x, e.start_y],
        "contact_forces": e.contact_forces,
        "fall_handling": pb::FallHandling::try_from(e.fall_handling)
            .map_or("unknown", |f| f.as_str_name()),
        "health_rule": pb::HealthRule::try_from(e.health_rule).map_or("unknown", |h| h.as_str_name()),
        "reward": pb::RewardKind::try_from(e.reward).map_or("unknown", |r| r.as_str_name()),
        "dt": e.dt,
        "lease": e.lease,
        "owner": e.owner,
        "observation_space": e.observation_space.as_ref().map(space),
        "action_space": e.action_space.as_ref().map(space),
    })
}

/// A Gymnasium Box space (bounds left out: they are ±inf or ±1 per element).
fn space(s: &pb::Space) -> Value {
    json!({ "shape": s.shape, "dtype": s.dtype })
}

/// An observation (s^l, s^m, s^h).
pub fn observation(o: &pb::Observation) -> Value {
    json!({ "low": o.low, "mid": o.mid, "high": o.high })
}

/// Raw MuJoCo state.
pub fn raw(r: &pb::RawState) -> Value {
    json!({ "qpos": r.qpos, "qvel": r.qvel })
}

/// An environment state (reset / get state).
pub fn environment_state(s: &pb::EnvironmentState) -> Value {
    let mut v = json!({
        "id": s.id,
        "observation": s.observation.as_ref().map(observation),
        "steps": s.steps,
        "falls": s.falls,
        "episode_steps": s.episode_steps,
        "episode_falls": s.episode_falls,
    });
    if let (Some(r), Some(obj)) = (&s.raw, v.as_object_mut()) {
        obj.insert("raw".into(), raw(r));
    }
    v
}

/// A step response; `raw` appears in a transition only when the server sent it.
pub fn step_response(r: &pb::StepEnvironmentResponse) -> Value {
    let transitions: Vec<Value> = r
        .transitions
        .iter()
        .map(|t| {
            let mut v = json!({
                "observation": t.observation.as_ref().map(observation),
                "fell": t.fell,
                "terminated": t.terminated,
                "reward": t.reward,
            });
            if let (false, Some(obj)) = (t.reward_terms.is_empty(), v.as_object_mut()) {
                obj.insert("reward_terms".into(), json!(t.reward_terms));
            }
            if let (Some(raw_state), Some(obj)) = (&t.raw, v.as_object_mut()) {
                obj.insert("raw".into(), raw(raw_state));
            }
            v
        })
        .collect();
    json!({
        "transitions": transitions,
        "steps": r.steps,
        "falls": r.falls,
        "episode_steps": r.episode_steps,
        "episode_falls": r.episode_falls,
    })
}

/// A built-in arena with its map.
pub fn builtin_arena(a: &pb::BuiltinArena) -> Value {
    json!({
        "name": a.name,
        "description": a.description,
        "maze": a.maze.as_ref().map(|m| json!({
            "rows": m.rows,
            "scale": m.scale,
            "wall_height": m.wall_height,
        })),
        "walls": a.walls.as_ref().map(|w| json!({
            "walls": w.walls.iter().map(|b| json!({
                "center_x": b.center_x,
                "center_y": b.center_y,
                "half_x": b.half_x,
                "half_y": b.half_y,
                "height": b.height,
            })).collect::<Vec<_>>(),
            "start": [w.start_x, w.start_y],
        })),
    })
}

/// A protobuf timestamp as RFC 3339 UTC (`2026-01-31T12:00:00.250Z`); `null` when unset.
pub fn timestamp(t: Option<&prost_types::Timestamp>) -> Value {
    t.map_or(Value::Null, |t| Value::String(rfc3339(t)))
}

/// RFC 3339 UTC with milliseconds (times before 1970 show as the epoch: the server never
/// sends them).
pub fn rfc3339(t: &prost_types::Timestamp) -> String {
    let secs = u64::try_from(t.seconds).unwrap_or(0);
    let nanos = u32::try_from(t.nanos).unwrap_or(0).min(999_999_999);
    let at = std::time::UNIX_EPOCH + std::time::Duration::new(secs, nanos);
    humantime::format_rfc3339_millis(at).to_string()
}

/// The upper-case name of an enum value without its type prefix (`OPERATION_STATE_QUEUED`
/// → `QUEUED`).
fn short(name: &'static str, prefix: &str) -> &'static str {
    name.strip_prefix(prefix).unwrap_or(name)
}

/// A behaviour's training state name (`PENDING`, `TRAINING`, ...).
pub fn behaviour_state(v: i32) -> &'static str {
    short(
        pb::BehaviourTrainingState::try_from(v)
            .unwrap_or(pb::BehaviourTrainingState::Unspecified)
            .as_str_name(),
        "BEHAVIOUR_TRAINING_STATE_",
    )
}

/// A library's state name (`OK`, `QUARANTINED`, `MISSING`).
pub fn library_state(v: i32) -> &'static str {
    short(
        pb::LibraryState::try_from(v)
            .unwrap_or(pb::LibraryState::Unspecified)
            .as_str_name(),
        "LIBRARY_STATE_",
    )
}

/// Training progress.
pub fn training_progress(p: &pb::TrainingProgress) -> Value {
    json!({
        "env_steps": p.env_steps,
        "total_steps": p.total_steps,
        "fraction": p.fraction,
        "env_steps_per_sec": p.env_steps_per_sec,
        "updates_per_sec": p.updates_per_sec,
        "eta_seconds": p.eta_seconds,
        "resumed_from_steps": p.resumed_from_steps,
        "counters": p.counters.iter().collect::<std::collections::BTreeMap<_, _>>(),
        "behaviours": p.behaviours.iter().map(|b| json!({
            "index": b.index,
            "name": b.name,
            "state": behaviour_state(b.state),
            "env_steps": b.env_steps,
            "total_steps": b.total_steps,
            "episodes": b.episodes,
            "falls": b.falls,
            "last_episode_return": b.last_episode_return,
            "mean_return_10": b.mean_return_10,
            "critic_loss": b.critic_loss,
            "actor_loss": b.actor_loss,
            "updates": b.updates,
            "updates_per_sec": b.updates_per_sec,
            "env_steps_per_sec": b.env_steps_per_sec,
            "checkpoint_step": b.checkpoint_step,
            "resumed_from_step": b.resumed_from_step,
        })).collect::<Vec<_>>(),
    })
}

/// A long-running operation; `state` is `QUEUED`, `RUNNING`, `SUCCEEDED`, `FAILED` or
/// `CANCELLED`.
pub fn operation(o: &pb::Operation) -> Value {
    json!({
        "id": o.id,
        "name": o.name,
        "owner": o.owner,
        "kind": o.kind,
        "state": crate::client::operation_state_name(o),
        "done": o.done,
        "progress": o.progress.as_ref().map(training_progress),
        "error": o.error.as_ref().map(|e| json!({ "code": e.code, "message": e.message })),
        "result": o.result,
        "library_id": o.library_id,
        "create_time": timestamp(o.create_time.as_ref()),
        "update_time": timestamp(o.update_time.as_ref()),
        "resume_count": o.resume_count,
        "notes": o.notes,
        "spec_json": o.spec_json,
        "result_json": o.result_json,
        // The result document itself, when there is one (train_dynamics, explore).
        "result_doc": serde_json::from_str::<Value>(&o.result_json).ok(),
    })
}

/// A behaviour library; `manifest` is the parsed manifest JSON when the server sent one.
pub fn library(l: &pb::Library) -> Value {
    let manifest = if l.manifest_json.is_empty() {
        Value::Null
    } else {
        serde_json::from_str(&l.manifest_json).unwrap_or(Value::Null)
    };
    json!({
        "id": l.id,
        "owner": l.owner,
        "shared": l.shared,
        "name": l.name,
        "gear": l.gear,
        "obs_dim": l.obs_dim,
        "state": library_state(l.state),
        "state_reason": l.state_reason,
        "operation_id": l.operation_id,
        "path": l.path,
        "size_bytes": l.size_bytes,
        "sha256": l.sha256,
        "create_time": timestamp(l.create_time.as_ref()),
        "behaviours": l.behaviours.iter().map(|b| json!({
            "name": b.name,
            "v": b.v,
            "env_steps": b.env_steps,
            "episodes": b.episodes,
            "falls": b.falls,
            "updates": b.updates,
        })).collect::<Vec<_>>(),
        "manifest": manifest,
    })
}

/// An evaluation table.
pub fn evaluation(r: &pb::EvaluateLibraryResponse) -> Value {
    json!({
        "library_id": r.library_id,
        "rollouts": r.rollouts,
        "steps": r.steps,
        "seed": r.seed,
        "behaviours": r.behaviours.iter().map(|b| json!({
            "name": b.name,
            "progress_mean": b.progress_mean,
            "progress_std": b.progress_std,
            "drift_mean": b.drift_mean,
            "heading_change_mean_deg": b.heading_change_mean_deg,
            "heading_change_abs_mean_deg": b.heading_change_abs_mean_deg,
            "falls": b.falls,
            "commanded_distance": b.commanded_distance,
            "speed_mean": b.speed_mean,
            "per_rollout": b.per_rollout.iter().map(|r| json!({
                "progress": r.progress,
                "drift": r.drift,
                "heading_change_deg": r.heading_change_deg,
                "displacement": [r.displacement_x, r.displacement_y],
                "falls": r.falls,
            })).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
    })
}

/// A graph node's state name (`UNVISITED`, `VISITED`, ...).
pub fn node_state(v: i32) -> &'static str {
    short(
        pb::NodeState::try_from(v)
            .unwrap_or(pb::NodeState::Unspecified)
            .as_str_name(),
        "NODE_STATE_",
    )
}

/// A graph edge's state name (`UNKNOWN`, `FEASIBLE`, `BLOCKED`).
pub fn edge_state(v: i32) -> &'static str {
    short(
        pb::EdgeState::try_from(v)
            .unwrap_or(pb::EdgeState::Unspecified)
            .as_str_name(),
        "EDGE_STATE_",
    )
}

fn graph_counts(c: Option<&pb::GraphCounts>) -> Value {
    let c = c.copied().unwrap_or_default();
    json!({
        "nodes": c.nodes, "visited": c.visited, "edges": c.edges,
        "feasible": c.feasible, "blocked": c.blocked, "unknown": c.unknown,
    })
}

/// An agent.
pub fn agent(a: &pb::Agent) -> Value {
    json!({
        "id": a.id,
        "owner": a.owner,
        "library_id": a.library_id,
        "env_id": a.env_id,
        "env_live": a.env_live,
        "arena": a.arena,
        "gear": a.gear,
        "graph_config": serde_json::from_str::<Value>(&a.graph_config_json).unwrap_or(Value::Null),
        "counts": graph_counts(a.counts.as_ref()),
        "explore_steps": a.explore_steps,
        "navigate_steps": a.navigate_steps,
        "falls": a.falls,
        "position": [a.x, a.y],
        "busy_with": a.busy_with,
        "create_time": timestamp(a.create_time.as_ref()),
        "update_time": timestamp(a.update_time.as_ref()),
    })
}

/// A recorded video.
pub fn video(v: &pb::Video) -> Value {
    json!({
        "id": v.id,
        "agent_id": v.agent_id,
        "source": v.source,
        "operation_id": v.operation_id,
        "batch_id": v.batch_id,
        "run_index": v.run_index,
        "camera": v.camera,
        "width": v.width,
        "height": v.height,
        "fps": v.fps,
        "stride": v.stride,
        "overlay": v.overlay,
        "frames": v.frames,
        "frames_left_out": v.frames_left_out,
        "duration_seconds": v.duration_seconds,
        "env_steps": v.env_steps,
        "size_bytes": v.size_bytes,
        "sha256": v.sha256,
        "create_time": timestamp(v.create_time.as_ref()),
    })
}

fn graph_node(n: Option<&pb::GraphNode>) -> Value {
    n.map_or(
        Value::Null,
        |n| json!({ "ix": n.ix, "iy": n.iy, "x": n.x, "y": n.y, "state": node_state(n.state) }),
    )
}

/// An agent's graph, without its SVG picture (`svg_bytes` says how large it is).
pub fn graph(g: &pb::Graph) -> Value {
    json!({
        "agent_id": g.agent_id,
        "origin": [g.origin_x, g.origin_y],
        "spacing": [g.spacing_x, g.spacing_y],
        "shape": [g.columns, g.rows],
        "counts": graph_counts(g.counts.as_ref()),
        "nodes": g.nodes.iter().map(|n| graph_node(Some(n))).collect::<Vec<_>>(),
        "edges": g.edges.iter().map(|e| json!({
            "a": graph_node(e.a.as_ref()), "b": graph_node(e.b.as_ref()), "state": edge_state(e.state),
        })).collect::<Vec<_>>(),
        "position": [g.x, g.y],
        "position_node": graph_node(g.position_node.as_ref()),
        "svg_bytes": g.svg.len(),
    })
}

/// A navigation: every step, then the result (without its SVG picture).
pub fn navigation(n: &crate::Navigation) -> Value {
    let r = &n.result;
    let steps: Vec<Value> = n
        .steps
        .iter()
        .map(|s| {
            json!({
                "step": s.step, "x": s.x, "y": s.y, "behaviour": s.behaviour,
                "behaviour_name": s.behaviour_name, "predicted": [s.predicted_dx, s.predicted_dy],
                "actual": [s.dx, s.dy], "fell": s.fell, "distance": s.distance,
            })
        })
        .collect();
    let result = json!({
        "status": r.status, "reached": r.reached, "steps": r.steps, "falls": r.falls,
        "final_distance": r.final_distance, "final_position": [r.final_x, r.final_y],
        "goal": [r.goal_x, r.goal_y], "plans": r.plans, "blocked_edges": r.blocked_edges,
    });
    json!({ "steps": steps, "result": result })
}

fn run_counts(c: Option<&pb::RunCounts>) -> Value {
    let c = c.copied().unwrap_or_default();
    json!({
        "queued": c.queued,
        "running": c.running,
        "succeeded": c.succeeded,
        "failed": c.failed,
        "cancelled": c.cancelled,
        "total": c.total,
    })
}

/// A batch with its runs; `state` is `QUEUED`, `RUNNING`, `SUCCEEDED`, `FAILED` or
/// `CANCELLED`.
pub fn batch(b: &pb::Batch) -> Value {
    json!({
        "id": b.id,
        "name": b.name,
        "owner": b.owner,
        "display_name": b.display_name,
        "state": crate::experiments::batch_state_name(b),
        "done": b.done,
        "counts": run_counts(b.counts.as_ref()),
        "fraction": b.fraction,
        "cancel_requested": b.cancel_requested,
        "backend": b.backend,
        "create_time": timestamp(b.create_time.as_ref()),
        "update_time": timestamp(b.update_time.as_ref()),
        "notes": b.notes,
        "spec_json": b.spec_json,
        "runs": b.runs.iter().map(|r| json!({
            "index": r.index,
            "task": r.task,
            "seed": r.seed,
            "overrides": serde_json::from_str::<Value>(&r.overrides_json).unwrap_or(Value::Null),
            "library_id": r.library_id,
            "state": crate::experiments::run_state_name(r.state),
            "fraction": r.fraction,
            "phase": r.phase,
            "env_steps": r.env_steps,
            "counters": r.counters,
            "error": r.error,
            "attempts": r.attempts,
            "start_time": timestamp(r.start_time.as_ref()),
            "finish_time": timestamp(r.finish_time.as_ref()),
            "wall_secs": r.wall_secs,
            "backend_job": r.backend_job,
            "backend_task": r.backend_task,
        })).collect::<Vec<_>>(),
    })
}

/// A batch's results: its finished runs, per task and metric summaries, and the paper table.
pub fn batch_results(r: &pb::BatchResults) -> Value {
    json!({
        "batch_id": r.batch_id,
        "batch": r.batch.as_ref().map(batch),
        "runs": r.runs.iter().map(|x| json!({
            "index": x.index,
            "task": x.task,
            "seed": x.seed,
            "metrics": x.metrics,
            "env_steps": x.env_steps,
            "falls": x.falls,
            "wall_secs": x.wall_secs,
        })).collect::<Vec<_>>(),
        "summary": r.summary.iter().map(|s| json!({
            "task": s.task,
            "metric": s.metric,
            "runs": s.runs,
            "mean": s.mean,
            "std": s.std,
            "min": s.min,
            "max": s.max,
        })).collect::<Vec<_>>(),
        "table_text": r.table_text,
        "table_csv": r.table_csv,
        "runs_csv": r.runs_csv,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_only_when_present() {
        let r = pb::StepEnvironmentResponse {
            transitions: vec![pb::Transition {
                observation: Some(pb::Observation {
                    low: vec![1.0],
                    mid: vec![],
                    high: vec![0.5, 0.25],
                }),
                fell: true,
                raw: None,
                ..pb::Transition::default()
            }],
            steps: 3,
            falls: 1,
            episode_steps: 2,
            episode_falls: 0,
            frames: Vec::new(),
        };
        let v = step_response(&r);
        assert_eq!(v["steps"], 3);
        assert_eq!(v["transitions"][0]["fell"], true);
        assert_eq!(v["transitions"][0]["observation"]["high"][1], 0.25);
        assert!(v["transitions"][0].get("raw").is_none());
    }

    #[test]
    fn timestamps_are_rfc3339() {
        let t = |seconds, nanos| prost_types::Timestamp { seconds, nanos };
        assert_eq!(rfc3339(&t(0, 0)), "1970-01-01T00:00:00.000Z");
        assert_eq!(
            rfc3339(&t(951_782_400, 250_000_000)),
            "2000-02-29T00:00:00.250Z"
        );
        assert_eq!(rfc3339(&t(1_767_225_599, 0)), "2025-12-31T23:59:59.000Z");
        assert_eq!(timestamp(None), Value::Null);
    }

    #[test]
    fn operation_state_names_are_short() {
        let op = pb::Operation {
            state: pb::OperationState::Cancelled as i32,
            done: true,
            ..pb::Operation::default()
        };
        let v = operation(&op);
        assert_eq!(v["state"], "CANCELLED");
        assert_eq!(v["done"], true);
        assert_eq!(
            library_state(pb::LibraryState::Quarantined as i32),
            "QUARANTINED"
        );
        assert_eq!(node_state(pb::NodeState::Visited as i32), "VISITED");
        assert_eq!(edge_state(pb::EdgeState::Blocked as i32), "BLOCKED");
        assert_eq!(edge_state(-1), "UNSPECIFIED");
    }
}
