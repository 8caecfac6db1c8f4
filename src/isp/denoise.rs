//! Denoising of the developed 8-bit sRGB frame: overlapping 8x8 DCT patches in an orthonormal
//! opponent colour space, in two passes, as BM3D's two steps without the block matching.
//!
//! Pass one hard-thresholds each patch's coefficients and aggregates the patches into a pilot
//! estimate. Pass two transforms the noisy patch and the pilot patch at the same place and keeps
//! each noisy coefficient with the empirical Wiener gain P^2 / (P^2 + sigma^2), P being the pilot
//! coefficient: where the pilot says there is signal the coefficient is kept whole, where it says
//! there is none it is shrunk, with no hard decision. Pass two runs on luma only: the chroma
//! channels are nearly all below threshold, and there it adds 0.14 dB for twice the work. On
//! Kodak24 with AWGN (`pinhole quality denoise`) the two passes give 35.21 / 29.88 dB at sigma
//! 10 / 25 against 34.81 / 29.51 for pass one alone; `tests/denoise.rs` holds the floors.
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
//! by all patches on it; the 8-point transforms are even/odd butterflies (22 multiplies instead
//! of 64). Within a strip of rows the two passes run interleaved, each pass-two row as soon as
//! the pilot under it is complete, so the working set stays a few rows deep.
//!
//! Patch positions are global (every `step` pixels plus one flush with the right and bottom
//! edges) and every pixel sums its patches in the same order however the frame is split into
//! bands, so banded output is bit-identical to a single band.

use super::lanes::{Lanes, Portable, LANES};
use crate::error::{Error, Result};

pub use super::noise::{estimate_sigma, sigma_from_raw};

/// Side of a DCT patch.
pub const PATCH: usize = 8;
/// Output rows a strip computes at once; bounds the scratch size independently of the band.
const STRIP: usize = 64;
/// Pass-two patches reach 7 rows beyond the strip; the pilot they read comes from pass-one
/// patches that reach 7 rows further.
const HALO: usize = 2 * (PATCH - 1);
/// Input rows a strip reads.
const STRIP_IN: usize = STRIP + 2 * HALO;
/// Pilot rows a strip needs.
const STRIP_PILOT: usize = STRIP + 2 * (PATCH - 1);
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
    /// Step 4: 4 patches per pixel; the real-time setting.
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

    #[inline(always)]
    fn at(&self, x: usize) -> usize {
        (x % self.step) * self.phase_len + x / self.step
    }
}

/// Constants of the orthonormal 8-point DCT-II, `C[k][n] = a_k cos(pi (2n+1) k / 16)`.
mod dct {
    /// C[0][n] = C[4][0] = 1 / sqrt 8.
    pub const C0: f32 = 0.353_553_38;
    /// C[2][0] = cos(pi/8) / 2 and C[2][1] = cos(3pi/8) / 2.
    pub const C2A: f32 = 0.461_939_77;
    pub const C2B: f32 = 0.191_341_72;
    /// Odd rows C[2m+1][n], n = 0..4 (the other half is antisymmetric).
    pub const ODD: [[f32; 4]; 4] = [
        [0.490_392_64, 0.415_734_8, 0.277_785_12, 0.097_545_16],
        [0.415_734_8, -0.097_545_16, -0.490_392_64, -0.277_785_12],
        [0.277_785_12, -0.490_392_64, 0.097_545_16, 0.415_734_8],
        [0.097_545_16, -0.277_785_12, 0.415_734_8, -0.490_392_64],
    ];
}

/// Forward orthonormal 8-point DCT-II of eight lanes at once, by its even/odd split: the even
/// outputs are a 4-point DCT of x[n] + x[7-n], the odd ones a 4x4 product with x[n] - x[7-n].
#[inline(always)]
fn dct8<L: Lanes>(x: &[L; 8]) -> [L; 8] {
    use dct::*;
    let s = [
        x[0].add(x[7]),
        x[1].add(x[6]),
        x[2].add(x[5]),
        x[3].add(x[4]),
    ];
    let d = [
        x[0].sub(x[7]),
        x[1].sub(x[6]),
        x[2].sub(x[5]),
        x[3].sub(x[4]),
    ];
    let (ss0, ss1) = (s[0].add(s[3]), s[1].add(s[2]));
    let (sd0, sd1) = (s[0].sub(s[3]), s[1].sub(s[2]));
    let mut y = [ss0.add(ss1).scale(C0); 8];
    y[2] = sd0.scale(C2A).add(sd1.scale(C2B));
    y[4] = ss0.sub(ss1).scale(C0);
    y[6] = sd0.scale(C2B).sub(sd1.scale(C2A));
    for m in 0..4 {
        // Closures and `array::from_fn` are kept out of kernels: they are not always inlined
        // into the AVX2 copy, and the intrinsics inside them then become calls.
        let r = &ODD[m];
        let a = d[0].scale(r[0]).add(d[1].scale(r[1]));
        let b = d[2].scale(r[2]).add(d[3].scale(r[3]));
        y[2 * m + 1] = a.add(b);
    }
    y
}

/// Inverse of [`dct8`] (the transposed matrix), by the same split.
#[inline(always)]
fn idct8<L: Lanes>(y: &[L; 8]) -> [L; 8] {
    use dct::*;
    let p = y[0].add(y[4]).scale(C0);
    let q = y[0].sub(y[4]).scale(C0);
    let r = y[2].scale(C2A).add(y[6].scale(C2B));
    let t = y[2].scale(C2B).sub(y[6].scale(C2A));
    let e = [p.add(r), q.add(t), q.sub(t), p.sub(r)];
    let mut x = [p; 8];
    for n in 0..4 {
        let a = y[1].scale(ODD[0][n]).add(y[3].scale(ODD[1][n]));
        let b = y[5].scale(ODD[2][n]).add(y[7].scale(ODD[3][n]));
        let o = a.add(b);
        x[n] = e[n].add(o);
        x[7 - n] = e[n].sub(o);
    }
    x
}

/// Vertical DCT of grid row `row0..row0 + 8` of a plane, for every column at once:
/// `col[k * row_len + i]` is coefficient `k` of column position `i`.
#[inline(always)]
fn vertical_dct<L: Lanes>(plane: &[f32], row0: usize, row_len: usize, col: &mut [f32]) {
    let plane = &plane[row0 * row_len..(row0 + PATCH) * row_len];
    let col = &mut col[..PATCH * row_len];
    assert!(row_len.is_multiple_of(LANES));
    for i in (0..row_len).step_by(LANES) {
        let mut x = [L::splat(0.0); 8];
        for (n, v) in x.iter_mut().enumerate() {
            // SAFETY: n < PATCH and i + LANES <= row_len, within the slices' PATCH rows.
            *v = unsafe { L::load_unchecked(plane, n * row_len + i) };
        }
        // Indexing, not `into_iter`: the array iterator's moves are not optimised away.
        let t = dct8(&x);
        for (k, v) in t.iter().enumerate() {
            // SAFETY: as above.
            unsafe { v.store_unchecked(col, k * row_len + i) };
        }
    }
}

/// Floats of one lane group's coefficients: 64 vectors, `t[k][l]` at `(8k + l) * LANES`.
const BLOCK: usize = PATCH * PATCH * LANES;

/// Horizontal DCT of eight patches from the vertical coefficients into `blk`: lane `i` of
/// `offs[b] + i` is column `b` of patch `i`. Coefficient `t[k][l]` (vertical frequency `k`,
/// horizontal `l`) lands at `(8k + l) * LANES`.
///
/// # Safety
/// `col` holds `PATCH` rows of `row_len` and every `offs[b] + LANES <= row_len`.
#[inline(always)]
unsafe fn group_dct<L: Lanes>(col: &[f32], row_len: usize, offs: &[usize; 8], blk: &mut [f32]) {
    for k in 0..PATCH {
        let mut x = [L::splat(0.0); 8];
        for (v, &o) in x.iter_mut().zip(offs) {
            // SAFETY: the caller's contract.
            *v = unsafe { L::load_unchecked(col, k * row_len + o) };
        }
        let t = dct8(&x);
        for (l, v) in t.iter().enumerate() {
            v.store(blk, (PATCH * k + l) * LANES);
        }
    }
}

/// Inverse of [`group_dct`] (in place through `blk`) and aggregation: rows `rows` of the eight
/// patch estimates, weighted by `w` (per lane) times the window, are added to `acc`/`wsum`,
/// whose row 0 is patch row `rows.start`.
///
/// # Safety
/// `acc` and `wsum` hold `rows.len()` rows of `row_len` and every `offs[j] + LANES <= row_len`.
#[inline(always)]
unsafe fn group_idct_aggregate<L: Lanes>(
    blk: &mut [f32],
    w: L,
    offs: &[usize; 8],
    rows: std::ops::Range<usize>,
    row_len: usize,
    acc: &mut [f32],
    wsum: &mut [f32],
) {
    for k in 0..PATCH {
        let mut t = [L::splat(0.0); 8];
        for (l, v) in t.iter_mut().enumerate() {
            *v = L::load(blk, (PATCH * k + l) * LANES);
        }
        let y = idct8(&t);
        for (j, v) in y.iter().enumerate() {
            v.store(blk, (PATCH * k + j) * LANES);
        }
    }
    for (j, &oj) in offs.iter().enumerate() {
        let mut c = [L::splat(0.0); 8];
        for (k, v) in c.iter_mut().enumerate() {
            *v = L::load(blk, (PATCH * k + j) * LANES);
        }
        let y = idct8(&c);
        let wj = w.scale(KAISER[j]);
        for (r, n) in rows.clone().enumerate() {
            let wk = wj.scale(KAISER[n]);
            let o = r * row_len + oj;
            // SAFETY: the caller's contract (r < rows.len()).
            unsafe {
                L::load_unchecked(acc, o)
                    .add(wk.mul(y[n]))
                    .store_unchecked(acc, o);
                L::load_unchecked(wsum, o).add(wk).store_unchecked(wsum, o);
            }
        }
    }
}

/// Per-lane weights from per-lane divisors; lanes past `valid` weigh nothing.
#[inline(always)]
fn lane_weights<L: Lanes>(divisor: L, floor: f32, valid: usize) -> L {
    let d = divisor.to_array();
    let mut w = [0f32; LANES];
    for i in 0..valid {
        w[i] = 1.0 / d[i].max(floor);
    }
    L::from_array(w)
}

/// Pass one on a group's coefficients: hard threshold (the DC coefficient, the patch mean, is
/// always kept). Returns the lane weights, 1 / retained coefficients.
#[inline(always)]
fn hard_threshold<L: Lanes>(blk: &mut [f32], thr: f32, valid: usize) -> L {
    let (thr, one) = (L::splat(thr), L::splat(1.0));
    let mut kept = one;
    for c in 1..PATCH * PATCH {
        let v = L::load(blk, c * LANES);
        let keep = v.abs_ge(thr);
        v.and(keep).store(blk, c * LANES);
        kept = kept.add(one.and(keep));
    }
    lane_weights(kept, 1.0, valid)
}

/// Smallest sum of squared Wiener gains a patch is weighted by: bounds the weight of a patch the
/// pilot says is empty (a grey patch's chroma) to that of a pass-one patch that kept only DC.
const MIN_GAIN_ENERGY: f32 = 1.0;

/// Pass two on a group's coefficients: empirical Wiener shrinkage by the pilot's coefficients
/// in `pilot`. Returns the lane weights, 1 / sum of squared gains.
#[inline(always)]
fn wiener<L: Lanes>(blk: &mut [f32], pilot: &[f32], var: f32, valid: usize) -> L {
    let var = L::splat(var);
    let mut energy = L::splat(0.0);
    for c in 0..PATCH * PATCH {
        let p = L::load(pilot, c * LANES);
        let p2 = p.mul(p);
        let g = p2.div(p2.add(var));
        L::load(blk, c * LANES).mul(g).store(blk, c * LANES);
        energy = energy.add(g.mul(g));
    }
    lane_weights(energy, MIN_GAIN_ENERGY, valid)
}

/// Which pass a grid row runs.
#[derive(Clone, Copy)]
enum Pass {
    /// Hard threshold at this level.
    Hard(f32),
    /// Wiener with this noise variance.
    Wiener(f32),
}

/// One grid row of patches of one channel, from the vertical DCTs of the noisy plane (and of
/// the pilot, for pass two): every lane group of regular columns, then the flush column.
/// `acc`/`wsum` start at patch row `rows.start`; `blk` holds two groups of coefficients.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn grid_row<L: Lanes>(
    cols: &Columns,
    pass: Pass,
    col_noisy: &[f32],
    col_pilot: &[f32],
    rows: std::ops::Range<usize>,
    acc: &mut [f32],
    wsum: &mut [f32],
    blk: &mut [f32],
) {
    let (step, rl) = (cols.step, cols.row_len);
    let (blk, blk_pilot) = blk.split_at_mut(BLOCK);
    // The ranges the unchecked loads below rely on, checked once per grid row (offsets are
    // below `cols.read_end() <= rl`, checked when `cols` was made).
    assert!(col_noisy.len() >= PATCH * rl && acc.len() >= rows.len() * rl);
    assert!(wsum.len() >= rows.len() * rl);
    assert!(matches!(pass, Pass::Hard(_)) || col_pilot.len() >= PATCH * rl);
    let groups = cols.regular.div_ceil(LANES) + usize::from(cols.flush.is_some());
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
        // SAFETY (the three calls): lengths asserted above, offsets below `cols.read_end()`.
        unsafe { group_dct::<L>(col_noisy, rl, &offs, blk) };
        let w: L = match pass {
            Pass::Hard(thr) => hard_threshold(blk, thr, valid),
            Pass::Wiener(var) => {
                unsafe { group_dct::<L>(col_pilot, rl, &offs, blk_pilot) };
                wiener(blk, blk_pilot, var, valid)
            }
        };
        unsafe { group_idct_aggregate(blk, w, &offs, rows.clone(), rl, acc, wsum) };
    }
}

/// `acc / wsum` in place; uncovered (padding) positions become 0 so nothing downstream reads a NaN.
#[inline(always)]
fn normalise(acc: &mut [f32], wsum: &[f32]) {
    for (a, &w) in acc.iter_mut().zip(wsum) {
        *a = if w > 0.0 { *a / w } else { 0.0 };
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
}

/// Per-thread working memory for [`Denoiser::denoise_rows`], sized by width and mode once.
#[derive(Clone, Debug)]
pub struct DenoiseScratch {
    width: usize,
    step: usize,
    /// Opponent planes of the strip's input rows, phase-split.
    noisy: Vec<f32>,
    /// Pass-one sums over the strip's pilot rows (one channel), then the pilot itself.
    pilot: Vec<f32>,
    pilot_w: Vec<f32>,
    /// Pass-two sums over the strip's output rows, then the estimate (three channels).
    out: Vec<f32>,
    out_w: Vec<f32>,
    /// Vertical DCTs of one grid row of the noisy plane and of the pilot.
    col_noisy: Vec<f32>,
    col_pilot: Vec<f32>,
    /// Coefficients of one lane group, noisy and pilot.
    blk: Vec<f32>,
}

impl DenoiseScratch {
    pub fn new(width: usize, mode: DenoiseMode) -> Self {
        let width = width.min(MAX_SIDE);
        let step = mode.step();
        let rl = Columns::new(width, step).row_len;
        Self {
            width,
            step,
            noisy: vec![0.0; 3 * STRIP_IN * rl],
            pilot: vec![0.0; STRIP_PILOT * rl],
            pilot_w: vec![0.0; STRIP_PILOT * rl],
            out: vec![0.0; 3 * STRIP * rl],
            out_w: vec![0.0; STRIP * rl],
            col_noisy: vec![0.0; PATCH * rl],
            col_pilot: vec![0.0; PATCH * rl],
            blk: vec![0.0; 2 * BLOCK],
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
        let mut ys = y0;
        while ys < y1 {
            let ye = (ys + STRIP).min(y1);
            let dst = &mut out[(ys - base) * stride..(ye - base) * stride];
            self.strip_dispatch(src, height, sigma, ys, ye, dst, scratch);
            ys = ye;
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

    /// [`Self::strip`] on AVX2 lanes when the CPU has them.
    #[allow(clippy::too_many_arguments)]
    fn strip_dispatch(
        &self,
        src: &[u8],
        height: usize,
        sigma: f32,
        ys: usize,
        ye: usize,
        out: &mut [u8],
        s: &mut DenoiseScratch,
    ) {
        #[cfg(target_arch = "x86_64")]
        if crate::isp::simd::use_avx2() {
            // SAFETY: `use_avx2` checked that the CPU has AVX2; `Avx2` is used only in here.
            unsafe {
                crate::isp::simd::run_avx2(
                    #[inline(always)]
                    || self.strip::<super::lanes::Avx2>(src, height, sigma, ys, ye, out, s),
                )
            };
            return;
        }
        self.strip::<Portable>(src, height, sigma, ys, ye, out, s)
    }

    /// Output rows `ys..ye` (at most `STRIP`) into `out`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn strip<L: Lanes>(
        &self,
        src: &[u8],
        height: usize,
        sigma: f32,
        ys: usize,
        ye: usize,
        out: &mut [u8],
        s: &mut DenoiseScratch,
    ) {
        let cols = self.cols;
        let (step, rl) = (cols.step, cols.row_len);
        // Pass-two rows, the pilot rows they read, the pass-one rows covering those, and the
        // input rows all of them read.
        let wiener = grid_rows_overlapping(ys, ye, height, step);
        let p0 = grid_pos(wiener.start, height, step);
        let p1 = grid_pos(wiener.end - 1, height, step) + PATCH;
        let luma_hard = grid_rows_overlapping(p0, p1, height, step);
        let i0 = grid_pos(luma_hard.start, height, step);
        let i1 = grid_pos(luma_hard.end - 1, height, step) + PATCH;
        debug_assert!(i1 - i0 <= STRIP_IN && p1 - p0 <= STRIP_PILOT);
        let in_plane = STRIP_IN * rl;
        let out_plane = STRIP * rl;
        to_opponent(
            &src[i0 * 3 * self.width..i1 * 3 * self.width],
            &cols,
            self.width,
            &mut s.noisy,
            in_plane,
        );
        let thr = HARD_THRESHOLD * sigma;
        let var = sigma * sigma;
        let rows_out = ye - ys;
        for c in 0..3 {
            // Pass two runs on luma only (see the module docs); chroma is pass one's estimate,
            // whose pilot span is then just the output rows.
            let two_pass = c == 0;
            let (q0, q1) = if two_pass { (p0, p1) } else { (ys, ye) };
            let hard = grid_rows_overlapping(q0, q1, height, step);
            let noisy = &s.noisy[c * in_plane..(c + 1) * in_plane];
            s.pilot[(q0 - p0) * rl..(q1 - p0) * rl].fill(0.0);
            s.pilot_w[(q0 - p0) * rl..(q1 - p0) * rl].fill(0.0);
            let out = &mut s.out[c * out_plane..(c + 1) * out_plane];
            out[..rows_out * rl].fill(0.0);
            s.out_w[..rows_out * rl].fill(0.0);
            // Pilot rows below `done` are final.
            let mut done = q0;
            let mut next = wiener.start;
            for gy in hard.clone() {
                let py = grid_pos(gy, height, step);
                vertical_dct::<L>(noisy, py - i0, rl, &mut s.col_noisy);
                // The rows of this patch inside the pilot span.
                let (r0, r1) = (q0.max(py), q1.min(py + PATCH));
                grid_row::<L>(
                    &cols,
                    Pass::Hard(thr),
                    &s.col_noisy,
                    &[],
                    r0 - py..r1 - py,
                    &mut s.pilot[(r0 - p0) * rl..],
                    &mut s.pilot_w[(r0 - p0) * rl..],
                    &mut s.blk,
                );
                let complete = if gy + 1 < hard.end {
                    grid_pos(gy + 1, height, step).min(q1)
                } else {
                    q1
                };
                if complete > done {
                    normalise(
                        &mut s.pilot[(done - p0) * rl..(complete - p0) * rl],
                        &s.pilot_w[(done - p0) * rl..(complete - p0) * rl],
                    );
                    done = complete;
                }
                while two_pass && next < wiener.end && grid_pos(next, height, step) + PATCH <= done
                {
                    let pw = grid_pos(next, height, step);
                    vertical_dct::<L>(noisy, pw - i0, rl, &mut s.col_noisy);
                    vertical_dct::<L>(&s.pilot, pw - p0, rl, &mut s.col_pilot);
                    let (r0, r1) = (ys.max(pw), ye.min(pw + PATCH));
                    grid_row::<L>(
                        &cols,
                        Pass::Wiener(var),
                        &s.col_noisy,
                        &s.col_pilot,
                        r0 - pw..r1 - pw,
                        &mut out[(r0 - ys) * rl..],
                        &mut s.out_w[(r0 - ys) * rl..],
                        &mut s.blk,
                    );
                    next += 1;
                }
            }
            if two_pass {
                debug_assert_eq!(next, wiener.end);
                normalise(&mut out[..rows_out * rl], &s.out_w[..rows_out * rl]);
            } else {
                out[..rows_out * rl].copy_from_slice(&s.pilot[(ys - p0) * rl..(ye - p0) * rl]);
            }
        }
        from_opponent(&s.out, out_plane, &cols, self.width, rows_out, out);
    }
}

/// RGB8 rows to three phase-split opponent planes (`plane` floats apart).
#[inline(always)]
fn to_opponent(src: &[u8], cols: &Columns, width: usize, planes: &mut [f32], plane: usize) {
    let (ky, ku, kv) = (1.0 / 3f32.sqrt(), 1.0 / 2f32.sqrt(), 1.0 / 6f32.sqrt());
    let (y, rest) = planes.split_at_mut(plane);
    let (u, v) = rest.split_at_mut(plane);
    for (r, row) in src.chunks_exact(3 * width).enumerate() {
        let o = r * cols.row_len;
        for ph in 0..cols.step {
            let d = o + ph * cols.phase_len;
            for (q, px) in row[3 * ph..].chunks(3 * cols.step).enumerate() {
                let (r, g, b) = (px[0] as f32, px[1] as f32, px[2] as f32);
                y[d + q] = (r + g + b) * ky;
                u[d + q] = (r - b) * ku;
                v[d + q] = (r - 2.0 * g + b) * kv;
            }
        }
    }
}

/// Phase-split opponent estimates back to RGB8 rows, rounding and clipping.
#[inline(always)]
fn from_opponent(
    planes: &[f32],
    plane: usize,
    cols: &Columns,
    width: usize,
    rows: usize,
    out: &mut [u8],
) {
    let (ky, ku, kv) = (1.0 / 3f32.sqrt(), 1.0 / 2f32.sqrt(), 1.0 / 6f32.sqrt());
    for (r, row) in out.chunks_exact_mut(3 * width).take(rows).enumerate() {
        let o = r * cols.row_len;
        for ph in 0..cols.step {
            let d = o + ph * cols.phase_len;
            for (q, px) in row[3 * ph..].chunks_mut(3 * cols.step).enumerate() {
                let (y, u, v) = (
                    planes[d + q],
                    planes[plane + d + q],
                    planes[2 * plane + d + q],
                );
                let r = y * ky + u * ku + v * kv;
                let g = y * ky - 2.0 * v * kv;
                let b = y * ky - u * ku + v * kv;
                // Round half up after clipping (`round` is a library call, this is two
                // instructions; the two differ only on values a hair below one half).
                px[0] = (r.clamp(0.0, 255.0) + 0.5) as u8;
                px[1] = (g.clamp(0.0, 255.0) + 0.5) as u8;
                px[2] = (b.clamp(0.0, 255.0) + 0.5) as u8;
            }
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

    #[test]
    fn butterflies_match_the_dct_matrix() {
        let c = dct_matrix();
        let x: [[f32; LANES]; 8] =
            std::array::from_fn(|n| std::array::from_fn(|i| ((n * 37 + i * 11) % 23) as f32 - 9.0));
        let xl: [Portable; 8] = std::array::from_fn(|n| Portable::from_array(x[n]));
        let y = dct8(&xl);
        for k in 0..8 {
            for i in 0..LANES {
                let want: f64 = (0..8).map(|n| c[k][n] * x[n][i] as f64).sum();
                assert!(
                    (y[k].to_array()[i] as f64 - want).abs() < 1e-4,
                    "k {k} lane {i}"
                );
            }
        }
        let back = idct8(&y);
        for n in 0..8 {
            for i in 0..LANES {
                assert!((back[n].to_array()[i] - x[n][i]).abs() < 1e-4);
            }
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

    /// The method written the obvious way (whole frame, one patch at a time, matrix DCT in f64),
    /// to check the scheduled kernel against.
    fn reference(src: &[u8], w: usize, h: usize, sigma: f32, step: usize) -> Vec<u8> {
        let c = dct_matrix();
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
        let (thr, var) = (HARD_THRESHOLD as f64 * sigma as f64, (sigma as f64).powi(2));
        let mut pilot = vec![0f64; 3 * n];
        let mut est = vec![0f64; 3 * n];
        for pass in 0..2 {
            let mut acc = vec![0f64; 3 * n];
            let mut ws = vec![0f64; 3 * n];
            for gy in 0..grid_len(h, step) {
                let py = grid_pos(gy, h, step);
                for gx in 0..grid_len(w, step) {
                    let px = grid_pos(gx, w, step);
                    for ch in 0..if pass == 0 { 3 } else { 1 } {
                        let mut t = fwd(&pl[ch * n..], px, py);
                        let wgt = if pass == 0 {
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
                        } else {
                            let p = fwd(&pilot[ch * n..], px, py);
                            let mut e = 0.0;
                            for k in 0..8 {
                                for l in 0..8 {
                                    let g = p[k][l] * p[k][l] / (p[k][l] * p[k][l] + var);
                                    t[k][l] *= g;
                                    e += g * g;
                                }
                            }
                            1.0 / e.max(MIN_GAIN_ENERGY as f64)
                        };
                        let y = inv(&t);
                        for a in 0..8 {
                            for b in 0..8 {
                                let i = ch * n + (py + a) * w + px + b;
                                let wk = wgt * KAISER[a] as f64 * KAISER[b] as f64;
                                acc[i] += wk * y[a][b];
                                ws[i] += wk;
                            }
                        }
                    }
                }
            }
            let dst = if pass == 0 { &mut pilot } else { &mut est };
            for i in 0..3 * n {
                if ws[i] > 0.0 {
                    dst[i] = acc[i] / ws[i];
                }
            }
        }
        // Chroma is the pass-one estimate.
        est[n..].copy_from_slice(&pilot[n..]);
        let mut out = vec![0u8; 3 * n];
        for i in 0..n {
            let (y, u, v) = (est[i], est[n + i], est[2 * n + i]);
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
        for (w, h) in [(45, 23), (70, 81), (8, 8), (9, 150)] {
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
}
