//! The one error type of `hrl-server`. Its mapping to gRPC status codes lives in
//! `grpc/status.rs` (one exhaustive `match`).

use hrl_sim::SimError;

/// Everything that can go wrong in the server, from bad requests to start-up failures.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// A request field is missing, malformed or out of range; `field` is its path in the
    /// request (e.g. `actions[3].values[5]`).
    #[error("{field}: {reason}")]
    InvalidArgument {
        /// Path of the offending request field.
        field: String,
        /// What is wrong and what to send instead.
        reason: String,
    },
    /// The simulation rejected the input or failed (its message names the field).
    #[error(transparent)]
    Sim(#[from] SimError),
    /// No environment has this id (never created, or deleted).
    #[error("environment '{id}' not found")]
    EnvironmentNotFound {
        /// The id that was asked for.
        id: String,
    },
    /// A configured limit would be exceeded; the message names the config key.
    #[error("{message}")]
    LimitExceeded {
        /// What was too big, the limit, its config key and how to get under it.
        message: String,
    },
    /// The server is stopping and takes no new work.
    #[error("the server is shutting down")]
    ShuttingDown,
    /// An environment's worker thread stopped without answering (a bug; see the server log).
    #[error("environment '{id}': its worker thread stopped unexpectedly")]
    WorkerStopped {
        /// The environment whose worker is gone.
        id: String,
    },
    /// The configuration could not be read or is invalid.
    #[error("configuration: {0}")]
    Config(String),
    /// An operating-system call failed (binding the listener, spawning a thread, ...).
    #[error("{context}: {source}")]
    Io {
        /// What the server was doing.
        context: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The gRPC transport failed while serving.
    #[error("gRPC transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// Start-up failed (the self check that builds and steps one Ant, or building the
    /// reflection service), so the server cannot do work.
    #[error("start-up failed: {0}")]
    Startup(String),
}

impl ServerError {
    /// Shorthand for [`ServerError::InvalidArgument`].
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::InvalidArgument {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// Shorthand for [`ServerError::Io`].
    pub fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        Self::Io {
            context: context.into(),
            source,
        }
    }
}
