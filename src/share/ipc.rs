//! Where pinhole's iceoryx2 state lives and who may open it: one rule for every participant
//! (the daemon's publishers and encoder, the subscriber library, `list_cameras`, `pinhole
//! subscribe` and `pinhole cameras`), so they all meet in the same place.
//!
//! Why a directory of our own, and files instead of POSIX shared memory: stock iceoryx2 0.10
//! (`ipc::Service`) keeps its static state under `/tmp/iceoryx2` (directories 0750, files 0400,
//! owner-only) and its dynamic state and payload as POSIX shared-memory objects in `/dev/shm`
//! (0600), every mode applied with `fchmod` after creation, so neither a umask nor a setgid
//! directory can widen them: a process of another user cannot even register a node. Its only
//! switch is the build feature `dev_permissions`, which makes everything 0666 / 0777, in every
//! program that links us. In `/dev/shm` that would let every local user read frames and write
//! fake ones (its names are listable and predictable), and anyone could pre-create the names a
//! daemon is about to use. So `FileService` is the same iceoryx2 service with every concept
//! that stock puts in `/dev/shm` (dynamic storage, payload segments, connections, event state)
//! backed by files under the root path instead, each given the mode a group-shared directory
//! needs by `share::storage`: every iceoryx2 resource sits in one directory, whose mode
//! decides who gets in (notes/access.md has the details). The packaged daemon's directory is
//! `/run/pinhole/iceoryx2`, owner and group `pinhole`, mode 3770 (setgid, so files of every
//! member get group `pinhole`; sticky, which the daemon adds where it is missing): the
//! daemon's group can read
//! frames (iceoryx2 subscribers need write access to some files, to register and to hand
//! samples back, but not to the frames), everybody else gets a clear "add the user to group
//! `pinhole`" and cannot
//! create, open or squat anything in it.
//!
//! The root path, first match wins:
//! 1. `$PINHOLE_IPC_ROOT` (created 0700 if missing; tests and private setups);
//! 2. `/run/pinhole/iceoryx2` if it exists (the systemd unit's `RuntimeDirectory`);
//! 3. `/dev/shm/pinhole-<uid>`, made 0700 and refused unless it is ours: a developer's own
//!    daemon and subscribers, private to that user as stock iceoryx2 is. `/dev/shm` is tmpfs
//!    everywhere, so payload files cost no disk I/O (the root path must be on a tmpfs too:
//!    `/run` is one).

use std::ffi::CString;
use std::fmt::Debug;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::path::{Path as StdPath, PathBuf};

use iceoryx2::config::Config;
use iceoryx2::prelude::{Path, SemanticString, ZeroCopySend};
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_cal::event::common::EventImpl;
use iceoryx2_cal::event::event_state::counting_bit_set::RelocatableCountingBitSet;
use iceoryx2_cal::event::trigger::State;
use iceoryx2_cal::shared_memory::common::details::AllocatorDetails;
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::zero_copy_connection::common::details::SharedManagementData;
use iceoryx2_cal::{
    arc_sync_policy, bag, hash, reactor, resizable_shared_memory, serialize, shared_memory,
    zero_copy_connection,
};

use super::storage;
use crate::error::{Error, Result};

/// Environment variable that moves the root path.
pub const ROOT_ENV: &str = "PINHOLE_IPC_ROOT";
/// The packaged daemon's root path (systemd `RuntimeDirectory=pinhole`, then `iceoryx2` in it).
pub const PACKAGED_ROOT: &str = "/run/pinhole/iceoryx2";

/// iceoryx2's inter-process service with all its state in files under the root path (see the
/// module docs); otherwise the same building blocks as `ipc_threadsafe::Service`.
#[derive(Debug, Clone)]
pub struct FileService {}

/// Event state of `FileService`'s events.
type EventBits = RelocatableCountingBitSet;
type EventStorage = storage::Storage<State<EventBits, ()>, storage::Shared>;
type PayloadSegment<A> = shared_memory::common::details::Memory<
    A,
    storage::Storage<AllocatorDetails<A>, storage::Payload>,
>;

impl iceoryx2::service::Service for FileService {
    type StaticStorage = storage::StaticFile;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        storage::Storage<T, storage::Shared>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        storage::Storage<T, storage::Shared>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = PayloadSegment<PoolAllocator>;
    type ResizableSharedMemory =
        resizable_shared_memory::dynamic::DynamicMemory<PoolAllocator, Self::SharedMemory>;
    type Connection = zero_copy_connection::common::details::Connection<
        storage::Storage<SharedManagementData, storage::Shared>,
    >;
    type Event = EventImpl<
        EventBits,
        (),
        EventStorage,
        storage::Handle<EventBits, EventStorage>,
        storage::Waiter<EventBits, EventStorage>,
    >;
    type Monitoring = storage::Monitoring;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> =
        arc_sync_policy::mutex_protected::MutexProtected<T>;
    type BlackboardMgmt<T: Send + Sync + Debug + ZeroCopySend + 'static> =
        storage::Storage<T, storage::Shared>;
    type BlackboardPayload = PayloadSegment<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl iceoryx2::service::internal::ServiceInternal<FileService> for FileService {}

/// How the root path was chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RootSource {
    /// `$PINHOLE_IPC_ROOT`.
    Env,
    /// `/run/pinhole/iceoryx2`.
    Packaged,
    /// `/dev/shm/pinhole-<uid>`.
    PerUser,
}

/// The directory every iceoryx2 file of pinhole lives in.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct IpcRoot {
    pub path: PathBuf,
    pub source: RootSource,
}

pub(super) fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// The per-user fallback, `/dev/shm/pinhole-<uid>`.
pub fn per_user_root() -> PathBuf {
    PathBuf::from(format!("/dev/shm/pinhole-{}", euid()))
}

/// Finds the root path by the rule in the module docs, creates it where the rule says so, and
/// checks that this process may use it. `what` names what the caller wanted (a service name),
/// for the error.
pub fn root(what: &str) -> Result<IpcRoot> {
    let (path, source) = match std::env::var_os(ROOT_ENV).filter(|v| !v.is_empty()) {
        Some(p) => (PathBuf::from(p), RootSource::Env),
        None if exists(StdPath::new(PACKAGED_ROOT)) => {
            (PathBuf::from(PACKAGED_ROOT), RootSource::Packaged)
        }
        None => (per_user_root(), RootSource::PerUser),
    };
    if !path.is_absolute() {
        return Err(Error::Share(format!(
            "{ROOT_ENV}={}: give an absolute path",
            path.display()
        )));
    }
    if source != RootSource::Packaged && !exists(&path) {
        match std::fs::DirBuilder::new().mode(0o700).create(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => {
                return Err(Error::Share(format!(
                    "cannot create the iceoryx2 directory {}: {e}; create it or set {ROOT_ENV}",
                    path.display()
                )))
            }
        }
    }
    check(&path, source, what)?;
    Ok(IpcRoot { path, source })
}

/// `services/` under the root: only publishers create services, so readers get no write.
/// No setgid bit: under systemd's `RestrictSUIDSGID=` a chmod that sets it is refused, and
/// `share::storage` gives every file its directory's group itself.
const SERVICES_MODE: u32 = 0o0750;
/// `nodes/` under the root: every process registers its node there; sticky, so nobody removes
/// another's files (no setgid bit, as for `services/`).
const NODES_MODE: u32 = 0o1770;

/// A publisher's part before its node exists: the directories iceoryx2 would otherwise make
/// with its stock modes (owner-only, so the daemon's group could not get in, or made by a
/// reader, who would then own them), and the sticky bit on a root shared with a group, so that
/// a reader cannot remove or replace the daemon's files there (share::storage).
pub(crate) fn prepare_for_publishing(root: &IpcRoot) -> Result<()> {
    let shown = root.path.display();
    let meta = std::fs::metadata(&root.path)
        .map_err(|e| Error::Share(format!("iceoryx2 directory {shown}: {e}")))?;
    let mode = meta.permissions().mode() & 0o7777;
    let root_owner = meta.uid();
    if meta.uid() == euid() && mode & 0o070 != 0 && mode & 0o1000 == 0 {
        // The packaged unit makes it 3770 itself (RuntimeDirectoryMode=): a chmod that keeps
        // its setgid bit would be refused there (RestrictSUIDSGID=).
        std::fs::set_permissions(&root.path, std::fs::Permissions::from_mode(mode | 0o1000))
            .map_err(|e| {
                Error::Share(format!(
                    "iceoryx2 directory {shown}: cannot make it sticky ({e}); `chmod +t {shown}`, \
                     or create it with mode 3770"
                ))
            })?;
    }
    for (name, mode) in [("services", SERVICES_MODE), ("nodes", NODES_MODE)] {
        let dir = root.path.join(name);
        match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => {
                return Err(Error::Share(format!(
                    "cannot create {}: {e}",
                    dir.display()
                )))
            }
        }
        let meta = std::fs::symlink_metadata(&dir)
            .map_err(|e| Error::Share(format!("{}: {e}", dir.display())))?;
        if meta.file_type().is_dir() && meta.uid() != euid() && meta.uid() == root_owner {
            return Err(Error::AccessDenied(format!(
                "only user `{}` (the daemon's) may publish in {shown}; members of its group \
                 may subscribe, not publish",
                user_name(meta.uid())
            )));
        }
        if !meta.file_type().is_dir() || meta.uid() != euid() {
            return Err(Error::Share(format!(
                "{} is not a directory of this user's (it belongs to {}): somebody made it \
                 before the daemon; stop the daemon, remove it and start again",
                dir.display(),
                user_name(meta.uid())
            )));
        }
        if meta.permissions().mode() & 0o7777 != mode {
            std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(mode))
                .map_err(|e| Error::Share(format!("chmod {mode:o} {}: {e}", dir.display())))?;
        }
    }
    Ok(())
}

/// Whether a publisher has prepared the root (`prepare_for_publishing`): a reader must not
/// make `services/` or `nodes/` itself, or it would own what the daemon needs.
pub(crate) fn prepared(root: &IpcRoot) -> bool {
    ["services", "nodes"]
        .iter()
        .all(|d| std::fs::symlink_metadata(root.path.join(d)).is_ok_and(|m| m.is_dir()))
}

/// Whether something is at `path`; a parent this user may not search counts as "yes", so the
/// access check reports it instead of the rule silently falling through.
fn exists(path: &StdPath) -> bool {
    match std::fs::symlink_metadata(path) {
        Ok(_) => true,
        Err(e) => e.kind() != std::io::ErrorKind::NotFound,
    }
}

fn check(path: &StdPath, source: RootSource, what: &str) -> Result<()> {
    let shown = path.display();
    let meta = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => {
            let parent = path.parent().unwrap_or(path);
            return Err(denied(what, path, parent));
        }
        Err(e) => return Err(Error::Share(format!("iceoryx2 directory {shown}: {e}"))),
    };
    if !meta.file_type().is_dir() {
        return Err(Error::Share(format!(
            "iceoryx2 directory {shown} is not a directory (a symbolic link is refused too); \
             remove it or set {ROOT_ENV}"
        )));
    }
    let mode = meta.permissions().mode() & 0o7777;
    if mode & 0o002 != 0 {
        return Err(Error::Share(format!(
            "iceoryx2 directory {shown} is writable by every user (mode {mode:04o}), so anyone \
             could plant or read frames there: `chmod o-rwx {shown}`"
        )));
    }
    if source == RootSource::PerUser && (meta.uid() != euid() || mode & 0o077 != 0) {
        return Err(Error::Share(format!(
            "iceoryx2 directory {shown} belongs to {} with mode {mode:04o}, not to this user \
             alone (someone created it first?): remove it, or set {ROOT_ENV} to a directory of \
             your own",
            user_name(meta.uid())
        )));
    }
    if !may_use(path) {
        return Err(denied(what, path, path));
    }
    Ok(())
}

/// Read, write and search permission for the effective user and groups.
fn may_use(path: &StdPath) -> bool {
    let Ok(c) = CString::new(path.as_os_str().as_encoded_bytes()) else {
        return false;
    };
    // SAFETY: `c` is a valid NUL-terminated path; faccessat only reads it.
    unsafe {
        libc::faccessat(
            libc::AT_FDCWD,
            c.as_ptr(),
            libc::R_OK | libc::W_OK | libc::X_OK,
            libc::AT_EACCESS,
        ) == 0
    }
}

/// The refusal for a user outside the daemon's group: `dir` is the directory that keeps it out.
fn denied(what: &str, root: &StdPath, dir: &StdPath) -> Error {
    let (group, owner) = match std::fs::metadata(dir) {
        Ok(m) => (group_name(m.gid()), user_name(m.uid())),
        Err(_) => ("?".into(), "?".into()),
    };
    Error::AccessDenied(format!(
        "{what} is in {} but this user may not open it: add the user to group `{group}` (the \
         daemon's group; {} belongs to {owner}:{group}, see `ls -ld {}`), then log in again",
        root.display(),
        dir.display(),
        dir.display()
    ))
}

fn user_name(uid: u32) -> String {
    let mut buf = vec![0u8; 4096];
    let mut pwd: libc::passwd = unsafe { std::mem::zeroed() };
    let mut out: *mut libc::passwd = std::ptr::null_mut();
    // SAFETY: every pointer is valid for the call; `buf` outlives the use of `pwd`'s strings.
    let rc =
        unsafe { libc::getpwuid_r(uid, &mut pwd, buf.as_mut_ptr().cast(), buf.len(), &mut out) };
    if rc != 0 || out.is_null() {
        return uid.to_string();
    }
    // SAFETY: on success pw_name points to a NUL-terminated string inside `buf`.
    unsafe { std::ffi::CStr::from_ptr(pwd.pw_name) }
        .to_string_lossy()
        .into_owned()
}

fn group_name(gid: u32) -> String {
    let mut buf = vec![0u8; 4096];
    let mut grp: libc::group = unsafe { std::mem::zeroed() };
    let mut out: *mut libc::group = std::ptr::null_mut();
    // SAFETY: every pointer is valid for the call; `buf` outlives the use of `grp`'s strings.
    let rc =
        unsafe { libc::getgrgid_r(gid, &mut grp, buf.as_mut_ptr().cast(), buf.len(), &mut out) };
    if rc != 0 || out.is_null() {
        return gid.to_string();
    }
    // SAFETY: on success gr_name points to a NUL-terminated string inside `buf`.
    unsafe { std::ffi::CStr::from_ptr(grp.gr_name) }
        .to_string_lossy()
        .into_owned()
}

/// The iceoryx2 configuration every pinhole node uses: stock defaults with the root path
/// moved. Built explicitly, so no `config/iceoryx2.toml` in the working directory,
/// `~/.config/iceoryx2/` or `/etc/iceoryx2/` can move one participant somewhere else.
pub fn config(what: &str) -> Result<Config> {
    config_for(&root(what)?)
}

/// The configuration of a reader: refused (`NoSuchCamera`) while no publisher has prepared
/// the root.
pub(crate) fn reader_config(what: &str) -> Result<Config> {
    let root = root(what)?;
    if !prepared(&root) {
        // `what` is a service name (`pinhole/<camera>/frames`) or a description.
        let camera = what
            .strip_prefix("pinhole/")
            .and_then(|rest| rest.split('/').next())
            .unwrap_or(what);
        return Err(Error::NoSuchCamera {
            camera: camera.to_owned(),
            available: format!(
                "no pinhole daemon has published in {} yet",
                root.path.display()
            ),
        });
    }
    config_for(&root)
}

/// The configuration of a publisher, after `prepare_for_publishing`.
pub(crate) fn publisher_config(what: &str) -> Result<Config> {
    let root = root(what)?;
    prepare_for_publishing(&root)?;
    config_for(&root)
}

pub fn config_for(root: &IpcRoot) -> Result<Config> {
    let mut text = root.path.as_os_str().as_encoded_bytes().to_vec();
    if text.last() != Some(&b'/') {
        text.push(b'/');
    }
    let path = Path::new(&text).map_err(|e| {
        Error::Share(format!(
            "iceoryx2 directory {}: not usable as a root path ({e:?}); use a shorter path \
             without special characters",
            root.path.display()
        ))
    })?;
    let mut cfg = Config::default();
    cfg.global.set_root_path(&path);
    Ok(cfg)
}

/// Files and directories under `root`, counted recursively (for leak checks).
pub fn count_entries(root: &StdPath) -> usize {
    let Ok(dir) = std::fs::read_dir(root) else {
        return 0;
    };
    dir.flatten()
        .map(|e| {
            let p = e.path();
            1 + if e.file_type().is_ok_and(|t| t.is_dir()) {
                count_entries(&p)
            } else {
                0
            }
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tempdir(tag: &str) -> PathBuf {
        let p = std::env::temp_dir().join(format!("pinhole-ipc-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        p
    }

    #[test]
    fn config_moves_the_root_path() {
        let root = IpcRoot {
            path: PathBuf::from("/run/pinhole/iceoryx2"),
            source: RootSource::Packaged,
        };
        let cfg = config_for(&root).unwrap();
        assert_eq!(cfg.global.root_path().to_string(), "/run/pinhole/iceoryx2/");
        assert!(cfg
            .global
            .service_dir()
            .to_string()
            .starts_with("/run/pinhole/iceoryx2/"));
    }

    #[test]
    fn world_writable_and_foreign_directories_are_refused() {
        let p = tempdir("ww");
        std::fs::create_dir(&p).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o777)).unwrap();
        let err = check(&p, RootSource::Env, "pinhole/x/frames").unwrap_err();
        assert!(err.to_string().contains("writable by every user"), "{err}");
        // Group-readable is fine for an explicit root, not for the private per-user one.
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o2770)).unwrap();
        check(&p, RootSource::Env, "pinhole/x/frames").unwrap();
        let err = check(&p, RootSource::PerUser, "pinhole/x/frames").unwrap_err();
        assert!(err.to_string().contains("not to this user alone"), "{err}");
        std::fs::remove_dir(&p).unwrap();

        let link = tempdir("link");
        std::os::unix::fs::symlink("/", &link).unwrap();
        let err = check(&link, RootSource::Env, "x").unwrap_err();
        assert!(err.to_string().contains("not a directory"), "{err}");
        std::fs::remove_file(&link).unwrap();
    }

    #[test]
    fn entries_are_counted_recursively() {
        let p = tempdir("count");
        std::fs::create_dir_all(p.join("a/b")).unwrap();
        std::fs::write(p.join("a/f"), b"x").unwrap();
        assert_eq!(count_entries(&p), 3);
        std::fs::remove_dir_all(&p).unwrap();
    }
}
