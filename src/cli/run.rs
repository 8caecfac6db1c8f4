//! `pinhole run`: the daemon. Runs the configured pipeline and publishes every frame and the
//! camera model over iceoryx2 until SIGINT or SIGTERM, then stops cleanly: queued frames are
//! finished, services are removed.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};

use pinhole::config::Config;
use pinhole::graph::pipeline::{self, GraphOptions};
use pinhole::isp::plan::IspPlan;
use pinhole::share::{CameraInfoMsg, PublishOptions, Publisher};

#[derive(clap::Args)]
pub struct Args {
    /// TOML config; `config/pinhole.toml` replays a bundled recording in a loop.
    #[arg(long, default_value = "config/pinhole.toml")]
    pub config: PathBuf,
    /// Override `publish.camera`.
    #[arg(long)]
    pub camera: Option<String>,
    /// Stop after this many frames (default: until stopped).
    #[arg(long)]
    pub frames: Option<u64>,
}

pub fn run(a: Args) -> Result<()> {
    let mut cfg = Config::load(&a.config)?;
    if let Some(c) = &a.camera {
        cfg.publish.camera = c.clone();
        cfg.publish.enabled = true;
    }
    cfg.validate()?;
    if !cfg.publish.enabled {
        anyhow::bail!(
            "{}: publish.enabled is false; `pinhole run` publishes, use `pinhole replay` to \
             develop without publishing",
            a.config.display()
        );
    }
    let path = cfg.source.path.clone().with_context(|| {
        format!(
            "{}: source.path is not set; name a recording to replay",
            a.config.display()
        )
    })?;
    let (source, plan, _) = pinhole::app::prepare_replay(&cfg, &path, a.frames)?;
    for n in &plan.notes {
        eprintln!("pinhole: note: {n}");
    }

    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing the SIGINT/SIGTERM handler")?;
    }

    let camera = cfg.publish.camera.clone();
    let (w, h) = plan.output_size();
    let opts = PublishOptions {
        max_frame_bytes: plan.output_len(),
        history: cfg.publish.history,
        ..PublishOptions::default()
    };
    let info_msg = camera_info_msg(&plan, w, h);
    let cam = camera.clone();
    let sink: pipeline::SinkFactory = Box::new(move || {
        let p = Publisher::new(&cam, &opts)?;
        p.publish_camera_info(&info_msg)?;
        eprintln!(
            "pinhole: publishing pinhole/{cam}/frames ({w}x{h} RGB8), shared memory budget {:.1} MiB",
            p.shm_budget_bytes() as f64 / (1 << 20) as f64
        );
        Ok(Box::new(p))
    });
    let report = pipeline::run(
        plan,
        Box::new(source),
        sink,
        &GraphOptions {
            queue_depth: cfg.graph.queue_depth,
            on_bad_frame: cfg.source.on_bad_frame,
        },
        Arc::clone(&stop),
    )?;
    super::replay::print_report(&camera, &report);
    for w in &report.warnings {
        eprintln!("pinhole: skipped: {w}");
    }
    if let Some(e) = &report.error {
        anyhow::bail!("stopped: {e}");
    }
    if stop.load(Ordering::Relaxed) {
        eprintln!("pinhole: stopped by signal");
    }
    Ok(())
}

/// The ROS CameraInfo that goes with the published pixels, with ROS's meaning: K and D are the
/// calibrated (distorted) camera, R the rectification rotation, P the camera matrix of the
/// rectified image — the one that holds for the pixels we publish (the frame header repeats it).
/// Without a calibration the frames are not rectified and K, P are zero (ROS's "uncalibrated").
fn camera_info_msg(plan: &IspPlan, w: usize, h: usize) -> CameraInfoMsg {
    match &plan.rectification {
        Some(r) => {
            let m = &r.camera_info.model;
            let k = m.intrinsics.matrix();
            let n = r.new_intrinsics;
            let rr = r.camera_info.rectification;
            CameraInfoMsg {
                width: w as u32,
                height: h as u32,
                distortion_model: m.distortion.ros_name().into(),
                d: m.distortion.coefficients(),
                k: [
                    k[0][0], k[0][1], k[0][2], k[1][0], k[1][1], k[1][2], k[2][0], k[2][1], k[2][2],
                ],
                r: [
                    rr[0][0], rr[0][1], rr[0][2], rr[1][0], rr[1][1], rr[1][2], rr[2][0], rr[2][1],
                    rr[2][2],
                ],
                p: [
                    n.fx, n.skew, n.cx, 0.0, 0.0, n.fy, n.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
                ],
                calibration_id: r.calibration_id,
            }
        }
        None => CameraInfoMsg {
            width: w as u32,
            height: h as u32,
            distortion_model: String::new(),
            d: Vec::new(),
            k: [0.0; 9],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [0.0; 12],
            calibration_id: 0,
        },
    }
}
