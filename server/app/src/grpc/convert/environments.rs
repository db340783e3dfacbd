//! EnvironmentService requests and responses.

use hrl_proto::v1 as pb;
use hrl_sim::{
    ACTION_DIM, Arena, BUILTIN_ARENAS, EnvConfig, Gear, HealthRule, MAX_COORD, MAX_WALL_HEIGHT,
    MazeMap, NQ, NV, Observation, SimError, StateLayout, WallBox,
};

use crate::bounds::Limits;
use crate::env_pool::{
    Action, Counters, EnvSnapshot, EnvSpec, EnvSummary, RawState, StepBatch, StepOptions,
    StepTransition,
};
use crate::error::ServerError;

/// Default maze cell size when a request sends 0 (Gymnasium-Robotics' default).
pub const DEFAULT_MAZE_SCALE: f64 = 4.0;
/// Default wall height when a request sends 0.
pub const DEFAULT_WALL_HEIGHT: f64 = 1.0;

/// Longest environment id accepted (ours are `env-` and 12 hex digits). Longer ones are
/// refused before lookup, so error messages never echo a huge attacker-chosen string.
pub const MAX_ID_BYTES: usize = 128;

/// Checks an environment id field.
pub fn env_id(id: &str) -> Result<&str, ServerError> {
    if id.is_empty() {
        return Err(ServerError::invalid(
            "id",
            "is empty; pass the id that CreateEnvironment returned",
        ));
    }
    if let Some(c) = id.chars().find(|c| c.is_control()) {
        return Err(ServerError::invalid(
            "id",
            format!(
                "contains the control character U+{:04X}; pass the id that CreateEnvironment \
                 returned",
                u32::from(c)
            ),
        ));
    }
    if id.len() > MAX_ID_BYTES {
        return Err(ServerError::invalid(
            "id",
            format!(
                "is {} bytes long, at most {MAX_ID_BYTES} are allowed; pass the id that \
                 CreateEnvironment returned (env- and 12 hex digits)",
                id.len()
            ),
        ));
    }
    Ok(id)
}

/// A CreateEnvironment request as a validated [`EnvSpec`].
pub fn create_request(
    req: pb::CreateEnvironmentRequest,
    limits: &Limits,
    created_by: String,
    owner: Option<String>,
) -> Result<EnvSpec, ServerError> {
    let gear = if req.gear == 0 {
        Gear::Gear150
    } else {
        Gear::try_from(req.gear)?
    };
    let (arena, arena_name) = arena(req.arena, limits)?;
    let recover_falls = match pb::FallHandling::try_from(req.fall_handling) {
        Ok(pb::FallHandling::Unspecified | pb::FallHandling::Recover) => true,
        Ok(pb::FallHandling::Terminate) => false,
        Err(_) => return Err(unknown_enum("fall_handling", req.fall_handling)),
    };
    let health = match pb::HealthRule::try_from(req.health_rule) {
        Ok(pb::HealthRule::Unspecified | pb::HealthRule::Paper) => HealthRule::Paper,
        Ok(pb::HealthRule::Gymnasium) => HealthRule::Gymnasium,
        Err(_) => return Err(unknown_enum("health_rule", req.health_rule)),
    };
    let ant_v5_reward = match pb::RewardKind::try_from(req.reward) {
        Ok(pb::RewardKind::Unspecified | pb::RewardKind::None) => false,
        Ok(pb::RewardKind::AntV5) => true,
        Err(_) => return Err(unknown_enum("reward", req.reward)),
    };
    let defaults = EnvConfig::default();
    let pair = |field: &str, v: &[f64], default: (f64, f64)| match v {
        [] => Ok(default),
        [lo, hi] => Ok((*lo, *hi)),
        _ => Err(ServerError::invalid(
            field,
            format!(
                "must be empty (the default) or two numbers (min, max), got {} values",
                v.len()
            ),
        )),
    };
    Ok(EnvSpec {
        config: EnvConfig {
            arena,
            gear,
            seed: req.seed,
            contact_forces: req.contact_forces,
            recover_falls,
            health,
            ant_v5_reward,
            healthy_z_range: pair(
                "healthy_z_range",
                &req.healthy_z_range,
                defaults.healthy_z_range,
            )?,
            contact_force_range: pair(
                "contact_force_range",
                &req.contact_force_range,
                defaults.contact_force_range,
            )?,
            ..defaults
        },
        arena_name,
        created_by,
        lease: (!req.lease.is_empty())
            .then(|| lease(&req.lease))
            .transpose()?,
        owner,
    })
}

/// Longest lease name.
pub const MAX_LEASE_LEN: usize = 128;

/// A lease name as given, or an error saying what it may hold.
pub fn lease(lease: &str) -> Result<String, ServerError> {
    let fine = |c: char| c.is_ascii_alphanumeric() || "._:-@".contains(c);
    if lease.is_empty() || lease.len() > MAX_LEASE_LEN || !lease.chars().all(fine) {
        return Err(ServerError::invalid(
            "lease",
            format!(
                "must be 1 to {MAX_LEASE_LEN} of A-Z a-z 0-9 . _ : - @, got {:?}",
                lease.chars().take(MAX_LEASE_LEN + 1).collect::<String>()
            ),
        ));
    }
    Ok(lease.to_owned())
}

fn unknown_enum(field: &str, value: i32) -> ServerError {
    ServerError::invalid(
        field,
        format!("{value} is not one of this field's values (see the proto's enum)"),
    )
}

/// Names of the built-in arenas, comma-separated, for error messages.
fn builtin_names() -> String {
    BUILTIN_ARENAS
        .iter()
        .map(|(n, _)| *n)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Puts `arena.` in front of a sim field path so that it matches the request.
fn under_arena(e: SimError) -> ServerError {
    match e {
        SimError::InvalidArgument { field, reason } => ServerError::InvalidArgument {
            field: format!("arena.{field}"),
            reason,
        },
        other => ServerError::Sim(other),
    }
}

/// An [`pb::ArenaSpec`] as a sim [`Arena`] plus its display name.
pub fn arena(spec: Option<pb::ArenaSpec>, limits: &Limits) -> Result<(Arena, String), ServerError> {
    let missing = || {
        ServerError::invalid(
            "arena",
            format!(
                "is required: set arena.builtin (one of {}), arena.maze or arena.walls",
                builtin_names()
            ),
        )
    };
    match spec.and_then(|s| s.kind).ok_or_else(missing)? {
        pb::arena_spec::Kind::Builtin(name) => {
            if name.is_empty() {
                return Err(ServerError::invalid(
                    "arena.builtin",
                    format!("is empty; use one of {}", builtin_names()),
                ));
            }
            // Names are echoed in errors: never echo control characters (terminal escapes).
            if let Some(c) = name.chars().find(|c| c.is_control()) {
                return Err(ServerError::invalid(
                    "arena.builtin",
                    format!(
                        "contains the control character U+{:04X}; use one of {}",
                        u32::from(c),
                        builtin_names()
                    ),
                ));
            }
            if name.len() > MAX_ID_BYTES {
                return Err(ServerError::invalid(
                    "arena.builtin",
                    format!(
                        "is {} bytes long, at most {MAX_ID_BYTES} are allowed; use one of {}",
                        name.len(),
                        builtin_names()
                    ),
                ));
            }
            Ok((Arena::builtin(&name)?, name))
        }
        pb::arena_spec::Kind::Maze(m) => {
            let cols = m
                .rows
                .iter()
                .map(|r| {
                    r.chars()
                        .filter(|c| !c.is_whitespace() && *c != ',')
                        .count()
                })
                .max()
                .unwrap_or(0);
            let cells = m.rows.len().saturating_mul(cols);
            if cells > limits.max_maze_cells {
                return Err(ServerError::LimitExceeded {
                    message: format!(
                        "arena.maze: {} rows × {cols} columns = {cells} cells, above the limit of \
                         {} (limits.max_maze_cells)",
                        m.rows.len(),
                        limits.max_maze_cells
                    ),
                });
            }
            let scale = if m.scale == 0.0 {
                DEFAULT_MAZE_SCALE
            } else {
                m.scale
            };
            let wall_height = if m.wall_height == 0.0 {
                DEFAULT_WALL_HEIGHT
            } else {
                m.wall_height
            };
            let map = MazeMap::parse(&m.rows, scale, wall_height).map_err(under_arena)?;
            Ok((Arena::Maze(map), "custom-maze".to_owned()))
        }
        pb::arena_spec::Kind::Walls(w) => Ok((walls(&w, limits)?, "custom-walls".to_owned())),
    }
}

fn finite_coord(field: String, v: f64) -> Result<f64, ServerError> {
    if v.is_finite() && v.abs() <= MAX_COORD {
        Ok(v)
    } else {
        Err(ServerError::invalid(
            field,
            format!("must be a finite number within ±{MAX_COORD}, got {v}"),
        ))
    }
}

fn positive(field: String, v: f64, max: f64) -> Result<f64, ServerError> {
    if v.is_finite() && v > 0.0 && v <= max {
        Ok(v)
    } else {
        Err(ServerError::invalid(
            field,
            format!("must be a finite number in (0, {max}], got {v}"),
        ))
    }
}

/// A [`pb::WallList`] as an [`Arena::Walls`], every number checked.
pub fn walls(w: &pb::WallList, limits: &Limits) -> Result<Arena, ServerError> {
    if w.walls.len() > limits.max_walls {
        return Err(ServerError::LimitExceeded {
            message: format!(
                "arena.walls.walls: {} wall boxes, above the limit of {} (limits.max_walls)",
                w.walls.len(),
                limits.max_walls
            ),
        });
    }
    let mut out = Vec::with_capacity(w.walls.len());
    for (i, b) in w.walls.iter().enumerate() {
        let f = |name: &str| format!("arena.walls.walls[{i}].{name}");
        let height = if b.height == 0.0 {
            DEFAULT_WALL_HEIGHT
        } else {
            b.height
        };
        out.push(WallBox {
            center: [
                finite_coord(f("center_x"), b.center_x)?,
                finite_coord(f("center_y"), b.center_y)?,
            ],
            half_size: [
                positive(f("half_x"), b.half_x, MAX_COORD)?,
                positive(f("half_y"), b.half_y, MAX_COORD)?,
            ],
            height: positive(f("height"), height, MAX_WALL_HEIGHT)?,
        });
    }
    let start = [
        finite_coord("arena.walls.start_x".to_owned(), w.start_x)?,
        finite_coord("arena.walls.start_y".to_owned(), w.start_y)?,
    ];
    Ok(Arena::Walls { walls: out, start })
}

/// Describes a non-finite number for messages ("is NaN", "is inf").
fn not_finite(v: f64) -> String {
    if v.is_nan() {
        "is NaN".to_owned()
    } else {
        format!("is {v}")
    }
}

/// Validates a whole batch of actions before any of them is stepped.
pub fn actions(actions: &[pb::Action], limits: &Limits) -> Result<Vec<Action>, ServerError> {
    if actions.is_empty() {
        return Err(ServerError::invalid(
            "actions",
            "is empty; send at least one action",
        ));
    }
    if actions.len() > limits.max_actions_per_step {
        return Err(ServerError::LimitExceeded {
            message: format!(
                "actions: {} actions in one call, above the limit of {} \
                 (limits.max_actions_per_step); split the batch over several calls",
                actions.len(),
                limits.max_actions_per_step
            ),
        });
    }
    let mut out = Vec::with_capacity(actions.len());
    for (i, a) in actions.iter().enumerate() {
        if a.values.len() != ACTION_DIM {
            return Err(ServerError::invalid(
                format!("actions[{i}].values"),
                format!(
                    "has {} values, expected {ACTION_DIM} (action_dim, one per motor)",
                    a.values.len()
                ),
            ));
        }
        let mut action = [0.0; ACTION_DIM];
        for (j, (dst, v)) in action.iter_mut().zip(&a.values).enumerate() {
            if !v.is_finite() {
                return Err(ServerError::invalid(
                    format!("actions[{i}].values[{j}]"),
                    format!(
                        "{}; every value must be a finite number (values outside [-1, 1] are clipped)",
                        not_finite(*v)
                    ),
                ));
            }
            *dst = *v;
        }
        out.push(action);
    }
    Ok(out)
}

/// Bytes one transition takes on the wire, over-estimated a little (tags, lengths).
fn transition_bytes(layout: &StateLayout, include_raw: bool) -> usize {
    let dims = layout.low.len() + layout.mid.len() + layout.high.len();
    let raw = if include_raw { 8 * (NQ + NV) + 16 } else { 0 };
    8 * dims + 24 + raw
}

/// Refuses a batch whose response would exceed the message size limit, before stepping it.
pub fn check_response_size(
    layout: &StateLayout,
    n_actions: usize,
    options: &StepOptions,
    max_message_bytes: usize,
) -> Result<(), ServerError> {
    let shown = if options.last_only { 1 } else { n_actions };
    let bytes = shown.saturating_mul(transition_bytes(layout, options.include_raw));
    if bytes > max_message_bytes {
        return Err(ServerError::LimitExceeded {
            message: format!(
                "actions: the response to {n_actions} actions{} would be about {bytes} bytes, above \
                 the limit of {max_message_bytes} (server.max_message_bytes); send fewer actions per \
                 call or set last_only",
                if options.include_raw {
                    " with raw state"
                } else {
                    ""
                }
            ),
        });
    }
    Ok(())
}

fn check_state_vec(field: &str, v: &[f64], len: usize, name: &str) -> Result<(), ServerError> {
    if v.len() != len {
        return Err(ServerError::invalid(
            field,
            format!("has {} values, expected {name} = {len}", v.len()),
        ));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(ServerError::invalid(
            format!("{field}[{i}]"),
            format!("{}; every value must be a finite number", not_finite(v[i])),
        ));
    }
    Ok(())
}

/// The optional explicit state of a reset: `None` for a seeded random reset.
pub fn reset_state(qpos: Vec<f64>, qvel: Vec<f64>) -> Result<Option<RawState>, ServerError> {
    match (qpos.is_empty(), qvel.is_empty()) {
        (true, true) => Ok(None),
        (false, true) => Err(ServerError::invalid(
            "qvel",
            format!("is empty but qpos is set; send both (nq = {NQ}, nv = {NV}) or neither"),
        )),
        (true, false) => Err(ServerError::invalid(
            "qpos",
            format!("is empty but qvel is set; send both (nq = {NQ}, nv = {NV}) or neither"),
        )),
        (false, false) => {
            check_state_vec("qpos", &qpos, NQ, "nq")?;
            check_state_vec("qvel", &qvel, NV, "nv")?;
            Ok(Some(RawState { qpos, qvel }))
        }
    }
}

/// The state layout message.
pub fn layout(l: &StateLayout) -> pb::StateLayout {
    pb::StateLayout {
        low: l.low.clone(),
        mid: l.mid.clone(),
        high: l.high.clone(),
        action_dim: ACTION_DIM as u32,
        nq: NQ as u32,
        nv: NV as u32,
    }
}

/// The Environment message of a live environment.
pub fn environment(s: &EnvSummary) -> pb::Environment {
    let i = &s.info;
    pb::Environment {
        id: i.id.clone(),
        arena: i.arena_name.clone(),
        gear: i.gear,
        seed: i.seed,
        layout: Some(layout(&i.layout)),
        steps: s.steps,
        falls: s.falls,
        start_x: i.start[0],
        start_y: i.start[1],
        contact_forces: i.contact_forces,
        fall_handling: if i.recover_falls {
            pb::FallHandling::Recover
        } else {
            pb::FallHandling::Terminate
        } as i32,
        health_rule: match i.health {
            HealthRule::Paper => pb::HealthRule::Paper,
            HealthRule::Gymnasium => pb::HealthRule::Gymnasium,
        } as i32,
        reward: if i.ant_v5_reward {
            pb::RewardKind::AntV5
        } else {
            pb::RewardKind::None
        } as i32,
        lease: i.lease.clone().unwrap_or_default(),
        owner: i.owner.clone().unwrap_or_default(),
        dt: hrl_sim::DT,
        // Gymnasium Ant-v5's spaces: a float64 observation, unbounded; float32 controls in [-1, 1].
        observation_space: Some(pb::Space {
            shape: vec![i.layout.low.len() as u32],
            low: vec![f64::NEG_INFINITY; i.layout.low.len()],
            high: vec![f64::INFINITY; i.layout.low.len()],
            dtype: "float64".to_owned(),
        }),
        action_space: Some(pb::Space {
            shape: vec![ACTION_DIM as u32],
            low: vec![-1.0; ACTION_DIM],
            high: vec![1.0; ACTION_DIM],
            dtype: "float32".to_owned(),
        }),
    }
}

/// Moves the vectors, no copies.
pub fn observation(o: Observation) -> pb::Observation {
    pb::Observation {
        low: o.low,
        mid: o.mid,
        high: o.high,
    }
}

/// The EnvironmentState message.
pub fn environment_state(s: EnvSnapshot) -> pb::EnvironmentState {
    let Counters {
        steps,
        falls,
        episode_steps,
        episode_falls,
    } = s.counters;
    pb::EnvironmentState {
        id: s.id,
        observation: Some(observation(s.observation)),
        raw: Some(pb::RawState {
            qpos: s.qpos,
            qvel: s.qvel,
        }),
        steps,
        falls,
        episode_steps,
        episode_falls,
    }
}

/// The StepEnvironment response (moves every vector).
pub fn step_response(b: StepBatch) -> pb::StepEnvironmentResponse {
    pb::StepEnvironmentResponse {
        transitions: b.transitions.into_iter().map(transition).collect(),
        steps: b.counters.steps,
        falls: b.counters.falls,
        episode_steps: b.counters.episode_steps,
        episode_falls: b.counters.episode_falls,
        frames: Vec::new(),
    }
}

/// A vectorised step's (environment, action) pairs: at most `limits.max_environments`, each
/// environment once, every action valid.
pub fn vector_steps(
    steps: &[pb::EnvironmentAction],
    limits: &Limits,
) -> Result<Vec<(String, Action)>, ServerError> {
    if steps.is_empty() {
        return Err(ServerError::invalid(
            "steps",
            "is empty; give one {id, action} per environment",
        ));
    }
    if steps.len() > limits.max_environments {
        return Err(ServerError::LimitExceeded {
            message: format!(
                "steps: {} environments, above the limit of {} (limits.max_environments)",
                steps.len(),
                limits.max_environments
            ),
        });
    }
    let mut out: Vec<(String, Action)> = Vec::with_capacity(steps.len());
    for (i, s) in steps.iter().enumerate() {
        let id = env_id(&s.id).map_err(|e| prefix_field(e, &format!("steps[{i}].")))?;
        if out.iter().any(|(seen, _)| seen == id) {
            return Err(ServerError::invalid(
                format!("steps[{i}].id"),
                format!("environment '{id}' is listed twice; step it once per call"),
            ));
        }
        let action = actions(
            std::slice::from_ref(&s.action.clone().unwrap_or_default()),
            limits,
        )
        .map_err(|e| prefix_field(e, &format!("steps[{i}].")))?
        .pop()
        .ok_or_else(|| ServerError::invalid(format!("steps[{i}].action"), "is missing"))?;
        out.push((id.to_owned(), action));
    }
    Ok(out)
}

/// One environment's work in a StepPool call, checked.
#[derive(Debug, Clone)]
pub enum PoolWork {
    /// Step once with this action.
    Step(Action),
    /// Reset as ResetEnvironment does: to `state`, or (`None`) a random one, reseeded first
    /// with `seed` when given.
    Reset {
        /// The explicit state.
        state: Option<RawState>,
        /// The new seed of the reset noise.
        seed: Option<u64>,
    },
}

/// The work of one StepPool message: at most `limits.max_environments` items, each
/// environment once, each action or reset state valid (errors name `work[i]`).
pub fn pool_work(
    work: Vec<pb::PoolWork>,
    limits: &Limits,
) -> Result<Vec<(String, PoolWork)>, ServerError> {
    if work.is_empty() {
        return Err(ServerError::invalid(
            "work",
            "is empty; give one {id, action or reset} per environment",
        ));
    }
    if work.len() > limits.max_environments {
        return Err(ServerError::LimitExceeded {
            message: format!(
                "work: {} environments, above the limit of {} (limits.max_environments)",
                work.len(),
                limits.max_environments
            ),
        });
    }
    let mut out: Vec<(String, PoolWork)> = Vec::with_capacity(work.len());
    for (i, w) in work.into_iter().enumerate() {
        let field = format!("work[{i}].");
        let id = env_id(&w.id).map_err(|e| prefix_field(e, &field))?;
        if out.iter().any(|(seen, _)| seen == id) {
            return Err(ServerError::invalid(
                format!("work[{i}].id"),
                format!("environment '{id}' is listed twice; send it one piece of work at a time"),
            ));
        }
        let item = match w.kind {
            Some(pb::pool_work::Kind::Action(a)) => PoolWork::Step(
                actions(std::slice::from_ref(&a), limits)
                    .map_err(|e| prefix_field(e, &field))?
                    .pop()
                    .ok_or_else(|| ServerError::invalid(format!("{field}action"), "is missing"))?,
            ),
            Some(pb::pool_work::Kind::Reset(r)) => {
                if !r.id.is_empty() && r.id != id {
                    return Err(ServerError::invalid(
                        format!("{field}reset.id"),
                        format!("names '{}' inside work for '{id}'; leave it empty", r.id),
                    ));
                }
                PoolWork::Reset {
                    state: reset_state(r.qpos, r.qvel)
                        .map_err(|e| prefix_field(e, &format!("{field}reset.")))?,
                    seed: r.seed,
                }
            }
            None => {
                return Err(ServerError::invalid(
                    format!("{field}kind"),
                    "is missing; send an action or a reset",
                ));
            }
        };
        out.push((id.to_owned(), item));
    }
    Ok(out)
}

/// `prefix` in front of an invalid-argument error's field path.
fn prefix_field(e: ServerError, prefix: &str) -> ServerError {
    match e {
        ServerError::InvalidArgument { field, reason } => ServerError::InvalidArgument {
            field: format!("{prefix}{field}"),
            reason,
        },
        other => other,
    }
}

/// One transition (moves the vectors).
pub fn transition(t: StepTransition) -> pb::Transition {
    pb::Transition {
        observation: Some(observation(t.observation)),
        fell: t.fell,
        raw: t.raw.map(|r| pb::RawState {
            qpos: r.qpos,
            qvel: r.qvel,
        }),
        reward: t.reward.map_or(0.0, |r| r.reward),
        terminated: t.terminated,
        reward_terms: t
            .reward
            .map(|r| {
                [
                    ("reward_forward", r.reward_forward),
                    ("reward_ctrl", r.reward_ctrl),
                    ("reward_contact", r.reward_contact),
                    ("reward_survive", r.reward_survive),
                    // Ant-v5's forward reward is its x velocity (forward_reward_weight 1).
                    ("x_velocity", r.reward_forward),
                    ("y_velocity", r.y_velocity),
                    ("contact_forces_squared", r.contact_forces_squared),
                ]
                .into_iter()
                .map(|(k, v)| (k.to_owned(), v))
                .collect()
            })
            .unwrap_or_default(),
    }
}

/// Every built-in arena with its map or wall list.
pub fn builtin_arenas() -> Result<Vec<pb::BuiltinArena>, ServerError> {
    BUILTIN_ARENAS
        .iter()
        .map(|(name, description)| {
            let (maze, walls) = match Arena::builtin(name)? {
                Arena::Free => (None, None),
                Arena::Maze(m) => (
                    Some(pb::MazeMap {
                        rows: m.rows(),
                        scale: m.scale(),
                        wall_height: m.wall_height(),
                    }),
                    None,
                ),
                Arena::Walls { walls, start } => (
                    None,
                    Some(pb::WallList {
                        walls: walls
                            .iter()
                            .map(|w| pb::WallBox {
                                center_x: w.center[0],
                                center_y: w.center[1],
                                half_x: w.half_size[0],
                                half_y: w.half_size[1],
                                height: w.height,
                            })
                            .collect(),
                        start_x: start[0],
                        start_y: start[1],
                    }),
                ),
            };
            Ok(pb::BuiltinArena {
                name: (*name).to_owned(),
                maze,
                description: (*description).to_owned(),
                walls,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits::default()
    }

    fn msg(r: Result<impl std::fmt::Debug, ServerError>) -> String {
        match r {
            Ok(v) => panic!("expected an error, got {v:?}"),
            Err(e) => e.to_string(),
        }
    }

    fn act(values: Vec<f64>) -> pb::Action {
        pb::Action { values }
    }

    fn builtin(name: &str) -> Option<pb::ArenaSpec> {
        Some(pb::ArenaSpec {
            kind: Some(pb::arena_spec::Kind::Builtin(name.to_owned())),
        })
    }

    fn maze(rows: &[&str], scale: f64) -> Option<pb::ArenaSpec> {
        Some(pb::ArenaSpec {
            kind: Some(pb::arena_spec::Kind::Maze(pb::MazeMap {
                rows: rows.iter().map(|r| (*r).to_owned()).collect(),
                scale,
                wall_height: 0.0,
            })),
        })
    }

    #[test]
    fn actions_name_the_bad_index() {
        let mut batch = vec![act(vec![0.0; 8]); 4];
        batch[3].values[5] = f64::NAN;
        let m = msg(actions(&batch, &limits()));
        assert!(m.starts_with("actions[3].values[5]: is NaN"), "{m}");
        batch[3].values[5] = f64::INFINITY;
        let m = msg(actions(&batch, &limits()));
        assert!(m.starts_with("actions[3].values[5]: is inf"), "{m}");
        batch[3].values.pop();
        batch[1].values.push(0.0);
        // The first bad entry is reported.
        let m = msg(actions(&batch, &limits()));
        assert!(
            m.contains("actions[1].values") && m.contains("has 9 values, expected 8"),
            "{m}"
        );
    }

    #[test]
    fn empty_and_oversized_batches() {
        assert!(msg(actions(&[], &limits())).starts_with("actions: is empty"));
        let l = Limits {
            max_actions_per_step: 2,
            ..Limits::default()
        };
        let r = actions(&vec![act(vec![0.0; 8]); 3], &l);
        assert!(
            matches!(r, Err(ServerError::LimitExceeded { ref message }) if message.contains("limits.max_actions_per_step")),
            "{r:?}"
        );
        let ok = actions(&[act(vec![0.5; 8]), act(vec![2.0; 8])], &l);
        assert_eq!(ok.map(|v| v[1][7]).ok(), Some(2.0));
    }

    #[test]
    fn arena_errors() {
        let req = |arena, gear| pb::CreateEnvironmentRequest {
            arena,
            gear,
            seed: 0,
            contact_forces: false,
            ..Default::default()
        };
        let m = msg(create_request(
            req(None, 150),
            &limits(),
            "test".into(),
            None,
        ));
        assert!(
            m.starts_with("arena: is required") && m.contains("cross"),
            "{m}"
        );
        let m = msg(create_request(
            req(builtin("nope"), 150),
            &limits(),
            "test".into(),
            None,
        ));
        assert!(m.contains("nope") && m.contains("skull"), "{m}");
        let m = msg(create_request(
            req(builtin("cross"), 77),
            &limits(),
            "test".into(),
            None,
        ));
        assert!(m.starts_with("gear:") && m.contains("150 or 30"), "{m}");
        // A malformed map relays the sim's message, with the request path.
        let m = msg(create_request(
            req(maze(&["111", "1x1", "111"], 0.0), 150),
            &limits(),
            "test".into(),
            None,
        ));
        assert!(m.starts_with("arena.maze.rows"), "{m}");
        let m = msg(create_request(
            req(maze(&["111", "101", "111"], 0.0), 150),
            &limits(),
            "test".into(),
            None,
        ));
        assert!(m.starts_with("arena.maze"), "no reset cell: {m}");
        let m = msg(create_request(
            req(maze(&["1r1"], f64::NAN), 150),
            &limits(),
            "test".into(),
            None,
        ));
        assert!(m.starts_with("arena.maze.scale"), "{m}");
    }

    #[test]
    fn good_requests_convert() {
        let spec = create_request(
            pb::CreateEnvironmentRequest {
                arena: maze(&["111", "1r1", "111"], 0.0),
                gear: 0,
                seed: 9,
                contact_forces: true,
                ..Default::default()
            },
            &limits(),
            "test".into(),
            None,
        );
        let spec = spec.unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(spec.arena_name, "custom-maze");
        assert_eq!(spec.config.gear, Gear::Gear150);
        assert_eq!(spec.config.seed, 9);
        assert!(spec.config.contact_forces);
        match spec.config.arena {
            Arena::Maze(m) => assert_eq!(m.scale(), DEFAULT_MAZE_SCALE),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn maze_cell_limit() {
        let l = Limits {
            max_maze_cells: 8,
            ..Limits::default()
        };
        let r = arena(maze(&["111", "1r1", "111"], 0.0), &l);
        assert!(
            matches!(r, Err(ServerError::LimitExceeded { ref message }) if message.contains("9 cells")),
            "{r:?}"
        );
    }

    #[test]
    fn wall_lists_are_checked() {
        let w = |half_x: f64| pb::WallList {
            walls: vec![
                pb::WallBox {
                    center_x: 1.0,
                    center_y: 0.0,
                    half_x: 1.0,
                    half_y: 1.0,
                    height: 0.0,
                },
                pb::WallBox {
                    center_x: 1.0,
                    center_y: 0.0,
                    half_x,
                    half_y: 1.0,
                    height: 2.0,
                },
            ],
            start_x: 0.0,
            start_y: 0.0,
        };
        let m = msg(walls(&w(-1.0), &limits()));
        assert!(m.starts_with("arena.walls.walls[1].half_x"), "{m}");
        match walls(&w(0.5), &limits()) {
            Ok(Arena::Walls { walls, .. }) => assert_eq!(walls[0].height, DEFAULT_WALL_HEIGHT),
            other => panic!("{other:?}"),
        }
        let mut bad = w(0.5);
        bad.start_y = f64::NAN;
        assert!(msg(walls(&bad, &limits())).starts_with("arena.walls.start_y"));
    }

    #[test]
    fn reset_state_rules() {
        assert!(matches!(reset_state(vec![], vec![]), Ok(None)));
        assert!(msg(reset_state(vec![0.0; NQ], vec![])).starts_with("qvel: is empty"));
        let m = msg(reset_state(vec![0.0; 3], vec![0.0; NV]));
        assert!(m.starts_with("qpos: has 3 values, expected nq = 15"), "{m}");
        let mut qvel = vec![0.0; NV];
        qvel[4] = f64::NEG_INFINITY;
        assert!(msg(reset_state(vec![0.0; NQ], qvel)).starts_with("qvel[4]: is -inf"));
        assert!(matches!(
            reset_state(vec![0.0; NQ], vec![0.0; NV]),
            Ok(Some(_))
        ));
    }

    #[test]
    fn response_size_limit() {
        let layout = StateLayout::new(false);
        let opts = |include_raw, last_only| StepOptions {
            frames: None,
            include_raw,
            last_only,
        };
        let one = transition_bytes(&layout, false);
        assert!(check_response_size(&layout, 100, &opts(false, false), 100 * one).is_ok());
        let r = check_response_size(&layout, 101, &opts(false, false), 100 * one);
        assert!(
            matches!(r, Err(ServerError::LimitExceeded { ref message }) if message.contains("server.max_message_bytes")),
            "{r:?}"
        );
        assert!(check_response_size(&layout, 100_000, &opts(true, true), 100 * one).is_ok());
        assert!(check_response_size(&layout, 100, &opts(true, false), 100 * one).is_err());
    }

    #[test]
    fn empty_id_is_invalid() {
        assert!(msg(env_id("")).starts_with("id: is empty"));
        assert_eq!(env_id("env-1").ok(), Some("env-1"));
    }

    #[test]
    fn builtins_list_every_arena() {
        let a = builtin_arenas().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(a.len(), BUILTIN_ARENAS.len());
        let cross = a.iter().find(|a| a.name == "cross");
        assert_eq!(
            cross.and_then(|c| c.walls.as_ref()).map(|w| w.walls.len()),
            Some(12)
        );
        let skull = a.iter().find(|a| a.name == "skull");
        assert_eq!(
            skull.and_then(|s| s.maze.as_ref()).map(|m| m.rows.len()),
            Some(7)
        );
    }
}
