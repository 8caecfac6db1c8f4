//! Reader for uncompressed DNG samples (strips or tiles, 8 to 16 bits).
//!
//! Why our own: this is the storage Raspberry Pi files use (PiDNG's packed 10/12-bit strips,
//! rpicam-still's 16-bit strips), and the two decoder crates each get one of those wrong or
//! refuse it. DNG packs samples that are not 8 or 16 bits wide MSB-first into a big-endian bit
//! stream, each row starting on a byte boundary; 16-bit samples follow the file's byte order.

use super::dng::{DngInfo, Storage};
use super::tiff::{ByteOrder, Tiff};
use crate::{Error, Result};

/// Bytes one stored row of `samples` samples takes.
pub fn row_bytes(samples: usize, bits: u8) -> usize {
    (samples * bits as usize).div_ceil(8)
}

/// Unpacks one row of `out.len()` samples from `src`.
pub fn unpack_row(src: &[u8], bits: u8, order: ByteOrder, out: &mut [u16]) {
    match bits {
        8 => {
            for (o, &b) in out.iter_mut().zip(src) {
                *o = b as u16;
            }
        }
        16 => {
            for (o, c) in out.iter_mut().zip(src.chunks_exact(2)) {
                *o = match order {
                    ByteOrder::Little => u16::from_le_bytes([c[0], c[1]]),
                    ByteOrder::Big => u16::from_be_bytes([c[0], c[1]]),
                };
            }
        }
        _ => {
            // A 32-bit accumulator always holds at least one whole sample (bits <= 15).
            let mask = (1u32 << bits) - 1;
            let mut acc: u32 = 0;
            let mut have: u32 = 0;
            let mut bytes = src.iter();
            for o in out.iter_mut() {
                while have < bits as u32 {
                    acc = (acc << 8) | *bytes.next().unwrap_or(&0) as u32;
                    have += 8;
                }
                have -= bits as u32;
                *o = ((acc >> have) & mask) as u16;
                acc &= (1u32 << have) - 1;
            }
        }
    }
}

/// Reads the active area of an uncompressed raw image. Every strip or tile is bounds-checked
/// against the file before anything is allocated, so a truncated file is an error, and the
/// output size is bounded by the file size.
pub fn read(tiff: &Tiff<'_>, info: &DngInfo) -> Result<Vec<u16>> {
    let fail = |m: String| Error::format(tiff.name, m);
    let spp = info.spp;
    let (w, h) = (info.full_width, info.full_height);
    let [top, left, bottom, right] = info.active;
    let out_w = (right - left) * spp;
    let bytes = tiff.bytes;
    let chunk = |off: u64, cnt: u64, need: usize, what: &str| -> Result<&[u8]> {
        let start = off as usize;
        if (cnt as usize) < need {
            return Err(fail(format!(
                "{what} holds {cnt} bytes but {need} are needed; the file is truncated or corrupt"
            )));
        }
        let end = start
            .checked_add(need)
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| {
                fail(format!(
                    "file is truncated: {what} needs bytes {start}..{} but the file has {} bytes",
                    start as u128 + need as u128,
                    bytes.len()
                ))
            })?;
        Ok(&bytes[start..end])
    };
    let mut out = Vec::new();
    match &info.storage {
        Storage::Strips {
            offsets,
            counts,
            rows_per_strip,
        } => {
            let rb = row_bytes(w * spp, info.bits);
            let rps = *rows_per_strip as usize;
            let mut strips = Vec::with_capacity(offsets.len());
            for (i, (&o, &c)) in offsets.iter().zip(counts).enumerate() {
                let rows = rps.min(h - i * rps);
                strips.push(chunk(o, c, rows * rb, &format!("strip {i}"))?);
            }
            out.resize(out_w * (bottom - top), 0);
            let mut row = vec![0u16; w * spp];
            for (y, dst) in (top..bottom).zip(out.chunks_exact_mut(out_w)) {
                let strip = strips[y / rps];
                let r = y % rps;
                unpack_row(
                    &strip[r * rb..(r + 1) * rb],
                    info.bits,
                    tiff.order,
                    &mut row,
                );
                dst.copy_from_slice(&row[left * spp..right * spp]);
            }
        }
        Storage::Tiles {
            tile_w,
            tile_h,
            offsets,
            counts,
        } => {
            let (tw, th) = (*tile_w as usize, *tile_h as usize);
            let rb = row_bytes(tw * spp, info.bits);
            let across = w.div_ceil(tw);
            let mut tiles = Vec::with_capacity(offsets.len());
            for (i, (&o, &c)) in offsets.iter().zip(counts).enumerate() {
                tiles.push(chunk(o, c, th * rb, &format!("tile {i}"))?);
            }
            out.resize(out_w * (bottom - top), 0);
            let mut row = vec![0u16; tw * spp];
            for (y, dst) in (top..bottom).zip(out.chunks_exact_mut(out_w)) {
                let (ty, r) = (y / th, y % th);
                for tx in left / tw..right.div_ceil(tw) {
                    let tile = tiles[ty * across + tx];
                    unpack_row(&tile[r * rb..(r + 1) * rb], info.bits, tiff.order, &mut row);
                    let x0 = (tx * tw).max(left);
                    let x1 = ((tx + 1) * tw).min(right);
                    let src = &row[(x0 - tx * tw) * spp..(x1 - tx * tw) * spp];
                    dst[(x0 - left) * spp..(x1 - left) * spp].copy_from_slice(src);
                }
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unpacks_msb_first_10_and_12_bit() {
        // 10-bit samples 0x3FF, 0x001, 0x200, 0x155 -> 40 bits, MSB first.
        let v: u64 = (0x3FF << 30) | (0x001 << 20) | (0x200 << 10) | 0x155;
        let b = v.to_be_bytes();
        let mut out = [0u16; 4];
        unpack_row(&b[3..8], 10, ByteOrder::Little, &mut out);
        assert_eq!(out, [0x3FF, 0x001, 0x200, 0x155]);
        let mut out = [0u16; 2];
        unpack_row(&[0xAB, 0xCD, 0xEF], 12, ByteOrder::Big, &mut out);
        assert_eq!(out, [0xABC, 0xDEF]);
    }

    #[test]
    fn sixteen_bit_follows_byte_order() {
        let mut out = [0u16; 1];
        unpack_row(&[0x12, 0x34], 16, ByteOrder::Little, &mut out);
        assert_eq!(out, [0x3412]);
        unpack_row(&[0x12, 0x34], 16, ByteOrder::Big, &mut out);
        assert_eq!(out, [0x1234]);
    }
}
