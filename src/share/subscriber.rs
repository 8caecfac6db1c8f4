//! The subscriber library: connect to a camera by name, wait for frames, read them in place.
//!
//! A `Frame` is a view of the sample in shared memory. It borrows the `Subscriber` mutably, so
//! a subscriber holds at most one sample at a time; that is what lets the publisher size its
//! segment once (`MAX_BORROWED_PER_SUBSCRIBER`) and never wait for a reader.

use std::marker::PhantomData;
use std::time::{Duration, Instant};

use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::node::NodeView;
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
use super::publisher::MAX_BORROWED_PER_SUBSCRIBER;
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
    let node = match create_node("the camera list") {
        Ok(node) => node,
        // No daemon has published here yet.
        Err(Error::NoSuchCamera { .. }) => return Ok(Vec::new()),
        Err(e) => return Err(e),
    };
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

/// How a `Subscriber` behaves when its daemon goes away.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SubscribeOptions {
    /// After `DaemonGone`, keep trying to connect again (from the next `next_frame` or
    /// `try_next_frame` on, at most every `RECONNECT_INTERVAL`), so frames resume by themselves
    /// when the daemon comes back. Off: `DaemonGone` is final.
    pub reconnect: bool,
}

/// How often a reconnecting subscriber looks for its daemon while it is gone.
pub const RECONNECT_INTERVAL: Duration = Duration::from_millis(100);
/// How long a subscriber waits without frames before it checks that its publisher still lives
/// (removing dead processes' ports: a SIGKILLed daemon unregisters nothing itself).
pub const LIVENESS_INTERVAL: Duration = Duration::from_millis(200);

/// One connection to one publisher: a daemon that restarts is another `Link`.
struct Link {
    // Field order is drop order: ports before their services, services before the node.
    frames: IoxSubscriber<Ipc, [u8], FrameHeader>,
    info: IoxSubscriber<Ipc, CameraInfoWire, ()>,
    listener: Listener<Ipc>,
    frames_service: publish_subscribe::PortFactory<Ipc, [u8], FrameHeader>,
    _info_service: publish_subscribe::PortFactory<Ipc, CameraInfoWire, ()>,
    _event_service: event::PortFactory<Ipc>,
    node: Node<Ipc>,
    /// The publisher this link was made for; a sample from any other is from a new daemon.
    publisher: UniquePublisherId,
    /// Samples published before this instant are never delivered (0 on the first link, which
    /// takes the service's history on purpose).
    not_before_ns: u64,
}

/// Receives one camera's frames and camera model.
pub struct Subscriber {
    link: Option<Link>,
    options: SubscribeOptions,
    camera: String,
    camera_info: Option<CameraInfoMsg>,
    last_sequence: Option<u64>,
    received: u64,
    dropped: u64,
    reconnects: u64,
    /// A reconnection happened and no frame of the new daemon was delivered yet.
    fresh_link: bool,
    last_liveness_check: Instant,
    next_attempt: Instant,
    /// One strong count per `HeldFrame` alive (besides this one).
    held: std::sync::Arc<()>,
}

/// One received frame, read in place in shared memory: what `Frame` and `HeldFrame` show.
pub struct SharedFrame {
    sample: Sample<Ipc, [u8], FrameHeader>,
    gap: u64,
    received_monotonic_ns: u64,
    first_after_reconnect: bool,
}

/// A frame borrowed from its `Subscriber` until dropped: the Rust API, where the borrow checker
/// keeps the subscriber from taking another while this one is read.
pub struct Frame<'a> {
    shared: SharedFrame,
    _subscriber: PhantomData<&'a mut Subscriber>,
}

impl std::ops::Deref for Frame<'_> {
    type Target = SharedFrame;
    fn deref(&self) -> &SharedFrame {
        &self.shared
    }
}

/// A frame that lives apart from its `Subscriber`, for the language bindings (Python, C),
/// where no borrow checker ties a frame to its subscriber. It keeps its sample, and the
/// mapping of the daemon's segment, alive until dropped, also across a reconnection; the
/// subscriber refuses to take more than `MAX_BORROWED_PER_SUBSCRIBER` at once
/// (`Error::FramesHeld`), which is what the publisher sized its segment for.
pub struct HeldFrame {
    shared: SharedFrame,
    _slot: std::sync::Arc<()>,
}

impl std::ops::Deref for HeldFrame {
    type Target = SharedFrame;
    fn deref(&self) -> &SharedFrame {
        &self.shared
    }
}

impl SharedFrame {
    pub fn header(&self) -> &FrameHeader {
        self.sample.user_header()
    }

    /// The pixels, `header().stride` bytes per row, in the publisher's shared memory (mapped
    /// read-only: only the daemon writes frames).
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

    /// The first frame of a daemon this subscriber reconnected to (after `DaemonGone`).
    pub fn first_after_reconnect(&self) -> bool {
        self.first_after_reconnect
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

fn open_error(camera: &str, what: &str, e: PublishSubscribeOpenError, describe: bool) -> Error {
    match e {
        PublishSubscribeOpenError::DoesNotExist => no_such_camera(camera, describe),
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

/// `describe`: list the cameras that are published (costs a node; not worth it while a
/// reconnecting subscriber polls for its daemon).
fn no_such_camera(camera: &str, describe: bool) -> Error {
    let available = if !describe {
        "not yet back".to_owned()
    } else {
        match list_cameras() {
            Ok(list) if list.is_empty() => "no cameras are published".to_owned(),
            Ok(list) => format!(
                "published: {}",
                list.iter()
                    .map(|c| c.camera.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            Err(e) => format!("cannot list cameras: {e}"),
        }
    };
    Error::NoSuchCamera {
        camera: camera.to_owned(),
        available,
    }
}

/// The id of a live publisher of `service`. A SIGKILLed daemon leaves its publisher
/// registered until someone removes it, and a reader may not be able to: the daemon's files
/// are the daemon's (share::storage), so its cleanup stops half-way and the next daemon
/// finishes it. So a publisher counts as live while the process of its node does, as
/// iceoryx2's node monitor tells, whatever the registry still says.
fn live_publisher(
    node: &Node<Ipc>,
    service: &publish_subscribe::PortFactory<Ipc, [u8], FrameHeader>,
    wanted: Option<UniquePublisherId>,
) -> Option<UniquePublisherId> {
    let listed = || {
        let mut found = Vec::new();
        service.dynamic_config().list_publishers(|p| {
            if wanted.is_none_or(|w| w == p.publisher_id) {
                found.push((p.publisher_id, p.node_id));
            }
            CallbackProgression::Continue
        });
        found
    };
    if listed().is_empty() {
        return None;
    }
    let _ = node.try_cleanup_dead_nodes();
    let mut dead = Vec::new();
    let _ = Node::<Ipc>::list(node.config(), |state| {
        if let NodeState::Dead(view) = state {
            dead.push(*view.id());
        }
        CallbackProgression::Continue
    });
    listed()
        .into_iter()
        .find(|(_, node_id)| !dead.contains(node_id))
        .map(|(id, _)| id)
}

impl Link {
    /// Connects to the camera's current publisher. `history`: take the frames the service
    /// keeps for late joiners (the first connection); a reconnection takes only frames
    /// published after it began.
    fn open(camera: &str, history: bool, describe: bool) -> Result<Self> {
        let frames_text = frames_service_name(camera);
        let node = create_node(&frames_text)?;
        let frames_name = service_name(&frames_text)?;
        let not_before_ns = if history { 0 } else { monotonic_ns() };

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
        .ok_or_else(|| no_such_camera(camera, describe))?;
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
            .map_err(|e| open_error(camera, "frames", e, describe))?;
        // Known before our port exists: a restarted daemon that comes up after this sees our
        // port and sends to it, and its samples then show another publisher id.
        let publisher =
            live_publisher(&node, &frames_service, None).ok_or_else(|| Error::DaemonGone {
                camera: camera.to_owned(),
            })?;
        let cfg = frames_service.static_config();
        let history_len = if history {
            cfg.history_size().min(cfg.subscriber_max_buffer_size())
        } else {
            0
        };
        let frames = frames_service
            .subscriber_builder()
            .history_request(history_len)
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
            .map_err(|e| open_error(camera, "camera_info", e, describe))?;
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
                    EventOpenError::DoesNotExist => no_such_camera(camera, describe),
                    e => Error::Share(format!(
                        "camera `{camera}`: cannot open the frame event service: {e:?}"
                    )),
                })?;
        let listener = event_service.listener_builder().create().map_err(|e| {
            Error::Share(format!(
                "camera `{camera}`: cannot listen for frames: {e:?}"
            ))
        })?;
        Ok(Self {
            frames,
            info,
            listener,
            frames_service,
            _info_service: info_service,
            _event_service: event_service,
            node,
            publisher,
            not_before_ns,
        })
    }

    fn publisher_alive(&self) -> bool {
        live_publisher(&self.node, &self.frames_service, Some(self.publisher)).is_some()
    }
}

/// Whether a failed reconnection attempt is worth repeating: the daemon is not (fully) back
/// yet. Another layout version, a user outside the daemon's group or a bad name are not.
fn transient(e: &Error) -> bool {
    !matches!(
        e,
        Error::VersionMismatch { .. } | Error::AccessDenied(_) | Error::Invalid(_)
    )
}

impl Subscriber {
    /// Connects to `camera`. Fails with `NoSuchCamera` if nobody publishes it,
    /// `VersionMismatch` if the daemon uses another layout, `DaemonGone` if its services are
    /// only kept alive by other subscribers, `AccessDenied` if this user is not in the
    /// daemon's group. `DaemonGone` from `next_frame` is final; see `connect_with`.
    pub fn connect(camera: &str) -> Result<Self> {
        Self::connect_with(camera, SubscribeOptions::default())
    }

    /// `connect` with options. With `reconnect`, `next_frame` reports `DaemonGone` once when
    /// the daemon stops, crashes or is replaced by a restarted one, and then delivers the new
    /// daemon's frames when it is back. Never a stale sample: the connection to the old daemon
    /// (its queue, its history, its camera_info) is dropped at `DaemonGone`, the new connection
    /// takes no history, and a sample published before it began is not delivered.
    pub fn connect_with(camera: &str, options: SubscribeOptions) -> Result<Self> {
        validate_camera_name(camera)?;
        let link = Link::open(camera, true, true)?;
        let now = Instant::now();
        let mut subscriber = Self {
            link: Some(link),
            options,
            camera: camera.to_owned(),
            camera_info: None,
            last_sequence: None,
            received: 0,
            dropped: 0,
            reconnects: 0,
            fresh_link: false,
            last_liveness_check: now,
            next_attempt: now,
            held: std::sync::Arc::new(()),
        };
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

    /// Frames missed so far (sum of `Frame::gap`; not counted across a daemon restart).
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Whether the subscriber is connected to a live daemon (as far as it knows: a crash is
    /// noticed within `LIVENESS_INTERVAL` of waiting for frames).
    pub fn is_connected(&self) -> bool {
        self.link.is_some()
    }

    /// Times a reconnecting subscriber found its daemon again.
    pub fn reconnects(&self) -> u64 {
        self.reconnects
    }

    /// The newest camera model received from the current daemon, if it has published one.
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
        let Some(link) = &self.link else {
            return Ok(());
        };
        loop {
            match link.info.receive() {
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

    fn gone(&self) -> Error {
        Error::DaemonGone {
            camera: self.camera.clone(),
        }
    }

    /// Drops the connection to a daemon that is gone, with everything it delivered: nothing
    /// queued by it can be read afterwards.
    fn lose_link(&mut self) -> Error {
        self.link = None;
        self.camera_info = None;
        self.last_sequence = None;
        self.next_attempt = Instant::now() + RECONNECT_INTERVAL;
        self.gone()
    }

    /// Checks the publisher if no frame came for `LIVENESS_INTERVAL` (or `force`).
    fn check_liveness(&mut self, force: bool) -> Result<()> {
        let now = Instant::now();
        if !force && now < self.last_liveness_check + LIVENESS_INTERVAL {
            return Ok(());
        }
        self.last_liveness_check = now;
        match &self.link {
            Some(link) if link.publisher_alive() => Ok(()),
            Some(_) => Err(self.lose_link()),
            None => Err(self.gone()),
        }
    }

    /// With `reconnect`, and not more often than `RECONNECT_INTERVAL`: tries to connect to the
    /// camera's (new) daemon. `Ok(false)` while it is not back.
    fn try_reconnect(&mut self) -> Result<bool> {
        if !self.options.reconnect {
            return Err(self.gone());
        }
        let now = Instant::now();
        if now < self.next_attempt {
            return Ok(false);
        }
        self.next_attempt = now + RECONNECT_INTERVAL;
        match Link::open(&self.camera, false, false) {
            Ok(link) => {
                self.link = Some(link);
                self.reconnects += 1;
                self.fresh_link = true;
                self.last_liveness_check = Instant::now();
                self.poll_camera_info()?;
                Ok(true)
            }
            Err(e) if transient(&e) => Ok(false),
            Err(e) => Err(e),
        }
    }

    /// A sample from the current link, if one is queued. `Err(DaemonGone)` when it comes from
    /// another publisher than the link's (a restarted daemon found our old port).
    fn receive_sample(&mut self) -> Result<Option<(FrameSample, u64)>> {
        loop {
            let Some(link) = &self.link else {
                return Ok(None);
            };
            let sample = match link.frames.receive() {
                Ok(Some(s)) => s,
                Ok(None) => return Ok(None),
                Err(e) => {
                    return Err(Error::Share(format!(
                        "camera `{}`: cannot receive a frame: {e:?}",
                        self.camera
                    )))
                }
            };
            if sample.origin() != link.publisher {
                drop(sample);
                return Err(self.lose_link());
            }
            let header = *sample.user_header();
            if header.publish_monotonic_ns < link.not_before_ns {
                continue;
            }
            if header.layout_version != LAYOUT_VERSION {
                return Err(self.version_mismatch(header.layout_version));
            }
            header.validate(sample.payload().len())?;
            let gap = sequence_gap(&mut self.last_sequence, header.sequence);
            self.received += 1;
            self.dropped += gap;
            self.last_liveness_check = Instant::now();
            return Ok(Some((sample, gap)));
        }
    }

    fn shared(&mut self, sample: FrameSample, gap: u64) -> SharedFrame {
        let first_after_reconnect = std::mem::take(&mut self.fresh_link);
        SharedFrame {
            sample,
            gap,
            received_monotonic_ns: monotonic_ns(),
            first_after_reconnect,
        }
    }

    fn wrap(&mut self, sample: FrameSample, gap: u64) -> Frame<'_> {
        Frame {
            shared: self.shared(sample, gap),
            _subscriber: PhantomData,
        }
    }

    /// `HeldFrame`s alive now.
    pub fn held_frames(&self) -> usize {
        std::sync::Arc::strong_count(&self.held) - 1
    }

    /// Refuses to take a sample when the subscriber already holds all it may.
    fn check_slots(&self) -> Result<()> {
        let held = self.held_frames();
        if held >= MAX_BORROWED_PER_SUBSCRIBER {
            return Err(Error::FramesHeld {
                camera: self.camera.clone(),
                held,
            });
        }
        Ok(())
    }

    /// Whether a frame is queued (cheap: for busy polling before `try_next_frame`).
    pub fn has_frame(&self) -> Result<bool> {
        let Some(link) = &self.link else {
            return Ok(false);
        };
        link.frames.has_samples().map_err(|e| {
            Error::Share(format!(
                "camera `{}`: cannot check for frames: {e:?}",
                self.camera
            ))
        })
    }

    /// The next frame if one is queued, without waiting (for busy polling). Checks the
    /// publisher every `LIVENESS_INTERVAL` without frames, and reconnects like `next_frame`.
    pub fn try_next_frame(&mut self) -> Result<Option<Frame<'_>>> {
        match self.try_next_sample()? {
            Some((s, gap)) => Ok(Some(self.wrap(s, gap))),
            None => Ok(None),
        }
    }

    /// `try_next_frame` for a frame that outlives this borrow (see `HeldFrame`).
    pub fn try_next_held(&mut self) -> Result<Option<HeldFrame>> {
        match self.try_next_sample()? {
            Some((s, gap)) => Ok(Some(self.hold(s, gap))),
            None => Ok(None),
        }
    }

    /// `next_frame` for a frame that outlives this borrow (see `HeldFrame`): fails with
    /// `FramesHeld` while `MAX_BORROWED_PER_SUBSCRIBER` are alive.
    pub fn next_held(&mut self, timeout: Duration) -> Result<Option<HeldFrame>> {
        match self.next_sample(timeout)? {
            Some((s, gap)) => Ok(Some(self.hold(s, gap))),
            None => Ok(None),
        }
    }

    fn hold(&mut self, sample: FrameSample, gap: u64) -> HeldFrame {
        HeldFrame {
            shared: self.shared(sample, gap),
            _slot: self.held.clone(),
        }
    }

    fn try_next_sample(&mut self) -> Result<Option<(FrameSample, u64)>> {
        self.check_slots()?;
        if self.link.is_none() && !self.try_reconnect()? {
            return Ok(None);
        }
        match self.receive_sample()? {
            Some(taken) => Ok(Some(taken)),
            None => {
                self.check_liveness(false)?;
                Ok(None)
            }
        }
    }

    /// Blocks on the frame event until a frame arrives or `timeout` passes (`Ok(None)`).
    /// Returns `DaemonGone` when the publisher has stopped or died (noticed within
    /// `LIVENESS_INTERVAL` without frames, or at the first frame of a restarted daemon);
    /// with `SubscribeOptions::reconnect` the calls after that wait for the daemon to come back.
    pub fn next_frame(&mut self, timeout: Duration) -> Result<Option<Frame<'_>>> {
        match self.next_sample(timeout)? {
            Some((s, gap)) => Ok(Some(self.wrap(s, gap))),
            None => Ok(None),
        }
    }

    fn next_sample(&mut self, timeout: Duration) -> Result<Option<(FrameSample, u64)>> {
        self.check_slots()?;
        let deadline = Instant::now() + timeout;
        let mut checked_info = false;
        loop {
            if self.link.is_none() {
                if !self.try_reconnect()? {
                    let now = Instant::now();
                    if now >= deadline {
                        return Ok(None);
                    }
                    std::thread::sleep(self.next_attempt.min(deadline) - now);
                    continue;
                }
                checked_info = false;
            }
            if let Some((sample, gap)) = self.receive_sample()? {
                if !checked_info {
                    self.poll_camera_info()?;
                }
                return Ok(Some((sample, gap)));
            }
            if !checked_info {
                self.poll_camera_info()?;
                checked_info = true;
            }
            let now = Instant::now();
            self.check_liveness(now >= deadline)?;
            if now >= deadline {
                return Ok(None);
            }
            let wake = deadline.min(self.last_liveness_check + LIVENESS_INTERVAL);
            let Some(link) = &self.link else { continue };
            // Events that arrive between `receive` and here are kept by the listener, so the
            // wait returns at once for them: no frame is slept through.
            link.listener
                .timed_wait(|_| {}, wake.saturating_duration_since(now))
                .map_err(|e| {
                    Error::Share(format!(
                        "camera `{}`: waiting for a frame failed: {e:?}",
                        self.camera
                    ))
                })?;
        }
    }
}
