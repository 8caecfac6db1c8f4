//! Camera geometry: the pinhole model with lens distortion, its inverse, rectification, and the
//! calibration file formats.
//!
//! Conventions (module-wide):
//! - camera frame: z along the optical axis, x right, y down;
//! - normalised image coordinates: (X/Z, Y/Z) before distortion;
//! - pixel coordinates: (0,0) is the centre of the top-left pixel, so the image centre is
//!   (width/2 - 0.5, height/2 - 0.5).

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

impl Distortion {
    /// Undistorted normalised coordinates to distorted normalised coordinates (the forward model).
    pub fn distort(&self, x: f64, y: f64) -> [f64; 2] {
        match *self {
            Distortion::None => [x, y],
            Distortion::PlumbBob { k, p } => {
                brown_conrady(x, y, [k[0], k[1], k[2], 0.0, 0.0, 0.0], p)
            }
            Distortion::Rational { k, p } => brown_conrady(x, y, k, p),
            Distortion::Fisheye { k } => {
                let r = (x * x + y * y).sqrt();
                if r < 1e-12 {
                    return [x, y];
                }
                let t = r.atan();
                let t2 = t * t;
                let td = t * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))));
                let s = td / r;
                [x * s, y * s]
            }
        }
    }
}

#[inline]
fn brown_conrady(x: f64, y: f64, k: [f64; 6], p: [f64; 2]) -> [f64; 2] {
    let r2 = x * x + y * y;
    let num = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[2]));
    let den = 1.0 + r2 * (k[3] + r2 * (k[4] + r2 * k[5]));
    let radial = num / den;
    let xy = x * y;
    [
        x * radial + 2.0 * p[0] * xy + p[1] * (r2 + 2.0 * x * x),
        y * radial + p[0] * (r2 + 2.0 * y * y) + 2.0 * p[1] * xy,
    ]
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
    /// A point in the camera frame to pixels (None behind the camera).
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        if p[2] <= 0.0 {
            return None;
        }
        let [xd, yd] = self.distortion.distort(p[0] / p[2], p[1] / p[2]);
        Some(self.intrinsics.to_pixel(xd, yd))
    }
}
