//! MJPEG webcam frames to RGB8 with `zune-jpeg`, one decoder per stream.
//!
//! Before the crate sees a frame, `scan` walks its marker segments: it needs SOI, a baseline,
//! extended or progressive Huffman SOF whose size is the stream's (checked before anything is
//! decoded or allocated from it), an SOS and, after the entropy-coded data, an EOI; bytes after
//! the EOI (UVC buffers often carry some) are cut off. zune-jpeg runs in strict mode, so a
//! frame whose data ends early or is corrupt is an error rather than a half-grey picture.
//!
//! Missing Huffman tables: UVC allows frames without a DHT segment, meaning the example tables
//! of JPEG Annex K.3. zune-jpeg fills those in only when the frame has an `AVI1` APP0 segment,
//! which not every camera sends, so a frame without DHT is decoded from a copy with
//! `DEFAULT_DHT` inserted before its SOS (in a buffer the decoder keeps, grown once).
//!
//! Allocation: zune-jpeg allocates its own per-image state (component buffers, MCU rows,
//! Huffman lookup tables) for every frame; its API has no reusable decoder. Everything else
//! writes into the caller's buffer.

use crate::error::{Error, Result};
use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;
use zune_jpeg::JpegDecoder;

/// A DHT segment with the four tables of JPEG Annex K.3 (K.3 luminance DC, K.5 luminance AC,
/// K.4 chrominance DC, K.6 chrominance AC, as classes/ids 0/0, 1/0, 0/1, 1/1).
pub const DEFAULT_DHT: [u8; 420] = default_dht();

/// Annex K.3, table K.3: code counts per length 1..=16 and symbols, luminance DC.
const DC_LUMA_BITS: [u8; 16] = [0, 1, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0];
/// Table K.4: chrominance DC.
const DC_CHROMA_BITS: [u8; 16] = [0, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0];
/// Both DC tables code the categories 0..=11.
const DC_VALUES: [u8; 12] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11];
/// Table K.5: luminance AC.
const AC_LUMA_BITS: [u8; 16] = [0, 2, 1, 3, 3, 2, 4, 3, 5, 5, 4, 4, 0, 0, 1, 0x7d];
#[rustfmt::skip]
const AC_LUMA_VALUES: [u8; 162] = [
    0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21, 0x31, 0x41, 0x06, 0x13, 0x51, 0x61, 0x07,
    0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xa1, 0x08, 0x23, 0x42, 0xb1, 0xc1, 0x15, 0x52, 0xd1, 0xf0,
    0x24, 0x33, 0x62, 0x72, 0x82, 0x09, 0x0a, 0x16, 0x17, 0x18, 0x19, 0x1a, 0x25, 0x26, 0x27, 0x28,
    0x29, 0x2a, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49,
    0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69,
    0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89,
    0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7,
    0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3, 0xc4, 0xc5,
    0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda, 0xe1, 0xe2,
    0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf1, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8,
    0xf9, 0xfa,
];
/// Table K.6: chrominance AC.
const AC_CHROMA_BITS: [u8; 16] = [0, 2, 1, 2, 4, 4, 3, 4, 7, 5, 4, 4, 0, 1, 2, 0x77];
#[rustfmt::skip]
const AC_CHROMA_VALUES: [u8; 162] = [
    0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21, 0x31, 0x06, 0x12, 0x41, 0x51, 0x07, 0x61, 0x71,
    0x13, 0x22, 0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xa1, 0xb1, 0xc1, 0x09, 0x23, 0x33, 0x52, 0xf0,
    0x15, 0x62, 0x72, 0xd1, 0x0a, 0x16, 0x24, 0x34, 0xe1, 0x25, 0xf1, 0x17, 0x18, 0x19, 0x1a, 0x26,
    0x27, 0x28, 0x29, 0x2a, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48,
    0x49, 0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68,
    0x69, 0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x82, 0x83, 0x84, 0x85, 0x86, 0x87,
    0x88, 0x89, 0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5,
    0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3,
    0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda,
    0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8,
    0xf9, 0xfa,
];

/// Lays out the DHT segment: marker, length, then per table Tc/Th, 16 counts and the symbols.
const fn default_dht() -> [u8; 420] {
    let mut s = [0u8; 420];
    s[0] = 0xFF;
    s[1] = 0xC4;
    // The length counts itself but not the marker.
    s[2] = (418u16 >> 8) as u8;
    s[3] = (418u16 & 0xFF) as u8;
    let mut at = 4;
    let tables: [(u8, &[u8; 16], &[u8]); 4] = [
        (0x00, &DC_LUMA_BITS, &DC_VALUES),
        (0x10, &AC_LUMA_BITS, &AC_LUMA_VALUES),
        (0x01, &DC_CHROMA_BITS, &DC_VALUES),
        (0x11, &AC_CHROMA_BITS, &AC_CHROMA_VALUES),
    ];
    let mut t = 0;
    while t < 4 {
        let (class_id, bits, values) = tables[t];
        s[at] = class_id;
        at += 1;
        let mut i = 0;
        while i < 16 {
            s[at] = bits[i];
            at += 1;
            i += 1;
        }
        let mut i = 0;
        while i < values.len() {
            s[at] = values[i];
            at += 1;
            i += 1;
        }
        t += 1;
    }
    assert!(at == 420, "the four tables fill the segment");
    s
}

/// What `scan` learns about a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Layout {
    width: usize,
    height: usize,
    /// Whether a DHT segment precedes the first SOS.
    has_dht: bool,
    /// Offset of the first SOS marker.
    sos: usize,
    /// Offset just past the EOI marker.
    end: usize,
}

fn bad(message: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("MJPEG frame: {message}"))
}

/// The length field of the marker segment at `at` (marker included), checked against `data`.
fn segment_len(data: &[u8], at: usize) -> Result<usize> {
    let len = match data.get(at + 2..at + 4) {
        Some(l) => usize::from(u16::from_be_bytes([l[0], l[1]])),
        None => return Err(bad("truncated in a marker segment")),
    };
    if len < 2 || at + 2 + len > data.len() {
        return Err(bad(format!(
            "marker segment at byte {at} of length {len} does not fit the frame"
        )));
    }
    Ok(len)
}

/// Walks the markers of `data`: frame size, DHT presence, where the first scan starts and
/// where the image ends. Never reads past `data`, allocates nothing.
fn scan(data: &[u8]) -> Result<Layout> {
    if data.len() < 4 || data[0] != 0xFF || data[1] != 0xD8 {
        return Err(bad("does not start with a JPEG SOI marker"));
    }
    let mut at = 2;
    let mut size = None;
    let mut has_dht = false;
    let sos = loop {
        if data.get(at) != Some(&0xFF) {
            return Err(bad(format!("no marker at byte {at} before the scan")));
        }
        // Fill bytes: any number of 0xFF may precede a marker.
        while data.get(at + 1) == Some(&0xFF) {
            at += 1;
        }
        let Some(&m) = data.get(at + 1) else {
            return Err(bad("truncated before the scan"));
        };
        match m {
            // Standalone markers carry no length.
            0x01 | 0xD0..=0xD7 => {
                at += 2;
                continue;
            }
            0xD8 | 0xD9 => return Err(bad("an SOI or EOI before any scan")),
            0xDA => break at,
            0xC4 => has_dht = true,
            0xC0..=0xC2 => {
                let len = segment_len(data, at)?;
                let f = &data[at + 4..at + 2 + len];
                if f.len() < 6 {
                    return Err(bad("SOF segment too short"));
                }
                if f[0] != 8 {
                    return Err(Error::Unsupported(format!(
                        "MJPEG frame with {}-bit samples",
                        f[0]
                    )));
                }
                let height = usize::from(u16::from_be_bytes([f[1], f[2]]));
                let width = usize::from(u16::from_be_bytes([f[3], f[4]]));
                if !matches!(f[5], 1 | 3) {
                    return Err(Error::Unsupported(format!(
                        "MJPEG frame with {} components",
                        f[5]
                    )));
                }
                size = Some((width, height));
            }
            0xC3 | 0xC5..=0xC7 | 0xC9..=0xCB | 0xCD..=0xCF => {
                return Err(Error::Unsupported(format!(
                    "MJPEG frame coded with SOF{} (lossless, hierarchical or arithmetic)",
                    m - 0xC0
                )))
            }
            _ => {}
        }
        at += 2 + segment_len(data, at)?;
    };
    let Some((width, height)) = size else {
        return Err(bad("no SOF segment before the scan"));
    };
    // Entropy-coded data: 0xFF is followed by a stuffed 0x00 or a restart marker; any other
    // marker ends the scan (EOI, or a segment between the scans of a progressive frame).
    at = sos + 2 + segment_len(data, sos)?;
    loop {
        let Some(off) = data[at..].iter().position(|&b| b == 0xFF) else {
            return Err(bad("truncated: no EOI marker"));
        };
        at += off;
        match data.get(at + 1) {
            None => return Err(bad("truncated: no EOI marker")),
            Some(0x00 | 0xD0..=0xD7) => at += 2,
            Some(0xFF) => at += 1,
            Some(0xD9) => {
                return Ok(Layout {
                    width,
                    height,
                    has_dht,
                    sos,
                    end: at + 2,
                })
            }
            Some(_) => at += 2 + segment_len(data, at)?,
        }
    }
}

/// Decodes one camera's MJPEG frames. Keep one per stream: it holds the buffer frames without
/// Huffman tables are completed in.
#[derive(Debug, Default)]
pub struct MjpegDecoder {
    with_tables: Vec<u8>,
}

impl MjpegDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Decodes the JPEG image in `data` (trailing bytes after its EOI are ignored) into `out` as
    /// packed RGB8, `width * height * 3` bytes. Greyscale frames come out with three equal
    /// channels. Errors (never panics): a size other than `width` x `height`, an `out` of
    /// another length, a frame that is not JPEG, is truncated or corrupt, or uses a coding
    /// zune-jpeg does not decode.
    pub fn decode_into(
        &mut self,
        data: &[u8],
        width: usize,
        height: usize,
        out: &mut [u8],
    ) -> Result<()> {
        let need = width.checked_mul(height).and_then(|n| n.checked_mul(3));
        if need != Some(out.len()) || width == 0 || height == 0 {
            return Err(bad(format!(
                "a {width}x{height} RGB8 image needs {} bytes, the buffer has {}",
                need.map_or_else(|| "too many".to_string(), |n| n.to_string()),
                out.len()
            )));
        }
        let layout = scan(data)?;
        if (layout.width, layout.height) != (width, height) {
            return Err(bad(format!(
                "{}x{} in a {width}x{height} stream",
                layout.width, layout.height
            )));
        }
        let jpeg = if layout.has_dht {
            &data[..layout.end]
        } else {
            self.with_tables.clear();
            self.with_tables.extend_from_slice(&data[..layout.sos]);
            self.with_tables.extend_from_slice(&DEFAULT_DHT);
            self.with_tables
                .extend_from_slice(&data[layout.sos..layout.end]);
            &self.with_tables[..]
        };
        let options = DecoderOptions::default()
            .set_max_width(width)
            .set_max_height(height)
            .set_strict_mode(true)
            .jpeg_set_out_colorspace(ColorSpace::RGB);
        let mut dec = JpegDecoder::new_with_options(ZCursor::new(jpeg), options);
        dec.decode_headers().map_err(bad)?;
        if dec.dimensions() != Some((width, height)) || dec.output_buffer_size() != Some(out.len())
        {
            return Err(bad(format!(
                "the decoder reads {:?}, {:?} bytes, for a {width}x{height} stream",
                dec.dimensions(),
                dec.output_buffer_size()
            )));
        }
        dec.decode_into(out).map_err(bad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::prng::Rng;

    /// A smooth test picture with some detail: gradients plus a diagonal wave.
    fn picture(w: usize, h: usize) -> Vec<u8> {
        let mut px = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f64 / w as f64, y as f64 / h as f64);
                let wave = ((x + y) as f64 * 0.3).sin() * 20.0;
                px.push((40.0 + 170.0 * fx + wave).clamp(0.0, 255.0) as u8);
                px.push((30.0 + 190.0 * fy - wave).clamp(0.0, 255.0) as u8);
                px.push((200.0 - 150.0 * fx * fy + wave).clamp(0.0, 255.0) as u8);
            }
        }
        px
    }

    fn psnr(a: &[u8], b: &[u8]) -> f64 {
        let mse = a
            .iter()
            .zip(b)
            .map(|(&x, &y)| (f64::from(x) - f64::from(y)).powi(2))
            .sum::<f64>()
            / a.len() as f64;
        10.0 * (255.0 * 255.0 / mse.max(1e-12)).log10()
    }

    /// The `image` crate's encoder: baseline, 4:4:4, the Annex K tables in its DHT segments.
    fn image_jpeg(px: &[u8], w: usize, h: usize, grey: bool) -> Vec<u8> {
        let mut v = Vec::new();
        let color = if grey {
            image::ExtendedColorType::L8
        } else {
            image::ExtendedColorType::Rgb8
        };
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut v, 90)
            .encode(px, w as u32, h as u32, color)
            .unwrap();
        v
    }

    /// `jpeg` without its DHT segments.
    fn strip_dht(jpeg: &[u8]) -> Vec<u8> {
        let sos = scan(jpeg).unwrap().sos;
        let mut out = jpeg[..2].to_vec();
        let mut at = 2;
        while at < sos {
            let len = segment_len(jpeg, at).unwrap();
            if jpeg[at + 1] != 0xC4 {
                out.extend_from_slice(&jpeg[at..at + 2 + len]);
            }
            at += 2 + len;
        }
        out.extend_from_slice(&jpeg[sos..]);
        assert!(!scan(&out).unwrap().has_dht);
        out
    }

    fn decode(jpeg: &[u8], w: usize, h: usize) -> Result<Vec<u8>> {
        let mut out = vec![0; w * h * 3];
        MjpegDecoder::new().decode_into(jpeg, w, h, &mut out)?;
        Ok(out)
    }

    /// A minimal baseline encoder for what `image` cannot write: 4:2:2 and 4:2:0 (luma
    /// sampled `hs` x `vs` times chroma), always the Annex K Huffman tables, one flat
    /// quantisation table. Float DCT straight from the definition (A.3.3).
    mod encoder {
        use super::super::*;

        fn zigzag() -> [usize; 64] {
            let mut order = [0; 64];
            let mut n = 0;
            for s in 0..15usize {
                let range: Vec<usize> = (0..=s).filter(|&i| i < 8 && s - i < 8).collect();
                // Even diagonals run up and right (row falls), odd ones down and left.
                let rows: Vec<usize> = if s % 2 == 0 {
                    range.iter().rev().copied().collect()
                } else {
                    range
                };
                for r in rows {
                    order[n] = r * 8 + (s - r);
                    n += 1;
                }
            }
            order
        }

        /// Code of each symbol from the count of codes per length (Annex C).
        fn codes(bits: &[u8; 16], values: &[u8]) -> [(u32, u8); 256] {
            let mut table = [(0u32, 0u8); 256];
            let (mut code, mut k) = (0u32, 0);
            for (len, &count) in bits.iter().enumerate() {
                for _ in 0..count {
                    table[usize::from(values[k])] = (code, len as u8 + 1);
                    code += 1;
                    k += 1;
                }
                code <<= 1;
            }
            table
        }

        struct Bits {
            out: Vec<u8>,
            acc: u32,
            n: u32,
        }

        impl Bits {
            fn put(&mut self, value: u32, len: u8) {
                for i in (0..u32::from(len)).rev() {
                    self.acc = self.acc << 1 | (value >> i & 1);
                    self.n += 1;
                    if self.n == 8 {
                        let b = self.acc as u8;
                        self.out.push(b);
                        if b == 0xFF {
                            self.out.push(0);
                        }
                        self.acc = 0;
                        self.n = 0;
                    }
                }
            }
            fn flush(&mut self) {
                while self.n != 0 {
                    self.put(1, 1);
                }
            }
        }

        fn category(v: i32) -> u8 {
            (32 - v.unsigned_abs().leading_zeros()) as u8
        }

        fn fdct(block: &[f64; 64]) -> [f64; 64] {
            let mut out = [0.0; 64];
            let c = |k: usize| if k == 0 { 0.5f64.sqrt() } else { 1.0 };
            for v in 0..8 {
                for u in 0..8 {
                    let mut s = 0.0;
                    for y in 0..8 {
                        for x in 0..8 {
                            s += block[y * 8 + x]
                                * (((2 * x + 1) * u) as f64 * std::f64::consts::PI / 16.0).cos()
                                * (((2 * y + 1) * v) as f64 * std::f64::consts::PI / 16.0).cos();
                        }
                    }
                    out[v * 8 + u] = 0.25 * c(u) * c(v) * s;
                }
            }
            out
        }

        /// Encodes RGB `px` (`w`, `h` multiples of the MCU) with luma sampling `hs` x `vs`.
        pub fn encode(px: &[u8], w: usize, h: usize, hs: usize, vs: usize, dht: bool) -> Vec<u8> {
            const Q: u8 = 2;
            // JFIF's full-range BT.601.
            let plane = |f: &dyn Fn(f64, f64, f64) -> f64| -> Vec<f64> {
                px.chunks_exact(3)
                    .map(|p| f(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
                    .collect()
            };
            let yp = plane(&|r, g, b| 0.299 * r + 0.587 * g + 0.114 * b);
            let cb = plane(&|r, g, b| 128.0 - 0.168736 * r - 0.331264 * g + 0.5 * b);
            let cr = plane(&|r, g, b| 128.0 + 0.5 * r - 0.418688 * g - 0.081312 * b);
            // Chroma averaged over each hs x vs cell.
            let (cw, ch) = (w / hs, h / vs);
            let sub = |p: &[f64]| -> Vec<f64> {
                let mut o = vec![0.0; cw * ch];
                for y in 0..ch {
                    for x in 0..cw {
                        let mut s = 0.0;
                        for dy in 0..vs {
                            for dx in 0..hs {
                                s += p[(y * vs + dy) * w + x * hs + dx];
                            }
                        }
                        o[y * cw + x] = s / (hs * vs) as f64;
                    }
                }
                o
            };
            let (cb, cr) = (sub(&cb), sub(&cr));

            let mut f = vec![0xFF, 0xD8];
            let segment = |f: &mut Vec<u8>, marker: u8, body: &[u8]| {
                f.extend_from_slice(&[0xFF, marker]);
                f.extend_from_slice(&((body.len() + 2) as u16).to_be_bytes());
                f.extend_from_slice(body);
            };
            let mut dqt = vec![0u8];
            dqt.extend_from_slice(&[Q; 64]);
            segment(&mut f, 0xDB, &dqt);
            let mut sof = vec![8];
            sof.extend_from_slice(&(h as u16).to_be_bytes());
            sof.extend_from_slice(&(w as u16).to_be_bytes());
            sof.extend_from_slice(&[3, 1, (hs << 4 | vs) as u8, 0, 2, 0x11, 0, 3, 0x11, 0]);
            segment(&mut f, 0xC0, &sof);
            if dht {
                f.extend_from_slice(&DEFAULT_DHT);
            }
            segment(&mut f, 0xDA, &[3, 1, 0x00, 2, 0x11, 3, 0x11, 0, 63, 0]);

            let zz = zigzag();
            let tables = [
                (
                    codes(&DC_LUMA_BITS, &DC_VALUES),
                    codes(&AC_LUMA_BITS, &AC_LUMA_VALUES),
                ),
                (
                    codes(&DC_CHROMA_BITS, &DC_VALUES),
                    codes(&AC_CHROMA_BITS, &AC_CHROMA_VALUES),
                ),
            ];
            let mut bits = Bits {
                out: Vec::new(),
                acc: 0,
                n: 0,
            };
            let mut pred = [0i32; 3];
            let mut block =
                |bits: &mut Bits, c: usize, p: &[f64], pw: usize, bx: usize, by: usize| {
                    let mut b = [0.0; 64];
                    for y in 0..8 {
                        for x in 0..8 {
                            b[y * 8 + x] = p[(by + y) * pw + bx + x] - 128.0;
                        }
                    }
                    let d = fdct(&b);
                    let q: Vec<i32> = zz
                        .iter()
                        .map(|&i| (d[i] / f64::from(Q)).round() as i32)
                        .collect();
                    let (dc, ac) = &tables[usize::from(c > 0)];
                    let diff = q[0] - pred[c];
                    pred[c] = q[0];
                    let s = category(diff);
                    let extra =
                        |v: i32, s: u8| (if v < 0 { v - 1 } else { v }) as u32 & ((1 << s) - 1);
                    bits.put(dc[usize::from(s)].0, dc[usize::from(s)].1);
                    bits.put(extra(diff, s), s);
                    let mut run = 0;
                    for &v in &q[1..] {
                        if v == 0 {
                            run += 1;
                            continue;
                        }
                        while run > 15 {
                            bits.put(ac[0xF0].0, ac[0xF0].1);
                            run -= 16;
                        }
                        let s = category(v);
                        let sym = usize::from((run << 4) as u8 | s);
                        bits.put(ac[sym].0, ac[sym].1);
                        bits.put(extra(v, s), s);
                        run = 0;
                    }
                    if run > 0 {
                        bits.put(ac[0].0, ac[0].1);
                    }
                };
            for my in 0..h / (8 * vs) {
                for mx in 0..w / (8 * hs) {
                    for dy in 0..vs {
                        for dx in 0..hs {
                            let (bx, by) = ((mx * hs + dx) * 8, (my * vs + dy) * 8);
                            block(&mut bits, 0, &yp, w, bx, by);
                        }
                    }
                    block(&mut bits, 1, &cb, cw, mx * 8, my * 8);
                    block(&mut bits, 2, &cr, cw, mx * 8, my * 8);
                }
            }
            bits.flush();
            f.extend_from_slice(&bits.out);
            f.extend_from_slice(&[0xFF, 0xD9]);
            f
        }
    }

    #[test]
    fn zune_alone_needs_the_tables() {
        // Why `DEFAULT_DHT` exists: without an AVI1 APP0 segment zune-jpeg refuses a frame
        // that has no DHT.
        let (w, h) = (32, 16);
        let bare = encoder::encode(&picture(w, h), w, h, 2, 1, false);
        assert!(JpegDecoder::new(ZCursor::new(&bare)).decode().is_err());
        decode(&bare, w, h).unwrap();
    }

    #[test]
    fn default_tables_are_the_ones_image_writes() {
        // `image` writes the Annex K tables as four DHT segments; ours is the same four in one.
        let jpeg = image_jpeg(&picture(16, 16), 16, 16, false);
        let mut payload = Vec::new();
        let mut at = 2;
        while jpeg[at + 1] != 0xDA {
            let len = segment_len(&jpeg, at).unwrap();
            if jpeg[at + 1] == 0xC4 {
                payload.extend_from_slice(&jpeg[at + 4..at + 2 + len]);
            }
            at += 2 + len;
        }
        assert_eq!(payload, DEFAULT_DHT[4..]);
        for (bits, n) in [
            (DC_LUMA_BITS, 12),
            (DC_CHROMA_BITS, 12),
            (AC_LUMA_BITS, 162),
            (AC_CHROMA_BITS, 162),
        ] {
            assert_eq!(bits.iter().map(|&b| usize::from(b)).sum::<usize>(), n);
        }
    }

    #[test]
    fn image_crate_frames_decode_with_and_without_dht() {
        for (w, h) in [(64, 48), (61, 37)] {
            let px = picture(w, h);
            let jpeg = image_jpeg(&px, w, h, false);
            let out = decode(&jpeg, w, h).unwrap();
            let p = psnr(&out, &px);
            assert!(p > 30.0, "{w}x{h}: {p:.1} dB");
            assert_eq!(decode(&strip_dht(&jpeg), w, h).unwrap(), out);
        }
    }

    #[test]
    fn subsampled_frames_decode_with_and_without_dht() {
        let (w, h) = (64, 48);
        let px = picture(w, h);
        for (hs, vs, name) in [(1, 1, "4:4:4"), (2, 1, "4:2:2"), (2, 2, "4:2:0")] {
            let jpeg = encoder::encode(&px, w, h, hs, vs, true);
            let out = decode(&jpeg, w, h).unwrap();
            let p = psnr(&out, &px);
            assert!(p > 30.0, "{name}: {p:.1} dB");
            let bare = encoder::encode(&px, w, h, hs, vs, false);
            assert!(!scan(&bare).unwrap().has_dht);
            assert_eq!(decode(&bare, w, h).unwrap(), out, "{name}");
        }
    }

    #[test]
    fn grey_frames_come_out_with_equal_channels() {
        let (w, h) = (40, 24);
        let grey: Vec<u8> = picture(w, h).chunks_exact(3).map(|p| p[1]).collect();
        let jpeg = image_jpeg(&grey, w, h, true);
        for frame in [jpeg.clone(), strip_dht(&jpeg)] {
            let out = decode(&frame, w, h).unwrap();
            assert!(out.chunks_exact(3).all(|p| p[0] == p[1] && p[1] == p[2]));
            let g: Vec<u8> = out.chunks_exact(3).map(|p| p[0]).collect();
            assert!(psnr(&g, &grey) > 30.0);
        }
    }

    #[test]
    fn trailing_bytes_after_eoi_are_ignored() {
        let (w, h) = (32, 16);
        let jpeg = encoder::encode(&picture(w, h), w, h, 2, 1, false);
        let want = decode(&jpeg, w, h).unwrap();
        for tail in [
            &[0u8; 100][..],
            &[0xFF; 7],
            &[0xFF, 0xD8, 0xFF, 0xC4, 1, 2, 3],
        ] {
            let mut padded = jpeg.clone();
            padded.extend_from_slice(tail);
            assert_eq!(decode(&padded, w, h).unwrap(), want);
        }
    }

    #[test]
    fn bad_frames_are_errors() {
        let (w, h) = (32, 16);
        let jpeg = encoder::encode(&picture(w, h), w, h, 2, 1, true);
        let mut dec = MjpegDecoder::new();
        let mut out = vec![0; w * h * 3];
        assert!(dec.decode_into(&[], w, h, &mut out).is_err());
        assert!(dec.decode_into(&[0; 4096], w, h, &mut out).is_err());
        let mut rng = Rng::new(3, 0, 0);
        for _ in 0..50 {
            let junk: Vec<u8> = (0..1000).map(|_| rng.next_u64() as u8).collect();
            assert!(dec.decode_into(&junk, w, h, &mut out).is_err());
        }
        // Every truncation, also those that keep all headers.
        for cut in 0..jpeg.len() - 1 {
            assert!(
                dec.decode_into(&jpeg[..cut], w, h, &mut out).is_err(),
                "cut {cut}"
            );
        }
        // The stream's size is not the frame's; the buffer is not the size.
        assert!(dec.decode_into(&jpeg, 16, 32, &mut out).is_err());
        assert!(dec
            .decode_into(&jpeg, 32, 8, &mut out[..32 * 8 * 3])
            .is_err());
        assert!(dec.decode_into(&jpeg, w, h, &mut out[1..]).is_err());
        assert!(dec.decode_into(&jpeg, 0, 0, &mut []).is_err());
        dec.decode_into(&jpeg, w, h, &mut out).unwrap();
    }

    #[test]
    fn absurd_sof_size_is_refused_before_decoding() {
        let (w, h) = (32, 16);
        let mut jpeg = encoder::encode(&picture(w, h), w, h, 2, 1, false);
        let sof = jpeg.windows(2).position(|m| m == [0xFF, 0xC0]).unwrap();
        jpeg[sof + 5..sof + 9].copy_from_slice(&[0xFF; 4]);
        assert_eq!(scan(&jpeg).unwrap().width, 65535);
        let t = std::time::Instant::now();
        let err = decode(&jpeg, w, h).unwrap_err();
        assert!(err.to_string().contains("65535x65535"), "{err}");
        // No size check in time, only that it did not go off decoding.
        assert!(t.elapsed().as_secs() < 5);
    }

    #[test]
    fn corrupted_frames_never_panic() {
        // Random byte changes anywhere: an error or some picture, but no panic.
        let (w, h) = (32, 16);
        let jpeg = encoder::encode(&picture(w, h), w, h, 2, 2, false);
        let mut dec = MjpegDecoder::new();
        let mut out = vec![0; w * h * 3];
        let mut rng = Rng::new(9, 0, 0);
        for _ in 0..400 {
            let mut f = jpeg.clone();
            for _ in 0..1 + rng.next_u64() % 4 {
                let i = (rng.next_u64() % f.len() as u64) as usize;
                f[i] = rng.next_u64() as u8;
            }
            let _ = dec.decode_into(&f, w, h, &mut out);
        }
    }
}
