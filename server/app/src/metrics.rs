//! Prometheus metrics: a process-wide registry (a few atomics and fixed-bucket histograms)
//! rendered in the Prometheus text exposition format 0.0.4, served by a tiny HTTP/1.1
//! endpoint at `GET /metrics`.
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
//! [`record_training_steps`], [`set_jobs`], [`job_transition`], [`add_env_steps`], ...

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::convert::Infallible;
use std::fmt::Write as _;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, LazyLock, Mutex, PoisonError};
use std::time::{Duration, Instant};

pub use hrl_proto::code_name;
use http_body_util::Full;
use hyper::body::Bytes;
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

#[derive(Debug, Clone, Default)]
struct Histogram {
    /// Per-bucket (not cumulative) counts; the last is `+Inf`.
    buckets: [u64; LATENCY_BUCKETS.len() + 1],
    sum: f64,
    count: u64,
}

impl Histogram {
    fn observe(&mut self, secs: f64) {
        let i = LATENCY_BUCKETS
            .iter()
            .position(|le| secs <= *le)
            .unwrap_or(LATENCY_BUCKETS.len());
        self.buckets[i] += 1;
        self.sum += secs;
        self.count += 1;
    }
}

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

#[derive(Debug, Default)]
struct Registry {
    env_steps_rpc: AtomicU64,
    env_steps_training: AtomicU64,
    td3_updates: AtomicU64,
    environments: AtomicI64,
    in_flight: AtomicI64,
    jobs: Mutex<BTreeMap<String, i64>>,
    batch_runs: Mutex<BTreeMap<String, u64>>,
    rpc: Mutex<HashMap<(String, Code), Histogram>>,
    rates: Mutex<RateWindow>,
}

static REGISTRY: LazyLock<Registry> = LazyLock::new(Registry::default);

/// Counts jobs by state on demand (the job manager registers one; see [`set_jobs_source`]).
type JobsSource = Arc<dyn Fn() -> Option<Vec<(String, u64)>> + Send + Sync>;

static JOBS_SOURCE: Mutex<Option<JobsSource>> = Mutex::new(None);

/// Registers a function that counts jobs by state; it runs (on the blocking pool) at every
/// scrape and its counts replace those given to [`set_jobs`]. `None` from it keeps the last
/// counts. The last registration wins (one per process in practice).
pub fn set_jobs_source(source: impl Fn() -> Option<Vec<(String, u64)>> + Send + Sync + 'static) {
    *JOBS_SOURCE.lock().unwrap_or_else(PoisonError::into_inner) = Some(Arc::new(source));
}

static BATCH_RUNS_SOURCE: Mutex<Option<JobsSource>> = Mutex::new(None);

/// Registers a function that counts experiment batch runs by state (`queued`, `running`, ...);
/// it runs (on the blocking pool) at every scrape. The last registration wins.
pub fn set_batch_runs_source(
    source: impl Fn() -> Option<Vec<(String, u64)>> + Send + Sync + 'static,
) {
    *BATCH_RUNS_SOURCE
        .lock()
        .unwrap_or_else(PoisonError::into_inner) = Some(Arc::new(source));
}

/// Runs the registered batch-runs source, if any, and stores its counts.
async fn refresh_batch_runs() {
    let source = BATCH_RUNS_SOURCE
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .clone();
    let Some(source) = source else { return };
    if let Ok(Some(counts)) = tokio::task::spawn_blocking(move || source()).await {
        let mut runs = REGISTRY
            .batch_runs
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        for (state, n) in counts {
            runs.insert(state, n);
        }
    }
}

/// Runs the registered jobs source, if any, and stores its counts.
async fn refresh_jobs() {
    let source = JOBS_SOURCE
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .clone();
    let Some(source) = source else { return };
    if let Ok(Some(counts)) = tokio::task::spawn_blocking(move || source()).await {
        for (state, n) in counts {
            set_jobs(&state, n);
        }
    }
}

/// Counts `n` environment steps run for StepEnvironment calls.
pub fn add_env_steps(n: u64) {
    REGISTRY.env_steps_rpc.fetch_add(n, Ordering::Relaxed);
}

/// Counts `n` environment steps run by training jobs (hook for the job manager).
pub fn record_training_steps(n: u64) {
    REGISTRY.env_steps_training.fetch_add(n, Ordering::Relaxed);
}

/// Counts `n` TD3 gradient updates (hook for the job manager).
pub fn record_updates(n: u64) {
    REGISTRY.td3_updates.fetch_add(n, Ordering::Relaxed);
}

/// Sets the number of jobs in `state` (e.g. `queued`, `running`; hook for the job manager).
pub fn set_jobs(state: &str, count: u64) {
    let mut jobs = REGISTRY.jobs.lock().unwrap_or_else(PoisonError::into_inner);
    jobs.insert(state.to_owned(), i64::try_from(count).unwrap_or(i64::MAX));
}

/// Moves one job from state `from` to state `to` (`None`: the job is new / is forgotten);
/// for a job manager that tracks transitions rather than counts.
pub fn job_transition(from: Option<&str>, to: Option<&str>) {
    let mut jobs = REGISTRY.jobs.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some(f) = from {
        *jobs.entry(f.to_owned()).or_insert(0) -= 1;
    }
    if let Some(t) = to {
        *jobs.entry(t.to_owned()).or_insert(0) += 1;
    }
}

/// One more live environment.
pub fn environment_opened() {
    REGISTRY.environments.fetch_add(1, Ordering::Relaxed);
}

/// `n` fewer live environments.
pub fn environments_closed(n: usize) {
    REGISTRY
        .environments
        .fetch_sub(i64::try_from(n).unwrap_or(i64::MAX), Ordering::Relaxed);
}

/// Total environment steps counted so far, (rpc, training).
pub fn env_steps() -> (u64, u64) {
    (
        REGISTRY.env_steps_rpc.load(Ordering::Relaxed),
        REGISTRY.env_steps_training.load(Ordering::Relaxed),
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
        REGISTRY.in_flight.fetch_add(1, Ordering::Relaxed);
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
        REGISTRY.in_flight.fetch_sub(1, Ordering::Relaxed);
        let code = self.code.unwrap_or(Code::Cancelled);
        let secs = self.started.elapsed().as_secs_f64();
        let mut rpc = REGISTRY.rpc.lock().unwrap_or_else(PoisonError::into_inner);
        let known = rpc.keys().any(|(m, _)| *m == self.method);
        let distinct = || {
            let mut methods: Vec<&String> = rpc.keys().map(|(m, _)| m).collect();
            methods.sort();
            methods.dedup();
            methods.len()
        };
        // Unknown paths answer UNIMPLEMENTED: they never get a label of their own.
        let method = if known || (code != Code::Unimplemented && distinct() < MAX_METHODS) {
            std::mem::take(&mut self.method)
        } else {
            "other".to_owned()
        };
        rpc.entry((method, code)).or_default().observe(secs);
    }
}

impl Drop for RpcTimer {
    fn drop(&mut self) {
        self.finish();
    }
}

/// Escapes a label value for the text format (backslash, double quote, newline).
fn escape(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

fn header(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
}

/// Formats a float the way Prometheus parses it (`+Inf`, no exponent surprises).
fn float(v: f64) -> String {
    if v.is_infinite() {
        if v > 0.0 { "+Inf" } else { "-Inf" }.to_owned()
    } else {
        format!("{v}")
    }
}

/// The whole registry in the Prometheus text exposition format 0.0.4.
pub fn render() -> String {
    let r = &*REGISTRY;
    let mut out = String::with_capacity(4096);
    header(
        &mut out,
        "hrl_env_steps_total",
        "counter",
        "Environment steps run (source=rpc: StepEnvironment calls; source=training: training jobs).",
    );
    let (rpc, training) = env_steps();
    let _ = writeln!(out, "hrl_env_steps_total{{source=\"rpc\"}} {rpc}");
    let _ = writeln!(out, "hrl_env_steps_total{{source=\"training\"}} {training}");

    header(
        &mut out,
        "hrl_env_steps_per_second",
        "gauge",
        "Environment steps per second over the last ~10 s (prefer rate(hrl_env_steps_total)).",
    );
    let (rpc_rate, training_rate) = r
        .rates
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .rates();
    let _ = writeln!(
        out,
        "hrl_env_steps_per_second{{source=\"rpc\"}} {}",
        float(rpc_rate)
    );
    let _ = writeln!(
        out,
        "hrl_env_steps_per_second{{source=\"training\"}} {}",
        float(training_rate)
    );

    header(
        &mut out,
        "hrl_td3_updates_total",
        "counter",
        "TD3 gradient updates run by training jobs.",
    );
    let _ = writeln!(
        out,
        "hrl_td3_updates_total {}",
        r.td3_updates.load(Ordering::Relaxed)
    );

    header(&mut out, "hrl_jobs", "gauge", "Jobs by state.");
    for (state, n) in r.jobs.lock().unwrap_or_else(PoisonError::into_inner).iter() {
        let _ = writeln!(
            out,
            "hrl_jobs{{state=\"{}\"}} {}",
            escape(state),
            (*n).max(0)
        );
    }

    header(
        &mut out,
        "hrl_batch_runs",
        "gauge",
        "Experiment batch runs by state.",
    );
    for (state, n) in r
        .batch_runs
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .iter()
    {
        let _ = writeln!(out, "hrl_batch_runs{{state=\"{}\"}} {n}", escape(state));
    }

    header(&mut out, "hrl_environments", "gauge", "Live environments.");
    let _ = writeln!(
        out,
        "hrl_environments {}",
        r.environments.load(Ordering::Relaxed).max(0)
    );

    header(
        &mut out,
        "hrl_rpcs_in_flight",
        "gauge",
        "RPCs started and not yet finished (streams count until they end).",
    );
    let _ = writeln!(
        out,
        "hrl_rpcs_in_flight {}",
        r.in_flight.load(Ordering::Relaxed).max(0)
    );

    header(
        &mut out,
        "hrl_rpc_duration_seconds",
        "histogram",
        "gRPC call latency from request headers to the last response byte, by method and status code.",
    );
    let rpc = r.rpc.lock().unwrap_or_else(PoisonError::into_inner);
    let mut keys: Vec<&(String, Code)> = rpc.keys().collect();
    keys.sort_by(|a, b| {
        a.0.cmp(&b.0)
            .then_with(|| code_name(a.1).cmp(code_name(b.1)))
    });
    for key in keys {
        let Some(h) = rpc.get(key) else { continue };
        let labels = format!(
            "method=\"{}\",code=\"{}\"",
            escape(&key.0),
            code_name(key.1)
        );
        let mut cumulative = 0;
        for (i, n) in h.buckets.iter().enumerate() {
            cumulative += n;
            let le = LATENCY_BUCKETS.get(i).copied().unwrap_or(f64::INFINITY);
            let _ = writeln!(
                out,
                "hrl_rpc_duration_seconds_bucket{{{labels},le=\"{}\"}} {cumulative}",
                float(le)
            );
        }
        let _ = writeln!(
            out,
            "hrl_rpc_duration_seconds_sum{{{labels}}} {}",
            float(h.sum)
        );
        let _ = writeln!(
            out,
            "hrl_rpc_duration_seconds_count{{{labels}}} {}",
            h.count
        );
    }
    drop(rpc);

    header(
        &mut out,
        "hrl_build_info",
        "gauge",
        "The running hrl-server version.",
    );
    let _ = writeln!(
        out,
        "hrl_build_info{{version=\"{}\"}} 1",
        env!("CARGO_PKG_VERSION")
    );
    out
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
                REGISTRY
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
            refresh_jobs().await;
            refresh_batch_runs().await;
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
        let line = |le: &str| {
            format!(
                "hrl_rpc_duration_seconds_bucket{{method=\"test.metrics.Svc/Histogram\",code=\"INVALID_ARGUMENT\",le=\"{le}\"}} 1"
            )
        };
        // A call of well under a second lands in every bucket from 1 s up, and +Inf.
        assert!(text.contains(&line("1")), "{text}");
        assert!(text.contains(&line("+Inf")), "{text}");
        assert!(text.contains(
            "hrl_rpc_duration_seconds_count{method=\"test.metrics.Svc/Histogram\",code=\"INVALID_ARGUMENT\"} 1"
        ));
        assert!(text.contains("# TYPE hrl_rpc_duration_seconds histogram"));
    }

    #[test]
    fn dropped_timer_counts_as_cancelled() {
        drop(RpcTimer::start("/test.metrics.Svc/Dropped"));
        assert!(render().contains(
            "hrl_rpc_duration_seconds_count{method=\"test.metrics.Svc/Dropped\",code=\"CANCELLED\"} 1"
        ));
    }

    #[test]
    fn counters_and_job_hooks() {
        let before = env_steps();
        add_env_steps(5);
        record_training_steps(7);
        let after = env_steps();
        assert!(after.0 >= before.0 + 5 && after.1 >= before.1 + 7);
        record_updates(3);
        job_transition(None, Some("test_state_a"));
        job_transition(None, Some("test_state_a"));
        job_transition(Some("test_state_a"), Some("test_state_b"));
        set_jobs("test_state_c", 4);
        let text = render();
        assert!(
            text.contains("hrl_jobs{state=\"test_state_a\"} 1"),
            "{text}"
        );
        assert!(
            text.contains("hrl_jobs{state=\"test_state_b\"} 1"),
            "{text}"
        );
        assert!(
            text.contains("hrl_jobs{state=\"test_state_c\"} 4"),
            "{text}"
        );
        assert!(text.contains("# TYPE hrl_td3_updates_total counter"));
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
    fn escaping_and_paths() {
        assert_eq!(escape("a\"b\\c\nd"), "a\\\"b\\\\c\\nd");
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
