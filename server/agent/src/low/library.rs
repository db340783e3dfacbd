//! A trained behaviour library on disk and in memory.
//!
//! A library directory holds:
//!
//! | file | contents |
//! |---|---|
//! | `manifest.json` | [`LibraryManifest`]: format, spec (name, gear, v vectors, TD3 config), state layout, steps, learning curves, creation time |
//! | `library.safetensors` | the actor of each behaviour `i`: `b{i}.actor.l{l}.weight` `(in, out)` and `b{i}.actor.l{l}.bias` `(out,)`, f32; `y = x @ W + b`, ReLU between layers, `action_limit * tanh` at the end |
//! | `dynamics.safetensors` | per behaviour the last training transitions' s^m: `b{i}.mid`, `b{i}.next_mid` `(n, 7)` f32, `b{i}.terminated`, `b{i}.episode_end` `(n,)` u8, `b{i}.episode`, `b{i}.env_step` `(n,)` u64 |
//!
//! [`BehaviourLibrary::save`] writes them into a staging directory and swaps it in atomically;
//! [`BehaviourLibrary::load`] restores every weight, sample and curve value bit for bit.

use std::collections::HashMap;
use std::path::Path;

use hrl_sim::{ACTION_DIM, StateLayout};
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result, check_len};
use crate::low::behaviour::{
    ActorTensor, BehaviourSpec, DynamicsSamples, LearningCurve, LibrarySpec, MID_DIM,
    TrainedBehaviour,
};
use crate::low::td3::Td3;
use crate::persist::{Data, Staging, TensorFile, read_json, settle, write_json, write_tensors};

/// `format` of a library manifest.
pub const LIBRARY_FORMAT: &str = "hrl-agent/behaviour-library";
/// `format_version` this code writes and reads.
pub const LIBRARY_FORMAT_VERSION: u32 = 1;
const MANIFEST: &str = "manifest.json";
const WEIGHTS: &str = "library.safetensors";
const DYNAMICS: &str = "dynamics.safetensors";

/// One behaviour of a library, as the manifest records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BehaviourEntry {
    /// Name (unique in the library).
    pub name: String,
    /// Desired per-step change of s^m (x y z qw qx qy qz).
    pub v: Vec<f64>,
    /// The behaviour's seed (derived from the library seed and its index).
    pub seed: u64,
    /// Environment steps it was trained for.
    pub env_steps: u64,
    /// TD3 updates done.
    pub updates: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Training episodes that ended by a fall.
    pub falls: u64,
    /// Rows of s^m samples stored for its dynamics model.
    pub dynamics_samples: usize,
    /// Learning curve: every episode's return, loss averages.
    pub curve: LearningCurve,
    /// The environment step of the evaluation during training whose policy the library holds
    /// (`train-library --keep-best`); absent: the policy at the end of training.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy_env_step: Option<u64>,
}

/// What `manifest.json` says about a library.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LibraryManifest {
    /// Always [`LIBRARY_FORMAT`].
    pub format: String,
    /// [`LIBRARY_FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// The spec it was trained from (name, gear, seed, speed, v vectors, TD3 config, ...).
    pub spec: LibrarySpec,
    /// Names of the s^l, s^m, s^h dimensions the policies were trained on.
    pub state_layout: StateLayout,
    /// Width of s^l (the actor's input).
    pub obs_dim: usize,
    /// Width of the action.
    pub act_dim: usize,
    /// The behaviours in index order.
    pub behaviours: Vec<BehaviourEntry>,
    /// Creation time, seconds since the Unix epoch.
    pub created_unix_s: u64,
    /// Creation time, RFC 3339 UTC.
    pub created: String,
}

impl LibraryManifest {
    /// Library name.
    pub fn name(&self) -> &str {
        &self.spec.name
    }

    /// Motor gear (150 or 30).
    pub fn gear(&self) -> u32 {
        self.spec.gear
    }

    /// The behaviours' names and v vectors.
    pub fn behaviour_specs(&self) -> Vec<BehaviourSpec> {
        self.behaviours
            .iter()
            .map(|b| BehaviourSpec {
                name: b.name.clone(),
                v: b.v.clone(),
            })
            .collect()
    }
}

/// A deterministic policy: the trained actor inside a [`Td3`], so that [`BehaviourLibrary::act`]
/// runs exactly the arithmetic `Td3::act` ran during training.
pub(crate) struct Policy {
    td3: Td3,
}

/// N trained policies with their manifest and dynamics samples. `Send + Sync`: share it behind
/// an `Arc`.
pub struct BehaviourLibrary {
    manifest: LibraryManifest,
    policies: Vec<Policy>,
    dynamics: Vec<DynamicsSamples>,
}

impl std::fmt::Debug for BehaviourLibrary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BehaviourLibrary")
            .field("name", &self.manifest.spec.name)
            .field("behaviours", &self.manifest.behaviours.len())
            .finish_non_exhaustive()
    }
}

/// `y-m-dTh:m:sZ` for seconds since the epoch.
fn rfc3339(secs: u64) -> String {
    humantime::format_rfc3339_seconds(std::time::UNIX_EPOCH + std::time::Duration::from_secs(secs))
        .to_string()
}

fn layer_count(spec: &LibrarySpec) -> usize {
    spec.td3.hidden_sizes.len() + 1
}

/// One actor parameter: layer index, `weight` or `bias`, shape.
struct Param {
    layer: usize,
    kind: &'static str,
    shape: Vec<usize>,
}

impl Param {
    /// The library's name, `l{layer}.{kind}`.
    fn name(&self) -> String {
        format!("l{}.{}", self.layer, self.kind)
    }

    /// [`Td3`]'s name, `actor.{layer}.{kind}`.
    fn td3_name(&self) -> String {
        format!("actor.{}.{}", self.layer, self.kind)
    }
}

/// The actor's parameters for the spec's hidden sizes, in layer order.
fn actor_params(spec: &LibrarySpec, obs_dim: usize) -> Vec<Param> {
    let mut sizes = vec![obs_dim];
    sizes.extend(&spec.td3.hidden_sizes);
    sizes.push(ACTION_DIM);
    (0..layer_count(spec))
        .flat_map(|l| {
            [
                Param {
                    layer: l,
                    kind: "weight",
                    shape: vec![sizes[l], sizes[l + 1]],
                },
                Param {
                    layer: l,
                    kind: "bias",
                    shape: vec![sizes[l + 1]],
                },
            ]
        })
        .collect()
}

/// `td3`'s actor as the library stores it: `l0.weight`, `l0.bias`, `l1.weight`, ...
pub(crate) fn actor_tensors(spec: &LibrarySpec, td3: &Td3) -> Result<Vec<ActorTensor>> {
    actor_params(spec, td3.obs_dim())
        .into_iter()
        .map(|p| {
            Ok(ActorTensor {
                data: td3.tensor(&p.td3_name())?,
                name: p.name(),
                shape: p.shape,
            })
        })
        .collect()
}

impl Policy {
    /// The policy of `actor`'s layers, for the s^l that `spec` implies.
    pub(crate) fn new(spec: &LibrarySpec, actor: &[ActorTensor]) -> Result<Self> {
        let obs_dim = StateLayout::new(spec.contact_forces).low.len();
        // The seed only initialises the critics, which the policy never uses.
        let mut td3 = Td3::new(obs_dim, ACTION_DIM, &spec.td3, 0)?;
        let params = actor_params(spec, obs_dim);
        check_len("actor", params.len(), actor.len())?;
        for (p, t) in params.iter().zip(actor) {
            if t.name != p.name() || t.shape != p.shape {
                return Err(AgentError::BadInput {
                    field: "actor",
                    expected: format!("tensor {} of shape {:?}", p.name(), p.shape),
                    got: format!("{} of shape {:?}", t.name, t.shape),
                });
            }
            td3.set_tensor(&p.td3_name(), &t.data)?;
        }
        Ok(Self { td3 })
    }

    fn tensors(&self, spec: &LibrarySpec) -> Result<Vec<ActorTensor>> {
        actor_tensors(spec, &self.td3)
    }

    /// The deterministic action for s^l `low` (width unchecked).
    pub(crate) fn act(&self, low: &[f64]) -> Result<Vec<f64>> {
        let obs: Vec<f32> = low.iter().map(|&x| x as f32).collect();
        Ok(self.td3.act(&obs)?.into_iter().map(f64::from).collect())
    }
}

impl BehaviourLibrary {
    /// Assembles a library from `spec`'s behaviours, trained in index order.
    pub fn from_trained(spec: &LibrarySpec, trained: Vec<TrainedBehaviour>) -> Result<Self> {
        spec.validate()?;
        let specs = spec.behaviours();
        check_len("trained", specs.len(), trained.len())?;
        let state_layout = StateLayout::new(spec.contact_forces);
        let obs_dim = state_layout.low.len();
        let mut policies = Vec::with_capacity(trained.len());
        let mut dynamics = Vec::with_capacity(trained.len());
        let mut behaviours = Vec::with_capacity(trained.len());
        for (i, (t, s)) in trained.into_iter().zip(&specs).enumerate() {
            if t.index != i || &t.spec != s {
                return Err(AgentError::BadInput {
                    field: "trained",
                    expected: format!("behaviour {i} = {s:?}"),
                    got: format!("behaviour {} = {:?}", t.index, t.spec),
                });
            }
            check_len("trained.obs_dim", obs_dim, t.obs_dim)?;
            check_len("trained.act_dim", ACTION_DIM, t.act_dim)?;
            t.dynamics.check()?;
            policies.push(Policy::new(spec, &t.actor)?);
            behaviours.push(BehaviourEntry {
                name: t.spec.name,
                v: t.spec.v,
                seed: t.seed,
                env_steps: t.env_steps,
                updates: t.updates,
                episodes: t.episodes,
                falls: t.falls,
                dynamics_samples: t.dynamics.len(),
                curve: t.curve,
                policy_env_step: t.policy_env_step,
            });
            dynamics.push(t.dynamics);
        }
        let created_unix_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        Ok(Self {
            manifest: LibraryManifest {
                format: LIBRARY_FORMAT.into(),
                format_version: LIBRARY_FORMAT_VERSION,
                spec: spec.clone(),
                state_layout,
                obs_dim,
                act_dim: ACTION_DIM,
                behaviours,
                created_unix_s,
                created: rfc3339(created_unix_s),
            },
            policies,
            dynamics,
        })
    }

    /// The manifest (spec, state layout, steps, curves).
    pub fn manifest(&self) -> &LibraryManifest {
        &self.manifest
    }

    /// Number of behaviours.
    pub fn len(&self) -> usize {
        self.policies.len()
    }

    /// Whether the library has no behaviours (never, for a valid one).
    pub fn is_empty(&self) -> bool {
        self.policies.is_empty()
    }

    /// Width of s^l the policies take.
    pub fn obs_dim(&self) -> usize {
        self.manifest.obs_dim
    }

    fn check_index(&self, behaviour: usize) -> Result<()> {
        if behaviour < self.policies.len() {
            Ok(())
        } else {
            Err(AgentError::BadInput {
                field: "behaviour",
                expected: format!("an index below {}", self.policies.len()),
                got: behaviour.to_string(),
            })
        }
    }

    /// The deterministic action of `behaviour` for s^l `low` (f32 inside, as in training).
    pub fn act(&self, behaviour: usize, low: &[f64]) -> Result<Vec<f64>> {
        self.check_index(behaviour)?;
        check_len("low", self.obs_dim(), low.len())?;
        self.policies[behaviour].act(low)
    }

    /// The actor layers of `behaviour` (names `l{l}.weight`, `l{l}.bias`).
    pub fn actor(&self, behaviour: usize) -> Result<Vec<ActorTensor>> {
        self.check_index(behaviour)?;
        self.policies[behaviour].tensors(&self.manifest.spec)
    }

    /// The s^m samples kept from the end of `behaviour`'s training.
    pub fn dynamics(&self, behaviour: usize) -> Result<&DynamicsSamples> {
        self.check_index(behaviour)?;
        Ok(&self.dynamics[behaviour])
    }

    /// The library's speed in free space, metres per step: each behaviour's mean progress
    /// along its own x-y direction over the training transitions it kept (falls left out),
    /// averaged over the behaviours that have a direction and samples. `None` when none has.
    /// The samples come from the end of training, with its exploration noise, so this errs
    /// slightly low against the deterministic policy.
    pub fn free_space_speed(&self) -> Option<f64> {
        let per_behaviour: Vec<f64> = self
            .manifest
            .behaviours
            .iter()
            .zip(&self.dynamics)
            .filter_map(|(b, d)| {
                let norm = b.v[0].hypot(b.v[1]);
                let (ux, uy) = (b.v[0] / norm, b.v[1] / norm);
                let steps: Vec<f64> = (0..d.len())
                    .filter(|&i| !d.terminated[i])
                    .map(|i| {
                        let (m, n) = (&d.mid[i * MID_DIM..], &d.next_mid[i * MID_DIM..]);
                        f64::from(n[0] - m[0]) * ux + f64::from(n[1] - m[1]) * uy
                    })
                    .collect();
                (norm > 0.0 && !steps.is_empty())
                    .then(|| steps.iter().sum::<f64>() / steps.len() as f64)
            })
            .collect();
        (!per_behaviour.is_empty())
            .then(|| per_behaviour.iter().sum::<f64>() / per_behaviour.len() as f64)
    }

    /// Writes `manifest.json`, `library.safetensors` and `dynamics.safetensors` into `dir`,
    /// atomically replacing whatever `dir` held.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let staging = Staging::new(dir)?;
        let p = staging.path();
        let mut actors = Vec::new();
        for b in 0..self.len() {
            actors.push((b, self.actor(b)?));
        }
        let weights: Vec<(String, Vec<usize>, Data<'_>)> = actors
            .iter()
            .flat_map(|(b, ts)| {
                ts.iter().map(move |t| {
                    (
                        format!("b{b}.actor.{}", t.name),
                        t.shape.clone(),
                        Data::F32(&t.data),
                    )
                })
            })
            .collect();
        let meta = HashMap::from([
            ("format".to_string(), LIBRARY_FORMAT.to_string()),
            (
                "format_version".to_string(),
                LIBRARY_FORMAT_VERSION.to_string(),
            ),
            ("behaviours".to_string(), self.len().to_string()),
        ]);
        write_tensors(&p.join(WEIGHTS), &weights, meta.clone())?;
        let flags: Vec<(Vec<u8>, Vec<u8>)> = self
            .dynamics
            .iter()
            .map(|d| {
                let b = |v: &[bool]| v.iter().map(|&x| u8::from(x)).collect::<Vec<u8>>();
                (b(&d.terminated), b(&d.episode_end))
            })
            .collect();
        let mut dyn_tensors = Vec::new();
        for (b, (d, (term, end))) in self.dynamics.iter().zip(&flags).enumerate() {
            let n = d.len();
            dyn_tensors.push((format!("b{b}.mid"), vec![n, MID_DIM], Data::F32(&d.mid)));
            dyn_tensors.push((
                format!("b{b}.next_mid"),
                vec![n, MID_DIM],
                Data::F32(&d.next_mid),
            ));
            dyn_tensors.push((format!("b{b}.terminated"), vec![n], Data::U8(term)));
            dyn_tensors.push((format!("b{b}.episode_end"), vec![n], Data::U8(end)));
            dyn_tensors.push((format!("b{b}.episode"), vec![n], Data::U64(&d.episode)));
            dyn_tensors.push((format!("b{b}.env_step"), vec![n], Data::U64(&d.env_step)));
        }
        write_tensors(&p.join(DYNAMICS), &dyn_tensors, meta)?;
        write_json(&p.join(MANIFEST), &self.manifest)?;
        staging.commit()
    }

    /// Reads a library written by [`BehaviourLibrary::save`].
    pub fn load(dir: &Path) -> Result<Self> {
        settle(dir)?;
        let manifest: LibraryManifest = read_json(&dir.join(MANIFEST))?;
        let bad = |reason: String| AgentError::Checkpoint {
            path: dir.join(MANIFEST),
            reason,
        };
        if manifest.format != LIBRARY_FORMAT {
            return Err(bad(format!(
                "format {:?}, expected {LIBRARY_FORMAT:?}",
                manifest.format
            )));
        }
        if manifest.format_version != LIBRARY_FORMAT_VERSION {
            return Err(bad(format!(
                "format_version {}, this build reads {LIBRARY_FORMAT_VERSION}",
                manifest.format_version
            )));
        }
        let spec = &manifest.spec;
        spec.validate()?;
        if manifest.behaviour_specs() != spec.behaviours() {
            return Err(bad("behaviours do not match the spec's".into()));
        }
        let obs_dim = StateLayout::new(spec.contact_forces).low.len();
        if manifest.obs_dim != obs_dim || manifest.act_dim != ACTION_DIM {
            return Err(bad(format!(
                "obs_dim {} / act_dim {}, the spec implies {obs_dim} / {ACTION_DIM}",
                manifest.obs_dim, manifest.act_dim
            )));
        }
        let weights = TensorFile::read(&dir.join(WEIGHTS))?;
        let dyn_file = TensorFile::read(&dir.join(DYNAMICS))?;
        let mut policies = Vec::new();
        let mut dynamics = Vec::new();
        for (b, entry) in manifest.behaviours.iter().enumerate() {
            let actor = actor_params(spec, obs_dim)
                .into_iter()
                .map(|p| {
                    let data = weights
                        .f32(&format!("b{b}.actor.{}", p.name()), Some(&p.shape))?
                        .1;
                    Ok(ActorTensor {
                        name: p.name(),
                        shape: p.shape,
                        data,
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            policies.push(Policy::new(spec, &actor)?);
            let n = entry.dynamics_samples;
            let flag = |k: &str| -> Result<Vec<bool>> {
                Ok(dyn_file
                    .u8(&format!("b{b}.{k}"), Some(&[n]))?
                    .1
                    .into_iter()
                    .map(|x| x != 0)
                    .collect())
            };
            let d = DynamicsSamples {
                mid: dyn_file.f32(&format!("b{b}.mid"), Some(&[n, MID_DIM]))?.1,
                next_mid: dyn_file
                    .f32(&format!("b{b}.next_mid"), Some(&[n, MID_DIM]))?
                    .1,
                terminated: flag("terminated")?,
                episode_end: flag("episode_end")?,
                episode: dyn_file.u64(&format!("b{b}.episode"), Some(&[n]))?.1,
                env_step: dyn_file.u64(&format!("b{b}.env_step"), Some(&[n]))?.1,
            };
            dynamics.push(d);
        }
        if weights.has(&format!("b{}.actor.l0.weight", manifest.behaviours.len()))? {
            return Err(weights.error("holds more behaviours than the manifest lists"));
        }
        Ok(Self {
            manifest,
            policies,
            dynamics,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_formats_known_instants() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
        assert_eq!(rfc3339(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(rfc3339(1_700_000_000), "2023-11-14T22:13:20Z");
    }

    #[test]
    fn library_is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<BehaviourLibrary>();
    }
}
