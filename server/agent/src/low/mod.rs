//! Low level (paper §2.2): the behaviour library and how it is learnt.
//!
//! - [`spec`] — what to train ([`LibrarySpec`](crate::LibrarySpec)); [`reward`] — the rewards;
//!   [`records`] — what training records (curves, progress, the trained actor);
//!   [`trainer`] — the TD3 loop of one behaviour ([`BehaviourTrainer`](crate::BehaviourTrainer)).
//! - [`td3`], `mlp`, `adam`, `replay`, `tensor` — TD3 itself: networks with a hand-written
//!   backward pass over candle matmuls, Adam, the replay buffer.
//! - [`shared`] — a whole library trained from one replay buffer ([`shared_replay`]),
//!   relabelled per behaviour.
//! - [`checkpoint`] — a trainer saved and resumed bit-exactly.
//! - [`kept`] — the policy kept from a behaviour's best evaluation during training.
//! - [`library`] — the trained policies with their manifest; [`evaluate`] measures them.

pub(crate) mod adam;
pub mod checkpoint;
pub mod evaluate;
pub(crate) mod fpu;
pub mod kept;
pub mod library;
pub(crate) mod mlp;
pub mod records;
pub(crate) mod replay;
pub mod reward;
pub mod shared;
pub mod shared_replay;
pub mod spec;
pub mod td3;
pub(crate) mod td3_config;
pub(crate) mod tensor;
pub mod trainer;
