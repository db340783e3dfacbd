//! The gRPC surface over the [`Core`]: services, conversion, status mapping, and the serve
//! loop. The only module that knows tonic's server side.

pub mod agents;
pub mod behaviours;
pub mod convert;
pub mod environments;
pub mod experiments;
pub mod incoming;
pub mod middleware;
pub mod operations;
pub mod status;
pub mod watch_stream;

use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use hrl_proto::v1::agent_service_server::AgentServiceServer;
use hrl_proto::v1::behaviour_service_server::BehaviourServiceServer;
use hrl_proto::v1::environment_service_server::EnvironmentServiceServer;
use hrl_proto::v1::experiment_service_server::ExperimentServiceServer;
use hrl_proto::v1::operation_service_server::OperationServiceServer;
use tokio::net::TcpListener;
use tokio::sync::watch;
use tonic::server::NamedService as _;
use tonic::transport::{Server, ServerTlsConfig};
use tonic_health::ServingStatus;

use crate::auth::Credentials;
use crate::config::ServerConfig;
use crate::core::Core;
use crate::env_pool::self_check;
use crate::error::ServerError;
use crate::runtime::blocking;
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

/// The largest EnvironmentService request: what a StepEnvironment of
/// `limits.max_actions_per_step` actions needs (an action of 8 doubles is about 70 bytes on the
/// wire), at least 1 MiB (a maze or 1024 walls take far less), at most
/// `server.max_message_bytes`. Decoding a request costs several times its size in memory (a
/// 16 MiB list of empty wall boxes took 700 MB), so no call gets more room than it can use.
pub fn environment_request_bytes(config: &ServerConfig) -> usize {
    let per_action = 128_usize.saturating_mul(config.limits.max_actions_per_step);
    per_action.max(1 << 20).min(config.server.max_message_bytes)
}

/// What secures the gRPC listener: the bearer token and TLS (both optional).
#[derive(Debug, Default)]
pub struct Security {
    /// The bearer tokens a call must carry one of (`auth`), and whose each is.
    pub token: Option<Credentials>,
    /// TLS settings (`tls`).
    pub tls: Option<ServerTlsConfig>,
}

/// Largest header block (all of a request's headers, HPACK-decoded) a client may send.
const MAX_HEADER_LIST_BYTES: u32 = 16 * 1024;

/// Serves every service over `core` on `listener` until `stop` turns true, then lets
/// in-flight calls finish for up to `server.shutdown_grace_secs`.
///
/// Health reports NOT_SERVING for "" and every hrl.v1 service until the self check (build and
/// step one Ant) has passed, SERVING after (and `ready` turns true), and NOT_SERVING again
/// once the stop begins. A failed self check flips `stop` itself and is returned as the
/// error.
pub async fn serve(
    core: &Arc<Core>,
    config: &ServerConfig,
    security: Security,
    listener: TcpListener,
    stop: watch::Sender<bool>,
    ready: watch::Sender<bool>,
) -> Result<(), ServerError> {
    // Keep-alive pings (at a third of the idle timeout) find dead peers; they are not calls,
    // so they do not keep an idle connection open (incoming.rs).
    //
    // Each HTTP/2 stream the server accepts costs memory until it ends, before any
    // authentication, so streams per connection are capped (`server.max_streams_per_connection`),
    // as is each request's header block: 16 KiB, grpc-go's and grpc-java's default, far above
    // what gRPC metadata and a bearer token need.
    let server_builder = crate::tls::apply(
        Server::builder()
            .http2_keepalive_interval(config.server.idle_timeout().map(|t| t / 3))
            .max_concurrent_streams(config.server.max_streams_per_connection)
            .http2_max_header_list_size(MAX_HEADER_LIST_BYTES),
        security.tls,
    )?;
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
    // Streams that outlive a stop (watches) end when `draining` turns true, after health has
    // said NOT_SERVING.
    let (draining_tx, draining) = watch::channel(false);
    let max = config.server.max_message_bytes;
    let environments = EnvironmentServiceServer::new(Environments::new(
        Arc::clone(&core.pool),
        config.limits.clone(),
        max,
    ))
    .max_decoding_message_size(environment_request_bytes(config))
    .max_encoding_message_size(max);
    let behaviour_service = BehaviourServiceServer::new(Behaviours::new(
        Arc::clone(&core.jobs),
        Arc::clone(&core.libraries),
        Arc::clone(&core.owners),
        config.limits.clone(),
    ))
    .max_decoding_message_size(max)
    .max_encoding_message_size(max);
    let agent_service = AgentServiceServer::new(AgentsService::new(
        Arc::clone(&core.agents),
        Arc::clone(&core.owners),
        Arc::clone(&core.pool),
        config.limits.clone(),
    ))
    .max_decoding_message_size(max)
    .max_encoding_message_size(max);
    let operation_service = OperationServiceServer::new(Operations::new(
        Arc::clone(&core.jobs),
        Arc::clone(&core.batches),
        Arc::clone(&core.owners),
        draining.clone(),
    ))
    .max_decoding_message_size(max)
    .max_encoding_message_size(max);
    let experiment_service = ExperimentServiceServer::new(Experiments::new(
        Arc::clone(&core.batches),
        Arc::clone(&core.owners),
        draining.clone(),
    ))
    .max_decoding_message_size(max)
    .max_encoding_message_size(max);
    let router = server_builder
        .trace_fn(|req| tracing::info_span!("rpc", method = %req.uri().path()))
        .layer(middleware::RpcLayer::new(security.token, max))
        .add_service(health)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(environments)
        .add_service(behaviour_service)
        .add_service(operation_service)
        .add_service(experiment_service)
        .add_service(agent_service);
    let failure: Arc<Mutex<Option<ServerError>>> = Arc::new(Mutex::new(None));
    let self_checked = {
        let (reporter, failure, stop) = (reporter.clone(), Arc::clone(&failure), stop.clone());
        tokio::spawn(async move {
            let result = blocking(self_check).await;
            match result {
                Ok(()) => {
                    for name in HEALTH_NAMES {
                        reporter
                            .set_service_status(name, ServingStatus::Serving)
                            .await;
                    }
                    tracing::info!("ready: health reports SERVING");
                    let _ = ready.send(true);
                }
                Err(e) => {
                    tracing::error!(error = %e, "self check failed; stopping");
                    *failure.lock().unwrap_or_else(PoisonError::into_inner) = Some(e);
                    let _ = stop.send(true);
                }
            }
        })
    };
    let unhealthy = {
        let mut stop = stop.subscribe();
        tokio::spawn(async move {
            let _ = stop.wait_for(|s| *s).await;
            for name in HEALTH_NAMES {
                reporter
                    .set_service_status(name, ServingStatus::NotServing)
                    .await;
            }
            let _ = draining_tx.send(true);
        })
    };
    let drained = |mut rx: watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    let limits = incoming::ConnectionLimits {
        max_connections: config.server.max_connections,
        max_connections_per_peer: config.server.max_connections_per_peer,
        idle_timeout: config.server.idle_timeout(),
    };
    let incoming = incoming::incoming(listener, limits);
    let graceful = router.serve_with_incoming_shutdown(incoming, drained(draining.clone()));
    let grace = Duration::from_secs(config.server.shutdown_grace_secs);
    let deadline = async move {
        drained(draining).await;
        tokio::time::sleep(grace).await;
    };
    let served = tokio::select! {
        r = graceful => r.map_err(ServerError::from),
        () = deadline => {
            tracing::warn!(grace_secs = grace.as_secs(), "in-flight calls did not finish in time; stopping anyway");
            Ok(())
        }
    };
    self_checked.abort();
    unhealthy.abort();
    if let Some(e) = failure
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .take()
    {
        return Err(e);
    }
    served
}
