//! Looking at the cameras: the live Foxglove view (`[foxglove] listen`, [`foxglove`]) and the
//! preview page of the metrics server (`GET /`, `metrics::http`).
//!
//! Both read one [`Hub`]: per camera a [`Feed`] with the newest preview JPEG, the camera model
//! in force and the daemon's status. A feed is filled by its camera's bridge thread
//! ([`bridge`]), an ordinary subscriber of the shared streams like the JPEG encoder is, so
//! neither viewer can slow the ISP: when the bridge falls behind it skips frames like any slow
//! subscriber.
//!
//! Where the preview comes from: the camera's own `pinhole/<camera>/jpeg` stream when its
//! config has `output.encode = "jpeg"` (the bytes are passed on, not decoded); otherwise the
//! bridge encodes the raw frames itself at [`FALLBACK_FPS`] and [`FALLBACK_QUALITY`], and only
//! while somebody watches (a Foxglove client subscribed to the image, a page's stream open),
//! because encoding a 1080p JPEG costs as much as developing the frame.
//!
//! Memory: a feed keeps one preview (shared by `Arc` with every stream that sends it); the
//! Foxglove server keeps at most [`WS_BACKLOG`] messages per client and drops the oldest past
//! that; an MJPEG stream sends the newest preview when its client has taken the last one, so a
//! slow reader skips frames instead of queueing them.

pub mod bridge;
pub mod foxglove;

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Deserialize;

use crate::error::{Error, Result};
use crate::share::{CameraInfoMsg, CameraStatus};

/// Frames per second the bridge encodes when a camera has no JPEG stream of its own.
pub const FALLBACK_FPS: f64 = 5.0;
/// JPEG quality of those frames: a preview, not a record.
pub const FALLBACK_QUALITY: u8 = 80;
/// Messages the Foxglove server queues per client before it drops the oldest (a camera's
/// image, calibration and status are three channels: this is about a second of 720p frames,
/// a few MiB per client at most).
pub const WS_BACKLOG: usize = 16;

/// `[foxglove]`: the live Foxglove WebSocket view.
#[derive(Clone, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(deny_unknown_fields, default)]
pub struct FoxgloveConfig {
    /// `IP:PORT` of the WebSocket server, e.g. `"127.0.0.1:8765"`; absent: no server.
    pub listen: Option<String>,
    /// Allow `listen` on an address other hosts can reach (the view shows every camera's
    /// pictures and has no authentication).
    pub allow_remote: bool,
}

impl FoxgloveConfig {
    /// The address to listen on, checked; `None` when no server is configured.
    pub fn listen_addr(&self) -> Result<Option<SocketAddr>> {
        let Some(listen) = &self.listen else {
            return Ok(None);
        };
        let addr = listen.trim().parse::<SocketAddr>().map_err(|_| {
            Error::config(
                "foxglove.listen",
                format!(
                    "`{listen}` is not an IP:PORT address; write for example \
                     \"127.0.0.1:8765\" (or \"[::1]:8765\"; host names are not resolved)"
                ),
            )
        })?;
        if !addr.ip().is_loopback() && !self.allow_remote {
            return Err(Error::config(
                "foxglove.listen",
                format!(
                    "`{listen}` is reachable from other hosts and the view has no \
                     authentication (anyone could watch the cameras); use a loopback address \
                     such as \"127.0.0.1:{}\", or set `foxglove.allow_remote = true` if that \
                     is what you want",
                    addr.port()
                ),
            ));
        }
        Ok(Some(addr))
    }

    pub fn validate(&self) -> Result<()> {
        self.listen_addr().map(|_| ())
    }
}

/// One preview frame: a complete JPEG and what it shows.
#[derive(Debug)]
pub struct Preview {
    /// The frame's sequence number (`FrameHeader::sequence`).
    pub sequence: u64,
    pub width: u32,
    pub height: u32,
    /// Capture time, wall clock (ns since the epoch; 0 when the source had none).
    pub capture_wall_ns: u64,
    /// Counts previews of this feed, rising by one each: what a stream waits on.
    pub serial: u64,
    pub jpeg: ::foxglove::bytes::Bytes,
}

/// Where a feed's previews come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PreviewSource {
    /// Not connected to the camera (yet).
    None,
    /// The camera's `pinhole/<camera>/jpeg` stream.
    JpegStream,
    /// The bridge encodes the raw frames at [`FALLBACK_FPS`] while watched.
    Bridge,
}

impl PreviewSource {
    pub fn name(self) -> &'static str {
        match self {
            PreviewSource::None => "none",
            PreviewSource::JpegStream => "jpeg stream",
            PreviewSource::Bridge => "encoded by the view",
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A viewer that panicked while holding a feed's lock left plain data behind: go on.
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// One camera as the viewers see it.
pub struct Feed {
    name: String,
    latest: Mutex<Option<Arc<Preview>>>,
    fresh: Condvar,
    watchers: AtomicUsize,
    calibration: Mutex<Option<CameraInfoMsg>>,
    status: Mutex<Option<CameraStatus>>,
    source: Mutex<PreviewSource>,
}

/// Holds a feed's watcher count up while it lives (an open stream, a waiting still request).
pub struct Watching(Arc<Feed>);

impl Drop for Watching {
    fn drop(&mut self) {
        self.0.watchers.fetch_sub(1, Ordering::AcqRel);
    }
}

impl Feed {
    fn new(name: &str) -> Self {
        Self {
            name: name.to_owned(),
            latest: Mutex::new(None),
            fresh: Condvar::new(),
            watchers: AtomicUsize::new(0),
            calibration: Mutex::new(None),
            status: Mutex::new(None),
            source: Mutex::new(PreviewSource::None),
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Counts the caller as watching until the guard drops: the bridge encodes raw frames
    /// only while somebody watches.
    pub fn watch(self: &Arc<Self>) -> Watching {
        self.watchers.fetch_add(1, Ordering::AcqRel);
        Watching(Arc::clone(self))
    }

    pub fn watchers(&self) -> usize {
        self.watchers.load(Ordering::Acquire)
    }

    pub fn latest(&self) -> Option<Arc<Preview>> {
        lock(&self.latest).clone()
    }

    /// Waits up to `timeout` for a preview with a serial above `after`; the newest one.
    pub fn wait_newer(&self, after: u64, timeout: Duration) -> Option<Arc<Preview>> {
        let deadline = Instant::now() + timeout;
        let mut latest = lock(&self.latest);
        loop {
            if let Some(p) = latest.as_ref().filter(|p| p.serial > after) {
                return Some(Arc::clone(p));
            }
            let left = deadline.checked_duration_since(Instant::now())?;
            latest = self
                .fresh
                .wait_timeout(latest, left)
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
    }

    /// Replaces the preview (the bridge): the old one lives on only in streams still sending it.
    pub(crate) fn set_preview(
        &self,
        sequence: u64,
        width: u32,
        height: u32,
        capture_wall_ns: u64,
        jpeg: ::foxglove::bytes::Bytes,
    ) -> Arc<Preview> {
        let mut latest = lock(&self.latest);
        let serial = latest.as_ref().map_or(1, |p| p.serial + 1);
        let p = Arc::new(Preview {
            sequence,
            width,
            height,
            capture_wall_ns,
            serial,
            jpeg,
        });
        *latest = Some(Arc::clone(&p));
        drop(latest);
        self.fresh.notify_all();
        p
    }

    pub fn calibration(&self) -> Option<CameraInfoMsg> {
        lock(&self.calibration).clone()
    }

    pub(crate) fn set_calibration(&self, info: Option<CameraInfoMsg>) {
        *lock(&self.calibration) = info;
    }

    pub fn status(&self) -> Option<CameraStatus> {
        lock(&self.status).clone()
    }

    pub fn source(&self) -> PreviewSource {
        *lock(&self.source)
    }

    pub(crate) fn set_source(&self, s: PreviewSource) {
        *lock(&self.source) = s;
    }
}

/// Where a bridge's lines go: the camera's name and the line.
type LogFn = Arc<dyn Fn(&str, String) + Send + Sync>;

struct Running {
    feed: Arc<Feed>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

/// Every camera's feed, and the bridge threads that fill them.
pub struct Hub {
    feeds: Mutex<BTreeMap<String, Running>>,
    foxglove: Option<Arc<::foxglove::Context>>,
    log: LogFn,
}

impl Hub {
    /// A hub whose bridges also log to `foxglove` (the view's own context) when given; `log`
    /// gets a camera's name and a line when its bridge has something to say.
    pub fn new(
        foxglove: Option<Arc<::foxglove::Context>>,
        log: impl Fn(&str, String) + Send + Sync + 'static,
    ) -> Self {
        Self {
            feeds: Mutex::new(BTreeMap::new()),
            foxglove,
            log: Arc::new(log),
        }
    }

    /// Makes the set of bridges the set of `cameras`: starts the missing, stops the removed
    /// (a reload adds and removes cameras).
    pub fn sync<'a>(&self, cameras: impl IntoIterator<Item = &'a str>) {
        let wanted: Vec<&str> = cameras.into_iter().collect();
        let mut gone = Vec::new();
        {
            let mut feeds = lock(&self.feeds);
            let names: Vec<String> = feeds.keys().cloned().collect();
            for name in names {
                if !wanted.contains(&name.as_str()) {
                    if let Some(r) = feeds.remove(&name) {
                        r.stop.store(true, Ordering::Release);
                        gone.push(r);
                    }
                }
            }
            for name in wanted {
                if feeds.contains_key(name) {
                    continue;
                }
                let feed = Arc::new(Feed::new(name));
                let stop = Arc::new(AtomicBool::new(false));
                let log = Arc::clone(&self.log);
                let cam = name.to_owned();
                let thread = bridge::spawn(
                    Arc::clone(&feed),
                    self.foxglove.clone(),
                    Arc::clone(&stop),
                    move |line| log(&cam, line),
                );
                let thread = match thread {
                    Ok(t) => Some(t),
                    Err(e) => {
                        (self.log)(name, format!("cannot start the view's bridge: {e}"));
                        None
                    }
                };
                feeds.insert(name.to_owned(), Running { feed, stop, thread });
            }
        }
        // Joined outside the lock: a bridge notices `stop` within a fraction of a second.
        for mut r in gone {
            if let Some(t) = r.thread.take() {
                let _ = t.join();
            }
        }
    }

    /// A feed without a bridge, filled by the caller (tests of the viewers).
    #[cfg(test)]
    pub(crate) fn add_feed(&self, camera: &str) -> Arc<Feed> {
        let feed = Arc::new(Feed::new(camera));
        lock(&self.feeds).insert(
            camera.to_owned(),
            Running {
                feed: Arc::clone(&feed),
                stop: Arc::new(AtomicBool::new(false)),
                thread: None,
            },
        );
        feed
    }

    /// The daemon's latest status of `camera` (the supervisor, once a second).
    pub fn set_status(&self, camera: &str, status: &CameraStatus) {
        if let Some(r) = lock(&self.feeds).get(camera) {
            *lock(&r.feed.status) = Some(status.clone());
        }
    }

    pub fn feed(&self, camera: &str) -> Option<Arc<Feed>> {
        lock(&self.feeds).get(camera).map(|r| Arc::clone(&r.feed))
    }

    pub fn feeds(&self) -> Vec<Arc<Feed>> {
        lock(&self.feeds)
            .values()
            .map(|r| Arc::clone(&r.feed))
            .collect()
    }

    /// Stops and joins every bridge.
    pub fn stop(&self) {
        self.sync(std::iter::empty());
    }
}

impl Drop for Hub {
    fn drop(&mut self) {
        self.stop();
    }
}

/// `/cameras.json`: every feed's state, rates, calibration and preview, for the page's
/// script and for scripts of users.
pub fn cameras_json(hub: &Hub) -> String {
    let cameras: Vec<serde_json::Value> = hub.feeds().iter().map(|f| feed_json(f)).collect();
    serde_json::json!({ "cameras": cameras }).to_string()
}

fn feed_json(f: &Feed) -> serde_json::Value {
    use serde_json::json;
    let status = f.status().map(|s| {
        json!({
            "state": s.state,
            "reason": s.reason,
            "fps": (s.fps * 100.0).round() / 100.0,
            "subscribers": s.subscribers,
            "frames_published": s.frames_published,
            "frames_dropped": s.frames_dropped,
            "driver_dropped": s.driver_dropped,
            "frames_bad": s.frames_bad,
            "reconnects": s.reconnects,
            "restarts": s.restarts,
        })
    });
    let calibration = f.calibration().map(|c| calibration_json(&c));
    let preview = f.latest().map(|p| {
        json!({
            "sequence": p.sequence,
            "serial": p.serial,
            "width": p.width,
            "height": p.height,
            "bytes": p.jpeg.len(),
        })
    });
    json!({
        "name": f.name(),
        "status": status,
        "calibration": calibration,
        "preview_source": f.source().name(),
        "preview": preview,
    })
}

fn calibration_json(c: &CameraInfoMsg) -> serde_json::Value {
    // JSON has no NaN: a non-finite coefficient (never expected) is written as null.
    let nums =
        |v: &[f64]| -> Vec<Option<f64>> { v.iter().map(|x| x.is_finite().then_some(*x)).collect() };
    serde_json::json!({
        "width": c.width,
        "height": c.height,
        "distortion_model": c.distortion_model,
        "calibrated": c.k[0] != 0.0,
        "k": nums(&c.k),
        "d": nums(&c.d),
        "p": nums(&c.p),
        "calibration_id": c.calibration_id,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn listen_is_checked_like_metrics() {
        let cfg = |listen: &str, allow_remote| FoxgloveConfig {
            listen: Some(listen.into()),
            allow_remote,
        };
        assert_eq!(FoxgloveConfig::default().listen_addr().unwrap(), None);
        assert!(cfg("127.0.0.1:8765", false).validate().is_ok());
        assert!(cfg("[::1]:8765", false).validate().is_ok());
        let e = cfg("0.0.0.0:8765", false)
            .validate()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("foxglove.listen") && e.contains("allow_remote"),
            "{e}"
        );
        assert!(cfg("0.0.0.0:8765", true).validate().is_ok());
        let e = cfg("localhost:8765", false)
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("foxglove.listen"), "{e}");
    }

    #[test]
    fn a_stream_waits_for_a_newer_preview_only() {
        let f = Arc::new(Feed::new("cam"));
        assert!(f.wait_newer(0, Duration::from_millis(10)).is_none());
        let p = f.set_preview(7, 4, 2, 0, ::foxglove::bytes::Bytes::from_static(b"jpeg"));
        assert_eq!(p.serial, 1);
        assert_eq!(f.wait_newer(0, Duration::ZERO).unwrap().sequence, 7);
        assert!(f.wait_newer(1, Duration::from_millis(10)).is_none());
        let g = Arc::clone(&f);
        let t = std::thread::spawn(move || g.wait_newer(1, Duration::from_secs(10)));
        std::thread::sleep(Duration::from_millis(20));
        f.set_preview(8, 4, 2, 0, ::foxglove::bytes::Bytes::from_static(b"jpeg"));
        assert_eq!(t.join().unwrap().unwrap().sequence, 8);
        let w = f.watch();
        assert_eq!(f.watchers(), 1);
        drop(w);
        assert_eq!(f.watchers(), 0);
    }
}
