//! The one server-streaming watch: WatchOperation and WatchBatch.

use std::future::Future;
use std::pin::Pin;

use futures::Stream;
use tokio::sync::watch;
use tonic::Status;

/// A boxed stream of watch snapshots.
pub type WatchStream<M> = Pin<Box<dyn Stream<Item = Result<M, Status>> + Send>>;

/// Snapshots of what `changes` tracks: one at once, then one per change, each built by
/// `snapshot` from the channel's value, which also says whether it is the last (done). The
/// stream ends after the last, when the sender goes away (its final snapshot was already
/// sent), or, once `stopping` turns true, with UNAVAILABLE and `stop_message`, so that open
/// watches never hold up a graceful stop.
pub fn watch_stream<T, M, F, Fut>(
    changes: watch::Receiver<T>,
    stopping: watch::Receiver<bool>,
    stop_message: &'static str,
    snapshot: F,
) -> WatchStream<M>
where
    T: Clone + Send + Sync + 'static,
    M: Send + 'static,
    F: Fn(T) -> Fut + Send + Sync + 'static,
    Fut: Future<Output = Result<(M, bool), Status>> + Send,
{
    struct State<T, F> {
        changes: watch::Receiver<T>,
        stopping: watch::Receiver<bool>,
        snapshot: F,
        first: bool,
        ended: bool,
    }
    let state = State {
        changes,
        stopping,
        snapshot,
        first: true,
        ended: false,
    };
    Box::pin(futures::stream::unfold(state, move |mut st| async move {
        if st.ended {
            return None;
        }
        if !st.first {
            let stopped = tokio::select! {
                changed = st.changes.changed() => {
                    changed.ok()?;
                    false
                }
                _ = st.stopping.wait_for(|s| *s) => true,
            };
            if stopped {
                st.ended = true;
                return Some((Err(Status::unavailable(stop_message)), st));
            }
        }
        st.first = false;
        let value = st.changes.borrow_and_update().clone();
        match (st.snapshot)(value).await {
            Ok((item, done)) => {
                st.ended = done;
                Some((Ok(item), st))
            }
            Err(status) => {
                st.ended = true;
                Some((Err(status), st))
            }
        }
    }))
}

#[cfg(test)]
mod tests {
    use futures::StreamExt as _;

    use super::*;

    #[tokio::test]
    async fn snapshots_until_done_or_stop() {
        let (tx, rx) = watch::channel(0_u32);
        let (_stop_tx, stopping) = watch::channel(false);
        let mut s = watch_stream(rx, stopping, "stopping", |v| async move { Ok((v, v >= 2)) });
        assert_eq!(s.next().await.map(Result::ok), Some(Some(0)));
        tx.send_replace(1);
        assert_eq!(s.next().await.map(Result::ok), Some(Some(1)));
        tx.send_replace(2);
        assert_eq!(s.next().await.map(Result::ok), Some(Some(2)));
        assert!(s.next().await.is_none(), "ends after the done snapshot");

        let (_tx, rx) = watch::channel(0_u32);
        let (stop_tx, stopping) = watch::channel(false);
        let mut s = watch_stream(rx, stopping, "stopping", |v| async move { Ok((v, false)) });
        assert!(matches!(s.next().await, Some(Ok(0))));
        stop_tx.send_replace(true);
        let e = s.next().await.and_then(Result::err).map(|e| e.code());
        assert_eq!(e, Some(tonic::Code::Unavailable));
        assert!(s.next().await.is_none());
    }
}
