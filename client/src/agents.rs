//! `hrl.v1.AgentService` calls of [`Client`] and [`BlockingClient`]: dynamics training, agents,
//! exploration, graphs and navigation.

use hrl_proto::v1 as pb;

use crate::blocking::BlockingClient;
use crate::client::{Client, all_pages};
use crate::error::ClientError;

/// What a finished navigation stream held: every step, then the result.
#[derive(Debug, Clone, PartialEq)]
pub struct Navigation {
    /// The steps, in order.
    pub steps: Vec<pb::NavigationStep>,
    /// The final message.
    pub result: pb::NavigationResult,
}

impl Client {
    /// Starts training the dynamics models of a library (`config_json` "" for the defaults);
    /// returns the QUEUED operation.
    pub async fn train_dynamics(
        &self,
        library_id: &str,
        config_json: &str,
    ) -> Result<pb::Operation, ClientError> {
        let request = pb::TrainDynamicsRequest {
            library_id: library_id.to_owned(),
            config_json: config_json.to_owned(),
        };
        Ok(self
            .agents
            .clone()
            .train_dynamics(request)
            .await?
            .into_inner())
    }

    /// Creates an agent on a library (with dynamics) and a live environment
    /// (`graph_config_json` "" for the paper's graph).
    pub async fn create_agent(
        &self,
        library_id: &str,
        env_id: &str,
        graph_config_json: &str,
    ) -> Result<pb::Agent, ClientError> {
        let request = pb::CreateAgentRequest {
            library_id: library_id.to_owned(),
            env_id: env_id.to_owned(),
            graph_config_json: graph_config_json.to_owned(),
        };
        Ok(self
            .agents
            .clone()
            .create_agent(request)
            .await?
            .into_inner())
    }

    /// One agent.
    pub async fn get_agent(&self, id: &str) -> Result<pb::Agent, ClientError> {
        let request = pb::GetAgentRequest { id: id.to_owned() };
        Ok(self.agents.clone().get_agent(request).await?.into_inner())
    }

    /// Every agent the caller may use, oldest first (all pages).
    pub async fn list_agents(&self) -> Result<Vec<pb::Agent>, ClientError> {
        all_pages(|page_token| {
            let mut stub = self.agents.clone();
            async move {
                let page = stub
                    .list_agents(pb::ListAgentsRequest {
                        page_size: 0,
                        page_token,
                    })
                    .await?
                    .into_inner();
                Ok((page.agents, page.next_page_token))
            }
        })
        .await
    }

    /// Deletes an agent (record and graph).
    pub async fn delete_agent(&self, id: &str) -> Result<(), ClientError> {
        let request = pb::DeleteAgentRequest { id: id.to_owned() };
        self.agents.clone().delete_agent(request).await?;
        Ok(())
    }

    /// Points an agent at another live environment of its arena and gear (its graph is kept).
    pub async fn attach_environment(
        &self,
        agent_id: &str,
        env_id: &str,
    ) -> Result<pb::Agent, ClientError> {
        let request = pb::AttachEnvironmentRequest {
            agent_id: agent_id.to_owned(),
            env_id: env_id.to_owned(),
        };
        Ok(self
            .agents
            .clone()
            .attach_environment(request)
            .await?
            .into_inner())
    }

    /// Starts an exploration of at most `budget` steps (0: the server's default); returns the
    /// operation (follow it with [`Client::wait_operation`]).
    pub async fn explore(&self, agent_id: &str, budget: u64) -> Result<pb::Operation, ClientError> {
        self.explore_with(pb::ExploreRequest {
            agent_id: agent_id.to_owned(),
            budget,
            video: None,
        })
        .await
    }

    /// Starts an exploration as `request` says (with a video, say).
    pub async fn explore_with(
        &self,
        request: pb::ExploreRequest,
    ) -> Result<pb::Operation, ClientError> {
        Ok(self.agents.clone().explore(request).await?.into_inner())
    }

    /// Videos recorded of explorations, navigations and batch runs, oldest first: of
    /// `agent_id`, of `operation_id` and of `batch_id` when not empty.
    pub async fn list_videos(
        &self,
        agent_id: &str,
        operation_id: &str,
        batch_id: &str,
    ) -> Result<Vec<pb::Video>, ClientError> {
        all_pages(|page_token| {
            let mut stub = self.agents.clone();
            let request = pb::ListVideosRequest {
                agent_id: agent_id.to_owned(),
                operation_id: operation_id.to_owned(),
                batch_id: batch_id.to_owned(),
                page_size: 0,
                page_token,
            };
            async move {
                let page = stub.list_videos(request).await?.into_inner();
                Ok((page.videos, page.next_page_token))
            }
        })
        .await
    }

    /// Downloads video `id` into `path` (a temp file beside it, renamed when the bytes match
    /// the video's sha256) and returns its record.
    pub async fn download_video(
        &self,
        id: &str,
        path: &std::path::Path,
    ) -> Result<pb::Video, ClientError> {
        let request = pb::DownloadVideoRequest { id: id.to_owned() };
        let mut stream = self
            .agents
            .clone()
            .download_video(request)
            .await?
            .into_inner();
        let mut video = None;
        let mut bytes = Vec::new();
        while let Some(chunk) = stream.message().await? {
            if chunk.video.is_some() {
                video = chunk.video;
            }
            bytes.extend_from_slice(&chunk.data);
        }
        let video = video.ok_or_else(|| ClientError::Rpc {
            code: tonic::Code::DataLoss,
            message: format!("the download of video {id} carried no record"),
        })?;
        let sha = sha256_hex(&bytes);
        if sha != video.sha256 || bytes.len() as u64 != video.size_bytes {
            return Err(ClientError::Rpc {
                code: tonic::Code::DataLoss,
                message: format!(
                    "video {id} arrived as {} bytes with sha256 {sha}; the server recorded {} \
                     bytes with sha256 {}",
                    bytes.len(),
                    video.size_bytes,
                    video.sha256
                ),
            });
        }
        crate::client::write_atomically(path, &bytes)?;
        Ok(video)
    }

    /// Deletes a video.
    pub async fn delete_video(&self, id: &str) -> Result<(), ClientError> {
        let request = pb::DeleteVideoRequest { id: id.to_owned() };
        self.agents.clone().delete_video(request).await?;
        Ok(())
    }

    /// The agent's graph with an SVG picture.
    pub async fn get_graph(&self, agent_id: &str) -> Result<pb::Graph, ClientError> {
        let request = pb::GetGraphRequest {
            agent_id: agent_id.to_owned(),
        };
        Ok(self.agents.clone().get_graph(request).await?.into_inner())
    }

    /// The raw Navigate stream.
    pub async fn navigate_stream(
        &self,
        request: pb::NavigateRequest,
    ) -> Result<tonic::Streaming<pb::NavigateEvent>, ClientError> {
        Ok(self.agents.clone().navigate(request).await?.into_inner())
    }

    /// Navigates to `request`'s goal, calling `on_step` for every step, and returns all steps
    /// with the result. A stream that ends without a result is an error.
    pub async fn navigate(
        &self,
        request: pb::NavigateRequest,
        mut on_step: impl FnMut(&pb::NavigationStep),
    ) -> Result<Navigation, ClientError> {
        let mut stream = self.navigate_stream(request).await?;
        let mut steps = Vec::new();
        while let Some(event) = stream.message().await? {
            match event.event {
                Some(pb::navigate_event::Event::Step(s)) => {
                    on_step(&s);
                    steps.push(s);
                }
                Some(pb::navigate_event::Event::Result(result)) => {
                    return Ok(Navigation { steps, result });
                }
                None => {}
            }
        }
        Err(ClientError::Rpc {
            code: tonic::Code::Unavailable,
            message: format!(
                "the navigation stream ended after {} steps without a result (is the server \
                 stopping?)",
                steps.len()
            ),
        })
    }
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest as _;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

impl BlockingClient {
    /// See [`Client::train_dynamics`].
    pub fn train_dynamics(
        &self,
        library_id: &str,
        config_json: &str,
    ) -> Result<pb::Operation, ClientError> {
        self.block_on(self.async_client().train_dynamics(library_id, config_json))
    }

    /// See [`Client::create_agent`].
    pub fn create_agent(
        &self,
        library_id: &str,
        env_id: &str,
        graph_config_json: &str,
    ) -> Result<pb::Agent, ClientError> {
        self.block_on(
            self.async_client()
                .create_agent(library_id, env_id, graph_config_json),
        )
    }

    /// See [`Client::get_agent`].
    pub fn get_agent(&self, id: &str) -> Result<pb::Agent, ClientError> {
        self.block_on(self.async_client().get_agent(id))
    }

    /// See [`Client::list_agents`].
    pub fn list_agents(&self) -> Result<Vec<pb::Agent>, ClientError> {
        self.block_on(self.async_client().list_agents())
    }

    /// See [`Client::delete_agent`].
    pub fn delete_agent(&self, id: &str) -> Result<(), ClientError> {
        self.block_on(self.async_client().delete_agent(id))
    }

    /// See [`Client::attach_environment`].
    pub fn attach_environment(
        &self,
        agent_id: &str,
        env_id: &str,
    ) -> Result<pb::Agent, ClientError> {
        self.block_on(self.async_client().attach_environment(agent_id, env_id))
    }

    /// See [`Client::explore`].
    pub fn explore(&self, agent_id: &str, budget: u64) -> Result<pb::Operation, ClientError> {
        self.block_on(self.async_client().explore(agent_id, budget))
    }

    /// See [`Client::explore_with`].
    pub fn explore_with(&self, request: pb::ExploreRequest) -> Result<pb::Operation, ClientError> {
        self.block_on(self.async_client().explore_with(request))
    }

    /// See [`Client::list_videos`].
    pub fn list_videos(
        &self,
        agent_id: &str,
        operation_id: &str,
        batch_id: &str,
    ) -> Result<Vec<pb::Video>, ClientError> {
        self.block_on(
            self.async_client()
                .list_videos(agent_id, operation_id, batch_id),
        )
    }

    /// See [`Client::download_video`].
    pub fn download_video(
        &self,
        id: &str,
        path: &std::path::Path,
    ) -> Result<pb::Video, ClientError> {
        self.block_on(self.async_client().download_video(id, path))
    }

    /// See [`Client::delete_video`].
    pub fn delete_video(&self, id: &str) -> Result<(), ClientError> {
        self.block_on(self.async_client().delete_video(id))
    }

    /// See [`Client::get_graph`].
    pub fn get_graph(&self, agent_id: &str) -> Result<pb::Graph, ClientError> {
        self.block_on(self.async_client().get_graph(agent_id))
    }

    /// See [`Client::navigate`].
    pub fn navigate(
        &self,
        request: pb::NavigateRequest,
        on_step: impl FnMut(&pb::NavigationStep),
    ) -> Result<Navigation, ClientError> {
        self.block_on(self.async_client().navigate(request, on_step))
    }
}
