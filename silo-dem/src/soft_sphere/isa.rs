//! The hot loops compiled twice: for the x86-64 baseline (SSE2) and for AVX2, chosen at run
//! time. The AVX2 code can hold a grain's 12 contact sums in three registers instead of six,
//! its three-operand (VEX) instructions save the register copies SSE2 needs, and it runs the
//! law four contacts wide. Fused multiply-add is not enabled, so both give the same bits
//! (`tests/isa.rs` checks it; `silo_mini`'s output is the same to the last digit). silo-mini
//! ran 4.8% faster with it on one thread (commit ce678c3; see `docs/decisions.md`).

use std::sync::atomic::{AtomicBool, Ordering};

/// Whether the AVX2 code may run (where the processor has it).
static ALLOWED: AtomicBool = AtomicBool::new(true);

/// Allows (the default) or forbids the AVX2 code for the whole process, for example to check
/// that both give the same bits.
pub fn allow_avx2(allowed: bool) {
    ALLOWED.store(allowed, Ordering::Relaxed);
}

/// The instruction set the hot loops run with now: `"avx2"` or `"baseline"`.
pub fn instruction_set() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        return "avx2";
    }
    "baseline"
}

/// Whether the AVX2 code runs: the processor has it (detected once, then cached) and it is
/// allowed.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn has_avx2() -> bool {
    ALLOWED.load(Ordering::Relaxed) && std::arch::is_x86_feature_detected!("avx2")
}

/// Runs `f` compiled for AVX2 where the processor has it, else as the baseline. Everything
/// `f` does that the compiler inlines into it (the engine marks its passes' loops
/// `#[inline(always)]`) is compiled for the processor chosen.
#[inline(always)]
pub(crate) fn fast<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: the processor supports AVX2, checked just above
        return unsafe { avx2(f) };
    }
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn avx2<R>(f: impl FnOnce() -> R) -> R {
    f()
}
