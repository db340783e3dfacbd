//! The gRPC surface: services, conversion, status mapping, and the serve loop.

pub mod agents;
pub mod behaviours;
pub mod convert;
pub mod environments;
pub mod experiments;
pub mod incoming;
pub mod middleware;
pub mod operations;
pub mod status;

use std::future::Future;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use hrl_proto::v1::agent_service_server::AgentServiceServer;
use hrl_proto::v1::behaviour_service_server::BehaviourServiceServer;
use hrl_proto::v1::environment_service_server::EnvironmentServiceServer;
use hrl_proto::v1::experiment_service_server::ExperimentServiceServer;
use hrl_proto::v1::operation_service_server::OperationServiceServer;
use tokio::net::TcpListener;
use tonic::server::NamedService as _;
use tonic::transport::Server;
use tonic_health::ServingStatus;

use crate::batches::BatchManager;
use crate::config::ServerConfig;
use crate::env_pool::{EnvPool, self_check};
use crate::error::ServerError;
use crate::jobs::JobManager;
use crate::libraries::Libraries;
use crate::store::{ArtefactStorage, DATABASE_FILE, LocalDirStorage, Store, verify_artefacts};
use agents::AgentsService;
use behaviours::Behaviours;
use environments::Environments;
use experiments::Experiments;
use operations::Operations;

/// Full gRPC name of the environment service, as grpc.health.v1 reports it.
pub const ENVIRONMENT_SERVICE: &str = <EnvironmentServiceServer<Environments>>::NAME;
/// Full gRPC name of the behaviour-library service.
pub const BEHAVIOUR_SERVICE: &str = <BehaviourServiceServer<Behaviours>>::NAME;
/// Full gRPC name of the long-running operation service.
pub const OPERATION_SERVICE: &str = <OperationServiceServer<Operations>>::NAME;
/// Full gRPC name of the experiment (batch) service.
pub const EXPERIMENT_SERVICE: &str = <ExperimentServiceServer<Experiments>>::NAME;

/// Full gRPC name of the agent service.
pub const AGENT_SERVICE: &str = <AgentServiceServer<AgentsService>>::NAME;

/// Every name grpc.health.v1 reports on ("" is the whole server).
const HEALTH_NAMES: [&str; 6] = [
    "",
    ENVIRONMENT_SERVICE,
    BEHAVIOUR_SERVICE,
    OPERATION_SERVICE,
    EXPERIMENT_SERVICE,
    AGENT_SERVICE,
];

/// Runs blocking work (SQLite, file hashing) on tokio's blocking pool, off the RPC workers.
pub async fn blocking<T, F>(f: F) -> Result<T, ServerError>
where
    F: FnOnce() -> Result<T, ServerError> + Send + 'static,
    T: Send + 'static,
{
    tokio::task::spawn_blocking(f).await.map_err(|e| {
        ServerError::io(
            "a blocking task failed",
            std::io::Error::other(e.to_string()),
        )
    })?
}

/// The durable parts of a server: the store, artefact storage (verified), the job manager
/// (interrupted operations resumed) and the libraries.
struct Durable {
    store: Arc<Store>,
    storage: Arc<dyn ArtefactStorage>,
    jobs: Arc<JobManager>,
    libraries: Arc<Libraries>,
    batches: Arc<BatchManager>,
}

/// The largest EnvironmentService request: what a StepEnvironment of
/// `limits.max_actions_per_step` actions needs (an action of 8 doubles is about 70 bytes on the
/// wire), at least 1 MiB (a maze or 1024 walls take far less), at most
/// `server.max_message_bytes`. Decoding a request costs several times its size in memory (a
/// 16 MiB list of empty wall boxes took 700 MB), so no call gets more room than it can use.
pub fn environment_request_bytes(config: &ServerConfig) -> usize {
    let per_action = 128_usize.saturating_mul(config.limits.max_actions_per_step);
    per_action.max(1 << 20).min(config.server.max_message_bytes)
}

/// Opens `<data_dir>/hrl.sqlite`, verifies every artefact (quarantining bad ones) and starts
/// the job workers, which resume interrupted operations. Blocking.
fn open_durable(config: &ServerConfig) -> Result<Durable, ServerError> {
    let data_dir = &config.server.data_dir;
    let store = Arc::new(Store::open(&data_dir.join(DATABASE_FILE))?);
    let storage: Arc<dyn ArtefactStorage> = Arc::new(LocalDirStorage::new(data_dir)?);
    verify_artefacts(&store, storage.as_ref())?;
    crate::agents::import_libraries(&store, storage.as_ref(), &config.libraries.import_dirs)?;
    let jobs = Arc::new(JobManager::start(
        &config.jobs,
        Arc::clone(&store),
        Arc::clone(&storage),
        data_dir,
    )?);
    let libraries = Arc::new(Libraries::new(
        Arc::clone(&store),
        Arc::clone(&storage),
        config.jobs.max_evaluations,
        config.limits.max_evaluation_steps,
    ));
    // Batch workers requeue runs a crash left RUNNING (batches.on_restart).
    let batches = Arc::new(BatchManager::start(
        &config.batches,
        &config.limits,
        Arc::clone(&store),
        Arc::clone(&libraries),
    )?);
    Ok(Durable {
        store: Arc::clone(&store),
        storage,
        jobs,
        libraries,
        batches,
    })
}

/// Serves every service on `listener` until `shutdown` resolves (or the start-up self check
/// fails), then lets in-flight calls finish for up to `server.shutdown_grace_secs` and stops
/// every environment worker.
///
/// Before serving, the store is opened and migrated, artefacts are verified and the job
/// workers start (resuming interrupted operations). Health reports NOT_SERVING for "" and
/// every hrl.v1 service until the self check (build and step one Ant) has passed, SERVING
/// after, and NOT_SERVING again once shutdown begins. On the way out the job workers stop
/// after their current chunk, checkpointing it.
pub async fn serve<F>(
    config: ServerConfig,
    listener: TcpListener,
    shutdown: F,
) -> Result<(), ServerError>
where
    F: Future<Output = ()> + Send + 'static,
{
    let data_dir = &config.server.data_dir;
    tokio::fs::create_dir_all(data_dir)
        .await
        .map_err(|e| ServerError::io(format!("creating data dir {}", data_dir.display()), e))?;

    // Everything that can fail on bad settings is checked before the job workers start.
    let token = crate::auth::resolve(&config.auth)?;
    let tls = crate::tls::server_tls(&config.tls)?;
    let metrics_listener = crate::metrics::bind(&config.metrics).await?;
    // Keep-alive pings make a live client's connection send something (the ping's ack)
    // well within the idle timeout, however long its calls and its pauses between them.
    let server_builder = crate::tls::apply(
        Server::builder().http2_keepalive_interval(config.server.idle_timeout().map(|t| t / 3)),
        tls,
    )?;
    let durable = {
        let config = config.clone();
        blocking(move || open_durable(&config)).await?
    };
    {
        // `hrl_jobs{state}` counts the operations the manager knows, at every scrape.
        let jobs = Arc::downgrade(&durable.jobs);
        crate::metrics::set_jobs_source(move || {
            let ops = jobs.upgrade()?.list().ok()?;
            use crate::operation::OpState;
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
    }
    {
        // `hrl_batch_runs{state}`: one grouped count query per scrape.
        let batches = Arc::downgrade(&durable.batches);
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
    let pool = Arc::new(EnvPool::new(config.limits.max_environments));
    let (reporter, health) = tonic_health::server::health_reporter();
    for name in HEALTH_NAMES {
        reporter
            .set_service_status(name, ServingStatus::NotServing)
            .await;
    }
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(hrl_proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let startup = |e: tonic_reflection::server::Error| {
        ServerError::Startup(format!("building the reflection service: {e}"))
    };
    let reflection_v1 = reflection().build_v1().map_err(startup)?;
    let reflection_v1alpha = reflection().build_v1alpha().map_err(startup)?;
    let max = config.server.max_message_bytes;
    let environments = EnvironmentServiceServer::new(Environments::new(
        Arc::clone(&pool),
        config.limits.clone(),
        max,
    ))
    .max_decoding_message_size(environment_request_bytes(&config))
    .max_encoding_message_size(max);
    // `stopping` flips once: on the shutdown signal or when the self check fails.
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let behaviour_service = BehaviourServiceServer::new(Behaviours::new(
        Arc::clone(&durable.jobs),
        Arc::clone(&durable.libraries),
        config.limits.clone(),
    ))
    .max_decoding_message_size(max)
    .max_encoding_message_size(max);
    let agents = Arc::new(crate::agents::Agents::new(
        Arc::clone(&durable.store),
        Arc::clone(&durable.storage),
        Arc::clone(&durable.libraries),
        Arc::clone(&pool),
        Arc::clone(&durable.jobs),
        config.agents.clone(),
    ));
    {
        let agents = Arc::clone(&agents);
        blocking(move || agents.restart_dynamics()).await?;
    }
    agents.restart_explorations().await?;
    let agent_service = AgentServiceServer::new(AgentsService::new(agents, config.limits.clone()))
        .max_decoding_message_size(max)
        .max_encoding_message_size(max);
    let operation_service =
        OperationServiceServer::new(Operations::new(Arc::clone(&durable.jobs), stop_rx.clone()))
            .max_decoding_message_size(max)
            .max_encoding_message_size(max);

    let experiment_service = ExperimentServiceServer::new(Experiments::new(
        Arc::clone(&durable.batches),
        stop_rx.clone(),
    ))
    .max_decoding_message_size(max)
    .max_encoding_message_size(max);
    let _metrics = metrics_listener.map(|l| crate::metrics::spawn(l, stop_rx.clone()));
    let router = server_builder
        .trace_fn(|req| tracing::info_span!("rpc", method = %req.uri().path()))
        .layer(middleware::RpcLayer::new(token, max))
        .add_service(health)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(environments)
        .add_service(behaviour_service)
        .add_service(operation_service)
        .add_service(experiment_service)
        .add_service(agent_service);
    let failure: Arc<Mutex<Option<ServerError>>> = Arc::new(Mutex::new(None));
    let ready = {
        let (reporter, failure, stop_tx) =
            (reporter.clone(), Arc::clone(&failure), stop_tx.clone());
        tokio::spawn(async move {
            let result = tokio::task::spawn_blocking(self_check)
                .await
                .unwrap_or_else(|e| Err(ServerError::Startup(format!("self check panicked: {e}"))));
            match result {
                Ok(()) => {
                    for name in HEALTH_NAMES {
                        reporter
                            .set_service_status(name, ServingStatus::Serving)
                            .await;
                    }
                    tracing::info!("ready: health reports SERVING");
                }
                Err(e) => {
                    tracing::error!(error = %e, "self check failed; stopping");
                    *failure.lock().unwrap_or_else(PoisonError::into_inner) = Some(e);
                    let _ = stop_tx.send(true);
                }
            }
        })
    };
    let watcher = {
        let mut stop_rx = stop_rx.clone();
        let (jobs, batches) = (Arc::clone(&durable.jobs), Arc::clone(&durable.batches));
        tokio::spawn(async move {
            tokio::select! {
                () = shutdown => {}
                _ = stop_rx.wait_for(|s| *s) => {}
            }
            for name in HEALTH_NAMES {
                reporter
                    .set_service_status(name, ServingStatus::NotServing)
                    .await;
            }
            tracing::info!("shutting down");
            let _ = stop_tx.send(true);
            // Training and batch runs are not in-flight calls: they stop (checkpointed or
            // requeued) during the grace period instead of after it.
            jobs.begin_shutdown();
            batches.begin_shutdown();
        })
    };

    let stopping = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    let limits = incoming::ConnectionLimits {
        max_connections: config.server.max_connections,
        idle_timeout: config.server.idle_timeout(),
    };
    let incoming = incoming::incoming(listener, limits);
    let graceful = router.serve_with_incoming_shutdown(incoming, stopping(stop_rx.clone()));
    let grace = Duration::from_secs(config.server.shutdown_grace_secs);
    let deadline = async move {
        stopping(stop_rx).await;
        tokio::time::sleep(grace).await;
    };
    let served = tokio::select! {
        r = graceful => r.map_err(ServerError::from),
        () = deadline => {
            tracing::warn!(grace_secs = grace.as_secs(), "in-flight calls did not finish in time; stopping anyway");
            Ok(())
        }
    };
    ready.abort();
    watcher.abort();
    let stop_pool = Arc::clone(&pool);
    if let Err(e) = tokio::task::spawn_blocking(move || stop_pool.shutdown()).await {
        tracing::error!(error = %e, "stopping environment workers panicked");
    }
    let jobs = Arc::clone(&durable.jobs);
    if let Err(e) = tokio::task::spawn_blocking(move || jobs.shutdown()).await {
        tracing::error!(error = %e, "stopping job workers panicked");
    }
    let batches = Arc::clone(&durable.batches);
    if let Err(e) = tokio::task::spawn_blocking(move || batches.shutdown()).await {
        tracing::error!(error = %e, "stopping batch workers panicked");
    }
    if let Some(e) = failure
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .take()
    {
        return Err(e);
    }
    served
}
