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

/// The canonical upper-case name of a gRPC code, as grpcurl and the gRPC docs print it
/// (server metrics labels and client error messages share this one table).
pub fn code_name(code: tonic::Code) -> &'static str {
    use tonic::Code;
    match code {
        Code::Ok => "OK",
        Code::Cancelled => "CANCELLED",
        Code::Unknown => "UNKNOWN",
        Code::InvalidArgument => "INVALID_ARGUMENT",
        Code::DeadlineExceeded => "DEADLINE_EXCEEDED",
        Code::NotFound => "NOT_FOUND",
        Code::AlreadyExists => "ALREADY_EXISTS",
        Code::PermissionDenied => "PERMISSION_DENIED",
        Code::ResourceExhausted => "RESOURCE_EXHAUSTED",
        Code::FailedPrecondition => "FAILED_PRECONDITION",
        Code::Aborted => "ABORTED",
        Code::OutOfRange => "OUT_OF_RANGE",
        Code::Unimplemented => "UNIMPLEMENTED",
        Code::Internal => "INTERNAL",
        Code::Unavailable => "UNAVAILABLE",
        Code::DataLoss => "DATA_LOSS",
        Code::Unauthenticated => "UNAUTHENTICATED",
    }
}
