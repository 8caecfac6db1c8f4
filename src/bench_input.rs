//! The benchmark's input, built to match the OpenCV peer (`shared/bench/opencv_isp.py`) so the
//! two time the same work: a 12-bit RGGB frame of smooth colour fields and blocks with 1% noise,
//! and a lens with k1 = -0.28, k2 = 0.07, fx = fy = 1000 at 1920 wide (scaled with the width),
//! principal point at the centre.

use crate::frame::{BayerPattern, ColorMatrix, RawFrame, RawMeta, SampleLayout};
use crate::geometry::{CameraInfo, CameraModel, Distortion, Intrinsics};

/// A synthetic 12-bit RGGB frame (deterministic).
pub fn bench_frame(w: usize, h: usize) -> RawFrame {
    let mut data = vec![0u16; w * h];
    let maxv = 4095.0f32;
    // Small deterministic noise (xorshift), the peer's 1% Gaussian in spirit.
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    for y in 0..h {
        for x in 0..w {
            let (xf, yf) = (x as f32, y as f32);
            let blocks = (((x / 96) + (y / 96)) % 2) as f32 * 0.15;
            let v = match (y & 1, x & 1) {
                (0, 0) => 0.45 + 0.30 * (xf / 97.0).sin() * (yf / 131.0).cos() + blocks,
                (1, 1) => 0.40 + 0.30 * (xf / 59.0 - yf / 211.0).cos() + 0.5 * blocks,
                _ => 0.50 + 0.30 * ((xf + yf) / 173.0).sin(),
            };
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let n = ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.035;
            data[y * w + x] = ((v * 0.8 + n) * maxv).clamp(0.0, maxv) as u16;
        }
    }
    let mut meta = RawMeta::new("pinhole bench", 12);
    meta.as_shot_neutral = Some([0.6, 1.0, 0.52]);
    // A plausible XYZ->camera matrix (the shape of a typical CMOS sensor's ColorMatrix under D65).
    meta.color_matrices = vec![ColorMatrix {
        illuminant: 21,
        xyz_to_camera: [
            [0.6722, -0.0635, -0.0963],
            [-0.4287, 1.2460, 0.2028],
            [-0.0908, 0.2162, 0.5668],
        ],
    }];
    RawFrame {
        width: w,
        height: h,
        layout: SampleLayout::Cfa(BayerPattern::Rggb),
        data,
        meta,
    }
}

/// The peer's lens for a `w` x `h` frame.
pub fn bench_calibration(w: usize, h: usize) -> CameraInfo {
    let f = 1000.0 * w as f64 / 1920.0;
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let model = CameraModel {
        width: w as u32,
        height: h as u32,
        intrinsics: Intrinsics {
            fx: f,
            fy: f,
            cx,
            cy,
            skew: 0.0,
        },
        distortion: Distortion::PlumbBob {
            k: [-0.28, 0.07, 0.0],
            p: [0.0, 0.0],
        },
    };
    CameraInfo::new("bench", model)
}
