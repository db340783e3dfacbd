//! The hierarchical agent of Gothoskar et al., "From proprioception to long-horizon planning in
//! novel environments": for now its low level, the TD3 learner behind each behaviour.
//!
//! - [`Td3`] — policy, twin critics, targets and Adam, updated exactly as Spinning Up's TD3,
//!   with a hand-written backward pass over candle matmuls (see `mlp`).
//! - [`ReplayBuffer`] / [`Batch`] — flat f32 ring buffer with seeded sampling.
//! - [`Td3Config`] — every hyperparameter, defaults from the paper's table.
//! - [`enable_flush_denormals`] — call on each learner thread (FTZ|DAZ).
//!
//! Matrix products run through candle's gemm, which starts rayon threads unless
//! `RAYON_NUM_THREADS=1` is set in the process environment; one thread per learner was the
//! fastest here (TD3-NOTES.md). Binaries should also install mimalloc as the global allocator:
//! each update allocates a few hundred kB of activations, which glibc serves with page faults.

mod adam;
mod config;
mod error;
mod fpu;
mod io;
mod mlp;
mod replay;
mod td3;
mod tensor;

pub use config::Td3Config;
pub use error::{AgentError, Result};
pub use fpu::enable_flush_denormals;
pub use replay::{Batch, ReplayBuffer};
pub use td3::{Td3, UpdateStats};
