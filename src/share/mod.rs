//! Zero-copy sharing over iceoryx2: the publisher the daemon uses, and the subscriber library.
//!
//! Why iceoryx2: the ISP's last stage writes each frame straight into a sample loaned from a
//! shared-memory segment, and subscribers map the same segment, so a 37 MB frame crosses the
//! process boundary as a 16-byte offset. Nothing the subscriber does (reading slowly, stopping,
//! dying with samples held) can block the publisher: the services overwrite the oldest sample
//! when a subscriber's buffer is full, and every subscriber can hold only a fixed number of
//! samples, so the segment size is fixed when the publisher is created.
//!
//! Per camera `<camera>`:
//! - `pinhole/<camera>/frames` (publish-subscribe): `[u8]` pixel payload with a `FrameHeader`
//!   user header;
//! - `pinhole/<camera>/frames` (event): one notification per frame, so subscribers can block;
//! - `pinhole/<camera>/camera_info` (publish-subscribe, history 1): `CameraInfoWire`, so a
//!   subscriber that joins late gets the current model at once.
//!
//! - `pinhole/<camera>/jpeg` or `/png` (publish-subscribe and event), when the daemon's config
//!   sets `output.encode`: the same frames encoded, with the raw frame's header (`encoded`;
//!   `h264` is the video stream's conversion, encoder and Annex B helpers).
//!
//! - `pinhole/<camera>/status` (publish-subscribe, history 1): the daemon's view of the camera
//!   (state, rate, drops, subscribers), refreshed every second (`status`).
//!
//! The frames and camera_info services carry the attribute `pinhole.layout_version`; a subscriber
//! refuses a service with another version before it maps anything.

mod budget;
pub mod encoded;
#[cfg(feature = "daemon")]
pub mod h264;
mod header;
pub mod ipc;
mod publisher;
pub mod status;
mod storage;
mod subscriber;

pub use budget::{check_shm, check_shm_budget, shm_budget, shm_dir, shm_free};
pub use encoded::{Codec, EncodedFrame, EncodedSubscriber};
pub use header::{
    bytes_per_pixel, CameraInfoMsg, CameraInfoWire, FrameHeader, FLAG_RESUMED, FORMAT_H264,
    FORMAT_JPEG, FORMAT_PNG, FORMAT_RGB8, LAYOUT_VERSION, MAX_DISTORTION_COEFFS, MAX_MODEL_NAME,
};
pub use publisher::{
    PublishOptions, Publisher, PublisherStats, MAX_BORROWED_PER_SUBSCRIBER, MAX_FRAME_BYTES,
};
pub use status::{read_status, CameraStatus, StatusPublisher};
pub use subscriber::{
    list_cameras, CameraEntry, Frame, HeldFrame, SharedFrame, SubscribeOptions, Subscriber,
    LIVENESS_INTERVAL, RECONNECT_INTERVAL,
};

use std::path::PathBuf;

use iceoryx2::prelude::*;

use crate::error::{Error, Result};

/// The iceoryx2 service flavour used on both sides: `ipc::FileService`, iceoryx2's thread-safe
/// inter-process service with its state in files under one directory whose mode decides who
/// may read frames (see `ipc`). Thread-safe, so `Publisher` and `Subscriber` are `Send` and the
/// daemon can build the publisher on one thread and hand it to the graph's last stage.
pub(crate) type Ipc = ipc::FileService;

/// Attribute key holding `LAYOUT_VERSION` on the frames and camera_info services.
pub const VERSION_ATTRIBUTE: &str = "pinhole.layout_version";
/// Attribute key holding the camera name, so `pinhole cameras` need not parse service names.
pub const CAMERA_ATTRIBUTE: &str = "pinhole.camera";

/// Longest camera name; keeps every service name well below iceoryx2's limit.
pub const MAX_CAMERA_NAME: usize = 64;

/// Checks a camera name for use inside service names.
pub fn validate_camera_name(camera: &str) -> Result<()> {
    let ok_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.');
    if camera.is_empty() || camera.len() > MAX_CAMERA_NAME || !camera.chars().all(ok_char) {
        return Err(Error::Invalid(format!(
            "camera name `{camera}`: use 1 to {MAX_CAMERA_NAME} characters from A-Z a-z 0-9 _ - ."
        )));
    }
    Ok(())
}

/// `pinhole/<camera>/frames`
pub fn frames_service_name(camera: &str) -> String {
    format!("pinhole/{camera}/frames")
}

/// `pinhole/<camera>/camera_info`
pub fn camera_info_service_name(camera: &str) -> String {
    format!("pinhole/{camera}/camera_info")
}

pub(crate) fn service_name(name: &str) -> Result<ServiceName> {
    ServiceName::new(name).map_err(|e| Error::Share(format!("service name `{name}`: {e:?}")))
}

pub(crate) fn attr_key(key: &str) -> Result<iceoryx2::service::attribute::AttributeKey> {
    key.try_into()
        .map_err(|e| Error::Share(format!("attribute key `{key}`: {e:?}")))
}

pub(crate) fn attr_value(value: &str) -> Result<iceoryx2::service::attribute::AttributeValue> {
    value
        .try_into()
        .map_err(|e| Error::Share(format!("attribute value `{value}`: {e:?}")))
}

/// A node in pinhole's iceoryx2 directory (`ipc::config`) that leaves signal handling to the
/// host process: the daemon has its own SIGINT and SIGTERM handling, and a library must not
/// steal an application's signals. `what` names the service the caller is after, for the
/// error a user outside the daemon's group gets.
pub(crate) fn create_node(what: &str) -> Result<Node<Ipc>> {
    node_with(&ipc::reader_config(what)?)
}

/// `create_node` for a publisher, which prepares pinhole's iceoryx2 directory first.
pub(crate) fn create_publisher_node(what: &str) -> Result<Node<Ipc>> {
    node_with(&ipc::publisher_config(what)?)
}

fn node_with(config: &iceoryx2::config::Config) -> Result<Node<Ipc>> {
    let node = NodeBuilder::new()
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| Error::Share(format!("cannot create an iceoryx2 node: {e:?}")))?;
    // Processes that died (SIGKILL, crash) leave their ports registered and their samples
    // borrowed until someone removes them; every pinhole process does so when it starts.
    let _ = node.try_cleanup_dead_nodes();
    Ok(node)
}

pub use crate::clock::{monotonic_ns, wall_ns};

/// Where an address lies in shared memory: the backing file (under the iceoryx2 directory, on a
/// tmpfs) and the offset into that file. Two processes that see the same location for their pointers look at the same
/// physical bytes; this is how the tests prove that no frame is copied.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShmLocation {
    pub file: PathBuf,
    pub offset: u64,
}

/// Looks `addr` up in this process's `/proc/self/maps`; `None` if it is not inside a mapping of
/// a file under `/dev/shm` or pinhole's iceoryx2 directory.
pub fn shm_location(addr: *const u8) -> Option<ShmLocation> {
    let root = ipc::root("shared memory").ok().map(|r| r.path);
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    let addr = addr as usize;
    for line in maps.lines() {
        // start-end perms offset dev inode path
        let mut parts = line.split_whitespace();
        let range = parts.next()?;
        let _perms = parts.next()?;
        let offset = parts.next()?;
        let _dev = parts.next()?;
        let _inode = parts.next()?;
        let Some(path) = parts.next() else { continue };
        let (start, end) = range.split_once('-')?;
        let start = usize::from_str_radix(start, 16).ok()?;
        let end = usize::from_str_radix(end, 16).ok()?;
        if addr < start || addr >= end {
            continue;
        }
        let in_root = root
            .as_ref()
            .is_some_and(|r| std::path::Path::new(path).starts_with(r));
        if !path.starts_with("/dev/shm/") && !in_root {
            return None;
        }
        let offset = u64::from_str_radix(offset, 16).ok()?;
        return Some(ShmLocation {
            file: PathBuf::from(path),
            offset: offset + (addr - start) as u64,
        });
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_names() {
        assert!(validate_camera_name("front-left_0.cam").is_ok());
        assert!(validate_camera_name("").is_err());
        assert!(validate_camera_name("a/b").is_err());
        assert!(validate_camera_name("space name").is_err());
        assert!(validate_camera_name(&"x".repeat(MAX_CAMERA_NAME + 1)).is_err());
        assert_eq!(frames_service_name("cam"), "pinhole/cam/frames");
        assert_eq!(camera_info_service_name("cam"), "pinhole/cam/camera_info");
    }

    #[test]
    fn heap_memory_is_not_shared_memory() {
        let v = [1u8; 16];
        assert_eq!(shm_location(v.as_ptr()), None);
    }

    #[test]
    fn clocks_advance() {
        let a = monotonic_ns();
        let b = monotonic_ns();
        assert!(a > 0 && b >= a);
        assert!(wall_ns() > 1_600_000_000_000_000_000);
    }
}
