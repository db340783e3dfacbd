//! `hrl.v1.ExperimentService` calls of [`Client`] and [`BlockingClient`]: batches of task runs.

use hrl_proto::v1 as pb;

use crate::blocking::BlockingClient;
use crate::client::{Client, all_pages};
use crate::error::ClientError;

/// The upper-case name of a batch's state without its prefix (`SUCCEEDED`, ...).
pub fn batch_state_name(b: &pb::Batch) -> &'static str {
    let name = pb::BatchState::try_from(b.state)
        .unwrap_or(pb::BatchState::Unspecified)
        .as_str_name();
    name.strip_prefix("BATCH_STATE_").unwrap_or(name)
}

/// The upper-case name of a run's state without its prefix (`QUEUED`, ...).
pub fn run_state_name(state: i32) -> &'static str {
    let name = pb::RunState::try_from(state)
        .unwrap_or(pb::RunState::Unspecified)
        .as_str_name();
    name.strip_prefix("RUN_STATE_").unwrap_or(name)
}

impl Client {
    /// Submits a batch spec (JSON); returns the QUEUED batch.
    pub async fn submit_batch(&self, spec_json: &str) -> Result<pb::Batch, ClientError> {
        let request = pb::SubmitBatchRequest {
            spec_json: spec_json.to_owned(),
        };
        Ok(self
            .experiments
            .clone()
            .submit_batch(request)
            .await?
            .into_inner())
    }

    /// One batch with its runs (`id` is `batch-...` or `batches/batch-...`).
    pub async fn get_batch(&self, id: &str) -> Result<pb::Batch, ClientError> {
        let request = pb::GetBatchRequest { id: id.to_owned() };
        Ok(self
            .experiments
            .clone()
            .get_batch(request)
            .await?
            .into_inner())
    }

    /// Every batch, oldest first, with counts (no run lists; all pages).
    pub async fn list_batches(&self) -> Result<Vec<pb::Batch>, ClientError> {
        all_pages(|page_token| {
            let mut stub = self.experiments.clone();
            async move {
                let page = stub
                    .list_batches(pb::ListBatchesRequest {
                        page_size: 0,
                        page_token,
                    })
                    .await?
                    .into_inner();
                Ok((page.batches, page.next_page_token))
            }
        })
        .await
    }

    /// Deletes a finished batch with its runs and results.
    pub async fn delete_batch(&self, id: &str) -> Result<(), ClientError> {
        let request = pb::DeleteBatchRequest { id: id.to_owned() };
        self.experiments.clone().delete_batch(request).await?;
        Ok(())
    }

    /// Cancels a batch; returns it right after the request (running runs stop at their next
    /// progress report: use [`Client::wait_batch`]).
    pub async fn cancel_batch(&self, id: &str) -> Result<pb::Batch, ClientError> {
        let request = pb::CancelBatchRequest { id: id.to_owned() };
        Ok(self
            .experiments
            .clone()
            .cancel_batch(request)
            .await?
            .into_inner())
    }

    /// Queues the batch's FAILED runs again on its backend; returns the batch right after.
    pub async fn retry_batch(&self, id: &str) -> Result<pb::Batch, ClientError> {
        let request = pb::RetryBatchRequest { id: id.to_owned() };
        Ok(self
            .experiments
            .clone()
            .retry_batch(request)
            .await?
            .into_inner())
    }

    /// Exports a batch or a spec as a Kubernetes Indexed Job (see ExportBatch in the proto).
    pub async fn export_batch(
        &self,
        source: pb::export_batch_request::Source,
        image: String,
    ) -> Result<pb::ExportBatchResponse, ClientError> {
        let request = pb::ExportBatchRequest {
            source: Some(source),
            image,
        };
        Ok(self
            .experiments
            .clone()
            .export_batch(request)
            .await?
            .into_inner())
    }

    /// The raw WatchBatch stream: snapshots until one has `done` set.
    pub async fn watch_batch(&self, id: &str) -> Result<tonic::Streaming<pb::Batch>, ClientError> {
        let request = pb::WatchBatchRequest { id: id.to_owned() };
        Ok(self
            .experiments
            .clone()
            .watch_batch(request)
            .await?
            .into_inner())
    }

    /// Watches a batch until it is done, calling `on_update` with every snapshot, and returns
    /// the final one. A stream that ends early (server stopping) is an error.
    pub async fn wait_batch(
        &self,
        id: &str,
        mut on_update: impl FnMut(&pb::Batch),
    ) -> Result<pb::Batch, ClientError> {
        let mut stream = self.watch_batch(id).await?;
        while let Some(b) = stream.message().await? {
            on_update(&b);
            if b.done {
                return Ok(b);
            }
        }
        Err(ClientError::Rpc {
            code: tonic::Code::Unavailable,
            message: format!(
                "the watch of batch '{id}' ended before it finished (is the server stopping?); \
                 watch it again"
            ),
        })
    }

    /// The results of a batch's finished runs (with every run's full result JSON when
    /// `include_result_json`).
    pub async fn batch_results(
        &self,
        id: &str,
        include_result_json: bool,
    ) -> Result<pb::BatchResults, ClientError> {
        let request = pb::GetBatchResultsRequest {
            id: id.to_owned(),
            include_result_json,
        };
        Ok(self
            .experiments
            .clone()
            .get_batch_results(request)
            .await?
            .into_inner())
    }
}

impl BlockingClient {
    /// See [`Client::submit_batch`].
    pub fn submit_batch(&self, spec_json: &str) -> Result<pb::Batch, ClientError> {
        self.block_on(self.async_client().submit_batch(spec_json))
    }

    /// See [`Client::get_batch`].
    pub fn get_batch(&self, id: &str) -> Result<pb::Batch, ClientError> {
        self.block_on(self.async_client().get_batch(id))
    }

    /// See [`Client::list_batches`].
    pub fn list_batches(&self) -> Result<Vec<pb::Batch>, ClientError> {
        self.block_on(self.async_client().list_batches())
    }

    /// See [`Client::delete_batch`].
    pub fn delete_batch(&self, id: &str) -> Result<(), ClientError> {
        self.block_on(self.async_client().delete_batch(id))
    }

    /// See [`Client::cancel_batch`].
    pub fn cancel_batch(&self, id: &str) -> Result<pb::Batch, ClientError> {
        self.block_on(self.async_client().cancel_batch(id))
    }

    /// See [`Client::retry_batch`].
    pub fn retry_batch(&self, id: &str) -> Result<pb::Batch, ClientError> {
        self.block_on(self.async_client().retry_batch(id))
    }

    /// See [`Client::wait_batch`]: blocks until the batch is done.
    pub fn wait_batch(
        &self,
        id: &str,
        on_update: impl FnMut(&pb::Batch),
    ) -> Result<pb::Batch, ClientError> {
        self.block_on(self.async_client().wait_batch(id, on_update))
    }

    /// See [`Client::batch_results`].
    pub fn batch_results(
        &self,
        id: &str,
        include_result_json: bool,
    ) -> Result<pb::BatchResults, ClientError> {
        self.block_on(self.async_client().batch_results(id, include_result_json))
    }
}
