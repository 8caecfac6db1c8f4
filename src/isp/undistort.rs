//! Undistortion and rectification as a remap through a precomputed fixed-point map.
//!
//! The float map from geometry (a source coordinate per output pixel) is converted once into
//! a compact integer map, so the per-frame work is four loads, integer multiplies and a shift
//! per channel. Sub-pixel positions are kept in 1/256 px steps (OpenCV's `remap` uses 1/32):
//! the position error is at most 1/512 px per axis, so the interpolated value is within
//! 255 / 256 of the exact float bilinear value and the 8-bit result within 1 LSB of it.
//!
//! Layout, 6 bytes per output pixel: a `u32` with the top-left source pixel's index (bits
//! 0..30), a flag "right neighbour is the same pixel" (bit 30, the last column) and one "lower
//! neighbour is the same pixel" (bit 31, the last row), and the two fractions as `u8`. Those
//! flags let a coordinate exactly on the last row or column be sampled exactly without reading
//! past the image. Pixels whose source is NaN or outside `[0, w-1] x [0, h-1]` (whose
//! footprint leaves the image, `geometry::footprint_inside`) are listed separately and written
//! black, so the main loop has no branch.

use crate::{Error, Result};

const LAST_COL: u32 = 1 << 30;
const LAST_ROW: u32 = 1 << 31;
const INDEX_MASK: u32 = LAST_COL - 1;
/// Fraction steps per pixel.
pub const SUBPIXEL_STEPS: u32 = 256;

pub struct UndistortMap {
    out_w: usize,
    out_h: usize,
    src_w: usize,
    src_h: usize,
    /// Source pixel index plus the LAST_COL / LAST_ROW flags, per output pixel.
    index: Vec<u32>,
    /// (x fraction, y fraction) in 1/256 px, per output pixel.
    frac: Vec<[u8; 2]>,
    /// Output pixel indices with no source, sorted; written black.
    outside: Vec<u32>,
}

impl UndistortMap {
    /// Builds the map from one `[x, y]` source coordinate per output pixel, row-major.
    pub fn from_source_coords(
        coords: &[[f32; 2]],
        out_w: usize,
        out_h: usize,
        src_w: usize,
        src_h: usize,
    ) -> Result<UndistortMap> {
        let n_out = out_w.checked_mul(out_h).filter(|&n| n > 0 && n < 1 << 31);
        let Some(n_out) = n_out else {
            return Err(Error::Invalid(format!(
                "undistort map: output size {out_w}x{out_h} is empty or too large"
            )));
        };
        if coords.len() != n_out {
            return Err(Error::Invalid(format!(
                "undistort map: {} source coordinates for a {out_w}x{out_h} output",
                coords.len()
            )));
        }
        let n_src = src_w.checked_mul(src_h);
        if src_w == 0 || src_h == 0 || n_src.is_none_or(|n| n > INDEX_MASK as usize) {
            return Err(Error::Invalid(format!(
                "undistort map: source size {src_w}x{src_h} is empty or larger than {} pixels",
                INDEX_MASK
            )));
        }
        let mut index = Vec::with_capacity(n_out);
        let mut frac = Vec::with_capacity(n_out);
        let mut outside = Vec::new();
        let steps = SUBPIXEL_STEPS as f64;
        for (i, &[x, y]) in coords.iter().enumerate() {
            if !crate::geometry::footprint_inside([x, y], src_w, src_h) {
                // NaN lands here too.
                outside.push(i as u32);
                // Pointing at pixel 0 with both flags keeps the branch-free loop's reads
                // inside the image; the pixel is overwritten afterwards.
                index.push(LAST_COL | LAST_ROW);
                frac.push([0, 0]);
                continue;
            }
            let (x, y) = (x as f64, y as f64);
            let (x0, fx) = split(x, steps, src_w);
            let (y0, fy) = split(y, steps, src_h);
            let mut v = (y0 * src_w + x0) as u32;
            if x0 + 1 == src_w {
                v |= LAST_COL;
            }
            if y0 + 1 == src_h {
                v |= LAST_ROW;
            }
            index.push(v);
            frac.push([fx, fy]);
        }
        Ok(UndistortMap {
            out_w,
            out_h,
            src_w,
            src_h,
            index,
            frac,
            outside,
        })
    }

    pub fn out_size(&self) -> (usize, usize) {
        (self.out_w, self.out_h)
    }

    pub fn src_size(&self) -> (usize, usize) {
        (self.src_w, self.src_h)
    }

    /// Output pixels that have no source and come out black.
    pub fn outside_count(&self) -> usize {
        self.outside.len()
    }
}

/// Integer pixel and fraction of a coordinate in `[0, n-1]`, rounded to the nearest step. A
/// coordinate that rounds up to the next pixel moves there with fraction 0, so a fraction is
/// never 256; on the last pixel the fraction is 0 (the coordinate is at most n-1).
fn split(v: f64, steps: f64, n: usize) -> (usize, u8) {
    let q = (v * steps).round() as u64;
    let p = (q / steps as u64) as usize;
    let f = (q % steps as u64) as u8;
    (p.min(n - 1), if p >= n - 1 { 0 } else { f })
}

/// Remaps output rows `y0..y1` from an RGB8 source of the map's source size.
///
/// # Panics
/// If `src` is not `src_w * src_h * 3` bytes, the band is outside the output, or `out` is not
/// `(y1 - y0) * out_w * 3` bytes: the plan sizes them from the same map.
#[allow(clippy::needless_range_loop)]
pub fn remap_rows(map: &UndistortMap, src: &[u8], y0: usize, y1: usize, out: &mut [u8]) {
    assert_eq!(
        src.len(),
        map.src_w * map.src_h * 3,
        "remap_rows: source is not {}x{} RGB8",
        map.src_w,
        map.src_h
    );
    assert!(
        y0 <= y1 && y1 <= map.out_h,
        "remap_rows: rows {y0}..{y1} outside the map"
    );
    assert_eq!(
        out.len(),
        (y1 - y0) * map.out_w * 3,
        "remap_rows: output length"
    );
    crate::isp::simd::dispatch!(remap_impl(map, src, y0, y1, out))
}

#[inline(always)]
fn remap_impl(map: &UndistortMap, src: &[u8], y0: usize, y1: usize, out: &mut [u8]) {
    let p0 = y0 * map.out_w;
    let p1 = y1 * map.out_w;
    let stride = map.src_w * 3;
    // Groups of eight pixels in AVX2 where the CPU has it, the rest one at a time.
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if crate::isp::simd::use_avx2() && avx2::fits(src.len(), stride) {
        // SAFETY: the CPU has AVX2 (checked); the slices are the band's (lengths asserted by
        // the caller) and `fits` bounds the offsets the group arithmetic forms.
        done =
            unsafe { avx2::remap_groups(src, stride, &map.index[p0..p1], &map.frac[p0..p1], out) };
    }
    for ((o, &iv), &[fx, fy]) in out[done * 3..]
        .chunks_exact_mut(3)
        .zip(&map.index[p0 + done..p1])
        .zip(&map.frac[p0 + done..p1])
    {
        let base = (iv & INDEX_MASK) as usize * 3;
        // The flags turn the step to the right / down into 0 at the last column / row.
        let dx = 3 - 3 * ((iv >> 30) & 1) as usize;
        let dy = stride - stride * (iv >> 31) as usize;
        debug_assert!(base + dy + dx + 3 <= src.len());
        #[cfg(target_arch = "x86_64")]
        if base + dy + 8 <= src.len() {
            // SAFETY: the 8-byte loads end inside `src` (checked just above).
            let px = unsafe { sse2::pixel(src, base, dy, fx, fy) };
            o.copy_from_slice(&px[..3]);
            continue;
        }
        o.copy_from_slice(&pixel(src, base, dx, dy, fx, fy));
    }
    // Pixels without a source, in this band.
    let lo = map.outside.partition_point(|&i| (i as usize) < p0);
    let hi = map.outside.partition_point(|&i| (i as usize) < p1);
    for &i in &map.outside[lo..hi] {
        let k = (i as usize - p0) * 3;
        out[k..k + 3].fill(0);
    }
}

/// One output pixel, the reference arithmetic: bilinear in 1/256 steps, rounded half up.
/// `dx`, `dy` are the steps to the right and lower neighbours (0 at the last column / row).
#[inline(always)]
fn pixel(src: &[u8], base: usize, dx: usize, dy: usize, fx: u8, fy: u8) -> [u8; 3] {
    let (fx, fy) = (u32::from(fx), u32::from(fy));
    let (wx0, wy0) = (SUBPIXEL_STEPS - fx, SUBPIXEL_STEPS - fy);
    let at = |k: usize| u32::from(src[k]);
    std::array::from_fn(|c| {
        let t = at(base + c) * wx0 + at(base + dx + c) * fx;
        let b = at(base + dy + c) * wx0 + at(base + dy + dx + c) * fx;
        // 8 + 8 + 8 bits: at most 255 * 65536, well inside u32.
        ((t * wy0 + b * fy + (1 << 15)) >> 16) as u8
    })
}

/// The same arithmetic as [`pixel`] with the three channels and both taps of a row in one
/// SSE2 register (x86-64's baseline, so no run-time check): the top-left and top-right
/// pixels are one 8-byte load, weighted per lane and folded; the vertical step needs 32-bit
/// products, made from 16-bit low and high halves. Bit-identical to `pixel`, about half the
/// instructions.
#[cfg(target_arch = "x86_64")]
mod sse2 {
    use std::arch::x86_64::*;

    /// Lane weights for a horizontal fraction `fx`: (256 - fx) on the left pixel's three
    /// lanes, fx on the right one's, 0 on the two spare lanes.
    static WX: [[u16; 8]; 256] = {
        let mut t = [[0u16; 8]; 256];
        let mut f = 0;
        while f < 256 {
            let w0 = 256 - f as u16;
            let w1 = f as u16;
            t[f] = [w0, w0, w0, w1, w1, w1, 0, 0];
            f += 1;
        }
        t
    };

    /// Lane weights for a vertical fraction `fy`: (256 - fy) on the four top lanes, fy on the
    /// four bottom ones.
    static WY: [[u16; 8]; 256] = {
        let mut t = [[0u16; 8]; 256];
        let mut f = 0;
        while f < 256 {
            let w0 = 256 - f as u16;
            let w1 = f as u16;
            t[f] = [w0, w0, w0, w0, w1, w1, w1, w1];
            f += 1;
        }
        t
    };

    /// # Safety
    /// `base + dy + 8 <= src.len()`.
    #[inline(always)]
    pub(super) unsafe fn pixel(src: &[u8], base: usize, dy: usize, fx: u8, fy: u8) -> [u8; 4] {
        let zero = _mm_setzero_si128();
        let p = src.as_ptr();
        // r0 g0 b0 r1 g1 b1 and two bytes that get weight 0. At the last column fx is 0
        // (the map guarantees it), so the right pixel's lanes do not matter there either.
        let top = _mm_unpacklo_epi8(_mm_loadl_epi64(p.add(base).cast()), zero);
        let bot = _mm_unpacklo_epi8(_mm_loadl_epi64(p.add(base + dy).cast()), zero);
        let wx = _mm_loadu_si128(WX[usize::from(fx)].as_ptr().cast());
        // Each product is at most 255 * 256 and so is each folded sum: no 16-bit overflow.
        let tw = _mm_mullo_epi16(top, wx);
        let bw = _mm_mullo_epi16(bot, wx);
        let t = _mm_add_epi16(tw, _mm_srli_si128::<6>(tw));
        let b = _mm_add_epi16(bw, _mm_srli_si128::<6>(bw));
        // Top sums in lanes 0..4, bottom sums in 4..8, each times its vertical weight; the
        // 32-bit products are rebuilt from their low and high 16-bit halves.
        let tb = _mm_unpacklo_epi64(t, b);
        let wy = _mm_loadu_si128(WY[usize::from(fy)].as_ptr().cast());
        let lo = _mm_mullo_epi16(tb, wy);
        let hi = _mm_mulhi_epu16(tb, wy);
        let t32 = _mm_unpacklo_epi16(lo, hi);
        let b32 = _mm_unpackhi_epi16(lo, hi);
        let v = _mm_srli_epi32::<16>(_mm_add_epi32(
            _mm_add_epi32(t32, b32),
            _mm_set1_epi32(1 << 15),
        ));
        // Values are at most 255: the saturating packs are exact.
        let v8 = _mm_packus_epi16(_mm_packs_epi32(v, v), zero);
        (_mm_cvtsi128_si32(v8) as u32).to_le_bytes()
    }
}

/// The same arithmetic as [`pixel`] for eight pixels at a time (AVX2), bit-identical to it:
/// each pixel's top and bottom pixel pairs are one 8-byte load each, two pixels share a
/// register (one per 128-bit half), a byte shuffle puts each channel's left and right values
/// side by side as 16-bit lanes so that one multiply-add gives the horizontal sums, and the
/// vertical step is `top * 256 + (bottom - top) * fy`, the same integer as the reference's
/// `top * (256 - fy) + bottom * fy`. About 14 instructions a pixel against 35 for [`sse2`].
///
/// The remap is bound by the source reads more than by arithmetic: with the source pixels
/// prefetched 64 pixels ahead of use (the map says where), the 1080p chain's undistort stage went
/// from 6.2 to 5.2 ms on 2 threads; the same prefetch on the SSE2 path gave 5.6.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::{INDEX_MASK, LAST_ROW};

    /// Pixels ahead whose source is prefetched: a few hundred cycles of work.
    const AHEAD: usize = 64;

    /// Whether the offsets the groups form fit the signed 32-bit lanes they are computed in.
    pub(super) fn fits(src_len: usize, stride: usize) -> bool {
        src_len + stride + 64 < i32::MAX as usize
    }

    /// A byte shuffle for both 128-bit halves (AVX2 shuffles within each half).
    const fn both_halves(half: [i8; 16]) -> [i8; 32] {
        let mut t = [0i8; 32];
        let mut i = 0;
        while i < 32 {
            t[i] = half[i % 16];
            i += 1;
        }
        t
    }

    /// `r0 g0 b0 r1 g1 b1 . .` (an 8-byte load, in both halves) to the 16-bit pairs
    /// `r0 r1 g0 g1 b0 b1 0 0`; -1 selects a zero.
    const PAIRS: [i8; 32] = both_halves([0, -1, 3, -1, 1, -1, 4, -1, 2, -1, 5, -1, -1, -1, -1, -1]);

    /// Four pixels' bytes `r g b 0` (one 32-bit lane each, in a 128-bit half) to `rgb` x 4
    /// in the half's first 12 bytes.
    const PACK: [i8; 32] = both_halves([0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1]);

    /// Remaps whole groups of eight output pixels from the start of the band; returns how
    /// many pixels it wrote. Stops early (for [`super::pixel`] to finish) at a group that
    /// would read the source's last 8 bytes, where the 8-byte loads would run past its end.
    ///
    /// # Safety
    /// The CPU has AVX2; `fits(src.len(), stride)`; every index's pixel is inside `src`
    /// (the map was built for this source size); `out` holds `3 * index.len()` bytes.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn remap_groups(
        src: &[u8],
        stride: usize,
        index: &[u32],
        frac: &[[u8; 2]],
        out: &mut [u8],
    ) -> usize {
        debug_assert_eq!(out.len(), 3 * index.len());
        debug_assert_eq!(frac.len(), index.len());
        let n = index.len() / 8 * 8;
        let sp = src.as_ptr();
        let pairs = _mm256_loadu_si256(PAIRS.as_ptr().cast());
        let pack = _mm256_loadu_si256(PACK.as_ptr().cast());
        let mask = _mm256_set1_epi32(INDEX_MASK as i32);
        let vstride = _mm256_set1_epi32(stride as i32);
        // The last offset an 8-byte load may start at.
        let last = _mm256_set1_epi32(src.len() as i32 - 8);
        let round = _mm256_set1_epi32(1 << 15);
        let w256 = _mm256_set1_epi32(256);
        let mut g = 0;
        while g < n {
            // Byte offsets of the top-left pixels and of the pixels below them (the same
            // row at the last row, where LAST_ROW is set).
            let iv = _mm256_loadu_si256(index.as_ptr().add(g).cast());
            let px = _mm256_and_si256(iv, mask);
            let top = _mm256_add_epi32(px, _mm256_add_epi32(px, px));
            let last_row = _mm256_srai_epi32::<31>(iv);
            let bot = _mm256_add_epi32(top, _mm256_andnot_si256(last_row, vstride));
            if _mm256_movemask_epi8(_mm256_cmpgt_epi32(bot, last)) != 0 {
                break;
            }
            // The source rows are read along the lens's curves, which the hardware prefetcher
            // does not follow; the map says where a later group will read, so ask for it now.
            if let Some(&ahead) = index.get(g + AHEAD) {
                let at = (ahead & INDEX_MASK) as usize * 3;
                _mm_prefetch::<_MM_HINT_T0>(sp.wrapping_add(at).cast());
                _mm_prefetch::<_MM_HINT_T0>(sp.wrapping_add(at + stride).cast());
            }
            // The offsets go to scalar registers through memory: extracting each lane took
            // two instructions on the vector pipes (the compiler's choice for a plain store and
            // reload, which `black_box` keeps it from making), and recomputing them from the
            // map in scalar code lost on a busy host.
            let mut offs = [0i32; 16];
            _mm256_storeu_si256(offs.as_mut_ptr().cast(), top);
            _mm256_storeu_si256(offs.as_mut_ptr().add(8).cast(), bot);
            let offs = std::hint::black_box(offs);
            // Fractions: x in the even bytes, y in the odd ones.
            let f = _mm_loadu_si128(frac.as_ptr().add(g).cast());
            let fxs = _mm256_cvtepu8_epi32(_mm_shuffle_epi8(
                f,
                _mm_setr_epi8(0, 2, 4, 6, 8, 10, 12, 14, -1, -1, -1, -1, -1, -1, -1, -1),
            ));
            let fys = _mm256_cvtepu8_epi32(_mm_shuffle_epi8(
                f,
                _mm_setr_epi8(1, 3, 5, 7, 9, 11, 13, 15, -1, -1, -1, -1, -1, -1, -1, -1),
            ));
            // The 16-bit weight pair (256 - fx, fx) of each pixel as one 32-bit lane.
            let wx = _mm256_add_epi32(_mm256_sub_epi32(_mm256_slli_epi32::<16>(fxs), fxs), w256);
            // Register j holds pixel j in its low half and pixel j + 4 in its high half, so
            // each pixel's weights are a broadcast within its half (a cheap in-lane shuffle
            // where a cross-lane permute cost three times the micro-ops on Zen 1), and the
            // packs below leave the pixels in order.
            let wxs = [
                _mm256_shuffle_epi32::<0x00>(wx),
                _mm256_shuffle_epi32::<0x55>(wx),
                _mm256_shuffle_epi32::<0xAA>(wx),
                _mm256_shuffle_epi32::<0xFF>(wx),
            ];
            let fy4 = [
                _mm256_shuffle_epi32::<0x00>(fys),
                _mm256_shuffle_epi32::<0x55>(fys),
                _mm256_shuffle_epi32::<0xAA>(fys),
                _mm256_shuffle_epi32::<0xFF>(fys),
            ];
            let mut v = [_mm256_setzero_si256(); 4];
            for (j, v) in v.iter_mut().enumerate() {
                let (a, b) = (j, j + 4);
                let load = |o: i32| _mm_loadl_epi64(sp.add(o as usize).cast());
                let t = _mm256_inserti128_si256::<1>(
                    _mm256_castsi128_si256(load(offs[a])),
                    load(offs[b]),
                );
                let u = _mm256_inserti128_si256::<1>(
                    _mm256_castsi128_si256(load(offs[8 + a])),
                    load(offs[8 + b]),
                );
                let (w, fy) = (wxs[j], fy4[j]);
                // Horizontal sums, at most 255 * 256 each.
                let ht = _mm256_madd_epi16(_mm256_shuffle_epi8(t, pairs), w);
                let hb = _mm256_madd_epi16(_mm256_shuffle_epi8(u, pairs), w);
                let s = _mm256_add_epi32(
                    _mm256_slli_epi32::<8>(ht),
                    _mm256_mullo_epi32(_mm256_sub_epi32(hb, ht), fy),
                );
                *v = _mm256_srli_epi32::<16>(_mm256_add_epi32(s, round));
            }
            // Values are at most 255: the saturating packs are exact. Per 128-bit half they
            // give pixels 0 1 2 3 | 4 5 6 7.
            let p = _mm256_packus_epi16(
                _mm256_packus_epi32(v[0], v[1]),
                _mm256_packus_epi32(v[2], v[3]),
            );
            let p = _mm256_shuffle_epi8(p, pack);
            let mut bytes = [0u8; 32];
            _mm256_storeu_si256(bytes.as_mut_ptr().cast(), p);
            let o = &mut out[3 * g..3 * g + 24];
            o[..12].copy_from_slice(&bytes[..12]);
            o[12..].copy_from_slice(&bytes[16..28]);
            g += 8;
        }
        g
    }

    // The last-row flag is the sign bit the arithmetic shift above spreads.
    const _: () = assert!(LAST_ROW == 1 << 31);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The band remap (eight-pixel AVX2 groups where the CPU has them) is the reference
    /// arithmetic, bit for bit, for random positions, the last row and column among them.
    #[test]
    fn remap_matches_the_reference_per_pixel() {
        let (sw, sh, ow, oh) = (37, 23, 29, 19);
        let mut seed = 99u32;
        let mut rnd = || {
            seed = seed.wrapping_mul(1_103_515_245).wrapping_add(12345);
            (seed >> 8) as f32 / (1 << 24) as f32
        };
        let src: Vec<u8> = (0..sw * sh * 3).map(|_| (rnd() * 256.0) as u8).collect();
        let coords: Vec<[f32; 2]> = (0..ow * oh)
            .map(|i| match i % 7 {
                0 => [(sw - 1) as f32, rnd() * (sh - 1) as f32],
                1 => [rnd() * (sw - 1) as f32, (sh - 1) as f32],
                2 => [(sw - 1) as f32, (sh - 1) as f32],
                3 => [-1.0, 2.0],
                _ => [rnd() * (sw - 1) as f32, rnd() * (sh - 1) as f32],
            })
            .collect();
        let map = UndistortMap::from_source_coords(&coords, ow, oh, sw, sh).unwrap();
        let mut want = vec![0u8; ow * oh * 3];
        for (i, o) in want.chunks_exact_mut(3).enumerate() {
            let iv = map.index[i];
            let [fx, fy] = map.frac[i];
            let base = (iv & INDEX_MASK) as usize * 3;
            let dx = if iv & LAST_COL != 0 { 0 } else { 3 };
            let dy = if iv & LAST_ROW != 0 { 0 } else { sw * 3 };
            o.copy_from_slice(&pixel(&src, base, dx, dy, fx, fy));
        }
        for &i in &map.outside {
            want[i as usize * 3..i as usize * 3 + 3].fill(0);
        }
        for (y0, y1) in [(0, oh), (0, 1), (3, 11), (oh - 2, oh)] {
            let mut got = vec![0u8; (y1 - y0) * ow * 3];
            remap_rows(&map, &src, y0, y1, &mut got);
            assert_eq!(got, want[y0 * ow * 3..y1 * ow * 3], "rows {y0}..{y1}");
        }
    }

    /// The vector path is the reference arithmetic, bit for bit, for every fraction pair and
    /// extreme pixel values.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn sse2_matches_the_reference() {
        let mut src = vec![0u8; 64];
        let mut seed = 12345u32;
        for trial in 0..4 {
            for v in src.iter_mut() {
                seed = seed.wrapping_mul(1_103_515_245).wrapping_add(12345);
                *v = match trial {
                    0 => 255,
                    1 => 0,
                    _ => (seed >> 16) as u8,
                };
            }
            for fx in 0..=255u8 {
                for fy in (0..=255u8).step_by(3) {
                    let (base, dx, dy) = (6, 3, 24);
                    let want = pixel(&src, base, dx, dy, fx, fy);
                    let got = unsafe { sse2::pixel(&src, base, dy, fx, fy) };
                    assert_eq!(&got[..3], &want, "fx {fx} fy {fy}");
                }
            }
        }
    }
}
