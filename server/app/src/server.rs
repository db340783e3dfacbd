//! The composition root: settings checked, the [`Core`] opened, the gRPC layer and the
//! metrics endpoint served over it, and everything drained at the stop.

use std::future::Future;
use std::sync::Arc;

use tokio::net::TcpListener;
use tokio::sync::watch;

use crate::config::ServerConfig;
use crate::core::Core;
use crate::error::ServerError;
use crate::grpc;

/// Serves on `listener` until `shutdown` resolves (or the start-up self check fails), then
/// lets in-flight calls finish for up to `server.shutdown_grace_secs` and stops every worker.
///
/// Before serving, the core is opened (store migrated, artefacts verified, interrupted work
/// resumed; see [`Core::open`]). At the stop, training and batch runs start stopping at once
/// (checkpointed or requeued) while calls drain. `ready` turns true once health reports
/// SERVING.
pub async fn serve_with_ready<F>(
    config: ServerConfig,
    listener: TcpListener,
    shutdown: F,
    ready: watch::Sender<bool>,
) -> Result<(), ServerError>
where
    F: Future<Output = ()> + Send + 'static,
{
    // Everything that can fail on bad settings is checked before any worker starts.
    let security = grpc::Security {
        token: crate::auth::resolve(&config.auth)?,
        tls: crate::tls::server_tls(&config.tls)?,
    };
    let metrics_listener = crate::metrics::bind(&config.metrics).await?;
    let core = Arc::new(Core::open(&config).await?);
    // `stop` flips once: on the shutdown signal or when the self check fails.
    let (stop, stopped) = watch::channel(false);
    let _metrics = metrics_listener.map(|l| crate::metrics::spawn(l, stopped.clone()));
    let signal = {
        let (core, stop, mut stopped) = (Arc::clone(&core), stop.clone(), stopped.clone());
        tokio::spawn(async move {
            tokio::select! {
                () = shutdown => {}
                _ = stopped.wait_for(|s| *s) => {}
            }
            tracing::info!("shutting down");
            let _ = stop.send(true);
            core.begin_shutdown();
        })
    };
    let served = grpc::serve(&core, &config, security, listener, stop, ready).await;
    signal.abort();
    core.shutdown().await;
    served
}

/// [`serve_with_ready`] without the readiness signal.
pub async fn serve<F>(
    config: ServerConfig,
    listener: TcpListener,
    shutdown: F,
) -> Result<(), ServerError>
where
    F: Future<Output = ()> + Send + 'static,
{
    serve_with_ready(config, listener, shutdown, watch::channel(false).0).await
}
