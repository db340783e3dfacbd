//! A synchronous wrapper for scripts and non-async programs.

use hrl_proto::v1 as pb;
use tonic_health::pb::health_check_response::ServingStatus;

use crate::client::Client;
use crate::error::ClientError;

/// [`Client`] driven by its own one-worker tokio runtime. The worker keeps the HTTP/2
/// connection alive between calls (a current-thread runtime would leave it undriven, so an idle
/// client could not answer the server's shutdown GOAWAY/PING and would hold up its drain).
/// Do not use it from inside an async context (tokio forbids nested `block_on`); use [`Client`] there.
#[derive(Debug)]
pub struct BlockingClient {
    runtime: tokio::runtime::Runtime,
    inner: Client,
}

impl BlockingClient {
    /// Connects to `url` (e.g. `http://127.0.0.1:50051`).
    pub fn connect(url: &str) -> Result<Self, ClientError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .map_err(ClientError::Runtime)?;
        let inner = runtime.block_on(Client::connect(url))?;
        Ok(Self { runtime, inner })
    }

    /// The async client inside (shares the connection).
    pub fn async_client(&self) -> &Client {
        &self.inner
    }

    /// See [`Client::health`].
    pub fn health(&self, service: &str) -> Result<ServingStatus, ClientError> {
        self.runtime.block_on(self.inner.health(service))
    }

    /// See [`Client::create_environment`].
    pub fn create_environment(
        &self,
        request: pb::CreateEnvironmentRequest,
    ) -> Result<pb::Environment, ClientError> {
        self.runtime
            .block_on(self.inner.create_environment(request))
    }

    /// See [`Client::reset_environment`].
    pub fn reset_environment(
        &self,
        id: &str,
        qpos: Vec<f64>,
        qvel: Vec<f64>,
    ) -> Result<pb::EnvironmentState, ClientError> {
        self.runtime
            .block_on(self.inner.reset_environment(id, qpos, qvel))
    }

    /// See [`Client::step_environment`].
    pub fn step_environment(
        &self,
        request: pb::StepEnvironmentRequest,
    ) -> Result<pb::StepEnvironmentResponse, ClientError> {
        self.runtime.block_on(self.inner.step_environment(request))
    }

    /// See [`Client::step`].
    pub fn step(
        &self,
        id: &str,
        actions: Vec<Vec<f64>>,
        include_raw: bool,
        last_only: bool,
    ) -> Result<pb::StepEnvironmentResponse, ClientError> {
        self.runtime
            .block_on(self.inner.step(id, actions, include_raw, last_only))
    }

    /// See [`Client::get_environment_state`].
    pub fn get_environment_state(&self, id: &str) -> Result<pb::EnvironmentState, ClientError> {
        self.runtime.block_on(self.inner.get_environment_state(id))
    }

    /// See [`Client::list_environments`].
    pub fn list_environments(&self) -> Result<Vec<pb::Environment>, ClientError> {
        self.runtime.block_on(self.inner.list_environments())
    }

    /// See [`Client::delete_environment`].
    pub fn delete_environment(&self, id: &str) -> Result<(), ClientError> {
        self.runtime.block_on(self.inner.delete_environment(id))
    }

    /// See [`Client::list_arenas`].
    pub fn list_arenas(&self) -> Result<Vec<pb::BuiltinArena>, ClientError> {
        self.runtime.block_on(self.inner.list_arenas())
    }
}
