//! Noise estimation for `--denoise auto`: how strong the noise of a frame is, measured on the
//! frame itself, so the denoiser's strength follows the camera's gain without a setting.
//!
//! Two sources: the developed 8-bit RGB frame ([`estimate_sigma`], for RGB input) and the RAW
//! sensor data ([`sigma_from_raw`], which sees the noise before demosaic and tone curve mix it).
//! Both measure with Immerkaer's Laplacian on small blocks and take a low quantile, so texture
//! and edges are not mistaken for noise. Bounded work and fixed buffers: they run every frame.

use crate::frame::RawImage;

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

/// Demosaiced noise is low-pass (interpolated sites average their neighbours), and a patch
/// denoiser that assumes white noise needs a larger sigma than the pixel standard deviation to
/// remove it. Measured on synth recordings at gains 1 and 4 against the noise-free chain output
/// (`tools/raw_denoise_reference.py`): the best fixed sigma is 1.5x the output noise's
/// standard deviation at both. A constant of the method, not tuned per image.
const DEMOSAIC_CORRELATION: f32 = 1.5;

/// How the linear stages between the sensor and the tone curve carry noise: for unit white
/// noise on the CFA sites of one colour, the covariance of the demosaiced R, G, B. Measured once
/// per stream by demosaicing a seeded noise mosaic with the stream's method and pattern (so it
/// holds for any method, adaptive ones included, without a formula per method).
#[derive(Clone, Debug)]
pub struct NoisePropagation {
    /// `cov[j][r][c]`: noise on colour-`j` sites, output channels `r`, `c`.
    cov: [[[f32; 3]; 3]; 3],
}

impl NoisePropagation {
    /// No demosaic: each output channel carries its own input's noise (RGB and mono input).
    pub fn identity() -> Self {
        let mut cov = [[[0f32; 3]; 3]; 3];
        for (j, c) in cov.iter_mut().enumerate() {
            c[j][j] = 1.0;
        }
        Self { cov }
    }

    /// Measures `method` on a 64x64 `pattern` mosaic (allocates; call at stream start).
    pub fn measure(
        method: crate::isp::demosaic::Method,
        pattern: crate::frame::BayerPattern,
    ) -> Self {
        use crate::isp::demosaic::{demosaic_rows, Scratch};
        const N: usize = 64;
        const MARGIN: usize = 8;
        // Small noise on a mid-level flat field keeps adaptive methods in their linear regime.
        const SIGMA: f32 = 0.01;
        let mut cov = [[[0f32; 3]; 3]; 3];
        let mut rng = crate::quality::denoise::NoiseRng::new(0x5eed);
        let mut plane = vec![0.5f32; N * N];
        let mut out = vec![0f32; 3 * N * N];
        let mut scratch = Scratch::new(method, N, N);
        for (j, cj) in cov.iter_mut().enumerate() {
            for y in 0..N {
                for x in 0..N {
                    let noise = if pattern.color_at(x, y) == j {
                        SIGMA * rng.normal() as f32
                    } else {
                        0.0
                    };
                    plane[y * N + x] = 0.5 + noise;
                }
            }
            demosaic_rows(method, &plane, N, N, pattern, 0, N, &mut out, &mut scratch);
            let mut sum = [[0f64; 3]; 3];
            let mut n = 0f64;
            for y in MARGIN..N - MARGIN {
                for x in MARGIN..N - MARGIN {
                    let px = &out[3 * (y * N + x)..3 * (y * N + x) + 3];
                    for r in 0..3 {
                        for c in 0..3 {
                            sum[r][c] += ((px[r] - 0.5) * (px[c] - 0.5)) as f64;
                        }
                    }
                    n += 1.0;
                }
            }
            for r in 0..3 {
                for c in 0..3 {
                    cj[r][c] = (sum[r][c] / n) as f32 / (SIGMA * SIGMA);
                }
            }
        }
        Self { cov }
    }

    /// The demosaiced R, G, B covariance for unit noise on the sites of CFA colour `site`.
    pub fn covariance(&self, site: usize) -> [[f32; 3]; 3] {
        self.cov[site.min(2)]
    }

    /// For each CFA colour, how much of its (white-balanced) variance reaches the output after
    /// the colour matrix `ccm`, averaged over output channels: the diagonal of
    /// ccm * cov_j * ccm^T, meaned. Linear in the variances, so it is computed once per frame.
    fn output_weights(&self, ccm: &[[f32; 3]; 3]) -> [f32; 3] {
        let mut w = [0f32; 3];
        for (wj, cj) in w.iter_mut().zip(&self.cov) {
            for m in ccm {
                for r in 0..3 {
                    for c in 0..3 {
                        *wj += m[r] * cj[r][c] * m[c];
                    }
                }
            }
            *wj /= 3.0;
        }
        w
    }
}

/// The linear stages a frame's noise passes on its way to the 8-bit output.
#[derive(Clone, Debug)]
pub struct NoisePath<'a> {
    pub wb_gains: [f32; 3],
    pub ccm: &'a [[f32; 3]; 3],
    pub propagation: &'a NoisePropagation,
    pub srgb_gamma: bool,
    /// Whether a demosaic correlated the noise (CFA input).
    pub demosaiced: bool,
}

/// d(tone curve)/d(linear) at `y`.
fn tone_slope(y: f32, srgb: bool) -> f32 {
    if !srgb {
        1.0
    } else if y <= 0.003_130_8 {
        12.92
    } else {
        1.055 / 2.4 * y.powf(1.0 / 2.4 - 1.0)
    }
}

/// The noise the sensor data shows, carried to the 8-bit output, for `--denoise auto` on RAW
/// input.
///
/// Measures one green phase of the CFA (same-colour sites two pixels apart, the densest and
/// usually the least amplified channel): per 16x16 block of that sub-image an Immerkaer
/// estimate and the mean level, black-subtracted and white-normalised. Blocks are binned by
/// level; the low quantile per bin (texture-free blocks) feeds a least-squares fit of the
/// Poisson-Gaussian model variance = a * level + b (one sensor, so one model for every colour
/// in DN). That model is then carried through the chain for a neutral surface at each
/// measured block's level: white-balance gains, the demosaic's measured noise covariance
/// ([`NoisePropagation`]), the colour matrix, and the slope of the tone curve there; the result
/// is the RMS over the frame's blocks (what a PSNR over the frame sees), times the demosaic
/// correlation factor.
/// LinearRgb frames use their G channel; Mono frames their only one. Returns 0 when nothing can
/// be measured.
pub fn sigma_from_raw(frame: &RawImage, path: &NoisePath) -> f32 {
    use crate::frame::{SampleLayout, GREEN};
    let (w, h) = (frame.width, frame.height);
    if frame.check().is_err() {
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
        let v = frame.sample(ox + x * step, oy + y * step, chan) as f32;
        (v - black) / range
    };
    let (bx_n, by_n) = (sw / EST_BLOCK, sh / EST_BLOCK);
    let skip = ((bx_n * by_n) as f32 / EST_MAX_BLOCKS as f32)
        .sqrt()
        .ceil()
        .max(1.0) as usize;
    let mut bins = [[0f32; EST_MAX_BLOCKS]; RAW_BINS];
    let mut counts = [0usize; RAW_BINS];
    // Every unclipped block's level, dark ones too: where the output noise is weighed.
    let mut levels = [0f32; EST_MAX_BLOCKS];
    let mut n_levels = 0;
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
            if peak >= 0.98 {
                continue;
            }
            levels[n_levels] = mean.max(0.0);
            n_levels += 1;
            if mean < 0.005 {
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
    let (a, b) = if used >= 2 && (sw_ * sxx - sx * sx).abs() > 1e-12 {
        let a = ((sw_ * sxy - sx * sy) / (sw_ * sxx - sx * sx)).max(0.0);
        let b = (sy - a * sx) / sw_;
        if b >= 0.0 {
            (a, b)
        } else {
            // A negative read-noise variance is the fit's error, and it would make the dark
            // end (where the tone curve amplifies most) noiseless: fit through the origin.
            (sxy / sxx, 0.0)
        }
    } else {
        (0.0, sy / sw_)
    };
    let raw_var = |level: f32| (a * level as f64 + b).max(0.0) as f32;
    let g = path.wb_gains;
    let weights = path.propagation.output_weights(path.ccm);
    let (mut num, mut den) = (0f64, 0f64);
    for &level in &levels[..n_levels] {
        // A neutral surface whose green reads this level is at `y` after white balance, and
        // there in every channel (the colour matrix keeps neutral neutral).
        let y = (level * g[GREEN]).clamp(1e-4, 1.0);
        let var = [0, 1, 2].map(|j| g[j] * g[j] * raw_var(y / g[j].max(1e-3)));
        let slope = 255.0 * tone_slope(y, path.srgb_gamma);
        let out_var: f32 = var.iter().zip(&weights).map(|(v, w)| v * w).sum();
        num += (slope * slope * out_var) as f64;
        den += 1.0;
    }
    if den == 0.0 {
        return 0.0;
    }
    let factor = if path.demosaiced {
        DEMOSAIC_CORRELATION
    } else {
        1.0
    };
    ((num / den).sqrt() as f32 * factor).clamp(0.0, 255.0)
}
