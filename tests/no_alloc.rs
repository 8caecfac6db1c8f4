//! The steady state of a running graph allocates nothing: a global allocator counts every
//! allocation made between frame WARMUP and frame WARMUP + MEASURED reaching the sink, while
//! every stage (levels + WB, demosaic, colour, gamma, denoise, undistort) is busy.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use pinhole::config::{Denoise, IspConfig};
use pinhole::graph::pipeline::{self, GraphOptions};
use pinhole::graph::sinks::LocalSink;
use pinhole::isp::plan::IspPlan;
use pinhole::sources::replay::RepeatSource;

struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const WARMUP: u64 = 8;
const MEASURED: u64 = 24;

fn count_steady_state(isp: IspConfig, calibrated: bool, threads: usize) -> (u64, u64) {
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
                    if info.sequence == WARMUP {
                        ALLOCATIONS.store(0, Ordering::Relaxed);
                        COUNTING.store(true, Ordering::Relaxed);
                    }
                    if info.sequence == WARMUP + MEASURED {
                        COUNTING.store(false, Ordering::Relaxed);
                    }
                    seen_in_sink.fetch_add(1, Ordering::Relaxed);
                },
            )))
        },
    );
    let report = pipeline::run(
        plan,
        Box::new(RepeatSource::new(Arc::new(frame), WARMUP + MEASURED + 8)),
        sink,
        &GraphOptions::default(),
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap();
    COUNTING.store(false, Ordering::Relaxed);
    assert_eq!(
        report.frames_out,
        WARMUP + MEASURED + 8,
        "{:?}",
        report.error
    );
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
