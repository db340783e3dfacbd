//! Typed clients for hrl-server.
//!
//! - [`Client`]: async (tokio), one method per RPC of `hrl.v1.EnvironmentService`,
//!   `BehaviourService`, `OperationService`, `AgentService` and `ExperimentService`, plus
//!   [`Client::health`], [`Client::wait_operation`] and [`Client::wait_batch`] (watch until
//!   done).
//! - [`BlockingClient`]: the same methods, blocking, for scripts.
//! - [`ClientError`]: every failure; server errors keep their gRPC code and message.
//!
//! ```no_run
//! # fn main() -> Result<(), hrl_client::ClientError> {
//! use hrl_client::{BlockingClient, builtin_arena, proto};
//! let client = BlockingClient::connect("http://127.0.0.1:50051")?;
//! let env = client.create_environment(proto::CreateEnvironmentRequest {
//!     arena: Some(builtin_arena("cross")),
//!     gear: 150,
//!     seed: 1,
//!     contact_forces: false,
//!     ..Default::default()
//! })?;
//! let out = client.step(&env.id, vec![vec![0.0; 8]; 100], false, true)?;
//! println!("steps {}", out.steps);
//! # Ok(()) }
//! ```

mod agents;
mod blocking;
mod client;
mod connect;
mod error;
mod experiments;
pub mod json;

pub use agents::Navigation;
pub use blocking::BlockingClient;
pub use client::{
    Client, ENVIRONMENT_SERVICE, MAX_MESSAGE_BYTES, builtin_arena, maze_arena,
    operation_state_name, step_request,
};
pub use connect::{CallMetadata, ConnectOptions, TOKEN_ENV, Transport};
pub use error::{ClientError, code_name};
pub use experiments::{batch_state_name, run_state_name};
/// The generated `hrl.v1` messages, re-exported so callers need no direct hrl-proto dependency.
pub use hrl_proto::v1 as proto;
/// The grpc.health.v1 serving status returned by [`Client::health`].
pub use tonic_health::pb::health_check_response::ServingStatus;
