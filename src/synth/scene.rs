//! The synthetic chart (chessboard, 24-patch colour checker, natural texture), its pose per
//! frame, and the ground-truth files written beside a synthetic recording.
//!
//! Chart coordinates are millimetres from the chart's top-left corner, u right, v down; the
//! chart's centre sits at the camera-frame point `t` and is turned by the rotation `r`, so
//! with `r = I` chart u/v run along image x/y.

use super::color::{srgb_decode, srgb_encode, CHECKER};
use super::prng::Rng;
use super::SynthParams;
use crate::{Error, Result};
use serde::Serialize;
use std::path::Path;

/// The Kodak image "kodim23" (Kodak Lossless True Color Image Suite, freely usable), downscaled
/// to 384x256, bundled so synth needs no files at run time.
const TEXTURE_PNG: &[u8] = include_bytes!("../../recordings/assets/kodim23.png");

const CHART_W: f64 = 520.0;
const CHART_H: f64 = 300.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneKind {
    Chessboard,
    Checker,
    Texture,
    Mixed,
}

impl SceneKind {
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s.to_ascii_lowercase().as_str() {
            "chessboard" => Self::Chessboard,
            "checker" => Self::Checker,
            "texture" => Self::Texture,
            "mixed" => Self::Mixed,
            _ => return None,
        })
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Chessboard => "chessboard",
            Self::Checker => "checker",
            Self::Texture => "texture",
            Self::Mixed => "mixed",
        }
    }
}

/// A chessboard: `inner` corners (columns, rows), square size, top-left of the first
/// (black) square, and a white quiet zone around it.
#[derive(Clone, Copy, Debug)]
pub struct Board {
    pub inner: [usize; 2],
    pub square_mm: f64,
    pub origin_mm: [f64; 2],
    pub quiet_mm: f64,
}

impl Board {
    /// Inner corners in chart mm, row-major (OpenCV's order).
    pub fn corners(&self) -> Vec<[f64; 2]> {
        let mut v = Vec::with_capacity(self.inner[0] * self.inner[1]);
        for j in 0..self.inner[1] {
            for i in 0..self.inner[0] {
                v.push([
                    self.origin_mm[0] + (i + 1) as f64 * self.square_mm,
                    self.origin_mm[1] + (j + 1) as f64 * self.square_mm,
                ]);
            }
        }
        v
    }
}

/// A 6x4 colour checker: patch top-left of patch 0, pitch and patch size, in a black frame.
#[derive(Clone, Copy, Debug)]
pub struct Checker {
    pub origin_mm: [f64; 2],
    pub pitch_mm: f64,
    pub patch_mm: f64,
}

impl Checker {
    pub fn patch_center(&self, i: usize) -> [f64; 2] {
        let (c, r) = ((i % 6) as f64, (i / 6) as f64);
        [
            self.origin_mm[0] + c * self.pitch_mm + self.patch_mm / 2.0,
            self.origin_mm[1] + r * self.pitch_mm + self.patch_mm / 2.0,
        ]
    }
}

pub struct Chart {
    pub kind: SceneKind,
    pub width_mm: f64,
    pub height_mm: f64,
    pub board: Option<Board>,
    pub checker: Option<Checker>,
    /// Texture rectangle (u0, v0, u1, v1).
    pub texture_rect: Option<[f64; 4]>,
    texture: Vec<[f64; 3]>,
    tex_w: usize,
    tex_h: usize,
    /// Linear reflectance of the chart paper and of everything outside the chart.
    pub paper: [f64; 3],
    pub surround: [f64; 3],
    checker_lin: [[f64; 3]; 24],
}

const BLACK: f64 = 0.03;
const WHITE: f64 = 0.85;

impl Chart {
    pub fn new(kind: SceneKind) -> Result<Chart> {
        let (board, checker, texture_rect) = match kind {
            SceneKind::Mixed => (
                Some(Board {
                    inner: [9, 6],
                    square_mm: 30.0,
                    origin_mm: [30.0, 45.0],
                    quiet_mm: 15.0,
                }),
                Some(Checker {
                    origin_mm: [362.0, 22.0],
                    pitch_mm: 25.0,
                    patch_mm: 21.0,
                }),
                Some([360.0, 150.0, 510.0, 250.0]),
            ),
            SceneKind::Chessboard => (
                Some(Board {
                    inner: [9, 6],
                    square_mm: 36.0,
                    origin_mm: [80.0, 24.0],
                    quiet_mm: 12.0,
                }),
                None,
                None,
            ),
            SceneKind::Checker => (
                None,
                Some(Checker {
                    origin_mm: [46.0, 8.0],
                    pitch_mm: 72.0,
                    patch_mm: 64.0,
                }),
                None,
            ),
            SceneKind::Texture => (None, None, Some([35.0, 0.0, 485.0, 300.0])),
        };
        let img = image::load_from_memory_with_format(TEXTURE_PNG, image::ImageFormat::Png)
            .map_err(|e| Error::Invalid(format!("bundled texture kodim23.png: {e}")))?
            .to_rgb8();
        let (tex_w, tex_h) = (img.width() as usize, img.height() as usize);
        let texture = img
            .pixels()
            .map(|p| p.0.map(|v| srgb_decode(v as f64 / 255.0)))
            .collect();
        let checker_lin = CHECKER.map(|(_, c)| c.map(|v| srgb_decode(v as f64 / 255.0)));
        Ok(Chart {
            kind,
            width_mm: CHART_W,
            height_mm: CHART_H,
            board,
            checker,
            texture_rect,
            texture,
            tex_w,
            tex_h,
            paper: [srgb_decode(128.0 / 255.0); 3],
            surround: [0.1; 3],
            checker_lin,
        })
    }

    /// Linear sRGB reflectance at chart point (u, v) mm.
    pub fn reflectance(&self, u: f64, v: f64) -> [f64; 3] {
        if !(0.0..self.width_mm).contains(&u) || !(0.0..self.height_mm).contains(&v) {
            return self.surround;
        }
        if let Some(b) = &self.board {
            let (bw, bh) = (
                (b.inner[0] + 1) as f64 * b.square_mm,
                (b.inner[1] + 1) as f64 * b.square_mm,
            );
            let (du, dv) = (u - b.origin_mm[0], v - b.origin_mm[1]);
            if (0.0..bw).contains(&du) && (0.0..bh).contains(&dv) {
                let parity = ((du / b.square_mm) as usize + (dv / b.square_mm) as usize) % 2;
                return [if parity == 0 { BLACK } else { WHITE }; 3];
            }
            let q = b.quiet_mm;
            if (-q..bw + q).contains(&du) && (-q..bh + q).contains(&dv) {
                return [WHITE; 3];
            }
        }
        if let Some(c) = &self.checker {
            let (du, dv) = (u - c.origin_mm[0], v - c.origin_mm[1]);
            let gap = c.pitch_mm - c.patch_mm;
            let (fw, fh) = (5.0 * c.pitch_mm + c.patch_mm, 3.0 * c.pitch_mm + c.patch_mm);
            if (-gap..fw + gap).contains(&du) && (-gap..fh + gap).contains(&dv) {
                if du >= 0.0 && dv >= 0.0 {
                    let (ci, ri) = ((du / c.pitch_mm) as usize, (dv / c.pitch_mm) as usize);
                    let inside = du - ci as f64 * c.pitch_mm < c.patch_mm
                        && dv - ri as f64 * c.pitch_mm < c.patch_mm;
                    if inside && ci < 6 && ri < 4 {
                        return self.checker_lin[ri * 6 + ci];
                    }
                }
                return [BLACK; 3];
            }
        }
        if let Some([u0, v0, u1, v1]) = self.texture_rect {
            if (u0..u1).contains(&u) && (v0..v1).contains(&v) {
                return self.texture_at(
                    (u - u0) / (u1 - u0) * self.tex_w as f64 - 0.5,
                    (v - v0) / (v1 - v0) * self.tex_h as f64 - 0.5,
                );
            }
        }
        self.paper
    }

    /// Bilinear texture lookup in linear light, clamped at the edges.
    fn texture_at(&self, x: f64, y: f64) -> [f64; 3] {
        let x = x.clamp(0.0, (self.tex_w - 1) as f64);
        let y = y.clamp(0.0, (self.tex_h - 1) as f64);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.tex_w - 1), (y0 + 1).min(self.tex_h - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let t = |xx: usize, yy: usize| self.texture[yy * self.tex_w + xx];
        let (a, b, c, d) = (t(x0, y0), t(x1, y0), t(x0, y1), t(x1, y1));
        [0, 1, 2].map(|i| {
            (a[i] * (1.0 - fx) + b[i] * fx) * (1.0 - fy) + (c[i] * (1.0 - fx) + d[i] * fx) * fy
        })
    }
}

/// Chart pose: rotation (Rodrigues vector, radians) and translation of the chart centre (mm),
/// in the camera frame.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Pose {
    pub rvec: [f64; 3],
    pub tvec_mm: [f64; 3],
    #[serde(skip)]
    r: [[f64; 3]; 3],
    #[serde(skip)]
    half: [f64; 2],
}

fn rodrigues(v: [f64; 3]) -> [[f64; 3]; 3] {
    let th = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if th < 1e-15 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let k = v.map(|c| c / th);
    let (s, c) = th.sin_cos();
    let kx = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
    let mut r = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let kk: f64 = (0..3).map(|m| kx[i][m] * kx[m][j]).sum();
            r[i][j] = if i == j { 1.0 } else { 0.0 } + s * kx[i][j] + (1.0 - c) * kk;
        }
    }
    r
}

impl Pose {
    pub fn new(rvec: [f64; 3], tvec_mm: [f64; 3], chart: &Chart) -> Self {
        Pose {
            rvec,
            tvec_mm,
            r: rodrigues(rvec),
            half: [chart.width_mm / 2.0, chart.height_mm / 2.0],
        }
    }

    /// The chart fills about 85% of the image width at frame 0's distance; each frame turns
    /// by up to ±4° (pitch, yaw), ±3° (roll) and shifts by a few percent, from the seed.
    pub fn for_frame(params: &SynthParams, index: usize, chart: &Chart) -> Self {
        let mut rng = Rng::new(params.seed ^ 0x5EED_C0DE, index as u64, u64::MAX);
        let mut sym = |a: f64| (rng.uniform() * 2.0 - 1.0) * a;
        let deg = std::f64::consts::PI / 180.0;
        let z = params.camera.intrinsics.fx * chart.width_mm / (0.85 * params.camera.width as f64);
        let rvec = [sym(4.0 * deg), sym(4.0 * deg), sym(3.0 * deg)];
        let t = [
            sym(0.02 * chart.width_mm),
            sym(0.02 * chart.height_mm),
            z * (1.0 + sym(0.03)),
        ];
        Pose::new(rvec, t, chart)
    }

    /// Chart point (mm) to the camera frame (mm).
    pub fn to_camera(&self, u: f64, v: f64) -> [f64; 3] {
        let l = [u - self.half[0], v - self.half[1], 0.0];
        [0, 1, 2].map(|i| {
            self.r[i][0] * l[0] + self.r[i][1] * l[1] + self.r[i][2] * l[2] + self.tvec_mm[i]
        })
    }

    /// Where the ray along `d` (camera frame) meets the chart plane, in chart mm.
    pub fn intersect(&self, d: [f64; 3]) -> Option<[f64; 2]> {
        let n = [self.r[0][2], self.r[1][2], self.r[2][2]];
        let t = self.tvec_mm;
        let nd = n[0] * d[0] + n[1] * d[1] + n[2] * d[2];
        if nd.abs() < 1e-12 {
            return None;
        }
        let s = (n[0] * t[0] + n[1] * t[1] + n[2] * t[2]) / nd;
        if s <= 0.0 {
            return None;
        }
        let p = [s * d[0] - t[0], s * d[1] - t[1], s * d[2] - t[2]];
        // R^T p: chart-local coordinates.
        let lu = self.r[0][0] * p[0] + self.r[1][0] * p[1] + self.r[2][0] * p[2];
        let lv = self.r[0][1] * p[0] + self.r[1][1] * p[1] + self.r[2][1] * p[2];
        Some([lu + self.half[0], lv + self.half[1]])
    }
}

#[derive(Serialize)]
struct Truth {
    scene: TruthScene,
    sensor: TruthSensor,
    #[serde(skip_serializing_if = "Option::is_none")]
    board: Option<TruthBoard>,
    patches: Vec<TruthPatch>,
    frames: Vec<TruthFrame>,
}
#[derive(Serialize)]
struct TruthScene {
    kind: String,
    chart_width_mm: f64,
    chart_height_mm: f64,
    note: String,
}
#[derive(Serialize)]
struct TruthSensor {
    width: u32,
    height: u32,
    pattern: String,
    bits: u8,
    black_level: u16,
    white_level: u16,
    illuminant: String,
    illuminant_exif: u16,
    color_matrix_1: Vec<f64>,
    as_shot_neutral: Vec<f64>,
    gain_dn_per_electron: f64,
    read_noise_dn: f64,
    exposure: f64,
    supersample: usize,
    seed: u64,
}
#[derive(Serialize)]
struct TruthBoard {
    inner_cols: usize,
    inner_rows: usize,
    square_mm: f64,
    origin_mm: [f64; 2],
}
#[derive(Serialize)]
struct TruthPatch {
    index: usize,
    name: String,
    srgb: [u8; 3],
    center_mm: [f64; 2],
    size_mm: f64,
}
#[derive(Serialize)]
struct TruthFrame {
    index: usize,
    ideal: String,
    rvec: [f64; 3],
    tvec_mm: [f64; 3],
    corners_px: Vec<[f64; 2]>,
    patch_centers_px: Vec<[f64; 2]>,
}

fn project(p: &SynthParams, pose: &Pose, uv: [f64; 2]) -> [f64; 2] {
    let c = pose.to_camera(uv[0], uv[1]);
    p.camera.project(c).unwrap_or([f64::NAN; 2])
}

pub fn write_truth(path: &Path, p: &SynthParams, chart: &Chart, poses: &[Pose]) -> Result<()> {
    let (code, white) = super::illuminant(&p.illuminant)
        .ok_or_else(|| Error::config("illuminant", p.illuminant.clone()))?;
    let sc = super::color::SensorColor::new(white, p.exposure);
    let patches: Vec<TruthPatch> = match &chart.checker {
        Some(c) => CHECKER
            .iter()
            .enumerate()
            .map(|(i, (name, srgb))| TruthPatch {
                index: i,
                name: name.to_string(),
                srgb: *srgb,
                center_mm: c.patch_center(i),
                size_mm: c.patch_mm,
            })
            .collect(),
        None => Vec::new(),
    };
    let frames = poses
        .iter()
        .enumerate()
        .map(|(i, pose)| TruthFrame {
            index: i,
            ideal: format!("ideal_{i:03}.png"),
            rvec: pose.rvec,
            tvec_mm: pose.tvec_mm,
            corners_px: chart
                .board
                .map(|b| {
                    b.corners()
                        .into_iter()
                        .map(|c| project(p, pose, c))
                        .collect()
                })
                .unwrap_or_default(),
            patch_centers_px: patches
                .iter()
                .map(|t| project(p, pose, t.center_mm))
                .collect(),
        })
        .collect();
    let truth = Truth {
        scene: TruthScene {
            kind: chart.kind.name().into(),
            chart_width_mm: chart.width_mm,
            chart_height_mm: chart.height_mm,
            note: format!(
                "ideal PNGs are sRGB(exposure * reflectance) with the sensor's distortion; a \
                 white surface reaches exposure {} of the black-to-white range; patch sRGB \
                 values: BabelColor ColorChecker averages; texture: Kodak kodim23; chessboard \
                 squares have linear reflectance {BLACK} / {WHITE} (sRGB {:.0} / {:.0})",
                p.exposure,
                srgb_encode(BLACK * p.exposure) * 255.0,
                srgb_encode(WHITE * p.exposure) * 255.0
            ),
        },
        sensor: TruthSensor {
            width: p.camera.width,
            height: p.camera.height,
            pattern: p.pattern.name().into(),
            bits: p.bits,
            black_level: p.black_level,
            white_level: p.white_level(),
            illuminant: p.illuminant.to_ascii_lowercase(),
            illuminant_exif: code,
            color_matrix_1: sc.color_matrix.iter().flatten().copied().collect(),
            as_shot_neutral: sc.as_shot_neutral.to_vec(),
            gain_dn_per_electron: p.gain,
            read_noise_dn: p.read_noise,
            exposure: p.exposure,
            supersample: p.supersample,
            seed: p.seed,
        },
        board: chart.board.map(|b| TruthBoard {
            inner_cols: b.inner[0],
            inner_rows: b.inner[1],
            square_mm: b.square_mm,
            origin_mm: b.origin_mm,
        }),
        patches,
        frames,
    };
    let text = toml::to_string(&truth)
        .map_err(|e| Error::format(path, format!("cannot serialise truth: {e}")))?;
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}
