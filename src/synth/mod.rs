//! Synthetic recordings with ground truth: a known planar chart seen through known optics
//! (pinhole + plumb_bob distortion) by a known sensor (colour matrix, illuminant, Bayer mosaic,
//! shot and read noise, black level, bit depth, clipping).
//!
//! Why: every ISP and geometry claim needs a reference. A synthetic capture gives the exact
//! camera model (camera_info.yaml), the exact scene (truth.toml: board corners and patch
//! colours per frame, in pixels) and the image an ideal ISP should produce (the noise-free
//! render, sRGB PNG, with the same distortion), so tests can measure rather than eyeball.
//!
//! Rendering: for each sensor pixel, `ss x ss` sub-pixel samples are back-projected
//! (undistorted, then intersected with the chart plane) and the chart's linear reflectance is
//! averaged — a box filter over the pixel footprint, i.e. anti-aliased. Rows are rendered
//! independently with per-row random streams, so output bytes are the same for any thread
//! count.

pub mod color;
pub mod prng;
pub mod scene;

use crate::frame::{BayerPattern, ColorMatrix, RawFrame, RawMeta, SampleLayout};
use crate::geometry::{CameraModel, Distortion, Intrinsics};
use crate::{Error, Result};
use color::{SensorColor, ILLUMINANTS};
use prng::Rng;
pub use scene::{Chart, Pose, SceneKind};

/// Everything that determines a synthetic recording.
#[derive(Clone, Debug)]
pub struct SynthParams {
    pub camera: CameraModel,
    pub pattern: BayerPattern,
    pub bits: u8,
    pub frames: usize,
    pub fps: f64,
    pub scene: SceneKind,
    /// Name from [`color::ILLUMINANTS`].
    pub illuminant: String,
    /// Conversion gain in DN per electron (higher = fewer electrons per DN = more shot noise).
    pub gain: f64,
    /// Read noise, DN RMS.
    pub read_noise: f64,
    pub black_level: u16,
    /// Fraction of the black-to-white range a white (reflectance 1) surface reaches.
    pub exposure: f64,
    /// Sub-samples per pixel side.
    pub supersample: usize,
    pub seed: u64,
    pub camera_name: String,
    /// Render threads (does not change the output).
    pub threads: usize,
}

impl SynthParams {
    /// Defaults for a `width x height` sensor: focal length 0.9 * width, a principal point
    /// slightly off centre, and moderate barrel distortion with a little tangential term.
    pub fn new(width: u32, height: u32) -> Self {
        let w = width as f64;
        let h = height as f64;
        SynthParams {
            camera: CameraModel {
                width,
                height,
                intrinsics: Intrinsics {
                    fx: 0.9 * w,
                    fy: 0.9 * w,
                    cx: w / 2.0 - 0.5 + 0.011 * w,
                    cy: h / 2.0 - 0.5 - 0.009 * h,
                    skew: 0.0,
                },
                distortion: Distortion::PlumbBob {
                    k: [-0.12, 0.035, 0.0],
                    p: [0.0006, -0.0004],
                },
            },
            pattern: BayerPattern::Rggb,
            bits: 12,
            frames: 3,
            fps: 30.0,
            scene: SceneKind::Mixed,
            illuminant: "d65".into(),
            gain: 1.0,
            read_noise: 2.0,
            black_level: 0,
            exposure: 0.85,
            supersample: 4,
            seed: 1,
            camera_name: "pinhole synth".into(),
            threads: 2,
        }
    }

    /// Black level when none is given: 64 at 12 bits (scaled with the bit depth), as many
    /// sensors use.
    pub fn default_black(bits: u8) -> u16 {
        (4u32 << bits.clamp(8, 16).saturating_sub(8)) as u16
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |k: &str, m: String| Err(Error::config(k, m));
        let (w, h) = (self.camera.width, self.camera.height);
        if w < 16 || h < 16 || w % 2 != 0 || h % 2 != 0 || (w as u64 * h as u64) > 50_000_000 {
            return bad(
                "size",
                format!("{w}x{h}: width and height must be even, at least 16, at most 50 MP"),
            );
        }
        if !(8..=16).contains(&self.bits) {
            return bad("bits", format!("{} is outside 8..=16", self.bits));
        }
        if self.frames == 0 || self.frames > 10_000 {
            return bad("frames", format!("{} must be in 1..=10000", self.frames));
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return bad("fps", format!("{} must be positive", self.fps));
        }
        if illuminant(&self.illuminant).is_none() {
            let names: Vec<&str> = ILLUMINANTS.iter().map(|i| i.0).collect();
            return bad(
                "illuminant",
                format!("`{}` is not one of {}", self.illuminant, names.join(", ")),
            );
        }
        if !(self.gain.is_finite() && self.gain > 0.0 && self.gain <= 1000.0) {
            return bad("gain", format!("{} must be in (0, 1000] DN/e-", self.gain));
        }
        if !(self.read_noise.is_finite() && (0.0..=1000.0).contains(&self.read_noise)) {
            return bad(
                "read-noise",
                format!("{} must be in [0, 1000] DN", self.read_noise),
            );
        }
        if self.black_level as u32 >= (1u32 << self.bits) / 2 {
            return bad(
                "black-level",
                format!(
                    "{} leaves too little range at {} bits",
                    self.black_level, self.bits
                ),
            );
        }
        if !(self.exposure.is_finite() && self.exposure > 0.0 && self.exposure <= 4.0) {
            return bad("exposure", format!("{} must be in (0, 4]", self.exposure));
        }
        if !(1..=16).contains(&self.supersample) {
            return bad(
                "supersample",
                format!("{} must be in 1..=16", self.supersample),
            );
        }
        Ok(())
    }

    pub fn white_level(&self) -> u16 {
        ((1u32 << self.bits) - 1) as u16
    }
}

pub fn illuminant(name: &str) -> Option<(u16, [f64; 3])> {
    ILLUMINANTS
        .iter()
        .find(|i| i.0.eq_ignore_ascii_case(name))
        .map(|i| (i.1, i.2))
}

/// One rendered frame: the RAW mosaic and the ideal (noise-free, developed) sRGB image.
pub struct Rendered {
    pub raw: RawFrame,
    pub ideal: crate::frame::Rgb8Frame,
    pub pose: Pose,
}

/// Renders frame `index` of a recording.
pub fn render(params: &SynthParams, chart: &Chart, index: usize) -> Result<Rendered> {
    params.validate()?;
    let (code, white) = illuminant(&params.illuminant).ok_or_else(|| {
        Error::config(
            "illuminant",
            format!("unknown illuminant {}", params.illuminant),
        )
    })?;
    let sensor = SensorColor::new(white, params.exposure);
    let pose = Pose::for_frame(params, index, chart);
    let (w, h) = (params.camera.width as usize, params.camera.height as usize);
    let mut raw = vec![0u16; w * h];
    let mut ideal = vec![0u8; w * h * 3];
    let threads = params.threads.clamp(1, 64);
    let band = h.div_ceil(threads);
    std::thread::scope(|s| {
        for (bi, (raw_band, ideal_band)) in raw
            .chunks_mut(band * w)
            .zip(ideal.chunks_mut(band * w * 3))
            .enumerate()
        {
            let sensor = &sensor;
            let pose = &pose;
            s.spawn(move || {
                let mut lin = vec![[0f64; 3]; w];
                for (r, (raw_row, ideal_row)) in raw_band
                    .chunks_mut(w)
                    .zip(ideal_band.chunks_mut(w * 3))
                    .enumerate()
                {
                    let y = bi * band + r;
                    render_row(params, chart, pose, y, &mut lin);
                    sense_row(params, sensor, index, y, &lin, raw_row, ideal_row);
                }
            });
        }
    });
    let mut meta = RawMeta::new(params.camera_name.clone(), params.bits);
    meta.black_level = [params.black_level as f32; 4];
    let n = sensor.as_shot_neutral;
    meta.as_shot_neutral = Some([n[0] as f32, n[1] as f32, n[2] as f32]);
    meta.color_matrices.push(ColorMatrix {
        illuminant: code,
        xyz_to_camera: sensor.color_matrix.map(|r| r.map(|v| v as f32)),
    });
    meta.gain = Some(params.gain as f32);
    meta.exposure_s = Some(1.0 / params.fps as f32 / 2.0);
    Ok(Rendered {
        raw: RawFrame {
            width: w,
            height: h,
            layout: SampleLayout::Cfa(params.pattern),
            data: raw,
            meta,
        },
        ideal: crate::frame::Rgb8Frame {
            width: w,
            height: h,
            data: ideal,
        },
        pose,
    })
}

/// Mean linear scene reflectance over each pixel of row `y`.
fn render_row(params: &SynthParams, chart: &Chart, pose: &Pose, y: usize, out: &mut [[f64; 3]]) {
    let k = &params.camera.intrinsics;
    let ss = params.supersample;
    let inv = 1.0 / (ss * ss) as f64;
    for (x, px) in out.iter_mut().enumerate() {
        let mut acc = [0.0; 3];
        for sy in 0..ss {
            let v = y as f64 - 0.5 + (sy as f64 + 0.5) / ss as f64;
            for sx in 0..ss {
                let u = x as f64 - 0.5 + (sx as f64 + 0.5) / ss as f64;
                let yd = (v - k.cy) / k.fy;
                let xd = (u - k.cx - k.skew * yd) / k.fx;
                // A ray the lens model cannot invert (beyond its valid radius) sees nothing of
                // the chart: it renders as the surround.
                let ray = params.camera.distortion.undistort(xd, yd).ok();
                let c = match ray.and_then(|[xn, yn]| pose.intersect([xn, yn, 1.0])) {
                    Some([cu, cv]) => chart.reflectance(cu, cv),
                    None => chart.surround,
                };
                for i in 0..3 {
                    acc[i] += c[i];
                }
            }
        }
        *px = acc.map(|a| a * inv);
    }
}

/// Sensor model for one row: colour, mosaic, shot and read noise, black level, clipping; and
/// the ideal developed image of the same pixels.
fn sense_row(
    params: &SynthParams,
    sensor: &SensorColor,
    frame: usize,
    y: usize,
    lin: &[[f64; 3]],
    raw: &mut [u16],
    ideal: &mut [u8],
) {
    let mut rng = Rng::new(params.seed, frame as u64, y as u64);
    let black = params.black_level as f64;
    let white = params.white_level() as f64;
    let range = white - black;
    for (x, c) in lin.iter().enumerate() {
        let ch = params.pattern.color_at(x, y);
        let m = &sensor.srgb_to_cam[ch];
        let signal = (m[0] * c[0] + m[1] * c[1] + m[2] * c[2]).max(0.0) * range;
        let electrons = rng.poisson(signal / params.gain);
        let dn = electrons * params.gain + params.read_noise * rng.normal() + black;
        raw[x] = dn.round().clamp(0.0, white) as u16;
        for i in 0..3 {
            let v = color::srgb_encode(c[i] * params.exposure);
            ideal[x * 3 + i] = (v * 255.0).round() as u8;
        }
    }
}

/// Writes a complete recording into `dir`: frame DNGs, `recording.toml`, `camera_info.yaml`,
/// `truth.toml` and the ideal `ideal_NNN.png` per frame.
pub fn write_recording(dir: &std::path::Path, params: &SynthParams) -> Result<()> {
    params.validate()?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let chart = Chart::new(params.scene)?;
    let mut frames = Vec::new();
    let mut poses = Vec::new();
    for i in 0..params.frames {
        let r = render(params, &chart, i)?;
        let name = format!("frame_{i:03}.dng");
        crate::raw::write_dng(
            &dir.join(&name),
            &r.raw,
            &crate::raw::DngWriteOptions::default(),
        )?;
        let png = dir.join(format!("ideal_{i:03}.png"));
        r.ideal
            .to_image()
            .save_with_format(&png, image::ImageFormat::Png)
            .map_err(|e| Error::format(&png, format!("cannot write PNG: {e}")))?;
        let ts = (i as f64 * 1e9 / params.fps).round() as u64;
        frames.push((name, ts));
        poses.push(r.pose);
    }
    crate::geometry::CameraInfo::new(params.camera_name.replace(" ", "_"), params.camera)
        .save_ros_yaml(&dir.join("camera_info.yaml"))?;
    scene::write_truth(&dir.join("truth.toml"), params, &chart, &poses)?;
    crate::recording::Recording::write_index(
        dir,
        &params.camera_name,
        &frames,
        Some("camera_info.yaml"),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_free_white_hits_exposure_and_render_is_deterministic() {
        let mut p = SynthParams::new(64, 48);
        p.read_noise = 0.0;
        p.gain = 1e-3; // ~no shot noise
        p.supersample = 2;
        p.black_level = 16;
        p.scene = SceneKind::Checker;
        let chart = Chart::new(p.scene).unwrap();
        let a = render(&p, &chart, 0).unwrap();
        let b = render(&p, &chart, 0).unwrap();
        assert_eq!(a.raw.data, b.raw.data);
        assert_eq!(a.ideal.data, b.ideal.data);
        let c = render(&p, &chart, 1).unwrap();
        assert_ne!(a.raw.data, c.raw.data, "frames must differ (pose moves)");
        // A surface of reflectance 1 would give neutral * exposure; every sample stays below.
        let max = *a.raw.data.iter().max().unwrap() as f64;
        assert!(max <= 16.0 + 0.85 * (4095.0 - 16.0) + 1.0);
        assert!(a.raw.data.iter().all(|&v| v >= 16));
    }
}
