//! The develop stage's last per-pixel steps, run on the demosaic's planes as each run of a row
//! comes out: the colour matrix, the tone curve, and the interleave into 8-bit RGB.
//!
//! Why here and not as passes over interleaved RGB f32: on planes the matrix is nine
//! multiplies and six adds over contiguous lanes, where interleaved pixels need shuffles
//! (1.9 ms of a 22 ms high-quality develop at 1080p went to the interleaved matrix), and the
//! f32 RGB rows are never written out. Each value is computed by the same expression as
//! [`super::color::apply_row`] and [`ToneLut::apply_row`] (they share their per-value
//! functions), so the bytes are the same.

use super::color::Mat3;
use super::demosaic::RowSink;
use super::gamma::ToneLut;

/// A [`RowSink`] writing finished RGB8 rows of `width` pixels into `out`.
pub struct Finish<'a> {
    matrix: Option<&'a Mat3>,
    tone: &'a ToneLut,
    out: &'a mut [u8],
    width: usize,
}

impl<'a> Finish<'a> {
    /// `matrix`: camera RGB to linear sRGB, `None` for the identity. `out` holds the band's
    /// rows, `width * 3` bytes each.
    pub fn new(
        matrix: Option<&'a Mat3>,
        tone: &'a ToneLut,
        out: &'a mut [u8],
        width: usize,
    ) -> Self {
        Finish {
            matrix,
            tone,
            out,
            width,
        }
    }
}

impl RowSink for Finish<'_> {
    #[inline(always)]
    fn put(&mut self, j: usize, x0: usize, [r, g, b]: [&[f32]; 3]) {
        let n = r.len();
        let (g, b) = (&g[..n], &b[..n]);
        let out = &mut self.out[(j * self.width + x0) * 3..][..n * 3];
        self.tone.apply_planes(self.matrix, [r, g, b], out);
    }

    #[inline(always)]
    fn put_split(&mut self, j: usize, x0: usize, n: usize, even: [&[f32]; 3], odd: [&[f32]; 3]) {
        let out = &mut self.out[(j * self.width + x0) * 3..][..n * 3];
        self.tone.apply_split(self.matrix, even, odd, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::BayerPattern;
    use crate::isp::color;
    use crate::isp::demosaic::{self, Cfa, Method, Scratch};

    /// Finishing the planes gives the bytes of the interleaved path (demosaic to RGB f32, the
    /// matrix in place, the curve), for every method, both curves, with and without a matrix,
    /// every CFA phase, on an odd width and a band that does not start at row 0.
    #[test]
    fn planes_give_the_bytes_of_the_interleaved_path() {
        let (w, h) = (37, 12);
        let mut seed = 5u32;
        let cfa: Vec<f32> = (0..w * h)
            .map(|_| {
                seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (seed >> 8) as f32 / (1 << 24) as f32 * 1.1 - 0.05
            })
            .collect();
        let m = [
            [1.712, -0.523, -0.189],
            [-0.211, 1.404, -0.193],
            [0.031, -0.388, 1.357],
        ];
        let (y0, y1) = (3, 11);
        for (method, pat) in Method::ALL
            .into_iter()
            .zip(BayerPattern::ALL.into_iter().cycle())
        {
            for tone in [ToneLut::srgb(), ToneLut::linear()] {
                for matrix in [None, Some(&m)] {
                    let mut scratch = Scratch::new(method, w, y1 - y0);
                    let mut rgb = vec![0f32; (y1 - y0) * w * 3];
                    demosaic::demosaic_rows(
                        method,
                        &cfa,
                        w,
                        h,
                        pat,
                        y0,
                        y1,
                        &mut rgb,
                        &mut scratch,
                    );
                    if let Some(m) = matrix {
                        color::apply_row(m, &mut rgb);
                    }
                    let mut want = vec![0u8; rgb.len()];
                    tone.apply_row(&rgb, &mut want);
                    let mut got = vec![0u8; rgb.len()];
                    let mut sink = Finish::new(matrix, &tone, &mut got, w);
                    demosaic::demosaic_rows_into(
                        method,
                        Cfa::Plane(&cfa),
                        w,
                        h,
                        pat,
                        y0,
                        y1,
                        &mut sink,
                        &mut scratch,
                    );
                    assert_eq!(got, want, "{method} {pat:?} matrix {}", matrix.is_some());
                }
            }
        }
    }
}
