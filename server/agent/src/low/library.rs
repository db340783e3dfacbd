//! A trained behaviour library on disk and in memory.
//!
//! A library directory holds:
//!
//! | file | contents |
//! |---|---|
//! | `manifest.json` | [`LibraryManifest`]: format, spec (name, gear, v vectors, TD3 config), state layout, steps, learning curves, creation time |
//! | `library.safetensors` | the actor of each behaviour `i`: `b{i}.actor.l{l}.weight` `(in, out)` and `b{i}.actor.l{l}.bias` `(out,)`, f32; `y = x @ W + b`, ReLU between layers, `action_limit * tanh` at the end |
//! | `dynamics.safetensors` | per behaviour the last training transitions' s^m: `b{i}.mid` `(n, 7)` f32; `b{i}.next_rows` `(k,)` u32 and `b{i}.next_mid` `(k, 7)` f32, the rows whose s^m after is not the next row's s^m before, and that s^m; `b{i}.terminated`, `b{i}.episode_end` `(n,)` u8; `b{i}.episode`, `b{i}.env_step` `(n,)` u32 |
//!
//! Within an episode the rows chain (row `r`'s s^m after is row `r + 1`'s s^m before), so
//! format version 2 stores s^m after only where a row does not chain: an episode's last row,
//! the last row. That and 32-bit ids halve the file against version 1, which stored
//! `b{i}.next_mid` `(n, 7)` for every row and u64 ids; version 1 is still read.
//!
//! [`BehaviourLibrary::save`] writes them into a staging directory and swaps it in atomically;
//! [`BehaviourLibrary::load`] restores every weight, sample and curve value bit for bit.

use std::collections::HashMap;
use std::path::Path;

use hrl_sim::{ACTION_DIM, StateLayout};
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result, check_len};
use crate::low::records::{ActorTensor, DynamicsSamples, LearningCurve, TrainedBehaviour};
use crate::low::reward::MID_DIM;
use crate::low::spec::{BehaviourSpec, LibrarySpec};
use crate::low::td3::Td3;
use crate::persist::{
    Data, Staging, TensorFile, file_error, io_err, read_json, settle, write_json, write_tensors,
};

/// `format` of a library manifest.
pub const LIBRARY_FORMAT: &str = "hrl-agent/behaviour-library";
/// `format_version` this code writes; it reads this and version 1 (see the module docs).
pub const LIBRARY_FORMAT_VERSION: u32 = 2;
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
        self.write_files(staging.path())?;
        staging.commit()
    }

    /// Rewrites the library in `dir` in the current format when it is in an older one,
    /// keeping every other file there (curves, evaluations, dynamics models), in one atomic
    /// swap of the directory; returns the version it was in. Older versions load as they are:
    /// this only makes the files smaller.
    pub fn upgrade(dir: &Path) -> Result<u32> {
        let lib = Self::load(dir)?;
        let version = lib.manifest.format_version;
        if version == LIBRARY_FORMAT_VERSION {
            return Ok(version);
        }
        let staging = Staging::new(dir)?;
        copy_tree(dir, staging.path())?;
        lib.write_files(staging.path())?;
        staging.commit()?;
        Ok(version)
    }

    /// The three files of [`BehaviourLibrary::save`], in the current format, into `p`.
    fn write_files(&self, p: &Path) -> Result<()> {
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
        let compact = self
            .dynamics
            .iter()
            .map(|d| CompactSamples::new(d, &p.join(DYNAMICS)))
            .collect::<Result<Vec<_>>>()?;
        let mut dyn_tensors = Vec::new();
        for (b, (d, c)) in self.dynamics.iter().zip(&compact).enumerate() {
            let (n, k) = (d.len(), c.next_rows.len());
            dyn_tensors.push((format!("b{b}.mid"), vec![n, MID_DIM], Data::F32(&d.mid)));
            dyn_tensors.push((format!("b{b}.next_rows"), vec![k], Data::U32(&c.next_rows)));
            dyn_tensors.push((
                format!("b{b}.next_mid"),
                vec![k, MID_DIM],
                Data::F32(&c.next_mid),
            ));
            dyn_tensors.push((format!("b{b}.terminated"), vec![n], Data::U8(&c.terminated)));
            dyn_tensors.push((
                format!("b{b}.episode_end"),
                vec![n],
                Data::U8(&c.episode_end),
            ));
            dyn_tensors.push((format!("b{b}.episode"), vec![n], Data::U32(&c.episode)));
            dyn_tensors.push((format!("b{b}.env_step"), vec![n], Data::U32(&c.env_step)));
        }
        write_tensors(&p.join(DYNAMICS), &dyn_tensors, meta)?;
        let manifest = LibraryManifest {
            format_version: LIBRARY_FORMAT_VERSION,
            ..self.manifest.clone()
        };
        write_json(&p.join(MANIFEST), &manifest)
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
        let version = manifest.format_version;
        if !(1..=LIBRARY_FORMAT_VERSION).contains(&version) {
            return Err(bad(format!(
                "format_version {version}, this build reads 1 to {LIBRARY_FORMAT_VERSION}"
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
            let mid = dyn_file.f32(&format!("b{b}.mid"), Some(&[n, MID_DIM]))?.1;
            let (next_mid, episode, env_step) = if version == 1 {
                let ids = |k: &str| -> Result<Vec<u64>> {
                    Ok(dyn_file.u64(&format!("b{b}.{k}"), Some(&[n]))?.1)
                };
                let next = dyn_file.f32(&format!("b{b}.next_mid"), Some(&[n, MID_DIM]))?;
                (next.1, ids("episode")?, ids("env_step")?)
            } else {
                let ids = |k: &str| -> Result<Vec<u64>> {
                    let v = dyn_file.u32(&format!("b{b}.{k}"), Some(&[n]))?.1;
                    Ok(v.into_iter().map(u64::from).collect())
                };
                let rows = dyn_file.u32(&format!("b{b}.next_rows"), None)?.1;
                let at = dyn_file
                    .f32(&format!("b{b}.next_mid"), Some(&[rows.len(), MID_DIM]))?
                    .1;
                let next = chain_next_mid(&mid, &rows, &at)
                    .map_err(|reason| dyn_file.error(format!("behaviour {b}: {reason}")))?;
                (next, ids("episode")?, ids("env_step")?)
            };
            dynamics.push(DynamicsSamples {
                mid,
                next_mid,
                terminated: flag("terminated")?,
                episode_end: flag("episode_end")?,
                episode,
                env_step,
            });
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

/// Copies the files under `from` into `to` (which exists), directories included, each synced.
fn copy_tree(from: &Path, to: &Path) -> Result<()> {
    for entry in std::fs::read_dir(from).map_err(|e| io_err(from, e))? {
        let entry = entry.map_err(|e| io_err(from, e))?;
        let (src, dest) = (entry.path(), to.join(entry.file_name()));
        if entry.file_type().map_err(|e| io_err(&src, e))?.is_dir() {
            std::fs::create_dir(&dest).map_err(|e| io_err(&dest, e))?;
            copy_tree(&src, &dest)?;
        } else {
            std::fs::copy(&src, &dest).map_err(|e| io_err(&src, e))?;
            // Synced like the files the library writes, before the swap makes them current.
            std::fs::File::open(&dest)
                .and_then(|f| f.sync_all())
                .map_err(|e| io_err(&dest, e))?;
        }
    }
    Ok(())
}

/// The version-2 form of one behaviour's samples, all but `mid` (the module docs).
struct CompactSamples {
    /// Rows whose s^m after is not the next row's s^m before, ascending.
    next_rows: Vec<u32>,
    /// Their s^m after, row-major `(next_rows.len(), 7)`.
    next_mid: Vec<f32>,
    terminated: Vec<u8>,
    episode_end: Vec<u8>,
    episode: Vec<u32>,
    env_step: Vec<u32>,
}

impl CompactSamples {
    /// `path` only names the file in errors.
    fn new(d: &DynamicsSamples, path: &Path) -> Result<Self> {
        let too_big = |what: &str| file_error(path, format!("{what} does not fit in 32 bits"));
        let (mut next_rows, mut next_mid) = (Vec::new(), Vec::new());
        let following = d.mid.chunks_exact(MID_DIM).skip(1).map(Some).chain([None]);
        for (r, (next, following)) in d.next_mid.chunks_exact(MID_DIM).zip(following).enumerate() {
            // Bit for bit, so that a load gives back exactly what was saved.
            let chains = following
                .is_some_and(|m| next.iter().zip(m).all(|(a, b)| a.to_bits() == b.to_bits()));
            if !chains {
                next_rows.push(u32::try_from(r).map_err(|_| too_big("a sample index"))?);
                next_mid.extend_from_slice(next);
            }
        }
        let narrow = |v: &[u64], what: &str| -> Result<Vec<u32>> {
            v.iter()
                .map(|&x| u32::try_from(x).map_err(|_| too_big(what)))
                .collect()
        };
        let flags = |v: &[bool]| v.iter().map(|&x| u8::from(x)).collect();
        Ok(Self {
            next_rows,
            next_mid,
            terminated: flags(&d.terminated),
            episode_end: flags(&d.episode_end),
            episode: narrow(&d.episode, "an episode index")?,
            env_step: narrow(&d.env_step, "an environment step")?,
        })
    }
}

/// The s^m after of every row, from `mid` `(n, 7)` and the rows `rows` that do not chain with
/// their s^m after `at` (`CompactSamples`); `Err` says what is inconsistent.
fn chain_next_mid(mid: &[f32], rows: &[u32], at: &[f32]) -> std::result::Result<Vec<f32>, String> {
    let n = mid.len() / MID_DIM;
    if rows.last().map(|&r| r as usize) != n.checked_sub(1) {
        return Err(
            "the last row's s^m after is missing (`next_rows` must end at the last row)".into(),
        );
    }
    if rows.windows(2).any(|w| w[0] >= w[1]) {
        return Err("`next_rows` is not strictly ascending".into());
    }
    let mut next = Vec::with_capacity(mid.len());
    let mut stored = rows.iter().zip(at.chunks_exact(MID_DIM)).peekable();
    for r in 0..n {
        match stored.next_if(|&(&row, _)| row as usize == r) {
            Some((_, m)) => next.extend_from_slice(m),
            None => next.extend_from_slice(&mid[(r + 1) * MID_DIM..(r + 2) * MID_DIM]),
        }
    }
    Ok(next)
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
    fn samples_keep_only_the_rows_that_do_not_chain() {
        let row = |x: f32| [x, 0.5, 0.25, 1.0, 0.0, -0.0, f32::NAN];
        let rows = |xs: &[f32]| xs.iter().flat_map(|&x| row(x)).collect::<Vec<f32>>();
        // Rows 0 -> 1 -> 2 chain (NaN and -0.0 compared as bits); row 2 ends an episode, row 3
        // is alone, and the last row never chains.
        let d = DynamicsSamples {
            mid: rows(&[0.0, 1.0, 2.0, 7.0, 8.0]),
            next_mid: rows(&[1.0, 2.0, 3.0, 8.0, 9.0]),
            terminated: vec![false, false, true, false, false],
            episode_end: vec![false, false, true, false, false],
            episode: vec![4, 4, 4, 5, 5],
            env_step: vec![10, 11, 12, 13, 14],
        };
        let c = CompactSamples::new(&d, Path::new("d")).expect("compact");
        assert_eq!(c.next_rows, [2, 4]);
        assert_eq!(c.next_mid.len(), 2 * MID_DIM);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let back = chain_next_mid(&d.mid, &c.next_rows, &c.next_mid).expect("chain");
        assert_eq!(bits(&back), bits(&d.next_mid));
        assert_eq!(
            (c.episode, c.env_step),
            (vec![4, 4, 4, 5, 5], vec![10, 11, 12, 13, 14])
        );
        // A row whose s^m after differs only in one bit does not chain.
        let mut d2 = d.clone();
        d2.next_mid[MID_DIM + 5] = 0.0;
        assert_eq!(
            CompactSamples::new(&d2, Path::new("d"))
                .expect("compact")
                .next_rows,
            [1, 2, 4]
        );
        let empty =
            CompactSamples::new(&DynamicsSamples::default(), Path::new("d")).expect("empty");
        assert!(empty.next_rows.is_empty());
        assert_eq!(
            chain_next_mid(&[], &[], &[]).expect("empty"),
            Vec::<f32>::new()
        );
        // Inconsistent files are refused, not read past their end.
        assert!(chain_next_mid(&d.mid, &[2], &c.next_mid[..MID_DIM]).is_err());
        assert!(chain_next_mid(&d.mid, &[4, 2], &c.next_mid).is_err());
        let mut d3 = d;
        d3.env_step[0] = u64::from(u32::MAX) + 1;
        let err = CompactSamples::new(&d3, Path::new("d"))
            .err()
            .expect("too big");
        assert!(err.to_string().contains("32 bits"), "{err}");
    }

    #[test]
    fn library_is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<BehaviourLibrary>();
    }
}
