//! The gRPC surface: services, conversion, status mapping, and the serve loop.

pub mod convert;
pub mod environments;
pub mod status;

use std::future::Future;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use hrl_proto::v1::environment_service_server::EnvironmentServiceServer;
use tokio::net::TcpListener;
use tonic::server::NamedService as _;
use tonic::transport::Server;
use tonic::transport::server::TcpIncoming;
use tonic_health::ServingStatus;

use crate::config::ServerConfig;
use crate::env_pool::{EnvPool, self_check};
use crate::error::ServerError;
use environments::Environments;

/// Full gRPC name of the environment service, as grpc.health.v1 reports it.
pub const ENVIRONMENT_SERVICE: &str = <EnvironmentServiceServer<Environments>>::NAME;

/// Serves every service on `listener` until `shutdown` resolves (or the start-up self check
/// fails), then lets in-flight calls finish for up to `server.shutdown_grace_secs` and stops
/// every environment worker.
///
/// Health reports NOT_SERVING for "" and `hrl.v1.EnvironmentService` until the self check
/// (build and step one Ant) has passed, SERVING after, and NOT_SERVING again once shutdown
/// begins.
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

    let pool = Arc::new(EnvPool::new(config.limits.max_environments));
    let (reporter, health) = tonic_health::server::health_reporter();
    for name in ["", ENVIRONMENT_SERVICE] {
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
    .max_decoding_message_size(max)
    .max_encoding_message_size(max);

    let router = Server::builder()
        .trace_fn(|req| tracing::info_span!("rpc", method = %req.uri().path()))
        .add_service(health)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(environments);

    // `stopping` flips once: on the shutdown signal or when the self check fails.
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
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
                    for name in ["", ENVIRONMENT_SERVICE] {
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
        tokio::spawn(async move {
            tokio::select! {
                () = shutdown => {}
                _ = stop_rx.wait_for(|s| *s) => {}
            }
            for name in ["", ENVIRONMENT_SERVICE] {
                reporter
                    .set_service_status(name, ServingStatus::NotServing)
                    .await;
            }
            tracing::info!("shutting down");
            let _ = stop_tx.send(true);
        })
    };

    let stopping = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));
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
    if let Some(e) = failure
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .take()
    {
        return Err(e);
    }
    served
}
