//! Denoising of the developed 8-bit sRGB frame: overlapping 8x8 DCT hard thresholding in an
//! orthonormal opponent colour space.
//!
//! Why this method: on Kodak24 with AWGN it beats the bilateral filter users bolt on afterwards by
//! well over 1 dB while being a handful of 8-lane multiply-adds per pixel, which fits a 1080p frame
//! on two cores. Why sRGB and not linear or Bayer: the stage then has one meaning for `SIGMA`
//! (the noise standard deviation in 8-bit output units, what a user measures on the frame they
//! get), it applies unchanged to 8-bit RGB input, and the tone curve has already made the noise
//! roughly uniform across brightness, which a single global threshold needs.
//! Why opponent space: R, G and B noise of a colour image is close to independent while the signal
//! is strongly correlated, so the orthonormal transform Y = (R+G+B)/sqrt3, U = (R-B)/sqrt2,
//! V = (R-2G+B)/sqrt6 packs the signal into Y and keeps the noise white with the same sigma in
//! every channel; the chroma channels are then almost all below threshold.
//!
//! Patches sit on a global grid (every `step` pixels plus one flush with the right and bottom
//! edges), so any split of the frame into row bands sums the same patches in the same order for
//! every pixel: banded output is bit-identical to a single band. Patches are aggregated with the
//! weight 1 / (retained coefficients), as BM3D's basic estimate does, so sparse (flat) patches
//! dominate near edges where dense ones ring.

use crate::error::{Error, Result};
use crate::frame::RawFrame;

/// Side of a DCT patch.
pub const PATCH: usize = 8;
/// Output rows a strip computes at once; bounds the scratch size independently of the band.
const STRIP: usize = 64;
/// Input rows a strip needs: the patches covering its first and last rows reach 7 rows out.
const STRIP_IN: usize = STRIP + 2 * (PATCH - 1);
/// Largest frame side accepted: keeps scratch sizes bounded whatever a caller passes.
pub const MAX_SIDE: usize = 1 << 15;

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

/// Hard threshold in units of sigma, a function of sigma only (never tuned per image).
fn threshold_factor(sigma: f32) -> f32 {
    // 2.7 sigma is BM3D's hard-thresholding level; for plain 2D patches a little more removes
    // the isolated noise coefficients that survive at strong noise.
    if sigma <= 10.0 {
        2.7
    } else {
        2.7 + 0.2 * ((sigma - 10.0) / 15.0).min(1.0)
    }
}

/// The orthonormal 8-point DCT-II matrix, `C[k][n]`.
fn dct_matrix() -> [[f32; PATCH]; PATCH] {
    let mut c = [[0f32; PATCH]; PATCH];
    for (k, row) in c.iter_mut().enumerate() {
        let a = if k == 0 {
            (1.0 / PATCH as f64).sqrt()
        } else {
            (2.0 / PATCH as f64).sqrt()
        };
        for (n, v) in row.iter_mut().enumerate() {
            *v = (a
                * (std::f64::consts::PI * (2 * n + 1) as f64 * k as f64 / (2 * PATCH) as f64).cos())
                as f32;
        }
    }
    c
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

/// The denoiser for one frame size. Holds no per-frame state; each worker thread owns one
/// [`DenoiseScratch`].
#[derive(Clone, Debug)]
pub struct Denoiser {
    width: usize,
    height: usize,
    mode: DenoiseMode,
    threads: usize,
    c: [[f32; PATCH]; PATCH],
}

/// Per-thread working memory for [`Denoiser::denoise_rows`]: opponent-space input planes for one
/// strip and the weighted sums of its output rows.
#[derive(Clone, Debug)]
pub struct DenoiseScratch {
    width: usize,
    planes: Vec<f32>,
    acc: Vec<f32>,
    wsum: Vec<f32>,
}

impl DenoiseScratch {
    pub fn new(width: usize) -> Self {
        let width = width.min(MAX_SIDE);
        Self {
            width,
            planes: vec![0.0; 3 * STRIP_IN * width],
            acc: vec![0.0; 3 * STRIP * width],
            wsum: vec![0.0; 3 * STRIP * width],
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
            c: dct_matrix(),
        }
    }

    pub fn mode(&self) -> DenoiseMode {
        self.mode
    }

    /// One scratch per worker thread; allocate them at start-up, not per frame.
    pub fn scratch(&self) -> DenoiseScratch {
        DenoiseScratch::new(self.width)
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
        if scratch.width != width {
            return Err(Error::Invalid(format!(
                "denoise: scratch was made for width {}, frame is {width} wide",
                scratch.width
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
        let thr = threshold_factor(sigma) * sigma;
        let mut ys = y0;
        while ys < y1 {
            let ye = (ys + STRIP).min(y1);
            let dst = &mut out[(ys - base) * stride..(ye - base) * stride];
            self.strip(src, width, height, thr, ys, ye, dst, scratch);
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

    #[allow(clippy::too_many_arguments)]
    fn strip(
        &self,
        src: &[u8],
        width: usize,
        height: usize,
        thr: f32,
        ys: usize,
        ye: usize,
        // Rows ys..ye of the output.
        out: &mut [u8],
        s: &mut DenoiseScratch,
    ) {
        let step = self.mode.step();
        // Input rows this strip's patches read.
        let in0 = ys.saturating_sub(PATCH - 1);
        let in1 = (ye + PATCH - 1).min(height);
        let rows_in = in1 - in0;
        let plane = STRIP_IN * width;
        to_opponent(
            &src[in0 * 3 * width..in1 * 3 * width],
            &mut s.planes[..3 * plane],
            plane,
        );
        let rows_out = ye - ys;
        let oplane = STRIP * width;
        for c in 0..3 {
            s.acc[c * oplane..c * oplane + rows_out * width].fill(0.0);
            s.wsum[c * oplane..c * oplane + rows_out * width].fill(0.0);
        }
        // Grid rows whose patch overlaps ys..ye, in ascending order.
        let gy_n = grid_len(height, step);
        let gx_n = grid_len(width, step);
        let first = (ys + 1).saturating_sub(PATCH).div_ceil(step);
        for gy in first..gy_n {
            let py = grid_pos(gy, height, step);
            if py >= ye {
                break;
            }
            if py + PATCH <= ys {
                continue;
            }
            // Rows of the patch that land in this strip.
            let r0 = ys.max(py) - py;
            let r1 = ye.min(py + PATCH) - py;
            for gx in 0..gx_n {
                let px = grid_pos(gx, width, step);
                for c in 0..3 {
                    let pl = &s.planes[c * plane..c * plane + rows_in * width];
                    let (acc, wsum) = (
                        &mut s.acc[c * oplane..(c + 1) * oplane],
                        &mut s.wsum[c * oplane..(c + 1) * oplane],
                    );
                    patch(
                        &self.c,
                        pl,
                        width,
                        px,
                        py - in0,
                        thr,
                        r0,
                        r1,
                        acc,
                        wsum,
                        py + r0 - ys,
                    );
                }
            }
        }
        from_opponent(
            &s.acc[..3 * oplane],
            &s.wsum[..3 * oplane],
            oplane,
            rows_out * width,
            out,
        );
    }
}

/// RGB8 rows to three opponent planes (`plane` floats apart).
fn to_opponent(src: &[u8], planes: &mut [f32], plane: usize) {
    let n = src.len() / 3;
    let (y, rest) = planes.split_at_mut(plane);
    let (u, v) = rest.split_at_mut(plane);
    let (ky, ku, kv) = (1.0 / 3f32.sqrt(), 1.0 / 2f32.sqrt(), 1.0 / 6f32.sqrt());
    for (i, px) in src.chunks_exact(3).enumerate().take(n) {
        let (r, g, b) = (px[0] as f32, px[1] as f32, px[2] as f32);
        y[i] = (r + g + b) * ky;
        u[i] = (r - b) * ku;
        v[i] = (r - 2.0 * g + b) * kv;
    }
}

/// Normalises the weighted sums and converts back to RGB8, rounding and clipping.
fn from_opponent(acc: &[f32], wsum: &[f32], plane: usize, n: usize, out: &mut [u8]) {
    let (ky, ku, kv) = (1.0 / 3f32.sqrt(), 1.0 / 2f32.sqrt(), 1.0 / 6f32.sqrt());
    for (i, px) in out.chunks_exact_mut(3).enumerate().take(n) {
        // Every pixel is covered by at least one patch, whose weight is at least 1/64.
        let y = acc[i] / wsum[i];
        let u = acc[plane + i] / wsum[plane + i];
        let v = acc[2 * plane + i] / wsum[2 * plane + i];
        let r = y * ky + u * ku + v * kv;
        let g = y * ky - 2.0 * v * kv;
        let b = y * ky - u * ku + v * kv;
        px[0] = r.round().clamp(0.0, 255.0) as u8;
        px[1] = g.round().clamp(0.0, 255.0) as u8;
        px[2] = b.round().clamp(0.0, 255.0) as u8;
    }
}

/// Transforms one 8x8 patch at (`px`, `py`) of `pl`, hard-thresholds it, transforms back, and
/// adds rows `r0..r1` of the result (weighted) to `acc` from row `orow` on.
#[allow(clippy::too_many_arguments)]
#[inline]
fn patch(
    c: &[[f32; PATCH]; PATCH],
    pl: &[f32],
    width: usize,
    px: usize,
    py: usize,
    thr: f32,
    r0: usize,
    r1: usize,
    acc: &mut [f32],
    wsum: &mut [f32],
    orow: usize,
) {
    #[cfg(target_arch = "x86_64")]
    {
        // The detection result is cached by std; the check is one relaxed load.
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the features the function is compiled for were just detected.
            unsafe { patch_avx2(c, pl, width, px, py, thr, r0, r1, acc, wsum, orow) };
            return;
        }
    }
    patch_generic(c, pl, width, px, py, thr, r0, r1, acc, wsum, orow)
}

#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma")]
unsafe fn patch_avx2(
    c: &[[f32; PATCH]; PATCH],
    pl: &[f32],
    width: usize,
    px: usize,
    py: usize,
    thr: f32,
    r0: usize,
    r1: usize,
    acc: &mut [f32],
    wsum: &mut [f32],
    orow: usize,
) {
    patch_generic(c, pl, width, px, py, thr, r0, r1, acc, wsum, orow)
}

#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
#[inline(always)]
fn patch_generic(
    c: &[[f32; PATCH]; PATCH],
    pl: &[f32],
    width: usize,
    px: usize,
    py: usize,
    thr: f32,
    r0: usize,
    r1: usize,
    acc: &mut [f32],
    wsum: &mut [f32],
    orow: usize,
) {
    let mut x = [[0f32; PATCH]; PATCH];
    for (r, row) in x.iter_mut().enumerate() {
        let o = (py + r) * width + px;
        row.copy_from_slice(&pl[o..o + PATCH]);
    }
    // Columns: a = C x (each row of `a` a combination of rows of `x`: 8-lane FMAs).
    let mut a = [[0f32; PATCH]; PATCH];
    for k in 0..PATCH {
        for n in 0..PATCH {
            let ck = c[k][n];
            for j in 0..PATCH {
                a[k][j] += ck * x[n][j];
            }
        }
    }
    // Rows: t = a C^T, as sums of broadcast scalars times rows of C^T.
    let mut t = [[0f32; PATCH]; PATCH];
    for r in 0..PATCH {
        for n in 0..PATCH {
            let v = a[r][n];
            for k in 0..PATCH {
                t[r][k] += v * c[k][n];
            }
        }
    }
    // Hard threshold; the DC coefficient (mean) is always kept.
    let mut kept = 0u32;
    for (r, row) in t.iter_mut().enumerate() {
        for (k, v) in row.iter_mut().enumerate() {
            let keep = v.abs() >= thr || (r == 0 && k == 0);
            kept += u32::from(keep);
            if !keep {
                *v = 0.0;
            }
        }
    }
    let w = 1.0 / kept as f32;
    // Inverse rows: b = t C.
    let mut b = [[0f32; PATCH]; PATCH];
    for r in 0..PATCH {
        for k in 0..PATCH {
            let v = t[r][k];
            for n in 0..PATCH {
                b[r][n] += v * c[k][n];
            }
        }
    }
    // Inverse columns only for the rows this strip keeps: y = C^T b.
    for n in r0..r1 {
        let mut y = [0f32; PATCH];
        for k in 0..PATCH {
            let ck = c[k][n];
            for j in 0..PATCH {
                y[j] += ck * b[k][j];
            }
        }
        let o = (orow + n - r0) * width + px;
        let (ar, wr) = (&mut acc[o..o + PATCH], &mut wsum[o..o + PATCH]);
        for j in 0..PATCH {
            ar[j] += w * y[j];
            wr[j] += w;
        }
    }
}

/// Side of the blocks the noise estimators measure.
const EST_BLOCK: usize = 16;
/// At most this many blocks are measured (a subsampled grid on large frames): bounded work and a
/// fixed-size buffer, so `auto` can run every frame.
const EST_MAX_BLOCKS: usize = 1024;
/// Quantile of the per-block estimates taken as the noise: low enough to skip texture and edges,
/// high enough to be stable.
const EST_QUANTILE: f32 = 0.1;

/// Picks the `EST_QUANTILE` value of `v` (reorders it).
fn low_quantile(v: &mut [f32]) -> f32 {
    let k = ((v.len() as f32 * EST_QUANTILE) as usize).min(v.len() - 1);
    let (_, q, _) = v.select_nth_unstable_by(k, f32::total_cmp);
    *q
}

/// Immerkaer's estimator on one block of one channel: the 3x3 mask (1 -2 1; -2 4 -2; 1 -2 1)
/// cancels locally planar and quadratic signal, and for white noise E|L| = 6 sigma sqrt(2/pi).
/// Returns the sum of |L| and the count.
#[inline]
fn immerkaer_block(
    at: impl Fn(usize, usize) -> f32,
    x0: usize,
    y0: usize,
    bw: usize,
    bh: usize,
) -> (f32, u32) {
    let mut s = 0.0;
    let mut n = 0;
    for y in y0 + 1..y0 + bh - 1 {
        for x in x0 + 1..x0 + bw - 1 {
            let l = at(x - 1, y - 1) + at(x + 1, y - 1) + at(x - 1, y + 1) + at(x + 1, y + 1)
                - 2.0 * (at(x, y - 1) + at(x - 1, y) + at(x + 1, y) + at(x, y + 1))
                + 4.0 * at(x, y);
            s += l.abs();
            n += 1;
        }
    }
    (s, n)
}

/// sigma = sqrt(pi/2) / 6 * mean |L|.
const IMMERKAER_SCALE: f32 = 0.208_890_4;
/// Corrects the low-quantile pick for pure noise: the 10th percentile of 16x16 block estimates
/// sits this factor below the true sigma (measured on synthetic white noise, `tests/denoise.rs`
/// checks the estimate on noise alone and on image crops).
const EST_QUANTILE_BIAS: f32 = 1.06;

/// Estimates the noise standard deviation (8-bit units) of an RGB8 frame for `--denoise auto`:
/// per-block Immerkaer estimates over R, G and B on a grid of at most 1024 blocks, blocks with
/// clipped pixels left out (clipping hides noise), and a low quantile of the rest so texture and
/// edges do not count as noise. Returns 0 for frames too small to measure or with malformed
/// buffers.
pub fn estimate_sigma(src: &[u8], width: usize, height: usize) -> f32 {
    if width < EST_BLOCK
        || height < EST_BLOCK
        || width.checked_mul(height).and_then(|n| n.checked_mul(3)) != Some(src.len())
    {
        return 0.0;
    }
    let (bx_n, by_n) = (width / EST_BLOCK, height / EST_BLOCK);
    // Subsample the block grid evenly when there are more blocks than the buffer holds.
    let skip = ((bx_n * by_n) as f32 / EST_MAX_BLOCKS as f32)
        .sqrt()
        .ceil()
        .max(1.0) as usize;
    let mut est = [0f32; EST_MAX_BLOCKS];
    let mut all = [0f32; EST_MAX_BLOCKS];
    let (mut n, mut n_all) = (0, 0);
    let stride = 3 * width;
    'grid: for by in (0..by_n).step_by(skip) {
        for bx in (0..bx_n).step_by(skip) {
            if n_all == EST_MAX_BLOCKS {
                break 'grid;
            }
            let (x0, y0) = (bx * EST_BLOCK, by * EST_BLOCK);
            let mut clipped = 0;
            for y in y0..y0 + EST_BLOCK {
                let row = &src[y * stride + 3 * x0..y * stride + 3 * (x0 + EST_BLOCK)];
                clipped += row.iter().filter(|&&v| v == 0 || v == 255).count();
            }
            let (mut s, mut cnt) = (0.0, 0);
            for c in 0..3 {
                let at = |x: usize, y: usize| src[y * stride + 3 * x + c] as f32;
                let (bs, bn) = immerkaer_block(at, x0, y0, EST_BLOCK, EST_BLOCK);
                s += bs;
                cnt += bn;
            }
            let sigma = IMMERKAER_SCALE * s / cnt as f32;
            all[n_all] = sigma;
            n_all += 1;
            if clipped == 0 {
                est[n] = sigma;
                n += 1;
            }
        }
    }
    // A frame that is mostly clipped still has an answer, if a worse one.
    let v = if n >= 8 {
        &mut est[..n]
    } else {
        &mut all[..n_all]
    };
    if v.is_empty() {
        return 0.0;
    }
    (low_quantile(v) * EST_QUANTILE_BIAS).clamp(0.0, 255.0)
}

/// Brightness bins for the RAW noise model (noise grows with signal: shot noise).
const RAW_BINS: usize = 8;
/// Scene mid-grey in linear, white-normalised units: where `sigma_from_raw` reports the noise.
const MID_GREY: f32 = 0.18;

/// The noise the sensor data shows, in 8-bit output units around mid-grey, for `--denoise auto`
/// on RAW input.
///
/// Measures one green phase of the CFA (same-colour sites two pixels apart, the densest and
/// usually the least amplified channel): per 16x16 block of that sub-image an Immerkaer
/// estimate and the mean level, black-subtracted and white-normalised. Blocks are binned by
/// level; the low quantile per bin (texture-free blocks) feeds a least-squares fit of the
/// Poisson-Gaussian model variance = a * level + b, evaluated at mid-grey (0.18) after the green
/// white-balance gain, then scaled to 8 bits through the slope of the tone curve there (sRGB when
/// `srgb_gamma`, else linear). The colour matrix and demosaic change this by a factor the
/// caller may apply; it is left out because it depends on their settings. LinearRgb frames use
/// their G channel; Mono frames their only one. Returns 0 when nothing can be measured.
pub fn sigma_from_raw(frame: &RawFrame, wb_gains: [f32; 3], srgb_gamma: bool) -> f32 {
    use crate::frame::{SampleLayout, GREEN};
    let (w, h) = (frame.width, frame.height);
    let spp = frame.layout.samples_per_pixel();
    if w.checked_mul(h).and_then(|n| n.checked_mul(spp)) != Some(frame.data.len()) {
        return 0.0;
    }
    // Sub-image geometry: origin, step between sites, and sample offset within a pixel.
    let (ox, oy, step, chan, pos) = match frame.layout {
        SampleLayout::Cfa(p) => {
            let i = p.tile().iter().position(|&c| c == GREEN).unwrap_or(0);
            (i % 2, i / 2, 2, 0, i)
        }
        SampleLayout::LinearRgb => (0, 0, 1, 1, 1),
        SampleLayout::Mono => (0, 0, 1, 0, 0),
    };
    let m = &frame.meta;
    let (black, range) = (m.black_level[pos], m.white_level[pos] - m.black_level[pos]);
    if !(range.is_finite() && range > 0.0) {
        return 0.0;
    }
    let (sw, sh) = ((w - ox) / step, (h - oy) / step);
    if sw < EST_BLOCK || sh < EST_BLOCK {
        return 0.0;
    }
    let at = |x: usize, y: usize| {
        let v = frame.data[((oy + y * step) * w + ox + x * step) * spp + chan] as f32;
        (v - black) / range
    };
    let (bx_n, by_n) = (sw / EST_BLOCK, sh / EST_BLOCK);
    let skip = ((bx_n * by_n) as f32 / EST_MAX_BLOCKS as f32)
        .sqrt()
        .ceil()
        .max(1.0) as usize;
    let mut bins = [[0f32; EST_MAX_BLOCKS]; RAW_BINS];
    let mut counts = [0usize; RAW_BINS];
    let mut total = 0;
    'grid: for by in (0..by_n).step_by(skip) {
        for bx in (0..bx_n).step_by(skip) {
            if total == EST_MAX_BLOCKS {
                break 'grid;
            }
            total += 1;
            let (x0, y0) = (bx * EST_BLOCK, by * EST_BLOCK);
            let (mut mean, mut peak) = (0f32, 0f32);
            for y in y0..y0 + EST_BLOCK {
                for x in x0..x0 + EST_BLOCK {
                    let v = at(x, y);
                    mean += v;
                    peak = peak.max(v);
                }
            }
            mean /= (EST_BLOCK * EST_BLOCK) as f32;
            // Clipped blocks hide noise; blocks at the black floor are half clipped too.
            if peak >= 0.98 || mean < 0.005 {
                continue;
            }
            let (s, n) = immerkaer_block(at, x0, y0, EST_BLOCK, EST_BLOCK);
            let sigma = IMMERKAER_SCALE * s / n as f32;
            let b = ((mean * RAW_BINS as f32) as usize).min(RAW_BINS - 1);
            bins[b][counts[b]] = sigma * sigma;
            counts[b] += 1;
        }
    }
    // Per-bin low quantile, then least squares var = a * level + b over the bins, each weighted
    // by its block count.
    let (mut sw_, mut sx, mut sy, mut sxx, mut sxy) = (0f64, 0f64, 0f64, 0f64, 0f64);
    let mut used = 0;
    for (b, bin) in bins.iter_mut().enumerate() {
        if counts[b] < 4 {
            continue;
        }
        let var =
            (low_quantile(&mut bin[..counts[b]]) * EST_QUANTILE_BIAS * EST_QUANTILE_BIAS) as f64;
        let level = (b as f64 + 0.5) / RAW_BINS as f64;
        let wgt = counts[b] as f64;
        sw_ += wgt;
        sx += wgt * level;
        sy += wgt * var;
        sxx += wgt * level * level;
        sxy += wgt * level * var;
        used += 1;
    }
    if used == 0 {
        return 0.0;
    }
    let level = MID_GREY / wb_gains[GREEN].max(1e-3);
    let var = if used >= 2 && (sw_ * sxx - sx * sx).abs() > 1e-12 {
        let a = ((sw_ * sxy - sx * sy) / (sw_ * sxx - sx * sx)).max(0.0);
        let b = (sy - a * sx) / sw_;
        (a * level as f64 + b).max(0.0)
    } else {
        sy / sw_
    };
    let sigma_lin = var.sqrt() as f32 * wb_gains[GREEN];
    let slope = if srgb_gamma {
        // d/dL (1.055 L^(1/2.4) - 0.055) at mid-grey.
        1.055 / 2.4 * MID_GREY.powf(1.0 / 2.4 - 1.0)
    } else {
        1.0
    };
    (255.0 * sigma_lin * slope).clamp(0.0, 255.0)
}
