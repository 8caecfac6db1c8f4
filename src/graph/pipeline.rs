//! The running graph: a source thread, one thread per ISP stage, bounded queues between them,
//! and the sink on the last stage's thread. Stages overlap (frame n+1 is developed while frame n
//! is undistorted) and each heavy stage splits its frame into row bands on the shared workers.
//!
//! ```text
//! source --q--> develop --q--> [denoise] --q--> [undistort] --> sink (loaned buffer)
//! ```
//!
//! The last stage writes its output straight into the buffer the sink lends, so a shared-memory
//! sink gets the pixels without a copy. Intermediate buffers come from pools made at start-up.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::config::OnBadFrame;
use crate::error::Result;
use crate::frame::{RawImage, VideoImage};
use crate::isp::plan::{DevelopScratch, FrameParams, IspPlan, Rectification};
use crate::sources::{FrameSource, Pixels, SourceFrame};

use super::bands::{BandPool, BandRunner};
use super::link::{CloseOnDrop, Link};
use super::pool::{Pool, Pooled};
use super::sink::{FrameInfo, FrameSink, PixelFormat};
use super::stats::StageStats;

/// Makes the sink on the thread that will use it (shared-memory publishers are not `Send`).
pub type SinkFactory = Box<dyn FnOnce() -> Result<Box<dyn FrameSink>> + Send>;

#[derive(Clone, Debug)]
pub struct GraphOptions {
    pub queue_depth: usize,
    pub on_bad_frame: OnBadFrame,
    /// Where a new calibration can be handed to the running graph (the daemon watches its
    /// calibration file). Only a graph that undistorts takes one.
    pub recalibration: Option<Arc<RectificationSlot>>,
    /// Where new ISP settings can be handed to the running graph (the daemon's reload): the
    /// develop stage takes a new plan between two frames. Only plans `IspPlan::same_stages`
    /// accepts are swapped in; the daemon restarts the graph for the others.
    pub replan: Option<Arc<PlanSlot>>,
    /// Counters the caller reads while the graph runs (the daemon's status, watchdog and
    /// metrics); a run makes its own when this is `None`. They add up over runs.
    pub counters: Option<Arc<GraphCounters>>,
    /// Band workers shared with other graphs (one pool for all of the daemon's cameras, so the
    /// heavy stages of every camera together use as many threads as the box has cores).
    pub band_pool: Option<Arc<BandPool>>,
    /// Test hook for the service watchdog: after this many frames the develop stage stops
    /// making progress (it waits, still honouring `stop`), as a hung stage would.
    pub stall_after_frames: Option<u64>,
    /// Where the daemon's Prometheus endpoint reads this camera's per-frame figures.
    pub metrics: Option<Arc<crate::metrics::CameraMetrics>>,
}

impl Default for GraphOptions {
    fn default() -> Self {
        Self {
            queue_depth: 2,
            on_bad_frame: OnBadFrame::Skip,
            recalibration: None,
            replan: None,
            counters: None,
            band_pool: None,
            stall_after_frames: None,
            metrics: None,
        }
    }
}

/// A mailbox for a new rectification: whoever notices a calibration change `offer`s one, and
/// the undistort stage takes it between two frames, so no frame mixes two calibrations. A
/// one-slot lock-free queue: the frame loop's look is one atomic pop, never a lock.
pub struct RectificationSlot {
    next: crossbeam::queue::ArrayQueue<Arc<Rectification>>,
}

impl Default for RectificationSlot {
    fn default() -> Self {
        Self {
            next: crossbeam::queue::ArrayQueue::new(1),
        }
    }
}

impl std::fmt::Debug for RectificationSlot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("RectificationSlot")
    }
}

impl RectificationSlot {
    /// Replaces any offer not yet taken.
    pub fn offer(&self, rect: Arc<Rectification>) {
        self.next.force_push(rect);
    }

    fn take(&self) -> Option<Arc<Rectification>> {
        self.next.pop()
    }
}

/// A mailbox for a new ISP plan, like `RectificationSlot`: the develop stage looks between two
/// frames (one atomic pop) and develops from the next frame on with what it finds.
pub struct PlanSlot {
    next: crossbeam::queue::ArrayQueue<Arc<IspPlan>>,
}

impl Default for PlanSlot {
    fn default() -> Self {
        Self {
            next: crossbeam::queue::ArrayQueue::new(1),
        }
    }
}

impl std::fmt::Debug for PlanSlot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("PlanSlot")
    }
}

impl PlanSlot {
    /// Replaces any offer not yet taken. The caller has checked `IspPlan::same_stages`.
    pub fn offer(&self, plan: Arc<IspPlan>) {
        self.next.force_push(plan);
    }

    fn take(&self) -> Option<Arc<IspPlan>> {
        self.next.pop()
    }
}

/// What a run did.
#[derive(Clone)]
pub struct RunReport {
    pub frames_in: u64,
    pub frames_out: u64,
    /// Frames the source could not read (skipped and counted).
    pub frames_bad: u64,
    /// Frames a live source dropped because the graph was behind.
    pub frames_dropped: u64,
    /// Frames the camera's driver dropped (its sequence jumped), kept apart from the graph's.
    pub driver_dropped: u64,
    /// Frames the sink refused (e.g. encoding or publishing failed).
    pub frames_failed: u64,
    pub wall: Duration,
    pub stages: Vec<StageStats>,
    /// First error that ended the run early, if any.
    pub error: Option<String>,
    /// Messages about skipped frames (first few).
    pub warnings: Vec<String>,
}

impl RunReport {
    pub fn fps(&self) -> f64 {
        let s = self.wall.as_secs_f64();
        if s > 0.0 {
            self.frames_out as f64 / s
        } else {
            0.0
        }
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "frames_bad": self.frames_bad,
            "frames_dropped": self.frames_dropped,
            "driver_dropped": self.driver_dropped,
            "frames_failed": self.frames_failed,
            "wall_s": super::stats::round3(self.wall.as_secs_f64()),
            "fps": super::stats::round3(self.fps()),
            "stages": self.stages.iter().map(|s| s.to_json()).collect::<Vec<_>>(),
            "error": self.error,
        })
    }
}

struct RawMsg {
    pixels: Pixels,
    info: FrameInfo,
}

struct RgbMsg {
    buf: Pooled<Vec<u8>>,
    info: FrameInfo,
    sigma: Option<f32>,
}

/// A graph's frame counts, readable while it runs. `frames_out` is what the watchdog calls
/// progress; `last_bad` lets a daemon log a bad frame once with a count instead of per frame.
#[derive(Default, Debug)]
pub struct GraphCounters {
    pub frames_in: AtomicU64,
    pub frames_out: AtomicU64,
    pub bad: AtomicU64,
    pub dropped: AtomicU64,
    pub driver_dropped: AtomicU64,
    pub failed: AtomicU64,
    /// Frames the develop stage developed with a plan it took from `GraphOptions::replan`.
    pub replanned: AtomicU64,
    /// The latest bad frame's message.
    pub last_bad: std::sync::Mutex<String>,
}

impl GraphCounters {
    fn note_bad(&self, msg: &str) {
        self.bad.fetch_add(1, Ordering::Relaxed);
        if let Ok(mut m) = self.last_bad.lock() {
            m.clear();
            m.push_str(msg);
        }
    }
}

/// CLOCK_MONOTONIC (what subscribers measure latency against) and the wall clock, now.
fn now_ns() -> (u64, u64) {
    (crate::clock::monotonic_ns(), crate::clock::wall_ns())
}

/// Which ISP stages run as their own threads, in order.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Step {
    Develop,
    Denoise,
    Undistort,
}

/// Runs `source` through `plan` into the sink until the source ends or `stop` is set.
pub fn run(
    plan: Arc<IspPlan>,
    mut source: Box<dyn FrameSource>,
    make_sink: SinkFactory,
    opts: &GraphOptions,
    stop: Arc<AtomicBool>,
) -> Result<RunReport> {
    let depth = opts.queue_depth.max(1);
    let pool = opts
        .band_pool
        .clone()
        .unwrap_or_else(|| Arc::new(BandPool::for_stages(plan.bands)));
    let counters = opts.counters.clone().unwrap_or_default();
    // Counters may add up over runs (the daemon's); the report gives this run's.
    let base = CountSnapshot::of(&counters);
    let mut steps = vec![Step::Develop];
    if plan.denoise_enabled() {
        steps.push(Step::Denoise);
    }
    if plan.rectification.is_some() {
        steps.push(Step::Undistort);
    }
    let started = Instant::now();
    let fatal: Arc<std::sync::OnceLock<String>> = Arc::new(std::sync::OnceLock::new());

    // Intermediate RGB buffers: enough for every queue slot plus one being written and one being
    // read by each stage.
    let rgb_len = plan.width * plan.height * 3;
    let rgb_pool = Pool::new((steps.len().saturating_sub(1)) * (depth + 2), || {
        vec![0u8; rgb_len]
    });

    let raw_link = Arc::new(Link::<RawMsg>::new(depth));
    let live = source.is_live();
    let feedback = source.feedback();
    let warnings = Arc::new(std::sync::Mutex::new(Vec::<String>::new()));

    let mut handles = Vec::new();

    // The source thread.
    {
        let stop = Arc::clone(&stop);
        let counters = Arc::clone(&counters);
        let fatal = Arc::clone(&fatal);
        let warnings = Arc::clone(&warnings);
        let on_bad = opts.on_bad_frame;
        let out = Arc::clone(&raw_link);
        let metrics = opts.metrics.clone();
        handles.push(spawn("pinhole-source", move || {
            out.register_producer();
            let _close = CloseOnDrop(&*out);
            let mut stats = StageStats::new("source");
            let mut seq = 0u64;
            let mut driver_seen = 0u64;
            while !stop.load(Ordering::Relaxed) {
                let t0 = Instant::now();
                let Some(item) = source.next_frame(&stop) else {
                    break;
                };
                let captured = match item {
                    SourceFrame::Frame(c) => c,
                    SourceFrame::Bad(e) => {
                        seq += 1;
                        let msg = e.to_string();
                        counters.note_bad(&msg);
                        if let Some(m) = &metrics {
                            m.dropped(crate::metrics::DropReason::Bad);
                        }
                        if let Ok(mut w) = warnings.lock() {
                            if w.len() < 16 {
                                w.push(msg.clone());
                            }
                        }
                        if on_bad == OnBadFrame::Stop {
                            let _ = fatal.set(msg);
                            stop.store(true, Ordering::Relaxed);
                            break;
                        }
                        continue;
                    }
                };
                let (now_mono, now_wall) = now_ns();
                // A driver's timestamp is when the frame was captured: the wall clock of that
                // instant is now's, less the time since.
                let mono = captured.monotonic_ns.unwrap_or(now_mono).min(now_mono);
                let wall = now_wall.saturating_sub(now_mono - mono);
                seq += captured.missed;
                // The source's count is over its own life; the counters add up over runs.
                let driver_new = captured.driver_dropped.saturating_sub(driver_seen);
                driver_seen = captured.driver_dropped;
                counters
                    .driver_dropped
                    .fetch_add(driver_new, Ordering::Relaxed);
                if let Some(m) = &metrics {
                    m.frame_captured();
                    if driver_new > 0 {
                        m.driver_dropped(driver_new);
                    }
                }
                let info = FrameInfo {
                    sequence: seq,
                    resumed: captured.resumed,
                    capture_monotonic_ns: mono,
                    capture_wall_ns: wall,
                    recorded_ns: captured.recorded_ns,
                    driver_sequence: captured.driver_sequence,
                    driver_dropped: captured.driver_dropped,
                    pipeline_dropped: counters.dropped.load(Ordering::Relaxed) - base.dropped,
                    width: 0,
                    height: 0,
                    stride: 0,
                    format: PixelFormat::Rgb8,
                    exposure_s: captured.exposure_s,
                    gain: captured.gain,
                    wb_gains: [1.0; 3],
                    calibration_id: 0,
                    intrinsics: None,
                };
                seq += 1;
                counters.frames_in.fetch_add(1, Ordering::Relaxed);
                let took = t0.elapsed();
                stats.record(took, out.len());
                if let Some(m) = &metrics {
                    m.stage_time(crate::metrics::Stage::Source, took);
                }
                let msg = RawMsg {
                    pixels: captured.pixels,
                    info,
                };
                if live {
                    // Never block a live camera: make room by dropping the oldest waiting frame.
                    if out.send_dropping_oldest(msg).is_some() {
                        counters.dropped.fetch_add(1, Ordering::Relaxed);
                        if let Some(m) = &metrics {
                            m.dropped(crate::metrics::DropReason::Pipeline);
                        }
                    }
                } else if !out.send(msg, &stop) {
                    break;
                }
            }
            stats
        }));
    }

    // ISP stage threads. The first consumes RawMsg, the rest RgbMsg; the last owns the sink.
    let mut rgb_rx: Option<Arc<Link<RgbMsg>>> = None;
    let mut raw_rx = Some(raw_link);
    let mut make_sink = Some(make_sink);
    let last = steps.len() - 1;
    for (i, step) in steps.iter().copied().enumerate() {
        let terminal = i == last;
        let (tx, next_rx) = if terminal {
            (None, None)
        } else {
            let l = Arc::new(Link::<RgbMsg>::new(depth));
            (Some(Arc::clone(&l)), Some(l))
        };
        let input = if i == 0 {
            StageInput::Raw(raw_rx.take().expect("first stage"))
        } else {
            StageInput::Rgb(rgb_rx.take().expect("previous stage output"))
        };
        rgb_rx = next_rx;
        let ctx = StageCtx {
            plan: Arc::clone(&plan),
            runner: pool.runner(),
            stop: Arc::clone(&stop),
            counters: Arc::clone(&counters),
            fatal: Arc::clone(&fatal),
            rgb_pool: rgb_pool.clone(),
            on_bad: opts.on_bad_frame,
            warnings: Arc::clone(&warnings),
            recalibration: opts.recalibration.clone(),
            replan: opts.replan.clone(),
            stall_after: opts.stall_after_frames,
            metrics: opts.metrics.clone(),
            feedback: feedback.clone(),
            live,
        };
        let sink = if terminal { make_sink.take() } else { None };
        let name = match step {
            Step::Develop => "develop",
            Step::Denoise => "denoise",
            Step::Undistort => "undistort",
        };
        handles.push(spawn(name, move || {
            stage_loop(step, name, ctx, input, tx, sink)
        }));
    }

    // Sized up front: the source thread ends (and is joined) while later stages still run.
    let mut stages = Vec::with_capacity(handles.len());
    for h in handles {
        match h.join() {
            Ok(s) => stages.push(s),
            Err(_) => {
                let _ = fatal.set("a stage thread panicked".into());
            }
        }
    }
    let warnings = warnings.lock().map(|w| w.clone()).unwrap_or_default();
    let now = CountSnapshot::of(&counters);
    Ok(RunReport {
        frames_in: now.frames_in - base.frames_in,
        frames_out: now.frames_out - base.frames_out,
        frames_bad: now.bad - base.bad,
        frames_dropped: now.dropped - base.dropped,
        driver_dropped: now.driver_dropped - base.driver_dropped,
        frames_failed: now.failed - base.failed,
        wall: started.elapsed(),
        stages,
        error: fatal.get().cloned(),
        warnings,
    })
}

/// The counters at one instant.
struct CountSnapshot {
    frames_in: u64,
    frames_out: u64,
    bad: u64,
    dropped: u64,
    driver_dropped: u64,
    failed: u64,
}

impl CountSnapshot {
    fn of(c: &GraphCounters) -> Self {
        Self {
            frames_in: c.frames_in.load(Ordering::Relaxed),
            frames_out: c.frames_out.load(Ordering::Relaxed),
            bad: c.bad.load(Ordering::Relaxed),
            dropped: c.dropped.load(Ordering::Relaxed),
            driver_dropped: c.driver_dropped.load(Ordering::Relaxed),
            failed: c.failed.load(Ordering::Relaxed),
        }
    }
}

fn spawn(
    name: &str,
    f: impl FnOnce() -> StageStats + Send + 'static,
) -> std::thread::JoinHandle<StageStats> {
    std::thread::Builder::new()
        .name(format!("pinhole-{name}"))
        .spawn(f)
        .expect("spawning a stage thread")
}

enum StageInput {
    Raw(Arc<Link<RawMsg>>),
    Rgb(Arc<Link<RgbMsg>>),
}

struct StageCtx {
    plan: Arc<IspPlan>,
    runner: BandRunner,
    stop: Arc<AtomicBool>,
    counters: Arc<GraphCounters>,
    fatal: Arc<std::sync::OnceLock<String>>,
    rgb_pool: Pool<Vec<u8>>,
    on_bad: OnBadFrame,
    warnings: Arc<std::sync::Mutex<Vec<String>>>,
    recalibration: Option<Arc<RectificationSlot>>,
    replan: Option<Arc<PlanSlot>>,
    stall_after: Option<u64>,
    metrics: Option<Arc<crate::metrics::CameraMetrics>>,
    /// A live source that wants exposure statistics from the develop stage.
    feedback: Option<Arc<crate::sources::Feedback>>,
    /// Frames come from a camera: estimated white balance is smoothed over frames.
    live: bool,
}

fn stage_loop(
    step: Step,
    name: &'static str,
    ctx: StageCtx,
    input: StageInput,
    tx: Option<Arc<Link<RgbMsg>>>,
    make_sink: Option<SinkFactory>,
) -> StageStats {
    let mut stats = StageStats::new(name);
    // The develop stage may take a new plan between frames (`GraphOptions::replan`).
    let mut plan = Arc::clone(&ctx.plan);
    // Closing both links on the way out, whichever way that is, lets the neighbours finish:
    // the producer stops waiting for room, the consumer drains and ends.
    match &input {
        StageInput::Raw(l) => l.register_consumer(),
        StageInput::Rgb(l) => l.register_consumer(),
    }
    let _close_in_raw = match &input {
        StageInput::Raw(l) => Some(CloseOnDrop(&**l)),
        StageInput::Rgb(_) => None,
    };
    let _close_in_rgb = match &input {
        StageInput::Rgb(l) => Some(CloseOnDrop(&**l)),
        StageInput::Raw(_) => None,
    };
    if let Some(t) = &tx {
        t.register_producer();
    }
    let _close_out = tx.as_deref().map(CloseOnDrop);
    let fail = |msg: String| {
        let _ = ctx.fatal.set(msg);
        ctx.stop.store(true, Ordering::Relaxed);
    };
    // A frame that cannot be developed: counted, kept for the report (the first few), and
    // the run ends when `on_bad_frame = "stop"` (returns true then).
    let bad_frame = |msg: String| {
        ctx.counters.note_bad(&msg);
        if let Some(m) = &ctx.metrics {
            m.dropped(crate::metrics::DropReason::Bad);
        }
        if ctx.on_bad == OnBadFrame::Stop {
            fail(msg);
            return true;
        }
        if let Ok(mut w) = ctx.warnings.lock() {
            if w.len() < 16 {
                w.push(msg);
            }
        }
        false
    };
    let mut sink = match make_sink.map(|f| f()) {
        None => None,
        Some(Ok(s)) => Some(s),
        Some(Err(e)) => {
            fail(format!("sink: {e}"));
            return stats;
        }
    };
    // Stage-owned scratch, allocated once.
    let mut plane = if step == Step::Develop {
        vec![0f32; plan.plane_len()]
    } else {
        Vec::new()
    };
    let mut dev_scratch: Vec<DevelopScratch> = if step == Step::Develop {
        (0..plan.bands).map(|_| plan.develop_scratch()).collect()
    } else {
        Vec::new()
    };
    let mut den_scratch = if step == Step::Denoise {
        (0..plan.bands).map(|_| plan.denoise_scratch()).collect()
    } else {
        Vec::new()
    };
    // Only undistortion changes the size (when it is off, the output size is the input's).
    let (out_w, out_h) = if step == Step::Undistort {
        plan.output_size()
    } else {
        (plan.width, plan.height)
    };
    let out_len = out_w * out_h * 3;
    let stopped = || ctx.stop.load(Ordering::Relaxed);
    // MJPEG webcams: one decoder per stream, its buffers reused.
    let mut mjpeg = crate::isp::mjpeg::MjpegDecoder::new();
    // Live video: estimated white balance follows the scene over ~8 frames, so it does not
    // flicker from frame to frame.
    let mut wb_smoother = (ctx.live && step == Step::Develop)
        .then(|| crate::isp::wb_smoothing::GainSmoother::new(8.0, 0.0).ok())
        .flatten();
    // The calibration this stage undistorts with; a new one may arrive between frames.
    let mut rect = plan.rectification.clone();

    loop {
        // Receive.
        let (raw, rgb, mut info, queued) = match &input {
            StageInput::Raw(rx) => {
                let q = rx.len();
                let received = match sink.as_mut() {
                    Some(s) => rx.recv_idle(&ctx.stop, &mut || s.idle()),
                    None => rx.recv(&ctx.stop),
                };
                match received {
                    Some(m) => (Some(m.pixels), None, m.info, q),
                    None => break,
                }
            }
            StageInput::Rgb(rx) => {
                let q = rx.len();
                let received = match sink.as_mut() {
                    Some(s) => rx.recv_idle(&ctx.stop, &mut || s.idle()),
                    None => rx.recv(&ctx.stop),
                };
                match received {
                    Some(m) => {
                        let info = m.info.clone();
                        (None, Some(m), info, q)
                    }
                    None => break,
                }
            }
        };
        if step == Step::Develop {
            if let Some(new) = ctx.replan.as_deref().and_then(PlanSlot::take) {
                // Scratch is sized by the plan (its method and size): made again, once per
                // reload, never per frame.
                plane = vec![0f32; new.plane_len()];
                dev_scratch = (0..new.bands).map(|_| new.develop_scratch()).collect();
                wb_smoother = (ctx.live)
                    .then(|| crate::isp::wb_smoothing::GainSmoother::new(8.0, 0.0).ok())
                    .flatten();
                plan = new;
                ctx.counters.replanned.fetch_add(1, Ordering::Relaxed);
            }
            if let Some(n) = ctx.stall_after {
                if ctx.counters.frames_in.load(Ordering::Relaxed) > n {
                    // The hook's hung stage: no more frames, but a clean stop still works.
                    while !stopped() {
                        std::thread::sleep(Duration::from_millis(20));
                    }
                    break;
                }
            }
        }
        let t0 = Instant::now();
        let mut params: Option<FrameParams> = None;
        // The RAW view of a decoded frame or of a driver's buffer, read in place.
        let image: Option<RawImage> = match &raw {
            Some(Pixels::Decoded(f)) => Some(f.image()),
            Some(Pixels::Buffer(b)) => b.raw_image(),
            None => None,
        };
        // Or the developed view of a webcam's buffer.
        let video: Option<VideoImage> = match &raw {
            Some(Pixels::Buffer(b)) if plan.video.is_some() => b.video_image(),
            _ => None,
        };
        if video.is_some() {
            params = Some(plan.video_params());
        } else if raw.is_some() && image.is_none() {
            ctx.counters
                .note_bad("the source's buffer is not the kind the plan was made for");
            fail(format!(
                "frame {}: the source's buffer is not the kind the plan was made for",
                info.sequence
            ));
            break;
        }
        if let Some(frame) = &image {
            if let Some(fb) = &ctx.feedback {
                if let Ok(stats) = crate::isp::exposure::ExposureStats::measure(frame) {
                    fb.offer(stats);
                }
            }
            match plan.frame_params_smoothed(frame, wb_smoother.as_mut()) {
                Ok(p) => {
                    info.wb_gains = p.gains;
                    params = Some(p);
                }
                Err(e) => {
                    if bad_frame(format!("frame {}: {e}", info.sequence)) {
                        break;
                    }
                    continue;
                }
            }
        }
        info.width = out_w as u32;
        info.height = out_h as u32;
        info.stride = (out_w * 3) as u32;
        if step == Step::Undistort {
            if let Some(new) = ctx
                .recalibration
                .as_deref()
                .and_then(RectificationSlot::take)
            {
                if let Some(s) = sink.as_mut() {
                    if let Err(e) = s.rectification_changed(&new) {
                        if let Ok(mut w) = ctx.warnings.lock() {
                            if w.len() < 16 {
                                w.push(format!("new calibration: {e}"));
                            }
                        }
                    }
                }
                rect = Some(new);
            }
            if let Some(r) = &rect {
                info.calibration_id = r.calibration_id;
                let k = r.new_intrinsics;
                info.intrinsics = Some([k.fx, k.fy, k.cx, k.cy]);
            }
        }
        let sigma = params
            .as_ref()
            .and_then(|p| p.sigma)
            .or(rgb.as_ref().and_then(|m| m.sigma));

        // Output buffer: the sink's loan on the last stage, a pooled buffer otherwise.
        let mut pooled = None;
        let out: &mut [u8] = match sink.as_mut() {
            Some(s) => match s.loan(out_len) {
                Ok(b) => b,
                Err(e) => {
                    ctx.counters.failed.fetch_add(1, Ordering::Relaxed);
                    fail(format!("sink: {e}"));
                    break;
                }
            },
            None => match ctx.rgb_pool.take(&stopped) {
                Some(b) => &mut pooled.insert(b)[..],
                None => break,
            },
        };

        match step {
            Step::Develop => {
                let p = params.as_ref().expect("params for RAW");
                if let Some(v) = &video {
                    if let Err(e) = plan.convert_video(&ctx.runner, v, out, &mut mjpeg) {
                        // A corrupt webcam frame: counted and skipped, the stream goes on.
                        if let Some(s) = sink.as_mut() {
                            s.discard();
                        }
                        if bad_frame(format!("frame {}: {e}", info.sequence)) {
                            break;
                        }
                        continue;
                    }
                } else {
                    let frame = image.as_ref().expect("develop gets RAW");
                    plan.develop(&ctx.runner, frame, p, &mut plane, out, &mut dev_scratch);
                }
            }
            Step::Denoise => {
                let m = rgb.as_ref().expect("denoise gets RGB");
                plan.denoise(
                    &ctx.runner,
                    &m.buf,
                    sigma.unwrap_or(0.0),
                    out,
                    &mut den_scratch,
                );
            }
            Step::Undistort => {
                let m = rgb.as_ref().expect("undistort gets RGB");
                match &rect {
                    Some(r) => plan.remap(&ctx.runner, r, &m.buf, out),
                    None => out.copy_from_slice(&m.buf),
                }
            }
        }
        // Input buffers go back to their pool before we wait on the next stage.
        drop(rgb);
        drop(raw);
        let took = t0.elapsed();
        stats.record(took, queued);
        if let Some(m) = &ctx.metrics {
            let stage = match step {
                Step::Develop => crate::metrics::Stage::Develop,
                Step::Denoise => crate::metrics::Stage::Denoise,
                Step::Undistort => crate::metrics::Stage::Undistort,
            };
            m.stage_time(stage, took);
        }

        if let Some(s) = sink.as_mut() {
            let t_pub = Instant::now();
            match s.commit(&info) {
                Ok(()) => {
                    ctx.counters.frames_out.fetch_add(1, Ordering::Relaxed);
                    if let Some(m) = &ctx.metrics {
                        m.stage_time(crate::metrics::Stage::Publish, t_pub.elapsed());
                        let now = crate::clock::monotonic_ns();
                        m.frame_published(Duration::from_nanos(
                            now.saturating_sub(info.capture_monotonic_ns),
                        ));
                    }
                }
                Err(e) => {
                    ctx.counters.failed.fetch_add(1, Ordering::Relaxed);
                    if let Some(m) = &ctx.metrics {
                        m.dropped(crate::metrics::DropReason::Failed);
                    }
                    fail(format!("sink: {e}"));
                    break;
                }
            }
        } else if let (Some(tx), Some(buf)) = (&tx, pooled) {
            if !tx.send(RgbMsg { buf, info, sigma }, &ctx.stop) {
                break;
            }
        }
    }
    stats
}
