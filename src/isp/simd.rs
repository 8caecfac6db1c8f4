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

/// `out[2 i] = x[i]` and `out[2 i + 1] = y[i]` for every `i` of `x` (and `y`, as long).
/// Pair by pair the compiler leaves it scalar (it was a fifth of the chroma upsampling's
/// time); on x86-64 four pairs go through SSE2's unpacks (the baseline, no run-time check).
#[inline(always)]
pub(crate) fn interleave(x: &[f32], y: &[f32], out: &mut [f32]) {
    let n = x.len();
    let (x, y, out) = (&x[..n], &y[..n], &mut out[..2 * n]);
    #[cfg(not(target_arch = "x86_64"))]
    let done = 0;
    #[cfg(target_arch = "x86_64")]
    let done = {
        use std::arch::x86_64::*;
        let quads = out
            .chunks_exact_mut(8)
            .zip(x.chunks_exact(4).zip(y.chunks_exact(4)));
        for (d, (x, y)) in quads {
            // SAFETY: SSE2 is part of x86-64; each load reads 4 floats of a 4-float chunk and
            // each store writes 4 of the 8-float chunk.
            unsafe {
                let (vx, vy) = (_mm_loadu_ps(x.as_ptr()), _mm_loadu_ps(y.as_ptr()));
                _mm_storeu_ps(d.as_mut_ptr(), _mm_unpacklo_ps(vx, vy));
                _mm_storeu_ps(d.as_mut_ptr().add(4), _mm_unpackhi_ps(vx, vy));
            }
        }
        n / 4 * 4
    };
    for i in done..n {
        out[2 * i] = x[i];
        out[2 * i + 1] = y[i];
    }
}

/// The inverse of [`interleave`]: `even[i] = src[2 i]` and `odd[i] = src[2 i + 1]`, for the
/// `(src.len() + 1) / 2` even and `src.len() / 2` odd samples; SSE2 shuffles four pairs at a
/// time on x86-64.
#[inline(always)]
pub(crate) fn deinterleave(src: &[f32], even: &mut [f32], odd: &mut [f32]) {
    let n = src.len() / 2;
    let (even, odd) = (&mut even[..src.len() - n], &mut odd[..n]);
    #[cfg(not(target_arch = "x86_64"))]
    let done = 0;
    #[cfg(target_arch = "x86_64")]
    let done = {
        use std::arch::x86_64::*;
        let quads = src
            .chunks_exact(8)
            .zip(even.chunks_exact_mut(4).zip(odd.chunks_exact_mut(4)));
        for (s, (e, o)) in quads {
            // SAFETY: SSE2 is part of x86-64; the loads read the 8-float chunk and each store
            // writes a 4-float chunk.
            unsafe {
                let (a, b) = (_mm_loadu_ps(s.as_ptr()), _mm_loadu_ps(s.as_ptr().add(4)));
                _mm_storeu_ps(e.as_mut_ptr(), _mm_shuffle_ps::<0b10_00_10_00>(a, b));
                _mm_storeu_ps(o.as_mut_ptr(), _mm_shuffle_ps::<0b11_01_11_01>(a, b));
            }
        }
        n / 4 * 4
    };
    for i in done..n {
        even[i] = src[2 * i];
        odd[i] = src[2 * i + 1];
    }
    if src.len() % 2 == 1 {
        even[n] = src[2 * n];
    }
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
