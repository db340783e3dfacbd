//! Direct access to the f32 buffers behind candle CPU tensors.
//!
//! The TD3 update uses candle only for its matrix products (gemm with AVX-512 kernels); every
//! element-wise step (bias, ReLU, tanh, masks, Adam, Polyak) runs as one pass of plain Rust over
//! the tensor's buffer. That avoids candle's autograd graph and its one-allocation-per-op cost,
//! which dominated the idiomatic version (TD3-NOTES.md).

use std::cell::RefCell;

use candle_core::{CpuStorage, Device, InplaceOp1, Layout, Storage, Tensor};

use crate::error::Result;

fn not_cpu_f32(what: &str) -> candle_core::Error {
    candle_core::Error::Msg(format!("{what}: expected a contiguous f32 CPU tensor"))
}

/// Runs `f` on the contiguous f32 data of `t` without copying.
///
/// `f` must not touch `t` mutably (it holds the storage's read lock).
pub(crate) fn read<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let (storage, layout) = t.storage_and_layout();
    let Storage::Cpu(CpuStorage::F32(data)) = &*storage else {
        return Err(not_cpu_f32("read").into());
    };
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| not_cpu_f32("read"))?;
    Ok(f(&data[start..end]))
}

/// Runs `f` on the data of two tensors (which may share storage: both locks are read locks).
pub(crate) fn read2<R>(a: &Tensor, b: &Tensor, f: impl FnOnce(&[f32], &[f32]) -> R) -> Result<R> {
    read(a, |a| read(b, |b| f(a, b)))?
}

/// Copies the data of `t` out (tests, checkpoints).
pub(crate) fn to_vec(t: &Tensor) -> Result<Vec<f32>> {
    read(t, <[f32]>::to_vec)
}

struct WriteOp<F>(RefCell<Option<F>>);

impl<F: FnOnce(&mut [f32])> InplaceOp1 for WriteOp<F> {
    fn name(&self) -> &'static str {
        "hrl-write"
    }

    fn cpu_fwd(&self, storage: &mut CpuStorage, layout: &Layout) -> candle_core::Result<()> {
        let CpuStorage::F32(data) = storage else {
            return Err(not_cpu_f32("write"));
        };
        let (start, end) = layout
            .contiguous_offsets()
            .ok_or_else(|| not_cpu_f32("write"))?;
        let f = self
            .0
            .borrow_mut()
            .take()
            .ok_or_else(|| candle_core::Error::Msg("write op run twice".into()))?;
        f(&mut data[start..end]);
        Ok(())
    }
}

/// Runs `f` on the contiguous f32 data of `t`, in place.
///
/// `f` may read other tensors, never `t` itself or a view of its storage (that would deadlock
/// on the storage lock).
pub(crate) fn write<R>(t: &Tensor, f: impl FnOnce(&mut [f32]) -> R) -> Result<R> {
    let mut out = None;
    {
        let op = WriteOp(RefCell::new(Some(|s: &mut [f32]| out = Some(f(s)))));
        t.inplace_op1(&op)?;
    }
    out.ok_or_else(|| candle_core::Error::Msg("write op did not run".into()).into())
}

/// Wraps `data` (moved, not copied) as a CPU tensor of `shape`.
pub(crate) fn from_vec(data: Vec<f32>, shape: &[usize]) -> Result<Tensor> {
    Ok(Tensor::from_vec(data, shape, &Device::Cpu)?)
}

/// An element-wise loop to run at the widest vector width the CPU has, through [`vectorized`].
///
/// `run` must be `#[inline(always)]` and contain the loops themselves (no closures of its own
/// doing the work): only code inlined into pulp's `#[target_feature]` entry point is compiled for
/// AVX-512 / AVX2. A closure handed to such an entry point is inlined or not at LLVM's
/// discretion, and the profile showed the larger ones falling back to SSE2 or scalar code.
pub(crate) trait Kernel {
    /// What the kernel returns.
    type Output;
    /// The loops.
    fn run(self) -> Self::Output;
}

struct Dispatch<K>(K);

impl<K: Kernel> pulp::WithSimd for Dispatch<K> {
    type Output = K::Output;

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) -> K::Output {
        self.0.run()
    }
}

/// Runs `kernel` compiled for AVX-512, AVX2 or baseline SSE2, whichever this CPU has (detected
/// at run time), so plain loops auto-vectorise at full width while the binary still runs on
/// any x86_64.
#[inline(always)]
pub(crate) fn vectorized<K: Kernel>(kernel: K) -> K::Output {
    pulp::Arch::new().dispatch(Dispatch(kernel))
}
