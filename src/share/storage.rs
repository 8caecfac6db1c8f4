//! The file modes of pinhole's iceoryx2 service type, kept inside that type.
//!
//! Why not iceoryx2's `dev_permissions` feature: it is a build feature, and cargo unifies
//! features, so every program linking pinhole's library would create all of its *own* iceoryx2
//! services world-readable and -writable too. Stock iceoryx2 without it makes everything
//! owner-only, which keeps the daemon's group out. So `FileService` is built from the stock
//! file-backed building blocks wrapped in the types below, which give each file the mode of a
//! directory shared with the daemon's group once the stock code has made it, and leave every
//! other iceoryx2 service of the process as stock makes it.
//!
//! What each file gets, and why (a member of the group is "a reader"):
//! - payload segments (`.data`): 0640. Only the daemon writes frames; iceoryx2's subscribers
//!   map the publisher's segment read-only (`AccessMode::Read`), so a reader can neither alter
//!   a pixel nor truncate the segment under the daemon.
//! - static descriptions (`.service`, node details and tags, monitor context): 0440.
//! - what iceoryx2's subscribers must write: a service's port registry (`.dynamic`), the
//!   zero-copy connections that carry sample offsets back and forth (`.connection`), event
//!   state (`.event_mgmt`) and sockets (`.event`), the node monitors' lock files: 0660. A
//!   reader can disturb these (a denial of service against other readers) but not the frames.
//! - directories: `services/` 0750 (only the daemon creates services, so a reader cannot
//!   publish under any name), the root 3770 and `nodes/` 1770 (sticky so a
//!   reader cannot remove or replace anybody else's files); `ipc::prepare_root` makes them.
//!
//! Nothing is opened through a symbolic link: before the stock code opens a file another
//! process made, its path is checked with `lstat` (a regular file, or a socket for events),
//! and a mapped storage is checked afterwards to be that very file (its inode in
//! `/proc/self/maps`), so a reader who swaps a file for a link between the two is refused too.

use std::ffi::OsStr;
use std::fmt::Debug;
use std::marker::PhantomData;
use std::mem::MaybeUninit;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::{FileTypeExt, MetadataExt, PermissionsExt};
use std::path::{Path as StdPath, PathBuf};
use std::ptr::NonNull;
use std::time::Duration;

use iceoryx2::prelude::{SemanticString, ZeroCopySend};
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_memory::bump_allocator::BumpAllocator;
use iceoryx2_bb_posix::file::AccessMode;
use iceoryx2_bb_posix::file_descriptor::{FileDescriptor, FileDescriptorBased};
use iceoryx2_bb_posix::file_descriptor_set::SynchronousMultiplexing;
use iceoryx2_cal::dynamic_storage::{
    self, DynamicStorage, DynamicStorageBuilder, DynamicStorageCreateError,
    DynamicStorageOpenError, DynamicStorageOpenOrCreateError,
};
use iceoryx2_cal::event::event_state::EventState;
use iceoryx2_cal::event::trigger::unix_datagram_socket::{UnixDatagramHandle, UnixDatagramWaiter};
use iceoryx2_cal::event::trigger::{self, HandlerInterface, State, WaiterInterface};
use iceoryx2_cal::event::{
    ListenerCreateError, ListenerWaitError, NotifierNotifyError, NotifierOpenError,
};
use iceoryx2_cal::monitoring::{
    self, file_lock::FileLockMonitoring, MonitoringBuilder, MonitoringCreateCleanerError,
    MonitoringCreateMonitorError, MonitoringCreateTokenError,
};
use iceoryx2_cal::named_concept::{
    FileName, FilePath, NamedConcept, NamedConceptBuilder, NamedConceptConfiguration,
    NamedConceptDoesExistError, NamedConceptListError, NamedConceptMgmt,
    NamedConceptPathHintRemoveError, NamedConceptRemoveError, Path,
};
use iceoryx2_cal::static_storage::{
    self, StaticStorage, StaticStorageBuilder, StaticStorageCreateError, StaticStorageLocked,
    StaticStorageOpenError, StaticStorageReadError, StaticStorageUnlockError, StaticStorageView,
};

/// `NamedConceptMgmt` of a wrapper: everything is the inner concept's, whose files these are.
macro_rules! forward_mgmt {
    ([$($generics:tt)*] $ty:ty, $inner:ty, $config:ty) => {
        impl<$($generics)*> NamedConceptMgmt for $ty {
            type Configuration = $config;

            unsafe fn remove_cfg(
                name: &FileName,
                cfg: &Self::Configuration,
            ) -> Result<bool, NamedConceptRemoveError> {
                // SAFETY: forwarded; the caller upholds the stock contract.
                unsafe { <$inner>::remove_cfg(name, cfg) }
            }

            fn does_exist_cfg(
                name: &FileName,
                cfg: &Self::Configuration,
            ) -> Result<bool, NamedConceptDoesExistError> {
                <$inner>::does_exist_cfg(name, cfg)
            }

            fn list_cfg(cfg: &Self::Configuration) -> Result<Vec<FileName>, NamedConceptListError> {
                <$inner>::list_cfg(cfg)
            }

            fn remove_path_hint(value: &Path) -> Result<(), NamedConceptPathHintRemoveError> {
                <$inner>::remove_path_hint(value)
            }
        }
    };
}

/// Payload segments: the daemon writes, readers map them read-only.
pub const PAYLOAD_MODE: u32 = 0o640;
/// Files iceoryx2's subscribers must write.
pub const SHARED_MODE: u32 = 0o660;
/// Descriptions written once by their creator.
pub const STATIC_MODE: u32 = 0o440;
/// A reader's node directory (`Target::settle_reader_dir`); its group is set explicitly, so no
/// setgid bit (which a sandboxed reader under `RestrictSUIDSGID=` could not set).
const READER_NODE_DIR_MODE: u32 = 0o0770;

fn std_path(path: &FilePath) -> PathBuf {
    PathBuf::from(OsStr::from_bytes(path.as_bytes()))
}

/// What a file is allowed to be before another process's file is opened.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Kind {
    Regular,
    Socket,
}

/// `lstat` of a file about to be opened: `Ok(None)` if it is missing (the stock code reports
/// that itself), the device and inode of a file of the expected kind, `Err` for anything else
/// (a symbolic link above all).
fn inspect(path: &StdPath, kind: Kind) -> Result<Option<(u64, u64)>, ()> {
    match std::fs::symlink_metadata(path) {
        Ok(m) => {
            let t = m.file_type();
            let ok = match kind {
                Kind::Regular => t.is_file(),
                Kind::Socket => t.is_socket(),
            };
            if ok {
                Ok(Some((m.dev(), m.ino())))
            } else {
                Err(())
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        // Unreadable metadata: let the stock code fail with its own error.
        Err(_) => Ok(None),
    }
}

/// Gives a file of this process's user its final mode, and the group of its directory (what a
/// setgid directory gives: iceoryx2 makes each node's directory without the bit, and a
/// reader's primary group is not the daemon's). The file is ours in a sticky (or private)
/// directory, so nobody else can have replaced it since it was made; a symbolic link or
/// somebody else's file is left alone all the same.
fn settle(path: &StdPath, mode: u32) -> std::io::Result<()> {
    let meta = std::fs::symlink_metadata(path)?;
    if meta.file_type().is_symlink() || meta.uid() != super::ipc::euid() {
        return Ok(());
    }
    if let Some(dir) = path.parent() {
        let group = std::fs::metadata(dir)?.gid();
        if meta.gid() != group {
            std::os::unix::fs::lchown(path, None, Some(group))?;
        }
    }
    if meta.permissions().mode() & 0o7777 != mode {
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))?;
    }
    Ok(())
}

/// The device and inode of the file mapped at `addr`, from `/proc/self/maps`.
fn mapped_file(addr: usize) -> Option<(u64, u64)> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    for line in maps.lines() {
        let mut parts = line.split_whitespace();
        let (start, end) = parts.next()?.split_once('-')?;
        let (start, end) = (
            usize::from_str_radix(start, 16).ok()?,
            usize::from_str_radix(end, 16).ok()?,
        );
        if addr < start || addr >= end {
            continue;
        }
        let _perms = parts.next()?;
        let _offset = parts.next()?;
        let (major, minor) = parts.next()?.split_once(':')?;
        let inode: u64 = parts.next()?.parse().ok()?;
        let major = u32::from_str_radix(major, 16).ok()?;
        let minor = u32::from_str_radix(minor, 16).ok()?;
        return Some((libc::makedev(major, minor), inode));
    }
    None
}

/// The mode policy of one kind of dynamic storage.
pub trait Mode: Debug + Send + Sync + 'static {
    const MODE: u32;
}

/// `SHARED_MODE`.
#[derive(Debug)]
pub struct Shared;
impl Mode for Shared {
    const MODE: u32 = SHARED_MODE;
}

/// `PAYLOAD_MODE`.
#[derive(Debug)]
pub struct Payload;
impl Mode for Payload {
    const MODE: u32 = PAYLOAD_MODE;
}

type InnerDynamic<T> = dynamic_storage::file::Storage<T>;
type InnerDynamicBuilder<'b, T> = <InnerDynamic<T> as DynamicStorage<T>>::Builder<'b>;
type DynamicConfig<T> = <InnerDynamic<T> as NamedConceptMgmt>::Configuration;

/// The file behind a storage being built, for the checks around the stock code.
#[derive(Debug)]
struct Target {
    path: PathBuf,
}

impl Target {
    fn new<C: NamedConceptConfiguration>(config: &C, name: &FileName) -> Self {
        Self {
            path: std_path(&config.path_for(name)),
        }
    }

    /// Refuses what is not a regular file before the stock code opens it.
    fn inspect(&self) -> Result<Option<(u64, u64)>, ()> {
        inspect(&self.path, Kind::Regular)
    }

    /// A node's own directory, when a reader made it (its parent, `nodes/`, is the daemon's):
    /// writable for the group without the sticky bit, so that the daemon can remove what a
    /// reader that died left (iceoryx2 makes it owner-writable only). The daemon's own node
    /// directories stay group-read-only. Anything else is left alone.
    fn settle_reader_dir(&self) -> std::io::Result<()> {
        let Some(dir) = self.path.parent() else {
            return Ok(());
        };
        let Some(parent) = dir.parent() else {
            return Ok(());
        };
        let (meta, parent_meta) = (std::fs::symlink_metadata(dir)?, std::fs::metadata(parent)?);
        let me = super::ipc::euid();
        if !meta.is_dir() || meta.uid() != me || parent.file_name() != Some(OsStr::new("nodes")) {
            return Ok(());
        }
        // Every node directory gets the group of `nodes/`, the daemon's.
        if meta.gid() != parent_meta.gid() {
            std::os::unix::fs::lchown(dir, None, Some(parent_meta.gid()))?;
        }
        if parent_meta.uid() != me && meta.permissions().mode() & 0o7777 != READER_NODE_DIR_MODE {
            std::fs::set_permissions(dir, std::fs::Permissions::from_mode(READER_NODE_DIR_MODE))?;
        }
        Ok(())
    }

    /// Whether the storage mapped at `addr` is the regular file at the path now.
    fn is_mapped_at(&self, addr: usize) -> bool {
        match self.inspect() {
            Ok(Some(seen)) => mapped_file(addr) == Some(seen),
            _ => false,
        }
    }
}

/// iceoryx2's file-backed dynamic storage with mode `M::MODE`.
#[derive(Debug)]
pub struct Storage<T: Debug + Send + Sync + ZeroCopySend, M: Mode> {
    inner: InnerDynamic<T>,
    _mode: PhantomData<M>,
}

/// The builder of `Storage`.
#[derive(Debug)]
pub struct StorageBuilder<'b, T: Debug + Send + Sync + ZeroCopySend, M: Mode> {
    inner: InnerDynamicBuilder<'b, T>,
    name: FileName,
    target: Target,
    _mode: PhantomData<M>,
}

impl<T: Debug + Send + Sync + ZeroCopySend, M: Mode> StorageBuilder<'_, T, M> {
    /// The storage, once it is known to be the regular file at its path (and, if this
    /// process made it, with its final mode).
    fn accept(target: &Target, inner: InnerDynamic<T>) -> Option<Storage<T, M>> {
        if !target.is_mapped_at(inner.get() as *const T as usize) {
            // Another file than the one at the path: dropping a storage that was opened, not
            // created, removes nothing.
            return None;
        }
        if settle(&target.path, M::MODE).is_err() {
            return None;
        }
        Some(Storage {
            inner,
            _mode: PhantomData,
        })
    }
}

impl<'b, T: Debug + Send + Sync + ZeroCopySend, M: Mode> NamedConceptBuilder<Storage<T, M>>
    for StorageBuilder<'b, T, M>
{
    fn new(name: &FileName) -> Self {
        Self {
            inner: <InnerDynamicBuilder<'b, T> as NamedConceptBuilder<InnerDynamic<T>>>::new(name),
            name: *name,
            target: Target::new(&DynamicConfig::<T>::default(), name),
            _mode: PhantomData,
        }
    }

    fn config(mut self, config: &DynamicConfig<T>) -> Self {
        self.inner = self.inner.config(config);
        self.target = Target::new(config, &self.name);
        self
    }
}

impl<'b, T: Debug + Send + Sync + ZeroCopySend, M: Mode> DynamicStorageBuilder<'b, T, Storage<T, M>>
    for StorageBuilder<'b, T, M>
{
    fn has_ownership(mut self, value: bool) -> Self {
        self.inner = self.inner.has_ownership(value);
        self
    }

    /// Ignored: the mode is `M`'s, inside a directory that decides who gets in.
    fn enable_global_access(self, _value: bool) -> Self {
        self
    }

    fn supplementary_size(mut self, value: usize) -> Self {
        self.inner = self.inner.supplementary_size(value);
        self
    }

    fn timeout(mut self, value: Duration) -> Self {
        self.inner = self.inner.timeout(value);
        self
    }

    fn initializer<F: FnMut(&mut MaybeUninit<T>, &mut BumpAllocator) -> bool + 'b>(
        mut self,
        value: F,
    ) -> Self {
        self.inner = self.inner.initializer(value);
        self
    }

    fn create(self) -> Result<Storage<T, M>, DynamicStorageCreateError> {
        let storage = self.inner.create()?;
        Self::accept(&self.target, storage).ok_or(DynamicStorageCreateError::InternalError)
    }

    fn open(self, access_mode: AccessMode) -> Result<Storage<T, M>, DynamicStorageOpenError> {
        self.target
            .inspect()
            .map_err(|()| DynamicStorageOpenError::InternalError)?;
        let storage = self.inner.open(access_mode)?;
        Self::accept(&self.target, storage).ok_or(DynamicStorageOpenError::InternalError)
    }

    fn open_or_create(self) -> Result<Storage<T, M>, DynamicStorageOpenOrCreateError> {
        let refused = DynamicStorageOpenOrCreateError::DynamicStorageOpenError(
            DynamicStorageOpenError::InternalError,
        );
        if self.target.inspect().is_err() {
            return Err(refused);
        }
        let storage = self.inner.open_or_create()?;
        Self::accept(&self.target, storage).ok_or(refused)
    }
}

impl<T: Debug + Send + Sync + ZeroCopySend, M: Mode> Abandonable for Storage<T, M> {
    unsafe fn abandon_in_place(mut this: NonNull<Self>) {
        // SAFETY: the caller hands over `this` to be abandoned, as the trait requires; the
        // inner storage is abandoned in place the same way and the marker needs nothing.
        unsafe {
            let this = this.as_mut();
            InnerDynamic::<T>::abandon_in_place(NonNull::from(&mut this.inner));
        }
    }
}

impl<T: Debug + Send + Sync + ZeroCopySend, M: Mode> NamedConcept for Storage<T, M> {
    fn name(&self) -> &FileName {
        self.inner.name()
    }
}

forward_mgmt!(
    [T: Debug + Send + Sync + ZeroCopySend, M: Mode] Storage<T, M>,
    InnerDynamic<T>,
    DynamicConfig<T>
);

impl<T: Debug + Send + Sync + ZeroCopySend, M: Mode> DynamicStorage<T> for Storage<T, M> {
    type Builder<'b> = StorageBuilder<'b, T, M>;

    fn does_support_persistency() -> bool {
        InnerDynamic::<T>::does_support_persistency()
    }

    fn has_ownership(&self) -> bool {
        self.inner.has_ownership()
    }

    fn release_ownership(&self) {
        self.inner.release_ownership()
    }

    fn acquire_ownership(&self) {
        self.inner.acquire_ownership()
    }

    fn get(&self) -> &T {
        self.inner.get()
    }

    unsafe fn __internal_set_type_name_in_config(
        config: &mut Self::Configuration,
        type_name: &str,
    ) {
        // SAFETY: forwarded; the caller upholds the stock contract.
        unsafe { InnerDynamic::<T>::__internal_set_type_name_in_config(config, type_name) }
    }
}

type InnerStatic = static_storage::file::Storage;
type StaticConfig = <InnerStatic as NamedConceptMgmt>::Configuration;

/// iceoryx2's file-backed static storage with mode `STATIC_MODE`.
#[derive(Debug)]
pub struct StaticFile {
    inner: InnerStatic,
}

/// A static storage being written; `unlock` gives it its contents and mode.
#[derive(Debug)]
pub struct StaticFileLocked {
    inner: <InnerStatic as StaticStorage>::Locked,
    target: Target,
}

/// The builder of `StaticFile`.
#[derive(Debug)]
pub struct StaticFileBuilder {
    inner: <InnerStatic as StaticStorage>::Builder,
    name: FileName,
    target: Target,
}

impl NamedConceptBuilder<StaticFile> for StaticFileBuilder {
    fn new(name: &FileName) -> Self {
        Self {
            inner:
                <<InnerStatic as StaticStorage>::Builder as NamedConceptBuilder<InnerStatic>>::new(
                    name,
                ),
            name: *name,
            target: Target::new(&StaticConfig::default(), name),
        }
    }

    fn config(mut self, config: &StaticConfig) -> Self {
        self.inner = self.inner.config(config);
        self.target = Target::new(config, &self.name);
        self
    }
}

impl StaticStorageBuilder<StaticFile> for StaticFileBuilder {
    fn has_ownership(mut self, value: bool) -> Self {
        self.inner = self.inner.has_ownership(value);
        self
    }

    fn create_locked(self) -> Result<StaticFileLocked, StaticStorageCreateError> {
        let inner = self.inner.create_locked()?;
        if self.target.settle_reader_dir().is_err() {
            // Dropping the locked storage removes the file it made.
            drop(inner);
            return Err(StaticStorageCreateError::InternalError);
        }
        Ok(StaticFileLocked {
            inner,
            target: self.target,
        })
    }

    fn open(self, timeout: Duration) -> Result<StaticFile, StaticStorageOpenError> {
        // Read once into memory by the stock code, never mapped: a link is refused before.
        self.target
            .inspect()
            .map_err(|()| StaticStorageOpenError::Read)?;
        Ok(StaticFile {
            inner: self.inner.open(timeout)?,
        })
    }
}

impl Abandonable for StaticFileLocked {
    unsafe fn abandon_in_place(mut this: NonNull<Self>) {
        // SAFETY: as for `Storage`: the inner value is abandoned in place, the path dropped.
        unsafe {
            let this = this.as_mut();
            <InnerStatic as StaticStorage>::Locked::abandon_in_place(NonNull::from(
                &mut this.inner,
            ));
            std::ptr::drop_in_place(&mut this.target);
        }
    }
}

impl NamedConcept for StaticFileLocked {
    fn name(&self) -> &FileName {
        self.inner.name()
    }
}

impl StaticStorageLocked<StaticFile> for StaticFileLocked {
    fn unlock(self, contents: &[u8]) -> Result<StaticFile, StaticStorageUnlockError> {
        let inner = self.inner.unlock(contents)?;
        if settle(&self.target.path, STATIC_MODE).is_err() {
            inner.acquire_ownership();
            return Err(StaticStorageUnlockError::InternalError);
        }
        Ok(StaticFile { inner })
    }
}

impl Abandonable for StaticFile {
    unsafe fn abandon_in_place(mut this: NonNull<Self>) {
        // SAFETY: as for `Storage`.
        unsafe {
            let this = this.as_mut();
            InnerStatic::abandon_in_place(NonNull::from(&mut this.inner));
        }
    }
}

impl NamedConcept for StaticFile {
    fn name(&self) -> &FileName {
        self.inner.name()
    }
}

forward_mgmt!([] StaticFile, InnerStatic, StaticConfig);

impl StaticStorageView for StaticFile {
    fn len(&self) -> u64 {
        StaticStorageView::len(&self.inner)
    }

    fn is_empty(&self) -> bool {
        StaticStorageView::is_empty(&self.inner)
    }

    fn read(&self, content: &mut [u8]) -> Result<(), StaticStorageReadError> {
        StaticStorageView::read(&self.inner, content)
    }
}

impl StaticStorage for StaticFile {
    type Builder = StaticFileBuilder;
    type Locked = StaticFileLocked;
    type View = <InnerStatic as StaticStorage>::View;

    fn view(&self) -> &Self::View {
        self.inner.view()
    }

    fn release_ownership(&self) {
        self.inner.release_ownership()
    }

    fn acquire_ownership(&self) {
        self.inner.acquire_ownership()
    }
}

/// The listening end of an event: iceoryx2's unix-datagram socket, made writable for the
/// group, since the daemon's notifier sends to a reader's socket.
#[derive(Debug)]
pub struct Waiter<E: EventState, S: DynamicStorage<State<E, ()>>> {
    inner: UnixDatagramWaiter<E, S>,
}

/// The notifying end of an event: iceoryx2's, after checking that it sends to a socket and
/// not through a link.
#[derive(Debug)]
pub struct Handle<E: EventState, S: DynamicStorage<State<E, ()>>> {
    inner: UnixDatagramHandle<E, S>,
}

impl<E: EventState, S: DynamicStorage<State<E, ()>>> WaiterInterface<E, (), S> for Waiter<E, S> {
    const IS_FILE_DESCRIPTOR_BASED: bool =
        <UnixDatagramWaiter<E, S> as WaiterInterface<E, (), S>>::IS_FILE_DESCRIPTOR_BASED;

    unsafe fn remove(
        name: &FileName,
        config: &trigger::Configuration,
    ) -> Result<bool, NamedConceptRemoveError> {
        // SAFETY: forwarded; the caller upholds the stock contract.
        unsafe { UnixDatagramWaiter::<E, S>::remove(name, config) }
    }

    fn remove_path_hint(value: &Path) -> Result<(), NamedConceptPathHintRemoveError> {
        UnixDatagramWaiter::<E, S>::remove_path_hint(value)
    }

    fn create(
        name: &FileName,
        config: &trigger::Configuration,
        mgmt: &mut MaybeUninit<()>,
    ) -> Result<Self, ListenerCreateError> {
        let inner = UnixDatagramWaiter::<E, S>::create(name, config, mgmt)?;
        let path = std_path(&config.path_for(name));
        if settle(&path, SHARED_MODE).is_err() {
            return Err(ListenerCreateError::InternalFailure);
        }
        Ok(Self { inner })
    }

    fn try_wait(&self) -> Result<(), ListenerWaitError> {
        self.inner.try_wait()
    }

    fn timed_wait(&self, timeout: Duration) -> Result<(), ListenerWaitError> {
        self.inner.timed_wait(timeout)
    }

    fn blocking_wait(&self) -> Result<(), ListenerWaitError> {
        self.inner.blocking_wait()
    }

    fn empty_buffer(&self) -> Result<(), ListenerWaitError> {
        self.inner.empty_buffer()
    }
}

impl<E: EventState, S: DynamicStorage<State<E, ()>>> HandlerInterface<E, (), S> for Handle<E, S> {
    fn open(
        name: &FileName,
        config: &trigger::Configuration,
        mgmt: &(),
    ) -> Result<Self, NotifierOpenError> {
        let path = std_path(&config.path_for(name));
        if inspect(&path, Kind::Socket).is_err() {
            return Err(NotifierOpenError::InternalFailure);
        }
        Ok(Self {
            inner: UnixDatagramHandle::<E, S>::open(name, config, mgmt)?,
        })
    }

    fn notify(&self) -> Result<(), NotifierNotifyError> {
        self.inner.notify()
    }
}

impl<E: EventState, S: DynamicStorage<State<E, ()>>> FileDescriptorBased for Waiter<E, S> {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.inner.file_descriptor()
    }
}
impl<E: EventState, S: DynamicStorage<State<E, ()>>> SynchronousMultiplexing for Waiter<E, S> {}

impl<E: EventState, S: DynamicStorage<State<E, ()>>> FileDescriptorBased for Handle<E, S> {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.inner.file_descriptor()
    }
}
impl<E: EventState, S: DynamicStorage<State<E, ()>>> SynchronousMultiplexing for Handle<E, S> {}

impl<E: EventState, S: DynamicStorage<State<E, ()>>> Abandonable for Waiter<E, S> {
    unsafe fn abandon_in_place(mut this: NonNull<Self>) {
        // SAFETY: as for `Storage`.
        unsafe {
            let this = this.as_mut();
            UnixDatagramWaiter::<E, S>::abandon_in_place(NonNull::from(&mut this.inner));
        }
    }
}

impl<E: EventState, S: DynamicStorage<State<E, ()>>> Abandonable for Handle<E, S> {
    unsafe fn abandon_in_place(mut this: NonNull<Self>) {
        // SAFETY: as for `Storage`.
        unsafe {
            let this = this.as_mut();
            UnixDatagramHandle::<E, S>::abandon_in_place(NonNull::from(&mut this.inner));
        }
    }
}

type MonitorConfig = <FileLockMonitoring as NamedConceptMgmt>::Configuration;

/// iceoryx2's node monitoring by file locks, with the lock files writable and the context
/// readable for the group: another process tells whether a node lives by opening its lock
/// files for writing and asking for the lock (it never writes them).
#[derive(Debug)]
pub struct Monitoring;

/// The builder of `Monitoring`'s tokens, monitors and cleaners.
#[derive(Debug)]
pub struct MonitoringBuilderImpl {
    inner: <FileLockMonitoring as monitoring::Monitoring>::Builder,
    name: FileName,
    target: Target,
}

impl NamedConceptBuilder<Monitoring> for MonitoringBuilderImpl {
    fn new(name: &FileName) -> Self {
        Self {
            inner:
                <<FileLockMonitoring as monitoring::Monitoring>::Builder as NamedConceptBuilder<
                    FileLockMonitoring,
                >>::new(name),
            name: *name,
            target: Target::new(&MonitorConfig::default(), name),
        }
    }

    fn config(mut self, config: &MonitorConfig) -> Self {
        self.inner = self.inner.config(config);
        self.target = Target::new(config, &self.name);
        self
    }
}

impl MonitoringBuilder<Monitoring> for MonitoringBuilderImpl {
    fn token(
        self,
    ) -> Result<<Monitoring as monitoring::Monitoring>::Token, MonitoringCreateTokenError> {
        let token = self.inner.token()?;
        // The state file, and beside it the owner lock and the context (the suffixes of
        // iceoryx2's process guard).
        let with = |suffix: &str, mode: u32| {
            let mut p = self.target.path.clone().into_os_string();
            p.push(suffix);
            settle(StdPath::new(&p), mode)
        };
        if with("", SHARED_MODE).is_err()
            || with("_owner_lock", SHARED_MODE).is_err()
            || with("_context", STATIC_MODE).is_err()
        {
            return Err(MonitoringCreateTokenError::InternalError);
        }
        Ok(token)
    }

    fn monitor(
        self,
    ) -> Result<<Monitoring as monitoring::Monitoring>::Monitor, MonitoringCreateMonitorError> {
        self.inner.monitor()
    }

    fn cleaner(
        self,
    ) -> Result<<Monitoring as monitoring::Monitoring>::Cleaner, MonitoringCreateCleanerError> {
        self.inner.cleaner()
    }
}

forward_mgmt!([] Monitoring, FileLockMonitoring, MonitorConfig);

impl monitoring::Monitoring for Monitoring {
    type Token = <FileLockMonitoring as monitoring::Monitoring>::Token;
    type Monitor = <FileLockMonitoring as monitoring::Monitoring>::Monitor;
    type Cleaner = <FileLockMonitoring as monitoring::Monitoring>::Cleaner;
    type Builder = MonitoringBuilderImpl;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tempdir(tag: &str) -> PathBuf {
        let p = std::env::temp_dir().join(format!("pinhole-storage-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir(&p).unwrap();
        p
    }

    fn hint(dir: &StdPath) -> Path {
        let mut text = dir.as_os_str().as_bytes().to_vec();
        text.push(b'/');
        Path::new(&text).unwrap()
    }

    fn mode(p: &StdPath) -> u32 {
        std::fs::symlink_metadata(p).unwrap().permissions().mode() & 0o7777
    }

    fn create<M: Mode>(dir: &StdPath, name: &str) -> (Storage<u64, M>, PathBuf) {
        let cfg = DynamicConfig::<u64>::default().path_hint(&hint(dir));
        let name = FileName::new(name.as_bytes()).unwrap();
        let path = std_path(&cfg.path_for(&name));
        let s = <StorageBuilder<'_, u64, M> as NamedConceptBuilder<Storage<u64, M>>>::new(&name)
            .config(&cfg)
            .initializer(|v, _| {
                v.write(7);
                true
            })
            .create()
            .unwrap();
        (s, path)
    }

    fn open<M: Mode>(
        dir: &StdPath,
        name: &str,
    ) -> Result<Storage<u64, M>, DynamicStorageOpenError> {
        let cfg = DynamicConfig::<u64>::default().path_hint(&hint(dir));
        let name = FileName::new(name.as_bytes()).unwrap();
        <StorageBuilder<'_, u64, M> as NamedConceptBuilder<Storage<u64, M>>>::new(&name)
            .config(&cfg)
            .open(AccessMode::Read)
    }

    #[test]
    fn each_kind_of_storage_gets_its_mode() {
        let dir = tempdir("modes");
        let (payload, p) = create::<Payload>(&dir, "payload");
        assert_eq!(mode(&p), PAYLOAD_MODE);
        let (shared, q) = create::<Shared>(&dir, "shared");
        assert_eq!(mode(&q), SHARED_MODE);
        assert_eq!(*open::<Payload>(&dir, "payload").unwrap().get(), 7);
        drop((payload, shared));

        let cfg = StaticConfig::default().path_hint(&hint(&dir));
        let name = FileName::new(b"description").unwrap();
        let file = <StaticFileBuilder as NamedConceptBuilder<StaticFile>>::new(&name)
            .config(&cfg)
            .create(b"hello")
            .unwrap();
        assert_eq!(mode(&std_path(&cfg.path_for(&name))), STATIC_MODE);
        drop(file);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_link_is_never_opened() {
        let dir = tempdir("link");
        let (victim, path) = create::<Shared>(&dir, "victim");
        // A link named like a storage another process is about to open, pointing at a real
        // one: refused, although the target is a valid storage.
        let cfg = DynamicConfig::<u64>::default().path_hint(&hint(&dir));
        let planted = std_path(&cfg.path_for(&FileName::new(b"planted").unwrap()));
        std::os::unix::fs::symlink(&path, &planted).unwrap();
        assert_eq!(
            open::<Shared>(&dir, "planted").err(),
            Some(DynamicStorageOpenError::InternalError)
        );
        assert_eq!(*open::<Shared>(&dir, "victim").unwrap().get(), 7);

        // A storage whose path is swapped for another file after it was mapped is refused by
        // the mapping check.
        let other = std_path(&cfg.path_for(&FileName::new(b"other").unwrap()));
        std::fs::copy(&path, &other).unwrap();
        let target = Target { path: path.clone() };
        let opened = open::<Shared>(&dir, "victim").unwrap();
        assert!(target.is_mapped_at(opened.get() as *const u64 as usize));
        std::fs::rename(&other, &path).unwrap();
        assert!(!target.is_mapped_at(opened.get() as *const u64 as usize));
        drop((opened, victim));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn only_sockets_are_notified() {
        let dir = tempdir("socket");
        let file = dir.join("not-a-socket");
        std::fs::write(&file, b"x").unwrap();
        assert!(inspect(&file, Kind::Socket).is_err());
        let link = dir.join("link");
        std::os::unix::fs::symlink(&file, &link).unwrap();
        assert!(inspect(&link, Kind::Regular).is_err());
        assert_eq!(inspect(&dir.join("missing"), Kind::Regular), Ok(None));
        let sock = dir.join("sock");
        let _listener = std::os::unix::net::UnixDatagram::bind(&sock).unwrap();
        assert!(matches!(inspect(&sock, Kind::Socket), Ok(Some(_))));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
