//! The one error type of `hrl-server`, and its one exhaustive mapping to gRPC status codes
//! ([`ServerError::code`]); `grpc/status.rs` turns it into a `tonic::Status`.

use hrl_agent::AgentError;
use hrl_sim::SimError;
use tonic::Code;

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
    /// The agent library rejected the input or failed (training, loading, evaluating).
    #[error(transparent)]
    Agent(#[from] AgentError),
    /// No environment has this id (never created, or deleted).
    #[error("environment '{id}' not found")]
    EnvironmentNotFound {
        /// The id that was asked for.
        id: String,
    },
    /// No operation has this id.
    #[error("operation '{id}' not found")]
    OperationNotFound {
        /// The id that was asked for.
        id: String,
    },
    /// No behaviour library has this id (never trained, or deleted).
    #[error("library '{id}' not found")]
    LibraryNotFound {
        /// The id that was asked for.
        id: String,
    },
    /// No batch has this id.
    #[error("batch '{id}' not found")]
    BatchNotFound {
        /// The id that was asked for.
        id: String,
    },
    /// No agent has this id (never created, or deleted).
    #[error("agent '{id}' not found")]
    AgentNotFound {
        /// The id that was asked for.
        id: String,
    },
    /// The resource belongs to another user (`auth.tokens_file`); the message names both.
    #[error("{message}")]
    PermissionDenied {
        /// What was refused, and whose it is.
        message: String,
    },
    /// No live environment holds this lease.
    #[error("lease '{lease}' holds no environment (CreateEnvironmentRequest.lease names one)")]
    LeaseNotFound {
        /// The lease that was asked for.
        lease: String,
    },
    /// No video has this id (never recorded, or deleted).
    #[error("video '{id}' not found; ListVideos lists the videos")]
    VideoNotFound {
        /// The id that was asked for.
        id: String,
    },
    /// The request is valid but the resource's state does not allow it (cancelling a finished
    /// operation, evaluating a quarantined library, ...); the message says why.
    #[error("{message}")]
    FailedPrecondition {
        /// What is in the way and what to do instead.
        message: String,
    },
    /// Stored data is corrupt or missing (a checksum mismatch found while using it); the
    /// artefact has been quarantined.
    #[error("{message}")]
    DataLoss {
        /// Which artefact, what is wrong, where it was moved.
        message: String,
    },
    /// The SQLite database failed.
    #[error("database ({context}): {source}")]
    Database {
        /// What the server was doing.
        context: String,
        /// The underlying error.
        #[source]
        source: rusqlite::Error,
    },
    /// The store holds something this server cannot read (an unknown state, malformed JSON,
    /// a schema newer than this build).
    #[error("store: {0}")]
    Store(String),
    /// A configured limit would be exceeded; the message names the config key.
    #[error("{message}")]
    LimitExceeded {
        /// What was too big, the limit, its config key and how to get under it.
        message: String,
    },
    /// The call's deadline (`grpc-timeout`) passed before its work was done; the message says
    /// how far it got.
    #[error("{message}")]
    DeadlineExceeded {
        /// What was interrupted and how far it got.
        message: String,
    },
    /// The caller cancelled the call (or went away) before its work was done.
    #[error("{message}")]
    CallCancelled {
        /// What was interrupted and how far it got.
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
    /// A cluster engine's command (sbatch, squeue, scancel) could not be run or refused.
    #[error("{engine}: {message}")]
    Cluster {
        /// The command (`sbatch`, ...).
        engine: String,
        /// What it said, or why it could not be run.
        message: String,
    },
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

    /// Shorthand for [`ServerError::Database`].
    pub fn db(context: impl Into<String>, source: rusqlite::Error) -> Self {
        Self::Database {
            context: context.into(),
            source,
        }
    }

    /// Shorthand for [`ServerError::FailedPrecondition`].
    pub fn precondition(message: impl Into<String>) -> Self {
        Self::FailedPrecondition {
            message: message.into(),
        }
    }

    /// Shorthand for [`ServerError::Io`].
    pub fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        Self::Io {
            context: context.into(),
            source,
        }
    }

    /// The error of work that panicked: `context` (what was being done), `who` and the
    /// panic's message ("the run panicked: ...").
    pub fn panicked(context: &str, who: &str, panic: &(dyn std::any::Any + Send)) -> Self {
        let what = panic
            .downcast_ref::<&str>()
            .map(|s| (*s).to_owned())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".to_owned());
        Self::io(
            context,
            std::io::Error::other(format!("{who} panicked: {what}")),
        )
    }

    /// Whether the error is the data directory's file system being full (ENOSPC, EDQUOT, or
    /// SQLite's SQLITE_FULL): work that hit it waits and tries again instead of failing, since
    /// freeing space is all it takes.
    pub fn is_disk_full(&self) -> bool {
        fn io_full(e: &std::io::Error) -> bool {
            e.kind() == std::io::ErrorKind::StorageFull
                || e.kind() == std::io::ErrorKind::QuotaExceeded
                || matches!(e.raw_os_error(), Some(28 | 122))
        }
        match self {
            Self::Io { source, .. } => io_full(source),
            Self::Agent(AgentError::Io { source, .. }) => io_full(source),
            Self::Database { source, .. } => matches!(
                source.sqlite_error_code(),
                Some(rusqlite::ErrorCode::DiskFull)
            ),
            _ => false,
        }
    }
}

fn sim_code(sim: &SimError) -> Code {
    match sim {
        SimError::InvalidArgument { .. } | SimError::UnknownArena { .. } => Code::InvalidArgument,
        // Inputs are validated before MuJoCo sees them, so a compile failure is our bug.
        SimError::ModelCompile(_) => Code::Internal,
        // The server's machine cannot render (no EGL): its operator has to install it.
        SimError::Render(_) => Code::FailedPrecondition,
        // Frames are checked before they reach the encoder: a failure there is ours.
        SimError::Video(_) => Code::Internal,
    }
}

fn agent_code(agent: &AgentError) -> Code {
    match agent {
        // Requests are validated before the agent sees them; these reach a client only from
        // a spec or argument the server passed through unchanged.
        AgentError::InvalidConfig { .. } | AgentError::BadInput { .. } => Code::InvalidArgument,
        AgentError::Sim(sim) => sim_code(sim),
        // A run stopped because its observer (a cancel request) said so.
        AgentError::Cancelled => Code::Cancelled,
        // A library or checkpoint file that does not parse is corrupt data.
        AgentError::Checkpoint { .. } | AgentError::Safetensors(_) => Code::DataLoss,
        AgentError::EmptyReplay
        | AgentError::Io { .. }
        | AgentError::Candle(_)
        | AgentError::Diverged { .. }
        | AgentError::InvalidState(_) => Code::Internal,
    }
}

impl ServerError {
    /// The gRPC code of this error: the one mapping, exhaustive on purpose (a new variant does
    /// not compile until someone decides its code). Operations record it with their error.
    pub fn code(&self) -> Code {
        // A full disk is a resource the operator can free, whichever layer ran into it.
        if self.is_disk_full() {
            return Code::ResourceExhausted;
        }
        match self {
            ServerError::InvalidArgument { .. } => Code::InvalidArgument,
            ServerError::Sim(sim) => sim_code(sim),
            ServerError::Agent(agent) => agent_code(agent),
            ServerError::EnvironmentNotFound { .. }
            | ServerError::OperationNotFound { .. }
            | ServerError::LibraryNotFound { .. }
            | ServerError::BatchNotFound { .. }
            | ServerError::AgentNotFound { .. }
            | ServerError::VideoNotFound { .. }
            | ServerError::LeaseNotFound { .. } => Code::NotFound,
            ServerError::FailedPrecondition { .. } => Code::FailedPrecondition,
            ServerError::PermissionDenied { .. } => Code::PermissionDenied,
            ServerError::DataLoss { .. } => Code::DataLoss,
            ServerError::LimitExceeded { .. } => Code::ResourceExhausted,
            ServerError::DeadlineExceeded { .. } => Code::DeadlineExceeded,
            ServerError::CallCancelled { .. } => Code::Cancelled,
            // UNAVAILABLE tells clients to retry elsewhere or later, which is right while stopping
            // and while the cluster's controller does not answer.
            ServerError::ShuttingDown | ServerError::Cluster { .. } => Code::Unavailable,
            ServerError::WorkerStopped { .. }
            | ServerError::Database { .. }
            | ServerError::Store(_)
            | ServerError::Config(_)
            | ServerError::Io { .. }
            | ServerError::Transport(_)
            | ServerError::Startup(_) => Code::Internal,
        }
    }
}
