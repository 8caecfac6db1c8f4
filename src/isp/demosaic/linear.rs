//! Bilinear and Malvar-He-Cutler: fixed linear filters, so they are written as one kernel per
//! pair of CFA sites. Each output row has one fixed colour layout (green and `a` alternating),
//! the layout is chosen once per row through const generics, and the loop body over
//! `chunks_exact(6)` has no branches, which lets LLVM keep it in registers and vectorise.

use super::{row_kind, RowKind, RowSink};
use crate::frame::BayerPattern;

/// Five tile rows centred on the output row, each starting two columns before the pair.
type Win<'a> = [&'a [f32]; 5];

#[inline(always)]
pub(super) fn run<const MALVAR: bool, S: RowSink>(
    tile: &[f32],
    tw: usize,
    width: usize,
    rows: usize,
    pad: usize,
    pat: BayerPattern,
    out: &mut S,
) {
    for j in 0..rows {
        let r = j + pad;
        let rows5: Win = std::array::from_fn(|k| &tile[(r + k - 2) * tw..(r + k - 1) * tw]);
        let kind: RowKind = row_kind(pat, r & 1);
        match (kind.green_first, kind.a == crate::frame::RED) {
            (true, true) => row::<MALVAR, true, 0, S>(&rows5, pad, width, j, out),
            (true, false) => row::<MALVAR, true, 2, S>(&rows5, pad, width, j, out),
            (false, true) => row::<MALVAR, false, 0, S>(&rows5, pad, width, j, out),
            (false, false) => row::<MALVAR, false, 2, S>(&rows5, pad, width, j, out),
        }
    }
}

#[inline(always)]
fn row<const MALVAR: bool, const GREEN_FIRST: bool, const A: usize, S: RowSink>(
    rows5: &Win,
    pad: usize,
    width: usize,
    j: usize,
    out: &mut S,
) {
    let pairs = width / 2;
    // Blocks of columns: every filter is first evaluated at every column of the block in
    // straight unit-stride loops (which vectorise; half of each result is not needed), then
    // the pairs pick what their two sites need into the block's planes. The expressions are
    // those of `green_site` and `colour_site`, term for term, so the values are
    // bit-identical to `pair`.
    let [u2, u1, m, d1, d2] = *rows5;
    let mut done = 0;
    // Made once per row: each block writes the first `n` columns before it reads them.
    let mut f = Filters::default();
    let mut planes = [[0f32; BLOCK]; 3];
    while done < 2 * pairs {
        let n = (2 * pairs - done).min(BLOCK);
        let x0 = pad + done;
        for k in 0..n {
            let x = x0 + k;
            let ctr = m[x];
            let we = m[x - 1] + m[x + 1];
            let ns = u1[x] + d1[x];
            let diag = u1[x - 1] + u1[x + 1] + d1[x - 1] + d1[x + 1];
            let cross = m[x - 1] + m[x + 1] + u1[x] + d1[x];
            f.ctr[k] = ctr;
            if MALVAR {
                let wwee = m[x - 2] + m[x + 2];
                let nnss = u2[x] + d2[x];
                let far = m[x - 2] + m[x + 2] + u2[x] + d2[x];
                let common = 5.0 * ctr - diag;
                f.ga[k] = (common + 4.0 * we - wwee + 0.5 * nnss) * 0.125;
                f.gb[k] = (common + 4.0 * ns - nnss + 0.5 * wwee) * 0.125;
                f.cg[k] = (4.0 * ctr + 2.0 * cross - far) * 0.125;
                f.cb[k] = (6.0 * ctr + 2.0 * diag - 1.5 * far) * 0.125;
            } else {
                f.ga[k] = 0.5 * we;
                f.gb[k] = 0.5 * ns;
                f.cg[k] = 0.25 * cross;
                f.cb[k] = 0.25 * diag;
            }
        }
        let b = 2 - A;
        for i in 0..n / 2 {
            let (g, a) = if GREEN_FIRST {
                (2 * i, 2 * i + 1)
            } else {
                (2 * i + 1, 2 * i)
            };
            planes[A][g] = f.ga[g];
            planes[1][g] = f.ctr[g];
            planes[b][g] = f.gb[g];
            planes[A][a] = f.ctr[a];
            planes[1][a] = f.cg[a];
            planes[b][a] = f.cb[a];
        }
        let [r, g, bl] = &planes;
        out.put(j, done, [&r[..n], &g[..n], &bl[..n]]);
        done += n;
    }
    if width % 2 == 1 {
        // Odd width: the pad leaves room for a whole pair past the last pixel.
        let px = pair::<MALVAR, GREEN_FIRST, A>(rows5, pad + 2 * pairs);
        out.put(j, 2 * pairs, [&px[0..1], &px[1..2], &px[2..3]]);
    }
}

/// Columns per block of [`row`] (even, so blocks hold whole pairs).
const BLOCK: usize = 64;

/// Every filter of a block, at every column.
struct Filters {
    ctr: [f32; BLOCK],
    /// Green site: the row's colour, the column's colour.
    ga: [f32; BLOCK],
    gb: [f32; BLOCK],
    /// Colour site: green, the opposite colour.
    cg: [f32; BLOCK],
    cb: [f32; BLOCK],
}

impl Default for Filters {
    fn default() -> Self {
        Self {
            ctr: [0.0; BLOCK],
            ga: [0.0; BLOCK],
            gb: [0.0; BLOCK],
            cg: [0.0; BLOCK],
            cb: [0.0; BLOCK],
        }
    }
}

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

    /// The block path (full blocks, a partial last block, the odd-width tail) gives `pair`'s
    /// values bit for bit, for both methods and every row layout.
    fn blocks_match_pairs<const MALVAR: bool>() {
        let pad = 2;
        for width in [2 * BLOCK + 22, BLOCK, 2 * BLOCK + 23] {
            let tw = width + 2 * pad + 2;
            let mut seed = 11u32;
            let tile: Vec<f32> = (0..tw * 5)
                .map(|_| {
                    seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (seed >> 8) as f32 / (1 << 24) as f32
                })
                .collect();
            let rows5: Win = std::array::from_fn(|k| &tile[k * tw..(k + 1) * tw]);
            type Pair = fn(&Win, usize) -> [f32; 6];
            type Row = fn(&Win, usize, usize, usize, &mut Collect);
            let layouts: [(Row, Pair); 4] = [
                (row::<MALVAR, true, 0, Collect>, pair::<MALVAR, true, 0>),
                (row::<MALVAR, true, 2, Collect>, pair::<MALVAR, true, 2>),
                (row::<MALVAR, false, 0, Collect>, pair::<MALVAR, false, 0>),
                (row::<MALVAR, false, 2, Collect>, pair::<MALVAR, false, 2>),
            ];
            for (n, (blocks, pairs)) in layouts.into_iter().enumerate() {
                let mut sink = Collect {
                    out: vec![f32::NAN; width * 3],
                    width,
                };
                blocks(&rows5, pad, width, 0, &mut sink);
                for p in 0..width.div_ceil(2) {
                    let want = pairs(&rows5, pad + 2 * p);
                    let sites = (width - 2 * p).min(2) * 3;
                    let got = &sink.out[6 * p..6 * p + sites];
                    let same = got
                        .iter()
                        .zip(&want)
                        .all(|(a, b)| a.to_bits() == b.to_bits());
                    assert!(same, "malvar {MALVAR} width {width} layout {n} pair {p}");
                }
            }
        }
    }

    #[test]
    fn blocks_match_pairs_bilinear() {
        blocks_match_pairs::<false>();
    }

    #[test]
    fn blocks_match_pairs_malvar() {
        blocks_match_pairs::<true>();
    }
}
