//! The reference reader for the language bindings' tests: receives N frames of a camera with
//! the Rust subscriber library and writes each one's pixels as `DIR/<sequence>.rgb` (packed
//! rows, exactly the shared bytes) and its camera model as `DIR/camera_info.txt`, one
//! `key value...` line per field, so a Python, C or C++ reader of the same daemon can compare
//! what it got byte for byte. It also prints `FRAME <sequence> <capture_monotonic_ns>` per frame
//! and appends `<sequence> <capture_wall_ns>` to `DIR/stamps.txt` (the wall clock is what
//! readers over the network, such as the ROS 2 test, match frames by).
//!
//! `cargo run --example dump_frames -- CAMERA COUNT DIR`
use std::fmt::Write as _;
use std::io::Write as _;
use std::time::Duration;

use pinhole::share::{SubscribeOptions, Subscriber};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: dump_frames CAMERA COUNT DIR";
    let camera = args.next().ok_or(usage)?;
    let count: u64 = args.next().ok_or(usage)?.parse()?;
    let dir = std::path::PathBuf::from(args.next().ok_or(usage)?);
    std::fs::create_dir_all(&dir)?;

    let mut sub = Subscriber::connect_with(&camera, SubscribeOptions { reconnect: true })?;
    if let Some(info) = sub.wait_camera_info(Duration::from_secs(5))? {
        let list = |v: &[f64]| {
            v.iter().fold(String::new(), |mut s, x| {
                let _ = write!(s, " {x:?}");
                s
            })
        };
        let text = format!(
            "width {}\nheight {}\ndistortion_model {}\ncalibration_id {}\nK{}\nD{}\nR{}\nP{}\n",
            info.width,
            info.height,
            info.distortion_model,
            info.calibration_id,
            list(&info.k),
            list(&info.d),
            list(&info.r),
            list(&info.p),
        );
        std::fs::write(dir.join("camera_info.txt"), text)?;
    }
    let mut stamps = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.join("stamps.txt"))?;
    let mut out = std::io::stdout().lock();
    let mut got = 0;
    while got < count {
        let frame = match sub.next_frame(Duration::from_secs(10)) {
            Ok(Some(f)) => f,
            Ok(None) => return Err(format!("no frame for 10 s after {got}").into()),
            Err(pinhole::Error::DaemonGone { .. }) => continue,
            Err(e) => return Err(e.into()),
        };
        let h = *frame.header();
        std::fs::write(dir.join(format!("{}.rgb", h.sequence)), frame.pixels())?;
        writeln!(stamps, "{} {}", h.sequence, h.capture_wall_ns)?;
        writeln!(out, "FRAME {} {}", h.sequence, h.capture_monotonic_ns)?;
        out.flush()?;
        got += 1;
    }
    Ok(())
}
