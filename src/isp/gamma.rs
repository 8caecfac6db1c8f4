//! Transfer curves from linear light to 8-bit output: the sRGB curve (IEC 61966-2-1) or none.
//!
//! sRGB goes through a table because `powf` per sample costs more than the rest of the chain.
//! The table is indexed by the linear value quantised to 1/LUT_STEPS; the curve is steepest in
//! its linear toe (slope 12.92, i.e. 3295 output LSB per unit input), so with 8192 steps one
//! step moves the output by at most 0.41 LSB and the entry (the exact value at the step's
//! centre, rounded) is within 1 LSB of `round(255 * srgb(x))` for every x in the step.
//! Linear output is computed directly, not through the table, so that `v / 255` comes back
//! as exactly `v`, which the 8-bit quality protocols depend on.

use super::color::{self, Mat3};

/// The linear curve's 8-bit value of `x` (clipped to [0, 1], NaN as 0), by rounding.
#[inline(always)]
fn linear_byte(x: f32) -> u8 {
    // `max` first: it returns 0 for NaN.
    #[allow(clippy::manual_clamp)]
    let v = x.max(0.0).min(1.0) * 255.0 + 0.5;
    // SAFETY: v is finite and in 0.5..=255.5; the checked `as` cast's NaN and range fix-ups
    // defeat vectorisation.
    unsafe { v.to_int_unchecked::<i32>() as u8 }
}

/// The sRGB table index of `x` (clipped to [0, 1], NaN as 0), in 0..=LUT_STEPS.
#[inline(always)]
fn srgb_index(x: f32) -> u16 {
    // `max` first: it returns 0 for NaN.
    #[allow(clippy::manual_clamp)]
    let v = x.max(0.0).min(1.0) * LUT_STEPS as f32;
    // SAFETY: v is finite and in 0..=LUT_STEPS, which i32 holds (see `linear_byte`).
    unsafe { v.to_int_unchecked::<i32>() as u16 }
}

/// Pixels per block of [`ToneLut::apply_planes`] (its indices stay on the stack).
const PLANE_BLOCK: usize = 256;

/// Table steps over [0, 1]; the table has one entry more, for x = 1.
pub const LUT_STEPS: usize = 8192;

/// Entries the table is padded to (with the value for x = 1): a power of two, so that a lookup
/// masks its index instead of clamping it, one instruction where the clamp took two, on a
/// loop bound by its loads and stores.
const TABLE_LEN: usize = 16_384;
const _: () = assert!(TABLE_LEN > LUT_STEPS && TABLE_LEN.is_power_of_two());

/// The table entry of index `i` (at most `LUT_STEPS` from [`srgb_index`]); the mask keeps
/// the lookup free of a bounds check.
#[inline(always)]
fn lookup(table: &[u8; TABLE_LEN], i: u16) -> u8 {
    table[usize::from(i) & (TABLE_LEN - 1)]
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Curve {
    Srgb,
    Linear,
}

/// Linear f32 (clipped to [0, 1]; NaN counts as 0) to u8.
#[derive(Clone)]
pub struct ToneLut {
    curve: Curve,
    table: Vec<u8>,
}

/// The exact sRGB encoding function (IEC 61966-2-1), linear to encoded, clamped to [0, 1].
/// The one definition of the curve: the LUT, synth and the quality reports all use it.
pub fn srgb_encode(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
}

/// The sRGB decoding function, encoded [0, 1] to linear.
pub fn srgb_decode(v: f64) -> f64 {
    if v <= 0.040_45 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

impl ToneLut {
    pub fn srgb() -> ToneLut {
        let table = (0..TABLE_LEN)
            .map(|i| i.min(LUT_STEPS))
            .map(|i| {
                // The step [i, i+1) / LUT_STEPS is sampled at its centre; the top entry only
                // ever sees x = 1.
                let x = if i == LUT_STEPS {
                    1.0
                } else {
                    (i as f64 + 0.5) / LUT_STEPS as f64
                };
                (255.0 * srgb_encode(x)).round() as u8
            })
            .collect();
        ToneLut {
            curve: Curve::Srgb,
            table,
        }
    }

    /// The padded sRGB table (only called for that curve).
    #[inline(always)]
    fn srgb_table(&self) -> &[u8; TABLE_LEN] {
        self.table[..]
            .try_into()
            .expect("the sRGB table is built with TABLE_LEN entries")
    }

    pub fn linear() -> ToneLut {
        ToneLut {
            curve: Curve::Linear,
            table: Vec::new(),
        }
    }

    pub fn is_linear(&self) -> bool {
        self.curve == Curve::Linear
    }

    /// One value; for tests and one-off use. Rows go through [`ToneLut::apply_row`].
    #[inline]
    pub fn apply(&self, x: f32) -> u8 {
        let x = x.clamp(0.0, 1.0);
        match self.curve {
            Curve::Linear => (x * 255.0 + 0.5) as u8,
            Curve::Srgb => self.table[(x * LUT_STEPS as f32) as usize],
        }
    }

    /// Maps `linear_rgb` to `out` element by element (any interleaving; lengths must match).
    ///
    /// # Panics
    /// If the two slices differ in length.
    pub fn apply_row(&self, linear_rgb: &[f32], out: &mut [u8]) {
        assert_eq!(
            linear_rgb.len(),
            out.len(),
            "ToneLut::apply_row: input and output lengths differ"
        );
        crate::isp::simd::dispatch!(self.apply_row_impl(linear_rgb, out))
    }

    /// [`ToneLut::apply_row`] of three planes into interleaved RGB, through a colour matrix
    /// first if there is one: `out[3 i + c]` from `planes[c][i]`, or from row `c` of `matrix`
    /// times the pixel (the value [`color::apply_row`] gives). Inlined into the caller's loop
    /// (the demosaic's, with its vector width).
    ///
    /// Why the matrix is here: applied as the index is computed, the matrixed planes are
    /// never stored and read back.
    ///
    /// # Panics
    /// If the planes are not `out.len() / 3` long.
    #[inline(always)]
    pub fn apply_planes(&self, matrix: Option<&Mat3>, planes: [&[f32]; 3], out: &mut [u8]) {
        let n = out.len() / 3;
        assert!(
            planes.iter().all(|p| p.len() == n),
            "ToneLut::apply_planes: planes and output lengths differ"
        );
        for (k, o) in out.chunks_mut(3 * PLANE_BLOCK).enumerate() {
            let k0 = k * PLANE_BLOCK;
            let len = o.len() / 3;
            let [r, g, b] = planes.map(|p| &p[k0..k0 + len]);
            match self.curve {
                Curve::Linear => {
                    // Not a hot path (the linear curve is for inspection), so through a row.
                    let mut row = [0u8; PLANE_BLOCK];
                    for c in 0..3 {
                        channel_map(matrix, [r, g, b], c, linear_byte, &mut row[..len]);
                        for (i, &v) in row[..len].iter().enumerate() {
                            o[3 * i + c] = v;
                        }
                    }
                }
                Curve::Srgb => {
                    let table = self.srgb_table();
                    let mut idx = [[0u16; PLANE_BLOCK]; 3];
                    for (c, ix) in idx.iter_mut().enumerate() {
                        channel_map(matrix, [r, g, b], c, srgb_index, &mut ix[..len]);
                    }
                    let [ir, ig, ib] = &idx;
                    assemble(table, len, |c, p| [ir, ig, ib][c][p], o);
                }
            }
        }
    }

    /// [`Self::apply_planes`] for pixels given as their even and odd columns: pixel `2 i` is
    /// `even[c][i]`, pixel `2 i + 1` is `odd[c][i]`, for the `out.len() / 3` pixels. The same
    /// value per pixel, so the same bytes; the demosaic computes its planes split by column
    /// parity, and this takes them without a merge.
    ///
    /// # Panics
    /// If the halves are shorter than the output's even and odd pixel counts.
    #[inline(always)]
    pub fn apply_split(
        &self,
        matrix: Option<&Mat3>,
        even: [&[f32]; 3],
        odd: [&[f32]; 3],
        out: &mut [u8],
    ) {
        let n = out.len() / 3;
        let (ne, no) = (n.div_ceil(2), n / 2);
        let even = even.map(|p| &p[..ne]);
        let odd = odd.map(|p| &p[..no]);
        for (k, o) in out.chunks_mut(3 * PLANE_BLOCK).enumerate() {
            let len = o.len() / 3;
            let (h0, le, lo) = (k * PLANE_BLOCK / 2, len.div_ceil(2), len / 2);
            let e = even.map(|p| &p[h0..h0 + le]);
            let d = odd.map(|p| &p[h0..h0 + lo]);
            match self.curve {
                Curve::Linear => {
                    let mut row = [0u8; PLANE_BLOCK / 2];
                    for c in 0..3 {
                        for (half, src) in [(0, e), (1, d)] {
                            let n = src[c].len();
                            channel_map(matrix, src, c, linear_byte, &mut row[..n]);
                            for (i, &v) in row[..n].iter().enumerate() {
                                o[3 * (2 * i + half) + c] = v;
                            }
                        }
                    }
                }
                Curve::Srgb => {
                    let table = self.srgb_table();
                    let mut idx = [[[0u16; PLANE_BLOCK / 2]; 3]; 2];
                    for (half, src) in [e, d].into_iter().enumerate() {
                        for (c, ix) in idx[half].iter_mut().enumerate() {
                            channel_map(matrix, src, c, srgb_index, &mut ix[..src[c].len()]);
                        }
                    }
                    let [ie, io] = &idx;
                    assemble(table, len, |c, p| [ie, io][p & 1][c][p / 2], o);
                }
            }
        }
    }

    #[inline(always)]
    fn apply_row_impl(&self, linear_rgb: &[f32], out: &mut [u8]) {
        match self.curve {
            Curve::Linear => {
                for (o, &x) in out.iter_mut().zip(linear_rgb) {
                    *o = linear_byte(x);
                }
            }
            Curve::Srgb => {
                let table = self.srgb_table();
                // Two passes per block: the index arithmetic is a straight map that the
                // compiler vectorises, the lookups a plain gather. Interleaved in one loop
                // with a checked cast, nothing is vectorised: 19 ms per 1080p frame on one
                // core against 8 ms this way (benches/kernels.rs, gamma_1080p).
                const BLOCK: usize = 192;
                let mut idx = [0u16; BLOCK];
                for (xs, os) in linear_rgb.chunks(BLOCK).zip(out.chunks_mut(BLOCK)) {
                    let idx = &mut idx[..xs.len()];
                    for (i, &x) in idx.iter_mut().zip(xs) {
                        *i = srgb_index(x);
                    }
                    for (o, &i) in os.iter_mut().zip(idx.iter()) {
                        *o = lookup(table, i);
                    }
                }
            }
        }
    }
}

/// `out[i] = f(x)` for every pixel `i` of the planes (as many as `out` holds), `x` being
/// channel `c` of the pixel, or row `c` of `matrix` times it (the value
/// [`color::apply_row`] gives). The one loop of both plane entry points, for both curves; the
/// match is outside it and the output is zipped, not indexed, so each arm vectorises.
#[inline(always)]
fn channel_map<T>(
    matrix: Option<&Mat3>,
    [r, g, b]: [&[f32]; 3],
    c: usize,
    f: impl Fn(f32) -> T,
    out: &mut [T],
) {
    match matrix {
        None => {
            for (o, &x) in out.iter_mut().zip([r, g, b][c]) {
                *o = f(x);
            }
        }
        Some(m) => {
            for (((o, &r), &g), &b) in out.iter_mut().zip(r).zip(g).zip(b) {
                *o = f(color::mix(&m[c], r, g, b));
            }
        }
    }
}

/// Writes `len` pixels of 8-bit RGB to `o` from their tone-table indices, `idx(c, p)` for
/// channel `c` of pixel `p`. Eight pixels are 24 bytes, stored as three words assembled in
/// registers: one byte store per sample had bound this loop on the store port, and it was a
/// quarter of the develop stage.
#[inline(always)]
fn assemble(table: &[u8; TABLE_LEN], len: usize, idx: impl Fn(usize, usize) -> u16, o: &mut [u8]) {
    let look = |c: usize, p: usize| u64::from(lookup(table, idx(c, p)));
    let whole = len / 8;
    for (q, dst) in o[..24 * whole].chunks_exact_mut(24).enumerate() {
        // Pixel p as 24 bits, red lowest; three of them to a word, split where a word ends.
        let px = |p: usize| {
            let p = 8 * q + p;
            look(0, p) | look(1, p) << 8 | look(2, p) << 16
        };
        let words = [
            px(0) | px(1) << 24 | px(2) << 48,
            px(2) >> 16 | px(3) << 8 | px(4) << 32 | px(5) << 56,
            px(5) >> 8 | px(6) << 16 | px(7) << 40,
        ];
        for (d, w) in dst.chunks_exact_mut(8).zip(words) {
            d.copy_from_slice(&w.to_le_bytes());
        }
    }
    for p in 8 * whole..len {
        for c in 0..3 {
            o[3 * p + c] = lookup(table, idx(c, p));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_is_exact_for_8bit_values() {
        let lut = ToneLut::linear();
        let input: Vec<f32> = (0..=255).map(|v| v as f32 / 255.0).collect();
        let mut out = vec![0u8; 256];
        lut.apply_row(&input, &mut out);
        for (v, &o) in out.iter().enumerate() {
            assert_eq!(o as usize, v);
        }
    }

    #[test]
    fn srgb_within_one_lsb_everywhere() {
        let lut = ToneLut::srgb();
        // Dense sweep plus both sides of every table step boundary.
        let mut xs: Vec<f32> = (0..=2_000_000).map(|i| i as f32 / 2_000_000.0).collect();
        for i in 0..=LUT_STEPS {
            let b = i as f32 / LUT_STEPS as f32;
            xs.extend([b, b.next_down_compat(), b.next_up_compat()]);
        }
        let mut out = vec![0u8; xs.len()];
        lut.apply_row(&xs, &mut out);
        let mut worst = 0i32;
        for (&x, &o) in xs.iter().zip(&out) {
            let want = (255.0 * srgb_encode(x.clamp(0.0, 1.0) as f64)).round() as i32;
            worst = worst.max((o as i32 - want).abs());
        }
        assert!(worst <= 1, "worst error {worst} LSB");
        // Ends and a known mid value: srgb(0.5) = 0.7354 -> 188.
        assert_eq!(lut.apply(0.0), 0);
        assert_eq!(lut.apply(1.0), 255);
        assert_eq!(lut.apply(0.5), 188);
    }

    #[test]
    fn out_of_range_and_nan_clip() {
        for lut in [ToneLut::srgb(), ToneLut::linear()] {
            let mut out = [7u8; 5];
            lut.apply_row(
                &[-1.0, 2.0, f32::NAN, f32::INFINITY, f32::NEG_INFINITY],
                &mut out,
            );
            assert_eq!(out, [0, 255, 0, 255, 0]);
        }
    }

    trait NextF32 {
        fn next_up_compat(self) -> f32;
        fn next_down_compat(self) -> f32;
    }
    impl NextF32 for f32 {
        fn next_up_compat(self) -> f32 {
            if self >= 1.0 {
                self
            } else {
                f32::from_bits(self.to_bits() + 1)
            }
        }
        fn next_down_compat(self) -> f32 {
            if self <= 0.0 {
                self
            } else {
                f32::from_bits(self.to_bits() - 1)
            }
        }
    }
}
