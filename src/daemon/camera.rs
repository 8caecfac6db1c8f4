//! One camera of the daemon: a thread that opens the camera's source, runs its graph into its
//! publisher, and opens it again when the stream must change or fails. What the rest of the
//! daemon sees of it (`CameraShared`) is atomics and small locks, read by the supervisor for
//! the status line, the watchdog and the metrics.
//!
//! A camera that cannot be opened is *waiting* (a V4L2 device: unplugged, not yet enumerated)
//! or *failed* (a recording that is not there); either is tried again every `RETRY_INTERVAL`.
//! One camera's failure never touches the others: each has its own threads, queues, pools and
//! publisher; only the band workers of the heavy stages are shared.
//!
//! A graph that stops making progress (frames went in, none came out for the stall window) is
//! the supervisor's to notice; it asks this camera's thread to stop that graph and open it
//! again (`restart_stalled`). A stage that truly hangs cannot be stopped from outside in Rust,
//! so when the graph does not end within `HUNG_AFTER` the camera is marked *failed* (hung) and
//! left alone: its threads stay blocked, the other cameras and the watchdog go on, and only a
//! restart of the service brings it back.
//!
//! A reload that needs a new stream is a *trial*: the new config becomes the camera's only once
//! its graph has published a first frame. A recording, or a V4L2 device other than the running
//! one, is opened first on a helper thread while the old graph still runs, so a source that
//! cannot be opened is refused without a gap in the old stream. The same V4L2 device cannot be
//! configured while it streams: then the old graph is stopped, the new config tried, and on
//! failure the old config opened again. Either way a refusal keeps the old config and is
//! answered to the supervisor (`answer`), which reports it in the reload's answer.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::config::{Config, Encoding};
use crate::error::Result;
use crate::frame::RawFrame;
use crate::geometry::CameraInfo;
use crate::graph::bands::BandPool;
use crate::graph::pipeline::{self, GraphCounters, GraphOptions, PlanSlot, RectificationSlot};
use crate::graph::recalibrate::CalibrationWatch;
use crate::graph::sink::{FrameInfo, FrameSink};
use crate::isp::plan::{IspPlan, Rectification};
use crate::share::encoded::{spawn_encoder, EncoderOptions};
use crate::share::{CameraInfoMsg, Codec, PublishOptions, Publisher};
use crate::sources::{FrameSource, SourceState, SourceStatus};

use super::log::{Level, Log};

/// How long a camera that could not be opened waits before it tries again.
pub const RETRY_INTERVAL: Duration = Duration::from_secs(1);
/// A graph asked to stop after a stall that has not ended after this long has a hung stage.
pub const HUNG_AFTER: Duration = Duration::from_secs(5);

/// What the daemon gives every camera.
#[derive(Clone)]
pub struct CameraContext {
    pub log: Arc<Log>,
    pub band_pool: Arc<BandPool>,
    /// Stop after this many frames (`pinhole run --frames`).
    pub frames: Option<u64>,
    /// The stalled-graph test hook (`PINHOLE_TEST_STALL_AFTER_FRAMES`): the first graph of
    /// each camera it names (`PINHOLE_TEST_STALL_CAMERAS`, all when unset) stops making
    /// progress after this many frames.
    pub stall_after_frames: Option<u64>,
    pub stall_cameras: Option<Vec<String>>,
    /// The `[metrics]` the endpoint was started with (a reload cannot move it).
    pub metrics_config: crate::metrics::MetricsConfig,
    /// The `[ros2]` the daemon's Zenoh session was opened with (a reload cannot change it).
    pub ros2_config: crate::ros2::Ros2Config,
    /// The `[foxglove]` the live view was started with.
    pub foxglove_config: crate::view::FoxgloveConfig,
    /// The preview page or the Foxglove view is on: each camera has a view bridge, one more
    /// subscriber of its frames and of its JPEG stream.
    pub viewer: bool,
    /// The daemon's ROS 2 node, when `[ros2]` is enabled.
    #[cfg(feature = "ros2")]
    pub ros2: Option<Arc<crate::ros2::bridge::Ros2Node>>,
}

impl CameraContext {
    /// Whether this camera's frames go to ROS 2 (one more subscriber of its frames, and of its
    /// JPEG stream when it has one).
    pub fn ros2_bridge(&self, cfg: &Config) -> bool {
        ros2_bridge(&self.ros2_config, cfg)
    }

    /// The daemon's own subscribers of a camera's frames besides its encoder (the ROS 2 and
    /// view bridges), which its services are sized for on top of the users'.
    pub fn own_subscribers(&self, cfg: &Config) -> usize {
        usize::from(self.ros2_bridge(cfg)) + usize::from(self.viewer)
    }
}

/// Whether a camera configured as `cfg` goes to ROS 2 under `[ros2]` = `ros2`.
pub fn ros2_bridge(ros2: &crate::ros2::Ros2Config, cfg: &Config) -> bool {
    ros2.enabled && cfg.publish.ros2 && cfg!(feature = "ros2")
}

/// How to plan again for the same stream with other settings.
#[derive(Clone)]
enum Recipe {
    /// The recording's first frame and its own calibration (used when the config names none).
    Replay(Arc<RawFrame>, Option<PathBuf>),
    #[cfg_attr(not(feature = "v4l2"), allow(dead_code))]
    Stream(crate::sources::buffer::StreamFormat),
}

impl Recipe {
    /// The calibration file `cfg` undistorts with for this stream.
    fn calibration(&self, cfg: &Config) -> Option<PathBuf> {
        let recorded = match self {
            Recipe::Replay(_, c) => c.as_deref(),
            Recipe::Stream(_) => None,
        };
        crate::app::calibration_path(cfg, recorded).map(PathBuf::from)
    }

    fn plan(&self, cfg: &Config) -> Result<IspPlan> {
        let calibration = self
            .calibration(cfg)
            .as_deref()
            .map(CameraInfo::load)
            .transpose()?;
        match self {
            Recipe::Replay(first, _) => {
                IspPlan::new(&cfg.isp, &first.image(), calibration, cfg.graph.threads)
            }
            Recipe::Stream(format) => crate::app::plan_for_stream(cfg, format, calibration),
        }
    }
}

/// What a running graph lends the supervisor for a reload.
struct Running {
    plan: Arc<IspPlan>,
    recipe: Recipe,
    replan: Arc<PlanSlot>,
    recalibration: Arc<RectificationSlot>,
    graph_stop: Arc<AtomicBool>,
    source_status: Option<Arc<SourceStatus>>,
    #[cfg(feature = "v4l2")]
    controls: Option<Arc<crate::sources::v4l2::ControlMailbox>>,
    /// The calibration file followed, its watcher's stop flag and "look now" flag.
    watch: Option<(PathBuf, Arc<AtomicBool>, Arc<AtomicBool>)>,
    frames_at_start: u64,
}

/// A camera as the supervisor sees it.
pub struct CameraShared {
    pub name: String,
    /// What the Prometheus endpoint shows of this camera.
    pub metrics: Arc<crate::metrics::CameraMetrics>,
    pub counters: Arc<GraphCounters>,
    /// The runner's own state; while a graph runs, the source's state refines it.
    state: AtomicU8,
    reason: Mutex<String>,
    /// Times the camera's graph was started again (reload, failure).
    pub restarts: AtomicU64,
    pub subscribers: AtomicUsize,
    stop: AtomicBool,
    restart: AtomicBool,
    config: Mutex<Config>,
    running: Mutex<Option<Running>>,
    /// The stall tracker: when the graph last made progress (ns, CLOCK_MONOTONIC), and the
    /// published and entered frame counts then.
    progress: Mutex<(u64, u64, u64)>,
    /// A reload's new config for the camera thread to take (see the module doc).
    pending: Mutex<Option<Switch>>,
    /// The trial the running graph is: confirmed by its first published frame.
    trial: Mutex<Option<Trial>>,
    /// Answers to reload requests: (request id, Ok(what was done) or Err(why refused)).
    answers: Mutex<Vec<(u64, std::result::Result<String, String>)>>,
    /// When the supervisor asked a stalled graph to stop (ns), 0 when it did not.
    stall_stop_ns: AtomicU64,
    /// The graph did not stop when asked: a hung stage (reason in `reason`).
    hung: AtomicBool,
    /// Graphs that were restarted after a stall.
    pub stall_restarts: AtomicU64,
}

/// A new config handed to the camera thread by a reload.
struct Switch {
    id: u64,
    config: Config,
    /// The new source, opened while the old graph still ran.
    opened: Option<Opened>,
}

/// The new config being tried: it replaces the camera's config at its first published frame.
struct Trial {
    id: u64,
    config: Config,
}

/// A camera and its thread.
pub struct Camera {
    pub shared: Arc<CameraShared>,
    thread: Option<JoinHandle<()>>,
}

impl Camera {
    pub fn start(
        name: &str,
        config: Config,
        ctx: CameraContext,
        metrics: Arc<crate::metrics::CameraMetrics>,
    ) -> std::io::Result<Self> {
        let shared = Arc::new(CameraShared {
            name: name.to_string(),
            metrics,
            counters: Arc::new(GraphCounters::default()),
            state: AtomicU8::new(SourceState::Starting as u8),
            reason: Mutex::new(String::new()),
            restarts: AtomicU64::new(0),
            subscribers: AtomicUsize::new(0),
            stop: AtomicBool::new(false),
            restart: AtomicBool::new(false),
            config: Mutex::new(config),
            running: Mutex::new(None),
            progress: Mutex::new((crate::clock::monotonic_ns(), 0, 0)),
            pending: Mutex::new(None),
            trial: Mutex::new(None),
            answers: Mutex::new(Vec::new()),
            stall_stop_ns: AtomicU64::new(0),
            hung: AtomicBool::new(false),
            stall_restarts: AtomicU64::new(0),
        });
        let s = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name(format!("pinhole-cam-{name}"))
            .spawn(move || runner(s, ctx))?;
        Ok(Self {
            shared,
            thread: Some(thread),
        })
    }

    /// Asks the camera to stop (its graph finishes the frames in flight).
    pub fn request_stop(&self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Ok(r) = self.shared.running.lock() {
            if let Some(r) = r.as_ref() {
                r.graph_stop.store(true, Ordering::Relaxed);
            }
        }
    }

    /// Whether the camera's thread has ended (stopped, or its source ended for good).
    pub fn finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }

    /// Stops the camera and waits for its thread until `until`; false when it has not ended
    /// by then (a hung stage: the thread is left behind, blocked, and goes with the process).
    pub fn join_until(mut self, until: Instant) -> bool {
        self.request_stop();
        let Some(t) = self.thread.take() else {
            return true;
        };
        while !t.is_finished() {
            if Instant::now() >= until {
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = t.join();
        true
    }
}

/// What a reload did to one camera.
#[derive(Debug, PartialEq, Eq)]
pub enum Applied {
    Nothing,
    /// Applied in the running graph from the next frame (what, for the log).
    Live(String),
    /// The graph (and stream) is started again with the new config.
    Restarted(String),
    /// The stream is being changed: the answer comes later through `take_answer` (why).
    Pending(String),
}

impl CameraShared {
    pub fn state(&self) -> SourceState {
        let own = SourceState::from_u8(self.state.load(Ordering::Relaxed));
        if own != SourceState::Streaming {
            return own;
        }
        let running = self.running.lock().ok();
        let Some(r) = running.as_ref().and_then(|r| r.as_ref()) else {
            return SourceState::Starting;
        };
        if let Some(st) = &r.source_status {
            if st.state() == SourceState::Waiting {
                return SourceState::Waiting;
            }
        }
        if self.counters.frames_out.load(Ordering::Relaxed) > r.frames_at_start {
            SourceState::Streaming
        } else {
            SourceState::Starting
        }
    }

    /// Times the live source found its device again after losing it.
    pub fn reconnects(&self) -> u64 {
        self.source_count(|s| &s.reconnects)
    }

    /// Times the live source restarted a stream that stopped delivering.
    pub fn stream_restarts(&self) -> u64 {
        self.source_count(|s| &s.restarts)
    }

    /// One of the running source's counters (0 without a live source).
    fn source_count(&self, which: impl Fn(&SourceStatus) -> &AtomicU64) -> u64 {
        self.running
            .lock()
            .ok()
            .and_then(|r| {
                r.as_ref()
                    .and_then(|r| r.source_status.as_ref())
                    .map(|s| which(s).load(Ordering::Relaxed))
            })
            .unwrap_or(0)
    }

    pub fn reason(&self) -> String {
        if let Ok(r) = self.running.lock() {
            if let Some(st) = r.as_ref().and_then(|r| r.source_status.as_ref()) {
                if st.state() == SourceState::Waiting {
                    return st.reason();
                }
            }
        }
        self.reason.lock().map(|r| r.clone()).unwrap_or_default()
    }

    fn set_state(&self, state: SourceState, reason: &str) {
        self.state.store(state as u8, Ordering::Relaxed);
        if let Ok(mut r) = self.reason.lock() {
            r.clear();
            r.push_str(reason);
        }
    }

    /// How long the running graph has been stuck: frames went into it and none was published
    /// since. Zero when no graph runs (opening, waiting, failed, ended) and while the graph
    /// only waits for its source: a camera that delivers nothing is its source's to handle
    /// (a V4L2 source restarts its own stalled stream), not a stalled graph. Frames "in" the
    /// graph are those entered less those published, dropped or failed (bad frames are
    /// subtracted too, which may hide a stall that begins with a burst of bad frames).
    pub fn graph_stalled_for(&self, now_ns: u64) -> Duration {
        let c = &self.counters;
        let out = c.frames_out.load(Ordering::Relaxed);
        let entered = c.frames_in.load(Ordering::Relaxed);
        let left = out
            + c.dropped.load(Ordering::Relaxed)
            + c.failed.load(Ordering::Relaxed)
            + c.bad.load(Ordering::Relaxed);
        let running = self.running.lock().map(|r| r.is_some()).unwrap_or(false);
        let waiting = running && self.state() == SourceState::Waiting;
        let Ok(mut p) = self.progress.lock() else {
            return Duration::ZERO;
        };
        let idle = entered == p.2 && entered <= left;
        if !running || waiting || out != p.1 || idle {
            *p = (now_ns, out, entered);
        }
        Duration::from_nanos(now_ns.saturating_sub(p.0))
    }

    /// Whether a graph runs and has published since it started (else it is still starting).
    pub fn has_published(&self) -> bool {
        let Ok(r) = self.running.lock() else {
            return false;
        };
        r.as_ref()
            .is_some_and(|r| self.counters.frames_out.load(Ordering::Relaxed) > r.frames_at_start)
    }

    /// Starts counting the stall window afresh (after a reload or restart).
    fn progress_now(&self) {
        if let Ok(mut p) = self.progress.lock() {
            *p = (
                crate::clock::monotonic_ns(),
                self.counters.frames_out.load(Ordering::Relaxed),
                self.counters.frames_in.load(Ordering::Relaxed),
            );
        }
    }

    /// The supervisor found the graph stalled: stop it so that the camera thread opens it
    /// again. Returns false when a stop was already asked (see `stall_stop_age`).
    pub fn restart_stalled(&self) -> bool {
        if self.stall_stop_ns.load(Ordering::Relaxed) != 0 {
            return false;
        }
        self.stall_stop_ns
            .store(crate::clock::monotonic_ns().max(1), Ordering::Relaxed);
        self.restart.store(true, Ordering::Relaxed);
        if let Ok(r) = self.running.lock() {
            if let Some(r) = r.as_ref() {
                r.graph_stop.store(true, Ordering::Relaxed);
            }
        }
        true
    }

    /// How long ago a stalled graph was asked to stop, while it has not ended.
    pub fn stall_stop_age(&self, now_ns: u64) -> Option<Duration> {
        match self.stall_stop_ns.load(Ordering::Relaxed) {
            0 => None,
            t => Some(Duration::from_nanos(now_ns.saturating_sub(t))),
        }
    }

    /// The stalled graph did not end when asked: a stage hangs. The camera is failed until
    /// the service restarts (or the graph ends after all, which the camera thread notices).
    pub fn mark_hung(&self, reason: &str) {
        if !self.hung.swap(true, Ordering::Relaxed) {
            self.set_state(SourceState::Failed, reason);
        }
    }

    pub fn is_hung(&self) -> bool {
        self.hung.load(Ordering::Relaxed)
    }

    /// The answer to reload request `id`, once the camera has one.
    pub fn take_answer(&self, id: u64) -> Option<std::result::Result<String, String>> {
        let mut a = self.answers.lock().ok()?;
        let i = a.iter().position(|(i, _)| *i == id)?;
        Some(a.swap_remove(i).1)
    }

    fn answer(&self, id: u64, result: std::result::Result<String, String>) {
        if let Ok(mut a) = self.answers.lock() {
            a.push((id, result));
        }
    }

    /// The supervisor gave up waiting for request `id`: a switch not yet taken is withdrawn, a
    /// trial running is stopped (the camera thread then goes back to the old config).
    pub fn abandon(&self, id: u64) {
        if let Ok(mut p) = self.pending.lock() {
            if p.as_ref().is_some_and(|s| s.id == id) {
                *p = None;
                return;
            }
        }
        let running_trial = self
            .trial
            .lock()
            .map(|t| t.as_ref().is_some_and(|t| t.id == id))
            .unwrap_or(false);
        if running_trial {
            if let Ok(r) = self.running.lock() {
                if let Some(r) = r.as_ref() {
                    r.graph_stop.store(true, Ordering::Relaxed);
                }
            }
        }
    }

    /// The sink's first frame of a graph: a trial running is confirmed, its config kept.
    fn first_frame_published(&self) {
        let Ok(mut t) = self.trial.lock() else {
            return;
        };
        if let Some(t) = t.take() {
            if let Ok(mut c) = self.config.lock() {
                *c = t.config;
            }
            self.answer(t.id, Ok("new stream publishing".into()));
        }
    }

    /// Gives the camera thread a new config (and maybe its opened source) and stops the
    /// running graph so that the thread takes it.
    fn hand_over(&self, switch: Switch) {
        if let Ok(mut p) = self.pending.lock() {
            *p = Some(switch);
        }
        self.restart.store(true, Ordering::Relaxed);
        if let Ok(r) = self.running.lock() {
            if let Some(r) = r.as_ref() {
                r.graph_stop.store(true, Ordering::Relaxed);
            }
        }
    }

    pub fn config(&self) -> Config {
        self.config
            .lock()
            .map(|c| c.clone())
            .unwrap_or_else(|e| e.into_inner().clone())
    }

    /// The frame interval the source announced (0 if unknown): a slow camera is not stalled.
    pub fn frame_interval(&self) -> Duration {
        let cfg = self.config();
        let fps = cfg
            .source
            .v4l2
            .as_ref()
            .and_then(|v| v.fps)
            .or(cfg.source.rate)
            .unwrap_or(0.0);
        if fps > 0.0 {
            Duration::from_secs_f64(1.0 / fps)
        } else {
            Duration::ZERO
        }
    }

    /// Asks the calibration watcher to look at its file now (SIGHUP).
    pub fn poke_calibration(&self) {
        if let Ok(r) = self.running.lock() {
            if let Some((_, _, hup)) = r.as_ref().and_then(|r| r.watch.as_ref()) {
                hup.store(true, Ordering::Relaxed);
            }
        }
    }

    /// Applies a new config: in the running graph when it can (ISP settings, controls, a
    /// calibration), else by a new stream (`Applied::Pending`: the answer, applied or refused,
    /// comes through `take_answer(id)`). A new config whose plan cannot be made is refused
    /// (the error), and the running one kept.
    pub fn reconfigure(
        self: &Arc<Self>,
        new: Config,
        id: u64,
        ctx: &CameraContext,
    ) -> Result<Applied> {
        let old = self.config();
        if old == new {
            return Ok(Applied::Nothing);
        }
        let restart = |why: String| {
            if let Ok(mut c) = self.config.lock() {
                *c = new.clone();
            }
            self.restart.store(true, Ordering::Relaxed);
            if let Ok(r) = self.running.lock() {
                if let Some(r) = r.as_ref() {
                    r.graph_stop.store(true, Ordering::Relaxed);
                }
            }
            Ok(Applied::Restarted(why))
        };
        let running = self.running.lock().map(|r| r.is_some()).unwrap_or(false);
        if let Some(why) = needs_new_stream(&old, &new) {
            if !running || self.is_hung() || self.state() == SourceState::Waiting {
                // Nothing publishes that the new config could break (a camera waiting for its
                // device must not have the reload refused because it is unplugged): the next
                // attempt uses it.
                return restart(format!("{why}; not streaming, the next start uses it"));
            }
            if can_open_beside(&old, &new) {
                // Opened on a thread of its own (a recording is preloaded, which takes time)
                // while the supervisor keeps pinging and the old graph keeps publishing.
                let shared = Arc::clone(self);
                let ctx = ctx.clone();
                let spawned = std::thread::Builder::new()
                    .name(format!("pinhole-open-{}", self.name))
                    .spawn(move || match open(&new, &shared.name, &ctx) {
                        Ok(opened) => shared.hand_over(Switch {
                            id,
                            config: new,
                            opened: Some(opened),
                        }),
                        Err(e) => {
                            shared.answer(id, Err(format!("cannot open the new source: {e}")))
                        }
                    });
                if let Err(e) = spawned {
                    return Err(crate::error::Error::Invalid(format!(
                        "cannot start a thread to open the new source: {e}"
                    )));
                }
                return Ok(Applied::Pending(format!(
                    "{why}, opened beside the running one"
                )));
            }
            self.hand_over(Switch {
                id,
                config: new,
                opened: None,
            });
            return Ok(Applied::Pending(format!(
                "{why}, the device is stopped for it and reopened with the old config if the \
                 new one fails"
            )));
        }
        let mut running = self.running.lock().unwrap_or_else(|e| e.into_inner());
        let Some(r) = running.as_mut() else {
            // Not streaming (waiting, failed): the next attempt uses the new config.
            drop(running);
            return restart("not running: the next start uses it".into());
        };
        let mut done = Vec::new();
        if old.isp != new.isp {
            let plan = r.recipe.plan(&new)?;
            if !r.plan.same_stages(&plan) {
                drop(running);
                return restart(
                    "the ISP settings change the graph's stages (denoise, undistortion or the \
                     output size)"
                        .into(),
                );
            }
            let plan = Arc::new(plan);
            let new_calibration = r.recipe.calibration(&new);
            if rect_changed(&r.plan, &plan) {
                if let Some(rect) = &plan.rectification {
                    r.recalibration.offer(Arc::clone(rect));
                }
            }
            r.replan.offer(Arc::clone(&plan));
            r.plan = plan;
            done.push("ISP settings");
            // A different calibration file: follow that one from now on.
            if r.watch.as_ref().map(|w| &w.0) != new_calibration.as_ref() {
                if let Some((_, stop, _)) = r.watch.take() {
                    stop.store(true, Ordering::Relaxed);
                }
                if let Some(file) = new_calibration {
                    r.watch = start_watch(&self.name, &file, &r.plan, &r.recalibration, None);
                }
                done.push("calibration file");
            }
        }
        #[cfg(feature = "v4l2")]
        {
            let controls = |c: &Config| c.source.v4l2.as_ref().map(|v| v.controls.clone());
            if controls(&old) != controls(&new) {
                if let (Some(mb), Some(v)) = (&r.controls, &new.source.v4l2) {
                    mb.send(
                        v.controls
                            .iter()
                            .map(|(k, v)| (k.clone(), v.clone()))
                            .collect(),
                    );
                    done.push("camera controls");
                }
            }
        }
        drop(running);
        if let Ok(mut c) = self.config.lock() {
            *c = new;
        }
        self.progress_now();
        Ok(Applied::Live(done.join(", ")))
    }
}

fn rect_changed(a: &IspPlan, b: &IspPlan) -> bool {
    let id = |p: &IspPlan| {
        p.rectification.as_ref().map(|r: &Arc<Rectification>| {
            (r.calibration_id, r.new_intrinsics.fx, r.new_intrinsics.fy)
        })
    };
    id(a) != id(b)
}

/// Which part of a config change needs the stream opened again (None: it can be applied to
/// the running graph).
fn needs_new_stream(old: &Config, new: &Config) -> Option<String> {
    let mut a = old.clone();
    let b = new.clone();
    // What the running graph can take: ISP settings and camera controls.
    a.isp = b.isp.clone();
    if let (Some(va), Some(vb)) = (a.source.v4l2.as_mut(), b.source.v4l2.as_ref()) {
        va.controls = vb.controls.clone();
    }
    if a == b {
        return None;
    }
    let what = [
        (a.source != b.source, "source"),
        (a.graph != b.graph, "graph"),
        (a.output != b.output, "output"),
        (a.publish != b.publish, "publish"),
    ]
    .iter()
    .filter(|(changed, _)| *changed)
    .map(|(_, name)| *name)
    .collect::<Vec<_>>()
    .join(", ");
    Some(format!("[{what}] changed"))
}

/// Whether the new config's source can be opened while the old one streams: a recording
/// always (files are only read), a V4L2 camera only when it is another device (the running one
/// refuses a second configuration while it streams).
fn can_open_beside(old: &Config, new: &Config) -> bool {
    match (&old.source.v4l2, &new.source.v4l2) {
        (_, None) => true,
        (Some(a), Some(b)) => a.device != b.device,
        (None, Some(_)) => true,
    }
}

/// A source opened for a camera, with what a reload needs.
struct Opened {
    plan: Arc<IspPlan>,
    source: Box<dyn FrameSource>,
    calibration: Option<PathBuf>,
    recipe: Recipe,
    #[cfg(feature = "v4l2")]
    controls: Option<Arc<crate::sources::v4l2::ControlMailbox>>,
}

fn open(cfg: &Config, name: &str, ctx: &CameraContext) -> Result<Opened> {
    if cfg.source.v4l2.is_some() {
        return open_camera(cfg, name, ctx);
    }
    let path = cfg.source.path.clone().ok_or_else(|| {
        crate::error::Error::config(
            "source.path",
            "not set: name a recording to replay or configure [source.v4l2]",
        )
    })?;
    // Said plainly: this is what STATUS= shows for the camera.
    if !path.exists() {
        return Err(crate::error::Error::Invalid(format!(
            "recording {} not found (source.path): record one with `pinhole record` or fix \
             the path",
            path.display()
        )));
    }
    let prepared = crate::app::prepare_replay(cfg, &path, ctx.frames)?;
    Ok(Opened {
        plan: prepared.plan,
        source: Box::new(prepared.source),
        calibration: prepared.calibration,
        recipe: Recipe::Replay(prepared.first, prepared.recorded_calibration),
        #[cfg(feature = "v4l2")]
        controls: None,
    })
}

#[cfg(feature = "v4l2")]
fn open_camera(cfg: &Config, name: &str, ctx: &CameraContext) -> Result<Opened> {
    let log = Arc::clone(&ctx.log);
    let cam = name.to_string();
    let say: Arc<dyn Fn(&str) + Send + Sync> =
        Arc::new(move |line: &str| log.write(Level::Notice, Some(&cam), Some("source"), line));
    let prepared = crate::app::prepare_camera(cfg, name, say)?;
    if let Some((path, id)) = prepared.source.node() {
        let fps = prepared.source.frame_interval_s();
        ctx.log.info(
            Some(name),
            &format!(
                "camera {} ({id}): {} {}x{} at {:.2} fps",
                path.display(),
                crate::sources::fourcc::name(prepared.source.fourcc()).trim_end(),
                prepared.plan.width,
                prepared.plan.height,
                if fps > 0.0 { 1.0 / fps } else { 0.0 }
            ),
        );
    }
    let recipe = Recipe::Stream(prepared.source.stream_format().clone());
    let source = prepared.source.with_limit(ctx.frames);
    let controls = Some(source.controls());
    Ok(Opened {
        plan: prepared.plan,
        source: Box::new(source),
        calibration: prepared.calibration,
        recipe,
        controls,
    })
}

#[cfg(not(feature = "v4l2"))]
fn open_camera(_cfg: &Config, _name: &str, _ctx: &CameraContext) -> Result<Opened> {
    Err(crate::error::Error::config(
        "source.v4l2",
        "needs a pinhole built with `--features v4l2` (libclang at build time: apt-get \
         install libclang-dev)",
    ))
}

/// Starts following a calibration file for the running graph.
fn start_watch(
    name: &str,
    file: &std::path::Path,
    plan: &Arc<IspPlan>,
    slot: &Arc<RectificationSlot>,
    log: Option<Arc<Log>>,
) -> Option<(PathBuf, Arc<AtomicBool>, Arc<AtomicBool>)> {
    let watch = CalibrationWatch::new(file, Arc::clone(plan), Arc::clone(slot)).ok()?;
    let stop = Arc::new(AtomicBool::new(false));
    let hup = Arc::new(AtomicBool::new(false));
    let cam = name.to_string();
    let log = log.unwrap_or_else(|| Arc::new(Log::stderr()));
    watch
        .spawn(Arc::clone(&stop), Arc::clone(&hup), move |line| {
            log.write(Level::Notice, Some(&cam), Some("undistort"), &line)
        })
        .ok()?;
    Some((file.to_owned(), stop, hup))
}

/// The publisher, counting subscribers for the status line and metrics.
struct CountingSink {
    inner: Publisher,
    shared: Arc<CameraShared>,
    /// Whether this graph has published (its first frame confirms a reload's trial).
    published: bool,
}

impl FrameSink for CountingSink {
    fn loan(&mut self, len: usize) -> Result<&mut [u8]> {
        self.inner.loan(len)
    }

    fn commit(&mut self, info: &FrameInfo) -> Result<()> {
        // One read of the service's shared counter: cheap enough for every frame.
        self.shared
            .subscribers
            .store(self.inner.subscriber_count(), Ordering::Relaxed);
        self.inner.commit(info)?;
        if !self.published {
            self.published = true;
            self.shared.first_frame_published();
        }
        Ok(())
    }

    fn discard(&mut self) {
        self.inner.discard()
    }

    fn rectification_changed(&mut self, rect: &Rectification) -> Result<()> {
        self.inner.rectification_changed(rect)
    }

    fn idle(&mut self) {
        self.inner.idle()
    }
}

/// The camera's thread: open, run, and open again, until asked to stop or the source ends.
fn runner(shared: Arc<CameraShared>, ctx: CameraContext) {
    let name = shared.name.clone();
    let log = Arc::clone(&ctx.log);
    let mut first = true;
    let mut stall_hook = ctx.stall_after_frames.filter(|_| {
        ctx.stall_cameras
            .as_ref()
            .is_none_or(|list| list.contains(&name))
    });
    while !shared.stop.load(Ordering::Relaxed) {
        shared.restart.store(false, Ordering::Relaxed);
        if !first {
            shared.restarts.fetch_add(1, Ordering::Relaxed);
        }
        first = false;
        // A reload's new config, tried; else the camera's own.
        let switch = shared.pending.lock().ok().and_then(|mut p| p.take());
        let (cfg, pre_opened, trial_id) = match switch {
            Some(s) => (s.config, s.opened, Some(s.id)),
            None => (shared.config(), None, None),
        };
        if let (Some(id), Ok(mut t)) = (trial_id, shared.trial.lock()) {
            *t = Some(Trial {
                id,
                config: cfg.clone(),
            });
        }
        shared.set_state(SourceState::Starting, "");
        let opened = match pre_opened {
            Some(o) => Ok(o),
            None => open(&cfg, &name, &ctx),
        };
        let opened = match opened {
            Ok(o) => o,
            Err(e) if trial_id.is_some() => {
                if let Some(t) = shared.trial.lock().ok().and_then(|mut t| t.take()) {
                    refuse_trial(
                        &shared,
                        &log,
                        t,
                        &format!("cannot open the new source: {e}"),
                    );
                }
                continue;
            }
            Err(e) => {
                let live = cfg.source.v4l2.is_some();
                let (state, what) = if live {
                    (SourceState::Waiting, "waiting for the camera")
                } else {
                    (SourceState::Failed, "cannot open the source")
                };
                shared.set_state(state, &e.to_string());
                log.repeating(
                    Level::Warning,
                    Some(&name),
                    Some("source"),
                    "open",
                    &format!(
                        "{what} (trying again every {} s): {e}",
                        RETRY_INTERVAL.as_secs()
                    ),
                );
                wait(&shared, RETRY_INTERVAL);
                continue;
            }
        };
        log.clear_repeat(Some(&name), "open");
        for n in &opened.plan.notes {
            log.info(Some(&name), &format!("note: {n}"));
        }
        let hook = stall_hook
            .take()
            .map(|n| n + shared.counters.frames_in.load(Ordering::Relaxed));
        let result = run_graph(&shared, &ctx, &cfg, opened, hook);
        // The graph has ended: a stall restart or a hung mark is over.
        shared.stall_stop_ns.store(0, Ordering::Relaxed);
        if shared.hung.swap(false, Ordering::Relaxed) {
            log.info(
                Some(&name),
                "the hung graph has ended after all: opening it again",
            );
        }
        // A trial that never published is refused: back to the old config.
        if let Some(t) = shared.trial.lock().ok().and_then(|mut t| t.take()) {
            let why = match &result {
                Err(e) => format!("the new stream failed before its first frame: {e}"),
                Ok(()) => "the new stream published no frame before it was stopped".to_string(),
            };
            refuse_trial(&shared, &log, t, &why);
            continue;
        }
        if let Err(e) = result {
            shared.set_state(SourceState::Failed, &e.to_string());
            log.repeating(
                Level::Error,
                Some(&name),
                None,
                "run",
                &format!(
                    "stopped: {e}; starting again in {} s",
                    RETRY_INTERVAL.as_secs()
                ),
            );
            wait(&shared, RETRY_INTERVAL);
            continue;
        }
        if shared.restart.load(Ordering::Relaxed) {
            continue;
        }
        // The source ended (a recording without `loop`, the frame limit): nothing to retry.
        break;
    }
    shared.set_state(SourceState::Stopped, "");
}

/// The trial running failed: answer the supervisor; the camera's config is still the old one,
/// which the next turn of the runner opens.
fn refuse_trial(shared: &CameraShared, log: &Log, t: Trial, why: &str) {
    log.error(
        Some(&shared.name),
        &format!("reload refused for this camera, going back to its running config: {why}"),
    );
    shared.answer(t.id, Err(why.to_string()));
}

/// Sleeps up to `d`, waking early for a stop or restart.
fn wait(shared: &CameraShared, d: Duration) {
    let until = Instant::now() + d;
    while Instant::now() < until
        && !shared.stop.load(Ordering::Relaxed)
        && !shared.restart.load(Ordering::Relaxed)
    {
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Runs one graph for the camera until it ends; an error says why it ended early.
/// The frames service's options for a camera configured as `cfg` whose frames are
/// `max_frame_bytes` long (the encoder, when on, is one more subscriber, and so is each of the
/// daemon's `own` bridges).
fn publish_options(cfg: &Config, max_frame_bytes: usize, own: usize) -> PublishOptions {
    let mut opts = PublishOptions {
        max_frame_bytes,
        history: cfg.publish.history,
        ..PublishOptions::default()
    };
    if cfg.output.encode != Encoding::None {
        opts.max_subscribers += 1;
    }
    opts.max_subscribers += own;
    opts
}

/// The frames service's options as far as the config alone tells them, for the daemon's
/// shared-memory check over all cameras before any is opened: only a V4L2 camera with a fixed
/// `size` and no undistortion to a calibration's size has a frame size known from the config.
/// Recordings (size in the recording) and cameras at the node's current size give None; their
/// publishers are still checked one by one in `Publisher::new`. The encoder's own service
/// (compressed frames, far smaller) is not counted.
pub fn publish_options_from_config(cfg: &Config, own: usize) -> Option<PublishOptions> {
    let (w, h) = cfg.source.v4l2.as_ref()?.size().ok()??;
    if cfg.isp.undistort.enabled && cfg.isp.undistort.calibration.is_some() {
        return None;
    }
    Some(publish_options(cfg, w as usize * h as usize * 3, own))
}

/// The H.264 encoder's settings from `[output]`; the bitrate is spread over the frame rate
/// given there, else the source's, else 30 fps.
fn h264_options(cfg: &Config) -> crate::share::h264::H264Options {
    let o = &cfg.output;
    let frame_rate = if o.h264_frame_rate > 0.0 {
        o.h264_frame_rate
    } else {
        cfg.source.rate.unwrap_or(30.0).clamp(1.0, 240.0)
    };
    crate::share::h264::H264Options {
        keyframe_interval: o.keyframe_interval,
        bitrate_kbps: o.bitrate_kbps,
        frame_rate,
        complexity: o.h264_complexity,
    }
}

fn run_graph(
    shared: &Arc<CameraShared>,
    ctx: &CameraContext,
    cfg: &Config,
    opened: Opened,
    stall_after_frames: Option<u64>,
) -> Result<()> {
    let name = shared.name.clone();
    let log = Arc::clone(&ctx.log);
    let plan = opened.plan;
    let graph_stop = Arc::new(AtomicBool::new(false));
    let replan = Arc::new(PlanSlot::default());
    let recalibration = Arc::new(RectificationSlot::default());
    let watch = opened
        .calibration
        .as_deref()
        .and_then(|f| start_watch(&name, f, &plan, &recalibration, Some(Arc::clone(&log))));
    let source_status = opened.source.status();
    *shared.running.lock().unwrap_or_else(|e| e.into_inner()) = Some(Running {
        plan: Arc::clone(&plan),
        recipe: opened.recipe,
        replan: Arc::clone(&replan),
        recalibration: Arc::clone(&recalibration),
        graph_stop: Arc::clone(&graph_stop),
        source_status,
        #[cfg(feature = "v4l2")]
        controls: opened.controls,
        watch,
        frames_at_start: shared.counters.frames_out.load(Ordering::Relaxed),
    });
    // A stop that came while opening.
    if shared.stop.load(Ordering::Relaxed) || shared.restart.load(Ordering::Relaxed) {
        graph_stop.store(true, Ordering::Relaxed);
    }
    shared.set_state(SourceState::Streaming, "");
    shared.progress_now();

    let (w, h) = plan.output_size();
    let codec = match cfg.output.encode {
        Encoding::None => None,
        Encoding::Jpeg => Some(Codec::Jpeg),
        Encoding::Png => Some(Codec::Png),
        Encoding::H264 => Some(Codec::H264),
    };
    let opts = publish_options(cfg, plan.output_len(), ctx.own_subscribers(cfg));
    let encoder_stop = Arc::new(AtomicBool::new(false));
    let encoder = match codec {
        Some(codec) => {
            let log = Arc::clone(&log);
            let cam = name.clone();
            Some(
                spawn_encoder(
                    EncoderOptions {
                        camera: name.clone(),
                        codec,
                        jpeg_quality: cfg.output.jpeg_quality,
                        h264: h264_options(cfg),
                        // An access unit larger than the frame's I420 planes is pathological
                        // (it is skipped, and an IDR follows); JPEG/PNG may reach the RGB size.
                        max_bytes: if codec == Codec::H264 {
                            plan.output_len() / 2 + 4096
                        } else {
                            plan.output_len()
                        },
                        // The ROS 2 and view bridges read the JPEG stream too.
                        max_subscribers: PublishOptions::default().max_subscribers
                            + if codec == Codec::Jpeg {
                                ctx.own_subscribers(cfg)
                            } else {
                                0
                            },
                    },
                    Arc::clone(&encoder_stop),
                    move |line| log.write(Level::Notice, Some(&cam), Some("encode"), &line),
                )
                .map_err(|e| crate::error::Error::Share(format!("starting the encoder: {e}")))?,
            )
        }
        None => None,
    };
    #[cfg(feature = "ros2")]
    let bridge = match (&ctx.ros2, ctx.ros2_bridge(cfg)) {
        (Some(node), true) => {
            let log = Arc::clone(&log);
            let cam = name.clone();
            let opts = crate::ros2::bridge::CameraBridge {
                camera: name.clone(),
                frame_id: cfg
                    .publish
                    .frame_id
                    .clone()
                    .unwrap_or_else(|| crate::ros2::default_frame_id(&name)),
                jpeg: codec == Some(Codec::Jpeg),
            };
            Some(
                node.spawn_camera(opts, Arc::clone(&encoder_stop), move |line| {
                    log.write(Level::Notice, Some(&cam), Some("ros2"), &line)
                })
                .map_err(|e| {
                    crate::error::Error::Share(format!("starting the ROS 2 bridge: {e}"))
                })?,
            )
        }
        _ => None,
    };
    let info_msg = match &plan.rectification {
        Some(r) => CameraInfoMsg::rectified(r),
        None => CameraInfoMsg::uncalibrated(w, h),
    };
    let cam = name.clone();
    let sink_log = Arc::clone(&log);
    let sink_shared = Arc::clone(shared);
    let sink: pipeline::SinkFactory = Box::new(move || {
        let p = Publisher::new(&cam, &opts)?;
        p.publish_camera_info(&info_msg)?;
        sink_log.info(
            Some(&cam),
            &format!(
                "publishing pinhole/{cam}/frames ({w}x{h} RGB8), shared memory budget {:.1} MiB",
                p.shm_budget_bytes() as f64 / (1 << 20) as f64
            ),
        );
        Ok(Box::new(CountingSink {
            inner: p,
            shared: sink_shared,
            published: false,
        }))
    });
    let report = pipeline::run(
        plan,
        opened.source,
        sink,
        &GraphOptions {
            queue_depth: cfg.graph.queue_depth,
            on_bad_frame: cfg.source.on_bad_frame,
            recalibration: Some(recalibration),
            replan: Some(replan),
            counters: Some(Arc::clone(&shared.counters)),
            band_pool: Some(Arc::clone(&ctx.band_pool)),
            stall_after_frames,
            metrics: Some(Arc::clone(&shared.metrics)),
        },
        graph_stop,
    );
    let running = shared
        .running
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .take();
    if let Some((_, stop, _)) = running.and_then(|r| r.watch) {
        stop.store(true, Ordering::Relaxed);
    }
    encoder_stop.store(true, Ordering::Relaxed);
    if let Some(e) = encoder {
        if let Ok(r) = e.join() {
            log.info(
                Some(&name),
                &format!(
                    "encoder: {} frames encoded, {} skipped",
                    r.frames_encoded, r.frames_skipped
                ),
            );
        }
    }
    #[cfg(feature = "ros2")]
    if let Some(b) = bridge {
        let s = b.join();
        log.info(
            Some(&name),
            &format!(
                "ROS 2: {} images, {} compressed, {} frames skipped",
                s.images.load(Ordering::Relaxed),
                s.compressed.load(Ordering::Relaxed),
                s.skipped.load(Ordering::Relaxed)
            ),
        );
    }
    let report = report?;
    log.info(
        Some(&name),
        &format!(
            "graph ended: {} frames in, {} out, {} bad, {} dropped by the pipeline, {} by the \
             driver, {:.1} fps",
            report.frames_in,
            report.frames_out,
            report.frames_bad,
            report.frames_dropped,
            report.driver_dropped,
            report.fps()
        ),
    );
    match report.error {
        Some(e) if !shared.stop.load(Ordering::Relaxed) => Err(crate::error::Error::Invalid(e)),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_needs_a_new_stream() {
        let base = Config::parse("[source]\npath = \"rec\"\n").unwrap();
        let mut isp = base.clone();
        isp.isp.demosaic = "bilinear".into();
        assert_eq!(needs_new_stream(&base, &isp), None);
        let mut src = base.clone();
        src.source.looping = !src.source.looping;
        assert_eq!(
            needs_new_stream(&base, &src).as_deref(),
            Some("[source] changed")
        );
        let mut publish = base.clone();
        publish.publish.history += 1;
        assert!(needs_new_stream(&base, &publish)
            .unwrap()
            .contains("publish"));
    }
}
