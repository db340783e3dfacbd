//! The accept loop in front of tonic: a connection limit (in all and per peer), an idle
//! timeout and accept errors that back off.
//!
//! Without them a client could open idle TCP connections until the process ran out of file
//! descriptors: health checks then failed, and the failing `accept` calls spun a core.
//!
//! - **Activity** is a call: the RPC layer marks each call's start and end on its connection
//!   ([`ConnectionInfo::call`]). Bytes are not activity: the HTTP/2 keep-alive pings every
//!   client answers would otherwise keep an idle connection open for ever.
//! - **Idle timeout**: a connection with no call in flight and none started or ended for
//!   `server.idle_timeout_secs` is closed. A long call (a watch, a navigation) is never idle.
//! - **Limits**: at `server.max_connections` (or `server.max_connections_per_peer` from one IP
//!   address) a new connection takes the place of the one idle longest (no call in flight),
//!   so that idle clients cannot lock out a new one. Only when every connection has a call in
//!   flight is the new one closed at once.
//! - **Accept errors** (EMFILE, ENFILE, ENOBUFS) wait before the next accept, doubling from
//!   10 ms up to 1 s.

use std::io;
use std::net::{IpAddr, SocketAddr};
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError, Weak};
use std::task::{Context, Poll, ready};
use std::time::Duration;

use futures::Stream;
use futures::task::AtomicWaker;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio::time::{Instant, Sleep};
use tonic::transport::server::{Connected, TcpConnectInfo};

/// Shortest and longest wait after a failed `accept`.
const BACKOFF_MIN: Duration = Duration::from_millis(10);
const BACKOFF_MAX: Duration = Duration::from_secs(1);
/// How long a new connection waits for the slot of the idle one it evicted.
const EVICTION_WAIT: Duration = Duration::from_secs(2);

/// Limits of the accept loop.
#[derive(Debug, Clone, Copy)]
pub struct ConnectionLimits {
    /// Most connections open at once.
    pub max_connections: usize,
    /// Most connections open at once from one IP address.
    pub max_connections_per_peer: usize,
    /// A connection without a call for this long is closed (`None`: never).
    pub idle_timeout: Option<Duration>,
}

/// What the accept loop and the RPC layer share about one connection.
#[derive(Debug)]
pub struct Activity {
    peer: IpAddr,
    /// Calls in flight.
    calls: AtomicUsize,
    /// When the last call started or ended (or the connection was accepted).
    last: Mutex<Instant>,
    /// Set when a new connection takes this one's place; its next read fails.
    evicted: AtomicBool,
    /// The connection's reader, woken to see `evicted`.
    reader: AtomicWaker,
}

impl Activity {
    fn touch(&self) {
        *self.last.lock().unwrap_or_else(PoisonError::into_inner) = Instant::now();
    }

    fn last(&self) -> Instant {
        *self.last.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn idle(&self) -> bool {
        self.calls.load(Ordering::SeqCst) == 0
    }

    fn evict(&self) {
        self.evicted.store(true, Ordering::SeqCst);
        self.reader.wake();
    }
}

/// A call in flight on a connection: the connection is not idle until it is dropped.
#[derive(Debug)]
pub struct CallGuard(Arc<Activity>);

impl Drop for CallGuard {
    fn drop(&mut self) {
        self.0.calls.fetch_sub(1, Ordering::SeqCst);
        self.0.touch();
    }
}

/// The connect info tonic puts in each request's extensions: the TCP peer, and the handle
/// through which the RPC layer marks calls.
#[derive(Debug, Clone)]
pub struct ConnectionInfo {
    tcp: TcpConnectInfo,
    activity: Arc<Activity>,
}

impl ConnectionInfo {
    /// The client's address.
    pub fn remote_addr(&self) -> Option<SocketAddr> {
        self.tcp.remote_addr()
    }

    /// Marks a call in flight until the guard is dropped.
    pub fn call(&self) -> CallGuard {
        self.activity.calls.fetch_add(1, Ordering::SeqCst);
        self.activity.touch();
        CallGuard(Arc::clone(&self.activity))
    }
}

/// Every open connection, to find the one idle longest.
#[derive(Debug, Default)]
struct OpenConnections(Vec<Weak<Activity>>);

impl OpenConnections {
    /// Drops the closed ones; returns the open ones.
    fn open(&mut self) -> Vec<Arc<Activity>> {
        self.0.retain(|w| w.strong_count() > 0);
        self.0.iter().filter_map(Weak::upgrade).collect()
    }

    /// Evicts the connection idle longest among `among`; false when all have calls in flight.
    fn evict_idlest(among: &[Arc<Activity>]) -> bool {
        let idlest = among
            .iter()
            .filter(|a| a.idle() && !a.evicted.load(Ordering::SeqCst))
            .min_by_key(|a| a.last());
        idlest.inspect(|a| a.evict()).is_some()
    }
}

/// Takes a slot for a connection from `peer`, evicting the idlest connection when the server
/// or the peer is at its limit; `None` when every candidate has a call in flight.
async fn admit(
    peer: SocketAddr,
    permits: &Arc<Semaphore>,
    open: &Mutex<OpenConnections>,
    limits: &ConnectionLimits,
) -> Option<OwnedSemaphorePermit> {
    let connections = open.lock().unwrap_or_else(PoisonError::into_inner).open();
    let from_peer: Vec<_> = connections
        .iter()
        .filter(|a| a.peer == peer.ip() && !a.evicted.load(Ordering::SeqCst))
        .cloned()
        .collect();
    let at_peer_limit = from_peer.len() >= limits.max_connections_per_peer;
    if at_peer_limit && !OpenConnections::evict_idlest(&from_peer) {
        tracing::warn!(%peer, max = limits.max_connections_per_peer,
            "connection refused: server.max_connections_per_peer are open from this address, each with a call in flight");
        return None;
    }
    // A connection evicted from the same peer frees a slot of its own.
    if !at_peer_limit {
        if let Ok(permit) = Arc::clone(permits).try_acquire_owned() {
            return Some(permit);
        }
        if !OpenConnections::evict_idlest(&connections) {
            tracing::warn!(%peer, max = limits.max_connections,
                "connection refused: server.max_connections are open, each with a call in flight");
            return None;
        }
    }
    match tokio::time::timeout(EVICTION_WAIT, Arc::clone(permits).acquire_owned()).await {
        Ok(Ok(permit)) => {
            tracing::info!(%peer, "an idle connection made room for a new one");
            Some(permit)
        }
        _ => None,
    }
}

/// A stream of accepted connections for `serve_with_incoming`.
pub fn incoming(
    listener: TcpListener,
    limits: ConnectionLimits,
) -> impl Stream<Item = io::Result<LimitedConnection>> + Send + 'static {
    let permits = Arc::new(Semaphore::new(limits.max_connections));
    let open = Arc::new(Mutex::new(OpenConnections::default()));
    futures::stream::unfold((listener, BACKOFF_MIN), move |(listener, mut backoff)| {
        let (permits, open) = (Arc::clone(&permits), Arc::clone(&open));
        async move {
            loop {
                match listener.accept().await {
                    Ok((stream, peer)) => {
                        backoff = BACKOFF_MIN;
                        let Some(permit) = admit(peer, &permits, &open, &limits).await else {
                            drop(stream);
                            continue;
                        };
                        if let Err(e) = stream.set_nodelay(true) {
                            tracing::debug!(%peer, error = %e, "cannot set TCP_NODELAY");
                        }
                        let activity = Arc::new(Activity {
                            peer: peer.ip(),
                            calls: AtomicUsize::new(0),
                            last: Mutex::new(Instant::now()),
                            evicted: AtomicBool::new(false),
                            reader: AtomicWaker::new(),
                        });
                        open.lock()
                            .unwrap_or_else(PoisonError::into_inner)
                            .0
                            .push(Arc::downgrade(&activity));
                        let conn = LimitedConnection {
                            stream,
                            idle_timeout: limits.idle_timeout,
                            idle: limits.idle_timeout.map(|t| Box::pin(tokio::time::sleep(t))),
                            activity,
                            _permit: permit,
                        };
                        return Some((Ok(conn), (listener, backoff)));
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, wait_ms = backoff.as_millis() as u64, "accept failed; waiting before the next");
                        tokio::time::sleep(backoff).await;
                        backoff = (backoff * 2).min(BACKOFF_MAX);
                    }
                }
            }
        }
    })
}

/// An accepted connection: holds its slot under `server.max_connections` until dropped, and
/// fails its reads once it has had no call for the idle timeout, or was evicted.
#[derive(Debug)]
pub struct LimitedConnection {
    stream: TcpStream,
    idle_timeout: Option<Duration>,
    idle: Option<Pin<Box<Sleep>>>,
    activity: Arc<Activity>,
    _permit: OwnedSemaphorePermit,
}

impl Connected for LimitedConnection {
    type ConnectInfo = ConnectionInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        ConnectionInfo {
            tcp: self.stream.connect_info(),
            activity: Arc::clone(&self.activity),
        }
    }
}

impl AsyncRead for LimitedConnection {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = &mut *self;
        this.activity.reader.register(cx.waker());
        if this.activity.evicted.load(Ordering::SeqCst) {
            return Poll::Ready(Err(io::Error::new(
                io::ErrorKind::ConnectionAborted,
                "closed to make room for a new connection (it had no call in flight)",
            )));
        }
        if let Poll::Ready(r) = Pin::new(&mut this.stream).poll_read(cx, buf) {
            return Poll::Ready(r);
        }
        let (Some(idle), Some(t)) = (this.idle.as_mut(), this.idle_timeout) else {
            return Poll::Pending;
        };
        loop {
            ready!(idle.as_mut().poll(cx));
            // The timer fired: a call in flight, or one that ended less than `t` ago, puts
            // the deadline off; pings and other bytes do not.
            let until = if this.activity.idle() {
                this.activity.last() + t
            } else {
                Instant::now() + t
            };
            if until <= Instant::now() {
                return Poll::Ready(Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    "no call for server.idle_timeout_secs",
                )));
            }
            idle.as_mut().reset(until);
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
