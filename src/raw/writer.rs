//! A minimal DNG writer for CFA and monochrome frames: one uncompressed strip in IFD0,
//! little-endian.
//!
//! Why: `synth` needs DNGs whose every tag we control (bit depth, packing, black levels,
//! colour matrix, ActiveArea with an odd offset) to test the decoder and the ISP against known
//! truth, and the recorder (`recording::writer`) writes a live camera's frames with their
//! exposure and gain, as fast as a camera delivers them (uncompressed, packed into one reused
//! buffer). 10/12/14-bit samples are packed MSB-first per row as DNG specifies, the layout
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
    /// Make tag; empty writes "pinhole". Why not the sensor's maker: a V4L2 sensor does not say
    /// who made it, and a real maker's name makes raw developers (LibRaw) apply that maker's
    /// quirks to a file that has none of them.
    pub make: String,
    /// Model tag (the sensor's name when known); empty writes the frame's camera name.
    pub model: String,
    /// The frame's wall-clock capture time, nanoseconds since the Unix epoch (UTC): written as
    /// DateTime (IFD0) and DateTimeOriginal, SubSecTime(Original) (microseconds) and
    /// OffsetTime(Original) `+00:00` in the EXIF directory. UTC, not local time, so the file
    /// says the same instant wherever it is read and the writer needs no time-zone database.
    /// None writes no date (synth: its output must be the same bytes on every run).
    pub capture_unix_ns: Option<u64>,
    /// The driver's CLOCK_MONOTONIC capture timestamp, in XMP as `pinhole:MonotonicNs` (EXIF
    /// and DNG have no field for a monotonic clock; XMP is the standard home for a private
    /// one, and exiftool shows it as XMP-pinhole:MonotonicNs). The index has the same value.
    pub monotonic_ns: Option<u64>,
    /// The driver's frame sequence number, in XMP as `pinhole:Sequence`.
    pub sequence: Option<u64>,
}

/// ColorMatrix1 written for a CFA frame that has none: XYZ (D65) to linear sRGB, the inverse
/// of IEC 61966-2-1's sRGB-to-XYZ matrix, rows, with CalibrationIlluminant1 D65 (21). DNG
/// requires a colour matrix for a colour image. This one says "the camera's RGB is linear
/// sRGB", which is what pinhole's ISP assumes when it has no matrix (an identity
/// colour-correction), so a raw developer shows the frame as pinhole does, and a camera whose
/// primaries are near sRGB's (most webcam-class sensors after their own ISP, vivid's test
/// pattern) looks right. A real sensor's matrix belongs in `RawMeta::color_matrices`.
pub const FALLBACK_COLOR_MATRIX: [f32; 9] = [
    3.2406, -1.5372, -0.4986, //
    -0.9689, 1.8758, 0.0415, //
    0.0557, -0.2040, 1.0570,
];
/// EXIF LightSource code of D65 (CalibrationIlluminant of [`FALLBACK_COLOR_MATRIX`]).
pub const ILLUMINANT_D65: u16 = 21;

/// The XMP namespace of the per-frame fields (`pinhole:MonotonicNs`, `pinhole:Sequence`).
pub const XMP_NAMESPACE: &str = "urn:x-pinhole:recording:1.0#";

#[derive(Clone, Copy)]
enum Ty {
    Byte = 1,
    Ascii = 2,
    Short = 3,
    Long = 4,
    Rational = 5,
    Undefined = 7,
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
    rational_tag(tag, v, |x| {
        // Integers are exact; fractions keep 6 decimals below 4000, 3 above (u32 range).
        let d: u32 = if x.fract() == 0.0 {
            1
        } else if x < 4000.0 {
            1_000_000
        } else {
            1000
        };
        let n = (x.max(0.0) as f64 * d as f64).round().min(u32::MAX as f64) as u32;
        (n, d)
    })
}
/// An unsigned RATIONAL tag whose values `fraction` turns into (numerator, denominator).
fn rational_tag(tag: u16, v: &[f32], fraction: impl Fn(f32) -> (u32, u32)) -> Tag {
    let data = v
        .iter()
        .flat_map(|&x| {
            let (n, d) = fraction(x);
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
        // Whole groups that end on a byte boundary at once (the recorder's hot loop: 4 x 10
        // bits = 5 bytes, 2 x 12 = 3, 4 x 14 = 7); the generic loop does the tail.
        10 | 14 => {
            let mut groups = row.chunks_exact(4);
            let b = bits as u32;
            let n = (4 * b / 8) as usize;
            for g in &mut groups {
                let v = (g[0] as u64) << (3 * b)
                    | (g[1] as u64) << (2 * b)
                    | (g[2] as u64) << b
                    | g[3] as u64;
                out.extend_from_slice(&v.to_be_bytes()[8 - n..]);
            }
            pack_bits(groups.remainder(), bits, out);
        }
        12 => {
            let mut groups = row.chunks_exact(2);
            for g in &mut groups {
                let v = (g[0] as u32) << 12 | g[1] as u32;
                out.extend_from_slice(&v.to_be_bytes()[1..]);
            }
            pack_bits(groups.remainder(), bits, out);
        }
        _ => pack_bits(row, bits, out),
    }
}

/// The general MSB-first bit packer.
fn pack_bits(row: &[u16], bits: u8, out: &mut Vec<u8>) {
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

/// The closest fraction `n / d` to `x` with both in u32 (continued fractions), for values a
/// fixed denominator would round badly: a 10 µs exposure at 1/10⁶ keeps one digit, this keeps
/// the f32 it came from. Negative and non-finite values write 0/1.
fn best_rational(x: f64) -> (u32, u32) {
    if !(x.is_finite() && x > 0.0) {
        return (0, 1);
    }
    if x >= u32::MAX as f64 {
        return (u32::MAX, 1);
    }
    // Convergents h/k of the continued fraction of x; stop when the next would overflow or
    // the fraction is exact to f64 precision.
    let (mut h0, mut h1) = (0u64, 1u64);
    let (mut k0, mut k1) = (1u64, 0u64);
    let mut r = x;
    for _ in 0..40 {
        let a = r.floor();
        if a > u32::MAX as f64 {
            break;
        }
        let a = a as u64;
        let h2 = a.saturating_mul(h1).saturating_add(h0);
        let k2 = a.saturating_mul(k1).saturating_add(k0);
        if h2 > u32::MAX as u64 || k2 > u32::MAX as u64 {
            break;
        }
        (h0, h1, k0, k1) = (h1, h2, k1, k2);
        let f = r - a as f64;
        if f < 1e-12 || (h1 as f64 / k1 as f64 - x).abs() <= x * 1e-15 {
            break;
        }
        r = 1.0 / f;
    }
    if k1 == 0 {
        return (u32::MAX, 1);
    }
    (h1 as u32, k1 as u32)
}

fn exact_rationals(tag: u16, v: &[f32]) -> Tag {
    rational_tag(tag, v, |x| best_rational(x as f64))
}

/// EXIF's `YYYY:MM:DD HH:MM:SS` of a UTC instant, and its microseconds as the six digits of
/// SubSecTime.
fn exif_date_time(unix_ns: u64) -> (String, String) {
    let secs = unix_ns / 1_000_000_000;
    let micros = (unix_ns % 1_000_000_000) / 1000;
    let (y, mo, d) = civil_from_days((secs / 86_400) as i64);
    let s = secs % 86_400;
    (
        format!(
            "{y:04}:{mo:02}:{d:02} {:02}:{:02}:{:02}",
            s / 3600,
            s / 60 % 60,
            s % 60
        ),
        format!("{micros:06}"),
    )
}

/// The proleptic Gregorian (year, month, day) of a count of days since 1970-01-01 (Howard
/// Hinnant's `civil_from_days`: count in 400-year eras of 146097 days, with years starting in
/// March so the leap day is the last day of a year).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468; // days since 0000-03-01
    let era = z.div_euclid(146_097);
    let day_of_era = z.rem_euclid(146_097);
    let year_of_era =
        (day_of_era - day_of_era / 1460 + day_of_era / 36_524 - day_of_era / 146_096) / 365;
    let day_of_year = day_of_era - (365 * year_of_era + year_of_era / 4 - year_of_era / 100);
    let month_from_march = (5 * day_of_year + 2) / 153;
    let day = day_of_year - (153 * month_from_march + 2) / 5 + 1;
    let month = if month_from_march < 10 {
        month_from_march + 3
    } else {
        month_from_march - 9
    };
    let year = year_of_era + era * 400 + i64::from(month <= 2);
    (year, month as u32, day as u32)
}

/// A minimal XMP packet carrying the per-frame fields of [`XMP_NAMESPACE`].
fn xmp_packet(monotonic_ns: Option<u64>, sequence: Option<u64>) -> String {
    let mut attrs = String::new();
    if let Some(t) = monotonic_ns {
        attrs.push_str(&format!(" pinhole:MonotonicNs=\"{t}\""));
    }
    if let Some(q) = sequence {
        attrs.push_str(&format!(" pinhole:Sequence=\"{q}\""));
    }
    format!(
        "<?xpacket begin=\"\u{feff}\" id=\"W5M0MpCehiHzreSzNTczkc9d\"?>\n\
         <x:xmpmeta xmlns:x=\"adobe:ns:meta/\">\n\
         <rdf:RDF xmlns:rdf=\"http://www.w3.org/1999/02/22-rdf-syntax-ns#\">\n\
         <rdf:Description rdf:about=\"\" xmlns:pinhole=\"{XMP_NAMESPACE}\"{attrs}/>\n\
         </rdf:RDF>\n\
         </x:xmpmeta>\n\
         <?xpacket end=\"w\"?>"
    )
}

/// Writes `frame` (a CFA or monochrome frame) as an uncompressed DNG.
pub fn write_dng(path: &Path, frame: &RawFrame, opts: &DngWriteOptions) -> Result<()> {
    let bytes = encode_dng(frame, opts).map_err(|e| match e {
        Error::Invalid(m) => Error::format(path, m),
        e => e,
    })?;
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

/// The DNG file as bytes (what `write_dng` writes).
pub fn encode_dng(frame: &RawFrame, opts: &DngWriteOptions) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    encode_dng_into(frame, opts, &mut out)?;
    Ok(out)
}

/// As [`encode_dng`], into `out` (cleared first). The recorder keeps one `out` for a whole
/// recording, so a frame costs no allocation of its size: the samples are packed straight into
/// it after the header.
///
/// CFA frames are written with PhotometricInterpretation CFA; `SampleLayout::Mono` frames as
/// one-sample LinearRaw, without CFA tags, AsShotNeutral or colour matrices (a one-plane camera
/// has no 3x3 matrix; DNG asks for none). LinearRgb frames are refused.
///
/// A CFA frame without colour matrices gets [`FALLBACK_COLOR_MATRIX`] (DNG requires one); its
/// AsShotNeutral is written when `meta.as_shot_neutral` is set (the recorder always sets it).
///
/// Exposure time and gain, in the EXIF directory: ExposureTime (33434) as the closest u32
/// fraction; gain as ISOSpeedRatings (34855, a SHORT, so ISO = 100·gain rounded, for other
/// readers) and as EXIF ExposureIndex (41493, a RATIONAL, 100·gain unrounded, which our reader
/// prefers), so a gain of 1.234 survives the round trip. Dates and the XMP fields: see
/// [`DngWriteOptions`].
pub fn encode_dng_into(frame: &RawFrame, opts: &DngWriteOptions, out: &mut Vec<u8>) -> Result<()> {
    out.clear();
    let cfa = match frame.layout {
        SampleLayout::Cfa(p) => Some(p),
        SampleLayout::Mono => None,
        SampleLayout::LinearRgb => {
            return Err(Error::Invalid(
                "the DNG writer writes CFA (Bayer) and monochrome frames, not LinearRgb".into(),
            ))
        }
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
    let image_len = super::unpack::row_bytes(fw, bits) * fh;

    let meta = &frame.meta;
    fn or<'s>(s: &'s str, default: &'s str) -> &'s str {
        if s.is_empty() {
            default
        } else {
            s
        }
    }
    let software = or(&opts.software, "pinhole");
    let camera = or(&meta.camera, "pinhole synth");
    let make = or(&opts.make, "pinhole");
    let model = or(&opts.model, camera);
    let photometric = if cfa.is_some() {
        PHOTOMETRIC_CFA
    } else {
        PHOTOMETRIC_LINEAR_RAW
    };
    let mut tags = vec![
        longs(NEW_SUBFILE_TYPE, &[0]),
        longs(IMAGE_WIDTH, &[fw as u32]),
        longs(IMAGE_LENGTH, &[fh as u32]),
        shorts(BITS_PER_SAMPLE, &[bits as u16]),
        shorts(COMPRESSION, &[1]),
        shorts(PHOTOMETRIC, &[photometric as u16]),
        ascii(MAKE, make),
        ascii(MODEL, model),
        longs(STRIP_OFFSETS, &[0]), // patched below
        shorts(ORIENTATION, &[1]),
        shorts(SAMPLES_PER_PIXEL, &[1]),
        longs(ROWS_PER_STRIP, &[fh as u32]),
        longs(STRIP_BYTE_COUNTS, &[image_len as u32]),
        shorts(PLANAR_CONFIG, &[1]),
        ascii(SOFTWARE, software),
        bytes(DNG_VERSION, &[1, 4, 0, 0]),
        bytes(DNG_BACKWARD_VERSION, &[1, 1, 0, 0]),
        ascii(UNIQUE_CAMERA_MODEL, camera),
        shorts(BLACK_LEVEL_REPEAT_DIM, &[2, 2]),
        rationals(BLACK_LEVEL, &meta.black_level),
        longs(WHITE_LEVEL, &[white[0].round().clamp(0.0, 65535.0) as u32]),
    ];
    // EXIF's tags go in the EXIF directory (exiftool's validator, and EXIF readers, look for
    // them there); an empty one is not written.
    let mut exif: Vec<Tag> = Vec::new();
    if let Some(pattern) = cfa {
        // Shifting by the margin parity twice is the identity, so this is the pattern at the
        // padded image's origin.
        let stored = pattern.shifted(m.left as usize & 1, m.top as usize & 1);
        tags.push(shorts(CFA_REPEAT_DIM, &[2, 2]));
        tags.push(bytes(CFA_PATTERN, &stored.tile().map(|c| c as u8)));
        tags.push(bytes(CFA_PLANE_COLOR, &[0, 1, 2]));
        tags.push(shorts(CFA_LAYOUT, &[1]));
        if let Some(n) = meta.as_shot_neutral {
            tags.push(rationals(AS_SHOT_NEUTRAL, &n));
        }
        if meta.color_matrices.is_empty() {
            tags.push(srationals(COLOR_MATRIX_1, &FALLBACK_COLOR_MATRIX));
            tags.push(shorts(CALIBRATION_ILLUMINANT_1, &[ILLUMINANT_D65]));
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
    }
    if let Some(e) = meta.exposure_s.filter(|e| e.is_finite() && *e > 0.0) {
        exif.push(exact_rationals(EXPOSURE_TIME, &[e]));
    }
    if let Some(g) = meta.gain.filter(|g| g.is_finite() && *g > 0.0) {
        exif.push(shorts(
            ISO,
            &[(g * 100.0).round().clamp(1.0, 65535.0) as u16],
        ));
        exif.push(exact_rationals(EXIF_EXPOSURE_INDEX, &[g * 100.0]));
    }
    if let Some(ns) = opts.capture_unix_ns {
        let (date, micros) = exif_date_time(ns);
        tags.push(ascii(DATE_TIME, &date));
        exif.push(ascii(DATE_TIME_ORIGINAL, &date));
        for t in [SUB_SEC_TIME, SUB_SEC_TIME_ORIGINAL] {
            exif.push(ascii(t, &micros));
        }
        for t in [OFFSET_TIME, OFFSET_TIME_ORIGINAL] {
            exif.push(ascii(t, "+00:00"));
        }
    }
    if !exif.is_empty() {
        exif.push(Tag {
            tag: EXIF_VERSION,
            ty: Ty::Undefined,
            count: 4,
            data: b"0232".to_vec(),
        });
        tags.push(longs(EXIF_IFD, &[0])); // patched below
    }
    if opts.monotonic_ns.is_some() || opts.sequence.is_some() {
        tags.push(bytes(
            XMP,
            xmp_packet(opts.monotonic_ns, opts.sequence).as_bytes(),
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
    exif.sort_by_key(|t| t.tag);

    // Layout: header, IFD0, the EXIF directory, out-of-line values of both, image strip
    // (word-aligned).
    let dir_len = |n: usize| if n == 0 { 0 } else { 2 + n * 12 + 4 };
    let exif_at = 8 + dir_len(tags.len());
    let mut extra_at = exif_at + dir_len(exif.len());
    let mut offsets = Vec::with_capacity(tags.len() + exif.len());
    for t in tags.iter().chain(&exif) {
        if t.data.len() > 4 {
            offsets.push(extra_at as u32);
            extra_at += t.data.len().next_multiple_of(2);
        } else {
            offsets.push(0);
        }
    }
    let strip_at = extra_at.next_multiple_of(4);
    if strip_at + image_len > u32::MAX as usize {
        return Err(Error::Invalid("DNG would exceed 4 GiB".into()));
    }
    for t in tags.iter_mut() {
        match t.tag {
            STRIP_OFFSETS => t.data = (strip_at as u32).to_le_bytes().to_vec(),
            EXIF_IFD => t.data = (exif_at as u32).to_le_bytes().to_vec(),
            _ => {}
        }
    }
    out.reserve(strip_at + image_len);
    out.extend_from_slice(b"II*\0");
    out.extend_from_slice(&8u32.to_le_bytes());
    let (offsets0, offsets1) = offsets.split_at(tags.len());
    for (dir, offs) in [(&tags, offsets0), (&exif, offsets1)] {
        if dir.is_empty() {
            continue;
        }
        out.extend_from_slice(&(dir.len() as u16).to_le_bytes());
        for (t, &off) in dir.iter().zip(offs) {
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
        // No next directory: IFD0 is the only image, the EXIF directory never has one.
        out.extend_from_slice(&0u32.to_le_bytes());
    }
    debug_assert_eq!(out.len(), exif_at + dir_len(exif.len()));
    for t in tags.iter().chain(&exif) {
        if t.data.len() > 4 {
            out.extend_from_slice(&t.data);
            if t.data.len() % 2 == 1 {
                out.push(0);
            }
        }
    }
    out.resize(strip_at, 0);
    if opts.margins.is_none() {
        for src in frame.data.chunks_exact(w) {
            pack_row(src, bits, out);
        }
    } else {
        let mut row = vec![m.fill; fw];
        for y in 0..fh {
            row.fill(m.fill);
            if y >= m.top as usize && y < m.top as usize + h {
                let src = &frame.data[(y - m.top as usize) * w..][..w];
                row[m.left as usize..m.left as usize + w].copy_from_slice(src);
            }
            pack_row(&row, bits, out);
        }
    }
    debug_assert_eq!(out.len(), strip_at + image_len);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_packers_match_the_general_one() {
        for bits in [10u8, 12, 14] {
            for len in [0usize, 1, 2, 3, 4, 5, 7, 8, 13] {
                let row: Vec<u16> = (0..len)
                    .map(|i| (((i * 2_654_435_761) >> 5) as u32 & ((1 << bits) - 1)) as u16)
                    .collect();
                let (mut fast, mut slow) = (Vec::new(), Vec::new());
                pack_row(&row, bits, &mut fast);
                pack_bits(&row, bits, &mut slow);
                assert_eq!(fast, slow, "{bits} bits, {len} samples");
            }
        }
    }

    #[test]
    fn dates_are_utc_civil_dates() {
        for (secs, want) in [
            (0u64, "1970:01:01 00:00:00"),
            (1_709_251_198, "2024:02:29 23:59:58"),
            (951_868_800, "2000:03:01 00:00:00"),
            (946_684_799, "1999:12:31 23:59:59"),
            (4_107_585_600, "2100:03:01 12:00:00"),
        ] {
            let (date, sub) = exif_date_time(secs * 1_000_000_000 + 123_456_789);
            assert_eq!((date.as_str(), sub.as_str()), (want, "123456"), "{secs}");
        }
        assert_eq!(exif_date_time(5_000).1, "000005");
    }

    /// The fallback is the inverse of the sRGB matrix the ISP converts with, so a camera
    /// described by it develops as pinhole's ISP shows it without a matrix.
    #[test]
    fn fallback_matrix_inverts_srgb_to_xyz() {
        let m = crate::isp::color::SRGB_TO_XYZ;
        for (i, row) in FALLBACK_COLOR_MATRIX.chunks_exact(3).enumerate() {
            for j in 0..3 {
                let p: f64 = row.iter().zip(&m).map(|(&a, b)| a as f64 * b[j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((p - want).abs() < 2e-3, "[{i}][{j}] = {p}");
            }
        }
    }

    fn frame(layout: SampleLayout) -> RawFrame {
        let mut meta = crate::frame::RawMeta::new("cam", 10);
        meta.black_level = [64.0; 4];
        meta.exposure_s = Some(0.01);
        meta.gain = Some(2.5);
        RawFrame {
            width: 6,
            height: 4,
            layout,
            data: (0..24).map(|v| v * 40).collect(),
            meta,
        }
    }

    #[test]
    fn exif_tags_go_in_an_exif_directory_and_read_back() {
        use crate::raw::tiff::Tiff;
        let f = frame(SampleLayout::Cfa(crate::frame::BayerPattern::Gbrg));
        let opts = DngWriteOptions {
            make: "maker".into(),
            model: "sensor9".into(),
            capture_unix_ns: Some(1_709_251_198_123_456_789),
            monotonic_ns: Some(81_234_567_890_123),
            sequence: Some(412),
            ..DngWriteOptions::default()
        };
        let bytes = encode_dng(&f, &opts).unwrap();
        let name = Path::new("t.dng");
        let t = Tiff::parse(&bytes, name).unwrap();
        assert_eq!(t.ifds.len(), 2, "IFD0 and the EXIF directory");
        let (ifd0, exif) = (&t.ifds[0], &t.ifds[1]);
        let text = |d: &super::super::tiff::Ifd, tag| t.ascii(d.get(tag).unwrap());
        assert_eq!(text(ifd0, MAKE), "maker");
        assert_eq!(text(ifd0, MODEL), "sensor9");
        assert_eq!(text(ifd0, UNIQUE_CAMERA_MODEL), "cam");
        assert_eq!(text(ifd0, DATE_TIME), "2024:02:29 23:59:58");
        let at = t.uints(ifd0.get(EXIF_IFD).unwrap()).unwrap();
        assert_eq!(at, vec![exif.offset as u64]);
        assert_eq!(text(exif, DATE_TIME_ORIGINAL), "2024:02:29 23:59:58");
        assert_eq!(text(exif, SUB_SEC_TIME_ORIGINAL), "123456");
        assert_eq!(text(exif, OFFSET_TIME_ORIGINAL), "+00:00");
        let exposure = t.reals(exif.get(EXPOSURE_TIME).unwrap()).unwrap();
        assert_eq!(exposure.len(), 1);
        assert_eq!(exposure[0] as f32, 0.01);
        assert_eq!(t.uints(exif.get(ISO).unwrap()).unwrap(), [250]);
        for tag in [EXPOSURE_TIME, ISO, EXPOSURE_INDEX, EXIF_EXPOSURE_INDEX] {
            assert!(ifd0.get(tag).is_none(), "tag {tag} in IFD0");
        }
        let xmp = ifd0.get(XMP).unwrap();
        let xmp = String::from_utf8_lossy(&bytes[xmp.start..xmp.start + xmp.len]);
        assert!(
            xmp.contains("pinhole:MonotonicNs=\"81234567890123\"")
                && xmp.contains("pinhole:Sequence=\"412\"")
                && xmp.contains(XMP_NAMESPACE),
            "{xmp}"
        );
        // No matrix in the frame: the documented fallback, D65.
        let cm = t.reals(ifd0.get(COLOR_MATRIX_1).unwrap()).unwrap();
        assert!(cm
            .iter()
            .zip(FALLBACK_COLOR_MATRIX)
            .all(|(a, b)| (a - b as f64).abs() < 1e-4));
        assert_eq!(
            t.uints(ifd0.get(CALIBRATION_ILLUMINANT_1).unwrap())
                .unwrap(),
            [21]
        );
        let back = crate::raw::decode_bytes(&bytes, name).unwrap();
        assert_eq!(back.data, f.data);
        assert_eq!(
            (back.meta.exposure_s, back.meta.gain),
            (Some(0.01), Some(2.5))
        );
        assert_eq!(back.meta.color_matrices.len(), 1);

        // Without dates, exposure or gain (synth's deterministic minimum) there is no EXIF
        // directory; mono frames get no colour matrix.
        let mut f = frame(SampleLayout::Mono);
        (f.meta.exposure_s, f.meta.gain) = (None, None);
        let bytes = encode_dng(&f, &DngWriteOptions::default()).unwrap();
        let t = Tiff::parse(&bytes, name).unwrap();
        assert_eq!(t.ifds.len(), 1);
        for tag in [EXIF_IFD, XMP, DATE_TIME, COLOR_MATRIX_1, AS_SHOT_NEUTRAL] {
            assert!(t.ifds[0].get(tag).is_none(), "tag {tag}");
        }
    }

    #[test]
    fn best_rational_keeps_f32_values() {
        for x in [1.0f32 / 30.0, 1e-5, 0.0123, 33.3, 123.4, 1.0, 4.0e6, 0.5] {
            let (n, d) = best_rational(x as f64);
            assert_eq!((n as f64 / d as f64) as f32, x, "{x} -> {n}/{d}");
        }
        assert_eq!(best_rational(0.0), (0, 1));
        assert_eq!(best_rational(f64::NAN), (0, 1));
        assert_eq!(best_rational(0.25), (1, 4));
    }
}
