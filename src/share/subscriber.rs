//! The subscriber library: connect to a camera by name, wait for frames, read them in place.
//!
//! A `Frame` is a view of the sample in shared memory. It borrows the `Subscriber` mutably, so
//! a subscriber holds at most one sample at a time; that is what lets the publisher size its
//! segment once (`MAX_BORROWED_PER_SUBSCRIBER`) and never wait for a reader.

use std::marker::PhantomData;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::event::EventOpenError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern as StaticPattern;
use iceoryx2::service::static_config::StaticConfig;

use super::header::{sequence_gap, CameraInfoMsg, CameraInfoWire, FrameHeader, LAYOUT_VERSION};
use super::{
    attr_key, camera_info_service_name, create_node, frames_service_name, monotonic_ns,
    service_name, validate_camera_name, Ipc, CAMERA_ATTRIBUTE, VERSION_ATTRIBUTE,
};
use crate::error::{Error, Result};

type FrameSample = Sample<Ipc, [u8], FrameHeader>;

/// How long `connect` waits for the daemon's camera_info history.
const CONNECT_INFO_WAIT: Duration = Duration::from_millis(250);

/// A camera seen on this machine.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CameraEntry {
    pub camera: String,
    /// `pinhole.layout_version` of its services.
    pub layout_version: String,
    /// Publishers currently registered (0: the daemon is gone but subscribers keep the service).
    pub publishers: usize,
    pub subscribers: usize,
}

fn attribute(config: &StaticConfig, key: &str) -> Option<String> {
    let key = attr_key(key).ok()?;
    config
        .attributes()
        .key_value(&key, 0)
        .map(|v| v.to_string())
}

/// Cameras whose frames services exist, sorted by name.
pub fn list_cameras() -> Result<Vec<CameraEntry>> {
    let node = create_node()?;
    let mut names = Vec::new();
    Ipc::list(node.config(), |details| {
        let cfg = &details.static_details;
        if let Some(camera) = attribute(cfg, CAMERA_ATTRIBUTE) {
            if cfg.name().as_str() == frames_service_name(&camera)
                && matches!(cfg.messaging_pattern(), StaticPattern::PublishSubscribe(_))
            {
                names.push(camera);
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| Error::Share(format!("cannot list iceoryx2 services: {e:?}")))?;
    names.sort();
    names.dedup();

    let mut out = Vec::with_capacity(names.len());
    for camera in names {
        let name = service_name(&frames_service_name(&camera))?;
        let Some(details) = Ipc::details(&name, node.config(), MessagingPattern::PublishSubscribe)
            .ok()
            .flatten()
        else {
            continue;
        };
        let layout_version =
            attribute(&details.static_details, VERSION_ATTRIBUTE).unwrap_or_else(|| "?".into());
        let (publishers, subscribers) = match node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .open()
        {
            Ok(service) => (
                service.dynamic_config().number_of_publishers(),
                service.dynamic_config().number_of_subscribers(),
            ),
            // Another layout version: the counts are not readable with these types.
            Err(_) => (0, 0),
        };
        out.push(CameraEntry {
            camera,
            layout_version,
            publishers,
            subscribers,
        });
    }
    Ok(out)
}

/// Receives one camera's frames and camera model.
pub struct Subscriber {
    frames: IoxSubscriber<Ipc, [u8], FrameHeader>,
    info: IoxSubscriber<Ipc, CameraInfoWire, ()>,
    listener: Listener<Ipc>,
    frames_service: publish_subscribe::PortFactory<Ipc, [u8], FrameHeader>,
    _info_service: publish_subscribe::PortFactory<Ipc, CameraInfoWire, ()>,
    _event_service: event::PortFactory<Ipc>,
    node: Node<Ipc>,
    camera: String,
    camera_info: Option<CameraInfoMsg>,
    last_sequence: Option<u64>,
    received: u64,
    dropped: u64,
}

/// One received frame, read in place in shared memory.
pub struct Frame<'a> {
    sample: Sample<Ipc, [u8], FrameHeader>,
    gap: u64,
    received_monotonic_ns: u64,
    _subscriber: PhantomData<&'a mut Subscriber>,
}

impl Frame<'_> {
    pub fn header(&self) -> &FrameHeader {
        self.sample.user_header()
    }

    /// The pixels, `header().stride` bytes per row, in the publisher's shared memory.
    pub fn pixels(&self) -> &[u8] {
        self.sample.payload()
    }

    /// An `image` view over the same memory (no copy).
    pub fn image(&self) -> image::ImageBuffer<image::Rgb<u8>, &[u8]> {
        let h = self.header();
        // `next_frame` checked that the payload is exactly width * height * 3 packed bytes.
        image::ImageBuffer::from_raw(h.width, h.height, self.pixels())
            .expect("frame size validated on receipt")
    }

    /// Frames the publisher sent that this subscriber missed just before this one (its
    /// buffer overflowed because it read too slowly).
    pub fn gap(&self) -> u64 {
        self.gap
    }

    /// CLOCK_MONOTONIC (ns) when this subscriber took the frame.
    pub fn received_monotonic_ns(&self) -> u64 {
        self.received_monotonic_ns
    }

    /// Capture to receive, in nanoseconds.
    pub fn latency_ns(&self) -> u64 {
        self.received_monotonic_ns
            .saturating_sub(self.header().capture_monotonic_ns)
    }

    /// Publish (sample sent) to receive, in nanoseconds: the transport's share of the latency.
    pub fn transport_latency_ns(&self) -> u64 {
        self.received_monotonic_ns
            .saturating_sub(self.header().publish_monotonic_ns)
    }
}

fn open_error(camera: &str, what: &str, e: PublishSubscribeOpenError) -> Error {
    match e {
        PublishSubscribeOpenError::DoesNotExist => no_such_camera(camera),
        PublishSubscribeOpenError::IncompatibleTypes
        | PublishSubscribeOpenError::IncompatibleAttributes => Error::VersionMismatch {
            camera: camera.to_owned(),
            daemon: format!("other than {LAYOUT_VERSION} ({what} types differ)"),
            library: LAYOUT_VERSION,
        },
        e => Error::Share(format!(
            "camera `{camera}`: cannot open the {what} service: {e:?}"
        )),
    }
}

fn no_such_camera(camera: &str) -> Error {
    let available = match list_cameras() {
        Ok(list) if list.is_empty() => "no cameras are published".to_owned(),
        Ok(list) => format!(
            "published: {}",
            list.iter()
                .map(|c| c.camera.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ),
        Err(e) => format!("cannot list cameras: {e}"),
    };
    Error::NoSuchCamera {
        camera: camera.to_owned(),
        available,
    }
}

impl Subscriber {
    /// Connects to `camera`. Fails with `NoSuchCamera` if nobody publishes it,
    /// `VersionMismatch` if the daemon uses another layout, `DaemonGone` if its services are
    /// only kept alive by other subscribers.
    pub fn connect(camera: &str) -> Result<Self> {
        validate_camera_name(camera)?;
        let node = create_node()?;
        let frames_name = service_name(&frames_service_name(camera))?;

        // Read the version attribute before opening with our types, so a mismatch is reported
        // as such and not as a type error.
        let details = Ipc::details(
            &frames_name,
            node.config(),
            MessagingPattern::PublishSubscribe,
        )
        .map_err(|e| {
            Error::Share(format!(
                "camera `{camera}`: cannot read service details: {e:?}"
            ))
        })?
        .ok_or_else(|| no_such_camera(camera))?;
        let version = attribute(&details.static_details, VERSION_ATTRIBUTE);
        if version.as_deref() != Some(LAYOUT_VERSION.to_string().as_str()) {
            return Err(Error::VersionMismatch {
                camera: camera.to_owned(),
                daemon: version.unwrap_or_else(|| "none".into()),
                library: LAYOUT_VERSION,
            });
        }

        let frames_service = node
            .service_builder(&frames_name)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .open()
            .map_err(|e| open_error(camera, "frames", e))?;
        let cfg = frames_service.static_config();
        let history = cfg.history_size().min(cfg.subscriber_max_buffer_size());
        let frames = frames_service
            .subscriber_builder()
            .history_request(history)
            .create()
            .map_err(|e| {
                Error::Share(format!(
                    "camera `{camera}`: cannot subscribe to frames ({e:?}); the daemon allows {} subscribers",
                    cfg.max_subscribers()
                ))
            })?;

        let info_name = service_name(&camera_info_service_name(camera))?;
        let info_service = node
            .service_builder(&info_name)
            .publish_subscribe::<CameraInfoWire>()
            .open()
            .map_err(|e| open_error(camera, "camera_info", e))?;
        let info = info_service
            .subscriber_builder()
            .history_request(1)
            .create()
            .map_err(|e| {
                Error::Share(format!(
                    "camera `{camera}`: cannot subscribe to camera_info: {e:?}"
                ))
            })?;

        let event_service =
            node.service_builder(&frames_name)
                .event()
                .open()
                .map_err(|e| match e {
                    // The daemon makes it last: one that is still starting has not made it yet.
                    EventOpenError::DoesNotExist => no_such_camera(camera),
                    e => Error::Share(format!(
                        "camera `{camera}`: cannot open the frame event service: {e:?}"
                    )),
                })?;
        let listener = event_service.listener_builder().create().map_err(|e| {
            Error::Share(format!(
                "camera `{camera}`: cannot listen for frames: {e:?}"
            ))
        })?;

        let mut subscriber = Self {
            frames,
            info,
            listener,
            frames_service,
            _info_service: info_service,
            _event_service: event_service,
            node,
            camera: camera.to_owned(),
            camera_info: None,
            last_sequence: None,
            received: 0,
            dropped: 0,
        };
        subscriber.check_publisher()?;
        // The daemon hands its camera_info history to new subscribers within milliseconds
        // (it services connections on every frame and every few ms while idle); waiting for
        // it here means `camera_info()` right after `connect` already has the model.
        subscriber.wait_camera_info(CONNECT_INFO_WAIT)?;
        Ok(subscriber)
    }

    pub fn camera(&self) -> &str {
        &self.camera
    }

    /// Frames received so far.
    pub fn received(&self) -> u64 {
        self.received
    }

    /// Frames missed so far (sum of `Frame::gap`).
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// The newest camera model received, if the daemon has published one.
    pub fn camera_info(&mut self) -> Result<Option<CameraInfoMsg>> {
        self.poll_camera_info()?;
        Ok(self.camera_info.clone())
    }

    /// Waits up to `timeout` for a camera model. `connect` already waited briefly, so this
    /// matters only when the daemon was too busy to answer then.
    pub fn wait_camera_info(&mut self, timeout: Duration) -> Result<Option<CameraInfoMsg>> {
        let deadline = Instant::now() + timeout;
        loop {
            self.poll_camera_info()?;
            if self.camera_info.is_some() || Instant::now() >= deadline {
                return Ok(self.camera_info.clone());
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn poll_camera_info(&mut self) -> Result<()> {
        loop {
            match self.info.receive() {
                Ok(Some(sample)) => {
                    let wire = *sample.payload();
                    if wire.layout_version != LAYOUT_VERSION {
                        return Err(self.version_mismatch(wire.layout_version));
                    }
                    self.camera_info = Some(wire.to_msg()?);
                }
                Ok(None) => return Ok(()),
                Err(e) => {
                    return Err(Error::Share(format!(
                        "camera `{}`: cannot receive camera_info: {e:?}",
                        self.camera
                    )))
                }
            }
        }
    }

    fn version_mismatch(&self, daemon: u32) -> Error {
        Error::VersionMismatch {
            camera: self.camera.clone(),
            daemon: daemon.to_string(),
            library: LAYOUT_VERSION,
        }
    }

    /// Returns `DaemonGone` if no publisher is registered, after removing dead processes so a
    /// crashed daemon is noticed too.
    fn check_publisher(&self) -> Result<()> {
        if self.frames_service.dynamic_config().number_of_publishers() == 0 {
            return Err(Error::DaemonGone {
                camera: self.camera.clone(),
            });
        }
        let _ = self.node.try_cleanup_dead_nodes();
        if self.frames_service.dynamic_config().number_of_publishers() == 0 {
            return Err(Error::DaemonGone {
                camera: self.camera.clone(),
            });
        }
        Ok(())
    }

    fn receive_sample(&mut self) -> Result<Option<(FrameSample, u64)>> {
        let sample = match self.frames.receive() {
            Ok(Some(s)) => s,
            Ok(None) => return Ok(None),
            Err(e) => {
                return Err(Error::Share(format!(
                    "camera `{}`: cannot receive a frame: {e:?}",
                    self.camera
                )))
            }
        };
        let header = *sample.user_header();
        if header.layout_version != LAYOUT_VERSION {
            return Err(self.version_mismatch(header.layout_version));
        }
        header.validate(sample.payload().len())?;
        let gap = sequence_gap(&mut self.last_sequence, header.sequence);
        self.received += 1;
        self.dropped += gap;
        Ok(Some((sample, gap)))
    }

    fn wrap(&self, sample: FrameSample, gap: u64) -> Frame<'_> {
        Frame {
            sample,
            gap,
            received_monotonic_ns: monotonic_ns(),
            _subscriber: PhantomData,
        }
    }

    /// Whether a frame is queued (cheap: for busy polling before `try_next_frame`).
    pub fn has_frame(&self) -> Result<bool> {
        self.frames.has_samples().map_err(|e| {
            Error::Share(format!(
                "camera `{}`: cannot check for frames: {e:?}",
                self.camera
            ))
        })
    }

    /// The next frame if one is queued, without waiting (for busy polling).
    pub fn try_next_frame(&mut self) -> Result<Option<Frame<'_>>> {
        Ok(self.receive_sample()?.map(|(s, gap)| self.wrap(s, gap)))
    }

    /// Blocks on the frame event until a frame arrives or `timeout` passes (`Ok(None)`).
    /// Returns `DaemonGone` when the publisher has stopped or died.
    pub fn next_frame(&mut self, timeout: Duration) -> Result<Option<Frame<'_>>> {
        let deadline = Instant::now() + timeout;
        let mut checked_info = false;
        loop {
            if let Some((sample, gap)) = self.receive_sample()? {
                if !checked_info {
                    self.poll_camera_info()?;
                }
                return Ok(Some(self.wrap(sample, gap)));
            }
            if !checked_info {
                self.poll_camera_info()?;
                checked_info = true;
            }
            let now = Instant::now();
            if now >= deadline {
                self.check_publisher()?;
                return Ok(None);
            }
            // Events that arrive between `receive` and here are kept by the listener, so the
            // wait returns at once for them: no frame is slept through.
            self.listener
                .timed_wait(|_| {}, deadline - now)
                .map_err(|e| {
                    Error::Share(format!(
                        "camera `{}`: waiting for a frame failed: {e:?}",
                        self.camera
                    ))
                })?;
        }
    }
}
