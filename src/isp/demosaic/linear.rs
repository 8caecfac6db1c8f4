//! Bilinear and Malvar-He-Cutler: fixed linear filters, evaluated only where they apply.
//!
//! A green site needs its row's colour and its column's colour; a red/blue site needs green
//! and the opposite colour. On the parity-split tile ([`super::split`]) each kind of site of
//! a row is one contiguous run, so each filter runs over just its sites in unit-stride
//! loops that vectorise. (Over interleaved rows this kernel used to evaluate all four
//! filters at every column and throw half of them away.) The expressions are `green_site`'s
//! and `colour_site`'s term for term, so the values are bit-identical to the pair kernel the
//! tests keep.

use super::split::{colour_parity, left_of, put_sites, right_of, span, win, Split};
use super::{row_kind, RowKind, RowSink};
use crate::frame::BayerPattern;

#[inline(always)]
pub(super) fn run<const MALVAR: bool, S: RowSink>(
    t: &[f32],
    tw: usize,
    width: usize,
    rows: usize,
    pad: usize,
    pat: BayerPattern,
    out: &mut S,
) {
    let s = Split::new(tw);
    for j in 0..rows {
        let r = j + pad;
        let kind: RowKind = row_kind(pat, r & 1);
        let a_is_red = kind.a == crate::frame::RED;
        let h = colour_parity(pat, r);
        let g = 1 - h;
        // Blocks of columns, so that the halves stay on the stack.
        let mut o0 = 0;
        while o0 < width {
            let n = (width - o0).min(BLOCK);
            // Output column o is tile column pad + o, of the same parity (pad is even).
            let (xa, xb) = (pad + o0, pad + o0 + n);
            let (gj0, gn) = span(xa, xb, g);
            let (ci0, cn) = span(xa, xb, h);
            // (the row's colour, green, the other colour) at either kind of site.
            let mut gs = [[0f32; BLOCK / 2]; 3];
            let mut cs = [[0f32; BLOCK / 2]; 3];
            green_sites::<MALVAR>(t, s, r, g, gj0, gn, &mut gs);
            colour_sites::<MALVAR>(t, s, r, h, ci0, cn, &mut cs);
            let (green, colour) = (gs.each_ref().map(|p| &p[..]), cs.each_ref().map(|p| &p[..]));
            put_sites(out, j, o0, n, g, a_is_red, green, colour);
            o0 += n;
        }
    }
}

/// Output columns per block of [`run`] (even, so a block's halves are its two parities).
const BLOCK: usize = 256;

/// At the green sites of tile row `r` (half `g`, `n` from `j0`): the row's colour `a` from
/// the row neighbours, green, and the column's colour `b` from the column neighbours.
#[inline(always)]
fn green_sites<const MALVAR: bool>(
    t: &[f32],
    s: Split,
    r: usize,
    g: usize,
    j0: usize,
    n: usize,
    [oa, og, ob]: &mut [[f32; BLOCK / 2]; 3],
) {
    let (oa, og, ob) = (&mut oa[..n], &mut og[..n], &mut ob[..n]);
    let h = 1 - g;
    let (c0, l, rt) = (j0 as isize, left_of(j0, g), right_of(j0, g));
    let ctr = win(t, s, r, g, c0, n);
    let (ml, mr) = (win(t, s, r, h, l, n), win(t, s, r, h, rt, n));
    let (u1, d1) = (win(t, s, r - 1, g, c0, n), win(t, s, r + 1, g, c0, n));
    if MALVAR {
        let (mll, mrr) = (win(t, s, r, g, c0 - 1, n), win(t, s, r, g, c0 + 1, n));
        let (u2, d2) = (win(t, s, r - 2, g, c0, n), win(t, s, r + 2, g, c0, n));
        let (u1l, u1r) = (win(t, s, r - 1, h, l, n), win(t, s, r - 1, h, rt, n));
        let (d1l, d1r) = (win(t, s, r + 1, h, l, n), win(t, s, r + 1, h, rt, n));
        for i in 0..n {
            let c = ctr[i];
            let (we, ns) = (ml[i] + mr[i], u1[i] + d1[i]);
            let (wwee, nnss) = (mll[i] + mrr[i], u2[i] + d2[i]);
            let diag = u1l[i] + u1r[i] + d1l[i] + d1r[i];
            // Malvar's 5x5 filters scaled by 1/8; the shared part (5 ctr - diag) once.
            let common = 5.0 * c - diag;
            oa[i] = (common + 4.0 * we - wwee + 0.5 * nnss) * 0.125;
            og[i] = c;
            ob[i] = (common + 4.0 * ns - nnss + 0.5 * wwee) * 0.125;
        }
    } else {
        for i in 0..n {
            oa[i] = 0.5 * (ml[i] + mr[i]);
            og[i] = ctr[i];
            ob[i] = 0.5 * (u1[i] + d1[i]);
        }
    }
}

/// At the red/blue sites of tile row `r` (half `h`, `n` from `i0`): the site's colour `a`,
/// green from the cross, and the opposite colour `b` from the diagonals.
#[inline(always)]
fn colour_sites<const MALVAR: bool>(
    t: &[f32],
    s: Split,
    r: usize,
    h: usize,
    i0: usize,
    n: usize,
    [oa, og, ob]: &mut [[f32; BLOCK / 2]; 3],
) {
    let (oa, og, ob) = (&mut oa[..n], &mut og[..n], &mut ob[..n]);
    let g = 1 - h;
    let (c0, l, rt) = (i0 as isize, left_of(i0, h), right_of(i0, h));
    let ctr = win(t, s, r, h, c0, n);
    let (ml, mr) = (win(t, s, r, g, l, n), win(t, s, r, g, rt, n));
    let (u1, d1) = (win(t, s, r - 1, h, c0, n), win(t, s, r + 1, h, c0, n));
    let (u1l, u1r) = (win(t, s, r - 1, g, l, n), win(t, s, r - 1, g, rt, n));
    let (d1l, d1r) = (win(t, s, r + 1, g, l, n), win(t, s, r + 1, g, rt, n));
    if MALVAR {
        let (mll, mrr) = (win(t, s, r, h, c0 - 1, n), win(t, s, r, h, c0 + 1, n));
        let (u2, d2) = (win(t, s, r - 2, h, c0, n), win(t, s, r + 2, h, c0, n));
        for i in 0..n {
            let c = ctr[i];
            let cross = ml[i] + mr[i] + u1[i] + d1[i];
            let diag = u1l[i] + u1r[i] + d1l[i] + d1r[i];
            let far = mll[i] + mrr[i] + u2[i] + d2[i];
            oa[i] = c;
            og[i] = (4.0 * c + 2.0 * cross - far) * 0.125;
            ob[i] = (6.0 * c + 2.0 * diag - 1.5 * far) * 0.125;
        }
    } else {
        for i in 0..n {
            oa[i] = ctr[i];
            og[i] = 0.25 * (ml[i] + mr[i] + u1[i] + d1[i]);
            ob[i] = 0.25 * (u1l[i] + u1r[i] + d1l[i] + d1r[i]);
        }
    }
}

/// Five tile rows centred on the output row (the test oracle's window).
#[cfg(test)]
type Win<'a> = [&'a [f32]; 5];

#[cfg(test)]
/// RGB of the two sites at tile columns `c` and `c + 1`.
#[inline(always)]
fn pair<const MALVAR: bool, const GREEN_FIRST: bool, const A: usize>(
    rows5: &Win,
    c: usize,
) -> [f32; 6] {
    // Window columns c-2 .. c+3 for every row: index k here is column c - 2 + k.
    let w: [&[f32]; 5] = std::array::from_fn(|k| &rows5[k][c - 2..c + 4]);
    let (g_at, a_at) = if GREEN_FIRST { (2, 3) } else { (3, 2) };
    let (ga, gg, gb) = green_site::<MALVAR>(&w, g_at);
    let (aa, ag, ab) = colour_site::<MALVAR>(&w, a_at);
    let b = 2 - A;
    let mut px = [0.0f32; 6];
    let (gi, ai) = if GREEN_FIRST { (0, 3) } else { (3, 0) };
    px[gi + A] = ga;
    px[gi + 1] = gg;
    px[gi + b] = gb;
    px[ai + A] = aa;
    px[ai + 1] = ag;
    px[ai + b] = ab;
    px
}

/// At a green site on a row whose other colour is `a`: returns (a, g, b). `a` comes from the
/// row neighbours, `b` from the column neighbours.
#[cfg(test)]
#[inline(always)]
fn green_site<const MALVAR: bool>(w: &[&[f32]; 5], x: usize) -> (f32, f32, f32) {
    let ctr = w[2][x];
    let we = w[2][x - 1] + w[2][x + 1];
    let ns = w[1][x] + w[3][x];
    if !MALVAR {
        return (0.5 * we, ctr, 0.5 * ns);
    }
    let wwee = w[2][x - 2] + w[2][x + 2];
    let nnss = w[0][x] + w[4][x];
    let diag = w[1][x - 1] + w[1][x + 1] + w[3][x - 1] + w[3][x + 1];
    // Malvar's 5x5 filters scaled by 1/8; the shared part (5 ctr - diag) is computed once.
    let common = 5.0 * ctr - diag;
    let a = (common + 4.0 * we - wwee + 0.5 * nnss) * 0.125;
    let b = (common + 4.0 * ns - nnss + 0.5 * wwee) * 0.125;
    (a, ctr, b)
}

/// At a site of colour `a`: returns (a, g, b). `b` is on the diagonals.
#[cfg(test)]
#[inline(always)]
fn colour_site<const MALVAR: bool>(w: &[&[f32]; 5], x: usize) -> (f32, f32, f32) {
    let ctr = w[2][x];
    let cross = w[2][x - 1] + w[2][x + 1] + w[1][x] + w[3][x];
    let diag = w[1][x - 1] + w[1][x + 1] + w[3][x - 1] + w[3][x + 1];
    if !MALVAR {
        return (ctr, 0.25 * cross, 0.25 * diag);
    }
    let far = w[2][x - 2] + w[2][x + 2] + w[0][x] + w[4][x];
    let g = (4.0 * ctr + 2.0 * cross - far) * 0.125;
    let b = (6.0 * ctr + 2.0 * diag - 1.5 * far) * 0.125;
    (ctr, g, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Collects what the block path puts, interleaved.
    struct Collect {
        out: Vec<f32>,
        width: usize,
    }

    impl RowSink for Collect {
        fn put(&mut self, j: usize, x0: usize, [r, g, b]: [&[f32]; 3]) {
            for (i, ((&r, &g), &b)) in r.iter().zip(g).zip(b).enumerate() {
                let o = (j * self.width + x0 + i) * 3;
                self.out[o..o + 3].copy_from_slice(&[r, g, b]);
            }
        }
    }

    /// The split path (full blocks, a partial last block, an odd width) gives `pair`'s
    /// values bit for bit, for both methods, every pattern and both rows of the pattern.
    fn split_matches_pairs<const MALVAR: bool>() {
        let (pad, rows) = (4, 2);
        for width in [2 * BLOCK + 22, BLOCK, 2 * BLOCK + 23, 5] {
            let (tw, th) = (width + 2 * pad, rows + 2 * pad);
            let mut seed = 11u32;
            let tile: Vec<f32> = (0..tw * th)
                .map(|_| {
                    seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (seed >> 8) as f32 / (1 << 24) as f32
                })
                .collect();
            let mut split = vec![0.0; Split::new(tw).len(th)];
            super::super::split::split_tile(&tile, tw, th, &mut split);
            for pat in BayerPattern::ALL {
                let mut sink = Collect {
                    out: vec![f32::NAN; width * rows * 3],
                    width,
                };
                run::<MALVAR, _>(&split, tw, width, rows, pad, pat, &mut sink);
                for j in 0..rows {
                    let r = j + pad;
                    let rows5: Win = std::array::from_fn(|k| &tile[(r + k - 2) * tw..][..tw]);
                    let kind = row_kind(pat, r & 1);
                    let pair: fn(&Win, usize) -> [f32; 6] =
                        match (kind.green_first, kind.a == crate::frame::RED) {
                            (true, true) => pair::<MALVAR, true, 0>,
                            (true, false) => pair::<MALVAR, true, 2>,
                            (false, true) => pair::<MALVAR, false, 0>,
                            (false, false) => pair::<MALVAR, false, 2>,
                        };
                    for p in 0..width.div_ceil(2) {
                        let want = pair(&rows5, pad + 2 * p);
                        let sites = (width - 2 * p).min(2) * 3;
                        let got = &sink.out[(j * width + 2 * p) * 3..][..sites];
                        let same = got
                            .iter()
                            .zip(&want)
                            .all(|(a, b)| a.to_bits() == b.to_bits());
                        assert!(
                            same,
                            "malvar {MALVAR} width {width} {pat:?} row {j} pair {p}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn split_matches_pairs_bilinear() {
        split_matches_pairs::<false>();
    }

    #[test]
    fn split_matches_pairs_malvar() {
        split_matches_pairs::<true>();
    }
}
