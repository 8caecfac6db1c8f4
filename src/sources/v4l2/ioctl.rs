//! Typed V4L2 calls on the `v4l` crate's bindings and ioctl entry point. The crate's own
//! high-level types cover single-planar capture only, and some of them panic on what a driver
//! may legally report (an unknown control type, a non-UTF-8 name) or when a stream stops with
//! an error; these wrappers cover multi-planar nodes as well and turn every driver answer into
//! a value or an `io::Error`.

use std::ffi::c_void;
use std::io;
use std::mem;
use std::os::raw::c_int;

use v4l::v4l2::{self, vidioc};
use v4l::v4l_sys::*;

pub const CAPTURE: u32 = v4l2_buf_type_V4L2_BUF_TYPE_VIDEO_CAPTURE;
pub const CAPTURE_MPLANE: u32 = v4l2_buf_type_V4L2_BUF_TYPE_VIDEO_CAPTURE_MPLANE;
pub const MEMORY_MMAP: u32 = v4l2_memory_V4L2_MEMORY_MMAP;
/// Most planes a buffer can have (VIDEO_MAX_PLANES).
pub const MAX_PLANES: usize = 8;

/// Plain C data of the V4L2 ABI for which all-zero bytes are a valid value (integers, arrays of
/// them, unions of them, raw pointers, which may be null): what the kernel's own callers
/// memset to 0 before filling in the fields they set.
///
/// # Safety
/// Only for types for which every field is valid as zero bytes.
pub(super) unsafe trait Plain {}

// SAFETY: each of these bindgen structs is integers, integer arrays, unions of those and raw
// pointers; zero is a valid value of every field (a null pointer included).
unsafe impl Plain for v4l2_capability {}
// SAFETY: as above.
unsafe impl Plain for v4l2_fmtdesc {}
// SAFETY: as above.
unsafe impl Plain for v4l2_frmsizeenum {}
// SAFETY: as above.
unsafe impl Plain for v4l2_frmivalenum {}
// SAFETY: as above.
unsafe impl Plain for v4l2_format {}
// SAFETY: as above.
unsafe impl Plain for v4l2_streamparm {}
// SAFETY: as above.
unsafe impl Plain for v4l2_requestbuffers {}
// SAFETY: as above (`m` holds a raw plane pointer: null when zero).
unsafe impl Plain for v4l2_buffer {}
// SAFETY: as above.
unsafe impl Plain for v4l2_plane {}
// SAFETY: as above.
unsafe impl Plain for v4l2_query_ext_ctrl {}
// SAFETY: as above.
unsafe impl Plain for v4l2_querymenu {}
// SAFETY: as above (its union may hold a pointer: null when zero).
unsafe impl Plain for v4l2_ext_control {}
// SAFETY: as above (`controls` is a raw pointer: null when zero).
unsafe impl Plain for v4l2_ext_controls {}
// SAFETY: an array of zero-valid elements is zero-valid.
unsafe impl<T: Plain, const N: usize> Plain for [T; N] {}

/// An all-zero V4L2 argument, to fill in before the ioctl.
pub(super) fn zeroed<T: Plain>() -> T {
    // SAFETY: `T: Plain` promises all-zero bytes are a valid `T`.
    unsafe { mem::zeroed() }
}

/// # Safety
/// `arg` must be the argument type the request code names, and every pointer inside it must
/// point at memory of the size it says that lives through the call.
unsafe fn call<T>(fd: c_int, request: vidioc::_IOC_TYPE, arg: &mut T) -> io::Result<()> {
    loop {
        // The v4l crate's ioctl is a safe fn over a raw pointer; what makes passing this one
        // sound is the caller's promise above.
        match v4l2::ioctl(fd, request, arg as *mut T as *mut c_void) {
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            other => return other,
        }
    }
}

pub(super) fn text(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).trim().to_string()
}

fn c_text(chars: &[std::os::raw::c_char]) -> String {
    let bytes: Vec<u8> = chars.iter().map(|&c| c as u8).collect();
    text(&bytes)
}

/// VIDIOC_QUERYCAP, with the node's own capabilities.
#[derive(Clone, Debug)]
pub struct Caps {
    pub driver: String,
    pub card: String,
    pub bus_info: String,
    /// The node's capabilities (`device_caps` when the driver reports them).
    pub caps: u32,
}

impl Caps {
    pub fn is_capture(&self) -> bool {
        self.caps & (V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_VIDEO_CAPTURE_MPLANE) != 0
    }
    pub fn multiplanar(&self) -> bool {
        self.caps & V4L2_CAP_VIDEO_CAPTURE == 0 && self.caps & V4L2_CAP_VIDEO_CAPTURE_MPLANE != 0
    }
    pub fn streaming(&self) -> bool {
        self.caps & V4L2_CAP_STREAMING != 0
    }
    pub fn buf_type(&self) -> u32 {
        if self.multiplanar() {
            CAPTURE_MPLANE
        } else {
            CAPTURE
        }
    }
}

pub fn querycap(fd: c_int) -> io::Result<Caps> {
    // SAFETY: zeroed plain-data struct of the request's type.
    let mut c: v4l2_capability = zeroed();
    // SAFETY: `c` is the `v4l2_capability` VIDIOC_QUERYCAP takes, with no pointers in it.
    unsafe { call(fd, vidioc::VIDIOC_QUERYCAP, &mut c)? };
    let caps = if c.capabilities & V4L2_CAP_DEVICE_CAPS != 0 {
        c.device_caps
    } else {
        c.capabilities
    };
    Ok(Caps {
        driver: text(&c.driver),
        card: text(&c.card),
        bus_info: text(&c.bus_info),
        caps,
    })
}

/// One entry of VIDIOC_ENUM_FMT.
#[derive(Clone, Debug)]
pub struct FormatDesc {
    pub fourcc: u32,
    pub description: String,
    pub compressed: bool,
}

pub fn enum_formats(fd: c_int, buf_type: u32) -> io::Result<Vec<FormatDesc>> {
    let mut out = Vec::new();
    for index in 0..256 {
        let mut d: v4l2_fmtdesc = zeroed();
        d.index = index;
        d.type_ = buf_type;
        // SAFETY: `d` is the `v4l2_fmtdesc` VIDIOC_ENUM_FMT takes, with no pointers in it.
        match unsafe { call(fd, vidioc::VIDIOC_ENUM_FMT, &mut d) } {
            Ok(()) => out.push(FormatDesc {
                fourcc: d.pixelformat,
                description: text(&d.description),
                compressed: d.flags & V4L2_FMT_FLAG_COMPRESSED != 0,
            }),
            Err(e) if e.raw_os_error() == Some(libc::EINVAL) => break,
            Err(e) => return Err(e),
        }
    }
    Ok(out)
}

/// Frame sizes of a format (VIDIOC_ENUM_FRAMESIZES).
#[derive(Clone, Debug, PartialEq)]
pub enum FrameSizes {
    Discrete(Vec<(u32, u32)>),
    /// min, max, step of width and height.
    Stepwise {
        width: (u32, u32, u32),
        height: (u32, u32, u32),
    },
}

pub fn enum_frame_sizes(fd: c_int, fourcc: u32) -> io::Result<FrameSizes> {
    let mut discrete = Vec::new();
    for index in 0..1024 {
        let mut s: v4l2_frmsizeenum = zeroed();
        s.index = index;
        s.pixel_format = fourcc;
        // SAFETY: `s` is the `v4l2_frmsizeenum` VIDIOC_ENUM_FRAMESIZES takes, with no pointers in it.
        match unsafe { call(fd, vidioc::VIDIOC_ENUM_FRAMESIZES, &mut s) } {
            Ok(()) => {}
            Err(e) if e.raw_os_error() == Some(libc::EINVAL) => break,
            Err(e) => return Err(e),
        }
        // SAFETY: the union member read is the one `type_` names.
        unsafe {
            if s.type_ == v4l2_frmsizetypes_V4L2_FRMSIZE_TYPE_DISCRETE {
                let d = s.__bindgen_anon_1.discrete;
                discrete.push((d.width, d.height));
            } else {
                let w = s.__bindgen_anon_1.stepwise;
                return Ok(FrameSizes::Stepwise {
                    width: (w.min_width, w.max_width, w.step_width.max(1)),
                    height: (w.min_height, w.max_height, w.step_height.max(1)),
                });
            }
        }
    }
    Ok(FrameSizes::Discrete(discrete))
}

/// Frame intervals (seconds per frame, as num/den) of a format and size.
#[derive(Clone, Debug, PartialEq)]
pub enum FrameIntervals {
    Discrete(Vec<(u32, u32)>),
    Stepwise { min: (u32, u32), max: (u32, u32) },
}

pub fn enum_frame_intervals(
    fd: c_int,
    fourcc: u32,
    width: u32,
    height: u32,
) -> io::Result<FrameIntervals> {
    let mut discrete = Vec::new();
    for index in 0..1024 {
        let mut s: v4l2_frmivalenum = zeroed();
        s.index = index;
        s.pixel_format = fourcc;
        s.width = width;
        s.height = height;
        // SAFETY: `s` is the `v4l2_frmivalenum` VIDIOC_ENUM_FRAMEINTERVALS takes, with no pointers in it.
        match unsafe { call(fd, vidioc::VIDIOC_ENUM_FRAMEINTERVALS, &mut s) } {
            Ok(()) => {}
            Err(e) if e.raw_os_error() == Some(libc::EINVAL) => break,
            Err(e) => return Err(e),
        }
        // SAFETY: the union member read is the one `type_` names.
        unsafe {
            if s.type_ == v4l2_frmivaltypes_V4L2_FRMIVAL_TYPE_DISCRETE {
                let d = s.__bindgen_anon_1.discrete;
                discrete.push((d.numerator, d.denominator));
            } else {
                let w = s.__bindgen_anon_1.stepwise;
                return Ok(FrameIntervals::Stepwise {
                    min: (w.min.numerator, w.min.denominator),
                    max: (w.max.numerator, w.max.denominator),
                });
            }
        }
    }
    Ok(FrameIntervals::Discrete(discrete))
}

/// The negotiated format of a capture node, single- or multi-planar alike.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PixFormat {
    pub width: u32,
    pub height: u32,
    pub fourcc: u32,
    /// (bytesperline, sizeimage) per plane.
    pub planes: Vec<(u32, u32)>,
    pub colorspace: u32,
    pub ycbcr_enc: u32,
    pub quantization: u32,
}

fn from_format(f: &v4l2_format) -> PixFormat {
    // SAFETY: the union member read is the one `type_` names.
    unsafe {
        if f.type_ == CAPTURE_MPLANE {
            let p = f.fmt.pix_mp;
            let n = usize::from(p.num_planes).min(MAX_PLANES);
            PixFormat {
                width: p.width,
                height: p.height,
                fourcc: p.pixelformat,
                planes: p.plane_fmt[..n]
                    .iter()
                    .map(|q| (q.bytesperline, q.sizeimage))
                    .collect(),
                colorspace: p.colorspace,
                ycbcr_enc: u32::from(p.__bindgen_anon_1.ycbcr_enc),
                quantization: u32::from(p.quantization),
            }
        } else {
            let p = f.fmt.pix;
            PixFormat {
                width: p.width,
                height: p.height,
                fourcc: p.pixelformat,
                planes: vec![(p.bytesperline, p.sizeimage)],
                colorspace: p.colorspace,
                ycbcr_enc: p.__bindgen_anon_1.ycbcr_enc,
                quantization: p.quantization,
            }
        }
    }
}

pub fn get_format(fd: c_int, buf_type: u32) -> io::Result<PixFormat> {
    let mut f: v4l2_format = zeroed();
    f.type_ = buf_type;
    // SAFETY: `f` is the `v4l2_format` VIDIOC_G_FMT takes, with no pointers in it.
    unsafe { call(fd, vidioc::VIDIOC_G_FMT, &mut f)? };
    Ok(from_format(&f))
}

/// VIDIOC_S_FMT with progressive frames; returns what the driver chose (it may differ).
pub fn set_format(
    fd: c_int,
    buf_type: u32,
    fourcc: u32,
    width: u32,
    height: u32,
) -> io::Result<PixFormat> {
    let mut f: v4l2_format = zeroed();
    f.type_ = buf_type;
    // SAFETY: `f` is the `v4l2_format` VIDIOC_G_FMT takes, with no pointers in it.
    unsafe { call(fd, vidioc::VIDIOC_G_FMT, &mut f)? };
    // SAFETY: the union member written (and iterated) is the one `type_` names, which G_FMT
    // just filled; `f` is the `v4l2_format` VIDIOC_S_FMT takes, with no pointers in it.
    unsafe {
        if buf_type == CAPTURE_MPLANE {
            f.fmt.pix_mp.width = width;
            f.fmt.pix_mp.height = height;
            f.fmt.pix_mp.pixelformat = fourcc;
            f.fmt.pix_mp.field = v4l2_field_V4L2_FIELD_NONE;
            // Let the driver choose plane count and strides.
            f.fmt.pix_mp.num_planes = 0;
            for p in f.fmt.pix_mp.plane_fmt.iter_mut() {
                p.bytesperline = 0;
                p.sizeimage = 0;
            }
        } else {
            f.fmt.pix.width = width;
            f.fmt.pix.height = height;
            f.fmt.pix.pixelformat = fourcc;
            f.fmt.pix.field = v4l2_field_V4L2_FIELD_NONE;
            f.fmt.pix.bytesperline = 0;
            f.fmt.pix.sizeimage = 0;
        }
        call(fd, vidioc::VIDIOC_S_FMT, &mut f)?;
    }
    Ok(from_format(&f))
}

/// VIDIOC_S_PARM: frames per second as the interval num/den; returns the interval in force
/// (`None` when the driver has no frame-rate control).
pub fn set_frame_interval(
    fd: c_int,
    buf_type: u32,
    num: u32,
    den: u32,
) -> io::Result<Option<(u32, u32)>> {
    let mut p: v4l2_streamparm = zeroed();
    p.type_ = buf_type;
    // SAFETY: `p` is the `v4l2_streamparm` VIDIOC_G_PARM takes, with no pointers in it.
    unsafe { call(fd, vidioc::VIDIOC_G_PARM, &mut p)? };
    // SAFETY: `capture` is the union member for capture buffer types, which G_PARM filled;
    // `p` is the `v4l2_streamparm` VIDIOC_S_PARM takes, with no pointers in it.
    unsafe {
        if p.parm.capture.capability & V4L2_CAP_TIMEPERFRAME == 0 {
            return Ok(None);
        }
        p.parm.capture.timeperframe.numerator = num;
        p.parm.capture.timeperframe.denominator = den;
        call(fd, vidioc::VIDIOC_S_PARM, &mut p)?;
        let t = p.parm.capture.timeperframe;
        Ok(Some((t.numerator, t.denominator)))
    }
}

pub fn get_frame_interval(fd: c_int, buf_type: u32) -> io::Result<Option<(u32, u32)>> {
    let mut p: v4l2_streamparm = zeroed();
    p.type_ = buf_type;
    // SAFETY: `p` is the `v4l2_streamparm` VIDIOC_G_PARM takes, with no pointers in it.
    unsafe { call(fd, vidioc::VIDIOC_G_PARM, &mut p)? };
    // SAFETY: `capture` is the union member for capture buffer types, which G_PARM filled.
    unsafe {
        let t = p.parm.capture.timeperframe;
        Ok(
            (p.parm.capture.capability & V4L2_CAP_TIMEPERFRAME != 0 && t.denominator != 0)
                .then_some((t.numerator, t.denominator)),
        )
    }
}

/// VIDIOC_REQBUFS: the count the driver granted.
pub fn request_buffers(fd: c_int, buf_type: u32, count: u32) -> io::Result<u32> {
    let mut r: v4l2_requestbuffers = zeroed();
    r.count = count;
    r.type_ = buf_type;
    r.memory = MEMORY_MMAP;
    // SAFETY: `r` is the `v4l2_requestbuffers` VIDIOC_REQBUFS takes, with no pointers in it.
    unsafe { call(fd, vidioc::VIDIOC_REQBUFS, &mut r)? };
    Ok(r.count)
}

/// One buffer as QUERYBUF/DQBUF describe it.
#[derive(Clone, Copy, Debug, Default)]
pub struct BufferDesc {
    pub index: u32,
    pub flags: u32,
    pub sequence: u32,
    pub timestamp_ns: u64,
    /// Planes in use.
    pub planes: usize,
    /// (mmap offset, length, bytesused, data_offset) per plane.
    pub plane: [(u32, u32, u32, u32); MAX_PLANES],
}

impl BufferDesc {
    pub fn monotonic(&self) -> bool {
        self.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK == V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC
    }
    /// The driver marked the data as corrupt (it may still hand it over).
    pub fn error(&self) -> bool {
        self.flags & V4L2_BUF_FLAG_ERROR != 0
    }
}

fn buffer_call(
    fd: c_int,
    request: vidioc::_IOC_TYPE,
    buf_type: u32,
    index: u32,
    planes: usize,
) -> io::Result<BufferDesc> {
    let mut b: v4l2_buffer = zeroed();
    let mut p: [v4l2_plane; MAX_PLANES] = zeroed();
    b.type_ = buf_type;
    b.memory = MEMORY_MMAP;
    b.index = index;
    if buf_type == CAPTURE_MPLANE {
        b.m.planes = p.as_mut_ptr();
        b.length = planes.clamp(1, MAX_PLANES) as u32;
    }
    // SAFETY: `b` is the `v4l2_buffer` QUERYBUF, QBUF and DQBUF take; on a multi-planar node its
    // `m.planes` points at `p`, whose MAX_PLANES entries cover `length`, and `p` outlives the call.
    unsafe { call(fd, request, &mut b)? };
    let mut d = BufferDesc {
        index: b.index,
        flags: b.flags,
        sequence: b.sequence,
        timestamp_ns: (b.timestamp.tv_sec as u64)
            .saturating_mul(1_000_000_000)
            .saturating_add(b.timestamp.tv_usec as u64 * 1000),
        ..BufferDesc::default()
    };
    // SAFETY: the union members read are the ones the buffer type names.
    unsafe {
        if buf_type == CAPTURE_MPLANE {
            d.planes = (b.length as usize).min(MAX_PLANES);
            for (i, q) in p[..d.planes].iter().enumerate() {
                d.plane[i] = (q.m.mem_offset, q.length, q.bytesused, q.data_offset);
            }
        } else {
            d.planes = 1;
            d.plane[0] = (b.m.offset, b.length, b.bytesused, 0);
        }
    }
    Ok(d)
}

pub fn query_buffer(fd: c_int, buf_type: u32, index: u32, planes: usize) -> io::Result<BufferDesc> {
    buffer_call(fd, vidioc::VIDIOC_QUERYBUF, buf_type, index, planes)
}

pub fn queue_buffer(fd: c_int, buf_type: u32, index: u32, planes: usize) -> io::Result<()> {
    buffer_call(fd, vidioc::VIDIOC_QBUF, buf_type, index, planes).map(|_| ())
}

/// VIDIOC_DQBUF on a non-blocking fd: `Ok(None)` when no buffer is ready (EAGAIN).
pub fn dequeue_buffer(fd: c_int, buf_type: u32, planes: usize) -> io::Result<Option<BufferDesc>> {
    match buffer_call(fd, vidioc::VIDIOC_DQBUF, buf_type, 0, planes) {
        Ok(d) => Ok(Some(d)),
        Err(e) if e.raw_os_error() == Some(libc::EAGAIN) => Ok(None),
        Err(e) => Err(e),
    }
}

pub fn stream_on(fd: c_int, buf_type: u32) -> io::Result<()> {
    let mut t = buf_type as c_int;
    // SAFETY: `t` is the `c_int` buffer type VIDIOC_STREAMON takes, with no pointers in it.
    unsafe { call(fd, vidioc::VIDIOC_STREAMON, &mut t) }
}

pub fn stream_off(fd: c_int, buf_type: u32) -> io::Result<()> {
    let mut t = buf_type as c_int;
    // SAFETY: `t` is the `c_int` buffer type VIDIOC_STREAMOFF takes, with no pointers in it.
    unsafe { call(fd, vidioc::VIDIOC_STREAMOFF, &mut t) }
}

/// What a control is.
#[derive(Clone, Debug, PartialEq)]
pub struct ControlDesc {
    pub id: u32,
    /// The driver's name ("Exposure Time, Absolute").
    pub name: String,
    pub kind: ControlKind,
    pub minimum: i64,
    pub maximum: i64,
    pub step: u64,
    pub default: i64,
    pub flags: u32,
    /// Menu entries (index, name or value).
    pub menu: Vec<(u32, String)>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ControlKind {
    Integer,
    Integer64,
    Boolean,
    Menu,
    IntegerMenu,
    Button,
    Bitmask,
    /// Strings, arrays, compound types: listed, never set by pinhole.
    Other(u32),
}

impl ControlKind {
    fn from_raw(t: u32) -> Self {
        match t {
            x if x == v4l2_ctrl_type_V4L2_CTRL_TYPE_INTEGER => Self::Integer,
            x if x == v4l2_ctrl_type_V4L2_CTRL_TYPE_INTEGER64 => Self::Integer64,
            x if x == v4l2_ctrl_type_V4L2_CTRL_TYPE_BOOLEAN => Self::Boolean,
            x if x == v4l2_ctrl_type_V4L2_CTRL_TYPE_MENU => Self::Menu,
            x if x == v4l2_ctrl_type_V4L2_CTRL_TYPE_INTEGER_MENU => Self::IntegerMenu,
            x if x == v4l2_ctrl_type_V4L2_CTRL_TYPE_BUTTON => Self::Button,
            x if x == v4l2_ctrl_type_V4L2_CTRL_TYPE_BITMASK => Self::Bitmask,
            other => Self::Other(other),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Integer => "int",
            Self::Integer64 => "int64",
            Self::Boolean => "bool",
            Self::Menu => "menu",
            Self::IntegerMenu => "intmenu",
            Self::Button => "button",
            Self::Bitmask => "bitmask",
            Self::Other(_) => "compound",
        }
    }

    /// A scalar pinhole can read and set.
    pub fn settable(self) -> bool {
        !matches!(self, Self::Button | Self::Other(_))
    }
}

impl ControlDesc {
    pub fn read_only(&self) -> bool {
        self.flags & V4L2_CTRL_FLAG_READ_ONLY != 0
    }
    pub fn disabled(&self) -> bool {
        self.flags & V4L2_CTRL_FLAG_DISABLED != 0
    }
    pub fn inactive(&self) -> bool {
        self.flags & V4L2_CTRL_FLAG_INACTIVE != 0
    }
    pub fn is_class(&self) -> bool {
        matches!(self.kind, ControlKind::Other(t) if t == v4l2_ctrl_type_V4L2_CTRL_TYPE_CTRL_CLASS)
    }
}

/// Every control of the node (VIDIOC_QUERY_EXT_CTRL with NEXT_CTRL | NEXT_COMPOUND), control
/// classes left out.
pub fn query_controls(fd: c_int) -> io::Result<Vec<ControlDesc>> {
    let mut out = Vec::new();
    let mut id = 0u32;
    for _ in 0..4096 {
        let mut q: v4l2_query_ext_ctrl = zeroed();
        q.id = id | V4L2_CTRL_FLAG_NEXT_CTRL | V4L2_CTRL_FLAG_NEXT_COMPOUND;
        // SAFETY: `q` is the `v4l2_query_ext_ctrl` VIDIOC_QUERY_EXT_CTRL takes, with no pointers in it.
        match unsafe { call(fd, vidioc::VIDIOC_QUERY_EXT_CTRL, &mut q) } {
            Ok(()) => {}
            Err(e) if e.raw_os_error() == Some(libc::EINVAL) => break,
            Err(e) => return Err(e),
        }
        id = q.id;
        let mut d = ControlDesc {
            id: q.id,
            name: c_text(&q.name),
            kind: ControlKind::from_raw(q.type_),
            minimum: q.minimum,
            maximum: q.maximum,
            step: q.step,
            default: q.default_value,
            flags: q.flags,
            menu: Vec::new(),
        };
        if d.is_class() {
            continue;
        }
        if matches!(d.kind, ControlKind::Menu | ControlKind::IntegerMenu)
            && d.minimum >= 0
            && d.maximum - d.minimum < 256
        {
            for index in d.minimum..=d.maximum {
                let mut m: v4l2_querymenu = zeroed();
                m.id = d.id;
                m.index = index as u32;
                // Drivers may skip indices inside the range (EINVAL for those).
                // SAFETY: `m` is the `v4l2_querymenu` VIDIOC_QUERYMENU takes, with no pointers in it.
                if unsafe { call(fd, vidioc::VIDIOC_QUERYMENU, &mut m) }.is_ok() {
                    // SAFETY: the member read is the one the control type names.
                    let label = unsafe {
                        if d.kind == ControlKind::Menu {
                            text(&m.__bindgen_anon_1.name)
                        } else {
                            { m.__bindgen_anon_1.value }.to_string()
                        }
                    };
                    d.menu.push((index as u32, label));
                }
            }
        }
        out.push(d);
    }
    Ok(out)
}

/// The current value of a scalar control.
pub fn get_control(fd: c_int, id: u32, kind: ControlKind) -> io::Result<i64> {
    let mut c: v4l2_ext_control = zeroed();
    c.id = id;
    let mut cs: v4l2_ext_controls = zeroed();
    cs.__bindgen_anon_1.which = V4L2_CTRL_WHICH_CUR_VAL;
    cs.count = 1;
    cs.controls = &mut c;
    // SAFETY: `cs` is the `v4l2_ext_controls` VIDIOC_G_EXT_CTRLS takes; its `controls` points
    // at `c`, one live `v4l2_ext_control`, and `count` is 1.
    unsafe { call(fd, vidioc::VIDIOC_G_EXT_CTRLS, &mut cs)? };
    // SAFETY: 64-bit controls fill `value64`, the others `value`.
    Ok(unsafe {
        if kind == ControlKind::Integer64 {
            c.__bindgen_anon_1.value64
        } else if kind == ControlKind::Bitmask {
            i64::from(c.__bindgen_anon_1.value as u32)
        } else {
            i64::from(c.__bindgen_anon_1.value)
        }
    })
}

/// Sets a scalar control (the driver may clamp it; read it back to know).
pub fn set_control(fd: c_int, id: u32, kind: ControlKind, value: i64) -> io::Result<()> {
    let mut c: v4l2_ext_control = zeroed();
    c.id = id;
    if kind == ControlKind::Integer64 {
        c.__bindgen_anon_1.value64 = value;
    } else {
        c.__bindgen_anon_1.value = value.clamp(i32::MIN.into(), i32::MAX.into()) as i32;
    }
    let mut cs: v4l2_ext_controls = zeroed();
    cs.__bindgen_anon_1.which = V4L2_CTRL_WHICH_CUR_VAL;
    cs.count = 1;
    cs.controls = &mut c;
    // SAFETY: `cs` is the `v4l2_ext_controls` VIDIOC_S_EXT_CTRLS takes; its `controls` points
    // at `c`, one live `v4l2_ext_control`, and `count` is 1.
    unsafe { call(fd, vidioc::VIDIOC_S_EXT_CTRLS, &mut cs) }
}
