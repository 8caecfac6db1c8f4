//! Rectified output: the new camera matrix and the per-pixel source map the ISP resamples with.
//!
//! The map is built with the forward model only (output pixel -> ray -> distort -> source
//! pixel), which is exact and needs no iteration; the iterative inverse is only used to find
//! where source pixels land in undistorted coordinates, for the new camera matrix.
//!
//! The two ends of `balance` are promises about every pixel, so they are decided on every pixel
//! (a trace of the border through a few dozen points missed the border's innermost point by up
//! to a pixel, and rounding alone puts a point traced onto the border on either side of it):
//! - `balance = 0`: every output pixel's interpolation footprint is inside the source
//!   ([`footprint_inside`], the test the ISP's remap uses), checked on the map itself;
//! - `balance = 1`: every source pixel centre lands within the output's pixel centres,
//!   `[0, width-1] x [0, height-1]`, through the inverse model (for a model that inverts the
//!   whole source image, and a rectified camera that sees all of it; pixels the model cannot
//!   invert are left out).

use super::{CameraModel, Distortion, Intrinsics};
use nalgebra::{Matrix3, Vector3};

const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// The first zoom (relative focal length change) tried when the candidate view leaves the
/// source, and the resolution the zoom is searched to: 1e-9 of the focal length is a few
/// millionths of a pixel at the edge of a 1080p view.
const ZOOM_STEP: f64 = 1e-9;
/// The zoom beyond which the search gives up: a view whose centre does not see the source.
const MAX_ZOOM: f64 = 1e6;
/// Whole maps built past the border search when an interior pixel still leaves the source
/// (each zooms four times further); none are needed for a lens that does not fold in view.
const WHOLE_MAP_RETRIES: usize = 8;

/// Whether the bilinear footprint of the source coordinate `p` lies inside a `src_w` x
/// `src_h` image, that is every pixel the interpolation reads with a non-zero weight exists.
/// That holds exactly on `[0, w-1] x [0, h-1]`: a coordinate in `[k, k+1)` reads pixels `k`
/// and `k + 1` with weights `k + 1 - x` and `x - k`, so on the last column (x = w-1) the
/// weight of the pixel past the edge is zero, and anything below 0 or beyond w-1 reads a
/// missing pixel. NaN (no source) is outside. `isp::undistort` writes the pixels this refuses
/// black.
#[inline]
pub fn footprint_inside(p: [f32; 2], src_w: usize, src_h: usize) -> bool {
    let (x, y) = (p[0] as f64, p[1] as f64);
    x >= 0.0
        && y >= 0.0
        && x <= src_w.saturating_sub(1) as f64
        && y <= src_h.saturating_sub(1) as f64
}

/// The camera matrix for undistorted output of size `new_size`, with no rectification
/// rotation (a monocular camera); see [`rectification_map`].
pub fn new_camera_matrix(model: &CameraModel, balance: f64, new_size: (u32, u32)) -> Intrinsics {
    rectified_camera(model, &IDENTITY, balance, new_size).0
}

/// The camera matrix for rectified output of size `new_size` and the source map for it (as
/// [`undistort_rectify_map`] builds it), for a camera rotated by `r` into the rectified frame.
///
/// With `balance = 0` the output shows only valid pixels: the candidate is the largest
/// axis-aligned rectangle inside the undistorted source border (traced through the inverse model
/// at the centres of every border pixel), stretched to the output; if any output pixel of that
/// candidate's map then reads outside the source (rounding, or a border bulging between two
/// pixel centres) the view is zoomed in about its centre, by the least amount found by
/// bisection to 1e-9 of the focal length, until none does. With `balance = 1` every source
/// pixel is seen: the bounding box of where the border pixel centres land (which bounds where
/// every pixel centre lands, see `every_source_pixel`) is stretched to the output's pixel
/// centres, as OpenCV's getOptimalNewCameraMatrix does, and widened by a few rounding steps if
/// an extreme lands past the edge. Values
/// in between blend focal lengths and principal point of the two ends linearly, like OpenCV's
/// `alpha`. `balance` is clamped to [0, 1]; a zero `new_size` means the model's size. Source
/// pixels where the model is not invertible are left out; if no border pixel can be inverted,
/// the model's own K (scaled to `new_size`) is returned. If no zoom up to a millionfold makes
/// every footprint valid (a view whose centre does not see the source), the `balance = 0`
/// candidate is returned as it is; the map then says which pixels have no source.
pub fn rectification_map(
    model: &CameraModel,
    r: &[[f64; 3]; 3],
    balance: f64,
    new_size: (u32, u32),
) -> (Intrinsics, Vec<[f32; 2]>) {
    let (k, map, (nw, nh)) = rectified_camera(model, r, balance, new_size);
    let map = map.unwrap_or_else(|| undistort_rectify_map(model, r, &k, nw, nh));
    (k, map)
}

/// The new camera matrix, the map if it was built on the way, and the output size.
fn rectified_camera(
    model: &CameraModel,
    r: &[[f64; 3]; 3],
    balance: f64,
    new_size: (u32, u32),
) -> (Intrinsics, Option<Vec<[f32; 2]>>, (u32, u32)) {
    let balance = if balance.is_finite() {
        balance.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let size = if new_size.0 == 0 || new_size.1 == 0 {
        (model.width, model.height)
    } else {
        new_size
    };
    let rot = Matrix3::from_fn(|i, j| r[i][j]);
    let Some(border) = trace_border(model, &rot) else {
        return (scaled_intrinsics(model, size), None, size);
    };
    let valid = (balance < 1.0).then(|| valid_only(model, r, fit(border.inner, size), size));
    let seen = (balance > 0.0).then(|| every_source_pixel(&border.extremes, size));
    let mix = |p: f64, q: f64| p * (1.0 - balance) + q * balance;
    match (valid, seen) {
        (Some((a, map)), None) => (a, Some(map), size),
        (None, Some(b)) => (b, None, size),
        (Some((a, _)), Some(b)) => {
            let k = Intrinsics {
                fx: mix(a.fx, b.fx),
                fy: mix(a.fy, b.fy),
                cx: mix(a.cx, b.cx),
                cy: mix(a.cy, b.cy),
                skew: 0.0,
            };
            (k, None, size)
        }
        (None, None) => unreachable!("balance is either below 1 or above 0"),
    }
}

/// A box in rectified normalised coordinates: x0, x1, y0, y1.
type Box4 = [f64; 4];

struct Border {
    /// The innermost extent of each edge (the candidate for valid pixels only).
    inner: Box4,
    /// The border points with the least and greatest x and y: the bounding box of the border.
    extremes: [[f64; 2]; 4],
}

/// A source pixel centre to rectified normalised coordinates: None where the model does not
/// invert it or the ray is not in front of the rectified camera.
#[inline]
fn rectified_normalized(
    model: &CameraModel,
    rot: &Matrix3<f64>,
    limit: f64,
    u: f64,
    v: f64,
) -> Option<[f64; 2]> {
    let [xd, yd] = model.intrinsics.to_normalized(u, v);
    let [x, y] = model.distortion.undistort_with_limit(xd, yd, limit).ok()?;
    let q = rot * Vector3::new(x, y, 1.0);
    let p = [q.x / q.z, q.y / q.z];
    (q.z > 0.0 && p[0].is_finite() && p[1].is_finite()).then_some(p)
}

/// Traces the source border through the inverse model at the centre of every border pixel
/// (0 ..= width-1, 0 ..= height-1, as OpenCV's getOptimalNewCameraMatrix takes the border).
/// None if no border pixel can be inverted or the border has no extent.
fn trace_border(model: &CameraModel, rot: &Matrix3<f64>) -> Option<Border> {
    let (w, h) = (model.width.max(1), model.height.max(1));
    let limit = model.distortion.valid_limit();
    let mut ext: Option<[[f64; 2]; 4]> = None;
    let (mut ix0, mut ix1, mut iy0, mut iy1) = (f64::MIN, f64::MAX, f64::MIN, f64::MAX);
    let (wl, hl) = ((w - 1) as f64, (h - 1) as f64);
    let top_bottom = (0..w).flat_map(|u| [(u as f64, 0.0, 0u8), (u as f64, hl, 1)]);
    let sides = (0..h).flat_map(|v| [(0.0, v as f64, 2u8), (wl, v as f64, 3)]);
    for (u, v, edge) in top_bottom.chain(sides) {
        let Some([x, y]) = rectified_normalized(model, rot, limit, u, v) else {
            continue;
        };
        let e = ext.get_or_insert([[x, y]; 4]);
        if x < e[0][0] {
            e[0] = [x, y];
        }
        if x > e[1][0] {
            e[1] = [x, y];
        }
        if y < e[2][1] {
            e[2] = [x, y];
        }
        if y > e[3][1] {
            e[3] = [x, y];
        }
        match edge {
            0 => iy0 = iy0.max(y),
            1 => iy1 = iy1.min(y),
            2 => ix0 = ix0.max(x),
            _ => ix1 = ix1.min(x),
        }
    }
    let extremes = ext?;
    let outer = [
        extremes[0][0],
        extremes[1][0],
        extremes[2][1],
        extremes[3][1],
    ];
    if outer[1] <= outer[0] || outer[3] <= outer[2] {
        return None;
    }
    // The border folds over itself: fall back to the outer box for the "valid only" end too
    // (the zoom search then narrows it).
    let inner = if ix1 <= ix0 || iy1 <= iy0 {
        outer
    } else {
        [ix0, ix1, iy0, iy1]
    };
    Some(Border { inner, extremes })
}

/// The model's own K scaled to `size`, for a model whose border cannot be traced.
fn scaled_intrinsics(model: &CameraModel, (nw, nh): (u32, u32)) -> Intrinsics {
    let sx = nw as f64 / model.width.max(1) as f64;
    let sy = nh as f64 / model.height.max(1) as f64;
    let k = model.intrinsics;
    Intrinsics {
        fx: k.fx * sx,
        fy: k.fy * sy,
        cx: (k.cx + 0.5) * sx - 0.5,
        cy: (k.cy + 0.5) * sy - 0.5,
        skew: 0.0,
    }
}

/// The camera matrix that stretches the box `b` onto the output's pixel centres.
fn fit(b: Box4, (nw, nh): (u32, u32)) -> Intrinsics {
    let (nw1, nh1) = (nw.max(2) as f64 - 1.0, nh.max(2) as f64 - 1.0);
    let fx = nw1 / (b[1] - b[0]);
    let fy = nh1 / (b[3] - b[2]);
    Intrinsics {
        fx,
        fy,
        cx: -fx * b[0],
        cy: -fy * b[2],
        skew: 0.0,
    }
}

/// `k` with its focal lengths scaled by `s` about the output's centre (the centre pixel keeps
/// its ray): `s > 1` narrows the view, `s < 1` widens it.
fn zoom(k: &Intrinsics, s: f64, (nw, nh): (u32, u32)) -> Intrinsics {
    let (c, d) = ((nw as f64 - 1.0) / 2.0, (nh as f64 - 1.0) / 2.0);
    Intrinsics {
        fx: k.fx * s,
        fy: k.fy * s,
        cx: c + s * (k.cx - c),
        cy: d + s * (k.cy - d),
        skew: k.skew,
    }
}

/// The `balance = 0` end: `candidate`, zoomed in as little as needed for every output pixel's
/// footprint to be inside the source, with its map.
///
/// The search checks the map's border rows and columns, computed bit for bit as the map
/// computes them (the map is continuous and one-to-one over a view inside the source, so its
/// inside follows its border); the map of the result is then built and checked whole, and
/// zoomed further if an interior pixel still leaves (only a lens that folds inside the view
/// could do that).
fn valid_only(
    model: &CameraModel,
    r: &[[f64; 3]; 3],
    candidate: Intrinsics,
    size: (u32, u32),
) -> (Intrinsics, Vec<[f32; 2]>) {
    let src = (model.width as usize, model.height as usize);
    let mut k = candidate;
    // The zoom of `k` (0: the candidate itself).
    let mut d = 0.0;
    if !border_inside(model, r, &k, size) {
        // Grow the zoom until the border is inside, then bisect between the last zoom that
        // fails and the first that passes.
        let mut lo = 0.0;
        d = ZOOM_STEP;
        while !border_inside(model, r, &zoom(&candidate, 1.0 + d, size), size) {
            lo = d;
            d *= 8.0;
            if d > MAX_ZOOM {
                let map = undistort_rectify_map(model, r, &candidate, size.0, size.1);
                return (candidate, map);
            }
        }
        while d - lo > ZOOM_STEP.max(1e-3 * d) {
            let mid = 0.5 * (lo + d);
            if border_inside(model, r, &zoom(&candidate, 1.0 + mid, size), size) {
                d = mid;
            } else {
                lo = mid;
            }
        }
        k = zoom(&candidate, 1.0 + d, size);
    }
    for _ in 0..WHOLE_MAP_RETRIES {
        let map = undistort_rectify_map(model, r, &k, size.0, size.1);
        if map.iter().all(|p| footprint_inside(*p, src.0, src.1)) {
            return (k, map);
        }
        d = if d == 0.0 { ZOOM_STEP } else { 4.0 * d };
        k = zoom(&candidate, 1.0 + d, size);
    }
    let map = undistort_rectify_map(model, r, &k, size.0, size.1);
    (k, map)
}

/// Whether every pixel on the border rows and columns of the map for `k` has its footprint
/// inside the source: the same values as [`undistort_rectify_map`], without projecting the
/// interior.
fn border_inside(model: &CameraModel, r: &[[f64; 3]; 3], k: &Intrinsics, size: (u32, u32)) -> bool {
    let (nw, nh) = (size.0 as usize, size.1 as usize);
    let Some(rays) = OutputRays::new(model, r, k) else {
        return false;
    };
    let (sw, sh) = (model.width as usize, model.height as usize);
    let ok = |p: Vector3<f64>| footprint_inside(rays.project(model, p), sw, sh);
    (0..nh).all(|v| {
        let mut row = rays.row(v);
        if v == 0 || v + 1 == nh {
            row.take(nw).all(ok)
        } else {
            row.next().is_some_and(ok) && (nw < 2 || row.nth(nw - 2).is_some_and(ok))
        }
    })
}

/// The `balance = 1` end: every source pixel centre the view can show lands in
/// `[0, nw-1] x [0, nh-1]` through the inverse model. `ext` are the border pixels with the
/// least and greatest x and y: where the model inverts the whole source image, the inverse is
/// continuous and one-to-one on it, so the image of the source rectangle is bounded by the
/// image of its border and no pixel centre inside (a pixel or more from the border) lands
/// beyond the border's extremes (`tests/rectify.rs` checks every source pixel).
fn every_source_pixel(ext: &[[f64; 2]; 4], size: (u32, u32)) -> Intrinsics {
    let k = fit([ext[0][0], ext[1][0], ext[2][1], ext[3][1]], size);
    // Rounding can put an extreme a step past the edge. Pixels are monotone in the normalised
    // coordinates (the matrix has no skew) in floating point too, so the extremes decide for
    // every pixel.
    let (nw1, nh1) = (size.0 as f64 - 1.0, size.1 as f64 - 1.0);
    let all_in = |k: &Intrinsics| {
        ext.iter().all(|p| {
            let [u, v] = k.to_pixel(p[0], p[1]);
            (0.0..=nw1).contains(&u) && (0.0..=nh1).contains(&v)
        })
    };
    if all_in(&k) {
        return k;
    }
    let mut d = 1e-15;
    while d < 0.5 {
        let z = zoom(&k, 1.0 - d, size);
        if all_in(&z) {
            return z;
        }
        d *= 8.0;
    }
    k
}

/// The rays of the output pixels, walked along a row as the map walks them.
struct OutputRays {
    inv: Matrix3<f64>,
    step: Vector3<f64>,
    fisheye_limit: f64,
}

impl OutputRays {
    /// None for a singular or non-finite `new_k * r`.
    fn new(model: &CameraModel, r: &[[f64; 3]; 3], new_k: &Intrinsics) -> Option<Self> {
        let k = Matrix3::from_fn(|i, j| new_k.matrix()[i][j]);
        let rm = Matrix3::from_fn(|i, j| r[i][j]);
        let inv = (k * rm).try_inverse()?;
        if !inv.iter().all(|v| v.is_finite()) {
            return None;
        }
        let fisheye_limit = match model.distortion {
            Distortion::Fisheye { .. } => model.distortion.valid_limit(),
            _ => 0.0,
        };
        Some(Self {
            inv,
            step: inv.column(0).into_owned(),
            fisheye_limit,
        })
    }

    /// The rays of row `v` from column 0 on: affine along the row, so a start and a step.
    fn row(&self, v: usize) -> impl Iterator<Item = Vector3<f64>> {
        let mut p = self.inv * Vector3::new(0.0, v as f64, 1.0);
        let step = self.step;
        std::iter::from_fn(move || {
            let q = p;
            p += step;
            Some(q)
        })
    }

    #[inline]
    fn project(&self, model: &CameraModel, p: Vector3<f64>) -> [f32; 2] {
        match model.project_limited([p.x, p.y, p.z], self.fisheye_limit) {
            Some([u, v]) if u.is_finite() && v.is_finite() => [u as f32, v as f32],
            _ => [f32::NAN; 2],
        }
    }
}

/// Source pixel coordinates (x, y) in the distorted input for each pixel of an `out_w` x `out_h`
/// rectified output, row-major. `r` rotates the original camera frame into the rectified one
/// (ROS `rectification_matrix`; identity for a monocular camera), `new_k` is the output camera
/// matrix (ROS `projection_matrix` left 3x3). Output pixel -> `(new_k * r)^-1` -> ray -> the
/// forward model of `model`. Rays that do not project (behind a pinhole camera, beyond the
/// fisheye's one-to-one angle) get NaN; a singular `new_k * r` gives an all-NaN map.
pub fn undistort_rectify_map(
    model: &CameraModel,
    r: &[[f64; 3]; 3],
    new_k: &Intrinsics,
    out_w: u32,
    out_h: u32,
) -> Vec<[f32; 2]> {
    let n = out_w as usize * out_h as usize;
    let mut map = vec![[f32::NAN; 2]; n];
    let Some(rays) = OutputRays::new(model, r, new_k) else {
        return map;
    };
    for (v, row) in map.chunks_exact_mut(out_w.max(1) as usize).enumerate() {
        for (out, p) in row.iter_mut().zip(rays.row(v)) {
            *out = rays.project(model, p);
        }
    }
    map
}
