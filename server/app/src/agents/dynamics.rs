//! Training an agent's library's dynamics models, and installing them beside the library.

use super::*;

impl Agents {
    /// Starts training the dynamics of library `library_id` with `cfg` on a new thread and
    /// returns the operation. Blocking (SQLite).
    pub fn train_dynamics(
        self: &Arc<Self>,
        library_id: &str,
        cfg: DynamicsConfig,
    ) -> Result<OperationRecord, ServerError> {
        let rec = self.library_record(library_id)?;
        let total = crate::libraries::meta(&rec).behaviours.len();
        {
            let training = lock(&self.training);
            if let Some(op) = training.get(library_id) {
                return Err(ServerError::precondition(format!(
                    "the dynamics of library '{library_id}' are being trained by operation \
                     {op}; wait for it (hrl op watch {op}) or cancel it"
                )));
            }
        }
        let progress = TrainingProgress {
            counters: BTreeMap::from([
                ("models_done".to_owned(), 0.0),
                ("models_total".to_owned(), total as f64),
                ("work_done".to_owned(), 0.0),
                ("work_total".to_owned(), total as f64),
            ]),
            ..TrainingProgress::default()
        };
        let spec = serde_json::to_string(&DynamicsSpec {
            library_id: library_id.to_owned(),
            config: cfg.clone(),
        })
        .map_err(|e| ServerError::Store(format!("serialising the dynamics spec: {e}")))?;
        let t = self
            .jobs
            .tracked()
            .start(OperationKind::TrainDynamics, spec, progress)?;
        let record = t.record();
        self.run_dynamics_thread(t, library_id, cfg)?;
        Ok(record)
    }

    /// Starts again, from the beginning and under their own ids, the dynamics trainings a
    /// restart interrupted (training them again gives the same models: it is seeded). Called
    /// once at start-up, after the job manager has counted their crashes. Blocking (SQLite).
    pub fn restart_dynamics(self: &Arc<Self>) -> Result<(), ServerError> {
        for record in self.store.unfinished_operations()? {
            if record.kind != OperationKind::TrainDynamics {
                continue;
            }
            let id = record.id.clone();
            let spec = match serde_json::from_str::<DynamicsSpec>(&record.spec_json) {
                Ok(spec) => spec,
                Err(e) => {
                    let t = self.jobs.tracked().restart(record, "cannot go on")?;
                    t.finish(Outcome::failed(ServerError::Store(format!(
                        "cannot restart after a restart: the stored spec: {e}"
                    ))));
                    continue;
                }
            };
            let t = self
                .jobs
                .tracked()
                .restart(record, "started again from the beginning")?;
            tracing::info!(op = %id, library = %spec.library_id, "restarting an interrupted dynamics training");
            self.run_dynamics_thread(t, &spec.library_id, spec.config)?;
        }
        Ok(())
    }

    /// Trains the dynamics of `library_id` for operation `t` on a thread of its own.
    fn run_dynamics_thread(
        self: &Arc<Self>,
        t: Arc<Tracked>,
        library_id: &str,
        cfg: DynamicsConfig,
    ) -> Result<(), ServerError> {
        lock(&self.training).insert(library_id.to_owned(), t.id().to_owned());
        let this = Arc::clone(self);
        let lib = library_id.to_owned();
        let tt = Arc::clone(&t);
        let spawned = crate::workers::spawn_worker(format!("hrl-dyn-{lib}"), move || {
            let span = tracing::info_span!("train_dynamics", op = %tt.id(), library = %lib);
            let _entered = span.enter();
            let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                this.run_train_dynamics(&tt, &lib, &cfg)
            }))
            .unwrap_or_else(|_| {
                Outcome::failed(ServerError::io(
                    "training dynamics",
                    std::io::Error::other("the trainer panicked"),
                ))
            });
            tt.finish(outcome);
            lock(&this.training).remove(&lib);
        });
        if let Err(e) = spawned {
            lock(&self.training).remove(library_id);
            t.finish(Outcome::Failed {
                code: e.code(),
                message: e.to_string(),
            });
            return Err(e);
        }
        Ok(())
    }

    fn run_train_dynamics(&self, t: &Tracked, id: &str, cfg: &DynamicsConfig) -> Outcome {
        match self.train_dynamics_inner(t, id, cfg) {
            Ok(Some(result)) => Outcome::Succeeded { result },
            Ok(None) if t.is_stopping() => Outcome::Interrupted {
                note: "the server stopped; the next start trains the dynamics again".to_owned(),
            },
            Ok(None) => Outcome::Cancelled {
                result: None,
                reason: "cancelled by request; the library's dynamics were left as they were"
                    .to_owned(),
            },
            Err(e) => Outcome::failed(e),
        }
    }

    /// Trains and installs the set; `None` when cancelled.
    fn train_dynamics_inner(
        &self,
        t: &Tracked,
        id: &str,
        cfg: &DynamicsConfig,
    ) -> Result<Option<String>, ServerError> {
        let started = Instant::now();
        let library = {
            let _reading = self
                .library_io
                .read()
                .unwrap_or_else(PoisonError::into_inner);
            BehaviourLibrary::load(&self.libraries.verified_dir(id)?)?
        };
        let entries = library.manifest().behaviours.clone();
        // RUNNING (and recorded) from the first model on, not once it is done.
        t.update(|r| {
            r.progress.counters.insert("models_done".into(), 0.0);
        });
        let mut models = Vec::with_capacity(entries.len());
        for (i, entry) in entries.iter().enumerate() {
            if t.is_cancelled() || t.is_stopping() {
                return Ok(None);
            }
            let traj = MidTrajectory::from_samples(library.dynamics(i)?)?;
            let seed = cfg.seed.wrapping_add(i as u64);
            let stop = || t.is_cancelled() || t.is_stopping();
            let m = match DynamicsModel::train_until(&entry.name, &traj, cfg, seed, &stop) {
                Ok(m) => m,
                Err(AgentError::Cancelled) => return Ok(None),
                Err(e) => return Err(e.into()),
            };
            tracing::info!(
                behaviour = %entry.name,
                heldout_mean = ?m.report().heldout_xy_error_mean,
                heldout_p95 = ?m.report().heldout_xy_error_p95,
                "dynamics model trained"
            );
            models.push(m);
            let done = (i + 1) as f64;
            t.update(|r| {
                r.progress.counters.insert("models_done".into(), done);
                r.progress.counters.insert("work_done".into(), done);
            });
        }
        let set = DynamicsSet::new(models)?;
        if t.is_cancelled() || t.is_stopping() {
            return Ok(None);
        }
        let key = library_key(id);
        let staged = self.storage.staging_dir(&format!("{key}/{DYNAMICS_DIR}"))?;
        set.save(&staged)?;
        let models: Vec<serde_json::Value> = set
            .models()
            .iter()
            .map(|m| {
                let r = m.report();
                json!({
                    "behaviour": m.name(),
                    "heldout_xy_error_mean": r.heldout_xy_error_mean,
                    "heldout_xy_error_p95": r.heldout_xy_error_p95,
                    "heldout_xy_baseline_mean": r.heldout_xy_baseline_mean,
                    "train_pairs": r.train_pairs,
                    "heldout_pairs": r.heldout_pairs,
                })
            })
            .collect();
        let summary = json!({
            "config": cfg,
            "models": models,
            "trained_ms": now_ms(),
            "operation_id": t.id(),
        });
        self.install_dynamics(id, &staged, &summary)?;
        let result = json!({
            "library_id": id,
            "models": summary["models"],
            "wall_secs": started.elapsed().as_secs_f64(),
        });
        Ok(Some(result.to_string()))
    }

    /// Swaps `staged` in as the library's `dynamics/` and records the new digest.
    fn install_dynamics(
        &self,
        id: &str,
        staged: &Path,
        summary: &serde_json::Value,
    ) -> Result<(), ServerError> {
        let _swap = self
            .library_io
            .write()
            .unwrap_or_else(PoisonError::into_inner);
        let rec = self.library_record(id)?;
        let dir = self.storage.local_path(&rec.path)?;
        let target = dir.join(DYNAMICS_DIR);
        let prefix = format!("{DYNAMICS_DIR}/");
        let fresh = digest_path(staged)?.ok_or_else(|| {
            ServerError::Store(format!("staged dynamics {} vanished", staged.display()))
        })?;
        let mut files: Vec<FileDigest> = rec
            .digest
            .files
            .iter()
            .filter(|f| !f.path.starts_with(&prefix))
            .cloned()
            .collect();
        files.extend(fresh.files.into_iter().map(|f| FileDigest {
            path: format!("{prefix}{}", f.path),
            ..f
        }));
        let expected = Digest::from_files(files);
        let io = |what: String| move |e: std::io::Error| ServerError::io(what, e);
        // The old set moves into the staging area first (same filesystem: atomic renames).
        let old = if target.exists() {
            let trash = self
                .storage
                .staging_dir(&format!("{}-old-{DYNAMICS_DIR}", rec.path))?;
            let to = trash.join(DYNAMICS_DIR);
            std::fs::rename(&target, &to)
                .map_err(io(format!("moving {} aside", target.display())))?;
            Some(trash)
        } else {
            None
        };
        std::fs::rename(staged, &target).map_err(io(format!(
            "moving {} to {}",
            staged.display(),
            target.display()
        )))?;
        std::fs::File::open(&dir)
            .and_then(|d| d.sync_all())
            .map_err(io(format!("syncing {}", dir.display())))?;
        let now = self.storage.digest(&rec.path)?;
        let diffs = now
            .as_ref()
            .map(|d| d.differences(&expected))
            .unwrap_or_else(|| vec![format!("{} is gone", rec.path)]);
        if !diffs.is_empty() {
            return Err(ServerError::DataLoss {
                message: format!(
                    "library '{id}' changed on disk while its dynamics were trained ({}); run \
                     the server's verification by restarting it",
                    diffs.join("; ")
                ),
            });
        }
        let mut updated = rec.clone();
        updated.digest = expected;
        if let Some(obj) = updated.meta.as_object_mut() {
            obj.insert("dynamics".to_owned(), summary.clone());
        }
        self.store.put_artefact(&updated)?;
        if let Some(trash) = old
            && let Err(e) = std::fs::remove_dir_all(&trash)
        {
            tracing::warn!(dir = %trash.display(), error = %e, "cannot remove the old dynamics");
        }
        tracing::info!(
            library = id,
            bytes = updated.digest.size,
            "dynamics installed"
        );
        Ok(())
    }

    /// The library and its dynamics, after a checksum check. Blocking.
    pub(super) fn load_brain(&self, library_id: &str) -> Result<Brain, ServerError> {
        let _reading = self
            .library_io
            .read()
            .unwrap_or_else(PoisonError::into_inner);
        let rec = self.library_record(library_id)?;
        if !self.has_dynamics(&rec) {
            return Err(Self::no_dynamics(library_id));
        }
        let dir = self.libraries.verified_dir(library_id)?;
        let library = BehaviourLibrary::load(&dir)?;
        let dynamics = DynamicsSet::load(dir.join(DYNAMICS_DIR))?;
        if dynamics.len() != library.len() {
            return Err(ServerError::precondition(format!(
                "library '{library_id}' has {} behaviours but its dynamics {} models; train \
                 dynamics again: hrl agent train-dynamics {library_id}",
                library.len(),
                dynamics.len()
            )));
        }
        Ok(Brain { library, dynamics })
    }
}
