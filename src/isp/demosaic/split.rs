//! The layout the demosaic kernels read: every tile row split by column parity, its even
//! columns and then its odd ones.
//!
//! Why: a Bayer row alternates green with one other colour, and every quantity a demosaic
//! computes belongs to one kind of site (green's neighbours' colours at green sites, green and
//! the opposite colour at red/blue sites; Menon's colour differences, gradients and decision
//! at red/blue sites, its delta at green ones). Over interleaved rows a vectorised loop
//! either computes every filter at every column and throws half away, or shuffles. Split,
//! each site kind of a row is one contiguous run, and the stencils keep their shape: a step of
//! two columns is one index, a step of one is the other half, at the same index or one off
//! ([`left_of`], [`right_of`]). Outputs go back to interleaved rows once, at the end.

use super::{row_kind, RowSink};
use crate::frame::BayerPattern;

/// Where a tile position lives: row `r`'s columns of parity `h` are the `hw` floats from
/// `(2 r + h) * hw`, column `x` at index `x / 2`.
#[derive(Clone, Copy)]
pub(super) struct Split {
    pub hw: usize,
}

impl Split {
    pub fn new(tw: usize) -> Split {
        Split { hw: tw.div_ceil(2) }
    }

    /// Floats of `rows` split rows.
    pub fn len(self, rows: usize) -> usize {
        self.base(rows, 0)
    }

    #[inline(always)]
    pub fn base(self, r: usize, h: usize) -> usize {
        (2 * r + h) * self.hw
    }
}

/// `n` values of half `h` of row `r` from index `i0`. Loops index these windows from 0, so
/// every access is provably in bounds and the loop vectorises.
#[inline(always)]
pub(super) fn win(pl: &[f32], s: Split, r: usize, h: usize, i0: isize, n: usize) -> &[f32] {
    &pl[s.base(r, h).wrapping_add_signed(i0)..][..n]
}

#[inline(always)]
pub(super) fn win_mut(
    pl: &mut [f32],
    s: Split,
    r: usize,
    h: usize,
    i0: usize,
    n: usize,
) -> &mut [f32] {
    &mut pl[s.base(r, h) + i0..][..n]
}

/// The indices of half `h` whose columns `2 i + h` lie in `xa..xb` (`xa >= 1`): first, count.
#[inline(always)]
pub(super) fn span(xa: usize, xb: usize, h: usize) -> (usize, usize) {
    let (i0, i1) = ((xa + 1 - h) / 2, (xb + 1 - h) / 2);
    (i0, i1.saturating_sub(i0))
}

/// Column parity of the red/blue sites of tile row `r` (the green sites have the other).
#[inline(always)]
pub(super) fn colour_parity(pat: BayerPattern, r: usize) -> usize {
    usize::from(row_kind(pat, r & 1).green_first)
}

/// For index `i` of half `h`, column `x + 1` is index `i + h` of half `1 - h`: the window
/// start of the right neighbours of a span from `i0`.
#[inline(always)]
pub(super) fn right_of(i0: usize, h: usize) -> isize {
    (i0 + h) as isize
}

/// Column `x - 1` is index `i + h - 1` of half `1 - h`.
#[inline(always)]
pub(super) fn left_of(i0: usize, h: usize) -> isize {
    (i0 + h) as isize - 1
}

/// Hands the sink pixels `x0..x0 + n` of output row `j` from the row's two kinds of site,
/// each given as (the row's colour, green, the other colour): `green` for the sites of
/// parity `g`, `colour` for the others; `a_is_red` says which colour the row has.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn put_sites<'a, S: RowSink>(
    out: &mut S,
    j: usize,
    x0: usize,
    n: usize,
    g: usize,
    a_is_red: bool,
    green: [&'a [f32]; 3],
    colour: [&'a [f32]; 3],
) {
    let (even, odd) = if g == 0 {
        (green, colour)
    } else {
        (colour, green)
    };
    if a_is_red {
        out.put_split(j, x0, n, even, odd);
    } else {
        let swap = |[a, gr, b]: [&'a [f32]; 3]| [b, gr, a];
        out.put_split(j, x0, n, swap(even), swap(odd));
    }
}

/// Splits the first `th` rows of `tw` columns of `tile` into `out` (the ISP's tile is split
/// row by row as it is filled; this is for tests).
#[cfg(test)]
pub(super) fn split_tile(tile: &[f32], tw: usize, th: usize, out: &mut [f32]) {
    let s = Split::new(tw);
    for (r, row) in tile.chunks_exact(tw).take(th).enumerate() {
        let (even, odd) = out[s.base(r, 0)..s.base(r + 1, 0)].split_at_mut(s.hw);
        crate::isp::simd::deinterleave(row, even, odd);
    }
}

/// Interleaves output halves back into rows: `even[c]` and `odd[c]` hold the even and odd
/// columns of plane `c`, whose first `n` columns are written.
#[inline(always)]
pub(super) fn merge(even: [&[f32]; 3], odd: [&[f32]; 3], n: usize, out: [&mut [f32]; 3]) {
    let (ne, no) = (n.div_ceil(2), n / 2);
    for ((e, d), o) in even.into_iter().zip(odd).zip(out) {
        let (e, o) = (&e[..ne], &mut o[..n]);
        crate::isp::simd::interleave(&e[..no], &d[..no], &mut o[..2 * no]);
        if ne > no {
            o[2 * no] = e[no];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_and_merge_round_trip() {
        for tw in [1usize, 2, 7, 8, 9, 16, 17, 31] {
            let tile: Vec<f32> = (0..tw * 3).map(|i| i as f32).collect();
            let s = Split::new(tw);
            let mut out = vec![f32::NAN; s.len(3)];
            split_tile(&tile, tw, 3, &mut out);
            for r in 0..3 {
                for x in 0..tw {
                    assert_eq!(out[s.base(r, x & 1) + x / 2], tile[r * tw + x], "tw {tw}");
                }
                let (e, o) = (win(&out, s, r, 0, 0, s.hw), win(&out, s, r, 1, 0, tw / 2));
                let mut back = vec![vec![0f32; tw]; 3];
                let [a, b, c] = &mut back[..] else {
                    unreachable!()
                };
                merge([e, e, e], [o, o, o], tw, [a, b, c]);
                assert_eq!(back[2], tile[r * tw..(r + 1) * tw], "tw {tw}");
            }
        }
    }

    #[test]
    fn spans_and_neighbours_name_the_right_columns() {
        for h in 0..2 {
            for xa in 1..6 {
                for xb in xa..12 {
                    let (i0, n) = span(xa, xb, h);
                    let cols: Vec<usize> = (i0..i0 + n).map(|i| 2 * i + h).collect();
                    let want: Vec<usize> = (xa..xb).filter(|x| x % 2 == h).collect();
                    assert_eq!(cols, want, "h {h} {xa}..{xb}");
                    for i in i0..i0 + n {
                        let x = 2 * i + h;
                        let r = (right_of(i, h) as usize) * 2 + (1 - h);
                        let l = (left_of(i, h) * 2 + (1 - h) as isize) as usize;
                        assert_eq!((l, r), (x - 1, x + 1));
                    }
                }
            }
        }
    }
}
