//! A minimal DNG writer for CFA frames: one uncompressed strip in IFD0, little-endian.
//!
//! Why: `synth` needs DNGs whose every tag we control (bit depth, packing, black levels,
//! colour matrix, ActiveArea with an odd offset) to test the decoder and the ISP against known
//! truth. 10/12/14-bit samples are packed MSB-first per row as DNG specifies, the layout
//! PiDNG and most cameras use for uncompressed packed data.

use super::dng::*;
use crate::frame::{RawFrame, SampleLayout};
use crate::{Error, Result};
use std::path::Path;

/// Masked border written around the frame (its ActiveArea then excludes the border).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Margins {
    pub top: u32,
    pub left: u32,
    pub bottom: u32,
    pub right: u32,
    /// Sample value of the masked border (optical black usually reads near the black level).
    pub fill: u16,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct DngWriteOptions {
    /// When set, the stored image is the frame padded by these margins and ActiveArea names
    /// the frame inside it; the CFAPattern tag is written for the padded image's origin.
    pub margins: Option<Margins>,
    /// DefaultCropOrigin and DefaultCropSize (x, y, width, height) relative to the active area.
    pub default_crop: Option<[u32; 4]>,
    /// Software tag; empty writes "pinhole".
    pub software: String,
}

#[derive(Clone, Copy)]
enum Ty {
    Byte = 1,
    Ascii = 2,
    Short = 3,
    Long = 4,
    Rational = 5,
    SRational = 10,
}

struct Tag {
    tag: u16,
    ty: Ty,
    count: u32,
    data: Vec<u8>,
}

fn shorts(tag: u16, v: &[u16]) -> Tag {
    Tag {
        tag,
        ty: Ty::Short,
        count: v.len() as u32,
        data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}
fn longs(tag: u16, v: &[u32]) -> Tag {
    Tag {
        tag,
        ty: Ty::Long,
        count: v.len() as u32,
        data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}
fn bytes(tag: u16, v: &[u8]) -> Tag {
    Tag {
        tag,
        ty: Ty::Byte,
        count: v.len() as u32,
        data: v.to_vec(),
    }
}
fn ascii(tag: u16, s: &str) -> Tag {
    let mut data: Vec<u8> = s.bytes().filter(|&b| b != 0).collect();
    data.push(0);
    Tag {
        tag,
        ty: Ty::Ascii,
        count: data.len() as u32,
        data,
    }
}

fn rationals(tag: u16, v: &[f32]) -> Tag {
    let data = v
        .iter()
        .flat_map(|&x| {
            // Integers are exact; fractions keep 6 decimals below 4000, 3 above (u32 range).
            let d: u32 = if x.fract() == 0.0 {
                1
            } else if x < 4000.0 {
                1_000_000
            } else {
                1000
            };
            let n = (x.max(0.0) as f64 * d as f64).round().min(u32::MAX as f64) as u32;
            n.to_le_bytes().into_iter().chain(d.to_le_bytes())
        })
        .collect();
    Tag {
        tag,
        ty: Ty::Rational,
        count: v.len() as u32,
        data,
    }
}
fn srationals(tag: u16, v: &[f32]) -> Tag {
    let data = v
        .iter()
        .flat_map(|&x| {
            // 10^4 keeps |values| up to ~2e5 in range; matrices are O(1).
            let d = 10_000i32;
            let n = (x as f64 * d as f64)
                .round()
                .clamp(i32::MIN as f64, i32::MAX as f64) as i32;
            n.to_le_bytes().into_iter().chain(d.to_le_bytes())
        })
        .collect();
    Tag {
        tag,
        ty: Ty::SRational,
        count: v.len() as u32,
        data,
    }
}

/// Packs one row MSB-first at `bits` per sample (8 and 16 are byte/little-endian words).
pub fn pack_row(row: &[u16], bits: u8, out: &mut Vec<u8>) {
    match bits {
        8 => out.extend(row.iter().map(|&v| v as u8)),
        16 => out.extend(row.iter().flat_map(|v| v.to_le_bytes())),
        _ => {
            let mut acc: u32 = 0;
            let mut have: u32 = 0;
            for &v in row {
                acc = (acc << bits) | v as u32;
                have += bits as u32;
                while have >= 8 {
                    have -= 8;
                    out.push((acc >> have) as u8);
                }
                acc &= (1u32 << have) - 1;
            }
            if have > 0 {
                out.push((acc << (8 - have)) as u8);
            }
        }
    }
}

/// Writes `frame` (a CFA frame) as an uncompressed DNG.
pub fn write_dng(path: &Path, frame: &RawFrame, opts: &DngWriteOptions) -> Result<()> {
    let bytes = encode_dng(frame, opts).map_err(|e| match e {
        Error::Invalid(m) => Error::format(path, m),
        e => e,
    })?;
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

/// The DNG file as bytes (what `write_dng` writes).
pub fn encode_dng(frame: &RawFrame, opts: &DngWriteOptions) -> Result<Vec<u8>> {
    let SampleLayout::Cfa(pattern) = frame.layout else {
        return Err(Error::Invalid(
            "the DNG writer writes CFA (Bayer) frames only".into(),
        ));
    };
    let bits = frame.meta.bits_per_sample;
    if !(8..=16).contains(&bits) {
        return Err(Error::Invalid(format!(
            "bits_per_sample {bits} is outside 8..=16"
        )));
    }
    let (w, h) = (frame.width, frame.height);
    if w == 0 || h == 0 || (w as u64 * h as u64) > MAX_PIXELS {
        return Err(Error::Invalid(format!(
            "frame size {w}x{h} is not writable"
        )));
    }
    if frame.data.len() != w * h {
        return Err(Error::Invalid(format!(
            "frame has {} samples, expected {w}x{h}",
            frame.data.len()
        )));
    }
    let max = ((1u32 << bits) - 1) as u16;
    if let Some(v) = frame.data.iter().find(|&&v| v > max) {
        return Err(Error::Invalid(format!(
            "sample value {v} does not fit in {bits} bits"
        )));
    }
    let white = frame.meta.white_level;
    if white.iter().any(|&v| v != white[0]) {
        return Err(Error::Invalid(
            "per-position white levels differ; DNG stores one white level per sample".into(),
        ));
    }
    let m = opts.margins.unwrap_or(Margins {
        top: 0,
        left: 0,
        bottom: 0,
        right: 0,
        fill: 0,
    });
    if m.fill > max {
        return Err(Error::Invalid(format!(
            "margin fill {} does not fit in {bits} bits",
            m.fill
        )));
    }
    let fw = w + m.left as usize + m.right as usize;
    let fh = h + m.top as usize + m.bottom as usize;
    if (fw as u64 * fh as u64) > MAX_PIXELS {
        return Err(Error::Invalid(format!(
            "padded size {fw}x{fh} is too large"
        )));
    }
    // Shifting by the margin parity twice is the identity, so this is the pattern at the
    // padded image's origin.
    let stored_pattern = pattern.shifted(m.left as usize & 1, m.top as usize & 1);

    let mut image = Vec::with_capacity(super::unpack::row_bytes(fw, bits) * fh);
    let mut row = vec![m.fill; fw];
    for y in 0..fh {
        row.fill(m.fill);
        if y >= m.top as usize && y < m.top as usize + h {
            let src = &frame.data[(y - m.top as usize) * w..][..w];
            row[m.left as usize..m.left as usize + w].copy_from_slice(src);
        }
        pack_row(&row, bits, &mut image);
    }

    let meta = &frame.meta;
    let software = if opts.software.is_empty() {
        "pinhole"
    } else {
        &opts.software
    };
    let camera = if meta.camera.is_empty() {
        "pinhole synth"
    } else {
        &meta.camera
    };
    let mut tags = vec![
        longs(NEW_SUBFILE_TYPE, &[0]),
        longs(IMAGE_WIDTH, &[fw as u32]),
        longs(IMAGE_LENGTH, &[fh as u32]),
        shorts(BITS_PER_SAMPLE, &[bits as u16]),
        shorts(COMPRESSION, &[1]),
        shorts(PHOTOMETRIC, &[PHOTOMETRIC_CFA as u16]),
        ascii(MAKE, "pinhole"),
        ascii(MODEL, camera),
        longs(STRIP_OFFSETS, &[0]), // patched below
        shorts(ORIENTATION, &[1]),
        shorts(SAMPLES_PER_PIXEL, &[1]),
        longs(ROWS_PER_STRIP, &[fh as u32]),
        longs(STRIP_BYTE_COUNTS, &[image.len() as u32]),
        shorts(PLANAR_CONFIG, &[1]),
        ascii(SOFTWARE, software),
        shorts(CFA_REPEAT_DIM, &[2, 2]),
        bytes(CFA_PATTERN, &stored_pattern.tile().map(|c| c as u8)),
        bytes(DNG_VERSION, &[1, 4, 0, 0]),
        bytes(DNG_BACKWARD_VERSION, &[1, 1, 0, 0]),
        ascii(UNIQUE_CAMERA_MODEL, camera),
        bytes(CFA_PLANE_COLOR, &[0, 1, 2]),
        shorts(CFA_LAYOUT, &[1]),
        shorts(BLACK_LEVEL_REPEAT_DIM, &[2, 2]),
        rationals(BLACK_LEVEL, &meta.black_level),
        longs(WHITE_LEVEL, &[white[0].round().clamp(0.0, 65535.0) as u32]),
    ];
    if let Some(n) = meta.as_shot_neutral {
        tags.push(rationals(AS_SHOT_NEUTRAL, &n));
    }
    for (i, cm) in meta.color_matrices.iter().take(2).enumerate() {
        let flat: Vec<f32> = cm.xyz_to_camera.iter().flatten().copied().collect();
        let (mt, it) = if i == 0 {
            (COLOR_MATRIX_1, CALIBRATION_ILLUMINANT_1)
        } else {
            (COLOR_MATRIX_2, CALIBRATION_ILLUMINANT_2)
        };
        tags.push(srationals(mt, &flat));
        tags.push(shorts(it, &[cm.illuminant]));
    }
    if let Some(e) = meta.exposure_s {
        tags.push(rationals(EXPOSURE_TIME, &[e]));
    }
    if let Some(g) = meta.gain {
        tags.push(shorts(
            ISO,
            &[(g * 100.0).round().clamp(1.0, 65535.0) as u16],
        ));
    }
    if let Some([x, y, cw, ch]) = opts.default_crop {
        if cw == 0 || ch == 0 || (x + cw) as usize > w || (y + ch) as usize > h {
            return Err(Error::Invalid(format!(
                "default crop {x},{y} {cw}x{ch} does not fit the {w}x{h} frame"
            )));
        }
        tags.push(longs(DEFAULT_CROP_ORIGIN, &[x, y]));
        tags.push(longs(DEFAULT_CROP_SIZE, &[cw, ch]));
    }
    if opts.margins.is_some() {
        tags.push(longs(
            ACTIVE_AREA,
            &[m.top, m.left, m.top + h as u32, m.left + w as u32],
        ));
    }
    tags.sort_by_key(|t| t.tag);

    // Layout: header, IFD, out-of-line values, image strip (word-aligned).
    let ifd_len = 2 + tags.len() * 12 + 4;
    let mut extra_at = 8 + ifd_len;
    let mut offsets = Vec::with_capacity(tags.len());
    for t in &tags {
        if t.data.len() > 4 {
            offsets.push(extra_at as u32);
            extra_at += t.data.len().next_multiple_of(2);
        } else {
            offsets.push(0);
        }
    }
    let strip_at = extra_at.next_multiple_of(4);
    if strip_at + image.len() > u32::MAX as usize {
        return Err(Error::Invalid("DNG would exceed 4 GiB".into()));
    }
    for t in tags.iter_mut() {
        if t.tag == STRIP_OFFSETS {
            t.data = (strip_at as u32).to_le_bytes().to_vec();
        }
    }
    let mut out = Vec::with_capacity(strip_at + image.len());
    out.extend_from_slice(b"II*\0");
    out.extend_from_slice(&8u32.to_le_bytes());
    out.extend_from_slice(&(tags.len() as u16).to_le_bytes());
    for (t, &off) in tags.iter().zip(&offsets) {
        out.extend_from_slice(&t.tag.to_le_bytes());
        out.extend_from_slice(&(t.ty as u16).to_le_bytes());
        out.extend_from_slice(&t.count.to_le_bytes());
        if t.data.len() > 4 {
            out.extend_from_slice(&off.to_le_bytes());
        } else {
            let mut v = [0u8; 4];
            v[..t.data.len()].copy_from_slice(&t.data);
            out.extend_from_slice(&v);
        }
    }
    out.extend_from_slice(&0u32.to_le_bytes());
    for t in &tags {
        if t.data.len() > 4 {
            out.extend_from_slice(&t.data);
            if t.data.len() % 2 == 1 {
                out.push(0);
            }
        }
    }
    out.resize(strip_at, 0);
    out.extend_from_slice(&image);
    Ok(out)
}
