//! The stage graph's behaviour: determinism across thread counts, bad frames skipped or fatal
//! as configured, live sources dropping the oldest frame under backpressure while replay never
//! drops, and a stop request ending the run.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use pinhole::config::{IspConfig, OnBadFrame};
use pinhole::frame::RawFrame;
use pinhole::graph::pipeline::{self, GraphOptions, RunReport};
use pinhole::graph::sink::FrameSink;
use pinhole::graph::sinks::{fnv1a64, LocalSink};
use pinhole::isp::plan::IspPlan;
use pinhole::sources::replay::RepeatSource;
use pinhole::sources::{Captured, FrameSource, SourceFrame};
use pinhole::Error;

fn frame() -> Arc<RawFrame> {
    Arc::new(pinhole::bench_input::bench_frame(256, 160))
}

fn plan(threads: usize, calibrated: bool) -> Arc<IspPlan> {
    let cal = calibrated.then(|| pinhole::bench_input::bench_calibration(256, 160));
    Arc::new(IspPlan::new(&IspConfig::default(), &frame().image(), cal, threads).unwrap())
}

/// A sink that records hashes and can be slowed down.
fn recording_sink(
    len: usize,
    delay: Duration,
    out: Arc<Mutex<Vec<(u64, u64)>>>,
) -> pipeline::SinkFactory {
    Box::new(move || {
        let s = LocalSink::discard(len).with_callback(move |info, px| {
            std::thread::sleep(delay);
            out.lock().unwrap().push((info.sequence, fnv1a64(px)));
        });
        Ok(Box::new(s) as Box<dyn FrameSink>)
    })
}

fn run(
    plan: Arc<IspPlan>,
    source: Box<dyn FrameSource>,
    delay: Duration,
    on_bad: OnBadFrame,
) -> (RunReport, Vec<(u64, u64)>) {
    let out = Arc::new(Mutex::new(Vec::new()));
    let len = plan.output_len();
    let report = pipeline::run(
        plan,
        source,
        recording_sink(len, delay, Arc::clone(&out)),
        &GraphOptions {
            queue_depth: 2,
            on_bad_frame: on_bad,
            ..GraphOptions::default()
        },
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap();
    let v = out.lock().unwrap().clone();
    (report, v)
}

#[test]
fn output_does_not_depend_on_thread_count() {
    let (_, one) = run(
        plan(1, true),
        Box::new(RepeatSource::new(frame(), 3)),
        Duration::ZERO,
        OnBadFrame::Skip,
    );
    let (_, three) = run(
        plan(3, true),
        Box::new(RepeatSource::new(frame(), 3)),
        Duration::ZERO,
        OnBadFrame::Skip,
    );
    assert_eq!(one.len(), 3);
    assert_eq!(one, three);
    // The same frame repeated gives the same bytes every time.
    assert!(one.iter().all(|(_, h)| *h == one[0].1));
}

#[test]
fn single_frame_develop_matches_the_graph() {
    let p = plan(2, true);
    let pool = Arc::new(pinhole::graph::bands::BandPool::new(2));
    let direct = p.develop_frame(&pool.runner(), &frame()).unwrap();
    let (_, hashes) = run(
        p,
        Box::new(RepeatSource::new(frame(), 1)),
        Duration::ZERO,
        OnBadFrame::Skip,
    );
    assert_eq!(hashes[0].1, fnv1a64(&direct.data));
}

/// Yields good frames with a bad one every third.
struct Flaky {
    n: u64,
    total: u64,
    live: bool,
}

impl FrameSource for Flaky {
    fn next_frame(&mut self, _stop: &AtomicBool) -> Option<SourceFrame> {
        if self.n == self.total {
            return None;
        }
        self.n += 1;
        if !self.live && self.n.is_multiple_of(3) {
            return Some(SourceFrame::Bad(Error::format(
                format!("frame{}.dng", self.n),
                "truncated",
            )));
        }
        Some(SourceFrame::Frame(Captured::decoded(frame(), None)))
    }
    fn is_live(&self) -> bool {
        self.live
    }
}

#[test]
fn bad_frames_are_skipped_and_counted() {
    let (r, frames) = run(
        plan(2, false),
        Box::new(Flaky {
            n: 0,
            total: 9,
            live: false,
        }),
        Duration::ZERO,
        OnBadFrame::Skip,
    );
    assert_eq!(r.frames_bad, 3);
    assert_eq!(r.frames_out, 6);
    assert!(r.error.is_none());
    assert!(
        r.warnings.iter().any(|w| w.contains("frame3.dng")),
        "{:?}",
        r.warnings
    );
    // The gap is visible in the sequence numbers.
    let seqs: Vec<u64> = frames.iter().map(|f| f.0).collect();
    assert_eq!(seqs, vec![0, 1, 3, 4, 6, 7]);
}

#[test]
fn a_bad_frame_stops_the_run_when_configured() {
    let (r, frames) = run(
        plan(2, false),
        Box::new(Flaky {
            n: 0,
            total: 9,
            live: false,
        }),
        Duration::ZERO,
        OnBadFrame::Stop,
    );
    assert_eq!(r.frames_bad, 1);
    assert!(r.error.as_deref().unwrap().contains("frame3.dng"));
    assert!(frames.len() <= 2);
}

#[test]
fn live_source_drops_oldest_replay_waits() {
    let slow = Duration::from_millis(15);
    let (live, _) = run(
        plan(1, false),
        Box::new(Flaky {
            n: 0,
            total: 60,
            live: true,
        }),
        slow,
        OnBadFrame::Skip,
    );
    assert!(
        live.frames_dropped > 0,
        "a slow sink must make a live source drop"
    );
    assert_eq!(live.frames_out + live.frames_dropped, 60);

    let (replay, _) = run(
        plan(1, false),
        Box::new(RepeatSource::new(frame(), 20)),
        slow,
        OnBadFrame::Skip,
    );
    assert_eq!(replay.frames_dropped, 0);
    assert_eq!(replay.frames_out, 20);
}

#[test]
fn stop_ends_an_endless_run() {
    let p = plan(2, false);
    let len = p.output_len();
    let stop = Arc::new(AtomicBool::new(false));
    let count = Arc::new(AtomicU64::new(0));
    let (c2, s2) = (Arc::clone(&count), Arc::clone(&stop));
    let sink: pipeline::SinkFactory = Box::new(move || {
        Ok(Box::new(LocalSink::discard(len).with_callback(move |_, _| {
            if c2.fetch_add(1, Ordering::Relaxed) == 5 {
                s2.store(true, Ordering::Relaxed);
            }
        })) as Box<dyn FrameSink>)
    });
    let r = pipeline::run(
        p,
        Box::new(RepeatSource::new(frame(), u64::MAX)),
        sink,
        &GraphOptions::default(),
        stop,
    )
    .unwrap();
    assert!(r.frames_out >= 6 && r.frames_out < 1000, "{}", r.frames_out);
    // Nothing taken in was lost silently: what came in either came out or was in flight.
    assert!(r.frames_in - r.frames_out <= 8);
}
