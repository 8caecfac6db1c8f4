//! Colour accuracy and auto-white-balance reports on synthetic RAW renders with DNG semantics.
//!
//! The renders stand in for a sensor whose colour matrices are known: scene XYZ under an
//! illuminant, times the XYZ->camera matrix interpolated (DNG-style, in 1/CCT) at that
//! illuminant's temperature, scaled to a bit depth with black level and noise, mosaicked. The
//! colour report sends them through black level, as-shot white balance, `camera_to_srgb` and the
//! sRGB curve, and measures CIEDE2000 against the ColorChecker's published sRGB values; the AWB
//! report measures the angle between each estimator's illuminant and the true one.
//!
//! Patch data: the BabelColor average sRGB (D65) values of the 24-patch ColorChecker Classic,
//! as tabulated in the Wikipedia "ColorChecker" article from BabelColor's data.

use serde::Serialize;

use crate::config::WhiteBalance;
use crate::error::Result;
use crate::frame::{BayerPattern, ColorMatrix, RawFrame, RawMeta, SampleLayout};
use crate::isp::color::{self, bradford, mul, mul_v, xy_of_cct, xyz_of_xy, D65_XY};
use crate::isp::white_balance::{self, angular_error_deg, Estimator};
use crate::quality::denoise::NoiseRng;

/// ColorChecker Classic, BabelColor averages, 8-bit sRGB: the same table the synth chart uses.
pub use crate::synth::color::CHECKER as COLORCHECKER_SRGB;

/// An XYZ->camera matrix for Standard A and one for D65 of the kind DNG files carry (rows sum
/// to the camera's response to each XYZ primary); used as the "known sensor" of the renders.
pub const SENSOR_CM_A: [[f32; 3]; 3] = [
    [0.6210, -0.1042, -0.0591],
    [-0.5030, 1.2804, 0.2495],
    [-0.0807, 0.1698, 0.6614],
];
pub const SENSOR_CM_D65: [[f32; 3]; 3] = [
    [0.5271, -0.0712, -0.0347],
    [-0.6153, 1.3653, 0.2763],
    [-0.1601, 0.2366, 0.7242],
];

pub use crate::isp::gamma::{srgb_decode, srgb_encode};

/// CIELAB (D65 reference white, the sRGB white) of an 8-bit sRGB colour.
pub fn srgb8_to_lab(c: [u8; 3]) -> [f64; 3] {
    let lin = c.map(|v| srgb_decode(v as f64 / 255.0));
    let xyz = mul_v(&color::SRGB_TO_XYZ, lin);
    let w = xyz_of_xy(D65_XY);
    let f = |t: f64| {
        let d: f64 = 6.0 / 29.0;
        if t > d * d * d {
            t.cbrt()
        } else {
            t / (3.0 * d * d) + 4.0 / 29.0
        }
    };
    let (fx, fy, fz) = (f(xyz[0] / w[0]), f(xyz[1] / w[1]), f(xyz[2] / w[2]));
    [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
}

/// CIEDE2000 colour difference (kL = kC = kH = 1), after Sharma, Wu and Dalal (2005), whose
/// notes on the hue mean and hue difference at the 180-degree wrap this follows.
pub fn ciede2000(lab1: [f64; 3], lab2: [f64; 3]) -> f64 {
    let [l1, a1, b1] = lab1;
    let [l2, a2, b2] = lab2;
    let c1 = a1.hypot(b1);
    let c2 = a2.hypot(b2);
    let cbar = 0.5 * (c1 + c2);
    let c7 = cbar.powi(7);
    let g = 0.5 * (1.0 - (c7 / (c7 + 25f64.powi(7))).sqrt());
    let (a1p, a2p) = ((1.0 + g) * a1, (1.0 + g) * a2);
    let (c1p, c2p) = (a1p.hypot(b1), a2p.hypot(b2));
    let hue = |b: f64, a: f64| {
        if a == 0.0 && b == 0.0 {
            0.0
        } else {
            let h = b.atan2(a).to_degrees();
            if h < 0.0 {
                h + 360.0
            } else {
                h
            }
        }
    };
    let (h1p, h2p) = (hue(b1, a1p), hue(b2, a2p));
    let dlp = l2 - l1;
    let dcp = c2p - c1p;
    let dhp = if c1p * c2p == 0.0 {
        0.0
    } else {
        let d = h2p - h1p;
        if d > 180.0 {
            d - 360.0
        } else if d < -180.0 {
            d + 360.0
        } else {
            d
        }
    };
    let dhp_big = 2.0 * (c1p * c2p).sqrt() * (dhp.to_radians() / 2.0).sin();
    let lbar = 0.5 * (l1 + l2);
    let cbarp = 0.5 * (c1p + c2p);
    let hbarp = if c1p * c2p == 0.0 {
        h1p + h2p
    } else if (h1p - h2p).abs() <= 180.0 {
        0.5 * (h1p + h2p)
    } else if h1p + h2p < 360.0 {
        0.5 * (h1p + h2p + 360.0)
    } else {
        0.5 * (h1p + h2p - 360.0)
    };
    let t = 1.0 - 0.17 * (hbarp - 30.0).to_radians().cos()
        + 0.24 * (2.0 * hbarp).to_radians().cos()
        + 0.32 * (3.0 * hbarp + 6.0).to_radians().cos()
        - 0.20 * (4.0 * hbarp - 63.0).to_radians().cos();
    let dtheta = 30.0 * (-((hbarp - 275.0) / 25.0).powi(2)).exp();
    let c7p = cbarp.powi(7);
    let rc = 2.0 * (c7p / (c7p + 25f64.powi(7))).sqrt();
    let l50 = (lbar - 50.0).powi(2);
    let sl = 1.0 + 0.015 * l50 / (20.0 + l50).sqrt();
    let sc = 1.0 + 0.045 * cbarp;
    let sh = 1.0 + 0.015 * cbarp * t;
    let rt = -(2.0 * dtheta).to_radians().sin() * rc;
    let (ql, qc, qh) = (dlp / sl, dcp / sc, dhp_big / sh);
    (ql * ql + qc * qc + qh * qh + rt * qc * qh).sqrt()
}

/// A synthetic sensor: two DNG colour matrices (Standard A and D65), bit depth, black level,
/// and Gaussian read noise in digital numbers.
#[derive(Clone, Debug)]
pub struct SynthSensor {
    pub cm_a: [[f32; 3]; 3],
    pub cm_d65: [[f32; 3]; 3],
    pub bits: u8,
    pub black: f32,
    pub read_noise_dn: f32,
    pub pattern: BayerPattern,
}

impl Default for SynthSensor {
    fn default() -> Self {
        Self {
            cm_a: SENSOR_CM_A,
            cm_d65: SENSOR_CM_D65,
            bits: 12,
            black: 256.0,
            read_noise_dn: 2.0,
            pattern: BayerPattern::Rggb,
        }
    }
}

impl SynthSensor {
    fn meta(&self) -> RawMeta {
        let mut m = RawMeta::new("synth sensor", self.bits);
        m.black_level = [self.black; 4];
        m.color_matrices = vec![
            ColorMatrix {
                illuminant: 17,
                xyz_to_camera: self.cm_a,
            },
            ColorMatrix {
                illuminant: 21,
                xyz_to_camera: self.cm_d65,
            },
        ];
        m
    }

    /// The XYZ->camera matrix this sensor has under an illuminant of temperature `cct`: the
    /// same 1/CCT interpolation a DNG reader does, so the metadata describes the sensor.
    #[allow(clippy::needless_range_loop)]
    pub fn xyz_to_camera(&self, cct: f64) -> [[f64; 3]; 3] {
        let (ta, td) = (2856.0, 6504.0);
        let w = ((1.0 / cct - 1.0 / td) / (1.0 / ta - 1.0 / td)).clamp(0.0, 1.0);
        let mut m = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = w * self.cm_a[i][j] as f64 + (1.0 - w) * self.cm_d65[i][j] as f64;
            }
        }
        m
    }

    /// Camera-native colour of the illuminant (G = 1): the true AsShotNeutral.
    pub fn neutral(&self, cct: f64) -> [f64; 3] {
        let n = mul_v(&self.xyz_to_camera(cct), xyz_of_xy(xy_of_cct(cct)));
        [n[0] / n[1], 1.0, n[2] / n[1]]
    }

    /// Renders a CFA frame from per-pixel linear sRGB reflectances `scene(x, y)` (as seen under
    /// D65) lit by an illuminant of temperature `cct`: Bradford D65 -> illuminant for the
    /// surface colours, the sensor's matrix, exposure so that a perfect white reads `white`
    /// of full scale in green, then noise and quantisation.
    pub fn render(
        &self,
        width: usize,
        height: usize,
        cct: f64,
        white: f64,
        seed: u64,
        scene: impl Fn(usize, usize) -> [f64; 3],
    ) -> RawFrame {
        let cm = self.xyz_to_camera(cct);
        let adapt = bradford(D65_XY, xy_of_cct(cct));
        let m = mul(&cm, &mul(&adapt, &color::SRGB_TO_XYZ));
        let full = ((1u32 << self.bits) - 1) as f64;
        let range = full - self.black as f64;
        let white_cam = mul_v(&m, [1.0; 3]);
        let exposure = white * range / white_cam[1];
        let mut rng = NoiseRng::new(seed);
        let mut data = vec![0u16; width * height];
        for y in 0..height {
            for x in 0..width {
                let cam = mul_v(&m, scene(x, y));
                let c = self.pattern.color_at(x, y);
                let v = self.black as f64
                    + exposure * cam[c]
                    + self.read_noise_dn as f64 * rng.normal();
                data[y * width + x] = v.round().clamp(0.0, full) as u16;
            }
        }
        let mut meta = self.meta();
        let n = self.neutral(cct);
        meta.as_shot_neutral = Some(n.map(|v| v as f32));
        RawFrame {
            width,
            height,
            layout: SampleLayout::Cfa(self.pattern),
            data,
            meta,
        }
    }
}

/// Side of one rendered patch (pixels) in the checker render.
const PATCH_PX: usize = 32;

/// The ColorChecker as a 6x4 grid of flat patches, linear sRGB.
fn checker_scene(x: usize, y: usize) -> [f64; 3] {
    let (px, py) = ((x / PATCH_PX).min(5), (y / PATCH_PX).min(3));
    COLORCHECKER_SRGB[py * 6 + px]
        .1
        .map(|v| srgb_decode(v as f64 / 255.0))
}

/// Result for one illuminant.
#[derive(Clone, Debug, Serialize)]
pub struct PatchErrors {
    pub cct: f64,
    pub delta_e: Vec<f64>,
    pub mean_delta_e: f64,
    pub max_delta_e: f64,
}

/// Develops the checker render's patches: black level, `wb`, camera_to_srgb, sRGB curve. Each
/// patch is the mean of its central sites per colour (a flat patch demosaics to that), so the
/// measurement isolates white balance and colour from the demosaic. `matrix = false` is
/// `--color-matrix none`.
pub fn develop_checker(frame: &RawFrame, wb: &WhiteBalance, matrix: bool) -> Result<Vec<[u8; 3]>> {
    let gains = white_balance::gains(wb, &frame.image())?;
    let m = if matrix {
        color::camera_to_srgb(&frame.meta, gains)?
    } else {
        color::IDENTITY
    };
    let p = frame.pattern().unwrap_or(BayerPattern::Rggb);
    let mut out = Vec::with_capacity(24);
    for i in 0..24 {
        let (x0, y0) = ((i % 6) * PATCH_PX, (i / 6) * PATCH_PX);
        let mut sum = [0f64; 3];
        let mut n = [0usize; 3];
        for y in y0 + 8..y0 + PATCH_PX - 8 {
            for x in x0 + 8..x0 + PATCH_PX - 8 {
                let k = (y & 1) * 2 + (x & 1);
                let c = p.color_at(x, y);
                let v = (frame.data[y * frame.width + x] as f64 - frame.meta.black_level[k] as f64)
                    / (frame.meta.white_level[k] - frame.meta.black_level[k]) as f64;
                sum[c] += v;
                n[c] += 1;
            }
        }
        let mut rgb = [0f32; 3];
        for c in 0..3 {
            rgb[c] = (sum[c] / n[c].max(1) as f64) as f32 * gains[c];
        }
        color::apply_row(&m, &mut rgb);
        out.push(rgb.map(|v| (srgb_encode(v as f64 / WHITE_EXPOSURE) * 255.0).round() as u8));
    }
    Ok(out)
}

/// Fraction of full scale a perfect white reaches in the renders; development divides it out
/// (an exposure compensation) so the patches compare at the checker's own brightness.
const WHITE_EXPOSURE: f64 = 0.8;

/// Temperatures of the report's illuminants (Standard A, warm white LED, D50, D65, shade).
pub const REPORT_CCTS: [f64; 5] = [2856.0, 3500.0, 5003.0, 6504.0, 7500.0];

/// Mean CIEDE2000 of the 24 patches, rendered by `sensor` under each illuminant and developed
/// with as-shot white balance.
pub fn patch_report(sensor: &SynthSensor, ccts: &[f64]) -> Result<Vec<PatchErrors>> {
    let mut res = Vec::new();
    for (i, &cct) in ccts.iter().enumerate() {
        let f = sensor.render(
            6 * PATCH_PX,
            4 * PATCH_PX,
            cct,
            WHITE_EXPOSURE,
            0xC0_10 + i as u64,
            checker_scene,
        );
        let got = develop_checker(&f, &WhiteBalance::AsShot, true)?;
        let delta_e: Vec<f64> = got
            .iter()
            .zip(COLORCHECKER_SRGB.iter())
            .map(|(g, (_, r))| ciede2000(srgb8_to_lab(*g), srgb8_to_lab(*r)))
            .collect();
        let mean = delta_e.iter().sum::<f64>() / delta_e.len() as f64;
        let max = delta_e.iter().cloned().fold(0.0, f64::max);
        res.push(PatchErrors {
            cct,
            delta_e,
            mean_delta_e: mean,
            max_delta_e: max,
        });
    }
    Ok(res)
}

/// A Mondrian scene: random rectangles of ColorChecker-like and random reflectances over a
/// background, some scenes dominated by one colour, some with a bright near-neutral highlight.
pub fn mondrian(seed: u64, width: usize, height: usize) -> impl Fn(usize, usize) -> [f64; 3] {
    let mut rng = NoiseRng::new(seed);
    let mut u = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    let kind = (seed % 3) as u8;
    let random_colour =
        |u: &mut dyn FnMut() -> f64| [0.03 + 0.6 * u(), 0.03 + 0.6 * u(), 0.03 + 0.6 * u()];
    let background = if kind == 1 {
        // One dominant surface (foliage-, sky- or brick-like), the case grey-world gets wrong.
        let c = COLORCHECKER_SRGB[[3usize, 2, 6][(seed / 3 % 3) as usize]].1;
        c.map(|v| srgb_decode(v as f64 / 255.0))
    } else {
        random_colour(&mut u)
    };
    let mut rects = Vec::new();
    let n = if kind == 1 { 8 } else { 30 };
    for _ in 0..n {
        let (w, h) = (
            (width as f64 * (0.05 + 0.2 * u())) as usize,
            (height as f64 * (0.05 + 0.2 * u())) as usize,
        );
        let (x, y) = (
            (u() * width as f64) as usize,
            (u() * height as f64) as usize,
        );
        let c = if u() < 0.5 {
            COLORCHECKER_SRGB[(u() * 18.0) as usize]
                .1
                .map(|v| srgb_decode(v as f64 / 255.0))
        } else {
            random_colour(&mut u)
        };
        rects.push((x, y, w, h, c));
    }
    if kind == 2 {
        // A near-neutral bright surface (a highlight or white object), what shades of grey uses.
        let (w, h) = (width / 8, height / 8);
        let (x, y) = (
            (u() * (width - w) as f64) as usize,
            (u() * (height - h) as f64) as usize,
        );
        rects.push((x, y, w, h, [0.9, 0.9, 0.9]));
    }
    move |x, y| {
        let mut c = background;
        for &(rx, ry, rw, rh, rc) in &rects {
            if x >= rx && x < rx + rw && y >= ry && y < ry + rh {
                c = rc;
            }
        }
        // Gentle shading so surfaces are not perfectly flat.
        let s = 0.75 + 0.25 * ((x as f64 * 0.05).sin() * (y as f64 * 0.043).cos());
        c.map(|v| v * s)
    }
}

/// Angular error statistics of one estimator.
#[derive(Clone, Debug, Serialize)]
pub struct AwbErrors {
    pub method: String,
    pub mean_deg: f64,
    pub median_deg: f64,
    pub max_deg: f64,
    pub scenes: usize,
}

/// Each estimator on `scenes` Mondrians under each of `ccts`; the error is the angle between the
/// estimated and the true camera-native illuminant.
pub fn awb_report(sensor: &SynthSensor, ccts: &[f64], scenes: usize) -> Result<Vec<AwbErrors>> {
    let methods = [
        ("grey-world", Estimator::GreyWorld),
        ("shades-of-grey", Estimator::ShadesOfGrey),
        ("grey-edge", Estimator::GreyEdge),
    ];
    let mut errs = vec![Vec::new(); methods.len()];
    let (w, h) = (256, 192);
    for s in 0..scenes {
        for (ci, &cct) in ccts.iter().enumerate() {
            let seed = 1000 + s as u64;
            let f = sensor.render(w, h, cct, 0.8, seed * 31 + ci as u64, mondrian(seed, w, h));
            let truth = sensor.neutral(cct).map(|v| v as f32);
            for (mi, (_, est)) in methods.iter().enumerate() {
                let e = white_balance::estimate_illuminant(&f.image(), *est)?;
                errs[mi].push(angular_error_deg(e, truth) as f64);
            }
        }
    }
    Ok(methods
        .iter()
        .zip(errs)
        .map(|((name, _), mut e)| {
            e.sort_by(f64::total_cmp);
            let n = e.len();
            AwbErrors {
                method: name.to_string(),
                mean_deg: e.iter().sum::<f64>() / n as f64,
                median_deg: if n % 2 == 1 {
                    e[n / 2]
                } else {
                    0.5 * (e[n / 2 - 1] + e[n / 2])
                },
                max_deg: e[n - 1],
                scenes: n,
            }
        })
        .collect())
}

/// Both colour reports together, for `pinhole quality colour`.
#[derive(Clone, Debug, Serialize)]
pub struct ColourReport {
    pub patches: Vec<PatchErrors>,
    pub awb: Vec<AwbErrors>,
}

impl ColourReport {
    pub fn table(&self) -> String {
        let mut s = String::from(
            "ColorChecker 24 (BabelColor sRGB) through a synthetic 12-bit sensor, as-shot WB\n",
        );
        s += &format!("{:>8} {:>10} {:>10}\n", "CCT K", "mean dE00", "max dE00");
        for p in &self.patches {
            s += &format!(
                "{:>8.0} {:>10.3} {:>10.3}\n",
                p.cct, p.mean_delta_e, p.max_delta_e
            );
        }
        s += "AWB angular error on synthetic Mondrians (degrees)\n";
        s += &format!(
            "{:<16} {:>7} {:>7} {:>7} {:>7}\n",
            "method", "mean", "median", "max", "n"
        );
        for a in &self.awb {
            s += &format!(
                "{:<16} {:>7.2} {:>7.2} {:>7.2} {:>7}\n",
                a.method, a.mean_deg, a.median_deg, a.max_deg, a.scenes
            );
        }
        s
    }
}

/// The colour report with its standard settings: the default sensor, `REPORT_CCTS`, 30 scenes.
pub fn colour_report() -> Result<ColourReport> {
    let sensor = SynthSensor::default();
    Ok(ColourReport {
        patches: patch_report(&sensor, &REPORT_CCTS)?,
        awb: awb_report(&sensor, &REPORT_CCTS, 30)?,
    })
}
