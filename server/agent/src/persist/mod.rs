//! Files the agent writes: one atomic file writer ([`write_atomic`]), JSON, safetensors
//! ([`tensors`]), and directories replaced whole ([`staging`]).
//!
//! A single file (a graph, a dynamics manifest, a TD3 or replay checkpoint) is written to a
//! temporary file beside it, fsynced and renamed over it. A checkpoint or a library is a
//! directory of several files that must stay consistent with one another: see [`staging`].

pub(crate) mod staging;
pub(crate) mod tensors;

use std::fs;
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::{AgentError, Result};

pub(crate) use staging::{Staging, settle};
pub(crate) use tensors::{
    Data, TensorFile, rng_from_meta, rng_to_meta, tensor_bytes, write_tensors,
};

pub(crate) fn io_err(path: &Path, source: std::io::Error) -> AgentError {
    AgentError::Io {
        path: path.to_path_buf(),
        source,
    }
}

pub(crate) fn file_error(path: &Path, reason: impl Into<String>) -> AgentError {
    AgentError::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Writes `bytes` to `path` and fsyncs it (no rename: callers write into a staging directory).
pub(crate) fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    (|| {
        let mut f = fs::File::create(path)?;
        f.write_all(bytes)?;
        f.sync_all()
    })()
    .map_err(|e| io_err(path, e))
}

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, fsync, rename,
/// fsync of the directory. A crash leaves the old file or the new one, never half of one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::other("path has no file name"))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    // Unique per writer, so two threads saving the same file never share a temporary.
    tmp_name.push(format!(
        ".tmp-{}-{}",
        std::process::id(),
        TMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let tmp = path.with_file_name(tmp_name);
    let result = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)?;
        // Makes the rename itself durable.
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        fs::File::open(dir)?.sync_all()
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// [`write_atomic`] with the agent's error (naming the file).
pub(crate) fn replace_file(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, bytes).map_err(|e| io_err(path, e))
}

/// Serialises `value` as pretty JSON into `path` (fsynced).
pub(crate) fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value)
        .map_err(|e| file_error(path, format!("cannot serialise to JSON: {e}")))?;
    text.push('\n');
    write_synced(path, text.as_bytes())
}

/// Reads and parses a JSON file; parse errors name the file and the position.
pub(crate) fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = fs::read_to_string(path).map_err(|e| io_err(path, e))?;
    serde_json::from_str(&text).map_err(|e| file_error(path, format!("invalid JSON: {e}")))
}
