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
//! The watchdog is pinged only while every camera makes progress: a camera streaming but not
//! publishing frames for longer than its stall window is a hung graph, and withholding the
//! ping lets systemd kill and restart the service. A camera waiting for its device, retrying
//! or ended is progress: an unplugged camera must not get the daemon restarted.

pub mod camera;
pub mod config;
pub mod log;
pub mod notify;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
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
/// A camera publishing nothing for this long (or 4 frame intervals, if longer) has stalled.
const MIN_STALL: Duration = Duration::from_secs(2);
/// A camera still starting (opening, preloading a recording) after this long has stalled.
const START_GRACE: Duration = Duration::from_secs(60);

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
    if let Some(n) = stall_after_frames {
        log.warn(
            None,
            &format!("test hook: every graph stops making progress after {n} frames"),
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

    let workers = cfg.daemon.worker_threads();
    let ctx = CameraContext {
        log: Arc::clone(&log),
        band_pool: Arc::new(BandPool::for_stages(workers)),
        frames: opts.frames,
        stall_after_frames,
        metrics_config: cfg.metrics.clone(),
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
    let server = match cfg.metrics.listen_addr()? {
        Some(addr) => {
            let (bound, handle) = crate::metrics::serve(
                &addr.to_string(),
                Arc::clone(&metrics),
                Arc::clone(&metrics_stop),
            )?;
            log.info(None, &format!("metrics on http://{bound}/metrics"));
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

    let mut outcome = Outcome::default();
    let mut ready = false;
    let mut last_status = Instant::now() - STATUS_INTERVAL;
    let mut last_ping = Instant::now() - Duration::from_secs(3600);
    let mut bad_seen: BTreeMap<String, u64> = BTreeMap::new();
    let mut published: BTreeMap<String, StatusOut> = BTreeMap::new();
    let mut stalled_logged: BTreeMap<String, bool> = BTreeMap::new();
    let started = Instant::now();
    loop {
        if stop.load(Ordering::Relaxed) {
            outcome.stopped_by_signal = true;
            break;
        }
        if hup.swap(false, Ordering::Relaxed) {
            outcome.reloads += 1;
            reload(&opts, &notifier, &log, &ctx, &metrics, &mut cameras);
            // A reload may have been asked during `load` (systemctl reload twice): look again
            // at once, the flag is still set.
        }
        if !ready
            && cameras
                .values()
                .all(|c| c.shared.state() != SourceState::Starting)
        {
            ready = true;
            let status = status_line(&cameras);
            log.info(None, &format!("ready: {status}"));
            let _ = notifier.ready(&status);
        }
        if last_status.elapsed() >= STATUS_INTERVAL {
            let dt = last_status.elapsed().as_secs_f64();
            last_status = Instant::now();
            if ready {
                let _ = notifier.status(&status_line(&cameras));
            }
            log_bad_frames(&log, &cameras, &mut bad_seen);
            publish_status(&log, &cameras, &mut published, dt);
        }
        for c in cameras.values() {
            c.shared.metrics.set_state(match c.shared.state() {
                SourceState::Starting => crate::metrics::CameraState::Starting,
                SourceState::Streaming => crate::metrics::CameraState::Streaming,
                SourceState::Waiting => crate::metrics::CameraState::Waiting,
                SourceState::Failed => crate::metrics::CameraState::Failed,
                SourceState::Stopped => crate::metrics::CameraState::Stopped,
            });
        }
        // The watchdog: pinged at half its timeout while nothing has stalled.
        let now_ns = crate::clock::monotonic_ns();
        let mut stalled = Vec::new();
        for (name, c) in &cameras {
            let window = MIN_STALL.max(c.shared.frame_interval() * 4);
            let idle = c.shared.stalled_for(now_ns);
            let starting = c.shared.state() == SourceState::Starting;
            let limit = if starting { START_GRACE } else { window };
            let is_stalled = idle > limit;
            let logged = stalled_logged.entry(name.clone()).or_insert(false);
            if is_stalled {
                stalled.push(name.clone());
                if !*logged {
                    *logged = true;
                    log.error(
                        Some(name),
                        &format!(
                            "stalled: no frame published for {:.1} s while {}{}",
                            idle.as_secs_f64(),
                            c.shared.state().name(),
                            if notifier.watchdog().is_some() {
                                "; withholding the watchdog ping so that systemd restarts the \
                                 service"
                            } else {
                                ""
                            }
                        ),
                    );
                }
            } else if *logged {
                *logged = false;
                log.info(Some(name), "publishing again");
            }
        }
        if let Some(w) = notifier.watchdog() {
            if stalled.is_empty() && last_ping.elapsed() >= w / 2 {
                let _ = notifier.watchdog_ping();
                last_ping = Instant::now();
            }
        }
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
    for (_, c) in std::mem::take(&mut cameras) {
        c.join();
    }
    metrics_stop.store(true, Ordering::Relaxed);
    if let Some(h) = server {
        let _ = h.join();
    }
    Ok(outcome)
}

/// Re-reads the config and applies it camera by camera; a config that does not load is
/// refused whole, and the running one kept.
/// One error at start, naming the total, when the ipc root's filesystem cannot hold the
/// shared memory of every camera whose frame size the config tells (see
/// `camera::publish_options_from_config`; the others are checked by their publishers alone).
fn check_shm_for_all(cfg: &DaemonConfig) -> Result<()> {
    let known: Vec<(&str, usize)> = cfg
        .cameras
        .iter()
        .filter_map(|c| {
            camera::publish_options_from_config(&c.config)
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

fn reload(
    opts: &RunOptions,
    notifier: &Notifier,
    log: &Arc<Log>,
    ctx: &CameraContext,
    metrics: &Arc<crate::metrics::Metrics>,
    cameras: &mut BTreeMap<String, Camera>,
) {
    let t0 = Instant::now();
    let _ = notifier.reloading();
    for c in cameras.values() {
        c.shared.poke_calibration();
    }
    let cfg = match load(opts) {
        Ok(c) => c,
        Err(e) => {
            log.error(
                None,
                &format!("reload refused, the running config stays: {e}"),
            );
            let _ = notifier.ready(&status_line(cameras));
            return;
        }
    };
    let mut said = Vec::new();
    if cfg.metrics != ctx.metrics_config {
        said.push("[metrics] changes take effect at the next start".to_string());
    }
    // Removed cameras stop; their services go with their publishers.
    let gone: Vec<String> = cameras
        .keys()
        .filter(|n| cfg.camera(n).is_none())
        .cloned()
        .collect();
    for name in gone {
        if let Some(c) = cameras.remove(&name) {
            c.join();
            metrics.remove_camera(&name);
            said.push(format!("{name}: removed"));
        }
    }
    for c in &cfg.cameras {
        match cameras.get(&c.name) {
            Some(cam) => match cam.shared.reconfigure(c.config.clone()) {
                Ok(Applied::Nothing) => {}
                Ok(Applied::Live(what)) => {
                    said.push(format!("{}: {what} from the next frame", c.name))
                }
                Ok(Applied::Restarted(why)) => said.push(format!("{}: restarted ({why})", c.name)),
                Err(e) => {
                    log.error(
                        Some(&c.name),
                        &format!("reload refused for this camera, its running config stays: {e}"),
                    );
                }
            },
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
                Err(e) => log.error(Some(&c.name), &format!("cannot start: {e}")),
            },
        }
    }
    log.info(
        None,
        &format!(
            "reload applied in {:.1} ms: {}",
            t0.elapsed().as_secs_f64() * 1e3,
            if said.is_empty() {
                "nothing changed".to_string()
            } else {
                said.join("; ")
            }
        ),
    );
    let _ = notifier.ready(&status_line(cameras));
}

/// `cam0: streaming 30.0 fps, 0 dropped; cam1: waiting for the device (...)`
fn status_line(cameras: &BTreeMap<String, Camera>) -> String {
    if cameras.is_empty() {
        return "no cameras".into();
    }
    cameras
        .iter()
        .map(|(name, c)| {
            let s = &c.shared;
            let state = s.state();
            let counters = &s.counters;
            let dropped = counters.dropped.load(Ordering::Relaxed)
                + counters.driver_dropped.load(Ordering::Relaxed);
            match state {
                SourceState::Streaming => format!(
                    "{name}: streaming, {} frames, {dropped} dropped, {} subscriber(s)",
                    counters.frames_out.load(Ordering::Relaxed),
                    s.subscribers.load(Ordering::Relaxed)
                ),
                SourceState::Waiting | SourceState::Failed => {
                    let reason = s.reason();
                    let short: String = reason.chars().take(80).collect();
                    format!("{name}: {} ({short})", state.name())
                }
                other => format!("{name}: {}", other.name()),
            }
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// A camera's `pinhole/<camera>/status` publisher and the count its rate is measured from.
struct StatusOut {
    publisher: Option<crate::share::StatusPublisher>,
    frames: u64,
    /// The source's reconnect count last seen (it restarts at 0 with a new source).
    reconnects: u64,
}

/// Refreshes every camera's status service (`pinhole cameras` reads it).
fn publish_status(
    log: &Log,
    cameras: &BTreeMap<String, Camera>,
    out: &mut BTreeMap<String, StatusOut>,
    dt: f64,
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
        let m = &s.metrics;
        m.set_subscribers(status.subscribers as usize);
        let reconnects = status.reconnects;
        for _ in entry.reconnects.min(reconnects)..reconnects {
            m.reconnect();
        }
        entry.reconnects = reconnects;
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
