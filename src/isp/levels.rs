//! Black level and white level normalisation, with the white-balance gains folded in: one
//! multiply-add per sample turns sensor integers into linear, balanced values where 1.0 is the
//! white level of a neutral channel. Folding WB here costs nothing and lets the demosaic see
//! balanced colour, which is what its colour-difference assumptions are built on.

use crate::frame::{RawImage, SampleLayout};

/// Per-site offset and scale: `out = (sample - black) * scale`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Levels {
    /// Indexed like `RawMeta::black_level`: 2x2 CFA site for Bayer, channel for LinearRgb.
    pub black: [f32; 4],
    pub scale: [f32; 4],
}

impl Levels {
    /// Levels for `frame` with white-balance `gains` (R, G, B). Without `normalise`, samples
    /// keep their scale relative to the full integer range (`2^bits - 1` is 1.0) and no black
    /// is subtracted, so an 8-bit frame comes back as the same 8-bit values.
    pub fn new(frame: &RawImage, gains: [f32; 3], normalise: bool) -> Self {
        let m = &frame.meta;
        let full = ((1u32 << m.bits_per_sample.clamp(1, 16)) - 1) as f32;
        let mut black = [0.0; 4];
        let mut scale = [0.0; 4];
        for i in 0..4 {
            let color = match frame.layout {
                SampleLayout::Cfa(p) => p.tile()[i],
                SampleLayout::LinearRgb => i.min(2),
                SampleLayout::Mono => 1,
            };
            let (b, range) = if normalise {
                let b = m.black_level[i];
                (b, (m.white_level[i] - b).max(1.0))
            } else {
                (0.0, full)
            };
            black[i] = b;
            scale[i] = gains[color] / range;
        }
        Self { black, scale }
    }

    /// Rows of a CFA or mono frame: `raw` and `out` hold the same rows, `width` samples each;
    /// `y0` is the frame row of the first one (it fixes the CFA phase).
    #[inline(always)]
    pub fn apply_cfa_rows(&self, raw: &[u16], width: usize, y0: usize, out: &mut [f32]) {
        debug_assert_eq!(raw.len(), out.len());
        for (r, (src, dst)) in raw
            .chunks_exact(width)
            .zip(out.chunks_exact_mut(width))
            .enumerate()
        {
            let row = ((y0 + r) & 1) * 2;
            let (b0, b1) = (self.black[row], self.black[row + 1]);
            let (s0, s1) = (self.scale[row], self.scale[row + 1]);
            let mut pairs_src = src.chunks_exact(2);
            let mut pairs_dst = dst.chunks_exact_mut(2);
            for (s, d) in (&mut pairs_src).zip(&mut pairs_dst) {
                d[0] = (f32::from(s[0]) - b0) * s0;
                d[1] = (f32::from(s[1]) - b1) * s1;
            }
            if let (Some(s), Some(d)) = (
                pairs_src.remainder().first(),
                pairs_dst.into_remainder().first_mut(),
            ) {
                *d = (f32::from(*s) - b0) * s0;
            }
        }
    }

    /// Row `y` of a CFA or mono image, wherever and however its samples are stored: decoded
    /// rows directly, packed ones unpacked a block at a time on the stack (blocks start at
    /// even columns, so each keeps its CFA phase).
    #[inline(always)]
    pub fn apply_image_row(&self, image: &RawImage, y: usize, out: &mut [f32]) {
        let w = out.len();
        if let Some(row) = image.decoded_rows(y, 1) {
            return self.apply_cfa_rows(&row[..w], w, y, out);
        }
        let mut block = [0u16; UNPACK_BLOCK];
        for x0 in (0..w).step_by(UNPACK_BLOCK) {
            let n = (w - x0).min(UNPACK_BLOCK);
            image.row_part_into(y, x0, &mut block[..n]);
            self.apply_cfa_rows(&block[..n], n, y, &mut out[x0..x0 + n]);
        }
    }

    /// Rows of an interleaved RGB frame (LinearRaw).
    pub fn apply_rgb_rows(&self, raw: &[u16], out: &mut [f32]) {
        for (s, d) in raw.chunks_exact(3).zip(out.chunks_exact_mut(3)) {
            for c in 0..3 {
                d[c] = (f32::from(s[c]) - self.black[c]) * self.scale[c];
            }
        }
    }
}

/// Samples unpacked at a time on the way into the ISP (a multiple of every packing's group).
const UNPACK_BLOCK: usize = 256;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{BayerPattern, RawFrame, RawMeta};

    fn frame(layout: SampleLayout, bits: u8) -> RawFrame {
        let mut meta = RawMeta::new("t", bits);
        meta.black_level = [64.0, 60.0, 62.0, 66.0];
        meta.white_level = [4095.0; 4];
        RawFrame {
            width: 4,
            height: 2,
            layout,
            data: vec![0; 4 * 2 * layout.samples_per_pixel()],
            meta,
        }
    }

    #[test]
    fn normalises_each_site_with_its_gain() {
        let f = frame(SampleLayout::Cfa(BayerPattern::Rggb), 12);
        let l = Levels::new(&f.image(), [2.0, 1.0, 1.5], true);
        let raw = [64u16, 60, 64, 60, 62, 66, 4095, 4095];
        let mut out = [0f32; 8];
        l.apply_cfa_rows(&raw, 4, 0, &mut out);
        assert_eq!(&out[..4], &[0.0; 4]);
        assert!((out[6] - 1.0).abs() < 1e-6); // G site at white
        assert!((out[7] - 1.5).abs() < 1e-6); // B site at white, gain 1.5
    }

    #[test]
    fn without_normalising_keeps_the_integer_scale() {
        let f = frame(SampleLayout::Cfa(BayerPattern::Rggb), 8);
        let l = Levels::new(&f.image(), [1.0; 3], false);
        let raw = [0u16, 17, 255, 128, 1, 2, 3, 4];
        let mut out = [0f32; 8];
        l.apply_cfa_rows(&raw, 4, 0, &mut out);
        for (r, o) in raw.iter().zip(out) {
            assert_eq!((o * 255.0).round() as u16, *r);
        }
    }

    #[test]
    fn odd_width_rows() {
        let mut f = frame(SampleLayout::Cfa(BayerPattern::Rggb), 12);
        f.width = 3;
        let l = Levels::new(&f.image(), [1.0; 3], true);
        let raw = [64u16, 60, 64, 62, 66, 62];
        let mut out = [9f32; 6];
        l.apply_cfa_rows(&raw, 3, 0, &mut out);
        assert_eq!(out, [0.0; 6]);
    }
}
