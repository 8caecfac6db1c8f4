//! `pinhole record`: a camera's RAW frames to a recording that `replay` and `develop` read
//! (one DNG per frame, `recording.toml` with driver timestamps and sequences). The writer runs
//! on its own thread behind a bounded queue, so a slow disk drops frames (counted) instead of
//! stalling the camera; a full disk stops the recording with every finished frame intact.
//!
//! Each DNG carries the white balance the ISP would apply to the frame, so a raw developer
//! shows it as `run` would: the config's manual gains, or its estimator (grey-world and the
//! like) run on each frame with the live pipeline's smoothing; for `as-shot` and `none` no
//! balance is in force (AsShotNeutral 1, 1, 1). What the recorder fell back to (no sensor
//! colour matrix, no white balance) is printed at the end.

use std::path::PathBuf;

use anyhow::Result;

#[derive(clap::Args)]
pub struct Args {
    /// The capture node (`/dev/videoN`); or use --id, or --config.
    #[arg(long)]
    pub device: Option<PathBuf>,
    /// The camera's stable id (`pinhole cameras --devices`).
    #[arg(long)]
    pub id: Option<String>,
    /// Pixel format fourcc (RG10, pRAA, BA81, ...); default: the camera's best RAW format.
    #[arg(long)]
    pub format: Option<String>,
    /// Frame size WIDTHxHEIGHT.
    #[arg(long)]
    pub size: Option<String>,
    /// Frames per second.
    #[arg(long)]
    pub fps: Option<f64>,
    /// A config whose [source.v4l2] names the camera (flags override it); its calibration, if
    /// any, goes into the recording.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Frames to record (with --mcap: per camera; without it, until SIGINT/SIGTERM).
    #[arg(long)]
    pub frames: Option<u64>,
    /// The recording directory (created; must be empty if it exists).
    #[arg(short = 'o', long = "out")]
    pub out: Option<PathBuf>,
    /// Write developed frames to this MCAP file instead (Foxglove schemas; see README "Record
    /// MCAP"): from the camera (--device/--id), a recording (--recording) or a running
    /// daemon's cameras (--camera).
    #[arg(long, value_name = "FILE")]
    pub mcap: Option<PathBuf>,
    /// With --mcap: develop this recording's frames (as fast as the ISP runs).
    #[arg(long, value_name = "DIR")]
    pub recording: Option<PathBuf>,
    /// With --mcap: a running daemon's camera, as a subscriber; repeat for several cameras.
    #[arg(long = "camera", value_name = "NAME")]
    pub cameras: Vec<String>,
    /// With --camera: the daemon's stream to record: raw (RawImage), jpeg or png
    /// (CompressedImage) or h264 (CompressedVideo).
    #[arg(long, value_name = "STREAM", default_value = "raw")]
    pub stream: String,
    /// With --camera: give up on a camera that sends nothing for this many seconds.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
}

pub fn run(a: Args) -> Result<()> {
    if a.mcap.is_some() {
        return super::record_mcap::run(&a);
    }
    record_dng(a)
}

/// The camera `a` names (flags over `--config`), checked.
#[cfg(feature = "v4l2")]
pub fn camera_config(a: &Args) -> Result<pinhole::config::Config> {
    use pinhole::config::Config;
    let mut cfg = match &a.config {
        Some(p) => Config::load(p)?,
        None => Config::default(),
    };
    let mut v = cfg.source.v4l2.clone().unwrap_or_default();
    if let Some(d) = &a.device {
        v.device = Some(d.clone());
        v.id = None;
    }
    if a.id.is_some() {
        v.id = a.id.clone();
    }
    if a.format.is_some() {
        v.format = a.format.clone();
    }
    if a.size.is_some() {
        v.size = a.size.clone();
    }
    if a.fps.is_some() {
        v.fps = a.fps;
    }
    let mut check = Config::default();
    check.source.v4l2 = Some(v.clone());
    check.validate()?;
    cfg.source.v4l2 = Some(v);
    cfg.source.path = None;
    Ok(cfg)
}

#[cfg(not(feature = "v4l2"))]
fn record_dng(_a: Args) -> Result<()> {
    anyhow::bail!(
        "this pinhole was built without V4L2 support: rebuild with `--features v4l2` \
         (needs libclang: apt-get install libclang-dev)"
    )
}

#[cfg(feature = "v4l2")]
fn record_dng(a: Args) -> Result<()> {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    use std::time::Instant;

    use anyhow::Context;
    use pinhole::config::WhiteBalance;
    use pinhole::isp::wb_smoothing::GainSmoother;
    use pinhole::isp::white_balance;
    use pinhole::recording::{FrameStamp, Pushed, Recorder, RecorderOptions};
    use pinhole::sources::buffer::StreamFormat;
    use pinhole::sources::v4l2::V4l2Source;
    use pinhole::sources::{FrameSource, Pixels, SourceFrame};

    let (Some(frames), Some(out)) = (a.frames, a.out.clone()) else {
        anyhow::bail!("give --frames N and --out DIR (or --mcap FILE)");
    };
    let cfg = camera_config(&a)?;
    let Some(v) = cfg.source.v4l2.clone() else {
        anyhow::bail!("no camera configured");
    };
    if frames == 0 {
        anyhow::bail!("--frames must be at least 1");
    }
    let camera = cfg.publish.camera.clone();
    let say: Arc<dyn Fn(&str) + Send + Sync> = Arc::new(|line: &str| eprintln!("pinhole: {line}"));
    let source = V4l2Source::open(&v, &camera, say)?;
    let StreamFormat::Raw {
        width,
        height,
        meta,
        ..
    } = source.stream_format()
    else {
        anyhow::bail!(
            "`{}` is a developed format; `pinhole record` keeps RAW sensor data (pick a Bayer or \
             mono format with --format, see `pinhole cameras --devices`)",
            pinhole::sources::fourcc::name(source.fourcc()).trim_end()
        );
    };
    let (path, id) = source
        .node()
        .map(|(p, i)| (p.display().to_string(), i.to_string()))
        .unwrap_or_default();
    let fps = (source.frame_interval_s() > 0.0).then(|| 1.0 / source.frame_interval_s());
    let calibration = pinhole::app::calibration_path(&cfg, None).map(|p| p.to_owned());
    let mut recorder = Recorder::create(
        &out,
        RecorderOptions {
            camera: camera.clone(),
            source: Some(format!("{path} ({id})")),
            format: Some(
                pinhole::sources::fourcc::name(source.fourcc())
                    .trim_end()
                    .to_string(),
            ),
            fps,
            calibration,
            frame_size: Some((*width, *height)),
            wb_gains: match cfg.isp.white_balance {
                WhiteBalance::Manual(g) => Some(g),
                _ => None,
            },
            // A media-controller sensor: its name, and the sensor table's colour matrix.
            sensor: source.sensor().map(str::to_string),
            color_matrix: meta.color_matrices.first().map(|m| {
                let x = m.xyz_to_camera;
                [
                    x[0][0], x[0][1], x[0][2], x[1][0], x[1][1], x[1][2], x[2][0], x[2][1], x[2][2],
                ]
            }),
            illuminant: meta
                .color_matrices
                .first()
                .map_or(RecorderOptions::default().illuminant, |m| m.illuminant),
            black_level: meta
                .black_level
                .iter()
                .any(|&b| b > 0.0)
                .then_some(meta.black_level),
            // Half a second of slack at 30 fps: a disk's fsync stalls are absorbed, not dropped.
            buffers: 16,
            ..RecorderOptions::default()
        },
    )?;
    eprintln!(
        "pinhole: recording {} frames of {} {width}x{height}{} from {path} to {}",
        frames,
        pinhole::sources::fourcc::name(source.fourcc()).trim_end(),
        fps.map_or(String::new(), |f| format!(" at {f:.2} fps")),
        out.display()
    );
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing signal handlers")?;
    }
    // Estimated balance, per frame, smoothed as the live pipeline smooths it.
    let estimated = matches!(
        cfg.isp.white_balance,
        WhiteBalance::GreyWorld | WhiteBalance::ShadesOfGrey | WhiteBalance::GreyEdge
    );
    let mut smoother = GainSmoother::new(8.0, 0.0)?;
    let mut source = source.with_limit(Some(frames));
    let status = source.status();
    let started = Instant::now();
    let mut failure = None;
    let mut bad = 0u64;
    while let Some(item) = source.next_frame(&stop) {
        let c = match item {
            SourceFrame::Frame(c) => c,
            SourceFrame::Bad(e) => {
                bad += 1;
                if bad == 1 {
                    eprintln!("pinhole: skipped: {e}");
                }
                continue;
            }
        };
        let Pixels::Buffer(b) = &c.pixels else {
            continue;
        };
        let Some(image) = b.raw_image() else { continue };
        let stamp = FrameStamp {
            timestamp_ns: c.monotonic_ns.unwrap_or_else(pinhole::share::monotonic_ns),
            sequence: c.driver_sequence.unwrap_or(0),
            exposure_s: c.exposure_s,
            gain: c.gain,
            wb_gains: estimated
                .then(|| white_balance::gains(&cfg.isp.white_balance, &image).ok())
                .flatten()
                .map(|g| smoother.update(g)),
            wall_ns: None,
        };
        match recorder.push(&image, stamp) {
            Ok(Pushed::Queued) | Ok(Pushed::Dropped) => {}
            Err(e) if matches!(e, pinhole::Error::Io { .. }) => {
                failure = Some(e.to_string());
                break;
            }
            Err(e) => eprintln!("pinhole: frame not recorded: {e}"),
        }
        if stop.load(Ordering::Relaxed) {
            break;
        }
    }
    let report = recorder.finish()?;
    let secs = started.elapsed().as_secs_f64();
    let driver_dropped = status.map_or(0, |s| s.driver_dropped.load(Ordering::Relaxed));
    println!(
        "{}: {} frames written ({:.1} MB) in {secs:.2} s ({:.1} fps); {} dropped by the writer's \
         queue, {driver_dropped} dropped by the driver, {bad} bad",
        report.dir.display(),
        report.frames_written,
        report.bytes_written as f64 / 1e6,
        report.frames_written as f64 / secs.max(1e-9),
        report.frames_dropped,
    );
    for note in &report.notes {
        println!("note: {note}");
    }
    if let Some(e) = report.error.or(failure) {
        // The writer's error already says how many frames are complete.
        anyhow::bail!(
            "{e}; `pinhole replay {}` reads every one of them (free space or record elsewhere \
             to go on)",
            report.dir.display()
        );
    }
    Ok(())
}
