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
        Self::connect_with(url, &crate::ConnectOptions::default())
    }

    /// Connects with TLS, a bearer token and/or a per-call deadline (see
    /// [`Client::connect_with`]).
    pub fn connect_with(url: &str, options: &crate::ConnectOptions) -> Result<Self, ClientError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .map_err(ClientError::Runtime)?;
        let inner = runtime.block_on(Client::connect_with(url, options))?;
        Ok(Self { runtime, inner })
    }

    /// The async client inside (shares the connection).
    pub fn async_client(&self) -> &Client {
        &self.inner
    }

    /// Runs `f` to completion on this client's runtime (for the calls in other modules).
    pub(crate) fn block_on<F: std::future::Future>(&self, f: F) -> F::Output {
        self.runtime.block_on(f)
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

    /// See [`Client::render_environment`].
    pub fn render_environment(
        &self,
        request: pb::RenderEnvironmentRequest,
    ) -> Result<pb::Frame, ClientError> {
        self.runtime
            .block_on(self.inner.render_environment(request))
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

    /// See [`Client::train_library`].
    pub fn train_library(&self, spec_json: &str) -> Result<pb::Operation, ClientError> {
        self.runtime.block_on(self.inner.train_library(spec_json))
    }

    /// See [`Client::list_libraries`].
    pub fn list_libraries(&self) -> Result<Vec<pb::Library>, ClientError> {
        self.runtime.block_on(self.inner.list_libraries())
    }

    /// See [`Client::get_library`].
    pub fn get_library(&self, id: &str, include_curves: bool) -> Result<pb::Library, ClientError> {
        self.runtime
            .block_on(self.inner.get_library(id, include_curves))
    }

    /// See [`Client::delete_library`].
    pub fn delete_library(&self, id: &str) -> Result<(), ClientError> {
        self.runtime.block_on(self.inner.delete_library(id))
    }

    /// See [`Client::evaluate_library`].
    pub fn evaluate_library(
        &self,
        id: &str,
        rollouts: u32,
        steps: u32,
        seed: u64,
    ) -> Result<pb::EvaluateLibraryResponse, ClientError> {
        self.runtime
            .block_on(self.inner.evaluate_library(id, rollouts, steps, seed))
    }

    /// See [`Client::get_operation`].
    pub fn get_operation(&self, id: &str) -> Result<pb::Operation, ClientError> {
        self.runtime.block_on(self.inner.get_operation(id))
    }

    /// See [`Client::list_operations`].
    pub fn list_operations(&self) -> Result<Vec<pb::Operation>, ClientError> {
        self.runtime.block_on(self.inner.list_operations())
    }

    /// See [`Client::delete_operation`].
    pub fn delete_operation(&self, id: &str) -> Result<(), ClientError> {
        self.runtime.block_on(self.inner.delete_operation(id))
    }

    /// See [`Client::download_tensorboard`].
    pub fn download_tensorboard(
        &self,
        id: &str,
        dir: &std::path::Path,
    ) -> Result<Vec<std::path::PathBuf>, ClientError> {
        self.runtime
            .block_on(self.inner.download_tensorboard(id, dir))
    }

    /// See [`Client::cancel_operation`].
    pub fn cancel_operation(&self, id: &str) -> Result<pb::Operation, ClientError> {
        self.runtime.block_on(self.inner.cancel_operation(id))
    }

    /// See [`Client::wait_operation`]: blocks until the operation is done.
    pub fn wait_operation(
        &self,
        id: &str,
        on_update: impl FnMut(&pb::Operation),
    ) -> Result<pb::Operation, ClientError> {
        self.runtime
            .block_on(self.inner.wait_operation(id, on_update))
    }
}
