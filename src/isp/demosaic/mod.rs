//! Demosaicing: bilinear, Malvar-He-Cutler, and Menon 2007 (DDFAPD, with and without its
//! refining step) as the high-quality methods.
//!
//! Every method is a pure function of the CFA plane: the ISP plan calls [`demosaic_rows`] on
//! row bands from several threads over one shared read-only plane, so a call may read rows
//! outside its band but writes only its own output. Borders are handled once, up front: the
//! band plus a margin is copied into a mirror-padded tile in the caller's [`Scratch`], split by
//! column parity ([`split`], so each kernel runs over only the sites it serves), and the
//! kernels then run on the tile's interior without any edge tests. Mirroring without repeating
//! the edge sample (`-1 -> 1`) keeps the CFA phase, so the kernels never see a wrong colour.
//! Because the tile is a window onto one virtual, infinitely mirrored image, a row comes out
//! bit-identical whichever band computes it.
//!
//! Why Menon as the base of the quality method (`quality` is `menon-adaptive`): on the Kodak protocol it reaches 38.63 dB (39.27 with
//! refining) with only fixed 3- and 5-tap filters and one direction decision per pixel, so it
//! stays within a real-time budget; its green is chosen from a horizontal or a vertical
//! estimate by comparing colour-difference gradients, which is also what suppresses zipper
//! on edges. Its known weakness is shared by every colour-difference method: where channels
//! are uncorrelated (saturated synthetic detail) it falls below Malvar and bilinear.
//!
//! `menon-adaptive` addresses that weakness: Menon with refining, where (a) every colour
//! difference taken from two neighbours is weighted by how close each neighbour's green is to
//! the site's, so a saturated colour edge beside a site does not bleed into it, and (b) each
//! site leans towards bilinear where the chosen colour difference is not smoother than the
//! CFA's own same-colour samples (the channels are locally uncorrelated, and the colour
//! difference would add the other channel's detail rather than remove it). Measured: Kodak24
//! 39.04 dB (menon-refine 39.27), the saturated stand-in 23.16 dB (Malvar 22.72, menon-refine
//! 20.09), edge Delta E mean / p99 11.9 / 57.9 (Malvar 17.5 / 68.9, menon-refine 12.3 / 92.3).

mod linear;
mod menon;
#[cfg(test)]
mod menon_reference;
mod split;

use crate::frame::{BayerPattern, RawImage};
use crate::isp::levels::Levels;

/// Where a band's CFA samples come from.
#[derive(Clone, Copy)]
pub enum Cfa<'a> {
    /// A plane already normalised (black level, white level, gains), nominally 0..1.
    Plane(&'a [f32]),
    /// The sensor's integers; `levels` are applied as rows are copied into the band's tile.
    /// This is what the ISP uses: it saves a full-frame pass and a frame-sized f32 buffer
    /// (8 MB written and read again at 1080p) and gives the same values as normalising first.
    /// The image may be a driver's buffer: packed rows are unpacked as they are read.
    Raw {
        image: &'a RawImage<'a>,
        levels: &'a Levels,
    },
}

impl Cfa<'_> {
    fn len(&self) -> usize {
        match self {
            Cfa::Plane(p) => p.len(),
            Cfa::Raw { image, .. } => image.width * image.height,
        }
    }

    /// Row `y` of the image, normalised, into `out` (`width` values).
    #[inline(always)]
    fn row_into(&self, y: usize, width: usize, out: &mut [f32]) {
        match self {
            Cfa::Plane(p) => out.copy_from_slice(&p[y * width..(y + 1) * width]),
            Cfa::Raw { image, levels } => levels.apply_image_row(image, y, &mut out[..width]),
        }
    }
}

/// A demosaicing algorithm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Method {
    /// Bilinear interpolation of each channel: the baseline every table starts from.
    Bilinear,
    /// Malvar, He, Cutler 2004: bilinear plus a Laplacian correction from the other channels.
    Malvar,
    /// Menon, Andriani, Calvagno 2007: directional filtering with a posteriori decision
    /// (DDFAPD), without the refining step.
    Menon,
    /// Menon 2007 with its refining step: green and the colour differences re-estimated once
    /// along the chosen direction.
    MenonRefine,
    /// Menon 2007 with refining, leaning per pixel towards Malvar where the colour differences
    /// are not smoother than the colours themselves (channels locally uncorrelated).
    MenonAdaptive,
}

impl Method {
    pub const ALL: [Method; 5] = [
        Method::Bilinear,
        Method::Malvar,
        Method::Menon,
        Method::MenonRefine,
        Method::MenonAdaptive,
    ];

    /// The best-quality method available (`quality` on the command line).
    pub const QUALITY: Method = Method::MenonAdaptive;

    /// Accepts the names from [`Method::name`], `mhc` for Malvar, `ddfapd` for Menon with
    /// refining, and `quality`.
    pub fn parse(s: &str) -> Option<Method> {
        let s = s.trim();
        let m = |n: &str| s.eq_ignore_ascii_case(n);
        if m("bilinear") {
            Some(Method::Bilinear)
        } else if m("malvar") || m("mhc") {
            Some(Method::Malvar)
        } else if m("menon") {
            Some(Method::Menon)
        } else if m("menon-refine") || m("ddfapd") {
            Some(Method::MenonRefine)
        } else if m("menon-adaptive") {
            Some(Method::MenonAdaptive)
        } else if m("quality") {
            Some(Method::QUALITY)
        } else {
            None
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Method::Bilinear => "bilinear",
            Method::Malvar => "malvar",
            Method::Menon => "menon",
            Method::MenonRefine => "menon-refine",
            Method::MenonAdaptive => "menon-adaptive",
        }
    }

    /// Rows of mirrored margin the method needs around a band.
    fn pad(self) -> usize {
        match self {
            // 5x5 filters need 2; 4 lets the odd-width tail reuse the pixel-pair kernel.
            Method::Bilinear | Method::Malvar => 4,
            Method::Menon | Method::MenonRefine | Method::MenonAdaptive => menon::PAD,
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Band height that keeps a method's working set in cache. Any band height works; this one
/// balances the margin recomputed per band against the tile size.
pub fn preferred_band_rows(method: Method) -> usize {
    match method {
        Method::Bilinear | Method::Malvar => 64,
        Method::Menon | Method::MenonRefine | Method::MenonAdaptive => 32,
    }
}

/// Per-thread working memory for [`demosaic_rows`]: the mirror-padded input tile and, for
/// Menon, its intermediate planes. Allocated once; a call with a larger band or width than
/// the scratch was made for grows it (a one-off, not a per-frame cost).
pub struct Scratch {
    /// One row of the tile, before it is split.
    row: Vec<f32>,
    /// The band's mirror-padded tile split by column parity ([`split`]), which the kernels
    /// read.
    split: Vec<f32>,
    planes: menon::Planes,
}

impl Scratch {
    pub fn new(method: Method, width: usize, max_band_rows: usize) -> Scratch {
        let mut s = Scratch {
            row: Vec::new(),
            split: Vec::new(),
            planes: menon::Planes::default(),
        };
        s.reserve(method, width, max_band_rows.max(1));
        s
    }

    fn reserve(&mut self, method: Method, width: usize, rows: usize) {
        let p = method.pad();
        if self.row.len() < width + 2 * p {
            self.row.resize(width + 2 * p, 0.0);
        }
        let split = split::Split::new(width + 2 * p).len(rows + 2 * p);
        if self.split.len() < split {
            self.split.resize(split, 0.0);
        }
        if matches!(
            method,
            Method::Menon | Method::MenonRefine | Method::MenonAdaptive
        ) {
            self.planes.reserve(rows + 2 * p, width + 2 * p);
        }
    }
}

/// Checks the arguments of [`demosaic_rows`] without running it, for callers that take sizes
/// from outside.
pub fn check_args(
    cfa_len: usize,
    width: usize,
    height: usize,
    y0: usize,
    y1: usize,
    out_len: usize,
) -> crate::Result<()> {
    check_rows(cfa_len, width, height, y0, y1)?;
    if out_len != (y1 - y0) * width * 3 {
        return Err(crate::Error::Invalid(format!(
            "demosaic: output has {out_len} values, expected {} for rows {y0}..{y1} x {width} x 3",
            (y1 - y0) * width * 3
        )));
    }
    Ok(())
}

/// The CFA and band part of [`check_args`] (a [`RowSink`] checks its own size).
fn check_rows(
    cfa_len: usize,
    width: usize,
    height: usize,
    y0: usize,
    y1: usize,
) -> crate::Result<()> {
    let n = width.checked_mul(height);
    if n != Some(cfa_len) {
        return Err(crate::Error::Invalid(format!(
            "demosaic: CFA plane has {cfa_len} samples, expected {width}x{height}"
        )));
    }
    if y0 > y1 || y1 > height {
        return Err(crate::Error::Invalid(format!(
            "demosaic: band rows {y0}..{y1} outside the image height {height}"
        )));
    }
    Ok(())
}

/// Demosaics rows `y0..y1` of a linear CFA plane into interleaved RGB f32.
///
/// `cfa` is `width * height` samples (after black level and white balance, nominally 0..1);
/// `out` receives `(y1 - y0) * width * 3` values. Images narrower or shorter than 2 pixels
/// have no colour to interpolate and come out grey (the sample in all three channels).
///
/// # Panics
/// If the buffer lengths disagree with `width`, `height`, `y0..y1` (see [`check_args`], which
/// returns the same condition as an error): the plan sizes all three from one frame.
#[allow(clippy::too_many_arguments)]
pub fn demosaic_rows(
    method: Method,
    cfa: &[f32],
    width: usize,
    height: usize,
    pattern: BayerPattern,
    y0: usize,
    y1: usize,
    out: &mut [f32],
    scratch: &mut Scratch,
) {
    if let Err(e) = check_args(cfa.len(), width, height, y0, y1, out.len()) {
        panic!("{e}");
    }
    let mut sink = Interleaved { out, width };
    let cfa = Cfa::Plane(cfa);
    demosaic_rows_into(
        method, cfa, width, height, pattern, y0, y1, &mut sink, scratch,
    )
}

/// Where a method's output goes: runs of one output row, as red, green and blue planes.
///
/// Why planes: the methods compute whole rows (or blocks of columns) of each filter, and what
/// follows them per pixel (the colour matrix, the tone curve) vectorises over planes; over
/// interleaved RGB it needs shuffles. The develop stage finishes planes straight into 8-bit
/// RGB ([`crate::isp::finish`]); [`demosaic_rows`] interleaves them.
pub trait RowSink {
    /// Pixels `x0..x0 + n` of output row `j` (counted from the band's first row), `n` being
    /// the planes' common length. Every pixel of the band is put exactly once.
    fn put(&mut self, j: usize, x0: usize, rgb: [&[f32]; 3]);

    /// The same `n` pixels from `x0` (even) given as their even and odd columns, as the
    /// kernels compute them ([`split`]): pixel `x0 + 2 i` is `even[c][i]`, `x0 + 2 i + 1` is
    /// `odd[c][i]`. A sink that can read them so saves the merge this default does.
    fn put_split(&mut self, j: usize, x0: usize, n: usize, even: [&[f32]; 3], odd: [&[f32]; 3]) {
        const RUN: usize = 256;
        let mut rgb = [[0f32; RUN]; 3];
        for o in (0..n).step_by(RUN) {
            let m = (n - o).min(RUN);
            let [r, g, b] = &mut rgb;
            split::merge(
                even.map(|p| &p[o / 2..]),
                odd.map(|p| &p[o / 2..]),
                m,
                [&mut r[..m], &mut g[..m], &mut b[..m]],
            );
            self.put(j, x0 + o, [&r[..m], &g[..m], &b[..m]]);
        }
    }
}

/// Interleaved RGB f32, `width * 3` values a row.
struct Interleaved<'a> {
    out: &'a mut [f32],
    width: usize,
}

impl RowSink for Interleaved<'_> {
    #[inline(always)]
    fn put(&mut self, j: usize, x0: usize, [r, g, b]: [&[f32]; 3]) {
        let n = r.len();
        let o = &mut self.out[(j * self.width + x0) * 3..][..n * 3];
        let (g, b) = (&g[..n], &b[..n]);
        for (i, px) in o.chunks_exact_mut(3).enumerate() {
            px[0] = r[i];
            px[1] = g[i];
            px[2] = b[i];
        }
    }
}

/// [`demosaic_rows`] from either kind of CFA source (the output is the same for a raw source
/// and the plane its levels would make) into any [`RowSink`], which gets rows `y0..y1` as
/// `0..y1 - y0`.
///
/// # Panics
/// If the CFA is not `width * height` samples or the rows are outside it.
#[allow(clippy::too_many_arguments)]
pub fn demosaic_rows_into<S: RowSink>(
    method: Method,
    cfa: Cfa,
    width: usize,
    height: usize,
    pattern: BayerPattern,
    y0: usize,
    y1: usize,
    out: &mut S,
    scratch: &mut Scratch,
) {
    if let Err(e) = check_rows(cfa.len(), width, height, y0, y1) {
        panic!("{e}");
    }
    if y0 == y1 {
        return;
    }
    if width < 2 || height < 2 {
        let mut row = vec![0f32; width];
        for (j, y) in (y0..y1).enumerate() {
            cfa.row_into(y, width, &mut row);
            out.put(j, 0, [&row, &row, &row]);
        }
        return;
    }
    let rows = y1 - y0;
    scratch.reserve(method, width, rows);
    let pad = method.pad();
    let tw = width + 2 * pad;
    let th = rows + 2 * pad;
    let t = &mut scratch.split[..split::Split::new(tw).len(th)];
    let row = &mut scratch.row[..tw];
    let planes = &mut scratch.planes;
    // The tile starts `pad` rows and columns before (0, y0); `pad` is even, so the tile's
    // CFA phase is the image's shifted by y0 only.
    let pat = pattern.shifted(0, y0 & 1);
    crate::isp::simd::dispatch!({
        fill_tile(cfa, width, height, y0, pad, th, row, t);
        let t = &*t;
        match method {
            Method::Bilinear => linear::run::<false, S>(t, tw, width, rows, pad, pat, out),
            Method::Malvar => linear::run::<true, S>(t, tw, width, rows, pad, pat, out),
            Method::Menon => menon::run::<false, false, S>(t, tw, width, rows, pat, out, planes),
            Method::MenonRefine => {
                menon::run::<true, false, S>(t, tw, width, rows, pat, out, planes)
            }
            Method::MenonAdaptive => {
                menon::run::<true, true, S>(t, tw, width, rows, pat, out, planes)
            }
        }
    })
}

/// Mirror index into `0..n` (n >= 2) without repeating the edge sample; periodic, so margins
/// wider than the image still land inside it with the right parity.
#[inline]
fn mirror(i: isize, n: usize) -> usize {
    let period = 2 * (n as isize - 1);
    let m = i.rem_euclid(period);
    if m < n as isize {
        m as usize
    } else {
        (period - m) as usize
    }
}

/// Copies rows `y0 - pad .. y0 + th - pad` of the image, mirrored at its edges and `pad`
/// columns wider on either side, into the parity-split tile `t`, one row at a time through
/// `row` (`tw` floats, so the interleaved row never leaves the cache).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn fill_tile(
    cfa: Cfa,
    width: usize,
    height: usize,
    y0: usize,
    pad: usize,
    th: usize,
    row: &mut [f32],
    t: &mut [f32],
) {
    let tw = width + 2 * pad;
    let s = split::Split::new(tw);
    let row = &mut row[..tw];
    for r in 0..th {
        // Mirroring keeps the row's parity, so the source row's levels are the right ones.
        let sy = mirror(y0 as isize + r as isize - pad as isize, height);
        cfa.row_into(sy, width, &mut row[pad..pad + width]);
        for k in 0..pad {
            row[k] = row[pad + mirror(k as isize - pad as isize, width)];
            row[pad + width + k] = row[pad + mirror((width + k) as isize, width)];
        }
        let (even, odd) = t[s.base(r, 0)..s.base(r + 1, 0)].split_at_mut(s.hw);
        crate::isp::simd::deinterleave(row, even, odd);
    }
}

/// Colours of the two sites of a row: which of the pair is green, and the row's other colour.
#[derive(Clone, Copy)]
struct RowKind {
    green_first: bool,
    /// RED or BLUE: the non-green colour on this row.
    a: usize,
}

fn row_kind(pat: BayerPattern, tile_row_parity: usize) -> RowKind {
    let t = pat.tile();
    let left = t[tile_row_parity * 2];
    let right = t[tile_row_parity * 2 + 1];
    if left == crate::frame::GREEN {
        RowKind {
            green_first: true,
            a: right,
        }
    } else {
        RowKind {
            green_first: false,
            a: left,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_keeps_parity_and_range() {
        for n in 2..7usize {
            for i in -20isize..20 {
                let m = mirror(i, n);
                assert!(m < n);
                assert_eq!(m as isize & 1, i & 1, "n={n} i={i}");
            }
        }
        assert_eq!(mirror(-1, 5), 1);
        assert_eq!(mirror(5, 5), 3);
    }

    /// The default `put_split` hands `put` the merged pixels, in runs, at the right columns.
    #[test]
    fn default_put_split_merges_in_order() {
        struct Rows(Vec<[f32; 3]>);
        impl RowSink for Rows {
            fn put(&mut self, j: usize, x0: usize, [r, g, b]: [&[f32]; 3]) {
                assert_eq!(j, 1);
                for i in 0..r.len() {
                    self.0[x0 + i] = [r[i], g[i], b[i]];
                }
            }
        }
        for n in [1usize, 2, 255, 256, 257, 600, 601] {
            let x0 = 4;
            let half = |p: usize, c: f32| -> Vec<f32> {
                (0..n.div_ceil(2)).map(|i| (2 * i + p) as f32 + c).collect()
            };
            let (e, o) = (
                [0.0, 0.25, 0.5].map(|c| half(0, c)),
                [0.0, 0.25, 0.5].map(|c| half(1, c)),
            );
            let mut sink = Rows(vec![[f32::NAN; 3]; x0 + n]);
            sink.put_split(
                1,
                x0,
                n,
                e.each_ref().map(|v| &v[..]),
                o.each_ref().map(|v| &v[..]),
            );
            for x in 0..n {
                assert_eq!(
                    sink.0[x0 + x],
                    [x as f32, x as f32 + 0.25, x as f32 + 0.5],
                    "n {n}"
                );
            }
            assert!(sink.0[..x0].iter().all(|p| p[0].is_nan()));
        }
    }

    #[test]
    fn parse_names() {
        for m in Method::ALL {
            assert_eq!(Method::parse(m.name()), Some(m));
        }
        assert_eq!(Method::parse("quality"), Some(Method::QUALITY));
        assert_eq!(Method::parse("MALVAR"), Some(Method::Malvar));
        assert_eq!(Method::parse("ahd"), None);
    }
}
