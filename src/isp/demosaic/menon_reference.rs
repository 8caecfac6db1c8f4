//! The whole-row form of [`super::menon`], as it was before the planes were split by column
//! parity: every stage computed at every site, both site kinds' outputs computed and one
//! picked. Kept as the test oracle the split form must match bit for bit.

// Stencils read neighbours at fixed offsets from the loop index; index form says that best.
#![allow(clippy::needless_range_loop)]

// The per-value helpers and constants are the split form's own: what this oracle checks is
// the schedule (which sites, which planes, which offsets), not the formulas.
use super::menon::{pick, side, sum_taps, RHO_EPS, RHO_HI, RHO_LO};
use super::{row_kind, RowKind, RowSink};
use crate::frame::BayerPattern;

/// Mirrored margin: the decision needs colour-difference gradients two rows further than
/// its own 5x5 window, which in turn need the 5-tap green estimates (6 in all), the refining
/// step two more; 10 also keeps the columns clear of the odd-width tail.
pub(super) const PAD: usize = super::menon::PAD;

#[derive(Default)]
pub(super) struct Planes {
    /// Horizontal colour difference c - G_h at red/blue sites, 0 at green sites.
    ch: Vec<f32>,
    /// Vertical colour difference c - G_v, 0 at green sites.
    cv: Vec<f32>,
    /// |ch(x) - ch(x+2)|, later reused for the refinement term `delta`.
    dh: Vec<f32>,
    /// |cv(y) - cv(y+2)|.
    dv: Vec<f32>,
    /// The decision at red/blue sites: 1 = horizontal, 0 = vertical.
    flag: Vec<f32>,
    /// The chosen colour difference: c - G at red/blue sites, 0 at green sites.
    k: Vec<f32>,
    /// Adaptive only: |c(x) - c(x+2)| of the CFA itself (same colour), horizontally.
    rh: Vec<f32>,
    /// Adaptive only: |c(y) - c(y+2)|.
    rv: Vec<f32>,
    /// Adaptive only: at red/blue sites, how far the output leans to Malvar (0 = Menon).
    wgt: Vec<f32>,
}

impl Planes {
    pub(super) fn reserve(&mut self, len: usize) {
        for p in [
            &mut self.ch,
            &mut self.cv,
            &mut self.dh,
            &mut self.dv,
            &mut self.k,
            &mut self.flag,
            &mut self.rh,
            &mut self.rv,
            &mut self.wgt,
        ] {
            if p.len() < len {
                p.resize(len, 0.0);
            }
        }
    }
}

#[inline(always)]
pub(super) fn run<const REFINE: bool, const ADAPT: bool, S: RowSink>(
    tile: &[f32],
    tw: usize,
    width: usize,
    rows: usize,
    pat: BayerPattern,
    out: &mut S,
    planes: &mut Planes,
) {
    let th = rows + 2 * PAD;
    let n = tw * th;
    let Planes {
        ch,
        cv,
        dh,
        dv,
        flag,
        k,
        rh,
        rv,
        wgt,
    } = planes;
    let (rh, rv, wgt) = (&mut rh[..n], &mut rv[..n], &mut wgt[..n]);
    let (ch, cv, dh, dv, flag, k) = (
        &mut ch[..n],
        &mut cv[..n],
        &mut dh[..n],
        &mut dv[..n],
        &mut flag[..n],
        &mut k[..n],
    );
    // Output rows are PAD..PAD+rows; each stage's row range is what the next one reads.
    let p = PAD;
    let (r_end, c_end) = (p + rows, tw);
    // Refining reads the decision stage's output two rows further out.
    let e = if REFINE { 2 } else { 0 };

    // 1. Directional green estimates, kept as colour differences.
    for r in p - 4 - e..r_end + 4 + e {
        let t = |dr: isize| &tile[((r as isize + dr) as usize) * tw..][..tw];
        let (u2, u1, m, d1, d2) = (t(-2), t(-1), t(0), t(1), t(2));
        let chr = &mut ch[r * tw..][..tw];
        let cvr = &mut cv[r * tw..][..tw];
        for x in 2..c_end - 2 {
            let c = m[x];
            let gh = 0.5 * (m[x - 1] + m[x + 1]) + 0.25 * (2.0 * c - m[x - 2] - m[x + 2]);
            let gv = 0.5 * (u1[x] + d1[x]) + 0.25 * (2.0 * c - u2[x] - d2[x]);
            chr[x] = c - gh;
            cvr[x] = c - gv;
        }
        let first_green = if row_kind(pat, r & 1).green_first {
            0
        } else {
            1
        };
        for x in (first_green..tw).step_by(2) {
            chr[x] = 0.0;
            cvr[x] = 0.0;
        }
    }

    // 2. Gradients of the colour differences, two samples apart (same colour).
    let (rows_h, rows_v) = (p - 4 - e..r_end + 4 + e, p - 4 - e..r_end + 2 + e);
    gradients(ch, cv, tw, c_end, rows_h.clone(), rows_v.clone(), dh, dv);

    // 2b. Adaptive: the same gradients of the CFA samples themselves (each colour against
    //     itself), the yardstick for how smooth the colour differences are.
    if ADAPT {
        gradients(tile, tile, tw, c_end, rows_h, rows_v, rh, rv);
    }

    // 3. Decision: weighted sums of the gradients over the 5x5 window (the paper's
    //    classifier), pick the direction with the smaller total. Adaptive: the same sums over
    //    the CFA's own gradients say how much smoother than the colours the chosen colour
    //    difference is; where it is not, the site leans towards bilinear.
    let (x0, n) = (4, c_end - 8);
    for r in p - 2 - e..r_end + 2 + e {
        let (h, v) = (taps_h(dh, tw, r, x0, n), taps_v(dv, tw, r, x0, n));
        let (qh, qv) = if ADAPT {
            (taps_h(rh, tw, r, x0, n), taps_v(rv, tw, r, x0, n))
        } else {
            (h, v)
        };
        let chr = win(ch, tw, r, x0, 0, n);
        let cvr = win(cv, tw, r, x0, 0, n);
        let kr = &mut k[r * tw + x0..][..n];
        let fr = &mut flag[r * tw + x0..][..n];
        let wr = &mut wgt[r * tw + x0..][..n];
        for i in 0..n {
            let sh = sum_taps(&h, i);
            let sv = sum_taps(&v, i);
            let horizontal = sv >= sh;
            kr[i] = pick(horizontal, chr[i], cvr[i]);
            fr[i] = if horizontal { 1.0 } else { 0.0 };
            if ADAPT {
                // Both sums, then a select: keeps the loop free of branches.
                let (qsh, qsv) = (sum_taps(&qh, i), sum_taps(&qv, i));
                let s = if horizontal { sh } else { sv };
                let q = if horizontal { qsh } else { qsv };
                let rho = s / (s + q + RHO_EPS);
                let w = ((rho - RHO_LO) * (1.0 / (RHO_HI - RHO_LO))).clamp(0.0, 1.0);
                wr[i] = w * w * (3.0 - 2.0 * w);
            }
        }
    }
    // 4. At green sites, delta = (vertical mean of K) - (horizontal mean of K): the difference
    //    between the two non-green colours there, which red/blue sites interpolate next.
    delta_rows::<ADAPT>(tile, k, tw, p - 1..r_end + 1, 5, c_end, dh, rh, rv);

    // 4b. Refining (the paper's section IV): green at red/blue sites again, from a 3-tap mean
    //     of the colour difference along the chosen direction, now that the neighbouring
    //     green sites have estimates of that colour too; then delta again from the new K.
    if REFINE {
        let k2 = &mut *ch;
        for r in p - 2..r_end + 2 {
            let (x0, n) = (6, c_end - 12);
            let (u2, d2) = (win(k, tw, r - 2, x0, 0, n), win(k, tw, r + 2, x0, 0, n));
            let (l2, m, r2) = (
                win(k, tw, r, x0, -2, n),
                win(k, tw, r, x0, 0, n),
                win(k, tw, r, x0, 2, n),
            );
            let fr = win(flag, tw, r, x0, 0, n);
            let out = &mut k2[r * tw + x0..][..n];
            for i in 0..n {
                let side = pick(fr[i] > 0.5, l2[i] + r2[i], u2[i] + d2[i]);
                // Neighbour differences are themselves means of K: (K + K(+-2)) / 2.
                out[i] = (2.0 * m[i] + 0.5 * side) * (1.0 / 3.0);
            }
        }
        delta_rows::<ADAPT>(tile, k2, tw, p - 1..r_end + 1, 7, c_end, cv, rh, rv);
    }

    // 5. Output. With refining, green and the colours at green sites use the refined K,
    //    and the opposite colour at red/blue sites is a 3-tap mean of its old estimate and
    //    the two refined neighbours.
    let (kk, d2): (&[f32], &[f32]) = if REFINE { (&*ch, &*cv) } else { (&*k, &*dh) };
    for j in 0..rows {
        let r = j + p;
        let ri = r as isize;
        let src = OutRows {
            hm: row_at(rh, ri, tw),
            vm: row_at(rv, ri, tw),
            tu: row_at(tile, ri - 1, tw),
            td: row_at(tile, ri + 1, tw),
            t: &tile[r * tw..][..tw],
            wu: row_at(wgt, ri - 1, tw),
            w0: row_at(wgt, ri, tw),
            wd: row_at(wgt, ri + 1, tw),
            du: row_at(dh, ri - 1, tw),
            d0: row_at(dh, ri, tw),
            dd: row_at(dh, ri + 1, tw),
            flag: row_at(flag, ri, tw),
            ku: row_at(kk, ri - 1, tw),
            k0: row_at(kk, ri, tw),
            kd: row_at(kk, ri + 1, tw),
            d2u: row_at(d2, ri - 1, tw),
            d20: row_at(d2, ri, tw),
            d2d: row_at(d2, ri + 1, tw),
        };
        let kind: RowKind = row_kind(pat, r & 1);
        // Tile column parity of the row's green sites (PAD is even).
        let green_parity = usize::from(!kind.green_first);
        let (ba, rest) = dv.split_at_mut(width);
        let (bg, rest) = rest.split_at_mut(width);
        let bb = &mut rest[..width];
        out_planes::<REFINE, ADAPT>(&src, width, green_parity, [ba, bg, bb]);
        if kind.a == crate::frame::RED {
            out.put(j, 0, [&*ba, &*bg, &*bb]);
        } else {
            out.put(j, 0, [&*bb, &*bg, &*ba]);
        }
    }
}

/// `n` values of row `r` of a plane from column `x0 + dx`. Loops index these windows from 0,
/// so every access is provably in bounds and the loop vectorises.
#[inline(always)]
fn win(plane: &[f32], tw: usize, r: usize, x0: usize, dx: isize, n: usize) -> &[f32] {
    &plane[(r * tw + x0).wrapping_add_signed(dx)..][..n]
}

/// The eight taps of the classifier's horizontal sum around row `r` (rows r-2..=r+2), as
/// windows in [`sum_taps`]'s order.
#[inline(always)]
fn taps_h(pl: &[f32], tw: usize, r: usize, x0: usize, n: usize) -> [&[f32]; 8] {
    [
        win(pl, tw, r, x0, 0, n),
        win(pl, tw, r, x0, -2, n),
        win(pl, tw, r - 1, x0, -1, n),
        win(pl, tw, r + 1, x0, -1, n),
        win(pl, tw, r - 2, x0, 0, n),
        win(pl, tw, r - 2, x0, -2, n),
        win(pl, tw, r + 2, x0, 0, n),
        win(pl, tw, r + 2, x0, -2, n),
    ]
}

/// The eight taps of the classifier's vertical sum (rows r-2..=r of a plane whose row y holds
/// the gradient between y and y+2), in [`sum_taps`]'s order.
#[inline(always)]
fn taps_v(pl: &[f32], tw: usize, r: usize, x0: usize, n: usize) -> [&[f32]; 8] {
    [
        win(pl, tw, r, x0, 0, n),
        win(pl, tw, r - 2, x0, 0, n),
        win(pl, tw, r - 1, x0, -1, n),
        win(pl, tw, r - 1, x0, 1, n),
        win(pl, tw, r, x0, -2, n),
        win(pl, tw, r - 2, x0, -2, n),
        win(pl, tw, r, x0, 2, n),
        win(pl, tw, r - 2, x0, 2, n),
    ]
}

/// |h(x) - h(x + 2)| over rows `rows_h` into `out_h` and |v(r) - v(r + 2)| over rows `rows_v`
/// into `out_v`: gradients between same-colour samples, horizontally and vertically.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn gradients(
    h: &[f32],
    v: &[f32],
    tw: usize,
    c_end: usize,
    rows_h: std::ops::Range<usize>,
    rows_v: std::ops::Range<usize>,
    out_h: &mut [f32],
    out_v: &mut [f32],
) {
    for r in rows_h {
        let a = &h[r * tw..][..tw];
        let o = &mut out_h[r * tw..][..tw];
        for x in 2..c_end - 4 {
            o[x] = (a[x] - a[x + 2]).abs();
        }
    }
    for r in rows_v {
        let a = &v[r * tw..][..tw];
        let b = &v[(r + 2) * tw..][..tw];
        let o = &mut out_v[r * tw..][..tw];
        for x in 2..c_end - 2 {
            o[x] = (a[x] - b[x]).abs();
        }
    }
}

/// Step 4 over tile rows `rows`: at green sites, delta = (vertical mean of K) - (horizontal
/// mean of K) into `out`, from column `margin` to `c_end - margin`; edge-aware when `ADAPT`
/// (which also leaves the row and column means in `rh`, `rv`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn delta_rows<const ADAPT: bool>(
    tile: &[f32],
    k: &[f32],
    tw: usize,
    rows: std::ops::Range<usize>,
    margin: usize,
    c_end: usize,
    out: &mut [f32],
    rh: &mut [f32],
    rv: &mut [f32],
) {
    for r in rows {
        let (u, m, d) = (
            &k[(r - 1) * tw..][..tw],
            &k[r * tw..][..tw],
            &k[(r + 1) * tw..][..tw],
        );
        let del = &mut out[r * tw..][..tw];
        if ADAPT {
            let t = |dr: usize| &tile[(r + dr - 1) * tw..][..tw];
            let (hm, vm) = (&mut rh[r * tw..][..tw], &mut rv[r * tw..][..tw]);
            edge_aware_delta(
                [t(0), t(1), t(2)],
                [u, m, d],
                margin,
                &mut del[..c_end - margin],
                hm,
                vm,
            );
        } else {
            for x in margin..c_end - margin {
                del[x] = 0.5 * (u[x] + d[x]) - 0.5 * (m[x - 1] + m[x + 1]);
            }
        }
    }
}

/// Delta at green sites (vertical minus horizontal mean of K), each mean weighted by
/// [`side`]. `t*` are the tile rows above, at and below; `u, m, d` the K rows. Writes
/// columns `x0..` of `out`, and the two means into `hm`, `vm` (the colours a green site
/// takes from its row and its column); values at red/blue sites are not read.
#[inline(always)]
fn edge_aware_delta(
    [tu, tm, td]: [&[f32]; 3],
    [u, m, d]: [&[f32]; 3],
    x0: usize,
    out: &mut [f32],
    hm: &mut [f32],
    vm: &mut [f32],
) {
    let n = out.len();
    for x in x0..n {
        let g = tm[x];
        let (kl, kr) = (m[x - 1], m[x + 1]);
        let wl = side(g, tm[x - 1] - kl, tm[x + 1] - kr);
        let (ku, kd) = (u[x], d[x]);
        let wu = side(g, tu[x] - ku, td[x] - kd);
        let (h, v) = (kr + wl * (kl - kr), kd + wu * (ku - kd));
        hm[x] = h;
        vm[x] = v;
        out[x] = v - h;
    }
}

/// Row `r` of a plane; the stage bounds above keep `r` in range.
#[inline(always)]
fn row_at(plane: &[f32], r: isize, tw: usize) -> &[f32] {
    &plane[r as usize * tw..][..tw]
}

struct OutRows<'a> {
    /// Adaptive: the edge-aware row and column means of K at green sites.
    hm: &'a [f32],
    vm: &'a [f32],
    /// Tile rows above and below.
    tu: &'a [f32],
    td: &'a [f32],
    t: &'a [f32],
    wu: &'a [f32],
    w0: &'a [f32],
    wd: &'a [f32],
    ku: &'a [f32],
    k0: &'a [f32],
    kd: &'a [f32],
    du: &'a [f32],
    d0: &'a [f32],
    dd: &'a [f32],
    flag: &'a [f32],
    d2u: &'a [f32],
    d20: &'a [f32],
    d2d: &'a [f32],
}

/// `n` values of a row from column `x0 + dx`.
#[inline(always)]
fn at(row: &[f32], x0: usize, dx: isize, n: usize) -> &[f32] {
    &row[x0.wrapping_add_signed(dx)..][..n]
}

/// One output row as three planes: the row's own colour `a`, green, and the other colour `b`.
/// Every column is computed both as a green site and as a colour site, and the one it is
/// picked by its parity (`green_parity`): whole-row loops over contiguous columns vectorise,
/// pixel pairs with interleaved output do not.
#[inline(always)]
fn out_planes<const REFINE: bool, const ADAPT: bool>(
    rows: &OutRows,
    n: usize,
    green_parity: usize,
    [oa, og, ob]: [&mut [f32]; 3],
) {
    let (oa, og, ob) = (&mut oa[..n], &mut og[..n], &mut ob[..n]);
    let x0 = PAD;
    let (t, tl, tr) = (
        at(rows.t, x0, 0, n),
        at(rows.t, x0, -1, n),
        at(rows.t, x0, 1, n),
    );
    let (tu, td) = (at(rows.tu, x0, 0, n), at(rows.td, x0, 0, n));
    let (tul, tur, tdl, tdr) = (
        at(rows.tu, x0, -1, n),
        at(rows.tu, x0, 1, n),
        at(rows.td, x0, -1, n),
        at(rows.td, x0, 1, n),
    );
    let (hm, vm) = (at(rows.hm, x0, 0, n), at(rows.vm, x0, 0, n));
    let (w0, wl, wr, wu, wd) = (
        at(rows.w0, x0, 0, n),
        at(rows.w0, x0, -1, n),
        at(rows.w0, x0, 1, n),
        at(rows.wu, x0, 0, n),
        at(rows.wd, x0, 0, n),
    );
    let (k0, kl, kr, ku, kd) = (
        at(rows.k0, x0, 0, n),
        at(rows.k0, x0, -1, n),
        at(rows.k0, x0, 1, n),
        at(rows.ku, x0, 0, n),
        at(rows.kd, x0, 0, n),
    );
    let (dl, dr, du, dd) = (
        at(rows.d0, x0, -1, n),
        at(rows.d0, x0, 1, n),
        at(rows.du, x0, 0, n),
        at(rows.dd, x0, 0, n),
    );
    let (d2l, d2r, d2u, d2d) = (
        at(rows.d20, x0, -1, n),
        at(rows.d20, x0, 1, n),
        at(rows.d2u, x0, 0, n),
        at(rows.d2d, x0, 0, n),
    );
    let flag = at(rows.flag, x0, 0, n);
    for i in 0..n {
        let green = (i & 1) == green_parity;
        let v = t[i];
        let horizontal = flag[i] > 0.5;
        // As a green site: the row colour from its row neighbours' differences, the other
        // from the column's.
        let (ga, gb) = if ADAPT {
            // Edge-aware: each neighbour's colour difference counts by how close its green
            // is to this site's, so a colour edge beside the site does not bleed across it.
            (v + hm[i], v + vm[i])
        } else {
            (v + 0.5 * (kl[i] + kr[i]), v + 0.5 * (ku[i] + kd[i]))
        };
        // As a colour site: green from the chosen difference, the opposite colour from delta
        // along the chosen direction (delta changes sign between rows: a-rows hold b - a,
        // b-rows a - b).
        let cg = v - k0[i];
        let diff = if ADAPT {
            let (n1, n2) = (
                pick(horizontal, tl[i], tu[i]),
                pick(horizontal, tr[i], td[i]),
            );
            let s = side(cg, n1, n2);
            let (l, r) = (
                pick(horizontal, dl[i], du[i]),
                pick(horizontal, dr[i], dd[i]),
            );
            let m = r + s * (l - r);
            if REFINE {
                let (l2, r2) = (
                    pick(horizontal, d2l[i], d2u[i]),
                    pick(horizontal, d2r[i], d2d[i]),
                );
                let m2 = r2 + s * (l2 - r2);
                let dh = (m + 2.0 * m2) * (1.0 / 3.0);
                let dv = (-m - 2.0 * m2) * (1.0 / 3.0);
                if horizontal {
                    dh
                } else {
                    dv
                }
            } else if horizontal {
                m
            } else {
                -m
            }
        } else {
            let horiz = 0.5 * (dl[i] + dr[i]);
            let vert = -0.5 * (du[i] + dd[i]);
            let mut diff = if horizontal { horiz } else { vert };
            if REFINE {
                let h2 = d2l[i] + d2r[i];
                let v2 = -(d2u[i] + d2d[i]);
                diff = (diff + if horizontal { h2 } else { v2 }) * (1.0 / 3.0);
            }
            diff
        };
        let cb = v + diff;
        let (pa, pg, pb) = if green { (ga, v, gb) } else { (v, cg, cb) };
        if ADAPT {
            // Bilinear at both sites, the fallback where the colours are locally
            // uncorrelated.
            let lr = tl[i] + tr[i];
            let ud = tu[i] + td[i];
            let (bilg_a, bilg_b) = (0.5 * lr, 0.5 * ud);
            let bilc_g = 0.25 * (lr + ud);
            let bilc_b = 0.25 * ((tul[i] + tur[i]) + (tdl[i] + tdr[i]));
            let wg = 0.25 * ((wl[i] + wr[i]) + (wu[i] + wd[i]));
            let (ba, bg, bb, wt) = if green {
                (bilg_a, v, bilg_b, wg)
            } else {
                (v, bilc_g, bilc_b, w0[i])
            };
            oa[i] = pa + wt * (ba - pa);
            og[i] = pg + wt * (bg - pg);
            ob[i] = pb + wt * (bb - pb);
        } else {
            oa[i] = pa;
            og[i] = pg;
            ob[i] = pb;
        }
    }
}
