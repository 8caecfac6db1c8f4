//! The daemon's Prometheus metrics: what each camera captured, published and dropped (and why),
//! how long each stage and the whole capture-to-publish path took, who is subscribed, how often
//! the camera came back, and whether it is streaming now.
//!
//! A vision box runs unattended; an operator learns that a camera went dark or fell behind from
//! a dashboard or an alert, not from the journal. So the daemon can answer a Prometheus scrape
//! (`[metrics] listen = "127.0.0.1:9464"`), without an async runtime: [`serve`] is a small
//! blocking HTTP/1.1 server on its own thread.
//!
//! Exported:
//! - [`MetricsConfig`], the `[metrics]` config table (absent `listen`: no endpoint; a
//!   non-loopback address needs `allow_remote = true`).
//! - [`Metrics`], the registry shared by all cameras (`Arc`): [`Metrics::camera`] hands out a
//!   camera's [`CameraMetrics`], [`Metrics::remove_camera`] takes a camera out of the output
//!   when a reload removes it, [`Metrics::render`] / [`Metrics::render_openmetrics`] encode.
//! - [`CameraMetrics`], what the graph and the source record per frame. Every recording call is
//!   an atomic add or store, or (histograms) a short uncontended lock and a scan of a fixed
//!   bucket array: nothing allocates, because the graph records every frame and the daemon
//!   allocates nothing per frame in steady state (`tests/metrics.rs` counts).
//! - [`DropReason`], [`Stage`], [`CameraState`]: the label values.
//! - [`serve`], the endpoint.
//!
//! The registry and both text encodings (Prometheus 0.0.4 and OpenMetrics 1.0) are the kept
//! `prometheus-client` crate's; the server answers in the format the scraper asks for in its
//! `Accept` header.

mod http;

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use prometheus_client::encoding::{EncodeLabelSet, EncodeLabelValue, LabelValueEncoder};
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::metrics::info::Info;
use prometheus_client::registry::{Registry, Unit};
use serde::Deserialize;

use crate::error::{Error, Result};

pub use http::{serve, serve_with_view};

/// `Content-Type` of [`Metrics::render`].
pub const PROMETHEUS_TEXT: &str = prometheus_client::encoding::prometheus_text::CONTENT_TYPE;
/// `Content-Type` of [`Metrics::render_openmetrics`].
pub const OPENMETRICS_TEXT: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// Stage-time buckets, in seconds: a stage of a 720p-1080p frame takes 1-50 ms on the boxes
/// we run on; the edges catch a stage that got cheap (off) or stalled.
const STAGE_BUCKETS: [f64; 13] = [
    0.0005, 0.001, 0.002, 0.005, 0.01, 0.015, 0.02, 0.033, 0.05, 0.075, 0.1, 0.2, 0.5,
];
/// Capture-to-publish buckets, in seconds: the whole path is a few frame times at most; 33 and
/// 67 ms are one and two frames at 30 fps.
const LATENCY_BUCKETS: [f64; 15] = [
    0.002, 0.005, 0.01, 0.015, 0.02, 0.033, 0.05, 0.067, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0, 2.0,
];

/// `[metrics]`: the optional Prometheus endpoint.
#[derive(Clone, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsConfig {
    /// `IP:PORT` to answer scrapes on, e.g. `"127.0.0.1:9464"`; absent: no endpoint.
    pub listen: Option<String>,
    /// Allow `listen` on an address other hosts can reach (the metrics name cameras and
    /// counts; the endpoint has no authentication).
    pub allow_remote: bool,
}

impl MetricsConfig {
    /// The address to listen on, checked; `None` when no endpoint is configured.
    pub fn listen_addr(&self) -> Result<Option<SocketAddr>> {
        let Some(listen) = &self.listen else {
            return Ok(None);
        };
        let addr = parse_listen(listen)?;
        if !addr.ip().is_loopback() && !self.allow_remote {
            return Err(Error::config(
                "metrics.listen",
                format!(
                    "`{listen}` is reachable from other hosts and the endpoint has no \
                     authentication; use a loopback address such as \"127.0.0.1:{}\", or set \
                     `metrics.allow_remote = true` if that is what you want",
                    addr.port()
                ),
            ));
        }
        Ok(Some(addr))
    }

    /// Checks serde cannot express (the config's `validate` calls this).
    pub fn validate(&self) -> Result<()> {
        self.listen_addr().map(|_| ())
    }
}

/// `"127.0.0.1:9464"` or `"[::1]:9464"` to an address; names are refused rather than resolved,
/// so the check does not depend on the resolver at start-up.
pub(crate) fn parse_listen(listen: &str) -> Result<SocketAddr> {
    listen.trim().parse::<SocketAddr>().map_err(|_| {
        Error::config(
            "metrics.listen",
            format!(
                "`{listen}` is not an IP:PORT address; write for example \"127.0.0.1:9464\" \
                 (or \"[::1]:9464\"; host names are not resolved)"
            ),
        )
    })
}

/// Why a frame did not reach the subscribers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DropReason {
    /// The graph was behind: a live source dropped the oldest queued frame.
    Pipeline,
    /// The frame could not be read or developed (corrupt, wrong size).
    Bad,
    /// The sink refused it (publishing failed).
    Failed,
}

impl DropReason {
    pub const ALL: [DropReason; 3] = [Self::Pipeline, Self::Bad, Self::Failed];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Pipeline => "pipeline",
            Self::Bad => "bad",
            Self::Failed => "failed",
        }
    }
}

/// A stage of the graph whose time per frame is measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stage {
    /// Waiting for and taking the frame from the driver or recording.
    Source,
    /// Levels, white balance, demosaic, colour, gamma (or webcam conversion).
    Develop,
    Denoise,
    Undistort,
    /// Handing the frame to the subscribers.
    Publish,
}

impl Stage {
    pub const ALL: [Stage; 5] = [
        Self::Source,
        Self::Develop,
        Self::Denoise,
        Self::Undistort,
        Self::Publish,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Source => "source",
            Self::Develop => "develop",
            Self::Denoise => "denoise",
            Self::Undistort => "undistort",
            Self::Publish => "publish",
        }
    }
}

/// Where a camera is in its life; only `Streaming` counts as up.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CameraState {
    /// Opening the device or recording, planning the stream.
    Starting,
    /// Frames are flowing.
    Streaming,
    /// The device is gone; waiting for it to come back.
    Waiting,
    /// Gave up: the camera will not stream until the config or the hardware changes.
    Failed,
    /// Its graph took frames and published none for its stall window; being restarted.
    Stalled,
    /// Stopped on purpose (shutdown, reload).
    Stopped,
}

impl CameraState {
    pub const ALL: [CameraState; 6] = [
        Self::Starting,
        Self::Streaming,
        Self::Waiting,
        Self::Failed,
        Self::Stalled,
        Self::Stopped,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Starting => "starting",
            Self::Streaming => "streaming",
            Self::Waiting => "waiting",
            Self::Failed => "failed",
            Self::Stalled => "stalled",
            Self::Stopped => "stopped",
        }
    }
}

macro_rules! label_value {
    ($($t:ty),*) => {$(
        impl EncodeLabelValue for $t {
            fn encode(&self, encoder: &mut LabelValueEncoder) -> std::fmt::Result {
                EncodeLabelValue::encode(&self.as_str(), encoder)
            }
        }
    )*};
}
label_value!(DropReason, Stage, CameraState);

#[derive(Clone, Debug, PartialEq, Eq, Hash, EncodeLabelSet)]
struct CameraLabel {
    camera: Arc<str>,
}

#[derive(Clone, Debug, PartialEq, Eq, Hash, EncodeLabelSet)]
struct ReasonLabels {
    camera: Arc<str>,
    reason: DropReason,
}

#[derive(Clone, Debug, PartialEq, Eq, Hash, EncodeLabelSet)]
struct StageLabels {
    camera: Arc<str>,
    stage: Stage,
}

#[derive(Clone, Debug, PartialEq, Eq, Hash, EncodeLabelSet)]
struct StateLabels {
    camera: Arc<str>,
    state: CameraState,
}

type HistogramFamily<S> = Family<S, Histogram, fn() -> Histogram>;

fn stage_histogram() -> Histogram {
    Histogram::new(STAGE_BUCKETS)
}

fn latency_histogram() -> Histogram {
    Histogram::new(LATENCY_BUCKETS)
}

/// The families, one per metric name; a camera is one label value in each.
#[derive(Clone)]
struct Families {
    captured: Family<CameraLabel, Counter>,
    published: Family<CameraLabel, Counter>,
    dropped: Family<ReasonLabels, Counter>,
    driver_dropped: Family<CameraLabel, Counter>,
    stage: HistogramFamily<StageLabels>,
    latency: HistogramFamily<CameraLabel>,
    subscribers: Family<CameraLabel, Gauge>,
    reconnects: Family<CameraLabel, Counter>,
    stream_restarts: Family<CameraLabel, Counter>,
    up: Family<CameraLabel, Gauge>,
    state: Family<StateLabels, Gauge>,
}

/// The daemon's registry: build info and every camera's metrics. Share it as `Arc<Metrics>`.
pub struct Metrics {
    registry: Registry,
    families: Families,
    cameras: Mutex<HashMap<Arc<str>, Arc<CameraMetrics>>>,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    pub fn new() -> Self {
        let families = Families {
            captured: Family::default(),
            published: Family::default(),
            dropped: Family::default(),
            driver_dropped: Family::default(),
            stage: Family::new_with_constructor(stage_histogram),
            latency: Family::new_with_constructor(latency_histogram),
            subscribers: Family::default(),
            reconnects: Family::default(),
            stream_restarts: Family::default(),
            up: Family::default(),
            state: Family::default(),
        };
        let mut registry = Registry::with_prefix("pinhole");
        let f = &families;
        registry.register(
            "build",
            "The pinhole build serving these metrics",
            Info::new(vec![("version", env!("CARGO_PKG_VERSION"))]),
        );
        registry.register(
            "frames_captured",
            "Frames the camera delivered to the graph",
            f.captured.clone(),
        );
        registry.register(
            "frames_published",
            "Frames handed to the subscribers",
            f.published.clone(),
        );
        registry.register(
            "frames_dropped",
            "Frames the graph dropped: pipeline = graph behind, bad = unreadable, \
             failed = the sink refused it",
            f.dropped.clone(),
        );
        registry.register(
            "driver_dropped_frames",
            "Frames the driver dropped before the graph saw them (sequence gaps)",
            f.driver_dropped.clone(),
        );
        registry.register_with_unit(
            "stage_duration",
            "Time one frame spent in a stage of the graph",
            Unit::Seconds,
            f.stage.clone(),
        );
        registry.register_with_unit(
            "capture_to_publish",
            "Time from the frame's capture timestamp to its publication",
            Unit::Seconds,
            f.latency.clone(),
        );
        registry.register(
            "subscribers",
            "Processes subscribed to the camera's frames",
            f.subscribers.clone(),
        );
        registry.register(
            "reconnects",
            "Times the camera came back after it was lost",
            f.reconnects.clone(),
        );
        registry.register(
            "stream_restarts",
            "Times the camera's source restarted a stream that stopped delivering",
            f.stream_restarts.clone(),
        );
        registry.register(
            "camera_up",
            "1 while the camera is streaming, else 0",
            f.up.clone(),
        );
        registry.register(
            "camera_state",
            "The camera's state, one-hot: starting, streaming, waiting, failed, stopped",
            f.state.clone(),
        );
        Self {
            registry,
            families,
            cameras: Mutex::new(HashMap::new()),
        }
    }

    /// The camera's metrics, made on the first call for a name (state `starting`); later calls
    /// return the same handle. Every series of the camera is in the output from then on.
    pub fn camera(&self, name: &str) -> Arc<CameraMetrics> {
        let mut cameras = self.cameras.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(c) = cameras.get(name) {
            return Arc::clone(c);
        }
        let name: Arc<str> = Arc::from(name);
        let c = Arc::new(CameraMetrics::new(&self.families, &name));
        cameras.insert(name, Arc::clone(&c));
        c
    }

    /// Takes the camera's series out of the output (a reload removed it). A `CameraMetrics`
    /// still held elsewhere keeps working but is no longer exported; a later
    /// [`Metrics::camera`] with the same name starts from zero.
    pub fn remove_camera(&self, name: &str) {
        let mut cameras = self.cameras.lock().unwrap_or_else(PoisonError::into_inner);
        let Some((camera, _)) = cameras.remove_entry(name) else {
            return;
        };
        let f = &self.families;
        let one = CameraLabel {
            camera: Arc::clone(&camera),
        };
        f.captured.remove(&one);
        f.published.remove(&one);
        f.driver_dropped.remove(&one);
        f.latency.remove(&one);
        f.subscribers.remove(&one);
        f.reconnects.remove(&one);
        f.stream_restarts.remove(&one);
        f.up.remove(&one);
        for reason in DropReason::ALL {
            f.dropped.remove(&ReasonLabels {
                camera: Arc::clone(&camera),
                reason,
            });
        }
        for stage in Stage::ALL {
            f.stage.remove(&StageLabels {
                camera: Arc::clone(&camera),
                stage,
            });
        }
        for state in CameraState::ALL {
            f.state.remove(&StateLabels {
                camera: Arc::clone(&camera),
                state,
            });
        }
    }

    /// The cameras now exported, sorted.
    pub fn camera_names(&self) -> Vec<String> {
        let cameras = self.cameras.lock().unwrap_or_else(PoisonError::into_inner);
        let mut names: Vec<String> = cameras.keys().map(|k| k.to_string()).collect();
        names.sort();
        names
    }

    /// Everything in the Prometheus text exposition format 0.0.4 ([`PROMETHEUS_TEXT`]).
    pub fn render(&self) -> String {
        let mut out = String::with_capacity(16 * 1024);
        // Writing into a String cannot fail, and our label values encode infallibly.
        let _ = prometheus_client::encoding::prometheus_text::encode(&mut out, &self.registry);
        out
    }

    /// Everything in the OpenMetrics 1.0 text format ([`OPENMETRICS_TEXT`]), `# EOF` included.
    pub fn render_openmetrics(&self) -> String {
        let mut out = String::with_capacity(16 * 1024);
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}

/// One camera's metrics. Cheap to call from the frame path: see the module docs.
pub struct CameraMetrics {
    name: Arc<str>,
    captured: Counter,
    published: Counter,
    dropped: [Counter; DropReason::ALL.len()],
    driver_dropped: Counter,
    stage: [Histogram; Stage::ALL.len()],
    latency: Histogram,
    subscribers: Gauge,
    reconnects: Counter,
    stream_restarts: Counter,
    up: Gauge,
    state: [Gauge; CameraState::ALL.len()],
}

impl std::fmt::Debug for CameraMetrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "CameraMetrics({})", self.name())
    }
}

impl CameraMetrics {
    fn new(f: &Families, name: &Arc<str>) -> Self {
        let one = CameraLabel {
            camera: Arc::clone(name),
        };
        let c = Self {
            name: Arc::clone(name),
            captured: f.captured.get_or_create_owned(&one),
            published: f.published.get_or_create_owned(&one),
            dropped: DropReason::ALL.map(|reason| {
                f.dropped.get_or_create_owned(&ReasonLabels {
                    camera: Arc::clone(name),
                    reason,
                })
            }),
            driver_dropped: f.driver_dropped.get_or_create_owned(&one),
            stage: Stage::ALL.map(|stage| {
                f.stage.get_or_create_owned(&StageLabels {
                    camera: Arc::clone(name),
                    stage,
                })
            }),
            latency: f.latency.get_or_create_owned(&one),
            subscribers: f.subscribers.get_or_create_owned(&one),
            reconnects: f.reconnects.get_or_create_owned(&one),
            stream_restarts: f.stream_restarts.get_or_create_owned(&one),
            up: f.up.get_or_create_owned(&one),
            state: CameraState::ALL.map(|state| {
                f.state.get_or_create_owned(&StateLabels {
                    camera: Arc::clone(name),
                    state,
                })
            }),
        };
        c.set_state(CameraState::Starting);
        c
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// A frame reached the graph from the source.
    pub fn frame_captured(&self) {
        self.captured.inc();
    }

    /// A frame reached the subscribers, `capture_to_publish` after its capture timestamp.
    pub fn frame_published(&self, capture_to_publish: Duration) {
        self.published.inc();
        self.latency.observe(capture_to_publish.as_secs_f64());
    }

    pub fn dropped(&self, reason: DropReason) {
        self.dropped[reason as usize].inc();
    }

    /// The driver skipped `n` frames (a gap in its sequence numbers).
    pub fn driver_dropped(&self, n: u64) {
        self.driver_dropped.inc_by(n);
    }

    pub fn stage_time(&self, stage: Stage, took: Duration) {
        self.stage[stage as usize].observe(took.as_secs_f64());
    }

    pub fn set_subscribers(&self, n: usize) {
        self.subscribers.set(i64::try_from(n).unwrap_or(i64::MAX));
    }

    /// The camera came back after it was lost.
    pub fn reconnect(&self) {
        self.reconnects.inc();
    }

    /// The source restarted a stream that stopped delivering.
    pub fn stream_restart(&self) {
        self.stream_restarts.inc();
    }

    /// A scrape that races this call may see the old and the new state both at 1 (or neither)
    /// once; `pinhole_camera_up` is one store and always consistent.
    pub fn set_state(&self, state: CameraState) {
        for (gauge, s) in self.state.iter().zip(CameraState::ALL) {
            gauge.set(i64::from(s == state));
        }
        self.up.set(i64::from(state == CameraState::Streaming));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(text: &str) -> Result<MetricsConfig> {
        let c: MetricsConfig =
            toml::from_str(text).map_err(|e| Error::config("metrics", e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    #[test]
    fn absent_listen_is_no_endpoint() {
        assert_eq!(cfg("").unwrap().listen_addr().unwrap(), None);
    }

    #[test]
    fn loopback_listen_is_accepted() {
        let c = cfg("listen = \"127.0.0.1:9464\"").unwrap();
        assert_eq!(
            c.listen_addr().unwrap(),
            Some("127.0.0.1:9464".parse().unwrap())
        );
        assert!(cfg("listen = \"[::1]:0\"").is_ok());
    }

    #[test]
    fn remote_listen_needs_allow_remote() {
        let e = cfg("listen = \"0.0.0.0:9464\"").unwrap_err().to_string();
        assert!(e.contains("metrics.listen"), "{e}");
        assert!(e.contains("allow_remote"), "{e}");
        assert!(cfg("listen = \"0.0.0.0:9464\"\nallow_remote = true").is_ok());
    }

    #[test]
    fn malformed_listen_names_the_key() {
        for bad in ["localhost:9464", "9464", "127.0.0.1", "127.0.0.1:99999", ""] {
            let e = cfg(&format!("listen = \"{bad}\"")).unwrap_err().to_string();
            assert!(e.starts_with("config `metrics.listen`"), "{bad}: {e}");
        }
    }

    #[test]
    fn unknown_key_is_refused() {
        assert!(cfg("listne = \"127.0.0.1:9464\"").is_err());
    }

    #[test]
    fn camera_is_idempotent_and_removal_clears_every_series() {
        let m = Metrics::new();
        let a = m.camera("front");
        let b = m.camera("front");
        assert!(Arc::ptr_eq(&a, &b));
        let _other = m.camera("rear");
        a.frame_captured();
        assert!(m
            .render()
            .contains("pinhole_frames_captured_total{camera=\"front\"} 1"));
        m.remove_camera("front");
        let text = m.render();
        assert!(!text.contains("\"front\""), "{text}");
        assert!(text.contains("camera=\"rear\""));
        assert_eq!(m.camera_names(), vec!["rear".to_string()]);
        // Back after a reload: a fresh start.
        m.camera("front");
        assert!(m
            .render()
            .contains("pinhole_frames_captured_total{camera=\"front\"} 0"));
    }

    #[test]
    fn state_is_one_hot_and_up_only_when_streaming() {
        let m = Metrics::new();
        let c = m.camera("c");
        for state in CameraState::ALL {
            c.set_state(state);
            let text = m.render();
            for s in CameraState::ALL {
                let want = i64::from(s == state);
                let line = format!(
                    "pinhole_camera_state{{camera=\"c\",state=\"{}\"}} {want}\n",
                    s.as_str()
                );
                assert!(text.contains(&line), "{line} missing in\n{text}");
            }
            let up = i64::from(state == CameraState::Streaming);
            assert!(text.contains(&format!("pinhole_camera_up{{camera=\"c\"}} {up}\n")));
        }
    }

    #[test]
    fn label_values_are_escaped() {
        let m = Metrics::new();
        m.camera("we\"ird\\name\n");
        let text = m.render();
        assert!(text.contains("camera=\"we\\\"ird\\\\name\\n\""), "{text}");
    }
}
