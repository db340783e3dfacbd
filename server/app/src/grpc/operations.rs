//! `hrl.v1.OperationService`: thin handlers over the [`JobManager`].

use std::sync::Arc;

use hrl_proto::v1 as pb;
use hrl_proto::v1::operation_service_server::OperationService;
use tokio::sync::watch;
use tonic::{Request, Response, Status};

use crate::batches::{BATCH_ID_PREFIX, BatchManager};
use crate::error::ServerError;
use crate::grpc::convert::operations as convert;
use crate::grpc::watch_stream::{WatchStream, watch_stream};
use crate::jobs::{JobManager, Watch};
use crate::operation::{OperationRecord, parse_operation_name};
use crate::paging;
use crate::runtime::blocking;

/// The OperationService implementation.
#[derive(Debug, Clone)]
pub struct Operations {
    jobs: Arc<JobManager>,
    /// For a batch's TensorBoard events (DownloadTensorBoard takes a batch id too).
    batches: Arc<BatchManager>,
    /// Flips to true when the server starts stopping: open watch streams end then, so that
    /// they do not hold up the graceful shutdown.
    stopping: watch::Receiver<bool>,
}

impl Operations {
    /// Serves `jobs` (and `batches`' event files); `stopping` ends watch streams at shutdown.
    pub fn new(
        jobs: Arc<JobManager>,
        batches: Arc<BatchManager>,
        stopping: watch::Receiver<bool>,
    ) -> Self {
        Self {
            jobs,
            batches,
            stopping,
        }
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
        let id = parse_operation_name(&request.get_ref().name)?.to_owned();
        let jobs = Arc::clone(&self.jobs);
        let record = blocking(move || jobs.get(&id)).await?;
        Ok(Response::new(convert::operation(&record)))
    }

    #[tracing::instrument(skip_all)]
    async fn list_operations(
        &self,
        request: Request<pb::ListOperationsRequest>,
    ) -> Result<Response<pb::ListOperationsResponse>, Status> {
        let req = request.into_inner();
        let jobs = Arc::clone(&self.jobs);
        let records = blocking(move || jobs.list()).await?;
        let (records, next_page_token) = paging::page(
            records,
            |r| (r.created_ms, r.id.as_str()),
            req.page_size,
            &req.page_token,
        )?;
        // Without their specs: a page stays small however large each spec is.
        let operations = records
            .iter()
            .map(|r| pb::Operation {
                spec_json: String::new(),
                ..convert::operation(r)
            })
            .collect();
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
        let id = parse_operation_name(&request.get_ref().name)?.to_owned();
        let jobs = Arc::clone(&self.jobs);
        blocking(move || jobs.delete(&id)).await?;
        Ok(Response::new(pb::DeleteOperationResponse {}))
    }

    #[tracing::instrument(skip_all, fields(op = ?request.get_ref().name))]
    async fn cancel_operation(
        &self,
        request: Request<pb::CancelOperationRequest>,
    ) -> Result<Response<pb::Operation>, Status> {
        let id = parse_operation_name(&request.get_ref().name)?.to_owned();
        let jobs = Arc::clone(&self.jobs);
        let record = blocking(move || jobs.cancel(&id)).await?;
        Ok(Response::new(convert::operation(&record)))
    }

    type DownloadTensorBoardStream = TensorBoardStream;

    #[tracing::instrument(skip_all, fields(op = ?request.get_ref().name))]
    async fn download_tensor_board(
        &self,
        request: Request<pb::DownloadTensorBoardRequest>,
    ) -> Result<Response<Self::DownloadTensorBoardStream>, Status> {
        let id = parse_operation_name(&request.get_ref().name)?.to_owned();
        let (jobs, batches) = (Arc::clone(&self.jobs), Arc::clone(&self.batches));
        let files = blocking(move || {
            if id.starts_with(BATCH_ID_PREFIX) {
                batches.tensorboard_files(&id)
            } else {
                jobs.tensorboard_files(&id)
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
        let id = parse_operation_name(&request.get_ref().name)?.to_owned();
        if *self.stopping.borrow() {
            return Err(ServerError::ShuttingDown.into());
        }
        let jobs = Arc::clone(&self.jobs);
        let stream = match blocking(move || jobs.watch(&id)).await? {
            Watch::Live(rx) => watch_stream(
                rx,
                self.stopping.clone(),
                "the server is shutting down; the operation resumes when it starts again, watch \
                 it then",
                |record: OperationRecord| async move {
                    Ok((convert::operation(&record), record.state.is_done()))
                },
            ),
            Watch::Finished(record) => {
                let op = convert::operation(&record);
                Box::pin(futures::stream::once(async move { Ok(op) })) as OperationStream
            }
        };
        Ok(Response::new(stream))
    }
}
