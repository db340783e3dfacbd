//! Request bounds: every field of a request that sizes memory, time or a loop is checked
//! against [`Limits`] when the request arrives, before anything is persisted. A spec that
//! passes the agent's own range checks can still ask for a 40 GB network or a 4^1000000-way
//! MPC search; these checks refuse it with RESOURCE_EXHAUSTED, naming the field, its value,
//! the limit and the config key that sets it.

use std::collections::BTreeMap;

use hrl_agent::{DynamicsConfig, GraphConfig, LibrarySpec, TaskSpec, Training};
use serde::de::IgnoredAny;
use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;

use crate::error::ServerError;

/// Longest camera name accepted (MuJoCo names are short; this bounds the error message).
const MAX_CAMERA_NAME: usize = 128;

/// Checks a camera name's length and characters (whether the model has it is checked when a
/// frame is rendered).
pub fn check_camera(field: &str, camera: &str) -> Result<(), ServerError> {
    if camera.len() > MAX_CAMERA_NAME || camera.chars().any(char::is_control) {
        return Err(ServerError::invalid(
            field,
            format!(
                "must be a camera name of at most {MAX_CAMERA_NAME} printable bytes: \
                 gymnasium, track, top or one the model names"
            ),
        ));
    }
    Ok(())
}

/// Caps on requests. Hitting one is an error that names the key, never a crash.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    /// Most live environments (each holds one OS thread and one MuJoCo model).
    pub max_environments: usize,
    /// Most actions in one StepEnvironment call.
    pub max_actions_per_step: usize,
    /// Most cells (rows × columns) of a user maze map (hrl-sim caps it at 64 × 64 as well).
    pub max_maze_cells: usize,
    /// Most wall boxes in a user wall list.
    pub max_walls: usize,
    /// Most environment steps one EvaluateLibrary call may run (rollouts × steps × behaviours).
    pub max_evaluation_steps: u64,
    /// Longest name (library, behaviour, batch) a client may give, in bytes.
    pub max_name_bytes: usize,
    /// Most hidden layers of a network (TD3 policy and critics, dynamics models).
    pub max_hidden_layers: usize,
    /// Widest hidden layer of a network (1024: about 350 MB for a TD3 behaviour at 8 layers).
    pub max_hidden_width: usize,
    /// Largest minibatch (`td3.batch_size`, the dynamics `batch_size`).
    pub max_batch_size: usize,
    /// Largest replay buffer in transitions (`td3.replay_size`, `dynamics_samples`).
    pub max_replay_size: usize,
    /// Most environment steps of a training count (`td3.total_steps` per behaviour,
    /// `start_steps`, `update_after`, `max_episode_len`, `checkpoint_every`).
    pub max_train_steps: u64,
    /// Most TD3 updates run back to back (`td3.update_every`); a cancel waits for them.
    pub max_update_every: u64,
    /// Most behaviours in one library.
    pub max_behaviours: usize,
    /// Most points of one learning curve (`td3.total_steps / curve_every`).
    pub max_curve_points: u64,
    /// Most epochs of dynamics training (TrainDynamics `epochs`).
    pub max_dynamics_epochs: u64,
    /// Most sequences the MPC's uniform sampler draws per decision (`mpc_samples`).
    pub max_mpc_samples: usize,
    /// Longest MPC horizon H (`horizon`); the exhaustive sampler scores N^H sequences.
    pub max_mpc_horizon: usize,
    /// Most environment steps of a task budget or episode (`explore_budget`, `goal_budget`,
    /// `leg_budget`, `budget`, `episode_steps`, `max_subgoal_steps`).
    pub max_task_steps: u64,
    /// Most episodes (or laps) of one task run.
    pub max_episodes: u64,
    /// Most goals or waypoints listed for one task run.
    pub max_goals: usize,
    /// Most environment steps between two progress reports of a run (`progress_every`),
    /// which are also its cancellation checks.
    pub max_progress_every: u64,
    /// Most nodes a goal leg may aim past its subgoal (`lookahead`).
    pub max_lookahead: usize,
    /// Largest spec (TrainLibrary, SubmitBatch) in bytes once its insignificant whitespace is
    /// removed, as the server stores and returns it. The request itself may hold up to four
    /// times as much (a pretty-printed spec).
    pub max_spec_bytes: usize,
    /// Largest batch in bytes: the sum of its runs' specs (task, seed, overrides), checked
    /// before the grid is expanded, so that GetBatch's answer stays within
    /// `server.max_message_bytes`.
    pub max_batch_bytes: usize,
    /// Most work in one round of TD3 updates, in multiply-adds (about 4 x minibatch x the
    /// actor's and both critics' weights per update, times `td3.update_every`, times the
    /// behaviours and `updates_per_step` of shared training). A cancel or a stop is seen
    /// between rounds. The largest shipped spec (gear150-shared8-fp) needs 7.2e10.
    pub max_work_per_round: u64,
    /// Most work in one TD3 update, in multiply-adds (about 4 x minibatch x the actor's and
    /// both critics' weights). A cancel takes effect between two updates: 1.5e10 is about a
    /// second on a 2-core machine (an update of minibatch 512 through [256, 256] networks,
    /// 4.6e8, took 32 ms).
    pub max_work_per_update: u64,
    /// Most bytes one training's checkpoints may take on disk, estimated from its replay
    /// buffers (about 1 KiB per transition, more with contact forces).
    pub max_checkpoint_bytes: u64,
    /// Widest frame RenderEnvironment renders, in pixels (at most hrl_sim::MAX_FRAME_SIDE).
    pub max_frame_width: u32,
    /// Tallest frame RenderEnvironment renders, in pixels (at most hrl_sim::MAX_FRAME_SIDE).
    pub max_frame_height: u32,
    /// An environment nobody has called on for this many seconds (no call, no open
    /// StepStream, no agent driving it or attached to it) is deleted; 0: never. Frees what a
    /// crashed or killed client left behind.
    pub environment_idle_secs: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_environments: 64,
            max_actions_per_step: 10_000,
            max_maze_cells: hrl_sim::MAX_MAZE_CELLS,
            max_walls: 1024,
            max_evaluation_steps: 200_000,
            max_name_bytes: 256,
            max_hidden_layers: 8,
            max_hidden_width: 1024,
            max_batch_size: 4096,
            max_replay_size: 2_000_000,
            max_train_steps: 10_000_000,
            max_update_every: 1000,
            max_behaviours: 32,
            max_curve_points: 100_000,
            max_dynamics_epochs: 10_000,
            max_mpc_samples: 4096,
            max_mpc_horizon: 4,
            max_task_steps: 10_000_000,
            max_episodes: 1000,
            max_goals: 1024,
            max_progress_every: 1000,
            max_lookahead: 64,
            max_spec_bytes: 1 << 20,
            max_batch_bytes: 4 << 20,
            max_work_per_round: 100_000_000_000,
            max_work_per_update: 15_000_000_000,
            max_checkpoint_bytes: 32 << 30,
            max_frame_width: hrl_sim::MAX_FRAME_SIDE,
            max_frame_height: hrl_sim::MAX_FRAME_SIDE,
            environment_idle_secs: 3600,
        }
    }
}

/// The refusal of one field: `{field}: {what} {value} is above the limit of {limit} (key)`.
fn over(
    field: &str,
    what: &str,
    value: impl std::fmt::Display,
    limit: u64,
    key: &str,
) -> ServerError {
    ServerError::LimitExceeded {
        message: format!(
            "{field}: {what} {value} is above the limit of {limit} (limits.{key}); ask for less"
        ),
    }
}

/// `value <= limit`, or the refusal naming `field` and `limits.{key}`.
fn at_most(field: &str, value: u64, limit: u64, key: &str) -> Result<(), ServerError> {
    if value <= limit {
        Ok(())
    } else {
        Err(over(field, "value", value, limit, key))
    }
}

pub(crate) fn len_u64(n: usize) -> u64 {
    u64::try_from(n).unwrap_or(u64::MAX)
}

/// How a task config key is bounded: by which limit, or not at all (and why not).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TaskKey {
    /// Environment steps (budgets, episode lengths, M).
    Steps,
    /// Episodes or laps.
    Episodes,
    /// K, the uniform sampler's sequences per decision.
    MpcSamples,
    /// H, the MPC horizon.
    MpcHorizon,
    /// Steps between progress reports, which are also the cancellation checks.
    ProgressEvery,
    /// Nodes a goal leg aims past its subgoal.
    Lookahead,
    /// A list of goals or waypoints.
    Goals,
    /// Sizes nothing (a gear, a radius, a flag), or is bounded where it is checked (the maze
    /// map by `limits.max_maze_cells`, the grid by the graph's node cap).
    Unbounded,
}

/// Every key of every task's config. [`tests::every_task_key_is_classified`] fails when a task
/// gains a key that is not listed here, so that nobody adds a loop bound unbounded.
fn task_key(key: &str) -> Option<TaskKey> {
    Some(match key {
        "explore_budget" | "goal_budget" | "leg_budget" | "budget" | "episode_steps"
        | "max_subgoal_steps" => TaskKey::Steps,
        "episodes" | "laps" => TaskKey::Episodes,
        "mpc_samples" => TaskKey::MpcSamples,
        "horizon" => TaskKey::MpcHorizon,
        "progress_every" => TaskKey::ProgressEvery,
        "lookahead" | "sight" => TaskKey::Lookahead,
        "goals" | "waypoints" => TaskKey::Goals,
        "gear"
        | "goal"
        | "goal_range"
        | "reward_radius"
        | "region"
        | "threshold"
        | "sampler"
        | "mpc_warm_start"
        | "spacing"
        | "unknown_edge_cost"
        | "turn_cost"
        | "wall_cost"
        | "max_target_attempts"
        // Each retry round gives every given-up target `retry_legs` legs: the step budget
        // bounds it.
        | "retry_rounds"
        | "retry_legs"
        | "keep_crossed_edges"
        | "deviation_slack"
        | "patient_retries"
        | "preset"
        | "free_space_speed"
        | "d4rl_limit"
        | "d4rl_radius"
        | "return_to_start"
        | "map"
        | "scale"
        | "wall_height" => TaskKey::Unbounded,
        _ => return None,
    })
}

/// Unicode's Default_Ignorable_Code_Point ranges (DerivedCoreProperties.txt, Unicode 15.1).
/// They include every Bidi_Control character (U+061C, U+200E–U+200F, U+202A–U+202E,
/// U+2066–U+2069) and the zero-width ones.
const DEFAULT_IGNORABLE: &[(u32, u32)] = &[
    (0x00AD, 0x00AD),
    (0x034F, 0x034F),
    (0x061C, 0x061C),
    (0x115F, 0x1160),
    (0x17B4, 0x17B5),
    (0x180B, 0x180F),
    (0x200B, 0x200F),
    (0x202A, 0x202E),
    (0x2060, 0x206F),
    (0x3164, 0x3164),
    (0xFE00, 0xFE0F),
    (0xFEFF, 0xFEFF),
    (0xFFA0, 0xFFA0),
    (0xFFF0, 0xFFF8),
    (0x1BCA0, 0x1BCA3),
    (0x1D173, 0x1D17A),
    (0xE0000, 0xE0FFF),
];

/// What kind of character `c` is when a name must not hold it: a control character, a line
/// or paragraph separator (they break a log line as a newline does), or an invisible or
/// direction-changing one (Default_Ignorable_Code_Point, Bidi_Control: a name that reads
/// differently from what it is, as `hrl batch list` prints it).
fn unprintable(c: char) -> Option<&'static str> {
    let code = u32::from(c);
    if c.is_control() {
        Some("control character")
    } else if matches!(c, '\u{2028}' | '\u{2029}') {
        Some("line-separator character")
    } else if DEFAULT_IGNORABLE
        .iter()
        .any(|&(lo, hi)| (lo..=hi).contains(&code))
    {
        Some("invisible or bidirectional-control character")
    } else {
        None
    }
}

/// Checkpoint bytes per replay transition (contact forces off), an upper bound on the 957 B
/// measured per transition of a 2M-transition checkpoint (replay buffer, trajectory log).
const CHECKPOINT_BYTES_PER_TRANSITION: u64 = 1024;

/// How much larger than `limits.max_spec_bytes` a spec may be as sent, whitespace included
/// (a pretty-printed spec is about twice its compact size).
const SPEC_PADDING_FACTOR: usize = 4;

/// `json` without its insignificant whitespace (outside strings), in one pass. The text must
/// already have parsed as JSON: this only drops the bytes a parser skips.
pub fn compact_json(json: &str) -> String {
    let mut out = String::with_capacity(json.len());
    let (mut in_string, mut escaped) = (false, false);
    for c in json.chars() {
        if in_string {
            out.push(c);
            match (escaped, c) {
                (true, _) => escaped = false,
                (false, '\\') => escaped = true,
                (false, '"') => in_string = false,
                _ => {}
            }
        } else if !matches!(c, ' ' | '\t' | '\n' | '\r') {
            in_string = c == '"';
            out.push(c);
        }
    }
    out
}

impl Limits {
    /// Refuses a spec `field` larger than `SPEC_PADDING_FACTOR` × `max_spec_bytes` as sent,
    /// before it is parsed (parsing JSON costs a multiple of its size in memory).
    pub fn check_spec_size(&self, field: &str, json: &str) -> Result<(), ServerError> {
        let max = self.max_spec_bytes.saturating_mul(SPEC_PADDING_FACTOR);
        if json.len() > max {
            return Err(over(
                field,
                "length in bytes",
                json.len(),
                len_u64(max),
                "max_spec_bytes (four times it, whitespace included)",
            ));
        }
        Ok(())
    }

    /// A parsed spec as the server stores and returns it: compact, and at most
    /// `max_spec_bytes`.
    pub fn canonical_spec(&self, field: &str, json: &str) -> Result<String, ServerError> {
        let compact = compact_json(json);
        if compact.len() > self.max_spec_bytes {
            return Err(over(
                field,
                "length in bytes without whitespace",
                compact.len(),
                len_u64(self.max_spec_bytes),
                "max_spec_bytes",
            ));
        }
        Ok(compact)
    }

    /// A name or id given by a client: at most `max_name_bytes`, no control characters, line
    /// separators, invisible or bidirectional controls (they would reach terminals and log
    /// lines raw, or make a name read as another).
    pub fn check_name(&self, field: &str, name: &str) -> Result<(), ServerError> {
        if name.len() > self.max_name_bytes {
            return Err(over(
                field,
                "length in bytes",
                name.len(),
                len_u64(self.max_name_bytes),
                "max_name_bytes",
            ));
        }
        if let Some((c, what)) = name.chars().find_map(|c| unprintable(c).map(|w| (c, w))) {
            return Err(ServerError::invalid(
                field,
                format!(
                    "contains the {what} {:?}; names are printable text",
                    c.escape_unicode().to_string()
                ),
            ));
        }
        Ok(())
    }

    /// Hidden layer sizes of a network (`field` is their path).
    fn check_hidden(&self, field: &str, sizes: &[usize]) -> Result<(), ServerError> {
        if sizes.len() > self.max_hidden_layers {
            return Err(over(
                field,
                "number of hidden layers",
                sizes.len(),
                len_u64(self.max_hidden_layers),
                "max_hidden_layers",
            ));
        }
        if let Some(w) = sizes.iter().find(|w| **w > self.max_hidden_width) {
            return Err(over(
                field,
                "hidden layer width",
                w,
                len_u64(self.max_hidden_width),
                "max_hidden_width",
            ));
        }
        Ok(())
    }

    /// A TrainLibrary spec (already range-checked by [`LibrarySpec::validate`]).
    pub fn check_library(&self, spec: &LibrarySpec) -> Result<(), ServerError> {
        let f = |name: &str| format!("spec_json.{name}");
        self.check_name(&f("name"), &spec.name)?;
        let behaviours = spec.behaviours();
        at_most(
            &f("behaviours"),
            len_u64(behaviours.len()),
            len_u64(self.max_behaviours),
            "max_behaviours",
        )?;
        for (i, b) in behaviours.iter().enumerate() {
            self.check_name(&f(&format!("behaviours[{i}].name")), &b.name)?;
        }
        let td3 = &spec.td3;
        self.check_hidden(&f("td3.hidden_sizes"), &td3.hidden_sizes)?;
        at_most(
            &f("td3.batch_size"),
            len_u64(td3.batch_size),
            len_u64(self.max_batch_size),
            "max_batch_size",
        )?;
        for (name, v) in [
            ("td3.replay_size", td3.replay_size),
            ("dynamics_samples", spec.dynamics_samples),
        ] {
            at_most(
                &f(name),
                len_u64(v),
                len_u64(self.max_replay_size),
                "max_replay_size",
            )?;
        }
        for (name, v) in [
            ("td3.total_steps", td3.total_steps),
            ("td3.start_steps", td3.start_steps),
            ("td3.update_after", td3.update_after),
            ("td3.max_episode_len", td3.max_episode_len),
            ("checkpoint_every", spec.checkpoint_every),
        ] {
            at_most(&f(name), v, self.max_train_steps, "max_train_steps")?;
        }
        at_most(
            &f("td3.update_every"),
            td3.update_every,
            self.max_update_every,
            "max_update_every",
        )?;
        self.check_training_cost(spec)?;
        let points = td3.total_steps / spec.curve_every.max(1);
        if points > self.max_curve_points {
            return Err(over(
                &f("curve_every"),
                &format!(
                    "number of curve points (td3.total_steps / curve_every = {} / {})",
                    td3.total_steps, spec.curve_every
                ),
                points,
                self.max_curve_points,
                "max_curve_points",
            ));
        }
        Ok(())
    }

    /// The cost of a training as a whole, which no single field bounds: the work of one round
    /// of updates (a cancel waits for it) and the bytes of its checkpoints.
    fn check_training_cost(&self, spec: &LibrarySpec) -> Result<(), ServerError> {
        let td3 = &spec.td3;
        let obs = hrl_sim::StateLayout::new(spec.contact_forces).low.len();
        let act = hrl_sim::ACTION_DIM;
        let weights = |input: usize, output: usize| -> u64 {
            let mut sizes = vec![input];
            sizes.extend(&td3.hidden_sizes);
            sizes.push(output);
            sizes
                .windows(2)
                .map(|w| len_u64(w[0]).saturating_mul(len_u64(w[1])))
                .fold(0, u64::saturating_add)
        };
        let per_update = weights(obs, act)
            .saturating_add(weights(obs + act, 1).saturating_mul(2))
            .saturating_mul(4)
            .saturating_mul(len_u64(td3.batch_size));
        if per_update > self.max_work_per_update {
            return Err(ServerError::LimitExceeded {
                message: format!(
                    "spec_json: one TD3 update is about {:.3e} multiply-adds (minibatch {} \
                     through networks {:?}), above the limit of {:.3e} \
                     (limits.max_work_per_update); a cancel waits for an update: use smaller \
                     networks or minibatches",
                    per_update as f64,
                    td3.batch_size,
                    td3.hidden_sizes,
                    self.max_work_per_update as f64,
                ),
            });
        }
        let behaviours = len_u64(spec.behaviours().len());
        let (updates, buffers) = match spec.training {
            Training::Independent => (td3.update_every, behaviours),
            Training::Shared { updates_per_step } => (
                td3.update_every
                    .saturating_mul(u64::from(updates_per_step))
                    .saturating_mul(behaviours),
                1,
            ),
        };
        let work = per_update.saturating_mul(updates);
        if work > self.max_work_per_round {
            return Err(ServerError::LimitExceeded {
                message: format!(
                    "spec_json: one round of TD3 updates is about {work:.3e} multiply-adds \
                     ({updates} updates of minibatch {} through networks {:?}), above the limit \
                     of {:.3e} (limits.max_work_per_round); a cancel waits for a round: use \
                     smaller networks, minibatches or td3.update_every",
                    td3.batch_size,
                    td3.hidden_sizes,
                    self.max_work_per_round as f64,
                    work = work as f64,
                ),
            });
        }
        let per_transition = CHECKPOINT_BYTES_PER_TRANSITION
            + if spec.contact_forces {
                8 * len_u64(2 * hrl_sim::N_CONTACT)
            } else {
                0
            };
        let bytes = len_u64(td3.replay_size)
            .saturating_mul(per_transition)
            .saturating_mul(buffers);
        if bytes > self.max_checkpoint_bytes {
            return Err(ServerError::LimitExceeded {
                message: format!(
                    "spec_json: its checkpoints would take about {} GB ({buffers} replay \
                     buffer(s) of td3.replay_size {} at about {per_transition} B a \
                     transition), above the limit of {} GB (limits.max_checkpoint_bytes); use \
                     a smaller td3.replay_size or fewer behaviours",
                    bytes / 1_000_000_000,
                    td3.replay_size,
                    self.max_checkpoint_bytes / 1_000_000_000
                ),
            });
        }
        Ok(())
    }

    /// TrainDynamics' config (`field` is the request field holding it).
    pub fn check_dynamics(&self, field: &str, cfg: &DynamicsConfig) -> Result<(), ServerError> {
        self.check_hidden(&format!("{field}.hidden_sizes"), &cfg.hidden_sizes)?;
        at_most(
            &format!("{field}.batch_size"),
            len_u64(cfg.batch_size),
            len_u64(self.max_batch_size),
            "max_batch_size",
        )?;
        at_most(
            &format!("{field}.epochs"),
            len_u64(cfg.epochs),
            self.max_dynamics_epochs,
            "max_dynamics_epochs",
        )
    }

    /// CreateAgent's graph config (`field` is the request field holding it).
    pub fn check_graph(&self, field: &str, cfg: &GraphConfig) -> Result<(), ServerError> {
        at_most(
            &format!("{field}.max_subgoal_steps"),
            cfg.max_subgoal_steps,
            self.max_task_steps,
            "max_task_steps",
        )
    }

    /// The lists a run's overrides give (goals, waypoints, a maze map's rows), counted in
    /// their JSON text before anything is parsed into a config: a list of 100,000 goals
    /// would cost about 16 bytes of config per 6 bytes of text, only to be refused.
    fn check_override_lists(&self, origin: &str, spec: &TaskSpec) -> Result<(), ServerError> {
        let count = |value: &RawValue| {
            // Not a list: the config's own parse names the error.
            serde_json::from_str::<Vec<IgnoredAny>>(value.get()).map_or(0, |items| items.len())
        };
        for (key, value) in spec.overrides.iter() {
            let goals = task_key(key) == Some(TaskKey::Goals);
            if !goals && key != "map" {
                continue;
            }
            let n = count(value);
            if goals && n > self.max_goals {
                let (n, max) = (len_u64(n), len_u64(self.max_goals));
                return Err(over(origin, &format!("`{key}` has"), n, max, "max_goals"));
            }
            if !goals && n > hrl_sim::MAX_MAZE_SIDE {
                return Err(ServerError::invalid(
                    origin,
                    format!(
                        "`map` has {n} rows; a maze map has at most {}",
                        hrl_sim::MAX_MAZE_SIDE
                    ),
                ));
            }
        }
        Ok(())
    }

    /// One run of a batch, on its resolved config (defaults with the overrides merged in);
    /// `origin` says where in the batch spec the run came from.
    pub fn check_task(&self, origin: &str, spec: &TaskSpec) -> Result<(), ServerError> {
        self.check_override_lists(origin, spec)?;
        let config = spec
            .config()
            .map_err(|e| ServerError::invalid(origin, e.to_string()))?;
        // Read key by key from its JSON text: a `Value` tree of a long goal list would cost
        // about 16 times the list's text.
        let text = serde_json::to_string(&config)
            .map_err(|e| ServerError::Store(format!("serialising a task config: {e}")))?;
        let Ok(map) = serde_json::from_str::<BTreeMap<String, Box<RawValue>>>(&text) else {
            return Ok(());
        };
        for (key, value) in &map {
            let number = || serde_json::from_str::<u64>(value.get()).unwrap_or(0);
            let at_most = |value: u64, limit: u64, limit_key: &str| {
                if value <= limit {
                    Ok(())
                } else {
                    Err(over(origin, &format!("`{key}` ="), value, limit, limit_key))
                }
            };
            match task_key(key) {
                Some(TaskKey::Steps) => at_most(number(), self.max_task_steps, "max_task_steps")?,
                Some(TaskKey::Episodes) => at_most(number(), self.max_episodes, "max_episodes")?,
                Some(TaskKey::MpcSamples) => {
                    at_most(number(), len_u64(self.max_mpc_samples), "max_mpc_samples")?
                }
                Some(TaskKey::MpcHorizon) => {
                    at_most(number(), len_u64(self.max_mpc_horizon), "max_mpc_horizon")?
                }
                Some(TaskKey::ProgressEvery) => {
                    at_most(number(), self.max_progress_every, "max_progress_every")?;
                }
                Some(TaskKey::Lookahead) => {
                    at_most(number(), len_u64(self.max_lookahead), "max_lookahead")?;
                }
                Some(TaskKey::Goals) => {
                    // Counted without keeping the goals.
                    let n =
                        serde_json::from_str::<Vec<IgnoredAny>>(value.get()).map_or(0, |g| g.len());
                    at_most(len_u64(n), len_u64(self.max_goals), "max_goals")?;
                }
                Some(TaskKey::Unbounded) => {}
                None => {
                    return Err(ServerError::Store(format!(
                        "task config key `{key}` has no bound (a bug: classify it in \
                         bounds::task_key)"
                    )));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use hrl_agent::TaskName;
    use serde_json::Value;

    use super::*;

    fn limit_message(r: Result<(), ServerError>) -> String {
        match r {
            Err(ServerError::LimitExceeded { message }) => message,
            other => panic!("expected LimitExceeded, got {other:?}"),
        }
    }

    /// The task with its defaults (the user-map task needs a map).
    fn default_run(task: TaskName) -> TaskSpec {
        let spec = TaskSpec::new(task, 0);
        if task == TaskName::Maze {
            return spec.with_override(
                "map",
                serde_json::json!(["11111", "1r001", "11101", "1g001", "11111"]),
            );
        }
        spec
    }

    #[test]
    fn every_task_key_is_classified() {
        for task in TaskName::all() {
            let json = default_run(*task)
                .config_json()
                .unwrap_or_else(|e| panic!("{task}: {e}"));
            let Value::Object(map) = json else {
                panic!("{task}: config is not an object");
            };
            for key in map.keys() {
                assert!(
                    task_key(key).is_some(),
                    "{task}: key `{key}` is unclassified"
                );
            }
        }
    }

    #[test]
    fn defaults_pass_every_check() {
        let l = Limits::default();
        for task in TaskName::all() {
            l.check_task("run", &default_run(*task))
                .unwrap_or_else(|e| panic!("{task}: {e}"));
        }
        let spec = LibrarySpec {
            name: "gear150".into(),
            ..LibrarySpec::default()
        };
        l.check_library(&spec).unwrap_or_else(|e| panic!("{e}"));
        l.check_dynamics("config_json", &DynamicsConfig::default())
            .unwrap_or_else(|e| panic!("{e}"));
        l.check_graph("graph_config_json", &GraphConfig::default())
            .unwrap_or_else(|e| panic!("{e}"));
    }

    #[test]
    fn oversized_library_specs_name_field_and_key() {
        let l = Limits::default();
        let mut spec = LibrarySpec::default();
        spec.td3.hidden_sizes = vec![100_000, 100_000];
        let m = limit_message(l.check_library(&spec));
        assert!(
            m.starts_with("spec_json.td3.hidden_sizes:") && m.contains("limits.max_hidden_width"),
            "{m}"
        );
        let mut spec = LibrarySpec::default();
        spec.td3.total_steps = u64::MAX;
        let m = limit_message(l.check_library(&spec));
        assert!(
            m.contains("td3.total_steps") && m.contains("max_train_steps"),
            "{m}"
        );
        let mut spec = LibrarySpec::default();
        spec.td3.batch_size = 1_000_000_000;
        let m = limit_message(l.check_library(&spec));
        assert!(
            m.contains("td3.batch_size") && m.contains("max_batch_size"),
            "{m}"
        );
        let spec = LibrarySpec {
            curve_every: 1,
            ..LibrarySpec::default()
        };
        let m = limit_message(l.check_library(&spec));
        assert!(
            m.contains("curve_every") && m.contains("max_curve_points"),
            "{m}"
        );
    }

    /// 32 behaviours x 8 hidden layers of 1024 x minibatch 4096 x update_every 1000 x replay
    /// 2M passed every field's bound: one update took 39 s (a cancel waited about 11 hours)
    /// and its checkpoints needed about 61 GB. The product is bounded now, and every library
    /// spec we ship stays within the defaults.
    #[test]
    fn a_training_is_bounded_as_a_whole() -> Result<(), ServerError> {
        let l = Limits::default();
        let mut huge: LibrarySpec = serde_json::from_value(serde_json::json!({
            "name": "huge",
            "behaviours": (0..32).map(|i| serde_json::json!({
                "name": format!("b{i}"), "v": [0.05, 0, 0, 0, 0, 0, 0] })).collect::<Vec<_>>(),
            "td3": { "hidden_sizes": vec![1024; 8], "batch_size": 4096, "update_every": 1000,
                     "replay_size": 2_000_000 }
        }))
        .map_err(|e| ServerError::Store(e.to_string()))?;
        let m = limit_message(l.check_library(&huge));
        assert!(
            m.contains("limits.max_work_per_update") && m.contains("multiply-adds"),
            "{m}"
        );
        huge.td3.batch_size = 128;
        let m = limit_message(l.check_library(&huge));
        assert!(m.contains("limits.max_work_per_round"), "{m}");
        huge.td3.hidden_sizes = vec![256, 256];
        huge.td3.batch_size = 100;
        huge.td3.update_every = 50;
        let m = limit_message(l.check_library(&huge));
        assert!(
            m.contains("limits.max_checkpoint_bytes") && m.contains("65 GB"),
            "{m}"
        );
        huge.td3.replay_size = 100_000;
        l.check_library(&huge)?;

        let configs = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let mut shipped = 0;
        for entry in std::fs::read_dir(&configs).map_err(|e| ServerError::io("configs", e))? {
            let path = entry.map_err(|e| ServerError::io("configs", e))?.path();
            let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
            if !name.is_some_and(|n| n.starts_with("behaviours-")) {
                continue;
            }
            let text = std::fs::read_to_string(&path).map_err(|e| ServerError::io("spec", e))?;
            let spec: LibrarySpec =
                serde_json::from_str(&text).map_err(|e| ServerError::Store(e.to_string()))?;
            l.check_library(&spec)
                .map_err(|e| ServerError::Store(format!("{}: {e}", path.display())))?;
            shipped += 1;
        }
        assert!(shipped >= 8, "{shipped} shipped specs checked");
        Ok(())
    }

    #[test]
    fn specs_are_compacted_and_bounded() -> Result<(), ServerError> {
        let pretty = "{\n  \"name\" : \"a b\\\" \\\\\",\n\t\"runs\": [ 1, 2 ]\r\n}";
        let compact = compact_json(pretty);
        assert_eq!(compact, r#"{"name":"a b\" \\","runs":[1,2]}"#);
        let parsed: serde_json::Value =
            serde_json::from_str(pretty).map_err(|e| ServerError::Store(e.to_string()))?;
        assert_eq!(
            compact,
            parsed.to_string(),
            "the same text serde_json writes"
        );

        let l = Limits {
            max_spec_bytes: 100,
            ..Limits::default()
        };
        let padded = format!("{{\"name\": \"x\"{}}}", " ".repeat(300));
        l.check_spec_size("spec_json", &padded)?;
        assert_eq!(l.canonical_spec("spec_json", &padded)?, r#"{"name":"x"}"#);
        let m = limit_message(l.check_spec_size("spec_json", &" ".repeat(401)));
        assert!(
            m.contains("spec_json") && m.contains("max_spec_bytes"),
            "{m}"
        );
        let big = format!("{{\"name\": \"{}\"}}", "x".repeat(100));
        let m = limit_message(l.canonical_spec("spec_json", &big).map(drop));
        assert!(
            m.contains("without whitespace") && m.contains("max_spec_bytes"),
            "{m}"
        );
        Ok(())
    }

    #[test]
    fn names_are_bounded_and_printable() {
        let l = Limits::default();
        let m = limit_message(l.check_name("name", &"x".repeat(l.max_name_bytes + 1)));
        assert!(m.contains("max_name_bytes"), "{m}");
        for bad in ["a\u{1b}]0;pwned\u{7}", "line\nforged", "nul\0"] {
            let r = l.check_name("name", bad);
            assert!(
                matches!(&r, Err(ServerError::InvalidArgument { field, reason })
                    if field == "name" && reason.contains("control character")),
                "{bad:?}: {r:?}"
            );
        }
        for bad in [
            "evil\u{202e}txt.exe",
            "a\u{2066}b",
            "line\u{2028}sep",
            "zero\u{200b}width",
            "soft\u{ad}hyphen",
            "tag\u{e0041}",
            "bom\u{feff}",
        ] {
            let r = l.check_name("name", bad);
            assert!(
                matches!(&r, Err(ServerError::InvalidArgument { field, reason })
                    if field == "name" && reason.contains("character")),
                "{bad:?}: {r:?}"
            );
        }
        assert!(l.check_name("name", "gear150 (ünïcode ok)").is_ok());
        assert!(l.check_name("name", "迷路 — لابيرنث").is_ok());
    }

    #[test]
    fn oversized_task_overrides_are_refused() {
        let l = Limits::default();
        let cases = [
            (
                "mpc_samples",
                serde_json::json!(1_u64 << 40),
                "max_mpc_samples",
            ),
            ("horizon", serde_json::json!(1_000_000), "max_mpc_horizon"),
            ("episodes", serde_json::json!(1_u64 << 40), "max_episodes"),
            (
                "explore_budget",
                serde_json::json!(u64::MAX),
                "max_task_steps",
            ),
            (
                "progress_every",
                serde_json::json!(1_000_000),
                "max_progress_every",
            ),
        ];
        for (key, value, limit) in cases {
            let spec = TaskSpec::new(TaskName::CrossRandom, 0).with_override(key, value);
            let m = limit_message(l.check_task("spec_json.runs[0]", &spec));
            assert!(
                m.starts_with(&format!("spec_json.runs[0]: `{key}` =")) && m.contains(limit),
                "{m}"
            );
        }
        let goals = vec![serde_json::json!([1.0, 1.0]); l.max_goals + 1];
        let spec = TaskSpec::new(TaskName::Waypoints, 0).with_override("waypoints", goals);
        let m = limit_message(l.check_task("run", &spec));
        assert!(m.contains("`waypoints` has 1025 is above"), "{m}");
        // Counted in the text, before the config is parsed: these are not even pairs.
        let spec = TaskSpec::new(TaskName::Waypoints, 0)
            .with_override("waypoints", vec![0; l.max_goals + 1]);
        assert!(limit_message(l.check_task("run", &spec)).contains("max_goals"));
        let rows = vec!["1"; hrl_sim::MAX_MAZE_SIDE + 1];
        let spec = TaskSpec::new(TaskName::Maze, 0).with_override("map", rows);
        match l.check_task("run", &spec) {
            Err(ServerError::InvalidArgument { reason, .. }) => {
                assert!(reason.contains("`map` has 65 rows"), "{reason}");
            }
            other => panic!("expected InvalidArgument, got {other:?}"),
        }
    }
}
