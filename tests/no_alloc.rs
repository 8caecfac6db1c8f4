//! The steady state of a running graph allocates nothing: a global allocator counts every
//! allocation made between frame WARMUP and frame WARMUP + MEASURED reaching the sink, while
//! every stage (levels + WB, demosaic, colour, gamma, denoise, undistort) is busy.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use pinhole::config::{Denoise, IspConfig};
use pinhole::frame::Packing;
use pinhole::graph::pipeline::{self, GraphOptions};
use pinhole::graph::sinks::LocalSink;
use pinhole::isp::plan::IspPlan;
use pinhole::sources::buffer::{MemoryRing, StreamFormat};
use pinhole::sources::replay::RepeatSource;
use pinhole::sources::{Captured, FrameSource, SourceFrame};

mod alloc_count;
use alloc_count::{Counting, ALLOCATIONS, COUNTING};

#[global_allocator]
static GLOBAL: Counting = Counting;

const WARMUP: u64 = 8;
const MEASURED: u64 = 24;

/// A camera without a driver: MIPI RAW12 rows with a padded stride in a ring of buffers, lent
/// to the graph and given back when it drops them, as the V4L2 source does.
struct RingSource {
    ring: Arc<MemoryRing>,
    left: u64,
}

impl FrameSource for RingSource {
    fn next_frame(&mut self, stop: &AtomicBool) -> Option<SourceFrame> {
        if self.left == 0 {
            return None;
        }
        loop {
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            if let Some(b) = self.ring.lend() {
                self.left -= 1;
                // A camera's pace (100 fps), so the graph keeps up and drops nothing.
                std::thread::sleep(std::time::Duration::from_millis(10));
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

fn ring_source(frame: &pinhole::frame::RawFrame, frames: u64) -> RingSource {
    let (w, h) = (frame.width, frame.height);
    let stride = Packing::Mipi12.row_bytes(w) + 24;
    let format = StreamFormat::Raw {
        width: w,
        height: h,
        layout: frame.layout,
        packing: Packing::Mipi12,
        stride,
        meta: frame.meta.clone(),
    };
    let ring = MemoryRing::new(format, 6, stride * h, |_, bytes| {
        for y in 0..h {
            let row = &mut bytes[y * stride..];
            for (g, s) in frame.data[y * w..(y + 1) * w].chunks(2).enumerate() {
                let (a, b) = (s[0], *s.get(1).unwrap_or(&0));
                row[g * 3] = (a >> 4) as u8;
                row[g * 3 + 1] = (b >> 4) as u8;
                row[g * 3 + 2] = ((b & 15) << 4 | (a & 15)) as u8;
            }
        }
    });
    RingSource { ring, left: frames }
}

fn count_steady_state(isp: IspConfig, calibrated: bool, threads: usize) -> (u64, u64) {
    count(isp, calibrated, threads, false)
}

fn count(isp: IspConfig, calibrated: bool, threads: usize, live: bool) -> (u64, u64) {
    let (w, h) = (320, 240);
    let frame = pinhole::bench_input::bench_frame(w, h);
    let cal = calibrated.then(|| pinhole::bench_input::bench_calibration(w, h));
    let plan = Arc::new(IspPlan::new(&isp, &frame.image(), cal, threads).unwrap());
    let len = plan.output_len();
    let seen = Arc::new(AtomicU64::new(0));
    let seen_in_sink = Arc::clone(&seen);
    let sink = Box::new(
        move || -> pinhole::Result<Box<dyn pinhole::graph::sink::FrameSink>> {
            Ok(Box::new(LocalSink::discard(len).with_callback(
                move |info, _| {
                    // A live source may drop a frame under load: start and stop at the first
                    // frame at or past the marks.
                    static STARTED: AtomicBool = AtomicBool::new(false);
                    if info.sequence < WARMUP {
                        STARTED.store(false, Ordering::Relaxed);
                    } else if !STARTED.swap(true, Ordering::Relaxed) {
                        ALLOCATIONS.store(0, Ordering::Relaxed);
                        COUNTING.store(true, Ordering::Relaxed);
                    }
                    if info.sequence >= WARMUP + MEASURED {
                        COUNTING.store(false, Ordering::Relaxed);
                    }
                    seen_in_sink.fetch_add(1, Ordering::Relaxed);
                },
            )))
        },
    );
    let n = WARMUP + MEASURED + 8;
    let source: Box<dyn FrameSource> = if live {
        Box::new(ring_source(&frame, n))
    } else {
        Box::new(RepeatSource::new(Arc::new(frame), n))
    };
    let report = pipeline::run(
        plan,
        source,
        sink,
        &GraphOptions::default(),
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap();
    COUNTING.store(false, Ordering::Relaxed);
    assert_eq!(
        report.frames_out + report.frames_dropped,
        WARMUP + MEASURED + 8,
        "{:?}",
        report.error
    );
    assert!(live || report.frames_dropped == 0);
    (
        ALLOCATIONS.load(Ordering::Relaxed),
        seen.load(Ordering::Relaxed),
    )
}

/// No libtest harness (`harness = false` in Cargo.toml): the counter is process-wide, and the
/// harness's own threads (output capture, result channel) are not the graph's. This binary
/// runs only the graph. Checked under load (two busy-loop processes on the two cores): 0
/// failures in 40 runs.
fn main() {
    running_graph_does_not_allocate();
    println!("no_alloc: running_graph_does_not_allocate ... ok");
    live_buffers_are_developed_in_place_without_allocating();
    println!("no_alloc: live_buffers_are_developed_in_place_without_allocating ... ok");
}

fn live_buffers_are_developed_in_place_without_allocating() {
    // Live frames in loaned buffers (MIPI-packed, padded rows), grey-world white balance
    // smoothed over frames as on a camera.
    let isp = IspConfig {
        white_balance: pinhole::config::WhiteBalance::GreyWorld,
        ..IspConfig::default()
    };
    let (allocs, frames) = count(isp, true, 2, true);
    assert!(frames > WARMUP, "{frames} frames developed");
    assert_eq!(
        allocs, 0,
        "live path: {allocs} allocations in {MEASURED} steady-state frames"
    );
}

fn running_graph_does_not_allocate() {
    // One test function: the counter is global, so configurations run one after another.
    let full = IspConfig {
        denoise: Denoise::Sigma(6.0),
        ..IspConfig::default()
    };
    for (name, isp, calibrated, threads) in [
        ("malvar+undistort, 2 threads", IspConfig::default(), true, 2),
        ("all stages incl. denoise, 2 threads", full, true, 2),
        (
            "bilinear, 1 thread",
            IspConfig {
                demosaic: "bilinear".into(),
                ..IspConfig::default()
            },
            false,
            1,
        ),
    ] {
        let (allocs, frames) = count_steady_state(isp, calibrated, threads);
        assert!(frames > WARMUP + MEASURED);
        assert_eq!(
            allocs, 0,
            "{name}: {allocs} allocations in {MEASURED} steady-state frames"
        );
    }
}
