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
    })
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
            });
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
            }],
            steps: 3,
            falls: 1,
            episode_steps: 2,
            episode_falls: 0,
        };
        let v = step_response(&r);
        assert_eq!(v["steps"], 3);
        assert_eq!(v["transitions"][0]["fell"], true);
        assert_eq!(v["transitions"][0]["observation"]["high"][1], 0.25);
        assert!(v["transitions"][0].get("raw").is_none());
    }
}
