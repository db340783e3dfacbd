//! `hrl.v1.EnvironmentService`: thin handlers (validate → convert → domain → convert back).

use std::collections::HashMap;
use std::pin::Pin;
use std::sync::Arc;

use futures::stream::FuturesUnordered;
use futures::{FutureExt as _, Stream, StreamExt as _};
use hrl_proto::v1 as pb;
use hrl_proto::v1::environment_service_server::EnvironmentService;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use crate::auth::Caller;
use crate::bounds::Limits;
use crate::env_pool::{EnvInfo, EnvPool, StepOptions};
use crate::grpc::convert::environments as convert;
use crate::grpc::convert::frames;
use crate::grpc::middleware;
use crate::owners;

/// The EnvironmentService implementation over an [`EnvPool`].
#[derive(Debug, Clone)]
pub struct Environments {
    pool: Arc<EnvPool>,
    limits: Limits,
    max_message_bytes: usize,
}

impl Environments {
    /// Serves `pool` under `limits`; `max_message_bytes` bounds step responses.
    pub fn new(pool: Arc<EnvPool>, limits: Limits, max_message_bytes: usize) -> Self {
        Self {
            pool,
            limits,
            max_message_bytes,
        }
    }
}

impl Environments {
    /// PERMISSION_DENIED unless `caller` may use environment `id` (NOT_FOUND if none).
    fn check(&self, caller: &Caller, id: &str) -> Result<(), crate::ServerError> {
        owners::check_environment(&self.pool, caller, id)
    }

    fn lease_response(
        &self,
        lease: String,
        environment_ids: Vec<String>,
        kept_ids: Vec<String>,
    ) -> pb::LeaseResponse {
        pb::LeaseResponse {
            lease,
            environment_ids,
            kept_ids,
            idle_secs: self.pool.idle_after().map_or(0, |d| d.as_secs()),
        }
    }
}

/// The stream StepPool returns.
pub type StepPoolStream = Pin<Box<dyn Stream<Item = Result<pb::StepPoolResponse, Status>> + Send>>;

/// One piece of StepPool work on `id`, done.
async fn pool_work(
    pool: Arc<EnvPool>,
    id: String,
    work: convert::PoolWork,
) -> Result<pb::PoolDone, crate::ServerError> {
    let (transition, state) = match work {
        convert::PoolWork::Step(action) => {
            let mut batch = pool.step(&id, vec![action], StepOptions::default()).await?;
            (batch.transitions.pop().map(convert::transition), None)
        }
        convert::PoolWork::Reset { state, seed } => {
            let snap = pool.reset_seeded(&id, state, seed).await?;
            (None, Some(convert::environment_state(snap)))
        }
    };
    Ok(pb::PoolDone {
        id,
        transition,
        state,
    })
}

/// The stream StepStream returns.
pub type StepStream = Pin<Box<dyn Stream<Item = Result<pb::StepStreamResponse, Status>> + Send>>;

#[tonic::async_trait]
impl EnvironmentService for Environments {
    type StepStreamStream = StepStream;
    type StepPoolStream = StepPoolStream;

    #[tracing::instrument(skip_all)]
    async fn step_pool(
        &self,
        request: Request<Streaming<pb::StepPoolRequest>>,
    ) -> Result<Response<StepPoolStream>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let mut inbound = request.into_inner();
        let (pool, limits) = (Arc::clone(&self.pool), self.limits.clone());
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        tokio::spawn(async move {
            // The call holds every environment it has sent work to while it is open.
            let mut holds = HashMap::new();
            let mut running = FuturesUnordered::new();
            let mut open = true;
            while open || !running.is_empty() {
                tokio::select! {
                    // Work beyond limits.max_environments in flight waits: a client that
                    // sends without receiving is slowed, not buffered.
                    message = inbound.next(), if open && running.len() < limits.max_environments => {
                        let Some(Ok(message)) = message else {
                            open = false; // the client closed its side (or went away)
                            continue;
                        };
                        let work = match convert::pool_work(message.work, &limits) {
                            Ok(work) => work,
                            Err(e) => {
                                let _ = tx.send(Err(Status::from(e))).await;
                                return;
                            }
                        };
                        for (id, w) in work {
                            if !holds.contains_key(&id) {
                                match owners::check_environment(&pool, &caller, &id).and_then(|()| pool.hold(&id)) {
                                    Ok(hold) => holds.insert(id.clone(), hold),
                                    Err(e) => {
                                        let _ = tx.send(Err(Status::from(e))).await;
                                        return;
                                    }
                                };
                            }
                            running.push(pool_work(Arc::clone(&pool), id, w));
                        }
                    }
                    Some(first) = running.next(), if !running.is_empty() => {
                        // Everything else already finished goes in the same answer.
                        let mut done = vec![first];
                        while let Some(Some(more)) = running.next().now_or_never() {
                            done.push(more);
                        }
                        let reply = done
                            .into_iter()
                            .collect::<Result<Vec<_>, _>>()
                            .map(|done| pb::StepPoolResponse { done })
                            .map_err(Status::from);
                        let failed = reply.is_err();
                        if tx.send(reply).await.is_err() || failed {
                            return;
                        }
                    }
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    #[tracing::instrument(skip_all, fields(env = %request.get_ref().id, camera = %request.get_ref().camera))]
    async fn render_environment(
        &self,
        request: Request<pb::RenderEnvironmentRequest>,
    ) -> Result<Response<pb::Frame>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let id = convert::env_id(&req.id)?;
        self.check(&caller, id)?;
        let (frame_request, format, overlay) = frames::frame_request(&req, &self.limits)?;
        let camera = frame_request.camera.clone();
        let (frame, episode_steps) = self.pool.render(id, frame_request, overlay).await?;
        Ok(Response::new(frames::frame(
            frame,
            format,
            &camera,
            episode_steps,
        )?))
    }

    #[tracing::instrument(skip_all, fields(n = request.get_ref().steps.len()))]
    async fn step_environments(
        &self,
        request: Request<pb::StepEnvironmentsRequest>,
    ) -> Result<Response<pb::StepEnvironmentsResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let steps = convert::vector_steps(&req.steps, &self.limits)?;
        // Every environment exists and is the caller's, or nothing steps.
        for (id, _) in &steps {
            self.pool.info(id)?;
            self.check(&caller, id)?;
        }
        let options = StepOptions {
            include_raw: req.include_raw,
            ..StepOptions::default()
        };
        let batches = futures::future::try_join_all(steps.into_iter().map(|(id, action)| {
            let options = options.clone();
            async move { self.pool.step(&id, vec![action], options).await }
        }))
        .await?;
        let transitions = batches
            .into_iter()
            .filter_map(|mut b| b.transitions.pop().map(convert::transition))
            .collect();
        Ok(Response::new(pb::StepEnvironmentsResponse { transitions }))
    }

    #[tracing::instrument(skip_all)]
    async fn step_stream(
        &self,
        request: Request<Streaming<pb::StepStreamRequest>>,
    ) -> Result<Response<StepStream>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let mut inbound = request.into_inner();
        let (pool, limits) = (Arc::clone(&self.pool), self.limits.clone());
        // One response in flight at a time is all a single-step loop needs; a reader that
        // stops reading stops the stepping.
        let (tx, rx) = tokio::sync::mpsc::channel(1);
        tokio::spawn(async move {
            let mut id: Option<String> = None;
            // The stream holds its environment while it is open (limits.environment_idle_secs).
            let mut hold = None;
            while let Some(message) = inbound.next().await {
                let Ok(message) = message else {
                    break; // the client went away
                };
                let reply = async {
                    let env = match &id {
                        None => convert::env_id(&message.id)?.to_owned(),
                        Some(env) if message.id.is_empty() || message.id == *env => env.clone(),
                        Some(env) => {
                            return Err(crate::ServerError::invalid(
                                "id",
                                format!(
                                    "this stream steps '{env}'; open another stream for '{}'",
                                    message.id
                                ),
                            ));
                        }
                    };
                    if hold.is_none() {
                        owners::check_environment(&pool, &caller, &env)?;
                        hold = Some(pool.hold(&env)?);
                    }
                    id = Some(env.clone());
                    let action = message.action.unwrap_or_default();
                    let actions = convert::actions(&[action], &limits)?;
                    let render = frames::frame_every(message.render.as_ref(), &limits)?;
                    let options = StepOptions {
                        include_raw: message.include_raw,
                        last_only: false,
                        frames: render.as_ref().map(|(f, _)| f.clone()),
                    };
                    let mut batch = pool.step(&env, actions, options).await?;
                    let episode_steps = batch.counters.episode_steps;
                    let transition = batch.transitions.pop().map(convert::transition);
                    let frame =
                        frames::frames(std::mem::take(&mut batch.frames), render.as_ref())?.pop();
                    Ok(pb::StepStreamResponse {
                        transition,
                        episode_steps,
                        frame,
                    })
                }
                .await
                .map_err(Status::from);
                let failed = reply.is_err();
                if tx.send(reply).await.is_err() || failed {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }
    #[tracing::instrument(skip_all)]
    async fn create_environment(
        &self,
        request: Request<pb::CreateEnvironmentRequest>,
    ) -> Result<Response<pb::Environment>, Status> {
        let created_by = middleware::client_ip(&request);
        let caller = crate::grpc::middleware::caller(&request);
        let owner = (!caller.name.is_empty()).then_some(caller.name);
        let spec = convert::create_request(request.into_inner(), &self.limits, created_by, owner)?;
        let summary = self.pool.create(spec).await?;
        Ok(Response::new(convert::environment(&summary)))
    }

    #[tracing::instrument(skip_all, fields(env = ?request.get_ref().id))]
    async fn reset_environment(
        &self,
        request: Request<pb::ResetEnvironmentRequest>,
    ) -> Result<Response<pb::EnvironmentState>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let id = convert::env_id(&req.id)?;
        self.check(&caller, id)?;
        let state = convert::reset_state(req.qpos, req.qvel)?;
        let snap = self.pool.reset_seeded(id, state, req.seed).await?;
        Ok(Response::new(convert::environment_state(snap)))
    }

    #[tracing::instrument(skip_all, fields(env = ?request.get_ref().id, n = request.get_ref().actions.len()))]
    async fn step_environment(
        &self,
        request: Request<pb::StepEnvironmentRequest>,
    ) -> Result<Response<pb::StepEnvironmentResponse>, Status> {
        // The worker stops between actions at the client's deadline (or when this call is
        // dropped), so an abandoned huge batch does not keep the environment busy.
        let deadline = middleware::deadline(&request);
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let id = convert::env_id(&req.id)?;
        self.check(&caller, id)?;
        // Whole batch validated before any step runs.
        let actions = convert::actions(&req.actions, &self.limits)?;
        let render = frames::frame_every(req.render.as_ref(), &self.limits)?;
        if let Some((every, _)) = &render {
            frames::check_frames_fit(every, actions.len(), self.max_message_bytes)?;
        }
        let options = StepOptions {
            include_raw: req.include_raw,
            last_only: req.last_only,
            frames: render.as_ref().map(|(f, _)| f.clone()),
        };
        let info = self.pool.info(id)?;
        // Frames may take a quarter of the answer (check_frames_fit); transitions the rest.
        let for_transitions = if render.is_some() {
            self.max_message_bytes - self.max_message_bytes / 4
        } else {
            self.max_message_bytes
        };
        convert::check_response_size(&info.layout, actions.len(), &options, for_transitions)?;
        let mut batch = self.pool.step_until(id, actions, options, deadline).await?;
        let frames = frames::frames(std::mem::take(&mut batch.frames), render.as_ref())?;
        let mut response = convert::step_response(batch);
        response.frames = frames;
        Ok(Response::new(response))
    }

    #[tracing::instrument(skip_all, fields(env = ?request.get_ref().id))]
    async fn get_environment_state(
        &self,
        request: Request<pb::GetEnvironmentStateRequest>,
    ) -> Result<Response<pb::EnvironmentState>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let id = convert::env_id(&req.id)?;
        self.check(&caller, id)?;
        let snap = self.pool.state(id).await?;
        Ok(Response::new(convert::environment_state(snap)))
    }

    #[tracing::instrument(skip_all)]
    async fn list_environments(
        &self,
        request: Request<pb::ListEnvironmentsRequest>,
    ) -> Result<Response<pb::ListEnvironmentsResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let lease = request.into_inner().lease;
        let environments = self
            .pool
            .list()
            .iter()
            .filter(|s| owners::may_use(&caller, s.info.owner.as_deref()))
            .filter(|s| lease.is_empty() || s.info.lease.as_deref() == Some(lease.as_str()))
            .map(convert::environment)
            .collect();
        Ok(Response::new(pb::ListEnvironmentsResponse { environments }))
    }

    #[tracing::instrument(skip_all, fields(lease = %request.get_ref().lease))]
    async fn renew_lease(
        &self,
        request: Request<pb::LeaseRequest>,
    ) -> Result<Response<pb::LeaseResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let lease = convert::lease(&request.into_inner().lease)?;
        let mine = |i: &EnvInfo| owners::may_use(&caller, i.owner.as_deref());
        let environment_ids = self.pool.renew_lease(&lease, &mine)?;
        Ok(Response::new(self.lease_response(
            lease,
            environment_ids,
            Vec::new(),
        )))
    }

    #[tracing::instrument(skip_all, fields(lease = %request.get_ref().lease))]
    async fn release_lease(
        &self,
        request: Request<pb::LeaseRequest>,
    ) -> Result<Response<pb::LeaseResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let lease = convert::lease(&request.into_inner().lease)?;
        let mine = |i: &EnvInfo| owners::may_use(&caller, i.owner.as_deref());
        let (deleted, kept) = self.pool.release_lease(&lease, &mine).await;
        Ok(Response::new(self.lease_response(lease, deleted, kept)))
    }

    #[tracing::instrument(skip_all, fields(env = ?request.get_ref().id))]
    async fn delete_environment(
        &self,
        request: Request<pb::DeleteEnvironmentRequest>,
    ) -> Result<Response<pb::DeleteEnvironmentResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let id = convert::env_id(&req.id)?;
        self.check(&caller, id)?;
        self.pool.delete(id).await?;
        Ok(Response::new(pb::DeleteEnvironmentResponse {}))
    }

    #[tracing::instrument(skip_all)]
    async fn list_arenas(
        &self,
        _request: Request<pb::ListArenasRequest>,
    ) -> Result<Response<pb::ListArenasResponse>, Status> {
        let arenas = convert::builtin_arenas()?;
        Ok(Response::new(pb::ListArenasResponse { arenas }))
    }
}
