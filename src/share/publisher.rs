//! The daemon side: one `Publisher` per camera, used by the graph's last stage as its
//! `FrameSink`.
//!
//! Why loans and not `send_copy`: the last ISP stage writes its output rows straight into the
//! loaned sample, so the only write of the final pixels is the one into shared memory, and a
//! subscriber maps those same pages. The publisher never touches the pixels itself.
//!
//! Uninitialised loans: iceoryx2 hands out `[MaybeUninit<u8>]` because the chunk may hold an
//! older frame, not because its bytes are undefined: the segment is a POSIX shared-memory
//! object mapped with `mmap`, which the kernel zero-fills on creation and which thereafter only
//! ever holds bytes written by publishers. Memory obtained from the OS is initialised as far as
//! Rust is concerned, so lending it as `&mut [u8]` is sound. The contract of `FrameSink` is that
//! the stage writes every byte before `commit`; if it does not, subscribers see stale pixels of an
//! older frame, never undefined values. No per-frame zero fill is therefore done (it would cost
//! a full extra write of 37 MB per 12 MP frame).
//!
//! Shared-memory budget: see `Publisher::shm_budget_bytes`. It is fixed when the publisher is
//! created, whatever subscribers do.

use std::mem::MaybeUninit;

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use super::header::{CameraInfoMsg, CameraInfoWire, FrameHeader, LAYOUT_VERSION};
use super::{
    attr_key, attr_value, camera_info_service_name, create_publisher_node, frames_service_name,
    monotonic_ns, service_name, validate_camera_name, Ipc, CAMERA_ATTRIBUTE, VERSION_ATTRIBUTE,
};
use crate::error::{Error, Result};

/// Samples one subscriber may hold at once. Two, so that a binding's `frame = sub.next()` loop
/// (where the previous frame is released only after `next` returns the new one) never runs
/// out; `Subscriber` refuses a third with `Error::FramesHeld` (the publisher sizes its segment
/// for this many per subscriber).
pub const MAX_BORROWED_PER_SUBSCRIBER: usize = 2;
/// Loans the publisher has in flight: the graph loans, writes, commits, one frame at a time.
pub(super) const MAX_LOANS: usize = 1;
/// Largest frame accepted (a 12 MP RGB8 frame is 36 MB; this leaves room for 8K x 8K / 4).
pub const MAX_FRAME_BYTES: usize = 256 << 20;
/// Bound on history, buffers and subscribers: keeps a typo in a config from reserving tens of
/// gigabytes of shared memory.
const MAX_QUEUE: usize = 16;
const MAX_SUBSCRIBERS: usize = 32;
/// How often the publisher removes ports of dead subscriber processes.
const CLEANUP_INTERVAL_NS: u64 = 1_000_000_000;
/// Management segments (service configs, connection queues, event) per camera; measured at a
/// few tens of KiB, bounded generously.
pub(super) const SHM_OVERHEAD_BYTES: usize = 1 << 20;

/// How a camera is published.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PublishOptions {
    /// Largest frame in bytes (width * height * 3 for RGB8).
    pub max_frame_bytes: usize,
    /// Frames kept for subscribers that join late (0 = they get the next frame).
    pub history: usize,
    /// Frames queued per subscriber before the oldest is overwritten.
    pub subscriber_buffer: usize,
    /// Subscribers that can be connected at once.
    pub max_subscribers: usize,
}

impl Default for PublishOptions {
    fn default() -> Self {
        Self::for_frame(1920, 1080)
    }
}

impl PublishOptions {
    /// Options for RGB8 frames of `width` x `height`: no history, two queued frames per
    /// subscriber, four subscribers.
    pub fn for_frame(width: usize, height: usize) -> Self {
        Self {
            max_frame_bytes: width.saturating_mul(height).saturating_mul(3),
            history: 0,
            subscriber_buffer: 2,
            max_subscribers: 4,
        }
    }

    pub fn validate(&self) -> Result<()> {
        let check = |key: &str, value: usize, lo: usize, hi: usize| {
            if value < lo || value > hi {
                Err(Error::config(
                    key,
                    format!("{value} is out of range {lo}..={hi}"),
                ))
            } else {
                Ok(())
            }
        };
        check(
            "share.max_frame_bytes",
            self.max_frame_bytes,
            1,
            MAX_FRAME_BYTES,
        )?;
        check("share.history", self.history, 0, MAX_QUEUE)?;
        check(
            "share.subscriber_buffer",
            self.subscriber_buffer,
            1,
            MAX_QUEUE,
        )?;
        check(
            "share.max_subscribers",
            self.max_subscribers,
            1,
            MAX_SUBSCRIBERS,
        )?;
        Ok(())
    }
}

/// Counters of what the publisher did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PublisherStats {
    pub frames_sent: u64,
    /// Frames loaned and then discarded or replaced without being sent.
    pub frames_discarded: u64,
    /// Pixel bytes the publisher copied. Only `publish_copy` copies; the `FrameSink` path
    /// writes through the loan and leaves this at 0.
    pub bytes_copied: u64,
}

type FrameLoan = SampleMutUninit<Ipc, [MaybeUninit<u8>], FrameHeader>;

/// Publishes one camera's frames and camera model.
pub struct Publisher {
    // Field order is drop order: the loan goes back before its port, ports before services.
    pending: Option<FrameLoan>,
    frames: IoxPublisher<Ipc, [u8], FrameHeader>,
    info: IoxPublisher<Ipc, CameraInfoWire, ()>,
    notifier: Notifier<Ipc>,
    frames_service: publish_subscribe::PortFactory<Ipc, [u8], FrameHeader>,
    _info_service: publish_subscribe::PortFactory<Ipc, CameraInfoWire, ()>,
    _event_service: event::PortFactory<Ipc>,
    node: Node<Ipc>,
    camera: String,
    max_frame_bytes: usize,
    stats: PublisherStats,
    last_cleanup_ns: u64,
}

fn share_err(camera: &str, what: &str, e: impl std::fmt::Debug) -> Error {
    Error::Share(format!("camera `{camera}`: {what}: {e:?}"))
}

impl Publisher {
    /// Creates (or re-opens, if subscribers kept them alive) the camera's services.
    pub fn new(camera: &str, opts: &PublishOptions) -> Result<Self> {
        validate_camera_name(camera)?;
        opts.validate()?;
        // Before anything is reserved: a segment larger than the free space of the filesystem
        // holding the ipc root would be created and then fault (SIGBUS) when a frame first
        // touches the missing pages.
        super::budget::check_shm(camera, opts)?;
        let node = create_publisher_node(&frames_service_name(camera))?;
        let version = LAYOUT_VERSION.to_string();
        let (version_key, version_value) = (attr_key(VERSION_ATTRIBUTE)?, attr_value(&version)?);
        let (camera_key, camera_value) = (attr_key(CAMERA_ATTRIBUTE)?, attr_value(camera)?);
        let attributes = AttributeVerifier::new()
            .require(&version_key, &version_value)
            .and_then(|a| a.require(&camera_key, &camera_value))
            .map_err(|e| share_err(camera, "service attributes", e))?;
        let nodes = opts.max_subscribers + 4;

        let frames_name = service_name(&frames_service_name(camera))?;
        let frames_service = node
            .service_builder(&frames_name)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .enable_safe_overflow(true)
            .history_size(opts.history)
            .subscriber_max_buffer_size(opts.subscriber_buffer)
            .subscriber_max_borrowed_samples(MAX_BORROWED_PER_SUBSCRIBER)
            .max_subscribers(opts.max_subscribers)
            .max_publishers(1)
            .max_nodes(nodes)
            .open_or_create_with_attributes(&attributes)
            .map_err(|e| share_err(camera, "cannot open or create the frames service (another daemon with another pinhole version, or other limits, may hold it)", e))?;
        let frames = frames_service
            .publisher_builder()
            .initial_max_slice_len(opts.max_frame_bytes)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(MAX_LOANS)
            .create()
            .map_err(|e| {
                share_err(
                    camera,
                    "cannot create the frame publisher (is another daemon publishing this camera?)",
                    e,
                )
            })?;

        let info_name = service_name(&camera_info_service_name(camera))?;
        let info_service = node
            .service_builder(&info_name)
            .publish_subscribe::<CameraInfoWire>()
            .enable_safe_overflow(true)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(1)
            .max_subscribers(opts.max_subscribers)
            .max_publishers(1)
            .max_nodes(nodes)
            .open_or_create_with_attributes(&attributes)
            .map_err(|e| share_err(camera, "cannot open or create the camera_info service", e))?;
        let info = info_service
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(|e| share_err(camera, "cannot create the camera_info publisher", e))?;

        let event_service = node
            .service_builder(&frames_name)
            .event()
            .max_notifiers(1)
            .max_listeners(opts.max_subscribers)
            .max_nodes(nodes)
            .open_or_create()
            .map_err(|e| share_err(camera, "cannot open or create the frame event service", e))?;
        let notifier = event_service
            .notifier_builder()
            .create()
            .map_err(|e| share_err(camera, "cannot create the frame notifier", e))?;

        Ok(Self {
            pending: None,
            frames,
            info,
            notifier,
            frames_service,
            _info_service: info_service,
            _event_service: event_service,
            node,
            camera: camera.to_owned(),
            max_frame_bytes: opts.max_frame_bytes,
            stats: PublisherStats::default(),
            last_cleanup_ns: monotonic_ns(),
        })
    }

    pub fn camera(&self) -> &str {
        &self.camera
    }

    pub fn stats(&self) -> PublisherStats {
        self.stats
    }

    /// Subscribers currently connected to the frames service.
    pub fn subscriber_count(&self) -> usize {
        self.frames_service.dynamic_config().number_of_subscribers()
    }

    /// Upper bound of the shared memory this camera uses, in bytes:
    ///
    /// `chunk x (max_subscribers x (subscriber_buffer + MAX_BORROWED_PER_SUBSCRIBER) + history +
    /// loans in flight) + camera_info chunk x (max_subscribers x 2 + 2) + overhead`
    ///
    /// where `chunk = max_frame_bytes + FrameHeader + iceoryx2 sample header` and overhead
    /// bounds the management segments (1 MiB). The counts are those of the service as opened
    /// (a service kept alive by subscribers keeps the limits it was created with). Every chunk
    /// is reserved up front, so this does not grow at run time.
    pub fn shm_budget_bytes(&self) -> usize {
        use super::budget::{frame_chunk, frame_samples, info_bytes};
        let cfg = self.frames_service.static_config();
        let samples = frame_samples(
            cfg.max_subscribers(),
            cfg.subscriber_max_buffer_size(),
            cfg.subscriber_max_borrowed_samples(),
            cfg.history_size(),
        );
        samples * frame_chunk(self.max_frame_bytes)
            + info_bytes(cfg.max_subscribers())
            + SHM_OVERHEAD_BYTES
    }

    /// Lends `len` bytes of shared memory for the next frame. A loan that was neither committed
    /// nor discarded is discarded first.
    pub fn loan_frame(&mut self, len: usize) -> Result<&mut [u8]> {
        if self.pending.take().is_some() {
            self.stats.frames_discarded += 1;
        }
        if len == 0 || len > self.max_frame_bytes {
            return Err(Error::Share(format!(
                "camera `{}`: frame of {len} bytes does not fit the shared-memory chunks of {} bytes; raise max_frame_bytes",
                self.camera, self.max_frame_bytes
            )));
        }
        let sample = self
            .frames
            .loan_slice_uninit(len)
            .map_err(|e| share_err(&self.camera, "cannot loan a frame sample", e))?;
        let payload = self.pending.insert(sample).payload_mut();
        // SAFETY: the slice lies in the mapped shared-memory segment, which is initialised (see
        // the module docs); `u8` has no invalid bit patterns and the same layout as
        // `MaybeUninit<u8>`. The borrow of `self` keeps the sample alive while it is used.
        Ok(unsafe {
            std::slice::from_raw_parts_mut(payload.as_mut_ptr().cast::<u8>(), payload.len())
        })
    }

    /// Sends the loaned frame with `header` (its `publish_monotonic_ns` and `layout_version`
    /// are set here) and wakes blocked subscribers. Returns the number of subscribers reached.
    pub fn commit_frame(&mut self, mut header: FrameHeader) -> Result<usize> {
        let Some(mut sample) = self.pending.take() else {
            return Err(Error::Share(format!(
                "camera `{}`: commit without a loaned frame",
                self.camera
            )));
        };
        if let Err(e) = header.validate(sample.payload().len()) {
            self.stats.frames_discarded += 1;
            return Err(e);
        }
        header.layout_version = LAYOUT_VERSION;
        header.publish_monotonic_ns = monotonic_ns();
        *sample.user_header_mut() = header;
        // SAFETY: every byte is initialised (module docs); the caller wrote the frame into it.
        let sample = unsafe { sample.assume_init() };
        let reached = sample
            .send()
            .map_err(|e| share_err(&self.camera, "cannot send a frame", e))?;
        self.stats.frames_sent += 1;
        // A failed wake-up only means a subscriber polls a little later; the frame is out.
        let _ = self.notifier.notify();
        self.service_connections();
        self.cleanup_dead_subscribers(header.publish_monotonic_ns);
        Ok(reached)
    }

    /// Gives the loaned frame back unsent.
    pub fn discard_frame(&mut self) {
        if self.pending.take().is_some() {
            self.stats.frames_discarded += 1;
        }
    }

    /// Copies `pixels` into a loan and sends it: for sources whose frames already sit in
    /// memory the ISP did not write. Counted in `stats().bytes_copied`.
    pub fn publish_copy(&mut self, header: FrameHeader, pixels: &[u8]) -> Result<usize> {
        header.validate(pixels.len())?;
        self.loan_frame(pixels.len())?.copy_from_slice(pixels);
        self.stats.bytes_copied += pixels.len() as u64;
        self.commit_frame(header)
    }

    /// Publishes the camera model; it stays in the service's history for late subscribers.
    /// Call again whenever the calibration changes.
    pub fn publish_camera_info(&self, info: &CameraInfoMsg) -> Result<()> {
        let wire = CameraInfoWire::from_msg(info)?;
        self.info
            .send_copy(wire)
            .map_err(|e| share_err(&self.camera, "cannot send camera_info", e))?;
        Ok(())
    }

    /// Connects subscribers that joined since the last frame to the camera_info service and
    /// hands them its history (iceoryx2 does this only when the publisher acts). Called on every
    /// frame; a daemon that is idle for long can call it from its idle loop.
    pub fn service_connections(&self) {
        // A subscriber that cannot be connected now is retried on the next frame.
        let _ = self.info.update_connections();
    }

    /// Dead subscriber processes keep their port registered and their borrowed samples
    /// counted until someone removes them; doing it here, rate-limited, frees their slots for
    /// new subscribers without depending on any other process.
    fn cleanup_dead_subscribers(&mut self, now_ns: u64) {
        if now_ns.saturating_sub(self.last_cleanup_ns) >= CLEANUP_INTERVAL_NS {
            self.last_cleanup_ns = now_ns;
            let _ = self.node.try_cleanup_dead_nodes();
        }
    }
}

#[cfg(feature = "daemon")]
impl FrameHeader {
    /// The header for a frame the graph describes.
    pub fn from_info(info: &crate::graph::sink::FrameInfo) -> Self {
        Self {
            format: info.format as u32,
            sequence: info.sequence,
            capture_monotonic_ns: info.capture_monotonic_ns,
            capture_wall_ns: info.capture_wall_ns,
            recorded_ns: info.recorded_ns.unwrap_or(u64::MAX),
            width: info.width,
            height: info.height,
            stride: info.stride,
            exposure_s: info.exposure_s.unwrap_or(f32::NAN),
            gain: info.gain.unwrap_or(f32::NAN),
            wb_gains: info.wb_gains,
            calibration_id: info.calibration_id,
            intrinsics: info.intrinsics.unwrap_or([f64::NAN; 4]),
            driver_sequence: info.driver_sequence.unwrap_or(u64::MAX),
            driver_dropped: info.driver_dropped,
            pipeline_dropped: info.pipeline_dropped,
            flags: if info.resumed {
                super::header::FLAG_RESUMED
            } else {
                0
            },
            ..Self::default()
        }
    }
}

#[cfg(feature = "daemon")]
impl crate::graph::sink::FrameSink for Publisher {
    fn loan(&mut self, len: usize) -> Result<&mut [u8]> {
        self.loan_frame(len)
    }

    fn commit(&mut self, info: &crate::graph::sink::FrameInfo) -> Result<()> {
        self.commit_frame(FrameHeader::from_info(info)).map(|_| ())
    }

    fn discard(&mut self) {
        self.discard_frame();
    }

    fn rectification_changed(&mut self, rect: &crate::isp::plan::Rectification) -> Result<()> {
        self.publish_camera_info(&CameraInfoMsg::rectified(rect))
    }

    fn idle(&mut self) {
        self.service_connections();
        self.cleanup_dead_subscribers(monotonic_ns());
    }
}

#[cfg(feature = "daemon")]
impl CameraInfoMsg {
    /// The ROS CameraInfo that goes with pixels rectified by `rect`, with ROS's meaning: K and
    /// D are the calibrated (distorted) camera, R the rectification rotation, P the camera
    /// matrix of the rectified image, the one that holds for the published pixels (the frame
    /// header repeats its fx, fy, cx, cy).
    pub fn rectified(rect: &crate::isp::plan::Rectification) -> Self {
        let m = &rect.camera_info.model;
        let k = m.intrinsics.matrix();
        let n = rect.new_intrinsics;
        let r = rect.camera_info.rectification;
        Self {
            width: rect.width as u32,
            height: rect.height as u32,
            distortion_model: m.distortion.ros_name().into(),
            d: m.distortion.coefficients(),
            k: [
                k[0][0], k[0][1], k[0][2], k[1][0], k[1][1], k[1][2], k[2][0], k[2][1], k[2][2],
            ],
            r: [
                r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
            ],
            p: [
                n.fx, n.skew, n.cx, 0.0, 0.0, n.fy, n.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            calibration_id: rect.calibration_id,
        }
    }

    /// An uncalibrated camera (frames not rectified): K and P zero, as ROS has it.
    pub fn uncalibrated(width: usize, height: usize) -> Self {
        Self {
            width: width as u32,
            height: height as u32,
            distortion_model: String::new(),
            d: Vec::new(),
            k: [0.0; 9],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [0.0; 12],
            calibration_id: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_are_bounded() {
        assert!(PublishOptions::default().validate().is_ok());
        let o = PublishOptions::for_frame(4000, 3000);
        assert_eq!(o.max_frame_bytes, 36_000_000);
        assert!(o.validate().is_ok());
        for bad in [
            PublishOptions {
                max_frame_bytes: 0,
                ..o.clone()
            },
            PublishOptions {
                max_frame_bytes: MAX_FRAME_BYTES + 1,
                ..o.clone()
            },
            PublishOptions {
                subscriber_buffer: 0,
                ..o.clone()
            },
            PublishOptions {
                history: MAX_QUEUE + 1,
                ..o.clone()
            },
            PublishOptions {
                max_subscribers: 0,
                ..o.clone()
            },
        ] {
            let err = bad.validate().unwrap_err().to_string();
            assert!(err.contains("share."), "{err}");
        }
    }
}
