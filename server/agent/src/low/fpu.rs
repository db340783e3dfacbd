//! Denormal flushing for the learner thread.
//!
//! Adam's second moment for weights feeding dead ReLUs decays geometrically into denormal floats
//! after a few hundred updates; arithmetic on denormals is microcoded on x86 and halved the update
//! rate in our measurements (see `TD3-NOTES.md`). Flushing them to zero changes results only for
//! values below ~1.2e-38, far under anything that matters to training.

/// Sets FTZ (flush-to-zero) and DAZ (denormals-are-zero) in this thread's MXCSR register.
///
/// Call it once at the start of every thread that runs TD3 updates (MXCSR is per thread; a
/// spawned thread starts from the process default, so rayon workers need it in their start
/// handler too). Returns `true` when the flags were set, `false` on targets other than x86_64,
/// where it does nothing. PyTorch's equivalent is `torch.set_flush_denormal(True)`.
#[allow(unsafe_code)]
pub fn enable_flush_denormals() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        const FTZ: u32 = 1 << 15;
        const DAZ: u32 = 1 << 6;
        let mut csr: u32 = 0;
        // SAFETY: `stmxcsr` stores the 32-bit MXCSR register into `csr`, a live, aligned local;
        // `ldmxcsr` loads it back with two mode bits set. Both touch only this thread's SSE
        // control state and that one local: no other memory, no stack, no flags. FTZ and DAZ
        // are supported by every x86_64 CPU, and the exception-mask bits are left as they were,
        // so no floating-point exception can be unmasked by this.
        unsafe {
            std::arch::asm!("stmxcsr [{p}]", p = in(reg) &mut csr, options(nostack, preserves_flags));
            csr |= FTZ | DAZ;
            std::arch::asm!("ldmxcsr [{p}]", p = in(reg) &csr, options(nostack, readonly, preserves_flags));
        }
        true
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn denormals_flush_after_enabling() {
        // Run on a fresh thread so the test harness thread keeps its default mode.
        let flushed = std::thread::spawn(|| {
            let tiny = std::hint::black_box(1.0e-38_f32);
            let before = std::hint::black_box(tiny) * std::hint::black_box(0.01_f32);
            assert!(
                before > 0.0,
                "denormal expected before enabling, got {before}"
            );
            assert!(enable_flush_denormals());
            let after = std::hint::black_box(tiny) * std::hint::black_box(0.01_f32);
            after == 0.0
        })
        .join()
        .expect("thread");
        assert!(flushed);
    }
}
