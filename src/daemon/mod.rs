//! `pinhole run` as a service: every configured camera running at once, each in its own graph,
//! supervised by one loop that speaks to systemd, reloads on SIGHUP, and stops on SIGTERM.
//!
//! - `config`: the file (`[[camera]]` over shared defaults, `[daemon]`, `[metrics]`).
//! - `camera`: one camera's thread (open, run, reopen) and what it shares with the supervisor.
//! - `notify`: `sd_notify` (READY, STATUS, WATCHDOG, RELOADING, STOPPING).
//! - `log`: the journal with `CAMERA=`/`STAGE=` fields, or stderr; repeats summarised.
//!
//! Threads: each camera has a source thread and one thread per ISP stage (they mostly wait on
//! their queues); the heavy stages split their frames into row bands on **one** pool of band
//! workers shared by every camera, sized to the cores (`[daemon] workers`), so eight cameras
//! do not start eight times as many compute threads as the box has cores.
//!
//! The watchdog means the daemon itself is alive: it is pinged from this loop (a hung loop
//! pings no more) while the shared band pool answers a cheap probe (one empty band, sent every
//! `PROBE_INTERVAL`) within `POOL_DEADLINE`. Nothing a single camera does withholds it: a
//! camera whose source stops delivering is its source's to restart, and a camera whose graph
//! took frames and published none for its stall window is reported (STATUS, log, metrics
//! state `stalled`) and its graph restarted by its own thread; a graph that does not even stop
//! (a stage that truly hangs) marks the camera failed, and the others go on. Killing the whole
//! service for one camera would take every other camera down with it.
//!
//! READY=1 comes once every camera is publishing, waiting for its device, failed (a recording
//! that is not there: it will not publish without a new config, so it does not hold up the
//! others) or ended; a camera still starting holds it for at most `READY_GRACE`, then READY
//! comes anyway with STATUS naming it, so that a slow camera never fails the whole start.
//!
//! A reload's answer (applied, or refused and why) goes to the journal, to STATUS and to
//! `runtime`'s file, which `pinhole reload` (the unit's ExecReload=) waits for.

pub mod camera;
pub mod config;
pub mod log;
pub mod notify;
pub mod runtime;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::error::{Error, Result};
use crate::graph::bands::BandPool;
use crate::sources::SourceState;

use camera::{Applied, Camera, CameraContext};
use config::DaemonConfig;
use log::{Level, Log};
use notify::Notifier;

/// How often the supervisor looks at signals, cameras and the watchdog.
const TICK: Duration = Duration::from_millis(50);
/// How often STATUS= and the bad-frame summary are refreshed.
const STATUS_INTERVAL: Duration = Duration::from_secs(1);
/// A graph publishing nothing for this long (or 4 frame intervals, if longer) while frames
/// wait in it has stalled.
const MIN_STALL: Duration = Duration::from_secs(2);
/// A graph that has published nothing since it started (planning, the first frame) after
/// this long has stalled.
const START_GRACE: Duration = Duration::from_secs(60);
/// READY=1 waits at most this long for cameras still starting (under the unit's
/// TimeoutStartSec=60s, so that systemd never kills a start for one slow camera).
const READY_GRACE: Duration = Duration::from_secs(45);
/// How often the band pool is probed, and how long a probe may wait for a worker before the
/// pool counts as hung. A band of real work takes milliseconds (a second on a slow emulated
/// VM); five seconds without a worker taking the next queued job is no load, but a hang.
const PROBE_INTERVAL: Duration = Duration::from_millis(500);
const POOL_DEADLINE: Duration = Duration::from_secs(5);
/// How long a stop waits for the cameras' threads (under the unit's TimeoutStopSec=15s).
const STOP_WAIT: Duration = Duration::from_secs(10);
/// How long a reload waits for cameras that need a new stream to publish with it.
const RELOAD_WAIT: Duration = Duration::from_secs(30);

/// How `pinhole run` was asked to run.
pub struct RunOptions {
    pub config: PathBuf,
    /// Rename the only camera (`--camera`); refused with several cameras.
    pub camera: Option<String>,
    /// Stop each camera after this many frames.
    pub frames: Option<u64>,
}

/// What the daemon did, for the exit message.
#[derive(Debug, Default)]
pub struct Outcome {
    pub stopped_by_signal: bool,
    pub reloads: u64,
}

fn load(opts: &RunOptions) -> Result<DaemonConfig> {
    let mut cfg = DaemonConfig::load(&opts.config)?;
    if let Some(name) = &opts.camera {
        if cfg.cameras.len() != 1 {
            return Err(Error::config(
                "camera",
                format!(
                    "--camera renames the only camera, but {} lists {}",
                    opts.config.display(),
                    cfg.cameras.len()
                ),
            ));
        }
        cfg.cameras[0].name = name.clone();
        cfg.cameras[0].config.publish.camera = name.clone();
        cfg.cameras[0].config.publish.enabled = true;
    }
    for c in &cfg.cameras {
        if !c.config.publish.enabled {
            return Err(Error::config(
                format!("camera {}: publish.enabled", c.name),
                "is false; `pinhole run` publishes every camera (use `pinhole replay` to develop \
                 without publishing)",
            ));
        }
    }
    Ok(cfg)
}

/// Runs the daemon until SIGINT/SIGTERM, or until every camera's source has ended.
pub fn run(opts: RunOptions) -> Result<Outcome> {
    let log = Arc::new(Log::from_env());
    let notifier = Notifier::from_env()
        .map_err(|e| Error::Invalid(format!("NOTIFY_SOCKET is set but unusable: {e}")))?;
    let cfg = load(&opts)?;
    let stall_after_frames = std::env::var("PINHOLE_TEST_STALL_AFTER_FRAMES")
        .ok()
        .and_then(|v| v.trim().parse().ok());
    let stall_cameras: Option<Vec<String>> = std::env::var("PINHOLE_TEST_STALL_CAMERAS")
        .ok()
        .map(|v| v.split(',').map(|c| c.trim().to_string()).collect());
    if let Some(n) = stall_after_frames {
        log.warn(
            None,
            &format!(
                "test hook: the first graph of {} stops making progress after {n} frames",
                match &stall_cameras {
                    Some(list) => format!("camera(s) {}", list.join(", ")),
                    None => "every camera".into(),
                }
            ),
        );
    }
    let hang_pool_after: Option<u64> = std::env::var("PINHOLE_TEST_HANG_BANDS_AFTER_FRAMES")
        .ok()
        .and_then(|v| v.trim().parse().ok());
    if let Some(n) = hang_pool_after {
        log.warn(
            None,
            &format!("test hook: the band workers hang for good after {n} frames published"),
        );
    }

    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .map_err(|e| Error::Invalid(format!("installing the signal handler: {e}")))?;
    }
    let hup = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGHUP, Arc::clone(&hup))
        .map_err(|e| Error::Invalid(format!("installing the SIGHUP handler: {e}")))?;
    let mut files = match runtime::RuntimeFiles::create() {
        Ok(f) => Some(f),
        Err(e) => {
            log.warn(
                None,
                &format!(
                    "cannot write the runtime directory {} ({e}): `pinhole reload` will not \
                     get this daemon's answers (set PINHOLE_RUNTIME_DIR to a writable \
                     directory)",
                    runtime::dir().display()
                ),
            );
            None
        }
    };

    let workers = cfg.daemon.worker_threads();
    let band_pool = Arc::new(BandPool::for_stages(workers));
    let ctx = CameraContext {
        log: Arc::clone(&log),
        band_pool: Arc::clone(&band_pool),
        frames: opts.frames,
        stall_after_frames,
        stall_cameras,
        metrics_config: cfg.metrics.clone(),
        ros2_config: cfg.ros2.clone(),
        foxglove_config: cfg.foxglove.clone(),
        viewer: cfg.metrics.listen.is_some() || cfg.foxglove.listen.is_some(),
        #[cfg(feature = "ros2")]
        ros2: if cfg.ros2.enabled {
            let l = Arc::clone(&log);
            let node = crate::ros2::bridge::Ros2Node::start(
                &cfg.ros2,
                Arc::new(move |line: String| {
                    l.write(log::Level::Notice, None, Some("ros2"), &line)
                }),
            )?;
            log.info(
                None,
                &format!(
                    "ROS 2: node {}/{} in domain {}, Zenoh {} {}{}",
                    cfg.ros2.namespace().trim_end_matches('/'),
                    cfg.ros2.node_name,
                    cfg.ros2.domain_id,
                    cfg.ros2.mode,
                    if cfg.ros2.listen.is_empty() {
                        format!("connecting to {}", cfg.ros2.connect.join(", "))
                    } else {
                        format!("listening on {}", cfg.ros2.listen.join(", "))
                    },
                    match node.node() {
                        Some(n) => format!(", session {}", n.zid),
                        None => String::new(),
                    }
                ),
            );
            Some(node)
        } else {
            None
        },
    };
    log.info(
        None,
        &format!(
            "starting {} camera(s) ({}), {workers} shared band workers{}",
            cfg.cameras.len(),
            cfg.cameras
                .iter()
                .map(|c| c.name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
            match notifier.watchdog() {
                Some(w) => format!(", watchdog {:.1} s", w.as_secs_f64()),
                None => String::new(),
            }
        ),
    );
    let metrics = Arc::new(crate::metrics::Metrics::new());
    let metrics_stop = Arc::new(AtomicBool::new(false));
    let foxglove = match cfg.foxglove.listen_addr()? {
        Some(addr) => {
            let server = crate::view::foxglove::FoxgloveServer::start(addr)?;
            log.info(
                None,
                &format!("Foxglove view on ws://{} (foxglove.sdk.v1)", server.addr()),
            );
            Some(server)
        }
        None => None,
    };
    // The viewers' bridges run only when somebody can look: the preview page lives on the
    // metrics server, the live view on the Foxglove one.
    let view = (cfg.metrics.listen.is_some() || foxglove.is_some()).then(|| {
        let log = Arc::clone(&log);
        Arc::new(crate::view::Hub::new(
            foxglove.as_ref().map(|f| f.context()),
            move |camera: &str, line: String| {
                log.write(Level::Notice, Some(camera), Some("view"), &line)
            },
        ))
    });
    let server = match cfg.metrics.listen_addr()? {
        Some(addr) => {
            let (bound, handle) = crate::metrics::serve_with_view(
                &addr.to_string(),
                Arc::clone(&metrics),
                view.clone(),
                Arc::clone(&metrics_stop),
            )?;
            log.info(None, &format!("metrics on http://{bound}/metrics"));
            log.info(None, &format!("camera preview on http://{bound}/"));
            Some(handle)
        }
        None => None,
    };
    // Where every camera's services will live: a directory this user may not use (another
    // user made it first, wrong modes) ends the daemon here with the reason, rather than
    // every camera failing over and over.
    crate::share::ipc::root("the daemon's services")?;
    check_shm_for_all(&cfg)?;
    let mut cameras: BTreeMap<String, Camera> = BTreeMap::new();
    for c in &cfg.cameras {
        let cam = Camera::start(
            &c.name,
            c.config.clone(),
            ctx.clone(),
            metrics.camera(&c.name),
        )
        .map_err(|e| Error::Invalid(format!("starting camera {}: {e}", c.name)))?;
        cameras.insert(c.name.clone(), cam);
    }
    if let Some(v) = &view {
        v.sync(cameras.keys().map(String::as_str));
    }

    let probe = PoolProbe::start(&band_pool);
    let mut sup = Supervisor {
        notifier: &notifier,
        log: &log,
        probe,
        last_ping: Instant::now() - Duration::from_secs(3600),
        stalled_logged: BTreeMap::new(),
        pool_hung_logged: false,
    };
    let mut outcome = Outcome::default();
    let mut ready = false;
    let mut last_status = Instant::now() - STATUS_INTERVAL;
    let mut bad_seen: BTreeMap<String, u64> = BTreeMap::new();
    let mut published: BTreeMap<String, StatusOut> = BTreeMap::new();
    let mut pool_hung = false;
    let started = Instant::now();
    loop {
        if stop.load(Ordering::Relaxed) {
            outcome.stopped_by_signal = true;
            break;
        }
        if hup.swap(false, Ordering::Relaxed) {
            outcome.reloads += 1;
            let generation = files.as_mut().and_then(|f| f.begin().ok());
            let (applied, message) = reload(&opts, &mut sup, &ctx, &metrics, &mut cameras, &stop);
            if let Some(v) = &view {
                v.sync(cameras.keys().map(String::as_str));
            }
            if let Some(f) = &files {
                if let Err(e) = f.answer(applied, &message) {
                    log.warn(
                        None,
                        &format!(
                            "cannot write reload {} answer to {}: {e}",
                            generation.unwrap_or(0),
                            f.dir().display()
                        ),
                    );
                }
            }
            // A reload may have been asked during `load` (systemctl reload twice): look again
            // at once, the flag is still set.
        }
        if !ready {
            let starting: Vec<&str> = cameras
                .iter()
                .filter(|(_, c)| c.shared.state() == SourceState::Starting)
                .map(|(n, _)| n.as_str())
                .collect();
            if starting.is_empty() || started.elapsed() >= READY_GRACE {
                ready = true;
                let status = status_line(&cameras);
                if starting.is_empty() {
                    log.info(None, &format!("ready: {status}"));
                } else {
                    log.warn(
                        None,
                        &format!(
                            "ready after {} s with {} still starting: {status}",
                            READY_GRACE.as_secs(),
                            starting.join(", ")
                        ),
                    );
                }
                let _ = notifier.ready(&status);
            }
        }
        if last_status.elapsed() >= STATUS_INTERVAL {
            let dt = last_status.elapsed().as_secs_f64();
            last_status = Instant::now();
            if ready {
                let _ = notifier.status(&status_line(&cameras));
            }
            log_bad_frames(&log, &cameras, &mut bad_seen);
            publish_status(&log, &cameras, &mut published, dt, view.as_deref());
        }
        if let Some(n) = hang_pool_after {
            let total: u64 = cameras
                .values()
                .map(|c| c.shared.counters.frames_out.load(Ordering::Relaxed))
                .sum();
            if !pool_hung && ready && total >= n {
                pool_hung = true;
                log.warn(None, "test hook: hanging every band worker now");
                hang_band_pool(&band_pool);
            }
        }
        sup.watch(&cameras);
        if cameras.values().all(Camera::finished) {
            log.info(None, "every camera's source has ended");
            break;
        }
        std::thread::sleep(TICK);
    }
    let _ = notifier.stopping();
    log.info(
        None,
        &format!(
            "stopping after {:.1} s{}",
            started.elapsed().as_secs_f64(),
            if outcome.stopped_by_signal {
                " (by signal)"
            } else {
                ""
            }
        ),
    );
    for c in cameras.values() {
        c.request_stop();
    }
    // A camera with a hung stage never ends: the others are joined, it is left behind, and
    // the daemon still exits (before systemd's TimeoutStopSec=15s would kill it).
    let until = Instant::now() + STOP_WAIT;
    for (name, c) in std::mem::take(&mut cameras) {
        if !c.join_until(until) {
            log.error(
                Some(&name),
                "did not stop (a hung stage): exiting without waiting for it",
            );
        }
    }
    // The bridges first (they end within a slice), then the servers that show what they fed.
    if let Some(v) = &view {
        v.stop();
    }
    if let Some(f) = foxglove {
        f.stop();
    }
    metrics_stop.store(true, Ordering::Relaxed);
    if let Some(h) = server {
        let _ = h.join();
    }
    Ok(outcome)
}

/// One error at start, naming the total, when the ipc root's filesystem cannot hold the
/// shared memory of every camera whose frame size the config tells (see
/// `camera::publish_options_from_config`; the others are checked by their publishers alone).
fn check_shm_for_all(cfg: &DaemonConfig) -> Result<()> {
    let known: Vec<(&str, usize)> = cfg
        .cameras
        .iter()
        .filter_map(|c| {
            camera::publish_options_from_config(
                &c.config,
                usize::from(camera::ros2_bridge(&cfg.ros2, &c.config))
                    + usize::from(cfg.metrics.listen.is_some() || cfg.foxglove.listen.is_some()),
            )
            .map(|o| (c.name.as_str(), crate::share::shm_budget(&o)))
        })
        .collect();
    if known.len() < 2 {
        // Zero or one camera: its own check in `Publisher::new` says the same.
        return Ok(());
    }
    let total = known.iter().fold(0usize, |a, (_, b)| a.saturating_add(*b));
    let detail = known
        .iter()
        .map(|(n, b)| format!("{n} {:.1} MiB", *b as f64 / (1u64 << 20) as f64))
        .collect::<Vec<_>>()
        .join(", ");
    crate::share::check_shm_budget(
        &format!("the {} cameras together", known.len()),
        total,
        &detail,
    )
}

/// The band pool's liveness probe: a thread that runs one empty band through the shared
/// workers every `PROBE_INTERVAL`. A pool whose workers all hang never runs it, so the time
/// since the probe was queued grows; the supervisor then stops pinging the watchdog.
struct PoolProbe {
    /// When the outstanding probe was queued (ns, CLOCK_MONOTONIC), 0 when none is.
    asked_ns: Arc<AtomicU64>,
}

impl PoolProbe {
    fn start(pool: &Arc<BandPool>) -> Option<Self> {
        let asked_ns = Arc::new(AtomicU64::new(0));
        let asked = Arc::clone(&asked_ns);
        let runner = pool.runner();
        // Detached: a hung pool keeps it blocked in `run_bands`, and the process exits anyway.
        std::thread::Builder::new()
            .name("pinhole-probe".into())
            .spawn(move || {
                let mut out = [0u8; 1];
                let mut scratch = [(); 1];
                loop {
                    asked.store(crate::clock::monotonic_ns().max(1), Ordering::Relaxed);
                    runner.run_bands(&mut out, 1, &mut scratch, &|_, o: &mut [u8], _| {
                        o[0] = o[0].wrapping_add(1)
                    });
                    asked.store(0, Ordering::Relaxed);
                    std::thread::sleep(PROBE_INTERVAL);
                }
            })
            .ok()
            .map(|_| Self { asked_ns })
    }

    /// How long the outstanding probe has waited (zero when it was answered).
    fn waiting(&self, now_ns: u64) -> Duration {
        match self.asked_ns.load(Ordering::Relaxed) {
            0 => Duration::ZERO,
            t => Duration::from_nanos(now_ns.saturating_sub(t)),
        }
    }
}

/// The band-pool hang test hook: one band per worker that never returns, queued from a thread
/// of its own (whose `run_bands` waits for them for good).
fn hang_band_pool(pool: &Arc<BandPool>) {
    let runner = pool.runner();
    let n = pool.threads();
    let _ = std::thread::Builder::new()
        .name("pinhole-hang".into())
        .spawn(move || {
            let mut out = vec![0u8; n * 2];
            let mut scratch = vec![(); n];
            runner.run_bands(&mut out, 1, &mut scratch, &|_, _: &mut [u8], _| loop {
                std::thread::park();
            });
        });
}

/// What watches over the cameras and pings the watchdog, from the main loop and while a
/// reload waits for its cameras.
struct Supervisor<'a> {
    notifier: &'a Notifier,
    log: &'a Log,
    probe: Option<PoolProbe>,
    last_ping: Instant,
    /// Cameras whose stall has been logged (cleared when they publish again).
    stalled_logged: BTreeMap<String, bool>,
    pool_hung_logged: bool,
}

impl Supervisor<'_> {
    /// One look: stalled graphs are reported and restarted, graphs that do not stop are
    /// marked hung, metrics states are set, and the watchdog is pinged at half its timeout
    /// while the band pool answers.
    fn watch(&mut self, cameras: &BTreeMap<String, Camera>) {
        let now_ns = crate::clock::monotonic_ns();
        self.stalled_logged.retain(|n, _| cameras.contains_key(n));
        for (name, c) in cameras {
            let s = &c.shared;
            let stalled = camera_stalled(s, now_ns);
            let logged = self.stalled_logged.entry(name.clone()).or_insert(false);
            if let Some(idle) = stalled {
                if s.restart_stalled() {
                    *logged = true;
                    s.stall_restarts.fetch_add(1, Ordering::Relaxed);
                    self.log.error(
                        Some(name),
                        &format!(
                            "stalled: no frame published for {:.1} s while frames wait in its \
                             graph; restarting this camera's graph (the other cameras and the \
                             watchdog go on)",
                            idle.as_secs_f64()
                        ),
                    );
                }
            } else if *logged && s.has_published() && s.stall_stop_age(now_ns).is_none() {
                *logged = false;
                self.log.info(Some(name), "publishing again");
            }
            if let Some(age) = s.stall_stop_age(now_ns) {
                if age > camera::HUNG_AFTER && !s.is_hung() {
                    let why = format!(
                        "hung: its graph did not stop {} s after it was asked to (a stage \
                         blocks); this camera stays failed until the service is restarted \
                         (systemctl restart pinhole)",
                        camera::HUNG_AFTER.as_secs()
                    );
                    self.log.error(Some(name), &why);
                    s.mark_hung(&why);
                }
            }
            s.metrics.set_state(
                if stalled.is_some() || s.stall_stop_age(now_ns).is_some() && !s.is_hung() {
                    crate::metrics::CameraState::Stalled
                } else {
                    match s.state() {
                        SourceState::Starting => crate::metrics::CameraState::Starting,
                        SourceState::Streaming => crate::metrics::CameraState::Streaming,
                        SourceState::Waiting => crate::metrics::CameraState::Waiting,
                        SourceState::Failed => crate::metrics::CameraState::Failed,
                        SourceState::Stopped => crate::metrics::CameraState::Stopped,
                    }
                },
            );
        }
        let pool_wait = self
            .probe
            .as_ref()
            .map_or(Duration::ZERO, |p| p.waiting(now_ns));
        let pool_ok = pool_wait <= POOL_DEADLINE;
        if !pool_ok && !self.pool_hung_logged {
            self.pool_hung_logged = true;
            self.log.error(
                None,
                &format!(
                    "the band workers have not answered for {:.1} s: they hang{}",
                    pool_wait.as_secs_f64(),
                    if self.notifier.watchdog().is_some() {
                        "; withholding the watchdog ping so that systemd restarts the service"
                    } else {
                        ""
                    }
                ),
            );
        } else if pool_ok && self.pool_hung_logged {
            self.pool_hung_logged = false;
            self.log.info(None, "the band workers answer again");
        }
        if let Some(w) = self.notifier.watchdog() {
            if pool_ok && self.last_ping.elapsed() >= w / 2 {
                let _ = self.notifier.watchdog_ping();
                self.last_ping = Instant::now();
            }
        }
    }
}

/// How long `c`'s running graph has been stalled, when longer than its window.
fn camera_stalled(c: &camera::CameraShared, now_ns: u64) -> Option<Duration> {
    let idle = c.graph_stalled_for(now_ns);
    let window = if c.has_published() {
        MIN_STALL.max(c.frame_interval() * 4)
    } else {
        START_GRACE
    };
    (idle > window && !c.is_hung()).then_some(idle)
}

/// Re-reads the config and applies it camera by camera; a config that does not load is
/// refused whole, and the running one kept. Cameras whose change needs a new stream are
/// waited for (up to `RELOAD_WAIT`, the watchdog pinged meanwhile). Returns whether everything
/// was applied, and what was done or refused.
fn reload(
    opts: &RunOptions,
    sup: &mut Supervisor<'_>,
    ctx: &CameraContext,
    metrics: &Arc<crate::metrics::Metrics>,
    cameras: &mut BTreeMap<String, Camera>,
    stop: &AtomicBool,
) -> (bool, String) {
    static REQUEST: AtomicU64 = AtomicU64::new(0);
    let (notifier, log) = (sup.notifier, sup.log);
    let t0 = Instant::now();
    let _ = notifier.reloading();
    for c in cameras.values() {
        c.shared.poke_calibration();
    }
    let cfg = match load(opts) {
        Ok(c) => c,
        Err(e) => {
            let msg = format!("the config does not load, the running one stays: {e}");
            log.error(None, &format!("reload refused: {msg}"));
            let _ = notifier.ready(&format!("reload refused: {msg}; {}", status_line(cameras)));
            return (false, msg);
        }
    };
    let mut said = Vec::new();
    let mut refused = Vec::new();
    if cfg.metrics != ctx.metrics_config {
        said.push("[metrics] changes take effect at the next start".to_string());
    }
    if cfg.ros2 != ctx.ros2_config {
        said.push("[ros2] changes take effect at the next start".to_string());
    }
    // Removed cameras stop; their services go with their publishers.
    let gone: Vec<String> = cameras
        .keys()
        .filter(|n| cfg.camera(n).is_none())
        .cloned()
        .collect();
    for name in gone {
        if let Some(c) = cameras.remove(&name) {
            if !c.join_until(Instant::now() + camera::HUNG_AFTER) {
                log.error(Some(&name), "removed, but its hung graph did not stop");
            }
            metrics.remove_camera(&name);
            said.push(format!("{name}: removed"));
        }
    }
    let mut waiting: Vec<(String, u64, String)> = Vec::new();
    for c in &cfg.cameras {
        match cameras.get(&c.name) {
            Some(cam) => {
                let id = REQUEST.fetch_add(1, Ordering::Relaxed) + 1;
                match cam.shared.reconfigure(c.config.clone(), id, ctx) {
                    Ok(Applied::Nothing) => {}
                    Ok(Applied::Live(what)) => {
                        said.push(format!("{}: {what} from the next frame", c.name))
                    }
                    Ok(Applied::Restarted(why)) => {
                        said.push(format!("{}: restarted ({why})", c.name))
                    }
                    Ok(Applied::Pending(why)) => waiting.push((c.name.clone(), id, why)),
                    Err(e) => {
                        log.error(
                            Some(&c.name),
                            &format!(
                                "reload refused for this camera, its running config stays: {e}"
                            ),
                        );
                        refused.push(format!("{}: {e}", c.name));
                    }
                }
            }
            None => match Camera::start(
                &c.name,
                c.config.clone(),
                ctx.clone(),
                metrics.camera(&c.name),
            ) {
                Ok(cam) => {
                    cameras.insert(c.name.clone(), cam);
                    said.push(format!("{}: added", c.name));
                }
                Err(e) => {
                    log.error(Some(&c.name), &format!("cannot start: {e}"));
                    refused.push(format!("{}: cannot start: {e}", c.name));
                }
            },
        }
    }
    // Cameras trying a new stream: each answers applied (its first frame) or refused.
    let deadline = Instant::now() + RELOAD_WAIT;
    while !waiting.is_empty() {
        waiting.retain(|(name, id, why)| {
            let Some(cam) = cameras.get(name) else {
                return false;
            };
            let answer = if stop.load(Ordering::Relaxed) {
                Some(Err("the daemon is stopping".to_string()))
            } else if Instant::now() >= deadline {
                cam.shared.abandon(*id);
                Some(Err(format!(
                    "the new stream published nothing within {} s: back to the running config",
                    RELOAD_WAIT.as_secs()
                )))
            } else {
                cam.shared.take_answer(*id)
            };
            match answer {
                Some(Ok(_)) => {
                    said.push(format!("{name}: restarted ({why})"));
                    false
                }
                Some(Err(e)) => {
                    refused.push(format!("{name}: {e}"));
                    false
                }
                None => true,
            }
        });
        if waiting.is_empty() {
            break;
        }
        sup.watch(cameras);
        std::thread::sleep(TICK);
    }
    let took = t0.elapsed().as_secs_f64() * 1e3;
    let done = if said.is_empty() {
        "nothing changed".to_string()
    } else {
        said.join("; ")
    };
    let (applied, message) = if refused.is_empty() {
        log.info(None, &format!("reload applied in {took:.1} ms: {done}"));
        (true, done)
    } else {
        let msg = format!(
            "refused for {} (the running config stays for them); done: {done}",
            refused.join("; ")
        );
        log.error(None, &format!("reload refused in {took:.1} ms: {msg}"));
        (false, msg)
    };
    let _ = notifier.ready(&if applied {
        status_line(cameras)
    } else {
        format!(
            "reload refused: {}; {}",
            refused.join("; "),
            status_line(cameras)
        )
    });
    (applied, message)
}

/// `2 cameras: front publishing, 120 frames, 0 dropped, 1 subscriber(s); replay0 failed:
/// recording ... not found`
fn status_line(cameras: &BTreeMap<String, Camera>) -> String {
    if cameras.is_empty() {
        return "no cameras".into();
    }
    let now_ns = crate::clock::monotonic_ns();
    let each = cameras
        .iter()
        .map(|(name, c)| {
            let s = &c.shared;
            let state = s.state();
            let counters = &s.counters;
            let dropped = counters.dropped.load(Ordering::Relaxed)
                + counters.driver_dropped.load(Ordering::Relaxed);
            if state != SourceState::Failed && s.stall_stop_age(now_ns).is_some() {
                return format!("{name} stalled: restarting its graph");
            }
            match state {
                SourceState::Streaming => format!(
                    "{name} publishing, {} frames, {dropped} dropped, {} subscriber(s)",
                    counters.frames_out.load(Ordering::Relaxed),
                    s.subscribers.load(Ordering::Relaxed)
                ),
                SourceState::Waiting | SourceState::Failed => {
                    let reason = s.reason();
                    let short: String = reason.chars().take(160).collect();
                    format!("{name} {}: {short}", state.name())
                }
                other => format!("{name} {}", other.name()),
            }
        })
        .collect::<Vec<_>>()
        .join("; ");
    format!(
        "{} camera{}: {each}",
        cameras.len(),
        if cameras.len() == 1 { "" } else { "s" }
    )
}

/// A camera's `pinhole/<camera>/status` publisher and the count its rate is measured from.
struct StatusOut {
    publisher: Option<crate::share::StatusPublisher>,
    frames: u64,
    /// The source's reconnect count last seen (it restarts at 0 with a new source).
    reconnects: u64,
    /// The same for the source's stream restarts.
    stream_restarts: u64,
}

/// Refreshes every camera's status service (`pinhole cameras` reads it).
fn publish_status(
    log: &Log,
    cameras: &BTreeMap<String, Camera>,
    out: &mut BTreeMap<String, StatusOut>,
    dt: f64,
    view: Option<&crate::view::Hub>,
) {
    out.retain(|name, _| cameras.contains_key(name));
    for (name, c) in cameras {
        let s = &c.shared;
        let frames = s.counters.frames_out.load(Ordering::Relaxed);
        let entry = out.entry(name.clone()).or_insert_with(|| StatusOut {
            publisher: match crate::share::StatusPublisher::new(name) {
                Ok(p) => Some(p),
                Err(e) => {
                    log.warn(Some(name), &format!("no status service: {e}"));
                    None
                }
            },
            frames,
            reconnects: 0,
            stream_restarts: 0,
        });
        let fps = if dt > 0.0 {
            frames.saturating_sub(entry.frames) as f64 / dt
        } else {
            0.0
        };
        entry.frames = frames;
        let state = s.state();
        let status = crate::share::CameraStatus {
            state: state.name().to_string(),
            reason: match state {
                SourceState::Waiting | SourceState::Failed => s.reason(),
                _ => String::new(),
            },
            fps,
            subscribers: s.subscribers.load(Ordering::Relaxed) as u32,
            frames_published: frames,
            frames_dropped: s.counters.dropped.load(Ordering::Relaxed),
            driver_dropped: s.counters.driver_dropped.load(Ordering::Relaxed),
            frames_bad: s.counters.bad.load(Ordering::Relaxed),
            reconnects: s.reconnects(),
            restarts: s.restarts.load(Ordering::Relaxed),
            age_s: 0.0,
        };
        if let Some(p) = &entry.publisher {
            let _ = p.publish(&status);
        }
        if let Some(v) = view {
            v.set_status(name, &status);
        }
        let m = &s.metrics;
        m.set_subscribers(status.subscribers as usize);
        let reconnects = status.reconnects;
        for _ in entry.reconnects.min(reconnects)..reconnects {
            m.reconnect();
        }
        entry.reconnects = reconnects;
        let restarts = s.stream_restarts();
        for _ in entry.stream_restarts.min(restarts)..restarts {
            m.stream_restart();
        }
        entry.stream_restarts = restarts;
    }
}

/// Bad frames, once per camera per repeat window, with a count.
fn log_bad_frames(log: &Log, cameras: &BTreeMap<String, Camera>, seen: &mut BTreeMap<String, u64>) {
    for (name, c) in cameras {
        let bad = c.shared.counters.bad.load(Ordering::Relaxed);
        let before = seen.insert(name.clone(), bad).unwrap_or(0);
        if bad > before {
            let last = c
                .shared
                .counters
                .last_bad
                .lock()
                .map(|m| m.clone())
                .unwrap_or_default();
            log.repeating(
                Level::Warning,
                Some(name),
                Some("develop"),
                "bad-frame",
                &format!(
                    "skipped {} bad frame(s), {bad} in all; latest: {last}",
                    bad - before
                ),
            );
        }
    }
}
