//! One model per behaviour, evaluated together and saved as safetensors + JSON manifest.

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use super::model::{Stacked, net_sizes};
use super::*;
use crate::error::{AgentError, Result};
use crate::low::library::BehaviourLibrary;
use crate::low::mlp::{Head, Mlp};
use crate::low::tensor::write;
use crate::persist::{io_err, replace_file};

/// One dynamics model per behaviour, in behaviour order, evaluated together.
#[derive(Debug)]
pub struct DynamicsSet {
    models: Vec<DynamicsModel>,
    stacked: Stacked,
}

/// The JSON manifest of a saved [`DynamicsSet`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicsManifest {
    /// File format tag, `hrl-agent/dynamics-v1`.
    pub format: String,
    /// FNV-1a 64 of `dynamics.safetensors`, hex: a manifest and weights written by different
    /// saves (a crash between the two renames) are refused at load.
    pub weights_hash: String,
    /// The shared configuration.
    pub config: DynamicsConfig,
    /// Per model, in behaviour order.
    pub models: Vec<ModelEntry>,
}

/// One model in a [`DynamicsManifest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelEntry {
    /// The behaviour's name.
    pub name: String,
    /// Training seed.
    pub seed: u64,
    /// What training measured.
    pub report: DynamicsReport,
}

fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

impl DynamicsSet {
    /// Wraps trained models (behaviour order). They must share one configuration's shape:
    /// hidden sizes, L, input dims and frame.
    pub fn new(models: Vec<DynamicsModel>) -> Result<Self> {
        if let Some(first) = models.first() {
            for m in &models[1..] {
                let (a, b) = (&first.cfg, &m.cfg);
                if a.hidden_sizes != b.hidden_sizes
                    || a.time_scale != b.time_scale
                    || a.input_dims != b.input_dims
                    || a.translation_frame != b.translation_frame
                {
                    return Err(AgentError::BadInput {
                        field: "models",
                        expected: "models sharing hidden_sizes, time_scale, input_dims and \
                                   translation_frame"
                            .into(),
                        got: format!("`{}` differs from `{}`", m.name, first.name),
                    });
                }
            }
        }
        let stacked = Stacked::new(&models)?;
        Ok(Self { models, stacked })
    }

    /// Trains one model per trajectory (behaviour order; names from `names`), model `i` seeded
    /// with `cfg.seed + i`.
    pub fn train(
        names: &[String],
        trajectories: &[MidTrajectory],
        cfg: &DynamicsConfig,
    ) -> Result<Self> {
        if names.len() != trajectories.len() {
            return Err(AgentError::BadInput {
                field: "names",
                expected: format!("one name per trajectory ({})", trajectories.len()),
                got: names.len().to_string(),
            });
        }
        let models = names
            .iter()
            .zip(trajectories)
            .enumerate()
            .map(|(i, (n, t))| DynamicsModel::train(n, t, cfg, cfg.seed.wrapping_add(i as u64)))
            .collect::<Result<Vec<_>>>()?;
        Self::new(models)
    }

    /// Trains one model per behaviour of `library` on the s^m samples it kept from the end of
    /// each behaviour's training (no new environment steps, as in the paper).
    pub fn train_from_library(library: &BehaviourLibrary, cfg: &DynamicsConfig) -> Result<Self> {
        let (names, trajectories) = Self::library_trajectories(library)?;
        Self::train(&names, &trajectories, cfg)
    }

    /// [`DynamicsSet::train_from_library`] with the models spread over `threads` threads, each
    /// flushing denormals (so the result does not depend on `threads`; it may differ in the last
    /// bits from a caller thread that does not flush them).
    pub fn train_from_library_on(
        library: &BehaviourLibrary,
        cfg: &DynamicsConfig,
        threads: usize,
    ) -> Result<Self> {
        let (names, trajectories) = Self::library_trajectories(library)?;
        let next = std::sync::atomic::AtomicUsize::new(0);
        let slots: Vec<std::sync::Mutex<Option<Result<DynamicsModel>>>> =
            names.iter().map(|_| std::sync::Mutex::new(None)).collect();
        std::thread::scope(|scope| {
            for _ in 0..threads.clamp(1, names.len().max(1)) {
                scope.spawn(|| {
                    crate::low::fpu::enable_flush_denormals();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(slot) = slots.get(i) else { return };
                        let seed = cfg.seed.wrapping_add(i as u64);
                        let model = DynamicsModel::train(&names[i], &trajectories[i], cfg, seed);
                        *slot
                            .lock()
                            .unwrap_or_else(std::sync::PoisonError::into_inner) = Some(model);
                    }
                });
            }
        });
        let models = slots
            .into_iter()
            .map(|m| {
                m.into_inner()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .unwrap_or_else(|| {
                        Err(AgentError::InvalidState(
                            "a dynamics model was not trained".into(),
                        ))
                    })
            })
            .collect::<Result<Vec<_>>>()?;
        Self::new(models)
    }

    fn library_trajectories(
        library: &BehaviourLibrary,
    ) -> Result<(Vec<String>, Vec<MidTrajectory>)> {
        let mut names = Vec::with_capacity(library.len());
        let mut trajectories = Vec::with_capacity(library.len());
        for (i, entry) in library.manifest().behaviours.iter().enumerate() {
            names.push(entry.name.clone());
            trajectories.push(MidTrajectory::from_samples(library.dynamics(i)?)?);
        }
        Ok((names, trajectories))
    }

    /// Number of models (behaviours).
    pub fn len(&self) -> usize {
        self.models.len()
    }

    /// Whether the set is empty (never, once built).
    pub fn is_empty(&self) -> bool {
        self.models.is_empty()
    }

    /// The models, in behaviour order.
    pub fn models(&self) -> &[DynamicsModel] {
        &self.models
    }

    /// The shared configuration (that of the first model).
    pub fn config(&self) -> &DynamicsConfig {
        &self.models[0].cfg
    }

    /// L, the steps one prediction spans.
    pub fn time_scale(&self) -> usize {
        self.config().time_scale
    }

    /// Predicted s^m after L steps of behaviour `behaviour` from `mid`.
    pub fn predict(&self, behaviour: usize, mid: &[f64]) -> Result<Vec<f64>> {
        if behaviour >= self.len() {
            return Err(AgentError::BadInput {
                field: "behaviour",
                expected: format!("an index below {}", self.len()),
                got: behaviour.to_string(),
            });
        }
        let all = self.predict_all(mid)?;
        Ok(all[behaviour * MID_DIM..(behaviour + 1) * MID_DIM].to_vec())
    }

    /// Predictions of every model from each of `m` states (row-major `m * 7` values): returns
    /// `(len(), m, 7)` next states, model-major. One batched forward pass.
    pub fn predict_all(&self, states: &[f64]) -> Result<Vec<f64>> {
        self.stacked.predict_all(self.config(), states)
    }

    /// The manifest that [`save`](Self::save) writes (its hash is filled in there).
    pub fn manifest(&self) -> DynamicsManifest {
        DynamicsManifest {
            format: FORMAT.to_owned(),
            weights_hash: String::new(),
            config: self.config().clone(),
            models: self
                .models
                .iter()
                .map(|m| ModelEntry {
                    name: m.name.clone(),
                    seed: m.seed,
                    report: m.report.clone(),
                })
                .collect(),
        }
    }

    /// Writes `dir/dynamics.safetensors` and `dir/manifest.json` (creating `dir`), each
    /// atomically (temp file, fsync, rename), weights first; the manifest carries the weights'
    /// hash, so a mismatched pair is refused by [`load`](Self::load).
    pub fn save(&self, dir: impl AsRef<Path>) -> Result<()> {
        let dir = dir.as_ref();
        fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
        let mut tensors = Vec::new();
        for (i, m) in self.models.iter().enumerate() {
            for (name, shape, data) in m.parameters()? {
                let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
                tensors.push((format!("model.{i}.{name}"), shape, bytes));
            }
        }
        let views = tensors
            .iter()
            .map(|(n, s, b)| Ok((n.clone(), TensorView::new(Dtype::F32, s.clone(), b)?)))
            .collect::<Result<Vec<_>>>()?;
        let meta = HashMap::from([
            ("format".to_owned(), FORMAT.to_owned()),
            ("models".to_owned(), self.len().to_string()),
        ]);
        let bytes = safetensors::serialize(views, Some(meta))?;
        let mut manifest = self.manifest();
        manifest.weights_hash = format!("{:016x}", fnv1a64(&bytes));
        replace_file(&dir.join(WEIGHTS_FILE), &bytes)?;
        let json = serde_json::to_vec_pretty(&manifest).map_err(|e| AgentError::Checkpoint {
            path: dir.join(MANIFEST_FILE),
            reason: format!("manifest does not serialise: {e}"),
        })?;
        replace_file(&dir.join(MANIFEST_FILE), &json)
    }

    /// Loads a set written by [`save`](Self::save); weights and statistics come back bit for
    /// bit.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let mpath = dir.join(MANIFEST_FILE);
        let wpath = dir.join(WEIGHTS_FILE);
        let bad = |path: &PathBuf, reason: String| AgentError::Checkpoint {
            path: path.clone(),
            reason,
        };
        let mbytes = fs::read(&mpath).map_err(|e| io_err(&mpath, e))?;
        let manifest: DynamicsManifest = serde_json::from_slice(&mbytes)
            .map_err(|e| bad(&mpath, format!("not a dynamics manifest: {e}")))?;
        if manifest.format != FORMAT {
            return Err(bad(
                &mpath,
                format!("format {:?}, expected {FORMAT:?}", manifest.format),
            ));
        }
        manifest.config.validate()?;
        let bytes = fs::read(&wpath).map_err(|e| io_err(&wpath, e))?;
        let hash = format!("{:016x}", fnv1a64(&bytes));
        if hash != manifest.weights_hash {
            return Err(bad(
                &wpath,
                format!(
                    "hash {hash} does not match the manifest's {} (files from different saves)",
                    manifest.weights_hash
                ),
            ));
        }
        let st = SafeTensors::deserialize(&bytes)?;
        let cfg = &manifest.config;
        let sizes = net_sizes(cfg);
        let get = |name: &str, shape: &[usize]| -> Result<Vec<f32>> {
            let view = st
                .tensor(name)
                .map_err(|_| bad(&wpath, format!("tensor `{name}` missing")))?;
            if view.dtype() != Dtype::F32 || view.shape() != shape {
                return Err(bad(
                    &wpath,
                    format!(
                        "tensor `{name}` is {:?} {:?}, expected F32 {shape:?}",
                        view.dtype(),
                        view.shape()
                    ),
                ));
            }
            Ok(view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect())
        };
        let mut models = Vec::with_capacity(manifest.models.len());
        for (i, entry) in manifest.models.iter().enumerate() {
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            let net = Mlp::new(1, &sizes, Head::Identity, &mut rng)?;
            for l in 0..net.layers() {
                let w = get(
                    &format!("model.{i}.layer.{l}.weight"),
                    &[sizes[l], sizes[l + 1]],
                )?;
                let b = get(&format!("model.{i}.layer.{l}.bias"), &[sizes[l + 1]])?;
                write(&net.weights[l], |t| t.copy_from_slice(&w))?;
                write(&net.biases[l], |t| t.copy_from_slice(&b))?;
            }
            let (ni, no) = (cfg.input_dims.len(), MID_DIM);
            models.push(DynamicsModel {
                name: entry.name.clone(),
                cfg: cfg.clone(),
                seed: entry.seed,
                in_mean: get(&format!("model.{i}.in_mean"), &[ni])?,
                in_std: get(&format!("model.{i}.in_std"), &[ni])?,
                out_mean: get(&format!("model.{i}.out_mean"), &[no])?,
                out_std: get(&format!("model.{i}.out_std"), &[no])?,
                net,
                report: entry.report.clone(),
            });
        }
        Self::new(models)
    }
}
