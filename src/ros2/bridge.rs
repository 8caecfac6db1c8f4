//! The daemon's Zenoh session and the per-camera threads that put its frames on it.
//!
//! One `Ros2Node` per daemon: a Zenoh session and the node's liveliness token. Per camera,
//! `spawn_camera` starts a thread that reads the shared frames as an ordinary subscriber and
//! puts each as `image_raw` (and its `camera_info`, same stamp, as ROS camera drivers do), and,
//! when the camera encodes JPEG, a second one for `image_raw/compressed`. A thread that falls
//! behind skips frames like any slow subscriber; the ISP never waits for it.
//!
//! The pixels are never copied on this side: the Zenoh payload is the CDR prefix followed by
//! the shared-memory frame itself (a `bytes::Bytes` that owns the held sample), and Zenoh
//! copies it once into its wire batches. With best effort, Zenoh's congestion control drops a
//! message it cannot queue (after at most `max_wait_before_drop_fragments` for a fragmented
//! one) instead of buffering it, so a stalled reader or a cut link costs frames, not memory.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;
use std::time::Duration;

use zenoh::bytes::ZBytes;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

use super::cdr::{self, Header};
use super::rmw::{self, MessageType, NodeId, Qos, Reliability};
use super::{Mode, Ros2Config};
use crate::error::{Error, Result};
use crate::share::encoded::{Codec, EncodedSubscriber};
use crate::share::CameraInfoMsg;
use crate::share::{HeldFrame, Subscriber};

fn zerr(what: &str, e: impl std::fmt::Display) -> Error {
    Error::Share(format!("ros2: {what}: {e}"))
}

/// The daemon's ROS 2 presence: one Zenoh session, one node.
pub struct Ros2Node {
    config: zenoh::Config,
    domain: u32,
    namespace: String,
    node_name: String,
    qos: Qos,
    next_entity: AtomicU32,
    connected: OnceLock<Connected>,
}

struct Connected {
    session: Session,
    node: NodeId,
    _token: LivelinessToken,
}

/// How often a client without its router tries again.
const RETRY: Duration = Duration::from_secs(2);

impl Ros2Node {
    /// Opens the session and declares the node. A client whose router is not up yet (the
    /// daemon started before rmw_zenohd) is not an error: a thread tries again every
    /// `RETRY` and the bridges start publishing once it connects (Zenoh itself reconnects a
    /// client whose router goes away later). Anything else that stops the session, such as a
    /// peer's `listen` address already in use, is.
    pub fn start(cfg: &Ros2Config, log: Arc<dyn Fn(String) + Send + Sync>) -> Result<Arc<Self>> {
        cfg.validate()?;
        let mode = cfg.mode()?;
        let mut zc = zenoh::Config::default();
        let json = |v: serde_json::Value| v.to_string();
        let set = |zc: &mut zenoh::Config, key: &str, value: String| {
            zc.insert_json5(key, &value)
                .map_err(|e| zerr(&format!("Zenoh config {key}"), e))
        };
        let mode_name = match mode {
            Mode::Client => "client",
            Mode::Peer => "peer",
        };
        set(&mut zc, "mode", json(mode_name.into()))?;
        set(
            &mut zc,
            "connect/endpoints",
            json(cfg.connect.clone().into()),
        )?;
        set(&mut zc, "listen/endpoints", json(cfg.listen.clone().into()))?;
        // rmw_zenoh's sessions find each other through the router, not by multicast; a
        // daemon should not announce itself on every interface either.
        set(&mut zc, "scouting/multicast/enabled", "false".into())?;
        // A 6 MB frame is ~100 batches of 64 KiB: with Zenoh's default of 2 queued batches per
        // priority, a fragmented frame often finds the queue full and is dropped even on an
        // idle loopback. 16 (Zenoh's maximum) is 1 MiB per link, still bounded.
        set(&mut zc, "transport/link/tx/queue/size/data", "16".into())?;
        // A peer keeps trying its `connect` endpoints in the background.
        set(&mut zc, "connect/exit_on_failure", "false".into())?;
        let node = Arc::new(Self {
            config: zc,
            domain: cfg.domain_id,
            namespace: cfg.namespace(),
            node_name: cfg.node_name.clone(),
            qos: cfg.qos()?,
            next_entity: AtomicU32::new(1),
            connected: OnceLock::new(),
        });
        match node.connect() {
            Ok(()) => {}
            Err(e) if mode == Mode::Client => {
                log(format!(
                    "no Zenoh router at {} yet ({e}); trying again every {} s",
                    cfg.connect.join(", "),
                    RETRY.as_secs()
                ));
                let weak = Arc::downgrade(&node);
                std::thread::Builder::new()
                    .name("pinhole-ros2-connect".into())
                    .spawn(move || loop {
                        std::thread::sleep(RETRY);
                        let Some(node) = weak.upgrade() else { return };
                        if node.connect().is_ok() {
                            if let Some(c) = node.connected.get() {
                                log(format!(
                                    "connected to the Zenoh router as session {}",
                                    c.node.zid
                                ));
                            }
                            return;
                        }
                    })
                    .map_err(|e| zerr("cannot start the connecting thread", e))?;
            }
            Err(e) => return Err(e),
        }
        Ok(node)
    }

    fn connect(&self) -> Result<()> {
        let session = zenoh::open(self.config.clone())
            .wait()
            .map_err(|e| zerr("cannot open the Zenoh session", e))?;
        let node = NodeId {
            domain: self.domain,
            zid: session.zid().to_string(),
            node: 0,
            namespace: self.namespace.clone(),
            name: self.node_name.clone(),
        };
        let token = session
            .liveliness()
            .declare_token(node.node_token())
            .wait()
            .map_err(|e| zerr("cannot declare the node's liveliness token", e))?;
        let _ = self.connected.set(Connected {
            session,
            node,
            _token: token,
        });
        Ok(())
    }

    /// The node as rmw_zenoh names it, once the session is open.
    pub fn node(&self) -> Option<&NodeId> {
        self.connected.get().map(|c| &c.node)
    }

    /// Waits for the session (a client whose router is not up yet); None once `stop` is set.
    fn wait_connected(&self, stop: &AtomicBool) -> Option<&Connected> {
        loop {
            if let Some(c) = self.connected.get() {
                return Some(c);
            }
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Declares a publisher of `ty` on `topic` (relative to the namespace) and its token.
    fn publisher(
        &self,
        c: &Connected,
        topic: &str,
        ty: &'static MessageType,
    ) -> Result<RosPublisher> {
        let topic = rmw::topic(&self.namespace, topic);
        let entity = self.next_entity.fetch_add(1, Ordering::Relaxed);
        let token_key = c.node.publisher_token(entity, &topic, ty, &self.qos);
        let congestion = match self.qos.reliability {
            Reliability::BestEffort => CongestionControl::Drop,
            Reliability::Reliable => CongestionControl::Block,
        };
        let publisher = c
            .session
            .declare_publisher(rmw::data_key(self.domain, &topic, ty))
            .congestion_control(congestion)
            .wait()
            .map_err(|e| zerr(&format!("cannot declare the publisher of {topic}"), e))?;
        let token = c
            .session
            .liveliness()
            .declare_token(token_key.clone())
            .wait()
            .map_err(|e| zerr(&format!("cannot declare the token of {topic}"), e))?;
        Ok(RosPublisher {
            gid: rmw::gid(&token_key),
            publisher,
            sequence: 0,
            topic,
            _token: token,
        })
    }

    /// Starts the bridge of one camera; it ends when `stop` is set.
    pub fn spawn_camera(
        self: &Arc<Self>,
        opts: CameraBridge,
        stop: Arc<AtomicBool>,
        log: impl Fn(String) + Send + Sync + 'static,
    ) -> std::io::Result<BridgeThreads> {
        let log = Arc::new(log);
        let stats = Arc::new(BridgeStats::default());
        let raw = {
            let (node, opts, stop, log, stats) = (
                Arc::clone(self),
                opts.clone(),
                Arc::clone(&stop),
                Arc::clone(&log),
                Arc::clone(&stats),
            );
            std::thread::Builder::new()
                .name("pinhole-ros2".into())
                .spawn(move || {
                    if let Err(e) = run_raw(&node, &opts, &stop, &stats) {
                        log(format!("ROS 2 bridge stopped: {e}"));
                    }
                })?
        };
        let compressed = if opts.jpeg {
            let (node, stop, log, stats) = (
                Arc::clone(self),
                Arc::clone(&stop),
                Arc::clone(&log),
                Arc::clone(&stats),
            );
            Some(
                std::thread::Builder::new()
                    .name("pinhole-ros2-jpeg".into())
                    .spawn(move || {
                        if let Err(e) = run_compressed(&node, &opts, &stop, &stats) {
                            log(format!("ROS 2 compressed bridge stopped: {e}"));
                        }
                    })?,
            )
        } else {
            None
        };
        Ok(BridgeThreads {
            raw,
            compressed,
            stats,
        })
    }
}

/// What one camera's bridge publishes.
#[derive(Clone, Debug)]
pub struct CameraBridge {
    /// The camera's name: its shared services and its topics (`<namespace>/<camera>/...`).
    pub camera: String,
    /// `header.frame_id` of every message.
    pub frame_id: String,
    /// The camera publishes `pinhole/<camera>/jpeg`: also `image_raw/compressed`.
    pub jpeg: bool,
}

/// Counters of one camera's bridge.
#[derive(Debug, Default)]
pub struct BridgeStats {
    pub images: AtomicU64,
    pub compressed: AtomicU64,
    /// Shared frames the bridge did not get to (it or the network was slower than the camera).
    pub skipped: AtomicU64,
}

/// The running threads of one camera's bridge.
pub struct BridgeThreads {
    raw: JoinHandle<()>,
    compressed: Option<JoinHandle<()>>,
    pub stats: Arc<BridgeStats>,
}

impl BridgeThreads {
    /// Waits for both threads (after their `stop` was set) and gives the counters.
    pub fn join(self) -> Arc<BridgeStats> {
        let _ = self.raw.join();
        if let Some(c) = self.compressed {
            let _ = c.join();
        }
        self.stats
    }
}

struct RosPublisher {
    publisher: Publisher<'static>,
    gid: [u8; 16],
    sequence: i64,
    topic: String,
    _token: LivelinessToken,
}

impl RosPublisher {
    fn put(&mut self, payload: ZBytes) -> Result<()> {
        self.sequence += 1;
        let now = crate::clock::wall_ns() as i64;
        let attachment = rmw::attachment(self.sequence, now, &self.gid);
        self.publisher
            .put(payload)
            .attachment(attachment.to_vec())
            .wait()
            .map_err(|e| zerr(&format!("cannot put on {}", self.topic), e))
    }
}

/// The shared frame as the tail of a Zenoh payload: the bytes stay in shared memory, and the
/// sample is returned to the daemon when Zenoh drops the payload.
struct FramePixels {
    frame: HeldFrame,
    len: usize,
}

impl AsRef<[u8]> for FramePixels {
    fn as_ref(&self) -> &[u8] {
        &self.frame.pixels()[..self.len]
    }
}

const POLL: Duration = Duration::from_millis(100);

/// The graph ended (its publisher went before the bridge was told): the camera thread stops
/// the bridge next, and a "daemon gone" then would be noise, not news.
fn wait_for_stop(stop: &AtomicBool) -> Result<()> {
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

/// Connects with `connect` once its service exists: the frames service appears once the
/// graph's last stage made its publisher, the JPEG one once the encoder made its own.
fn connect_when_there<S>(stop: &AtomicBool, connect: impl Fn() -> Result<S>) -> Result<Option<S>> {
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        match connect() {
            Ok(s) => return Ok(Some(s)),
            Err(Error::NoSuchCamera { .. }) | Err(Error::DaemonGone { .. }) => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => return Err(e),
        }
    }
}

fn run_raw(
    node: &Ros2Node,
    opts: &CameraBridge,
    stop: &AtomicBool,
    stats: &BridgeStats,
) -> Result<()> {
    let Some(c) = node.wait_connected(stop) else {
        return Ok(());
    };
    let Some(mut frames) = connect_when_there(stop, || Subscriber::connect(&opts.camera))? else {
        return Ok(());
    };
    let mut image = node.publisher(c, &format!("{}/image_raw", opts.camera), &rmw::IMAGE)?;
    let mut info_pub = node.publisher(
        c,
        &format!("{}/camera_info", opts.camera),
        &rmw::CAMERA_INFO,
    )?;
    let mut info: Option<CameraInfoMsg> = None;
    let mut prefix = Vec::with_capacity(128);
    let mut info_bytes = Vec::with_capacity(1024);
    while !stop.load(Ordering::Relaxed) {
        let frame = match frames.next_held(POLL) {
            Ok(Some(f)) => f,
            Ok(None) => continue,
            Err(Error::DaemonGone { .. }) => return wait_for_stop(stop),
            Err(Error::FramesHeld { .. }) => {
                // Zenoh still holds both frames this subscriber may borrow (it has not written
                // them out yet): wait for it rather than fail.
                std::thread::sleep(Duration::from_millis(2));
                continue;
            }
            Err(e) => return Err(e),
        };
        stats.skipped.fetch_add(frame.gap(), Ordering::Relaxed);
        let h = *frame.header();
        if info
            .as_ref()
            .is_none_or(|i| i.calibration_id != h.calibration_id)
        {
            info = frames.camera_info()?;
        }
        let header = Header {
            stamp_ns: h.capture_wall_ns,
            frame_id: &opts.frame_id,
        };
        if let Some(i) = &info {
            cdr::camera_info(&mut info_bytes, &header, i);
            info_pub.put(ZBytes::from(info_bytes.clone()))?;
        }
        let step = if h.stride == 0 { h.width * 3 } else { h.stride };
        let len = step as usize * h.height as usize;
        if frame.pixels().len() < len {
            // A frame shorter than its header says: the subscriber validated it, so this is a
            // bug here, not bad input; skip it rather than send a lie.
            continue;
        }
        cdr::image_prefix(&mut prefix, &header, h.width, h.height, "rgb8", step, len);
        let mut payload = ZBytes::writer();
        payload.append(ZBytes::from(prefix.clone()));
        payload.append(ZBytes::from(bytes::Bytes::from_owner(FramePixels {
            frame,
            len,
        })));
        image.put(payload.finish())?;
        stats.images.fetch_add(1, Ordering::Relaxed);
    }
    Ok(())
}

fn run_compressed(
    node: &Ros2Node,
    opts: &CameraBridge,
    stop: &AtomicBool,
    stats: &BridgeStats,
) -> Result<()> {
    let Some(c) = node.wait_connected(stop) else {
        return Ok(());
    };
    let Some(mut jpeg) = connect_when_there(stop, || {
        EncodedSubscriber::connect(&opts.camera, Codec::Jpeg)
    })?
    else {
        return Ok(());
    };
    let mut publisher = node.publisher(
        c,
        &format!("{}/image_raw/compressed", opts.camera),
        &rmw::COMPRESSED_IMAGE,
    )?;
    let mut payload = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        let frame = match jpeg.next_frame(POLL) {
            Ok(Some(f)) => f,
            Ok(None) => continue,
            Err(Error::DaemonGone { .. }) => return wait_for_stop(stop),
            Err(e) => return Err(e),
        };
        let h = *frame.header();
        let header = Header {
            stamp_ns: h.capture_wall_ns,
            frame_id: &opts.frame_id,
        };
        // image_transport's form: the image's encoding, then what the JPEG decodes to.
        cdr::compressed_image_prefix(
            &mut payload,
            &header,
            "rgb8; jpeg compressed bgr8",
            frame.bytes().len(),
        );
        payload.extend_from_slice(frame.bytes());
        drop(frame);
        publisher.put(ZBytes::from(std::mem::take(&mut payload)))?;
        stats.compressed.fetch_add(1, Ordering::Relaxed);
    }
    Ok(())
}
