//! `hrl.v1.OperationService`: thin handlers over the [`JobManager`].

use std::sync::Arc;

use hrl_proto::v1 as pb;
use hrl_proto::v1::operation_service_server::OperationService;
use tokio::sync::watch;
use tonic::{Request, Response, Status};

use crate::auth::Caller;
use crate::batches::{BATCH_ID_PREFIX, BatchManager};
use crate::error::ServerError;
use crate::grpc::convert::operations as convert;
use crate::grpc::watch_stream::{WatchStream, watch_stream};
use crate::jobs::{JobManager, Watch};
use crate::operation::{OperationRecord, parse_operation_name};
use crate::owners::{self, Owners, Resource};
use crate::paging;
use crate::runtime::blocking;

/// The OperationService implementation.
#[derive(Debug, Clone)]
pub struct Operations {
    jobs: Arc<JobManager>,
    /// For a batch's TensorBoard events (DownloadTensorBoard takes a batch id too).
    batches: Arc<BatchManager>,
    owners: Arc<Owners>,
    /// Flips to true when the server starts stopping: open watch streams end then, so that
    /// they do not hold up the graceful shutdown.
    stopping: watch::Receiver<bool>,
}

impl Operations {
    /// Serves `jobs` (and `batches`' event files) to their `owners`; `stopping` ends watch
    /// streams at shutdown.
    pub fn new(
        jobs: Arc<JobManager>,
        batches: Arc<BatchManager>,
        owners: Arc<Owners>,
        stopping: watch::Receiver<bool>,
    ) -> Self {
        Self {
            jobs,
            batches,
            owners,
            stopping,
        }
    }

    /// The owner of operation `id`, after checking that `caller` may use it. Blocking.
    fn owner(&self, caller: &Caller, id: &str) -> Result<String, ServerError> {
        self.owners.check(caller, Resource::Operation, id)?;
        Ok(self
            .owners
            .owner(Resource::Operation, id)?
            .unwrap_or_default())
    }
}

/// The stream WatchOperation returns.
pub type OperationStream = WatchStream<pb::Operation>;

/// The stream DownloadTensorBoard returns.
pub type TensorBoardStream =
    std::pin::Pin<Box<dyn futures::Stream<Item = Result<pb::TensorBoardChunk, Status>> + Send>>;

/// Largest data of one TensorBoardChunk.
const TENSORBOARD_CHUNK_BYTES: usize = 1 << 20;

#[tonic::async_trait]
impl OperationService for Operations {
    #[tracing::instrument(skip_all, fields(op = ?request.get_ref().name))]
    async fn get_operation(
        &self,
        request: Request<pb::GetOperationRequest>,
    ) -> Result<Response<pb::Operation>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = parse_operation_name(&request.get_ref().name)?.to_owned();
        let this = self.clone();
        let (record, owner) = blocking(move || {
            let record = this.jobs.get(&id)?;
            Ok((record, this.owner(&caller, &id)?))
        })
        .await?;
        Ok(Response::new(pb::Operation {
            owner,
            ..convert::operation(&record)
        }))
    }

    #[tracing::instrument(skip_all)]
    async fn list_operations(
        &self,
        request: Request<pb::ListOperationsRequest>,
    ) -> Result<Response<pb::ListOperationsResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let (jobs, owners) = (Arc::clone(&self.jobs), Arc::clone(&self.owners));
        let (records, owned) =
            blocking(move || Ok((jobs.list()?, owners.all(Resource::Operation, &[])?))).await?;
        // Only the caller's: pages are of what it may see.
        let records: Vec<OperationRecord> = records
            .into_iter()
            .filter(|r| owners::may_use(&caller, owned.get(&r.id).map(String::as_str)))
            .collect();
        // Without their specs: a page stays small however large each spec is.
        let (operations, next_page_token) = paging::page(
            &records,
            |r| (r.created_ms, r.id.as_str()),
            req.page_size,
            &req.page_token,
            |r| pb::Operation {
                spec_json: String::new(),
                owner: owned.get(&r.id).cloned().unwrap_or_default(),
                ..convert::operation(r)
            },
        )?;
        Ok(Response::new(pb::ListOperationsResponse {
            operations,
            next_page_token,
        }))
    }

    #[tracing::instrument(skip_all, fields(op = ?request.get_ref().name))]
    async fn delete_operation(
        &self,
        request: Request<pb::DeleteOperationRequest>,
    ) -> Result<Response<pb::DeleteOperationResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = parse_operation_name(&request.get_ref().name)?.to_owned();
        let this = self.clone();
        blocking(move || {
            this.owner(&caller, &id)?;
            this.jobs.delete(&id)?;
            this.owners.forget(Resource::Operation, &id)
        })
        .await?;
        Ok(Response::new(pb::DeleteOperationResponse {}))
    }

    #[tracing::instrument(skip_all, fields(op = ?request.get_ref().name))]
    async fn cancel_operation(
        &self,
        request: Request<pb::CancelOperationRequest>,
    ) -> Result<Response<pb::Operation>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = parse_operation_name(&request.get_ref().name)?.to_owned();
        let this = self.clone();
        let (record, owner) = blocking(move || {
            let owner = this.owner(&caller, &id)?;
            Ok((this.jobs.cancel(&id)?, owner))
        })
        .await?;
        Ok(Response::new(pb::Operation {
            owner,
            ..convert::operation(&record)
        }))
    }

    type DownloadTensorBoardStream = TensorBoardStream;

    #[tracing::instrument(skip_all, fields(op = ?request.get_ref().name))]
    async fn download_tensor_board(
        &self,
        request: Request<pb::DownloadTensorBoardRequest>,
    ) -> Result<Response<Self::DownloadTensorBoardStream>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = parse_operation_name(&request.get_ref().name)?.to_owned();
        let this = self.clone();
        let files = blocking(move || {
            if id.starts_with(BATCH_ID_PREFIX) {
                this.owners.check(&caller, Resource::Batch, &id)?;
                this.batches.tensorboard_files(&id)
            } else {
                this.owner(&caller, &id)?;
                this.jobs.tensorboard_files(&id)
            }
        })
        .await?;
        let chunks: Vec<Result<pb::TensorBoardChunk, Status>> = files
            .into_iter()
            .flat_map(|(file, bytes)| {
                bytes
                    .chunks(TENSORBOARD_CHUNK_BYTES)
                    .map(|c| {
                        Ok(pb::TensorBoardChunk {
                            file: file.clone(),
                            data: c.to_vec(),
                        })
                    })
                    .collect::<Vec<_>>()
            })
            .collect();
        Ok(Response::new(Box::pin(futures::stream::iter(chunks))))
    }

    type WatchOperationStream = OperationStream;

    #[tracing::instrument(skip_all, fields(op = ?request.get_ref().name))]
    async fn watch_operation(
        &self,
        request: Request<pb::WatchOperationRequest>,
    ) -> Result<Response<Self::WatchOperationStream>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = parse_operation_name(&request.get_ref().name)?.to_owned();
        if *self.stopping.borrow() {
            return Err(ServerError::ShuttingDown.into());
        }
        let this = self.clone();
        let (watch, owner) = blocking(move || {
            let owner = this.owner(&caller, &id)?;
            Ok((this.jobs.watch(&id)?, owner))
        })
        .await?;
        let stream = match watch {
            Watch::Live(rx) => watch_stream(
                rx,
                self.stopping.clone(),
                "the server is shutting down; the operation resumes when it starts again, watch \
                 it then",
                move |record: OperationRecord| {
                    let owner = owner.clone();
                    async move {
                        let op = pb::Operation {
                            owner,
                            ..convert::operation(&record)
                        };
                        Ok((op, record.state.is_done()))
                    }
                },
            ),
            Watch::Finished(record) => {
                let op = pb::Operation {
                    owner,
                    ..convert::operation(&record)
                };
                Box::pin(futures::stream::once(async move { Ok(op) })) as OperationStream
            }
        };
        Ok(Response::new(stream))
    }
}
