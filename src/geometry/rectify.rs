//! Rectified output: the new camera matrix and the per-pixel source map the ISP resamples with.
//!
//! The map is built with the forward model only (output pixel -> ray -> distort -> source
//! pixel), which is exact and needs no iteration; the iterative inverse is only used to find the
//! image border in undistorted coordinates for the new camera matrix.

use super::{CameraModel, Distortion, Intrinsics};
use nalgebra::Matrix3;

/// Samples along each image edge when tracing the undistorted border.
const BORDER_SAMPLES: usize = 64;

/// The camera matrix for undistorted (rectified) output of size `new_size`.
///
/// The source image border is traced through the inverse model at the centres of the outermost
/// pixels (0 ..= width-1, 0 ..= height-1, as OpenCV's getOptimalNewCameraMatrix does). With
/// `balance = 0` the output shows only valid pixels (the largest axis-aligned rectangle inside the
/// undistorted border is stretched to the output), with `balance = 1` every source pixel is
/// visible (the border's bounding box fits the output, with black corners); values between blend
/// focal lengths and principal point linearly, like OpenCV's `alpha`. `balance` is clamped to
/// [0, 1]; a zero `new_size` means the model's size. Border points where the model is not
/// invertible are left out; if none can be inverted the model's own K (scaled to `new_size`) is
/// returned.
pub fn new_camera_matrix(model: &CameraModel, balance: f64, new_size: (u32, u32)) -> Intrinsics {
    let balance = if balance.is_finite() {
        balance.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (nw, nh) = if new_size.0 == 0 || new_size.1 == 0 {
        (model.width, model.height)
    } else {
        new_size
    };
    let (w, h) = (
        model.width.max(1) as f64 - 1.0,
        model.height.max(1) as f64 - 1.0,
    );
    let limit = model.distortion.valid_limit();
    let undist = |u: f64, v: f64| {
        let [xd, yd] = model.intrinsics.to_normalized(u, v);
        model.distortion.undistort_with_limit(xd, yd, limit).ok()
    };
    // Outer: bounding box of the whole border; inner: the innermost extent of each edge.
    let (mut ox0, mut ox1, mut oy0, mut oy1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let (mut ix0, mut ix1, mut iy0, mut iy1) = (f64::MIN, f64::MAX, f64::MIN, f64::MAX);
    let mut any = false;
    for i in 0..=BORDER_SAMPLES {
        let s = i as f64 / BORDER_SAMPLES as f64;
        let edges = [
            (s * w, 0.0, 0u8),
            (s * w, h, 1),
            (0.0, s * h, 2),
            (w, s * h, 3),
        ];
        for (u, v, edge) in edges {
            let Some([x, y]) = undist(u, v) else { continue };
            any = true;
            ox0 = ox0.min(x);
            ox1 = ox1.max(x);
            oy0 = oy0.min(y);
            oy1 = oy1.max(y);
            match edge {
                0 => iy0 = iy0.max(y),
                1 => iy1 = iy1.min(y),
                2 => ix0 = ix0.max(x),
                _ => ix1 = ix1.min(x),
            }
        }
    }
    let (nw1, nh1) = (nw.max(2) as f64 - 1.0, nh.max(2) as f64 - 1.0);
    if !any || ox1 <= ox0 || oy1 <= oy0 {
        let sx = nw as f64 / model.width.max(1) as f64;
        let sy = nh as f64 / model.height.max(1) as f64;
        let k = model.intrinsics;
        return Intrinsics {
            fx: k.fx * sx,
            fy: k.fy * sy,
            cx: (k.cx + 0.5) * sx - 0.5,
            cy: (k.cy + 0.5) * sy - 0.5,
            skew: 0.0,
        };
    }
    if ix1 <= ix0 || iy1 <= iy0 {
        // The border folds over itself: fall back to the outer box for the "valid only" end too.
        (ix0, ix1, iy0, iy1) = (ox0, ox1, oy0, oy1);
    }
    let fit = |x0: f64, x1: f64, y0: f64, y1: f64| {
        let fx = nw1 / (x1 - x0);
        let fy = nh1 / (y1 - y0);
        (fx, fy, -fx * x0, -fy * y0)
    };
    let a = fit(ix0, ix1, iy0, iy1);
    let b = fit(ox0, ox1, oy0, oy1);
    let mix = |p: f64, q: f64| p * (1.0 - balance) + q * balance;
    Intrinsics {
        fx: mix(a.0, b.0),
        fy: mix(a.1, b.1),
        cx: mix(a.2, b.2),
        cy: mix(a.3, b.3),
        skew: 0.0,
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
    let k = Matrix3::from_fn(|i, j| new_k.matrix()[i][j]);
    let rm = Matrix3::from_fn(|i, j| r[i][j]);
    let Some(inv) = (k * rm).try_inverse() else {
        return map;
    };
    if !inv.iter().all(|v| v.is_finite()) {
        return map;
    }
    let limit = match model.distortion {
        Distortion::Fisheye { .. } => model.distortion.valid_limit(),
        _ => 0.0,
    };
    for (v, row) in map.chunks_exact_mut(out_w.max(1) as usize).enumerate() {
        let v = v as f64;
        // The ray is affine along a row: start and step once per row.
        let mut p = inv * nalgebra::Vector3::new(0.0, v, 1.0);
        let step = inv.column(0).into_owned();
        for out in row.iter_mut() {
            *out = project_ray(model, [p.x, p.y, p.z], limit);
            p += step;
        }
    }
    map
}

#[inline]
fn project_ray(model: &CameraModel, p: [f64; 3], fisheye_limit: f64) -> [f32; 2] {
    match model.project_limited(p, fisheye_limit) {
        Some([u, v]) if u.is_finite() && v.is_finite() => [u as f32, v as f32],
        _ => [f32::NAN; 2],
    }
}
