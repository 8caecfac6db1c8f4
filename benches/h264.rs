//! H.264 encode rate on this machine's CPU: developed frames of the bundled 1080p and 720p
//! recordings (rectified, as the daemon publishes them) through the RGB→I420 conversion and
//! openh264, at each complexity, alone (the ISP beside it is
//! `tools/h264/realtime.sh`). No thresholds: it prints what it measured.
//!
//! `cargo bench --features h264 --bench h264 [-- FRAMES]`

use std::path::Path;
use std::time::Instant;

use pinhole::config::{Config, H264Complexity};
use pinhole::share::h264::{rgb_to_i420, H264Encoder, H264Options};

fn frames(recording: &str) -> (u32, u32, Vec<Vec<u8>>) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("recordings")
        .join(recording);
    let mut cfg = Config::default();
    cfg.isp.undistort.calibration = Some(dir.join("camera_info.yaml"));
    let mut out = Vec::new();
    let (mut w, mut h) = (0, 0);
    for i in 0.. {
        let path = dir.join(format!("frame_{i:03}.dng"));
        if !path.exists() {
            break;
        }
        let f = pinhole::app::develop_file(&cfg, &path, 2).expect("developing a frame");
        (w, h) = (f.width as u32, f.height as u32);
        out.push(f.data);
    }
    (w, h, out)
}

fn main() {
    let n: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(90);
    for recording in ["synth-1080p-bggr10", "synth-720p-rggb12"] {
        let (w, h, frames) = frames(recording);
        let (mut y, mut u, mut v) = (
            vec![0; (w * h) as usize],
            vec![0; (w * h / 4) as usize],
            vec![0; (w * h / 4) as usize],
        );
        let t = Instant::now();
        for i in 0..n {
            rgb_to_i420(
                &frames[i % frames.len()],
                w as usize,
                h as usize,
                &mut y,
                &mut u,
                &mut v,
            );
        }
        let convert_ms = t.elapsed().as_secs_f64() * 1e3 / n as f64;
        println!("{w}x{h}: RGB→I420 {convert_ms:.2} ms/frame");
        for complexity in [H264Complexity::Low, H264Complexity::Medium] {
            {
                let opts = H264Options {
                    keyframe_interval: 30,
                    bitrate_kbps: if h >= 1080 { 8000 } else { 4000 },
                    frame_rate: 30.0,
                    complexity,
                };
                let mut enc = H264Encoder::new(w, h, &opts).expect("encoder");
                let mut au = Vec::new();
                let mut bytes = 0usize;
                let t = Instant::now();
                for i in 0..n {
                    enc.encode(&frames[i % frames.len()], i % 30 == 0, &mut au)
                        .expect("encoding");
                    bytes += au.len();
                }
                let s = t.elapsed().as_secs_f64();
                println!(
                    "{w}x{h}: {complexity:?}: {:.1} fps ({:.1} ms/frame), \
                     {:.0} kbit/s at 30 fps",
                    n as f64 / s,
                    s * 1e3 / n as f64,
                    bytes as f64 * 8.0 / n as f64 * 30.0 / 1e3
                );
            }
        }
    }
}
