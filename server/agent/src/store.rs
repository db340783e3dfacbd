//! Files of the behaviour library and of trainer checkpoints: safetensors with several dtypes,
//! small JSON files, and directories replaced atomically.
//!
//! A checkpoint or a library is a directory of several files that must stay consistent with one
//! another, so they are written into a staging directory next to the target and swapped in with
//! one `renameat2(RENAME_EXCHANGE)`: a reader sees the old directory or the new one, never a mix.
//! Where the filesystem refuses the exchange (or off Linux), the old directory is first renamed
//! aside; [`settle`] undoes an interruption between those two renames.

use std::collections::HashMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::{AgentError, Result};

pub(crate) fn io_err(path: &Path, source: std::io::Error) -> AgentError {
    AgentError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn file_error(path: &Path, reason: impl Into<String>) -> AgentError {
    AgentError::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Borrowed tensor data of one of the dtypes these files use.
pub(crate) enum Data<'a> {
    F32(&'a [f32]),
    F64(&'a [f64]),
    U64(&'a [u64]),
    U8(&'a [u8]),
}

impl Data<'_> {
    fn dtype(&self) -> Dtype {
        match self {
            Data::F32(_) => Dtype::F32,
            Data::F64(_) => Dtype::F64,
            Data::U64(_) => Dtype::U64,
            Data::U8(_) => Dtype::U8,
        }
    }

    fn len(&self) -> usize {
        match self {
            Data::F32(d) => d.len(),
            Data::F64(d) => d.len(),
            Data::U64(d) => d.len(),
            Data::U8(d) => d.len(),
        }
    }

    fn to_le_bytes(&self) -> Vec<u8> {
        match self {
            Data::F32(d) => d.iter().flat_map(|v| v.to_le_bytes()).collect(),
            Data::F64(d) => d.iter().flat_map(|v| v.to_le_bytes()).collect(),
            Data::U64(d) => d.iter().flat_map(|v| v.to_le_bytes()).collect(),
            Data::U8(d) => d.to_vec(),
        }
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

/// Serialises named tensors (name, shape, data) and string metadata as one safetensors file.
pub(crate) fn write_tensors(
    path: &Path,
    tensors: &[(String, Vec<usize>, Data<'_>)],
    meta: HashMap<String, String>,
) -> Result<()> {
    for (name, shape, data) in tensors {
        let n: usize = shape.iter().product();
        if n != data.len() {
            return Err(file_error(
                path,
                format!(
                    "tensor `{name}`: shape {shape:?} holds {n} values, data has {}",
                    data.len()
                ),
            ));
        }
    }
    let bytes: Vec<Vec<u8>> = tensors.iter().map(|(_, _, d)| d.to_le_bytes()).collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|((name, shape, data), b)| {
            Ok((
                name.clone(),
                TensorView::new(data.dtype(), shape.clone(), b)?,
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    let buf = safetensors::serialize(views, Some(meta))?;
    write_synced(path, &buf)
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

/// A safetensors file read into memory, with typed getters that check dtype and shape.
pub(crate) struct TensorFile {
    path: PathBuf,
    bytes: Vec<u8>,
}

impl TensorFile {
    pub(crate) fn read(path: &Path) -> Result<Self> {
        let bytes = fs::read(path).map_err(|e| io_err(path, e))?;
        SafeTensors::deserialize(&bytes)
            .map_err(|e| file_error(path, format!("not a safetensors file: {e}")))?;
        Ok(Self {
            path: path.to_path_buf(),
            bytes,
        })
    }

    pub(crate) fn error(&self, reason: impl Into<String>) -> AgentError {
        file_error(&self.path, reason)
    }

    /// The string metadata of the header.
    pub(crate) fn meta(&self) -> Result<HashMap<String, String>> {
        let (_, header) = SafeTensors::read_metadata(&self.bytes)?;
        Ok(header.metadata().clone().unwrap_or_default())
    }

    /// Whether a tensor of this name is present.
    pub(crate) fn has(&self, name: &str) -> Result<bool> {
        Ok(SafeTensors::deserialize(&self.bytes)?
            .names()
            .contains(&name))
    }

    fn raw(
        &self,
        name: &str,
        dtype: Dtype,
        shape: Option<&[usize]>,
    ) -> Result<(Vec<usize>, Vec<u8>)> {
        let st = SafeTensors::deserialize(&self.bytes)?;
        let view = st
            .tensor(name)
            .map_err(|_| self.error(format!("tensor `{name}` missing")))?;
        if view.dtype() != dtype {
            return Err(self.error(format!(
                "tensor `{name}` is {:?}, expected {dtype:?}",
                view.dtype()
            )));
        }
        if let Some(shape) = shape
            && view.shape() != shape
        {
            return Err(self.error(format!(
                "tensor `{name}` has shape {:?}, expected {shape:?}",
                view.shape()
            )));
        }
        Ok((view.shape().to_vec(), view.data().to_vec()))
    }

    pub(crate) fn f32(
        &self,
        name: &str,
        shape: Option<&[usize]>,
    ) -> Result<(Vec<usize>, Vec<f32>)> {
        let (s, b) = self.raw(name, Dtype::F32, shape)?;
        let d = b
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        Ok((s, d))
    }

    pub(crate) fn f64(
        &self,
        name: &str,
        shape: Option<&[usize]>,
    ) -> Result<(Vec<usize>, Vec<f64>)> {
        let (s, b) = self.raw(name, Dtype::F64, shape)?;
        let d = b
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect();
        Ok((s, d))
    }

    pub(crate) fn u64(
        &self,
        name: &str,
        shape: Option<&[usize]>,
    ) -> Result<(Vec<usize>, Vec<u64>)> {
        let (s, b) = self.raw(name, Dtype::U64, shape)?;
        let d = b
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect();
        Ok((s, d))
    }

    pub(crate) fn u8(&self, name: &str, shape: Option<&[usize]>) -> Result<(Vec<usize>, Vec<u8>)> {
        self.raw(name, Dtype::U8, shape)
    }
}

/// Records the exact position of a ChaCha8 stream in metadata under `prefix.{seed,stream,word_pos}`.
pub(crate) fn rng_to_meta(rng: &ChaCha8Rng, meta: &mut HashMap<String, String>, prefix: &str) {
    let seed: String = rng.get_seed().iter().map(|b| format!("{b:02x}")).collect();
    meta.insert(format!("{prefix}.seed"), seed);
    meta.insert(format!("{prefix}.stream"), rng.get_stream().to_string());
    meta.insert(format!("{prefix}.word_pos"), rng.get_word_pos().to_string());
}

/// The ChaCha8 stream [`rng_to_meta`] recorded, at the same position; `Err` says what is wrong.
pub(crate) fn rng_from_meta(
    meta: &HashMap<String, String>,
    prefix: &str,
) -> std::result::Result<ChaCha8Rng, String> {
    let get = |k: &str| {
        let key = format!("{prefix}.{k}");
        meta.get(&key)
            .ok_or_else(|| format!("metadata `{key}` missing"))
    };
    let hex = get("seed")?;
    let bad = || format!("metadata `{prefix}.seed` is not 64 hex digits");
    if hex.len() != 64 || !hex.is_ascii() {
        return Err(bad());
    }
    let mut seed = [0u8; 32];
    for (i, b) in seed.iter_mut().enumerate() {
        *b = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).map_err(|_| bad())?;
    }
    let stream: u64 = get("stream")?
        .parse()
        .map_err(|_| format!("metadata `{prefix}.stream` is not a number"))?;
    let word_pos: u128 = get("word_pos")?
        .parse()
        .map_err(|_| format!("metadata `{prefix}.word_pos` is not a number"))?;
    let mut rng = ChaCha8Rng::from_seed(seed);
    rng.set_stream(stream);
    rng.set_word_pos(word_pos);
    Ok(rng)
}

static STAGING_COUNTER: AtomicU64 = AtomicU64::new(0);

fn split_target(target: &Path) -> Result<(PathBuf, String)> {
    let name = target
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| {
            io_err(
                target,
                std::io::Error::other("path has no (UTF-8) final component"),
            )
        })?
        .to_string();
    let parent = match target.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((parent, name))
}

fn sync_dir(dir: &Path) -> Result<()> {
    // Persists the directory entries (new files, renames); on Linux a directory opens read-only.
    fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| io_err(dir, e))
}

/// Siblings of `target` left by an interrupted writer: `(.name.tmp-*, .name.old-*)`.
fn leftovers(parent: &Path, name: &str) -> (Vec<PathBuf>, Vec<PathBuf>) {
    let (tmp, old) = (format!(".{name}.tmp-"), format!(".{name}.old-"));
    let mut out = (Vec::new(), Vec::new());
    if let Ok(entries) = fs::read_dir(parent) {
        for e in entries.flatten() {
            let n = e.file_name();
            let Some(n) = n.to_str() else { continue };
            if n.starts_with(&tmp) {
                out.0.push(e.path());
            } else if n.starts_with(&old) {
                out.1.push(e.path());
            }
        }
    }
    out
}

/// Repairs what an interrupted [`Staging::commit`] may have left: if `target` is missing but the
/// old directory was renamed aside, it is put back. Readers call this before looking.
pub(crate) fn settle(target: &Path) -> Result<()> {
    let (parent, name) = split_target(target)?;
    if fs::symlink_metadata(target).is_err() {
        let (_, old) = leftovers(&parent, &name);
        if let Some(old) = old.into_iter().max() {
            tracing::warn!(target = %target.display(), from = %old.display(), "restoring directory after an interrupted replace");
            fs::rename(&old, target).map_err(|e| io_err(target, e))?;
        }
    }
    Ok(())
}

/// A staging directory beside `target`; [`Staging::commit`] swaps it into place atomically.
/// Dropped without a commit, it is removed. One writer per target at a time.
pub(crate) struct Staging {
    tmp: PathBuf,
    target: PathBuf,
    parent: PathBuf,
    name: String,
    committed: bool,
}

impl Staging {
    pub(crate) fn new(target: &Path) -> Result<Self> {
        let (parent, name) = split_target(target)?;
        fs::create_dir_all(&parent).map_err(|e| io_err(&parent, e))?;
        settle(target)?;
        // Staging directories of a writer that crashed are garbage: remove them.
        for stale in leftovers(&parent, &name).0 {
            let _ = fs::remove_dir_all(&stale);
        }
        let n = STAGING_COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = parent.join(format!(".{name}.tmp-{}-{n}", std::process::id()));
        fs::create_dir(&tmp).map_err(|e| io_err(&tmp, e))?;
        Ok(Self {
            tmp,
            target: target.to_path_buf(),
            parent,
            name,
            committed: false,
        })
    }

    /// Where to write the files.
    pub(crate) fn path(&self) -> &Path {
        &self.tmp
    }

    /// Makes the staged directory the target: fsync, then an atomic exchange (or the two-rename
    /// fallback), then the old contents are deleted.
    pub(crate) fn commit(mut self) -> Result<()> {
        sync_dir(&self.tmp)?;
        match fs::symlink_metadata(&self.target) {
            Err(_) => fs::rename(&self.tmp, &self.target).map_err(|e| io_err(&self.target, e))?,
            Ok(meta) if !meta.is_dir() => {
                return Err(io_err(
                    &self.target,
                    std::io::Error::other("exists and is not a directory"),
                ));
            }
            Ok(_) => {
                if exchange(&self.tmp, &self.target) {
                    // The staging path now holds the previous contents.
                    fs::remove_dir_all(&self.tmp).map_err(|e| io_err(&self.tmp, e))?;
                } else {
                    let n = STAGING_COUNTER.fetch_add(1, Ordering::Relaxed);
                    let old =
                        self.parent
                            .join(format!(".{}.old-{}-{n}", self.name, std::process::id()));
                    fs::rename(&self.target, &old).map_err(|e| io_err(&self.target, e))?;
                    fs::rename(&self.tmp, &self.target).map_err(|e| io_err(&self.target, e))?;
                    fs::remove_dir_all(&old).map_err(|e| io_err(&old, e))?;
                }
            }
        }
        self.committed = true;
        sync_dir(&self.parent)
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.tmp);
        }
    }
}

/// Atomically exchanges two existing paths; false where the platform or filesystem cannot.
#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> bool {
    use rustix::fs::{CWD, RenameFlags, renameat_with};
    match renameat_with(CWD, a, CWD, b, RenameFlags::EXCHANGE) {
        Ok(()) => true,
        Err(e) => {
            tracing::debug!(error = %e, "RENAME_EXCHANGE unavailable; replacing with two renames");
            false
        }
    }
}

#[cfg(not(target_os = "linux"))]
fn exchange(_: &Path, _: &Path) -> bool {
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tensors_round_trip_every_dtype_and_check_shapes() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("t.safetensors");
        let f = [1.5_f32, -0.0, f32::MIN_POSITIVE];
        let d = [std::f64::consts::PI, -1e300];
        let u = [u64::MAX, 7];
        let b = [0_u8, 1, 1];
        let meta = HashMap::from([("k".to_string(), "v".to_string())]);
        write_tensors(
            &path,
            &[
                ("f".into(), vec![3], Data::F32(&f)),
                ("d".into(), vec![2, 1], Data::F64(&d)),
                ("u".into(), vec![2], Data::U64(&u)),
                ("b".into(), vec![3], Data::U8(&b)),
            ],
            meta.clone(),
        )
        .expect("write");
        let t = TensorFile::read(&path).expect("read");
        assert_eq!(t.meta().expect("meta"), meta);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&t.f32("f", Some(&[3])).expect("f").1), bits(&f));
        assert_eq!(t.f64("d", None).expect("d"), (vec![2, 1], d.to_vec()));
        assert_eq!(t.u64("u", None).expect("u").1, u.to_vec());
        assert_eq!(t.u8("b", None).expect("b").1, b.to_vec());
        assert!(t.f32("f", Some(&[4])).is_err());
        assert!(t.f64("f", None).is_err());
        assert!(t.f32("missing", None).is_err());
        assert!(t.has("u").expect("has"));
        let bad = write_tensors(
            &path,
            &[("x".into(), vec![2], Data::F32(&f))],
            HashMap::new(),
        );
        assert!(bad.is_err());
    }

    #[test]
    fn rng_state_round_trips_mid_stream() {
        use rand::Rng;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        rng.set_stream(3);
        let _: [u32; 7] = rng.random();
        let mut meta = HashMap::new();
        rng_to_meta(&rng, &mut meta, "r");
        let mut back = rng_from_meta(&meta, "r").expect("restore");
        assert_eq!(back.random::<u64>(), rng.random::<u64>());
        meta.insert("r.seed".into(), "zz".into());
        assert!(rng_from_meta(&meta, "r").is_err());
    }

    #[test]
    fn staging_replaces_a_directory_whole_and_cleans_up() {
        let root = tempfile::tempdir().expect("tempdir");
        let target = root.path().join("ck");
        for (round, file) in ["a", "b"].iter().enumerate() {
            let s = Staging::new(&target).expect("staging");
            write_synced(&s.path().join(file), format!("{round}").as_bytes()).expect("write");
            s.commit().expect("commit");
        }
        let names: Vec<_> = fs::read_dir(&target)
            .expect("dir")
            .map(|e| e.expect("entry").file_name().into_string().expect("utf8"))
            .collect();
        assert_eq!(names, vec!["b".to_string()], "old contents must be gone");
        // An uncommitted staging directory disappears; only the target stays in the parent.
        let s = Staging::new(&target).expect("staging");
        write_synced(&s.path().join("c"), b"x").expect("write");
        drop(s);
        assert_eq!(fs::read_dir(root.path()).expect("root").count(), 1);
        // A replace interrupted between the fallback's two renames is repaired by `settle`.
        let old = root.path().join(".ck.old-1-1");
        fs::rename(&target, &old).expect("rename aside");
        settle(&target).expect("settle");
        assert!(target.join("b").exists());
        assert!(!old.exists());
    }
}
