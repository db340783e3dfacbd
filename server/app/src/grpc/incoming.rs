//! The accept loop in front of tonic: a connection limit, an idle timeout and accept errors
//! that back off.
//!
//! Without them a client could open idle TCP connections until the process ran out of file
//! descriptors: health checks then failed, and the failing `accept` calls spun a core. Here a
//! connection beyond `server.max_connections` is closed at once, one that sends nothing for
//! `server.idle_timeout_secs` is closed (HTTP/2 keep-alive pings, which every live gRPC
//! client answers, count as traffic), and a failed `accept` (EMFILE, ENFILE, ENOBUFS) waits
//! before the next, doubling from 10 ms up to 1 s.

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll, ready};
use std::time::Duration;

use futures::Stream;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio::time::{Instant, Sleep};
use tonic::transport::server::{Connected, TcpConnectInfo};

/// Shortest and longest wait after a failed `accept`.
const BACKOFF_MIN: Duration = Duration::from_millis(10);
const BACKOFF_MAX: Duration = Duration::from_secs(1);

/// Limits of the accept loop.
#[derive(Debug, Clone, Copy)]
pub struct ConnectionLimits {
    /// Most connections open at once.
    pub max_connections: usize,
    /// A connection that sends nothing for this long is closed (`None`: never).
    pub idle_timeout: Option<Duration>,
}

/// A stream of accepted connections for `serve_with_incoming`.
pub fn incoming(
    listener: TcpListener,
    limits: ConnectionLimits,
) -> impl Stream<Item = io::Result<LimitedConnection>> + Send + 'static {
    let permits = Arc::new(Semaphore::new(limits.max_connections));
    futures::stream::unfold(
        (listener, permits, BACKOFF_MIN),
        move |(listener, permits, mut backoff)| async move {
            loop {
                match listener.accept().await {
                    Ok((stream, peer)) => {
                        backoff = BACKOFF_MIN;
                        let Ok(permit) = Arc::clone(&permits).try_acquire_owned() else {
                            tracing::warn!(
                                %peer,
                                max = limits.max_connections,
                                "connection refused: server.max_connections are open"
                            );
                            drop(stream);
                            continue;
                        };
                        if let Err(e) = stream.set_nodelay(true) {
                            tracing::debug!(%peer, error = %e, "cannot set TCP_NODELAY");
                        }
                        let conn = LimitedConnection {
                            stream,
                            idle_timeout: limits.idle_timeout,
                            idle: limits.idle_timeout.map(|t| Box::pin(tokio::time::sleep(t))),
                            _permit: permit,
                        };
                        return Some((Ok(conn), (listener, permits, backoff)));
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, wait_ms = backoff.as_millis() as u64, "accept failed; waiting before the next");
                        tokio::time::sleep(backoff).await;
                        backoff = (backoff * 2).min(BACKOFF_MAX);
                    }
                }
            }
        },
    )
}

/// An accepted connection: holds its slot under `server.max_connections` until dropped, and
/// fails its reads once the peer has been silent for the idle timeout.
#[derive(Debug)]
pub struct LimitedConnection {
    stream: TcpStream,
    idle_timeout: Option<Duration>,
    idle: Option<Pin<Box<Sleep>>>,
    _permit: OwnedSemaphorePermit,
}

impl Connected for LimitedConnection {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        self.stream.connect_info()
    }
}

impl AsyncRead for LimitedConnection {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = &mut *self;
        match Pin::new(&mut this.stream).poll_read(cx, buf) {
            Poll::Ready(r) => {
                if let (Some(idle), Some(t)) = (this.idle.as_mut(), this.idle_timeout) {
                    idle.as_mut().reset(Instant::now() + t);
                }
                Poll::Ready(r)
            }
            Poll::Pending => {
                if let Some(idle) = this.idle.as_mut() {
                    ready!(idle.as_mut().poll(cx));
                    return Poll::Ready(Err(io::Error::new(
                        io::ErrorKind::TimedOut,
                        "the peer sent nothing for server.idle_timeout_secs",
                    )));
                }
                Poll::Pending
            }
        }
    }
}

impl AsyncWrite for LimitedConnection {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}
