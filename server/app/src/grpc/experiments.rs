//! `hrl.v1.ExperimentService`: thin handlers over the [`BatchManager`] (validate → convert →
//! domain → convert back), and the batch ↔ proto conversions.

use std::sync::Arc;

use hrl_proto::v1 as pb;
use hrl_proto::v1::experiment_service_server::ExperimentService;
use tokio::sync::watch;
use tonic::{Request, Response, Status};

use crate::auth::Caller;
use crate::batches::{
    BatchManager, BatchResults, BatchState, BatchView, ExportSource, MetricSummary, RunView,
    parse_batch_name,
};
use crate::error::ServerError;
use crate::grpc::convert::{self, timestamp};
use crate::grpc::watch_stream::{WatchStream, watch_stream};
use crate::owners::{self, Owners, Resource};
use crate::paging;
use crate::runtime::blocking;
use crate::store::batches::{RunCounts, RunState};

/// The ExperimentService implementation.
#[derive(Debug, Clone)]
pub struct Experiments {
    batches: Arc<BatchManager>,
    owners: Arc<Owners>,
    /// Flips to true when the server starts stopping: open watch streams end then.
    stopping: watch::Receiver<bool>,
}

impl Experiments {
    /// Serves `batches` to their `owners`; `stopping` ends watch streams at shutdown.
    pub fn new(
        batches: Arc<BatchManager>,
        owners: Arc<Owners>,
        stopping: watch::Receiver<bool>,
    ) -> Self {
        Self {
            batches,
            owners,
            stopping,
        }
    }

    /// The owner of batch `id`, after checking that `caller` may use it. Blocking.
    fn owner(&self, caller: &Caller, id: &str) -> Result<String, ServerError> {
        self.owners.check(caller, Resource::Batch, id)?;
        Ok(self.owners.owner(Resource::Batch, id)?.unwrap_or_default())
    }
}

fn batch_state(s: BatchState) -> pb::BatchState {
    match s {
        BatchState::Queued => pb::BatchState::Queued,
        BatchState::Running => pb::BatchState::Running,
        BatchState::Succeeded => pb::BatchState::Succeeded,
        BatchState::Failed => pb::BatchState::Failed,
        BatchState::Cancelled => pb::BatchState::Cancelled,
    }
}

fn run_state(s: RunState) -> pb::RunState {
    match s {
        RunState::Queued => pb::RunState::Queued,
        RunState::Running => pb::RunState::Running,
        RunState::Succeeded => pb::RunState::Succeeded,
        RunState::Failed => pb::RunState::Failed,
        RunState::Cancelled => pb::RunState::Cancelled,
    }
}

fn counts(c: &RunCounts) -> pb::RunCounts {
    let n = |s| u32::try_from(c.get(&s).copied().unwrap_or(0)).unwrap_or(u32::MAX);
    pb::RunCounts {
        queued: n(RunState::Queued),
        running: n(RunState::Running),
        succeeded: n(RunState::Succeeded),
        failed: n(RunState::Failed),
        cancelled: n(RunState::Cancelled),
        total: u32::try_from(c.values().sum::<u64>()).unwrap_or(u32::MAX),
    }
}

/// The overrides of a stored run spec (`{}` when it has none or does not parse), read as
/// text rather than as a `Value` tree.
fn overrides_json(spec_json: &str) -> String {
    #[derive(serde::Deserialize)]
    struct Stored<'a> {
        #[serde(borrow)]
        overrides: Option<&'a serde_json::value::RawValue>,
    }
    serde_json::from_str::<Stored<'_>>(spec_json)
        .ok()
        .and_then(|s| s.overrides)
        .map_or_else(|| "{}".to_owned(), |o| o.get().to_owned())
}

fn run(r: &RunView) -> pb::BatchRun {
    let rec = &r.record;
    let (phase, env_steps, counters) = match &r.progress {
        Some(p) => (
            p.phase.clone(),
            p.env_steps,
            p.counters.iter().map(|(k, v)| (k.clone(), *v)).collect(),
        ),
        None => (String::new(), rec.env_steps, Default::default()),
    };
    pb::BatchRun {
        index: rec.index,
        task: rec.task.clone(),
        seed: rec.seed,
        overrides_json: overrides_json(&rec.spec_json),
        library_id: rec.library_id.clone(),
        state: run_state(rec.state) as i32,
        fraction: r.fraction(),
        phase,
        env_steps,
        counters,
        error: convert::text(rec.error.as_deref().unwrap_or_default()),
        attempts: rec.attempts,
        start_time: rec.started_ms.map(timestamp),
        finish_time: rec.finished_ms.map(timestamp),
        wall_secs: rec.wall_secs,
        backend_job: rec.backend_job.clone().unwrap_or_default(),
        backend_task: rec
            .backend_job
            .as_ref()
            .map(|job| format!("{job}_{}", rec.task_id()))
            .unwrap_or_default(),
    }
}

/// A batch as listed: without its runs or spec, so that a page of them stays small however
/// large each batch is (GetBatch has the rest).
fn batch_summary(v: &BatchView) -> pb::Batch {
    pb::Batch {
        runs: Vec::new(),
        spec_json: String::new(),
        ..batch(v)
    }
}

/// A batch on the wire.
pub fn batch(v: &BatchView) -> pb::Batch {
    let state = v.state();
    pb::Batch {
        // Filled in by the handlers, which know the owners.
        owner: String::new(),
        id: v.record.id.clone(),
        name: format!("batches/{}", v.record.id),
        display_name: v.record.name.clone(),
        state: batch_state(state) as i32,
        done: v.done(),
        counts: Some(counts(&v.counts)),
        fraction: v.fraction,
        runs: v.runs.iter().map(run).collect(),
        spec_json: v.record.spec_json.clone(),
        create_time: Some(timestamp(v.record.created_ms)),
        update_time: Some(timestamp(v.record.updated_ms)),
        notes: convert::notes(&v.record.notes),
        cancel_requested: v.record.cancel_requested,
        backend: v.record.backend.as_str().to_owned(),
    }
}

fn summary(s: &MetricSummary) -> pb::MetricSummary {
    pb::MetricSummary {
        task: s.task.clone(),
        metric: s.metric.clone(),
        runs: s.runs,
        mean: s.mean,
        std: s.std,
        min: s.min,
        max: s.max,
    }
}

/// Batch results on the wire; each run's full result JSON only when `with_json`.
pub fn results(r: &BatchResults, with_json: bool) -> pb::BatchResults {
    pb::BatchResults {
        batch_id: r.batch.record.id.clone(),
        batch: Some(batch(&r.batch)),
        runs: r
            .runs
            .iter()
            .map(|(rec, res)| pb::RunResult {
                index: rec.index,
                task: rec.task.clone(),
                seed: rec.seed,
                metrics: res.metrics.iter().map(|(k, v)| (k.clone(), *v)).collect(),
                env_steps: res.env_steps,
                falls: res.falls,
                wall_secs: res.wall_secs,
                result_json: if with_json {
                    rec.result_json.clone().unwrap_or_default()
                } else {
                    String::new()
                },
            })
            .collect(),
        summary: r.summary.iter().map(summary).collect(),
        table_text: r.table_text.clone(),
        table_csv: r.table_csv.clone(),
        runs_csv: r.runs_csv.clone(),
    }
}

/// The stream WatchBatch returns.
pub type BatchStream = WatchStream<pb::Batch>;

#[tonic::async_trait]
impl ExperimentService for Experiments {
    #[tracing::instrument(skip_all)]
    async fn submit_batch(
        &self,
        request: Request<pb::SubmitBatchRequest>,
    ) -> Result<Response<pb::Batch>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let spec_json = request.into_inner().spec_json;
        let this = self.clone();
        let (view, owner) = blocking(move || {
            let may_use = |lib: &str| this.owners.check(&caller, Resource::Library, lib);
            let view = this.batches.submit(spec_json, &may_use)?;
            this.owners
                .record(&caller, Resource::Batch, &view.record.id)?;
            Ok((view, caller.name))
        })
        .await?;
        tracing::info!(batch = %view.record.id, runs = view.total(), "batch submitted");
        Ok(Response::new(pb::Batch {
            owner,
            ..batch(&view)
        }))
    }

    #[tracing::instrument(skip_all, fields(batch = ?request.get_ref().id))]
    async fn get_batch(
        &self,
        request: Request<pb::GetBatchRequest>,
    ) -> Result<Response<pb::Batch>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = parse_batch_name(&request.get_ref().id)?.to_owned();
        let this = self.clone();
        let (view, owner) = blocking(move || {
            let view = this.batches.get(&id)?;
            Ok((view, this.owner(&caller, &id)?))
        })
        .await?;
        Ok(Response::new(pb::Batch {
            owner,
            ..batch(&view)
        }))
    }

    #[tracing::instrument(skip_all)]
    async fn list_batches(
        &self,
        request: Request<pb::ListBatchesRequest>,
    ) -> Result<Response<pb::ListBatchesResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let (m, owners) = (Arc::clone(&self.batches), Arc::clone(&self.owners));
        let (views, owned) =
            blocking(move || Ok((m.list()?, owners.all(Resource::Batch, &[])?))).await?;
        // Only the caller's: pages are of what it may see.
        let views: Vec<_> = views
            .into_iter()
            .filter(|v| owners::may_use(&caller, owned.get(&v.record.id).map(String::as_str)))
            .collect();
        let (batches, next_page_token) = paging::page(
            &views,
            |v| (v.record.created_ms, v.record.id.as_str()),
            req.page_size,
            &req.page_token,
            |v| pb::Batch {
                owner: owned.get(&v.record.id).cloned().unwrap_or_default(),
                ..batch_summary(v)
            },
        )?;
        Ok(Response::new(pb::ListBatchesResponse {
            batches,
            next_page_token,
        }))
    }

    #[tracing::instrument(skip_all, fields(batch = ?request.get_ref().id))]
    async fn delete_batch(
        &self,
        request: Request<pb::DeleteBatchRequest>,
    ) -> Result<Response<pb::DeleteBatchResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = parse_batch_name(&request.get_ref().id)?.to_owned();
        let this = self.clone();
        blocking(move || {
            this.owner(&caller, &id)?;
            this.batches.delete(&id)?;
            this.owners.forget(Resource::Batch, &id)
        })
        .await?;
        Ok(Response::new(pb::DeleteBatchResponse {}))
    }

    #[tracing::instrument(skip_all, fields(batch = ?request.get_ref().id))]
    async fn cancel_batch(
        &self,
        request: Request<pb::CancelBatchRequest>,
    ) -> Result<Response<pb::Batch>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = parse_batch_name(&request.get_ref().id)?.to_owned();
        let this = self.clone();
        let (view, owner) = blocking(move || {
            let owner = this.owner(&caller, &id)?;
            Ok((this.batches.cancel(&id)?, owner))
        })
        .await?;
        Ok(Response::new(pb::Batch {
            owner,
            ..batch(&view)
        }))
    }

    #[tracing::instrument(skip_all, fields(batch = ?request.get_ref().id))]
    async fn retry_batch(
        &self,
        request: Request<pb::RetryBatchRequest>,
    ) -> Result<Response<pb::Batch>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = parse_batch_name(&request.get_ref().id)?.to_owned();
        let this = self.clone();
        let (view, owner) = blocking(move || {
            let owner = this.owner(&caller, &id)?;
            Ok((this.batches.retry(&id)?, owner))
        })
        .await?;
        Ok(Response::new(pb::Batch {
            owner,
            ..batch(&view)
        }))
    }

    #[tracing::instrument(skip_all)]
    async fn export_batch(
        &self,
        request: Request<pb::ExportBatchRequest>,
    ) -> Result<Response<pb::ExportBatchResponse>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let pb::ExportBatchRequest { source, image } = request.into_inner();
        let source = match source {
            Some(pb::export_batch_request::Source::Id(id)) => {
                ExportSource::Batch(parse_batch_name(&id)?.to_owned())
            }
            Some(pb::export_batch_request::Source::SpecJson(spec)) => ExportSource::Spec(spec),
            None => {
                return Err(ServerError::invalid(
                    "source",
                    "is empty; send the batch's id or a spec_json to export",
                )
                .into());
            }
        };
        let this = self.clone();
        let export = blocking(move || {
            if let ExportSource::Batch(id) = &source {
                this.owner(&caller, id)?;
            }
            this.batches.export_kubernetes(source, Some(image))
        })
        .await?;
        Ok(Response::new(pb::ExportBatchResponse {
            manifest_json: export.manifest_json,
            runs: export.runs,
            spec_url: export.layout.spec.to_string(),
            library_url: export.layout.library.to_string(),
            results_url: export.layout.results.to_string(),
        }))
    }

    type WatchBatchStream = BatchStream;

    #[tracing::instrument(skip_all, fields(batch = ?request.get_ref().id))]
    async fn watch_batch(
        &self,
        request: Request<pb::WatchBatchRequest>,
    ) -> Result<Response<Self::WatchBatchStream>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let id = parse_batch_name(&request.get_ref().id)?.to_owned();
        if *self.stopping.borrow() {
            return Err(ServerError::ShuttingDown.into());
        }
        let (this, i) = (self.clone(), id.clone());
        let (rx, owner) = blocking(move || {
            let rx = this.batches.watch(&i)?;
            Ok((rx, this.owner(&caller, &i)?))
        })
        .await?;
        let batches = Arc::clone(&self.batches);
        Ok(Response::new(watch_stream(
            rx,
            self.stopping.clone(),
            "the server is shutting down; the batch's interrupted runs are requeued when it \
             starts again, watch it then",
            move |_changes: u64| {
                // The channel only counts changes: each snapshot is read from the store.
                let (m, i, owner) = (Arc::clone(&batches), id.clone(), owner.clone());
                async move {
                    let view = blocking(move || m.get(&i)).await?;
                    Ok((
                        pb::Batch {
                            owner,
                            ..batch(&view)
                        },
                        view.done(),
                    ))
                }
            },
        )))
    }

    #[tracing::instrument(skip_all, fields(batch = ?request.get_ref().id))]
    async fn get_batch_results(
        &self,
        request: Request<pb::GetBatchResultsRequest>,
    ) -> Result<Response<pb::BatchResults>, Status> {
        let caller = crate::grpc::middleware::caller(&request);
        let req = request.into_inner();
        let id = parse_batch_name(&req.id)?.to_owned();
        let this = self.clone();
        let r = blocking(move || {
            this.owner(&caller, &id)?;
            this.batches.results(&id)
        })
        .await?;
        Ok(Response::new(results(&r, req.include_result_json)))
    }
}
