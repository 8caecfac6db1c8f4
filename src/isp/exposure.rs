//! Exposure statistics: how bright a RAW frame is, for the auto-exposure loop
//! (`sources::auto_exposure`) that turns them into exposure and gain requests.
//!
//! The statistics read the sensor's samples before anything else touches them: black
//! subtracted, divided by the white level's distance from black, so 0 is black and 1 is the
//! sensor's saturation, and linear in the light that reached the sensor (no white-balance gains,
//! no tone curve). Like the white-balance estimators they read a subsampled grid of at most
//! [`MAX_SAMPLES`] points whatever the frame size, through `RawImage::sample`, so they cost the
//! same on a decoded frame and on a driver's packed buffer, and allocate nothing.
//!
//! Each grid point gives one luminance proxy: for a Bayer frame the mean of its 2x2 quad (R, two
//! G, B: close to (R + 2G + B) / 4 luma, with every colour represented), for LinearRgb the same
//! weights over the pixel's three samples, for mono the sample itself. A point counts as clipped
//! when its brightest sample reaches [`CLIPPED`] of white: one saturated channel is already lost
//! highlight detail, even when the quad mean is lower.

use crate::error::{Error, Result};
use crate::frame::{RawImage, SampleLayout};

/// Upper bound on the grid points one measurement reads.
pub const MAX_SAMPLES: usize = 1 << 14;
/// Histogram bins over the normalised level 0..1 (bin `i` holds `i/64 <= v < (i+1)/64`; the
/// last one also holds 1.0).
pub const BINS: usize = 64;
/// Normalised level at or above which a sample counts as clipped.
pub const CLIPPED: f32 = 0.98;

/// Brightness of one frame, measured on a subsampled grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExposureStats {
    /// Grid points measured.
    pub samples: u32,
    /// Mean luminance proxy, normalised (0 black, 1 white). Not clamped at 0: read noise around
    /// the black level averages out instead of biasing a dark frame upwards.
    pub mean: f32,
    /// Luminance proxy of each grid point clamped to 0..1, in [`BINS`] equal bins.
    pub histogram: [u32; BINS],
    /// Fraction of grid points with a sample at or above [`CLIPPED`] of white.
    pub clipped: f32,
}

impl ExposureStats {
    /// Measures `image` with the black and white levels of its metadata.
    pub fn measure(image: &RawImage) -> Result<Self> {
        let (w, h) = (image.width, image.height);
        let quads = matches!(image.layout, SampleLayout::Cfa(_));
        if let Err(e) = image.check() {
            return Err(Error::Invalid(format!(
                "{}: cannot measure exposure ({e})",
                image.meta.camera
            )));
        }
        let (gw, gh) = if quads { (w / 2, h / 2) } else { (w, h) };
        if gw == 0 || gh == 0 {
            return Err(Error::Invalid(format!(
                "{}: a {w}x{h} {:?} frame is too small to measure exposure",
                image.meta.camera, image.layout
            )));
        }
        let m = image.meta;
        let (black, inv) = m.level_scales().map_err(|i| {
            Error::Invalid(format!(
                "{}: white level {} is not above black level {} (position {i}); \
                 exposure cannot be measured",
                m.camera, m.white_level[i], m.black_level[i]
            ))
        })?;
        let norm = |v: u16, i: usize| (f32::from(v) - black[i]) * inv[i];

        let mut acc = Accum::new();
        let step = grid_step(gw, gh);
        for gy in grid(gh, step) {
            for gx in grid(gw, step) {
                let (luma, peak) = match image.layout {
                    SampleLayout::Cfa(_) => {
                        let (x, y) = (2 * gx, 2 * gy);
                        let mut sum = 0f32;
                        let mut peak = f32::MIN;
                        for i in 0..4 {
                            let v = norm(image.sample(x + i % 2, y + i / 2, 0), i);
                            sum += v;
                            peak = peak.max(v);
                        }
                        (0.25 * sum, peak)
                    }
                    SampleLayout::LinearRgb => {
                        let v = [0, 1, 2].map(|c| norm(image.sample(gx, gy, c), c));
                        (0.25 * (v[0] + 2.0 * v[1] + v[2]), v[0].max(v[1]).max(v[2]))
                    }
                    SampleLayout::Mono => {
                        let v = norm(image.sample(gx, gy, 0), (gy & 1) * 2 + (gx & 1));
                        (v, v)
                    }
                };
                acc.add(luma, peak >= CLIPPED);
            }
        }
        Ok(acc.finish())
    }

    /// Level (normalised, 0..1) below which a fraction `p` (0..=1) of the grid points lie,
    /// interpolated linearly inside the bin it falls in (resolution 1/64 at worst).
    pub fn percentile(&self, p: f32) -> f32 {
        let total = self.histogram.iter().map(|&n| u64::from(n)).sum::<u64>();
        if total == 0 {
            return 0.0;
        }
        let want = f64::from(p.clamp(0.0, 1.0)) * total as f64;
        let mut below = 0f64;
        for (i, &n) in self.histogram.iter().enumerate() {
            let n = f64::from(n);
            if n > 0.0 && below + n >= want {
                let within = ((want - below) / n).clamp(0.0, 1.0);
                return ((i as f64 + within) / BINS as f64) as f32;
            }
            below += n;
        }
        1.0
    }

    /// The median level (`percentile(0.5)`).
    pub fn median(&self) -> f32 {
        self.percentile(0.5)
    }
}

struct Accum {
    n: u32,
    sum: f64,
    clipped: u32,
    histogram: [u32; BINS],
}

impl Accum {
    fn new() -> Self {
        Self {
            n: 0,
            sum: 0.0,
            clipped: 0,
            histogram: [0; BINS],
        }
    }

    #[inline]
    fn add(&mut self, luma: f32, clipped: bool) {
        self.n += 1;
        self.sum += f64::from(luma);
        self.clipped += u32::from(clipped);
        let bin = (luma.clamp(0.0, 1.0) * BINS as f32) as usize;
        self.histogram[bin.min(BINS - 1)] += 1;
    }

    fn finish(self) -> ExposureStats {
        let n = f64::from(self.n.max(1));
        ExposureStats {
            samples: self.n,
            mean: (self.sum / n) as f32,
            histogram: self.histogram,
            clipped: (f64::from(self.clipped) / n) as f32,
        }
    }
}

/// Grid step (in grid units: quads or pixels) that keeps the points at or below `MAX_SAMPLES`.
fn grid_step(w: usize, h: usize) -> usize {
    let mut step = ((w as f64 * h as f64 / MAX_SAMPLES as f64).sqrt().ceil() as usize).max(1);
    while w.div_ceil(step) * h.div_ceil(step) > MAX_SAMPLES {
        step += 1;
    }
    step
}

/// Grid positions along an axis of `n`, `step` apart and centred (the margins differ by at most
/// one), so that the grid does not favour the top-left corner.
fn grid(n: usize, step: usize) -> impl Iterator<Item = usize> {
    let span = (n - 1) / step * step;
    ((n - 1 - span) / 2..n).step_by(step)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{BayerPattern, Packing, RawFrame, RawMeta, Samples};

    fn frame(w: usize, h: usize, layout: SampleLayout, bits: u8, black: f32) -> RawFrame {
        let mut meta = RawMeta::new("t", bits);
        meta.black_level = [black; 4];
        RawFrame {
            width: w,
            height: h,
            layout,
            data: vec![0; w * h * layout.samples_per_pixel()],
            meta,
        }
    }

    fn flat(layout: SampleLayout, level: f32) -> RawFrame {
        let mut f = frame(200, 150, layout, 12, 256.0);
        let v = (256.0 + level * (4095.0 - 256.0)).round() as u16;
        f.data.fill(v);
        f
    }

    #[test]
    fn flat_frames_measure_their_level() {
        for layout in [
            SampleLayout::Cfa(BayerPattern::Grbg),
            SampleLayout::LinearRgb,
            SampleLayout::Mono,
        ] {
            for level in [0.0, 0.05, 0.18, 0.5, 0.9] {
                let s = ExposureStats::measure(&flat(layout, level).image()).unwrap();
                assert!((s.mean - level).abs() < 1e-3, "{layout:?} {level}: {s:?}");
                assert!((s.median() - level).abs() < 1.0 / BINS as f32, "{layout:?}");
                assert_eq!(s.clipped, 0.0);
                assert_eq!(s.histogram.iter().sum::<u32>(), s.samples);
            }
            let s = ExposureStats::measure(&flat(layout, 1.0).image()).unwrap();
            assert_eq!(s.clipped, 1.0);
            assert_eq!(s.histogram[BINS - 1], s.samples);
            assert!(s.percentile(0.99) > CLIPPED);
        }
    }

    #[test]
    fn levels_are_per_cfa_position() {
        // Each site sits exactly on its own black level except B, at white.
        let mut f = frame(64, 64, SampleLayout::Cfa(BayerPattern::Rggb), 12, 0.0);
        f.meta.black_level = [100.0, 200.0, 300.0, 400.0];
        f.meta.white_level = [4000.0; 4];
        for y in 0..64 {
            for x in 0..64 {
                let i = (y & 1) * 2 + (x & 1);
                f.data[y * 64 + x] = if i == 3 {
                    4000
                } else {
                    f.meta.black_level[i] as u16
                };
            }
        }
        let s = ExposureStats::measure(&f.image()).unwrap();
        assert!((s.mean - 0.25).abs() < 1e-6, "{s:?}");
        assert_eq!(s.clipped, 1.0, "a saturated blue site clips its quad");
    }

    #[test]
    fn half_clipped_frame() {
        let mut f = flat(SampleLayout::Cfa(BayerPattern::Rggb), 0.2);
        let (w, h) = (f.width, f.height);
        f.data[..w * h / 2].fill(4095);
        let s = ExposureStats::measure(&f.image()).unwrap();
        assert!((s.clipped - 0.5).abs() < 0.02, "{s:?}");
        assert!((s.mean - 0.6).abs() < 0.01, "{s:?}");
        assert!((s.percentile(0.25) - 0.2).abs() < 1.0 / BINS as f32);
        assert!(s.percentile(0.75) > 0.98);
    }

    #[test]
    fn bounded_grid_at_any_size() {
        for (w, h) in [
            (2, 2),
            (3, 5),
            (640, 480),
            (4056, 3040),
            (8192, 2),
            (1, 30000),
        ] {
            let s = grid_step(w, h);
            let n = grid(w, s).count() * grid(h, s).count();
            assert!(n <= MAX_SAMPLES && n > 0, "{w}x{h}: {n}");
            assert!(grid(w, s).all(|x| x < w));
        }
        let f = frame(4056, 3040, SampleLayout::Cfa(BayerPattern::Bggr), 12, 0.0);
        let s = ExposureStats::measure(&f.image()).unwrap();
        assert!(s.samples as usize <= MAX_SAMPLES && s.samples > MAX_SAMPLES as u32 / 2);
    }

    #[test]
    fn black_frame_and_errors() {
        let f = frame(16, 16, SampleLayout::Mono, 10, 64.0);
        // Every sample below black: the mean goes negative rather than being clamped.
        let s = ExposureStats::measure(&f.image()).unwrap();
        assert!(
            s.mean < 0.0 && s.histogram[0] == s.samples && s.percentile(0.5) < 1.0 / BINS as f32
        );
        let tiny = frame(1, 1, SampleLayout::Cfa(BayerPattern::Rggb), 10, 0.0);
        assert!(ExposureStats::measure(&tiny.image()).is_err());
        let mut bad = frame(8, 8, SampleLayout::Mono, 10, 0.0);
        bad.meta.white_level[2] = 0.0;
        let e = ExposureStats::measure(&bad.image())
            .unwrap_err()
            .to_string();
        assert!(e.contains("white level"), "{e}");
        let short = RawImage {
            samples: Samples::U16 {
                data: &bad.data[..10],
                stride: 8,
            },
            ..bad.image()
        };
        assert!(ExposureStats::measure(&short).is_err());
    }

    /// Packs one row the way `Packing` unpacks it.
    fn pack(p: Packing, row: &[u16], out: &mut Vec<u8>) {
        match p {
            Packing::U8 => out.extend(row.iter().map(|&v| v as u8)),
            Packing::U16Le => out.extend(row.iter().flat_map(|v| v.to_le_bytes())),
            Packing::U16LeMsb { bits } => {
                out.extend(row.iter().flat_map(|v| (v << (16 - bits)).to_le_bytes()))
            }
            Packing::Mipi10 => {
                for g in row.chunks(4) {
                    let mut lo = 0u8;
                    for (k, &v) in g.iter().enumerate() {
                        out.push((v >> 2) as u8);
                        lo |= ((v & 3) as u8) << (2 * k);
                    }
                    out.extend(std::iter::repeat_n(0, 4 - g.len()));
                    out.push(lo);
                }
            }
            Packing::Mipi12 => {
                for g in row.chunks(2) {
                    let s1 = g.get(1).copied().unwrap_or(0);
                    out.extend([(g[0] >> 4) as u8, (s1 >> 4) as u8]);
                    out.push((g[0] & 15) as u8 | ((s1 & 15) as u8) << 4);
                }
            }
            Packing::Mipi14 => {
                for g in row.chunks(4) {
                    let mut lo = 0u32;
                    for (k, &v) in g.iter().enumerate() {
                        out.push((v >> 6) as u8);
                        lo |= u32::from(v & 63) << (6 * k);
                    }
                    out.extend(std::iter::repeat_n(0, 4 - g.len()));
                    out.extend(&lo.to_le_bytes()[..3]);
                }
            }
        }
    }

    #[test]
    fn packed_and_decoded_views_agree() {
        for (p, bits) in [
            (Packing::U8, 8),
            (Packing::U16Le, 12),
            (Packing::Mipi10, 10),
            (Packing::Mipi12, 12),
            (Packing::Mipi14, 14),
        ] {
            for layout in [SampleLayout::Cfa(BayerPattern::Gbrg), SampleLayout::Mono] {
                // A gradient with a clipped band, wide enough for a grid step above 1.
                let (w, h) = (330, 250);
                let mut f = frame(w, h, layout, bits, 16.0);
                let white = (1u32 << bits) - 1;
                for y in 0..h {
                    for x in 0..w {
                        let v = ((x * 7 + y * 13) as u32 * white / (w * 7 + h * 13) as u32) + 3;
                        f.data[y * w + x] = if y < 20 { white } else { v.min(white) } as u16;
                    }
                }
                let decoded = ExposureStats::measure(&f.image()).unwrap();
                assert!(decoded.clipped > 0.0 && decoded.mean > 0.3);
                let stride = p.row_bytes(w) + 13; // padded like a driver's bytesperline
                let mut bytes = Vec::new();
                for row in f.data.chunks_exact(w) {
                    pack(p, row, &mut bytes);
                    bytes.resize(bytes.len() + 13, 0xff);
                }
                let view = RawImage {
                    samples: Samples::Packed {
                        data: &bytes,
                        stride,
                        packing: p,
                    },
                    ..f.image()
                };
                let packed = ExposureStats::measure(&view).unwrap();
                assert_eq!(packed, decoded, "{p:?} {layout:?}");
            }
        }
    }
}
