//! `pinhole record --mcap FILE`: developed frames into an MCAP file (`pinhole::mcap_file`),
//! from a recording or a camera through the ISP graph (the file is the graph's sink: a write
//! error ends the graph), or from a running daemon's cameras as a subscriber (one thread per
//! camera, all into one file). Whatever ends it (the frame count, SIGINT/SIGTERM, a daemon
//! that goes away, a full disk), the file is finished: its summary and index when the disk
//! takes them, else every chunk written before the error, for `mcap recover`.

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context as _, Result};
use pinhole::config::{Config, Pacing};
use pinhole::graph::pipeline::{self, GraphOptions};
use pinhole::graph::sink::{FrameInfo, FrameSink};
use pinhole::isp::plan::IspPlan;
use pinhole::mcap_file::{CameraChannels, ImageKind, ImageStamp, McapFile};
use pinhole::share::{CameraInfoMsg, Codec, EncodedSubscriber, SubscribeOptions, Subscriber};

use super::record::Args;

/// Flush the file at least this often, so a killed recorder loses at most about this much.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

pub fn run(a: &Args) -> Result<()> {
    let Some(path) = a.mcap.as_deref() else {
        bail!("--mcap FILE is needed");
    };
    let sources = [
        a.recording.is_some(),
        !a.cameras.is_empty(),
        a.device.is_some() || a.id.is_some(),
    ];
    if sources.iter().filter(|s| **s).count() != 1 {
        bail!(
            "record --mcap from one of: --recording DIR, --camera NAME (repeatable), --device/--id"
        );
    }
    if a.out.is_some() {
        bail!("--out is the DNG recording's directory; with --mcap the file is all");
    }
    if a.frames == Some(0) {
        bail!("--frames must be at least 1");
    }
    if !(a.timeout.is_finite() && a.timeout > 0.0 && a.timeout <= 86_400.0) {
        bail!("--timeout {}: give seconds in (0, 86400]", a.timeout);
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("installing signal handler")?;
    }
    let file = Arc::new(McapFile::create(path)?);
    let started = Instant::now();
    let outcome = if let Some(dir) = &a.recording {
        from_recording(a, dir, &file, &stop)
    } else if !a.cameras.is_empty() {
        from_daemon(a, &file, &stop)
    } else {
        from_device(a, &file, &stop)
    };
    // Finish the file whatever happened; the first error is the one to report.
    let finished = file.finish();
    let secs = started.elapsed().as_secs_f64();
    let (frames, outcome) = match outcome {
        Ok(n) => (n, Ok(())),
        Err((n, e)) => (n, Err(e)),
    };
    let bytes = file.bytes_written();
    println!(
        "{}: {frames} frames, {:.1} MB in {secs:.1} s ({:.1} MB/s, {:.1} frames/s)",
        path.display(),
        bytes as f64 / 1e6,
        bytes as f64 / 1e6 / secs.max(1e-9),
        frames as f64 / secs.max(1e-9)
    );
    outcome?;
    finished?;
    Ok(())
}

/// Frames written, or the frames written and why it stopped early.
type Outcome = std::result::Result<u64, (u64, anyhow::Error)>;

/// The graph's sink: each developed frame goes into the file (a buffer reused per frame).
struct McapSink {
    file: Arc<McapFile>,
    channels: CameraChannels,
    info: CameraInfoMsg,
    buf: Vec<u8>,
    left: Option<u64>,
    stop: Arc<AtomicBool>,
    written: Arc<AtomicU64>,
    last_flush: Instant,
}

impl FrameSink for McapSink {
    fn loan(&mut self, len: usize) -> pinhole::Result<&mut [u8]> {
        self.buf.resize(len, 0);
        Ok(&mut self.buf)
    }

    fn commit(&mut self, info: &FrameInfo) -> pinhole::Result<()> {
        let stamp = ImageStamp {
            log_time_ns: info.recorded_ns.unwrap_or(info.capture_wall_ns),
            width: info.width,
            height: info.height,
            calibration_id: info.calibration_id,
        };
        if !self.channels.has_calibration(info.calibration_id) {
            self.channels
                .write_calibration(&self.file, &self.info, stamp)?;
        }
        let len = info.stride as usize * info.height as usize;
        let rgb = self.buf.get(..len).unwrap_or(&self.buf);
        self.channels.write_raw(&self.file, stamp, rgb)?;
        self.written.fetch_add(1, Ordering::Relaxed);
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.file.flush()?;
            self.last_flush = Instant::now();
        }
        if let Some(left) = self.left.as_mut() {
            *left -= 1;
            if *left == 0 {
                self.stop.store(true, Ordering::Relaxed);
            }
        }
        Ok(())
    }

    fn discard(&mut self) {}
}

/// Runs `plan` over `source` into the file as camera `name`.
fn run_graph(
    file: &Arc<McapFile>,
    name: &str,
    plan: Arc<IspPlan>,
    source: Box<dyn pinhole::sources::FrameSource>,
    cfg: &Config,
    frames: Option<u64>,
    stop: &Arc<AtomicBool>,
) -> Outcome {
    let (w, h) = plan.output_size();
    let info = match &plan.rectification {
        Some(r) => CameraInfoMsg::rectified(r),
        None => CameraInfoMsg::uncalibrated(w, h),
    };
    let written = Arc::new(AtomicU64::new(0));
    let sink = McapSink {
        file: Arc::clone(file),
        channels: file.camera(name, ImageKind::Raw),
        info,
        buf: Vec::new(),
        left: frames,
        stop: Arc::clone(stop),
        written: Arc::clone(&written),
        last_flush: Instant::now(),
    };
    let mut sink = Some(sink);
    let factory: pipeline::SinkFactory = Box::new(move || {
        sink.take()
            .map(|s| Box::new(s) as Box<dyn FrameSink>)
            .ok_or_else(|| pinhole::Error::Invalid("the MCAP sink is made once".into()))
    });
    let opts = GraphOptions {
        queue_depth: cfg.graph.queue_depth,
        on_bad_frame: cfg.source.on_bad_frame,
        ..GraphOptions::default()
    };
    let r = pipeline::run(plan, source, factory, &opts, Arc::clone(stop));
    let n = written.load(Ordering::Relaxed);
    match r {
        Ok(_) => Ok(n),
        Err(e) => Err((n, e.into())),
    }
}

fn from_recording(a: &Args, dir: &Path, file: &Arc<McapFile>, stop: &Arc<AtomicBool>) -> Outcome {
    let prepare = || -> Result<_> {
        let mut cfg = match &a.config {
            Some(p) => Config::load(p)?,
            None => Config::default(),
        };
        // A conversion: every frame, as fast as the ISP develops them (replay never drops).
        cfg.source.pacing = Pacing::Fast;
        cfg.source.looping = false;
        let p = pinhole::app::prepare_replay(&cfg, dir, a.frames)?;
        Ok((cfg, p))
    };
    let (cfg, p) = prepare().map_err(|e| (0, e))?;
    let name = topic_name(&p.camera);
    run_graph(
        file,
        &name,
        p.plan,
        Box::new(p.source),
        &cfg,
        a.frames,
        stop,
    )
}

#[cfg(not(feature = "v4l2"))]
fn from_device(_a: &Args, _file: &Arc<McapFile>, _stop: &Arc<AtomicBool>) -> Outcome {
    Err((
        0,
        anyhow::anyhow!(
            "this pinhole was built without V4L2 support: rebuild with `--features v4l2` \
             (needs libclang: apt-get install libclang-dev)"
        ),
    ))
}

#[cfg(feature = "v4l2")]
fn from_device(a: &Args, file: &Arc<McapFile>, stop: &Arc<AtomicBool>) -> Outcome {
    let prepare = || -> Result<_> {
        let cfg = super::record::camera_config(a)?;
        let say: Arc<dyn Fn(&str) + Send + Sync> =
            Arc::new(|line: &str| eprintln!("pinhole: {line}"));
        let p = pinhole::app::prepare_camera(&cfg, &cfg.publish.camera, say)?;
        Ok((cfg, p))
    };
    let (cfg, p) = prepare().map_err(|e| (0, e))?;
    let name = topic_name(&cfg.publish.camera);
    run_graph(
        file,
        &name,
        p.plan,
        Box::new(p.source),
        &cfg,
        a.frames,
        stop,
    )
}

/// A camera name as a topic part (`/<name>/image`): a recording's camera may be "pinhole synth".
fn topic_name(camera: &str) -> String {
    camera
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn from_daemon(a: &Args, file: &Arc<McapFile>, stop: &Arc<AtomicBool>) -> Outcome {
    let kind = match a.stream.as_str() {
        "raw" => None,
        s => match Codec::parse(s) {
            Some(c) => Some(c),
            None => {
                return Err((
                    0,
                    anyhow::anyhow!("--stream {s}: use raw, jpeg, png or h264"),
                ))
            }
        },
    };
    for (i, c) in a.cameras.iter().enumerate() {
        if a.cameras[..i].contains(c) {
            return Err((0, anyhow::anyhow!("--camera {c} is given twice")));
        }
    }
    let timeout = Duration::from_secs_f64(a.timeout);
    let total = Arc::new(AtomicU64::new(0));
    let mut threads = Vec::new();
    for camera in &a.cameras {
        let (file, stop, total) = (Arc::clone(file), Arc::clone(stop), Arc::clone(&total));
        let (camera, frames) = (camera.clone(), a.frames);
        let t = std::thread::Builder::new()
            .name(format!("mcap-{camera}"))
            .spawn(move || {
                let r = match kind {
                    None => record_raw(&file, &camera, frames, timeout, &stop, &total),
                    Some(codec) => {
                        record_encoded(&file, &camera, codec, frames, timeout, &stop, &total)
                    }
                };
                r.with_context(|| format!("camera `{camera}`"))
            })
            .map_err(|e| (0, anyhow::anyhow!("starting a recorder thread: {e}")))?;
        threads.push(t);
    }
    let mut first_err = None;
    for t in threads {
        let r = t
            .join()
            .unwrap_or_else(|_| Err(anyhow::anyhow!("a recorder thread panicked")));
        if let Err(e) = r {
            // One camera's end (its daemon gone, the disk full) ends the file for all.
            stop.store(true, Ordering::Relaxed);
            first_err.get_or_insert(e);
        }
    }
    let n = total.load(Ordering::Relaxed);
    match first_err {
        None => Ok(n),
        Some(e) => Err((n, e)),
    }
}

/// Waits in slices of 100 ms (so a stop is seen promptly) for `next`, up to `timeout`.
fn idle_check(idle: &mut Duration, slice: Duration, timeout: Duration, camera: &str) -> Result<()> {
    *idle += slice;
    if *idle >= timeout {
        bail!(
            "no frame from `{camera}` for {:.1} s",
            timeout.as_secs_f64()
        );
    }
    Ok(())
}

fn record_raw(
    file: &McapFile,
    camera: &str,
    frames: Option<u64>,
    timeout: Duration,
    stop: &AtomicBool,
    total: &AtomicU64,
) -> Result<()> {
    let mut sub = Subscriber::connect_with(camera, SubscribeOptions { reconnect: false })?;
    let mut ch = file.camera(&topic_name(camera), ImageKind::Raw);
    let slice = Duration::from_millis(100).min(timeout);
    let (mut idle, mut last_flush) = (Duration::ZERO, Instant::now());
    while frames.is_none_or(|n| ch.frames() < n) && !stop.load(Ordering::Relaxed) {
        // A held frame owns its sample, so camera_info can be asked while it is in hand.
        let frame = match sub.next_held(slice) {
            Ok(Some(f)) => f,
            Ok(None) => {
                idle_check(&mut idle, slice, timeout, camera)?;
                continue;
            }
            Err(pinhole::Error::DaemonGone { .. }) => {
                bail!(
                    "its daemon went away after {} frames; the file is finished",
                    ch.frames()
                )
            }
            Err(e) => return Err(e.into()),
        };
        idle = Duration::ZERO;
        let h = *frame.header();
        let stamp = stamp_of(&h);
        if !ch.has_calibration(h.calibration_id) {
            let info = sub.camera_info()?.unwrap_or_else(|| {
                CameraInfoMsg::uncalibrated(h.width as usize, h.height as usize)
            });
            ch.write_calibration(file, &info, stamp)?;
        }
        ch.write_raw(file, stamp, frame.pixels())?;
        total.fetch_add(1, Ordering::Relaxed);
        if last_flush.elapsed() >= FLUSH_EVERY {
            file.flush()?;
            last_flush = Instant::now();
        }
    }
    Ok(())
}

/// A daemon's frame: its capture wall clock (a replaying daemon's recording timestamps repeat
/// when it loops, so they are no log time).
fn stamp_of(h: &pinhole::share::FrameHeader) -> ImageStamp {
    ImageStamp {
        log_time_ns: h.capture_wall_ns,
        width: h.width,
        height: h.height,
        calibration_id: h.calibration_id,
    }
}

fn record_encoded(
    file: &McapFile,
    camera: &str,
    codec: Codec,
    frames: Option<u64>,
    timeout: Duration,
    stop: &AtomicBool,
    total: &AtomicU64,
) -> Result<()> {
    let kind = match codec {
        Codec::Jpeg => ImageKind::Jpeg,
        Codec::Png => ImageKind::Png,
        Codec::H264 => ImageKind::H264,
    };
    let mut sub = EncodedSubscriber::connect(camera, codec)?;
    // The calibration comes from the raw stream's camera_info (its frames are not read).
    let mut raw = Subscriber::connect_with(camera, SubscribeOptions { reconnect: false })?;
    let mut ch = file.camera(&topic_name(camera), kind);
    let slice = Duration::from_millis(100).min(timeout);
    let (mut idle, mut last_flush) = (Duration::ZERO, Instant::now());
    // H.264 starts at an IDR, and again after a missed access unit.
    let mut decodable = false;
    while frames.is_none_or(|n| ch.frames() < n) && !stop.load(Ordering::Relaxed) {
        let frame = match sub.next_frame(slice) {
            Ok(Some(f)) => f,
            Ok(None) => {
                idle_check(&mut idle, slice, timeout, camera)?;
                continue;
            }
            Err(pinhole::Error::DaemonGone { .. }) => {
                bail!(
                    "its daemon went away after {} frames; the file is finished",
                    ch.frames()
                )
            }
            Err(e) => return Err(e.into()),
        };
        idle = Duration::ZERO;
        let h = *frame.header();
        if codec == Codec::H264 {
            if frame.gap() > 0 {
                decodable = false;
            }
            decodable = decodable || pinhole::share::h264::starts_stream(frame.bytes());
            if !decodable {
                continue;
            }
        }
        let stamp = stamp_of(&h);
        if !ch.has_calibration(h.calibration_id) {
            let info = raw.camera_info()?.unwrap_or_else(|| {
                CameraInfoMsg::uncalibrated(h.width as usize, h.height as usize)
            });
            ch.write_calibration(file, &info, stamp)?;
        }
        ch.write_encoded(file, stamp, frame.bytes())?;
        total.fetch_add(1, Ordering::Relaxed);
        if last_flush.elapsed() >= FLUSH_EVERY {
            file.flush()?;
            last_flush = Instant::now();
        }
    }
    Ok(())
}
