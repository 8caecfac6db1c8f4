//! V4L2 pixel formats by their fourcc, and what pinhole makes of each: RAW samples (Bayer order,
//! bit depth, packing) for the full ISP, or a developed format for conversion only. Kept apart
//! from the device code so the table is tested without a camera or the `v4l2` feature.

use crate::frame::{BayerPattern, Packing, SampleLayout, VideoFormat};

/// What the buffers of a pixel format hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelKind {
    Raw {
        layout: SampleLayout,
        packing: Packing,
        /// Significant bits per sample.
        bits: u8,
    },
    Video(VideoFormat),
}

/// A fourcc as the four characters V4L2 names it by (`RG10`, `pRAA`, `Y10 `).
pub fn name(code: u32) -> String {
    code.to_le_bytes()
        .iter()
        .map(|&b| {
            if b.is_ascii_graphic() || b == b' ' {
                b as char
            } else {
                '?'
            }
        })
        .collect::<String>()
}

/// The code of a fourcc written as up to four characters (short names are padded with spaces,
/// as `Y10` is `Y10 `).
pub fn parse(s: &str) -> Option<u32> {
    let b = s.as_bytes();
    if b.is_empty() || b.len() > 4 || !b.iter().all(|c| c.is_ascii_graphic()) {
        return None;
    }
    let mut c = [b' '; 4];
    c[..b.len()].copy_from_slice(b);
    Some(u32::from_le_bytes(c))
}

const fn code(s: &[u8; 4]) -> u32 {
    u32::from_le_bytes(*s)
}

use BayerPattern::{Bggr, Gbrg, Grbg, Rggb};

/// Every RAW format pinhole reads: fourcc, layout, packing, bits.
const RAW: &[(u32, SampleLayout, Packing, u8)] = &[
    (code(b"BA81"), SampleLayout::Cfa(Bggr), Packing::U8, 8),
    (code(b"GBRG"), SampleLayout::Cfa(Gbrg), Packing::U8, 8),
    (code(b"GRBG"), SampleLayout::Cfa(Grbg), Packing::U8, 8),
    (code(b"RGGB"), SampleLayout::Cfa(Rggb), Packing::U8, 8),
    (code(b"BG10"), SampleLayout::Cfa(Bggr), Packing::U16Le, 10),
    (code(b"GB10"), SampleLayout::Cfa(Gbrg), Packing::U16Le, 10),
    (code(b"BA10"), SampleLayout::Cfa(Grbg), Packing::U16Le, 10),
    (code(b"RG10"), SampleLayout::Cfa(Rggb), Packing::U16Le, 10),
    (code(b"BG12"), SampleLayout::Cfa(Bggr), Packing::U16Le, 12),
    (code(b"GB12"), SampleLayout::Cfa(Gbrg), Packing::U16Le, 12),
    (code(b"BA12"), SampleLayout::Cfa(Grbg), Packing::U16Le, 12),
    (code(b"RG12"), SampleLayout::Cfa(Rggb), Packing::U16Le, 12),
    (code(b"BG14"), SampleLayout::Cfa(Bggr), Packing::U16Le, 14),
    (code(b"GB14"), SampleLayout::Cfa(Gbrg), Packing::U16Le, 14),
    (code(b"GR14"), SampleLayout::Cfa(Grbg), Packing::U16Le, 14),
    (code(b"RG14"), SampleLayout::Cfa(Rggb), Packing::U16Le, 14),
    (code(b"BYR2"), SampleLayout::Cfa(Bggr), Packing::U16Le, 16),
    (code(b"GB16"), SampleLayout::Cfa(Gbrg), Packing::U16Le, 16),
    (code(b"GR16"), SampleLayout::Cfa(Grbg), Packing::U16Le, 16),
    (code(b"RG16"), SampleLayout::Cfa(Rggb), Packing::U16Le, 16),
    (code(b"pBAA"), SampleLayout::Cfa(Bggr), Packing::Mipi10, 10),
    (code(b"pGAA"), SampleLayout::Cfa(Gbrg), Packing::Mipi10, 10),
    (code(b"pgAA"), SampleLayout::Cfa(Grbg), Packing::Mipi10, 10),
    (code(b"pRAA"), SampleLayout::Cfa(Rggb), Packing::Mipi10, 10),
    (code(b"pBCC"), SampleLayout::Cfa(Bggr), Packing::Mipi12, 12),
    (code(b"pGCC"), SampleLayout::Cfa(Gbrg), Packing::Mipi12, 12),
    (code(b"pgCC"), SampleLayout::Cfa(Grbg), Packing::Mipi12, 12),
    (code(b"pRCC"), SampleLayout::Cfa(Rggb), Packing::Mipi12, 12),
    (code(b"pBEE"), SampleLayout::Cfa(Bggr), Packing::Mipi14, 14),
    (code(b"pGEE"), SampleLayout::Cfa(Gbrg), Packing::Mipi14, 14),
    (code(b"pgEE"), SampleLayout::Cfa(Grbg), Packing::Mipi14, 14),
    (code(b"pREE"), SampleLayout::Cfa(Rggb), Packing::Mipi14, 14),
    (code(b"GREY"), SampleLayout::Mono, Packing::U8, 8),
    (code(b"Y10 "), SampleLayout::Mono, Packing::U16Le, 10),
    (code(b"Y12 "), SampleLayout::Mono, Packing::U16Le, 12),
    (code(b"Y14 "), SampleLayout::Mono, Packing::U16Le, 14),
    (code(b"Y16 "), SampleLayout::Mono, Packing::U16Le, 16),
    (code(b"Y10P"), SampleLayout::Mono, Packing::Mipi10, 10),
    (code(b"Y12P"), SampleLayout::Mono, Packing::Mipi12, 12),
    (code(b"Y14P"), SampleLayout::Mono, Packing::Mipi14, 14),
];

const VIDEO: &[(u32, VideoFormat)] = &[
    (code(b"YUYV"), VideoFormat::Yuyv),
    (code(b"UYVY"), VideoFormat::Uyvy),
    (code(b"NV12"), VideoFormat::Nv12),
    (code(b"NM12"), VideoFormat::Nv12),
    (code(b"RGB3"), VideoFormat::Rgb24),
    (code(b"MJPG"), VideoFormat::Mjpeg),
    (code(b"JPEG"), VideoFormat::Mjpeg),
];

/// What pinhole makes of a fourcc; `None` for formats it cannot read.
pub fn classify(fourcc: u32) -> Option<PixelKind> {
    if let Some(&(_, layout, packing, bits)) = RAW.iter().find(|r| r.0 == fourcc) {
        return Some(PixelKind::Raw {
            layout,
            packing,
            bits,
        });
    }
    VIDEO
        .iter()
        .find(|v| v.0 == fourcc)
        .map(|&(_, f)| PixelKind::Video(f))
}

/// Every RAW fourcc with its layout, packing and bits (the media controller maps bus codes
/// through it).
pub fn raw_formats() -> &'static [(u32, SampleLayout, Packing, u8)] {
    RAW
}

/// Whether a fourcc's second plane is in a buffer of its own (multi-planar `NV12M`).
pub fn separate_chroma_plane(fourcc: u32) -> bool {
    fourcc == code(b"NM12")
}

/// Every fourcc pinhole reads, for messages.
pub fn supported() -> Vec<String> {
    RAW.iter()
        .map(|r| r.0)
        .chain(VIDEO.iter().map(|v| v.0))
        .map(|c| name(c).trim_end().to_string())
        .collect()
}

/// Preference when the config does not name a format: RAW before developed, deeper before
/// shallower, unpacked before packed (no unpacking cost), MJPEG last (decode cost).
pub fn preference(fourcc: u32) -> Option<u32> {
    Some(match classify(fourcc)? {
        PixelKind::Raw { packing, bits, .. } => {
            1000 + u32::from(bits) * 10
                + u32::from(packing == Packing::U16Le || packing == Packing::U8)
        }
        PixelKind::Video(VideoFormat::Mjpeg) => 1,
        PixelKind::Video(_) => 500,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for s in ["RG10", "pRAA", "Y10", "GREY", "MJPG"] {
            let c = parse(s).unwrap();
            assert_eq!(name(c).trim_end(), s);
            assert!(classify(c).is_some(), "{s}");
        }
        assert_eq!(parse("Y10"), Some(code(b"Y10 ")));
        assert_eq!(parse(""), None);
        assert_eq!(parse("TOOLONG"), None);
        assert_eq!(classify(code(b"H264")), None);
    }

    #[test]
    fn every_bayer_order_and_depth_is_there() {
        for p in BayerPattern::ALL {
            for (packing, bits) in [
                (Packing::U8, 8),
                (Packing::U16Le, 10),
                (Packing::U16Le, 12),
                (Packing::U16Le, 14),
                (Packing::U16Le, 16),
                (Packing::Mipi10, 10),
                (Packing::Mipi12, 12),
                (Packing::Mipi14, 14),
            ] {
                let n = RAW
                    .iter()
                    .filter(|r| r.1 == SampleLayout::Cfa(p) && r.2 == packing && r.3 == bits)
                    .count();
                assert_eq!(n, 1, "{p} {packing:?} {bits}");
            }
        }
        // No fourcc twice.
        let mut all: Vec<u32> = RAW
            .iter()
            .map(|r| r.0)
            .chain(VIDEO.iter().map(|v| v.0))
            .collect();
        all.sort();
        all.dedup();
        assert_eq!(all.len(), RAW.len() + VIDEO.len());
    }

    #[test]
    fn raw_is_preferred_to_yuv_to_mjpeg() {
        let p = |s| preference(parse(s).unwrap()).unwrap();
        assert!(p("RG12") > p("RG10"));
        assert!(p("RG10") > p("pRAA"));
        assert!(p("BA81") > p("YUYV"));
        assert!(p("YUYV") > p("MJPG"));
    }
}
