//! Capture-to-publish latency and CPU per frame of a live camera at 1080p, on this machine's
//! CPU: frames arrive at 30 fps in loaned driver-style buffers (`MemoryRing`, the same
//! `LoanedBuffer` path as V4L2, RG10 unpacked and MIPI RAW10 packed) and run through the whole
//! graph (develop with Malvar, undistort) into a sink that stamps their arrival. The latency is
//! the sink's CLOCK_MONOTONIC minus the capture timestamp; CPU is the process's user + system
//! time over the frames. No thresholds: it prints what it measured.
//!
//! `cargo bench --bench live [-- FRAMES]`

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use pinhole::config::IspConfig;
use pinhole::frame::Packing;
use pinhole::graph::pipeline::{self, GraphOptions};
use pinhole::graph::sinks::LocalSink;
use pinhole::isp::plan::IspPlan;
use pinhole::sources::buffer::{MemoryRing, StreamFormat};
use pinhole::sources::{Captured, FrameSource, SourceFrame};

struct Camera {
    ring: Arc<MemoryRing>,
    left: u64,
    interval: Duration,
    next_due: Option<std::time::Instant>,
}

impl FrameSource for Camera {
    fn next_frame(&mut self, stop: &AtomicBool) -> Option<SourceFrame> {
        if self.left == 0 || stop.load(Ordering::Relaxed) {
            return None;
        }
        let due = *self.next_due.get_or_insert_with(std::time::Instant::now);
        let now = std::time::Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        self.next_due = Some(due + self.interval);
        self.left -= 1;
        loop {
            // A driver with no free buffer drops the frame; here we wait for one.
            if let Some(b) = self.ring.lend() {
                return Some(SourceFrame::Frame(Captured::in_buffer(
                    b,
                    pinhole::share::monotonic_ns(),
                )));
            }
            std::thread::yield_now();
        }
    }

    fn is_live(&self) -> bool {
        true
    }
}

fn cpu_s() -> f64 {
    // SAFETY: getrusage fills the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

fn run(packing: Packing, frames: u64) {
    let (w, h) = (1920usize, 1080usize);
    let mut frame = pinhole::bench_input::bench_frame(w, h);
    // The bench frame is 12-bit; a 10-bit sensor's samples.
    frame.data.iter_mut().for_each(|v| *v >>= 2);
    frame.meta.bits_per_sample = 10;
    frame.meta.white_level = [1023.0; 4];
    let stride = packing.row_bytes(w);
    let format = StreamFormat::Raw {
        width: w,
        height: h,
        layout: frame.layout,
        packing,
        stride,
        meta: frame.meta.clone(),
    };
    let data = frame.data.clone();
    let ring = MemoryRing::new(format, 6, stride * h, move |_, bytes| {
        for y in 0..h {
            let row = &mut bytes[y * stride..(y + 1) * stride];
            let src = &data[y * w..(y + 1) * w];
            match packing {
                Packing::U16Le => {
                    for (d, s) in row.chunks_exact_mut(2).zip(src) {
                        d.copy_from_slice(&s.to_le_bytes());
                    }
                }
                _ => {
                    for (g, s) in row.chunks_exact_mut(5).zip(src.chunks_exact(4)) {
                        for i in 0..4 {
                            g[i] = (s[i] >> 2) as u8;
                        }
                        g[4] =
                            (s[0] & 3 | (s[1] & 3) << 2 | (s[2] & 3) << 4 | (s[3] & 3) << 6) as u8;
                    }
                }
            }
        }
    });
    let cal = pinhole::bench_input::bench_calibration(w, h);
    let plan = Arc::new(
        IspPlan::for_raw(
            &IspConfig::default(),
            w,
            h,
            frame.layout,
            &frame.meta,
            Some(cal),
            2,
        )
        .unwrap(),
    );
    let len = plan.output_len();
    let lat = Arc::new(Mutex::new(Vec::with_capacity(frames as usize)));
    let lat_in = Arc::clone(&lat);
    let sink = Box::new(
        move || -> pinhole::Result<Box<dyn pinhole::graph::sink::FrameSink>> {
            Ok(Box::new(LocalSink::discard(len).with_callback(
                move |info, _| {
                    let now = pinhole::share::monotonic_ns();
                    if let Ok(mut l) = lat_in.lock() {
                        l.push((now - info.capture_monotonic_ns) as f64 / 1e6);
                    }
                },
            )))
        },
    );
    let cam = Camera {
        ring,
        left: frames,
        interval: Duration::from_secs_f64(1.0 / 30.0),
        next_due: None,
    };
    let c0 = cpu_s();
    let report = pipeline::run(
        plan,
        Box::new(cam),
        sink,
        &GraphOptions::default(),
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap();
    let cpu = cpu_s() - c0;
    let mut l = lat.lock().unwrap().clone();
    l.sort_by(f64::total_cmp);
    let q = |p: f64| l[((l.len() - 1) as f64 * p).round() as usize];
    println!(
        "live 1080p {:?} at 30 fps: {} frames out, {} dropped; capture-to-sink latency median {:.1} ms, p90 {:.1} ms, max {:.1} ms; CPU {:.1} ms per frame ({:.0}% of one core at 30 fps)",
        packing,
        report.frames_out,
        report.frames_dropped,
        q(0.5),
        q(0.9),
        q(1.0),
        cpu * 1e3 / report.frames_out.max(1) as f64,
        cpu * 1e2 / report.wall.as_secs_f64()
    );
}

fn main() {
    let frames = std::env::args()
        .skip(1)
        .find_map(|a| a.parse::<u64>().ok())
        .unwrap_or(150);
    for p in [Packing::U16Le, Packing::Mipi10] {
        run(p, frames);
    }
}
