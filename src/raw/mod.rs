//! RAW decoding (DNG) and the DNG writer used by `synth` and the recorder.
//!
//! Decoding strategy, chosen by what the file is rather than by trial:
//! - our own TIFF/DNG reader (`tiff`, `dng`) validates every file first and supplies all
//!   metadata, so absurd sizes and truncation are refused before any decoder allocates;
//! - uncompressed strips or tiles (the Raspberry Pi paths: PiDNG's packed 10/12-bit and
//!   rpicam-still's 16-bit) are unpacked by our own reader (`unpack`), because rawloader
//!   silently mis-decodes packed PiDNG strips and rawler refuses rpicam-still's files;
//! - compressed data (lossless JPEG, lossy LinearRaw, ...) goes to rawler, then rawloader
//!   where rawler refuses; both run under `panic_guard::catch_quiet` since a corrupt bitstream
//!   can make a decoder panic (the panic's message goes into our one-line error, not to
//!   stderr), and their output size is checked against the header we validated.

pub mod dng;
pub mod tiff;
pub mod unpack;
mod walk;
pub mod writer;

pub use writer::{encode_dng, encode_dng_into, write_dng, DngWriteOptions, Margins};

use crate::frame::RawFrame;
use crate::panic_guard::catch_quiet;
use crate::{Error, Result};
use std::path::Path;

/// Decodes a DNG file into a frame cropped to its ActiveArea.
pub fn decode_file(path: &Path) -> Result<RawFrame> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode_bytes(&bytes, path)
}

/// Decodes DNG bytes; `name` is only used in messages.
pub fn decode_bytes(bytes: &[u8], name: &Path) -> Result<RawFrame> {
    let tiff = tiff::Tiff::parse(bytes, name)?;
    let info = dng::inspect(&tiff)?;
    let mut data = if info.compression == 1 {
        unpack::read(&tiff, &info)?
    } else {
        decode_compressed(&tiff, &info)?
    };
    if info.compression == 1 {
        if let Some(table) = &info.linearization {
            let last = table.len() - 1;
            for v in data.iter_mut() {
                *v = table[(*v as usize).min(last)];
            }
        }
    }
    let (w, h) = (info.width(), info.height());
    debug_assert_eq!(data.len(), w * h * info.spp);
    data.truncate(w * h * info.spp);
    Ok(RawFrame {
        width: w,
        height: h,
        layout: info.layout,
        data,
        meta: info.meta,
    })
}

/// Samples of a compressed raw image via rawler, then rawloader, cropped to the active area.
fn decode_compressed(tiff: &tiff::Tiff<'_>, info: &dng::DngInfo) -> Result<Vec<u16>> {
    let (bytes, name) = (tiff.bytes, tiff.name);
    dng::check_for_decoders(tiff)?;
    let rawler_result = catch_quiet(|| {
        let src = rawler::rawsource::RawSource::new_from_slice(bytes);
        rawler::decode(&src, &rawler::decoders::RawDecodeParams::default())
    });
    let rawler_err = match rawler_result {
        Ok(Ok(img)) => match img.data {
            rawler::RawImageData::Integer(v) => {
                return fit(v, img.width, img.height, img.cpp, name, info, "rawler")
            }
            rawler::RawImageData::Float(_) => {
                "rawler produced floating-point samples, which this build does not take".to_string()
            }
        },
        Ok(Err(e)) => e.to_string(),
        Err(panic) => format!("rawler failed on this file ({panic})"),
    };
    if !walk::rawloader_walk_is_small(bytes) {
        return Err(Error::format(
            name,
            format!(
                "cannot decode the compressed raw image (DNG compression {}): rawler: {}; \
                 rawloader: not tried, its reading of this file's directories would not end \
                 in reasonable time (pointers that repeat, or makernote/Kodak/Fuji directories)",
                info.compression,
                one_line(&rawler_err)
            ),
        ));
    }
    let loader_result = catch_quiet(|| rawloader::decode(&mut std::io::Cursor::new(bytes)));
    let loader_err = match loader_result {
        Ok(Ok(img)) => match img.data {
            rawloader::RawImageData::Integer(v) => {
                return fit(v, img.width, img.height, img.cpp, name, info, "rawloader")
            }
            rawloader::RawImageData::Float(_) => {
                "rawloader produced floating-point samples".to_string()
            }
        },
        Ok(Err(e)) => e.to_string(),
        Err(panic) => format!("rawloader failed on this file ({panic})"),
    };
    Err(Error::format(
        name,
        format!(
            "cannot decode the compressed raw image (DNG compression {}): rawler: {}; \
             rawloader: {}",
            info.compression,
            one_line(&rawler_err),
            one_line(&loader_err)
        ),
    ))
}

/// A decoder's message on one line (rawler's can span several), so that the error stays one.
fn one_line(message: &str) -> String {
    message
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

/// Checks a decoder's output against the validated header and crops it to the active area.
fn fit(
    v: Vec<u16>,
    width: usize,
    height: usize,
    cpp: usize,
    name: &Path,
    info: &dng::DngInfo,
    who: &str,
) -> Result<Vec<u16>> {
    let (aw, ah) = (info.width(), info.height());
    if cpp != info.spp || v.len() != width * height * cpp {
        return Err(Error::format(
            name,
            format!(
                "{who} returned {width}x{height}x{cpp} ({} samples) where the header says {} \
                 samples per pixel",
                v.len(),
                info.spp
            ),
        ));
    }
    if width == aw && height == ah {
        return Ok(v);
    }
    if width == info.full_width && height == info.full_height {
        let [top, left, bottom, right] = info.active;
        let mut out = Vec::with_capacity(aw * ah * cpp);
        for y in top..bottom {
            out.extend_from_slice(&v[(y * width + left) * cpp..(y * width + right) * cpp]);
        }
        return Ok(out);
    }
    Err(Error::format(
        name,
        format!(
            "{who} returned a {width}x{height} image but the header says {}x{} (active {aw}x{ah})",
            info.full_width, info.full_height
        ),
    ))
}
