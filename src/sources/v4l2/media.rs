//! The media-controller and sub-device ioctls: `MEDIA_IOC_DEVICE_INFO`, `MEDIA_IOC_G_TOPOLOGY`
//! and `MEDIA_IOC_SETUP_LINK` on `/dev/mediaN`; `VIDIOC_SUBDEV_ENUM_MBUS_CODE`,
//! `ENUM_FRAME_SIZE`, `G_FMT` and `S_FMT` on `/dev/v4l-subdevN`.
//!
//! The `v4l` crate's bindings are generated from `videodev2.h` alone, so these structures are
//! declared here, field for field from `linux/media.h` and `linux/v4l2-subdev.h` (a stable
//! kernel ABI); each one's size is checked at compile time against the kernel's, and the
//! request codes are built the way `_IOWR` builds them (asm-generic layout, which x86-64 and
//! arm64 share).

use std::fs::{File, OpenOptions};
use std::io;
use std::mem;
use std::os::fd::AsRawFd;
use std::os::unix::fs::{FileTypeExt, MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

use super::ioctl::{text, zeroed, Plain};
use crate::sources::mc::{Entity, Interface, Link, Pad, Topology};

const fn iowr(kind: u8, nr: u8, size: usize) -> u64 {
    // dir (read|write = 3) << 30 | size << 16 | type << 8 | nr
    (3u64 << 30) | ((size as u64) << 16) | ((kind as u64) << 8) | nr as u64
}

#[repr(C)]
struct MediaDeviceInfo {
    driver: [u8; 16],
    model: [u8; 32],
    serial: [u8; 40],
    bus_info: [u8; 32],
    media_version: u32,
    hw_revision: u32,
    driver_version: u32,
    reserved: [u32; 31],
}

#[repr(C, packed)]
#[derive(Clone, Copy)]
struct V2Entity {
    id: u32,
    name: [u8; 64],
    function: u32,
    flags: u32,
    reserved: [u32; 5],
}

#[repr(C, packed)]
#[derive(Clone, Copy)]
struct V2Interface {
    id: u32,
    intf_type: u32,
    flags: u32,
    reserved: [u32; 9],
    // union { struct media_v2_intf_devnode { major, minor }; __u32 raw[16]; }
    raw: [u32; 16],
}

#[repr(C, packed)]
#[derive(Clone, Copy)]
struct V2Pad {
    id: u32,
    entity_id: u32,
    flags: u32,
    index: u32,
    reserved: [u32; 4],
}

#[repr(C, packed)]
#[derive(Clone, Copy)]
struct V2Link {
    id: u32,
    source_id: u32,
    sink_id: u32,
    flags: u32,
    reserved: [u32; 6],
}

#[repr(C, packed)]
struct V2Topology {
    topology_version: u64,
    num_entities: u32,
    reserved1: u32,
    ptr_entities: u64,
    num_interfaces: u32,
    reserved2: u32,
    ptr_interfaces: u64,
    num_pads: u32,
    reserved3: u32,
    ptr_pads: u64,
    num_links: u32,
    reserved4: u32,
    ptr_links: u64,
}

#[repr(C)]
#[derive(Clone, Copy)]
struct PadDesc {
    entity: u32,
    index: u16,
    flags: u32,
    reserved: [u32; 2],
}

#[repr(C)]
struct LinkDesc {
    source: PadDesc,
    sink: PadDesc,
    flags: u32,
    reserved: [u32; 2],
}

/// `struct v4l2_mbus_framefmt`.
#[repr(C)]
#[derive(Clone, Copy)]
struct MbusFramefmt {
    width: u32,
    height: u32,
    code: u32,
    field: u32,
    colorspace: u32,
    ycbcr_enc: u16,
    quantization: u16,
    xfer_func: u16,
    flags: u16,
    reserved: [u16; 10],
}

#[repr(C)]
struct SubdevFormat {
    which: u32,
    pad: u32,
    format: MbusFramefmt,
    // `stream` since 6.3, reserved before: zero either way means stream 0.
    reserved: [u32; 8],
}

#[repr(C)]
struct SubdevMbusCodeEnum {
    pad: u32,
    index: u32,
    code: u32,
    which: u32,
    flags: u32,
    reserved: [u32; 7],
}

#[repr(C)]
struct SubdevFrameSizeEnum {
    index: u32,
    pad: u32,
    code: u32,
    min_width: u32,
    max_width: u32,
    min_height: u32,
    max_height: u32,
    which: u32,
    reserved: [u32; 8],
}

// The kernel's sizes (linux/media.h, linux/v4l2-subdev.h); a mismatch would corrupt memory.
const _: () = assert!(mem::size_of::<MediaDeviceInfo>() == 256);
const _: () = assert!(mem::size_of::<V2Entity>() == 96);
const _: () = assert!(mem::size_of::<V2Interface>() == 112);
const _: () = assert!(mem::size_of::<V2Pad>() == 32);
const _: () = assert!(mem::size_of::<V2Link>() == 40);
const _: () = assert!(mem::size_of::<V2Topology>() == 72);
const _: () = assert!(mem::size_of::<LinkDesc>() == 52);
const _: () = assert!(mem::size_of::<MbusFramefmt>() == 48);
const _: () = assert!(mem::size_of::<SubdevFormat>() == 88);
const _: () = assert!(mem::size_of::<SubdevMbusCodeEnum>() == 48);
const _: () = assert!(mem::size_of::<SubdevFrameSizeEnum>() == 64);

// SAFETY: each of these is integers and integer arrays only (the topology's array pointers
// are u64 addresses, not references): all-zero bytes are a valid value.
unsafe impl Plain for MediaDeviceInfo {}
// SAFETY: as above.
unsafe impl Plain for V2Entity {}
// SAFETY: as above.
unsafe impl Plain for V2Interface {}
// SAFETY: as above.
unsafe impl Plain for V2Pad {}
// SAFETY: as above.
unsafe impl Plain for V2Link {}
// SAFETY: as above.
unsafe impl Plain for V2Topology {}
// SAFETY: as above.
unsafe impl Plain for SubdevFormat {}
// SAFETY: as above.
unsafe impl Plain for SubdevMbusCodeEnum {}
// SAFETY: as above.
unsafe impl Plain for SubdevFrameSizeEnum {}

const MEDIA_IOC_DEVICE_INFO: u64 = iowr(b'|', 0x00, mem::size_of::<MediaDeviceInfo>());
const MEDIA_IOC_SETUP_LINK: u64 = iowr(b'|', 0x03, mem::size_of::<LinkDesc>());
const MEDIA_IOC_G_TOPOLOGY: u64 = iowr(b'|', 0x04, mem::size_of::<V2Topology>());
const SUBDEV_ENUM_MBUS_CODE: u64 = iowr(b'V', 2, mem::size_of::<SubdevMbusCodeEnum>());
const SUBDEV_G_FMT: u64 = iowr(b'V', 4, mem::size_of::<SubdevFormat>());
const SUBDEV_S_FMT: u64 = iowr(b'V', 5, mem::size_of::<SubdevFormat>());
const SUBDEV_ENUM_FRAME_SIZE: u64 = iowr(b'V', 74, mem::size_of::<SubdevFrameSizeEnum>());

/// `V4L2_SUBDEV_FORMAT_ACTIVE`: the format the hardware uses (not a TRY probe).
const ACTIVE: u32 = 1;

/// # Safety
/// `arg` must be the structure the request code names, and live for the call.
unsafe fn call<T>(fd: i32, request: u64, arg: &mut T) -> io::Result<()> {
    loop {
        // SAFETY: the caller gives the request's own structure; the kernel reads and writes
        // no more than its size, which the request code carries.
        let r = unsafe { libc::ioctl(fd, request as _, arg as *mut T) };
        if r == 0 {
            return Ok(());
        }
        let e = io::Error::last_os_error();
        if e.kind() != io::ErrorKind::Interrupted {
            return Err(e);
        }
    }
}

/// Opens a media or sub-device node read-write, refusing anything that is not a character
/// device (a path in a config could name a file or a symlink planted elsewhere).
pub fn open_node(path: &Path) -> io::Result<File> {
    let f = OpenOptions::new()
        .read(true)
        .write(true)
        .custom_flags(libc::O_CLOEXEC | libc::O_NONBLOCK)
        .open(path)?;
    if !f.metadata()?.file_type().is_char_device() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "not a character device",
        ));
    }
    Ok(f)
}

/// What `MEDIA_IOC_DEVICE_INFO` says.
#[derive(Clone, Debug)]
pub struct MediaInfo {
    pub driver: String,
    pub model: String,
    pub bus_info: String,
}

pub fn device_info(fd: i32) -> io::Result<MediaInfo> {
    let mut i: MediaDeviceInfo = zeroed();
    // SAFETY: the request's own structure.
    unsafe { call(fd, MEDIA_IOC_DEVICE_INFO, &mut i)? };
    Ok(MediaInfo {
        driver: text(&i.driver),
        model: text(&i.model),
        bus_info: text(&i.bus_info),
    })
}

/// Most objects of one kind read from a graph: a real SoC graph has tens; a driver claiming
/// more is not believed (the arrays are allocated from its numbers).
const MAX_OBJECTS: u32 = 4096;

/// The whole graph. The kernel fills the arrays in a second call once the first said how
/// many objects there are; a graph that changed in between (hot-plug) is read again.
pub fn topology(fd: i32) -> io::Result<Topology> {
    for _ in 0..4 {
        // Null pointers with zero counts ask for the counts only.
        let mut t: V2Topology = zeroed();
        // SAFETY: the request's own structure.
        unsafe { call(fd, MEDIA_IOC_G_TOPOLOGY, &mut t)? };
        let (ne, ni, np, nl) = (t.num_entities, t.num_interfaces, t.num_pads, t.num_links);
        if [ne, ni, np, nl].iter().any(|&n| n > MAX_OBJECTS) {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                "the media graph claims more than 4096 objects of one kind",
            ));
        }
        let version = t.topology_version;
        let mut ents: Vec<V2Entity> = vec![zeroed(); ne as usize];
        let mut intfs: Vec<V2Interface> = vec![zeroed(); ni as usize];
        let mut pads: Vec<V2Pad> = vec![zeroed(); np as usize];
        let mut links: Vec<V2Link> = vec![zeroed(); nl as usize];
        t.ptr_entities = ents.as_mut_ptr() as u64;
        t.ptr_interfaces = intfs.as_mut_ptr() as u64;
        t.ptr_pads = pads.as_mut_ptr() as u64;
        t.ptr_links = links.as_mut_ptr() as u64;
        // SAFETY: each pointer is an array of as many elements of the kernel's layout as
        // the count beside it says, alive until the call returns.
        match unsafe { call(fd, MEDIA_IOC_G_TOPOLOGY, &mut t) } {
            // ENOSPC: the graph grew since the count; read it again.
            Err(e) if e.raw_os_error() == Some(libc::ENOSPC) => continue,
            Err(e) => return Err(e),
            Ok(()) => {}
        }
        if t.topology_version != version {
            continue;
        }
        let n = |k: u32, have: usize| (k as usize).min(have);
        return Ok(Topology {
            version,
            entities: ents[..n(t.num_entities, ents.len())]
                .iter()
                .map(|e| Entity {
                    id: e.id,
                    name: text(&{ e.name }),
                    function: e.function,
                    flags: e.flags,
                })
                .collect(),
            interfaces: intfs[..n(t.num_interfaces, intfs.len())]
                .iter()
                .map(|i| {
                    let raw = i.raw;
                    Interface {
                        id: i.id,
                        kind: i.intf_type,
                        major: raw[0],
                        minor: raw[1],
                    }
                })
                .collect(),
            pads: pads[..n(t.num_pads, pads.len())]
                .iter()
                .map(|p| Pad {
                    id: p.id,
                    entity: p.entity_id,
                    index: p.index,
                    flags: p.flags,
                })
                .collect(),
            links: links[..n(t.num_links, links.len())]
                .iter()
                .map(|l| Link {
                    id: l.id,
                    source: l.source_id,
                    sink: l.sink_id,
                    flags: l.flags,
                })
                .collect(),
        });
    }
    Err(io::Error::other(
        "the media graph kept changing while it was read",
    ))
}

/// Enables or disables the data link between two pads (entity id, pad index each).
pub fn setup_link(fd: i32, source: (u32, u32), sink: (u32, u32), enable: bool) -> io::Result<()> {
    let pad = |(entity, index): (u32, u32)| PadDesc {
        entity,
        index: index as u16,
        flags: 0,
        reserved: [0; 2],
    };
    let mut l = LinkDesc {
        source: pad(source),
        sink: pad(sink),
        flags: u32::from(enable),
        reserved: [0; 2],
    };
    // SAFETY: the request's own structure.
    unsafe { call(fd, MEDIA_IOC_SETUP_LINK, &mut l) }
}

/// A pad's format: bus code and frame size (what `VIDIOC_SUBDEV_G_FMT` reports).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PadFormat {
    pub code: u32,
    pub width: u32,
    pub height: u32,
}

pub fn get_pad_format(fd: i32, pad: u32) -> io::Result<PadFormat> {
    let mut f: SubdevFormat = zeroed();
    f.which = ACTIVE;
    f.pad = pad;
    // SAFETY: the request's own structure.
    unsafe { call(fd, SUBDEV_G_FMT, &mut f)? };
    Ok(PadFormat {
        code: f.format.code,
        width: f.format.width,
        height: f.format.height,
    })
}

/// Sets a pad's format; the driver may adjust it, and what it settled on is returned. The
/// other fields (field order, colour space) are taken from the pad's current format so a
/// driver that checks them sees what it reported.
pub fn set_pad_format(fd: i32, pad: u32, want: PadFormat) -> io::Result<PadFormat> {
    let mut f: SubdevFormat = zeroed();
    f.which = ACTIVE;
    f.pad = pad;
    // SAFETY: the request's own structure.
    unsafe { call(fd, SUBDEV_G_FMT, &mut f)? };
    f.format.code = want.code;
    f.format.width = want.width;
    f.format.height = want.height;
    // SAFETY: the request's own structure.
    unsafe { call(fd, SUBDEV_S_FMT, &mut f)? };
    Ok(PadFormat {
        code: f.format.code,
        width: f.format.width,
        height: f.format.height,
    })
}

/// Longest list read from an enumeration (a driver that never says "no more" is cut off).
const MAX_ENUM: u32 = 256;

/// The bus codes a pad can send.
pub fn enum_codes(fd: i32, pad: u32) -> io::Result<Vec<u32>> {
    let mut out = Vec::new();
    for index in 0..MAX_ENUM {
        let mut e: SubdevMbusCodeEnum = zeroed();
        e.pad = pad;
        e.index = index;
        e.which = ACTIVE;
        // SAFETY: the request's own structure.
        match unsafe { call(fd, SUBDEV_ENUM_MBUS_CODE, &mut e) } {
            Ok(()) => out.push(e.code),
            Err(err) if err.raw_os_error() == Some(libc::EINVAL) => break,
            Err(err) => return Err(err),
        }
    }
    Ok(out)
}

/// A frame size range a pad offers for one code (min == max for a fixed mode).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SizeRange {
    pub min: (u32, u32),
    pub max: (u32, u32),
}

pub fn enum_sizes(fd: i32, pad: u32, code: u32) -> io::Result<Vec<SizeRange>> {
    let mut out = Vec::new();
    for index in 0..MAX_ENUM {
        let mut e: SubdevFrameSizeEnum = zeroed();
        e.index = index;
        e.pad = pad;
        e.code = code;
        e.which = ACTIVE;
        // SAFETY: the request's own structure.
        match unsafe { call(fd, SUBDEV_ENUM_FRAME_SIZE, &mut e) } {
            Ok(()) => out.push(SizeRange {
                min: (e.min_width, e.min_height),
                max: (e.max_width, e.max_height),
            }),
            Err(err) if err.raw_os_error() == Some(libc::EINVAL) => break,
            Err(err) => return Err(err),
        }
    }
    Ok(out)
}

/// The pixel formats a capture node can write from bus code `code` (`VIDIOC_ENUM_FMT` with
/// `mbus_code` set, which nodes with `V4L2_CAP_IO_MC` honour). `None` when the driver ignores
/// the filter (it then lists the same formats as without it).
pub fn pixel_formats_from_code(fd: i32, buf_type: u32, code: u32) -> io::Result<Option<Vec<u32>>> {
    let list = |code: u32| -> io::Result<Vec<u32>> {
        let mut out = Vec::new();
        for index in 0..MAX_ENUM {
            let mut d: v4l::v4l_sys::v4l2_fmtdesc = zeroed();
            d.index = index;
            d.type_ = buf_type;
            d.mbus_code = code;
            // The bindings' request type is `c_ulong`, 32 bits on 32-bit ARM.
            #[allow(clippy::unnecessary_cast)]
            let request = v4l::v4l2::vidioc::VIDIOC_ENUM_FMT as u64;
            // SAFETY: the request's own structure.
            match unsafe { call(fd, request, &mut d) } {
                Ok(()) => out.push(d.pixelformat),
                Err(e) if e.raw_os_error() == Some(libc::EINVAL) => break,
                Err(e) => return Err(e),
            }
        }
        Ok(out)
    };
    let filtered = list(code)?;
    let all = list(0)?;
    Ok((filtered != all || all.len() <= 1).then_some(filtered))
}

/// `/dev/media*`, in numeric order.
pub fn media_nodes() -> Vec<PathBuf> {
    super::device::dev_nodes("media")
}

/// A char device's (major, minor).
pub fn devnum(f: &File) -> io::Result<(u32, u32)> {
    let rdev = f.metadata()?.rdev();
    Ok((libc::major(rdev) as u32, libc::minor(rdev) as u32))
}

/// The `/dev` path of char device (major, minor), from sysfs's `DEVNAME`.
pub fn devnode_path(major: u32, minor: u32) -> Option<PathBuf> {
    let uevent = std::fs::read_to_string(format!("/sys/dev/char/{major}:{minor}/uevent")).ok()?;
    let name = uevent.lines().find_map(|l| l.strip_prefix("DEVNAME="))?;
    Some(Path::new("/dev").join(name))
}

/// The media device holding the entity behind `video` (an open capture node), with its
/// graph, or `None` when no media device lists it.
pub fn media_of(video: &File) -> io::Result<Option<(PathBuf, File, Topology)>> {
    let (major, minor) = devnum(video)?;
    for path in media_nodes() {
        let Ok(f) = open_node(&path) else { continue };
        let Ok(t) = topology(f.as_raw_fd()) else {
            continue;
        };
        if t.entity_of_devnode(major, minor).is_some() {
            return Ok(Some((path, f, t)));
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn request_codes_are_the_kernels() {
        // The values the kernel headers give on x86-64 and arm64.
        assert_eq!(MEDIA_IOC_DEVICE_INFO, 0xc100_7c00);
        assert_eq!(MEDIA_IOC_SETUP_LINK, 0xc034_7c03);
        assert_eq!(MEDIA_IOC_G_TOPOLOGY, 0xc048_7c04);
        assert_eq!(SUBDEV_G_FMT, 0xc058_5604);
        assert_eq!(SUBDEV_S_FMT, 0xc058_5605);
        assert_eq!(SUBDEV_ENUM_MBUS_CODE, 0xc030_5602);
        assert_eq!(SUBDEV_ENUM_FRAME_SIZE, 0xc040_564a);
    }
}
