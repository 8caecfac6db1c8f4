//! `RawImage`: a RAW frame's samples wherever they are. Replay decodes DNGs into `Vec<u16>`;
//! a live camera hands over the driver's mapped buffer with its own stride and packing. The ISP
//! reads both through this one view, a row (or a sample) at a time, so no frame is copied
//! between the driver and the demosaic.

use super::{Packing, RawMeta, SampleLayout};
use crate::error::{Error, Result};

/// Where the samples are and how they are stored.
#[derive(Clone, Copy, Debug)]
pub enum Samples<'a> {
    /// Decoded samples, `stride` samples from the start of one row to the next.
    U16 { data: &'a [u16], stride: usize },
    /// A buffer as a driver fills it: `stride` bytes from one row to the next (the driver's
    /// `bytesperline`), each row's samples stored as `packing` says.
    Packed {
        data: &'a [u8],
        stride: usize,
        packing: Packing,
    },
}

/// A RAW frame to develop: size, layout, samples, metadata.
#[derive(Clone, Copy, Debug)]
pub struct RawImage<'a> {
    pub width: usize,
    pub height: usize,
    pub layout: SampleLayout,
    pub samples: Samples<'a>,
    pub meta: &'a RawMeta,
}

impl RawImage<'_> {
    /// Samples in one row (`width * samples_per_pixel`).
    pub fn row_len(&self) -> usize {
        self.width * self.layout.samples_per_pixel()
    }

    /// Refuses a view whose rows do not fit its memory, before any kernel indexes it.
    pub fn check(&self) -> Result<()> {
        let row = self.row_len();
        let (len, stride, need_row) = match self.samples {
            Samples::U16 { data, stride } => (data.len(), stride, row),
            Samples::Packed {
                data,
                stride,
                packing,
            } => {
                if self.layout.samples_per_pixel() != 1 {
                    return Err(Error::Invalid(format!(
                        "{} buffers hold one sample per pixel, not {:?} frames",
                        packing.name(),
                        self.layout
                    )));
                }
                (data.len(), stride, packing.row_bytes(row))
            }
        };
        let need = self
            .height
            .checked_sub(1)
            .and_then(|h| h.checked_mul(stride))
            .and_then(|n| n.checked_add(need_row));
        if stride < need_row || need.is_none_or(|n| n > len) {
            return Err(Error::Invalid(format!(
                "a {}x{} frame with rows {stride} apart needs {} units, the buffer has {len}",
                self.width,
                self.height,
                need.map_or_else(|| "too many".to_string(), |n| n.to_string())
            )));
        }
        Ok(())
    }

    /// Row `y`'s samples into `out` (`row_len()` of them). The view must have passed `check`.
    #[inline]
    pub fn row_into(&self, y: usize, out: &mut [u16]) {
        let n = out.len();
        match self.samples {
            Samples::U16 { data, stride } => out.copy_from_slice(&data[y * stride..y * stride + n]),
            Samples::Packed {
                data,
                stride,
                packing,
            } => packing.unpack_row(&data[y * stride..y * stride + packing.row_bytes(n)], out),
        }
    }

    /// Samples `x0..x0 + out.len()` of row `y`; `x0` must start a packing group (any multiple
    /// of 4 does).
    #[inline]
    pub fn row_part_into(&self, y: usize, x0: usize, out: &mut [u16]) {
        let n = out.len();
        match self.samples {
            Samples::U16 { data, stride } => {
                let o = y * stride + x0;
                out.copy_from_slice(&data[o..o + n])
            }
            Samples::Packed {
                data,
                stride,
                packing,
            } => {
                let o = y * stride + packing.row_bytes(x0);
                packing.unpack_row(&data[o..o + packing.row_bytes(n)], out)
            }
        }
    }

    /// Decoded rows `y0..y0 + n`, when the samples are decoded and unpadded (the fast path).
    #[inline]
    pub fn decoded_rows(&self, y0: usize, n: usize) -> Option<&[u16]> {
        match self.samples {
            Samples::U16 { data, stride } if stride == self.row_len() => {
                data.get(y0 * stride..(y0 + n) * stride)
            }
            _ => None,
        }
    }

    /// Sample `c` of pixel (x, y), for sparse statistics (white balance, noise estimates).
    #[inline]
    pub fn sample(&self, x: usize, y: usize, c: usize) -> u16 {
        let spp = self.layout.samples_per_pixel();
        match self.samples {
            Samples::U16 { data, stride } => data[y * stride + x * spp + c],
            Samples::Packed {
                data,
                stride,
                packing,
            } => packing.sample(&data[y * stride..], x * spp + c),
        }
    }
}
