//! Chessboard corner detection with sub-pixel refinement.
//!
//! Why this design: X-corners are found with the ChESS response (Bennett & Lasenby 2014), which
//! is high only where four alternating quadrants meet and is negative on edges and on the L-shaped
//! corners of the board's outline, so the outline never enters the grid. The board is then grown
//! cell by cell from a seed using only local predictions (the next corner continues the previous
//! step), which tolerates perspective and strong lens distortion, and accepted only if exactly
//! `cols x rows` corners form a complete, locally straight grid: a partial or ambiguous board is
//! reported as not found rather than returned mis-ordered. Sub-pixel positions come from the
//! gradient-orthogonality condition (every gradient near a corner is perpendicular to the vector
//! from the corner), solved by weighted least squares and iterated. Several ring radii are tried
//! so that small and blurred boards are found too.

use crate::{Error, Result};

/// Images larger than this (in pixels) are refused: the detector's scratch is sized from it.
const MAX_PIXELS: usize = 64 << 20;
/// At most this many corner candidates per radius, strongest first.
const MAX_CANDIDATES: usize = 4096;
/// Seeds tried per radius before giving up.
const MAX_SEEDS: usize = 48;

/// Inner-corner counts of a chessboard: `cols` along a row, `rows` down a column.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BoardSize {
    pub cols: usize,
    pub rows: usize,
}

impl BoardSize {
    /// Parses `COLSxROWS` (e.g. `9x6`).
    pub fn parse(s: &str) -> Result<Self> {
        let bad = || {
            Error::config(
                "board",
                format!("`{s}` is not COLSxROWS inner corners (e.g. 9x6), each 2..=64"),
            )
        };
        let (c, r) = s.split_once(['x', 'X']).ok_or_else(bad)?;
        let cols: usize = c.trim().parse().map_err(|_| bad())?;
        let rows: usize = r.trim().parse().map_err(|_| bad())?;
        if !(2..=64).contains(&cols) || !(2..=64).contains(&rows) {
            return Err(bad());
        }
        Ok(Self { cols, rows })
    }

    pub fn count(&self) -> usize {
        self.cols * self.rows
    }

    /// Board-frame corner positions (z = 0), row-major like the detector's output.
    pub fn object_points(&self, square: f64) -> Vec<[f64; 3]> {
        let mut v = Vec::with_capacity(self.count());
        for j in 0..self.rows {
            for i in 0..self.cols {
                v.push([i as f64 * square, j as f64 * square, 0.0]);
            }
        }
        v
    }
}

#[derive(Clone, Copy, Debug)]
struct Candidate {
    x: f32,
    y: f32,
    response: f32,
}

/// Reusable detector: scratch buffers are sized by the first image and reused for the next ones.
#[derive(Default)]
pub struct ChessboardDetector {
    width: usize,
    height: usize,
    smooth: Vec<f32>,
    tmp: Vec<f32>,
    response: Vec<f32>,
    gx: Vec<f32>,
    gy: Vec<f32>,
    candidates: Vec<Candidate>,
    buckets: Vec<Vec<u32>>,
}

impl ChessboardDetector {
    pub fn new() -> Self {
        Self::default()
    }

    /// Finds the inner corners of `board` in an 8-bit grey image, row-major (`cols` per row).
    /// Ok(None) when the board is not completely visible or not found.
    pub fn detect(
        &mut self,
        gray: &[u8],
        width: usize,
        height: usize,
        board: BoardSize,
    ) -> Result<Option<Vec<[f64; 2]>>> {
        if width < 16 || height < 16 || width.saturating_mul(height) > MAX_PIXELS {
            return Err(Error::Invalid(format!(
                "chessboard detection: image {width}x{height} is outside 16x16 ..= {MAX_PIXELS} pixels"
            )));
        }
        if gray.len() != width * height {
            return Err(Error::Invalid(format!(
                "chessboard detection: {} bytes for a {width}x{height} grey image",
                gray.len()
            )));
        }
        self.prepare(gray, width, height);
        let min_side = width.min(height);
        for radius in [5usize, 3, 8, 12, 18] {
            if radius * 12 > min_side {
                continue;
            }
            self.chess_response(radius);
            self.collect_candidates(radius);
            if self.candidates.len() < board.count() {
                continue;
            }
            if let Some(grid) = self.grow_board(board) {
                let mut pts: Vec<[f64; 2]> = grid
                    .iter()
                    .map(|&c| [self.candidates[c].x as f64, self.candidates[c].y as f64])
                    .collect();
                self.refine(&mut pts, board);
                if grid_is_consistent(&pts, board) {
                    return Ok(Some(pts));
                }
            }
        }
        Ok(None)
    }

    fn prepare(&mut self, gray: &[u8], width: usize, height: usize) {
        let n = width * height;
        self.width = width;
        self.height = height;
        for buf in [
            &mut self.smooth,
            &mut self.tmp,
            &mut self.response,
            &mut self.gx,
            &mut self.gy,
        ] {
            buf.clear();
            buf.resize(n, 0.0);
        }
        // Separable [1 4 6 4 1] / 16 with clamped borders: suppresses JPEG and sensor noise
        // before both the corner response and the gradients.
        let k = [1.0f32, 4.0, 6.0, 4.0, 1.0];
        for y in 0..height {
            let row = &gray[y * width..(y + 1) * width];
            for x in 0..width {
                let mut s = 0.0;
                for (t, w) in k.iter().enumerate() {
                    let xx = (x + t).saturating_sub(2).min(width - 1);
                    s += w * row[xx] as f32;
                }
                self.tmp[y * width + x] = s / 16.0;
            }
        }
        for y in 0..height {
            for x in 0..width {
                let mut s = 0.0;
                for (t, w) in k.iter().enumerate() {
                    let yy = (y + t).saturating_sub(2).min(height - 1);
                    s += w * self.tmp[yy * width + x];
                }
                self.smooth[y * width + x] = s / 16.0;
            }
        }
        for y in 1..height - 1 {
            for x in 1..width - 1 {
                let i = y * width + x;
                self.gx[i] = 0.5 * (self.smooth[i + 1] - self.smooth[i - 1]);
                self.gy[i] = 0.5 * (self.smooth[i + width] - self.smooth[i - width]);
            }
        }
    }

    /// ChESS: sum response - diff response - 16 * |ring mean - centre mean| on a 16-sample ring.
    fn chess_response(&mut self, radius: usize) {
        let (w, h) = (self.width, self.height);
        let r = radius as f64;
        let ring: [isize; 16] = std::array::from_fn(|k| {
            let a = std::f64::consts::TAU * k as f64 / 16.0;
            let dx = (r * a.cos()).round() as isize;
            let dy = (r * a.sin()).round() as isize;
            dy * w as isize + dx
        });
        self.response.fill(0.0);
        for y in radius..h - radius {
            for x in radius..w - radius {
                let c = (y * w + x) as isize;
                let s = |k: usize| self.smooth[(c + ring[k]) as usize];
                let v: [f32; 16] = std::array::from_fn(s);
                let mut sum = 0.0;
                for n in 0..4 {
                    sum += ((v[n] + v[n + 8]) - (v[n + 4] + v[n + 12])).abs();
                }
                let mut diff = 0.0;
                for n in 0..8 {
                    diff += (v[n] - v[n + 8]).abs();
                }
                let ring_mean = v.iter().sum::<f32>() / 16.0;
                let ci = c as usize;
                let centre = (self.smooth[ci]
                    + self.smooth[ci - 1]
                    + self.smooth[ci + 1]
                    + self.smooth[ci - w]
                    + self.smooth[ci + w])
                    / 5.0;
                self.response[ci] = sum - diff - 16.0 * (ring_mean - centre).abs();
            }
        }
    }

    fn collect_candidates(&mut self, radius: usize) {
        let (w, h) = (self.width, self.height);
        let max = self.response.iter().copied().fold(0.0f32, f32::max);
        let threshold = (0.05 * max).max(8.0);
        let nms = radius.max(3) as isize - 1;
        self.candidates.clear();
        let border = radius + 2;
        for y in border..h - border {
            for x in border..w - border {
                let i = y * w + x;
                let v = self.response[i];
                if v <= threshold {
                    continue;
                }
                let mut is_max = true;
                'win: for dy in -nms..=nms {
                    for dx in -nms..=nms {
                        if dx == 0 && dy == 0 {
                            continue;
                        }
                        let j = (i as isize + dy * w as isize + dx) as usize;
                        let o = self.response[j];
                        // Ties go to the earlier pixel so a plateau yields one candidate.
                        if o > v || (o == v && (dy < 0 || (dy == 0 && dx < 0))) {
                            is_max = false;
                            break 'win;
                        }
                    }
                }
                if !is_max {
                    continue;
                }
                // Parabolic peak interpolation for a sub-pixel start.
                let (l, r) = (self.response[i - 1], self.response[i + 1]);
                let (u, d) = (self.response[i - w], self.response[i + w]);
                let ox = peak_offset(l, v, r);
                let oy = peak_offset(u, v, d);
                self.candidates.push(Candidate {
                    x: x as f32 + ox,
                    y: y as f32 + oy,
                    response: v,
                });
            }
        }
        self.candidates
            .sort_by(|a, b| b.response.total_cmp(&a.response));
        self.candidates.truncate(MAX_CANDIDATES);
        // Spatial buckets for nearest-candidate queries.
        let cell = BUCKET;
        let (bw, bh) = (w.div_ceil(cell), h.div_ceil(cell));
        self.buckets.resize_with(bw * bh, Vec::new);
        for b in &mut self.buckets {
            b.clear();
        }
        for (k, c) in self.candidates.iter().enumerate() {
            let bx = (c.x as usize / cell).min(bw - 1);
            let by = (c.y as usize / cell).min(bh - 1);
            self.buckets[by * bw + bx].push(k as u32);
        }
    }

    /// Nearest unused candidate to `p` within `tol`.
    fn nearest(&self, p: [f32; 2], tol: f32, used: &[bool]) -> Option<usize> {
        let cell = BUCKET as f32;
        let bw = self.width.div_ceil(BUCKET);
        let bh = self.height.div_ceil(BUCKET);
        let x0 = ((p[0] - tol) / cell).floor().max(0.0) as usize;
        let y0 = ((p[1] - tol) / cell).floor().max(0.0) as usize;
        let x1 = (((p[0] + tol) / cell).floor().max(0.0) as usize).min(bw - 1);
        let y1 = (((p[1] + tol) / cell).floor().max(0.0) as usize).min(bh - 1);
        let mut best = None;
        let mut best_d = tol * tol;
        for by in y0..=y1.max(y0).min(bh - 1) {
            for bx in x0..=x1.max(x0).min(bw - 1) {
                for &k in &self.buckets[by * bw + bx] {
                    let k = k as usize;
                    if used[k] {
                        continue;
                    }
                    let c = &self.candidates[k];
                    let d = (c.x - p[0]).powi(2) + (c.y - p[1]).powi(2);
                    if d < best_d {
                        best_d = d;
                        best = Some(k);
                    }
                }
            }
        }
        best
    }

    /// Tries seeds in order of strength; returns candidate indices in board order.
    fn grow_board(&self, board: BoardSize) -> Option<Vec<usize>> {
        let n = self.candidates.len();
        let mut used = vec![false; n];
        let span = board.cols.max(board.rows) as isize;
        // Grid cells indexed from -span-1 ..= span+1 in both directions.
        let side = (2 * span + 3) as usize;
        let mut grid = vec![usize::MAX; side * side];
        for seed in 0..n.min(MAX_SEEDS) {
            let s = self.candidates[seed];
            // The two nearest neighbours in clearly different directions span the grid locally.
            let mut near: Vec<(f32, usize)> = (0..n)
                .filter(|&k| k != seed)
                .map(|k| {
                    let c = self.candidates[k];
                    ((c.x - s.x).powi(2) + (c.y - s.y).powi(2), k)
                })
                .collect();
            if near.len() < 4 {
                return None;
            }
            let nth = 8.min(near.len() - 1);
            near.select_nth_unstable_by(nth, |a, b| a.0.total_cmp(&b.0));
            near.truncate(9);
            near.sort_by(|a, b| a.0.total_cmp(&b.0));
            let (d1, a) = near[0];
            let ua = [self.candidates[a].x - s.x, self.candidates[a].y - s.y];
            let second = near[1..].iter().find(|&&(d2, b)| {
                let ub = [self.candidates[b].x - s.x, self.candidates[b].y - s.y];
                let cross = (ua[0] * ub[1] - ua[1] * ub[0]).abs() / (d1 * d2).sqrt();
                cross > 0.5 && d2 < 4.0 * d1
            });
            let Some(&(_, b)) = second else { continue };
            used.iter_mut().for_each(|u| *u = false);
            grid.iter_mut().for_each(|g| *g = usize::MAX);
            let at =
                |i: isize, j: isize| ((j + span + 1) as usize) * side + (i + span + 1) as usize;
            grid[at(0, 0)] = seed;
            grid[at(1, 0)] = a;
            grid[at(0, 1)] = b;
            used[seed] = true;
            used[a] = true;
            used[b] = true;
            let mut count = 3;
            let (mut imin, mut imax, mut jmin, mut jmax) = (0isize, 1isize, 0isize, 1isize);
            let mut ok = true;
            loop {
                let mut added = false;
                for j in jmin - 1..=jmax + 1 {
                    for i in imin - 1..=imax + 1 {
                        if i.abs() > span || j.abs() > span || grid[at(i, j)] != usize::MAX {
                            continue;
                        }
                        let get = |i: isize, j: isize| {
                            if i.abs() > span || j.abs() > span {
                                return None;
                            }
                            let g = grid[at(i, j)];
                            (g != usize::MAX).then(|| {
                                let c = self.candidates[g];
                                [c.x, c.y]
                            })
                        };
                        let Some((pred, step)) = predict(&get, i, j) else {
                            continue;
                        };
                        if let Some(k) = self.nearest(pred, 0.35 * step, &used) {
                            grid[at(i, j)] = k;
                            used[k] = true;
                            count += 1;
                            added = true;
                            imin = imin.min(i);
                            imax = imax.max(i);
                            jmin = jmin.min(j);
                            jmax = jmax.max(j);
                        }
                    }
                }
                let (gw, gh) = ((imax - imin + 1) as usize, (jmax - jmin + 1) as usize);
                if gw.max(gh) > board.cols.max(board.rows)
                    || gw.min(gh) > board.cols.min(board.rows)
                {
                    // More corners than the board has: something else is chessboard-like.
                    ok = false;
                    break;
                }
                if !added {
                    break;
                }
            }
            let (gw, gh) = ((imax - imin + 1) as usize, (jmax - jmin + 1) as usize);
            if !ok || count != board.count() || gw * gh != board.count() {
                continue;
            }
            let transpose = if gw == board.cols && gh == board.rows {
                false
            } else if gw == board.rows && gh == board.cols {
                true
            } else {
                continue;
            };
            let cell = |c: usize, r: usize| -> usize {
                let (i, j) = if transpose { (r, c) } else { (c, r) };
                grid[at(imin + i as isize, jmin + j as isize)]
            };
            let mut ordered: Vec<usize> = Vec::with_capacity(board.count());
            for r in 0..board.rows {
                for c in 0..board.cols {
                    ordered.push(cell(c, r));
                }
            }
            return Some(orient(&ordered, board, |k| {
                let c = self.candidates[k];
                [c.x as f64, c.y as f64]
            }));
        }
        None
    }

    /// Iterated gradient-orthogonality refinement with a Gaussian window, half-size chosen from
    /// the local corner spacing so that a window never reaches the neighbouring corners.
    fn refine(&self, pts: &mut [[f64; 2]], board: BoardSize) {
        let (w, h) = (self.width as isize, self.height as isize);
        let original: Vec<[f64; 2]> = pts.to_vec();
        for idx in 0..pts.len() {
            let (c, r) = (idx % board.cols, idx / board.cols);
            let mut spacing = f64::MAX;
            for (dc, dr) in [(-1isize, 0isize), (1, 0), (0, -1), (0, 1)] {
                let (nc, nr) = (c as isize + dc, r as isize + dr);
                if nc >= 0 && nr >= 0 && (nc as usize) < board.cols && (nr as usize) < board.rows {
                    let o = original[nr as usize * board.cols + nc as usize];
                    let p = original[idx];
                    spacing = spacing.min((o[0] - p[0]).hypot(o[1] - p[1]));
                }
            }
            let half = (0.45 * spacing).floor().clamp(2.0, 11.0) as isize;
            let sigma2 = (half as f64 * 0.7).powi(2);
            let start = pts[idx];
            let mut q = start;
            for _ in 0..30 {
                let (cx, cy) = (q[0].round() as isize, q[1].round() as isize);
                let (mut a11, mut a12, mut a22, mut b1, mut b2) = (0.0, 0.0, 0.0, 0.0, 0.0);
                for dy in -half..=half {
                    let y = cy + dy;
                    if y < 1 || y >= h - 1 {
                        continue;
                    }
                    for dx in -half..=half {
                        let x = cx + dx;
                        if x < 1 || x >= w - 1 {
                            continue;
                        }
                        let i = (y * w + x) as usize;
                        let (gx, gy) = (self.gx[i] as f64, self.gy[i] as f64);
                        let (px, py) = (x as f64, y as f64);
                        let wt = (-((px - q[0]).powi(2) + (py - q[1]).powi(2)) / sigma2).exp();
                        let (gxx, gxy, gyy) = (wt * gx * gx, wt * gx * gy, wt * gy * gy);
                        a11 += gxx;
                        a12 += gxy;
                        a22 += gyy;
                        b1 += gxx * px + gxy * py;
                        b2 += gxy * px + gyy * py;
                    }
                }
                let det = a11 * a22 - a12 * a12;
                if det.abs() < 1e-9 * (a11 + a22).powi(2).max(1e-30) {
                    break;
                }
                let nq = [(a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det];
                let moved = (nq[0] - q[0]).hypot(nq[1] - q[1]);
                q = nq;
                if moved < 1e-3 {
                    break;
                }
            }
            // A refinement that wanders off the corner found a different feature: keep the start.
            if (q[0] - start[0]).hypot(q[1] - start[1]) < 0.5 * half as f64 && q[0].is_finite() {
                pts[idx] = q;
            }
        }
    }
}

const BUCKET: usize = 16;

fn peak_offset(l: f32, c: f32, r: f32) -> f32 {
    let den = l - 2.0 * c + r;
    if den < 0.0 {
        (0.5 * (l - r) / den).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

/// Predicted position of cell (i, j) from filled neighbours, and the local step length.
fn predict(
    get: &dyn Fn(isize, isize) -> Option<[f32; 2]>,
    i: isize,
    j: isize,
) -> Option<([f32; 2], f32)> {
    let mut sum = [0.0f32; 2];
    let mut step = 0.0f32;
    let mut n = 0.0f32;
    // Continue straight lines: p = 2 p1 - p2.
    for (di, dj) in [(1isize, 0isize), (-1, 0), (0, 1), (0, -1)] {
        if let (Some(p1), Some(p2)) = (get(i - di, j - dj), get(i - 2 * di, j - 2 * dj)) {
            sum[0] += 2.0 * p1[0] - p2[0];
            sum[1] += 2.0 * p1[1] - p2[1];
            step += (p1[0] - p2[0]).hypot(p1[1] - p2[1]);
            n += 1.0;
        }
    }
    // Complete parallelograms: p = a + b - c.
    for (di, dj) in [(1isize, 1isize), (1, -1), (-1, 1), (-1, -1)] {
        if let (Some(a), Some(b), Some(c)) = (get(i - di, j), get(i, j - dj), get(i - di, j - dj)) {
            sum[0] += a[0] + b[0] - c[0];
            sum[1] += a[1] + b[1] - c[1];
            step += 0.5 * ((a[0] - c[0]).hypot(a[1] - c[1]) + (b[0] - c[0]).hypot(b[1] - c[1]));
            n += 1.0;
        }
    }
    (n > 0.0).then(|| ([sum[0] / n, sum[1] / n], step / n))
}

/// Chooses, among the labelings of the same grid that keep the board frame right-handed as seen
/// from the camera (so that poses are proper rotations in front of it), the one whose first
/// corner is nearest the image's top-left: a deterministic order for every view.
fn orient(ordered: &[usize], board: BoardSize, pos: impl Fn(usize) -> [f64; 2]) -> Vec<usize> {
    let (cols, rows) = (board.cols, board.rows);
    let mut variants: Vec<Vec<usize>> = Vec::new();
    let base = |f: &dyn Fn(usize, usize) -> (usize, usize), c2: usize, r2: usize| {
        let mut v = Vec::with_capacity(cols * rows);
        for r in 0..r2 {
            for c in 0..c2 {
                let (sc, sr) = f(c, r);
                v.push(ordered[sr * cols + sc]);
            }
        }
        v
    };
    variants.push(base(&|c, r| (c, r), cols, rows));
    variants.push(base(&|c, r| (cols - 1 - c, rows - 1 - r), cols, rows));
    variants.push(base(&|c, r| (c, rows - 1 - r), cols, rows));
    variants.push(base(&|c, r| (cols - 1 - c, r), cols, rows));
    if cols == rows {
        variants.push(base(&|c, r| (r, c), cols, rows));
        variants.push(base(&|c, r| (rows - 1 - r, cols - 1 - c), cols, rows));
        variants.push(base(&|c, r| (r, cols - 1 - c), cols, rows));
        variants.push(base(&|c, r| (rows - 1 - r, c), cols, rows));
    }
    let handed = |v: &Vec<usize>| {
        let o = pos(v[0]);
        let u = pos(v[cols - 1]);
        let w = pos(v[(rows - 1) * cols]);
        let (ux, uy, wx, wy) = (u[0] - o[0], u[1] - o[1], w[0] - o[0], w[1] - o[1]);
        ux * wy - uy * wx > 0.0
    };
    variants
        .into_iter()
        .filter(handed)
        .min_by(|a, b| {
            let (pa, pb) = (pos(a[0]), pos(b[0]));
            (pa[0] + pa[1]).total_cmp(&(pb[0] + pb[1]))
        })
        .unwrap_or_else(|| ordered.to_vec())
}

/// Every interior corner lies near the midpoint of its two neighbours along each axis (a local
/// test, so lens distortion does not trip it), and rows and columns keep their orientation.
fn grid_is_consistent(pts: &[[f64; 2]], board: BoardSize) -> bool {
    let p = |c: usize, r: usize| pts[r * board.cols + c];
    let check = |a: [f64; 2], b: [f64; 2], m: [f64; 2]| {
        let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
        let half = 0.5 * (a[0] - b[0]).hypot(a[1] - b[1]);
        half > 1.0 && (mid[0] - m[0]).hypot(mid[1] - m[1]) < 0.3 * half
    };
    for r in 0..board.rows {
        for c in 1..board.cols - 1 {
            if !check(p(c - 1, r), p(c + 1, r), p(c, r)) {
                return false;
            }
        }
    }
    for c in 0..board.cols {
        for r in 1..board.rows - 1 {
            if !check(p(c, r - 1), p(c, r + 1), p(c, r)) {
                return false;
            }
        }
    }
    pts.iter().all(|q| q[0].is_finite() && q[1].is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fronto-parallel synthetic board with anti-aliased edges.
    fn render(
        cols: usize,
        rows: usize,
        square: f64,
        origin: [f64; 2],
        w: usize,
        h: usize,
    ) -> Vec<u8> {
        let mut img = vec![200u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0f64;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let u =
                            (x as f64 + (sx as f64 + 0.5) / 4.0 - 0.5 - origin[0]) / square + 1.0;
                        let v =
                            (y as f64 + (sy as f64 + 0.5) / 4.0 - 0.5 - origin[1]) / square + 1.0;
                        let inside =
                            u >= 0.0 && v >= 0.0 && u < (cols + 1) as f64 && v < (rows + 1) as f64;
                        let dark = inside && (u.floor() as i64 + v.floor() as i64) % 2 == 0;
                        acc += if dark { 30.0 } else { 200.0 };
                    }
                }
                img[y * w + x] = (acc / 16.0).round() as u8;
            }
        }
        img
    }

    #[test]
    fn finds_a_synthetic_board_to_subpixel() {
        let (w, h) = (320, 240);
        let origin = [60.3, 50.7];
        let img = render(7, 5, 25.0, origin, w, h);
        let board = BoardSize { cols: 7, rows: 5 };
        let pts = ChessboardDetector::new()
            .detect(&img, w, h, board)
            .unwrap()
            .unwrap();
        assert_eq!(pts.len(), 35);
        for (k, p) in pts.iter().enumerate() {
            let want = [
                origin[0] + 25.0 * (k % 7) as f64,
                origin[1] + 25.0 * (k / 7) as f64,
            ];
            assert!(
                (p[0] - want[0]).hypot(p[1] - want[1]) < 0.05,
                "{k}: {p:?} vs {want:?}"
            );
        }
    }

    #[test]
    fn partial_board_is_not_found() {
        let (w, h) = (320, 240);
        let img = render(7, 5, 25.0, [60.3, 50.7], w, h);
        // Asking for a bigger board than is printed must fail, not return a subset.
        let board = BoardSize { cols: 8, rows: 5 };
        assert!(ChessboardDetector::new()
            .detect(&img, w, h, board)
            .unwrap()
            .is_none());
        let board = BoardSize { cols: 6, rows: 5 };
        assert!(ChessboardDetector::new()
            .detect(&img, w, h, board)
            .unwrap()
            .is_none());
    }

    #[test]
    fn board_size_parsing() {
        assert_eq!(
            BoardSize::parse("9x6").unwrap(),
            BoardSize { cols: 9, rows: 6 }
        );
        assert!(BoardSize::parse("9").is_err());
        assert!(BoardSize::parse("1x6").is_err());
    }
}
