//! The shared memory a camera's services need, and whether the filesystem holding the ipc root
//! (`share::ipc::root`, where `FileService` keeps every segment as a file) has that much free.
//!
//! Why check before creating anything: iceoryx2 reserves a publisher's data segment once, at
//! its full size, with `ftruncate` on a file under the ipc root, and a tmpfs accepts a file
//! larger than its free space (pages are allocated only when first written). A daemon on a
//! small tmpfs (containers default to a 64 MiB `/dev/shm`, the per-user fallback root lives
//! there) would start and then die of SIGBUS on the first frame that touches a page the tmpfs
//! cannot give. Comparing the budget with the free space first turns that into an error at
//! start that names the numbers, the directory and what to change.
//!
//! The budget is an upper bound (see `Publisher::shm_budget_bytes`), so the check errs on the
//! safe side. A daemon with several cameras sums `shm_budget` over them and calls
//! `check_shm_budget` once with the sum; `Publisher::new` checks each camera on its own too.

use std::path::{Path, PathBuf};

use super::header::{CameraInfoWire, FrameHeader};
use super::ipc::ROOT_ENV;
use super::publisher::{
    PublishOptions, MAX_BORROWED_PER_SUBSCRIBER, MAX_LOANS, SHM_OVERHEAD_BYTES,
};
use crate::error::{Error, Result};

/// The directory the segments live in: the ipc root every participant uses (created by the
/// rule of `share::ipc::root` if missing, so its filesystem can be measured before any node).
pub fn shm_dir() -> Result<PathBuf> {
    Ok(super::ipc::root("the shared-memory budget")?.path)
}

/// The iceoryx2 sample header each chunk carries in front of the user header.
const SAMPLE_HEADER: usize =
    std::mem::size_of::<iceoryx2::service::header::publish_subscribe::Header>();

/// Samples a frames service holds at most: per subscriber its queue and its borrowed samples,
/// plus the history and the publisher's loans in flight.
pub(crate) fn frame_samples(
    max_subscribers: usize,
    subscriber_buffer: usize,
    borrowed: usize,
    history: usize,
) -> usize {
    max_subscribers * (subscriber_buffer + borrowed) + history + MAX_LOANS
}

/// One frame chunk: the payload, pinhole's header and iceoryx2's, 8-byte aligned.
pub(crate) fn frame_chunk(max_frame_bytes: usize) -> usize {
    (max_frame_bytes + std::mem::size_of::<FrameHeader>() + SAMPLE_HEADER).next_multiple_of(8)
}

/// The camera_info service's share: one chunk per queued and borrowed sample of every
/// subscriber, history and loan.
pub(crate) fn info_bytes(max_subscribers: usize) -> usize {
    (max_subscribers * 2 + 2) * (std::mem::size_of::<CameraInfoWire>() + SAMPLE_HEADER)
}

/// Upper bound of the shared memory one camera published with `opts` uses, in bytes (the same
/// bound `Publisher::shm_budget_bytes` gives for a service created with these options).
pub fn shm_budget(opts: &PublishOptions) -> usize {
    frame_samples(
        opts.max_subscribers,
        opts.subscriber_buffer,
        MAX_BORROWED_PER_SUBSCRIBER,
        opts.history,
    )
    .saturating_mul(frame_chunk(opts.max_frame_bytes))
    .saturating_add(info_bytes(opts.max_subscribers))
    .saturating_add(SHM_OVERHEAD_BYTES)
}

/// Free space of the filesystem holding the ipc root, in bytes (what an unprivileged process
/// may still allocate there).
pub fn shm_free() -> Result<u64> {
    Ok(space(&shm_dir()?)?.0)
}

/// (free, total) bytes of the filesystem holding `dir`.
fn space(dir: &Path) -> Result<(u64, u64)> {
    use std::os::unix::ffi::OsStrExt;
    let path = std::ffi::CString::new(dir.as_os_str().as_bytes())
        .map_err(|e| Error::Invalid(e.to_string()))?;
    // SAFETY: `statvfs` is plain data, so all-zero is a valid value for it.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `path` is NUL-terminated and `st` is a valid, writable statvfs.
    if unsafe { libc::statvfs(path.as_ptr(), &mut st) } != 0 {
        return Err(Error::io(dir, std::io::Error::last_os_error()));
    }
    let unit = st.f_frsize as u64;
    Ok((
        (st.f_bavail as u64).saturating_mul(unit),
        (st.f_blocks as u64).saturating_mul(unit),
    ))
}

fn mib(bytes: u64) -> f64 {
    bytes as f64 / (1u64 << 20) as f64
}

/// Fails with a message that names `what` (e.g. "camera `cam0`"), the budget and its parts
/// (`detail`), the directory, its free space and what to change, when the filesystem holding
/// the ipc root has less than `needed` bytes free.
pub fn check_shm_budget(what: &str, needed: usize, detail: &str) -> Result<()> {
    let dir = shm_dir()?;
    let (free, total) = space(&dir)?;
    let needed = needed as u64;
    if needed <= free {
        return Ok(());
    }
    // What the tmpfs would have to be for this to fit next to what it already holds.
    let size_mib = (total - free + needed).div_ceil(1 << 20);
    let dir = dir.display();
    Err(Error::Share(format!(
        "{what} needs {:.1} MiB of shared memory ({detail}); the iceoryx2 directory {dir} is on \
         a filesystem with {:.1} MiB free of {:.1} MiB: enlarge it (mount -o remount,size=\
         {size_mib}M on the tmpfs holding {dir}, or --shm-size for a container's /dev/shm), \
         move it with {ROOT_ENV} to a larger tmpfs, or lower publish.history or the frame size",
        mib(needed),
        mib(free),
        mib(total)
    )))
}

/// `check_shm_budget` for one camera published with `opts`.
pub fn check_shm(camera: &str, opts: &PublishOptions) -> Result<()> {
    let detail = format!(
        "frames of {:.2} MiB x {} samples: {} subscribers x ({} queued + {} held), history {}, \
         {} in flight; plus {:.1} MiB for service management",
        mib(frame_chunk(opts.max_frame_bytes) as u64),
        frame_samples(
            opts.max_subscribers,
            opts.subscriber_buffer,
            MAX_BORROWED_PER_SUBSCRIBER,
            opts.history
        ),
        opts.max_subscribers,
        opts.subscriber_buffer,
        MAX_BORROWED_PER_SUBSCRIBER,
        opts.history,
        MAX_LOANS,
        mib(SHM_OVERHEAD_BYTES as u64)
    );
    check_shm_budget(&format!("camera `{camera}`"), shm_budget(opts), &detail)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn budget_counts_every_sample_of_every_subscriber() {
        let o = PublishOptions::for_frame(1280, 720);
        let chunk = frame_chunk(1280 * 720 * 3);
        assert!(chunk >= 1280 * 720 * 3 + std::mem::size_of::<FrameHeader>());
        // 4 subscribers x (2 queued + 2 held) + no history + 1 loan.
        assert_eq!(MAX_BORROWED_PER_SUBSCRIBER, 2);
        assert_eq!(
            shm_budget(&o),
            17 * chunk + info_bytes(4) + SHM_OVERHEAD_BYTES
        );
        let more = PublishOptions {
            history: 2,
            ..o.clone()
        };
        assert_eq!(shm_budget(&more) - shm_budget(&o), 2 * chunk);
    }

    #[test]
    fn free_space_is_known_and_a_budget_beyond_it_is_refused() {
        let free = shm_free().unwrap();
        assert!(check_shm_budget("camera `x`", 1, "tiny").is_ok() || free == 0);
        let huge = usize::MAX / 2;
        let err = check_shm_budget("camera `x`", huge, "huge")
            .unwrap_err()
            .to_string();
        assert!(err.contains("camera `x` needs"), "{err}");
        let dir = shm_dir().unwrap();
        assert!(
            err.contains(&format!("directory {}", dir.display())),
            "{err}"
        );
        assert!(err.contains("PINHOLE_IPC_ROOT"), "{err}");
        assert!(err.contains("remount,size="), "{err}");
        assert!(err.contains("publish.history"), "{err}");
    }

    #[test]
    fn the_per_camera_message_names_the_parts() {
        let o = PublishOptions {
            max_frame_bytes: 256 << 20,
            max_subscribers: 32,
            subscriber_buffer: 16,
            history: 16,
        };
        // 32 x 18 + 17 samples of 256 MiB: beyond any tmpfs this test runs on.
        let err = check_shm("cam0", &o).unwrap_err().to_string();
        assert!(err.contains("camera `cam0` needs"), "{err}");
        assert!(
            err.contains("32 subscribers x (16 queued + 2 held), history 16"),
            "{err}"
        );
    }
}
