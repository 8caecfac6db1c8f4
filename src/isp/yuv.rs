//! Webcam frames to RGB8: YUYV, UYVY and NV12 (Y'CbCr) and RGB24, a band of rows at a time.
//!
//! The matrix and range come from `VideoImage::encoding` (BT.601 or BT.709, limited or full
//! range). The arithmetic is integer fixed point with 16 fraction bits: each output is the
//! exact rational result rounded half up (the coefficients are rounded to 1/65536, so an
//! output is never more than one code from the real-valued equations), then clamped to 0..=255.
//! Integer only, so the bytes are the same on every machine. One pixel pair at a time (about
//! 7 ms per 1080p frame on one core): gathering blocks into planes for the vectoriser was
//! slower, as was an AVX2 build, because the 3-byte interleaved stores dominate.
//!
//! Chroma is not interpolated:
//! - 4:2:2 (YUYV, UYVY): each pixel pair uses its own Cb and Cr sample as is.
//! - 4:2:0 (NV12): each 2x2 block uses its one Cb Cr pair (nearest), so a band may start
//!   on any row and the bytes never depend on the band split.
//!
//! Sizes: YUYV, UYVY and NV12 need an even width and NV12 also an even height, as V4L2 only
//! negotiates those; odd sizes are refused by `check` rather than guessed at.

use crate::error::{Error, Result};
use crate::frame::{VideoFormat, VideoImage, YcbcrEncoding};

/// Fraction bits of the fixed-point coefficients.
const SHIFT: u32 = 16;

/// The conversion for one encoding, in 1/65536 units. With `y = Y - y_off`, `cb = Cb - 128`,
/// `cr = Cr - 128`: `R = y_mul y + r_cr cr`, `G = y_mul y - g_cb cb - g_cr cr`,
/// `B = y_mul y + b_cb cb`.
#[derive(Clone, Copy, Debug)]
struct Coefs {
    y_off: i32,
    y_mul: i32,
    r_cr: i32,
    g_cb: i32,
    g_cr: i32,
    b_cb: i32,
}

impl Coefs {
    fn new(encoding: YcbcrEncoding) -> Self {
        let (kr, kb) = match encoding {
            YcbcrEncoding::Bt601Limited | YcbcrEncoding::Bt601Full => (0.299, 0.114),
            YcbcrEncoding::Bt709Limited | YcbcrEncoding::Bt709Full => (0.2126, 0.0722),
        };
        // Limited range: Y' spans 219 codes from 16, Cb and Cr 224 codes around 128.
        let (y_off, y_scale, c_scale) = match encoding {
            YcbcrEncoding::Bt601Limited | YcbcrEncoding::Bt709Limited => {
                (16, 255.0 / 219.0, 255.0 / 224.0)
            }
            YcbcrEncoding::Bt601Full | YcbcrEncoding::Bt709Full => (0, 1.0, 1.0),
        };
        let kg = 1.0 - kr - kb;
        let fix = |v: f64| (v * f64::from(1u32 << SHIFT)).round() as i32;
        Self {
            y_off,
            y_mul: fix(y_scale),
            r_cr: fix(c_scale * 2.0 * (1.0 - kr)),
            g_cb: fix(c_scale * 2.0 * kb * (1.0 - kb) / kg),
            g_cr: fix(c_scale * 2.0 * kr * (1.0 - kr) / kg),
            b_cb: fix(c_scale * 2.0 * (1.0 - kb)),
        }
    }
}

/// Two pixels that share one Cb Cr pair, as six RGB bytes.
#[inline(always)]
fn pair(c: &Coefs, y0: u8, y1: u8, cb: u8, cr: u8, out: &mut [u8]) {
    let cb = i32::from(cb) - 128;
    let cr = i32::from(cr) - 128;
    let dr = c.r_cr * cr;
    let dg = -c.g_cb * cb - c.g_cr * cr;
    let db = c.b_cb * cb;
    let half = 1 << (SHIFT - 1);
    let l0 = (i32::from(y0) - c.y_off) * c.y_mul + half;
    let l1 = (i32::from(y1) - c.y_off) * c.y_mul + half;
    let px = |v: i32| (v >> SHIFT).clamp(0, 255) as u8;
    out[0] = px(l0 + dr);
    out[1] = px(l0 + dg);
    out[2] = px(l0 + db);
    out[3] = px(l1 + dr);
    out[4] = px(l1 + dg);
    out[5] = px(l1 + db);
}

/// One packed 4:2:2 row; `UYVY` picks the byte order (Cb Y0 Cr Y1, else Y0 Cb Y1 Cr).
#[inline(always)]
fn row_422<const UYVY: bool>(c: &Coefs, src: &[u8], out: &mut [u8]) {
    for (s, d) in src.chunks_exact(4).zip(out.chunks_exact_mut(6)) {
        if UYVY {
            pair(c, s[1], s[3], s[0], s[2], d);
        } else {
            pair(c, s[0], s[2], s[1], s[3], d);
        }
    }
}

/// One NV12 row: its Y row and the interleaved Cb Cr row its 2x2 blocks share.
#[inline(always)]
fn row_nv12(c: &Coefs, y: &[u8], uv: &[u8], out: &mut [u8]) {
    for ((l, ch), d) in y
        .chunks_exact(2)
        .zip(uv.chunks_exact(2))
        .zip(out.chunks_exact_mut(6))
    {
        pair(c, l[0], l[1], ch[0], ch[1], d);
    }
}

/// Bytes of one row of plane 0 (`None` on overflow).
fn plane0_row_bytes(format: VideoFormat, width: usize) -> Option<usize> {
    match format {
        VideoFormat::Yuyv | VideoFormat::Uyvy => width.checked_mul(2),
        VideoFormat::Nv12 => Some(width),
        VideoFormat::Rgb24 => width.checked_mul(3),
        VideoFormat::Mjpeg => Some(0),
    }
}

/// Refuses a plane that does not hold `rows` rows of `row` bytes, `stride` apart.
fn check_plane(name: &str, len: usize, stride: usize, row: usize, rows: usize) -> Result<()> {
    if stride < row {
        return Err(Error::Invalid(format!(
            "{name}: rows are {stride} bytes apart but each needs {row}"
        )));
    }
    let need = (rows - 1)
        .checked_mul(stride)
        .and_then(|n| n.checked_add(row));
    if need.is_none_or(|n| n > len) {
        return Err(Error::Invalid(format!(
            "{name}: {rows} rows of {row} bytes, {stride} apart, need {} bytes; it has {len}",
            need.map_or_else(|| "too many".to_string(), |n| n.to_string())
        )));
    }
    Ok(())
}

/// Refuses a frame whose planes do not fit its size, format and strides: a zero size, an odd
/// width for YUYV/UYVY/NV12 or an odd height for NV12, a stride shorter than a row, a plane
/// shorter than its rows. An MJPEG frame passes when it has a size and some bytes (its
/// content is `mjpeg`'s to check). Never panics.
pub fn check(img: &VideoImage) -> Result<()> {
    let (w, h) = (img.width, img.height);
    let what = format!("{:?} frame {w}x{h}", img.format);
    if w == 0 || h == 0 {
        return Err(Error::Invalid(format!("{what}: no pixels")));
    }
    let subsampled = matches!(
        img.format,
        VideoFormat::Yuyv | VideoFormat::Uyvy | VideoFormat::Nv12
    );
    if subsampled && w % 2 == 1 {
        return Err(Error::Invalid(format!(
            "{what}: chroma is shared by pixel pairs, the width must be even"
        )));
    }
    if img.format == VideoFormat::Nv12 && h % 2 == 1 {
        return Err(Error::Invalid(format!(
            "{what}: NV12 chroma covers row pairs, the height must be even"
        )));
    }
    if w.checked_mul(h).and_then(|n| n.checked_mul(3)).is_none() {
        return Err(Error::Invalid(format!("{what}: too large")));
    }
    if img.format == VideoFormat::Mjpeg {
        if img.plane0.is_empty() {
            return Err(Error::Invalid(format!("{what}: no compressed bytes")));
        }
        return Ok(());
    }
    let row = plane0_row_bytes(img.format, w).expect("w * 3 checked above");
    check_plane(
        &format!("{what}, plane 0"),
        img.plane0.len(),
        img.stride0,
        row,
        h,
    )?;
    if img.format == VideoFormat::Nv12 {
        check_plane(
            &format!("{what}, CbCr plane"),
            img.plane1.len(),
            img.stride1,
            w,
            h / 2,
        )?;
    }
    Ok(())
}

/// Converts rows `y0..y1` of `img` to packed RGB8 in `out` (`(y1 - y0) * width * 3` bytes,
/// row `y0` first). Any band split gives the same bytes as converting the whole frame at once.
///
/// Errors (before anything is written): a frame `check` refuses, `y0 > y1` or `y1 > height`,
/// an `out` of another length, or an MJPEG frame (not a row format; `mjpeg::MjpegDecoder`
/// decodes it whole). Does not allocate.
pub fn rows_to_rgb8(img: &VideoImage, y0: usize, y1: usize, out: &mut [u8]) -> Result<()> {
    check(img)?;
    if y0 > y1 || y1 > img.height {
        return Err(Error::Invalid(format!(
            "rows {y0}..{y1} of a frame {} high",
            img.height
        )));
    }
    let out_row = img.width * 3;
    if out.len() != (y1 - y0) * out_row {
        return Err(Error::Invalid(format!(
            "rows {y0}..{y1} of width {} need {} output bytes, the buffer has {}",
            img.width,
            (y1 - y0) * out_row,
            out.len()
        )));
    }
    if img.format == VideoFormat::Mjpeg {
        return Err(Error::Unsupported(
            "MJPEG frames are decoded whole by isp::mjpeg, not converted by rows".into(),
        ));
    }
    let c = Coefs::new(img.encoding);
    convert_rows(&c, img, y0, out);
    Ok(())
}

/// The row loop; `img` passed `check`, `out` holds whole rows from `y0` on.
#[inline(always)]
fn convert_rows(c: &Coefs, img: &VideoImage, y0: usize, out: &mut [u8]) {
    let w = img.width;
    let row0 = plane0_row_bytes(img.format, w).expect("checked");
    for (i, d) in out.chunks_exact_mut(w * 3).enumerate() {
        let y = y0 + i;
        let src = &img.plane0[y * img.stride0..y * img.stride0 + row0];
        match img.format {
            VideoFormat::Yuyv => row_422::<false>(c, src, d),
            VideoFormat::Uyvy => row_422::<true>(c, src, d),
            VideoFormat::Nv12 => {
                let o = y / 2 * img.stride1;
                row_nv12(c, src, &img.plane1[o..o + w], d);
            }
            VideoFormat::Rgb24 => d.copy_from_slice(src),
            VideoFormat::Mjpeg => {} // refused before the row loop
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::prng::Rng;

    const ALL_ENCODINGS: [YcbcrEncoding; 4] = [
        YcbcrEncoding::Bt601Limited,
        YcbcrEncoding::Bt601Full,
        YcbcrEncoding::Bt709Limited,
        YcbcrEncoding::Bt709Full,
    ];

    /// The textbook equations in floating point: normalise the codes to E'Y in [0, 1] and
    /// E'Cb, E'Cr in [-0.5, 0.5], then E'R = E'Y + 2 (1 - Kr) E'Cr,
    /// E'B = E'Y + 2 (1 - Kb) E'Cb, E'G = (E'Y - Kr E'R - Kb E'B) / Kg.
    fn reference(enc: YcbcrEncoding, y: u8, cb: u8, cr: u8) -> [u8; 3] {
        let (kr, kb) = match enc {
            YcbcrEncoding::Bt601Limited | YcbcrEncoding::Bt601Full => (0.299, 0.114),
            _ => (0.2126, 0.0722),
        };
        let limited = matches!(
            enc,
            YcbcrEncoding::Bt601Limited | YcbcrEncoding::Bt709Limited
        );
        let (ey, ecb, ecr) = if limited {
            (
                (f64::from(y) - 16.0) / 219.0,
                (f64::from(cb) - 128.0) / 224.0,
                (f64::from(cr) - 128.0) / 224.0,
            )
        } else {
            (
                f64::from(y) / 255.0,
                (f64::from(cb) - 128.0) / 255.0,
                (f64::from(cr) - 128.0) / 255.0,
            )
        };
        let r = ey + 2.0 * (1.0 - kr) * ecr;
        let b = ey + 2.0 * (1.0 - kb) * ecb;
        let g = (ey - kr * r - kb * b) / (1.0 - kr - kb);
        [r, g, b].map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
    }

    /// A random frame's planes with `pad` bytes after every row.
    struct Frame {
        format: VideoFormat,
        w: usize,
        h: usize,
        p0: Vec<u8>,
        s0: usize,
        p1: Vec<u8>,
        s1: usize,
    }

    impl Frame {
        fn random(format: VideoFormat, w: usize, h: usize, pad: usize, seed: u64) -> Self {
            let mut rng = Rng::new(seed, w as u64, h as u64);
            let mut bytes =
                |n: usize| -> Vec<u8> { (0..n).map(|_| rng.next_u64() as u8).collect() };
            let bpp = match format {
                VideoFormat::Yuyv | VideoFormat::Uyvy => 2,
                VideoFormat::Rgb24 => 3,
                _ => 1,
            };
            let s0 = w * bpp + pad;
            let p0 = bytes(s0 * h);
            let (s1, p1) = if format == VideoFormat::Nv12 {
                (w + pad, bytes((w + pad) * h / 2))
            } else {
                (0, Vec::new())
            };
            Self {
                format,
                w,
                h,
                p0,
                s0,
                p1,
                s1,
            }
        }

        fn image(&self, encoding: YcbcrEncoding) -> VideoImage<'_> {
            VideoImage {
                format: self.format,
                width: self.w,
                height: self.h,
                plane0: &self.p0,
                stride0: self.s0,
                plane1: &self.p1,
                stride1: self.s1,
                encoding,
            }
        }

        /// (Y, Cb, Cr) of pixel (x, y), read straight from the format's definition.
        fn ycbcr(&self, x: usize, y: usize) -> (u8, u8, u8) {
            let row = &self.p0[y * self.s0..];
            let pair = || &row[x / 2 * 4..x / 2 * 4 + 4];
            match self.format {
                VideoFormat::Yuyv => {
                    let p = pair();
                    (p[x % 2 * 2], p[1], p[3])
                }
                VideoFormat::Uyvy => {
                    let p = pair();
                    (p[1 + x % 2 * 2], p[0], p[2])
                }
                VideoFormat::Nv12 => {
                    let c = &self.p1[y / 2 * self.s1 + x / 2 * 2..];
                    (row[x], c[0], c[1])
                }
                _ => unreachable!(),
            }
        }

        fn convert(&self, enc: YcbcrEncoding) -> Vec<u8> {
            let mut out = vec![0; self.w * self.h * 3];
            rows_to_rgb8(&self.image(enc), 0, self.h, &mut out).unwrap();
            out
        }
    }

    #[test]
    fn matches_float_reference_within_one_code() {
        for format in [VideoFormat::Yuyv, VideoFormat::Uyvy, VideoFormat::Nv12] {
            for (i, enc) in ALL_ENCODINGS.into_iter().enumerate() {
                // Odd padding so rows start at every alignment.
                let f = Frame::random(format, 66, 20, 3 + i, 11);
                let out = f.convert(enc);
                let mut worst = 0;
                for y in 0..f.h {
                    for x in 0..f.w {
                        let (l, cb, cr) = f.ycbcr(x, y);
                        let want = reference(enc, l, cb, cr);
                        let got = &out[(y * f.w + x) * 3..][..3];
                        for c in 0..3 {
                            worst = worst.max(got[c].abs_diff(want[c]));
                        }
                    }
                }
                assert!(worst <= 1, "{format:?} {enc:?}: off by {worst}");
            }
        }
    }

    #[test]
    fn every_code_triple_sample_within_one() {
        // A dense sweep of the code space (every 3rd Y, Cb, Cr) through one YUYV pixel pair.
        for enc in ALL_ENCODINGS {
            let c = Coefs::new(enc);
            let mut out = [0u8; 6];
            for l in (0..=255u8).step_by(3) {
                for cb in (0..=255u8).step_by(3) {
                    for cr in (0..=255u8).step_by(3) {
                        pair(&c, l, 255 - l, cb, cr, &mut out);
                        let a = reference(enc, l, cb, cr);
                        let b = reference(enc, 255 - l, cb, cr);
                        for k in 0..3 {
                            assert!(out[k].abs_diff(a[k]) <= 1, "{enc:?} {l} {cb} {cr}");
                            assert!(out[3 + k].abs_diff(b[k]) <= 1, "{enc:?} {l} {cb} {cr}");
                        }
                    }
                }
            }
        }
    }

    fn yuyv_pixel(enc: YcbcrEncoding, l: u8, cb: u8, cr: u8) -> [u8; 3] {
        let src = [l, cb, l, cr];
        let img = VideoImage {
            format: VideoFormat::Yuyv,
            width: 2,
            height: 1,
            plane0: &src,
            stride0: 4,
            plane1: &[],
            stride1: 0,
            encoding: enc,
        };
        let mut out = [0u8; 6];
        rows_to_rgb8(&img, 0, 1, &mut out).unwrap();
        assert_eq!(out[..3], out[3..]);
        [out[0], out[1], out[2]]
    }

    #[test]
    fn known_points() {
        for enc in [YcbcrEncoding::Bt601Limited, YcbcrEncoding::Bt709Limited] {
            assert_eq!(yuyv_pixel(enc, 16, 128, 128), [0, 0, 0]);
            assert_eq!(yuyv_pixel(enc, 235, 128, 128), [255, 255, 255]);
            // Below black and above white clamp.
            assert_eq!(yuyv_pixel(enc, 0, 128, 128), [0, 0, 0]);
            assert_eq!(yuyv_pixel(enc, 255, 128, 128), [255, 255, 255]);
        }
        for enc in [YcbcrEncoding::Bt601Full, YcbcrEncoding::Bt709Full] {
            assert_eq!(yuyv_pixel(enc, 0, 128, 128), [0, 0, 0]);
            assert_eq!(yuyv_pixel(enc, 255, 128, 128), [255, 255, 255]);
            assert_eq!(yuyv_pixel(enc, 100, 128, 128), [100, 100, 100]);
        }
    }

    #[test]
    fn colour_bars_75_percent() {
        // 75% bars as 8-bit limited-range codes (white, yellow, cyan, green, magenta, red,
        // blue, black) and the 0/191 pattern they stand for. The codes are rounded to whole
        // numbers, so the exact results are up to 1.2 from 191 and 0 (e.g. BT.601 yellow's R
        // is 192.3): one code of tolerance.
        let on = |r: u8, g: u8, b: u8| [r, g, b].map(|v| v * 191);
        let want = [
            on(1, 1, 1),
            on(1, 1, 0),
            on(0, 1, 1),
            on(0, 1, 0),
            on(1, 0, 1),
            on(1, 0, 0),
            on(0, 0, 1),
            on(0, 0, 0),
        ];
        let bt601 = [
            (180, 128, 128),
            (162, 44, 142),
            (131, 156, 44),
            (112, 72, 58),
            (84, 184, 198),
            (65, 100, 212),
            (35, 212, 114),
            (16, 128, 128),
        ];
        let bt709 = [
            (180, 128, 128),
            (168, 44, 136),
            (145, 147, 44),
            (133, 63, 52),
            (63, 193, 204),
            (51, 109, 212),
            (28, 212, 120),
            (16, 128, 128),
        ];
        for (enc, bars) in [
            (YcbcrEncoding::Bt601Limited, bt601),
            (YcbcrEncoding::Bt709Limited, bt709),
        ] {
            for ((l, cb, cr), want) in bars.into_iter().zip(want) {
                let got = yuyv_pixel(enc, l, cb, cr);
                for c in 0..3 {
                    assert!(
                        got[c].abs_diff(want[c]) <= 1,
                        "{enc:?} bar {l},{cb},{cr}: {got:?}, want {want:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn formats_agree_on_the_same_pixels() {
        // The same Y'CbCr content laid out as YUYV, UYVY and NV12 (chroma per 2x2 block)
        // converts to the same RGB.
        let (w, h) = (8, 4);
        let yuyv = Frame::random(VideoFormat::Yuyv, w, h, 0, 5);
        let mut rows_yuyv = yuyv.p0.clone();
        // Make row pairs share chroma so NV12 can express the frame.
        for y in (1..h).step_by(2) {
            for p in 0..w / 2 {
                rows_yuyv[y * 2 * w + p * 4 + 1] = rows_yuyv[(y - 1) * 2 * w + p * 4 + 1];
                rows_yuyv[y * 2 * w + p * 4 + 3] = rows_yuyv[(y - 1) * 2 * w + p * 4 + 3];
            }
        }
        let mut uyvy = Vec::new();
        let mut luma = Vec::new();
        let mut chroma = Vec::new();
        for (y, q) in rows_yuyv.chunks_exact(4).enumerate() {
            uyvy.extend_from_slice(&[q[1], q[0], q[3], q[2]]);
            luma.extend_from_slice(&[q[0], q[2]]);
            if (y * 2 / w) % 2 == 0 {
                chroma.extend_from_slice(&[q[1], q[3]]);
            }
        }
        let img = |format, p0: &'static [u8], s0, p1: &'static [u8]| VideoImage {
            format,
            width: w,
            height: h,
            plane0: p0,
            stride0: s0,
            plane1: p1,
            stride1: w,
            encoding: YcbcrEncoding::Bt709Limited,
        };
        let leak = |v: Vec<u8>| -> &'static [u8] { v.leak() };
        let (a, b, c, d) = (leak(rows_yuyv), leak(uyvy), leak(luma), leak(chroma));
        let mut outs = Vec::new();
        for im in [
            img(VideoFormat::Yuyv, a, 2 * w, &[]),
            img(VideoFormat::Uyvy, b, 2 * w, &[]),
            img(VideoFormat::Nv12, c, w, d),
        ] {
            let mut out = vec![0; w * h * 3];
            rows_to_rgb8(&im, 0, h, &mut out).unwrap();
            outs.push(out);
        }
        assert_eq!(outs[0], outs[1]);
        assert_eq!(outs[0], outs[2]);
    }

    #[test]
    fn rgb24_copies_rows_past_padding() {
        let f = Frame::random(VideoFormat::Rgb24, 5, 3, 7, 2);
        let out = f.convert(YcbcrEncoding::default());
        for y in 0..3 {
            assert_eq!(out[y * 15..][..15], f.p0[y * f.s0..][..15]);
        }
    }

    #[test]
    fn band_split_gives_the_same_bytes() {
        for format in [
            VideoFormat::Yuyv,
            VideoFormat::Uyvy,
            VideoFormat::Nv12,
            VideoFormat::Rgb24,
        ] {
            let f = Frame::random(format, 32, 10, 5, 9);
            let enc = YcbcrEncoding::Bt601Limited;
            let whole = f.convert(enc);
            let img = f.image(enc);
            // Odd split rows too: an NV12 band may start in the middle of a chroma row pair.
            for split in 0..=f.h {
                let mut out = vec![0; whole.len()];
                let (a, b) = out.split_at_mut(split * f.w * 3);
                rows_to_rgb8(&img, 0, split, a).unwrap();
                rows_to_rgb8(&img, split, f.h, b).unwrap();
                assert_eq!(out, whole, "{format:?} split at {split}");
            }
        }
    }

    #[test]
    fn check_refuses_what_does_not_fit() {
        let f = Frame::random(VideoFormat::Nv12, 16, 8, 4, 1);
        let good = f.image(YcbcrEncoding::default());
        check(&good).unwrap();
        let bad = |edit: &dyn Fn(&mut VideoImage)| {
            let mut im = good;
            edit(&mut im);
            let err = check(&im).unwrap_err();
            let mut out = vec![0; im.width.min(64) * im.height.min(64) * 3];
            assert!(rows_to_rgb8(&im, 0, im.height.min(64), &mut out).is_err());
            err
        };
        bad(&|im| im.plane0 = &im.plane0[..im.plane0.len() - 5]);
        bad(&|im| im.plane1 = &im.plane1[..im.plane1.len() - 5]);
        bad(&|im| im.plane1 = &[]);
        bad(&|im| im.stride0 = 15);
        bad(&|im| im.stride1 = 15);
        bad(&|im| im.stride0 = usize::MAX);
        bad(&|im| im.width = 15);
        bad(&|im| im.height = 7);
        bad(&|im| im.width = 0);
        bad(&|im| im.height = 0);
        bad(&|im| im.height = usize::MAX);
        bad(&|im| im.width = usize::MAX - 1);
        // The last row needs no padding after it.
        let mut im = good;
        im.plane0 = &im.plane0[..im.plane0.len() - 4];
        im.plane1 = &im.plane1[..im.plane1.len() - 4];
        check(&im).unwrap();

        let p = Frame::random(VideoFormat::Yuyv, 6, 2, 0, 1);
        let mut im = p.image(YcbcrEncoding::default());
        check(&im).unwrap();
        im.plane0 = &im.plane0[..23];
        assert!(check(&im).is_err());
        let mut im = p.image(YcbcrEncoding::default());
        im.width = 5;
        assert!(check(&im).is_err());
        // An odd-width RGB24 frame is fine.
        let mut im = p.image(YcbcrEncoding::default());
        im.format = VideoFormat::Rgb24;
        im.width = 3;
        im.stride0 = 12;
        check(&im).unwrap();
    }

    #[test]
    fn bad_ranges_and_mjpeg_are_errors() {
        let f = Frame::random(VideoFormat::Yuyv, 4, 4, 0, 1);
        let img = f.image(YcbcrEncoding::default());
        let mut out = vec![0; 4 * 4 * 3];
        assert!(rows_to_rgb8(&img, 3, 2, &mut out[..0]).is_err());
        assert!(rows_to_rgb8(&img, 0, 5, &mut out).is_err());
        assert!(rows_to_rgb8(&img, 0, 4, &mut out[..47]).is_err());
        assert!(rows_to_rgb8(&img, 2, 2, &mut out[..0]).is_ok());
        let jpeg = [0xFF, 0xD8];
        let mj = VideoImage {
            format: VideoFormat::Mjpeg,
            plane0: &jpeg,
            ..img
        };
        check(&mj).unwrap();
        assert!(matches!(
            rows_to_rgb8(&mj, 0, 4, &mut out),
            Err(Error::Unsupported(_))
        ));
    }
}
