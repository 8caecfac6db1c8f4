//! The C ABI of pinhole's subscriber library (`libpinhole.so`, `libpinhole.a`), declared in
//! `include/pinhole.h`, which cbindgen makes from this crate (`tests` in `header.rs` checks
//! that the committed header is current).
//!
//! Rules every entry point keeps:
//! - no panic crosses the boundary: each body runs under `catch_unwind` (`guard`), and a panic
//!   becomes `PINHOLE_ERR_INTERNAL` with its message;
//! - null pointers and bad arguments are `PINHOLE_ERR_INVALID_ARGUMENT` with a message, never
//!   a crash (a pointer that is not null but does not point to what the header says is beyond
//!   what a C library can check);
//! - the message of a failed call is kept per thread (`pinhole_last_error`);
//! - pixels are handed out as `const` pointers into the daemon's shared memory, which is mapped
//!   read-only: the bindings never loosen what the Rust library enforces (at most
//!   `PINHOLE_MAX_HELD_FRAMES` frames held per subscriber, no frame of a daemon that is gone).

#![allow(non_camel_case_types)]

mod header;

use std::cell::RefCell;
use std::ffi::{c_char, c_int, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::Duration;

use pinhole_core::share::{
    self, CameraInfoMsg, Codec, EncodedSubscriber, FrameHeader, HeldFrame, SubscribeOptions,
    Subscriber,
};
use pinhole_core::Error;

pub use header::{pinhole_camera_model, pinhole_header};

/// `LAYOUT_VERSION` of the frame header and camera model this header describes. A program can
/// compare it with `pinhole_layout_version()` (the library it runs with).
pub const PINHOLE_LAYOUT_VERSION: u32 = 2;
/// Frames one subscriber may hold at once; taking one more fails with `PINHOLE_ERR_FRAMES_HELD`.
pub const PINHOLE_MAX_HELD_FRAMES: u32 = 2;
/// Capacity of `pinhole_camera_model.d`.
pub const PINHOLE_MAX_DISTORTION_COEFFS: u32 = 16;
/// Capacity of `pinhole_camera_model.model` (bytes, not NUL-terminated when full).
pub const PINHOLE_MAX_MODEL_NAME: u32 = 64;
/// Longest camera name (bytes).
pub const PINHOLE_MAX_CAMERA_NAME: u32 = 64;
/// `pinhole_header.format`: 8-bit R, G, B interleaved.
pub const PINHOLE_FORMAT_RGB8: u32 = 1;
/// `pinhole_header.format` of a JPEG-encoded frame.
pub const PINHOLE_FORMAT_JPEG: u32 = 2;
/// `pinhole_header.format` of a PNG-encoded frame.
pub const PINHOLE_FORMAT_PNG: u32 = 3;
/// `pinhole_header.flags`: the first frame after the camera came back.
pub const PINHOLE_FLAG_RESUMED: u32 = 1;
/// `pinhole_subscriber_open_with` flag: after `PINHOLE_ERR_DAEMON_GONE`, keep looking for the
/// daemon and deliver its frames when it is back (without it, DAEMON_GONE is final).
pub const PINHOLE_OPEN_RECONNECT: u32 = 1;

const _: () = assert!(PINHOLE_LAYOUT_VERSION == share::LAYOUT_VERSION);
const _: () = assert!(PINHOLE_MAX_HELD_FRAMES as usize == share::MAX_BORROWED_PER_SUBSCRIBER);
const _: () = assert!(PINHOLE_MAX_DISTORTION_COEFFS as usize == share::MAX_DISTORTION_COEFFS);
const _: () = assert!(PINHOLE_MAX_MODEL_NAME as usize == share::MAX_MODEL_NAME);
const _: () = assert!(PINHOLE_MAX_CAMERA_NAME as usize == share::MAX_CAMERA_NAME);
const _: () = assert!(PINHOLE_FORMAT_RGB8 == share::FORMAT_RGB8);
const _: () = assert!(PINHOLE_FORMAT_JPEG == share::FORMAT_JPEG);
const _: () = assert!(PINHOLE_FORMAT_PNG == share::FORMAT_PNG);
const _: () = assert!(PINHOLE_FLAG_RESUMED == share::FLAG_RESUMED);

// A subscriber may move between threads (used by one at a time) and a frame may be released
// on any thread: both hold only thread-safe iceoryx2 ports and samples.
const _: () = {
    const fn send<T: Send>() {}
    send::<Subscriber>();
    send::<HeldFrame>();
    send::<EncodedSubscriber>();
};

/// What a call returns: 0 success, 1 nothing there (yet), negative an error.
/// `pinhole_last_error()` has the message of an error.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum pinhole_status {
    PINHOLE_OK = 0,
    /// No frame within the timeout (`pinhole_subscriber_next`), none queued
    /// (`pinhole_subscriber_try_next`), no camera model published yet, no status published.
    PINHOLE_TIMEOUT = 1,
    /// A null pointer, a camera name that is not 1-64 of A-Z a-z 0-9 _ - ., unknown flags.
    PINHOLE_ERR_INVALID_ARGUMENT = -1,
    /// Nobody publishes this camera (the message lists those that are published).
    PINHOLE_ERR_NO_SUCH_CAMERA = -2,
    /// This user may not read the daemon's frames; the message names the group to join.
    PINHOLE_ERR_ACCESS_DENIED = -3,
    /// The camera's daemon stopped or died. Final, unless opened with `PINHOLE_OPEN_RECONNECT`:
    /// then the next calls wait for it to come back.
    PINHOLE_ERR_DAEMON_GONE = -4,
    /// The daemon publishes another layout version than this library reads.
    PINHOLE_ERR_VERSION_MISMATCH = -5,
    /// The subscriber already holds `PINHOLE_MAX_HELD_FRAMES` frames: release one first.
    PINHOLE_ERR_FRAMES_HELD = -6,
    /// A caller's array is too small; the count it needs was written back.
    PINHOLE_ERR_BUFFER_TOO_SMALL = -7,
    /// The shared-memory transport (iceoryx2) failed, or a sample was malformed.
    PINHOLE_ERR_TRANSPORT = -8,
    /// Any other failure (for example an unreadable IPC directory).
    PINHOLE_ERR_OTHER = -9,
    /// A bug in the library (a Rust panic, caught at the boundary).
    PINHOLE_ERR_INTERNAL = -10,
}

use pinhole_status::*;

/// A failed call: its status and message.
struct Failure(pinhole_status, String);

impl From<Error> for Failure {
    fn from(e: Error) -> Self {
        let code = match &e {
            Error::NoSuchCamera { .. } => PINHOLE_ERR_NO_SUCH_CAMERA,
            Error::AccessDenied(_) => PINHOLE_ERR_ACCESS_DENIED,
            Error::DaemonGone { .. } => PINHOLE_ERR_DAEMON_GONE,
            Error::VersionMismatch { .. } => PINHOLE_ERR_VERSION_MISMATCH,
            Error::FramesHeld { .. } => PINHOLE_ERR_FRAMES_HELD,
            Error::Invalid(_) => PINHOLE_ERR_INVALID_ARGUMENT,
            Error::Share(_) => PINHOLE_ERR_TRANSPORT,
            _ => PINHOLE_ERR_OTHER,
        };
        Failure(code, e.to_string())
    }
}

fn invalid(message: impl Into<String>) -> Failure {
    Failure(PINHOLE_ERR_INVALID_ARGUMENT, message.into())
}

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

fn set_error(message: &str) {
    let text = CString::new(message.replace('\0', " ")).unwrap_or_default();
    // try_with: a call from a thread's TLS destructors finds the message gone and keeps none
    // (`with` would panic, and this runs outside `catch_unwind`).
    let _ = LAST_ERROR.try_with(|e| *e.borrow_mut() = text);
}

/// Forgets this thread's message (no allocation when there is none: every call does this).
fn clear_error() {
    let _ = LAST_ERROR.try_with(|e| {
        if !e.borrow().is_empty() {
            *e.borrow_mut() = CString::default();
        }
    });
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    let what = payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into());
    format!("internal error in libpinhole (please report it): {what}")
}

/// Runs the body of a status-returning entry point: clears this thread's message, catches a
/// panic, turns a failure into its code and message.
fn guard(body: impl FnOnce() -> Result<pinhole_status, Failure>) -> c_int {
    clear_error();
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(Ok(status)) => status as c_int,
        Ok(Err(Failure(code, message))) => {
            set_error(&message);
            code as c_int
        }
        Err(payload) => {
            set_error(&panic_message(payload.as_ref()));
            PINHOLE_ERR_INTERNAL as c_int
        }
    }
}

/// Runs the body of an accessor: `fallback` when it fails or panics (the message is set).
fn guard_value<T>(fallback: T, body: impl FnOnce() -> Result<T, Failure>) -> T {
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(Ok(v)) => v,
        Ok(Err(Failure(_, message))) => {
            set_error(&message);
            fallback
        }
        Err(payload) => {
            set_error(&panic_message(payload.as_ref()));
            fallback
        }
    }
}

/// A `&str` from a C string argument.
///
/// # Safety
/// `p` is null or points to a NUL-terminated string that outlives the call.
unsafe fn text<'a>(p: *const c_char, what: &str) -> Result<&'a str, Failure> {
    if p.is_null() {
        return Err(invalid(format!("{what} is NULL")));
    }
    // SAFETY: not null, and the caller promises a NUL-terminated string alive for the call.
    let s = unsafe { CStr::from_ptr(p) };
    s.to_str()
        .map_err(|_| invalid(format!("{what} is not UTF-8")))
}

/// `&mut T` from an out-pointer argument.
///
/// # Safety
/// `p` is null or points to a writable `T`.
unsafe fn out_ref<'a, T>(p: *mut T, what: &str) -> Result<&'a mut T, Failure> {
    // SAFETY: the caller promises a valid, writable T when not null.
    unsafe { p.as_mut() }.ok_or_else(|| invalid(format!("{what} is NULL")))
}

/// `&T` from a handle argument.
///
/// # Safety
/// `p` is null or points to a live `T` made by this library.
unsafe fn handle<'a, T>(p: *const T, what: &str) -> Result<&'a T, Failure> {
    // SAFETY: the caller promises a live handle when not null.
    unsafe { p.as_ref() }.ok_or_else(|| invalid(format!("{what} is NULL")))
}

fn millis(timeout_ms: u32) -> Duration {
    Duration::from_millis(u64::from(timeout_ms))
}

/// Copies `s` into `dst` as a NUL-terminated string, cut at a character boundary.
fn put_text(dst: &mut [c_char], s: &str) {
    let mut n = s.len().min(dst.len().saturating_sub(1));
    while !s.is_char_boundary(n) {
        n -= 1;
    }
    for (d, b) in dst.iter_mut().zip(&s.as_bytes()[..n]) {
        *d = *b as c_char;
    }
    for d in &mut dst[n..] {
        *d = 0;
    }
}

// ---------------------------------------------------------------------------------------------
// Library

/// The message of this thread's last failed call, "" after a call that succeeded. Valid until
/// this thread's next call into libpinhole; never NULL.
#[no_mangle]
pub extern "C" fn pinhole_last_error() -> *const c_char {
    let text = catch_unwind(|| LAST_ERROR.try_with(|e| e.borrow().as_ptr()));
    match text {
        Ok(Ok(p)) => p,
        _ => c"".as_ptr(),
    }
}

/// The name of a status code ("PINHOLE_ERR_NO_SUCH_CAMERA"), "PINHOLE_UNKNOWN_STATUS" for a
/// number that is none. A static string.
#[no_mangle]
pub extern "C" fn pinhole_status_name(status: c_int) -> *const c_char {
    let name = match status {
        0 => c"PINHOLE_OK",
        1 => c"PINHOLE_TIMEOUT",
        -1 => c"PINHOLE_ERR_INVALID_ARGUMENT",
        -2 => c"PINHOLE_ERR_NO_SUCH_CAMERA",
        -3 => c"PINHOLE_ERR_ACCESS_DENIED",
        -4 => c"PINHOLE_ERR_DAEMON_GONE",
        -5 => c"PINHOLE_ERR_VERSION_MISMATCH",
        -6 => c"PINHOLE_ERR_FRAMES_HELD",
        -7 => c"PINHOLE_ERR_BUFFER_TOO_SMALL",
        -8 => c"PINHOLE_ERR_TRANSPORT",
        -9 => c"PINHOLE_ERR_OTHER",
        -10 => c"PINHOLE_ERR_INTERNAL",
        _ => c"PINHOLE_UNKNOWN_STATUS",
    };
    name.as_ptr()
}

/// The layout version of the frame header and camera model this library reads (compare with
/// `PINHOLE_LAYOUT_VERSION`, the header's).
#[no_mangle]
pub extern "C" fn pinhole_layout_version() -> u32 {
    share::LAYOUT_VERSION
}

/// The library's version, "0.1.0". A static string.
#[no_mangle]
pub extern "C" fn pinhole_library_version() -> *const c_char {
    const VERSION: &str = concat!(env!("CARGO_PKG_VERSION"), "\0");
    VERSION.as_ptr().cast()
}

// ---------------------------------------------------------------------------------------------
// Subscriber

/// One camera's frames and camera model. Use it from one thread at a time.
pub struct pinhole_subscriber {
    sub: Subscriber,
}

/// A received frame: keeps its pixels in shared memory alive until `pinhole_frame_release`
/// (also after its subscriber is closed). May be released on any thread.
pub struct pinhole_frame {
    held: HeldFrame,
}

/// Counters of a subscriber (`pinhole_subscriber_stats`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct pinhole_stats {
    /// Frames received.
    pub received: u64,
    /// Frames missed (the sum of the gaps).
    pub dropped: u64,
    /// Times a reconnecting subscriber found its daemon again.
    pub reconnects: u64,
    /// Frames held now.
    pub held: u32,
    /// 1 while connected to a live daemon (as far as it knows), else 0.
    pub connected: u32,
}

/// Connects to `camera` (`pinhole_subscriber_open_with` without flags).
///
/// # Safety
/// `camera` is NULL or a NUL-terminated string; `out` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn pinhole_subscriber_open(
    camera: *const c_char,
    out: *mut *mut pinhole_subscriber,
) -> c_int {
    // SAFETY: the caller's promises are this function's.
    unsafe { pinhole_subscriber_open_with(camera, 0, out) }
}

/// Connects to `camera`; 0 and `*out` set, or < 0 and `*out` NULL. `flags`:
/// `PINHOLE_OPEN_RECONNECT` or 0. Fails with NO_SUCH_CAMERA, ACCESS_DENIED, DAEMON_GONE,
/// VERSION_MISMATCH, INVALID_ARGUMENT. Close it with `pinhole_subscriber_close`.
///
/// # Safety
/// `camera` is NULL or a NUL-terminated string; `out` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn pinhole_subscriber_open_with(
    camera: *const c_char,
    flags: u32,
    out: *mut *mut pinhole_subscriber,
) -> c_int {
    guard(|| {
        // SAFETY: caller's promise (writable or NULL).
        let out = unsafe { out_ptr(out, "out")? };
        // SAFETY: caller's promise (NUL-terminated or NULL).
        let camera = unsafe { text(camera, "camera")? };
        if flags & !PINHOLE_OPEN_RECONNECT != 0 {
            return Err(invalid(format!(
                "unknown flags {flags:#x} (only PINHOLE_OPEN_RECONNECT = 1 exists)"
            )));
        }
        let options = SubscribeOptions {
            reconnect: flags & PINHOLE_OPEN_RECONNECT != 0,
        };
        let sub = Subscriber::connect_with(camera, options)?;
        *out = Box::into_raw(Box::new(pinhole_subscriber { sub }));
        Ok(PINHOLE_OK)
    })
}

/// An out-pointer of pointer type, set to NULL first so that every failure leaves NULL.
///
/// # Safety
/// `p` is null or points to a writable pointer.
unsafe fn out_ptr<'a, T>(p: *mut *mut T, what: &str) -> Result<&'a mut *mut T, Failure> {
    // SAFETY: the caller's promise.
    let slot = unsafe { out_ref(p, what)? };
    *slot = std::ptr::null_mut();
    Ok(slot)
}

/// Closes a subscriber (NULL: nothing). Frames it gave out stay valid until released.
///
/// # Safety
/// `s` is NULL or a subscriber from `pinhole_subscriber_open*`, not used afterwards.
#[no_mangle]
pub unsafe extern "C" fn pinhole_subscriber_close(s: *mut pinhole_subscriber) {
    guard_value((), || {
        if !s.is_null() {
            // SAFETY: made by Box::into_raw in open, and the caller gives it back once.
            drop(unsafe { Box::from_raw(s) });
        }
        Ok(())
    })
}

/// Waits up to `timeout_ms` for the next frame: 0 and `*out` set (release it with
/// `pinhole_frame_release`), 1 (`PINHOLE_TIMEOUT`) and `*out` NULL when none came, < 0 and
/// `*out` NULL on an error: DAEMON_GONE (with `PINHOLE_OPEN_RECONNECT` the next calls wait for
/// the daemon to come back), FRAMES_HELD (`PINHOLE_MAX_HELD_FRAMES` are held), TRANSPORT, ...
///
/// # Safety
/// `s` is NULL or a live subscriber not used by another thread during the call; `out` is NULL
/// or writable.
#[no_mangle]
pub unsafe extern "C" fn pinhole_subscriber_next(
    s: *mut pinhole_subscriber,
    timeout_ms: u32,
    out: *mut *mut pinhole_frame,
) -> c_int {
    guard(|| {
        // SAFETY: caller's promise.
        let out = unsafe { out_ptr(out, "out")? };
        // SAFETY: caller's promise: a live subscriber, used by this thread alone.
        let s = unsafe { s.as_mut() }.ok_or_else(|| invalid("subscriber is NULL"))?;
        match s.sub.next_held(millis(timeout_ms))? {
            Some(held) => {
                *out = Box::into_raw(Box::new(pinhole_frame { held }));
                Ok(PINHOLE_OK)
            }
            None => Ok(PINHOLE_TIMEOUT),
        }
    })
}

/// `pinhole_subscriber_next` without waiting: 1 when no frame is queued.
///
/// # Safety
/// As `pinhole_subscriber_next`.
#[no_mangle]
pub unsafe extern "C" fn pinhole_subscriber_try_next(
    s: *mut pinhole_subscriber,
    out: *mut *mut pinhole_frame,
) -> c_int {
    guard(|| {
        // SAFETY: caller's promise.
        let out = unsafe { out_ptr(out, "out")? };
        // SAFETY: caller's promise: a live subscriber, used by this thread alone.
        let s = unsafe { s.as_mut() }.ok_or_else(|| invalid("subscriber is NULL"))?;
        match s.sub.try_next_held()? {
            Some(held) => {
                *out = Box::into_raw(Box::new(pinhole_frame { held }));
                Ok(PINHOLE_OK)
            }
            None => Ok(PINHOLE_TIMEOUT),
        }
    })
}

/// The subscriber's counters into `*out`.
///
/// # Safety
/// `s` is NULL or a live subscriber; `out` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn pinhole_subscriber_stats(
    s: *const pinhole_subscriber,
    out: *mut pinhole_stats,
) -> c_int {
    guard(|| {
        // SAFETY: caller's promise.
        let out = unsafe { out_ref(out, "out")? };
        // SAFETY: caller's promise.
        let s = unsafe { handle(s, "subscriber")? };
        *out = pinhole_stats {
            received: s.sub.received(),
            dropped: s.sub.dropped(),
            reconnects: s.sub.reconnects(),
            held: s.sub.held_frames() as u32,
            connected: u32::from(s.sub.is_connected()),
        };
        Ok(PINHOLE_OK)
    })
}

/// The camera's intrinsic matrix and distortion (the model the daemon published last).
/// `K`: 9 doubles, row-major. `*n_d` on input: how many doubles `D` has room for (`D` may be
/// NULL when it is 0); on output: how many coefficients the model has. When `D` is too small,
/// returns `PINHOLE_ERR_BUFFER_TOO_SMALL` with `*n_d` set to the count needed and writes
/// nothing else. Returns 1 (`PINHOLE_TIMEOUT`) when no model was published (yet), writing
/// nothing. Does not wait (opening waited briefly); `pinhole_subscriber_camera_model` can.
///
/// # Safety
/// `s` is NULL or a live subscriber not used by another thread during the call; `K` is NULL
/// or has room for 9 doubles; `D` has room for `*n_d` doubles; `n_d` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn pinhole_camera_info(
    s: *mut pinhole_subscriber,
    #[allow(non_snake_case)] K: *mut f64,
    #[allow(non_snake_case)] D: *mut f64,
    n_d: *mut u32,
) -> c_int {
    guard(|| {
        // SAFETY: caller's promise.
        let s = unsafe { s.as_mut() }.ok_or_else(|| invalid("subscriber is NULL"))?;
        // SAFETY: caller's promise.
        let n_d = unsafe { out_ref(n_d, "n_d")? };
        if K.is_null() {
            return Err(invalid("K is NULL (it needs room for 9 doubles)"));
        }
        if D.is_null() && *n_d != 0 {
            return Err(invalid(format!("D is NULL but *n_d is {}", *n_d)));
        }
        let Some(info) = s.sub.camera_info()? else {
            return Ok(PINHOLE_TIMEOUT);
        };
        let needed = info.d.len() as u32;
        if needed > *n_d {
            let message = format!(
                "D has room for {} coefficients, the `{}` model has {needed} (*n_d now says so)",
                *n_d, info.distortion_model
            );
            *n_d = needed;
            return Err(Failure(PINHOLE_ERR_BUFFER_TOO_SMALL, message));
        }
        // SAFETY: K has room for 9 doubles and D for *n_d >= info.d.len() (caller's promise);
        // they are the caller's arrays, not overlapping the Rust values copied from.
        unsafe {
            std::ptr::copy_nonoverlapping(info.k.as_ptr(), K, 9);
            if needed > 0 {
                std::ptr::copy_nonoverlapping(info.d.as_ptr(), D, info.d.len());
            }
        }
        *n_d = needed;
        Ok(PINHOLE_OK)
    })
}

/// The full camera model (K, D, R, P, model name, calibration id, size) into `*out`, waiting
/// up to `timeout_ms` for the daemon to publish one: 0, or 1 (`PINHOLE_TIMEOUT`, `*out`
/// untouched) when none came.
///
/// # Safety
/// `s` is NULL or a live subscriber not used by another thread during the call; `out` is NULL
/// or writable.
#[no_mangle]
pub unsafe extern "C" fn pinhole_subscriber_camera_model(
    s: *mut pinhole_subscriber,
    timeout_ms: u32,
    out: *mut pinhole_camera_model,
) -> c_int {
    guard(|| {
        // SAFETY: caller's promise.
        let s = unsafe { s.as_mut() }.ok_or_else(|| invalid("subscriber is NULL"))?;
        // SAFETY: caller's promise.
        let out = unsafe { out_ref(out, "out")? };
        let Some(info) = s.sub.wait_camera_info(millis(timeout_ms))? else {
            return Ok(PINHOLE_TIMEOUT);
        };
        *out = model_of(&info)?;
        Ok(PINHOLE_OK)
    })
}

fn model_of(info: &CameraInfoMsg) -> Result<pinhole_camera_model, Failure> {
    let wire = share::CameraInfoWire::from_msg(info)?;
    Ok(pinhole_camera_model::from(wire))
}

// ---------------------------------------------------------------------------------------------
// Frame

/// Releases a frame (NULL: nothing), on any thread; its pointers are invalid afterwards.
///
/// # Safety
/// `f` is NULL or a frame from `pinhole_subscriber_next`/`try_next`, not used afterwards.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_release(f: *mut pinhole_frame) {
    guard_value((), || {
        if !f.is_null() {
            // SAFETY: made by Box::into_raw in next, and the caller gives it back once.
            drop(unsafe { Box::from_raw(f) });
        }
        Ok(())
    })
}

/// Runs `get` on a frame handle; `fallback` (with a message) when it is NULL.
///
/// # Safety
/// `f` is NULL or a live frame.
unsafe fn frame_value<T>(
    f: *const pinhole_frame,
    fallback: T,
    get: impl FnOnce(&HeldFrame) -> T,
) -> T {
    guard_value(fallback, || {
        // SAFETY: caller's promise.
        let f = unsafe { handle(f, "frame")? };
        Ok(get(&f.held))
    })
}

/// The pixels: `height` rows of `stride` bytes (R, G, B per pixel), in the daemon's shared
/// memory, read-only, valid until the frame is released. NULL for a NULL frame.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_data(f: *const pinhole_frame) -> *const u8 {
    // SAFETY: caller's promise.
    unsafe { frame_value(f, std::ptr::null(), |h| h.pixels().as_ptr()) }
}

/// Bytes at `pinhole_frame_data` (`stride * height`); 0 for a NULL frame.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_size(f: *const pinhole_frame) -> usize {
    // SAFETY: caller's promise.
    unsafe { frame_value(f, 0, |h| h.pixels().len()) }
}

/// The frame's header as published (the wire struct, see notes/wire-format.md), valid until
/// the frame is released. NULL for a NULL frame.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_header(f: *const pinhole_frame) -> *const pinhole_header {
    // SAFETY: caller's promise.
    unsafe {
        frame_value(f, std::ptr::null(), |h| {
            let header: *const FrameHeader = h.header();
            // `pinhole_header` has FrameHeader's size, alignment and field offsets
            // (checked at compile time in header.rs), so this is the same bytes read as C's type.
            header.cast::<pinhole_header>()
        })
    }
}

/// Pixels per row; 0 for a NULL frame.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_width(f: *const pinhole_frame) -> u32 {
    // SAFETY: caller's promise.
    unsafe { frame_value(f, 0, |h| h.header().width) }
}

/// Rows; 0 for a NULL frame.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_height(f: *const pinhole_frame) -> u32 {
    // SAFETY: caller's promise.
    unsafe { frame_value(f, 0, |h| h.header().height) }
}

/// Bytes from one row to the next (width * 3); 0 for a NULL frame.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_stride(f: *const pinhole_frame) -> u32 {
    // SAFETY: caller's promise.
    unsafe { frame_value(f, 0, |h| h.header().stride) }
}

/// `PINHOLE_FORMAT_RGB8`; 0 for a NULL frame.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_format(f: *const pinhole_frame) -> u32 {
    // SAFETY: caller's promise.
    unsafe { frame_value(f, 0, |h| h.header().format) }
}

/// The source's frame counter; 0 for a NULL frame.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_sequence(f: *const pinhole_frame) -> u64 {
    // SAFETY: caller's promise.
    unsafe { frame_value(f, 0, |h| h.header().sequence) }
}

/// CLOCK_MONOTONIC at capture, ns; 0 for a NULL frame.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_timestamp_ns(f: *const pinhole_frame) -> u64 {
    // SAFETY: caller's promise.
    unsafe { frame_value(f, 0, |h| h.header().capture_monotonic_ns) }
}

/// Wall clock at capture, ns since the Unix epoch; 0 for a NULL frame.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_wall_time_ns(f: *const pinhole_frame) -> u64 {
    // SAFETY: caller's promise.
    unsafe { frame_value(f, 0, |h| h.header().capture_wall_ns) }
}

/// The calibration the pixels were rectified with (0: not rectified), as in
/// `pinhole_camera_model.calibration_id`; 0 for a NULL frame.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_calibration_id(f: *const pinhole_frame) -> u64 {
    // SAFETY: caller's promise.
    unsafe { frame_value(f, 0, |h| h.header().calibration_id) }
}

/// Frames this subscriber missed just before this one; 0 for a NULL frame.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_gap(f: *const pinhole_frame) -> u64 {
    // SAFETY: caller's promise.
    unsafe { frame_value(f, 0, |h| h.gap()) }
}

/// Whether this is the first frame of a daemon the subscriber reconnected to.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_first_after_reconnect(f: *const pinhole_frame) -> bool {
    // SAFETY: caller's promise.
    unsafe { frame_value(f, false, |h| h.first_after_reconnect()) }
}

/// CLOCK_MONOTONIC when the subscriber took the frame, ns; 0 for a NULL frame.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_received_ns(f: *const pinhole_frame) -> u64 {
    // SAFETY: caller's promise.
    unsafe { frame_value(f, 0, |h| h.received_monotonic_ns()) }
}

/// Capture to receive, ns; 0 for a NULL frame.
///
/// # Safety
/// `f` is NULL or a live frame.
#[no_mangle]
pub unsafe extern "C" fn pinhole_frame_latency_ns(f: *const pinhole_frame) -> u64 {
    // SAFETY: caller's promise.
    unsafe { frame_value(f, 0, |h| h.latency_ns()) }
}

// ---------------------------------------------------------------------------------------------
// Encoded stream

/// Which encoded stream (`output.encode` in the daemon's config).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum pinhole_codec {
    PINHOLE_CODEC_JPEG = 0,
    PINHOLE_CODEC_PNG = 1,
}

/// A subscriber to a camera's JPEG or PNG stream. Use it from one thread at a time.
pub struct pinhole_encoded_subscriber {
    sub: EncodedSubscriber,
    bytes: Vec<u8>,
    header: FrameHeader,
}

/// An encoded frame (`pinhole_encoded_next`). A copy (encoded frames are small): valid until
/// the next `pinhole_encoded_next` or `pinhole_encoded_close` on its subscriber.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct pinhole_encoded_frame {
    /// The complete JPEG or PNG file.
    pub data: *const u8,
    pub size: usize,
    /// The raw frame's header, with `format` the codec's and `stride` 0.
    pub header: *const pinhole_header,
    /// Encoded frames missed just before this one.
    pub gap: u64,
}

/// Connects to `camera`'s encoded stream (`codec`: a `pinhole_codec`); 0 and `*out` set, or
/// < 0 and `*out` NULL (TRANSPORT with a message when the daemon does not encode).
///
/// # Safety
/// `camera` is NULL or a NUL-terminated string; `out` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn pinhole_encoded_open(
    camera: *const c_char,
    codec: u32,
    out: *mut *mut pinhole_encoded_subscriber,
) -> c_int {
    guard(|| {
        // SAFETY: caller's promise.
        let out = unsafe { out_ptr(out, "out")? };
        // SAFETY: caller's promise.
        let camera = unsafe { text(camera, "camera")? };
        // A number, not the enum: C may pass any value, and a Rust enum must hold a valid one.
        let codec = match codec {
            c if c == pinhole_codec::PINHOLE_CODEC_JPEG as u32 => Codec::Jpeg,
            c if c == pinhole_codec::PINHOLE_CODEC_PNG as u32 => Codec::Png,
            c => {
                return Err(invalid(format!(
                    "codec {c}: PINHOLE_CODEC_JPEG (0) or PINHOLE_CODEC_PNG (1)"
                )))
            }
        };
        let sub = EncodedSubscriber::connect(camera, codec)?;
        *out = Box::into_raw(Box::new(pinhole_encoded_subscriber {
            sub,
            bytes: Vec::new(),
            header: FrameHeader::default(),
        }));
        Ok(PINHOLE_OK)
    })
}

/// Waits up to `timeout_ms` for the next encoded frame: 0 and `*out` filled, 1 when none came,
/// < 0 on an error (DAEMON_GONE when nobody publishes the stream any more).
///
/// # Safety
/// `s` is NULL or a live encoded subscriber not used by another thread during the call; `out`
/// is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn pinhole_encoded_next(
    s: *mut pinhole_encoded_subscriber,
    timeout_ms: u32,
    out: *mut pinhole_encoded_frame,
) -> c_int {
    guard(|| {
        // SAFETY: caller's promise.
        let out = unsafe { out_ref(out, "out")? };
        // SAFETY: caller's promise: a live handle used by this thread alone.
        let s = unsafe { s.as_mut() }.ok_or_else(|| invalid("subscriber is NULL"))?;
        let gap = match s.sub.next_frame(millis(timeout_ms))? {
            Some(frame) => {
                s.bytes.clear();
                s.bytes.extend_from_slice(frame.bytes());
                s.header = *frame.header();
                frame.gap()
            }
            None => return Ok(PINHOLE_TIMEOUT),
        };
        let header: *const FrameHeader = &s.header;
        *out = pinhole_encoded_frame {
            data: s.bytes.as_ptr(),
            size: s.bytes.len(),
            header: header.cast(),
            gap,
        };
        Ok(PINHOLE_OK)
    })
}

/// Closes an encoded subscriber (NULL: nothing); the last frame's pointers become invalid.
///
/// # Safety
/// `s` is NULL or from `pinhole_encoded_open`, not used afterwards.
#[no_mangle]
pub unsafe extern "C" fn pinhole_encoded_close(s: *mut pinhole_encoded_subscriber) {
    guard_value((), || {
        if !s.is_null() {
            // SAFETY: made by Box::into_raw in open, given back once.
            drop(unsafe { Box::from_raw(s) });
        }
        Ok(())
    })
}

// ---------------------------------------------------------------------------------------------
// Status and camera list

/// A camera's state as its daemon publishes it (once a second).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct pinhole_camera_status {
    /// "starting", "streaming", "waiting for the device", "failed", "stopped"; NUL-terminated.
    pub state: [c_char; 32],
    /// Why it is waiting or failed ("" otherwise); NUL-terminated.
    pub reason: [c_char; 168],
    /// Frames published per second over the last interval.
    pub fps: f64,
    pub frames_published: u64,
    /// Frames the pipeline dropped (it fell behind a live camera).
    pub frames_dropped: u64,
    pub driver_dropped: u64,
    pub frames_bad: u64,
    pub reconnects: u64,
    pub restarts: u64,
    /// Seconds since the daemon wrote it.
    pub age_s: f64,
    pub subscribers: u32,
    pub reserved: u32,
}

/// The latest status the daemon published for `camera` into `*out` (waits up to 1.5 s for
/// one): 0, or 1 (`PINHOLE_TIMEOUT`, `*out` untouched) when there is none.
///
/// # Safety
/// `camera` is NULL or a NUL-terminated string; `out` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn pinhole_read_status(
    camera: *const c_char,
    out: *mut pinhole_camera_status,
) -> c_int {
    guard(|| {
        // SAFETY: caller's promise.
        let out = unsafe { out_ref(out, "out")? };
        // SAFETY: caller's promise.
        let camera = unsafe { text(camera, "camera")? };
        let Some(st) = share::read_status(camera)? else {
            return Ok(PINHOLE_TIMEOUT);
        };
        let mut status = pinhole_camera_status {
            state: [0; 32],
            reason: [0; 168],
            fps: st.fps,
            frames_published: st.frames_published,
            frames_dropped: st.frames_dropped,
            driver_dropped: st.driver_dropped,
            frames_bad: st.frames_bad,
            reconnects: st.reconnects,
            restarts: st.restarts,
            age_s: st.age_s,
            subscribers: st.subscribers,
            reserved: 0,
        };
        put_text(&mut status.state, &st.state);
        put_text(&mut status.reason, &st.reason);
        *out = status;
        Ok(PINHOLE_OK)
    })
}

/// A camera seen on this machine (`pinhole_list_cameras`).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct pinhole_camera_entry {
    /// NUL-terminated.
    pub camera: [c_char; 68],
    /// Layout version of its services (0 when not a number).
    pub layout_version: u32,
    /// Publishers registered (0: the daemon is gone, subscribers keep the service).
    pub publishers: u32,
    pub subscribers: u32,
}

/// The cameras whose frames services exist, sorted by name. `*n` on input: room in `out` (may
/// be NULL when 0); on output: how many cameras there are. When `out` is too small, returns
/// `PINHOLE_ERR_BUFFER_TOO_SMALL` with `*n` set to the count and writes nothing else.
///
/// # Safety
/// `out` has room for `*n` entries; `n` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn pinhole_list_cameras(
    out: *mut pinhole_camera_entry,
    n: *mut usize,
) -> c_int {
    guard(|| {
        // SAFETY: caller's promise.
        let n = unsafe { out_ref(n, "n")? };
        if out.is_null() && *n != 0 {
            return Err(invalid(format!("out is NULL but *n is {}", *n)));
        }
        let cameras = share::list_cameras()?;
        if cameras.len() > *n {
            let message = format!(
                "room for {} cameras, {} are published (*n now says so)",
                *n,
                cameras.len()
            );
            *n = cameras.len();
            return Err(Failure(PINHOLE_ERR_BUFFER_TOO_SMALL, message));
        }
        for (i, c) in cameras.iter().enumerate() {
            let mut entry = pinhole_camera_entry {
                camera: [0; 68],
                layout_version: c.layout_version.parse().unwrap_or(0),
                publishers: c.publishers as u32,
                subscribers: c.subscribers as u32,
            };
            put_text(&mut entry.camera, &c.camera);
            // SAFETY: i < cameras.len() <= *n, the room the caller promised.
            unsafe { out.add(i).write(entry) };
        }
        *n = cameras.len();
        Ok(PINHOLE_OK)
    })
}

#[cfg(test)]
mod tests;
