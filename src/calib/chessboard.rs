//! Chessboard corner detection with sub-pixel refinement.
//!
//! Why this design: X-corners are found with the ChESS response (Bennett & Lasenby 2014), which
//! is high only where four alternating quadrants meet and is negative on edges and on the L-shaped
//! corners of the board's outline. Each candidate also gets its two edge lines (the peaks of a
//! magnitude-weighted histogram of gradient orientations around it); a candidate without two
//! clear lines is dropped, and the lines then say where its grid neighbours may lie, which keeps
//! diagonal neighbours and most background texture out of the grid.
//!
//! The board is grown from a seed cell: a strong candidate, its nearest neighbours along each of
//! its two edge lines, and the candidate closing the quadrilateral. Every further corner is
//! predicted by a homography fitted to the accepted corners within two cells of it (an affine map
//! while they are too few to show perspective) and looked for within about a third of the local
//! cell size, among candidates whose edge lines run along the predicted grid lines. Growth
//! therefore follows steep perspective, where cells shrink to half their size across the board,
//! and lens distortion, which bends lines only slightly over a few cells. The grid may grow a
//! line or two beyond the board (background corners that happen to sit where the next line
//! would be); the board is then cut out only if it is the one complete `cols x rows` placement
//! and what lies outside it is sparse. Anything else, and any grid that fails the final checks
//! (every cell convex and wound alike, every corner where a homography through its neighbours
//! puts it, every grid edge an edge in the image, squares alternating dark and light), is
//! reported as not found: a partial or ambiguous board is never returned mis-ordered. Several
//! seeds and several ring radii are tried, so that small and blurred boards are found too.
//!
//! Sub-pixel positions come from the gradient-orthogonality condition (every gradient near a
//! corner is perpendicular to the vector from the corner), solved by weighted least squares and
//! iterated.

use crate::{Error, Result};

/// Images larger than this (in pixels) are refused: the detector's scratch is sized from it.
const MAX_PIXELS: usize = 64 << 20;
/// At most this many corner candidates per radius, strongest first.
const MAX_CANDIDATES: usize = 4096;
/// Seeds tried per radius before giving up.
const MAX_SEEDS: usize = 48;
/// Boards with more inner corners than this on a side are refused (as `BoardSize::parse` does).
const MAX_BOARD_SIDE: usize = 64;
/// ChESS ring radii, tried in this order until the board is found.
const RADII: [usize; 5] = [5, 3, 8, 12, 18];
/// Side of the square buckets that index candidates by position, pixels.
const BUCKET: usize = 16;
/// How many lines beyond the board's size the grid may grow before growth is abandoned.
const OVERSHOOT: usize = 2;
const PI: f32 = std::f32::consts::PI;
/// Two edge lines closer than this are one line.
const MIN_EDGE_ANGLE: f32 = 12.0 * PI / 180.0;
/// How far a neighbour's edge line may turn from the grid line it should lie on.
const DIR_TOLERANCE: f32 = 15.0 * PI / 180.0;
/// How far from a seed's edge line its neighbours may lie.
const SEED_RAY_TOLERANCE: f32 = 10.0 * PI / 180.0;
/// Minimum grey-level step, with the right sign, between adjacent squares' centres and across
/// a grid edge.
const MIN_SHADE_STEP: f32 = 2.0;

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
                format!(
                    "`{s}` is not COLSxROWS inner corners (e.g. 9x6), each 2..={MAX_BOARD_SIDE}"
                ),
            )
        };
        let (c, r) = s.split_once(['x', 'X']).ok_or_else(bad)?;
        let cols: usize = c.trim().parse().map_err(|_| bad())?;
        let rows: usize = r.trim().parse().map_err(|_| bad())?;
        if !(2..=MAX_BOARD_SIDE).contains(&cols) || !(2..=MAX_BOARD_SIDE).contains(&rows) {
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
    /// The two edge lines through the corner, as angles modulo pi.
    dirs: [f32; 2],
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
        if !(2..=MAX_BOARD_SIDE).contains(&board.cols)
            || !(2..=MAX_BOARD_SIDE).contains(&board.rows)
        {
            return Err(Error::Invalid(format!(
                "chessboard detection: a {}x{} board is outside 2..={MAX_BOARD_SIDE} inner corners \
                 a side",
                board.cols, board.rows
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
        for radius in RADII {
            if radius * 12 > min_side {
                continue;
            }
            self.chess_response(radius);
            self.collect_candidates(radius);
            if self.candidates.len() < board.count() {
                continue;
            }
            if let Some(pts) = self.grow_board(board) {
                return Ok(Some(pts));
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
                    dirs: [0.0; 2],
                });
            }
        }
        self.candidates
            .sort_by(|a, b| b.response.total_cmp(&a.response));
        self.candidates.truncate(MAX_CANDIDATES);
        // A true X-corner has two clear edge lines through it; anything else is dropped.
        let mut kept = Vec::with_capacity(self.candidates.len());
        for c in &self.candidates {
            if let Some(dirs) = self.edge_directions(c.x, c.y, radius) {
                kept.push(Candidate { dirs, ..*c });
            }
        }
        self.candidates = kept;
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

    /// The two dominant edge lines through (x, y): peaks of a magnitude-weighted histogram of
    /// gradient orientations (modulo pi) in a disc as large as the ChESS ring, rotated by 90
    /// degrees. None unless both lines are clearly present.
    fn edge_directions(&self, x: f32, y: f32, radius: usize) -> Option<[f32; 2]> {
        const BINS: usize = 36;
        let (w, h) = (self.width as isize, self.height as isize);
        let half = radius.max(3) as isize + 1;
        let (cx, cy) = (x.round() as isize, y.round() as isize);
        let mut hist = [0.0f32; BINS];
        let bin = PI / BINS as f32;
        for dy in -half..=half {
            for dx in -half..=half {
                let d2 = dx * dx + dy * dy;
                // The junction itself has no single orientation.
                if d2 > half * half || d2 < 2 {
                    continue;
                }
                let (px, py) = (cx + dx, cy + dy);
                if px < 1 || py < 1 || px >= w - 1 || py >= h - 1 {
                    continue;
                }
                let i = (py * w + px) as usize;
                let (gx, gy) = (self.gx[i], self.gy[i]);
                let m = gx.hypot(gy);
                if m < 1e-3 {
                    continue;
                }
                let edge = (gy.atan2(gx) + 0.5 * PI).rem_euclid(PI);
                let f = edge / bin - 0.5;
                let b0 = f.floor();
                let t = f - b0;
                let b0 = (b0 as isize).rem_euclid(BINS as isize) as usize;
                hist[b0] += m * (1.0 - t);
                hist[(b0 + 1) % BINS] += m * t;
            }
        }
        let smooth: [f32; BINS] = std::array::from_fn(|k| {
            0.25 * hist[(k + BINS - 1) % BINS] + 0.5 * hist[k] + 0.25 * hist[(k + 1) % BINS]
        });
        // Local maxima, strongest first, with parabolic refinement.
        let mut peaks: Vec<(f32, f32)> = Vec::new();
        for k in 0..BINS {
            let (l, c, r) = (
                smooth[(k + BINS - 1) % BINS],
                smooth[k],
                smooth[(k + 1) % BINS],
            );
            if c > l && c >= r && c > 0.0 {
                let a = (k as f32 + 0.5 + peak_offset(l, c, r)) * bin;
                peaks.push((c, a.rem_euclid(PI)));
            }
        }
        peaks.sort_by(|a, b| b.0.total_cmp(&a.0));
        let &(s0, a0) = peaks.first()?;
        let &(s1, a1) = peaks[1..]
            .iter()
            .find(|p| axis_diff(p.1, a0) > MIN_EDGE_ANGLE)?;
        (s1 > 0.2 * s0).then_some([a0, a1])
    }

    /// Nearest unused candidate to `p` within `tol` that `accept` agrees with.
    fn nearest(
        &self,
        p: [f32; 2],
        tol: f32,
        used: &[bool],
        accept: impl Fn(&Candidate) -> bool,
    ) -> Option<usize> {
        if !(p[0].is_finite() && p[1].is_finite() && tol.is_finite()) {
            return None;
        }
        let cell = BUCKET as f32;
        let bw = self.width.div_ceil(BUCKET);
        let bh = self.height.div_ceil(BUCKET);
        let lo = |v: f32| (v / cell).floor().max(0.0) as usize;
        let (x0, y0) = (lo(p[0] - tol).min(bw - 1), lo(p[1] - tol).min(bh - 1));
        let (x1, y1) = (lo(p[0] + tol).min(bw - 1), lo(p[1] + tol).min(bh - 1));
        let mut best = None;
        let mut best_d = tol * tol;
        for by in y0..=y1 {
            for bx in x0..=x1 {
                for &k in &self.buckets[by * bw + bx] {
                    let k = k as usize;
                    if used[k] {
                        continue;
                    }
                    let c = &self.candidates[k];
                    let d = (c.x - p[0]).powi(2) + (c.y - p[1]).powi(2);
                    if d < best_d && accept(c) {
                        best_d = d;
                        best = Some(k);
                    }
                }
            }
        }
        best
    }

    /// The nearest candidate from `s` along the ray at angle `a`, itself having an edge line
    /// along the ray.
    fn along(&self, s: usize, a: f32, used: &[bool]) -> Option<usize> {
        let c = self.candidates[s];
        let (ux, uy) = (a.cos(), a.sin());
        let mut best = None;
        let mut best_d = f32::MAX;
        for (k, o) in self.candidates.iter().enumerate() {
            if k == s || used[k] {
                continue;
            }
            let (dx, dy) = (o.x - c.x, o.y - c.y);
            let d = dx.hypot(dy);
            if d < 3.0 || d >= best_d {
                continue;
            }
            let cos = (dx * ux + dy * uy) / d;
            if cos < SEED_RAY_TOLERANCE.cos() {
                continue;
            }
            if o.dirs.iter().any(|&e| axis_diff(e, a) < DIR_TOLERANCE) {
                best_d = d;
                best = Some(k);
            }
        }
        best
    }

    /// Tries seeds in order of strength; returns refined corners in board order.
    fn grow_board(&self, board: BoardSize) -> Option<Vec<[f64; 2]>> {
        let n = self.candidates.len();
        let mut used = vec![false; n];
        let mut grid = Grid::new(board);
        for seed in 0..n.min(MAX_SEEDS) {
            used.iter_mut().for_each(|u| *u = false);
            let Some(quad) = self.seed_quad(seed, &mut used) else {
                continue;
            };
            grid.clear();
            for (k, &(i, j)) in [(0isize, 0isize), (1, 0), (0, 1), (1, 1)]
                .iter()
                .enumerate()
            {
                grid.set(i, j, quad[k]);
            }
            if !self.grow(&mut grid, &mut used, board) {
                continue;
            }
            let Some(ordered) = grid.ordered(board) else {
                continue;
            };
            let ordered = orient(&ordered, board, |k| {
                let c = self.candidates[k];
                [c.x as f64, c.y as f64]
            });
            let mut pts: Vec<[f64; 2]> = ordered
                .iter()
                .map(|&c| [self.candidates[c].x as f64, self.candidates[c].y as f64])
                .collect();
            self.refine(&mut pts, board);
            if self.grid_is_sound(&pts, board) {
                return Some(pts);
            }
        }
        None
    }

    /// A seed cell: the candidate, its nearest neighbours along each of its two edge lines, and
    /// the fourth corner that closes the quadrilateral. Marks the four as used.
    fn seed_quad(&self, seed: usize, used: &mut [bool]) -> Option<[usize; 4]> {
        let s = self.candidates[seed];
        let mut ends = [None; 2];
        for (e, &dir) in s.dirs.iter().enumerate() {
            // Either way along the line will do; the nearer end gives the better cell.
            let fwd = self.along(seed, dir, used);
            let back = self.along(seed, dir + PI, used);
            let dist = |k: Option<usize>| {
                k.map_or(f32::MAX, |k| {
                    let c = self.candidates[k];
                    (c.x - s.x).hypot(c.y - s.y)
                })
            };
            ends[e] = if dist(fwd) <= dist(back) { fwd } else { back };
        }
        let (a, b) = (ends[0]?, ends[1]?);
        let (ca, cb) = (self.candidates[a], self.candidates[b]);
        let da = (ca.x - s.x).hypot(ca.y - s.y);
        let db = (cb.x - s.x).hypot(cb.y - s.y);
        let pred = [ca.x + cb.x - s.x, ca.y + cb.y - s.y];
        used[seed] = true;
        used[a] = true;
        used[b] = true;
        let (ea, eb) = (
            axis_angle([cb.x - s.x, cb.y - s.y]),
            axis_angle([ca.x - s.x, ca.y - s.y]),
        );
        // The fourth corner continues the edge lines of a and of b.
        let c = self.nearest(pred, 0.35 * da.min(db), used, |c| {
            c.dirs.iter().any(|&d| axis_diff(d, ea) < DIR_TOLERANCE)
                && c.dirs.iter().any(|&d| axis_diff(d, eb) < DIR_TOLERANCE)
        })?;
        used[c] = true;
        Some([seed, a, b, c])
    }

    /// Grows the grid from its seed cell in passes over the empty cells next to it, best
    /// supported first (most accepted neighbours). Each cell's position is predicted by a
    /// homography (an affine map while there are few corners) fitted to the accepted corners
    /// around it, and it takes the nearest candidate within a fraction of the local cell size
    /// whose edge lines run along the predicted grid lines. False when the grid outgrows the
    /// board by more than [`OVERSHOOT`] lines.
    fn grow(&self, grid: &mut Grid, used: &mut [bool], board: BoardSize) -> bool {
        let (big, small) = (board.cols.max(board.rows), board.cols.min(board.rows));
        // Support (3x3 count, 5x5 count) with which each empty cell was last tried: a cell is
        // tried again only when more corners around it could change its prediction.
        let mut tried = vec![(u8::MAX, u8::MAX); grid.cells.len()];
        let mut pairs: Vec<Pair> = Vec::with_capacity(64);
        let mut frontier: Vec<(u8, u8, isize, isize)> = Vec::new();
        loop {
            frontier.clear();
            let (imin, imax, jmin, jmax) = grid.bounds;
            for j in jmin - 1..=jmax + 1 {
                for i in imin - 1..=imax + 1 {
                    if let Some(support) = grid.frontier_support(i, j) {
                        if tried[grid.index(i, j)] != support {
                            frontier.push((support.0, support.1, i, j));
                        }
                    }
                }
            }
            frontier.sort_by_key(|f| std::cmp::Reverse((f.0, f.1)));
            let mut added = false;
            for &(_, _, i, j) in &frontier {
                // Earlier cells of this pass may have added support since the sort.
                let Some(support) = grid.frontier_support(i, j) else {
                    continue;
                };
                tried[grid.index(i, j)] = support;
                if let Some(k) = self.find_cell(grid, used, i, j, &mut pairs) {
                    grid.set(i, j, k);
                    used[k] = true;
                    added = true;
                    // A line or two beyond the board is tolerated here (stray background
                    // corners where the next line would be) and judged when the board is cut
                    // out; more than that is a bigger pattern or a grid gone astray.
                    let (gw, gh) = grid.extent();
                    if gw.max(gh) > big + OVERSHOOT || gw.min(gh) > small + OVERSHOOT {
                        return false;
                    }
                }
            }
            if !added {
                return true;
            }
        }
    }

    /// The candidate for grid cell (i, j), if one is where the accepted corners predict it.
    fn find_cell(
        &self,
        grid: &Grid,
        used: &[bool],
        i: isize,
        j: isize,
        pairs: &mut Vec<Pair>,
    ) -> Option<usize> {
        let mut map = None;
        for reach in [2isize, 3, grid.span * 2] {
            pairs.clear();
            for dj in -reach..=reach {
                for di in -reach..=reach {
                    if let Some(k) = grid.get(i + di, j + dj) {
                        let c = self.candidates[k];
                        pairs.push(([(i + di) as f64, (j + dj) as f64], [c.x as f64, c.y as f64]));
                    }
                }
            }
            map = GridMap::fit(pairs);
            if map.is_some() {
                break;
            }
        }
        let map = map?;
        let (fi, fj) = (i as f64, j as f64);
        let p = map.apply([fi, fj])?;
        let mut step = f64::MAX;
        for q in [
            [fi + 1.0, fj],
            [fi - 1.0, fj],
            [fi, fj + 1.0],
            [fi, fj - 1.0],
        ] {
            let q = map.apply(q)?;
            step = step.min((q[0] - p[0]).hypot(q[1] - p[1]));
        }
        if !(step.is_finite() && step > 2.0) {
            return None;
        }
        let (u0, u1) = (map.apply([fi - 1.0, fj])?, map.apply([fi + 1.0, fj])?);
        let (v0, v1) = (map.apply([fi, fj - 1.0])?, map.apply([fi, fj + 1.0])?);
        let du = axis_angle([(u1[0] - u0[0]) as f32, (u1[1] - u0[1]) as f32]);
        let dv = axis_angle([(v1[0] - v0[0]) as f32, (v1[1] - v0[1]) as f32]);
        let tol = (0.35 * step).max((0.5 * step).min(2.0)) as f32;
        self.nearest([p[0] as f32, p[1] as f32], tol, used, |c| {
            let m = |a: f32, b: f32| axis_diff(a, b) < DIR_TOLERANCE;
            (m(c.dirs[0], du) && m(c.dirs[1], dv)) || (m(c.dirs[1], du) && m(c.dirs[0], dv))
        })
    }

    /// Final checks on the refined, ordered corners; any failure means "not found".
    fn grid_is_sound(&self, pts: &[[f64; 2]], board: BoardSize) -> bool {
        if !pts.iter().all(|q| q[0].is_finite() && q[1].is_finite()) {
            return false;
        }
        let (cols, rows) = (board.cols, board.rows);
        let p = |c: usize, r: usize| pts[r * cols + c];
        // Every cell is a convex quadrilateral wound the same way as all the others, so rows and
        // columns are monotonic and nothing folds over.
        let mut winding = 0.0f64;
        for r in 0..rows - 1 {
            for c in 0..cols - 1 {
                let q = [p(c, r), p(c + 1, r), p(c + 1, r + 1), p(c, r + 1)];
                for k in 0..4 {
                    let (a, b, d) = (q[k], q[(k + 1) % 4], q[(k + 2) % 4]);
                    let cross = (b[0] - a[0]) * (d[1] - b[1]) - (b[1] - a[1]) * (d[0] - b[0]);
                    if winding == 0.0 {
                        winding = cross.signum();
                    }
                    if cross * winding <= 0.0 {
                        return false;
                    }
                }
            }
        }
        // Every corner sits where a homography through its neighbours puts it (a local test, so
        // lens distortion does not trip it), to a small fraction of the cell size.
        let mut pairs = Vec::with_capacity(25);
        for r in 0..rows {
            for c in 0..cols {
                pairs.clear();
                let mut step = f64::MAX;
                let q = p(c, r);
                for dr in -2isize..=2 {
                    for dc in -2isize..=2 {
                        let (nc, nr) = (c as isize + dc, r as isize + dr);
                        if (dc, dr) == (0, 0)
                            || nc < 0
                            || nr < 0
                            || nc >= cols as isize
                            || nr >= rows as isize
                        {
                            continue;
                        }
                        let o = p(nc as usize, nr as usize);
                        if dc.abs() + dr.abs() == 1 {
                            step = step.min((o[0] - q[0]).hypot(o[1] - q[1]));
                        }
                        pairs.push(([nc as f64, nr as f64], o));
                    }
                }
                let Some(pred) = GridMap::fit(&pairs).and_then(|m| m.apply([c as f64, r as f64]))
                else {
                    return false;
                };
                if step.is_nan()
                    || step <= 1.0
                    || (pred[0] - q[0]).hypot(pred[1] - q[1]) > 0.15 * step
                {
                    return false;
                }
            }
        }
        // Every grid edge is an edge in the image: along its middle, the two sides differ with
        // one sign and by a similar amount. Checked on the outline too, against the outer
        // squares, so a grid that is really part of some other texture is refused.
        for r in 0..rows {
            for c in 0..cols {
                let q = p(c, r);
                let mut spacing = f64::MAX;
                let mut ends = Vec::with_capacity(4);
                for (dc, dr) in [(-1isize, 0isize), (1, 0), (0, -1), (0, 1)] {
                    let (nc, nr) = (c as isize + dc, r as isize + dr);
                    if nc >= 0 && nr >= 0 && nc < cols as isize && nr < rows as isize {
                        let o = p(nc as usize, nr as usize);
                        spacing = spacing.min((o[0] - q[0]).hypot(o[1] - q[1]));
                        if dc + dr > 0 {
                            ends.push(o);
                        }
                    }
                }
                let off = (0.2 * spacing).max(1.0);
                if !ends.iter().all(|&o| self.is_edge(q, o, off)) {
                    return false;
                }
            }
        }
        // Squares alternate dark and light: each cell centre differs from its right and lower
        // neighbours' with the sign the checkerboard pattern demands.
        let shade: Vec<f32> = (0..(rows - 1) * (cols - 1))
            .map(|k| {
                let (c, r) = (k % (cols - 1), k / (cols - 1));
                let q = [p(c, r), p(c + 1, r), p(c + 1, r + 1), p(c, r + 1)];
                let m = [
                    0.25 * (q[0][0] + q[1][0] + q[2][0] + q[3][0]),
                    0.25 * (q[0][1] + q[1][1] + q[2][1] + q[3][1]),
                ];
                self.sample(m)
            })
            .collect();
        let s = |c: usize, r: usize| shade[r * (cols - 1) + c];
        // (step to the right or down, times +-1 by the cell's colour in the pattern)
        let steps = || {
            (0..rows - 1).flat_map(move |r| {
                (0..cols - 1).flat_map(move |c| {
                    let parity = if (c + r) % 2 == 0 { 1.0f32 } else { -1.0 };
                    let right = (c + 1 < cols - 1).then(|| (s(c, r) - s(c + 1, r)) * parity);
                    let down = (r + 1 < rows - 1).then(|| (s(c, r) - s(c, r + 1)) * parity);
                    right.into_iter().chain(down)
                })
            })
        };
        let sign = steps().sum::<f32>().signum();
        steps().all(|d| d * sign >= MIN_SHADE_STEP)
    }

    /// Whether the segment a..b runs between a dark and a light region: at three points along
    /// its middle, the smoothed image `off` pixels to either side differs with the same sign
    /// each time and by comparable amounts.
    fn is_edge(&self, a: [f64; 2], b: [f64; 2], off: f64) -> bool {
        let v = [b[0] - a[0], b[1] - a[1]];
        let len = v[0].hypot(v[1]);
        if len < 1.0 {
            return false;
        }
        let n = [-v[1] / len * off, v[0] / len * off];
        let d = [0.3, 0.5, 0.7].map(|t| {
            let m = [a[0] + t * v[0], a[1] + t * v[1]];
            self.bilinear([m[0] + n[0], m[1] + n[1]]) - self.bilinear([m[0] - n[0], m[1] - n[1]])
        });
        let sign = d[1].signum();
        let max = d.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        d.iter()
            .all(|&x| x * sign >= MIN_SHADE_STEP && x * sign >= 0.25 * max)
    }

    /// The smoothed image at `p`, bilinearly interpolated (clamped to the image).
    fn bilinear(&self, p: [f64; 2]) -> f32 {
        let (w, h) = (self.width, self.height);
        let x = p[0].clamp(0.0, (w - 1) as f64);
        let y = p[1].clamp(0.0, (h - 1) as f64);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (tx, ty) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let at = |x: usize, y: usize| self.smooth[y * w + x];
        (1.0 - ty) * ((1.0 - tx) * at(x0, y0) + tx * at(x1, y0))
            + ty * ((1.0 - tx) * at(x0, y1) + tx * at(x1, y1))
    }

    /// Mean of the smoothed image over the 3x3 pixels around `p` (clamped to the image).
    fn sample(&self, p: [f64; 2]) -> f32 {
        let (w, h) = (self.width as isize, self.height as isize);
        let (x, y) = (p[0].round() as isize, p[1].round() as isize);
        let mut s = 0.0;
        for dy in -1..=1 {
            for dx in -1..=1 {
                let xx = (x + dx).clamp(0, w - 1);
                let yy = (y + dy).clamp(0, h - 1);
                s += self.smooth[(yy * w + xx) as usize];
            }
        }
        s / 9.0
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

fn peak_offset(l: f32, c: f32, r: f32) -> f32 {
    let den = l - 2.0 * c + r;
    if den < 0.0 {
        (0.5 * (l - r) / den).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

/// Angle of the line along `v`, modulo pi.
fn axis_angle(v: [f32; 2]) -> f32 {
    v[1].atan2(v[0]).rem_euclid(PI)
}

/// Angle between two lines given as angles modulo pi, in [0, pi/2].
fn axis_diff(a: f32, b: f32) -> f32 {
    let d = (a - b).rem_euclid(PI);
    d.min(PI - d)
}

/// Candidate indices on integer grid coordinates around the seed cell.
struct Grid {
    span: isize,
    side: usize,
    cells: Vec<usize>,
    /// (imin, imax, jmin, jmax) of the filled cells.
    bounds: (isize, isize, isize, isize),
}

impl Grid {
    fn new(board: BoardSize) -> Self {
        // The seed may be any cell of the board in any orientation, and the grid may overshoot
        // the board a little before the size check stops it.
        let span = (board.cols.max(board.rows) + OVERSHOOT) as isize + 1;
        let side = (2 * span + 1) as usize;
        Self {
            span,
            side,
            cells: vec![usize::MAX; side * side],
            bounds: (0, 0, 0, 0),
        }
    }

    fn clear(&mut self) {
        self.cells.iter_mut().for_each(|c| *c = usize::MAX);
        self.bounds = (isize::MAX, isize::MIN, isize::MAX, isize::MIN);
    }

    fn inside(&self, i: isize, j: isize) -> bool {
        i.abs() <= self.span && j.abs() <= self.span
    }

    fn index(&self, i: isize, j: isize) -> usize {
        (j + self.span) as usize * self.side + (i + self.span) as usize
    }

    fn get(&self, i: isize, j: isize) -> Option<usize> {
        if !self.inside(i, j) {
            return None;
        }
        let c = self.cells[self.index(i, j)];
        (c != usize::MAX).then_some(c)
    }

    fn set(&mut self, i: isize, j: isize, k: usize) {
        let idx = self.index(i, j);
        self.cells[idx] = k;
        let b = &mut self.bounds;
        *b = (b.0.min(i), b.1.max(i), b.2.min(j), b.3.max(j));
    }

    fn extent(&self) -> (usize, usize) {
        let b = self.bounds;
        ((b.1 - b.0 + 1) as usize, (b.3 - b.2 + 1) as usize)
    }

    /// For an empty cell next to (4-connected with) a filled one: how many cells are filled
    /// around it within one and within two steps.
    fn frontier_support(&self, i: isize, j: isize) -> Option<(u8, u8)> {
        if !self.inside(i, j) || self.get(i, j).is_some() {
            return None;
        }
        let touches = [(1, 0), (-1, 0), (0, 1), (0, -1)]
            .iter()
            .any(|&(di, dj)| self.get(i + di, j + dj).is_some());
        touches.then(|| (self.count_around(i, j, 1), self.count_around(i, j, 2)))
    }

    fn count_around(&self, i: isize, j: isize, reach: isize) -> u8 {
        let mut n = 0;
        for dj in -reach..=reach {
            for di in -reach..=reach {
                n += self.get(i + di, j + dj).is_some() as u8;
            }
        }
        n
    }

    /// Candidate indices row-major in board order (before orientation), when the filled cells
    /// contain exactly one complete board in either orientation and whatever lies outside it
    /// is too sparse to be more of the board: a stray corner or two in the background that
    /// happened to sit where the next line would be. A second complete placement, or a line
    /// beyond the board that is a third full or more, means a bigger or different pattern.
    fn ordered(&self, board: BoardSize) -> Option<Vec<usize>> {
        let (imin, imax, jmin, jmax) = self.bounds;
        let mut shapes = vec![(board.cols, board.rows, false)];
        if board.cols != board.rows {
            shapes.push((board.rows, board.cols, true));
        }
        let mut found = None;
        for &(ww, wh, transpose) in &shapes {
            let (ww, wh) = (ww as isize, wh as isize);
            for j0 in jmin..=jmax - wh + 1 {
                for i0 in imin..=imax - ww + 1 {
                    let complete =
                        (j0..j0 + wh).all(|j| (i0..i0 + ww).all(|i| self.get(i, j).is_some()));
                    if !complete {
                        continue;
                    }
                    if found.is_some() {
                        return None;
                    }
                    found = Some((i0, j0, ww, wh, transpose));
                }
            }
        }
        let (i0, j0, ww, wh, transpose) = found?;
        for j in (jmin..=jmax).filter(|j| !(j0..j0 + wh).contains(j)) {
            let n = (imin..=imax).filter(|&i| self.get(i, j).is_some()).count() as isize;
            if 3 * n >= ww {
                return None;
            }
        }
        for i in (imin..=imax).filter(|i| !(i0..i0 + ww).contains(i)) {
            let n = (jmin..=jmax).filter(|&j| self.get(i, j).is_some()).count() as isize;
            if 3 * n >= wh {
                return None;
            }
        }
        let mut out = Vec::with_capacity(board.count());
        for r in 0..board.rows {
            for c in 0..board.cols {
                let (i, j) = if transpose { (r, c) } else { (c, r) };
                out.push(self.get(i0 + i as isize, j0 + j as isize)?);
            }
        }
        Some(out)
    }
}

/// A grid position and the image position of the corner there.
type Pair = ([f64; 2], [f64; 2]);

/// A map from grid coordinates to image positions, fitted by least squares in normalised
/// coordinates: projective with six or more corners, affine below that or when the projective
/// fit is degenerate.
struct GridMap {
    grid_centre: [f64; 2],
    grid_scale: f64,
    image_centre: [f64; 2],
    image_scale: f64,
    /// Row-major 3x3 with h[8] = 1 (affine: h[6] = h[7] = 0).
    h: [f64; 9],
}

impl GridMap {
    fn fit(pairs: &[Pair]) -> Option<Self> {
        let n = pairs.len();
        if n < 3 {
            return None;
        }
        let norm = |pick: &dyn Fn(&Pair) -> [f64; 2]| {
            let mut c = [0.0, 0.0];
            for p in pairs {
                let q = pick(p);
                c[0] += q[0];
                c[1] += q[1];
            }
            let c = [c[0] / n as f64, c[1] / n as f64];
            let d = pairs
                .iter()
                .map(|p| {
                    let q = pick(p);
                    (q[0] - c[0]).hypot(q[1] - c[1])
                })
                .sum::<f64>()
                / n as f64;
            (c, if d > 1e-9 { 1.0 / d } else { 0.0 })
        };
        let (gc, gs) = norm(&|p| p.0);
        let (ic, is) = norm(&|p| p.1);
        if gs == 0.0 || is == 0.0 {
            return None;
        }
        let pts: Vec<Pair> = pairs
            .iter()
            .map(|(g, q)| {
                (
                    [(g[0] - gc[0]) * gs, (g[1] - gc[1]) * gs],
                    [(q[0] - ic[0]) * is, (q[1] - ic[1]) * is],
                )
            })
            .collect();
        let mut map = Self {
            grid_centre: gc,
            grid_scale: gs,
            image_centre: ic,
            image_scale: is,
            h: [0.0; 9],
        };
        let distinct = |axis: usize| {
            let mut v: Vec<i64> = pairs.iter().map(|p| p.0[axis].round() as i64).collect();
            v.sort_unstable();
            v.dedup();
            v.len()
        };
        // Two lines of three corners each way already fix a homography: the lines across
        // them meet at their vanishing point, which sets the spacing of the next line.
        if n >= 6 && distinct(0).min(distinct(1)) >= 2 && distinct(0).max(distinct(1)) >= 3 {
            // u (h6 x + h7 y + 1) = h0 x + h1 y + h2, likewise v with h3 h4 h5.
            let mut a = [[0.0f64; 8]; 8];
            let mut b = [0.0f64; 8];
            for &([x, y], [u, v]) in &pts {
                let rows = [
                    ([x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y], u),
                    ([0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y], v),
                ];
                for (r, rhs) in rows {
                    for p in 0..8 {
                        for q in 0..8 {
                            a[p][q] += r[p] * r[q];
                        }
                        b[p] += r[p] * rhs;
                    }
                }
            }
            if let Some(h) = solve(a, b) {
                map.h = [h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0];
                // The fitted corners must all be in front of the projective map's horizon.
                let front = pts
                    .iter()
                    .all(|&([x, y], _)| h[6] * x + h[7] * y + 1.0 > 0.1);
                if front {
                    return Some(map);
                }
            }
        }
        let mut a = [[0.0f64; 3]; 3];
        let mut bu = [0.0f64; 3];
        let mut bv = [0.0f64; 3];
        for &([x, y], [u, v]) in &pts {
            let r = [x, y, 1.0];
            for p in 0..3 {
                for q in 0..3 {
                    a[p][q] += r[p] * r[q];
                }
                bu[p] += r[p] * u;
                bv[p] += r[p] * v;
            }
        }
        let hu = solve(a, bu)?;
        let hv = solve(a, bv)?;
        map.h = [hu[0], hu[1], hu[2], hv[0], hv[1], hv[2], 0.0, 0.0, 1.0];
        Some(map)
    }

    fn apply(&self, g: [f64; 2]) -> Option<[f64; 2]> {
        let x = (g[0] - self.grid_centre[0]) * self.grid_scale;
        let y = (g[1] - self.grid_centre[1]) * self.grid_scale;
        let h = &self.h;
        let w = h[6] * x + h[7] * y + h[8];
        if w <= 1e-6 {
            return None;
        }
        let u = (h[0] * x + h[1] * y + h[2]) / w;
        let v = (h[3] * x + h[4] * y + h[5]) / w;
        let p = [
            u / self.image_scale + self.image_centre[0],
            v / self.image_scale + self.image_centre[1],
        ];
        (p[0].is_finite() && p[1].is_finite()).then_some(p)
    }
}

/// Gaussian elimination with partial pivoting; None when the system is (nearly) singular.
fn solve<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
    let scale = a
        .iter()
        .flat_map(|r| r.iter())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    for col in 0..N {
        let piv = (col..N).max_by(|&p, &q| a[p][col].abs().total_cmp(&a[q][col].abs()))?;
        if a[piv][col].abs() < 1e-10 * scale {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for row in col + 1..N {
            let f = a[row][col] / a[col][col];
            if f != 0.0 {
                let pivot = a[col];
                for (x, p) in a[row][col..].iter_mut().zip(&pivot[col..]) {
                    *x -= f * p;
                }
                b[row] -= f * b[col];
            }
        }
    }
    let mut x = [0.0; N];
    for row in (0..N).rev() {
        let mut s = b[row];
        for k in row + 1..N {
            s -= a[row][k] * x[k];
        }
        x[row] = s / a[row][row];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic board, anti-aliased by 4x4 supersampling: `to_board` maps an image position
    /// to board square coordinates (the outer squares start at 0), `shades` are dark and light.
    fn render_board(
        (cols, rows): (usize, usize),
        (w, h): (usize, usize),
        shades: (f64, f64),
        to_board: impl Fn([f64; 2]) -> [f64; 2],
    ) -> Vec<u8> {
        let mut img = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0f64;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let [u, v] = to_board([
                            x as f64 + (sx as f64 + 0.5) / 4.0 - 0.5,
                            y as f64 + (sy as f64 + 0.5) / 4.0 - 0.5,
                        ]);
                        let inside =
                            u >= 0.0 && v >= 0.0 && u < (cols + 1) as f64 && v < (rows + 1) as f64;
                        let dark = inside && (u.floor() as i64 + v.floor() as i64) % 2 == 0;
                        acc += if dark { shades.0 } else { shades.1 };
                    }
                }
                img[y * w + x] = (acc / 16.0).round() as u8;
            }
        }
        img
    }

    /// A fronto-parallel board.
    fn render(
        cols: usize,
        rows: usize,
        square: f64,
        origin: [f64; 2],
        w: usize,
        h: usize,
    ) -> Vec<u8> {
        render_board((cols, rows), (w, h), (30.0, 200.0), |q| {
            [
                (q[0] - origin[0]) / square + 1.0,
                (q[1] - origin[1]) / square + 1.0,
            ]
        })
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

    /// The tilted view: a board turned 64 degrees away about its vertical axis, 8.4 square
    /// sides from a camera with a 260 px focal length, rolled by 0.25 rad, in a 480x400 image.
    /// Its near squares are 2.5 times the width of its far ones, which are foreshortened to a
    /// third of their height.
    const TILT: (f64, f64) = (0.9, 0.435_889_894_354_067_4);
    const TILT_DISTANCE: f64 = 8.4;
    const TILT_FOCAL: f64 = 260.0;
    const TILT_CENTRE: [f64; 2] = [250.0, 200.0];

    /// Where board square coordinates (u, v), squares spanning 0..=cols+1 by 0..=rows+1, land in
    /// the tilted view.
    fn tilted(cols: usize, rows: usize, u: f64, v: f64) -> [f64; 2] {
        let (sin, cos) = TILT;
        let x = u - (cols + 1) as f64 / 2.0;
        let y = v - (rows + 1) as f64 / 2.0;
        let (xc, yc, zc) = (x * cos, y, TILT_DISTANCE + x * sin);
        let (px, py) = (TILT_FOCAL * xc / zc, TILT_FOCAL * yc / zc);
        let (sr, cr) = 0.25f64.sin_cos();
        [
            TILT_CENTRE[0] + cr * px - sr * py,
            TILT_CENTRE[1] + sr * px + cr * py,
        ]
    }

    /// Inverse of `tilted`: image position to board square coordinates.
    fn untilted(cols: usize, rows: usize, p: [f64; 2]) -> [f64; 2] {
        let (sin, cos) = TILT;
        let (sr, cr) = 0.25f64.sin_cos();
        let (dx, dy) = (p[0] - TILT_CENTRE[0], p[1] - TILT_CENTRE[1]);
        let (px, py) = (
            (cr * dx + sr * dy) / TILT_FOCAL,
            (-sr * dx + cr * dy) / TILT_FOCAL,
        );
        // px = x cos / (d + x sin), so x = d px / (cos - px sin); and y = py (d + x sin).
        let x = TILT_DISTANCE * px / (cos - px * sin);
        let y = py * (TILT_DISTANCE + x * sin);
        [x + (cols + 1) as f64 / 2.0, y + (rows + 1) as f64 / 2.0]
    }

    fn render_tilted(cols: usize, rows: usize) -> Vec<u8> {
        render_board((cols, rows), (480, 400), (35.0, 190.0), |q| {
            untilted(cols, rows, q)
        })
    }

    /// Each detected corner's index on the true grid (nearest true corner), after checking that
    /// it is within `tol` pixels; and that neighbours along a detected row are true neighbours.
    fn match_grid(pts: &[[f64; 2]], truth: &[[f64; 2]], board: BoardSize, tol: f64) {
        let nearest = |p: [f64; 2]| {
            let d = |k: usize| (truth[k][0] - p[0]).hypot(truth[k][1] - p[1]);
            let k = (0..truth.len())
                .min_by(|&a, &b| d(a).total_cmp(&d(b)))
                .unwrap();
            assert!(
                d(k) < tol,
                "{p:?} is {} px from the nearest true corner",
                d(k)
            );
            k
        };
        let idx: Vec<usize> = pts.iter().map(|&p| nearest(p)).collect();
        let mut unique = idx.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), board.count());
        let cols = board.cols;
        for r in 0..board.rows {
            for c in 0..cols {
                let a = idx[r * cols + c];
                let mut next = vec![];
                if c + 1 < cols {
                    next.push(idx[r * cols + c + 1]);
                }
                if r + 1 < board.rows {
                    next.push(idx[(r + 1) * cols + c]);
                }
                for b in next {
                    let (ac, ar, bc, br) = (a % cols, a / cols, b % cols, b / cols);
                    assert_eq!(ac.abs_diff(bc) + ar.abs_diff(br), 1, "{a} and {b}");
                }
            }
        }
    }

    #[test]
    fn finds_a_steeply_tilted_board() {
        let board = BoardSize { cols: 7, rows: 5 };
        let img = render_tilted(board.cols, board.rows);
        let pts = ChessboardDetector::new()
            .detect(&img, 480, 400, board)
            .unwrap()
            .expect("tilted board found");
        let truth: Vec<[f64; 2]> = (0..board.count())
            .map(|k| {
                let (i, j) = (k % board.cols, k / board.cols);
                tilted(board.cols, board.rows, (i + 1) as f64, (j + 1) as f64)
            })
            .collect();
        // The cells really do shrink to less than half across the board, and the far ones are
        // less than half as wide as they are tall.
        let d = |a: usize, b: usize| (truth[a][0] - truth[b][0]).hypot(truth[a][1] - truth[b][1]);
        let (near, far) = (d(0, 1), d(board.cols - 2, board.cols - 1));
        let far_tall = d(board.cols - 1, 2 * board.cols - 1);
        assert!(near > 2.0 * far, "{near} {far}");
        assert!(far_tall > 2.0 * far, "{far} {far_tall}");
        // Sub-pixel still, if not quite as close as head-on: the far cells' refinement windows are
        // only a few pixels wide.
        match_grid(&pts, &truth, board, 0.2);
    }

    #[test]
    fn a_stray_corner_beyond_the_outline_is_cut_off() {
        // A dark patch in the background, touching the outline where the next line of corners
        // would be, makes an X-corner there with edges along the grid lines.
        let (w, h) = (320, 240);
        let (origin, sq) = ([60.3, 50.7], 25.0);
        let board = BoardSize { cols: 7, rows: 5 };
        let mut img = render(board.cols, board.rows, sq, origin, w, h);
        let corner = [origin[0] + 7.0 * sq, origin[1] + 2.0 * sq];
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 + 0.5 - corner[0], y as f64 + 0.5 - corner[1]);
                if (0.0..16.0).contains(&dx) && (-16.0..0.0).contains(&dy) {
                    img[y * w + x] = 30;
                }
            }
        }
        // (The outer square left of the patch is dark and the one below that light, like the
        // background below the patch, so the four quadrants alternate.)
        let pts = ChessboardDetector::new()
            .detect(&img, w, h, board)
            .unwrap()
            .expect("board found despite the stray corner");
        let truth: Vec<[f64; 2]> = (0..board.count())
            .map(|k| {
                let (i, j) = (k % board.cols, k / board.cols);
                [origin[0] + sq * i as f64, origin[1] + sq * j as f64]
            })
            .collect();
        match_grid(&pts, &truth, board, 0.1);
        // Asking for one more column still finds nothing: the stray corner is no column.
        let wider = BoardSize { cols: 8, rows: 5 };
        assert!(ChessboardDetector::new()
            .detect(&img, w, h, wider)
            .unwrap()
            .is_none());
    }

    #[test]
    fn no_board_in_flat_or_noisy_images_and_bad_sizes_refused() {
        let (w, h) = (200, 150);
        let board = BoardSize { cols: 5, rows: 4 };
        let mut det = ChessboardDetector::new();
        assert!(det
            .detect(&vec![128; w * h], w, h, board)
            .unwrap()
            .is_none());
        let mut s = 0x2545_f491_4f6c_dd1du64;
        let noise: Vec<u8> = (0..w * h)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 56) as u8
            })
            .collect();
        assert!(det.detect(&noise, w, h, board).unwrap().is_none());
        for bad in [(0, 0), (1, 4), (5, 1), (65, 4)] {
            let board = BoardSize {
                cols: bad.0,
                rows: bad.1,
            };
            assert!(det.detect(&noise, w, h, board).is_err(), "{bad:?}");
        }
        assert!(det.detect(&noise[1..], w, h, board).is_err());
        assert!(det.detect(&noise[..15 * 15], 15, 15, board).is_err());
    }
}
