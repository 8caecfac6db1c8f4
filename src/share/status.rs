//! Each camera's state, as the daemon sees it, for other processes: `pinhole/<camera>/status`
//! (publish-subscribe, history 1), refreshed once a second by the daemon. `pinhole cameras`
//! reads it to show state, rate, drops and subscribers without talking to the daemon.
//!
//! A fixed-size record: a status reader must never trust a length it is given, so the text
//! fields are bounded arrays and their lengths are clamped on the way out.

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

use super::{create_node, create_publisher_node, service_name, validate_camera_name, Ipc};
use crate::error::{Error, Result};

/// Bytes of the state name and of the reason.
const STATE_BYTES: usize = 24;
const REASON_BYTES: usize = 160;

/// How long a reader waits for the daemon's next status (it publishes one a second).
const READ_WAIT: std::time::Duration = std::time::Duration::from_millis(1500);

/// `pinhole/<camera>/status`
pub fn status_service_name(camera: &str) -> String {
    format!("pinhole/{camera}/status")
}

#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("pinhole::CameraStatusV1")]
pub struct CameraStatusWire {
    pub layout_version: u32,
    pub state_len: u32,
    pub state: [u8; STATE_BYTES],
    pub reason_len: u32,
    pub subscribers: u32,
    pub reason: [u8; REASON_BYTES],
    pub fps: f64,
    pub frames_published: u64,
    pub frames_dropped: u64,
    pub driver_dropped: u64,
    pub frames_bad: u64,
    pub reconnects: u64,
    pub restarts: u64,
    /// CLOCK_MONOTONIC (ns) when the daemon wrote it.
    pub updated_monotonic_ns: u64,
}

/// One camera's status.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CameraStatus {
    /// "starting", "streaming", "waiting for the device", "failed", "stopped".
    pub state: String,
    /// Why it is waiting or failed.
    pub reason: String,
    /// Frames published per second over the last interval.
    pub fps: f64,
    pub subscribers: u32,
    pub frames_published: u64,
    /// Frames the pipeline dropped (it fell behind a live camera).
    pub frames_dropped: u64,
    pub driver_dropped: u64,
    pub frames_bad: u64,
    pub reconnects: u64,
    pub restarts: u64,
    /// Seconds since the daemon wrote it.
    pub age_s: f64,
}

fn put(dst: &mut [u8], s: &str) -> u32 {
    // Cut at a character boundary so the text stays valid UTF-8.
    let mut n = s.len().min(dst.len());
    while !s.is_char_boundary(n) {
        n -= 1;
    }
    dst[..n].copy_from_slice(&s.as_bytes()[..n]);
    n as u32
}

fn get(src: &[u8], len: u32) -> String {
    let n = (len as usize).min(src.len());
    String::from_utf8_lossy(&src[..n]).into_owned()
}

impl CameraStatusWire {
    fn from_status(s: &CameraStatus) -> Self {
        let mut w = Self {
            layout_version: super::LAYOUT_VERSION,
            state_len: 0,
            state: [0; STATE_BYTES],
            reason_len: 0,
            subscribers: s.subscribers,
            reason: [0; REASON_BYTES],
            fps: s.fps,
            frames_published: s.frames_published,
            frames_dropped: s.frames_dropped,
            driver_dropped: s.driver_dropped,
            frames_bad: s.frames_bad,
            reconnects: s.reconnects,
            restarts: s.restarts,
            updated_monotonic_ns: crate::clock::monotonic_ns(),
        };
        w.state_len = put(&mut w.state, &s.state);
        w.reason_len = put(&mut w.reason, &s.reason);
        w
    }

    fn status(&self) -> CameraStatus {
        CameraStatus {
            state: get(&self.state, self.state_len),
            reason: get(&self.reason, self.reason_len),
            fps: if self.fps.is_finite() { self.fps } else { 0.0 },
            subscribers: self.subscribers,
            frames_published: self.frames_published,
            frames_dropped: self.frames_dropped,
            driver_dropped: self.driver_dropped,
            frames_bad: self.frames_bad,
            reconnects: self.reconnects,
            restarts: self.restarts,
            age_s: crate::clock::monotonic_ns().saturating_sub(self.updated_monotonic_ns) as f64
                / 1e9,
        }
    }
}

fn open_service(
    node: &Node<Ipc>,
    camera: &str,
    create: bool,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, CameraStatusWire, ()>,
> {
    let name = service_name(&status_service_name(camera))?;
    let builder = node
        .service_builder(&name)
        .publish_subscribe::<CameraStatusWire>()
        .enable_safe_overflow(true)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .max_publishers(1)
        .max_subscribers(16)
        .max_nodes(20);
    let fail =
        |e: &dyn std::fmt::Debug| Error::Share(format!("{camera}: the status service: {e:?}"));
    if create {
        builder.open_or_create().map_err(|e| fail(&e))
    } else {
        builder.open().map_err(|e| fail(&e))
    }
}

/// The daemon's side: one per camera.
pub struct StatusPublisher {
    publisher: iceoryx2::port::publisher::Publisher<Ipc, CameraStatusWire, ()>,
    _service:
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, CameraStatusWire, ()>,
    _node: Node<Ipc>,
}

impl StatusPublisher {
    pub fn new(camera: &str) -> Result<Self> {
        validate_camera_name(camera)?;
        let node = create_publisher_node(&status_service_name(camera))?;
        let service = open_service(&node, camera, true)?;
        let publisher = service
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(|e| Error::Share(format!("{camera}: the status publisher: {e:?}")))?;
        Ok(Self {
            publisher,
            _service: service,
            _node: node,
        })
    }

    pub fn publish(&self, status: &CameraStatus) -> Result<()> {
        // Readers that joined since the last update get the history sample now.
        let _ = self.publisher.update_connections();
        self.publisher
            .send_copy(CameraStatusWire::from_status(status))
            .map(|_| ())
            .map_err(|e| Error::Share(format!("publishing a status: {e:?}")))
    }
}

/// The latest status the daemon published for `camera`; `None` when it publishes none (a
/// daemon of another version, or the camera is not published).
pub fn read_status(camera: &str) -> Result<Option<CameraStatus>> {
    validate_camera_name(camera)?;
    let node = create_node(&status_service_name(camera))?;
    let Ok(service) = open_service(&node, camera, false) else {
        return Ok(None);
    };
    let subscriber = service
        .subscriber_builder()
        .create()
        .map_err(|e| Error::Share(format!("{camera}: the status subscriber: {e:?}")))?;
    // History 1: the latest sample reaches a new reader when the daemon next updates its
    // connections, which it does with every status (once a second).
    let deadline = std::time::Instant::now() + READ_WAIT;
    loop {
        let mut latest = None;
        while let Some(sample) = subscriber
            .receive()
            .map_err(|e| Error::Share(format!("{camera}: reading the status: {e:?}")))?
        {
            if sample.payload().layout_version == super::LAYOUT_VERSION {
                latest = Some(sample.payload().status());
            }
        }
        if latest.is_some() || std::time::Instant::now() >= deadline {
            return Ok(latest);
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_bounded_and_stays_utf8() {
        let long = "é".repeat(200);
        let s = CameraStatus {
            state: "streaming".into(),
            reason: long.clone(),
            ..CameraStatus::default()
        };
        let w = CameraStatusWire::from_status(&s);
        let back = w.status();
        assert_eq!(back.state, "streaming");
        assert!(back.reason.len() <= REASON_BYTES && long.starts_with(&back.reason));
        // A hostile length is clamped, never read past the array.
        let mut bad = w;
        bad.reason_len = u32::MAX;
        bad.state_len = 1000;
        let b = bad.status();
        assert!(b.reason.len() <= REASON_BYTES * 3 && b.state.len() <= STATE_BYTES * 3);
    }

    #[test]
    fn published_status_is_read_back() {
        let cam = format!("status{}", std::process::id());
        let s = CameraStatus {
            state: "waiting for the device".into(),
            reason: "/dev/video9: no such device".into(),
            fps: 29.97,
            subscribers: 2,
            frames_published: 1234,
            frames_dropped: 5,
            driver_dropped: 6,
            frames_bad: 7,
            reconnects: 1,
            restarts: 2,
            age_s: 0.0,
        };
        let (stop, sent) = (
            std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false)),
            s.clone(),
        );
        let flag = std::sync::Arc::clone(&stop);
        let publisher = std::thread::spawn(move || {
            let p = StatusPublisher::new(&format!("status{}", std::process::id())).unwrap();
            // As the daemon does: a status every interval (here faster).
            while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                p.publish(&sent).unwrap();
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
        });
        let t0 = std::time::Instant::now();
        let mut got = loop {
            if let Some(g) = read_status(&cam).unwrap() {
                break g;
            }
            assert!(t0.elapsed().as_secs() < 60, "no status arrived");
        };
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        publisher.join().unwrap();
        assert!(got.age_s >= 0.0 && got.age_s < 3600.0);
        got.age_s = 0.0;
        assert_eq!(got, s);
        assert_eq!(read_status(&format!("{cam}x")).unwrap(), None);
    }
}
