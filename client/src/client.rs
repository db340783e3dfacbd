//! The async client.

use hrl_proto::v1 as pb;
use hrl_proto::v1::agent_service_client::AgentServiceClient;
use hrl_proto::v1::behaviour_service_client::BehaviourServiceClient;
use hrl_proto::v1::environment_service_client::EnvironmentServiceClient;
use hrl_proto::v1::experiment_service_client::ExperimentServiceClient;
use hrl_proto::v1::operation_service_client::OperationServiceClient;
use tonic::transport::Channel;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

use crate::connect::{CallMetadata, ConnectOptions, Transport};
use crate::error::{ClientError, error_chain};

/// Largest message the client sends or accepts. Step responses with raw state for big
/// batches run to megabytes; the server enforces its own (configurable) limit.
pub const MAX_MESSAGE_BYTES: usize = 256 * 1024 * 1024;

/// The gRPC service name the health service reports for environments.
pub const ENVIRONMENT_SERVICE: &str = "hrl.v1.EnvironmentService";

/// An async connection to one hrl-server. Cheap to clone; clones share the connection and may
/// be used concurrently.
#[derive(Debug, Clone)]
pub struct Client {
    url: String,
    envs: EnvironmentServiceClient<Transport>,
    behaviours: BehaviourServiceClient<Transport>,
    operations: OperationServiceClient<Transport>,
    /// ExperimentService; its calls are in `experiments.rs`.
    pub(crate) experiments: ExperimentServiceClient<Transport>,
    /// AgentService; its calls are in `agents.rs`.
    pub(crate) agents: AgentServiceClient<Transport>,
    health: HealthClient<Transport>,
}

/// The upper-case name of an operation's state without its prefix (`SUCCEEDED`, ...).
pub fn operation_state_name(op: &pb::Operation) -> &'static str {
    let name = pb::OperationState::try_from(op.state)
        .unwrap_or(pb::OperationState::Unspecified)
        .as_str_name();
    name.strip_prefix("OPERATION_STATE_").unwrap_or(name)
}

/// Every item of a paged list RPC: `fetch` gets a page token ("" first) and returns a page
/// and the next token ("" after the last page).
pub(crate) async fn all_pages<T, Fut>(
    mut fetch: impl FnMut(String) -> Fut,
) -> Result<Vec<T>, ClientError>
where
    Fut: std::future::Future<Output = Result<(Vec<T>, String), ClientError>>,
{
    let mut all = Vec::new();
    let mut token = String::new();
    loop {
        let (items, next) = fetch(token).await?;
        all.extend(items);
        if next.is_empty() {
            return Ok(all);
        }
        token = next;
    }
}

/// Adds `http://` when the URL has no scheme, so `127.0.0.1:50051` works too.
fn normalise_url(url: &str) -> String {
    if url.contains("://") {
        url.to_owned()
    } else {
        format!("http://{url}")
    }
}

impl Client {
    /// Connects to `url` (e.g. `http://127.0.0.1:50051`) and fails fast with a clear error when
    /// nothing listens there.
    pub async fn connect(url: &str) -> Result<Self, ClientError> {
        Self::connect_with(url, &ConnectOptions::default()).await
    }

    /// Connects with TLS (`https://` URLs), a bearer token and/or a per-call deadline.
    pub async fn connect_with(url: &str, options: &ConnectOptions) -> Result<Self, ClientError> {
        let url = normalise_url(url);
        let metadata = options.call_metadata()?;
        let endpoint = options.endpoint(&url)?;
        let channel = endpoint.connect().await.map_err(|e| ClientError::Connect {
            url: url.clone(),
            message: error_chain(&e),
        })?;
        Ok(Self::from_channel_with(url, channel, metadata))
    }

    /// Wraps an existing channel (for callers that configure TLS, timeouts, etc. themselves).
    pub fn from_channel(url: String, channel: Channel) -> Self {
        Self::from_channel_with(url, channel, CallMetadata::default())
    }

    /// Wraps an existing channel, adding `metadata` (token, deadline) to every call; see
    /// [`ConnectOptions::call_metadata`].
    pub fn from_channel_with(url: String, channel: Channel, metadata: CallMetadata) -> Self {
        let channel = Transport::new(channel, metadata);
        let envs = EnvironmentServiceClient::new(channel.clone())
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
        let behaviours = BehaviourServiceClient::new(channel.clone())
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
        let operations = OperationServiceClient::new(channel.clone())
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
        let experiments = ExperimentServiceClient::new(channel.clone())
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
        let agents = AgentServiceClient::new(channel.clone())
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
        let health = HealthClient::new(channel);
        Self {
            url,
            envs,
            behaviours,
            operations,
            experiments,
            agents,
            health,
        }
    }

    /// The URL this client connected to.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// The raw generated stub, for calls this wrapper does not cover.
    pub fn environments_stub(&self) -> EnvironmentServiceClient<Transport> {
        self.envs.clone()
    }

    /// grpc.health.v1 Check for `service` ("" is the whole server).
    pub async fn health(&self, service: &str) -> Result<ServingStatus, ClientError> {
        let resp = self
            .health
            .clone()
            .check(tonic_health::pb::HealthCheckRequest {
                service: service.to_owned(),
            })
            .await?
            .into_inner();
        Ok(ServingStatus::try_from(resp.status).unwrap_or(ServingStatus::Unknown))
    }

    /// Creates an environment; the server resets it with its seed.
    pub async fn create_environment(
        &self,
        request: pb::CreateEnvironmentRequest,
    ) -> Result<pb::Environment, ClientError> {
        Ok(self
            .envs
            .clone()
            .create_environment(request)
            .await?
            .into_inner())
    }

    /// Resets `id`: seeded random reset when `qpos` and `qvel` are both empty, otherwise to
    /// exactly that state (lengths nq and nv).
    pub async fn reset_environment(
        &self,
        id: &str,
        qpos: Vec<f64>,
        qvel: Vec<f64>,
    ) -> Result<pb::EnvironmentState, ClientError> {
        let request = pb::ResetEnvironmentRequest {
            id: id.to_owned(),
            qpos,
            qvel,
            ..Default::default()
        };
        Ok(self
            .envs
            .clone()
            .reset_environment(request)
            .await?
            .into_inner())
    }

    /// Applies `actions` in order, one environment step each.
    pub async fn step_environment(
        &self,
        request: pb::StepEnvironmentRequest,
    ) -> Result<pb::StepEnvironmentResponse, ClientError> {
        Ok(self
            .envs
            .clone()
            .step_environment(request)
            .await?
            .into_inner())
    }

    /// Convenience form of [`Client::step_environment`] taking plain action vectors.
    pub async fn step(
        &self,
        id: &str,
        actions: Vec<Vec<f64>>,
        include_raw: bool,
        last_only: bool,
    ) -> Result<pb::StepEnvironmentResponse, ClientError> {
        self.step_environment(step_request(id, actions, include_raw, last_only))
            .await
    }

    /// A frame of environment `id`'s current state (RenderEnvironment): `camera` ("" for
    /// Gymnasium's), `width` × `height` pixels (0: 480), as PNG or raw RGB8.
    pub async fn render_environment(
        &self,
        request: pb::RenderEnvironmentRequest,
    ) -> Result<pb::Frame, ClientError> {
        Ok(self
            .envs
            .clone()
            .render_environment(request)
            .await?
            .into_inner())
    }

    /// The current observation and raw state of `id`, without stepping.
    pub async fn get_environment_state(
        &self,
        id: &str,
    ) -> Result<pb::EnvironmentState, ClientError> {
        let request = pb::GetEnvironmentStateRequest { id: id.to_owned() };
        Ok(self
            .envs
            .clone()
            .get_environment_state(request)
            .await?
            .into_inner())
    }

    /// All live environments.
    pub async fn list_environments(&self) -> Result<Vec<pb::Environment>, ClientError> {
        Ok(self
            .envs
            .clone()
            .list_environments(pb::ListEnvironmentsRequest::default())
            .await?
            .into_inner()
            .environments)
    }

    /// Deletes `id` and stops its worker thread.
    pub async fn delete_environment(&self, id: &str) -> Result<(), ClientError> {
        let request = pb::DeleteEnvironmentRequest { id: id.to_owned() };
        self.envs.clone().delete_environment(request).await?;
        Ok(())
    }

    /// The built-in arenas with their maze maps.
    pub async fn list_arenas(&self) -> Result<Vec<pb::BuiltinArena>, ClientError> {
        Ok(self
            .envs
            .clone()
            .list_arenas(pb::ListArenasRequest {})
            .await?
            .into_inner()
            .arenas)
    }

    /// Starts training a behaviour library from a spec (JSON, any subset of the keys of
    /// configs/behaviours-gear150.json); returns the queued operation.
    pub async fn train_library(&self, spec_json: &str) -> Result<pb::Operation, ClientError> {
        let request = pb::TrainLibraryRequest {
            spec_json: spec_json.to_owned(),
        };
        Ok(self
            .behaviours
            .clone()
            .train_library(request)
            .await?
            .into_inner())
    }

    /// Every library the caller may use, oldest first (all pages).
    pub async fn list_libraries(&self) -> Result<Vec<pb::Library>, ClientError> {
        all_pages(|page_token| {
            let mut stub = self.behaviours.clone();
            async move {
                let page = stub
                    .list_libraries(pb::ListLibrariesRequest {
                        page_size: 0,
                        page_token,
                    })
                    .await?
                    .into_inner();
                Ok((page.libraries, page.next_page_token))
            }
        })
        .await
    }

    /// One library with its manifest (learning curves only with `include_curves`).
    pub async fn get_library(
        &self,
        id: &str,
        include_curves: bool,
    ) -> Result<pb::Library, ClientError> {
        let request = pb::GetLibraryRequest {
            id: id.to_owned(),
            include_curves,
        };
        Ok(self
            .behaviours
            .clone()
            .get_library(request)
            .await?
            .into_inner())
    }

    /// Shares a library one owns with every user (`shared`), or keeps it to oneself again.
    pub async fn share_library(&self, id: &str, shared: bool) -> Result<pb::Library, ClientError> {
        let request = pb::ShareLibraryRequest {
            id: id.to_owned(),
            shared,
        };
        Ok(self
            .behaviours
            .clone()
            .share_library(request)
            .await?
            .into_inner())
    }

    /// Deletes a library.
    pub async fn delete_library(&self, id: &str) -> Result<(), ClientError> {
        let request = pb::DeleteLibraryRequest { id: id.to_owned() };
        self.behaviours.clone().delete_library(request).await?;
        Ok(())
    }

    /// Evaluates every behaviour of a library (`rollouts`/`steps` 0: the server's defaults,
    /// 10 and 100).
    pub async fn evaluate_library(
        &self,
        id: &str,
        rollouts: u32,
        steps: u32,
        seed: u64,
    ) -> Result<pb::EvaluateLibraryResponse, ClientError> {
        let request = pb::EvaluateLibraryRequest {
            id: id.to_owned(),
            rollouts,
            steps,
            seed,
        };
        Ok(self
            .behaviours
            .clone()
            .evaluate_library(request)
            .await?
            .into_inner())
    }

    /// One operation (`id` is `op-...` or `operations/op-...`).
    pub async fn get_operation(&self, id: &str) -> Result<pb::Operation, ClientError> {
        let request = pb::GetOperationRequest {
            name: id.to_owned(),
        };
        Ok(self
            .operations
            .clone()
            .get_operation(request)
            .await?
            .into_inner())
    }

    /// Every operation the server has recorded, oldest first (all pages).
    pub async fn list_operations(&self) -> Result<Vec<pb::Operation>, ClientError> {
        all_pages(|page_token| {
            let mut stub = self.operations.clone();
            async move {
                let page = stub
                    .list_operations(pb::ListOperationsRequest {
                        page_size: 0,
                        page_token,
                    })
                    .await?
                    .into_inner();
                Ok((page.operations, page.next_page_token))
            }
        })
        .await
    }

    /// Forgets a finished operation (what it produced stays).
    pub async fn delete_operation(&self, id: &str) -> Result<(), ClientError> {
        let request = pb::DeleteOperationRequest {
            name: id.to_owned(),
        };
        self.operations.clone().delete_operation(request).await?;
        Ok(())
    }

    /// Writes operation `id`'s TensorBoard event files into `dir` (made if missing; each file
    /// through a temp file and a rename); returns their paths.
    pub async fn download_tensorboard(
        &self,
        id: &str,
        dir: &std::path::Path,
    ) -> Result<Vec<std::path::PathBuf>, ClientError> {
        let request = pb::DownloadTensorBoardRequest {
            name: id.to_owned(),
        };
        let mut stream = self
            .operations
            .clone()
            .download_tensor_board(request)
            .await?
            .into_inner();
        let mut files: Vec<(String, Vec<u8>)> = Vec::new();
        while let Some(chunk) = stream.message().await? {
            match files.last_mut() {
                Some((name, bytes)) if *name == chunk.file => bytes.extend_from_slice(&chunk.data),
                _ => files.push((chunk.file, chunk.data)),
            }
        }
        std::fs::create_dir_all(dir).map_err(|e| ClientError::Io {
            context: format!("creating {}", dir.display()),
            source: e,
        })?;
        let mut written = Vec::with_capacity(files.len());
        for (name, bytes) in files {
            // `events...` or `RUN/events...`: the server names files, but a path must not
            // escape `dir`.
            let (run, file) = name.rsplit_once('/').unwrap_or(("", &name));
            let plain = |s: &str| !s.contains(['/', '\\']) && s != "." && s != "..";
            if !file.starts_with("events.out.tfevents.") || !plain(file) || !plain(run) {
                return Err(ClientError::Rpc {
                    code: tonic::Code::DataLoss,
                    message: format!("the server sent an event file named {name:?}"),
                });
            }
            let run_dir = dir.join(run);
            std::fs::create_dir_all(&run_dir).map_err(|e| ClientError::Io {
                context: format!("creating {}", run_dir.display()),
                source: e,
            })?;
            let path = run_dir.join(file);
            write_atomically(&path, &bytes)?;
            written.push(path);
        }
        Ok(written)
    }

    /// Asks an operation to stop; returns it as it is right after the request (a running one
    /// becomes CANCELLED within a training chunk: use [`Client::wait_operation`]).
    pub async fn cancel_operation(&self, id: &str) -> Result<pb::Operation, ClientError> {
        let request = pb::CancelOperationRequest {
            name: id.to_owned(),
        };
        Ok(self
            .operations
            .clone()
            .cancel_operation(request)
            .await?
            .into_inner())
    }

    /// The raw WatchOperation stream: snapshots until one has `done` set.
    pub async fn watch_operation(
        &self,
        id: &str,
    ) -> Result<tonic::Streaming<pb::Operation>, ClientError> {
        let request = pb::WatchOperationRequest {
            name: id.to_owned(),
        };
        Ok(self
            .operations
            .clone()
            .watch_operation(request)
            .await?
            .into_inner())
    }

    /// Watches an operation until it is done, calling `on_update` with every snapshot, and
    /// returns the final one (whatever its state). A stream that ends early (server stopping)
    /// is an error.
    pub async fn wait_operation(
        &self,
        id: &str,
        mut on_update: impl FnMut(&pb::Operation),
    ) -> Result<pb::Operation, ClientError> {
        let mut stream = self.watch_operation(id).await?;
        while let Some(op) = stream.message().await? {
            on_update(&op);
            if op.done {
                return Ok(op);
            }
        }
        Err(ClientError::Rpc {
            code: tonic::Code::Unavailable,
            message: format!(
                "the watch of operation '{id}' ended before it finished (is the server \
                 stopping?); watch it again"
            ),
        })
    }
}

/// A step request from plain action vectors.
pub fn step_request(
    id: &str,
    actions: Vec<Vec<f64>>,
    include_raw: bool,
    last_only: bool,
) -> pb::StepEnvironmentRequest {
    pb::StepEnvironmentRequest {
        id: id.to_owned(),
        actions: actions
            .into_iter()
            .map(|values| pb::Action { values })
            .collect(),
        include_raw,
        last_only,
        render: None,
    }
}

/// An arena spec naming a built-in arena ("free", "cross", ...).
pub fn builtin_arena(name: &str) -> pb::ArenaSpec {
    pb::ArenaSpec {
        kind: Some(pb::arena_spec::Kind::Builtin(name.to_owned())),
    }
}

/// An arena spec from maze-map rows (`scale` and `wall_height` 0 mean the server defaults).
pub fn maze_arena(rows: Vec<String>, scale: f64, wall_height: f64) -> pb::ArenaSpec {
    pb::ArenaSpec {
        kind: Some(pb::arena_spec::Kind::Maze(pb::MazeMap {
            rows,
            scale,
            wall_height,
        })),
    }
}

/// Writes `bytes` to `path` through a temp file in the same directory and a rename.
pub(crate) fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> Result<(), ClientError> {
    let io = |e: std::io::Error| ClientError::Io {
        context: format!("writing {}", path.display()),
        source: e,
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.part-{}", std::process::id()));
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io(e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_without_scheme_get_http() {
        assert_eq!(normalise_url("127.0.0.1:1"), "http://127.0.0.1:1");
        assert_eq!(normalise_url("https://h:1"), "https://h:1");
    }

    #[test]
    fn step_request_keeps_order() {
        let r = step_request("e", vec![vec![1.0], vec![2.0]], true, false);
        assert_eq!(r.actions.len(), 2);
        assert_eq!(r.actions[1].values, vec![2.0]);
        assert!(r.include_raw && !r.last_only);
    }

    #[tokio::test]
    async fn connect_to_nothing_is_a_clear_error() {
        // Bind then drop to get a port nobody listens on.
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map(|a| a.port())
            .unwrap_or(1);
        let err = Client::connect(&format!("http://127.0.0.1:{port}"))
            .await
            .err();
        let msg = err.map(|e| e.to_string()).unwrap_or_default();
        assert!(
            msg.starts_with("cannot connect to http://127.0.0.1:"),
            "{msg}"
        );
    }

    #[tokio::test]
    async fn bad_url_is_invalid_url() {
        let err = Client::connect("http://exa mple:1").await.err();
        assert!(
            matches!(err, Some(ClientError::InvalidUrl { .. })),
            "{err:?}"
        );
    }
}
