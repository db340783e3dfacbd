//! The server's domain, opened and shut down outside the gRPC layer.
//!
//! [`Core`] owns everything that outlives a request: the environment pool, the job manager
//! (and its tracked operations), the libraries, the batch manager and the agents, which share
//! the store and the artefact storage. [`Core::open`] brings them up in dependency order and resumes what
//! a previous server left unfinished; [`Core::begin_shutdown`] tells long work to stop at the
//! signal and [`Core::shutdown`] stops and joins every worker. The gRPC services are thin
//! views over it.

use std::sync::Arc;

use crate::agents::{Agents, import_libraries};
use crate::batches::BatchManager;
use crate::config::ServerConfig;
use crate::env_pool::EnvPool;
use crate::error::ServerError;
use crate::jobs::JobManager;
use crate::libraries::Libraries;
use crate::operation::OpState;
use crate::runtime::{blocking, blocking_quiet};
use crate::slurm_training::SlurmTraining;
use crate::store::batches::Backend;
use crate::store::s3::{S3Storage, S3Url};
use crate::store::{ArtefactStorage, DATABASE_FILE, LocalDirStorage, Store, verify_artefacts};
use crate::videos::Videos;

/// Everything the services call into.
pub struct Core {
    /// Live environments, one worker thread each.
    pub pool: Arc<EnvPool>,
    /// Training jobs and the tracked operations.
    pub jobs: Arc<JobManager>,
    /// Behaviour libraries.
    pub libraries: Arc<Libraries>,
    /// Experiment batches.
    pub batches: Arc<BatchManager>,
    /// Agents: dynamics, exploration, navigation.
    pub agents: Arc<Agents>,
    /// Who owns each agent, operation, batch and library.
    pub owners: Arc<crate::owners::Owners>,
}

impl std::fmt::Debug for Core {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Core").finish_non_exhaustive()
    }
}

impl Core {
    /// Creates the data directory, opens and migrates `<data_dir>/hrl.sqlite`, verifies every
    /// artefact (quarantining bad ones), imports `libraries.import_dirs`, starts the job and
    /// batch workers (resuming interrupted training and requeueing batch runs), and restarts
    /// interrupted dynamics trainings and explorations.
    pub async fn open(config: &ServerConfig) -> Result<Self, ServerError> {
        let data_dir = config.server.data_dir.clone();
        tokio::fs::create_dir_all(&data_dir)
            .await
            .map_err(|e| ServerError::io(format!("creating data dir {}", data_dir.display()), e))?;
        let core = {
            let config = config.clone();
            blocking(move || Self::open_blocking(&config)).await?
        };
        {
            let agents = Arc::clone(&core.agents);
            blocking(move || agents.restart_dynamics()).await?;
        }
        core.agents.restart_explorations().await?;
        core.register_metrics();
        core.reap_idle_environments(config.limits.environment_idle_secs);
        Ok(core)
    }

    fn open_blocking(config: &ServerConfig) -> Result<Self, ServerError> {
        let data_dir = &config.server.data_dir;
        let store = Arc::new(
            Store::open(&data_dir.join(DATABASE_FILE))?
                .with_min_free_disk_bytes(config.server.min_free_disk_bytes),
        );
        let storage: Arc<dyn ArtefactStorage> = match &config.server.artefact_store {
            None => Arc::new(LocalDirStorage::new(data_dir)?),
            Some(url) => {
                let url = S3Url::parse(url).ok_or_else(|| {
                    ServerError::Config(format!(
                        "server.artefact_store must be an s3://bucket/prefix URL (or absent: the \
                         data directory), not {url:?}"
                    ))
                })??;
                Arc::new(S3Storage::new(&url, data_dir)?)
            }
        };
        verify_artefacts(&store, storage.as_ref())?;
        import_libraries(&store, storage.as_ref(), &config.libraries.import_dirs)?;
        let slurm_training = match config.jobs.backend {
            Backend::Local => None,
            Backend::Slurm => Some(SlurmTraining::new(
                &config.batches.slurm,
                config.jobs.worker_threads(),
            )?),
        };
        let jobs = Arc::new(JobManager::start(
            &config.jobs,
            Arc::clone(&store),
            Arc::clone(&storage),
            data_dir,
            slurm_training,
        )?);
        let libraries = Arc::new(Libraries::new(
            Arc::clone(&store),
            Arc::clone(&storage),
            config.jobs.max_evaluations,
            config.limits.max_evaluation_steps,
        ));
        let videos = Arc::new(Videos::new(
            Arc::clone(&store),
            Arc::clone(&storage),
            config.agents.max_video_frames,
        ));
        // Batch workers requeue runs a crash left RUNNING (batches.on_restart).
        let batches = Arc::new(BatchManager::start(
            &config.batches,
            &config.limits,
            Arc::clone(&store),
            Arc::clone(&libraries),
            Arc::clone(&videos),
            data_dir,
        )?);
        let idle = config.limits.environment_idle_secs;
        let pool = Arc::new(EnvPool::new(
            config.limits.max_environments,
            (idle > 0).then(|| std::time::Duration::from_secs(idle)),
        ));
        let owners = Arc::new(crate::owners::Owners::new(Arc::clone(&store)));
        let agents = Arc::new(Agents::new(
            store,
            storage,
            Arc::clone(&libraries),
            Arc::clone(&pool),
            Arc::clone(&jobs),
            videos,
            config.agents.clone(),
        ));
        Ok(Self {
            pool,
            jobs,
            libraries,
            batches,
            agents,
            owners,
        })
    }

    /// `hrl_jobs{state}` and `hrl_batch_runs{state}` are counted from the store at every
    /// scrape.
    fn register_metrics(&self) {
        let jobs = Arc::downgrade(&self.jobs);
        crate::metrics::set_jobs_source(move || {
            let ops = jobs.upgrade()?.list().ok()?;
            let mut counts: std::collections::BTreeMap<String, u64> = [
                OpState::Queued,
                OpState::Running,
                OpState::Succeeded,
                OpState::Failed,
                OpState::Cancelled,
            ]
            .iter()
            .map(|s| (s.as_str().to_ascii_lowercase(), 0))
            .collect();
            for op in ops {
                *counts
                    .entry(op.state.as_str().to_ascii_lowercase())
                    .or_default() += 1;
            }
            Some(counts.into_iter().collect())
        });
        let batches = Arc::downgrade(&self.batches);
        crate::metrics::set_batch_runs_source(move || {
            let counts = batches.upgrade()?.run_state_counts().ok()?;
            Some(
                counts
                    .into_iter()
                    .map(|(s, n)| (s.as_str().to_ascii_lowercase(), n))
                    .collect(),
            )
        });
    }

    /// Deletes, every quarter of `idle_secs` (1 to 30 s), the environments idle for
    /// `idle_secs` that no agent is attached to (`limits.environment_idle_secs`; 0: never).
    /// The task ends with the runtime.
    fn reap_idle_environments(&self, idle_secs: u64) {
        if idle_secs == 0 {
            return;
        }
        let every = std::time::Duration::from_millis((idle_secs * 250).clamp(1000, 30_000));
        let (pool, agents) = (Arc::downgrade(&self.pool), Arc::downgrade(&self.agents));
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(every);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                tick.tick().await;
                let (Some(pool), Some(agents)) = (pool.upgrade(), agents.upgrade()) else {
                    return;
                };
                let attached = match blocking(move || agents.attached_environments()).await {
                    Ok(ids) => ids,
                    Err(e) => {
                        tracing::warn!(error = %e, "idle environments: cannot list the agents' environments; trying again");
                        continue;
                    }
                };
                pool.reap_idle(|id| attached.contains(id)).await;
            }
        });
    }

    /// The stop has begun: training and batch runs are not in-flight calls, so they start
    /// stopping (checkpointed or requeued) now, during the grace period, not after it.
    pub fn begin_shutdown(&self) {
        self.jobs.begin_shutdown();
        self.batches.begin_shutdown();
    }

    /// Stops every environment, job and batch worker and waits for them.
    pub async fn shutdown(&self) {
        let pool = Arc::clone(&self.pool);
        blocking_quiet("stopping environment workers", move || pool.shutdown()).await;
        let jobs = Arc::clone(&self.jobs);
        blocking_quiet("stopping job workers", move || jobs.shutdown()).await;
        let batches = Arc::clone(&self.batches);
        blocking_quiet("stopping batch workers", move || batches.shutdown()).await;
    }
}
