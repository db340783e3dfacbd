//! Prometheus metrics: a process-wide registry of the `prometheus` crate, rendered in the text
//! exposition format 0.0.4 and served by a tiny HTTP/1.1 endpoint at `GET /metrics`.
//!
//! The endpoint is off unless `metrics.listen` is set (`HRL__METRICS__LISTEN=127.0.0.1:9464`;
//! 9464 is the port OpenTelemetry's Prometheus exporter uses). It has no authentication and no
//! TLS, like most Prometheus exporters: bind it to loopback or to a private network.
//!
//! What is exported (counters only go up; Prometheus derives rates with `rate()`):
//!
//! | name | type | labels | what |
//! |---|---|---|---|
//! | `hrl_env_steps_total` | counter | `source` = `rpc` \| `training` | environment steps |
//! | `hrl_env_steps_per_second` | gauge | `source` | steps/s over the last ~10 s (convenience; prefer `rate()`) |
//! | `hrl_td3_updates_total` | counter | | TD3 gradient updates |
//! | `hrl_jobs` | gauge | `state` | jobs per state |
//! | `hrl_batch_runs` | gauge | `state` | experiment batch runs per state (one count query per scrape) |
//! | `hrl_environments` | gauge | | live environments |
//! | `hrl_rpc_duration_seconds` | histogram | `method`, `code` | RPC latency, request to last byte |
//! | `hrl_rpcs_in_flight` | gauge | | RPCs started and not yet finished |
//! | `hrl_build_info` | gauge | `version` | always 1 |
//!
//! The registry is process-wide (several in-process servers, as in tests, share it): the job
//! manager and the environment pool report through the free functions [`record_updates`],
//! [`record_training_steps`], [`add_env_steps`], [`environment_opened`], ...

use std::collections::{HashSet, VecDeque};
use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::{Arc, LazyLock, Mutex, PoisonError};
use std::time::{Duration, Instant};

pub use hrl_proto::code_name;
use http_body_util::Full;
use hyper::body::Bytes;
use prometheus::{
    Encoder as _, GaugeVec, HistogramOpts, HistogramVec, IntCounter, IntCounterVec, IntGauge,
    IntGaugeVec, Opts, Registry, TextEncoder,
};
use serde::{Deserialize, Serialize};
use tokio::net::TcpListener;
use tokio::sync::watch;
use tonic::Code;

use crate::error::ServerError;

/// Where to serve metrics.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct MetricsConfig {
    /// `HOST:PORT` of the Prometheus text endpoint (`GET /metrics`), e.g. `127.0.0.1:9464`;
    /// `null` (the default) serves none. Port 0 picks a free port; the bound address is logged
    /// as `hrl-server metrics listening on HOST:PORT`. No auth: keep it on loopback or a
    /// private network.
    pub listen: Option<String>,
}

/// Upper bounds (seconds) of the RPC latency histogram buckets; `+Inf` is implied.
pub const LATENCY_BUCKETS: [f64; 17] = [
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
    60.0, 300.0,
];

/// Distinct `method` label values kept; further ones, and unknown paths (answered
/// UNIMPLEMENTED), are counted as `method="other"` so that a client sending random paths cannot
/// grow the registry without bound.
pub const MAX_METHODS: usize = 128;

/// How far back `hrl_env_steps_per_second` looks.
const RATE_WINDOW: Duration = Duration::from_secs(10);

#[derive(Debug, Default)]
struct RateWindow {
    /// (when, rpc steps, training steps), oldest first.
    samples: VecDeque<(Instant, u64, u64)>,
}

impl RateWindow {
    fn push(&mut self, now: Instant, rpc: u64, training: u64) {
        self.samples.push_back((now, rpc, training));
        while self
            .samples
            .front()
            .is_some_and(|(t, _, _)| now.duration_since(*t) > RATE_WINDOW)
        {
            self.samples.pop_front();
        }
    }

    /// Steps per second (rpc, training) between the oldest and newest sample.
    fn rates(&self) -> (f64, f64) {
        match (self.samples.front(), self.samples.back()) {
            (Some(a), Some(b)) if b.0 > a.0 => {
                let dt = b.0.duration_since(a.0).as_secs_f64();
                (
                    b.1.saturating_sub(a.1) as f64 / dt,
                    b.2.saturating_sub(a.2) as f64 / dt,
                )
            }
            _ => (0.0, 0.0),
        }
    }
}

/// The server's metrics, registered once in their own [`Registry`].
struct Metrics {
    registry: Registry,
    env_steps: IntCounterVec,
    env_steps_rate: GaugeVec,
    td3_updates: IntCounter,
    jobs: IntGaugeVec,
    batch_runs: IntGaugeVec,
    environments: IntGauge,
    in_flight: IntGauge,
    rpc: HistogramVec,
    /// `method` label values given out so far (at most [`MAX_METHODS`]).
    methods: Mutex<HashSet<String>>,
    rates: Mutex<RateWindow>,
}

impl Metrics {
    fn new() -> prometheus::Result<Self> {
        let registry = Registry::new();
        let env_steps = IntCounterVec::new(
            Opts::new(
                "hrl_env_steps_total",
                "Environment steps run (source=rpc: StepEnvironment calls; source=training: training jobs).",
            ),
            &["source"],
        )?;
        let env_steps_rate = GaugeVec::new(
            Opts::new(
                "hrl_env_steps_per_second",
                "Environment steps per second over the last ~10 s (prefer rate(hrl_env_steps_total)).",
            ),
            &["source"],
        )?;
        let td3_updates = IntCounter::new(
            "hrl_td3_updates_total",
            "TD3 gradient updates run by training jobs.",
        )?;
        let jobs = IntGaugeVec::new(Opts::new("hrl_jobs", "Jobs by state."), &["state"])?;
        let batch_runs = IntGaugeVec::new(
            Opts::new("hrl_batch_runs", "Experiment batch runs by state."),
            &["state"],
        )?;
        let environments = IntGauge::new("hrl_environments", "Live environments.")?;
        let in_flight = IntGauge::new(
            "hrl_rpcs_in_flight",
            "RPCs started and not yet finished (streams count until they end).",
        )?;
        let rpc = HistogramVec::new(
            HistogramOpts::new(
                "hrl_rpc_duration_seconds",
                "gRPC call latency from request headers to the last response byte, by method and status code.",
            )
            .buckets(LATENCY_BUCKETS.to_vec()),
            &["method", "code"],
        )?;
        let build_info = IntGaugeVec::new(
            Opts::new("hrl_build_info", "The running hrl-server version."),
            &["version"],
        )?;
        build_info
            .with_label_values(&[env!("CARGO_PKG_VERSION")])
            .set(1);
        for source in ["rpc", "training"] {
            env_steps.with_label_values(&[source]);
            env_steps_rate.with_label_values(&[source]);
        }
        registry.register(Box::new(env_steps.clone()))?;
        registry.register(Box::new(env_steps_rate.clone()))?;
        registry.register(Box::new(td3_updates.clone()))?;
        registry.register(Box::new(jobs.clone()))?;
        registry.register(Box::new(batch_runs.clone()))?;
        registry.register(Box::new(environments.clone()))?;
        registry.register(Box::new(in_flight.clone()))?;
        registry.register(Box::new(rpc.clone()))?;
        registry.register(Box::new(build_info))?;
        Ok(Self {
            registry,
            env_steps,
            env_steps_rate,
            td3_updates,
            jobs,
            batch_runs,
            environments,
            in_flight,
            rpc,
            methods: Mutex::new(HashSet::new()),
            rates: Mutex::new(RateWindow::default()),
        })
    }
}

static METRICS: LazyLock<Metrics> = LazyLock::new(|| {
    // Fixed names and label sets: registration fails only on a programming error, which the
    // unit tests catch.
    Metrics::new().unwrap_or_else(|e| panic!("registering the server's metrics: {e}"))
});

/// Counts jobs by state on demand (the job manager registers one; see [`set_jobs_source`]).
type CountsSource = Arc<dyn Fn() -> Option<Vec<(String, u64)>> + Send + Sync>;

static JOBS_SOURCE: Mutex<Option<CountsSource>> = Mutex::new(None);

/// Registers a function that counts jobs by state; it runs (on the blocking pool) at every
/// scrape. `None` from it keeps the last counts. The last registration wins (one per process
/// in practice).
pub fn set_jobs_source(source: impl Fn() -> Option<Vec<(String, u64)>> + Send + Sync + 'static) {
    *JOBS_SOURCE.lock().unwrap_or_else(PoisonError::into_inner) = Some(Arc::new(source));
}

static BATCH_RUNS_SOURCE: Mutex<Option<CountsSource>> = Mutex::new(None);

/// Registers a function that counts experiment batch runs by state (`queued`, `running`, ...);
/// it runs (on the blocking pool) at every scrape. The last registration wins.
pub fn set_batch_runs_source(
    source: impl Fn() -> Option<Vec<(String, u64)>> + Send + Sync + 'static,
) {
    *BATCH_RUNS_SOURCE
        .lock()
        .unwrap_or_else(PoisonError::into_inner) = Some(Arc::new(source));
}

/// Runs a registered counts source, if any, and sets `gauges` from it.
async fn refresh(source: &Mutex<Option<CountsSource>>, gauges: &IntGaugeVec) {
    let source = source
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .clone();
    let Some(source) = source else { return };
    if let Ok(Some(counts)) = crate::runtime::blocking(move || Ok(source())).await {
        for (state, n) in counts {
            gauges
                .with_label_values(&[&state])
                .set(i64::try_from(n).unwrap_or(i64::MAX));
        }
    }
}

/// Counts `n` environment steps run for StepEnvironment calls.
pub fn add_env_steps(n: u64) {
    METRICS.env_steps.with_label_values(&["rpc"]).inc_by(n);
}

/// Counts `n` environment steps run by training jobs (hook for the job manager).
pub fn record_training_steps(n: u64) {
    METRICS.env_steps.with_label_values(&["training"]).inc_by(n);
}

/// Counts `n` TD3 gradient updates (hook for the job manager).
pub fn record_updates(n: u64) {
    METRICS.td3_updates.inc_by(n);
}

/// One more live environment.
pub fn environment_opened() {
    METRICS.environments.inc();
}

/// `n` fewer live environments.
pub fn environments_closed(n: usize) {
    METRICS
        .environments
        .sub(i64::try_from(n).unwrap_or(i64::MAX));
}

/// Total environment steps counted so far, (rpc, training).
pub fn env_steps() -> (u64, u64) {
    let m = &*METRICS;
    (
        m.env_steps.with_label_values(&["rpc"]).get(),
        m.env_steps.with_label_values(&["training"]).get(),
    )
}

/// Times one RPC from creation to drop (or [`RpcTimer::finish`]) and records it under its
/// method and final gRPC code. A timer dropped without a code counts as CANCELLED: the call
/// ended before a status was sent (the client went away).
#[derive(Debug)]
pub struct RpcTimer {
    method: String,
    started: Instant,
    code: Option<Code>,
    done: bool,
}

impl RpcTimer {
    /// Starts timing a call to `path` (`/package.Service/Method`).
    pub fn start(path: &str) -> Self {
        METRICS.in_flight.inc();
        Self {
            method: path.trim_start_matches('/').to_owned(),
            started: Instant::now(),
            code: None,
            done: false,
        }
    }

    /// When the call started.
    pub fn started(&self) -> Instant {
        self.started
    }

    /// Sets the final status code (the last one set wins).
    pub fn set_code(&mut self, code: Code) {
        self.code = Some(code);
    }

    /// Records the call now (the drop does nothing more).
    pub fn finish(&mut self) {
        if self.done {
            return;
        }
        self.done = true;
        let m = &*METRICS;
        m.in_flight.dec();
        let code = self.code.unwrap_or(Code::Cancelled);
        let secs = self.started.elapsed().as_secs_f64();
        let method = {
            let mut methods = m.methods.lock().unwrap_or_else(PoisonError::into_inner);
            // Unknown paths answer UNIMPLEMENTED: they never get a label of their own.
            if methods.contains(&self.method)
                || (code != Code::Unimplemented && methods.len() < MAX_METHODS)
            {
                methods.insert(self.method.clone());
                std::mem::take(&mut self.method)
            } else {
                "other".to_owned()
            }
        };
        m.rpc
            .with_label_values(&[method.as_str(), code_name(code)])
            .observe(secs);
    }
}

impl Drop for RpcTimer {
    fn drop(&mut self) {
        self.finish();
    }
}

/// The whole registry in the Prometheus text exposition format 0.0.4.
pub fn render() -> String {
    let m = &*METRICS;
    let (rpc_rate, training_rate) = m
        .rates
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .rates();
    m.env_steps_rate.with_label_values(&["rpc"]).set(rpc_rate);
    m.env_steps_rate
        .with_label_values(&["training"])
        .set(training_rate);
    let mut out = Vec::with_capacity(4096);
    if let Err(e) = TextEncoder::new().encode(&m.registry.gather(), &mut out) {
        tracing::error!(error = %e, "cannot encode the metrics");
    }
    String::from_utf8(out).unwrap_or_default()
}

/// The running metrics endpoint; dropping it stops it.
#[derive(Debug)]
pub struct MetricsEndpoint {
    addr: SocketAddr,
    task: tokio::task::JoinHandle<()>,
}

impl MetricsEndpoint {
    /// The bound address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for MetricsEndpoint {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Binds `config.listen` (when set) and logs the bound address; `None` when metrics are off.
/// Bind first, so that a taken port fails start-up before anything else starts.
pub async fn bind(config: &MetricsConfig) -> Result<Option<TcpListener>, ServerError> {
    let Some(listen) = config.listen.as_deref() else {
        return Ok(None);
    };
    let listener = TcpListener::bind(listen)
        .await
        .map_err(|e| ServerError::io(format!("listening on {listen} (metrics.listen)"), e))?;
    let addr = listener
        .local_addr()
        .map_err(|e| ServerError::io("reading the metrics endpoint's address", e))?;
    // Tests and scripts find the port from this line (like the gRPC listen line).
    tracing::info!("hrl-server metrics listening on {addr}");
    Ok(Some(listener))
}

/// Serves `GET /metrics` on `listener` until `stop` turns true (or the handle is dropped).
pub fn spawn(listener: TcpListener, stop: watch::Receiver<bool>) -> MetricsEndpoint {
    let addr = listener
        .local_addr()
        .unwrap_or_else(|_| SocketAddr::from(([0, 0, 0, 0], 0)));
    let task = tokio::spawn(run(listener, stop));
    MetricsEndpoint { addr, task }
}

async fn run(listener: TcpListener, mut stop: watch::Receiver<bool>) {
    let stopped = async move {
        let _ = stop.wait_for(|s| *s).await;
    };
    tokio::pin!(stopped);
    let mut connections = tokio::task::JoinSet::new();
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            () = &mut stopped => break,
            _ = tick.tick() => {
                let (rpc, training) = env_steps();
                METRICS
                    .rates
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .push(Instant::now(), rpc, training);
            }
            accepted = listener.accept() => match accepted {
                Ok((stream, _peer)) => {
                    connections.spawn(serve_connection(stream));
                }
                Err(e) => {
                    // Out of file descriptors and the like: back off instead of spinning.
                    tracing::warn!(error = %e, "metrics endpoint: accept failed");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
            Some(_) = connections.join_next(), if !connections.is_empty() => {}
        }
    }
    connections.abort_all();
}

async fn serve_connection(stream: tokio::net::TcpStream) {
    let io = hyper_util::rt::TokioIo::new(stream);
    let service = hyper::service::service_fn(|req| async move {
        if req.uri().path() == "/metrics" {
            refresh(&JOBS_SOURCE, &METRICS.jobs).await;
            refresh(&BATCH_RUNS_SOURCE, &METRICS.batch_runs).await;
        }
        Ok::<_, Infallible>(respond(&req))
    });
    let result = hyper::server::conn::http1::Builder::new()
        .timer(hyper_util::rt::TokioTimer::new())
        .header_read_timeout(Duration::from_secs(10))
        .keep_alive(true)
        .serve_connection(io, service)
        .await;
    if let Err(e) = result {
        tracing::debug!(error = %e, "metrics endpoint: connection ended with an error");
    }
}

fn respond<B>(req: &http::Request<B>) -> http::Response<Full<Bytes>> {
    let plain = |status: http::StatusCode, body: String| {
        let mut resp = http::Response::new(Full::new(Bytes::from(body)));
        *resp.status_mut() = status;
        resp.headers_mut().insert(
            http::header::CONTENT_TYPE,
            http::HeaderValue::from_static("text/plain; charset=utf-8"),
        );
        resp
    };
    if req.method() != http::Method::GET && req.method() != http::Method::HEAD {
        let mut resp = plain(
            http::StatusCode::METHOD_NOT_ALLOWED,
            "only GET and HEAD\n".to_owned(),
        );
        resp.headers_mut().insert(
            http::header::ALLOW,
            http::HeaderValue::from_static("GET, HEAD"),
        );
        return resp;
    }
    match req.uri().path() {
        "/metrics" => {
            let mut resp = plain(http::StatusCode::OK, render());
            resp.headers_mut().insert(
                http::header::CONTENT_TYPE,
                http::HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
            );
            resp
        }
        "/" => plain(
            http::StatusCode::OK,
            "hrl-server metrics: GET /metrics (Prometheus text format)\n".to_owned(),
        ),
        other => plain(
            http::StatusCode::NOT_FOUND,
            format!("no such path {other:?}; metrics are at /metrics\n"),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_buckets_are_cumulative_in_text() {
        let mut t = RpcTimer::start("/test.metrics.Svc/Histogram");
        t.set_code(Code::InvalidArgument);
        t.finish();
        let text = render();
        let labels = "code=\"INVALID_ARGUMENT\",method=\"test.metrics.Svc/Histogram\"";
        let line = |le: &str| format!("hrl_rpc_duration_seconds_bucket{{{labels},le=\"{le}\"}} 1");
        // A call of well under a second lands in every bucket from 1 s up, and +Inf.
        assert!(text.contains(&line("1")), "{text}");
        assert!(text.contains(&line("+Inf")), "{text}");
        assert!(text.contains(&format!("hrl_rpc_duration_seconds_count{{{labels}}} 1")));
        assert!(text.contains("# TYPE hrl_rpc_duration_seconds histogram"));
    }

    #[test]
    fn dropped_timer_counts_as_cancelled() {
        drop(RpcTimer::start("/test.metrics.Svc/Dropped"));
        assert!(render().contains(
            "hrl_rpc_duration_seconds_count{code=\"CANCELLED\",method=\"test.metrics.Svc/Dropped\"} 1"
        ));
    }

    #[test]
    fn unknown_paths_get_no_label_of_their_own() {
        let mut t = RpcTimer::start("/no.such.Svc/Method");
        t.set_code(Code::Unimplemented);
        t.finish();
        let text = render();
        assert!(!text.contains("no.such.Svc"), "{text}");
        assert!(
            text.contains("code=\"UNIMPLEMENTED\",method=\"other\""),
            "{text}"
        );
    }

    #[tokio::test]
    async fn counters_and_state_sources() {
        let before = env_steps();
        add_env_steps(5);
        record_training_steps(7);
        let after = env_steps();
        assert!(after.0 >= before.0 + 5 && after.1 >= before.1 + 7);
        record_updates(3);
        let source: Mutex<Option<CountsSource>> = Mutex::new(Some(Arc::new(|| {
            Some(vec![
                ("test_state_a".to_owned(), 4),
                ("test_state_b".to_owned(), 0),
            ])
        })));
        refresh(&source, &METRICS.jobs).await;
        let text = render();
        assert!(
            text.contains("hrl_jobs{state=\"test_state_a\"} 4"),
            "{text}"
        );
        assert!(
            text.contains("hrl_jobs{state=\"test_state_b\"} 0"),
            "{text}"
        );
        assert!(text.contains("# TYPE hrl_td3_updates_total counter"));
        assert!(text.contains("# TYPE hrl_env_steps_total counter"));
        assert!(text.contains(&format!(
            "hrl_build_info{{version=\"{}\"}} 1",
            env!("CARGO_PKG_VERSION")
        )));
    }

    #[test]
    fn rate_window() {
        let mut w = RateWindow::default();
        let t0 = Instant::now();
        w.push(t0, 0, 0);
        assert_eq!(w.rates(), (0.0, 0.0));
        w.push(t0 + Duration::from_secs(2), 200, 20);
        assert_eq!(w.rates(), (100.0, 10.0));
        // Samples older than the window fall out.
        w.push(t0 + Duration::from_secs(13), 200, 20);
        assert_eq!(w.rates(), (0.0, 0.0));
    }

    #[test]
    fn label_values_are_escaped_and_paths_answer() {
        let mut t = RpcTimer::start("/test.metrics.Svc/Quote\"d");
        t.set_code(Code::Ok);
        t.finish();
        assert!(render().contains("method=\"test.metrics.Svc/Quote\\\"d\""));
        let get = |path: &str| {
            http::Request::get(path)
                .body(())
                .map(|r| respond(&r).status())
                .ok()
        };
        assert_eq!(get("/metrics"), Some(http::StatusCode::OK));
        assert_eq!(get("/nope"), Some(http::StatusCode::NOT_FOUND));
        let post = http::Request::post("/metrics")
            .body(())
            .map(|r| respond(&r).status());
        assert_eq!(post.ok(), Some(http::StatusCode::METHOD_NOT_ALLOWED));
    }
}
