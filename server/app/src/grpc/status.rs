//! The one mapping from [`ServerError`] to `tonic::Status`. Exhaustive on purpose: a new error
//! variant does not compile until someone decides its gRPC code.

use hrl_agent::AgentError;
use hrl_sim::SimError;
use tonic::{Code, Status};

use crate::error::ServerError;

fn sim_code(sim: &SimError) -> Code {
    match sim {
        SimError::InvalidArgument { .. } | SimError::UnknownArena { .. } => Code::InvalidArgument,
        // Inputs are validated before MuJoCo sees them, so a compile failure is our bug.
        SimError::ModelCompile(_) => Code::Internal,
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

/// The gRPC code of an error.
pub fn code(err: &ServerError) -> Code {
    // A full disk is a resource the operator can free, whichever layer ran into it.
    if err.is_disk_full() {
        return Code::ResourceExhausted;
    }
    match err {
        ServerError::InvalidArgument { .. } => Code::InvalidArgument,
        ServerError::Sim(sim) => sim_code(sim),
        ServerError::Agent(agent) => agent_code(agent),
        ServerError::EnvironmentNotFound { .. }
        | ServerError::OperationNotFound { .. }
        | ServerError::LibraryNotFound { .. }
        | ServerError::BatchNotFound { .. }
        | ServerError::AgentNotFound { .. } => Code::NotFound,
        ServerError::FailedPrecondition { .. } => Code::FailedPrecondition,
        ServerError::DataLoss { .. } => Code::DataLoss,
        ServerError::LimitExceeded { .. } => Code::ResourceExhausted,
        ServerError::DeadlineExceeded { .. } => Code::DeadlineExceeded,
        ServerError::CallCancelled { .. } => Code::Cancelled,
        // UNAVAILABLE tells clients to retry elsewhere or later, which is right while stopping.
        ServerError::ShuttingDown => Code::Unavailable,
        ServerError::WorkerStopped { .. }
        | ServerError::Database { .. }
        | ServerError::Store(_)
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
        Code::Internal | Code::DataLoss => {
            tracing::error!(code = ?code, %message, "request failed");
        }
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
        assert_eq!(
            code(&ServerError::OperationNotFound { id: "op-1".into() }),
            Code::NotFound
        );
        assert_eq!(
            code(&ServerError::precondition("already done")),
            Code::FailedPrecondition
        );
        assert_eq!(
            code(&ServerError::Agent(AgentError::InvalidConfig {
                field: "td3.total_steps",
                reason: "must be at least 1".into()
            })),
            Code::InvalidArgument
        );
        assert_eq!(
            code(&ServerError::Agent(AgentError::Checkpoint {
                path: "x".into(),
                reason: "bad".into()
            })),
            Code::DataLoss
        );
        let s = to_status(ServerError::EnvironmentNotFound { id: "x".into() });
        assert_eq!(s.code(), Code::NotFound);
        assert_eq!(s.message(), "environment 'x' not found");
    }
}
