//! Generated types and service stubs for the gRPC package `hrl.v1`.
//!
//! The `.proto` sources live in `proto/hrl/v1/`; they are the API contract for every client.

#![allow(missing_docs, clippy::all, clippy::pedantic)]

/// Package `hrl.v1`.
pub mod v1 {
    tonic::include_proto!("hrl.v1");
}

/// Encoded `FileDescriptorSet` of every hrl.v1 file, for gRPC server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/hrl_descriptor.bin"));
