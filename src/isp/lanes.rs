//! Eight f32 lanes with explicit AVX2 and a portable twin that rounds identically.
//!
//! Why not only plain loops the compiler vectorises, as the other kernels are written: the
//! denoiser's patch transforms keep 64 vectors live through nested butterflies, and there the
//! auto-vectoriser chose shuffles and half-width registers and ran slower than scalar code.
//! Kernels written against [`Lanes`] say which operation happens on which lane; the AVX2 copy is
//! one instruction per call. Both implementations use only IEEE add, sub, mul, div, max,
//! bitwise masks and exact integer operations on the lanes' bits (never fused multiply-add: it
//! saved the AVX2 path 7% and made the portable one, which has no FMA instruction on x86-64's
//! baseline, five times slower), so they give the same bits.

/// Number of lanes.
pub const LANES: usize = 8;

/// Eight f32 lanes. A mask is a vector whose lanes are all ones or all zeros.
pub trait Lanes: Copy {
    fn splat(v: f32) -> Self;
    /// Lanes `s[o..o + 8]`; panics if out of range (kernels index within checked buffers).
    fn load(s: &[f32], o: usize) -> Self;
    fn store(self, s: &mut [f32], o: usize);
    /// [`Lanes::load`] without the range check, for inner loops whose caller checked the
    /// whole range once (a check per load cost the denoiser a quarter of its time).
    ///
    /// # Safety
    /// `o + LANES <= s.len()`.
    unsafe fn load_unchecked(s: &[f32], o: usize) -> Self;
    /// [`Lanes::store`] without the range check.
    ///
    /// # Safety
    /// `o + LANES <= s.len()`.
    unsafe fn store_unchecked(self, s: &mut [f32], o: usize);
    fn from_array(a: [f32; LANES]) -> Self;
    fn to_array(self) -> [f32; LANES];
    fn add(self, b: Self) -> Self;
    fn sub(self, b: Self) -> Self;
    fn mul(self, b: Self) -> Self;
    fn div(self, b: Self) -> Self;
    /// All-ones lanes where `|self| >= t`.
    fn abs_ge(self, t: Self) -> Self;
    /// Bitwise and: keeps lanes where `m` is a mask of ones.
    fn and(self, m: Self) -> Self;
    /// All-ones lanes where `self > b` (false for NaN).
    fn gt(self, b: Self) -> Self;
    /// `self` where `self > b`, else `b` (so `b` for NaN), as the x86 instruction does.
    fn max(self, b: Self) -> Self;
    /// Integer lanes: `self + b` on the lanes' bits as i32.
    fn add_i32(self, b: Self) -> Self;
    /// Whether any lane has its sign bit set (for a mask: whether any lane is set).
    fn any(self) -> bool;

    /// Integer lanes: `self - b` on the lanes' bits as i32 (a mask of ones is -1, so subtracting
    /// masks counts them).
    fn sub_i32(self, b: Self) -> Self;
    /// Integer lanes: the lanes' bits as i32, to f32.
    fn i32_to_f32(self) -> Self;

    #[inline(always)]
    fn scale(self, s: f32) -> Self {
        self.mul(Self::splat(s))
    }
}

/// The portable implementation.
#[derive(Clone, Copy, Debug)]
pub struct Portable([f32; LANES]);

impl Lanes for Portable {
    #[inline(always)]
    fn splat(v: f32) -> Self {
        Self([v; LANES])
    }
    #[inline(always)]
    fn load(s: &[f32], o: usize) -> Self {
        let mut a = [0f32; LANES];
        a.copy_from_slice(&s[o..o + LANES]);
        Self(a)
    }
    #[inline(always)]
    fn store(self, s: &mut [f32], o: usize) {
        s[o..o + LANES].copy_from_slice(&self.0);
    }
    #[inline(always)]
    unsafe fn load_unchecked(s: &[f32], o: usize) -> Self {
        debug_assert!(o + LANES <= s.len());
        // SAFETY: the caller guarantees the range; `[f32; LANES]` has f32 alignment.
        Self(unsafe { std::ptr::read_unaligned(s.as_ptr().add(o) as *const [f32; LANES]) })
    }
    #[inline(always)]
    unsafe fn store_unchecked(self, s: &mut [f32], o: usize) {
        debug_assert!(o + LANES <= s.len());
        // SAFETY: as above.
        unsafe { std::ptr::write_unaligned(s.as_mut_ptr().add(o) as *mut [f32; LANES], self.0) }
    }
    #[inline(always)]
    fn from_array(a: [f32; LANES]) -> Self {
        Self(a)
    }
    #[inline(always)]
    fn to_array(self) -> [f32; LANES] {
        self.0
    }
    #[inline(always)]
    fn add(mut self, b: Self) -> Self {
        for i in 0..LANES {
            self.0[i] += b.0[i];
        }
        self
    }
    #[inline(always)]
    fn sub(mut self, b: Self) -> Self {
        for i in 0..LANES {
            self.0[i] -= b.0[i];
        }
        self
    }
    #[inline(always)]
    fn mul(mut self, b: Self) -> Self {
        for i in 0..LANES {
            self.0[i] *= b.0[i];
        }
        self
    }
    #[inline(always)]
    fn div(mut self, b: Self) -> Self {
        for i in 0..LANES {
            self.0[i] /= b.0[i];
        }
        self
    }
    #[inline(always)]
    fn abs_ge(mut self, t: Self) -> Self {
        for i in 0..LANES {
            self.0[i] = f32::from_bits(if self.0[i].abs() >= t.0[i] { !0 } else { 0 });
        }
        self
    }
    #[inline(always)]
    fn and(mut self, m: Self) -> Self {
        for i in 0..LANES {
            self.0[i] = f32::from_bits(self.0[i].to_bits() & m.0[i].to_bits());
        }
        self
    }
    #[inline(always)]
    fn gt(mut self, b: Self) -> Self {
        for i in 0..LANES {
            self.0[i] = f32::from_bits(if self.0[i] > b.0[i] { !0 } else { 0 });
        }
        self
    }
    #[inline(always)]
    fn any(self) -> bool {
        self.0.iter().any(|v| v.is_sign_negative())
    }
    #[inline(always)]
    fn max(mut self, b: Self) -> Self {
        for i in 0..LANES {
            self.0[i] = if self.0[i] > b.0[i] {
                self.0[i]
            } else {
                b.0[i]
            };
        }
        self
    }
    #[inline(always)]
    fn add_i32(mut self, b: Self) -> Self {
        for i in 0..LANES {
            self.0[i] = f32::from_bits(self.0[i].to_bits().wrapping_add(b.0[i].to_bits()));
        }
        self
    }
    #[inline(always)]
    fn sub_i32(mut self, b: Self) -> Self {
        for i in 0..LANES {
            self.0[i] = f32::from_bits(self.0[i].to_bits().wrapping_sub(b.0[i].to_bits()));
        }
        self
    }
    #[inline(always)]
    fn i32_to_f32(mut self) -> Self {
        for i in 0..LANES {
            self.0[i] = self.0[i].to_bits() as i32 as f32;
        }
        self
    }
}

#[cfg(target_arch = "x86_64")]
pub use avx2::Avx2;

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{Lanes, LANES};
    use std::arch::x86_64::*;

    /// The AVX2 implementation. Only construct it (and call kernels generic over it) from code
    /// compiled with AVX2 enabled after `simd::use_avx2()` said yes.
    #[derive(Clone, Copy, Debug)]
    pub struct Avx2(__m256);

    // SAFETY (every `unsafe` below): these methods are only reached from functions compiled with
    // `#[target_feature(enable = "avx2")]` that run after the CPU was checked, and the unaligned
    // loads and stores are bounds-checked first (the `_unchecked` ones by their callers).
    impl Lanes for Avx2 {
        #[inline(always)]
        fn splat(v: f32) -> Self {
            Self(unsafe { _mm256_set1_ps(v) })
        }
        #[inline(always)]
        fn load(s: &[f32], o: usize) -> Self {
            let s = &s[o..o + LANES];
            Self(unsafe { _mm256_loadu_ps(s.as_ptr()) })
        }
        #[inline(always)]
        fn store(self, s: &mut [f32], o: usize) {
            let s = &mut s[o..o + LANES];
            unsafe { _mm256_storeu_ps(s.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        unsafe fn load_unchecked(s: &[f32], o: usize) -> Self {
            debug_assert!(o + LANES <= s.len());
            Self(unsafe { _mm256_loadu_ps(s.as_ptr().add(o)) })
        }
        #[inline(always)]
        unsafe fn store_unchecked(self, s: &mut [f32], o: usize) {
            debug_assert!(o + LANES <= s.len());
            unsafe { _mm256_storeu_ps(s.as_mut_ptr().add(o), self.0) }
        }
        #[inline(always)]
        fn from_array(a: [f32; LANES]) -> Self {
            Self(unsafe { _mm256_loadu_ps(a.as_ptr()) })
        }
        #[inline(always)]
        fn to_array(self) -> [f32; LANES] {
            let mut a = [0f32; LANES];
            unsafe { _mm256_storeu_ps(a.as_mut_ptr(), self.0) };
            a
        }
        #[inline(always)]
        fn add(self, b: Self) -> Self {
            Self(unsafe { _mm256_add_ps(self.0, b.0) })
        }
        #[inline(always)]
        fn sub(self, b: Self) -> Self {
            Self(unsafe { _mm256_sub_ps(self.0, b.0) })
        }
        #[inline(always)]
        fn mul(self, b: Self) -> Self {
            Self(unsafe { _mm256_mul_ps(self.0, b.0) })
        }
        #[inline(always)]
        fn div(self, b: Self) -> Self {
            Self(unsafe { _mm256_div_ps(self.0, b.0) })
        }
        #[inline(always)]
        fn abs_ge(self, t: Self) -> Self {
            unsafe {
                let abs = _mm256_andnot_ps(_mm256_set1_ps(-0.0), self.0);
                Self(_mm256_cmp_ps::<_CMP_GE_OQ>(abs, t.0))
            }
        }
        #[inline(always)]
        fn and(self, m: Self) -> Self {
            Self(unsafe { _mm256_and_ps(self.0, m.0) })
        }
        #[inline(always)]
        fn gt(self, b: Self) -> Self {
            Self(unsafe { _mm256_cmp_ps::<_CMP_GT_OQ>(self.0, b.0) })
        }
        #[inline(always)]
        fn any(self) -> bool {
            unsafe { _mm256_movemask_ps(self.0) != 0 }
        }
        #[inline(always)]
        fn max(self, b: Self) -> Self {
            Self(unsafe { _mm256_max_ps(self.0, b.0) })
        }
        #[inline(always)]
        fn add_i32(self, b: Self) -> Self {
            unsafe {
                let d = _mm256_add_epi32(_mm256_castps_si256(self.0), _mm256_castps_si256(b.0));
                Self(_mm256_castsi256_ps(d))
            }
        }
        #[inline(always)]
        fn sub_i32(self, b: Self) -> Self {
            unsafe {
                let d = _mm256_sub_epi32(_mm256_castps_si256(self.0), _mm256_castps_si256(b.0));
                Self(_mm256_castsi256_ps(d))
            }
        }
        #[inline(always)]
        fn i32_to_f32(self) -> Self {
            Self(unsafe { _mm256_cvtepi32_ps(_mm256_castps_si256(self.0)) })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(seed: u32) -> [f32; LANES] {
        std::array::from_fn(|i| {
            let v = (seed
                .wrapping_mul(2_654_435_761)
                .wrapping_add(i as u32 * 40_503))
                % 2001;
            (v as f32 - 1000.0) / 7.0
        })
    }

    fn all_ops<L: Lanes>(a: [f32; LANES], b: [f32; LANES]) -> Vec<[f32; LANES]> {
        let (x, y) = (L::from_array(a), L::from_array(b));
        let mut buf = vec![0f32; 2 * LANES];
        x.store(&mut buf, 3);
        vec![
            x.add(y).to_array(),
            x.sub(y).to_array(),
            x.mul(y).to_array(),
            x.div(y).to_array(),
            x.and(x.abs_ge(y)).to_array(),
            x.and(x.gt(y)).to_array(),
            x.sub_i32(y).to_array(),
            x.max(y).to_array(),
            x.max(L::splat(f32::NAN)).to_array(),
            L::splat(f32::NAN).max(x).to_array(),
            x.add_i32(y).to_array(),
            [f32::from(u8::from(x.any())); LANES],
            [f32::from(u8::from(x.abs_ge(L::splat(1e9)).any())); LANES],
            x.sub_i32(y).i32_to_f32().to_array(),
            x.scale(0.3).to_array(),
            L::load(&buf, 3).to_array(),
            // SAFETY: 3 + LANES <= 2 * LANES.
            unsafe { L::load_unchecked(&buf, 3) }.to_array(),
        ]
    }

    #[test]
    fn implementations_agree_bit_for_bit() {
        for seed in 0..50 {
            let (a, b) = (sample(seed), sample(seed + 1000));
            let p = all_ops::<Portable>(a, b);
            #[cfg(target_arch = "x86_64")]
            if crate::isp::simd::use_avx2() {
                // SAFETY: the CPU has AVX2.
                let v = unsafe { crate::isp::simd::run_avx2(|| all_ops::<Avx2>(a, b)) };
                for (pa, va) in p.iter().zip(&v) {
                    for (x, y) in pa.iter().zip(va) {
                        assert_eq!(x.to_bits(), y.to_bits());
                    }
                }
            }
            // The masked `and` keeps exactly the lanes at or above the threshold.
            for i in 0..LANES {
                let want = if a[i].abs() >= b[i] { a[i] } else { 0.0 };
                assert_eq!(p[4][i].to_bits(), want.to_bits());
            }
        }
    }
}
