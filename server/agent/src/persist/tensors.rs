//! Safetensors files with several dtypes and string metadata, and the exact state of a ChaCha8
//! stream kept in that metadata (so a resumed trainer draws the same numbers).

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use super::{file_error, io_err, write_synced};
use crate::error::{AgentError, Result};

/// Borrowed tensor data of one of the dtypes these files use.
pub(crate) enum Data<'a> {
    F32(&'a [f32]),
    F64(&'a [f64]),
    U64(&'a [u64]),
    U32(&'a [u32]),
    U8(&'a [u8]),
}

impl Data<'_> {
    fn dtype(&self) -> Dtype {
        match self {
            Data::F32(_) => Dtype::F32,
            Data::F64(_) => Dtype::F64,
            Data::U64(_) => Dtype::U64,
            Data::U32(_) => Dtype::U32,
            Data::U8(_) => Dtype::U8,
        }
    }

    fn len(&self) -> usize {
        match self {
            Data::F32(d) => d.len(),
            Data::F64(d) => d.len(),
            Data::U64(d) => d.len(),
            Data::U32(d) => d.len(),
            Data::U8(d) => d.len(),
        }
    }

    fn to_le_bytes(&self) -> Vec<u8> {
        match self {
            Data::F32(d) => d.iter().flat_map(|v| v.to_le_bytes()).collect(),
            Data::F64(d) => d.iter().flat_map(|v| v.to_le_bytes()).collect(),
            Data::U64(d) => d.iter().flat_map(|v| v.to_le_bytes()).collect(),
            Data::U32(d) => d.iter().flat_map(|v| v.to_le_bytes()).collect(),
            Data::U8(d) => d.to_vec(),
        }
    }
}

/// Serialises named tensors (name, shape, data) and string metadata as one safetensors file;
/// `path` only names the file in errors.
pub(crate) fn tensor_bytes(
    path: &Path,
    tensors: &[(String, Vec<usize>, Data<'_>)],
    meta: HashMap<String, String>,
) -> Result<Vec<u8>> {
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
    Ok(safetensors::serialize(views, Some(meta))?)
}

/// [`tensor_bytes`] written to `path` and fsynced, for files inside a staging directory.
pub(crate) fn write_tensors(
    path: &Path,
    tensors: &[(String, Vec<usize>, Data<'_>)],
    meta: HashMap<String, String>,
) -> Result<()> {
    write_synced(path, &tensor_bytes(path, tensors, meta)?)
}

/// A safetensors file read into memory, with typed getters that check dtype and shape.
pub(crate) struct TensorFile {
    path: PathBuf,
    bytes: Vec<u8>,
    meta: HashMap<String, String>,
}

impl TensorFile {
    pub(crate) fn read(path: &Path) -> Result<Self> {
        let bytes = fs::read(path).map_err(|e| io_err(path, e))?;
        SafeTensors::deserialize(&bytes)
            .map_err(|e| file_error(path, format!("not a safetensors file: {e}")))?;
        let (_, header) = SafeTensors::read_metadata(&bytes)?;
        let meta = header.metadata().clone().unwrap_or_default();
        Ok(Self {
            path: path.to_path_buf(),
            bytes,
            meta,
        })
    }

    pub(crate) fn error(&self, reason: impl Into<String>) -> AgentError {
        file_error(&self.path, reason)
    }

    /// The string metadata of the header.
    pub(crate) fn meta(&self) -> &HashMap<String, String> {
        &self.meta
    }

    /// Metadata value `key`; missing is an error naming the file and the key.
    pub(crate) fn meta_str(&self, key: &str) -> Result<&str> {
        self.meta
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| self.error(format!("metadata `{key}` missing")))
    }

    /// Metadata value `key`, parsed.
    pub(crate) fn meta_parse<T: std::str::FromStr>(&self, key: &str) -> Result<T> {
        let s = self.meta_str(key)?;
        s.parse()
            .map_err(|_| self.error(format!("metadata `{key}` = {s:?} does not parse")))
    }

    /// Checks the `format` metadata.
    pub(crate) fn expect_format(&self, format: &str) -> Result<()> {
        let got = self.meta_str("format")?;
        if got == format {
            Ok(())
        } else {
            Err(self.error(format!("format {got:?}, expected {format:?}")))
        }
    }

    /// The data of f32 tensor `name`, checking its shape when `shape` is given.
    pub(crate) fn f32_data(&self, name: &str, shape: Option<&[usize]>) -> Result<Vec<f32>> {
        Ok(self.f32(name, shape)?.1)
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

    /// Tensor `name` of `dtype` decoded as little-endian `W`-byte values.
    fn values<const W: usize, T>(
        &self,
        name: &str,
        dtype: Dtype,
        shape: Option<&[usize]>,
        from_le: fn([u8; W]) -> T,
    ) -> Result<(Vec<usize>, Vec<T>)> {
        let (s, b) = self.raw(name, dtype, shape)?;
        let d = b
            .chunks_exact(W)
            .map(|c| {
                let mut w = [0; W];
                w.copy_from_slice(c);
                from_le(w)
            })
            .collect();
        Ok((s, d))
    }

    pub(crate) fn f32(
        &self,
        name: &str,
        shape: Option<&[usize]>,
    ) -> Result<(Vec<usize>, Vec<f32>)> {
        self.values(name, Dtype::F32, shape, f32::from_le_bytes)
    }

    pub(crate) fn f64(
        &self,
        name: &str,
        shape: Option<&[usize]>,
    ) -> Result<(Vec<usize>, Vec<f64>)> {
        self.values(name, Dtype::F64, shape, f64::from_le_bytes)
    }

    pub(crate) fn u64(
        &self,
        name: &str,
        shape: Option<&[usize]>,
    ) -> Result<(Vec<usize>, Vec<u64>)> {
        self.values(name, Dtype::U64, shape, u64::from_le_bytes)
    }

    pub(crate) fn u32(
        &self,
        name: &str,
        shape: Option<&[usize]>,
    ) -> Result<(Vec<usize>, Vec<u32>)> {
        self.values(name, Dtype::U32, shape, u32::from_le_bytes)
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
        let w = [u32::MAX, 0, 9];
        let b = [0_u8, 1, 1];
        let meta = HashMap::from([("k".to_string(), "v".to_string())]);
        write_tensors(
            &path,
            &[
                ("f".into(), vec![3], Data::F32(&f)),
                ("d".into(), vec![2, 1], Data::F64(&d)),
                ("u".into(), vec![2], Data::U64(&u)),
                ("w".into(), vec![3], Data::U32(&w)),
                ("b".into(), vec![3], Data::U8(&b)),
            ],
            meta.clone(),
        )
        .expect("write");
        let t = TensorFile::read(&path).expect("read");
        assert_eq!(t.meta(), &meta);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&t.f32("f", Some(&[3])).expect("f").1), bits(&f));
        assert_eq!(t.f64("d", None).expect("d"), (vec![2, 1], d.to_vec()));
        assert_eq!(t.u64("u", None).expect("u").1, u.to_vec());
        assert_eq!(t.u32("w", Some(&[3])).expect("w").1, w.to_vec());
        assert!(t.u32("u", None).is_err());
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
}
