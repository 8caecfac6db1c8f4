//! `pinhole run`: the daemon. Runs the configured pipeline and publishes every frame and the
//! camera model over iceoryx2 until SIGINT or SIGTERM, then stops cleanly: queued frames are
//! finished, services are removed. The calibration file is followed while running
//! (`graph::recalibrate`): a changed calibration is rectified with from the next frame and its
//! camera_info republished; SIGHUP makes it look at once.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};

use pinhole::config::Config;
use pinhole::config::Encoding;
use pinhole::graph::pipeline::{self, GraphOptions, RectificationSlot};
use pinhole::graph::recalibrate::{CalibrationWatch, POLL_INTERVAL};
use pinhole::share::encoded::{spawn_encoder, EncoderOptions};
use pinhole::share::{CameraInfoMsg, Codec, PublishOptions, Publisher};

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

/// Applies a re-read config to the running source (a camera's controls); says what it did.
type Reload = Box<dyn Fn(&Config) -> String + Send>;

type Opened = (
    Arc<pinhole::isp::plan::IspPlan>,
    Box<dyn pinhole::sources::FrameSource>,
    Option<PathBuf>,
    Option<Reload>,
);

/// The configured source (a camera, or a recording to replay) and the plan for its frames.
fn open_source(cfg: &Config, a: &Args) -> Result<Opened> {
    if cfg.source.v4l2.is_some() {
        return open_camera(cfg, a);
    }
    let path = cfg.source.path.clone().with_context(|| {
        format!(
            "{}: source.path is not set; name a recording to replay or configure [source.v4l2]",
            a.config.display()
        )
    })?;
    let prepared = pinhole::app::prepare_replay(cfg, &path, a.frames)?;
    Ok((
        prepared.plan,
        Box::new(prepared.source),
        prepared.calibration,
        None,
    ))
}

#[cfg(feature = "v4l2")]
fn open_camera(cfg: &Config, a: &Args) -> Result<Opened> {
    let camera = cfg.publish.camera.clone();
    let say: Arc<dyn Fn(&str) + Send + Sync> =
        Arc::new(move |line: &str| eprintln!("pinhole: {camera}: {line}"));
    let prepared = pinhole::app::prepare_camera(cfg, &cfg.publish.camera, say)?;
    if let Some((path, id)) = prepared.source.node() {
        eprintln!(
            "pinhole: camera {} ({id}): {} {}x{} at {:.2} fps",
            path.display(),
            pinhole::sources::fourcc::name(prepared.source.fourcc()).trim_end(),
            prepared.plan.width,
            prepared.plan.height,
            if prepared.source.frame_interval_s() > 0.0 {
                1.0 / prepared.source.frame_interval_s()
            } else {
                0.0
            }
        );
    }
    let source = prepared.source.with_limit(a.frames);
    let mailbox = source.controls();
    let reload: Reload = Box::new(move |cfg: &Config| match &cfg.source.v4l2 {
        Some(v) => {
            mailbox.send(
                v.controls
                    .iter()
                    .map(|(k, v)| (k.clone(), v.clone()))
                    .collect(),
            );
            format!(
                "reload: {} camera control(s) applied between two frames",
                v.controls.len()
            )
        }
        None => {
            "reload: the config no longer names a camera; restart to change the source".to_string()
        }
    });
    Ok((
        prepared.plan,
        Box::new(source),
        prepared.calibration,
        Some(reload),
    ))
}

#[cfg(not(feature = "v4l2"))]
fn open_camera(_cfg: &Config, a: &Args) -> Result<Opened> {
    anyhow::bail!(
        "{}: [source.v4l2] needs a pinhole built with `--features v4l2` (libclang at build \
         time: apt-get install libclang-dev)",
        a.config.display()
    )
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
    let (plan, source, calibration, reload) = open_source(&cfg, &a)?;
    for n in &plan.notes {
        eprintln!("pinhole: note: {n}");
    }

    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing the SIGINT/SIGTERM handler")?;
    }
    let hup = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGHUP, Arc::clone(&hup))
        .context("installing the SIGHUP handler")?;
    // SIGHUP also re-reads the config for the camera's controls (applied without restarting
    // the stream); a config that does not load is refused and the running one kept.
    let hup_controls = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGHUP, Arc::clone(&hup_controls))
        .context("installing the SIGHUP handler")?;
    let reload_stop = Arc::new(AtomicBool::new(false));
    let reloader = reload.map(|reload| {
        let (stop, path) = (Arc::clone(&reload_stop), a.config.clone());
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                if hup_controls.swap(false, Ordering::Relaxed) {
                    match Config::load(&path) {
                        Ok(c) => eprintln!("pinhole: {}", reload(&c)),
                        Err(e) => {
                            eprintln!("pinhole: reload refused, the running config stays: {e}")
                        }
                    }
                }
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
        })
    });

    // Follow the calibration file: a new calibration is rectified with and republished
    // without restarting (subscribers stay connected).
    let slot = Arc::new(RectificationSlot::default());
    let watch_stop = Arc::new(AtomicBool::new(false));
    let watcher = match &calibration {
        Some(file) => {
            let watch = CalibrationWatch::new(file, Arc::clone(&plan), Arc::clone(&slot))?;
            eprintln!(
                "pinhole: following {} (checked every {} s and on SIGHUP)",
                file.display(),
                POLL_INTERVAL.as_secs()
            );
            Some(
                watch
                    .spawn(Arc::clone(&watch_stop), hup, |line| {
                        eprintln!("pinhole: {line}")
                    })
                    .context("starting the calibration watcher")?,
            )
        }
        None => None,
    };

    let camera = cfg.publish.camera.clone();
    let (w, h) = plan.output_size();
    let codec = match cfg.output.encode {
        Encoding::None => None,
        Encoding::Jpeg => Some(Codec::Jpeg),
        Encoding::Png => Some(Codec::Png),
    };
    let mut opts = PublishOptions {
        max_frame_bytes: plan.output_len(),
        history: cfg.publish.history,
        ..PublishOptions::default()
    };
    // The encoder reads the frames as a subscriber of its own; keep the others' slots.
    let encoder = match codec {
        Some(codec) => {
            opts.max_subscribers += 1;
            eprintln!(
                "pinhole: publishing pinhole/{}/{} (encoded from the frames stream)",
                cfg.publish.camera,
                codec.name()
            );
            Some(
                spawn_encoder(
                    EncoderOptions {
                        camera: cfg.publish.camera.clone(),
                        codec,
                        jpeg_quality: cfg.output.jpeg_quality,
                        // An encoded frame is smaller than the raw one but for pathological
                        // PNGs; those few are skipped.
                        max_bytes: plan.output_len(),
                        max_subscribers: PublishOptions::default().max_subscribers,
                    },
                    Arc::clone(&watch_stop),
                    |line| eprintln!("pinhole: {line}"),
                )
                .context("starting the encoder")?,
            )
        }
        None => None,
    };
    let info_msg = match &plan.rectification {
        Some(r) => CameraInfoMsg::rectified(r),
        None => CameraInfoMsg::uncalibrated(w, h),
    };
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
        source,
        sink,
        &GraphOptions {
            queue_depth: cfg.graph.queue_depth,
            on_bad_frame: cfg.source.on_bad_frame,
            recalibration: Some(slot),
        },
        Arc::clone(&stop),
    );
    // The graph has ended (by signal, frame limit or error): the watcher ends with it.
    watch_stop.store(true, Ordering::Relaxed);
    reload_stop.store(true, Ordering::Relaxed);
    if let Some(r) = reloader {
        let _ = r.join();
    }
    if let Some(w) = watcher {
        let _ = w.join();
    }
    if let Some(e) = encoder {
        if let Ok(r) = e.join() {
            eprintln!(
                "pinhole: encoder: {} frames encoded, {} skipped",
                r.frames_encoded, r.frames_skipped
            );
        }
    }
    let report = report?;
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
