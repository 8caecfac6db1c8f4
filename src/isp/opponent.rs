//! RGB8 rows to and from the denoiser's phase-split opponent planes.
//!
//! The denoiser keeps each opponent channel (Y = (R+G+B)/sqrt3, U = (R-B)/sqrt2,
//! V = (R-2G+B)/sqrt6) split by column phase: pixel `x` of a row lives at
//! `(x % step) * phase_len + x / step` (see `denoise::Columns`). Written as a plain loop the
//! conversion is a scatter the compiler leaves scalar, and it took a fifth of the stage; for
//! the real-time step (4) the AVX2 copy here regroups 32 pixels at a time with byte shuffles.
//!
//! Both copies compute every value with the same operations in the same order (the sums are
//! exact small integers, then one multiply; the inverse rounds half up after clipping), so they
//! give the same bits and the tests compare them byte for byte.

/// Where a row's pixels sit in a phase-split plane.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PhaseLayout {
    pub step: usize,
    /// Floats per phase.
    pub phase_len: usize,
    /// Floats per row (`step * phase_len`).
    pub row_len: usize,
}

impl PhaseLayout {
    /// The ranges both conversions (and their AVX2 copies) rely on.
    fn check(&self, width: usize, row_bytes: usize, planes: [usize; 3]) {
        assert!(width <= self.phase_len * self.step && self.row_len == self.step * self.phase_len);
        assert!(row_bytes == 3 * width);
        assert!(planes.iter().all(|&n| n >= self.row_len));
    }
}

#[inline(always)]
fn factors() -> (f32, f32, f32) {
    (1.0 / 3f32.sqrt(), 1.0 / 2f32.sqrt(), 1.0 / 6f32.sqrt())
}

/// Pixels of a row the AVX2 copy handles: whole blocks of 32 whose 16-byte accesses (the last
/// reaches 4 bytes past the block) stay within the row.
#[cfg(target_arch = "x86_64")]
fn simd_pixels(width: usize) -> usize {
    if 3 * width < 4 {
        return 0;
    }
    (3 * width - 4) / 96 * 32
}

/// One RGB8 row (`3 * width` bytes) to its phase-split opponent rows `y`, `u`, `v`
/// (`row_len` floats each; positions no pixel maps to are left as they are).
pub(crate) fn to_opponent(
    row: &[u8],
    lay: PhaseLayout,
    width: usize,
    y: &mut [f32],
    u: &mut [f32],
    v: &mut [f32],
) {
    lay.check(width, row.len(), [y.len(), u.len(), v.len()]);
    #[cfg(target_arch = "x86_64")]
    if lay.step == 4 && super::simd::use_avx2() {
        // SAFETY: the CPU has AVX2; the ranges were checked above.
        unsafe { to_opponent_step4_avx2(row, lay, width, y, u, v) };
        return;
    }
    to_opponent_scalar(row, lay, 0..width, y, u, v);
}

/// The scalar conversion of pixels `xs` of a row.
#[inline(always)]
fn to_opponent_scalar(
    row: &[u8],
    lay: PhaseLayout,
    xs: std::ops::Range<usize>,
    y: &mut [f32],
    u: &mut [f32],
    v: &mut [f32],
) {
    let (ky, ku, kv) = factors();
    for x in xs {
        let d = (x % lay.step) * lay.phase_len + x / lay.step;
        let px = &row[3 * x..3 * x + 3];
        let (r, g, b) = (px[0] as f32, px[1] as f32, px[2] as f32);
        y[d] = (r + g + b) * ky;
        u[d] = (r - b) * ku;
        v[d] = (r - 2.0 * g + b) * kv;
    }
}

/// Phase-split opponent estimates `y`, `u`, `v` back to one RGB8 row, clipping to 0..=255 and
/// rounding half up.
pub(crate) fn from_opponent(
    y: &[f32],
    u: &[f32],
    v: &[f32],
    lay: PhaseLayout,
    width: usize,
    row: &mut [u8],
) {
    lay.check(width, row.len(), [y.len(), u.len(), v.len()]);
    #[cfg(target_arch = "x86_64")]
    if lay.step == 4 && super::simd::use_avx2() {
        // SAFETY: the CPU has AVX2; the ranges were checked above.
        unsafe { from_opponent_step4_avx2(y, u, v, lay, width, row) };
        return;
    }
    from_opponent_scalar(y, u, v, lay, 0..width, row);
}

#[inline(always)]
fn from_opponent_scalar(
    y: &[f32],
    u: &[f32],
    v: &[f32],
    lay: PhaseLayout,
    xs: std::ops::Range<usize>,
    row: &mut [u8],
) {
    let (ky, ku, kv) = factors();
    for x in xs {
        let d = (x % lay.step) * lay.phase_len + x / lay.step;
        let (y, u, v) = (y[d], u[d], v[d]);
        let r = y * ky + u * ku + v * kv;
        let g = y * ky - 2.0 * v * kv;
        let b = y * ky - u * ku + v * kv;
        // Round half up after clipping (`round` is a library call, this is two
        // instructions; the two differ only on values a hair below one half).
        let px = &mut row[3 * x..3 * x + 3];
        px[0] = (r.clamp(0.0, 255.0) + 0.5) as u8;
        px[1] = (g.clamp(0.0, 255.0) + 0.5) as u8;
        px[2] = (b.clamp(0.0, 255.0) + 0.5) as u8;
    }
}

/// Shuffle of 4 RGB pixels (12 bytes) to their R, G and B bytes as three dwords.
#[cfg(target_arch = "x86_64")]
const GATHER_RGB: [i8; 16] = [0, 3, 6, 9, 1, 4, 7, 10, 2, 5, 8, 11, -1, -1, -1, -1];
/// The inverse of [`GATHER_RGB`] (the last four bytes are don't-care).
#[cfg(target_arch = "x86_64")]
const SCATTER_RGB: [i8; 16] = [0, 4, 8, 1, 5, 9, 2, 6, 10, 3, 7, 11, -1, -1, -1, -1];
/// Transpose of a 4x4 byte matrix in each 128-bit lane (its own inverse).
#[cfg(target_arch = "x86_64")]
const TRANSPOSE4: [i8; 16] = [0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15];

/// # Safety
/// The CPU has AVX2; the argument ranges are as [`to_opponent`] checks.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
// Phases index the three colours' registers at once.
#[allow(clippy::needless_range_loop)]
unsafe fn to_opponent_step4_avx2(
    row: &[u8],
    lay: PhaseLayout,
    width: usize,
    y: &mut [f32],
    u: &mut [f32],
    v: &mut [f32],
) {
    use std::arch::x86_64::*;
    let simd = simd_pixels(width);
    let gather = _mm_loadu_si128(GATHER_RGB.as_ptr() as *const __m128i);
    let transpose = _mm256_broadcastsi128_si256(_mm_loadu_si128(TRANSPOSE4.as_ptr() as *const _));
    let order = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
    let (ky, ku, kv) = factors();
    let (fy, fu, fv) = (_mm256_set1_ps(ky), _mm256_set1_ps(ku), _mm256_set1_ps(kv));
    for blk in 0..simd / 32 {
        let p = &row[96 * blk..96 * blk + 100];
        // Groups of 4 pixels: x[q] holds the R, G and B bytes of pixels 4q..4q+4.
        let mut x = [_mm_setzero_si128(); 8];
        for (q, xq) in x.iter_mut().enumerate() {
            // SAFETY: 12q + 16 <= 100 bytes of `p`.
            let raw = unsafe { _mm_loadu_si128(p.as_ptr().add(12 * q) as *const __m128i) };
            *xq = _mm_shuffle_epi8(raw, gather);
        }
        // Lane 0 groups 0..4, lane 1 groups 4..8; then one register per colour whose dword
        // q holds the colour of pixels 4q..4q+4.
        let g: [__m256i; 4] = [
            _mm256_set_m128i(x[4], x[0]),
            _mm256_set_m128i(x[5], x[1]),
            _mm256_set_m128i(x[6], x[2]),
            _mm256_set_m128i(x[7], x[3]),
        ];
        let a = _mm256_unpacklo_epi32(g[0], g[1]);
        let b = _mm256_unpacklo_epi32(g[2], g[3]);
        let c = _mm256_unpackhi_epi32(g[0], g[1]);
        let d = _mm256_unpackhi_epi32(g[2], g[3]);
        let colours = [
            _mm256_unpacklo_epi64(a, b),
            _mm256_unpackhi_epi64(a, b),
            _mm256_unpacklo_epi64(c, d),
        ];
        // Per colour and phase, the 8 groups' values as i32 lanes.
        let mut ch = [[_mm256_setzero_si256(); 4]; 3];
        for (cv, out) in colours.iter().zip(ch.iter_mut()) {
            let t = _mm256_permutevar8x32_epi32(_mm256_shuffle_epi8(*cv, transpose), order);
            let (lo, hi) = (_mm256_castsi256_si128(t), _mm256_extracti128_si256::<1>(t));
            out[0] = _mm256_cvtepu8_epi32(lo);
            out[1] = _mm256_cvtepu8_epi32(_mm_srli_si128::<8>(lo));
            out[2] = _mm256_cvtepu8_epi32(hi);
            out[3] = _mm256_cvtepu8_epi32(_mm_srli_si128::<8>(hi));
        }
        for ph in 0..4 {
            let (rr, gg, bb) = (ch[0][ph], ch[1][ph], ch[2][ph]);
            let sum = _mm256_add_epi32(_mm256_add_epi32(rr, gg), bb);
            let diff = _mm256_sub_epi32(rr, bb);
            let v2 = _mm256_add_epi32(_mm256_sub_epi32(rr, _mm256_add_epi32(gg, gg)), bb);
            let at = ph * lay.phase_len + 8 * blk;
            let (dy, du, dv) = (&mut y[at..at + 8], &mut u[at..at + 8], &mut v[at..at + 8]);
            // SAFETY: each destination is 8 floats long.
            unsafe {
                _mm256_storeu_ps(dy.as_mut_ptr(), _mm256_mul_ps(_mm256_cvtepi32_ps(sum), fy));
                _mm256_storeu_ps(du.as_mut_ptr(), _mm256_mul_ps(_mm256_cvtepi32_ps(diff), fu));
                _mm256_storeu_ps(dv.as_mut_ptr(), _mm256_mul_ps(_mm256_cvtepi32_ps(v2), fv));
            }
        }
    }
    to_opponent_scalar(row, lay, simd..width, y, u, v);
}

/// # Safety
/// The CPU has AVX2; the argument ranges are as [`from_opponent`] checks.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
// Phases index the three colours' registers at once.
#[allow(clippy::needless_range_loop)]
unsafe fn from_opponent_step4_avx2(
    y: &[f32],
    u: &[f32],
    v: &[f32],
    lay: PhaseLayout,
    width: usize,
    row: &mut [u8],
) {
    use std::arch::x86_64::*;
    let (ky, ku, kv) = factors();
    let simd = simd_pixels(width);
    let scatter = _mm256_broadcastsi128_si256(_mm_loadu_si128(SCATTER_RGB.as_ptr() as *const _));
    let transpose = _mm256_broadcastsi128_si256(_mm_loadu_si128(TRANSPOSE4.as_ptr() as *const _));
    let (fy, fu, fv) = (_mm256_set1_ps(ky), _mm256_set1_ps(ku), _mm256_set1_ps(kv));
    let (two, zero, top, half) = (
        _mm256_set1_ps(2.0),
        _mm256_setzero_ps(),
        _mm256_set1_ps(255.0),
        _mm256_set1_ps(0.5),
    );
    // Clip (NaN to 0, as `clamp` then `as u8` does), round half up, truncate.
    let quantise = |x: __m256| {
        _mm256_cvttps_epi32(_mm256_add_ps(
            _mm256_min_ps(_mm256_max_ps(x, zero), top),
            half,
        ))
    };
    for blk in 0..simd / 32 {
        // Per colour and phase, the 8 groups' values.
        let mut ch = [[_mm256_setzero_si256(); 4]; 3];
        for ph in 0..4 {
            let at = ph * lay.phase_len + 8 * blk;
            let (sy, su, sv) = (&y[at..at + 8], &u[at..at + 8], &v[at..at + 8]);
            // SAFETY: each source is 8 floats long.
            let (yy, uu, vv) = unsafe {
                (
                    _mm256_mul_ps(_mm256_loadu_ps(sy.as_ptr()), fy),
                    _mm256_mul_ps(_mm256_loadu_ps(su.as_ptr()), fu),
                    _mm256_loadu_ps(sv.as_ptr()),
                )
            };
            let vk = _mm256_mul_ps(vv, fv);
            ch[0][ph] = quantise(_mm256_add_ps(_mm256_add_ps(yy, uu), vk));
            ch[1][ph] = quantise(_mm256_sub_ps(yy, _mm256_mul_ps(_mm256_mul_ps(two, vv), fv)));
            ch[2][ph] = quantise(_mm256_add_ps(_mm256_sub_ps(yy, uu), vk));
        }
        // One register per colour whose dword q holds the colour of pixels 4q..4q+4
        // (groups 0..4 in lane 0, 4..8 in lane 1).
        let mut col = [_mm256_setzero_si256(); 3];
        for (c, dst) in ch.iter().zip(col.iter_mut()) {
            let lo = _mm256_packus_epi32(c[0], c[1]);
            let hi = _mm256_packus_epi32(c[2], c[3]);
            *dst = _mm256_shuffle_epi8(_mm256_packus_epi16(lo, hi), transpose);
        }
        let z = _mm256_setzero_si256();
        let a = _mm256_unpacklo_epi32(col[0], col[1]);
        let b = _mm256_unpacklo_epi32(col[2], z);
        let c = _mm256_unpackhi_epi32(col[0], col[1]);
        let d = _mm256_unpackhi_epi32(col[2], z);
        let groups = [
            _mm256_shuffle_epi8(_mm256_unpacklo_epi64(a, b), scatter),
            _mm256_shuffle_epi8(_mm256_unpackhi_epi64(a, b), scatter),
            _mm256_shuffle_epi8(_mm256_unpacklo_epi64(c, d), scatter),
            _mm256_shuffle_epi8(_mm256_unpackhi_epi64(c, d), scatter),
        ];
        let p = &mut row[96 * blk..96 * blk + 100];
        // In ascending order: each 16-byte store's last 4 bytes are overwritten by the
        // next, the block's last by the next block or the scalar tail.
        for half in 0..2 {
            for (q, g) in groups.iter().enumerate() {
                let v = if half == 0 {
                    _mm256_castsi256_si128(*g)
                } else {
                    _mm256_extracti128_si256::<1>(*g)
                };
                // SAFETY: 12 * 7 + 16 <= 100 bytes of `p`.
                unsafe { _mm_storeu_si128(p.as_mut_ptr().add(12 * (4 * half + q)) as *mut _, v) };
            }
        }
    }
    from_opponent_scalar(y, u, v, lay, simd..width, row);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout(width: usize, step: usize) -> PhaseLayout {
        let phase_len = (width.div_ceil(step) + 8).next_multiple_of(8);
        PhaseLayout {
            step,
            phase_len,
            row_len: step * phase_len,
        }
    }

    fn pixels(n: usize, seed: u32) -> Vec<u8> {
        (0..n as u32)
            .map(|i| (i.wrapping_mul(2_654_435_761).wrapping_add(seed) >> 13) as u8)
            .collect()
    }

    /// The dispatched conversions (AVX2 where the CPU has it) against the scalar ones, and the
    /// round trip back to the same bytes.
    #[test]
    fn conversions_match_the_scalar_copy_and_round_trip() {
        for width in [1, 7, 31, 32, 33, 34, 64, 65, 97, 130, 333] {
            for step in [1, 2, 4] {
                let lay = layout(width, step);
                let n = lay.row_len;
                let src = pixels(3 * width, width as u32);
                let mut got = vec![0f32; 3 * n];
                let mut want = got.clone();
                {
                    let (y, rest) = got.split_at_mut(n);
                    let (u, v) = rest.split_at_mut(n);
                    to_opponent(&src, lay, width, y, u, v);
                    let (y, rest) = want.split_at_mut(n);
                    let (u, v) = rest.split_at_mut(n);
                    to_opponent_scalar(&src, lay, 0..width, y, u, v);
                }
                for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                    assert_eq!(
                        a.to_bits(),
                        b.to_bits(),
                        "width {width} step {step} float {i}"
                    );
                }
                let (y, rest) = got.split_at(n);
                let (u, v) = rest.split_at(n);
                let mut same = vec![0u8; src.len()];
                from_opponent(y, u, v, lay, width, &mut same);
                assert_eq!(same, src, "width {width} step {step}: round trip");
                // Perturbed estimates, including values out of range, back to bytes.
                let est: Vec<f32> = got
                    .iter()
                    .enumerate()
                    .map(|(i, v)| v + (i % 13) as f32 * 7.3 - 40.0)
                    .collect();
                let (y, rest) = est.split_at(n);
                let (u, v) = rest.split_at(n);
                let mut back = vec![0u8; src.len()];
                let mut back_want = vec![0u8; src.len()];
                from_opponent(y, u, v, lay, width, &mut back);
                from_opponent_scalar(y, u, v, lay, 0..width, &mut back_want);
                assert_eq!(back, back_want, "width {width} step {step}");
            }
        }
    }
}
