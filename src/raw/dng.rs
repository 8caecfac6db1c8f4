//! DNG interpretation on top of the TIFF reader: which directory holds the raw image, its
//! geometry, storage and colour metadata.
//!
//! We read all metadata ourselves (not from rawler/rawloader) so that every file gets the same
//! interpretation whichever decoder ends up producing the samples, and so that the
//! per-position black level (BlackLevelRepeatDim, anchored at the ActiveArea origin) and the
//! CFA phase change of an odd ActiveArea offset are handled the one way the DNG spec says.

use super::tiff::{Ifd, Tiff};
use crate::frame::{BayerPattern, ColorMatrix, RawMeta, SampleLayout};
use crate::{Error, Result};

pub const NEW_SUBFILE_TYPE: u16 = 254;
pub const IMAGE_WIDTH: u16 = 256;
pub const IMAGE_LENGTH: u16 = 257;
pub const BITS_PER_SAMPLE: u16 = 258;
pub const COMPRESSION: u16 = 259;
pub const PHOTOMETRIC: u16 = 262;
pub const MAKE: u16 = 271;
pub const MODEL: u16 = 272;
pub const STRIP_OFFSETS: u16 = 273;
pub const ORIENTATION: u16 = 274;
pub const SAMPLES_PER_PIXEL: u16 = 277;
pub const ROWS_PER_STRIP: u16 = 278;
pub const STRIP_BYTE_COUNTS: u16 = 279;
pub const PLANAR_CONFIG: u16 = 284;
pub const SOFTWARE: u16 = 305;
pub const TILE_WIDTH: u16 = 322;
pub const TILE_LENGTH: u16 = 323;
pub const TILE_OFFSETS: u16 = 324;
pub const TILE_BYTE_COUNTS: u16 = 325;
pub const SAMPLE_FORMAT: u16 = 339;
pub const CFA_REPEAT_DIM: u16 = 33421;
pub const CFA_PATTERN: u16 = 33422;
pub const EXPOSURE_TIME: u16 = 33434;
pub const ISO: u16 = 34855;
/// TIFF/EP ExposureIndex (IFD0; EXIF keeps its own at 41493): the sensitivity used, a RATIONAL.
/// Our writer wrote this one in IFD0 until it moved its EXIF tags into an EXIF directory.
pub const EXPOSURE_INDEX: u16 = 37397;
/// EXIF's ExposureIndex (ExifIFD), where the writer now keeps 100·gain.
pub const EXIF_EXPOSURE_INDEX: u16 = 41493;
pub const DATE_TIME: u16 = 306;
pub const XMP: u16 = 700;
pub const EXIF_IFD: u16 = super::tiff::TAG_EXIF_IFD;
pub const EXIF_VERSION: u16 = 36864;
pub const DATE_TIME_ORIGINAL: u16 = 36867;
pub const OFFSET_TIME: u16 = 36880;
pub const OFFSET_TIME_ORIGINAL: u16 = 36881;
pub const SUB_SEC_TIME: u16 = 37520;
pub const SUB_SEC_TIME_ORIGINAL: u16 = 37521;
pub const DNG_VERSION: u16 = 50706;
pub const DNG_BACKWARD_VERSION: u16 = 50707;
pub const UNIQUE_CAMERA_MODEL: u16 = 50708;
pub const CFA_PLANE_COLOR: u16 = 50710;
pub const CFA_LAYOUT: u16 = 50711;
pub const LINEARIZATION_TABLE: u16 = 50712;
pub const BLACK_LEVEL_REPEAT_DIM: u16 = 50713;
pub const BLACK_LEVEL: u16 = 50714;
pub const WHITE_LEVEL: u16 = 50717;
pub const DEFAULT_CROP_ORIGIN: u16 = 50719;
pub const DEFAULT_CROP_SIZE: u16 = 50720;
pub const COLOR_MATRIX_1: u16 = 50721;
pub const COLOR_MATRIX_2: u16 = 50722;
pub const AS_SHOT_NEUTRAL: u16 = 50728;
pub const CALIBRATION_ILLUMINANT_1: u16 = 50778;
pub const CALIBRATION_ILLUMINANT_2: u16 = 50779;
pub const ACTIVE_AREA: u16 = 50829;

pub const PHOTOMETRIC_CFA: u64 = 32803;
pub const PHOTOMETRIC_LINEAR_RAW: u64 = 34892;
pub const PHOTOMETRIC_MONO: u64 = 1;

/// Refuse frames above this many pixels (a 100 MP sensor is already larger than anything this
/// daemon targets); this caps every allocation a header can ask for.
pub const MAX_PIXELS: u64 = 100_000_000;

/// How the samples of the raw directory are stored.
#[derive(Clone, Debug)]
pub enum Storage {
    Strips {
        offsets: Vec<u64>,
        counts: Vec<u64>,
        rows_per_strip: u64,
    },
    Tiles {
        tile_w: u64,
        tile_h: u64,
        offsets: Vec<u64>,
        counts: Vec<u64>,
    },
}

/// Everything about the raw image except its samples.
#[derive(Clone, Debug)]
pub struct DngInfo {
    /// Full stored image size.
    pub full_width: usize,
    pub full_height: usize,
    /// ActiveArea as (top, left, bottom, right), defaulting to the full image.
    pub active: [usize; 4],
    pub bits: u8,
    pub spp: usize,
    pub compression: u64,
    pub photometric: u64,
    /// Layout of the cropped frame (CFA phase already shifted by the ActiveArea origin).
    pub layout: SampleLayout,
    pub storage: Storage,
    pub meta: RawMeta,
    pub linearization: Option<Vec<u16>>,
}

impl DngInfo {
    pub fn width(&self) -> usize {
        self.active[3] - self.active[1]
    }
    pub fn height(&self) -> usize {
        self.active[2] - self.active[0]
    }
}

struct Ctx<'t, 'a> {
    tiff: &'t Tiff<'a>,
    raw: &'t Ifd,
    ifd0: &'t Ifd,
    /// IFD0's EXIF directory, where EXIF puts exposure time and sensitivity.
    exif: Option<&'t Ifd>,
}

impl Ctx<'_, '_> {
    fn fail(&self, m: impl Into<String>) -> Error {
        Error::format(self.tiff.name, m)
    }
    /// Raw-directory tags first, then IFD0 (DNG allows most tags in either).
    fn find(&self, tag: u16) -> Option<&super::tiff::Entry> {
        self.raw.get(tag).or_else(|| self.ifd0.get(tag))
    }
    fn uints(&self, tag: u16) -> Result<Option<Vec<u64>>> {
        self.find(tag).map(|e| self.tiff.uints(e)).transpose()
    }
    fn uint(&self, tag: u16) -> Result<Option<u64>> {
        Ok(self.uints(tag)?.and_then(|v| v.first().copied()))
    }
    fn reals(&self, tag: u16) -> Result<Option<Vec<f64>>> {
        self.find(tag).map(|e| self.tiff.reals(e)).transpose()
    }
    /// An EXIF tag: from the EXIF directory, else the raw directory or IFD0 (TIFF/EP's place,
    /// and where our writer kept ExposureTime and ISO before it wrote an EXIF directory).
    fn exif_entry(&self, tag: u16) -> Option<&super::tiff::Entry> {
        self.exif
            .and_then(|d| d.get(tag))
            .or_else(|| self.find(tag))
    }
    fn exif_reals(&self, tag: u16) -> Result<Option<Vec<f64>>> {
        self.exif_entry(tag).map(|e| self.tiff.reals(e)).transpose()
    }
    fn required(&self, tag: u16, what: &str) -> Result<u64> {
        self.uint(tag)?
            .ok_or_else(|| self.fail(format!("DNG raw image has no {what} (tag {tag})")))
    }
}

/// Finds the raw image directory and reads its metadata; refuses non-DNG TIFFs, absurd sizes
/// and storage that cannot fit in the file.
pub fn inspect(tiff: &Tiff<'_>) -> Result<DngInfo> {
    let ifd0 = tiff
        .ifds
        .first()
        .ok_or_else(|| Error::format(tiff.name, "TIFF file has no image directory"))?;
    if ifd0.get(DNG_VERSION).is_none() {
        return Err(Error::format(
            tiff.name,
            "a TIFF file but not a DNG (no DNGVersion tag); convert it to DNG first",
        ));
    }
    // The main image is the first directory with NewSubFileType 0 (absent means 0).
    let mut raw = None;
    for ifd in &tiff.ifds {
        let sub = match ifd.get(NEW_SUBFILE_TYPE) {
            Some(e) => tiff.uints(e)?.first().copied().unwrap_or(0),
            None => 0,
        };
        if sub == 0 && ifd.get(IMAGE_WIDTH).is_some() {
            raw = Some(ifd);
            break;
        }
    }
    let raw = raw.ok_or_else(|| {
        Error::format(
            tiff.name,
            "DNG has no main image directory (NewSubFileType 0); only previews were found",
        )
    })?;
    let exif_at = match ifd0.get(EXIF_IFD) {
        Some(e) => tiff.uints(e)?.first().map(|&v| v as usize),
        None => None,
    };
    let exif = exif_at.and_then(|at| tiff.ifds.iter().find(|d| d.offset == at));
    let c = Ctx {
        tiff,
        raw,
        ifd0,
        exif,
    };

    let w = c.required(IMAGE_WIDTH, "ImageWidth")?;
    let h = c.required(IMAGE_LENGTH, "ImageLength")?;
    if w == 0 || h == 0 {
        return Err(c.fail(format!("DNG raw image has zero size {w}x{h}")));
    }
    if w.saturating_mul(h) > MAX_PIXELS || w > 1 << 20 || h > 1 << 20 {
        return Err(c.fail(format!(
            "DNG raw image is {w}x{h}, above the {} MP limit; the header is corrupt or the \
             file is not a camera frame",
            MAX_PIXELS / 1_000_000
        )));
    }
    let (w, h) = (w as usize, h as usize);
    let photometric = c.required(PHOTOMETRIC, "PhotometricInterpretation")?;
    let spp = c.raw.get(SAMPLES_PER_PIXEL).map_or(Ok(1), |e| {
        tiff.uints(e).map(|v| v.first().copied().unwrap_or(1))
    })? as usize;
    let bits_v = c
        .raw
        .get(BITS_PER_SAMPLE)
        .map(|e| tiff.uints(e))
        .transpose()?
        .unwrap_or_else(|| vec![1]);
    let bits = bits_v.first().copied().unwrap_or(1);
    if bits_v.iter().any(|&b| b != bits) {
        return Err(c.fail("DNG samples have different bit depths per channel; not supported"));
    }
    let compression = c.raw.get(COMPRESSION).map_or(Ok(1), |e| {
        tiff.uints(e).map(|v| v.first().copied().unwrap_or(1))
    })?;
    if let Some(fmt) = c.raw.get(SAMPLE_FORMAT) {
        if tiff.uints(fmt)?.iter().any(|&f| f != 1) {
            return Err(Error::Unsupported(format!(
                "{}: floating-point or signed DNG samples (SampleFormat != 1); only integer \
                 RAW is handled",
                tiff.name.display()
            )));
        }
    }

    let layout = match (photometric, spp) {
        (PHOTOMETRIC_CFA, 1) => None,
        (PHOTOMETRIC_LINEAR_RAW, 3) => Some(SampleLayout::LinearRgb),
        (PHOTOMETRIC_LINEAR_RAW, 1) | (PHOTOMETRIC_MONO, 1) | (0, 1) => Some(SampleLayout::Mono),
        (p, s) => {
            return Err(Error::Unsupported(format!(
                "{}: DNG raw image with PhotometricInterpretation {p} and {s} samples per pixel; \
                 only CFA (Bayer), LinearRaw RGB and monochrome are handled",
                tiff.name.display()
            )))
        }
    };
    if !(8..=16).contains(&bits) {
        return Err(Error::Unsupported(format!(
            "{}: {bits}-bit samples; RAW frames of 8 to 16 bits are handled",
            tiff.name.display()
        )));
    }
    if spp > 1 {
        if let Some(pc) = c.uint(PLANAR_CONFIG)? {
            if pc != 1 {
                return Err(Error::Unsupported(format!(
                    "{}: planar (PlanarConfiguration {pc}) LinearRaw; only interleaved is handled",
                    tiff.name.display()
                )));
            }
        }
    }

    let active = match c.uints(ACTIVE_AREA)? {
        Some(v) if v.len() == 4 => {
            let [t, l, b, r] = [v[0], v[1], v[2], v[3]].map(|x| x as usize);
            if t >= b || l >= r || b > h || r > w {
                return Err(c.fail(format!(
                    "ActiveArea {t},{l},{b},{r} (top,left,bottom,right) does not fit the {w}x{h} \
                     image"
                )));
            }
            [t, l, b, r]
        }
        Some(v) => return Err(c.fail(format!("ActiveArea has {} values, expected 4", v.len()))),
        None => [0, 0, h, w],
    };

    let layout = match layout {
        Some(l) => l,
        None => SampleLayout::Cfa(cfa_pattern(&c)?.shifted(active[1], active[0])),
    };

    let storage = storage(&c, w, h)?;

    let camera = match c.find(UNIQUE_CAMERA_MODEL) {
        Some(e) => tiff.ascii(e),
        None => {
            let make = c.find(MAKE).map(|e| tiff.ascii(e)).unwrap_or_default();
            let model = c.find(MODEL).map(|e| tiff.ascii(e)).unwrap_or_default();
            format!("{make} {model}").trim().to_string()
        }
    };

    let linearization = match c.raw.get(LINEARIZATION_TABLE) {
        Some(e) => {
            let t = tiff.uints(e)?;
            if t.is_empty() || t.len() > 65536 {
                return Err(c.fail(format!(
                    "LinearizationTable has {} entries (1..=65536 expected)",
                    t.len()
                )));
            }
            Some(
                t.into_iter()
                    .map(|v| v.min(65535) as u16)
                    .collect::<Vec<u16>>(),
            )
        }
        None => None,
    };

    let max_code = match &linearization {
        Some(t) => t.iter().copied().max().unwrap_or(0) as f64,
        None => ((1u64 << bits) - 1) as f64,
    };
    let white_v = c.reals(WHITE_LEVEL)?.unwrap_or_else(|| vec![max_code]);
    let white_per_sample: Vec<f64> = (0..spp)
        .map(|s| {
            white_v
                .get(s)
                .or(white_v.first())
                .copied()
                .unwrap_or(max_code)
        })
        .collect();
    // Bits the sensor delivers: enough for the white level, never more than the container.
    let white_max = white_per_sample.iter().cloned().fold(0.0, f64::max);
    let sensor_bits = (1..=16u8)
        .find(|&b| ((1u64 << b) - 1) as f64 >= white_max)
        .unwrap_or(16)
        .clamp(8, bits.max(8) as u8);
    let mut meta = RawMeta::new(camera, sensor_bits);
    let (bl_rows, bl_cols) = match c.uints(BLACK_LEVEL_REPEAT_DIM)? {
        Some(v) if v.len() == 2 && v[0] >= 1 && v[1] >= 1 && v[0] <= 16 && v[1] <= 16 => {
            (v[0] as usize, v[1] as usize)
        }
        Some(v) => {
            return Err(c.fail(format!(
                "BlackLevelRepeatDim {v:?} is not two values in 1..=16"
            )))
        }
        None => (1, 1),
    };
    let black_v = c.reals(BLACK_LEVEL)?.unwrap_or_else(|| vec![0.0]);
    let black_at = |row: usize, col: usize, s: usize| -> f64 {
        let i = ((row % bl_rows) * bl_cols + (col % bl_cols)) * spp + s;
        black_v.get(i).or(black_v.first()).copied().unwrap_or(0.0)
    };
    if spp == 3 {
        for (s, &white) in white_per_sample.iter().enumerate().take(3) {
            meta.black_level[s] = black_at(0, 0, s) as f32;
            meta.white_level[s] = white as f32;
        }
        meta.black_level[3] = meta.black_level[1];
        meta.white_level[3] = meta.white_level[1];
    } else {
        for y in 0..2 {
            for x in 0..2 {
                // The repeat pattern is anchored at the ActiveArea origin, like our frame.
                meta.black_level[y * 2 + x] = black_at(y, x, 0) as f32;
                meta.white_level[y * 2 + x] = white_per_sample[0] as f32;
            }
        }
    }
    if let Some(n) = c.reals(AS_SHOT_NEUTRAL)? {
        if n.len() == 3 && n.iter().all(|v| v.is_finite() && *v > 0.0) {
            meta.as_shot_neutral = Some([n[0] as f32, n[1] as f32, n[2] as f32]);
        }
    }
    for (mtag, itag) in [
        (COLOR_MATRIX_1, CALIBRATION_ILLUMINANT_1),
        (COLOR_MATRIX_2, CALIBRATION_ILLUMINANT_2),
    ] {
        if let Some(m) = c.reals(mtag)? {
            if m.len() != 9 {
                // A 4-colour camera or a corrupt tag: neither fits our 3x3 model.
                return Err(Error::Unsupported(format!(
                    "{}: ColorMatrix (tag {mtag}) has {} values; only 3-colour cameras (9 values) \
                     are handled",
                    tiff.name.display(),
                    m.len()
                )));
            }
            let illuminant = c.uint(itag)?.unwrap_or(0).min(u16::MAX as u64) as u16;
            let mut xyz_to_camera = [[0f32; 3]; 3];
            for (i, v) in m.iter().enumerate() {
                xyz_to_camera[i / 3][i % 3] = *v as f32;
            }
            meta.color_matrices.push(ColorMatrix {
                illuminant,
                xyz_to_camera,
            });
        }
    }
    meta.exposure_s = c
        .exif_reals(EXPOSURE_TIME)?
        .and_then(|v| v.first().copied())
        .filter(|v| *v > 0.0)
        .map(|v| v as f32);
    // ExposureIndex is a fraction (our writer's exact 100·gain); ISOSpeedRatings is a SHORT.
    // EXIF's own ExposureIndex first, then TIFF/EP's (our older files).
    let exposure_index = match c.exif_reals(EXIF_EXPOSURE_INDEX)? {
        Some(v) => Some(v),
        None => c.reals(EXPOSURE_INDEX)?,
    }
    .and_then(|v| v.first().copied())
    .filter(|v| v.is_finite() && *v > 0.0)
    .map(|v| (v / 100.0) as f32);
    meta.gain = match exposure_index {
        Some(g) => Some(g),
        None => c
            .exif_entry(ISO)
            .map(|e| tiff.uints(e))
            .transpose()?
            .and_then(|v| v.first().copied())
            .filter(|v| *v > 0)
            .map(|v| v as f32 / 100.0),
    };

    Ok(DngInfo {
        full_width: w,
        full_height: h,
        active,
        bits: bits as u8,
        spp,
        compression,
        photometric,
        layout,
        storage,
        meta,
        linearization,
    })
}

fn cfa_pattern(c: &Ctx<'_, '_>) -> Result<BayerPattern> {
    let dim = c.uints(CFA_REPEAT_DIM)?.unwrap_or_else(|| vec![2, 2]);
    if dim != [2, 2] {
        return Err(Error::Unsupported(format!(
            "{}: CFA repeat pattern {dim:?}; only 2x2 Bayer patterns are handled (X-Trans and \
             others are not)",
            c.tiff.name.display()
        )));
    }
    if let Some(layout) = c.uint(CFA_LAYOUT)? {
        if layout != 1 {
            return Err(Error::Unsupported(format!(
                "{}: CFALayout {layout}; only the rectangular layout (1) is handled",
                c.tiff.name.display()
            )));
        }
    }
    let pat = c
        .uints(CFA_PATTERN)?
        .ok_or_else(|| c.fail("CFA DNG has no CFAPattern tag"))?;
    // CFAPlaneColor maps pattern values to colours; default is 0=R,1=G,2=B.
    let planes = c.uints(CFA_PLANE_COLOR)?.unwrap_or_else(|| vec![0, 1, 2]);
    let mut tile = [0u8; 4];
    for (i, t) in tile.iter_mut().enumerate() {
        let v = *pat
            .get(i)
            .ok_or_else(|| c.fail(format!("CFAPattern has {} values, expected 4", pat.len())))?;
        let colour = planes.get(v as usize).copied().unwrap_or(255);
        *t = colour.min(255) as u8;
    }
    BayerPattern::from_cfa_colors(tile).ok_or_else(|| {
        Error::Unsupported(format!(
            "{}: CFAPattern {tile:?} is not a Bayer (RGGB/BGGR/GRBG/GBRG) pattern",
            c.tiff.name.display()
        ))
    })
}

fn storage(c: &Ctx<'_, '_>, w: usize, h: usize) -> Result<Storage> {
    let raw = c.raw;
    let t = c.tiff;
    if let (Some(off), Some(cnt)) = (raw.get(TILE_OFFSETS), raw.get(TILE_BYTE_COUNTS)) {
        let tile_w = raw
            .get(TILE_WIDTH)
            .map(|e| t.uints(e))
            .transpose()?
            .and_then(|v| v.first().copied())
            .unwrap_or(0);
        let tile_h = raw
            .get(TILE_LENGTH)
            .map(|e| t.uints(e))
            .transpose()?
            .and_then(|v| v.first().copied())
            .unwrap_or(0);
        if tile_w == 0 || tile_h == 0 || tile_w > 1 << 16 || tile_h > 1 << 16 {
            return Err(c.fail(format!("DNG tile size {tile_w}x{tile_h} is invalid")));
        }
        let tiles = (w as u64).div_ceil(tile_w) * (h as u64).div_ceil(tile_h);
        let offsets = t.uints(off)?;
        let counts = t.uints(cnt)?;
        if offsets.len() as u64 != tiles || counts.len() as u64 != tiles {
            return Err(c.fail(format!(
                "DNG has {} tile offsets and {} byte counts, but {w}x{h} in {tile_w}x{tile_h} \
                 tiles needs {tiles}",
                offsets.len(),
                counts.len()
            )));
        }
        return Ok(Storage::Tiles {
            tile_w,
            tile_h,
            offsets,
            counts,
        });
    }
    let (Some(off), Some(cnt)) = (raw.get(STRIP_OFFSETS), raw.get(STRIP_BYTE_COUNTS)) else {
        return Err(c.fail("DNG raw image has neither strip nor tile offsets"));
    };
    let rows_per_strip = raw
        .get(ROWS_PER_STRIP)
        .map(|e| t.uints(e))
        .transpose()?
        .and_then(|v| v.first().copied())
        .unwrap_or(h as u64)
        .clamp(1, h as u64);
    let strips = (h as u64).div_ceil(rows_per_strip);
    let offsets = t.uints(off)?;
    let counts = t.uints(cnt)?;
    if offsets.len() as u64 != strips || counts.len() as u64 != strips {
        return Err(c.fail(format!(
            "DNG has {} strip offsets and {} byte counts, but {h} rows at {rows_per_strip} rows \
             per strip needs {strips}",
            offsets.len(),
            counts.len()
        )));
    }
    Ok(Storage::Strips {
        offsets,
        counts,
        rows_per_strip,
    })
}

/// Most samples a decoder may be asked to allocate for one image (a 100 MP frame of three
/// samples per pixel), counting the padding of partial edge tiles.
pub const MAX_DECODE_SAMPLES: u64 = 3 * MAX_PIXELS;

/// Compression codes rawler takes as the raw image's (its DNG decoder's choice of directory).
const DECODER_COMPRESSIONS: [u64; 5] = [1, 7, 8, 0x884c, 52546];
const COMPRESSION_JPEG: u64 = 7;

/// Refuses, before rawler or rawloader sees the file, what would make either allocate more than
/// the file can justify. They choose the raw directory by their own rules and size their buffers
/// from its tags (edge tiles padded to whole tiles) and, for lossless JPEG, from the frame size
/// in each tile's own SOF header, which a corrupt file can set to 65535x65535 with four
/// components (a 34 GB buffer). So every directory either decoder might pick is checked: image
/// and tile sizes within [`MAX_DECODE_SAMPLES`], every strip or tile inside the file, and each
/// JPEG tile's SOF no larger than the tile it fills.
pub fn check_for_decoders(tiff: &Tiff<'_>) -> Result<()> {
    for ifd in &tiff.ifds {
        // TIFF wants each tag once per directory. We read the first of a repeated tag and the
        // decoders the last (rawler keeps a map), so a second SamplesPerPixel passed our size
        // checks and made rawler allocate for the other value (a fuzz input asked 772 GB), and
        // a second Compression sent rawler to a directory we had not checked at all.
        let mut tags: Vec<u16> = ifd.entries.iter().map(|e| e.tag).collect();
        tags.sort_unstable();
        if let Some(t) = tags.windows(2).find(|w| w[0] == w[1]) {
            return Err(Error::format(
                tiff.name,
                format!(
                    "tag {:#06x} appears twice in one image directory; the file is corrupt",
                    t[0]
                ),
            ));
        }
        let first = |tag: u16| -> Result<Option<u64>> {
            Ok(ifd
                .get(tag)
                .map(|e| tiff.uints(e))
                .transpose()?
                .and_then(|v| v.first().copied()))
        };
        // No Compression tag means uncompressed (TIFF's default, and rawler's), which the
        // decoders would read with this directory's sizes too.
        let compression = first(COMPRESSION)?.unwrap_or(1);
        let subsampled = first(NEW_SUBFILE_TYPE)?.unwrap_or(0) & 1 != 0;
        if subsampled || !DECODER_COMPRESSIONS.contains(&compression) {
            continue;
        }
        check_directory(tiff, ifd, compression, &first)?;
    }
    Ok(())
}

fn check_directory(
    tiff: &Tiff<'_>,
    ifd: &Ifd,
    compression: u64,
    first: &dyn Fn(u16) -> Result<Option<u64>>,
) -> Result<()> {
    let fail = |m: String| Error::format(tiff.name, m);
    let w = first(IMAGE_WIDTH)?.unwrap_or(0);
    let h = first(IMAGE_LENGTH)?.unwrap_or(0);
    let spp = first(SAMPLES_PER_PIXEL)?.unwrap_or(1);
    if !(1..=4).contains(&spp) {
        return Err(fail(format!(
            "an image directory has {spp} samples per pixel (1 to 4 expected); the file is corrupt"
        )));
    }
    let too_big = |what: &str, samples: u64| {
        fail(format!(
            "an image directory's {what} needs {samples} samples, above the limit of \
             {MAX_DECODE_SAMPLES}; the header is corrupt or the file is not a camera frame"
        ))
    };
    // Tiles (or strips: full-width tiles `rows_per_strip` high) as (width, height) in pixels.
    let (chunk_w, chunk_h, offsets, counts) =
        if let (Some(o), Some(c)) = (ifd.get(TILE_OFFSETS), ifd.get(TILE_BYTE_COUNTS)) {
            let tw = first(TILE_WIDTH)?.unwrap_or(0);
            let th = first(TILE_LENGTH)?.unwrap_or(0);
            if tw == 0 || th == 0 {
                return Err(fail(format!("DNG tile size {tw}x{th} is invalid")));
            }
            (tw, th, tiff.uints(o)?, tiff.uints(c)?)
        } else if let (Some(o), Some(c)) = (ifd.get(STRIP_OFFSETS), ifd.get(STRIP_BYTE_COUNTS)) {
            let rows = first(ROWS_PER_STRIP)?.unwrap_or(h).clamp(1, h.max(1));
            (w, rows, tiff.uints(o)?, tiff.uints(c)?)
        } else {
            return Ok(());
        };
    let padded_w = w.div_ceil(chunk_w.max(1)).saturating_mul(chunk_w);
    let padded_h = h.div_ceil(chunk_h.max(1)).saturating_mul(chunk_h);
    let samples = padded_w.saturating_mul(padded_h).saturating_mul(spp);
    if samples > MAX_DECODE_SAMPLES {
        return Err(too_big(
            &format!("{w}x{h} image in {chunk_w}x{chunk_h} tiles"),
            samples,
        ));
    }
    let chunk_samples = chunk_w.saturating_mul(chunk_h).saturating_mul(spp);
    for (i, (&off, &len)) in offsets.iter().zip(&counts).enumerate() {
        let end = off.saturating_add(len);
        if end > tiff.bytes.len() as u64 {
            return Err(fail(format!(
                "file is truncated: strip or tile {i} needs bytes {off}..{end} but the file has {} \
                 bytes",
                tiff.bytes.len()
            )));
        }
        if compression == COMPRESSION_JPEG {
            let data = &tiff.bytes[off as usize..end as usize];
            for (sw, sh, comps) in jpeg_frame_sizes(data) {
                let sof = sw.saturating_mul(sh).saturating_mul(comps);
                if sof > chunk_samples.saturating_mul(2) || sh == 0 {
                    return Err(fail(format!(
                        "JPEG data of strip or tile {i} claims a {sw}x{sh} frame of {comps} \
                         components for a {chunk_w}x{chunk_h} tile of {spp} samples per pixel; \
                         the file is corrupt"
                    )));
                }
            }
        }
    }
    Ok(())
}

/// Width, height and component count of every SOF segment (any SOFn) in JPEG data that starts
/// with SOI. The decoders do not walk segment by segment: rawler and rawloader skip any bytes
/// to the next marker and take the last SOF before the scan, so a second SOF hidden after a
/// valid one (a 437-byte fuzz input claims 65284x249x2 after a 4x6x2 frame, and the decoders
/// spent 15 s on it) is found only by looking at every `FF Cn` in the data. Entropy-coded data
/// cannot hold one (an `FF` there is followed by `00` or a restart marker), so a real file's
/// only hit is its frame header.
fn jpeg_frame_sizes(d: &[u8]) -> impl Iterator<Item = (u64, u64, u64)> + '_ {
    let soi = d.starts_with(&[0xFF, 0xD8]);
    let body = if soi { &d[2..] } else { &[][..] };
    body.windows(10).filter_map(|w| {
        let sof =
            w[0] == 0xFF && matches!(w[1], 0xC0..=0xCF) && !matches!(w[1], 0xC4 | 0xC8 | 0xCC);
        sof.then(|| {
            let height = u64::from(u16::from_be_bytes([w[5], w[6]]));
            let width = u64::from(u16::from_be_bytes([w[7], w[8]]));
            (width, height, u64::from(w[9]))
        })
    })
}

#[cfg(test)]
mod tests {
    use super::jpeg_frame_sizes;

    fn sof3(height: u16, width: u16, comps: u8) -> Vec<u8> {
        let mut v = vec![0xFF, 0xC3, 0x00, 0x0E, 12];
        v.extend_from_slice(&height.to_be_bytes());
        v.extend_from_slice(&width.to_be_bytes());
        v.push(comps);
        v.extend_from_slice(&[1, 0x11, 0, 2, 0x11, 0]);
        v
    }

    #[test]
    fn every_frame_header_is_found_even_one_behind_garbage() {
        let mut d = vec![0xFF, 0xD8];
        d.extend(sof3(6, 4, 2));
        // Bytes that are no segment: a decoder that skips to the next marker reads on.
        d.extend_from_slice(&[0x0C, 0x0D, 0x0F]);
        d.extend(sof3(249, 65284, 2));
        d.extend_from_slice(&[0xFF, 0xDA, 0x00, 0x08, 1, 1, 0, 1, 0, 0]);
        let found: Vec<_> = jpeg_frame_sizes(&d).collect();
        assert_eq!(found, [(4, 6, 2), (65284, 249, 2)]);
    }

    #[test]
    fn data_without_soi_or_a_frame_header_has_none() {
        assert_eq!(jpeg_frame_sizes(&sof3(6, 4, 2)).count(), 0, "no SOI");
        // Entropy-coded data: FF is stuffed as FF 00, restarts are FF D0..D7.
        let d = [
            0xFF, 0xD8, 0x12, 0xFF, 0x00, 0x34, 0xFF, 0xD0, 0x56, 0x78, 0x9A, 0xFF, 0xD9,
        ];
        assert_eq!(jpeg_frame_sizes(&d).count(), 0);
    }
}
