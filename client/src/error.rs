//! The one error type of this crate.

pub use hrl_proto::code_name;

/// What can go wrong talking to an hrl-server.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The server URL could not be parsed (it must look like `http://HOST:PORT`).
    #[error("invalid server URL '{url}': {message}")]
    InvalidUrl {
        /// The URL as given.
        url: String,
        /// Why it was rejected.
        message: String,
    },
    /// No connection could be made to the server.
    #[error("cannot connect to {url}: {message} (is hrl-server running there?)")]
    Connect {
        /// The URL we tried.
        url: String,
        /// The transport error and its causes, joined with ": ".
        message: String,
    },
    /// The server answered with a non-OK gRPC status; `code` and `message` are kept as sent.
    #[error("{}: {message}", code_name(*.code))]
    Rpc {
        /// The gRPC status code.
        code: tonic::Code,
        /// The server's message (it names the offending field).
        message: String,
    },
    /// A connection option (token, CA file, ...) is unusable.
    #[error("invalid {option}: {message}")]
    InvalidOption {
        /// Which option.
        option: &'static str,
        /// What is wrong with it.
        message: String,
    },
    /// A file the client writes (a downloaded video) could not be written.
    #[error("{context}: {source}")]
    Io {
        /// What was being written.
        context: String,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// The blocking client could not start its tokio runtime.
    #[error("cannot start the client runtime: {0}")]
    Runtime(#[source] std::io::Error),
}

impl ClientError {
    /// The gRPC code when the server answered with an error status, else `None`.
    pub fn code(&self) -> Option<tonic::Code> {
        match self {
            Self::Rpc { code, .. } => Some(*code),
            Self::InvalidUrl { .. }
            | Self::Connect { .. }
            | Self::InvalidOption { .. }
            | Self::Io { .. }
            | Self::Runtime(_) => None,
        }
    }
}

impl From<tonic::Status> for ClientError {
    fn from(status: tonic::Status) -> Self {
        // tonic reports its own client-side deadline (grpc-timeout) as CANCELLED "Timeout
        // expired"; it is a deadline, so say DEADLINE_EXCEEDED as every other gRPC client does.
        let timed_out = status.code() == tonic::Code::Cancelled && {
            let mut cur = std::error::Error::source(&status);
            let mut found = false;
            while let Some(e) = cur {
                found |= e.downcast_ref::<tonic::TimeoutExpired>().is_some();
                cur = e.source();
            }
            found
        };
        if timed_out {
            return Self::Rpc {
                code: tonic::Code::DeadlineExceeded,
                message: "the call's deadline passed before the server answered (the server \
                          stops the call's work at its deadline)"
                    .to_owned(),
            };
        }
        Self::Rpc {
            code: status.code(),
            message: status.message().to_owned(),
        }
    }
}

/// Joins an error and all its sources into one line, so transport errors say what failed.
pub(crate) fn error_chain(err: &(dyn std::error::Error + 'static)) -> String {
    let mut out = err.to_string();
    let mut cur = err.source();
    while let Some(e) = cur {
        let s = e.to_string();
        // hyper and tonic often repeat the inner message; keep the line short.
        if !out.contains(&s) {
            out.push_str(": ");
            out.push_str(&s);
        }
        cur = e.source();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rpc_error_keeps_code_and_message() {
        let e = ClientError::from(tonic::Status::not_found("environment 'x' not found"));
        assert_eq!(e.code(), Some(tonic::Code::NotFound));
        assert_eq!(e.to_string(), "NOT_FOUND: environment 'x' not found");
    }

    #[test]
    fn code_names_are_canonical() {
        assert_eq!(code_name(tonic::Code::InvalidArgument), "INVALID_ARGUMENT");
        assert_eq!(
            code_name(tonic::Code::ResourceExhausted),
            "RESOURCE_EXHAUSTED"
        );
    }
}
