//! The steady state of a graph fed by the live `V4l2Source` allocates nothing. tests/no_alloc.rs
//! measures the graph behind a memory ring; this one puts the real capture path in front of it
//! (poll, DQBUF, the driver's buffer lent to the develop stage in place, QBUF when the graph
//! drops it, auto exposure writing the gain control from the develop stage's statistics),
//! against the kernel's vivid driver in the VM that `tools/vivid/test.sh` boots.
//!
//! No libtest harness (`harness = false`): the allocation counter is process-wide, and the
//! harness's own threads are not the graph's. Without `PINHOLE_VIVID` (no vivid driver) it says
//! it was not run and exits 0; tools/vivid/test.sh runs it in the VM, where it must pass.
#![cfg(feature = "v4l2")]

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use pinhole::config::{ControlValue, IspConfig, V4l2Config};
use pinhole::graph::pipeline::{self, GraphOptions};
use pinhole::graph::sinks::LocalSink;
use pinhole::isp::plan::IspPlan;
use pinhole::sources::buffer::StreamFormat;
use pinhole::sources::v4l2::V4l2Source;
use pinhole::sources::FrameSource;

mod alloc_count;
use alloc_count::{Counting, ALLOCATIONS, COUNTING};

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Frames developed before counting starts (format settling, auto exposure's first steps, the
/// graph's pools filling) and frames counted. The VM emulates its CPU, so the graph develops a
/// few frames a second and drops the rest (the drop path is counted too); the run goes on until
/// enough frames reached the sink.
const WARMUP: u64 = 20;
const MEASURED: u64 = 40;

fn main() {
    if std::env::var_os("PINHOLE_VIVID").is_none() {
        println!(
            "vivid_alloc: not run: needs the vivid driver (tools/vivid/test.sh runs it in a VM)"
        );
        return;
    }
    let mut cfg = V4l2Config {
        id: Some("platform:vivid-000/vivid-000-vid-cap".into()),
        format: Some("RG10".into()),
        size: Some("320x180".into()),
        fps: Some(10.0),
        // vivid's gain control with a unity the loop can use: auto exposure runs every frame.
        gain_unity: Some(16.0),
        ..V4l2Config::default()
    };
    for (k, v) in [
        ("gain_automatic", ControlValue::Bool(false)),
        ("percentage_of_dropped_buffers", ControlValue::Int(0)),
        ("osd_text_mode", ControlValue::Name("None".into())),
    ] {
        cfg.controls.insert(k.into(), v);
    }
    // A bound only: the sink stops the run once enough frames reached it.
    let total = 50 * (WARMUP + MEASURED);
    let src = V4l2Source::open(&cfg, "vivid", Arc::new(|l: &str| eprintln!("source: {l}")))
        .expect("vivid's single-planar node")
        .with_limit(Some(total));
    assert!(src.auto_exposure_on(), "auto exposure runs on vivid's gain");
    let StreamFormat::Raw {
        width,
        height,
        layout,
        ref meta,
        ..
    } = *src.stream_format()
    else {
        panic!("RG10 is a RAW stream");
    };
    let mut isp = IspConfig {
        white_balance: pinhole::config::WhiteBalance::GreyWorld,
        // The cheaper demosaic, so the emulated CPU develops more of the frames.
        demosaic: "bilinear".into(),
        ..IspConfig::default()
    };
    isp.undistort.enabled = false;
    let plan = Arc::new(IspPlan::for_raw(&isp, width, height, layout, meta, None, 1).unwrap());
    let len = plan.output_len();
    let seen = Arc::new(AtomicU64::new(0));
    let seen_in_sink = Arc::clone(&seen);
    let stop = Arc::new(AtomicBool::new(false));
    let stop_in_sink = Arc::clone(&stop);
    let sink = Box::new(
        move || -> pinhole::Result<Box<dyn pinhole::graph::sink::FrameSink>> {
            let seen = Arc::clone(&seen_in_sink);
            let stop = Arc::clone(&stop_in_sink);
            Ok(Box::new(LocalSink::discard(len).with_callback(
                move |_, _| {
                    // Counted by frames reaching the sink, not by sequence: vivid's numbers
                    // need not start at 0, and the graph may drop a frame in a slow VM.
                    let n = seen.fetch_add(1, Ordering::Relaxed) + 1;
                    if n == WARMUP {
                        ALLOCATIONS.store(0, Ordering::Relaxed);
                        COUNTING.store(true, Ordering::Relaxed);
                    } else if n == WARMUP + MEASURED {
                        COUNTING.store(false, Ordering::Relaxed);
                        stop.store(true, Ordering::Relaxed);
                    }
                },
            )))
        },
    );
    let source: Box<dyn FrameSource> = Box::new(src);
    let report = pipeline::run(plan, source, sink, &GraphOptions::default(), stop).unwrap();
    COUNTING.store(false, Ordering::Relaxed);
    let frames = seen.load(Ordering::Relaxed);
    let allocs = ALLOCATIONS.load(Ordering::Relaxed);
    println!(
        "vivid_alloc: {allocs} allocations in the {MEASURED} steady-state frames of a live \
         vivid stream ({frames} frames reached the sink, {} dropped by the graph)",
        report.frames_dropped
    );
    assert!(
        frames >= WARMUP + MEASURED,
        "only {frames} frames reached the sink: {:?}",
        report.error
    );
    assert_eq!(
        allocs, 0,
        "live V4L2 path: {allocs} allocations in {MEASURED} steady-state frames"
    );
    println!("vivid_alloc: live_v4l2_source_does_not_allocate ... ok");
}
