//! `hrl.v1.AgentService`: thin handlers (validate → convert → domain → convert back) over
//! [`crate::agents::Agents`], and the conversions they need.

use std::pin::Pin;
use std::sync::Arc;

use futures::Stream;
use hrl_agent::{EdgeState, GraphCounts, GridGraph, NodeId, NodeState};
use hrl_proto::v1 as pb;
use hrl_proto::v1::agent_service_server::AgentService;
use tonic::{Request, Response, Status};

use crate::agents::{
    AgentView, Agents, GraphView, MAX_GOAL_COORD, NavEvent, NavigateParams, dynamics_config,
    graph_config,
};
use crate::auth::Caller;
use crate::bounds::Limits;
use crate::env_pool::EnvPool;
use crate::error::ServerError;
use crate::grpc::convert::environments::MAX_ID_BYTES;
use crate::grpc::convert::{self, operations, videos};
use crate::owners::{self, Owners, Resource};
use crate::paging;
use crate::runtime::blocking;
use crate::videos::VideoFilter;

/// The AgentService implementation.
#[derive(Debug, Clone)]
pub struct AgentsService {
    agents: Arc<Agents>,
    owners: Arc<Owners>,
    pool: Arc<EnvPool>,
    limits: Limits,
}

impl AgentsService {
    /// Serves `agents` for their `owners` (environments from `pool`); configs in requests are
    /// held to `limits`.
    pub fn new(
        agents: Arc<Agents>,
        owners: Arc<Owners>,
        pool: Arc<EnvPool>,
        limits: Limits,
    ) -> Self {
        Self {
            agents,
            owners,
            pool,
            limits,
        }
    }

    /// PERMISSION_DENIED unless `caller` may use environment `id`.
    fn check_env(&self, caller: &Caller, id: &str) -> Result<(), ServerError> {
        owners::check_environment(&self.pool, caller, id)
    }

    /// PERMISSION_DENIED unless `caller` may use the agent or batch a video is of.
    fn check_video(
        &self,
        caller: &Caller,
        video: &crate::videos::VideoView,
    ) -> Result<(), ServerError> {
        let subject = &video.meta.subject;
        match (&subject.batch_id, subject.agent_id.as_str()) {
            (Some(batch), _) => self.owners.check(caller, Resource::Batch, batch),
            (None, "") => Ok(()),
            (None, agent) => self.owners.check(caller, Resource::Agent, agent),
        }
    }
}

/// Checks an id field of a request: present, printable, not huge.
pub fn id_field<'a>(field: &str, id: &'a str, what: &str) -> Result<&'a str, ServerError> {
    if id.is_empty() {
        return Err(ServerError::invalid(
            field,
            format!("is empty; pass {what}"),
        ));
    }
    if id.len() > MAX_ID_BYTES || id.chars().any(char::is_control) {
        return Err(ServerError::invalid(
            field,
            format!("is not an id (at most {MAX_ID_BYTES} printable bytes); pass {what}"),
        ));
    }
    Ok(id)
}

const AGENT_ID: &str = "an agent id (ag-...) from CreateAgent or ListAgents";
const LIBRARY_ID: &str = "a library id (lib-... or an imported name) from ListLibraries";
const VIDEO_ID: &str = "a video id (vid-...) from ListVideos";
/// Bytes of MP4 per DownloadVideo message.
const VIDEO_CHUNK_BYTES: usize = 1 << 20;
const ENV_ID: &str = "an environment id (env-...) from CreateEnvironment";

/// A goal coordinate: finite and within the arena limit.
pub fn goal_coord(field: &str, v: f64) -> Result<f64, ServerError> {
    if !v.is_finite() {
        return Err(ServerError::invalid(
            field,
            format!("is {v}; send a finite coordinate in metres"),
        ));
    }
    if v.abs() > MAX_GOAL_COORD {
        return Err(ServerError::invalid(
            field,
            format!("is {v}; coordinates are at most {MAX_GOAL_COORD} m from the origin"),
        ));
    }
    Ok(v)
}

/// A step count: 0 → `default`, above `max` → RESOURCE_EXHAUSTED naming `key`.
pub fn steps(field: &str, v: u64, default: u64, max: u64, key: &str) -> Result<u64, ServerError> {
    let n = if v == 0 { default } else { v };
    if n > max {
        return Err(ServerError::LimitExceeded {
            message: format!(
                "{field} is {n}, the limit is {max} ({key}); ask for fewer steps or raise it"
            ),
        });
    }
    Ok(n)
}

fn counts(c: &GraphCounts) -> pb::GraphCounts {
    pb::GraphCounts {
        nodes: c.nodes as u64,
        visited: c.visited as u64,
        edges: c.edges as u64,
        feasible: c.feasible as u64,
        blocked: c.blocked as u64,
        unknown: c.unknown() as u64,
    }
}

/// The Agent message of a view.
pub fn agent(v: &AgentView) -> pb::Agent {
    let r = &v.record;
    pb::Agent {
        // Filled in by the handlers, which know the owners.
        owner: String::new(),
        id: r.id.clone(),
        library_id: r.library_id.clone(),
        env_id: r.env_id.clone(),
        env_live: v.env_live,
        arena: r.arena_name.clone(),
        gear: r.gear,
        graph_config_json: serde_json::to_string(&r.graph_config).unwrap_or_default(),
        counts: Some(counts(&r.counts)),
        explore_steps: r.explore_steps,
        navigate_steps: r.navigate_steps,
        falls: r.falls,
        x: r.position[0],
        y: r.position[1],
        busy_with: v.busy_with.clone().unwrap_or_default(),
        create_time: Some(convert::timestamp(r.created_ms)),
        update_time: Some(convert::timestamp(r.updated_ms)),
    }
}

fn node(g: &GridGraph, n: NodeId) -> pb::GraphNode {
    let p = g.position(n);
    let state = match g.node_state(n) {
        Ok(NodeState::Visited) => pb::NodeState::Visited,
        Ok(NodeState::Unknown) => pb::NodeState::Unknown,
        Err(_) => pb::NodeState::Unspecified,
    };
    pb::GraphNode {
        ix: u32::try_from(n.ix).unwrap_or(u32::MAX),
        iy: u32::try_from(n.iy).unwrap_or(u32::MAX),
        x: p[0],
        y: p[1],
        state: state as i32,
    }
}

/// The Graph message of a view.
pub fn graph(v: &GraphView) -> pb::Graph {
    let g = &v.graph;
    let origin = g.origin();
    let spacing = g.spacing();
    let shape = g.shape();
    let edges = g
        .known_edges()
        .into_iter()
        .map(|e| pb::GraphEdge {
            a: Some(node(g, e.a)),
            b: Some(node(g, e.b)),
            state: match e.state {
                EdgeState::Unknown => pb::EdgeState::Unknown,
                EdgeState::Feasible => pb::EdgeState::Feasible,
                EdgeState::Blocked => pb::EdgeState::Blocked,
            } as i32,
        })
        .collect();
    pb::Graph {
        agent_id: v.agent.record.id.clone(),
        origin_x: origin[0],
        origin_y: origin[1],
        spacing_x: spacing[0],
        spacing_y: spacing[1],
        columns: u32::try_from(shape[0]).unwrap_or(u32::MAX),
        rows: u32::try_from(shape[1]).unwrap_or(u32::MAX),
        counts: Some(counts(&g.counts())),
        nodes: g.visited_nodes().into_iter().map(|n| node(g, n)).collect(),
        edges,
        x: v.position[0],
        y: v.position[1],
        position_node: Some(node(g, g.nearest_node(v.position))),
        graph_json: g.to_json().unwrap_or_default(),
        svg: v.svg.clone(),
    }
}

fn pair(v: &[f64]) -> (f64, f64) {
    (
        v.first().copied().unwrap_or(0.0),
        v.get(1).copied().unwrap_or(0.0),
    )
}

/// The wire form of one navigation event.
pub fn nav_event(e: NavEvent) -> pb::NavigateEvent {
    let event = match e {
        NavEvent::Step(s) => {
            let r = s.record;
            let (x, y) = pair(&r.position);
            let (pdx, pdy) = pair(&r.predicted_displacement);
            let (dx, dy) = pair(&r.displacement);
            pb::navigate_event::Event::Step(pb::NavigationStep {
                step: r.step,
                x,
                y,
                behaviour: u32::try_from(r.behaviour).unwrap_or(u32::MAX),
                behaviour_name: s.behaviour_name,
                predicted_dx: pdx,
                predicted_dy: pdy,
                dx,
                dy,
                fell: r.fell,
                distance: r.distance,
            })
        }
        NavEvent::Done(s) => pb::navigate_event::Event::Result(pb::NavigationResult {
            status: s.status.to_owned(),
            reached: s.reached,
            steps: s.steps,
            falls: s.falls,
            final_distance: s.final_distance,
            final_x: s.final_position[0],
            final_y: s.final_position[1],
            goal_x: s.goal[0],
            goal_y: s.goal[1],
            plans: s.plans,
            blocked_edges: s.blocked_edges,
            svg: s.svg,
            video: s.video.as_ref().map(videos::video),
        }),
    };
    pb::NavigateEvent { event: Some(event) }
}

/// The stream DownloadVideo returns.
pub type DownloadVideoStream = Pin<Box<dyn Stream<Item = Result<pb::VideoChunk, Status>> + Send>>;

/// The stream Navigate returns.
pub type NavigateStream = Pin<Box<dyn Stream<Item = Result<pb::NavigateEvent, Status>> + Send>>;

#[tonic::async_trait]
impl AgentService for AgentsService {
    #[tracing::instrument(skip_all, fields(library = ?request.get_ref().library_id))]
    async fn train_dynamics(
        &self,
        request: Request<pb::TrainDynamicsRequest>,
    ) -> Result<Response<pb::Operation>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let lib = id_field("library_id", &req.library_id, LIBRARY_ID)?.to_owned();
        let cfg = dynamics_config(&req.config_json)?;
        self.limits.check_dynamics("config_json", &cfg)?;
        let (agents, owners) = (Arc::clone(&self.agents), Arc::clone(&self.owners));
        let record = blocking(move || {
            owners.check(&caller, Resource::Library, &lib)?;
            let record = agents.train_dynamics(&lib, cfg)?;
            owners.record(&caller, Resource::Operation, &record.id)?;
            Ok(record)
        })
        .await?;
        Ok(Response::new(operations::operation(&record)))
    }

    #[tracing::instrument(skip_all, fields(library = ?request.get_ref().library_id, env = ?request.get_ref().env_id))]
    async fn create_agent(
        &self,
        request: Request<pb::CreateAgentRequest>,
    ) -> Result<Response<pb::Agent>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let lib = id_field("library_id", &req.library_id, LIBRARY_ID)?.to_owned();
        let env = id_field("env_id", &req.env_id, ENV_ID)?.to_owned();
        let cfg = graph_config(&req.graph_config_json)?;
        self.limits.check_graph("graph_config_json", &cfg)?;
        self.check_env(&caller, &env)?;
        let (agents, owners) = (Arc::clone(&self.agents), Arc::clone(&self.owners));
        let (view, owner) = blocking(move || {
            owners.check(&caller, Resource::Library, &lib)?;
            let view = agents.create(&lib, &env, cfg)?;
            owners.record(&caller, Resource::Agent, &view.record.id)?;
            Ok((view, caller.name))
        })
        .await?;
        Ok(Response::new(pb::Agent {
            owner,
            ..agent(&view)
        }))
    }

    #[tracing::instrument(skip_all, fields(agent = ?request.get_ref().id))]
    async fn get_agent(
        &self,
        request: Request<pb::GetAgentRequest>,
    ) -> Result<Response<pb::Agent>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = id_field("id", &request.get_ref().id, AGENT_ID)?.to_owned();
        let (agents, owners) = (Arc::clone(&self.agents), Arc::clone(&self.owners));
        let (view, owner) = blocking(move || {
            owners.check(&caller, Resource::Agent, &id)?;
            Ok((agents.get(&id)?, owners.owner(Resource::Agent, &id)?))
        })
        .await?;
        Ok(Response::new(pb::Agent {
            owner: owner.unwrap_or_default(),
            ..agent(&view)
        }))
    }

    #[tracing::instrument(skip_all)]
    async fn list_agents(
        &self,
        request: Request<pb::ListAgentsRequest>,
    ) -> Result<Response<pb::ListAgentsResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let (agents, owners) = (Arc::clone(&self.agents), Arc::clone(&self.owners));
        let (views, owned) =
            blocking(move || Ok((agents.list()?, owners.all(Resource::Agent, &[])?))).await?;
        // Only the caller's, a page at a time.
        let views: Vec<AgentView> = views
            .into_iter()
            .filter(|v| owners::may_use(&caller, owned.get(&v.record.id).map(String::as_str)))
            .collect();
        let (agents, next_page_token) = paging::page(
            &views,
            |v| (v.record.created_ms, v.record.id.as_str()),
            req.page_size,
            &req.page_token,
            |v| pb::Agent {
                owner: owned.get(&v.record.id).cloned().unwrap_or_default(),
                ..agent(v)
            },
        )?;
        Ok(Response::new(pb::ListAgentsResponse {
            agents,
            next_page_token,
        }))
    }

    #[tracing::instrument(skip_all, fields(agent = ?request.get_ref().id))]
    async fn delete_agent(
        &self,
        request: Request<pb::DeleteAgentRequest>,
    ) -> Result<Response<pb::DeleteAgentResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = id_field("id", &request.get_ref().id, AGENT_ID)?.to_owned();
        let (agents, owners) = (Arc::clone(&self.agents), Arc::clone(&self.owners));
        blocking(move || {
            owners.check(&caller, Resource::Agent, &id)?;
            agents.delete(&id)?;
            owners.forget(Resource::Agent, &id)
        })
        .await?;
        Ok(Response::new(pb::DeleteAgentResponse {}))
    }

    #[tracing::instrument(skip_all, fields(agent = ?request.get_ref().agent_id, env = ?request.get_ref().env_id))]
    async fn attach_environment(
        &self,
        request: Request<pb::AttachEnvironmentRequest>,
    ) -> Result<Response<pb::Agent>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let id = id_field("agent_id", &req.agent_id, AGENT_ID)?.to_owned();
        let env = id_field("env_id", &req.env_id, ENV_ID)?.to_owned();
        self.check_env(&caller, &env)?;
        let (agents, owners) = (Arc::clone(&self.agents), Arc::clone(&self.owners));
        let view = blocking(move || {
            owners.check(&caller, Resource::Agent, &id)?;
            agents.attach(&id, &env)
        })
        .await?;
        Ok(Response::new(agent(&view)))
    }

    #[tracing::instrument(skip_all, fields(agent = ?request.get_ref().agent_id, budget = request.get_ref().budget))]
    async fn explore(
        &self,
        request: Request<pb::ExploreRequest>,
    ) -> Result<Response<pb::Operation>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let id = id_field("agent_id", &req.agent_id, AGENT_ID)?.to_owned();
        let cfg = self.agents.config();
        let budget = steps(
            "budget",
            req.budget,
            cfg.default_explore_budget,
            cfg.max_explore_budget,
            "agents.max_explore_budget",
        )?;
        let video = videos::video_spec(req.video.as_ref(), &self.limits)?;
        let (agents, owners) = (Arc::clone(&self.agents), Arc::clone(&self.owners));
        let record = blocking(move || {
            owners.check(&caller, Resource::Agent, &id)?;
            let record = agents.explore(&id, budget, video)?;
            owners.record(&caller, Resource::Operation, &record.id)?;
            Ok(record)
        })
        .await?;
        Ok(Response::new(operations::operation(&record)))
    }

    #[tracing::instrument(skip_all, fields(agent = ?request.get_ref().agent_id))]
    async fn get_graph(
        &self,
        request: Request<pb::GetGraphRequest>,
    ) -> Result<Response<pb::Graph>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = id_field("agent_id", &request.get_ref().agent_id, AGENT_ID)?.to_owned();
        let owners = Arc::clone(&self.owners);
        let checked = id.clone();
        blocking(move || owners.check(&caller, Resource::Agent, &checked)).await?;
        let view = self.agents.graph(&id).await?;
        Ok(Response::new(graph(&view)))
    }

    type NavigateStream = NavigateStream;

    #[tracing::instrument(skip_all, fields(agent = ?request.get_ref().agent_id))]
    async fn navigate(
        &self,
        request: Request<pb::NavigateRequest>,
    ) -> Result<Response<Self::NavigateStream>, Status> {
        // The work stops at the client's deadline (and when the stream is dropped).
        let deadline = crate::grpc::middleware::deadline(&request);
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let id = id_field("agent_id", &req.agent_id, AGENT_ID)?.to_owned();
        let goal = [
            goal_coord("goal_x", req.goal_x)?,
            goal_coord("goal_y", req.goal_y)?,
        ];
        let cfg = self.agents.config();
        let max_steps = steps(
            "max_steps",
            req.max_steps,
            cfg.default_navigate_steps,
            cfg.max_navigate_steps,
            "agents.max_navigate_steps",
        )?;
        let params = NavigateParams {
            goal,
            max_steps,
            direct: req.direct,
            deadline,
            video: videos::video_spec(req.video.as_ref(), &self.limits)?,
        };
        let (agents, owners) = (Arc::clone(&self.agents), Arc::clone(&self.owners));
        let rx = blocking(move || {
            owners.check(&caller, Resource::Agent, &id)?;
            agents.navigate(&id, params)
        })
        .await?;
        // Dropping the stream (caller gone) drops `rx`, which stops the work at its next step.
        let stream = futures::stream::unfold(rx, |mut rx| async move {
            let event = rx.recv().await?;
            Some((event.map(nav_event).map_err(Status::from), rx))
        });
        Ok(Response::new(Box::pin(stream)))
    }

    #[tracing::instrument(skip_all, fields(agent = ?request.get_ref().agent_id))]
    async fn list_videos(
        &self,
        request: Request<pb::ListVideosRequest>,
    ) -> Result<Response<pb::ListVideosResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let filter = |field: &str, v: String, what: &str| -> Result<Option<String>, ServerError> {
            if v.is_empty() {
                return Ok(None);
            }
            id_field(field, &v, what)?;
            Ok(Some(v))
        };
        let agent = filter("agent_id", req.agent_id, AGENT_ID)?;
        let op = filter("operation_id", req.operation_id, "an operation id (op-...)")?;
        let batch = filter("batch_id", req.batch_id, "a batch id (batch-...)")?;
        let agents = Arc::clone(&self.agents);
        let list = blocking(move || {
            agents.videos().list(VideoFilter {
                agent: agent.as_deref(),
                operation: op.as_deref(),
                batch: batch.as_deref(),
            })
        })
        .await?;
        let list: Vec<_> = list
            .into_iter()
            .filter(|v| self.check_video(&caller, v).is_ok())
            .collect();
        let (videos, next_page_token) = paging::page(
            &list,
            |v| (v.record.created_ms, v.record.id.as_str()),
            req.page_size,
            &req.page_token,
            videos::video,
        )?;
        Ok(Response::new(pb::ListVideosResponse {
            videos,
            next_page_token,
        }))
    }

    type DownloadVideoStream = DownloadVideoStream;

    #[tracing::instrument(skip_all, fields(video = ?request.get_ref().id))]
    async fn download_video(
        &self,
        request: Request<pb::DownloadVideoRequest>,
    ) -> Result<Response<Self::DownloadVideoStream>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = id_field("id", &request.get_ref().id, VIDEO_ID)?.to_owned();
        let (agents, this) = (Arc::clone(&self.agents), self.clone());
        let (view, bytes) = blocking(move || {
            this.check_video(&caller, &agents.videos().get(&id)?)?;
            agents.videos().file(&id)
        })
        .await?;
        let first = pb::VideoChunk {
            video: Some(videos::video(&view)),
            data: Vec::new(),
        };
        let chunks: Vec<pb::VideoChunk> = std::iter::once(first)
            .chain(bytes.chunks(VIDEO_CHUNK_BYTES).map(|c| pb::VideoChunk {
                video: None,
                data: c.to_vec(),
            }))
            .collect();
        Ok(Response::new(Box::pin(futures::stream::iter(
            chunks.into_iter().map(Ok),
        ))))
    }

    #[tracing::instrument(skip_all, fields(video = ?request.get_ref().id))]
    async fn delete_video(
        &self,
        request: Request<pb::DeleteVideoRequest>,
    ) -> Result<Response<pb::DeleteVideoResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = id_field("id", &request.get_ref().id, VIDEO_ID)?.to_owned();
        let (agents, this) = (Arc::clone(&self.agents), self.clone());
        blocking(move || {
            this.check_video(&caller, &agents.videos().get(&id)?)?;
            agents.videos().delete(&id)
        })
        .await?;
        Ok(Response::new(pb::DeleteVideoResponse {}))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn request_checks_name_the_field() {
        let e = goal_coord("goal_x", f64::NAN).err().map(|e| e.to_string());
        assert!(
            e.as_deref()
                .is_some_and(|m| m.starts_with("goal_x: is NaN")),
            "{e:?}"
        );
        assert!(goal_coord("goal_y", 1e9).is_err());
        assert_eq!(goal_coord("goal_y", -3.5).ok(), Some(-3.5));
        let e = id_field("agent_id", "", AGENT_ID)
            .err()
            .map(|e| e.to_string());
        assert!(
            e.as_deref()
                .is_some_and(|m| m.starts_with("agent_id: is empty")),
            "{e:?}"
        );
        assert_eq!(steps("budget", 0, 7, 10, "k").ok(), Some(7));
        assert!(matches!(
            steps("budget", 11, 7, 10, "agents.max_explore_budget"),
            Err(ServerError::LimitExceeded { message }) if message.contains("agents.max_explore_budget")
        ));
    }
}
