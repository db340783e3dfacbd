//! [`ServerError`] as a `tonic::Status`: the code from [`ServerError::code`], the message, and
//! one log line. Handlers use plain `?`.

use tonic::{Code, Status};

use crate::error::ServerError;

/// Converts an error for the wire and logs it: client mistakes at debug, server faults at
/// error (the RPC's span carries the method).
impl From<ServerError> for Status {
    fn from(err: ServerError) -> Self {
        to_status(err)
    }
}

fn to_status(err: ServerError) -> Status {
    let code = err.code();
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
    use hrl_agent::AgentError;
    use hrl_sim::SimError;

    use super::*;

    #[test]
    fn codes() {
        assert_eq!(
            (ServerError::invalid("gear", "must be 150 or 30")).code(),
            Code::InvalidArgument
        );
        assert_eq!(
            (ServerError::EnvironmentNotFound { id: "x".into() }).code(),
            Code::NotFound
        );
        assert_eq!(
            (ServerError::LimitExceeded {
                message: "m".into()
            })
            .code(),
            Code::ResourceExhausted
        );
        assert_eq!(
            (ServerError::Sim(SimError::ModelCompile("x".into()))).code(),
            Code::Internal
        );
        assert_eq!(
            (ServerError::OperationNotFound { id: "op-1".into() }).code(),
            Code::NotFound
        );
        assert_eq!(
            (ServerError::precondition("already done")).code(),
            Code::FailedPrecondition
        );
        assert_eq!(
            (ServerError::Agent(AgentError::InvalidConfig {
                field: "td3.total_steps",
                reason: "must be at least 1".into()
            }))
            .code(),
            Code::InvalidArgument
        );
        assert_eq!(
            (ServerError::Agent(AgentError::Checkpoint {
                path: "x".into(),
                reason: "bad".into()
            }))
            .code(),
            Code::DataLoss
        );
        let s = Status::from(ServerError::EnvironmentNotFound { id: "x".into() });
        assert_eq!(s.code(), Code::NotFound);
        assert_eq!(s.message(), "environment 'x' not found");
    }
}
