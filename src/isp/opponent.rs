//! RGB8 rows to and from the denoiser's phase-split opponent planes: luma at full resolution,
//! chroma at half resolution (2x2 means in, bilinear out), as the denoiser works on them.
//!
//! The denoiser keeps each opponent channel (Y = (R+G+B)/sqrt3, U = (R-B)/sqrt2,
//! V = (R-2G+B)/sqrt6) split by column phase: pixel `x` of a row lives at
//! `(x % step) * phase_len + x / step` (see `denoise::Columns`). Written as a plain loop the
//! conversion is a scatter the compiler leaves scalar, and it took a fifth of the stage; for
//! the real-time step (4) the AVX2 copy here regroups 32 pixels at a time with byte shuffles
//! and, going in, sums colours with byte multiply-adds.
//!
//! Both copies compute every value with the same operations in the same order (the sums are
//! exact small integers, then one multiply; the inverse clips and rounds to nearest, ties to
//! even), so they give the same bits and the tests compare them byte for byte.

use super::simd::interleave;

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
    /// Where pixel `x` of a row sits.
    #[inline(always)]
    pub fn at(&self, x: usize) -> usize {
        (x % self.step) * self.phase_len + x / self.step
    }

    /// The ranges both conversions (and their AVX2 copies) rely on.
    fn check(&self, width: usize, row_bytes: usize, planes: &[usize]) {
        assert!(width <= self.phase_len * self.step && self.row_len == self.step * self.phase_len);
        assert!(row_bytes == 3 * width);
        assert!(planes.iter().all(|&n| n >= self.row_len));
    }
}

#[inline(always)]
fn factors() -> (f32, f32, f32) {
    (1.0 / 3f32.sqrt(), 1.0 / 2f32.sqrt(), 1.0 / 6f32.sqrt())
}

/// Pixels of a row the AVX2 copies handle: whole blocks of 32. Their 16-byte accesses reach 4
/// bytes past a block, so a row's last block goes through a copy ([`block_bytes`]).
#[cfg(target_arch = "x86_64")]
fn simd_pixels(width: usize) -> usize {
    width / 32 * 32
}

/// One RGB8 row's pixels `xs` to phase-split opponent rows at full resolution: the
/// conversion the tests check the others against.
#[cfg(test)]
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
/// rounding to nearest ([`quantise`]).
pub(crate) fn from_opponent(
    y: &[f32],
    chroma: Chroma,
    lay: PhaseLayout,
    width: usize,
    row: &mut [u8],
) {
    lay.check(width, row.len(), &[y.len()]);
    chroma.check(lay, width);
    #[cfg(target_arch = "x86_64")]
    if lay.step == 4 && super::simd::use_avx2() {
        // SAFETY: the CPU has AVX2; the ranges were checked above.
        unsafe { from_opponent_step4_avx2(y, chroma, lay, width, row) };
        return;
    }
    from_opponent_scalar(y, chroma, lay, width, 0..width, row);
}

#[inline(always)]
fn from_opponent_scalar(
    y: &[f32],
    chroma: Chroma,
    lay: PhaseLayout,
    width: usize,
    xs: std::ops::Range<usize>,
    row: &mut [u8],
) {
    let (ky, ku, kv) = factors();
    for x in xs {
        let y = y[lay.at(x)];
        let (u, v) = (chroma.at(0, lay, width, x), chroma.at(1, lay, width, x));
        let r = y * ky + u * ku + v * kv;
        let g = y * ky - 2.0 * v * kv;
        let b = y * ky - u * ku + v * kv;
        let px = &mut row[3 * x..3 * x + 3];
        px[0] = quantise(r);
        px[1] = quantise(g);
        px[2] = quantise(b);
    }
}

/// An estimate to a byte: clipped to 0..=255 (NaN to 0) and rounded to nearest, ties to
/// even. Why ties to even: it is what the AVX2 conversion instruction does, which then needs
/// neither the clip below (its packs saturate) nor an added half: two instructions per value
/// where clip, add and truncate took four (the denoiser -2.3% single-threaded).
#[inline(always)]
fn quantise(x: f32) -> u8 {
    // `max` first: it returns -1 for NaN (`clamp` would keep the NaN); the saturating cast
    // takes -1 (and -0) to 0.
    #[allow(clippy::manual_clamp)]
    let x = x.max(-1.0).min(255.0);
    x.round_ties_even() as u8
}

/// One full-resolution chroma row from the half-resolution rows `a` and `b` (phase-split in
/// `half`, `width.div_ceil(2)` pixels) weighed `wa` and `wb`: bilinear, half pixel `i`
/// centred between full pixels `2i` and `2i + 1`, edges clamped; the row goes to `out` in the
/// `full` layout, one pixel at a time for any layout. For the real-time step the inverse
/// conversion reads the half rows itself ([`Chroma::Halves`]); this serves the other steps.
#[inline(always)]
pub(crate) fn chroma_full_row(
    a: &[f32],
    b: &[f32],
    w: (f32, f32),
    half: PhaseLayout,
    full: PhaseLayout,
    width: usize,
    out: &mut [f32],
) {
    let hw = width.div_ceil(2);
    assert!(width <= full.step * full.phase_len && out.len() >= full.row_len);
    assert!(hw <= half.step * half.phase_len && a.len() >= half.row_len);
    assert!(b.len() >= half.row_len);
    for x in 0..width {
        // Even full pixels lean to their left half neighbour, odd ones to their right.
        let (i, side) = ((x / 2) as isize, if x % 2 == 0 { -1 } else { 1 });
        out[full.at(x)] = 0.75 * chroma_mixed(a, b, w, half, hw, i)
            + 0.25 * chroma_mixed(a, b, w, half, hw, i + side);
    }
}

/// Floats per half of a [`chroma_eo`] row (E, then O) for a `width`-pixel full row.
pub(crate) fn eo_len(width: usize) -> usize {
    2 * width.div_ceil(2).div_ceil(4) + 2
}

/// One half-resolution chroma row (phase-split in `half`, step 4) regrouped for the step-4
/// upsampling into `eo`, E then O, [`eo_len`] each: with c(i) the row's half pixel `i`
/// clamped to the row, E[j + 1] = c(2j), O[j + 1] = c(2j + 1), O[0] = c(-1), and E or O one
/// past the row's end holds the clamped edge. Full pixel `4j + p` is then a blend of E and O
/// at j, j + 1 or j + 2 ([`Chroma::Halves`]), contiguous in `j` for every phase.
///
/// Why per half row: each half row serves four full rows, and regrouped once it is only mixed
/// and blended per full row, in registers. Regrouping the mixed row for every full row and
/// storing its blends for the inverse conversion to read back had been 5% of the denoiser.
pub(crate) fn chroma_eo(row: &[f32], half: PhaseLayout, width: usize, eo: &mut [f32]) {
    let hw = width.div_ceil(2);
    let len = eo_len(width);
    let m = hw.div_ceil(4);
    assert!(half.step == 4 && hw <= 4 * half.phase_len && m <= half.phase_len);
    assert!(row.len() >= half.row_len && eo.len() >= 2 * len);
    let (e, o) = eo[..2 * len].split_at_mut(len);
    let hp = |p: usize| &row[p * half.phase_len..p * half.phase_len + m];
    interleave(hp(0), hp(2), &mut e[1..]);
    interleave(hp(1), hp(3), &mut o[1..]);
    let c = |i: usize| row[half.at(i.min(hw - 1))];
    o[0] = c(0);
    // c(hw), the clamped edge, sits at E or O index hw / 2 + 1.
    if hw.is_multiple_of(2) {
        e[hw / 2 + 1] = c(hw - 1);
    } else {
        o[hw / 2 + 1] = c(hw - 1);
    }
}

/// The chroma the inverse conversion reads.
#[derive(Clone, Copy)]
pub(crate) enum Chroma<'a> {
    /// Full-resolution rows of U and V in the luma's layout.
    Full { u: &'a [f32], v: &'a [f32] },
    /// Step 4: the two half rows of U and of V the full row blends, as [`chroma_eo`] gives
    /// them, weighed `w`.
    Halves {
        u: [&'a [f32]; 2],
        v: [&'a [f32]; 2],
        w: (f32, f32),
    },
}

impl Chroma<'_> {
    /// The ranges the conversions rely on.
    fn check(&self, lay: PhaseLayout, width: usize) {
        match self {
            Chroma::Full { u, v } => assert!(u.len() >= lay.row_len && v.len() >= lay.row_len),
            Chroma::Halves { u, v, .. } => {
                assert!(lay.step == 4);
                let n = 2 * eo_len(width);
                assert!(u.iter().chain(v).all(|r| r.len() >= n));
            }
        }
    }

    /// Channel `c` (0 for U, 1 for V) at pixel `x`: for halves, the vertical mix of E or O
    /// and then the horizontal blend, the same operations as [`chroma_full_row`].
    #[inline(always)]
    fn at(&self, c: usize, lay: PhaseLayout, width: usize, x: usize) -> f32 {
        match *self {
            Chroma::Full { u, v } => [u, v][c][lay.at(x)],
            Chroma::Halves { u, v, w: (wa, wb) } => {
                let [a, b] = [u, v][c];
                let len = eo_len(width);
                let (e, o) = (0, len);
                let j = x / 4;
                // (array, index) of the main and side terms.
                let (main, side) = match x % 4 {
                    0 => ((e, j + 1), (o, j)),
                    1 => ((e, j + 1), (o, j + 1)),
                    2 => ((o, j + 1), (e, j + 1)),
                    _ => ((o, j + 1), (e, j + 2)),
                };
                let mix = |(h, i): (usize, usize)| wa * a[h + i] + wb * b[h + i];
                0.75 * mix(main) + 0.25 * mix(side)
            }
        }
    }
}

/// Half pixel `i` of the rows `a` and `b` weighed `wa` and `wb`, `i` clamped to the row.
#[inline(always)]
fn chroma_mixed(
    a: &[f32],
    b: &[f32],
    (wa, wb): (f32, f32),
    half: PhaseLayout,
    hw: usize,
    i: isize,
) -> f32 {
    let p = half.at(i.clamp(0, hw as isize - 1) as usize);
    wa * a[p] + wb * b[p]
}

/// Shuffle of 4 pixels' R, G and B bytes as three dwords (`r0 r1 r2 r3 g0 ..`) to 4 RGB
/// pixels (12 bytes; the last four are don't-care).
#[cfg(target_arch = "x86_64")]
const SCATTER_RGB: [i8; 16] = [0, 4, 8, 1, 5, 9, 2, 6, 10, 3, 7, 11, -1, -1, -1, -1];
/// Transpose of a 4x4 byte matrix in each 128-bit lane (its own inverse).
#[cfg(target_arch = "x86_64")]
const TRANSPOSE4: [i8; 16] = [0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15];

/// A block of 32 pixels' bytes with the 4 bytes past it readable: the row itself, or for the
/// row's last block a copy in `tmp`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn block_bytes<'a>(row: &'a [u8], blk: usize, tmp: &'a mut [u8; 100]) -> &'a [u8] {
    if 96 * blk + 100 <= row.len() {
        &row[96 * blk..96 * blk + 100]
    } else {
        tmp[..96].copy_from_slice(&row[96 * blk..96 * blk + 96]);
        &tmp[..]
    }
}

/// Two RGB8 rows (`3 * width` bytes each) to their phase-split luma rows `y0` and `y1` (in
/// `lay`) and one half-resolution row of each chroma channel, `u` and `v` (in `half`): half
/// pixel `i` is the mean of pixels `2i` and `2i + 1` (the last pixel twice where the width is
/// odd) of both rows, summed as integers and scaled once. Positions no pixel maps to are left
/// as they are.
///
/// Why the mean of four: it is the box filter that halves the noise's standard deviation, so
/// the half-resolution denoiser runs at sigma / 2 (see `denoise`). Why here: the sums come
/// from the bytes the luma conversion has already unpacked, so the full-resolution chroma is
/// never stored.
#[allow(clippy::too_many_arguments)]
pub(crate) fn to_opponent_pair(
    rows: [&[u8]; 2],
    lay: PhaseLayout,
    width: usize,
    y0: &mut [f32],
    y1: &mut [f32],
    half: PhaseLayout,
    u: &mut [f32],
    v: &mut [f32],
) {
    lay.check(width, rows[0].len(), &[y0.len(), y1.len()]);
    assert!(rows[1].len() == rows[0].len());
    let hw = width.div_ceil(2);
    assert!(hw <= half.step * half.phase_len && half.row_len == half.step * half.phase_len);
    assert!(u.len() >= half.row_len && v.len() >= half.row_len);
    #[cfg(target_arch = "x86_64")]
    if lay.step == 4 && half.step == 4 && super::simd::use_avx2() {
        // SAFETY: the CPU has AVX2; the ranges were checked above.
        unsafe { to_opponent_pair_step4_avx2(rows, lay, width, [y0, y1], half, u, v) };
        return;
    }
    to_opponent_pair_scalar(rows, lay, width, 0, [y0, y1], half, u, v);
}

/// The scalar [`to_opponent_pair`] from pixel `x0` (even) on.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn to_opponent_pair_scalar(
    rows: [&[u8]; 2],
    lay: PhaseLayout,
    width: usize,
    x0: usize,
    ys: [&mut [f32]; 2],
    half: PhaseLayout,
    u: &mut [f32],
    v: &mut [f32],
) {
    let [y0, y1] = ys;
    let (_, ku, kv) = factors();
    let (ku, kv) = (ku * 0.25, kv * 0.25);
    for (row, y) in rows.iter().zip([y0, y1]) {
        luma_scalar(row, lay, x0..width, y);
    }
    for i in x0 / 2..width.div_ceil(2) {
        let xs = [2 * i, (2 * i + 1).min(width - 1)];
        let (mut r, mut g, mut b) = (0i32, 0i32, 0i32);
        for row in rows {
            for x in xs {
                r += row[3 * x] as i32;
                g += row[3 * x + 1] as i32;
                b += row[3 * x + 2] as i32;
            }
        }
        let d = half.at(i);
        u[d] = (r - b) as f32 * ku;
        v[d] = (r - 2 * g + b) as f32 * kv;
    }
}

/// Luma of pixels `xs` of a row, as [`to_opponent_scalar`] computes it.
#[inline(always)]
fn luma_scalar(row: &[u8], lay: PhaseLayout, xs: std::ops::Range<usize>, y: &mut [f32]) {
    let (ky, _, _) = factors();
    for x in xs {
        let px = &row[3 * x..3 * x + 3];
        y[lay.at(x)] = (px[0] as f32 + px[1] as f32 + px[2] as f32) * ky;
    }
}

/// Spreads 4 RGB pixels (12 bytes) to one 32-bit lane each, `r g b 0`.
#[cfg(target_arch = "x86_64")]
const SPREAD_RGB: [i8; 16] = [0, 1, 2, -1, 3, 4, 5, -1, 6, 7, 8, -1, 9, 10, 11, -1];

/// The pixels of a block of 32 (`p` holds at least 100 bytes) by phase, one pixel `r g b 0`
/// per 32-bit lane: `[ph]` lane `k` is pixel `4k + ph`.
///
/// # Safety
/// The CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn block_phases(p: &[u8]) -> [std::arch::x86_64::__m256i; 4] {
    use std::arch::x86_64::*;
    assert!(p.len() >= 100);
    let spread = _mm_loadu_si128(SPREAD_RGB.as_ptr() as *const __m128i);
    // x[q]: pixels 4q..4q+4, one per lane.
    let mut x = [_mm_setzero_si128(); 8];
    for (q, xq) in x.iter_mut().enumerate() {
        // SAFETY: 12q + 16 <= 100 bytes of `p`.
        let raw = unsafe { _mm_loadu_si128(p.as_ptr().add(12 * q) as *const __m128i) };
        *xq = _mm_shuffle_epi8(raw, spread);
    }
    // g[q] holds x[q] and x[q + 4]: lane ph of half h is pixel 4 (q + 4h) + ph. A 4x4
    // transpose in each half then gives lane q of half h = pixel 4 (q + 4h) + ph in
    // register ph, that is lane k = q + 4h: no lane-crossing shuffle.
    let g: [__m256i; 4] = std::array::from_fn(|q| _mm256_set_m128i(x[q + 4], x[q]));
    let a = _mm256_unpacklo_epi32(g[0], g[1]);
    let b = _mm256_unpacklo_epi32(g[2], g[3]);
    let c = _mm256_unpackhi_epi32(g[0], g[1]);
    let d = _mm256_unpackhi_epi32(g[2], g[3]);
    [
        _mm256_unpacklo_epi64(a, b),
        _mm256_unpackhi_epi64(a, b),
        _mm256_unpacklo_epi64(c, d),
        _mm256_unpackhi_epi64(c, d),
    ]
}

/// # Safety
/// The CPU has AVX2; the argument ranges are as [`to_opponent_pair`] checks.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn to_opponent_pair_step4_avx2(
    rows: [&[u8]; 2],
    lay: PhaseLayout,
    width: usize,
    ys: [&mut [f32]; 2],
    half: PhaseLayout,
    u: &mut [f32],
    v: &mut [f32],
) {
    use std::arch::x86_64::*;
    let simd = simd_pixels(width);
    let (ky, ku, kv) = factors();
    let (fy, fu, fv) = (
        _mm256_set1_ps(ky),
        _mm256_set1_ps(ku * 0.25),
        _mm256_set1_ps(kv * 0.25),
    );
    // Byte weights per pixel lane for the multiply-adds: (r + g, b), (r, -b), (r - 2g, b)
    // as 16-bit pairs, which one more multiply-add by ones sums into 32 bits.
    let weights = |w: [i8; 4]| _mm256_set1_epi32(i32::from_le_bytes(w.map(|b| b as u8)));
    let (wy, wu, wv) = (
        weights([1, 1, 1, 0]),
        weights([1, 0, -1, 0]),
        weights([1, -2, 1, 0]),
    );
    let ones = _mm256_set1_epi16(1);
    // Even lanes to the low half, odd lanes to the high half.
    let split = _mm256_setr_epi32(0, 2, 4, 6, 1, 3, 5, 7);
    let [y0, y1] = ys;
    let mut tmp = [0u8; 100];
    for blk in 0..simd / 32 {
        // Per phase, the 16-bit pairs of U and V of both rows, summed.
        let mut pu = [_mm256_setzero_si256(); 4];
        let mut pv = [_mm256_setzero_si256(); 4];
        for (row, y) in rows.iter().zip([&mut *y0, &mut *y1]) {
            // SAFETY: the CPU has AVX2.
            let px = unsafe { block_phases(block_bytes(row, blk, &mut tmp)) };
            for (ph, p) in px.iter().enumerate() {
                let sum = _mm256_madd_epi16(_mm256_maddubs_epi16(*p, wy), ones);
                let at = ph * lay.phase_len + 8 * blk;
                let dy = &mut y[at..at + 8];
                // SAFETY: the destination is 8 floats long.
                unsafe {
                    _mm256_storeu_ps(dy.as_mut_ptr(), _mm256_mul_ps(_mm256_cvtepi32_ps(sum), fy))
                };
                // At most 4 * 510 in magnitude: the 16-bit sums are exact.
                pu[ph] = _mm256_add_epi16(pu[ph], _mm256_maddubs_epi16(*p, wu));
                pv[ph] = _mm256_add_epi16(pv[ph], _mm256_maddubs_epi16(*p, wv));
            }
        }
        // Half pixel 2k + q of the block is the pixels 4k + 2q and 4k + 2q + 1, lane k; in
        // the half layout, even k go to phase q and odd k to phase 2 + q, at index
        // 4 * blk + k / 2.
        for q in 0..2 {
            let du = _mm256_madd_epi16(_mm256_add_epi16(pu[2 * q], pu[2 * q + 1]), ones);
            let dv = _mm256_madd_epi16(_mm256_add_epi16(pv[2 * q], pv[2 * q + 1]), ones);
            for (dst, d, f) in [(&mut *u, du, fu), (&mut *v, dv, fv)] {
                let x = _mm256_permutevar8x32_ps(_mm256_mul_ps(_mm256_cvtepi32_ps(d), f), split);
                let (even, odd) = (
                    q * half.phase_len + 4 * blk,
                    (2 + q) * half.phase_len + 4 * blk,
                );
                // SAFETY: each destination is 4 floats long.
                unsafe {
                    _mm_storeu_ps(dst[even..even + 4].as_mut_ptr(), _mm256_castps256_ps128(x));
                    _mm_storeu_ps(
                        dst[odd..odd + 4].as_mut_ptr(),
                        _mm256_extractf128_ps::<1>(x),
                    );
                }
            }
        }
    }
    to_opponent_pair_scalar(rows, lay, width, simd, [y0, y1], half, u, v);
}

/// One channel of a block of 32 pixels from its two regrouped half rows `[a, b]` (E at 0,
/// O at `o`) weighed `w`, per phase, as [`Chroma::at`] computes it: the vertical mix, then
/// the blend. `j` is the block's first index in each phase.
///
/// # Safety
/// The CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn halves_block(
    [a, b]: [&[f32]; 2],
    (wa, wb): (f32, f32),
    o: usize,
    j: usize,
) -> [std::arch::x86_64::__m256; 4] {
    use std::arch::x86_64::*;
    let (a, b) = (&a[j..o + j + 9], &b[j..o + j + 9]);
    let (wa, wb) = (_mm256_set1_ps(wa), _mm256_set1_ps(wb));
    let mix = |i: usize| {
        // SAFETY: i + 8 <= o + 9, the length of both.
        let (x, y) = unsafe {
            (
                _mm256_loadu_ps(a.as_ptr().add(i)),
                _mm256_loadu_ps(b.as_ptr().add(i)),
            )
        };
        _mm256_add_ps(_mm256_mul_ps(wa, x), _mm256_mul_ps(wb, y))
    };
    let (e1, e2, o0, o1) = (mix(1), mix(2), mix(o), mix(o + 1));
    let (q3, q1) = (_mm256_set1_ps(0.75), _mm256_set1_ps(0.25));
    let blend = |x: __m256, y: __m256| _mm256_add_ps(_mm256_mul_ps(q3, x), _mm256_mul_ps(q1, y));
    [blend(e1, o0), blend(e1, o1), blend(o1, e1), blend(o1, e2)]
}

/// # Safety
/// The CPU has AVX2; the argument ranges are as [`from_opponent`] checks.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
// Phases index the three colours' registers at once.
#[allow(clippy::needless_range_loop)]
unsafe fn from_opponent_step4_avx2(
    y: &[f32],
    chroma: Chroma,
    lay: PhaseLayout,
    width: usize,
    row: &mut [u8],
) {
    use std::arch::x86_64::*;
    let (ky, ku, kv) = factors();
    let simd = simd_pixels(width);
    // A row's last block is stored here first: its 4 bytes of overshoot would leave the row.
    let mut tmp = [0u8; 100];
    let scatter = _mm256_broadcastsi128_si256(_mm_loadu_si128(SCATTER_RGB.as_ptr() as *const _));
    let transpose = _mm256_broadcastsi128_si256(_mm_loadu_si128(TRANSPOSE4.as_ptr() as *const _));
    let (fy, fu, fv) = (_mm256_set1_ps(ky), _mm256_set1_ps(ku), _mm256_set1_ps(kv));
    let top = _mm256_set1_ps(255.0);
    // Clip above (`top` first: `min` returns its second operand, NaN, for NaN) and round to
    // nearest even; the saturating packs below clip below, and NaN converts to i32::MIN,
    // which they make 0.
    let quantise = |x: __m256| _mm256_cvtps_epi32(_mm256_min_ps(top, x));
    let load = |s: &[f32], at: usize| {
        let s = &s[at..at + 8];
        // SAFETY: the slice is 8 floats long.
        unsafe { _mm256_loadu_ps(s.as_ptr()) }
    };
    for blk in 0..simd / 32 {
        // U and V of the block's pixels, per phase.
        let (us, vs) = match chroma {
            Chroma::Full { u, v } => {
                let at = |ph: usize| ph * lay.phase_len + 8 * blk;
                (
                    [
                        load(u, at(0)),
                        load(u, at(1)),
                        load(u, at(2)),
                        load(u, at(3)),
                    ],
                    [
                        load(v, at(0)),
                        load(v, at(1)),
                        load(v, at(2)),
                        load(v, at(3)),
                    ],
                )
            }
            // SAFETY (both): the CPU has AVX2.
            Chroma::Halves { u, v, w } => unsafe {
                (
                    halves_block(u, w, eo_len(width), 8 * blk),
                    halves_block(v, w, eo_len(width), 8 * blk),
                )
            },
        };
        // Per colour and phase, the 8 groups' values.
        let mut ch = [[_mm256_setzero_si256(); 4]; 3];
        for ph in 0..4 {
            let yy = _mm256_mul_ps(load(y, ph * lay.phase_len + 8 * blk), fy);
            let (uu, vv) = (_mm256_mul_ps(us[ph], fu), vs[ph]);
            let vk = _mm256_mul_ps(vv, fv);
            // 2 v kv as vk + vk: doubling is exact, so this is the scalar's (2 v) kv.
            ch[0][ph] = quantise(_mm256_add_ps(_mm256_add_ps(yy, uu), vk));
            ch[1][ph] = quantise(_mm256_sub_ps(yy, _mm256_add_ps(vk, vk)));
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
        let direct = 96 * blk + 100 <= row.len();
        let p = if direct {
            &mut row[96 * blk..96 * blk + 100]
        } else {
            &mut tmp[..]
        };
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
        if !direct {
            row[96 * blk..96 * blk + 96].copy_from_slice(&tmp[..96]);
        }
    }
    from_opponent_scalar(y, chroma, lay, width, simd..width, row);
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

    /// The pair conversion (AVX2 where the CPU has it) against its scalar copy, bit for bit,
    /// and against the full-resolution conversion: its luma, and the 2x2 means of its chroma.
    #[test]
    fn pair_conversion_matches_its_scalar_copy_and_the_means() {
        for width in [1usize, 2, 7, 31, 32, 33, 63, 64, 65, 97, 130, 333] {
            for step in [1, 2, 4] {
                let hw = width.div_ceil(2);
                let (full, half) = (layout(width, step), layout(hw, step));
                let rows = [pixels(3 * width, 5), pixels(3 * width, 9)];
                let rows = [&rows[0][..], &rows[1][..]];
                let (n, nh) = (full.row_len, half.row_len);
                let mut got = vec![f32::NAN; 2 * n + 2 * nh];
                let mut want = got.clone();
                for (buf, simd) in [(&mut got, true), (&mut want, false)] {
                    let (y0, rest) = buf.split_at_mut(n);
                    let (y1, rest) = rest.split_at_mut(n);
                    let (u, v) = rest.split_at_mut(nh);
                    if simd {
                        to_opponent_pair(rows, full, width, y0, y1, half, u, v);
                    } else {
                        to_opponent_pair_scalar(rows, full, width, 0, [y0, y1], half, u, v);
                    }
                }
                let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&got), bits(&want), "width {width} step {step}");
                // The full-resolution conversion of each row.
                let mut opp = [vec![0f32; 3 * n], vec![0f32; 3 * n]];
                for (row, o) in rows.iter().zip(opp.iter_mut()) {
                    let (y, rest) = o.split_at_mut(n);
                    let (u, v) = rest.split_at_mut(n);
                    to_opponent_scalar(row, full, 0..width, y, u, v);
                }
                for x in 0..width {
                    let p = full.at(x);
                    assert_eq!(got[p].to_bits(), opp[0][p].to_bits(), "luma 0, x {x}");
                    assert_eq!(got[n + p].to_bits(), opp[1][p].to_bits(), "luma 1, x {x}");
                }
                for i in 0..hw {
                    let xs = [2 * i, (2 * i + 1).min(width - 1)];
                    for c in 1..3 {
                        let mean: f32 = opp
                            .iter()
                            .flat_map(|o| xs.map(|x| o[c * n + full.at(x)]))
                            .sum::<f32>()
                            / 4.0;
                        let g = got[2 * n + (c - 1) * nh + half.at(i)];
                        assert!((g - mean).abs() < 1e-3, "width {width} chroma {c} half {i}");
                    }
                }
            }
        }
    }

    /// The step-4 upsampling from regrouped half rows against the pixel-at-a-time one, bit
    /// for bit, and against the bilinear formula; and the inverse conversion from them (AVX2
    /// where the CPU has it) against the conversion from that full-resolution row.
    #[test]
    fn chroma_upsampling_matches_its_scalar_copy_and_its_formula() {
        for width in [
            1usize, 2, 3, 7, 8, 9, 15, 16, 17, 31, 32, 33, 63, 64, 65, 100, 333,
        ] {
            let hw = width.div_ceil(2);
            let (full, half) = (layout(width, 4), layout(hw, 4));
            let half_row = |seed: usize| -> Vec<f32> {
                let mut r = vec![f32::NAN; half.row_len];
                for i in 0..hw {
                    r[half.at(i)] = ((i + seed) * 7 % 11) as f32 - 3.0;
                }
                r
            };
            let w = (0.25, 0.75);
            let rows = [half_row(3), half_row(0), half_row(5), half_row(8)];
            let eo: Vec<Vec<f32>> = rows
                .iter()
                .map(|r| {
                    let mut eo = vec![f32::NAN; 2 * eo_len(width)];
                    chroma_eo(r, half, width, &mut eo);
                    eo
                })
                .collect();
            let halves = Chroma::Halves {
                u: [&eo[0], &eo[1]],
                v: [&eo[2], &eo[3]],
                w,
            };
            let mut up = [vec![0f32; full.row_len], vec![0f32; full.row_len]];
            for (c, up) in up.iter_mut().enumerate() {
                chroma_full_row(&rows[2 * c], &rows[2 * c + 1], w, half, full, width, up);
            }
            let (ha, hb) = (&rows[0], &rows[1]);
            for x in 0..width {
                for (c, up) in up.iter().enumerate() {
                    let (g, want) = (halves.at(c, full, width, x), up[full.at(x)]);
                    assert_eq!(g.to_bits(), want.to_bits(), "width {width} pixel {x}");
                }
                // Half pixel i sits at full coordinate 2i + 0.5.
                let g = up[0][full.at(x)];
                let t = (x as f32 - 0.5) / 2.0;
                let (i0, f) = (t.floor(), t - t.floor());
                let at = |i: f32| half.at((i.max(0.0) as usize).min(hw - 1));
                let c = |i: f32| 0.25 * ha[at(i)] + 0.75 * hb[at(i)];
                let w2 = c(i0) * (1.0 - f) + c(i0 + 1.0) * f;
                assert!(
                    (g - w2).abs() < 1e-4,
                    "full: width {width} pixel {x}: {g} vs {w2}"
                );
            }
            // Luma around mid-grey so that the chroma moves the bytes both ways.
            let y: Vec<f32> = (0..full.row_len).map(|i| 200.0 + (i % 9) as f32).collect();
            let full_chroma = Chroma::Full {
                u: &up[0],
                v: &up[1],
            };
            let mut got = vec![0u8; 3 * width];
            let mut want = got.clone();
            let mut scalar = got.clone();
            from_opponent(&y, halves, full, width, &mut got);
            from_opponent(&y, full_chroma, full, width, &mut want);
            from_opponent_scalar(&y, halves, full, width, 0..width, &mut scalar);
            assert_eq!(got, want, "width {width}: bytes from halves");
            assert_eq!(scalar, want, "width {width}: scalar bytes from halves");
        }
    }

    /// The inverse conversion (AVX2 where the CPU has it) against its scalar copy, and the
    /// round trip back to the same bytes.
    #[test]
    fn inverse_conversion_matches_its_scalar_copy_and_round_trips() {
        for width in [1, 7, 31, 32, 33, 34, 64, 65, 97, 130, 333] {
            for step in [1, 2, 4] {
                let lay = layout(width, step);
                let n = lay.row_len;
                let src = pixels(3 * width, width as u32);
                let mut got = vec![0f32; 3 * n];
                {
                    let (y, rest) = got.split_at_mut(n);
                    let (u, v) = rest.split_at_mut(n);
                    to_opponent_scalar(&src, lay, 0..width, y, u, v);
                }
                let (y, rest) = got.split_at(n);
                let (u, v) = rest.split_at(n);
                let mut same = vec![0u8; src.len()];
                from_opponent(y, Chroma::Full { u, v }, lay, width, &mut same);
                assert_eq!(same, src, "width {width} step {step}: round trip");
                // Perturbed estimates, including values out of range, ties and values no
                // estimate takes, back to bytes.
                let odd = [
                    f32::NAN,
                    f32::INFINITY,
                    -f32::INFINITY,
                    1e30,
                    -1e30,
                    3e4,
                    -3e4,
                ];
                let est: Vec<f32> = got
                    .iter()
                    .enumerate()
                    .map(|(i, v)| match i % 17 {
                        0 => odd[i / 17 % odd.len()],
                        1 => (i / 17 % 300) as f32 - 20.5,
                        _ => v + (i % 13) as f32 * 7.3 - 40.0,
                    })
                    .collect();
                let (y, rest) = est.split_at(n);
                let (u, v) = rest.split_at(n);
                let mut back = vec![0u8; src.len()];
                let mut back_want = vec![0u8; src.len()];
                from_opponent(y, Chroma::Full { u, v }, lay, width, &mut back);
                let full = Chroma::Full { u, v };
                from_opponent_scalar(y, full, lay, width, 0..width, &mut back_want);
                assert_eq!(back, back_want, "width {width} step {step}");
                // Grey estimates on exact ties (luma whose R = G = B is k + 1/2): both copies
                // round them to even.
                let (ky, _, _) = factors();
                let mut tie = vec![0f32; 3 * n];
                let mut want = vec![0u8; src.len()];
                for x in 0..width {
                    let k = (x * 37 % 255) as f32;
                    let mut l = (k + 0.5) / ky;
                    for _ in 0..64 {
                        if l * ky == k + 0.5 {
                            break;
                        }
                        l = f32::from_bits(l.to_bits() + 1);
                    }
                    if l * ky == k + 0.5 {
                        tie[lay.at(x)] = l;
                        want[3 * x..3 * x + 3].fill(k as u8 + (k as u8 & 1));
                    } else {
                        tie[lay.at(x)] = k / ky;
                        want[3 * x..3 * x + 3].fill((k / ky * ky).round() as u8);
                    }
                }
                let (y, rest) = tie.split_at(n);
                let (u, v) = rest.split_at(n);
                from_opponent(y, Chroma::Full { u, v }, lay, width, &mut back);
                assert_eq!(back, want, "width {width} step {step}: ties");
            }
        }
    }
}
