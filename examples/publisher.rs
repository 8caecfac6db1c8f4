//! A minimal publisher of synthetic frames, for trying subscribers without a camera or a
//! recording: `cargo run --example publisher -- [CAMERA] [WIDTH] [HEIGHT] [FPS] [FRAMES]`.
//! Each frame is a gradient that scrolls by one pixel per frame, written straight into the
//! loaned shared-memory sample row by row, as the ISP's last stage does.
use std::time::{Duration, Instant};

use pinhole::share::{
    monotonic_ns, wall_ns, CameraInfoMsg, FrameHeader, PublishOptions, Publisher,
};

fn arg<T: std::str::FromStr>(n: usize, default: T) -> Result<T, String> {
    match std::env::args().nth(n) {
        None => Ok(default),
        Some(s) => s
            .parse()
            .map_err(|_| format!("argument {n}: cannot parse `{s}`")),
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let camera: String = arg(1, "cam0".to_string())?;
    let width: u32 = arg(2, 1920)?;
    let height: u32 = arg(3, 1080)?;
    let fps: f64 = arg(4, 30.0)?;
    let frames: u64 = arg(5, u64::MAX)?;
    if !(fps > 0.0 && fps <= 10_000.0) || width == 0 || height == 0 {
        return Err("need WIDTH, HEIGHT > 0 and FPS in (0, 10000]".into());
    }
    let opts = PublishOptions::for_frame(width as usize, height as usize);
    let mut publisher = Publisher::new(&camera, &opts)?;
    let (fx, cx, cy) = (width as f64 * 0.8, width as f64 / 2.0, height as f64 / 2.0);
    publisher.publish_camera_info(&CameraInfoMsg {
        width,
        height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [fx, 0.0, cx, 0.0, fx, cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [fx, 0.0, cx, 0.0, 0.0, fx, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        calibration_id: 1,
    })?;
    println!(
        "publishing `{camera}` {width}x{height} at {fps} fps; shared-memory budget {:.1} MiB",
        publisher.shm_budget_bytes() as f64 / (1 << 20) as f64
    );
    let period = Duration::from_secs_f64(1.0 / fps);
    let stride = width as usize * 3;
    let start = Instant::now();
    for seq in 0..frames {
        let capture_monotonic_ns = monotonic_ns();
        let capture_wall_ns = wall_ns();
        let buf = publisher.loan_frame(stride * height as usize)?;
        for (y, row) in buf.chunks_exact_mut(stride).enumerate() {
            for (x, px) in row.chunks_exact_mut(3).enumerate() {
                let v = (x as u64 + seq) as u8;
                px.copy_from_slice(&[v, (y as u64 + seq) as u8, v ^ y as u8]);
            }
        }
        publisher.commit_frame(FrameHeader {
            sequence: seq,
            capture_monotonic_ns,
            capture_wall_ns,
            width,
            height,
            stride: stride as u32,
            intrinsics: [fx, fx, cx, cy],
            calibration_id: 1,
            ..FrameHeader::default()
        })?;
        if let Some(wait) =
            (start + period.mul_f64((seq + 1) as f64)).checked_duration_since(Instant::now())
        {
            std::thread::sleep(wait);
        }
    }
    Ok(())
}
