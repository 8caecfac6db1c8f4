//! Wider vectors where the CPU has them, with the same bytes out.
//!
//! The kernels are written once, as plain loops the compiler vectorises. Built for the x86-64
//! baseline they get 4-lane SSE2; most vision boxes have AVX2, which doubles the lanes and
//! has the float-to-int and blend instructions the tone and demosaic loops need. `dispatch!`
//! compiles a kernel call a second time with AVX2 enabled and picks the copy at run time.
//!
//! Why the bytes do not change: only `avx2` is enabled, never `fma`. Rust does not contract
//! `a * b + c` into a fused multiply-add on its own, so every float operation rounds exactly as
//! in the baseline build, and replay stays deterministic across machines (checked by running
//! the golden-hash replay with `PINHOLE_SIMD=baseline`).

use std::sync::OnceLock;

/// Whether the AVX2 copies run: the CPU has AVX2 and `PINHOLE_SIMD` is not `baseline`.
#[inline]
pub fn use_avx2() -> bool {
    static USE: OnceLock<bool> = OnceLock::new();
    *USE.get_or_init(|| {
        let forced_off = std::env::var("PINHOLE_SIMD").is_ok_and(|v| v == "baseline");
        #[cfg(target_arch = "x86_64")]
        let has = std::arch::is_x86_feature_detected!("avx2");
        #[cfg(not(target_arch = "x86_64"))]
        let has = false;
        has && !forced_off
    })
}

/// Which code path the kernels take, for reports.
pub fn level() -> &'static str {
    if use_avx2() {
        "avx2"
    } else {
        "baseline"
    }
}

/// Runs `f` in a function compiled with AVX2 enabled. Everything `f` inlines (kernels mark
/// their bodies `#[inline(always)]`) is compiled for AVX2 too.
///
/// # Safety
/// The CPU must support AVX2 (`use_avx2()`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub unsafe fn run_avx2<R>(f: impl FnOnce() -> R) -> R {
    f()
}

/// `dispatch!(expr)`: evaluates `expr` through the AVX2 copy when `use_avx2()`, else as is.
/// `expr` should be a call of an `#[inline(always)]` kernel body.
macro_rules! dispatch {
    ($e:expr) => {{
        #[cfg(target_arch = "x86_64")]
        {
            if $crate::isp::simd::use_avx2() {
                // SAFETY: `use_avx2` checked that the CPU has AVX2.
                unsafe {
                    $crate::isp::simd::run_avx2(
                        #[inline(always)]
                        || $e,
                    )
                }
            } else {
                $e
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            $e
        }
    }};
}
pub(crate) use dispatch;
