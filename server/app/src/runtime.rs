//! Leaving the async runtime: the one rule.
//!
//! The tokio runtime only moves bytes and waits. Work that blocks for a short while (SQLite,
//! hashing an artefact, joining a thread) goes through [`blocking`], onto tokio's blocking
//! pool; work that runs for long (physics, training, task runs) has OS threads of its own
//! (`env_pool`, `workers`) and talks to async code through channels.

use crate::error::ServerError;

/// Runs `f` on tokio's blocking pool and returns its result; a panic in `f` becomes an error
/// naming `what` failed instead of taking the caller down.
pub async fn blocking<T, F>(f: F) -> Result<T, ServerError>
where
    F: FnOnce() -> Result<T, ServerError> + Send + 'static,
    T: Send + 'static,
{
    tokio::task::spawn_blocking(f).await.map_err(|e| {
        ServerError::io(
            "a blocking task failed",
            std::io::Error::other(e.to_string()),
        )
    })?
}

/// [`blocking`] for work that cannot fail (stopping, joining); a panic is logged.
pub async fn blocking_quiet(what: &str, f: impl FnOnce() + Send + 'static) {
    if let Err(e) = tokio::task::spawn_blocking(f).await {
        tracing::error!(error = %e, "{what} panicked");
    }
}
