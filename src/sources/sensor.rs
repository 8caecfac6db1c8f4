//! The sensor table: what each known image sensor's numbers mean, kept as data.
//!
//! V4L2 does not say what a RAW sensor's black level is, how its `analogue_gain` code maps to
//! a gain, or what colour its pixels see. libcamera keeps these per sensor in its camera sensor
//! helpers and Raspberry Pi's tuning files; this module holds the same public facts as a table
//! so that the V4L2 pipeline and the algorithms ask by the sub-device's entity name
//! ([`lookup`], [`resolve`]) and never name a sensor themselves. Adding a sensor is one entry in
//! [`SENSORS`] and, if it has colour data, one [`RpiTuning`].
//!
//! **Colour.** A Raspberry Pi tuning file gives colour correction matrices (CCMs: white-balanced
//! camera RGB to linear sRGB) per colour temperature, and the AWB "ct_curve": the camera's r/g
//! and b/g of a grey under light of each temperature. We want a DNG `ColorMatrix` (XYZ to
//! camera, for a calibration illuminant) so that the ISP's one colour path serves live cameras
//! and DNG files alike. For D65, with `n` the camera neutral under D65 (the ct_curve at
//! 6504 K, linearly interpolated in temperature as the Raspberry Pi AWB does), `C` the CCM
//! whose temperature is nearest 6504 K and `M` the XYZ to linear sRGB matrix (D65):
//! white-balanced camera RGB is `diag(1/n) * camera` and `C` takes that to sRGB, so
//! `camera = diag(n) * C^-1 * M * XYZ`, i.e. `ColorMatrix = diag(n) * C^-1 * M`, scaled as DNG
//! expects so that D65's XYZ (0.95047, 1, 1.08883) maps to the neutral with largest component 1
//! ([`derive_color_matrix`], run at compile time on the source numbers in the tuning table).
//! The CCM is the one calibrated nearest D65, not one interpolated to 6504 K: the two nearest
//! differ by a few hundred kelvin and interpolating them would be a CCM nobody measured.
//!
//! **Fallback colour matrix.** For a sensor without colour data (unknown, or no published
//! tuning) [`resolve`] gives `M` itself, normalised the same way: XYZ to linear sRGB, i.e. the
//! camera's RGB is taken to be linear sRGB and its neutral under D65 to be (1, 1, 1). The ISP
//! then develops camera RGB unchanged apart from white balance, which is what it does for a
//! DNG without a colour matrix; a made-up "typical sensor" matrix would instead tint every
//! camera it does not describe, and would hide that nothing is known.
//!
//! **Black level** is kept on a 16-bit scale, libcamera's convention, and scaled to the
//! stream's bit depth ([`SensorModel::black_level`]): IMX219's 4096 is 64 in a 10-bit stream.

/// How a sensor's analogue gain code maps to linear gain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GainLaw {
    /// libcamera's AnalogueGainLinear: gain = (m0*code + c0) / (m1*code + c1) (e.g. IMX219:
    /// 256/(256-code) => m0=0,c0=256,m1=-1,c1=256).
    Ratio { m0: f64, c0: f64, m1: f64, c1: f64 },
    /// gain = 10^(code * step_db / 20) (e.g. IMX296: 0.1 dB steps).
    Exponential { step_db: f64 },
}

impl GainLaw {
    /// A gain proportional to the code: `code / unity` (the `gain_unity` setting).
    pub const fn linear(unity: f64) -> GainLaw {
        GainLaw::Ratio {
            m0: 1.0,
            c0: 0.0,
            m1: 0.0,
            c1: unity,
        }
    }

    /// The linear gain a code gives. NaN where the law has no positive finite gain (a code at
    /// or past a ratio law's pole): the caller keeps codes inside the control's range.
    pub fn gain(&self, code: i64) -> f64 {
        let c = code as f64;
        let g = match *self {
            GainLaw::Ratio { m0, c0, m1, c1 } => (m0 * c + c0) / (m1 * c + c1),
            GainLaw::Exponential { step_db } => 10f64.powf(c * step_db / 20.0),
        };
        if g.is_finite() && g > 0.0 {
            g
        } else {
            f64::NAN
        }
    }

    /// The (fractional) code that gives `gain`, the inverse of [`GainLaw::gain`]; the caller
    /// rounds it and clamps it to the control's range ([`GainLaw::code_in`] does both). NaN for
    /// a gain that is not positive and finite, or that no code gives.
    pub fn code(&self, gain: f64) -> f64 {
        if !(gain.is_finite() && gain > 0.0) {
            return f64::NAN;
        }
        let c = match *self {
            // g = (m0 c + c0) / (m1 c + c1)  =>  c = (c0 - c1 g) / (m1 g - m0)
            GainLaw::Ratio { m0, c0, m1, c1 } => (c0 - c1 * gain) / (m1 * gain - m0),
            GainLaw::Exponential { step_db } => 20.0 * gain.log10() / step_db,
        };
        if c.is_finite() {
            c
        } else {
            f64::NAN
        }
    }

    /// The nearest code to `gain` inside `min..=max` (a NaN code, from a gain the law cannot
    /// give, goes to `min`, the lowest gain).
    pub fn code_in(&self, gain: f64, min: i64, max: i64) -> i64 {
        let (lo, hi) = (min.min(max), min.max(max));
        let c = self.code(gain);
        if c.is_nan() {
            return lo;
        }
        // `as` saturates, so an infinite or huge code cannot wrap.
        (c.round() as i64).clamp(lo, hi)
    }
}

/// EXIF LightSource code of D65, the illuminant every matrix here is for.
pub const ILLUMINANT_D65: u16 = 21;
/// The correlated colour temperature of D65, in kelvin.
pub const D65_CCT: f64 = 6504.0;
/// XYZ of D65 white, Y = 1 (CIE 15).
pub const D65_XYZ: [f64; 3] = [0.95047, 1.0, 1.08883];
/// XYZ to linear sRGB (D65), IEC 61966-2-1, row-major; the same numbers as the ISP's.
pub const XYZ_TO_SRGB: [f64; 9] = [
    3.2406, -1.5372, -0.4986, //
    -0.9689, 1.8758, 0.0415, //
    0.0557, -0.2040, 1.0570,
];

/// One colour correction matrix of a tuning file: white-balanced camera RGB to linear sRGB,
/// row-major, calibrated at `ct` kelvin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ccm {
    pub ct: u32,
    pub m: [f64; 9],
}

/// The colour part of a Raspberry Pi tuning file, as published.
#[derive(Debug, PartialEq)]
pub struct RpiTuning {
    /// The file, with the revision the numbers were read from.
    pub file: &'static str,
    /// "rpi.awb" "ct_curve": (ct, r/g, b/g) of a grey, rising in ct.
    pub ct_curve: &'static [[f64; 3]],
    /// "rpi.ccm" "ccms".
    pub ccms: &'static [Ccm],
}

/// One sensor's laws.
#[derive(Debug, PartialEq)]
pub struct SensorModel {
    /// The kernel driver's name, which starts the V4L2 entity name ("imx219").
    pub model: &'static str,
    /// "Sony IMX219 (Raspberry Pi Camera Module 2)".
    pub description: &'static str,
    /// Black level on a 16-bit scale (libcamera's convention); scale to the stream's bits with
    /// [`SensorModel::black_level`].
    pub black_level_16: u16,
    /// The `analogue_gain` control's law.
    pub gain: GainLaw,
    /// Default colour: XYZ (D65) -> camera matrix, DNG ColorMatrix convention, row-major, for
    /// [`SensorModel::color_illuminant`]; derived from `ccm` and `d65_neutral` by
    /// [`derive_color_matrix`]. None if no published data.
    pub color_matrix: Option<[f32; 9]>,
    /// EXIF LightSource code `color_matrix` is for (D65).
    pub color_illuminant: u16,
    /// The source CCM (camera RGB, white-balanced -> linear sRGB) the colour matrix came from
    /// and its colour temperature.
    pub ccm: Option<([f32; 9], u32)>,
    /// The camera's (r/g, 1, b/g) of a grey under D65: 1 / the white-balance gains for
    /// daylight.
    pub d65_neutral: Option<[f32; 3]>,
    /// The tuning numbers the colour came from.
    pub tuning: Option<&'static RpiTuning>,
    /// Where the black level and gain law came from.
    pub source: &'static str,
}

impl SensorModel {
    /// The black level at a stream of `bits` bits per sample.
    pub fn black_level(&self, bits: u8) -> f32 {
        f32::from(self.black_level_16) * 2f32.powi(i32::from(bits) - 16)
    }
}

// ---- const 3x3 algebra (the table is derived at compile time) ----

type M3 = [[f64; 3]; 3];

const fn to_m3(a: &[f64; 9]) -> M3 {
    [[a[0], a[1], a[2]], [a[3], a[4], a[5]], [a[6], a[7], a[8]]]
}

const fn mul(a: &M3, b: &M3) -> M3 {
    let mut r = [[0.0; 3]; 3];
    let mut i = 0;
    while i < 3 {
        let mut j = 0;
        while j < 3 {
            r[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
            j += 1;
        }
        i += 1;
    }
    r
}

const fn mul_v(a: &M3, v: &[f64; 3]) -> [f64; 3] {
    [
        a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
        a[1][0] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
        a[2][0] * v[0] + a[2][1] * v[1] + a[2][2] * v[2],
    ]
}

/// The inverse by cofactors; None if (near) singular.
const fn inverse(m: &M3) -> Option<M3> {
    let c00 = m[1][1] * m[2][2] - m[1][2] * m[2][1];
    let c01 = m[1][2] * m[2][0] - m[1][0] * m[2][2];
    let c02 = m[1][0] * m[2][1] - m[1][1] * m[2][0];
    let det = m[0][0] * c00 + m[0][1] * c01 + m[0][2] * c02;
    if !(det > 1e-12 || det < -1e-12) {
        return None;
    }
    let d = 1.0 / det;
    Some([
        [
            c00 * d,
            (m[0][2] * m[2][1] - m[0][1] * m[2][2]) * d,
            (m[0][1] * m[1][2] - m[0][2] * m[1][1]) * d,
        ],
        [
            c01 * d,
            (m[0][0] * m[2][2] - m[0][2] * m[2][0]) * d,
            (m[0][2] * m[1][0] - m[0][0] * m[1][2]) * d,
        ],
        [
            c02 * d,
            (m[0][1] * m[2][0] - m[0][0] * m[2][1]) * d,
            (m[0][0] * m[1][1] - m[0][1] * m[1][0]) * d,
        ],
    ])
}

const fn to_f32_9(m: &M3) -> [f32; 9] {
    [
        m[0][0] as f32,
        m[0][1] as f32,
        m[0][2] as f32,
        m[1][0] as f32,
        m[1][1] as f32,
        m[1][2] as f32,
        m[2][0] as f32,
        m[2][1] as f32,
        m[2][2] as f32,
    ]
}

const fn max3(v: &[f64; 3]) -> f64 {
    let m = if v[0] > v[1] { v[0] } else { v[1] };
    if m > v[2] {
        m
    } else {
        v[2]
    }
}

/// `m` scaled so that it maps D65 white to a vector whose largest component is 1 (DNG's
/// normalisation of a ColorMatrix); None if that largest component is not positive.
const fn normalise_to_d65(m: &M3) -> Option<M3> {
    let w = mul_v(m, &D65_XYZ);
    let k = max3(&w);
    if k.is_nan() || k <= 1e-9 {
        return None;
    }
    let mut r = *m;
    let mut i = 0;
    while i < 3 {
        let mut j = 0;
        while j < 3 {
            r[i][j] /= k;
            j += 1;
        }
        i += 1;
    }
    Some(r)
}

/// The camera neutral (r/g, 1, b/g) of a grey at `ct` kelvin: the ct_curve linearly
/// interpolated in ct, held at its ends. None for an empty curve.
pub const fn neutral_at(curve: &[[f64; 3]], ct: f64) -> Option<[f64; 3]> {
    let n = curve.len();
    if n == 0 {
        return None;
    }
    if ct.is_nan() || ct <= curve[0][0] {
        return Some([curve[0][1], 1.0, curve[0][2]]);
    }
    let mut i = 1;
    while i < n {
        let (a, b) = (&curve[i - 1], &curve[i]);
        if ct <= b[0] {
            let span = b[0] - a[0];
            // Two points at one temperature (a step) cannot both bracket `ct` once the
            // earlier one has not; the guard keeps a malformed curve from dividing by zero.
            let t = if span > 0.0 { (ct - a[0]) / span } else { 1.0 };
            return Some([a[1] + t * (b[1] - a[1]), 1.0, a[2] + t * (b[2] - a[2])]);
        }
        i += 1;
    }
    let last = &curve[n - 1];
    Some([last[1], 1.0, last[2]])
}

/// The CCM calibrated nearest `ct` (the first of two equally near). None if there is none.
pub const fn nearest_ccm(ccms: &[Ccm], ct: f64) -> Option<&Ccm> {
    if ccms.is_empty() {
        return None;
    }
    let mut best = 0;
    let mut best_d = f64::INFINITY;
    let mut i = 0;
    while i < ccms.len() {
        let d = ccms[i].ct as f64 - ct;
        let d = if d < 0.0 { -d } else { d };
        if d < best_d {
            best = i;
            best_d = d;
        }
        i += 1;
    }
    Some(&ccms[best])
}

/// A DNG ColorMatrix (XYZ -> camera, D65, row-major) from a CCM (white-balanced camera RGB ->
/// linear sRGB) and the camera neutral under D65: `diag(neutral) * ccm^-1 * XYZ_TO_SRGB`,
/// scaled so D65 white maps to the neutral with largest component 1. None for a singular CCM
/// or a neutral that is not positive.
pub const fn color_matrix_from_ccm(ccm: &[f64; 9], neutral: &[f64; 3]) -> Option<[f32; 9]> {
    if !(neutral[0] > 0.0 && neutral[1] > 0.0 && neutral[2] > 0.0) {
        return None;
    }
    let Some(inv) = inverse(&to_m3(ccm)) else {
        return None;
    };
    let d = [
        [neutral[0], 0.0, 0.0],
        [0.0, neutral[1], 0.0],
        [0.0, 0.0, neutral[2]],
    ];
    let m = mul(&mul(&d, &inv), &to_m3(&XYZ_TO_SRGB));
    match normalise_to_d65(&m) {
        Some(m) => Some(to_f32_9(&m)),
        None => None,
    }
}

/// A tuning's D65 ColorMatrix: the CCM nearest 6504 K and the ct_curve neutral at 6504 K,
/// through [`color_matrix_from_ccm`].
pub const fn derive_color_matrix(t: &RpiTuning) -> Option<[f32; 9]> {
    match (
        nearest_ccm(t.ccms, D65_CCT),
        neutral_at(t.ct_curve, D65_CCT),
    ) {
        (Some(c), Some(n)) => color_matrix_from_ccm(&c.m, &n),
        _ => None,
    }
}

/// The fallback colour matrix (see the module doc): XYZ -> linear sRGB, normalised like a
/// DNG ColorMatrix.
pub const FALLBACK_COLOR_MATRIX: [f32; 9] = match normalise_to_d65(&to_m3(&XYZ_TO_SRGB)) {
    Some(m) => to_f32_9(&m),
    None => panic!("the sRGB matrix maps D65 white to a positive vector"),
};

const fn ccm_f32(c: &Ccm) -> [f32; 9] {
    let mut r = [0f32; 9];
    let mut i = 0;
    while i < 9 {
        r[i] = c.m[i] as f32;
        i += 1;
    }
    r
}

/// A table entry, its colour fields derived from `tuning`.
const fn entry(
    model: &'static str,
    description: &'static str,
    black_level_16: u16,
    gain: GainLaw,
    tuning: Option<&'static RpiTuning>,
    source: &'static str,
) -> SensorModel {
    let (color_matrix, ccm, d65_neutral) = match tuning {
        Some(t) => {
            let ccm = match nearest_ccm(t.ccms, D65_CCT) {
                Some(c) => Some((ccm_f32(c), c.ct)),
                None => None,
            };
            let neutral = match neutral_at(t.ct_curve, D65_CCT) {
                Some(n) => Some([n[0] as f32, n[1] as f32, n[2] as f32]),
                None => None,
            };
            (derive_color_matrix(t), ccm, neutral)
        }
        None => (None, None, None),
    };
    SensorModel {
        model,
        description,
        black_level_16,
        gain,
        color_matrix,
        color_illuminant: ILLUMINANT_D65,
        ccm,
        d65_neutral,
        tuning,
        source,
    }
}

// ---- the data ----
//
// Gain laws and black levels: libcamera src/ipa/libipa/camera_sensor_helper.cpp
// (libcamera-org/libcamera, revision 9c874e1e12). Where that helper sets no black level
// (IMX477, IMX296, OV5647) it comes from the "rpi.black_level" of the sensor's Raspberry Pi
// tuning file, as do all ct_curves and CCMs: raspberrypi/libcamera
// src/ipa/rpi/vc4/data/<sensor>.json at the revision named in each `file`.

const IMX219_TUNING: RpiTuning = RpiTuning {
    file: "raspberrypi/libcamera src/ipa/rpi/vc4/data/imx219.json @3d8be9d0c6",
    ct_curve: &[
        [2498.0, 0.9309, 0.3599],
        [2911.0, 0.8682, 0.4283],
        [2919.0, 0.8358, 0.4621],
        [3627.0, 0.7646, 0.5327],
        [4600.0, 0.6079, 0.6721],
        [5716.0, 0.5712, 0.7017],
        [8575.0, 0.4331, 0.8037],
    ],
    ccms: &[
        Ccm {
            ct: 2860,
            m: [
                2.12089, -0.52461, -0.59629, -0.85342, 2.80445, -0.95103, -0.26897, -1.14788,
                2.41685,
            ],
        },
        Ccm {
            ct: 2960,
            m: [
                2.26962, -0.54174, -0.72789, -0.77008, 2.60271, -0.83262, -0.26036, -1.51254,
                2.77289,
            ],
        },
        Ccm {
            ct: 3603,
            m: [
                2.18644, -0.66148, -0.52496, -0.77828, 2.69474, -0.91645, -0.25239, -0.83059,
                2.08298,
            ],
        },
        Ccm {
            ct: 4650,
            m: [
                2.18174, -0.70887, -0.47287, -0.70196, 2.76426, -1.06231, -0.25157, -0.71978,
                1.97135,
            ],
        },
        Ccm {
            ct: 5858,
            m: [
                2.32392, -0.88421, -0.43971, -0.63821, 2.58348, -0.94527, -0.28541, -0.54112,
                1.82653,
            ],
        },
        Ccm {
            ct: 7580,
            m: [
                2.21175, -0.53242, -0.67933, -0.57875, 3.07922, -1.50047, -0.27709, -0.73338,
                2.01048,
            ],
        },
    ],
};

const IMX477_TUNING: RpiTuning = RpiTuning {
    file: "raspberrypi/libcamera src/ipa/rpi/vc4/data/imx477.json @27ee6bc706",
    ct_curve: &[
        [2360.0, 0.6009, 0.3093],
        [2848.0, 0.5071, 0.4],
        [2903.0, 0.4905, 0.4392],
        [3628.0, 0.4261, 0.5564],
        [3643.0, 0.4228, 0.5623],
        [4660.0, 0.3529, 0.68],
        [5579.0, 0.3227, 0.7],
        [6125.0, 0.3129, 0.71],
        [6671.0, 0.3065, 0.72],
        [7217.0, 0.3014, 0.73],
        [7763.0, 0.295, 0.74],
        [9505.0, 0.2524, 0.7856],
    ],
    ccms: &[
        Ccm {
            ct: 2850,
            m: [
                1.97469, -0.71439, -0.26031, -0.43521, 2.09769, -0.66248, -0.04826, -0.84642,
                1.89468,
            ],
        },
        Ccm {
            ct: 2960,
            m: [
                2.12952, -0.91185, -0.21768, -0.38018, 1.90789, -0.52771, 0.03988, -1.10079,
                2.06092,
            ],
        },
        Ccm {
            ct: 3580,
            m: [
                2.03422, -0.80048, -0.23374, -0.39089, 1.97221, -0.58132, -0.08969, -0.61439,
                1.70408,
            ],
        },
        Ccm {
            ct: 4559,
            m: [
                2.15423, -0.98143, -0.17279, -0.38131, 2.14763, -0.76632, -0.10069, -0.54383,
                1.64452,
            ],
        },
        Ccm {
            ct: 5881,
            m: [
                2.18464, -0.95493, -0.22971, -0.36826, 2.00298, -0.63471, -0.15219, -0.38055,
                1.53274,
            ],
        },
        Ccm {
            ct: 7600,
            m: [
                2.30687, -0.97295, -0.33392, -0.30872, 2.32779, -1.01908, -0.17761, -0.55891,
                1.73651,
            ],
        },
    ],
};

const IMX708_TUNING: RpiTuning = RpiTuning {
    file: "raspberrypi/libcamera src/ipa/rpi/vc4/data/imx708.json @2bc2a758ae",
    ct_curve: &[
        [2498.0, 0.8733, 0.2606],
        [2821.0, 0.7707, 0.3245],
        [2925.0, 0.7338, 0.3499],
        [2926.0, 0.7193, 0.3603],
        [2951.0, 0.7144, 0.3639],
        [2954.0, 0.7111, 0.3663],
        [3578.0, 0.6038, 0.4516],
        [3717.0, 0.5861, 0.4669],
        [3784.0, 0.5786, 0.4737],
        [4485.0, 0.5113, 0.5368],
        [4615.0, 0.4994, 0.5486],
        [4671.0, 0.4927, 0.5554],
        [5753.0, 0.4274, 0.6246],
        [5773.0, 0.4265, 0.6256],
        [7433.0, 0.3723, 0.6881],
    ],
    ccms: &[
        Ccm {
            ct: 2964,
            m: [
                1.72129, -0.45961, -0.26169, -0.30042, 1.56924, -0.26882, 0.15133, -1.13293,
                1.98161,
            ],
        },
        Ccm {
            ct: 3610,
            m: [
                1.54474, -0.35082, -0.19391, -0.36989, 1.67926, -0.30936, -0.00524, -0.55197,
                1.55722,
            ],
        },
        Ccm {
            ct: 4640,
            m: [
                1.52972, -0.35168, -0.17804, -0.28309, 1.67098, -0.38788, 0.01695, -0.57209,
                1.55515,
            ],
        },
        Ccm {
            ct: 5910,
            m: [
                1.56879, -0.42159, -0.14719, -0.27275, 1.59354, -0.32079, -0.02862, -0.40662,
                1.43525,
            ],
        },
        Ccm {
            ct: 7590,
            m: [
                1.41424, -0.21092, -0.20332, -0.17646, 1.71734, -0.54087, 0.01297, -0.63111,
                1.61814,
            ],
        },
    ],
};

const IMX296_TUNING: RpiTuning = RpiTuning {
    file: "raspberrypi/libcamera src/ipa/rpi/vc4/data/imx296.json @3d8be9d0c6",
    ct_curve: &[
        [2500.0, 0.5386, 0.2458],
        [2800.0, 0.4883, 0.3303],
        [2900.0, 0.4855, 0.3349],
        [3620.0, 0.4203, 0.4367],
        [4560.0, 0.3455, 0.5444],
        [5600.0, 0.2948, 0.6124],
        [7400.0, 0.2336, 0.6894],
    ],
    ccms: &[
        Ccm {
            ct: 2500,
            m: [
                1.95054, -0.57435, -0.37619, -0.46945, 1.86661, -0.39716, 0.07977, -1.14072,
                2.06095,
            ],
        },
        Ccm {
            ct: 2800,
            m: [
                1.94104, -0.60261, -0.33844, -0.43162, 1.85422, -0.42261, 0.03799, -0.95022,
                1.91222,
            ],
        },
        Ccm {
            ct: 2900,
            m: [
                1.91828, -0.59569, -0.32258, -0.51902, 2.09091, -0.57189, -0.03324, -0.73462,
                1.76785,
            ],
        },
        Ccm {
            ct: 3620,
            m: [
                1.97199, -0.66403, -0.30797, -0.46411, 2.02612, -0.56201, -0.07764, -0.61178,
                1.68942,
            ],
        },
        Ccm {
            ct: 4560,
            m: [
                2.15256, -0.84787, -0.30469, -0.48422, 2.28962, -0.80541, -0.15113, -0.53014,
                1.68127,
            ],
        },
        Ccm {
            ct: 5600,
            m: [
                2.04576, -0.74771, -0.29805, -0.36332, 1.98993, -0.62662, -0.09328, -0.46543,
                1.55871,
            ],
        },
        Ccm {
            ct: 7400,
            m: [
                2.37532, -0.83069, -0.54462, -0.48279, 2.84309, -1.36031, -0.21178, -0.66532,
                1.87709,
            ],
        },
    ],
};

const OV5647_TUNING: RpiTuning = RpiTuning {
    file: "raspberrypi/libcamera src/ipa/rpi/vc4/data/ov5647.json @1909524eac",
    ct_curve: &[
        [2500.0, 1.0289, 0.4503],
        [2803.0, 0.9428, 0.5108],
        [2914.0, 0.9406, 0.5127],
        [3605.0, 0.8261, 0.6249],
        [4540.0, 0.7331, 0.7533],
        [5699.0, 0.6715, 0.8627],
        [8625.0, 0.6081, 1.0012],
    ],
    ccms: &[
        Ccm {
            ct: 2873,
            m: [
                1.88195, -0.26249, -0.61946, -0.63842, 2.11535, -0.47693, -0.13531, -0.99739,
                2.13271,
            ],
        },
        Ccm {
            ct: 2965,
            m: [
                2.15048, -0.51859, -0.63189, -0.53572, 1.92585, -0.39013, 0.01831, -1.48576,
                2.46744,
            ],
        },
        Ccm {
            ct: 3606,
            m: [
                1.97522, -0.43847, -0.53675, -0.56151, 1.99765, -0.43614, -0.12438, -0.77056,
                1.89493,
            ],
        },
        Ccm {
            ct: 4700,
            m: [
                2.00971, -0.51461, -0.49511, -0.52109, 2.01003, -0.48894, -0.09527, -0.67318,
                1.76845,
            ],
        },
        Ccm {
            ct: 5890,
            m: [
                2.13616, -0.65283, -0.48333, -0.48364, 1.93115, -0.44751, -0.13465, -0.54831,
                1.68295,
            ],
        },
        Ccm {
            ct: 7600,
            m: [
                2.06599, -0.39161, -0.67439, -0.50883, 2.27467, -0.76583, -0.13961, -0.66121,
                1.80081,
            ],
        },
    ],
};

/// The known sensors.
pub static SENSORS: [SensorModel; 5] = [
    entry(
        "imx219",
        "Sony IMX219 (Raspberry Pi Camera Module 2)",
        // Helper: "From datasheet: 64 at 10bits", 4096; AnalogueGainLinear{0, 256, -1, 256}.
        4096,
        GainLaw::Ratio {
            m0: 0.0,
            c0: 256.0,
            m1: -1.0,
            c1: 256.0,
        },
        Some(&IMX219_TUNING),
        "libcamera camera_sensor_helper.cpp (black 4096, gain 256/(256-code)); \
         Raspberry Pi imx219.json",
    ),
    entry(
        "imx477",
        "Sony IMX477 (Raspberry Pi High Quality Camera)",
        // The helper sets no black level; imx477.json "rpi.black_level" is 4096.
        4096,
        GainLaw::Ratio {
            m0: 0.0,
            c0: 1024.0,
            m1: -1.0,
            c1: 1024.0,
        },
        Some(&IMX477_TUNING),
        "libcamera camera_sensor_helper.cpp (gain 1024/(1024-code)); \
         Raspberry Pi imx477.json (black 4096, colour)",
    ),
    entry(
        "imx708",
        "Sony IMX708 (Raspberry Pi Camera Module 3)",
        // Helper: 4096; AnalogueGainLinear{0, 1024, -1, 1024}. The wide and NoIR modules
        // share the driver (and so this entry); their lenses and filters have tuning files
        // of their own, not used here.
        4096,
        GainLaw::Ratio {
            m0: 0.0,
            c0: 1024.0,
            m1: -1.0,
            c1: 1024.0,
        },
        Some(&IMX708_TUNING),
        "libcamera camera_sensor_helper.cpp (black 4096, gain 1024/(1024-code)); \
         Raspberry Pi imx708.json",
    ),
    entry(
        "imx296",
        "Sony IMX296 (Raspberry Pi Global Shutter Camera)",
        // The helper sets no black level; imx296.json "rpi.black_level" is 3840 (60 at
        // 10 bits). Gain: AnalogueGainExp{1.0, expGainDb(0.1)}. The mono variant shares the
        // driver; the colour matrix is the colour module's.
        3840,
        GainLaw::Exponential { step_db: 0.1 },
        Some(&IMX296_TUNING),
        "libcamera camera_sensor_helper.cpp (gain 0.1 dB steps); \
         Raspberry Pi imx296.json (black 3840, colour)",
    ),
    entry(
        "ov5647",
        "OmniVision OV5647 (Raspberry Pi Camera Module 1)",
        // The helper sets no black level; ov5647.json "rpi.black_level" is 1024 (16 at
        // 10 bits). Gain: AnalogueGainLinear{1, 0, 0, 16}.
        1024,
        GainLaw::Ratio {
            m0: 1.0,
            c0: 0.0,
            m1: 0.0,
            c1: 16.0,
        },
        Some(&OV5647_TUNING),
        "libcamera camera_sensor_helper.cpp (gain code/16); \
         Raspberry Pi ov5647.json (black 1024, colour)",
    ),
];

/// Every sensor in the table.
pub fn known() -> &'static [SensorModel] {
    &SENSORS
}

/// Finds the model for a V4L2 sub-device entity name, e.g. "imx219 10-0010", "imx477 1-001a",
/// "imx708_wide", "ov5647 10-0036" (the kernel's entity name is "<driver> <i2c bus>-<addr>").
/// The name is split into words at every character that is not an ASCII letter or digit
/// (space, `-`, `_`, ...), and the first word that is a model's driver name, ignoring case,
/// names it; so "imx2190" or "ximx219" name nothing.
pub fn lookup(entity_name: &str) -> Option<&'static SensorModel> {
    entity_name
        .split(|c: char| !c.is_ascii_alphanumeric())
        .filter(|w| !w.is_empty())
        .find_map(|w| SENSORS.iter().find(|m| m.model.eq_ignore_ascii_case(w)))
}

/// What the configuration says instead of (or in the absence of) the table.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SensorOverride {
    /// Black level at the stream's bits (`[source.v4l2] black_level`).
    pub black_level: Option<f32>,
    /// The gain law; `[source.v4l2] gain_unity` is [`GainLaw::linear`].
    pub gain_law: Option<GainLaw>,
    /// XYZ (D65) -> camera, row-major, DNG ColorMatrix convention.
    pub color_matrix: Option<[f32; 9]>,
}

/// A sensor's laws as the stream will use them: the table's, the configuration's where it
/// says otherwise, and stated assumptions where neither knows.
#[derive(Clone, Debug, PartialEq)]
pub struct ResolvedSensor {
    pub model: Option<&'static SensorModel>,
    /// At the stream's bits.
    pub black_level: f32,
    /// None: nothing says how gain codes map (the caller leaves gain out of frame headers).
    pub gain_law: Option<GainLaw>,
    /// XYZ (D65) -> camera, row-major; [`FALLBACK_COLOR_MATRIX`] when nothing is known.
    pub color_matrix: [f32; 9],
    /// In plain words, what was assumed: empty when the table or the configuration gave every
    /// value.
    pub assumed: Vec<String>,
}

impl ResolvedSensor {
    /// The assumptions as one line for the log, or None if there were none: for a sensor not
    /// in the table "sensor `foo 1-0010` is not in the sensor table: black level 0 (...), ...".
    pub fn note(&self) -> Option<String> {
        if self.assumed.is_empty() {
            return None;
        }
        Some(match (self.model, self.assumed.split_first()) {
            (None, Some((first, rest))) if !rest.is_empty() => {
                format!("{first}: {}", rest.join(", "))
            }
            _ => self.assumed.join("; "),
        })
    }

    /// The colour matrix as frame metadata carries it.
    pub fn frame_color_matrix(&self) -> crate::frame::ColorMatrix {
        let m = &self.color_matrix;
        crate::frame::ColorMatrix {
            illuminant: ILLUMINANT_D65,
            xyz_to_camera: [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]],
        }
    }
}

/// The laws for the sensor behind `entity_name` at a stream of `bits` bits, with `over`
/// taking precedence over the table. Each entry of `assumed` is one assumption and the setting
/// that replaces it; for a sensor not in the table the first entry says so.
pub fn resolve(entity_name: &str, bits: u8, over: &SensorOverride) -> ResolvedSensor {
    let model = lookup(entity_name);
    let mut assumed = Vec::new();

    // A value the config validation should have refused is not used (a NaN black level or
    // matrix would make every pixel NaN), and the note says so.
    let black_override = match over.black_level {
        Some(b) if !(b.is_finite() && b >= 0.0) => {
            assumed.push(format!(
                "black level override {b} ignored (set [source.v4l2] black_level to a \
                 non-negative number)"
            ));
            None
        }
        b => b,
    };
    let matrix_override = match over.color_matrix {
        Some(m) if !m.iter().all(|v| v.is_finite()) => {
            assumed.push(
                "colour matrix override ignored: it has values that are not numbers".to_string(),
            );
            None
        }
        m => m,
    };

    let black_level = match (black_override, model) {
        (Some(b), _) => b,
        (None, Some(m)) => m.black_level(bits),
        (None, None) => {
            assumed.push("black level 0 (set [source.v4l2] black_level)".to_string());
            0.0
        }
    };
    let gain_law = over.gain_law.or(model.map(|m| m.gain));
    if gain_law.is_none() {
        assumed.push(
            "gain codes taken as linear with unknown unity, so no gain in frame headers \
             (set [source.v4l2] gain_unity)"
                .to_string(),
        );
    }
    let color_matrix = match matrix_override.or(model.and_then(|m| m.color_matrix)) {
        Some(m) => m,
        None => {
            let why = match model {
                Some(m) => format!("{} has no published colour data: ", m.model),
                None => String::new(),
            };
            assumed.push(format!(
                "{why}colour matrix sRGB fallback (camera RGB taken as linear sRGB)"
            ));
            FALLBACK_COLOR_MATRIX
        }
    };
    if model.is_none() && !assumed.is_empty() {
        assumed.insert(
            0,
            format!("sensor `{entity_name}` is not in the sensor table"),
        );
    }
    ResolvedSensor {
        model,
        black_level,
        gain_law,
        color_matrix,
        assumed,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    fn by_name(name: &str) -> &'static SensorModel {
        known()
            .iter()
            .find(|m| m.model == name)
            .unwrap_or_else(|| panic!("{name} in the table"))
    }

    fn apply(m: &[f32; 9], v: [f64; 3]) -> [f64; 3] {
        let m: Vec<f64> = m.iter().map(|&x| f64::from(x)).collect();
        [
            m[0] * v[0] + m[1] * v[1] + m[2] * v[2],
            m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
            m[6] * v[0] + m[7] * v[1] + m[8] * v[2],
        ]
    }

    #[test]
    fn imx219_gain_law_at_known_points() {
        let g = by_name("imx219").gain;
        assert!(close(g.gain(0), 1.0, 1e-12));
        assert!(close(g.gain(128), 2.0, 1e-12));
        assert!(close(g.gain(232), 256.0 / 24.0, 1e-12));
        assert!(close(g.gain(232), 10.67, 0.01));
        // At the pole there is no gain.
        assert!(g.gain(256).is_nan());
    }

    #[test]
    fn imx477_imx708_gain_laws() {
        for name in ["imx477", "imx708"] {
            let g = by_name(name).gain;
            assert!(close(g.gain(0), 1.0, 1e-12), "{name}");
            assert!(close(g.gain(512), 2.0, 1e-12), "{name}");
            assert!(close(g.gain(960), 16.0, 1e-12), "{name}");
        }
    }

    #[test]
    fn imx296_exponential_gain_law() {
        let g = by_name("imx296").gain;
        assert!(close(g.gain(0), 1.0, 1e-12));
        assert!(close(g.gain(200), 10.0, 1e-9));
        assert!(close(g.gain(60), 10f64.powf(0.3), 1e-9));
        assert!(close(g.gain(-200), 0.1, 1e-12));
    }

    #[test]
    fn ov5647_gain_law() {
        let g = by_name("ov5647").gain;
        assert!(close(g.gain(16), 1.0, 1e-12));
        assert!(close(g.gain(32), 2.0, 1e-12));
        assert!(close(g.gain(1023), 1023.0 / 16.0, 1e-12));
        // Code 0 is gain 0: not a gain.
        assert!(g.gain(0).is_nan());
    }

    #[test]
    fn inverse_round_trips() {
        for m in known() {
            let range = match m.gain {
                GainLaw::Exponential { .. } => 0..=480,
                GainLaw::Ratio { c0, .. } if c0 > 0.0 => 0..=(c0 as i64 - 1),
                GainLaw::Ratio { .. } => 1..=1023,
            };
            for code in range {
                let g = m.gain.gain(code);
                let back = m.gain.code(g);
                assert!(
                    close(back, code as f64, 1e-6),
                    "{}: {code} -> {g} -> {back}",
                    m.model
                );
                assert_eq!(m.gain.code_in(g, 0, 4096), code, "{}", m.model);
            }
        }
    }

    #[test]
    fn inverse_refuses_impossible_gains_and_clamps() {
        let g = by_name("imx219").gain;
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(g.code(bad).is_nan(), "{bad}");
            assert_eq!(g.code_in(bad, 0, 232), 0);
        }
        // 0.5 would be a negative code; 100 is past the control's range.
        assert_eq!(g.code_in(0.5, 0, 232), 0);
        assert_eq!(g.code_in(100.0, 0, 232), 232);
        // Bounds given the wrong way round still clamp.
        assert_eq!(g.code_in(2.0, 232, 0), 128);
        let l = GainLaw::linear(16.0);
        assert!(close(l.gain(48), 3.0, 1e-12));
        assert!(close(l.code(3.0), 48.0, 1e-12));
    }

    #[test]
    fn lookup_matches_driver_names() {
        let cases = [
            ("imx219 10-0010", Some("imx219")),
            ("imx477 1-001a", Some("imx477")),
            ("IMX477 1-001A", Some("imx477")),
            ("imx708_wide", Some("imx708")),
            ("imx708_wide_noir 10-001a", Some("imx708")),
            ("imx296 4-001a", Some("imx296")),
            ("ov5647 10-0036", Some("ov5647")),
            ("imx2190 10-0010", None),
            ("ximx219 10-0010", None),
            ("imx21 10-0010", None),
            ("ov56470", None),
            ("", None),
            ("rp1-cfe-csi2_ch0", None),
        ];
        for (name, want) in cases {
            assert_eq!(lookup(name).map(|m| m.model), want, "{name:?}");
        }
    }

    #[test]
    fn every_entry_is_found_by_its_own_name() {
        for (i, m) in known().iter().enumerate() {
            assert_eq!(m.model, m.model.to_ascii_lowercase());
            assert!(std::ptr::eq(
                lookup(&format!("{} 1-0010", m.model)).unwrap(),
                m
            ));
            assert!(
                known()[..i].iter().all(|o| o.model != m.model),
                "{} twice",
                m.model
            );
        }
    }

    #[test]
    fn black_level_scales_to_stream_bits() {
        let imx219 = by_name("imx219");
        assert_eq!(imx219.black_level(10), 64.0);
        assert_eq!(imx219.black_level(12), 256.0);
        assert_eq!(imx219.black_level(8), 16.0);
        assert_eq!(imx219.black_level(16), 4096.0);
        assert_eq!(by_name("imx296").black_level(10), 60.0);
        assert_eq!(by_name("ov5647").black_level(10), 16.0);
        assert_eq!(by_name("imx477").black_level(12), 256.0);
    }

    #[test]
    fn neutral_interpolates_the_ct_curve() {
        let c = IMX219_TUNING.ct_curve;
        assert_eq!(neutral_at(c, 5716.0), Some([0.5712, 1.0, 0.7017]));
        let mid = neutral_at(c, (5716.0 + 8575.0) / 2.0).unwrap();
        assert!(close(mid[0], (0.5712 + 0.4331) / 2.0, 1e-12));
        assert!(close(mid[2], (0.7017 + 0.8037) / 2.0, 1e-12));
        // Held at the ends.
        assert_eq!(neutral_at(c, 1000.0), Some([0.9309, 1.0, 0.3599]));
        assert_eq!(neutral_at(c, 20000.0), Some([0.4331, 1.0, 0.8037]));
        // A repeated temperature (a step, as in imx708.json's 2925/2926) is no division by
        // zero: at the step the first point, just past it the line from the second.
        let step = [
            [2000.0, 0.3, 0.7],
            [3000.0, 0.5, 0.5],
            [3000.0, 0.7, 0.3],
            [4000.0, 0.9, 0.1],
        ];
        assert_eq!(neutral_at(&step, 3000.0), Some([0.5, 1.0, 0.5]));
        let past = neutral_at(&step, 3500.0).unwrap();
        assert!(
            close(past[0], 0.8, 1e-12) && close(past[2], 0.2, 1e-12),
            "{past:?}"
        );
        assert_eq!(neutral_at(&[], 6504.0), None);
    }

    #[test]
    fn tuning_tables_are_as_published() {
        // A check on the transcription: Raspberry Pi's CCMs preserve grey, so each published
        // row sums to 1 (to their 5 decimals), and the ct_curves rise in temperature.
        for m in known() {
            let t = m.tuning.unwrap();
            for c in t.ccms {
                for row in c.m.chunks(3) {
                    let sum: f64 = row.iter().sum();
                    assert!(
                        close(sum, 1.0, 2e-5),
                        "{} ccm {}: row {row:?}",
                        m.model,
                        c.ct
                    );
                }
            }
            assert!(t.ccms.windows(2).all(|w| w[0].ct < w[1].ct), "{}", m.model);
            assert!(
                t.ct_curve.windows(2).all(|w| w[0][0] <= w[1][0]),
                "{}",
                m.model
            );
            assert!(
                t.ct_curve.iter().all(|p| p[1] > 0.0 && p[2] > 0.0),
                "{}",
                m.model
            );
        }
    }

    #[test]
    fn nearest_ccm_to_d65() {
        let ct = |t: &RpiTuning| nearest_ccm(t.ccms, D65_CCT).map(|c| c.ct);
        assert_eq!(ct(&IMX219_TUNING), Some(5858));
        assert_eq!(ct(&IMX477_TUNING), Some(5881));
        assert_eq!(ct(&IMX708_TUNING), Some(5910));
        // 7400 is 896 K away, 5600 904 K.
        assert_eq!(ct(&IMX296_TUNING), Some(7400));
        assert_eq!(ct(&OV5647_TUNING), Some(5890));
        assert_eq!(nearest_ccm(&[], D65_CCT), None);
    }

    #[test]
    fn derived_color_matrix_maps_d65_to_the_neutral() {
        for m in known() {
            let cm = m
                .color_matrix
                .unwrap_or_else(|| panic!("{} colour", m.model));
            let n = m.d65_neutral.unwrap();
            let nmax = n.iter().cloned().fold(0f32, f32::max);
            let w = apply(&cm, D65_XYZ);
            for k in 0..3 {
                let want = f64::from(n[k] / nmax);
                // The CCMs are published to 5 decimals, so their rows sum to 1 within ~1e-5.
                assert!(close(w[k], want, 1e-3), "{}: {w:?} vs {n:?}", m.model);
            }
            assert!(close(w.iter().cloned().fold(0.0, f64::max), 1.0, 1e-3));
        }
    }

    #[test]
    fn derived_color_matrix_undoes_the_ccm() {
        // Camera RGB from the ColorMatrix, white-balanced by the neutral and put through the
        // source CCM, must be the sRGB of the same XYZ (up to the matrix's overall scale), for
        // colours other than white too: the sRGB primaries.
        let srgb_to_xyz = inverse(&to_m3(&XYZ_TO_SRGB)).unwrap();
        for m in known() {
            let (cm, (ccm, _), n) = (
                m.color_matrix.unwrap(),
                m.ccm.unwrap(),
                m.d65_neutral.unwrap(),
            );
            let scale = apply(&cm, D65_XYZ)[1] / f64::from(n[1]);
            for p in 0..3 {
                let rgb = [0, 1, 2].map(|k| if k == p { 1.0 } else { 0.0 });
                let xyz = mul_v(&srgb_to_xyz, &rgb);
                let cam = apply(&cm, xyz);
                let balanced = [0, 1, 2].map(|k| cam[k] / f64::from(n[k]) / scale);
                let out = apply(&ccm, balanced);
                for k in 0..3 {
                    assert!(
                        close(out[k], rgb[k], 2e-3),
                        "{} primary {p}: {out:?}",
                        m.model
                    );
                }
            }
        }
    }

    #[test]
    fn color_matrix_refuses_bad_input() {
        assert_eq!(color_matrix_from_ccm(&[0.0; 9], &[0.5, 1.0, 0.7]), None);
        let id = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        assert_eq!(color_matrix_from_ccm(&id, &[0.0, 1.0, 0.7]), None);
        // Identity CCM and neutral: the matrix is the (normalised) sRGB one.
        let m = color_matrix_from_ccm(&id, &[1.0, 1.0, 1.0]).unwrap();
        assert_eq!(m, FALLBACK_COLOR_MATRIX);
    }

    #[test]
    fn fallback_maps_d65_to_equal_rgb() {
        // Exactly 1 for the brightest channel; the others within the 4-decimal rounding of
        // the IEC matrix (0.99993, 0.99976).
        let w = apply(&FALLBACK_COLOR_MATRIX, D65_XYZ);
        assert!(
            close(w.iter().cloned().fold(0.0, f64::max), 1.0, 1e-6),
            "{w:?}"
        );
        for v in w {
            assert!(close(v, 1.0, 5e-4), "{w:?}");
        }
    }

    #[test]
    fn resolve_unknown_sensor_says_what_it_assumed() {
        let r = resolve("foo 1-0010", 10, &SensorOverride::default());
        assert!(r.model.is_none());
        assert_eq!(r.black_level, 0.0);
        assert_eq!(r.gain_law, None);
        assert_eq!(r.color_matrix, FALLBACK_COLOR_MATRIX);
        assert_eq!(r.assumed.len(), 4, "{:?}", r.assumed);
        let note = r.note().unwrap();
        for part in [
            "sensor `foo 1-0010` is not in the sensor table",
            "black level 0",
            "[source.v4l2] black_level",
            "gain_unity",
            "sRGB fallback",
        ] {
            assert!(note.contains(part), "{part:?} missing from {note:?}");
        }
        assert_eq!(r.frame_color_matrix().illuminant, ILLUMINANT_D65);
    }

    #[test]
    fn resolve_unknown_sensor_with_overrides_assumes_nothing() {
        let cm = [0.5, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.7];
        let over = SensorOverride {
            black_level: Some(42.0),
            gain_law: Some(GainLaw::linear(16.0)),
            color_matrix: Some(cm),
        };
        let r = resolve("foo 1-0010", 10, &over);
        assert_eq!(r.black_level, 42.0);
        assert_eq!(r.gain_law, Some(GainLaw::linear(16.0)));
        assert_eq!(r.color_matrix, cm);
        assert!(r.assumed.is_empty());
        assert_eq!(r.note(), None);
        assert_eq!(r.frame_color_matrix().xyz_to_camera[2][2], 0.7);
    }

    #[test]
    fn resolve_known_sensor_uses_the_table_unless_overridden() {
        let r = resolve("imx219 10-0010", 10, &SensorOverride::default());
        assert_eq!(r.model.map(|m| m.model), Some("imx219"));
        assert_eq!(r.black_level, 64.0);
        assert_eq!(r.gain_law, Some(by_name("imx219").gain));
        assert_eq!(Some(r.color_matrix), by_name("imx219").color_matrix);
        assert!(r.assumed.is_empty(), "{:?}", r.assumed);

        let over = SensorOverride {
            black_level: Some(60.0),
            ..Default::default()
        };
        assert_eq!(resolve("imx219 10-0010", 10, &over).black_level, 60.0);

        // An override the config should have refused is not used: the table's value is, and
        // the note says why.
        let bad = SensorOverride {
            black_level: Some(f32::NAN),
            color_matrix: Some([f32::NAN; 9]),
            ..Default::default()
        };
        let r = resolve("imx219 10-0010", 10, &bad);
        assert_eq!(r.black_level, 64.0);
        assert_eq!(Some(r.color_matrix), by_name("imx219").color_matrix);
        assert_eq!(r.assumed.len(), 2, "{:?}", r.assumed);
        let note = r.note().unwrap();
        assert!(note.contains("black level override NaN ignored"), "{note}");
        assert!(note.contains("colour matrix override ignored"), "{note}");
    }
}
