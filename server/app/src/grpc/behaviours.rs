//! `hrl.v1.BehaviourService`: thin handlers (validate → convert → domain → convert back).

use std::sync::Arc;

use hrl_proto::v1 as pb;
use hrl_proto::v1::behaviour_service_server::BehaviourService;
use tonic::{Request, Response, Status};

use crate::bounds::Limits;
use crate::grpc::convert::operations as convert;
use crate::jobs::JobManager;
use crate::libraries::Libraries;
use crate::owners::{self, Owners, Resource};
use crate::paging;
use crate::runtime::blocking;

/// The BehaviourService implementation.
#[derive(Debug, Clone)]
pub struct Behaviours {
    jobs: Arc<JobManager>,
    libraries: Arc<Libraries>,
    owners: Arc<Owners>,
    limits: Limits,
}

impl Behaviours {
    /// Trains through `jobs`, serves libraries from `libraries` to their `owners`; specs are
    /// held to `limits`.
    pub fn new(
        jobs: Arc<JobManager>,
        libraries: Arc<Libraries>,
        owners: Arc<Owners>,
        limits: Limits,
    ) -> Self {
        Self {
            jobs,
            libraries,
            owners,
            limits,
        }
    }

    /// PERMISSION_DENIED unless the caller may use library `id`. Blocking.
    fn check(&self, caller: &crate::auth::Caller, id: &str) -> Result<(), crate::ServerError> {
        self.owners.check(caller, Resource::Library, id)
    }

    /// Library `id` as the caller sees it: with its manifest when asked, its owner and whether
    /// it is shared. Blocking.
    fn library(
        &self,
        caller: &crate::auth::Caller,
        id: &str,
        include_curves: bool,
    ) -> Result<pb::Library, crate::ServerError> {
        let (record, manifest) = self.libraries.get(id, include_curves)?;
        self.check(caller, id)?;
        let owner = self.owners.owner(Resource::Library, id)?;
        let shared = owner.is_none() || self.owners.is_library_shared(id)?;
        Ok(pb::Library {
            owner: owner.unwrap_or_default(),
            shared,
            ..convert::library(&record, manifest)
        })
    }
}

#[tonic::async_trait]
impl BehaviourService for Behaviours {
    #[tracing::instrument(skip_all)]
    async fn train_library(
        &self,
        request: Request<pb::TrainLibraryRequest>,
    ) -> Result<Response<pb::Operation>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let spec_json = request.into_inner().spec_json;
        self.limits.check_spec_size("spec_json", &spec_json)?;
        let spec = convert::library_spec(&spec_json)?;
        self.limits.check_library(&spec)?;
        let spec_json = self.limits.canonical_spec("spec_json", &spec_json)?;
        let (jobs, owners) = (Arc::clone(&self.jobs), Arc::clone(&self.owners));
        let record = blocking(move || {
            let record = jobs.submit_training(spec, spec_json)?;
            owners.record(&caller, Resource::Operation, &record.id)?;
            Ok(record)
        })
        .await?;
        Ok(Response::new(convert::operation(&record)))
    }

    #[tracing::instrument(skip_all)]
    async fn list_libraries(
        &self,
        request: Request<pb::ListLibrariesRequest>,
    ) -> Result<Response<pb::ListLibrariesResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let (libs, owners) = (Arc::clone(&self.libraries), Arc::clone(&self.owners));
        let (records, owned, shared) = blocking(move || {
            let records = libs.list()?;
            let trained_by: Vec<(String, String)> = records
                .iter()
                .filter_map(|r| Some((r.id.clone(), r.operation_id.clone()?)))
                .collect();
            let owned = owners.all(Resource::Library, &trained_by)?;
            Ok((records, owned, owners.shared_libraries()?))
        })
        .await?;
        // Only what the caller may use, a page at a time.
        let records: Vec<_> = records
            .into_iter()
            .filter(|r| {
                shared.contains(&r.id)
                    || owners::may_use(&caller, owned.get(&r.id).map(String::as_str))
            })
            .collect();
        let (libraries, next_page_token) = paging::page(
            &records,
            |r| (r.created_ms, r.id.as_str()),
            req.page_size,
            &req.page_token,
            |r| {
                let owner = owned.get(&r.id);
                pb::Library {
                    owner: owner.cloned().unwrap_or_default(),
                    shared: owner.is_none() || shared.contains(&r.id),
                    ..convert::library(r, None)
                }
            },
        )?;
        Ok(Response::new(pb::ListLibrariesResponse {
            libraries,
            next_page_token,
        }))
    }

    #[tracing::instrument(skip_all, fields(library = ?request.get_ref().id))]
    async fn get_library(
        &self,
        request: Request<pb::GetLibraryRequest>,
    ) -> Result<Response<pb::Library>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let id = convert::library_id(&req.id)?.to_owned();
        let this = self.clone();
        let library = blocking(move || this.library(&caller, &id, req.include_curves)).await?;
        Ok(Response::new(library))
    }

    #[tracing::instrument(skip_all, fields(library = ?request.get_ref().id))]
    async fn share_library(
        &self,
        request: Request<pb::ShareLibraryRequest>,
    ) -> Result<Response<pb::Library>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let id = convert::library_id(&req.id)?.to_owned();
        let this = self.clone();
        let library = blocking(move || {
            this.libraries.get(&id, false)?;
            this.owners.share_library(&caller, &id, req.shared)?;
            this.library(&caller, &id, false)
        })
        .await?;
        Ok(Response::new(library))
    }

    #[tracing::instrument(skip_all, fields(library = ?request.get_ref().id))]
    async fn delete_library(
        &self,
        request: Request<pb::DeleteLibraryRequest>,
    ) -> Result<Response<pb::DeleteLibraryResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = convert::library_id(&request.get_ref().id)?.to_owned();
        let (libs, this) = (Arc::clone(&self.libraries), self.clone());
        blocking(move || {
            this.owners.check_own(&caller, Resource::Library, &id)?;
            libs.delete(&id)?;
            this.owners.forget(Resource::Library, &id)
        })
        .await?;
        Ok(Response::new(pb::DeleteLibraryResponse {}))
    }

    #[tracing::instrument(skip_all, fields(library = ?request.get_ref().id))]
    async fn evaluate_library(
        &self,
        request: Request<pb::EvaluateLibraryRequest>,
    ) -> Result<Response<pb::EvaluateLibraryResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let id = convert::library_id(&req.id)?;
        let this = self.clone();
        let checked = id.to_owned();
        blocking(move || this.check(&caller, &checked)).await?;
        let params = convert::eval_params(&req);
        let evals = self.libraries.evaluate(id, params).await?;
        Ok(Response::new(convert::evaluation(id, params, evals)))
    }
}
