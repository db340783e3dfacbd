//! The one error type of `hrl-sim`.

/// Everything that can go wrong in `hrl-sim`.
///
/// Every message names the offending field (as a dotted path, e.g. `maze.rows[3]`) and says what
/// a valid value looks like, so that the gRPC layer can hand it to a user unchanged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// A caller-supplied value is out of range, malformed, or of the wrong length.
    #[error("{field}: {reason}")]
    InvalidArgument {
        /// Dotted path of the offending field, e.g. `maze.rows[3]` or `action[2]`.
        field: String,
        /// What is wrong and what to send instead.
        reason: String,
    },
    /// A built-in arena name that does not exist.
    #[error("arena: unknown built-in arena {name:?}; known: {known}")]
    UnknownArena {
        /// The name that was asked for.
        name: String,
        /// Comma-separated list of the known names.
        known: String,
    },
    /// MuJoCo refused the generated model. This points to a bug in `hrl-sim` (inputs are
    /// validated before MuJoCo sees them), so the message carries MuJoCo's own words.
    #[error("model: MuJoCo could not compile the generated MJCF: {0}")]
    ModelCompile(String),
    /// A frame could not be rendered: no EGL device, or the GL context failed.
    #[error("render: {0}")]
    Render(String),
    /// A video could not be encoded or recorded.
    #[error("video: {0}")]
    Video(String),
}

impl SimError {
    /// Shorthand for [`SimError::InvalidArgument`].
    pub(crate) fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        SimError::InvalidArgument {
            field: field.into(),
            reason: reason.into(),
        }
    }
}
