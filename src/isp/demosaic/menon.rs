//! Menon, Andriani, Calvagno, "Demosaicing With Directional Filtering and a posteriori
//! Decision", IEEE TIP 16(1), 2007, with and without its refining step.
//!
//! Green at red/blue sites is estimated twice, horizontally and vertically, each with the
//! 5-tap filter [-1/4, 1/2, 1/2, 1/2, -1/4] (average of the two greens plus a Laplacian of the
//! site's own colour). The direction whose colour difference (red or blue minus green) varies
//! less across a 5x5 neighbourhood wins: colour differences are smooth along edges, so this
//! picks the interpolation along the edge rather than across it. Red and blue are then filled
//! as green plus a bilinearly interpolated colour difference, along the chosen direction at
//! the red/blue sites.
//!
//! With `ADAPT` (`Method::MenonAdaptive`) two things change. The two-neighbour means of K
//! (red/blue at green sites, and delta) weight each neighbour by the inverse square of its
//! green's distance from the site's green ([`side`]). And the decision stage also sums the
//! CFA's own same-colour gradients with the classifier's stencil: where the chosen colour
//! difference varies as much as the colours themselves, the site blends towards bilinear.
//!
//! Schedule: stages are whole-plane passes over the band's padded tile, each covering only the
//! rows and columns later passes read. Every quantity lives at one kind of site: the colour
//! differences, their gradients, the decision and the bilinear weight at red/blue sites,
//! delta and the edge-aware means at green sites. So every plane, the tile included, is
//! stored split by column parity ([`super::split`]): a tile row is its even columns, then its odd
//! ones. In a row the red/blue sites are then one contiguous half and the green sites the
//! other, each stage runs over the half it needs with contiguous loads, and the stencils keep
//! their shape (a step of two columns is one index; a step of one is the other half, at the
//! same index or one off). Computed over whole rows, half of every stage's work was at sites
//! that never read it, and the output computed both site kinds at every pixel; the split
//! form does each once (`menon_reference`, the whole-row form, is the test oracle it matches
//! bit for bit). Planes hold colour *differences* (`K = c - G`), from which green and the
//! other colours follow.

// Stencils read neighbours at fixed offsets from the loop index; index form says that best.
#![allow(clippy::needless_range_loop)]

use super::split::{colour_parity, left_of, put_sites, right_of, span, win, win_mut, Split};
use super::{row_kind, RowKind, RowSink};
use crate::frame::BayerPattern;

/// Mirrored margin: the decision needs colour-difference gradients two rows further than
/// its own 5x5 window, which in turn need the 5-tap green estimates (6 in all), the refining
/// step two more; 10 also keeps the columns clear of the odd-width tail.
pub(super) const PAD: usize = 10;

#[derive(Default)]
pub(super) struct Planes {
    /// Horizontal colour difference c - G_h at red/blue sites; with refining, later the
    /// refined K.
    ch: Vec<f32>,
    /// Vertical colour difference c - G_v at red/blue sites; with refining, the second delta
    /// at green sites.
    cv: Vec<f32>,
    /// |ch(x) - ch(x+2)| at red/blue sites; delta at green sites.
    dh: Vec<f32>,
    /// |cv(y) - cv(y+2)| at red/blue sites.
    dv: Vec<f32>,
    /// The decision at red/blue sites: 1 = horizontal, 0 = vertical.
    flag: Vec<f32>,
    /// The chosen colour difference c - G at red/blue sites.
    k: Vec<f32>,
    /// Adaptive only: |c(x) - c(x+2)| of the CFA itself (same colour) at red/blue sites; the
    /// edge-aware row mean of K at green sites.
    rh: Vec<f32>,
    /// Adaptive only: |c(y) - c(y+2)| at red/blue sites; the column mean of K at green sites.
    rv: Vec<f32>,
    /// Adaptive only: at red/blue sites, how far the output leans to bilinear (0 = Menon).
    wgt: Vec<f32>,
    /// One output row: three colours' halves of each parity.
    out: Vec<f32>,
}

impl Planes {
    /// Room for a tile of `th` rows of `tw` columns.
    pub(super) fn reserve(&mut self, th: usize, tw: usize) {
        let s = Split::new(tw);
        let len = s.len(th);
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
        let out = 6 * s.hw;
        if self.out.len() < out {
            self.out.resize(out, 0.0);
        }
    }
}

#[inline(always)]
pub(super) fn run<const REFINE: bool, const ADAPT: bool, S: RowSink>(
    t: &[f32],
    tw: usize,
    width: usize,
    rows: usize,
    pat: BayerPattern,
    out: &mut S,
    planes: &mut Planes,
) {
    let th = rows + 2 * PAD;
    let s = Split::new(tw);
    let len = s.len(th);
    let t = &t[..len];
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
        out: orow,
    } = planes;
    let (rh, rv, wgt) = (&mut rh[..len], &mut rv[..len], &mut wgt[..len]);
    let (ch, cv, dh, dv, flag, k) = (
        &mut ch[..len],
        &mut cv[..len],
        &mut dh[..len],
        &mut dv[..len],
        &mut flag[..len],
        &mut k[..len],
    );
    // Output rows are PAD..PAD+rows; each stage's row range is what the next one reads.
    let p = PAD;
    let (r_end, c_end) = (p + rows, tw);
    // Refining reads the decision stage's output two rows further out.
    let e = if REFINE { 2 } else { 0 };

    // 1. Directional green estimates, kept as colour differences, at red/blue sites.
    for r in p - 4 - e..r_end + 4 + e {
        let (h, g) = (colour_parity(pat, r), 1 - colour_parity(pat, r));
        let (i0, n) = span(2, c_end - 2, h);
        let at =
            |dr: isize, half: usize, i: isize| win(t, s, r.wrapping_add_signed(dr), half, i, n);
        let c0 = i0 as isize;
        let (m, l1, r1, l2, r2) = (
            at(0, h, c0),
            at(0, g, left_of(i0, h)),
            at(0, g, right_of(i0, h)),
            at(0, h, c0 - 1),
            at(0, h, c0 + 1),
        );
        let (u1, d1, u2, d2) = (at(-1, h, c0), at(1, h, c0), at(-2, h, c0), at(2, h, c0));
        let chr = win_mut(ch, s, r, h, i0, n);
        let cvr = win_mut(cv, s, r, h, i0, n);
        for i in 0..n {
            let c = m[i];
            let gh = 0.5 * (l1[i] + r1[i]) + 0.25 * (2.0 * c - l2[i] - r2[i]);
            let gv = 0.5 * (u1[i] + d1[i]) + 0.25 * (2.0 * c - u2[i] - d2[i]);
            chr[i] = c - gh;
            cvr[i] = c - gv;
        }
    }

    // 2. Gradients of the colour differences, two samples apart (same colour).
    let (rows_h, rows_v) = (p - 4 - e..r_end + 4 + e, p - 4 - e..r_end + 2 + e);
    gradients(
        ch,
        cv,
        s,
        pat,
        c_end,
        rows_h.clone(),
        rows_v.clone(),
        dh,
        dv,
    );

    // 2b. Adaptive: the same gradients of the CFA samples themselves (each colour against
    //     itself), the yardstick for how smooth the colour differences are.
    if ADAPT {
        gradients(t, t, s, pat, c_end, rows_h, rows_v, rh, rv);
    }

    // 3. Decision at red/blue sites: weighted sums of the gradients over the 5x5 window (the
    //    paper's classifier), pick the direction with the smaller total. Adaptive: the same
    //    sums over the CFA's own gradients say how much smoother than the colours the chosen
    //    colour difference is; where it is not, the site leans towards bilinear.
    for r in p - 2 - e..r_end + 2 + e {
        let h = colour_parity(pat, r);
        let (i0, n) = span(4, c_end - 4, h);
        let (hs, vs) = (taps_h(dh, s, r, h, i0, n), taps_v(dv, s, r, h, i0, n));
        let (qh, qv) = if ADAPT {
            (taps_h(rh, s, r, h, i0, n), taps_v(rv, s, r, h, i0, n))
        } else {
            (hs, vs)
        };
        let chr = win(ch, s, r, h, i0 as isize, n);
        let cvr = win(cv, s, r, h, i0 as isize, n);
        let kr = win_mut(k, s, r, h, i0, n);
        let fr = win_mut(flag, s, r, h, i0, n);
        let wr = win_mut(wgt, s, r, h, i0, n);
        for i in 0..n {
            let sh = sum_taps(&hs, i);
            let sv = sum_taps(&vs, i);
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
    delta_rows::<ADAPT>(t, k, s, pat, p - 1..r_end + 1, 5, c_end, dh, rh, rv);

    // 4b. Refining (the paper's section IV): green at red/blue sites again, from a 3-tap mean
    //     of the colour difference along the chosen direction, now that the neighbouring
    //     green sites have estimates of that colour too; then delta again from the new K.
    if REFINE {
        let k2 = &mut *ch;
        for r in p - 2..r_end + 2 {
            let h = colour_parity(pat, r);
            let (i0, n) = span(6, c_end - 6, h);
            let c0 = i0 as isize;
            let (u2, d2) = (win(k, s, r - 2, h, c0, n), win(k, s, r + 2, h, c0, n));
            let (l2, m, r2) = (
                win(k, s, r, h, c0 - 1, n),
                win(k, s, r, h, c0, n),
                win(k, s, r, h, c0 + 1, n),
            );
            let fr = win(flag, s, r, h, c0, n);
            let out = win_mut(k2, s, r, h, i0, n);
            for i in 0..n {
                let side = pick(fr[i] > 0.5, l2[i] + r2[i], u2[i] + d2[i]);
                // Neighbour differences are themselves means of K: (K + K(+-2)) / 2.
                out[i] = (2.0 * m[i] + 0.5 * side) * (1.0 / 3.0);
            }
        }
        delta_rows::<ADAPT>(t, k2, s, pat, p - 1..r_end + 1, 7, c_end, cv, rh, rv);
    }

    // 5. Output. With refining, green and the colours at green sites use the refined K,
    //    and the opposite colour at red/blue sites is a 3-tap mean of its old estimate and
    //    the two refined neighbours.
    let (kk, d2): (&[f32], &[f32]) = if REFINE { (&*ch, &*cv) } else { (&*k, &*dh) };
    let src = Sources {
        t,
        kk,
        d: dh,
        d2,
        hm: rh,
        vm: rv,
        flag,
        wgt,
        s,
    };
    let halves = &mut orow[..6 * s.hw];
    for j in 0..rows {
        let r = j + p;
        let kind: RowKind = row_kind(pat, r & 1);
        let h = colour_parity(pat, r);
        let g = 1 - h;
        // Output column o is tile column PAD + o, of the same parity (PAD is even).
        let (gi0, gn) = span(p, p + width, g);
        let (ci0, cn) = span(p, p + width, h);
        let hw = s.hw;
        let (green_out, colour_out) = halves.split_at_mut(3 * hw);
        green_sites::<ADAPT>(&src, r, g, gi0, thirds_mut(green_out, hw, gn));
        colour_sites::<REFINE, ADAPT>(&src, r, h, ci0, thirds_mut(colour_out, hw, cn));
        let (green, colour) = (thirds(green_out, hw), thirds(colour_out, hw));
        put_sites(
            out,
            j,
            0,
            width,
            g,
            kind.a == crate::frame::RED,
            green,
            colour,
        );
    }
}

/// The three `hw`-float planes of an output half row.
#[inline(always)]
fn thirds(h: &[f32], hw: usize) -> [&[f32]; 3] {
    [&h[..hw], &h[hw..2 * hw], &h[2 * hw..3 * hw]]
}

/// The first `n` floats of each of the three planes of an output half row, to write.
#[inline(always)]
fn thirds_mut(h: &mut [f32], hw: usize, n: usize) -> [&mut [f32]; 3] {
    let (a, rest) = h.split_at_mut(hw);
    let (b, c) = rest.split_at_mut(hw);
    [&mut a[..n], &mut b[..n], &mut c[..n]]
}

/// Adaptive: `rho` (colour-difference gradient over itself plus the CFA's gradient, along
/// the chosen direction) at which the blend towards bilinear starts and where it is complete,
/// and the floor that keeps flat areas at Menon. Tuned on Kodak24 against the saturated set.
pub(super) const RHO_LO: f32 = 0.35;
pub(super) const RHO_HI: f32 = 0.65;
pub(super) const RHO_EPS: f32 = 0.1;
/// Adaptive: floor of the green differences in [`side`] (on the 0..1 scale), so that in
/// smooth areas the two neighbours count about equally.
const SIDE_EPS: f32 = 0.1;

/// The eight taps of the classifier's horizontal sum around red/blue site row `r` (rows
/// r-2..=r+2, columns x-2..=x), as windows of the span from `i0` of half `h`, in
/// [`sum_taps`]'s order. The rows one off hold the other colour at columns one off.
#[inline(always)]
fn taps_h(pl: &[f32], s: Split, r: usize, h: usize, i0: usize, n: usize) -> [&[f32]; 8] {
    let (c0, l) = (i0 as isize, left_of(i0, h));
    let g = 1 - h;
    [
        win(pl, s, r, h, c0, n),
        win(pl, s, r, h, c0 - 1, n),
        win(pl, s, r - 1, g, l, n),
        win(pl, s, r + 1, g, l, n),
        win(pl, s, r - 2, h, c0, n),
        win(pl, s, r - 2, h, c0 - 1, n),
        win(pl, s, r + 2, h, c0, n),
        win(pl, s, r + 2, h, c0 - 1, n),
    ]
}

/// The eight taps of the classifier's vertical sum (rows r-2..=r of a plane whose row y holds
/// the gradient between y and y+2), in [`sum_taps`]'s order.
#[inline(always)]
fn taps_v(pl: &[f32], s: Split, r: usize, h: usize, i0: usize, n: usize) -> [&[f32]; 8] {
    let c0 = i0 as isize;
    let g = 1 - h;
    [
        win(pl, s, r, h, c0, n),
        win(pl, s, r - 2, h, c0, n),
        win(pl, s, r - 1, g, left_of(i0, h), n),
        win(pl, s, r - 1, g, right_of(i0, h), n),
        win(pl, s, r, h, c0 - 1, n),
        win(pl, s, r - 2, h, c0 - 1, n),
        win(pl, s, r, h, c0 + 1, n),
        win(pl, s, r - 2, h, c0 + 1, n),
    ]
}

/// The classifier's sum at window index `i`: the first two taps weigh 3, the rest 1 (taps
/// from [`taps_h`] or [`taps_v`]).
#[inline(always)]
pub(super) fn sum_taps(t: &[&[f32]; 8], i: usize) -> f32 {
    3.0 * (t[0][i] + t[1][i]) + t[2][i] + t[3][i] + t[4][i] + t[5][i] + t[6][i] + t[7][i]
}

/// `if c { a } else { b }` as bit operations. Written as a select of two loads, LLVM turns
/// it into a load from a selected address, which the vectoriser can only do lane by lane.
#[inline(always)]
pub(super) fn pick(c: bool, a: f32, b: f32) -> f32 {
    let m = u32::from(c).wrapping_neg();
    f32::from_bits(b.to_bits() ^ ((a.to_bits() ^ b.to_bits()) & m))
}

/// Weight of the first of two neighbours (greens `g1`, `g2`) for a site whose green is
/// `g0`: inverse-square in the green difference, so across a colour edge the neighbour on
/// the site's own side wins; equal differences give one half.
#[inline(always)]
pub(super) fn side(g0: f32, g1: f32, g2: f32) -> f32 {
    let (d1, d2) = ((g0 - g1).abs() + SIDE_EPS, (g0 - g2).abs() + SIDE_EPS);
    let (e1, e2) = (d2 * d2, d1 * d1);
    e1 / (e1 + e2)
}

/// At the red/blue sites of each row: |h(x) - h(x + 2)| over rows `rows_h` into `out_h` and
/// |v(r) - v(r + 2)| over rows `rows_v` into `out_v`, gradients between same-colour samples.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn gradients(
    hp: &[f32],
    vp: &[f32],
    s: Split,
    pat: BayerPattern,
    c_end: usize,
    rows_h: std::ops::Range<usize>,
    rows_v: std::ops::Range<usize>,
    out_h: &mut [f32],
    out_v: &mut [f32],
) {
    for r in rows_h {
        let h = colour_parity(pat, r);
        let (i0, n) = span(2, c_end - 4, h);
        let (a, b) = (
            win(hp, s, r, h, i0 as isize, n),
            win(hp, s, r, h, i0 as isize + 1, n),
        );
        let o = win_mut(out_h, s, r, h, i0, n);
        for i in 0..n {
            o[i] = (a[i] - b[i]).abs();
        }
    }
    for r in rows_v {
        let h = colour_parity(pat, r);
        let (i0, n) = span(2, c_end - 2, h);
        let (a, b) = (
            win(vp, s, r, h, i0 as isize, n),
            win(vp, s, r + 2, h, i0 as isize, n),
        );
        let o = win_mut(out_v, s, r, h, i0, n);
        for i in 0..n {
            o[i] = (a[i] - b[i]).abs();
        }
    }
}

/// Step 4 over tile rows `rows`, at green sites: delta = (vertical mean of K) - (horizontal
/// mean of K) into `out`, for columns `margin..c_end - margin`; edge-aware when `ADAPT`
/// (which also leaves the row and column means in `rh`, `rv`: the colours a green site takes
/// from its row and its column).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn delta_rows<const ADAPT: bool>(
    t: &[f32],
    k: &[f32],
    s: Split,
    pat: BayerPattern,
    rows: std::ops::Range<usize>,
    margin: usize,
    c_end: usize,
    out: &mut [f32],
    rh: &mut [f32],
    rv: &mut [f32],
) {
    for r in rows {
        // The green sites' half; their row neighbours are red/blue sites of this row, their
        // column neighbours red/blue sites of the rows above and below (at the same index).
        let g = 1 - colour_parity(pat, r);
        let h = 1 - g;
        let (j0, n) = span(margin, c_end - margin, g);
        let c0 = j0 as isize;
        let (kl, kr) = (
            win(k, s, r, h, left_of(j0, g), n),
            win(k, s, r, h, right_of(j0, g), n),
        );
        let (ku, kd) = (win(k, s, r - 1, g, c0, n), win(k, s, r + 1, g, c0, n));
        let del = win_mut(out, s, r, g, j0, n);
        if ADAPT {
            let tm = win(t, s, r, g, c0, n);
            let (tl, tr) = (
                win(t, s, r, h, left_of(j0, g), n),
                win(t, s, r, h, right_of(j0, g), n),
            );
            let (tu, td) = (win(t, s, r - 1, g, c0, n), win(t, s, r + 1, g, c0, n));
            let hm = win_mut(rh, s, r, g, j0, n);
            let vm = win_mut(rv, s, r, g, j0, n);
            for i in 0..n {
                let gr = tm[i];
                let wl = side(gr, tl[i] - kl[i], tr[i] - kr[i]);
                let wu = side(gr, tu[i] - ku[i], td[i] - kd[i]);
                let (hh, vv) = (kr[i] + wl * (kl[i] - kr[i]), kd[i] + wu * (ku[i] - kd[i]));
                hm[i] = hh;
                vm[i] = vv;
                del[i] = vv - hh;
            }
        } else {
            for i in 0..n {
                del[i] = 0.5 * (ku[i] + kd[i]) - 0.5 * (kl[i] + kr[i]);
            }
        }
    }
}

/// The planes the output reads.
struct Sources<'a> {
    /// The tile.
    t: &'a [f32],
    /// K at red/blue sites (refined, with refining).
    kk: &'a [f32],
    /// Delta at green sites, and with refining the second delta.
    d: &'a [f32],
    d2: &'a [f32],
    /// Adaptive: the edge-aware row and column means of K at green sites.
    hm: &'a [f32],
    vm: &'a [f32],
    flag: &'a [f32],
    wgt: &'a [f32],
    s: Split,
}

/// The output at the green sites of tile row `r` (half `g`, the span of `o`'s length from
/// `j0`): the row's own colour `a`, green, and the other colour `b`.
#[inline(always)]
fn green_sites<const ADAPT: bool>(
    src: &Sources,
    r: usize,
    g: usize,
    j0: usize,
    [oa, og, ob]: [&mut [f32]; 3],
) {
    let n = oa.len();
    let (og, ob) = (&mut og[..n], &mut ob[..n]);
    let (s, h) = (src.s, 1 - g);
    let (c0, l, rt) = (j0 as isize, left_of(j0, g), right_of(j0, g));
    let v = win(src.t, s, r, g, c0, n);
    let (tl, tr) = (win(src.t, s, r, h, l, n), win(src.t, s, r, h, rt, n));
    let (tu, td) = (
        win(src.t, s, r - 1, g, c0, n),
        win(src.t, s, r + 1, g, c0, n),
    );
    if ADAPT {
        let (hm, vm) = (win(src.hm, s, r, g, c0, n), win(src.vm, s, r, g, c0, n));
        let (wl, wr) = (win(src.wgt, s, r, h, l, n), win(src.wgt, s, r, h, rt, n));
        let (wu, wd) = (
            win(src.wgt, s, r - 1, g, c0, n),
            win(src.wgt, s, r + 1, g, c0, n),
        );
        for i in 0..n {
            let v = v[i];
            // Edge-aware: each neighbour's colour difference counts by how close its green
            // is to this site's, so a colour edge beside the site does not bleed across it.
            let (ga, gb) = (v + hm[i], v + vm[i]);
            // Bilinear, the fallback where the colours are locally uncorrelated.
            let (bilg_a, bilg_b) = (0.5 * (tl[i] + tr[i]), 0.5 * (tu[i] + td[i]));
            let wt = 0.25 * ((wl[i] + wr[i]) + (wu[i] + wd[i]));
            oa[i] = ga + wt * (bilg_a - ga);
            // The site's own sample blended with itself, not `v`: the same bits as blending
            // every channel (a -0.0 sample comes out +0.0), as the whole-row form did.
            #[allow(clippy::eq_op)]
            {
                og[i] = v + wt * (v - v);
            }
            ob[i] = gb + wt * (bilg_b - gb);
        }
    } else {
        let (kl, kr) = (win(src.kk, s, r, h, l, n), win(src.kk, s, r, h, rt, n));
        let (ku, kd) = (
            win(src.kk, s, r - 1, g, c0, n),
            win(src.kk, s, r + 1, g, c0, n),
        );
        for i in 0..n {
            let v = v[i];
            // The row colour from the row neighbours' differences, the other from the
            // column's.
            oa[i] = v + 0.5 * (kl[i] + kr[i]);
            og[i] = v;
            ob[i] = v + 0.5 * (ku[i] + kd[i]);
        }
    }
}

/// The output at the red/blue sites of tile row `r` (half `h`, the span of `o`'s length from
/// `i0`): the row's own colour `a`, green, and the other colour `b`.
#[inline(always)]
fn colour_sites<const REFINE: bool, const ADAPT: bool>(
    src: &Sources,
    r: usize,
    h: usize,
    i0: usize,
    [oa, og, ob]: [&mut [f32]; 3],
) {
    let n = oa.len();
    let (og, ob) = (&mut og[..n], &mut ob[..n]);
    let (s, g) = (src.s, 1 - h);
    let (c0, l, rt) = (i0 as isize, left_of(i0, h), right_of(i0, h));
    let t = src.t;
    let v = win(t, s, r, h, c0, n);
    let (tl, tr) = (win(t, s, r, g, l, n), win(t, s, r, g, rt, n));
    let (tu, td) = (win(t, s, r - 1, h, c0, n), win(t, s, r + 1, h, c0, n));
    let (tul, tur) = (win(t, s, r - 1, g, l, n), win(t, s, r - 1, g, rt, n));
    let (tdl, tdr) = (win(t, s, r + 1, g, l, n), win(t, s, r + 1, g, rt, n));
    let k0 = win(src.kk, s, r, h, c0, n);
    let flag = win(src.flag, s, r, h, c0, n);
    let w0 = win(src.wgt, s, r, h, c0, n);
    // Delta lives at the green sites around: this row's at columns one off, the rows above
    // and below at this column.
    let (dl, dr) = (win(src.d, s, r, g, l, n), win(src.d, s, r, g, rt, n));
    let (du, dd) = (
        win(src.d, s, r - 1, h, c0, n),
        win(src.d, s, r + 1, h, c0, n),
    );
    let (d2l, d2r) = (win(src.d2, s, r, g, l, n), win(src.d2, s, r, g, rt, n));
    let (d2u, d2d) = (
        win(src.d2, s, r - 1, h, c0, n),
        win(src.d2, s, r + 1, h, c0, n),
    );
    for i in 0..n {
        let v = v[i];
        let horizontal = flag[i] > 0.5;
        // Green from the chosen difference, the opposite colour from delta along the chosen
        // direction (delta changes sign between rows: a-rows hold b - a, b-rows a - b).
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
        if ADAPT {
            // Bilinear, the fallback where the colours are locally uncorrelated.
            let (lr, ud) = (tl[i] + tr[i], tu[i] + td[i]);
            let bilc_g = 0.25 * (lr + ud);
            let bilc_b = 0.25 * ((tul[i] + tur[i]) + (tdl[i] + tdr[i]));
            let wt = w0[i];
            // As at green sites: the sample blended with itself, for the same bits.
            #[allow(clippy::eq_op)]
            {
                oa[i] = v + wt * (v - v);
            }
            og[i] = cg + wt * (bilc_g - cg);
            ob[i] = cb + wt * (bilc_b - cb);
        } else {
            oa[i] = v;
            og[i] = cg;
            ob[i] = cb;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::menon_reference as reference;
    use super::*;

    /// Rows as the sink gets them, bit patterns.
    struct Collect {
        width: usize,
        rows: Vec<u32>,
    }

    impl RowSink for Collect {
        fn put(&mut self, j: usize, x0: usize, rgb: [&[f32]; 3]) {
            for (c, plane) in rgb.iter().enumerate() {
                for (i, v) in plane.iter().enumerate() {
                    self.rows[((j * self.width) + x0 + i) * 3 + c] = v.to_bits();
                }
            }
        }
    }

    fn tile(tw: usize, th: usize, seed: u64) -> Vec<f32> {
        // A smooth field with edges and noise, so every branch (both directions, blends
        // between 0 and 1) is taken.
        let mut x = seed;
        (0..tw * th)
            .map(|i| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let noise = (x >> 40) as f32 / (1u64 << 24) as f32;
                let (c, r) = ((i % tw) as f32, (i / tw) as f32);
                let edge = if (c * 0.37 + r * 0.61).sin() > 0.3 {
                    0.6
                } else {
                    0.1
                };
                (edge + 0.2 * noise + 0.1 * ((c + 2.0 * r) * 0.9).cos()).max(0.0)
            })
            .collect()
    }

    fn run_both<const REFINE: bool, const ADAPT: bool>(width: usize, rows: usize, seed: u64) {
        let (tw, th) = (width + 2 * PAD, rows + 2 * PAD);
        let t = tile(tw, th, seed);
        for pat in BayerPattern::ALL {
            let mut a = Collect {
                width,
                rows: vec![0; width * rows * 3],
            };
            let mut b = Collect {
                width,
                rows: vec![1; width * rows * 3],
            };
            let mut planes = Planes::default();
            planes.reserve(th, tw);
            let mut split = vec![0.0; Split::new(tw).len(th)];
            super::super::split::split_tile(&t, tw, th, &mut split);
            run::<REFINE, ADAPT, _>(&split, tw, width, rows, pat, &mut a, &mut planes);
            let mut old = reference::Planes::default();
            old.reserve(tw * th);
            reference::run::<REFINE, ADAPT, _>(&t, tw, width, rows, pat, &mut b, &mut old);
            if let Some(i) = (0..a.rows.len()).find(|&i| a.rows[i] != b.rows[i]) {
                panic!(
                    "{pat:?} {width}x{rows} refine={REFINE} adapt={ADAPT}: value {i} (row {}, \
                     column {}, channel {}) is {} against {}",
                    i / 3 / width,
                    i / 3 % width,
                    i % 3,
                    f32::from_bits(a.rows[i]),
                    f32::from_bits(b.rows[i])
                );
            }
        }
    }

    #[test]
    fn split_form_matches_the_whole_row_form_bit_for_bit() {
        for (w, rows) in [
            (2, 1),
            (3, 2),
            (5, 3),
            (8, 4),
            (13, 7),
            (32, 5),
            (33, 6),
            (64, 32),
        ] {
            run_both::<false, false>(w, rows, w as u64);
            run_both::<true, false>(w, rows, w as u64 + 1);
            run_both::<true, true>(w, rows, w as u64 + 2);
        }
    }
}
