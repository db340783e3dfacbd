//! `hrl.v1.BehaviourService`: thin handlers (validate → convert → domain → convert back).

use std::sync::Arc;

use hrl_proto::v1 as pb;
use hrl_proto::v1::behaviour_service_server::BehaviourService;
use tonic::{Request, Response, Status};

use crate::bounds::Limits;
use crate::grpc::convert::operations as convert;
use crate::jobs::JobManager;
use crate::libraries::Libraries;
use crate::runtime::blocking;

/// The BehaviourService implementation.
#[derive(Debug, Clone)]
pub struct Behaviours {
    jobs: Arc<JobManager>,
    libraries: Arc<Libraries>,
    limits: Limits,
}

impl Behaviours {
    /// Trains through `jobs`, serves libraries from `libraries`; specs are held to `limits`.
    pub fn new(jobs: Arc<JobManager>, libraries: Arc<Libraries>, limits: Limits) -> Self {
        Self {
            jobs,
            libraries,
            limits,
        }
    }
}

#[tonic::async_trait]
impl BehaviourService for Behaviours {
    #[tracing::instrument(skip_all)]
    async fn train_library(
        &self,
        request: Request<pb::TrainLibraryRequest>,
    ) -> Result<Response<pb::Operation>, Status> {
        let spec_json = request.into_inner().spec_json;
        self.limits.check_spec_size("spec_json", &spec_json)?;
        let spec = convert::library_spec(&spec_json)?;
        self.limits.check_library(&spec)?;
        let spec_json = self.limits.canonical_spec("spec_json", &spec_json)?;
        let jobs = Arc::clone(&self.jobs);
        let record = blocking(move || jobs.submit_training(spec, spec_json)).await?;
        Ok(Response::new(convert::operation(&record)))
    }

    #[tracing::instrument(skip_all)]
    async fn list_libraries(
        &self,
        _request: Request<pb::ListLibrariesRequest>,
    ) -> Result<Response<pb::ListLibrariesResponse>, Status> {
        let libs = Arc::clone(&self.libraries);
        let records = blocking(move || libs.list()).await?;
        let libraries = records.iter().map(|r| convert::library(r, None)).collect();
        Ok(Response::new(pb::ListLibrariesResponse { libraries }))
    }

    #[tracing::instrument(skip_all, fields(library = ?request.get_ref().id))]
    async fn get_library(
        &self,
        request: Request<pb::GetLibraryRequest>,
    ) -> Result<Response<pb::Library>, Status> {
        let req = request.into_inner();
        let id = convert::library_id(&req.id)?.to_owned();
        let libs = Arc::clone(&self.libraries);
        let (record, manifest) = blocking(move || libs.get(&id, req.include_curves)).await?;
        Ok(Response::new(convert::library(&record, manifest)))
    }

    #[tracing::instrument(skip_all, fields(library = ?request.get_ref().id))]
    async fn delete_library(
        &self,
        request: Request<pb::DeleteLibraryRequest>,
    ) -> Result<Response<pb::DeleteLibraryResponse>, Status> {
        let id = convert::library_id(&request.get_ref().id)?.to_owned();
        let libs = Arc::clone(&self.libraries);
        blocking(move || libs.delete(&id)).await?;
        Ok(Response::new(pb::DeleteLibraryResponse {}))
    }

    #[tracing::instrument(skip_all, fields(library = ?request.get_ref().id))]
    async fn evaluate_library(
        &self,
        request: Request<pb::EvaluateLibraryRequest>,
    ) -> Result<Response<pb::EvaluateLibraryResponse>, Status> {
        let req = request.into_inner();
        let id = convert::library_id(&req.id)?;
        let params = convert::eval_params(&req);
        let evals = self.libraries.evaluate(id, params).await?;
        Ok(Response::new(convert::evaluation(id, params, evals)))
    }
}
