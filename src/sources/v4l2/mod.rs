//! Live V4L2 capture (the `v4l2` feature): raw Bayer and mono sensors (8-16 bit, unpacked or
//! MIPI-packed), YUV and MJPEG webcams, single- and multi-planar capture nodes, MMAP streaming.
//!
//! The device layer is the `v4l` crate's: its bindings, its ioctl entry point and its device
//! handle. Its higher-level types do not cover multi-planar nodes and some panic on what a
//! driver may report, so `ioctl` builds typed calls on the crate's own primitives; `stream`
//! maps and lends the driver's buffers; `device` finds nodes by a stable id and negotiates the
//! format. [`V4l2Source`] is the `FrameSource`: it hands the graph the driver's buffers in
//! place, reports its state, sets controls (at start, on reload, from auto exposure), and finds
//! its camera again when it vanishes or fails, or when it stops delivering frames without an
//! error (a stalled stream is restarted in place, then reopened: a driver that neither errors
//! nor delivers would otherwise hold the source, and everything downstream, forever).

pub mod device;
pub mod ioctl;
pub mod media;
pub mod pipeline;
mod sequence;
pub mod stream;

use std::collections::VecDeque;
use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam::queue::ArrayQueue;

use crate::config::{ControlValue, SampleAlignment, V4l2Config};
use crate::error::{Error, Result};
use crate::sources::auto_exposure::{AeConfig, AutoExposure, Settings};
use crate::sources::buffer::StreamFormat;
use crate::sources::{
    Captured, Feedback, FrameSource, Pixels, SourceFrame, SourceState, SourceStatus,
};

use crate::sources::sensor::{self, GainLaw, ResolvedSensor, SensorOverride};
use device::Node;
use ioctl::{ControlDesc, ControlKind};
use pipeline::MediaPipeline;
use sequence::{Quirk, SequenceCounter};
use stream::MmapRing;

/// How often a vanished camera is looked for.
const RESCAN: Duration = Duration::from_millis(100);
/// Longest wait in one poll, so `stop` and control changes are seen.
const POLL_MS: i32 = 100;
/// Shortest wait without a frame before a stream counts as stalled, whatever `stall_frames`
/// says: below it a slow or loaded machine would restart healthy streams.
const STALL_MIN: Duration = Duration::from_secs(1);
/// The standard exposure control's unit (V4L2_CID_EXPOSURE_ABSOLUTE: 100 us).
const EXPOSURE_ABSOLUTE_UNIT_S: f64 = 100e-6;

/// Control changes for a running source (a reload, auto exposure): the newest replaces any not
/// yet applied; the capture thread applies it between two frames.
pub struct ControlMailbox {
    next: ArrayQueue<Vec<(String, ControlValue)>>,
}

impl ControlMailbox {
    pub fn new() -> Arc<Self> {
        Arc::new(Self {
            next: ArrayQueue::new(4),
        })
    }

    /// Queues settings by control key; settings queued earlier and not applied yet still apply.
    pub fn send(&self, settings: Vec<(String, ControlValue)>) {
        self.next.force_push(settings);
    }
}

/// Where exposure and gain are read and written, and in what units.
#[derive(Clone, Debug, Default)]
struct ExposureControls {
    exposure: Option<(i32, ControlDesc, f64)>,
    /// The gain control and the law from its code to linear gain (the sensor table's, or
    /// `gain_unity`'s proportional one).
    gain: Option<(i32, ControlDesc, GainLaw)>,
}

struct Connection {
    node: Node,
    ring: Arc<MmapRing>,
    /// Every control by the descriptor it is set through: the video node's, then (on a
    /// media-controller pipeline) the sensor's and the other sub-devices' on the chain.
    controls: Vec<(i32, ControlDesc)>,
    /// The media-controller pipeline behind the node (kept open: the sub-devices' fds).
    pipeline: Option<MediaPipeline>,
    expo: ExposureControls,
    /// The driver's numbering has misbehaved on this stream (said once per stream).
    quirk_said: bool,
}

/// Watching for a stream that stopped delivering without an error.
#[derive(Debug, Default)]
struct Stall {
    /// The last frame, or the start of a wait with none seen yet.
    since: Option<Instant>,
    /// Restarts since the last frame: the first restarts the stream in place, the later ones
    /// reopen the camera.
    tries: u32,
    /// When the stall was first seen, for the "delivering again" line.
    began: Option<Instant>,
    /// The driver's own `sequence` of the last frame handed out.
    last_driver_sequence: Option<u32>,
}

/// A V4L2 camera as a frame source.
pub struct V4l2Source {
    cfg: V4l2Config,
    camera: String,
    /// The camera's stable id once it has been opened (a replug is found by it).
    id: Option<String>,
    status: Arc<SourceStatus>,
    mailbox: Arc<ControlMailbox>,
    conn: Option<Connection>,
    /// What the first stream delivered; a reconnect must give the same shape.
    format: StreamFormat,
    fourcc: u32,
    interval_s: f64,
    driver_dropped: u64,
    /// Sequence numbering that continues across reconnects and driver quirks.
    sequence: SequenceCounter,
    /// When the camera was lost, for the gap and the "back after" line.
    lost_at: Option<Instant>,
    last_try: Option<Instant>,
    /// (first driver sequence it applies to, exposure_s, gain) of written settings.
    in_force: VecDeque<(u64, Option<f32>, Option<f32>)>,
    current: (Option<f32>, Option<f32>),
    say: Arc<dyn Fn(&str) + Send + Sync>,
    /// Stop after this many frames (`--frames`).
    limit: Option<u64>,
    emitted: u64,
    /// Exposure statistics from the develop stage, and the loop that turns them into control
    /// writes (RAW streams with exposure or gain controls of known units).
    feedback: Arc<Feedback>,
    ae: Option<AutoExposure>,
    /// The sensor table's gain law for a known media-controller sensor.
    gain_law: Option<GainLaw>,
    stall: Stall,
}

fn io_err(what: &str, path: &std::path::Path, e: io::Error) -> Error {
    Error::Invalid(format!("{}: {what}: {e}", path.display()))
}

impl V4l2Source {
    /// Opens the configured camera, negotiates its format and starts streaming. The camera
    /// must be there now (its format sizes the ISP); later it may come and go.
    pub fn open(
        cfg: &V4l2Config,
        camera: &str,
        say: Arc<dyn Fn(&str) + Send + Sync>,
    ) -> Result<Self> {
        let node = match (&cfg.id, &cfg.device) {
            (Some(id), _) => device::find_by_id(id).ok_or_else(|| {
                let seen: Vec<String> = device::list()
                    .into_iter()
                    .map(|n| format!("{} ({})", n.id, n.path.display()))
                    .collect();
                Error::Invalid(format!(
                    "no V4L2 capture node has id `{id}`{}",
                    if seen.is_empty() {
                        "; there are none".to_string()
                    } else {
                        format!("; there are {}", seen.join(", "))
                    }
                ))
            })?,
            (None, Some(path)) => device::open(path).map_err(|e| {
                io_err(
                    "cannot open the camera (is it there, and are you in the `video` group?)",
                    path,
                    e,
                )
            })?,
            (None, None) => return Err(Error::config("source.v4l2", "name a device or an id")),
        };
        if !node.info.caps.is_capture() || !node.info.caps.streaming() {
            return Err(Error::Invalid(format!(
                "{} ({}) is not a video capture node that streams",
                node.info.path.display(),
                node.info.caps.card
            )));
        }
        let wanted = match &cfg.format {
            Some(f) => Some(crate::sources::fourcc::parse(f).ok_or_else(|| {
                Error::config("source.v4l2.format", format!("`{f}` is not a fourcc"))
            })?),
            None => None,
        };
        // A media-controller node lists every format it could write; which one streams
        // depends on the sensor, so `start` chooses it there.
        let fourcc = if node.info.caps.caps & pipeline::CAP_IO_MC != 0 {
            wanted.unwrap_or(0)
        } else {
            let offered = ioctl::enum_formats(node.handle.fd(), node.info.caps.buf_type())
                .map_err(|e| io_err("listing formats", &node.info.path, e))?;
            device::choose_format(&offered, wanted)?
        };
        let mut src = Self {
            cfg: cfg.clone(),
            camera: camera.to_string(),
            id: Some(node.info.id.clone()),
            status: Arc::new(SourceStatus::default()),
            mailbox: ControlMailbox::new(),
            conn: None,
            format: StreamFormat::Video {
                format: crate::frame::VideoFormat::Rgb24,
                width: 0,
                height: 0,
                strides: [0; 2],
                chroma_offset: None,
                encoding: Default::default(),
            },
            fourcc,
            interval_s: 0.0,
            driver_dropped: 0,
            sequence: SequenceCounter::default(),
            lost_at: None,
            last_try: None,
            in_force: VecDeque::with_capacity(32),
            current: (None, None),
            say,
            limit: None,
            emitted: 0,
            feedback: Arc::new(Feedback::default()),
            ae: None,
            gain_law: None,
            stall: Stall::default(),
        };
        src.status.set(SourceState::Starting, "");
        let conn = src.start(node, true)?;
        src.ae = src.auto_exposure(&conn);
        src.conn = Some(conn);
        src.status.set(SourceState::Streaming, "");
        Ok(src)
    }

    /// Ends the stream after `frames` frames (for `--frames` and tests).
    pub fn with_limit(mut self, frames: Option<u64>) -> Self {
        self.limit = frames;
        self
    }

    /// The format of every buffer this source hands out (the ISP plan is made for it).
    pub fn stream_format(&self) -> &StreamFormat {
        &self.format
    }

    /// Seconds per frame in force (0 when the driver does not say).
    pub fn frame_interval_s(&self) -> f64 {
        self.interval_s
    }

    pub fn fourcc(&self) -> u32 {
        self.fourcc
    }

    /// The node streaming now, and its stable id.
    pub fn node(&self) -> Option<(&std::path::Path, &str)> {
        self.conn
            .as_ref()
            .map(|c| (c.node.info.path.as_path(), c.node.info.id.as_str()))
    }

    /// The driver's own `sequence` of the last frame `next_frame` handed out, before pinhole's
    /// numbering (which goes on across restarts): what tests compare pinhole's numbers and
    /// drop counts with.
    pub fn last_driver_sequence(&self) -> Option<u32> {
        self.stall.last_driver_sequence
    }

    /// The sensor entity a media-controller pipeline streams from (`imx219 10-0010`).
    pub fn sensor(&self) -> Option<&str> {
        self.conn
            .as_ref()
            .and_then(|c| c.pipeline.as_ref())
            .map(|p| p.path.sensor.name.as_str())
    }

    /// Whether auto exposure runs (and so wants statistics through `feedback`).
    pub fn auto_exposure_on(&self) -> bool {
        self.ae.is_some()
    }

    /// Where the develop stage's exposure statistics go.
    pub fn exposure_feedback(&self) -> Arc<Feedback> {
        Arc::clone(&self.feedback)
    }

    /// Where control changes for the running source go (reload, auto exposure).
    pub fn controls(&self) -> Arc<ControlMailbox> {
        Arc::clone(&self.mailbox)
    }

    /// Negotiates and starts a stream on `node`; `first` fixes the stream's shape. On a
    /// media-controller node the sensor's pad formats and links are set first.
    fn start(&mut self, node: Node, first: bool) -> Result<Connection> {
        let fd = node.handle.fd();
        let path = node.info.path.clone();
        let t = node.info.caps.buf_type();
        let pipeline = MediaPipeline::open(fd, node.info.caps.caps, self.cfg.sensor.as_deref())
            .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
        let mut controls: Vec<(i32, ControlDesc)> = match ioctl::query_controls(fd) {
            Ok(list) => list.into_iter().map(|c| (fd, c)).collect(),
            // A media-controller node has no controls of its own: they are the sensor's.
            Err(e) if e.raw_os_error() == Some(libc::ENOTTY) && pipeline.is_some() => Vec::new(),
            Err(e) => return Err(io_err("listing controls", &path, e)),
        };
        if let Some(p) = &pipeline {
            for (sfd, c) in p.controls() {
                if !controls.iter().any(|(_, d)| d.id == c.id) {
                    controls.push((sfd, c));
                }
            }
        }
        let settings: Vec<(String, ControlValue)> = self
            .cfg
            .controls
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        // Flips that change the Bayer order go on before the format is chosen: the sensor
        // then enumerates (and the node must be given) the order they produce.
        let (layout, other): (Vec<_>, Vec<_>) = settings.into_iter().partition(|(k, _)| {
            find_control(&controls, k).is_some_and(|(_, c)| modifies_layout(c))
        });
        self.report_refused(apply_controls(&controls, &layout), &path)?;
        let (w, h) = match self.cfg.size()? {
            Some(s) => Some(s),
            None if first => None,
            None => {
                let (w, h) = self.format.size();
                Some((w as u32, h as u32))
            }
        }
        .map_or_else(
            || -> Result<(u32, u32)> {
                if pipeline.is_some() {
                    return Ok((0, 0)); // the pipeline chooses
                }
                let cur =
                    ioctl::get_format(fd, t).map_err(|e| io_err("reading the format", &path, e))?;
                Ok((cur.width, cur.height))
            },
            Ok,
        )?;
        if let Some(p) = &pipeline {
            let wanted = (self.fourcc != 0).then_some(self.fourcc);
            let size = (w, h) != (0, 0);
            let chosen = p
                .configure(fd, t, wanted, size.then_some((w, h)))
                .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
            if first {
                (self.say)(&format!(
                    "media pipeline {}: {} → {}; sensor `{}` sends {} {}x{}, the node writes `{}`",
                    p.media_path.display(),
                    p.path.sensor.name,
                    p.path.video.name,
                    p.path.sensor.name,
                    crate::sources::mc::bus_name(chosen.code),
                    chosen.at_node.width,
                    chosen.at_node.height,
                    crate::sources::fourcc::name(chosen.fourcc).trim_end()
                ));
                if !p.pruned.is_empty() {
                    (self.say)(&format!(
                        "disabled the links into branches this camera does not use (the kernel checks every enabled link at stream start): {}",
                        p.pruned.join(", ")
                    ));
                }
            }
            self.fourcc = chosen.fourcc;
            return self.finish_start(
                node,
                first,
                controls,
                other,
                pipeline,
                (chosen.at_node.width, chosen.at_node.height),
            );
        }
        self.finish_start(node, first, controls, other, pipeline, (w, h))
    }

    /// Sets the node's format, frame rate and the remaining controls, and starts streaming.
    fn finish_start(
        &mut self,
        node: Node,
        first: bool,
        controls: Vec<(i32, ControlDesc)>,
        settings: Vec<(String, ControlValue)>,
        pipeline: Option<MediaPipeline>,
        (w, h): (u32, u32),
    ) -> Result<Connection> {
        let fd = node.handle.fd();
        let path = node.info.path.clone();
        let t = node.info.caps.buf_type();
        let pix = ioctl::set_format(fd, t, self.fourcc, w, h)
            .map_err(|e| io_err("setting the format", &path, e))?;
        if pix.fourcc != self.fourcc {
            return Err(Error::Invalid(format!(
                "{}: asked for `{}`, the driver chose `{}`",
                path.display(),
                crate::sources::fourcc::name(self.fourcc).trim_end(),
                crate::sources::fourcc::name(pix.fourcc).trim_end()
            )));
        }
        if (self.cfg.size.is_some() || pipeline.is_some()) && (pix.width, pix.height) != (w, h) {
            return Err(Error::Invalid(format!(
                "{}: asked for {w}x{h}, the driver offers {}x{} for this format (see `pinhole cameras --devices`)",
                path.display(),
                pix.width,
                pix.height
            )));
        }
        // A media-controller sensor is known by its entity name: the sensor table gives its
        // black level, gain law and colour matrix unless the config says otherwise.
        let bits = match crate::sources::fourcc::classify(pix.fourcc) {
            Some(crate::sources::fourcc::PixelKind::Raw { bits, .. }) => Some(bits),
            _ => None,
        };
        let laws: Option<ResolvedSensor> = pipeline.as_ref().zip(bits).map(|(p, bits)| {
            sensor::resolve(
                &p.path.sensor.name,
                bits,
                &SensorOverride {
                    black_level: (self.cfg.black_level > 0.0).then_some(self.cfg.black_level),
                    gain_law: self.cfg.gain_unity.map(GainLaw::linear),
                    color_matrix: self
                        .cfg
                        .color_matrix
                        .as_deref()
                        .and_then(|m| <[f32; 9]>::try_from(m).ok()),
                },
            )
        });
        let black = laws
            .as_ref()
            .map_or(self.cfg.black_level, |l| l.black_level);
        let fmt = device::stream_format(&pix, &self.camera, black)?;
        let mut fmt = align_samples(fmt, self.cfg.sample_alignment);
        if let (Some(l), StreamFormat::Raw { meta, .. }) = (&laws, &mut fmt) {
            if l.model.is_some() || self.cfg.color_matrix.is_some() {
                meta.color_matrices = vec![l.frame_color_matrix()];
            }
        }
        if first {
            if let Some(l) = &laws {
                match (l.model, l.note()) {
                    (Some(m), None) => (self.say)(&format!(
                        "sensor `{}`: {} from the sensor table (black level {}, its gain law, a D65 colour matrix)",
                        pipeline.as_ref().map_or("", |p| p.path.sensor.name.as_str()),
                        m.description,
                        l.black_level
                    )),
                    (_, Some(n)) => (self.say)(&format!("note: {n}")),
                    (None, None) => {}
                }
            }
            self.gain_law = laws.as_ref().and_then(|l| l.gain_law);
            self.format = fmt.clone();
        } else if !same_shape(&self.format, &fmt) {
            return Err(Error::Invalid(format!(
                "{}: the camera came back as {:?}, not as the stream started ({:?})",
                path.display(),
                fmt.size(),
                self.format.size()
            )));
        }
        // Controls before the frame rate: blanking is a control, and auto modes must be off
        // before manual values are taken.
        self.report_refused(apply_controls(&controls, &settings), &path)?;
        self.interval_s = self.set_rate(fd, t, &controls, &path, (pix.width, pix.height), first)?;
        let expo = self.exposure_controls(&controls, (pix.width, pix.height));
        // Check the buffers fit before streaming.
        let planes = pix.planes.len().max(1);
        let ring = MmapRing::start(Arc::clone(&node.handle), t, planes, self.cfg.buffers, fmt)
            .map_err(|e| match (&pipeline, e.raw_os_error()) {
                (Some(p), Some(libc::EPIPE)) => Error::Invalid(format!(
                    "{}: starting the stream: {e}: {}",
                    path.display(),
                    p.explain_mismatch(pix.fourcc, (pix.width, pix.height))
                )),
                _ => io_err("starting the stream", &path, e),
            })?;
        let conn = Connection {
            node,
            ring,
            controls,
            pipeline,
            expo,
            quirk_said: false,
        };
        self.sequence.new_stream();
        self.current = read_exposure(&conn);
        self.in_force.clear();
        Ok(conn)
    }

    /// Says each control the driver refused (the camera goes on without it); a config error
    /// (no such control, a value out of range) refuses the camera.
    fn report_refused(&self, r: Result<Vec<String>>, path: &std::path::Path) -> Result<()> {
        match r {
            Ok(refused) => {
                for m in refused {
                    (self.say)(&format!("{}: {m}; going on without it", path.display()));
                }
                Ok(())
            }
            Err(e) => Err(Error::Invalid(format!("{}: {e}", path.display()))),
        }
    }

    /// Sets the configured frame rate: `VIDIOC_S_PARM` where the node has it, else the
    /// sensor's vertical blanking (media-controller sensors); returns the interval in force.
    fn set_rate(
        &self,
        fd: i32,
        t: u32,
        controls: &[(i32, ControlDesc)],
        path: &std::path::Path,
        (w, h): (u32, u32),
        first: bool,
    ) -> Result<f64> {
        let blanking = Blanking::find(controls);
        if let Some(fps) = self.cfg.fps {
            let (num, den) = fps_fraction(fps);
            match ioctl::set_frame_interval(fd, t, num, den) {
                Ok(Some(_)) => {}
                Ok(None) | Err(_) if blanking.is_some() => {
                    let b = blanking.as_ref().expect("checked");
                    if let Err(e) = b.set_fps(fps, (w, h)) {
                        (self.say)(&format!(
                            "{}: frame rate {fps} not set: {e}",
                            path.display()
                        ));
                    }
                }
                Ok(None) => {
                    if first {
                        (self.say)(&format!(
                            "{}: the node has no frame-rate setting (no S_PARM, no sensor blanking controls); streaming at the rate the driver gives",
                            path.display()
                        ));
                    }
                }
                Err(e) if matches!(e.raw_os_error(), Some(libc::ENOTTY) | Some(libc::EINVAL)) => {
                    if first {
                        (self.say)(&format!(
                            "{}: the node has no frame-rate setting ({e}); streaming at the rate the driver gives",
                            path.display()
                        ));
                    }
                }
                Err(e) => return Err(io_err("setting the frame rate", path, e)),
            }
        }
        Ok(match ioctl::get_frame_interval(fd, t) {
            Ok(Some((n, d))) if d > 0 && n > 0 => f64::from(n) / f64::from(d),
            _ => match blanking.and_then(|b| b.fps((w, h))) {
                Some(f) => 1.0 / f,
                None => self.cfg.fps.map_or(0.0, |f| 1.0 / f),
            },
        })
    }

    fn exposure_controls(
        &self,
        controls: &[(i32, ControlDesc)],
        (w, _h): (u32, u32),
    ) -> ExposureControls {
        let find = |key: &str| find_control(controls, key).map(|(fd, c)| (fd, c.clone()));
        // A sensor sub-device's `exposure` counts lines: a line lasts (width + hblank) pixels
        // at the pixel rate.
        let line_s = Blanking::find(controls).and_then(|b| b.line_seconds(w));
        let exposure = find("exposure_time_absolute")
            .map(|(fd, c)| (fd, c, EXPOSURE_ABSOLUTE_UNIT_S))
            .or_else(|| {
                find("exposure")
                    .and_then(|(fd, c)| self.cfg.exposure_unit_s.or(line_s).map(|u| (fd, c, u)))
            });
        let law = self.gain_law.or(self.cfg.gain_unity.map(GainLaw::linear));
        let gain = law.and_then(|law| {
            find("analogue_gain")
                .or_else(|| find("gain"))
                .map(|(fd, c)| (fd, c, law))
        });
        ExposureControls { exposure, gain }
    }

    /// The exposure loop for this camera, if it can run one: a RAW stream, `auto_exposure` on,
    /// and an exposure or gain control whose units are known and that the config leaves free.
    fn auto_exposure(&self, conn: &Connection) -> Option<AutoExposure> {
        if !self.cfg.auto_exposure || !matches!(self.format, StreamFormat::Raw { .. }) {
            return None;
        }
        let free = |d: &ControlDesc| {
            !self
                .cfg
                .controls
                .contains_key(&device::control_key(&d.name))
                && !d.read_only()
        };
        let exposure = conn.expo.exposure.clone().filter(|(_, d, _)| free(d));
        let gain = conn.expo.gain.clone().filter(|(_, d, _)| free(d));
        if exposure.is_none() && gain.is_none() {
            return None;
        }
        let (now_e, now_g) = read_exposure(conn);
        let interval = (self.interval_s > 0.0).then_some(self.interval_s as f32);
        let e_range = match &exposure {
            Some((_, d, unit)) => [
                d.minimum.max(1) as f32 * *unit as f32,
                d.maximum.max(1) as f32 * *unit as f32,
            ],
            None => {
                let e = now_e.or(interval).unwrap_or(1.0 / 30.0);
                [e, e]
            }
        };
        let g_range = match &gain {
            Some((_, d, law)) => {
                // A proportional law gives 0 at code 0; the lowest usable gain is then code 1's.
                let at = |c: i64| law.gain(c) as f32;
                let lo = if at(d.minimum) > 0.0 {
                    at(d.minimum)
                } else {
                    at(d.minimum.max(1))
                };
                [lo, at(d.maximum).max(lo)]
            }
            None => {
                let g = now_g.unwrap_or(1.0);
                [g, g]
            }
        };
        let mut cfg = AeConfig::new(e_range, g_range);
        cfg.frame_interval_s = interval;
        cfg.control_delay_frames = self.cfg.control_delay.max(1);
        let current = Settings {
            exposure_s: now_e.unwrap_or(e_range[0]).clamp(e_range[0], e_range[1]),
            gain: now_g.unwrap_or(g_range[0]).clamp(g_range[0], g_range[1]),
        };
        match AutoExposure::new(cfg, current) {
            Ok(ae) => Some(ae),
            Err(e) => {
                (self.say)(&format!("auto exposure off: {e}"));
                None
            }
        }
    }

    /// Runs the exposure loop on the newest statistics; writes its request to the controls.
    fn run_auto_exposure(&mut self) {
        let (Some(ae), Some(conn)) = (self.ae.as_mut(), self.conn.as_ref()) else {
            return;
        };
        let Some(stats) = self.feedback.take() else {
            return;
        };
        let in_force = Settings {
            exposure_s: self.current.0.unwrap_or(ae.config().exposure_s[0]),
            gain: self.current.1.unwrap_or(ae.config().gain[0]),
        };
        let Some(req) = ae.update(&stats, Some(in_force)) else {
            return;
        };
        if let Some((fd, d, unit)) = &conn.expo.exposure {
            let raw = (f64::from(req.exposure_s) / unit).round() as i64;
            let _ = ioctl::set_control(*fd, d.id, d.kind, raw.clamp(d.minimum, d.maximum));
        }
        if let Some((fd, d, law)) = &conn.expo.gain {
            let raw = law.code_in(f64::from(req.gain), d.minimum, d.maximum);
            let _ = ioctl::set_control(*fd, d.id, d.kind, raw);
        }
        let now = read_exposure(conn);
        self.schedule(now);
    }

    /// Exposure/gain just written apply from `control_delay` frames on.
    fn schedule(&mut self, now: (Option<f32>, Option<f32>)) {
        let from = self.sequence.last().map_or(0, |s| s + 1) + u64::from(self.cfg.control_delay);
        if self.in_force.len() == self.in_force.capacity() {
            self.in_force.pop_front();
        }
        self.in_force.push_back((from, now.0, now.1));
    }

    /// Applies queued control changes; records when exposure/gain changes take effect.
    fn apply_pending(&mut self) {
        let Some(conn) = &self.conn else { return };
        let mut changed = false;
        while let Some(settings) = self.mailbox.next.pop() {
            match apply_controls(&conn.controls, &settings) {
                Ok(refused) => {
                    changed = true;
                    for m in refused {
                        (self.say)(&format!("control not applied: {m}"));
                    }
                }
                Err(e) => (self.say)(&format!("controls not applied: {e}")),
            }
            for (k, v) in settings {
                self.cfg.controls.insert(k, v);
            }
        }
        if changed {
            let now = read_exposure(conn);
            self.schedule(now);
        }
    }

    /// Exposure and gain in force for the frame with global sequence `seq`.
    fn settings_for(&mut self, seq: u64) -> (Option<f32>, Option<f32>) {
        while let Some(&(from, e, g)) = self.in_force.front() {
            if from <= seq {
                self.current = (e, g);
                self.in_force.pop_front();
            } else {
                break;
            }
        }
        self.current
    }

    fn lose(&mut self, why: String) {
        if let Some(c) = self.conn.take() {
            c.ring.stop();
        }
        self.lost_at.get_or_insert_with(Instant::now);
        if self.status.set(SourceState::Waiting, &why) {
            (self.say)(&format!("camera lost ({why}); looking for it again"));
        }
    }

    fn reconnect(&mut self, stop: &AtomicBool) {
        if self.last_try.is_some_and(|t| t.elapsed() < RESCAN) {
            sleep_unless(stop, RESCAN);
        }
        self.last_try = Some(Instant::now());
        let node = self.find_node();
        let Some(node) = node else { return };
        match self.start(node, false) {
            Ok(c) => {
                let away = self.lost_at.map_or(Duration::ZERO, |t| t.elapsed());
                (self.say)(&format!(
                    "camera back on {} after {:.2} s",
                    c.node.info.path.display(),
                    away.as_secs_f64()
                ));
                self.conn = Some(c);
                self.status.reconnects.fetch_add(1, Ordering::Relaxed);
                self.status.set(SourceState::Streaming, "");
            }
            Err(e) => {
                // Said once per distinct reason, not at every rescan.
                let why = e.to_string();
                if self.status.reason() != why {
                    (self.say)(&format!("camera found but not usable yet: {why}"));
                    self.status.set_reason(&why);
                }
            }
        }
    }

    /// How long without a frame counts as a stall: `stall_frames` frame intervals, at least
    /// `STALL_MIN`; `None` when restarting is off.
    fn stall_timeout(&self) -> Option<Duration> {
        if self.cfg.stall_frames == 0 {
            return None;
        }
        let frames =
            Duration::from_secs_f64(self.interval_s.max(0.0) * f64::from(self.cfg.stall_frames));
        Some(frames.max(STALL_MIN))
    }

    /// A poll that timed out: if no frame came for the stall timeout, restart the stream in
    /// place the first time and reopen the camera after that, until frames come. Said once per
    /// stall; every restart is counted in `SourceStatus::restarts`. The time without frames
    /// counts as missed frames, as after a reconnect.
    fn check_stall(&mut self) {
        let now = Instant::now();
        let since = *self.stall.since.get_or_insert(now);
        let Some(timeout) = self.stall_timeout() else {
            return;
        };
        let waited = now.duration_since(since);
        if waited < timeout {
            return;
        }
        let Some(conn) = self.conn.as_ref() else {
            return;
        };
        if self.stall.tries == 0 {
            (self.say)(&format!(
                "camera stalled: no frame for {:.1} s; restarting its stream (then reopening \
                 it, until frames come)",
                waited.as_secs_f64()
            ));
            self.status.set(SourceState::Waiting, "stalled: no frames");
            self.stall.began = Some(since);
            // The frames it would have sent from the one that did not come on.
            let due = since + Duration::from_secs_f64(self.interval_s.max(0.0));
            self.lost_at.get_or_insert(due.min(now));
        }
        self.stall.tries += 1;
        self.stall.since = Some(now);
        self.status.restarts.fetch_add(1, Ordering::Relaxed);
        if self.stall.tries == 1 {
            match conn.ring.restart() {
                // The driver numbers the restarted stream from 0.
                Ok(()) => self.sequence.new_stream(),
                Err(e) => self.lose(format!("restarting a stalled stream: {e}")),
            }
            return;
        }
        self.reopen_stalled();
    }

    /// Closes the stalled camera and opens it again, as a reconnect does; if it is not there
    /// or not usable, the source goes on looking for it as after a loss.
    /// The camera's node now: by its stable id once it has been opened, else by path.
    fn find_node(&self) -> Option<Node> {
        match &self.id {
            Some(id) => device::find_by_id(id),
            None => self
                .cfg
                .device
                .as_deref()
                .and_then(|p| device::open(p).ok()),
        }
    }

    fn reopen_stalled(&mut self) {
        if let Some(c) = self.conn.take() {
            c.ring.stop();
        }
        let node = self.find_node();
        let Some(node) = node else {
            self.lose("the stalled camera is gone".into());
            return;
        };
        match self.start(node, false) {
            Ok(c) => {
                self.conn = Some(c);
                self.status.reconnects.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => self.lose(format!("reopening the stalled camera: {e}")),
        }
    }

    /// A frame arrived: the stall watch starts again, and a stall that was on is over.
    fn frame_arrived(&mut self, driver_sequence: u32) {
        self.stall.since = Some(Instant::now());
        self.stall.last_driver_sequence = Some(driver_sequence);
        if self.stall.tries > 0 {
            let away = self.stall.began.map_or(0.0, |t| t.elapsed().as_secs_f64());
            (self.say)(&format!(
                "camera delivering again after {away:.2} s without frames ({} restart{})",
                self.stall.tries,
                if self.stall.tries == 1 { "" } else { "s" }
            ));
            self.stall.tries = 0;
            self.stall.began = None;
            self.status.set(SourceState::Streaming, "");
        }
    }
}

/// The stream's format with `sample_alignment` applied: MSB-aligned 16-bit containers are
/// read shifted down to the sensor's depth. Other packings have no container to align in.
fn align_samples(fmt: StreamFormat, alignment: SampleAlignment) -> StreamFormat {
    match (fmt, alignment) {
        (
            StreamFormat::Raw {
                width,
                height,
                layout,
                packing: crate::frame::Packing::U16Le,
                stride,
                meta,
            },
            SampleAlignment::Msb,
        ) => StreamFormat::Raw {
            width,
            height,
            layout,
            packing: crate::frame::Packing::msb_aligned(meta.bits_per_sample)
                .unwrap_or(crate::frame::Packing::U16Le),
            stride,
            meta,
        },
        (fmt, _) => fmt,
    }
}

fn same_shape(a: &StreamFormat, b: &StreamFormat) -> bool {
    match (a, b) {
        (
            StreamFormat::Raw {
                width,
                height,
                layout,
                packing,
                ..
            },
            StreamFormat::Raw {
                width: w2,
                height: h2,
                layout: l2,
                packing: p2,
                ..
            },
        ) => (width, height, layout, packing) == (w2, h2, l2, p2),
        (
            StreamFormat::Video {
                format,
                width,
                height,
                ..
            },
            StreamFormat::Video {
                format: f2,
                width: w2,
                height: h2,
                ..
            },
        ) => (format, width, height) == (f2, w2, h2),
        _ => false,
    }
}

/// `fps` as a frame interval fraction (30 -> 1/30, 29.97 -> 1001/30000).
fn fps_fraction(fps: f64) -> (u32, u32) {
    if (fps - fps.round()).abs() < 1e-6 {
        (1, fps.round() as u32)
    } else {
        let den = (fps * 1001.0).round() as u32;
        (1001, den.max(1))
    }
}

fn sleep_unless(stop: &AtomicBool, d: Duration) {
    let end = Instant::now() + d;
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if now >= end {
            break;
        }
        std::thread::sleep((end - now).min(Duration::from_millis(20)));
    }
}

fn read_exposure(c: &Connection) -> (Option<f32>, Option<f32>) {
    let e = c.expo.exposure.as_ref().and_then(|(fd, d, unit)| {
        ioctl::get_control(*fd, d.id, d.kind)
            .ok()
            .map(|v| (v as f64 * unit) as f32)
    });
    let g = c.expo.gain.as_ref().and_then(|(fd, d, law)| {
        ioctl::get_control(*fd, d.id, d.kind)
            .ok()
            .map(|v| law.gain(v) as f32)
            .filter(|g| g.is_finite())
    });
    (e, g)
}

/// `V4L2_CTRL_FLAG_MODIFY_LAYOUT`: setting the control changes the buffer layout (a flip on
/// a Bayer sensor changes the colour order).
const CTRL_FLAG_MODIFY_LAYOUT: u32 = 0x0400;

/// Whether a control changes the format the sensor sends (flips on most raw sensors).
pub fn modifies_layout(c: &ControlDesc) -> bool {
    c.flags & CTRL_FLAG_MODIFY_LAYOUT != 0
}

/// The control with config key `key`, with the descriptor it is set through.
fn find_control<'a>(
    controls: &'a [(i32, ControlDesc)],
    key: &str,
) -> Option<(i32, &'a ControlDesc)> {
    controls
        .iter()
        .find(|(_, c)| device::control_key(&c.name) == key)
        .map(|(fd, c)| (*fd, c))
}

/// A sensor's blanking controls (media-controller sensors set the frame rate through them,
/// not through `VIDIOC_S_PARM`).
struct Blanking {
    pixel_rate: i64,
    hblank: (i32, ControlDesc),
    vblank: (i32, ControlDesc),
}

const CID_VBLANK: u32 = 0x009e_0901;
const CID_HBLANK: u32 = 0x009e_0902;
const CID_PIXEL_RATE: u32 = 0x009f_0902;

impl Blanking {
    fn find(controls: &[(i32, ControlDesc)]) -> Option<Self> {
        let by_id = |id| controls.iter().find(|(_, c)| c.id == id).cloned();
        let (rfd, rate) = by_id(CID_PIXEL_RATE)?;
        let pixel_rate = ioctl::get_control(rfd, rate.id, rate.kind).ok()?;
        Some(Self {
            pixel_rate,
            hblank: by_id(CID_HBLANK)?,
            vblank: by_id(CID_VBLANK)?,
        })
    }

    fn get(c: &(i32, ControlDesc)) -> Option<i64> {
        ioctl::get_control(c.0, c.1.id, c.1.kind).ok()
    }

    fn line_seconds(&self, width: u32) -> Option<f64> {
        let line = i64::from(width) + Self::get(&self.hblank)?;
        (self.pixel_rate > 0 && line > 0).then(|| line as f64 / self.pixel_rate as f64)
    }

    fn fps(&self, (w, h): (u32, u32)) -> Option<f64> {
        crate::sources::mc::fps_from_blanking(
            self.pixel_rate,
            w,
            h,
            Self::get(&self.hblank)?,
            Self::get(&self.vblank)?,
        )
    }

    fn set_fps(&self, fps: f64, (w, h): (u32, u32)) -> std::result::Result<(), String> {
        let hblank = Self::get(&self.hblank).ok_or("hblank unreadable")?;
        let v = &self.vblank.1;
        let vblank = crate::sources::mc::vblank_for_fps(
            self.pixel_rate,
            w,
            h,
            hblank,
            fps,
            (v.minimum, v.maximum, v.step),
        )
        .ok_or("the pixel rate or the line length is 0")?;
        ioctl::set_control(self.vblank.0, v.id, v.kind, vblank)
            .map_err(|e| format!("vblank {vblank}: {e}"))
    }
}

/// Sets controls by config key, checking each against what the driver says it takes. Auto
/// modes go first: a manual exposure or white balance is refused (or ignored) while its auto
/// mode is on. A key the camera does not have or a value out of range is a config error
/// (`Err`); a value the driver refuses is reported in the `Ok` list and the rest still apply.
pub fn apply_controls(
    controls: &[(i32, ControlDesc)],
    settings: &[(String, ControlValue)],
) -> Result<Vec<String>> {
    let mut ordered: Vec<&(String, ControlValue)> = settings.iter().collect();
    // Stable: auto modes (`auto_exposure`, `white_balance_automatic`, `exposure_auto`,
    // `gain_automatic`, `focus_automatic_continuous`) before everything else.
    ordered.sort_by_key(|(k, _)| !(k.contains("auto")));
    let mut refused = Vec::new();
    for (key, value) in ordered {
        let Some((fd, c)) = find_control(controls, key) else {
            let mut keys: Vec<String> = controls
                .iter()
                .filter(|(_, c)| c.kind.settable() && !c.read_only())
                .map(|(_, c)| device::control_key(&c.name))
                .collect();
            keys.sort();
            return Err(Error::config(
                format!("source.v4l2.controls.{key}"),
                format!("the camera has no such control; it has {}", keys.join(", ")),
            ));
        };
        let v = control_value(c, value)
            .map_err(|m| Error::config(format!("source.v4l2.controls.{key}"), m))?;
        if let Err(e) = ioctl::set_control(fd, c.id, c.kind, v) {
            refused.push(format!("the driver refused `{key}` = {v}: {e}"));
        }
    }
    Ok(refused)
}

fn control_value(c: &ControlDesc, v: &ControlValue) -> std::result::Result<i64, String> {
    if !c.kind.settable() || c.read_only() {
        return Err(format!(
            "`{}` is a {} control pinhole cannot set",
            c.name,
            c.kind.name()
        ));
    }
    let n = match (v, c.kind) {
        (ControlValue::Bool(b), _) => i64::from(*b),
        (ControlValue::Int(i), _) => *i,
        (ControlValue::Name(s), ControlKind::Menu | ControlKind::IntegerMenu) => {
            let key = device::control_key(s);
            match c.menu.iter().find(|(_, l)| device::control_key(l) == key) {
                Some((i, _)) => i64::from(*i),
                None => {
                    return Err(format!(
                        "`{s}` is not an entry of `{}`; its entries are {}",
                        c.name,
                        c.menu
                            .iter()
                            .map(|(_, l)| format!("\"{l}\""))
                            .collect::<Vec<_>>()
                            .join(", ")
                    ))
                }
            }
        }
        (ControlValue::Name(s), _) => {
            return Err(format!("`{}` takes a number, not \"{s}\"", c.name))
        }
    };
    if c.kind != ControlKind::Bitmask && (n < c.minimum || n > c.maximum) {
        return Err(format!(
            "{n} is outside {}..={} for `{}`",
            c.minimum, c.maximum, c.name
        ));
    }
    Ok(n)
}

impl FrameSource for V4l2Source {
    fn next_frame(&mut self, stop: &AtomicBool) -> Option<SourceFrame> {
        loop {
            if stop.load(Ordering::Relaxed) || self.limit.is_some_and(|l| self.emitted >= l) {
                self.status.set(SourceState::Stopped, "");
                return None;
            }
            if self.conn.is_none() {
                // The stall watch starts afresh on the stream a reconnect brings.
                self.stall.since = None;
                self.reconnect(stop);
                continue;
            }
            self.apply_pending();
            self.run_auto_exposure();
            let conn = self.conn.as_ref().expect("connected");
            let fd = conn.ring.fd();
            let mut pfd = libc::pollfd {
                fd,
                events: libc::POLLIN | libc::POLLPRI,
                revents: 0,
            };
            // SAFETY: one valid pollfd.
            let r = unsafe { libc::poll(&mut pfd, 1, POLL_MS) };
            if r < 0 {
                let e = io::Error::last_os_error();
                if e.kind() == io::ErrorKind::Interrupted {
                    continue;
                }
                self.lose(format!("poll: {e}"));
                continue;
            }
            if r == 0 {
                self.check_stall();
                continue;
            }
            if pfd.revents & (libc::POLLERR | libc::POLLHUP | libc::POLLNVAL) != 0
                && pfd.revents & libc::POLLIN == 0
            {
                let why = if pfd.revents & libc::POLLHUP != 0 {
                    "the device hung up"
                } else {
                    "the device reported an error"
                };
                self.lose(why.to_string());
                continue;
            }
            let d = match conn.ring.dequeue() {
                Ok(Some(d)) => d,
                Ok(None) => continue,
                // ENODEV, EIO, EPIPE or anything else: the stream is gone; look for the camera.
                Err(e) => {
                    self.lose(format!("dequeuing a buffer: {e}"));
                    continue;
                }
            };
            self.frame_arrived(d.sequence);
            let resumed = self.lost_at.is_some();
            let conn = self.conn.as_mut().expect("connected");
            let away = match self.lost_at.take() {
                // Frames the camera would have sent while it was away.
                Some(t) if self.interval_s > 0.0 => {
                    (t.elapsed().as_secs_f64() / self.interval_s) as u64
                }
                _ => 0,
            };
            let step = self.sequence.next(d.sequence, away);
            self.driver_dropped += step.driver_dropped;
            self.status.add_driver_dropped(step.driver_dropped);
            if let Some(q) = step.quirk.filter(|_| !conn.quirk_said) {
                conn.quirk_said = true;
                (self.say)(&match q {
                    Quirk::Repeated { driver } => format!(
                        "note: the driver numbered two frames {driver}; pinhole numbers them \
                         on by one (said once per stream)"
                    ),
                    Quirk::Backwards { from, to } => format!(
                        "note: the driver's frame numbers went back from {from} to {to}; pinhole \
                         numbers frames on by one (said once per stream)"
                    ),
                });
            }
            let (global, missed) = (step.global, step.missed);
            self.status.frames.fetch_add(1, Ordering::Relaxed);
            if d.error() {
                conn.ring.requeue(d.index);
                return Some(SourceFrame::Bad(Error::Invalid(format!(
                    "{}: the driver marked frame {} as corrupt",
                    self.camera, d.sequence
                ))));
            }
            let pixels = match conn.ring.lend(&d) {
                Ok(b) => Pixels::Buffer(b),
                // The ring has queued it back already.
                Err(e) => {
                    return Some(SourceFrame::Bad(Error::Invalid(format!(
                        "{}: the driver's buffer for frame {} is not a whole frame: {e}",
                        self.camera, d.sequence
                    ))))
                }
            };
            self.emitted += 1;
            let (exposure_s, gain) = self.settings_for(global);
            return Some(SourceFrame::Frame(Captured {
                pixels,
                monotonic_ns: d.monotonic().then_some(d.timestamp_ns),
                recorded_ns: None,
                driver_sequence: Some(global),
                driver_dropped: self.driver_dropped,
                exposure_s,
                gain,
                missed,
                resumed,
            }));
        }
    }

    fn is_live(&self) -> bool {
        true
    }

    fn status(&self) -> Option<Arc<SourceStatus>> {
        Some(Arc::clone(&self.status))
    }

    fn feedback(&self) -> Option<Arc<Feedback>> {
        self.ae.as_ref().map(|_| Arc::clone(&self.feedback))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{Packing, RawMeta, SampleLayout};

    fn raw(packing: Packing, bits: u8) -> StreamFormat {
        StreamFormat::Raw {
            width: 4,
            height: 2,
            layout: SampleLayout::Mono,
            packing,
            stride: 8,
            meta: RawMeta::new("t", bits),
        }
    }

    #[test]
    fn msb_alignment_shifts_16_bit_containers_by_the_sensor_depth_and_nothing_else() {
        let aligned = align_samples(raw(Packing::U16Le, 12), SampleAlignment::Msb);
        assert_eq!(aligned, raw(Packing::U16LeMsb { bits: 12 }, 12));
        // The default, and packings with no container to align in, stay as they are.
        assert_eq!(
            align_samples(raw(Packing::U16Le, 10), SampleAlignment::Lsb),
            raw(Packing::U16Le, 10)
        );
        assert_eq!(
            align_samples(raw(Packing::Mipi10, 10), SampleAlignment::Msb),
            raw(Packing::Mipi10, 10)
        );
    }
}
