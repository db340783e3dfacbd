//! The one mapping from [`ServerError`] to `tonic::Status`. Exhaustive on purpose: a new error
//! variant does not compile until someone decides its gRPC code.

use hrl_sim::SimError;
use tonic::{Code, Status};

use crate::error::ServerError;

/// The gRPC code of an error.
pub fn code(err: &ServerError) -> Code {
    match err {
        ServerError::InvalidArgument { .. } => Code::InvalidArgument,
        ServerError::Sim(sim) => match sim {
            SimError::InvalidArgument { .. } | SimError::UnknownArena { .. } => {
                Code::InvalidArgument
            }
            // Inputs are validated before MuJoCo sees them, so a compile failure is our bug.
            SimError::ModelCompile(_) => Code::Internal,
        },
        ServerError::EnvironmentNotFound { .. } => Code::NotFound,
        ServerError::LimitExceeded { .. } => Code::ResourceExhausted,
        // UNAVAILABLE tells clients to retry elsewhere or later, which is right while stopping.
        ServerError::ShuttingDown => Code::Unavailable,
        ServerError::WorkerStopped { .. }
        | ServerError::Config(_)
        | ServerError::Io { .. }
        | ServerError::Transport(_)
        | ServerError::Startup(_) => Code::Internal,
    }
}

/// Converts an error for the wire and logs it: client mistakes at debug, server faults at
/// error (the RPC's span carries the method).
pub fn to_status(err: ServerError) -> Status {
    let code = code(&err);
    let message = err.to_string();
    match code {
        Code::Internal => tracing::error!(code = ?code, %message, "request failed"),
        _ => tracing::debug!(code = ?code, %message, "request rejected"),
    }
    Status::new(code, message)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes() {
        assert_eq!(
            code(&ServerError::invalid("gear", "must be 150 or 30")),
            Code::InvalidArgument
        );
        assert_eq!(
            code(&ServerError::EnvironmentNotFound { id: "x".into() }),
            Code::NotFound
        );
        assert_eq!(
            code(&ServerError::LimitExceeded {
                message: "m".into()
            }),
            Code::ResourceExhausted
        );
        assert_eq!(
            code(&ServerError::Sim(SimError::ModelCompile("x".into()))),
            Code::Internal
        );
        let s = to_status(ServerError::EnvironmentNotFound { id: "x".into() });
        assert_eq!(s.code(), Code::NotFound);
        assert_eq!(s.message(), "environment 'x' not found");
    }
}
