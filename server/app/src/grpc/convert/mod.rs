//! proto <-> domain conversion and request validation, one module per service, as free
//! functions (the orphan rule forbids `TryFrom` between two foreign types). Every error names
//! the request field.

pub mod environments;
pub mod frames;
pub mod operations;
pub mod videos;

/// Milliseconds since the epoch as a protobuf Timestamp.
pub fn timestamp(ms: i64) -> prost_types::Timestamp {
    prost_types::Timestamp {
        seconds: ms.div_euclid(1000),
        nanos: (ms.rem_euclid(1000) * 1_000_000) as i32,
    }
}
