//! `pinhole subscribe`: receive a camera's frames (or its encoded stream), print per-frame
//! latency and gaps, save PNGs (or the encoded files).

use std::io::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context};
use pinhole::error::Error;
use pinhole::share::{list_cameras, Codec, EncodedSubscriber, SubscribeOptions, Subscriber};

#[derive(clap::Args)]
pub struct Args {
    /// Camera to receive; without it, the only camera being published.
    pub camera: Option<String>,
    /// Exit (status 0) after this many frames.
    #[arg(long)]
    pub count: Option<u64>,
    /// Save every received frame as PNG into this directory.
    #[arg(long)]
    pub save: Option<PathBuf>,
    /// Give up when no frame arrives for this many seconds.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
    /// Busy-poll instead of blocking on the frame event.
    #[arg(long)]
    pub poll: bool,
    /// Receive the encoded stream (`jpeg`, `png` or `h264`, published when the daemon's config
    /// sets output.encode) instead of raw frames; --save writes the JPEG/PNG files as they
    /// are, and H.264 as one Annex B file DIR/<camera>.h264 starting at an IDR.
    #[arg(long, value_name = "CODEC")]
    pub encoded: Option<String>,
    /// Exit when the daemon goes away instead of waiting for it to come back (raw frames;
    /// without this flag a restarted daemon's frames follow, after a "daemon gone" line).
    #[arg(long)]
    pub no_reconnect: bool,
}

fn run_encoded(args: &Args, camera: &str, codec: &str, stop: &AtomicBool) -> anyhow::Result<()> {
    let Some(codec) = Codec::parse(codec) else {
        bail!("--encoded {codec}: use jpeg, png or h264");
    };
    // H.264 is one stream, saved as one Annex B file that starts at an IDR (with SPS and
    // PPS): access units before the first one cannot be decoded, nor those after a gap until
    // the next IDR (the encoder forces one when a subscriber connects, and every
    // output.keyframe_interval frames).
    let mut stream = match (&args.save, codec) {
        (Some(dir), Codec::H264) => {
            let path = dir.join(format!("{camera}.h264"));
            let file = std::fs::File::create(&path)
                .with_context(|| format!("creating {}", path.display()))?;
            Some((path, std::io::BufWriter::new(file)))
        }
        _ => None,
    };
    let mut decodable = false;
    let timeout = Duration::from_secs_f64(args.timeout);
    let mut sub = EncodedSubscriber::connect(camera, codec)?;
    let slice = Duration::from_millis(100).min(timeout);
    let mut idle = Duration::ZERO;
    let (mut received, mut missed) = (0u64, 0u64);
    let wanted = args.count.unwrap_or(u64::MAX);
    while received < wanted && !stop.load(Ordering::Relaxed) {
        let Some(frame) = sub.next_frame(slice)? else {
            idle += slice;
            if idle >= timeout {
                bail!(
                    "camera `{camera}`: no {} frame for {:.1} s",
                    codec.name(),
                    timeout.as_secs_f64()
                );
            }
            continue;
        };
        idle = Duration::ZERO;
        received += 1;
        missed += frame.gap();
        let h = *frame.header();
        let latency_us =
            pinhole::share::monotonic_ns().saturating_sub(h.capture_monotonic_ns) as f64 / 1e3;
        let gap = if frame.gap() > 0 {
            format!("  GAP: {} frames missed", frame.gap())
        } else {
            String::new()
        };
        println!(
            "seq {:>6}  {}x{}  {} {} bytes  capture->receive {:>9.1} us{gap}",
            h.sequence,
            h.width,
            h.height,
            codec.name(),
            frame.bytes().len(),
            latency_us
        );
        if let Some((path, out)) = &mut stream {
            if frame.gap() > 0 {
                decodable = false;
            }
            decodable = decodable || pinhole::share::h264::starts_stream(frame.bytes());
            if decodable {
                out.write_all(frame.bytes())
                    .with_context(|| format!("writing {}", path.display()))?;
            }
        } else if let Some(dir) = &args.save {
            let path = dir.join(format!("{camera}_{:08}.{}", h.sequence, codec.extension()));
            std::fs::write(&path, frame.bytes())
                .with_context(|| format!("saving {}", path.display()))?;
        }
    }
    if let Some((path, mut out)) = stream {
        out.flush()
            .with_context(|| format!("writing {}", path.display()))?;
    }
    println!("{received} {} frames, {missed} missed", codec.name());
    Ok(())
}

/// The camera to use when none was named: the only one with a live publisher.
fn pick_camera() -> anyhow::Result<String> {
    let live: Vec<_> = list_cameras()?
        .into_iter()
        .filter(|c| c.publishers > 0)
        .collect();
    match live.as_slice() {
        [] => {
            bail!("no camera is being published on this machine; start `pinhole run --config FILE`")
        }
        [one] => Ok(one.camera.clone()),
        many => bail!(
            "several cameras are published ({}); name one: `pinhole subscribe CAMERA`",
            many.iter()
                .map(|c| c.camera.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.timeout.is_finite() && args.timeout > 0.0 && args.timeout <= 86_400.0) {
        bail!("--timeout {}: give seconds in (0, 86400]", args.timeout);
    }
    let timeout = Duration::from_secs_f64(args.timeout);
    let camera = match args.camera.clone() {
        Some(c) => c,
        None => pick_camera()?,
    };
    if let Some(dir) = &args.save {
        std::fs::create_dir_all(dir).with_context(|| format!("--save {}", dir.display()))?;
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("installing signal handler")?;
    }

    if let Some(codec) = &args.encoded {
        return run_encoded(&args, &camera, codec, &stop);
    }
    let options = SubscribeOptions {
        reconnect: !args.no_reconnect,
    };
    let mut sub = Subscriber::connect_with(&camera, options)?;
    match sub.wait_camera_info(Duration::from_millis(200))? {
        Some(info) => println!(
            "{camera}: {}x{} {} calibration {:#x} K=[{:.1} {:.1} {:.1}; {:.1} {:.1} {:.1}]",
            info.width,
            info.height,
            info.distortion_model,
            info.calibration_id,
            info.k[0],
            info.k[1],
            info.k[2],
            info.k[3],
            info.k[4],
            info.k[5]
        ),
        None => println!("{camera}: no camera_info published yet"),
    }

    // Short waits so SIGINT is noticed promptly; `idle` accumulates towards --timeout.
    let slice = Duration::from_millis(100).min(timeout);
    let mut idle = Duration::ZERO;
    let mut latencies_us: Vec<f64> = Vec::new();
    let wanted = args.count.unwrap_or(u64::MAX);
    while sub.received() < wanted && !stop.load(Ordering::Relaxed) {
        let frame = if args.poll {
            let started = std::time::Instant::now();
            while sub.is_connected() && !sub.has_frame()? && started.elapsed() < slice {
                std::hint::spin_loop();
            }
            if !sub.is_connected() {
                std::thread::sleep(slice.min(pinhole::share::RECONNECT_INTERVAL));
            }
            sub.try_next_frame()
        } else {
            sub.next_frame(slice)
        };
        let frame = match frame {
            Err(Error::DaemonGone { .. }) if !args.no_reconnect => {
                println!("{camera}: daemon gone; waiting for it to come back");
                continue;
            }
            other => other?,
        };
        let Some(frame) = frame else {
            idle += slice;
            if idle >= timeout {
                let state = if sub.is_connected() {
                    "no frame"
                } else {
                    "daemon gone, no frame"
                };
                bail!(
                    "camera `{camera}`: {state} for {:.1} s",
                    timeout.as_secs_f64()
                );
            }
            continue;
        };
        if frame.first_after_reconnect() {
            println!("{camera}: daemon back, frames again");
        }
        idle = Duration::ZERO;
        let h = *frame.header();
        let latency_us = frame.latency_ns() as f64 / 1e3;
        let transport_us = frame.transport_latency_ns() as f64 / 1e3;
        latencies_us.push(latency_us);
        let gap = if frame.gap() > 0 {
            format!("  GAP: {} frames missed", frame.gap())
        } else {
            String::new()
        };
        println!(
            "seq {:>6}  {}x{}  capture->receive {:>9.1} us  publish->receive {:>7.1} us{gap}",
            h.sequence, h.width, h.height, latency_us, transport_us
        );
        if let Some(dir) = &args.save {
            let path = dir.join(format!("{camera}_{:08}.png", h.sequence));
            frame
                .image()
                .save(&path)
                .with_context(|| format!("saving {}", path.display()))?;
        }
    }

    latencies_us.sort_by(f64::total_cmp);
    if !latencies_us.is_empty() {
        let pct = |p: f64| latencies_us[((latencies_us.len() - 1) as f64 * p).round() as usize];
        println!(
            "{} frames, {} missed; capture->receive p50 {:.1} us, p99 {:.1} us, max {:.1} us",
            sub.received(),
            sub.dropped(),
            pct(0.5),
            pct(0.99),
            pct(1.0)
        );
    }
    Ok(())
}
