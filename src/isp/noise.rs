//! Noise estimation for `--denoise auto`: how strong the noise of a frame is, measured on the
//! frame itself, so the denoiser's strength follows the camera's gain without a setting.
//!
//! Two sources: the developed 8-bit RGB frame ([`estimate_sigma`], for RGB input) and the RAW
//! sensor data ([`sigma_from_raw`], which sees the noise before demosaic and tone curve mix it).
//! Both measure with Immerkaer's Laplacian on small blocks and take a low quantile, so texture
//! and edges are not mistaken for noise. Bounded work and fixed buffers: they run every frame.

use crate::frame::RawFrame;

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
