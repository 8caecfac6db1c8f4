//! Colour correction: camera-native RGB to linear sRGB from the DNG colour matrices.
//!
//! DNG 1.6 chapter 6 without ForwardMatrix: the white point is found from the camera neutral
//! (here 1 / the white-balance gains, so a grey-world or manual balance gets a matching matrix)
//! by iterating "xy -> correlated colour temperature -> ColorMatrix interpolated in 1/CCT between
//! the two calibration illuminants -> XYZ of the neutral -> xy". The inverse of that matrix takes
//! camera RGB to XYZ under the scene illuminant; Bradford adaptation from the scene white to D65
//! (the DNG route goes through D50; Bradford adaptations share one cone space, so W -> D50 -> D65
//! is exactly W -> D65) and the sRGB primaries give linear sRGB. The result is scaled so the
//! white-balanced neutral (1, 1, 1) maps to (1, 1, 1).

use crate::error::{Error, Result};
use crate::frame::{ColorMatrix, RawMeta};

pub type Mat3 = [[f32; 3]; 3];
type M3 = [[f64; 3]; 3];

pub const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// Linear sRGB (D65) to XYZ, IEC 61966-2-1.
pub const SRGB_TO_XYZ: [[f64; 3]; 3] = [
    [0.4124, 0.3576, 0.1805],
    [0.2126, 0.7152, 0.0722],
    [0.0193, 0.1192, 0.9505],
];
/// XYZ to linear sRGB (D65), IEC 61966-2-1.
pub const XYZ_TO_SRGB: [[f64; 3]; 3] = [
    [3.2406, -1.5372, -0.4986],
    [-0.9689, 1.8758, 0.0415],
    [0.0557, -0.2040, 1.0570],
];
/// Bradford cone response matrix.
const BRADFORD: M3 = [
    [0.8951, 0.2664, -0.1614],
    [-0.7502, 1.7135, 0.0367],
    [0.0389, -0.0685, 1.0296],
];
/// D65 and D50 white points (xy), CIE 15.
pub const D65_XY: [f64; 2] = [0.31271, 0.32902];
pub const D50_XY: [f64; 2] = [0.34567, 0.35850];

/// Why the identity was returned, when it was: the lead logs it.
#[derive(Clone, Debug, PartialEq)]
pub enum MatrixSource {
    /// Interpolated (or the only one) from the file's colour matrices, at this CCT.
    Dng { cct: f64 },
    /// The file has no colour matrix: camera RGB is passed through as if it were sRGB.
    Identity,
}

/// The matrix applied to white-balanced camera RGB giving linear sRGB (D65). A file without a
/// colour matrix gives the identity (see [`camera_to_srgb_with_source`] to know which).
pub fn camera_to_srgb(meta: &RawMeta, wb_gains: [f32; 3]) -> Result<Mat3> {
    camera_to_srgb_with_source(meta, wb_gains).map(|(m, _)| m)
}

/// [`camera_to_srgb`], also saying where the matrix came from.
pub fn camera_to_srgb_with_source(
    meta: &RawMeta,
    wb_gains: [f32; 3],
) -> Result<(Mat3, MatrixSource)> {
    if wb_gains.iter().any(|g| !(g.is_finite() && *g > 0.0)) {
        return Err(Error::Invalid(format!(
            "{}: white-balance gains {wb_gains:?} must be positive numbers",
            meta.camera
        )));
    }
    if meta.color_matrices.is_empty() {
        return Ok((IDENTITY, MatrixSource::Identity));
    }
    for cm in &meta.color_matrices {
        let m = to_f64(&cm.xyz_to_camera);
        if !det(&m).is_normal() || m.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::Invalid(format!(
                "{}: ColorMatrix for illuminant {} is singular or not finite; \
                 use --color-matrix none",
                meta.camera, cm.illuminant
            )));
        }
    }
    let neutral = wb_gains.map(|g| 1.0 / g as f64);
    let (xyz_to_cam, cct) = white_point_matrix(&meta.color_matrices, neutral);
    let cam_to_xyz = inverse(&xyz_to_cam).ok_or_else(|| {
        Error::Invalid(format!(
            "{}: interpolated ColorMatrix is singular; use --color-matrix none",
            meta.camera
        ))
    })?;
    let white = mul_v(&cam_to_xyz, neutral);
    if !(white[1].is_finite() && white[1] > 0.0) {
        return Err(Error::Invalid(format!(
            "{}: the neutral {neutral:?} maps to XYZ {white:?}, not a colour; \
             check AsShotNeutral and ColorMatrix or use --color-matrix none",
            meta.camera
        )));
    }
    let adapt = bradford(xy_of(white), D65_XY);
    // camera (white-balanced) -> camera native -> XYZ scene -> XYZ D65 -> linear sRGB.
    let unbalance = diag(neutral);
    let mut m = mul(&XYZ_TO_SRGB, &mul(&adapt, &mul(&cam_to_xyz, &unbalance)));
    // Exact white: each row scaled so (1,1,1) -> (1,1,1). The rows are already within rounding
    // of that; this removes the residue of the 4-digit sRGB matrices.
    for row in m.iter_mut() {
        let s: f64 = row.iter().sum();
        if s.abs() > 1e-9 {
            for v in row.iter_mut() {
                *v /= s;
            }
        }
    }
    Ok((to_f32(&m), MatrixSource::Dng { cct }))
}

/// The white point's XYZ->camera matrix: DNG's iteration between neutral and colour
/// temperature. Returns the matrix and the CCT it settled at.
fn white_point_matrix(cms: &[ColorMatrix], neutral: [f64; 3]) -> (M3, f64) {
    let mut xy = D50_XY;
    let mut m = to_f64(&cms[0].xyz_to_camera);
    let mut cct = illuminant_cct(cms[0].illuminant);
    for _ in 0..30 {
        cct = cct_of_xy(xy).clamp(1500.0, 25_000.0);
        m = interpolate(cms, cct);
        let Some(inv) = inverse(&m) else { break };
        let next = xy_of(mul_v(&inv, neutral));
        if !(next[0].is_finite() && next[1].is_finite() && next[1] > 0.0) {
            break;
        }
        let done = (next[0] - xy[0]).abs() + (next[1] - xy[1]).abs() < 1e-7;
        xy = next;
        if done {
            break;
        }
    }
    (m, cct)
}

/// ColorMatrix at `cct`: linear in 1/CCT between the two calibration illuminants, clamped
/// outside them; the nearest when only one, or when both have the same temperature.
fn interpolate(cms: &[ColorMatrix], cct: f64) -> M3 {
    if cms.len() == 1 {
        return to_f64(&cms[0].xyz_to_camera);
    }
    let (a, b) = (&cms[0], &cms[1]);
    let (ta, tb) = (illuminant_cct(a.illuminant), illuminant_cct(b.illuminant));
    if (ta - tb).abs() < 1.0 {
        return to_f64(&a.xyz_to_camera);
    }
    let (lo, hi, tlo, thi) = if ta < tb {
        (a, b, ta, tb)
    } else {
        (b, a, tb, ta)
    };
    let w = ((1.0 / cct - 1.0 / thi) / (1.0 / tlo - 1.0 / thi)).clamp(0.0, 1.0);
    let (ml, mh) = (to_f64(&lo.xyz_to_camera), to_f64(&hi.xyz_to_camera));
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = w * ml[i][j] + (1.0 - w) * mh[i][j];
        }
    }
    m
}

/// Colour temperature of an EXIF LightSource code, as the DNG SDK tabulates them; unknown
/// codes count as D50 (the DNG profile connection space white).
pub fn illuminant_cct(code: u16) -> f64 {
    match code {
        1 | 4 | 9 => 5500.0, // daylight, flash, fine weather
        2 | 14 => 4150.0,    // fluorescent, cool white fluorescent
        3 => 2850.0,         // tungsten
        10 => 6500.0,        // cloudy
        11 => 7500.0,        // shade
        12 => 6430.0,        // daylight fluorescent
        13 => 5000.0,        // day white fluorescent
        15 => 3525.0,        // white fluorescent
        16 => 2925.0,        // warm white fluorescent
        17 => 2856.0,        // standard A
        18 => 4874.0,        // standard B
        19 => 6774.0,        // standard C
        20 => 5503.0,        // D55
        21 => 6504.0,        // D65
        22 => 7504.0,        // D75
        23 => 5003.0,        // D50
        24 => 3200.0,        // ISO studio tungsten
        _ => 5003.0,
    }
}

/// McCamy's cubic approximation of the correlated colour temperature (within a few kelvin
/// between 2000 K and 12 500 K, which is all the interpolation weight needs).
pub fn cct_of_xy(xy: [f64; 2]) -> f64 {
    let n = (xy[0] - 0.3320) / (0.1858 - xy[1]);
    449.0 * n * n * n + 3525.0 * n * n + 6823.3 * n + 5520.33
}

/// Chromaticity of a colour temperature: the CIE daylight locus from 4000 K, the Planckian
/// locus (Kim et al. 2002 cubic fit) below. For synthetic illuminants in tests and reports.
pub fn xy_of_cct(t: f64) -> [f64; 2] {
    let t = t.clamp(1667.0, 25_000.0);
    if t >= 4000.0 {
        let x = if t <= 7000.0 {
            -4.6070e9 / t.powi(3) + 2.9678e6 / t.powi(2) + 0.09911e3 / t + 0.244063
        } else {
            -2.0064e9 / t.powi(3) + 1.9018e6 / t.powi(2) + 0.24748e3 / t + 0.237040
        };
        [x, -3.0 * x * x + 2.870 * x - 0.275]
    } else {
        let x =
            -0.266_123_9e9 / t.powi(3) - 0.234_358_9e6 / t.powi(2) + 0.877_695_6e3 / t + 0.179_910;
        let y = if t <= 2222.0 {
            -1.106_381_4 * x.powi(3) - 1.348_110_20 * x * x + 2.185_558_32 * x - 0.202_196_83
        } else {
            -0.954_947_6 * x.powi(3) - 1.374_185_93 * x * x + 2.091_370_15 * x - 0.167_488_94
        };
        [x, y]
    }
}

/// XYZ (Y = 1) of a chromaticity.
pub fn xyz_of_xy(xy: [f64; 2]) -> [f64; 3] {
    [xy[0] / xy[1], 1.0, (1.0 - xy[0] - xy[1]) / xy[1]]
}

fn xy_of(xyz: [f64; 3]) -> [f64; 2] {
    let s = xyz[0] + xyz[1] + xyz[2];
    [xyz[0] / s, xyz[1] / s]
}

/// Bradford chromatic adaptation (XYZ to XYZ) from white `from` to white `to`.
pub fn bradford(from: [f64; 2], to: [f64; 2]) -> [[f64; 3]; 3] {
    let (s, d) = (
        mul_v(&BRADFORD, xyz_of_xy(from)),
        mul_v(&BRADFORD, xyz_of_xy(to)),
    );
    let inv = inverse(&BRADFORD).expect("the Bradford matrix is invertible");
    mul(
        &inv,
        &mul(&diag([d[0] / s[0], d[1] / s[1], d[2] / s[2]]), &BRADFORD),
    )
}

/// In-place 3x3 matrix times each RGB triple of `rgb` (length a multiple of 3; a trailing
/// partial triple is left alone).
pub fn apply_row(m: &[[f32; 3]; 3], rgb: &mut [f32]) {
    crate::isp::simd::dispatch!(apply_row_impl(m, rgb))
}

#[inline(always)]
fn apply_row_impl(m: &[[f32; 3]; 3], rgb: &mut [f32]) {
    for px in rgb.chunks_exact_mut(3) {
        let (r, g, b) = (px[0], px[1], px[2]);
        for (c, v) in px.iter_mut().enumerate() {
            *v = mix(&m[c], r, g, b);
        }
    }
}

/// One output channel: a matrix row times a pixel, summed in channel order.
#[inline(always)]
pub(crate) fn mix(row: &[f32; 3], r: f32, g: f32, b: f32) -> f32 {
    row[0] * r + row[1] * g + row[2] * b
}

fn to_f64(m: &Mat3) -> M3 {
    m.map(|r| r.map(f64::from))
}

fn to_f32(m: &M3) -> Mat3 {
    m.map(|r| r.map(|v| v as f32))
}

fn diag(d: [f64; 3]) -> M3 {
    [[d[0], 0.0, 0.0], [0.0, d[1], 0.0], [0.0, 0.0, d[2]]]
}

pub fn mul(a: &M3, b: &M3) -> M3 {
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

pub fn mul_v(a: &M3, v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2])
}

fn det(m: &M3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

pub fn inverse(m: &M3) -> Option<M3> {
    let d = det(m);
    if !d.is_normal() {
        return None;
    }
    let c = |i: usize, j: usize| {
        let (r0, r1) = ((i + 1) % 3, (i + 2) % 3);
        let (c0, c1) = ((j + 1) % 3, (j + 2) % 3);
        m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0]
    };
    let mut inv = [[0.0; 3]; 3];
    for (i, row) in inv.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            // Cyclic cofactors carry their sign; the inverse is the transposed cofactor matrix.
            *v = c(j, i) / d;
        }
    }
    Some(inv)
}
