//! Denoising of the developed 8-bit sRGB frame: overlapping 8x8 DCT patches in an orthonormal
//! opponent colour space, in two passes, as BM3D's two steps without the block matching.
//!
//! Pass one hard-thresholds each patch's coefficients and aggregates the patches into a pilot
//! estimate. Pass two transforms the noisy patch and the pilot patch at the same place and keeps
//! each noisy coefficient with the empirical Wiener gain P^2 / (P^2 + sigma^2), P being the pilot
//! coefficient: where the pilot says there is signal the coefficient is kept whole, where it says
//! there is none it is shrunk, with no hard decision. Pass two runs on luma only: the chroma
//! channels are nearly all below threshold, and there it added 0.14 dB for twice the work.
//!
//! Chroma is denoised at half resolution: each channel's 2x2 means (noise sigma / 2) go
//! through pass one, and the estimate comes back up bilinearly. An 8x8 patch then spans 16x16
//! pixels, which suits chroma, smooth between luma's edges, better than full resolution did:
//! on Kodak24 with AWGN (`pinhole quality denoise`) the method gives 35.27 / 30.22 dB at sigma
//! 10 / 25, against 35.21 / 29.88 with full-resolution chroma (and 34.81 / 29.51 for pass one
//! alone), for a quarter of the chroma work; chroma had been 40% of the stage.
//! `tests/denoise.rs` holds the floors.
//!
//! Why sRGB and not linear or Bayer: the stage then has one meaning for `SIGMA` (the noise
//! standard deviation in 8-bit output units, what a user measures on the frame they get), it
//! applies unchanged to 8-bit RGB input, and the tone curve has already made the noise roughly
//! uniform across brightness, which a single global threshold needs.
//! Why opponent space: R, G and B noise of a colour image is close to independent while the signal
//! is strongly correlated, so the orthonormal transform Y = (R+G+B)/sqrt3, U = (R-B)/sqrt2,
//! V = (R-2G+B)/sqrt6 packs the signal into Y and keeps the noise white with the same sigma in
//! every channel; the chroma channels are then almost all below threshold.
//!
//! Aggregation: each patch adds its estimate with a patch weight (1 / retained coefficients in
//! pass one, 1 / sum of squared gains in pass two, both inverse to the patch's residual noise, so
//! flat patches dominate near edges where busy ones ring) times a Kaiser window (beta 2) over the
//! patch, which down-weights patch borders where the block transform is least reliable.
//!
//! Schedule inside the kernel (why it is fast): patches sit on a global grid every `step`
//! pixels. The planes are stored split by column phase (`x % step`), so the patches of eight
//! consecutive grid columns read eight consecutive floats: one SIMD lane per patch, no transposes
//! and no gathers. The vertical transform of a grid row is done once for the whole row and shared
//! by all patches on it; the 8-point transforms are Arai, Agui and Nakajima's scaled DCT (29
//! additions and 5 multiplications), their scales folded into per-coefficient thresholds, noise
//! variances and one multiply before the inverse (the inverse is the forward's flow graph
//! transposed). The inverse runs the other way round: each patch's horizontal inverse is added into
//! the grid row's sums in vertical frequency, and one vertical inverse per grid row (with the
//! window's row taps) spreads them over the eight rows, since every patch of a grid row covers
//! the same rows. A band is swept top to bottom once: pass one on luma runs one grid row ahead,
//! each pass-two row runs as soon as the pilot under it is complete, the half-resolution chroma
//! sweep runs as far as the rows being emitted need, and only the rows around the sweep are
//! kept (rings of 32 rows), so the working set stays a few rows deep and no rows are computed
//! twice except a halo at the band's top.
//!
//! Patch positions are global (every `step` pixels plus one flush with the right and bottom
//! edges, on the half-resolution grid for chroma) and every pixel sums its patches in the same
//! order however the frame is split into bands, so banded output is bit-identical to a single
//! band.

use super::lanes::{Lanes, Portable, LANES};
use super::opponent::{
    chroma_eo, chroma_full_row, eo_len, from_opponent, to_opponent_pair, Chroma, PhaseLayout,
};
use crate::error::{Error, Result};

pub use super::noise::{estimate_sigma, sigma_from_raw};

/// Side of a DCT patch.
pub const PATCH: usize = 8;
/// Rows each ring of planes holds: the band is swept top to bottom and only the rows around the
/// sweep are kept, row `y` in slot `y % RING`. Live rows reach from 7 above the pass-two grid
/// row being computed (where a band starts) to 15 below it (pass one runs until the pilot under
/// that grid row is final), 22 at most for any step.
const RING: usize = 32;

/// Pass-one luma grid rows whose 2D coefficients are kept for pass two (which needs the same
/// noisy patches' transforms): at step 4 pass one runs one grid row ahead, so two suffice; at
/// smaller steps it runs further and pass two recomputes.
const LUMA_COLS: usize = 2;

/// Float offset of row `y` in a ring of rows `row_len` long.
#[inline(always)]
fn ring(y: usize, row_len: usize) -> usize {
    (y % RING) * row_len
}

/// Ring offsets of the rows `py..py + 8` of a grid row.
#[inline(always)]
fn ring_rows(py: usize, row_len: usize) -> [usize; PATCH] {
    let mut rows = [0; PATCH];
    for (n, r) in rows.iter_mut().enumerate() {
        *r = ring(py + n, row_len);
    }
    rows
}

/// Half rows of regrouped chroma kept: an output row reads two consecutive ones.
const EO_SLOTS: usize = 4;

/// Largest frame side accepted: keeps scratch sizes bounded whatever a caller passes.
pub const MAX_SIDE: usize = 1 << 15;

/// Pass-one hard threshold in units of sigma: BM3D's level, a constant (never tuned per image).
const HARD_THRESHOLD: f32 = 2.7;

/// Kaiser window, beta = 2, 8 taps: I0(2 sqrt(1 - (2n/7 - 1)^2)) / I0(2)
/// (`tests::kaiser_table_matches_its_formula` recomputes it).
const KAISER: [f32; PATCH] = [
    0.438_676_3,
    0.681_324_3,
    0.876_839_9,
    0.985_822_5,
    0.985_822_5,
    0.876_839_9,
    0.681_324_3,
    0.438_676_3,
];

/// Speed/quality trade-off: the patch grid step. Every pixel is covered by (8 / step)^2 patches.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum DenoiseMode {
    /// Step 4: 4 patches per pixel (of luma; chroma's grid is at half resolution); the
    /// real-time setting.
    #[default]
    Fast,
    /// Step 2: 16 patches per pixel; about 4x the work of `Fast`, a few tenths of a dB better.
    Quality,
    /// Step 1: every patch; the best this method gives, for offline use.
    Best,
}

impl DenoiseMode {
    pub fn step(self) -> usize {
        match self {
            Self::Fast => 4,
            Self::Quality => 2,
            Self::Best => 1,
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "fast" => Some(Self::Fast),
            "quality" => Some(Self::Quality),
            "best" => Some(Self::Best),
            _ => None,
        }
    }
}

/// The patch grid along one axis: multiples of `step` that fit, plus the position flush with the
/// far edge. `len >= PATCH`.
fn grid_len(len: usize, step: usize) -> usize {
    let last = len - PATCH;
    last / step + 1 + usize::from(!last.is_multiple_of(step))
}

#[inline]
fn grid_pos(i: usize, len: usize, step: usize) -> usize {
    (i * step).min(len - PATCH)
}

/// The grid rows (indices) whose patches overlap rows `r0..r1`, in ascending order.
fn grid_rows_overlapping(r0: usize, r1: usize, len: usize, step: usize) -> std::ops::Range<usize> {
    let n = grid_len(len, step);
    let mut a = (r0 + 1).saturating_sub(PATCH) / step;
    while a < n && grid_pos(a, len, step) + PATCH <= r0 {
        a += 1;
    }
    let mut b = a;
    while b < n && grid_pos(b, len, step) < r1 {
        b += 1;
    }
    a..b
}

/// Column layout of the phase-split planes: pixel `x` of a row lives at
/// `(x % step) * quarter + x / step`. `regular` grid columns sit at multiples of `step`; the
/// flush column, if any, at `flush`.
#[derive(Clone, Copy, Debug)]
struct Columns {
    step: usize,
    /// Floats per phase, padded so the last lane group and the flush patch read within the row.
    phase_len: usize,
    /// Floats per row: `step * phase_len`, a multiple of `LANES`.
    row_len: usize,
    regular: usize,
    flush: Option<usize>,
}

impl Columns {
    fn new(width: usize, step: usize) -> Self {
        let (regular, flush) = if width >= PATCH {
            let last = width - PATCH;
            (
                last / step + 1,
                (!last.is_multiple_of(step)).then_some(last),
            )
        } else {
            (0, None)
        };
        let phase_len = (regular.div_ceil(LANES) * LANES + LANES)
            .max(width.div_ceil(step) + LANES)
            .next_multiple_of(LANES);
        let c = Self {
            step,
            phase_len,
            row_len: step * phase_len,
            regular,
            flush,
        };
        // The kernel's unchecked loads rely on this; it holds by the padding above.
        assert!(c.read_end() <= c.row_len, "denoise column layout: {c:?}");
        c
    }

    /// One past the last float any lane group of a grid row reads or writes.
    fn read_end(&self) -> usize {
        if self.regular == 0 {
            // Narrower than a patch: no group runs.
            return 0;
        }
        let last_group = self.regular.div_ceil(LANES).saturating_sub(1) * LANES;
        let mut end = 0;
        for b in 0..PATCH {
            end = end.max((b % self.step) * self.phase_len + last_group + b / self.step + LANES);
            if let Some(px) = self.flush {
                end = end.max(self.at(px + b) + LANES);
            }
        }
        end
    }

    /// Lane groups of a grid row: the regular columns eight at a time, then the flush patch.
    fn groups(&self) -> usize {
        self.regular.div_ceil(LANES) + usize::from(self.flush.is_some())
    }

    fn layout(&self) -> PhaseLayout {
        PhaseLayout {
            step: self.step,
            phase_len: self.phase_len,
            row_len: self.row_len,
        }
    }

    #[inline(always)]
    fn at(&self, x: usize) -> usize {
        (x % self.step) * self.phase_len + x / self.step
    }
}

/// Constants of the scaled 8-point DCT (Arai, Agui and Nakajima's factorisation).
mod aan {
    /// cos(pi/4), cos(3pi/8), cos(pi/8) - cos(3pi/8), cos(pi/8) + cos(3pi/8).
    pub const C4: f32 = 0.707_106_77;
    pub const R: f32 = 0.382_683_43;
    pub const Q: f32 = 0.541_196_1;
    pub const P: f32 = 1.306_563;
    /// Output `k` of [`super::fdct8`] is `SCALE[k]` times the orthonormal DCT-II coefficient:
    /// sqrt 8 for `k = 0`, else 4 cos(k pi / 16) (`tests::scaled_transforms_match_the_dct_matrix`
    /// checks them).
    pub const SCALE: [f32; 8] = [
        2.828_427,
        3.923_141_2,
        3.695_518,
        3.325_878_4,
        2.828_427,
        2.222_281,
        1.530_733_7,
        0.780_361_3,
    ];
}

/// Per coefficient `8k + l` of a patch, `1 / (SCALE[k] SCALE[l])^2`: takes a forward-scaled
/// coefficient to the input [`idct8`] expects (which scales by `SCALE` again).
const DESCALE: [f32; 64] = {
    let mut d = [0f32; 64];
    let mut c = 0;
    while c < 64 {
        let s = aan::SCALE[c / 8] * aan::SCALE[c % 8];
        d[c] = 1.0 / (s * s);
        c += 1;
    }
    d
};

/// The 8-point DCT-II of eight lanes at once, each output `k` scaled by `aan::SCALE[k]`: 29
/// additions and 5 multiplications (the orthonormal even/odd split needs 28 and 22). The
/// scales are folded into the per-coefficient thresholds, noise variances and [`DESCALE`].
#[inline(always)]
fn fdct8<L: Lanes>(x: &[L; 8]) -> [L; 8] {
    use aan::*;
    let (s0, d0) = (x[0].add(x[7]), x[0].sub(x[7]));
    let (s1, d1) = (x[1].add(x[6]), x[1].sub(x[6]));
    let (s2, d2) = (x[2].add(x[5]), x[2].sub(x[5]));
    let (s3, d3) = (x[3].add(x[4]), x[3].sub(x[4]));
    let (e0, e3) = (s0.add(s3), s0.sub(s3));
    let (e1, e2) = (s1.add(s2), s1.sub(s2));
    let z1 = e2.add(e3).scale(C4);
    let (a0, a1, a2) = (d3.add(d2), d2.add(d1), d1.add(d0));
    let z5 = a0.sub(a2).scale(R);
    let z2 = a0.scale(Q).add(z5);
    let z4 = a2.scale(P).add(z5);
    let z3 = a1.scale(C4);
    let (z11, z13) = (d0.add(z3), d0.sub(z3));
    [
        e0.add(e1),
        z11.add(z4),
        e3.add(z1),
        z13.sub(z2),
        e0.sub(e1),
        z13.add(z2),
        e3.sub(z1),
        z11.sub(z4),
    ]
}

/// The transpose of [`fdct8`] (its flow graph run backwards, the same operation count): the
/// inverse DCT of `SCALE[k] * y[k]`.
#[inline(always)]
fn idct8<L: Lanes>(y: &[L; 8]) -> [L; 8] {
    use aan::*;
    let (z13, z2) = (y[5].add(y[3]), y[5].sub(y[3]));
    let (z11, z4) = (y[1].add(y[7]), y[1].sub(y[7]));
    let z3 = z11.sub(z13);
    let t5 = z2.add(z4).scale(R);
    let a0 = z2.scale(Q).add(t5);
    let a2 = z4.scale(P).sub(t5);
    let a1 = z3.scale(C4);
    let d0 = z11.add(z13).add(a2);
    let (d1, d2, d3) = (a1.add(a2), a0.add(a1), a0);
    let u = y[2].sub(y[6]).scale(C4);
    let (e3, e2) = (y[2].add(y[6]).add(u), u);
    let (e0, e1) = (y[0].add(y[4]), y[0].sub(y[4]));
    let (s0, s3) = (e0.add(e3), e0.sub(e3));
    let (s1, s2) = (e1.add(e2), e1.sub(e2));
    [
        s0.add(d0),
        s1.add(d1),
        s2.add(d2),
        s3.add(d3),
        s3.sub(d3),
        s2.sub(d2),
        s1.sub(d1),
        s0.sub(d0),
    ]
}

/// Vertical DCT of a grid row of a plane whose eight rows start at `rows[n]`, for every
/// column at once: `col[k * row_len + i]` is coefficient `k` of column position `i`.
#[inline(always)]
fn vertical_dct<L: Lanes>(plane: &[f32], rows: &[usize; PATCH], row_len: usize, col: &mut [f32]) {
    let col = &mut col[..PATCH * row_len];
    assert!(row_len.is_multiple_of(LANES));
    assert!(rows.iter().all(|&r| r + row_len <= plane.len()));
    for i in (0..row_len).step_by(LANES) {
        let mut x = [L::splat(0.0); 8];
        for (v, &r) in x.iter_mut().zip(rows) {
            // SAFETY: r + row_len <= plane.len() and i + LANES <= row_len, asserted above.
            *v = unsafe { L::load_unchecked(plane, r + i) };
        }
        // Indexing, not `into_iter`: the array iterator's moves are not optimised away.
        let t = fdct8(&x);
        for (k, v) in t.iter().enumerate() {
            // SAFETY: k < PATCH and i + LANES <= row_len, within `col`.
            unsafe { v.store_unchecked(col, k * row_len + i) };
        }
    }
}

/// Floats of one lane group's coefficients: 64 vectors, `t[k][l]` at `(8k + l) * LANES`.
const BLOCK: usize = PATCH * PATCH * LANES;

/// Loads column `b` of eight patches (lane `i` of `offs[b] + i`) from vertical-coefficient row
/// `k` of `col`.
///
/// # Safety
/// `col` holds `PATCH` rows of `row_len` and every `offs[b] + LANES <= row_len`.
#[inline(always)]
unsafe fn load_columns<L: Lanes>(
    col: &[f32],
    row_len: usize,
    k: usize,
    offs: &[usize; 8],
) -> [L; 8] {
    let mut x = [L::splat(0.0); 8];
    for (v, &o) in x.iter_mut().zip(offs) {
        // SAFETY: the caller's contract.
        *v = unsafe { L::load_unchecked(col, k * row_len + o) };
    }
    x
}

/// Pass one on a lane group: the horizontal DCT of eight patches from the vertical
/// coefficients, hard-thresholded as it is stored into `blk` (the DC coefficient, the patch
/// mean, is always kept), and all of them into `save` when given; both descaled
/// ([`DESCALE`]). Returns the count of retained coefficients per lane, and which rows of
/// vertical frequency kept coefficients in any lane ([`Rows`]).
///
/// # Safety
/// As [`load_columns`].
#[inline(always)]
unsafe fn group_hard<L: Lanes>(
    col: &[f32],
    row_len: usize,
    offs: &[usize; 8],
    thr: &[f32; 64],
    blk: &mut [f32],
    mut save: Option<&mut [f32]>,
) -> (L, Rows) {
    // Counted as integers, off the float adders, which the transforms keep busy: a mask is -1,
    // so a row's sum of masks is minus its retained count, negative (sign bit set) in every
    // lane that kept any.
    let zero = L::splat(0.0);
    let mut kept = L::splat(f32::from_bits(1));
    let (mut rows, mut ac) = (1u8, 0u8);
    for k in 0..PATCH {
        // SAFETY: the caller's contract.
        let t = fdct8(&unsafe { load_columns::<L>(col, row_len, k, offs) });
        // Descaled before the threshold's mask, which gives the same bits, so that pass two
        // reuses the descaled coefficients and saves a multiplication.
        let mut descaled = |l: usize| {
            let c = PATCH * k + l;
            let d = t[l].scale(DESCALE[c]);
            if let Some(save) = save.as_deref_mut() {
                d.store(save, c * LANES);
            }
            d
        };
        // Horizontal frequencies 1..8 first: whether the row kept any of those decides
        // whether its inverse is more than a constant.
        let mut row = zero;
        // Indexed, not iterated: with `t.iter()` here the compiler made pass one 20% slower.
        #[allow(clippy::needless_range_loop)]
        for l in 1..PATCH {
            let c = PATCH * k + l;
            let keep = t[l].abs_ge(L::splat(thr[c]));
            descaled(l).and(keep).store(blk, c * LANES);
            row = row.add_i32(keep);
        }
        ac |= u8::from(row.any()) << k;
        let c = PATCH * k;
        if k == 0 {
            descaled(0).store(blk, 0);
        } else {
            let keep = t[0].abs_ge(L::splat(thr[c]));
            descaled(0).and(keep).store(blk, c * LANES);
            row = row.add_i32(keep);
        }
        rows |= u8::from(row.any()) << k;
        kept = kept.sub_i32(row);
    }
    (kept.i32_to_f32(), Rows { any: rows, ac })
}

/// Which rows of vertical frequency of a lane group kept coefficients, in any of its lanes:
/// bit `k` of `any` for any coefficient, of `ac` for any beyond the row's horizontal DC (a
/// row with only that one inverts to a constant).
#[derive(Clone, Copy)]
struct Rows {
    any: u8,
    ac: u8,
}

impl Rows {
    const ALL: Rows = Rows {
        any: u8::MAX,
        ac: u8::MAX,
    };
}

/// Pass two on a lane group: the horizontal DCTs of the noisy and the pilot patches, each
/// noisy coefficient stored into `blk` (descaled) times its empirical Wiener gain
/// P^2 / (P^2 + var). The noisy coefficients are `saved` (pass one's, one group's [`BLOCK`],
/// descaled) when given, else transformed from `col_noisy`. Returns the sum of squared gains
/// per lane.
///
/// # Safety
/// As [`load_columns`], for `col_pilot` and (without `saved`) `col_noisy`.
#[inline(always)]
unsafe fn group_wiener<L: Lanes>(
    col_noisy: &[f32],
    saved: Option<&[f32]>,
    col_pilot: &[f32],
    row_len: usize,
    offs: &[usize; 8],
    var: &[f32; 64],
    blk: &mut [f32],
) -> L {
    let mut energy = L::splat(0.0);
    if let Some(saved) = saved {
        // Two sweeps: the pilot's transform, its squares parked in `blk`, then the gains. The
        // divisions, the slowest instructions here, then run as one stream of independent
        // work rather than between the transforms' rows (denoise -1.2 to -2.6% single-
        // threaded, in-process A/B, 5 runs; the same operations, so the same bits).
        for k in 0..PATCH {
            // SAFETY: the caller's contract.
            let p = fdct8(&unsafe { load_columns::<L>(col_pilot, row_len, k, offs) });
            for (l, p) in p.iter().enumerate() {
                p.mul(*p).store(blk, (PATCH * k + l) * LANES);
            }
        }
        for (c, &var) in var.iter().enumerate() {
            let p2 = L::load(blk, c * LANES);
            let g = p2.div(p2.add(L::splat(var)));
            energy = energy.add(g.mul(g));
            L::load(saved, c * LANES).mul(g).store(blk, c * LANES);
        }
        return energy;
    }
    for k in 0..PATCH {
        // SAFETY: the caller's contract.
        let p = fdct8(&unsafe { load_columns::<L>(col_pilot, row_len, k, offs) });
        // The noisy coefficients, descaled as pass one saves them.
        // SAFETY: the caller's contract.
        let mut t = fdct8(&unsafe { load_columns::<L>(col_noisy, row_len, k, offs) });
        for (l, v) in t.iter_mut().enumerate() {
            *v = v.scale(DESCALE[PATCH * k + l]);
        }
        for l in 0..PATCH {
            let c = PATCH * k + l;
            let p2 = p[l].mul(p[l]);
            let g = p2.div(p2.add(L::splat(var[c])));
            energy = energy.add(g.mul(g));
            t[l].mul(g).store(blk, c * LANES);
        }
    }
    energy
}

/// The horizontal inverse of a lane group's shrunk coefficients, added into the grid row's
/// vertical-frequency sums `colacc` with the per-lane patch weight times the window's column
/// taps, `wb[b]`; `wrow` sums the weights per column.
///
/// Rows of vertical frequency not in `rows.any` are all zero and add nothing: after the hard
/// threshold most are (chroma keeps little beyond the patch mean), and skipping them saves
/// their transforms; rows not in `rows.ac` hold only their horizontal DC and invert to it.
///
/// Why stop at the vertical frequencies: every patch of a grid row covers the same eight rows,
/// so the vertical inverse and the window's row taps are the same linear map for all of them
/// and run once per grid row ([`vertical_inverse`]) instead of once per patch.
///
/// # Safety
/// `colacc` holds `PATCH` rows of `row_len`, `wrow` one, and every `offs[b] + LANES <= row_len`.
#[inline(always)]
unsafe fn group_inverse<L: Lanes>(
    blk: &[f32],
    rows: Rows,
    wb: &[L; 8],
    offs: &[usize; 8],
    row_len: usize,
    colacc: &mut [f32],
    wrow: &mut [f32],
) {
    // Columns b and b + 4 of a patch land in the same phase one float apart (at step 4), so
    // the add of column b + 4 reads 28 bytes that column b's store wrote a few stores
    // before, and such a load cannot take them from the store queue: it waits until the
    // store reaches the cache. So each row's second half is added a row later, and the
    // weights' second half at the end, when the first half's stores are done (denoise -2.5%,
    // in-process A/B). Every sum still gets its terms in the same order.
    const HALF: usize = PATCH / 2;
    // SAFETY (the calls): the caller's contract.
    let add = |sums: &mut [f32], o: usize, v: L| unsafe {
        L::load_unchecked(sums, o).add(v).store_unchecked(sums, o)
    };
    for b in 0..HALF {
        add(wrow, offs[b], wb[b]);
    }
    let mut pending: Option<(usize, [L; HALF])> = None;
    for k in 0..PATCH {
        if rows.any & (1 << k) == 0 {
            continue;
        }
        let z = if rows.ac & (1 << k) == 0 {
            // Only the horizontal DC: `idct8` of it alone is that value at every position
            // (up to the sign of a zero).
            [L::load(blk, PATCH * k * LANES); 8]
        } else {
            let mut t = [L::splat(0.0); 8];
            for (l, v) in t.iter_mut().enumerate() {
                *v = L::load(blk, (PATCH * k + l) * LANES);
            }
            idct8(&t)
        };
        for b in 0..HALF {
            add(colacc, k * row_len + offs[b], z[b].mul(wb[b]));
        }
        if let Some((kp, zp)) = pending {
            for b in HALF..PATCH {
                add(colacc, kp * row_len + offs[b], zp[b - HALF]);
            }
        }
        let mut second = [L::splat(0.0); HALF];
        for (i, v) in second.iter_mut().enumerate() {
            *v = z[HALF + i].mul(wb[HALF + i]);
        }
        pending = Some((k, second));
    }
    if let Some((kp, zp)) = pending {
        for b in HALF..PATCH {
            add(colacc, kp * row_len + offs[b], zp[b - HALF]);
        }
    }
    for b in HALF..PATCH {
        add(wrow, offs[b], wb[b]);
    }
}

/// What the vertical inverse of a grid row does with each of its eight rows.
#[derive(Clone, Copy, PartialEq, Eq)]
enum RowUse {
    /// Outside the span being computed.
    Skip,
    /// The row's first patches: store their sums.
    First,
    /// Add to the sums of earlier grid rows.
    Add,
    /// The row's last patches (and maybe its first): the sums are complete, store them
    /// normalised.
    Last { first: bool },
}

/// The vertical inverse of a grid row's sums, with the window's row taps, into the span's
/// sums `acc`/`wsum`, row `r` of the patches at `rows[r]`; rows whose last patches these are
/// get `acc / wsum` (0 where nothing covers a position, the padding). Leaves `colacc` and
/// `wrow` zero for the next grid row.
#[inline(always)]
fn vertical_inverse<L: Lanes>(
    colacc: &mut [f32],
    wrow: &mut [f32],
    row_len: usize,
    uses: &[RowUse; PATCH],
    rows: &[usize; PATCH],
    acc: &mut [f32],
    wsum: &mut [f32],
) {
    // Away from a span's ends at step 4 every grid row has the same uses. Passing them as a
    // constant lets the compiler drop the per-row branches and the stack traffic they cost
    // (they had been a quarter of this loop's instructions).
    if *uses == STEP4_INTERIOR {
        vertical_inverse_with::<L>(colacc, wrow, row_len, &STEP4_INTERIOR, rows, acc, wsum);
    } else {
        vertical_inverse_with::<L>(colacc, wrow, row_len, uses, rows, acc, wsum);
    }
}

/// The uses of a grid row's rows inside a span at step 4: the upper four rows get their
/// second and last patches, the lower four their first.
const STEP4_INTERIOR: [RowUse; PATCH] = {
    let mut u = [RowUse::First; PATCH];
    let mut r = 0;
    while r < PATCH / 2 {
        u[r] = RowUse::Last { first: false };
        r += 1;
    }
    u
};

/// [`vertical_inverse`] for given uses.
#[inline(always)]
fn vertical_inverse_with<L: Lanes>(
    colacc: &mut [f32],
    wrow: &mut [f32],
    row_len: usize,
    uses: &[RowUse; PATCH],
    rows: &[usize; PATCH],
    acc: &mut [f32],
    wsum: &mut [f32],
) {
    for (u, &r) in uses.iter().zip(rows) {
        assert!(*u == RowUse::Skip || (r + row_len <= acc.len() && r + row_len <= wsum.len()));
    }
    assert!(colacc.len() >= PATCH * row_len && wrow.len() >= row_len);
    assert!(row_len.is_multiple_of(LANES));
    let zero = L::splat(0.0);
    for i in (0..row_len).step_by(LANES) {
        let mut t = [zero; 8];
        for (k, v) in t.iter_mut().enumerate() {
            // SAFETY: k < PATCH and i + LANES <= row_len, asserted above.
            unsafe {
                *v = L::load_unchecked(colacc, k * row_len + i);
                zero.store_unchecked(colacc, k * row_len + i);
            }
        }
        // SAFETY: as above.
        let wr = unsafe { L::load_unchecked(wrow, i) };
        unsafe { zero.store_unchecked(wrow, i) };
        let x = idct8(&t);
        for r in 0..PATCH {
            let u = uses[r];
            if u == RowUse::Skip {
                continue;
            }
            let o = rows[r] + i;
            let (mut v, mut w) = (x[r].scale(KAISER[r]), wr.scale(KAISER[r]));
            // SAFETY: rows[r] + row_len is within both for used rows, asserted above.
            unsafe {
                if matches!(u, RowUse::Add | RowUse::Last { first: false }) {
                    v = v.add(L::load_unchecked(acc, o));
                    w = w.add(L::load_unchecked(wsum, o));
                }
                if let RowUse::Last { .. } = u {
                    v.div(w).and(w.gt(zero)).store_unchecked(acc, o);
                } else {
                    v.store_unchecked(acc, o);
                    w.store_unchecked(wsum, o);
                }
            }
        }
    }
}

/// What a grid row does with its 2D coefficients besides shrinking them.
enum Saved<'a> {
    None,
    /// Pass one: keep them (descaled), group `g` at `g * BLOCK`.
    Keep(&'a mut [f32]),
    /// Pass two: read them from here instead of transforming the noisy columns again.
    Reuse(&'a [f32]),
}

/// Which pass a grid row runs.
#[derive(Clone, Copy)]
enum Pass<'a> {
    /// Hard threshold at these levels (per scaled coefficient).
    Hard(&'a [f32; 64]),
    /// Wiener with these noise variances (per scaled coefficient).
    Wiener(&'a [f32; 64]),
}

/// One grid row of patches of one channel, from the vertical DCTs of the noisy plane (and of
/// the pilot, for pass two), into the grid row's sums `colacc`/`wrow`: every lane group of
/// regular columns, then the flush column. `blk` holds one group of coefficients.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn grid_row<L: Lanes>(
    cols: &Columns,
    pass: Pass,
    col_noisy: &[f32],
    col_pilot: &[f32],
    mut saved: Saved,
    colacc: &mut [f32],
    wrow: &mut [f32],
    blk: &mut [f32],
) {
    let (step, rl) = (cols.step, cols.row_len);
    let groups = cols.groups();
    // The ranges the unchecked loads below rely on, checked once per grid row (offsets are
    // below `cols.read_end() <= rl`, checked when `cols` was made).
    let reuse = matches!(saved, Saved::Reuse(_));
    assert!(reuse || col_noisy.len() >= PATCH * rl);
    assert!(colacc.len() >= PATCH * rl && wrow.len() >= rl);
    assert!(matches!(pass, Pass::Hard(_)) || col_pilot.len() >= PATCH * rl);
    match &saved {
        Saved::None => {}
        Saved::Keep(c) => assert!(matches!(pass, Pass::Hard(_)) && c.len() >= groups * BLOCK),
        Saved::Reuse(c) => assert!(matches!(pass, Pass::Wiener(_)) && c.len() >= groups * BLOCK),
    }
    // Column b of the patch at grid column 0; divisions by a run-time step stay out of the loop.
    let mut first = [0usize; 8];
    for (b, o) in first.iter_mut().enumerate() {
        *o = (b % step) * cols.phase_len + b / step;
    }
    for g in 0..groups {
        let mut offs = [0usize; 8];
        let valid = if g * LANES < cols.regular {
            let g0 = g * LANES;
            for (o, f) in offs.iter_mut().zip(first) {
                *o = f + g0;
            }
            (cols.regular - g0).min(LANES)
        } else {
            // Lane 0 is the flush patch; the other lanes read padding or pixels and weigh
            // nothing.
            let px = cols.flush.unwrap_or(0);
            for (b, o) in offs.iter_mut().enumerate() {
                *o = cols.at(px + b);
            }
            1
        };
        // SAFETY (the calls below): lengths asserted above, offsets below `cols.read_end()`.
        // The patch weight, inverse to the patch's residual noise: 1 / retained coefficients
        // in pass one, 1 / sum of squared gains in pass two.
        let (divisor, floor, rows) = match pass {
            Pass::Hard(thr) => {
                let keep = match &mut saved {
                    Saved::Keep(c) => Some(&mut c[g * BLOCK..(g + 1) * BLOCK]),
                    _ => None,
                };
                let (kept, rows) = unsafe { group_hard::<L>(col_noisy, rl, &offs, thr, blk, keep) };
                (kept, 1.0, rows)
            }
            Pass::Wiener(var) => {
                let reused = match &saved {
                    Saved::Reuse(c) => Some(&c[g * BLOCK..(g + 1) * BLOCK]),
                    _ => None,
                };
                let energy =
                    unsafe { group_wiener::<L>(col_noisy, reused, col_pilot, rl, &offs, var, blk) };
                (energy, MIN_GAIN_ENERGY, Rows::ALL)
            }
        };
        let w = L::splat(1.0)
            .div(divisor.max(L::splat(floor)))
            .and(L::load(&VALID, LANES - valid));
        let mut wb = [w; 8];
        for (b, v) in wb.iter_mut().enumerate() {
            *v = w.scale(KAISER[b]);
        }
        unsafe { group_inverse(blk, rows, &wb, &offs, rl, colacc, wrow) };
    }
}

/// Lane masks: the eight floats from `VALID[8 - n]` are `n` masks of ones, then zeros.
const VALID: [f32; 2 * LANES] = {
    let mut m = [0f32; 2 * LANES];
    let mut i = 0;
    while i < LANES {
        m[i] = f32::from_bits(!0);
        i += 1;
    }
    m
};

/// Smallest sum of squared Wiener gains a patch is weighted by: bounds the weight of a patch the
/// pilot says is empty (a grey patch's chroma) to that of a pass-one patch that kept only DC.
const MIN_GAIN_ENERGY: f32 = 1.0;

/// Walks the grid rows of one pass over a span of rows, telling each grid row what to do with
/// its rows: the first grid row covering a row stores, later ones add, the last one normalises.
struct SpanRows {
    /// The rows computed, `q0..q1`.
    q0: usize,
    q1: usize,
    /// Rows below this have patches already.
    touched: usize,
}

impl SpanRows {
    fn new(q0: usize, q1: usize) -> Self {
        Self {
            q0,
            q1,
            touched: q0,
        }
    }

    /// Uses of the rows `py..py + 8` of a grid row whose successor (if any) starts at `next`.
    /// Afterwards rows below `next.min(q1)` are final.
    fn uses(&mut self, py: usize, next: Option<usize>) -> [RowUse; PATCH] {
        let mut uses = [RowUse::Skip; PATCH];
        for (r, u) in uses.iter_mut().enumerate() {
            let y = py + r;
            if y < self.q0 || y >= self.q1 {
                continue;
            }
            let first = y >= self.touched;
            *u = if next.is_none_or(|n| y < n) {
                RowUse::Last { first }
            } else if first {
                RowUse::First
            } else {
                RowUse::Add
            };
        }
        self.touched = self.touched.max((py + PATCH).min(self.q1));
        uses
    }
}

/// The denoiser for one frame size. Holds no per-frame state; each worker thread owns one
/// [`DenoiseScratch`].
#[derive(Clone, Debug)]
pub struct Denoiser {
    width: usize,
    height: usize,
    mode: DenoiseMode,
    threads: usize,
    cols: Columns,
    /// The layout of the half-resolution chroma planes.
    half: Columns,
}

/// Per-thread working memory for [`Denoiser::denoise_rows`], sized by width and mode once.
#[derive(Clone, Debug)]
pub struct DenoiseScratch {
    width: usize,
    step: usize,
    /// Ring of the input's luma plane, phase-split.
    noisy: Vec<f32>,
    /// Where the second luma row goes when the last row of an odd height pairs with itself.
    spare_row: Vec<f32>,
    /// Rings of the half-resolution chroma planes of the input (U then V).
    chroma_noisy: Vec<f32>,
    /// Ring of pass-one luma sums, then the pilot itself.
    pilot: Vec<f32>,
    pilot_w: Vec<f32>,
    /// Ring of the luma output sums, then the estimate.
    out: Vec<f32>,
    out_w: Vec<f32>,
    /// Rings of the half-resolution chroma sums, then the estimates (U then V).
    chroma_out: Vec<f32>,
    chroma_out_w: Vec<f32>,
    /// One output row's chroma at full resolution (U then V), at steps other than 4.
    chroma_up: Vec<f32>,
    /// The last [`EO_SLOTS`] half rows of U, then of V, regrouped for step 4 ([`chroma_eo`]).
    chroma_eo: Vec<f32>,
    /// Vertical DCTs of one grid row of the noisy plane and of the pilot. This and the grid-row
    /// buffers below serve the half-resolution chroma sweep too, whose rows are shorter.
    col_noisy: Vec<f32>,
    col_pilot: Vec<f32>,
    /// The 2D coefficients of the last [`LUMA_COLS`] pass-one luma grid rows (a [`BLOCK`] per
    /// lane group), slot `g % LUMA_COLS` holding grid row `luma_tags[slot]`: pass two
    /// transforms the same noisy patches a grid row later.
    coef_luma: Vec<f32>,
    luma_tags: [usize; LUMA_COLS],
    /// A grid row's patch sums in vertical frequency, and its weights per column.
    colacc: Vec<f32>,
    wrow: Vec<f32>,
    /// Coefficients of one lane group.
    blk: Vec<f32>,
}

impl DenoiseScratch {
    pub fn new(width: usize, mode: DenoiseMode) -> Self {
        let width = width.min(MAX_SIDE);
        let step = mode.step();
        let cols = Columns::new(width, step);
        let rl = cols.row_len;
        let rh = Columns::new(half_len(width), step).row_len;
        Self {
            width,
            step,
            noisy: vec![0.0; RING * rl],
            spare_row: vec![0.0; rl],
            chroma_noisy: vec![0.0; 2 * RING * rh],
            pilot: vec![0.0; RING * rl],
            pilot_w: vec![0.0; RING * rl],
            out: vec![0.0; RING * rl],
            out_w: vec![0.0; RING * rl],
            chroma_out: vec![0.0; 2 * RING * rh],
            chroma_out_w: vec![0.0; 2 * RING * rh],
            chroma_up: vec![0.0; 2 * rl],
            chroma_eo: vec![0.0; 2 * EO_SLOTS * 2 * eo_len(width)],
            col_noisy: vec![0.0; PATCH * rl],
            col_pilot: vec![0.0; PATCH * rl],
            coef_luma: vec![0.0; LUMA_COLS * cols.groups() * BLOCK],
            luma_tags: [usize::MAX; LUMA_COLS],
            colacc: vec![0.0; PATCH * rl],
            wrow: vec![0.0; rl],
            blk: vec![0.0; BLOCK],
        }
    }
}

impl Denoiser {
    /// A denoiser for `width` x `height` RGB8 frames in the default (real-time) mode.
    pub fn new(width: usize, height: usize, threads_hint: usize) -> Self {
        Self::with_mode(width, height, threads_hint, DenoiseMode::default())
    }

    pub fn with_mode(width: usize, height: usize, threads_hint: usize, mode: DenoiseMode) -> Self {
        Self {
            width,
            height,
            mode,
            threads: threads_hint.max(1),
            cols: Columns::new(width.min(MAX_SIDE), mode.step()),
            half: Columns::new(half_len(width.min(MAX_SIDE)), mode.step()),
        }
    }

    pub fn mode(&self) -> DenoiseMode {
        self.mode
    }

    /// One scratch per worker thread; allocate them at start-up, not per frame.
    pub fn scratch(&self) -> DenoiseScratch {
        DenoiseScratch::new(self.width, self.mode)
    }

    /// Scratches for the thread count given at construction.
    pub fn scratches(&self) -> Vec<DenoiseScratch> {
        (0..self.threads).map(|_| self.scratch()).collect()
    }

    /// Checks the arguments of a call so that the kernel itself cannot index out of bounds.
    #[allow(clippy::too_many_arguments)]
    fn check(
        &self,
        src: &[u8],
        width: usize,
        height: usize,
        sigma: f32,
        y0: usize,
        y1: usize,
        out: &[u8],
        scratch: &DenoiseScratch,
    ) -> Result<()> {
        if width != self.width || height != self.height {
            return Err(Error::Invalid(format!(
                "denoise: frame is {width}x{height} but the denoiser was built for {}x{}",
                self.width, self.height
            )));
        }
        if width > MAX_SIDE || height > MAX_SIDE {
            return Err(Error::Invalid(format!(
                "denoise: {width}x{height} exceeds the largest side {MAX_SIDE}"
            )));
        }
        let len = width
            .checked_mul(height)
            .and_then(|n| n.checked_mul(3))
            .ok_or_else(|| Error::Invalid("denoise: frame size overflows".into()))?;
        if y0 > y1 || y1 > height {
            return Err(Error::Invalid(format!(
                "denoise: rows {y0}..{y1} are not within 0..{height}"
            )));
        }
        let band = 3 * width * (y1 - y0);
        if src.len() != len || (out.len() != len && out.len() != band) {
            return Err(Error::Invalid(format!(
                "denoise: {width}x{height} RGB8 needs {len} source bytes and {len} (whole \
                 frame) or {band} (rows {y0}..{y1}) output bytes; got {} and {}",
                src.len(),
                out.len()
            )));
        }
        if !(sigma.is_finite() && (0.0..=255.0).contains(&sigma)) {
            return Err(Error::Invalid(format!(
                "denoise: sigma {sigma} is not in 0..=255 (8-bit output units)"
            )));
        }
        if scratch.width != width || scratch.step != self.mode.step() {
            return Err(Error::Invalid(format!(
                "denoise: scratch was made for width {} step {}, the denoiser is {width} wide \
                 with step {}",
                scratch.width,
                scratch.step,
                self.mode.step()
            )));
        }
        Ok(())
    }

    /// Denoises rows `y0..y1` of the RGB8 frame `src` (stride `3 * width`) into `out`, which is
    /// either the whole output frame (rows `y0..y1` are written) or exactly the band's rows
    /// (`3 * width * (y1 - y0)` bytes, so threads can each hold their own `&mut` band). Reads the
    /// rows around the band from `src`, so bands run in parallel on one shared source.
    /// `sigma` is the noise standard deviation in 8-bit units; below 0.25 the band is copied.
    #[allow(clippy::too_many_arguments)]
    pub fn denoise_rows(
        &self,
        src: &[u8],
        width: usize,
        height: usize,
        sigma: f32,
        y0: usize,
        y1: usize,
        out: &mut [u8],
        scratch: &mut DenoiseScratch,
    ) -> Result<()> {
        self.check(src, width, height, sigma, y0, y1, out, scratch)?;
        let stride = 3 * width;
        // From here on `out` is addressed from row `base`.
        let base = if out.len() == src.len() { 0 } else { y0 };
        // Below a quarter of a grey level the rounding to 8 bits is the whole noise; images
        // smaller than one patch have no patch to transform.
        if sigma < 0.25 || width < PATCH || height < PATCH {
            out[(y0 - base) * stride..(y1 - base) * stride]
                .copy_from_slice(&src[y0 * stride..y1 * stride]);
            return Ok(());
        }
        if y0 < y1 {
            self.band_dispatch(src, height, sigma, y0, y1, out, base, scratch);
        }
        Ok(())
    }

    /// Convenience for tests and tools: the whole frame on the calling thread.
    pub fn denoise_frame(&self, src: &[u8], sigma: f32, out: &mut [u8]) -> Result<()> {
        let mut s = self.scratch();
        self.denoise_rows(
            src,
            self.width,
            self.height,
            sigma,
            0,
            self.height,
            out,
            &mut s,
        )
    }

    /// [`Self::band`] on AVX2 lanes when the CPU has them.
    #[allow(clippy::too_many_arguments)]
    fn band_dispatch(
        &self,
        src: &[u8],
        height: usize,
        sigma: f32,
        y0: usize,
        y1: usize,
        out: &mut [u8],
        base: usize,
        s: &mut DenoiseScratch,
    ) {
        #[cfg(target_arch = "x86_64")]
        if crate::isp::simd::use_avx2() {
            // SAFETY: `use_avx2` checked that the CPU has AVX2; `Avx2` is used only in here.
            unsafe {
                crate::isp::simd::run_avx2(
                    #[inline(always)]
                    || self.band::<super::lanes::Avx2>(src, height, sigma, y0, y1, out, base, s),
                )
            };
            return;
        }
        self.band::<Portable>(src, height, sigma, y0, y1, out, base, s)
    }

    /// Output rows `y0..y1` into `out` (addressed from row `base`), in one sweep down the band.
    /// Per grid row of output: pass one on luma runs ahead until the pilot under the row is
    /// final, then pass two on luma; the rows that are then final go back to RGB8, each after
    /// the half-resolution chroma sweep ([`ChromaSweep`]) has run far enough to give its
    /// chroma. Only the band's first rows pay for a halo; the rows around the sweep live in
    /// rings ([`RING`]).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn band<L: Lanes>(
        &self,
        src: &[u8],
        height: usize,
        sigma: f32,
        y0: usize,
        y1: usize,
        out: &mut [u8],
        base: usize,
        s: &mut DenoiseScratch,
    ) {
        let cols = self.cols;
        let (step, rl, width) = (cols.step, cols.row_len, self.width);
        let (stride, lay) = (3 * width, cols.layout());
        let coef = cols.groups() * BLOCK;
        let pos = |g: usize| grid_pos(g, height, step);
        // Pass-two grid rows, the pilot rows they read, the pass-one rows covering those.
        let wiener = grid_rows_overlapping(y0, y1, height, step);
        let p0 = pos(wiener.start);
        let p1 = pos(wiener.end - 1) + PATCH;
        let hard = grid_rows_overlapping(p0, p1, height, step);
        // The threshold and the noise variance of each coefficient as the scaled transforms
        // give it; chroma is denoised at half resolution, where the noise is sigma / 2.
        let (mut thr, mut var, mut thr_half) = ([0f32; 64], [0f32; 64], [0f32; 64]);
        for c in 0..64 {
            let s = aan::SCALE[c / PATCH] * aan::SCALE[c % PATCH];
            thr[c] = HARD_THRESHOLD * sigma * s;
            thr_half[c] = HARD_THRESHOLD * (sigma / 2.0) * s;
            var[c] = sigma * sigma * s * s;
        }
        let mut chroma = ChromaSweep::new(y0, y1, width, height, step);
        let (half, hl) = (self.half.layout(), self.half.row_len);
        let plane = RING * hl;
        // Input rows below `loaded` are converted (pairs of rows at once for chroma, so it
        // starts even); pilot rows below `pilot_done` and output rows below `emitted` are
        // final.
        let mut loaded = pos(hard.start).min(2 * chroma.first_row()) & !1;
        let mut pilot_done = p0;
        let mut emitted = y0;
        // The next half row of chroma to regroup (step 4): the first one row y0 reads.
        let mut eo_next = chroma_taps(y0, chroma.height).0;
        let mut pilot_span = SpanRows::new(p0, p1);
        let mut out_span = SpanRows::new(y0, y1);
        let mut lh = hard.start;
        s.luma_tags = [usize::MAX; LUMA_COLS];
        for gw in wiener.clone() {
            let pw = pos(gw);
            while pilot_done < pw + PATCH {
                let py = pos(lh);
                let after = (lh + 1 < hard.end).then(|| pos(lh + 1));
                debug_assert!(py + PATCH - pw.min(py) <= RING);
                self.load_rows(src, height, &mut loaded, py + PATCH, s);
                let rows = ring_rows(py, rl);
                let slot = lh % LUMA_COLS;
                vertical_dct::<L>(&s.noisy, &rows, rl, &mut s.col_noisy);
                s.luma_tags[slot] = lh;
                grid_row::<L>(
                    &cols,
                    Pass::Hard(&thr),
                    &s.col_noisy,
                    &[],
                    Saved::Keep(&mut s.coef_luma[slot * coef..(slot + 1) * coef]),
                    &mut s.colacc,
                    &mut s.wrow,
                    &mut s.blk,
                );
                let uses = pilot_span.uses(py, after);
                vertical_inverse::<L>(
                    &mut s.colacc,
                    &mut s.wrow,
                    rl,
                    &uses,
                    &rows,
                    &mut s.pilot,
                    &mut s.pilot_w,
                );
                pilot_done = after.map_or(p1, |a| a.min(p1));
                lh += 1;
            }
            // Pass two on luma (see the module docs).
            let after = (gw + 1 < wiener.end).then(|| pos(gw + 1));
            let rows = ring_rows(pw, rl);
            let slot = gw % LUMA_COLS;
            let saved = if s.luma_tags[slot] == gw {
                Saved::Reuse(&s.coef_luma[slot * coef..(slot + 1) * coef])
            } else {
                vertical_dct::<L>(&s.noisy, &rows, rl, &mut s.col_noisy);
                Saved::None
            };
            vertical_dct::<L>(&s.pilot, &rows, rl, &mut s.col_pilot);
            grid_row::<L>(
                &cols,
                Pass::Wiener(&var),
                &s.col_noisy,
                &s.col_pilot,
                saved,
                &mut s.colacc,
                &mut s.wrow,
                &mut s.blk,
            );
            let uses = out_span.uses(pw, after);
            vertical_inverse::<L>(
                &mut s.colacc,
                &mut s.wrow,
                rl,
                &uses,
                &rows,
                &mut s.out,
                &mut s.out_w,
            );
            let done = after.map_or(y1, |a| a.min(y1));
            while emitted < done {
                let (a, b, wa, wb) = chroma_taps(emitted, chroma.height);
                self.chroma_until::<L>(&mut chroma, b + 1, src, height, &mut loaded, &thr_half, s);
                // Without patches (a frame 14 pixels or less on a side) the half-resolution
                // means are the chroma estimate.
                let est = if chroma.patches {
                    &s.chroma_out
                } else {
                    &s.chroma_noisy
                };
                let at = ring(emitted, rl);
                let row = &mut out[(emitted - base) * stride..(emitted - base + 1) * stride];
                if step == 4 {
                    // Each half row is regrouped once, when the first output row reads it.
                    let n = 2 * eo_len(width);
                    let slot = |c: usize, q: usize| (c * EO_SLOTS + q % EO_SLOTS) * n;
                    while eo_next <= b {
                        for c in 0..2 {
                            let (r, o) = (c * plane + ring(eo_next, hl), slot(c, eo_next));
                            chroma_eo(&est[r..r + hl], half, width, &mut s.chroma_eo[o..o + n]);
                        }
                        eo_next += 1;
                    }
                    let eo = |c: usize, q: usize| &s.chroma_eo[slot(c, q)..slot(c, q) + n];
                    let chroma = Chroma::Halves {
                        u: [eo(0, a), eo(0, b)],
                        v: [eo(1, a), eo(1, b)],
                        w: (wa, wb),
                    };
                    from_opponent(&s.out[at..at + rl], chroma, lay, width, row);
                } else {
                    let (up_u, up_v) = s.chroma_up.split_at_mut(rl);
                    for (c, up) in [up_u, up_v].into_iter().enumerate() {
                        let (ra, rb) = (c * plane + ring(a, hl), c * plane + ring(b, hl));
                        let (ha, hb) = (&est[ra..ra + hl], &est[rb..rb + hl]);
                        chroma_full_row(ha, hb, (wa, wb), half, lay, width, up);
                    }
                    let (u, v) = s.chroma_up.split_at(rl);
                    from_opponent(&s.out[at..at + rl], Chroma::Full { u, v }, lay, width, row);
                }
                emitted += 1;
            }
        }
        debug_assert_eq!(emitted, y1);
    }

    /// Converts input rows `loaded..until` (clamped to the frame): luma into its ring, and each
    /// pair of rows' chroma into one half-resolution row (the last row pairs with itself where
    /// the height is odd).
    #[inline(always)]
    fn load_rows(
        &self,
        src: &[u8],
        height: usize,
        loaded: &mut usize,
        until: usize,
        s: &mut DenoiseScratch,
    ) {
        let (cols, width) = (self.cols, self.width);
        let (rl, lay, stride) = (cols.row_len, cols.layout(), 3 * width);
        let (half, hl) = (self.half.layout(), self.half.row_len);
        while *loaded < until.min(height) {
            // Rows go in pairs from an even row (a band's first load is even).
            let y = *loaded;
            debug_assert!(y.is_multiple_of(2));
            let next = (y + 1).min(height - 1);
            let (at, hat) = (ring(y, rl), ring(y / 2, hl));
            let (y0, y1) = if next == y {
                // The last row of an odd height pairs with itself; its second luma is spare.
                (&mut s.noisy[at..at + rl], &mut s.spare_row[..])
            } else {
                let (lo, hi) = s.noisy.split_at_mut(ring(next, rl));
                (&mut lo[at..at + rl], &mut hi[..rl])
            };
            let (cu, cv) = s.chroma_noisy.split_at_mut(RING * hl);
            to_opponent_pair(
                [
                    &src[y * stride..(y + 1) * stride],
                    &src[next * stride..(next + 1) * stride],
                ],
                lay,
                width,
                y0,
                y1,
                half,
                &mut cu[hat..hat + hl],
                &mut cv[hat..hat + hl],
            );
            *loaded = next + 1;
        }
    }

    /// Runs the half-resolution chroma sweep until its rows below `until` are final: pass one
    /// on U and V at sigma / 2 per grid row, loading input rows as it needs them.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn chroma_until<L: Lanes>(
        &self,
        c: &mut ChromaSweep,
        until: usize,
        src: &[u8],
        height: usize,
        loaded: &mut usize,
        thr: &[f32; 64],
        s: &mut DenoiseScratch,
    ) {
        let (cols, hl) = (self.half, self.half.row_len);
        let plane = RING * hl;
        if !c.patches {
            self.load_rows(src, height, loaded, 2 * until, s);
            return;
        }
        while c.done < until {
            let py = c.pos(c.next);
            let after = (c.next + 1 < c.grid.end).then(|| c.pos(c.next + 1));
            debug_assert!(py + PATCH <= until + RING);
            self.load_rows(src, height, loaded, 2 * (py + PATCH), s);
            let rows = ring_rows(py, hl);
            let uses = c.span.uses(py, after);
            for ch in 0..2 {
                let planes = ch * plane..(ch + 1) * plane;
                vertical_dct::<L>(&s.chroma_noisy[planes.clone()], &rows, hl, &mut s.col_noisy);
                grid_row::<L>(
                    &cols,
                    Pass::Hard(thr),
                    &s.col_noisy,
                    &[],
                    Saved::None,
                    &mut s.colacc,
                    &mut s.wrow,
                    &mut s.blk,
                );
                vertical_inverse::<L>(
                    &mut s.colacc,
                    &mut s.wrow,
                    hl,
                    &uses,
                    &rows,
                    &mut s.chroma_out[planes.clone()],
                    &mut s.chroma_out_w[planes],
                );
            }
            c.done = after.map_or(c.q1, |a| a.min(c.q1));
            c.next += 1;
        }
    }
}

/// Half of a side, rounded up: the size of the chroma planes.
fn half_len(n: usize) -> usize {
    n.div_ceil(2)
}

/// The half-resolution chroma rows output row `y` blends and their weights, `(a, b, wa, wb)`:
/// bilinear with half row `i` centred between rows `2i` and `2i + 1`, clamped at the edges
/// (the inverse of the 2x2 mean in [`chroma_half_row`]).
fn chroma_taps(y: usize, half_height: usize) -> (usize, usize, f32, f32) {
    let i = y / 2;
    if y.is_multiple_of(2) {
        (i.saturating_sub(1), i, 0.25, 0.75)
    } else {
        (i, (i + 1).min(half_height - 1), 0.75, 0.25)
    }
}

/// Where a band's half-resolution chroma sweep is: the half rows `q0..q1` its output rows
/// read, the grid rows covering them, the next one to run, and the rows below `done` that are
/// final.
struct ChromaSweep {
    height: usize,
    step: usize,
    /// Whether the half-resolution planes hold a patch at all.
    patches: bool,
    q0: usize,
    q1: usize,
    grid: std::ops::Range<usize>,
    next: usize,
    done: usize,
    span: SpanRows,
}

impl ChromaSweep {
    /// The sweep for output rows `y0..y1` (`y0 < y1`) of a `width` x `height` frame.
    fn new(y0: usize, y1: usize, width: usize, height: usize, step: usize) -> Self {
        let hh = half_len(height);
        let q0 = chroma_taps(y0, hh).0;
        let q1 = chroma_taps(y1 - 1, hh).1 + 1;
        let patches = half_len(width) >= PATCH && hh >= PATCH;
        let grid = if patches {
            grid_rows_overlapping(q0, q1, hh, step)
        } else {
            0..0
        };
        Self {
            height: hh,
            step,
            patches,
            q0,
            q1,
            next: grid.start,
            grid,
            done: q0,
            span: SpanRows::new(q0, q1),
        }
    }

    fn pos(&self, g: usize) -> usize {
        grid_pos(g, self.height, self.step)
    }

    /// The first half row the sweep reads.
    fn first_row(&self) -> usize {
        if self.patches {
            self.pos(self.grid.start)
        } else {
            self.q0
        }
    }
}

#[cfg(test)]
// The reference is written as the formulas are, with indices.
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    fn dct_matrix() -> [[f64; 8]; 8] {
        std::array::from_fn(|k| {
            let a = if k == 0 { (0.125f64).sqrt() } else { 0.5 };
            std::array::from_fn(|n| {
                a * (std::f64::consts::PI * (2 * n + 1) as f64 * k as f64 / 16.0).cos()
            })
        })
    }

    /// The scaled transforms against the DCT matrix: `fdct8` is `SCALE * C x`, `idct8` is
    /// `C^T (SCALE * y)`, the scales are sqrt 8 and 4 cos(k pi / 16), and `DESCALE` undoes two
    /// of them per axis.
    #[test]
    fn scaled_transforms_match_the_dct_matrix() {
        let c = dct_matrix();
        for (k, &s) in aan::SCALE.iter().enumerate() {
            let want = if k == 0 {
                8f64.sqrt()
            } else {
                4.0 * (k as f64 * std::f64::consts::PI / 16.0).cos()
            };
            assert!((s as f64 - want).abs() < 1e-6, "scale {k}: {s} vs {want}");
        }
        let x: [[f32; LANES]; 8] =
            std::array::from_fn(|n| std::array::from_fn(|i| ((n * 37 + i * 11) % 23) as f32 - 9.0));
        let xl: [Portable; 8] = std::array::from_fn(|n| Portable::from_array(x[n]));
        let y = fdct8(&xl);
        for k in 0..8 {
            for i in 0..LANES {
                let want: f64 =
                    (0..8).map(|n| c[k][n] * x[n][i] as f64).sum::<f64>() * aan::SCALE[k] as f64;
                let got = y[k].to_array()[i] as f64;
                assert!(
                    (got - want).abs() < 1e-4,
                    "forward k {k} lane {i}: {got} vs {want}"
                );
            }
        }
        let back = idct8(&xl);
        for n in 0..8 {
            for i in 0..LANES {
                let want: f64 = (0..8)
                    .map(|k| c[k][n] * aan::SCALE[k] as f64 * x[k][i] as f64)
                    .sum();
                let got = back[n].to_array()[i] as f64;
                assert!(
                    (got - want).abs() < 1e-4,
                    "inverse n {n} lane {i}: {got} vs {want}"
                );
            }
        }
        for (i, &d) in DESCALE.iter().enumerate() {
            let s = aan::SCALE[i / 8] as f64 * aan::SCALE[i % 8] as f64;
            assert!((d as f64 * s * s - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn kaiser_table_matches_its_formula() {
        // I0 by its power series.
        let i0 = |x: f64| {
            let (mut s, mut t) = (1.0, 1.0);
            for k in 1..30 {
                t *= (x / 2.0) * (x / 2.0) / (k * k) as f64;
                s += t;
            }
            s
        };
        for (n, &w) in KAISER.iter().enumerate() {
            let r = 2.0 * n as f64 / 7.0 - 1.0;
            let want = i0(2.0 * (1.0 - r * r).sqrt()) / i0(2.0);
            assert!((w as f64 - want).abs() < 1e-6, "tap {n}: {w} vs {want}");
        }
    }

    #[test]
    fn column_layouts_hold_every_read_for_any_width() {
        for width in 0..300 {
            for step in [1, 2, 4] {
                let c = Columns::new(width, step);
                assert!(c.read_end() <= c.row_len, "{width} {step}");
            }
        }
        let _ = DenoiseScratch::new(0, DenoiseMode::Fast);
    }

    #[test]
    fn grid_rows_overlapping_is_exact() {
        for len in [8, 9, 13, 64, 67, 100] {
            for step in [1, 2, 4] {
                for r0 in 0..len {
                    for r1 in r0 + 1..=len.min(r0 + 70) {
                        let want: Vec<usize> = (0..grid_len(len, step))
                            .filter(|&g| {
                                let p = grid_pos(g, len, step);
                                p < r1 && p + PATCH > r0
                            })
                            .collect();
                        let got: Vec<usize> = grid_rows_overlapping(r0, r1, len, step).collect();
                        assert_eq!(got, want, "len {len} step {step} rows {r0}..{r1}");
                    }
                }
            }
        }
    }

    /// One pass of the method written the obvious way (whole plane, one patch at a time,
    /// matrix DCT in f64): the hard threshold, or with a pilot the empirical Wiener gains.
    fn reference_pass(
        p: &[f64],
        w: usize,
        h: usize,
        sigma: f64,
        step: usize,
        pilot: Option<&[f64]>,
    ) -> Vec<f64> {
        let c = dct_matrix();
        let fwd = |p: &[f64], px: usize, py: usize| -> [[f64; 8]; 8] {
            std::array::from_fn(|k| {
                std::array::from_fn(|l| {
                    let mut s = 0.0;
                    for a in 0..8 {
                        for b in 0..8 {
                            s += c[k][a] * c[l][b] * p[(py + a) * w + px + b];
                        }
                    }
                    s
                })
            })
        };
        let inv = |t: &[[f64; 8]; 8]| -> [[f64; 8]; 8] {
            std::array::from_fn(|a| {
                std::array::from_fn(|b| {
                    let mut s = 0.0;
                    for k in 0..8 {
                        for l in 0..8 {
                            s += c[k][a] * c[l][b] * t[k][l];
                        }
                    }
                    s
                })
            })
        };
        let (thr, var) = (HARD_THRESHOLD as f64 * sigma, sigma * sigma);
        let mut acc = vec![0f64; w * h];
        let mut ws = vec![0f64; w * h];
        for gy in 0..grid_len(h, step) {
            let py = grid_pos(gy, h, step);
            for gx in 0..grid_len(w, step) {
                let px = grid_pos(gx, w, step);
                let mut t = fwd(p, px, py);
                let wgt = match pilot {
                    None => {
                        let mut kept = 0;
                        for k in 0..8 {
                            for l in 0..8 {
                                if t[k][l].abs() < thr && (k, l) != (0, 0) {
                                    t[k][l] = 0.0;
                                } else {
                                    kept += 1;
                                }
                            }
                        }
                        1.0 / kept as f64
                    }
                    Some(pilot) => {
                        let q = fwd(pilot, px, py);
                        let mut e = 0.0;
                        for k in 0..8 {
                            for l in 0..8 {
                                let g = q[k][l] * q[k][l] / (q[k][l] * q[k][l] + var);
                                t[k][l] *= g;
                                e += g * g;
                            }
                        }
                        1.0 / e.max(MIN_GAIN_ENERGY as f64)
                    }
                };
                let y = inv(&t);
                for a in 0..8 {
                    for b in 0..8 {
                        let i = (py + a) * w + px + b;
                        let wk = wgt * KAISER[a] as f64 * KAISER[b] as f64;
                        acc[i] += wk * y[a][b];
                        ws[i] += wk;
                    }
                }
            }
        }
        acc.iter()
            .zip(&ws)
            .map(|(a, w)| if *w > 0.0 { a / w } else { 0.0 })
            .collect()
    }

    /// The whole method the obvious way: luma in two passes at full resolution, chroma in
    /// pass one on 2x2 means at sigma / 2, back up bilinearly.
    fn reference(src: &[u8], w: usize, h: usize, sigma: f32, step: usize) -> Vec<u8> {
        let n = w * h;
        let (ky, ku, kv) = (1.0 / 3f64.sqrt(), 1.0 / 2f64.sqrt(), 1.0 / 6f64.sqrt());
        let mut pl = vec![0f64; 3 * n];
        for i in 0..n {
            let (r, g, b) = (
                src[3 * i] as f64,
                src[3 * i + 1] as f64,
                src[3 * i + 2] as f64,
            );
            pl[i] = (r + g + b) * ky;
            pl[n + i] = (r - b) * ku;
            pl[2 * n + i] = (r - 2.0 * g + b) * kv;
        }
        let sigma = sigma as f64;
        let pilot = reference_pass(&pl[..n], w, h, sigma, step, None);
        let luma = reference_pass(&pl[..n], w, h, sigma, step, Some(&pilot));
        let (hw, hh) = (w.div_ceil(2), h.div_ceil(2));
        let chroma: Vec<Vec<f64>> = (1..3)
            .map(|ch| {
                let full = &pl[ch * n..(ch + 1) * n];
                let mut half = vec![0f64; hw * hh];
                for i in 0..hh {
                    for j in 0..hw {
                        let (y0, y1) = (2 * i, (2 * i + 1).min(h - 1));
                        let (x0, x1) = (2 * j, (2 * j + 1).min(w - 1));
                        half[i * hw + j] = (full[y0 * w + x0]
                            + full[y0 * w + x1]
                            + full[y1 * w + x0]
                            + full[y1 * w + x1])
                            / 4.0;
                    }
                }
                if hw >= PATCH && hh >= PATCH {
                    half = reference_pass(&half, hw, hh, sigma / 2.0, step, None);
                }
                // Half pixel i is centred at full coordinate 2i + 0.5.
                let tap = |x: usize, len: usize| {
                    let t = (x as f64 - 0.5) / 2.0;
                    let i0 = t.floor();
                    let f = t - i0;
                    let at = |i: f64| (i.max(0.0) as usize).min(len - 1);
                    (at(i0), at(i0 + 1.0), f)
                };
                let mut up = vec![0f64; n];
                for y in 0..h {
                    let (a, b, fy) = tap(y, hh);
                    for x in 0..w {
                        let (l, r, fx) = tap(x, hw);
                        let row = |i: usize| half[i * hw + l] * (1.0 - fx) + half[i * hw + r] * fx;
                        up[y * w + x] = row(a) * (1.0 - fy) + row(b) * fy;
                    }
                }
                up
            })
            .collect();
        let mut out = vec![0u8; 3 * n];
        for i in 0..n {
            let (y, u, v) = (luma[i], chroma[0][i], chroma[1][i]);
            let px = [
                y * ky + u * ku + v * kv,
                y * ky - 2.0 * v * kv,
                y * ky - u * ku + v * kv,
            ];
            for (o, p) in out[3 * i..3 * i + 3].iter_mut().zip(px) {
                *o = p.round().clamp(0.0, 255.0) as u8;
            }
        }
        out
    }

    fn test_image(w: usize, h: usize, sigma: f32) -> Vec<u8> {
        let mut rng = crate::quality::denoise::NoiseRng::new(7);
        let mut img = vec![0u8; 3 * w * h];
        for y in 0..h {
            for x in 0..w {
                for c in 0..3 {
                    let clean = if (x / 5 + y / 7 + c) % 3 == 0 {
                        200.0
                    } else {
                        60.0
                    } + (x as f32 * 0.7 + c as f32 * 20.0);
                    let v = clean + sigma * rng.normal() as f32;
                    img[3 * (y * w + x) + c] = v.round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        img
    }

    #[test]
    fn kernel_matches_the_obvious_implementation() {
        // Odd sizes exercise the flush column and row; widths over 32 several lane groups.
        // (8, 8), (9, 150) and (37, 14) have no half-resolution chroma patch; (37, 15), whose
        // last row pairs with itself, and (37, 16) have one row of them.
        for (w, h) in [
            (45, 23),
            (70, 81),
            (8, 8),
            (9, 150),
            (37, 14),
            (37, 15),
            (37, 16),
        ] {
            for mode in [DenoiseMode::Fast, DenoiseMode::Quality, DenoiseMode::Best] {
                let sigma = 20.0;
                let src = test_image(w, h, sigma);
                let want = reference(&src, w, h, sigma, mode.step());
                let mut got = vec![0u8; src.len()];
                Denoiser::with_mode(w, h, 1, mode)
                    .denoise_frame(&src, sigma, &mut got)
                    .unwrap();
                // f32 against f64: a value on a rounding boundary may land one level off.
                let off: Vec<_> = got
                    .iter()
                    .zip(&want)
                    .enumerate()
                    .filter(|(_, (a, b))| a.abs_diff(**b) > 1)
                    .collect();
                let ones = got.iter().zip(&want).filter(|(a, b)| a != b).count();
                assert!(
                    off.is_empty(),
                    "{w}x{h} {mode:?}: {:?}",
                    &off[..off.len().min(5)]
                );
                assert!(
                    ones * 100 <= got.len(),
                    "{w}x{h} {mode:?}: {ones} values differ"
                );
            }
        }
    }

    /// Banded output is bit-identical to one band on odd sizes too, with bands of one row and
    /// bands that start on odd rows (the half-resolution chroma sweep starts and ends inside a
    /// pair of rows there).
    #[test]
    fn odd_sizes_band_like_one_band() {
        for (w, h) in [(45, 23), (37, 15), (37, 14), (70, 81)] {
            for mode in [DenoiseMode::Fast, DenoiseMode::Quality] {
                let sigma = 12.0;
                let src = test_image(w, h, sigma);
                let dn = Denoiser::with_mode(w, h, 2, mode);
                let mut whole = vec![0u8; src.len()];
                dn.denoise_frame(&src, sigma, &mut whole).unwrap();
                let mut cuts: Vec<usize> = vec![0, 1, 2, 5, 6, 9, h / 2, h / 2 + 1, h - 1, h];
                cuts.sort_unstable();
                cuts.dedup();
                let mut banded = vec![0u8; src.len()];
                let mut scratch = dn.scratches();
                for (i, pair) in cuts.windows(2).enumerate() {
                    let s = &mut scratch[i % 2];
                    dn.denoise_rows(&src, w, h, sigma, pair[0], pair[1], &mut banded, s)
                        .unwrap();
                }
                assert!(
                    banded == whole,
                    "{w}x{h} {mode:?}: bands differ from one band"
                );
            }
        }
    }
}
