//! Camera geometry: the pinhole model with lens distortion, its inverse, rectification, and the
//! calibration file formats.
//!
//! The ISP's undistort stage, the calibration tool and the published camera_info all go through
//! this one model so that a pixel means the same thing everywhere.
//!
//! Conventions (module-wide):
//! - world frame: whatever the caller's 3D points are in; a [`Pose`] maps world to camera,
//!   `X_cam = R * X_world + t` with `R` orthonormal (`R^-1 = R^T`);
//! - camera frame: z along the optical axis, x right, y down;
//! - normalised image coordinates: (X/Z, Y/Z) before distortion ("undistorted"), and the same
//!   after the lens model ("distorted");
//! - pixel coordinates: (0,0) is the centre of the top-left pixel, so the image centre is
//!   (width/2 - 0.5, height/2 - 0.5); `u = fx * xd + skew * yd + cx`, `v = fy * yd + cy`.
//!
//! Distortion has no closed-form inverse. [`CameraModel::undistort_normalized`] solves it with a
//! damped Newton iteration on the analytic Jacobian to machine precision (OpenCV's fixed five
//! fixed-point steps leave up to pixels of error on strong lenses), and refuses points outside the
//! region where the forward model is one-to-one (the radius where the radial profile stops growing)
//! instead of returning a second, wrong solution.

mod io;
mod rectify;
mod yaml;

pub use io::{CameraInfo, Roi};
pub use rectify::{footprint_inside, new_camera_matrix, rectification_map, undistort_rectify_map};

use crate::{Error, Result};
use nalgebra::{Matrix3, Rotation3, Vector3};

/// Focal lengths, principal point and skew, in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub skew: f64,
}

impl Intrinsics {
    /// Normalised (already distorted) coordinates to pixels.
    #[inline]
    pub fn to_pixel(&self, x: f64, y: f64) -> [f64; 2] {
        [self.fx * x + self.skew * y + self.cx, self.fy * y + self.cy]
    }

    /// Pixels to normalised (still distorted) coordinates: the exact inverse of [`Self::to_pixel`].
    #[inline]
    pub fn to_normalized(&self, u: f64, v: f64) -> [f64; 2] {
        let y = (v - self.cy) / self.fy;
        [(u - self.cx - self.skew * y) / self.fx, y]
    }

    /// The 3x3 camera matrix K, row-major.
    pub fn matrix(&self) -> [[f64; 3]; 3] {
        [
            [self.fx, self.skew, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ]
    }

    /// From a 3x3 camera matrix; refused unless it is upper triangular with positive focal
    /// lengths and a unit last row.
    pub fn from_matrix(k: &[[f64; 3]; 3]) -> Result<Self> {
        let finite = k.iter().flatten().all(|v| v.is_finite());
        let shape_ok = k[1][0] == 0.0 && k[2][0] == 0.0 && k[2][1] == 0.0 && k[2][2] == 1.0;
        if !finite || !shape_ok || k[0][0] <= 0.0 || k[1][1] <= 0.0 {
            return Err(Error::Geometry(format!(
                "camera matrix {k:?} is not [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0"
            )));
        }
        Ok(Self {
            fx: k[0][0],
            fy: k[1][1],
            cx: k[0][2],
            cy: k[1][2],
            skew: k[0][1],
        })
    }
}

/// Lens distortion models, with the names ROS gives them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Distortion {
    None,
    /// ROS `plumb_bob`, Brown-Conrady: k1, k2, p1, p2, k3.
    PlumbBob {
        k: [f64; 3],
        p: [f64; 2],
    },
    /// ROS `rational_polynomial`: k1..k6 with p1, p2 (OpenCV order k1 k2 p1 p2 k3 k4 k5 k6).
    Rational {
        k: [f64; 6],
        p: [f64; 2],
    },
    /// ROS `equidistant` / Foxglove `kannala_brandt`: k1..k4 on the angle of incidence.
    Fisheye {
        k: [f64; 4],
    },
}

/// Largest normalised radius (tan of ~87 degrees) searched for the end of the one-to-one region
/// of the pinhole models: beyond it a pinhole projection is meaningless anyway.
const MAX_PINHOLE_RADIUS: f64 = 20.0;
/// Samples of the radial profile when looking for where it stops increasing.
const PROFILE_STEPS: usize = 4000;

impl Distortion {
    /// Undistorted normalised coordinates to distorted normalised coordinates (the forward model).
    pub fn distort(&self, x: f64, y: f64) -> [f64; 2] {
        match *self {
            Distortion::None => [x, y],
            Distortion::PlumbBob { k, p } => {
                brown_conrady(x, y, [k[0], k[1], k[2], 0.0, 0.0, 0.0], p).0
            }
            Distortion::Rational { k, p } => brown_conrady(x, y, k, p).0,
            Distortion::Fisheye { k } => {
                let r = (x * x + y * y).sqrt();
                if r < 1e-12 {
                    return [x, y];
                }
                let s = fisheye_theta_d(k, r.atan()) / r;
                [x * s, y * s]
            }
        }
    }

    /// The forward model and its 2x2 Jacobian `d(xd, yd) / d(x, y)`, row-major.
    pub fn distort_with_jacobian(&self, x: f64, y: f64) -> ([f64; 2], [[f64; 2]; 2]) {
        match *self {
            Distortion::None => ([x, y], [[1.0, 0.0], [0.0, 1.0]]),
            Distortion::PlumbBob { k, p } => {
                brown_conrady(x, y, [k[0], k[1], k[2], 0.0, 0.0, 0.0], p)
            }
            Distortion::Rational { k, p } => brown_conrady(x, y, k, p),
            Distortion::Fisheye { k } => {
                let r2 = x * x + y * y;
                let r = r2.sqrt();
                if r < 1e-9 {
                    // theta_d ~ theta ~ r near the axis, so the map is the identity to first order.
                    return ([x, y], [[1.0, 0.0], [0.0, 1.0]]);
                }
                let t = r.atan();
                let td = fisheye_theta_d(k, t);
                let s = td / r;
                // d(theta_d)/dr = theta_d'(theta) / (1 + r^2); ds/dr = (theta_d' - s) / r.
                let dtd = fisheye_dtheta_d(k, t) / (1.0 + r2);
                let ds_dr = (dtd - s) / r;
                let j = [
                    [s + x * ds_dr * x / r, x * ds_dr * y / r],
                    [y * ds_dr * x / r, s + y * ds_dr * y / r],
                ];
                ([x * s, y * s], j)
            }
        }
    }

    /// The ROS `distortion_model` name.
    pub fn ros_name(&self) -> &'static str {
        match self {
            // ROS has no name for "none"; plumb_bob with zero coefficients is what it publishes.
            Distortion::None | Distortion::PlumbBob { .. } => "plumb_bob",
            Distortion::Rational { .. } => "rational_polynomial",
            Distortion::Fisheye { .. } => "equidistant",
        }
    }

    /// Coefficients in ROS / OpenCV order (k1 k2 p1 p2 k3 [k4 k5 k6], or k1..k4 for the fisheye).
    pub fn coefficients(&self) -> Vec<f64> {
        match *self {
            Distortion::None => vec![0.0; 5],
            Distortion::PlumbBob { k, p } => vec![k[0], k[1], p[0], p[1], k[2]],
            Distortion::Rational { k, p } => vec![k[0], k[1], p[0], p[1], k[2], k[3], k[4], k[5]],
            Distortion::Fisheye { k } => k.to_vec(),
        }
    }

    /// From a ROS model name (`plumb_bob`, `rational_polynomial`, `equidistant`, Foxglove's
    /// `kannala_brandt`, and `fisheye`) and coefficients in ROS order. plumb_bob accepts 4 or 5
    /// coefficients (k3 = 0 when missing); an empty list means no distortion.
    pub fn from_ros(name: &str, d: &[f64]) -> Result<Self> {
        if let Some(bad) = d.iter().find(|v| !v.is_finite()) {
            return Err(Error::Geometry(format!(
                "distortion coefficient {bad} is not a finite number"
            )));
        }
        let wrong = |want: &str| {
            Error::Geometry(format!(
                "distortion model `{name}` needs {want} coefficients, got {}",
                d.len()
            ))
        };
        match name {
            "plumb_bob" | "radtan" | "brown_conrady" => match d.len() {
                0 => Ok(Distortion::None),
                4 => Ok(Distortion::PlumbBob {
                    k: [d[0], d[1], 0.0],
                    p: [d[2], d[3]],
                }),
                5 => Ok(Distortion::PlumbBob {
                    k: [d[0], d[1], d[4]],
                    p: [d[2], d[3]],
                }),
                _ => Err(wrong("4 or 5")),
            },
            "rational_polynomial" => match d.len() {
                8 => Ok(Distortion::Rational {
                    k: [d[0], d[1], d[4], d[5], d[6], d[7]],
                    p: [d[2], d[3]],
                }),
                _ => Err(wrong("8")),
            },
            "equidistant" | "kannala_brandt" | "fisheye" => match d.len() {
                4 => Ok(Distortion::Fisheye {
                    k: [d[0], d[1], d[2], d[3]],
                }),
                _ => Err(wrong("4")),
            },
            "none" | "" if d.iter().all(|v| *v == 0.0) => Ok(Distortion::None),
            other => Err(Error::Unsupported(format!(
                "distortion model `{other}` (known: plumb_bob, rational_polynomial, equidistant, \
                 kannala_brandt)"
            ))),
        }
    }

    /// Where the model stops being one-to-one. For the pinhole models: the largest undistorted
    /// normalised radius up to which `r * radial(r)` keeps increasing (and the rational
    /// denominator stays positive). For the fisheye: the largest incidence angle (radians) up to
    /// which `theta_d(theta)` keeps increasing, at most pi.
    pub fn valid_limit(&self) -> f64 {
        match *self {
            Distortion::None => f64::INFINITY,
            Distortion::PlumbBob { k, .. } => {
                radial_limit(&|r2| radial_with_derivative([k[0], k[1], k[2], 0.0, 0.0, 0.0], r2))
            }
            Distortion::Rational { k, .. } => radial_limit(&|r2| radial_with_derivative(k, r2)),
            Distortion::Fisheye { k } => {
                let mut prev = 0.0;
                for i in 1..=PROFILE_STEPS {
                    let t = std::f64::consts::PI * i as f64 / PROFILE_STEPS as f64;
                    if fisheye_dtheta_d(k, t) <= 0.0 {
                        return prev;
                    }
                    prev = t;
                }
                std::f64::consts::PI
            }
        }
    }

    /// Distorted to undistorted normalised coordinates, given the limit from
    /// [`Self::valid_limit`] (pass it in so batches compute it once).
    pub fn undistort_with_limit(&self, xd: f64, yd: f64, limit: f64) -> Result<[f64; 2]> {
        if !xd.is_finite() || !yd.is_finite() {
            return Err(Error::Geometry(format!(
                "cannot undistort non-finite point ({xd}, {yd})"
            )));
        }
        match *self {
            Distortion::None => Ok([xd, yd]),
            Distortion::Fisheye { k } => {
                let rd = (xd * xd + yd * yd).sqrt();
                let theta = fisheye_solve_theta(k, rd, limit)?;
                if theta >= std::f64::consts::FRAC_PI_2 {
                    return Err(Error::Geometry(format!(
                        "distorted point ({xd}, {yd}) sees {:.1} degrees off axis: no normalised \
                         coordinate exists at or beyond 90 degrees (use pixel_to_ray)",
                        theta.to_degrees()
                    )));
                }
                if rd < 1e-15 {
                    return Ok([xd, yd]);
                }
                let s = theta.tan() / rd;
                Ok([xd * s, yd * s])
            }
            _ => newton_undistort(self, xd, yd, limit),
        }
    }

    /// Distorted to undistorted normalised coordinates (see [`Self::undistort_with_limit`]).
    pub fn undistort(&self, xd: f64, yd: f64) -> Result<[f64; 2]> {
        self.undistort_with_limit(xd, yd, self.valid_limit())
    }
}

/// Brown-Conrady with the rational radial term; returns the point and its Jacobian.
#[inline]
fn brown_conrady(x: f64, y: f64, k: [f64; 6], p: [f64; 2]) -> ([f64; 2], [[f64; 2]; 2]) {
    let r2 = x * x + y * y;
    let (radial, dradial) = radial_with_derivative(k, r2);
    let xy = x * y;
    let out = [
        x * radial + 2.0 * p[0] * xy + p[1] * (r2 + 2.0 * x * x),
        y * radial + p[0] * (r2 + 2.0 * y * y) + 2.0 * p[1] * xy,
    ];
    let cross = 2.0 * xy * dradial + 2.0 * p[0] * x + 2.0 * p[1] * y;
    let j = [
        [
            radial + 2.0 * x * x * dradial + 2.0 * p[0] * y + 6.0 * p[1] * x,
            cross,
        ],
        [
            cross,
            radial + 2.0 * y * y * dradial + 6.0 * p[0] * y + 2.0 * p[1] * x,
        ],
    ];
    (out, j)
}

/// The radial factor num/den at r^2 and its derivative with respect to r^2.
#[inline]
fn radial_with_derivative(k: [f64; 6], r2: f64) -> (f64, f64) {
    let num = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[2]));
    let den = 1.0 + r2 * (k[3] + r2 * (k[4] + r2 * k[5]));
    let dnum = k[0] + r2 * (2.0 * k[1] + 3.0 * r2 * k[2]);
    let dden = k[3] + r2 * (2.0 * k[4] + 3.0 * r2 * k[5]);
    (num / den, (dnum * den - num * dden) / (den * den))
}

/// First radius where d/dr (r * radial(r^2)) = radial + 2 r^2 radial' stops being positive.
fn radial_limit(f: &dyn Fn(f64) -> (f64, f64)) -> f64 {
    let mut prev = 0.0;
    for i in 1..=PROFILE_STEPS {
        let r = MAX_PINHOLE_RADIUS * i as f64 / PROFILE_STEPS as f64;
        let r2 = r * r;
        let (g, dg) = f(r2);
        if !g.is_finite() || g + 2.0 * r2 * dg <= 0.0 || g <= 0.0 {
            return prev;
        }
        prev = r;
    }
    f64::INFINITY
}

#[inline]
fn fisheye_theta_d(k: [f64; 4], t: f64) -> f64 {
    let t2 = t * t;
    t * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))
}

#[inline]
fn fisheye_dtheta_d(k: [f64; 4], t: f64) -> f64 {
    let t2 = t * t;
    1.0 + t2 * (3.0 * k[0] + t2 * (5.0 * k[1] + t2 * (7.0 * k[2] + t2 * 9.0 * k[3])))
}

/// theta_d is increasing on [0, limit], so Newton safeguarded by bisection on that bracket
/// always converges to the one root there.
fn fisheye_solve_theta(k: [f64; 4], rd: f64, limit: f64) -> Result<f64> {
    let top = fisheye_theta_d(k, limit);
    if rd > top {
        return Err(Error::Geometry(format!(
            "distorted radius {rd:.6} is beyond the fisheye model's one-to-one range (max \
             {top:.6} at {:.1} degrees)",
            limit.to_degrees()
        )));
    }
    let (mut lo, mut hi) = (0.0, limit);
    let mut t = rd.min(limit);
    for _ in 0..100 {
        let f = fisheye_theta_d(k, t) - rd;
        if f.abs() < 1e-15 {
            return Ok(t);
        }
        if f > 0.0 {
            hi = t;
        } else {
            lo = t;
        }
        let step = f / fisheye_dtheta_d(k, t);
        let next = t - step;
        t = if next > lo && next < hi {
            next
        } else {
            0.5 * (lo + hi)
        };
        if hi - lo < 1e-16 || step.abs() < 1e-16 {
            return Ok(t);
        }
    }
    Ok(t)
}

/// Damped Newton on `distort(x) - xd` with the analytic Jacobian. Starting at the distorted point
/// and halving steps that do not reduce the residual keeps it on the branch that contains the
/// optical axis; the solution is refused outside the one-to-one radius or where the Jacobian
/// folds (strong tangential terms).
fn newton_undistort(d: &Distortion, xd: f64, yd: f64, limit: f64) -> Result<[f64; 2]> {
    let mut x = [xd, yd];
    let residual = |x: [f64; 2]| {
        let (p, j) = d.distort_with_jacobian(x[0], x[1]);
        ([p[0] - xd, p[1] - yd], j)
    };
    let (mut f, mut j) = residual(x);
    let mut norm = f[0].hypot(f[1]);
    let tol = 1e-14 * (1.0 + xd.hypot(yd));
    let mut converged = norm <= tol;
    for _ in 0..100 {
        if converged {
            break;
        }
        let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
        if det.abs() < 1e-300 || !det.is_finite() {
            break;
        }
        let dx = [
            (j[1][1] * f[0] - j[0][1] * f[1]) / det,
            (-j[1][0] * f[0] + j[0][0] * f[1]) / det,
        ];
        let mut lambda = 1.0;
        let mut improved = false;
        for _ in 0..30 {
            let cand = [x[0] - lambda * dx[0], x[1] - lambda * dx[1]];
            if cand[0].hypot(cand[1]) <= limit {
                let (fc, jc) = residual(cand);
                let nc = fc[0].hypot(fc[1]);
                if nc.is_finite() && nc < norm {
                    x = cand;
                    f = fc;
                    j = jc;
                    norm = nc;
                    improved = true;
                    break;
                }
            }
            lambda *= 0.5;
        }
        if norm <= tol {
            converged = true;
        } else if !improved {
            break;
        }
    }
    let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
    // Accept a residual at the rounding floor even if the strict tolerance was not met.
    if (converged || norm <= 1e-12 * (1.0 + xd.hypot(yd))) && det > 0.0 {
        return Ok(x);
    }
    Err(Error::Geometry(format!(
        "distorted point ({xd:.6}, {yd:.6}) is outside the region where the {} model is \
         invertible (one-to-one up to undistorted radius {limit:.4}; residual {norm:.2e})",
        d.ros_name()
    )))
}

/// A rigid transform from world to camera: `X_cam = R * X_world + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
}

impl Pose {
    /// From a Rodrigues rotation vector (axis * angle, radians) and a translation.
    pub fn from_rvec(rvec: [f64; 3], t: [f64; 3]) -> Self {
        Self {
            rotation: Rotation3::from_scaled_axis(Vector3::from(rvec)),
            translation: Vector3::from(t),
        }
    }

    /// From a rotation matrix; refused unless it is orthonormal with determinant +1 (to 1e-6).
    pub fn from_matrix(r: &[[f64; 3]; 3], t: [f64; 3]) -> Result<Self> {
        let m = Matrix3::from_fn(|i, j| r[i][j]);
        let err = (m.transpose() * m - Matrix3::identity()).abs().max();
        if !err.is_finite() || err > 1e-6 || (m.determinant() - 1.0).abs() > 1e-6 {
            return Err(Error::Geometry(format!(
                "rotation {r:?} is not orthonormal with determinant 1 (R^T R - I off by {err:.2e})"
            )));
        }
        Ok(Self {
            rotation: Rotation3::from_matrix_unchecked(m),
            translation: Vector3::from(t),
        })
    }

    /// The rotation vector (axis * angle).
    pub fn rvec(&self) -> [f64; 3] {
        self.rotation.scaled_axis().into()
    }

    /// World to camera.
    #[inline]
    pub fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        (self.rotation * Vector3::from(p) + self.translation).into()
    }

    /// Camera to world, with `R^-1 = R^T`.
    #[inline]
    pub fn to_world(&self, p: [f64; 3]) -> [f64; 3] {
        (self.rotation.inverse() * (Vector3::from(p) - self.translation)).into()
    }

    /// The camera centre in world coordinates.
    pub fn camera_centre(&self) -> [f64; 3] {
        self.to_world([0.0; 3])
    }
}

/// A calibrated camera: image size, intrinsics and distortion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraModel {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    pub distortion: Distortion,
}

impl CameraModel {
    /// A point in the camera frame to pixels. None behind the camera for the pinhole models; the
    /// fisheye projects anything within its one-to-one angle, including beyond 90 degrees.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        let limit = match self.distortion {
            Distortion::Fisheye { .. } => self.distortion.valid_limit(),
            _ => 0.0,
        };
        self.project_limited(p, limit)
    }

    /// [`Self::project`] with the fisheye's one-to-one angle computed by the caller once.
    pub(crate) fn project_limited(&self, p: [f64; 3], fisheye_limit: f64) -> Option<[f64; 2]> {
        if let Distortion::Fisheye { k } = self.distortion {
            let r = p[0].hypot(p[1]);
            let theta = r.atan2(p[2]);
            if !theta.is_finite() || theta > fisheye_limit {
                return None;
            }
            if r < 1e-300 {
                return (p[2] > 0.0).then(|| self.intrinsics.to_pixel(0.0, 0.0));
            }
            let s = fisheye_theta_d(k, theta) / r;
            return Some(self.intrinsics.to_pixel(p[0] * s, p[1] * s));
        }
        if p[2] <= 0.0 {
            return None;
        }
        let [xd, yd] = self.distortion.distort(p[0] / p[2], p[1] / p[2]);
        Some(self.intrinsics.to_pixel(xd, yd))
    }

    /// A world point seen from `pose` to pixels.
    pub fn project_world(&self, pose: &Pose, p: [f64; 3]) -> Option<[f64; 2]> {
        self.project(pose.to_camera(p))
    }

    /// Undistorted normalised coordinates to pixels (distortion, then K).
    pub fn normalized_to_pixel(&self, x: f64, y: f64) -> [f64; 2] {
        let [xd, yd] = self.distortion.distort(x, y);
        self.intrinsics.to_pixel(xd, yd)
    }

    /// Distorted normalised coordinates to undistorted ones; Err where the model is not
    /// invertible (see the module docs).
    pub fn undistort_normalized(&self, xd: f64, yd: f64) -> Result<[f64; 2]> {
        self.distortion.undistort(xd, yd)
    }

    /// Pixels to undistorted normalised coordinates (the inverse of [`Self::normalized_to_pixel`]).
    pub fn pixel_to_normalized(&self, px: [f64; 2]) -> Result<[f64; 2]> {
        let [xd, yd] = self.intrinsics.to_normalized(px[0], px[1]);
        self.distortion.undistort(xd, yd)
    }

    /// The unit direction (camera frame) of the ray of 3D points a pixel sees; the depth along
    /// it is not recoverable from one view. Works beyond 90 degrees for the fisheye.
    pub fn pixel_to_ray(&self, px: [f64; 2]) -> Result<[f64; 3]> {
        let [xd, yd] = self.intrinsics.to_normalized(px[0], px[1]);
        if let Distortion::Fisheye { k } = self.distortion {
            let rd = xd.hypot(yd);
            let theta = fisheye_solve_theta(k, rd, self.distortion.valid_limit())?;
            if rd < 1e-15 {
                return Ok([0.0, 0.0, 1.0]);
            }
            let s = theta.sin() / rd;
            return Ok([xd * s, yd * s, theta.cos()]);
        }
        let [x, y] = self.distortion.undistort(xd, yd)?;
        let n = (x * x + y * y + 1.0).sqrt();
        Ok([x / n, y / n, 1.0 / n])
    }

    /// Pixels to undistorted normalised coordinates for many points at once (the one-to-one
    /// limit is computed once). Points that cannot be inverted get NaN; returns how many.
    pub fn undistort_pixels(&self, px: &[[f64; 2]], out: &mut [[f64; 2]]) -> Result<usize> {
        if px.len() != out.len() {
            return Err(Error::Invalid(format!(
                "undistort_pixels: {} input points but room for {}",
                px.len(),
                out.len()
            )));
        }
        let limit = self.distortion.valid_limit();
        let mut failed = 0;
        for (p, o) in px.iter().zip(out.iter_mut()) {
            let [xd, yd] = self.intrinsics.to_normalized(p[0], p[1]);
            *o = match self.distortion.undistort_with_limit(xd, yd, limit) {
                Ok(v) => v,
                Err(_) => {
                    failed += 1;
                    [f64::NAN; 2]
                }
            };
        }
        Ok(failed)
    }

    /// The image centre in pixel coordinates under the module's convention.
    pub fn image_centre(&self) -> [f64; 2] {
        [
            self.width as f64 / 2.0 - 0.5,
            self.height as f64 / 2.0 - 0.5,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(d: Distortion) -> CameraModel {
        CameraModel {
            width: 640,
            height: 480,
            intrinsics: Intrinsics {
                fx: 535.9,
                fy: 535.9,
                cx: 342.3,
                cy: 235.6,
                skew: 0.0,
            },
            distortion: d,
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let ds = [
            Distortion::PlumbBob {
                k: [-0.27, -0.04, 0.24],
                p: [0.0018, -0.0003],
            },
            Distortion::Rational {
                k: [0.5, -0.1, 0.01, 0.8, 0.05, 0.002],
                p: [0.001, 0.002],
            },
            Distortion::Fisheye {
                k: [-0.01, 0.02, -0.003, 0.001],
            },
        ];
        for d in ds {
            let (x, y) = (0.31, -0.22);
            let (_, j) = d.distort_with_jacobian(x, y);
            let h = 1e-6;
            for (c, (dx, dy)) in [(h, 0.0), (0.0, h)].into_iter().enumerate() {
                let a = d.distort(x + dx, y + dy);
                let b = d.distort(x - dx, y - dy);
                for r in 0..2 {
                    let num = (a[r] - b[r]) / (2.0 * h);
                    assert!((num - j[r][c]).abs() < 1e-7, "{d:?} J[{r}][{c}]");
                }
            }
        }
    }

    #[test]
    fn strong_barrel_is_refused_past_the_fold() {
        let m = model(Distortion::PlumbBob {
            k: [-0.5, 0.0, 0.0],
            p: [0.0, 0.0],
        });
        // r (1 - 0.5 r^2) peaks at r = sqrt(2/3), where rd = 0.544.
        let lim = m.distortion.valid_limit();
        assert!((lim - (2.0f64 / 3.0).sqrt()).abs() < 0.01, "{lim}");
        assert!(m.undistort_normalized(0.5, 0.0).is_ok());
        assert!(m.undistort_normalized(0.6, 0.0).is_err());
    }

    #[test]
    fn pose_round_trip() {
        let pose = Pose::from_rvec([0.1, -0.4, 0.25], [0.2, -0.1, 1.5]);
        let p = [0.3, 0.7, -0.2];
        let w = pose.to_world(pose.to_camera(p));
        for i in 0..3 {
            assert!((w[i] - p[i]).abs() < 1e-12);
        }
        let r = pose.rvec();
        let back = Pose::from_rvec(r, [0.0; 3]);
        assert!(
            (back.rotation.matrix() - pose.rotation.matrix())
                .abs()
                .max()
                < 1e-12
        );
        assert!(Pose::from_matrix(
            &[[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            [0.0; 3]
        )
        .is_err());
    }

    #[test]
    fn fisheye_ray_beyond_ninety_degrees() {
        let m = model(Distortion::Fisheye {
            k: [0.0, 0.0, 0.0, 0.0],
        });
        let p = [1.0, 0.5, -0.3];
        let px = m.project(p).expect("within the equidistant range");
        let ray = m.pixel_to_ray(px).unwrap();
        let n = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        for i in 0..3 {
            assert!((ray[i] - p[i] / n).abs() < 1e-9);
        }
        assert!(m.pixel_to_normalized(px).is_err());
    }
}
