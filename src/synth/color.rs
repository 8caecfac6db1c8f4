//! Colour science for the sensor model: published constants and the chain
//! scene linear sRGB -> XYZ (D65) -> XYZ under the scene illuminant (Bradford) -> camera.
//!
//! The camera's XYZ->camera matrix is independent of the illuminant (a linear sensor), so the
//! DNG ColorMatrix1 we write is that matrix normalised for the calibration illuminant the
//! way the DNG SDK does (the illuminant's white maps to a camera value whose largest component
//! is 1), and AsShotNeutral is the camera value of that white (DNG spec 1.6, chapter 6).

pub type M3 = [[f64; 3]; 3];

/// Linear sRGB (D65) to XYZ, IEC 61966-2-1.
pub const SRGB_TO_XYZ: M3 = [
    [0.4124564, 0.3575761, 0.1804375],
    [0.2126729, 0.7151522, 0.0721750],
    [0.0193339, 0.1191920, 0.9503041],
];

/// Bradford cone response matrix (Lam 1985, as used by ICC and the DNG SDK).
const BRADFORD: M3 = [
    [0.8951, 0.2664, -0.1614],
    [-0.7502, 1.7135, 0.0367],
    [0.0389, -0.0685, 1.0296],
];

/// XYZ->camera of the synthetic sensor: the Adobe D65 ColorMatrix of the Canon EOS 5D Mark II
/// (dcraw's `adobe_coeff` table: 4716 603 -830 -7798 15474 2480 -1496 1937 6651, /10000), used
/// as a realistic non-trivial sensor.
pub const CAMERA_XYZ_TO_CAM: M3 = [
    [0.4716, 0.0603, -0.0830],
    [-0.7798, 1.5474, 0.2480],
    [-0.1496, 0.1937, 0.6651],
];

/// Scene illuminants: name, EXIF LightSource code, XYZ white point (Y = 1; CIE 1931 2°).
pub const ILLUMINANTS: [(&str, u16, [f64; 3]); 6] = [
    ("d65", 21, [0.95047, 1.0, 1.08883]),
    ("d50", 23, [0.96422, 1.0, 0.82521]),
    ("d55", 20, [0.95682, 1.0, 0.92149]),
    ("d75", 22, [0.94972, 1.0, 1.22638]),
    ("a", 17, [1.09850, 1.0, 0.35585]),
    // CIE F2 cool white fluorescent; EXIF 14 = "cool white fluorescent".
    ("f2", 14, [0.99187, 1.0, 0.67395]),
];

/// X-Rite ColorChecker Classic, 24 patches in chart order (row-major, dark skin first): sRGB
/// 8-bit values from BabelColor's averaged measurements (D. Pascale, "RGB coordinates of the
/// Macbeth ColorChecker", BabelColor 2006, sRGB column).
pub const CHECKER: [(&str, [u8; 3]); 24] = [
    ("dark skin", [115, 82, 68]),
    ("light skin", [194, 150, 130]),
    ("blue sky", [98, 122, 157]),
    ("foliage", [87, 108, 67]),
    ("blue flower", [133, 128, 177]),
    ("bluish green", [103, 189, 170]),
    ("orange", [214, 126, 44]),
    ("purplish blue", [80, 91, 166]),
    ("moderate red", [193, 90, 99]),
    ("purple", [94, 60, 108]),
    ("yellow green", [157, 188, 64]),
    ("orange yellow", [224, 163, 46]),
    ("blue", [56, 61, 150]),
    ("green", [70, 148, 73]),
    ("red", [175, 54, 60]),
    ("yellow", [231, 199, 31]),
    ("magenta", [187, 86, 149]),
    ("cyan", [8, 133, 161]),
    ("white 9.5", [243, 243, 242]),
    ("neutral 8", [200, 200, 200]),
    ("neutral 6.5", [160, 160, 160]),
    ("neutral 5", [122, 122, 121]),
    ("neutral 3.5", [85, 85, 85]),
    ("black 2", [52, 52, 52]),
];

pub fn mul(a: &M3, b: &M3) -> M3 {
    let mut r = [[0.0; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    r
}

pub fn apply(a: &M3, v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2])
}

pub fn inverse(m: &M3) -> Option<M3> {
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if det.abs() < 1e-12 {
        return None;
    }
    let c = |i: usize, j: usize| {
        let (r0, r1) = ((i + 1) % 3, (i + 2) % 3);
        let (c0, c1) = ((j + 1) % 3, (j + 2) % 3);
        m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0]
    };
    // The inverse is the transposed cofactor matrix over the determinant.
    Some(std::array::from_fn(|j| {
        std::array::from_fn(|i| c(i, j) / det)
    }))
}

/// Bradford adaptation matrix taking XYZ under white `from` to XYZ under white `to`.
pub fn bradford(from: [f64; 3], to: [f64; 3]) -> M3 {
    let inv = inverse(&BRADFORD).expect("Bradford matrix is invertible");
    let a = apply(&BRADFORD, from);
    let b = apply(&BRADFORD, to);
    let d = [
        [b[0] / a[0], 0.0, 0.0],
        [0.0, b[1] / a[1], 0.0],
        [0.0, 0.0, b[2] / a[2]],
    ];
    mul(&inv, &mul(&d, &BRADFORD))
}

pub use crate::isp::gamma::{srgb_decode, srgb_encode};

/// The colour model of one synthetic capture.
#[derive(Clone, Debug)]
pub struct SensorColor {
    /// DNG ColorMatrix1: XYZ -> camera, normalised for the illuminant.
    pub color_matrix: M3,
    /// Camera value of a white surface under the illuminant (largest component 1).
    pub as_shot_neutral: [f64; 3],
    /// Scene linear sRGB reflectance -> camera value relative to the white level's range,
    /// including the exposure.
    pub srgb_to_cam: M3,
}

impl SensorColor {
    pub fn new(illuminant_white: [f64; 3], exposure: f64) -> Self {
        let white_cam = apply(&CAMERA_XYZ_TO_CAM, illuminant_white);
        let scale = 1.0 / white_cam.iter().cloned().fold(f64::MIN, f64::max);
        let color_matrix = CAMERA_XYZ_TO_CAM.map(|r| r.map(|v| v * scale));
        let as_shot_neutral = white_cam.map(|v| v * scale);
        let d65 = ILLUMINANTS[0].2;
        let chain = mul(
            &color_matrix,
            &mul(&bradford(d65, illuminant_white), &SRGB_TO_XYZ),
        );
        let srgb_to_cam = chain.map(|r| r.map(|v| v * exposure));
        Self {
            color_matrix,
            as_shot_neutral,
            srgb_to_cam,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn white_maps_to_neutral_under_every_illuminant() {
        for (name, _, w) in ILLUMINANTS {
            let c = SensorColor::new(w, 1.0);
            let cam = apply(&c.srgb_to_cam, [1.0; 3]);
            for i in 0..3 {
                assert!(
                    (cam[i] - c.as_shot_neutral[i]).abs() < 2e-3,
                    "{name}: {cam:?} vs {:?}",
                    c.as_shot_neutral
                );
            }
            let m = c.as_shot_neutral.iter().cloned().fold(0.0, f64::max);
            assert!((m - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn inverse_and_srgb_curve() {
        let i = inverse(&SRGB_TO_XYZ).unwrap();
        let p = mul(&i, &SRGB_TO_XYZ);
        for (r, row) in p.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                assert!((v - if r == c { 1.0 } else { 0.0 }).abs() < 1e-9);
            }
        }
        for v in [0.0, 0.002, 0.2, 0.5, 1.0] {
            assert!((srgb_decode(srgb_encode(v)) - v).abs() < 1e-9);
        }
    }
}
