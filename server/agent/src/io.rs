//! Checkpoint files: safetensors (f32 tensors + string metadata), written atomically.

use std::collections::HashMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::error::{AgentError, Result};

fn io_err(path: &Path, source: std::io::Error) -> AgentError {
    AgentError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Serialises `tensors` (name, shape, data) and `meta` as safetensors and writes the file
/// atomically: a temporary file in the same directory, fsync, then rename over `path`, so a crash
/// leaves either the old file or the new one, never half of one.
pub(crate) fn write_safetensors(
    path: &Path,
    tensors: &[(String, Vec<usize>, &[f32])],
    meta: HashMap<String, String>,
) -> Result<()> {
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, _, data)| data.iter().flat_map(|v| v.to_le_bytes()).collect())
        .collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|((name, shape, _), b)| {
            Ok((name.clone(), TensorView::new(Dtype::F32, shape.clone(), b)?))
        })
        .collect::<Result<Vec<_>>>()?;
    let buf = safetensors::serialize(views, Some(meta))?;
    let file_name = path
        .file_name()
        .ok_or_else(|| io_err(path, std::io::Error::other("path has no file name")))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(file_name);
    tmp_name.push(format!(".tmp-{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let result = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(&buf)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = fs::remove_file(&tmp);
        return Err(io_err(path, e));
    }
    Ok(())
}

/// A safetensors file read into memory: f32 tensors by name, and the metadata.
pub(crate) struct Checkpoint {
    path: PathBuf,
    tensors: HashMap<String, (Vec<usize>, Vec<f32>)>,
    meta: HashMap<String, String>,
}

impl Checkpoint {
    pub(crate) fn read(path: &Path) -> Result<Self> {
        let bytes = fs::read(path).map_err(|e| io_err(path, e))?;
        let st = SafeTensors::deserialize(&bytes)?;
        let (_, header) = SafeTensors::read_metadata(&bytes)?;
        let mut tensors = HashMap::new();
        for (name, view) in st.tensors() {
            if view.dtype() != Dtype::F32 {
                return Err(AgentError::Checkpoint {
                    path: path.to_path_buf(),
                    reason: format!("tensor `{name}` is {:?}, expected F32", view.dtype()),
                });
            }
            let data = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            tensors.insert(name, (view.shape().to_vec(), data));
        }
        Ok(Self {
            path: path.to_path_buf(),
            tensors,
            meta: header.metadata().clone().unwrap_or_default(),
        })
    }

    pub(crate) fn error(&self, reason: impl Into<String>) -> AgentError {
        AgentError::Checkpoint {
            path: self.path.clone(),
            reason: reason.into(),
        }
    }

    pub(crate) fn meta(&self, key: &str) -> Result<&str> {
        self.meta
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| self.error(format!("metadata `{key}` missing")))
    }

    pub(crate) fn meta_parse<T: std::str::FromStr>(&self, key: &str) -> Result<T> {
        let s = self.meta(key)?;
        s.parse()
            .map_err(|_| self.error(format!("metadata `{key}` = {s:?} does not parse")))
    }

    pub(crate) fn meta_usize(&self, key: &str) -> Result<usize> {
        self.meta_parse(key)
    }

    pub(crate) fn expect_format(&self, format: &str) -> Result<()> {
        let got = self.meta("format")?;
        if got == format {
            Ok(())
        } else {
            Err(self.error(format!("format {got:?}, expected {format:?}")))
        }
    }

    /// The data of tensor `name`, checking its shape when `shape` is given.
    pub(crate) fn tensor(&self, name: &str, shape: Option<&[usize]>) -> Result<Vec<f32>> {
        let (got, data) = self
            .tensors
            .get(name)
            .ok_or_else(|| self.error(format!("tensor `{name}` missing")))?;
        if let Some(shape) = shape
            && got.as_slice() != shape
        {
            return Err(self.error(format!(
                "tensor `{name}` has shape {got:?}, expected {shape:?}"
            )));
        }
        Ok(data.clone())
    }
}

/// The exact position of a ChaCha8 stream, so a restored RNG continues where the saved one was.
pub(crate) struct RngState {
    seed: [u8; 32],
    stream: u64,
    word_pos: u128,
}

impl RngState {
    pub(crate) fn of(rng: &ChaCha8Rng) -> Self {
        Self {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos(),
        }
    }

    pub(crate) fn restore(&self) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos);
        rng
    }

    pub(crate) fn insert(&self, meta: &mut HashMap<String, String>, prefix: &str) {
        let seed: String = self.seed.iter().map(|b| format!("{b:02x}")).collect();
        meta.insert(format!("{prefix}.seed"), seed);
        meta.insert(format!("{prefix}.stream"), self.stream.to_string());
        meta.insert(format!("{prefix}.word_pos"), self.word_pos.to_string());
    }

    pub(crate) fn read(ck: &Checkpoint, prefix: &str) -> Result<Self> {
        let key = format!("{prefix}.seed");
        let hex = ck.meta(&key)?;
        let bad = || ck.error(format!("metadata `{key}` is not 64 hex digits"));
        if hex.len() != 64 {
            return Err(bad());
        }
        let mut seed = [0u8; 32];
        for (i, b) in seed.iter_mut().enumerate() {
            *b = u8::from_str_radix(hex.get(2 * i..2 * i + 2).ok_or_else(bad)?, 16)
                .map_err(|_| bad())?;
        }
        Ok(Self {
            seed,
            stream: ck.meta_parse(&format!("{prefix}.stream"))?,
            word_pos: ck.meta_parse(&format!("{prefix}.word_pos"))?,
        })
    }
}
