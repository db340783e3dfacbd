//! Checkpoint and resume of a [`BehaviourTrainer`], bit-exact.
//!
//! A checkpoint is a directory, replaced atomically as a whole (see `store`):
//!
//! | file | contents |
//! |---|---|
//! | `checkpoint.json` | format, spec, index, seeds, counters, loss sums, learning curve |
//! | `td3.safetensors` | [`Td3::save`]: weights, targets, Adam moments and steps, noise RNG |
//! | `replay.safetensors` | [`ReplayBuffer::save`]: the filled part of the buffer and its RNG |
//! | `trainer.safetensors` | exploration RNG; the running episode's start state, actions and current state; the kept s^m samples |
//!
//! The replay buffer is saved whole (its filled part: at 27-dim s^l a transition is 64 f32,
//! 256 bytes, so 400K steps make ~100 MB): sampling draws from all of it, so anything less
//! would change training after a resume.
//!
//! The simulator's state is more than qpos/qvel (MuJoCo warm-starts its constraint solver from
//! the previous step), so the running episode is restored by replaying its actions from its
//! start state, which reproduces it exactly; the recorded qpos/qvel check the replay.

use std::collections::HashMap;
use std::path::Path;

use hrl_sim::{ACTION_DIM, NQ, NV};
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::low::records::{DynamicsRing, DynamicsSamples};
use crate::low::replay::ReplayBuffer;
use crate::low::reward::MID_DIM;
use crate::low::spec::{BehaviourSpec, LibrarySpec};
use crate::low::td3::Td3;
use crate::low::trainer::{BehaviourTrainer, EpisodeLog, Seeds, TrainerState};
use crate::persist::{
    Data, Staging, TensorFile, read_json, rng_from_meta, rng_to_meta, settle, write_json,
    write_tensors,
};

/// Format tag of `checkpoint.json`.
pub const CHECKPOINT_FORMAT: &str = "hrl-agent/behaviour-checkpoint-v1";
const MANIFEST: &str = "checkpoint.json";
const TD3_FILE: &str = "td3.safetensors";
const REPLAY_FILE: &str = "replay.safetensors";
const TRAINER_FILE: &str = "trainer.safetensors";

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CheckpointManifest {
    format: String,
    index: usize,
    behaviour: BehaviourSpec,
    spec: LibrarySpec,
    seeds: Seeds,
    state: TrainerState,
    /// Seconds since the Unix epoch when written (informational).
    written_unix_s: u64,
}

/// Fields of `a` and `b` (two serialisable configs) whose values differ, as "key: a vs b".
fn json_diff(a: &impl Serialize, b: &impl Serialize) -> Vec<String> {
    let (Ok(serde_json::Value::Object(a)), Ok(serde_json::Value::Object(b))) =
        (serde_json::to_value(a), serde_json::to_value(b))
    else {
        return vec!["(not comparable)".into()];
    };
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| {
            let show =
                |v: Option<&serde_json::Value>| v.map_or("(absent)".to_string(), |v| v.to_string());
            format!(
                "`{k}` is {} in the checkpoint, {} in the spec",
                show(a.get(k)),
                show(b.get(k))
            )
        })
        .collect()
}

/// A resumed run must train the same behaviour the same way; only `total_steps`,
/// `checkpoint_every` and the library `name` may change (to extend or re-label a run).
fn check_compatible(saved: &LibrarySpec, spec: &LibrarySpec, index: usize) -> Result<()> {
    let mismatch = |field: &'static str, reason: String| {
        Err(AgentError::InvalidConfig {
            field,
            reason: format!("{reason}; resume with the spec the checkpoint was trained with"),
        })
    };
    if saved.gear != spec.gear {
        return mismatch(
            "gear",
            format!("checkpoint has {}, spec {}", saved.gear, spec.gear),
        );
    }
    if saved.seed != spec.seed {
        return mismatch(
            "seed",
            format!("checkpoint has {}, spec {}", saved.seed, spec.seed),
        );
    }
    if saved.contact_forces != spec.contact_forces {
        return mismatch(
            "contact_forces",
            format!(
                "checkpoint has {}, spec {}",
                saved.contact_forces, spec.contact_forces
            ),
        );
    }
    if saved.behaviours().get(index) != spec.behaviours().get(index) {
        return mismatch(
            "behaviours",
            format!(
                "behaviour {index} is {:?} in the checkpoint, {:?} in the spec",
                saved.behaviours().get(index),
                spec.behaviours().get(index)
            ),
        );
    }
    let strip = |s: &LibrarySpec| crate::low::td3_config::Td3Config {
        total_steps: 0,
        ..s.td3.clone()
    };
    let diff = json_diff(&strip(saved), &strip(spec));
    if !diff.is_empty() {
        return mismatch("td3", diff.join(", "));
    }
    if saved.dynamics_samples != spec.dynamics_samples {
        return mismatch(
            "dynamics_samples",
            format!(
                "checkpoint has {}, spec {}",
                saved.dynamics_samples, spec.dynamics_samples
            ),
        );
    }
    if saved.reward_weights != spec.reward_weights {
        return mismatch(
            "reward_weights",
            format!(
                "checkpoint has {:?}, spec {:?}",
                saved.reward_weights, spec.reward_weights
            ),
        );
    }
    if saved.training != spec.training {
        return mismatch(
            "training",
            format!(
                "checkpoint has {:?}, spec {:?}",
                saved.training, spec.training
            ),
        );
    }
    if saved.reward != spec.reward {
        return mismatch(
            "reward",
            format!("checkpoint has {:?}, spec {:?}", saved.reward, spec.reward),
        );
    }
    if saved.curve_every != spec.curve_every {
        return mismatch(
            "curve_every",
            format!(
                "checkpoint has {}, spec {}",
                saved.curve_every, spec.curve_every
            ),
        );
    }
    Ok(())
}

fn now_unix_s() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

fn bools(v: &[bool]) -> Vec<u8> {
    v.iter().map(|&b| u8::from(b)).collect()
}

impl BehaviourTrainer {
    /// Writes everything needed to continue bit-identically into `dir`, atomically: the files
    /// go to a staging directory beside it, are fsynced, and replace `dir` in one rename.
    /// `dir` is created if missing; its previous contents are deleted.
    pub fn checkpoint(&self, dir: &Path) -> Result<()> {
        let staging = Staging::new(dir)?;
        let p = staging.path();
        self.td3.save(p.join(TD3_FILE))?;
        self.replay.save(p.join(REPLAY_FILE))?;
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), CHECKPOINT_FORMAT.to_string());
        rng_to_meta(&self.rng, &mut meta, "explore_rng");
        let e = &self.episode;
        let len = e.actions.len() / ACTION_DIM;
        let d = self.dynamics.ordered();
        let n = d.len();
        let (term, end) = (bools(&d.terminated), bools(&d.episode_end));
        write_tensors(
            &p.join(TRAINER_FILE),
            &[
                (
                    "episode.start_qpos".into(),
                    vec![NQ],
                    Data::F64(&e.start_qpos),
                ),
                (
                    "episode.start_qvel".into(),
                    vec![NV],
                    Data::F64(&e.start_qvel),
                ),
                (
                    "episode.actions".into(),
                    vec![len, ACTION_DIM],
                    Data::F32(&e.actions),
                ),
                ("episode.qpos".into(), vec![NQ], Data::F64(self.env.qpos())),
                ("episode.qvel".into(), vec![NV], Data::F64(self.env.qvel())),
                ("dynamics.mid".into(), vec![n, MID_DIM], Data::F32(&d.mid)),
                (
                    "dynamics.next_mid".into(),
                    vec![n, MID_DIM],
                    Data::F32(&d.next_mid),
                ),
                ("dynamics.terminated".into(), vec![n], Data::U8(&term)),
                ("dynamics.episode_end".into(), vec![n], Data::U8(&end)),
                ("dynamics.episode".into(), vec![n], Data::U64(&d.episode)),
                ("dynamics.env_step".into(), vec![n], Data::U64(&d.env_step)),
            ],
            meta,
        )?;
        write_json(
            &p.join(MANIFEST),
            &CheckpointManifest {
                format: CHECKPOINT_FORMAT.into(),
                index: self.index,
                behaviour: self.behaviour.clone(),
                spec: self.spec.clone(),
                seeds: self.seeds,
                state: self.state.clone(),
                written_unix_s: now_unix_s(),
            },
        )?;
        staging.commit()?;
        tracing::debug!(behaviour = %self.behaviour.name, env_steps = self.state.env_steps, dir = %dir.display(), "checkpoint written");
        Ok(())
    }

    /// Whether `dir` holds a checkpoint (after repairing an interrupted replace).
    pub fn checkpoint_exists(dir: &Path) -> bool {
        let _ = settle(dir);
        dir.join(MANIFEST).is_file()
    }

    /// Reads the checkpoint `checkpoint(dir)` wrote and continues exactly where it stopped.
    /// `spec` must match the one trained with, except `td3.total_steps` (may grow, to extend a
    /// run), `checkpoint_every` and `name`; a mismatch is an error naming the field.
    pub fn resume(spec: &LibrarySpec, index: usize, dir: &Path) -> Result<Self> {
        settle(dir)?;
        let man: CheckpointManifest = read_json(&dir.join(MANIFEST))?;
        let bad = |reason: String| AgentError::Checkpoint {
            path: dir.join(MANIFEST),
            reason,
        };
        if man.format != CHECKPOINT_FORMAT {
            return Err(bad(format!(
                "format {:?}, expected {CHECKPOINT_FORMAT:?}",
                man.format
            )));
        }
        if man.index != index {
            return Err(AgentError::BadInput {
                field: "index",
                expected: format!("{} (the checkpoint's behaviour)", man.index),
                got: index.to_string(),
            });
        }
        let (behaviour, seeds, env) = Self::prepare(spec, index)?;
        check_compatible(&man.spec, spec, index)?;
        if seeds != man.seeds {
            return Err(bad("seeds differ from those the spec derives".into()));
        }
        let td3 = Td3::load(dir.join(TD3_FILE))?;
        let replay = ReplayBuffer::load(dir.join(REPLAY_FILE))?;
        let obs_dim = env.layout().low.len();
        if td3.obs_dim() != obs_dim || replay.obs_dim() != obs_dim {
            return Err(bad(format!(
                "observation width {} (td3) / {} (replay), the spec's env has {obs_dim}",
                td3.obs_dim(),
                replay.obs_dim()
            )));
        }
        let tf = TensorFile::read(&dir.join(TRAINER_FILE))?;
        let meta = tf.meta();
        if meta.get("format").map(String::as_str) != Some(CHECKPOINT_FORMAT) {
            return Err(tf.error(format!("metadata `format` is not {CHECKPOINT_FORMAT:?}")));
        }
        let rng = rng_from_meta(meta, "explore_rng").map_err(|r| tf.error(r))?;
        let mut t = Self::assemble(spec, index, behaviour, seeds, env, td3, replay, rng);
        let state = man.state;
        let (_, actions) = tf.f32("episode.actions", None)?;
        if actions.len() as u64 != state.episode_len * ACTION_DIM as u64 {
            return Err(tf.error(format!(
                "{} episode actions for an episode of {} steps",
                actions.len() / ACTION_DIM,
                state.episode_len
            )));
        }
        t.episode = EpisodeLog {
            start_qpos: tf.f64("episode.start_qpos", Some(&[NQ]))?.1,
            start_qvel: tf.f64("episode.start_qvel", Some(&[NV]))?.1,
            actions,
        };
        let n = tf.u64("dynamics.episode", None)?.1.len();
        let samples = DynamicsSamples {
            mid: tf.f32("dynamics.mid", Some(&[n, MID_DIM]))?.1,
            next_mid: tf.f32("dynamics.next_mid", Some(&[n, MID_DIM]))?.1,
            terminated: tf
                .u8("dynamics.terminated", Some(&[n]))?
                .1
                .iter()
                .map(|&b| b != 0)
                .collect(),
            episode_end: tf
                .u8("dynamics.episode_end", Some(&[n]))?
                .1
                .iter()
                .map(|&b| b != 0)
                .collect(),
            episode: tf.u64("dynamics.episode", Some(&[n]))?.1,
            env_step: tf.u64("dynamics.env_step", Some(&[n]))?.1,
        };
        t.dynamics = DynamicsRing::from_ordered(spec.dynamics_samples, samples);
        t.state = state;
        let qpos = tf.f64("episode.qpos", Some(&[NQ]))?.1;
        let qvel = tf.f64("episode.qvel", Some(&[NV]))?.1;
        t.replay_episode(&qpos, &qvel)?;
        tracing::info!(
            behaviour = %t.behaviour.name,
            env_steps = t.state.env_steps,
            updates = t.td3.updates(),
            dir = %dir.display(),
            "resumed from checkpoint"
        );
        Ok(t)
    }
}
