//! `hrl-server`: the gRPC service that hosts MuJoCo Ant environments and trains the agent.
//!
//! - [`bounds`] — request fields that size memory, time or loops, checked against the limits.
//! - [`config`] — layered configuration (embedded default, file, `HRL__*` env vars, flags).
//! - [`telemetry`] — logging.
//! - [`env_pool`] — live environments, one worker thread each; physics never runs on tokio.
//! - [`store`] — SQLite records (operations, artefacts) and artefact files with checksums.
//! - [`operation`] — long-running operations as recorded.
//! - [`jobs`] — the job manager: training on worker threads, checkpoints, resume on restart.
//! - [`libraries`] — behaviour libraries: list, inspect, delete, evaluate.
//! - [`batches`] — experiment batches: task runs on worker threads, results in SQLite.
//! - [`paging`] — page tokens of the list RPCs.
//! - [`runtime`] — the one way off the async runtime ([`runtime::blocking`]).
//! - [`agents`] — agents: dynamics training, library import, exploration, navigation.
//! - [`tracked`] — operations run outside the training queue (dynamics, exploration).
//! - [`workers`] — the one worker pool: named threads over a FIFO queue.
//! - [`core`] — the domain ([`core::Core`]: store, environments, jobs, libraries, batches,
//!   agents), opened and shut down outside the gRPC layer.
//! - [`grpc`] — services, proto <-> domain conversion, `Status` from errors; [`serve`] puts
//!   the core and the services together (the composition root).
//! - [`auth`], [`tls`], [`metrics`] — bearer tokens, TLS, the Prometheus endpoint.
//! - [`ServerHandle`] — an in-process server on a background task, for tests and benchmarks.

pub mod agents;
pub mod auth;
pub mod batches;
pub mod bounds;
pub mod config;
pub mod core;
pub mod env_pool;
pub mod error;
pub mod grpc;
pub mod jobs;
pub mod libraries;
pub mod metrics;
pub mod operation;
pub mod owners;
pub mod paging;
pub mod runtime;
mod server;
pub mod slurm_training;
pub mod store;
pub mod telemetry;
pub mod tensorboard;
pub mod tls;
pub mod tracked;
pub mod videos;
pub mod workers;

use std::net::SocketAddr;

use tokio::net::TcpListener;

pub use config::ServerConfig;
pub use error::ServerError;
pub use grpc::{
    AGENT_SERVICE, BEHAVIOUR_SERVICE, ENVIRONMENT_SERVICE, EXPERIMENT_SERVICE, OPERATION_SERVICE,
};
pub use server::{serve, serve_with_ready};

/// Binds the configured listen address (`HOST:PORT`, port 0 for any free port).
pub async fn bind(listen: &str) -> Result<TcpListener, ServerError> {
    TcpListener::bind(listen)
        .await
        .map_err(|e| ServerError::io(format!("listening on {listen} (server.listen)"), e))
}

/// The address a listener is bound to.
pub fn local_addr(listener: &TcpListener) -> Result<SocketAddr, ServerError> {
    listener
        .local_addr()
        .map_err(|e| ServerError::io("reading the bound address", e))
}

/// Resolves on SIGINT (Ctrl-C) or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::error!(error = %e, "cannot listen for SIGINT");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::error!(error = %e, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => tracing::info!("received SIGINT"),
        () = term => tracing::info!("received SIGTERM"),
    }
}

/// A server running on a background tokio task of the current runtime.
#[derive(Debug)]
pub struct ServerHandle {
    addr: SocketAddr,
    ready: tokio::sync::watch::Receiver<bool>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<Result<(), ServerError>>,
}

impl ServerHandle {
    /// Binds `config.server.listen` and starts serving in the background.
    pub async fn spawn(config: ServerConfig) -> Result<Self, ServerError> {
        let listener = bind(&config.server.listen).await?;
        let addr = local_addr(&listener)?;
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let (ready_tx, ready) = tokio::sync::watch::channel(false);
        let task = tokio::spawn(serve_with_ready(
            config,
            listener,
            async move {
                let _ = rx.await;
            },
            ready_tx,
        ));
        Ok(Self {
            addr,
            ready,
            stop: Some(tx),
            task,
        })
    }

    /// Waits until health reports SERVING (the self check passed); an error if the server
    /// stopped first.
    pub async fn ready(&mut self) -> Result<(), ServerError> {
        if self.ready.wait_for(|r| *r).await.is_ok() {
            return Ok(());
        }
        Err(ServerError::Startup(
            "the server stopped before it was ready".to_owned(),
        ))
    }

    /// The bound address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// `http://ADDR`, for clients.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Stops the server gracefully and waits until every worker has stopped.
    pub async fn shutdown(mut self) -> Result<(), ServerError> {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        match (&mut self.task).await {
            Ok(r) => r,
            Err(e) => Err(ServerError::Startup(format!("server task failed: {e}"))),
        }
    }
}
