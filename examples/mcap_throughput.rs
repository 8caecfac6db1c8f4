//! MCAP write throughput at 1080p: the bundled 1080p recording's frames, developed once, written
//! FRAMES times as `foxglove.RawImage` through `pinhole::mcap_file` (zstd chunks, index), the
//! path `pinhole record --mcap` takes once the ISP has made a frame. No thresholds: it prints
//! frames/s and MB/s (of RGB8 in, and of file out).
//!
//! `cargo run --example mcap_throughput -- FILE [FRAMES]` (FILE must not exist; removed after)
use std::path::{Path, PathBuf};
use std::time::Instant;

use pinhole::config::Config;
use pinhole::mcap_file::{ImageKind, ImageStamp, McapFile};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = PathBuf::from(args.next().ok_or("usage: mcap_throughput FILE [FRAMES]")?);
    let n: u64 = args.next().map(|a| a.parse()).transpose()?.unwrap_or(60);
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/synth-1080p-bggr10");
    let mut cfg = Config::default();
    cfg.isp.undistort.calibration = Some(dir.join("camera_info.yaml"));
    let frames: Vec<_> = (0..2)
        .map(|i| pinhole::app::develop_file(&cfg, &dir.join(format!("frame_{i:03}.dng")), 2))
        .collect::<Result<_, _>>()?;
    let file = McapFile::create(&path)?;
    let mut cam = file.camera("bench", ImageKind::Raw);
    let t = Instant::now();
    for i in 0..n {
        let f = &frames[(i % 2) as usize];
        let stamp = ImageStamp {
            log_time_ns: i * 33_333_333,
            width: f.width as u32,
            height: f.height as u32,
            calibration_id: 0,
        };
        cam.write_raw(&file, stamp, &f.data)?;
    }
    let summary = file.finish()?;
    let s = t.elapsed().as_secs_f64();
    let rgb = n as f64 * frames[0].data.len() as f64;
    println!(
        "{n} frames of {}x{} in {s:.2} s: {:.1} frames/s, {:.1} MB/s RGB in, {:.1} MB/s file out \
         ({:.2}x smaller)",
        frames[0].width,
        frames[0].height,
        n as f64 / s,
        rgb / s / 1e6,
        summary.bytes as f64 / s / 1e6,
        rgb / summary.bytes as f64
    );
    std::fs::remove_file(&path)?;
    Ok(())
}
