//! The crate's single error type.

use std::path::PathBuf;

/// Everything that can go wrong in `hrl-agent`.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A configuration value is out of range; `field` names it as it is spelled in the config.
    #[error("invalid config field `{field}`: {reason}")]
    InvalidConfig {
        /// The config field at fault.
        field: &'static str,
        /// What is wrong with it and what would be accepted.
        reason: String,
    },
    /// An argument has the wrong size or value; `field` names it.
    #[error("bad input `{field}`: expected {expected}, got {got}")]
    BadInput {
        /// The argument or batch field at fault.
        field: &'static str,
        /// What was expected.
        expected: String,
        /// What was given.
        got: String,
    },
    /// Sampling was asked of a replay buffer that holds no transitions yet.
    #[error("replay buffer is empty: push transitions before sampling")]
    EmptyReplay,
    /// A checkpoint file does not match what this code expects (missing tensor, wrong shape, ...).
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The file being read.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// Reading or writing a file failed.
    #[error("i/o on {path}: {source}")]
    Io {
        /// The file involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A tensor operation failed (a bug in this crate rather than bad input: inputs are checked
    /// before they reach candle).
    #[error("tensor operation: {0}")]
    Candle(#[from] candle_core::Error),
    /// The safetensors codec rejected a file or a tensor.
    #[error("safetensors: {0}")]
    Safetensors(#[from] safetensors::SafeTensorError),
    /// The simulator refused a configuration or an action (its message names the field).
    #[error("simulation: {0}")]
    Sim(#[from] hrl_sim::SimError),
    /// Training produced a non-finite value (a diverged critic, a blown-up reward); continuing
    /// would only write garbage into checkpoints.
    #[error("training diverged at env step {env_step}: {what} is {value}")]
    Diverged {
        /// Environment steps done when it was noticed.
        env_step: u64,
        /// The quantity that went bad (e.g. `critic_loss`).
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// An operation was asked of an object whose state does not allow it (stepping a finished
    /// navigation, a dynamics set whose size differs from the behaviour library, ...).
    #[error("{0}")]
    InvalidState(String),
    /// A task's observer asked the run to stop ([`crate::tasks::TaskObserver::progress`]
    /// returned false); nothing after that step was done.
    #[error("cancelled by the observer")]
    Cancelled,
}

/// Result alias for this crate.
pub type Result<T, E = AgentError> = std::result::Result<T, E>;

/// Checks that `got` elements were given where `expected` were needed.
pub(crate) fn check_len(field: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(AgentError::BadInput {
            field,
            expected: format!("{expected} values"),
            got: format!("{got}"),
        })
    }
}
