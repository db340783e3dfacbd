//! One tower layer around every tonic service (health and reflection included):
//!
//! 1. **Metrics**: times each call from its request headers to its last response byte and
//!    records it under its method and final gRPC code (read from the trailers, or from the
//!    headers of a trailers-only error).
//! 2. **Auth**: with a bearer token configured, calls outside [`auth::exempt`] need
//!    `authorization: Bearer <token>`, else UNAUTHENTICATED.
//! 3. **Deadlines**: a `grpc-timeout` header becomes a [`Deadline`] in the request extensions
//!    (handlers pass it to workers, which stop between actions), and a call still running at
//!    its deadline is answered DEADLINE_EXCEEDED and dropped, which cancels its work. (tonic's
//!    own timeout would answer CANCELLED; ours is armed first, so it wins.) A malformed
//!    `grpc-timeout` is INVALID_ARGUMENT.
//! 4. **Clear codes for transport-level rejections**: tonic answers a request above
//!    `server.max_message_bytes` with OUT_OF_RANGE and an undecodable request with INTERNAL;
//!    both are the client's doing, so they become RESOURCE_EXHAUSTED naming the config key and
//!    INVALID_ARGUMENT.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use http_body::Frame;
use tonic::body::Body;
use tonic::{Code, Status};

use super::incoming::{CallGuard, ConnectionInfo};
use crate::auth::{self, Caller, Credentials};
use crate::metrics::{RpcTimer, code_name};

/// When the calling client stops waiting (from its `grpc-timeout` header), in the request
/// extensions of every call that sent one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Deadline(pub Instant);

/// Reads the call's deadline from a tonic request (None: the client set none).
pub fn deadline<T>(request: &tonic::Request<T>) -> Option<Instant> {
    request.extensions().get::<Deadline>().map(|d| d.0)
}

/// The longest `grpc-timeout` value: 8 digits of hours (the gRPC spec's maximum).
const MAX_TIMEOUT: Duration = Duration::from_secs(99_999_999 * 3600);

/// Parses a `grpc-timeout` value (`1*8DIGIT` then one of `H M S m u n`).
pub fn parse_grpc_timeout(value: &str) -> Result<Duration, String> {
    let bad = || {
        format!(
            "grpc-timeout {value:?} is malformed: expected 1 to 8 digits and a unit (H, M, S, m, \
             u or n), e.g. 500m"
        )
    };
    let (digits, unit) = value.split_at(value.len().saturating_sub(1));
    if digits.is_empty() || digits.len() > 8 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return Err(bad());
    }
    let n: u64 = digits.parse().map_err(|_| bad())?;
    let d = match unit {
        "H" => Duration::from_secs(n.saturating_mul(3600)),
        "M" => Duration::from_secs(n.saturating_mul(60)),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return Err(bad()),
    };
    Ok(d.min(MAX_TIMEOUT))
}

/// The layer: see the module docs.
#[derive(Debug, Clone)]
pub struct RpcLayer {
    shared: Arc<Shared>,
}

#[derive(Debug)]
struct Shared {
    token: Option<Credentials>,
    max_message_bytes: usize,
}

impl RpcLayer {
    /// A layer checking `token` (None: no auth) and naming `max_message_bytes` in size errors.
    pub fn new(token: Option<Credentials>, max_message_bytes: usize) -> Self {
        Self {
            shared: Arc::new(Shared {
                token,
                max_message_bytes,
            }),
        }
    }
}

impl<S> tower_layer::Layer<S> for RpcLayer {
    type Service = RpcService<S>;

    fn layer(&self, inner: S) -> Self::Service {
        RpcService {
            inner,
            shared: Arc::clone(&self.shared),
        }
    }
}

/// The service [`RpcLayer`] wraps around the tonic routes.
#[derive(Debug, Clone)]
pub struct RpcService<S> {
    inner: S,
    shared: Arc<Shared>,
}

type BoxFuture<T, E> = Pin<Box<dyn Future<Output = Result<T, E>> + Send + 'static>>;

impl<S> tower_service::Service<http::Request<Body>> for RpcService<S>
where
    S: tower_service::Service<http::Request<Body>, Response = http::Response<Body>>
        + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
{
    type Response = http::Response<Body>;
    type Error = S::Error;
    type Future = BoxFuture<Self::Response, Self::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut req: http::Request<Body>) -> Self::Future {
        let path = req.uri().path().to_owned();
        let timer = RpcTimer::start(&path);
        let shared = Arc::clone(&self.shared);
        // Who calls, for the handlers' owner checks (crate::owners).
        let caller = match &shared.token {
            None => Caller::anonymous(),
            Some(_) if auth::exempt(&path) => Caller::nobody(),
            Some(token) => match token.check(req.headers()) {
                Ok(caller) => caller,
                Err(status) => {
                    tracing::info!(method = %path, peer = ?peer(&req), "rejected a call: {}", status.message());
                    return ready(status.into_http(), timer);
                }
            },
        };
        req.extensions_mut().insert(caller);
        let timeout = match req.headers().get("grpc-timeout").map(|v| v.to_str()) {
            None => None,
            Some(Ok(v)) => match parse_grpc_timeout(v) {
                Ok(d) => Some(d),
                Err(msg) => return ready(Status::invalid_argument(msg).into_http(), timer),
            },
            Some(Err(_)) => {
                return ready(
                    Status::invalid_argument("grpc-timeout is not ASCII").into_http(),
                    timer,
                );
            }
        };
        // From here the call is activity on its connection until its response body ends.
        let in_flight = connection(&req).map(ConnectionInfo::call);
        // Armed before tonic's own timeout (created after this call returns), so it fires first.
        let deadline = timeout.map(|d| timer.started() + d);
        if let Some(at) = deadline {
            req.extensions_mut().insert(Deadline(at));
        }
        // The ready service handles this call; a fresh clone waits for the next poll_ready.
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        Box::pin(async move {
            let call = inner.call(req);
            let response = match deadline {
                None => call.await?,
                Some(at) => match tokio::time::timeout_at(at.into(), call).await {
                    Ok(r) => r?,
                    Err(_) => {
                        let d = timeout.unwrap_or_default();
                        tracing::info!(method = %path, timeout = ?d, "deadline exceeded; the call's work was cancelled");
                        Status::deadline_exceeded(format!(
                            "the call's deadline (grpc-timeout {d:?}) passed before it finished; \
                             its work was stopped"
                        ))
                        .into_http()
                    }
                },
            };
            Ok(instrument(
                rewrite(response, shared.max_message_bytes),
                timer,
                in_flight,
            ))
        })
    }
}

/// Who made the call: the middleware names every call it serves ([`crate::auth::Caller`]).
pub fn caller<T>(request: &tonic::Request<T>) -> crate::auth::Caller {
    request
        .extensions()
        .get::<crate::auth::Caller>()
        .cloned()
        .unwrap_or_else(crate::auth::Caller::nobody)
}

/// The connection a request came on (plain or under TLS).
fn connection<B>(req: &http::Request<B>) -> Option<&ConnectionInfo> {
    use tonic::transport::server::TlsConnectInfo;
    req.extensions().get::<ConnectionInfo>().or_else(|| {
        req.extensions()
            .get::<TlsConnectInfo<ConnectionInfo>>()
            .map(TlsConnectInfo::get_ref)
    })
}

/// The client's IP address, from the connection a gRPC request came on ("unknown" in tests
/// that call a service directly).
pub fn client_ip<T>(req: &tonic::Request<T>) -> String {
    use tonic::transport::server::TlsConnectInfo;
    let ext = req.extensions();
    ext.get::<ConnectionInfo>()
        .or_else(|| {
            ext.get::<TlsConnectInfo<ConnectionInfo>>()
                .map(TlsConnectInfo::get_ref)
        })
        .and_then(ConnectionInfo::remote_addr)
        .map_or_else(|| "unknown".to_owned(), |a| a.ip().to_string())
}

fn peer<B>(req: &http::Request<B>) -> Option<std::net::SocketAddr> {
    connection(req).and_then(ConnectionInfo::remote_addr)
}

fn ready<E: Send + 'static>(
    response: http::Response<Body>,
    timer: RpcTimer,
) -> BoxFuture<http::Response<Body>, E> {
    let response = instrument(response, timer, None);
    Box::pin(std::future::ready(Ok(response)))
}

/// Tonic's text for a request above its decoding limit (pinned by a test).
const TOO_LARGE: &str = "Error, decoded message length too large: found ";
/// tonic-prost's text for a request that is not valid protobuf (pinned by a test).
const UNDECODABLE: &str = "failed to decode Protobuf message";

/// Turns tonic's transport-level rejections of bad requests into the codes our clients expect.
fn rewrite(response: http::Response<Body>, max_message_bytes: usize) -> http::Response<Body> {
    let Some(status) = Status::from_header_map(response.headers()) else {
        return response;
    };
    let msg = status.message();
    let replaced = match status.code() {
        Code::OutOfRange if msg.starts_with(TOO_LARGE) => {
            let found = msg[TOO_LARGE.len()..]
                .split(' ')
                .next()
                .unwrap_or("?")
                .to_owned();
            let limit = msg
                .split("the limit is: ")
                .nth(1)
                .and_then(|rest| rest.split(' ').next())
                .and_then(|n| n.parse::<usize>().ok())
                .unwrap_or(max_message_bytes);
            let key = if limit < max_message_bytes {
                "EnvironmentService requests: 128 bytes per action of limits.max_actions_per_step, \
                 at least 1 MiB"
            } else {
                "server.max_message_bytes"
            };
            Status::resource_exhausted(format!(
                "the request message is {found} bytes, above the limit of {limit} bytes ({key}); \
                 send smaller requests, e.g. split a StepEnvironment batch over several calls"
            ))
        }
        Code::Internal if msg.starts_with(UNDECODABLE) => Status::invalid_argument(format!(
            "the request is not a valid protobuf encoding of this method's request message \
             ({msg}); check the field numbers and types against the schema (grpcurl describe)"
        )),
        _ => return response,
    };
    replaced.into_http()
}

/// Wraps the body so that the call is recorded when the body ends (or is dropped).
fn instrument(
    response: http::Response<Body>,
    mut timer: RpcTimer,
    call: Option<CallGuard>,
) -> http::Response<Body> {
    if let Some(status) = Status::from_header_map(response.headers()) {
        timer.set_code(status.code());
        if status.code() != Code::Ok {
            tracing::debug!(
                code = code_name(status.code()),
                message = status.message(),
                "call answered"
            );
        }
    }
    response.map(|inner| {
        Body::new(MeteredBody {
            inner,
            timer: Some(timer),
            _call: call,
        })
    })
}

/// A response body that reports the call's final status code and latency to [`RpcTimer`].
struct MeteredBody {
    inner: Body,
    timer: Option<RpcTimer>,
    /// Keeps the connection out of the idle timeout while the response streams.
    _call: Option<CallGuard>,
}

impl http_body::Body for MeteredBody {
    type Data = hyper::body::Bytes;
    type Error = Status;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Self::Data>, Self::Error>>> {
        let this = &mut *self;
        let polled = Pin::new(&mut this.inner).poll_frame(cx);
        match &polled {
            Poll::Ready(Some(Ok(frame))) => {
                if let (Some(trailers), Some(timer)) = (frame.trailers_ref(), this.timer.as_mut())
                    && let Some(status) = Status::from_header_map(trailers)
                {
                    timer.set_code(status.code());
                }
            }
            Poll::Ready(Some(Err(status))) => {
                if let Some(timer) = this.timer.as_mut() {
                    timer.set_code(status.code());
                }
            }
            Poll::Ready(None) => {
                if let Some(mut timer) = this.timer.take() {
                    timer.finish();
                }
            }
            Poll::Pending => {}
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::convert::Infallible;
    use tower_layer::Layer as _;
    use tower_service::Service as _;

    #[test]
    fn grpc_timeout_values() {
        assert_eq!(parse_grpc_timeout("500m"), Ok(Duration::from_millis(500)));
        assert_eq!(parse_grpc_timeout("2S"), Ok(Duration::from_secs(2)));
        assert_eq!(parse_grpc_timeout("1H"), Ok(Duration::from_secs(3600)));
        assert_eq!(parse_grpc_timeout("7n"), Ok(Duration::from_nanos(7)));
        for bad in ["", "m", "5", "123456789S", "-5m", "5x", "5 m", "½S"] {
            assert!(parse_grpc_timeout(bad).is_err(), "{bad:?}");
        }
    }

    /// An inner service that answers after `delay` with OK trailers.
    #[derive(Clone)]
    struct Slow(Duration);

    impl tower_service::Service<http::Request<Body>> for Slow {
        type Response = http::Response<Body>;
        type Error = Infallible;
        type Future = BoxFuture<Self::Response, Infallible>;
        fn poll_ready(&mut self, _: &mut Context<'_>) -> Poll<Result<(), Infallible>> {
            Poll::Ready(Ok(()))
        }
        fn call(&mut self, req: http::Request<Body>) -> Self::Future {
            let d = self.0;
            Box::pin(async move {
                assert!(req.extensions().get::<Deadline>().is_some() || d.is_zero());
                tokio::time::sleep(d).await;
                Ok(Status::new(Code::Ok, "").into_http())
            })
        }
    }

    fn request(path: &str, headers: &[(&'static str, &str)]) -> http::Request<Body> {
        let mut r = http::Request::new(Body::empty());
        *r.uri_mut() = path.parse().unwrap_or_default();
        for (k, v) in headers {
            if let Ok(v) = http::HeaderValue::from_str(v) {
                r.headers_mut().insert(*k, v);
            }
        }
        r
    }

    fn code(r: &http::Response<Body>) -> Option<Code> {
        Status::from_header_map(r.headers()).map(|s| s.code())
    }

    #[tokio::test]
    async fn deadline_auth_and_bad_timeout() -> Result<(), Infallible> {
        let token = crate::auth::BearerToken::new("tok", "test")
            .ok()
            .map(Credentials::single);
        let layer = RpcLayer::new(token, 1024);
        let mut svc = layer.layer(Slow(Duration::from_secs(5)));
        let r = svc
            .call(request(
                "/hrl.v1.X/Y",
                &[("authorization", "Bearer tok"), ("grpc-timeout", "20m")],
            ))
            .await?;
        assert_eq!(code(&r), Some(Code::DeadlineExceeded));
        let r = svc.call(request("/hrl.v1.X/Y", &[])).await?;
        assert_eq!(code(&r), Some(Code::Unauthenticated));
        let r = svc
            .call(request(
                "/hrl.v1.X/Y",
                &[("authorization", "Bearer tok"), ("grpc-timeout", "soon")],
            ))
            .await?;
        assert_eq!(code(&r), Some(Code::InvalidArgument));
        // Health needs no token.
        let mut fast = layer.layer(Slow(Duration::ZERO));
        let r = fast
            .call(request("/grpc.health.v1.Health/Check", &[]))
            .await?;
        assert_eq!(code(&r), Some(Code::Ok));
        Ok(())
    }

    #[test]
    fn transport_rejections_get_clear_codes() {
        let too_big = Status::out_of_range(format!(
            "{TOO_LARGE}2000000 bytes, the limit is: 1048576 bytes"
        ))
        .into_http::<Body>();
        let r = rewrite(too_big, 1_048_576);
        let s = Status::from_header_map(r.headers());
        assert_eq!(s.as_ref().map(Status::code), Some(Code::ResourceExhausted));
        let msg = s.map(|s| s.message().to_owned()).unwrap_or_default();
        assert!(
            msg.contains("2000000 bytes") && msg.contains("server.max_message_bytes"),
            "{msg}"
        );
        // Below server.max_message_bytes: the EnvironmentService's own cap.
        let env = Status::out_of_range(format!(
            "{TOO_LARGE}2000000 bytes, the limit is: 1280000 bytes"
        ))
        .into_http::<Body>();
        let msg = Status::from_header_map(rewrite(env, 16 << 20).headers())
            .map(|s| s.message().to_owned())
            .unwrap_or_default();
        assert!(
            msg.contains("limit of 1280000 bytes") && msg.contains("limits.max_actions_per_step"),
            "{msg}"
        );
        let garbled =
            Status::internal(format!("{UNDECODABLE}: invalid wire type")).into_http::<Body>();
        assert_eq!(code(&rewrite(garbled, 1)), Some(Code::InvalidArgument));
        // Other statuses pass through untouched.
        let other = Status::internal("something else").into_http::<Body>();
        assert_eq!(code(&rewrite(other, 1)), Some(Code::Internal));
    }
}
