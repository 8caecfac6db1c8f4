//! The Python module `pinhole`: the subscriber library of the daemon for Python programs.
//!
//! A `Frame` owns one `HeldFrame` (the iceoryx2 sample, and with it the mapping of the daemon's
//! segment) behind an `Arc`. `frame.image` is a numpy array made by numpy itself from a small
//! owner object's `__array_interface__`: its data pointer is the sample's payload in shared
//! memory, flagged read-only, and its `base` is the owner, which holds another `Arc` of the
//! same `HeldFrame`. So the sample lives while the frame or any of its arrays does, and no
//! array can ever point at a sample that was handed back; `frame.release()` drops the frame's
//! share only. The library counts live `HeldFrame`s per subscriber and refuses a third
//! (`FramesHeld`), which is what the daemon sized its segment for.
//!
//! Every wait (connecting, the next frame, a status) runs with the GIL released, in slices of
//! `SLICE`, between which pending signals are handled so Ctrl-C interrupts a long wait. The
//! Rust subscriber sits in a `Mutex` that is only ever locked with the GIL released, so two
//! Python threads sharing a subscriber take turns instead of deadlocking.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use pinhole::share::{self, Codec, FrameHeader, HeldFrame, SubscribeOptions, FLAG_RESUMED};
use pinhole::Error as LibError;
use pyo3::exceptions::{PyException, PyStopIteration, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyBytes, PyDict, PyList, PyTuple};

pyo3::create_exception!(
    pinhole,
    Error,
    PyException,
    "Base class of every error of the pinhole module; the message says what to do."
);
pyo3::create_exception!(
    pinhole,
    NoSuchCamera,
    Error,
    "Nobody publishes this camera (the message lists the cameras that are published)."
);
pyo3::create_exception!(
    pinhole,
    DaemonGone,
    Error,
    "The daemon publishing the camera stopped or crashed (only with reconnect=False, or from \
     an EncodedSubscriber)."
);
pyo3::create_exception!(
    pinhole,
    AccessDenied,
    Error,
    "This user may not read the daemon's frames; the message names the group to join."
);
pyo3::create_exception!(
    pinhole,
    VersionMismatch,
    Error,
    "The daemon shares frames in another layout version than this package reads."
);
pyo3::create_exception!(
    pinhole,
    FramesHeld,
    Error,
    "The subscriber already holds the most frames it may (two); release one first."
);
pyo3::create_exception!(
    pinhole,
    FrameReleased,
    Error,
    "The frame was released; its attributes can no longer be read."
);

/// A frame's sample, shared by the `Frame` and the `FrameBuffer` of each of its arrays. (The
/// `Mutex` only makes it `Sync`, which a Python object must be: it is locked for a moment when
/// an array is made.)
type Held = Arc<Mutex<HeldFrame>>;

/// The longest the GIL stays released in one go while waiting: Ctrl-C is noticed this soon.
const SLICE: Duration = Duration::from_millis(100);

fn to_py(e: LibError) -> PyErr {
    let message = e.to_string();
    match e {
        LibError::NoSuchCamera { .. } => NoSuchCamera::new_err(message),
        LibError::DaemonGone { .. } => DaemonGone::new_err(message),
        LibError::AccessDenied(_) => AccessDenied::new_err(message),
        LibError::VersionMismatch { .. } => VersionMismatch::new_err(message),
        LibError::FramesHeld { .. } => FramesHeld::new_err(message),
        LibError::Invalid(_) => PyValueError::new_err(message),
        _ => Error::new_err(message),
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // Nothing here panics while holding a lock; if something did, the data is still whole.
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// A timeout argument: `None` (or infinity) waits for ever; negative or NaN is refused.
fn timeout_arg(name: &str, timeout: Option<f64>) -> PyResult<Option<Duration>> {
    match timeout {
        None => Ok(None),
        Some(t) if t.is_nan() || t < 0.0 => Err(PyValueError::new_err(format!(
            "{name}={t}: give a number of seconds >= 0, or None to wait without limit"
        ))),
        // Too large for a Duration (or infinite): as good as for ever.
        Some(t) => Ok(Duration::try_from_secs_f64(t).ok()),
    }
}

/// Why a wait on a subscriber ended without a result.
enum Failure {
    Lib(LibError),
    /// `close()` was called.
    Closed,
}

impl From<LibError> for Failure {
    fn from(e: LibError) -> Self {
        Failure::Lib(e)
    }
}

impl Failure {
    fn into_py(self, camera: &str) -> PyErr {
        match self {
            Failure::Lib(e) => to_py(e),
            Failure::Closed => Error::new_err(format!(
                "this subscriber of camera `{camera}` was closed (close() or the end of its \
                 `with` block); make a new one"
            )),
        }
    }
}

/// Runs `step(slice)` with the GIL released until it yields something or `timeout` is used
/// up, in slices of at most `SLICE` with signal handling in between. `step` waits at most the
/// slice it is given; `Ok(None)` from it means "nothing yet".
fn wait_sliced<T: Send>(
    py: Python<'_>,
    camera: &str,
    timeout: Option<Duration>,
    mut step: impl FnMut(Duration) -> Result<Option<T>, Failure> + Send,
) -> PyResult<Option<T>> {
    let deadline = timeout.and_then(|t| Instant::now().checked_add(t));
    loop {
        let slice = match deadline {
            Some(d) => d.saturating_duration_since(Instant::now()).min(SLICE),
            None => SLICE,
        };
        if let Some(found) = py.detach(|| step(slice)).map_err(|e| e.into_py(camera))? {
            return Ok(Some(found));
        }
        if deadline.is_some_and(|d| Instant::now() >= d) {
            return Ok(None);
        }
        py.check_signals()?;
    }
}

fn numpy_asarray(py: Python<'_>) -> PyResult<&Bound<'_, PyAny>> {
    static ASARRAY: PyOnceLock<Py<PyAny>> = PyOnceLock::new();
    ASARRAY
        .get_or_try_init(py, || {
            Ok::<_, PyErr>(py.import("numpy")?.getattr("asarray")?.unbind())
        })
        .map(|f| f.bind(py))
}

/// A float64 numpy array of `values` in `shape`.
fn float_array<'py>(
    py: Python<'py>,
    values: &[f64],
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    let numpy = py.import("numpy")?;
    let array = numpy.call_method1("array", (values.to_vec(), "float64"))?;
    array.call_method1("reshape", (PyTuple::new(py, shape)?,))
}

/// Receives one camera's developed frames from the pinhole daemon, zero-copy.
#[pyclass(module = "pinhole", frozen)]
struct Subscriber {
    camera: String,
    reconnect: bool,
    /// `None` after `close()`.
    inner: Mutex<Option<share::Subscriber>>,
}

impl Subscriber {
    /// Runs `f` on the Rust subscriber with the GIL released (see the module docs).
    fn with<R: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&mut share::Subscriber) -> Result<R, LibError> + Send,
    ) -> PyResult<R> {
        py.detach(|| match lock(&self.inner).as_mut() {
            Some(sub) => f(sub).map_err(Failure::Lib),
            None => Err(Failure::Closed),
        })
        .map_err(|e| e.into_py(&self.camera))
    }

    fn wrap(&self, py: Python<'_>, held: HeldFrame) -> PyResult<Py<Frame>> {
        Py::new(
            py,
            Frame {
                header: *held.header(),
                received_ns: held.received_monotonic_ns(),
                gap: held.gap(),
                first_after_reconnect: held.first_after_reconnect(),
                camera: self.camera.clone(),
                held: Mutex::new(Some(Arc::new(Mutex::new(held)))),
                image: Mutex::new(None),
            },
        )
    }
}

#[pymethods]
impl Subscriber {
    /// Connects to `camera`. With `reconnect` (the default) a daemon that stops, crashes or
    /// restarts is waited for: `next()` returns `None` until it is back, and the first frame
    /// of the new daemon has `first_after_reconnect` set. Without it, `next()` raises
    /// `DaemonGone` once the daemon is gone.
    #[new]
    #[pyo3(signature = (camera, *, reconnect = true))]
    fn new(py: Python<'_>, camera: String, reconnect: bool) -> PyResult<Self> {
        let sub = py
            .detach(|| share::Subscriber::connect_with(&camera, SubscribeOptions { reconnect }))
            .map_err(to_py)?;
        Ok(Self {
            camera,
            reconnect,
            inner: Mutex::new(Some(sub)),
        })
    }

    #[getter]
    fn camera(&self) -> &str {
        &self.camera
    }

    #[getter]
    fn reconnect(&self) -> bool {
        self.reconnect
    }

    /// The camera model as a dict, or `None` if the daemon has not published one (waiting up
    /// to `timeout` seconds for it; connecting already waited briefly).
    #[pyo3(signature = (timeout = 0.0))]
    fn camera_info<'py>(
        &self,
        py: Python<'py>,
        timeout: Option<f64>,
    ) -> PyResult<Option<Bound<'py, PyDict>>> {
        let timeout = timeout_arg("timeout", timeout)?;
        let info = if timeout == Some(Duration::ZERO) {
            self.with(py, |s| s.camera_info())?
        } else {
            wait_sliced(py, &self.camera, timeout, |slice| {
                match lock(&self.inner).as_mut() {
                    Some(s) => Ok(s.wait_camera_info(slice)?),
                    None => Err(Failure::Closed),
                }
            })?
        };
        let Some(info) = info else { return Ok(None) };
        let d = PyDict::new(py);
        d.set_item("width", info.width)?;
        d.set_item("height", info.height)?;
        d.set_item("distortion_model", &info.distortion_model)?;
        d.set_item("calibration_id", info.calibration_id)?;
        d.set_item("K", float_array(py, &info.k, &[3, 3])?)?;
        d.set_item("D", float_array(py, &info.d, &[info.d.len()])?)?;
        d.set_item("R", float_array(py, &info.r, &[3, 3])?)?;
        d.set_item("P", float_array(py, &info.p, &[3, 4])?)?;
        Ok(Some(d))
    }

    /// The next frame, waiting up to `timeout` seconds (`None`: until one comes); `None` when
    /// the time is up. The GIL is released while waiting.
    #[pyo3(signature = (timeout = None))]
    fn next(&self, py: Python<'_>, timeout: Option<f64>) -> PyResult<Option<Py<Frame>>> {
        let timeout = timeout_arg("timeout", timeout)?;
        let reconnect = self.reconnect;
        let got = wait_sliced(py, &self.camera, timeout, |slice| {
            let mut guard = lock(&self.inner);
            let sub = guard.as_mut().ok_or(Failure::Closed)?;
            match sub.next_held(slice) {
                // Reported once by the library; the next calls wait for the daemon to return.
                Err(LibError::DaemonGone { .. }) if reconnect => Ok(None),
                other => Ok(other?),
            }
        })?;
        got.map(|held| self.wrap(py, held)).transpose()
    }

    /// The next frame if one is queued, else `None`, without waiting.
    fn try_next(&self, py: Python<'_>) -> PyResult<Option<Py<Frame>>> {
        let reconnect = self.reconnect;
        let held = self.with(py, |s| match s.try_next_held() {
            Err(LibError::DaemonGone { .. }) if reconnect => Ok(None),
            other => other,
        })?;
        held.map(|h| self.wrap(py, h)).transpose()
    }

    /// Whether a frame is queued (cheap; for polling before `try_next()`).
    fn has_frame(&self, py: Python<'_>) -> PyResult<bool> {
        self.with(py, |s| s.has_frame())
    }

    /// Frames received so far.
    #[getter]
    fn received(&self, py: Python<'_>) -> PyResult<u64> {
        self.with(py, |s| Ok(s.received()))
    }

    /// Frames the daemon sent that this subscriber missed (it read too slowly).
    #[getter]
    fn dropped(&self, py: Python<'_>) -> PyResult<u64> {
        self.with(py, |s| Ok(s.dropped()))
    }

    /// Times the daemon came back after it was gone.
    #[getter]
    fn reconnects(&self, py: Python<'_>) -> PyResult<u64> {
        self.with(py, |s| Ok(s.reconnects()))
    }

    /// Whether the subscriber is connected to a live daemon, as far as it knows.
    #[getter]
    fn connected(&self, py: Python<'_>) -> PyResult<bool> {
        self.with(py, |s| Ok(s.is_connected()))
    }

    /// Frames of this subscriber alive now (a frame counts until it is released and all its
    /// arrays are gone).
    #[getter]
    fn held_frames(&self, py: Python<'_>) -> PyResult<usize> {
        self.with(py, |s| Ok(s.held_frames()))
    }

    /// Disconnects. Frames (and arrays) taken before stay readable until released.
    fn close(&self, py: Python<'_>) {
        let sub = py.detach(|| lock(&self.inner).take());
        drop(sub);
    }

    fn __enter__(slf: Py<Self>) -> Py<Self> {
        slf
    }

    #[pyo3(signature = (*_exc))]
    fn __exit__(&self, py: Python<'_>, _exc: &Bound<'_, PyTuple>) -> bool {
        self.close(py);
        false
    }

    fn __iter__(slf: Py<Self>) -> Py<Self> {
        slf
    }

    /// Iteration waits for every next frame without limit (Ctrl-C stops it).
    fn __next__(&self, py: Python<'_>) -> PyResult<Py<Frame>> {
        match self.next(py, None)? {
            Some(f) => Ok(f),
            None => Err(PyStopIteration::new_err(())),
        }
    }

    fn __repr__(&self) -> String {
        format!(
            "pinhole.Subscriber({:?}, reconnect={})",
            self.camera,
            if self.reconnect { "True" } else { "False" }
        )
    }
}

/// One developed frame, in the daemon's shared memory until released.
#[pyclass(module = "pinhole", frozen)]
struct Frame {
    header: FrameHeader,
    received_ns: u64,
    gap: u64,
    first_after_reconnect: bool,
    camera: String,
    /// `None` once released.
    held: Mutex<Option<Held>>,
    /// `image`, made on first use.
    image: Mutex<Option<Py<PyAny>>>,
}

impl Frame {
    fn held(&self) -> PyResult<Held> {
        lock(&self.held)
            .clone()
            .ok_or_else(|| self.released_error())
    }

    fn released_error(&self) -> PyErr {
        FrameReleased::new_err(format!(
            "frame {} of camera `{}` was released (frame.release() or the end of its `with` \
             block); read what you need before releasing it, or keep frame.image, which stays \
             valid as long as it exists",
            self.header.sequence, self.camera
        ))
    }

    /// The header, if the frame is not released.
    fn h(&self) -> PyResult<&FrameHeader> {
        if lock(&self.held).is_none() {
            return Err(self.released_error());
        }
        Ok(&self.header)
    }
}

#[pymethods]
impl Frame {
    /// The pixels as a read-only numpy array of shape (height, width, 3), dtype uint8, RGB: a
    /// view of the daemon's shared memory (no copy). It keeps the frame's sample alive for as
    /// long as it exists, also after `release()`.
    #[getter]
    fn image(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        if let Some(a) = lock(&self.image).as_ref() {
            return Ok(a.clone_ref(py));
        }
        let held = self.held()?;
        let owner = Py::new(py, FrameBuffer { frame: held })?;
        let array = numpy_asarray(py)?.call1((owner,))?.unbind();
        // Another thread may have made one meanwhile: keep the first, so `image` is one object.
        let mut slot = lock(&self.image);
        if lock(&self.held).is_none() {
            return Err(self.released_error());
        }
        Ok(slot.get_or_insert(array).clone_ref(py))
    }

    /// Lets go of the frame. Its arrays stay valid (each keeps the sample); the subscriber
    /// counts the frame as held until they are gone too.
    fn release(&self) {
        let held = lock(&self.held).take();
        let image = lock(&self.image).take();
        drop(image);
        drop(held);
    }

    /// Whether `release()` was called (or the `with` block ended).
    #[getter]
    fn released(&self) -> bool {
        lock(&self.held).is_none()
    }

    fn __enter__(slf: Py<Self>) -> Py<Self> {
        slf
    }

    #[pyo3(signature = (*_exc))]
    fn __exit__(&self, _exc: &Bound<'_, PyTuple>) -> bool {
        self.release();
        false
    }

    #[getter]
    fn camera(&self) -> &str {
        &self.camera
    }

    /// The source's frame counter.
    #[getter]
    fn sequence(&self) -> PyResult<u64> {
        Ok(self.h()?.sequence)
    }

    /// CLOCK_MONOTONIC at capture, ns: comparable with `time.monotonic_ns()`.
    #[getter]
    fn timestamp_ns(&self) -> PyResult<u64> {
        Ok(self.h()?.capture_monotonic_ns)
    }

    /// Wall clock at capture, ns since the Unix epoch (comparable with `time.time_ns()`).
    #[getter]
    fn wall_time_ns(&self) -> PyResult<u64> {
        Ok(self.h()?.capture_wall_ns)
    }

    /// CLOCK_MONOTONIC when the daemon published the frame, ns.
    #[getter]
    fn publish_ns(&self) -> PyResult<u64> {
        Ok(self.h()?.publish_monotonic_ns)
    }

    /// CLOCK_MONOTONIC when this subscriber took the frame, ns.
    #[getter]
    fn received_ns(&self) -> PyResult<u64> {
        self.h()?;
        Ok(self.received_ns)
    }

    /// Capture to receive, ns.
    #[getter]
    fn latency_ns(&self) -> PyResult<u64> {
        Ok(self
            .received_ns
            .saturating_sub(self.h()?.capture_monotonic_ns))
    }

    /// Publish to receive, ns (the transport's share of the latency).
    #[getter]
    fn transport_latency_ns(&self) -> PyResult<u64> {
        Ok(self
            .received_ns
            .saturating_sub(self.h()?.publish_monotonic_ns))
    }

    /// Frames missed just before this one (the subscriber read too slowly).
    #[getter]
    fn gap(&self) -> PyResult<u64> {
        self.h()?;
        Ok(self.gap)
    }

    /// The first frame of a daemon the subscriber reconnected to.
    #[getter]
    fn first_after_reconnect(&self) -> PyResult<bool> {
        self.h()?;
        Ok(self.first_after_reconnect)
    }

    /// The first frame after the camera came back (it vanished or failed).
    #[getter]
    fn resumed(&self) -> PyResult<bool> {
        Ok(self.h()?.flags & FLAG_RESUMED != 0)
    }

    #[getter]
    fn width(&self) -> PyResult<u32> {
        Ok(self.h()?.width)
    }

    #[getter]
    fn height(&self) -> PyResult<u32> {
        Ok(self.h()?.height)
    }

    /// Bytes from one row to the next (always width * 3: rows are packed).
    #[getter]
    fn stride(&self) -> PyResult<u32> {
        Ok(self.h()?.stride)
    }

    /// The calibration the pixels were rectified with (0: not rectified).
    #[getter]
    fn calibration_id(&self) -> PyResult<u64> {
        Ok(self.h()?.calibration_id)
    }

    /// Exposure time in seconds, or `None` when the source does not say.
    #[getter]
    fn exposure(&self) -> PyResult<Option<f32>> {
        Ok(self.h()?.exposure())
    }

    /// Analogue gain, or `None` when the source does not say.
    #[getter]
    fn gain(&self) -> PyResult<Option<f32>> {
        Ok(self.h()?.analog_gain())
    }

    /// White-balance gains applied (R, G, B).
    #[getter]
    fn wb_gains(&self) -> PyResult<(f32, f32, f32)> {
        let g = self.h()?.wb_gains;
        Ok((g[0], g[1], g[2]))
    }

    /// (fx, fy, cx, cy) valid for these pixels, or `None` when unknown.
    #[getter]
    fn intrinsics(&self) -> PyResult<Option<(f64, f64, f64, f64)>> {
        Ok(self
            .h()?
            .rectified_intrinsics()
            .map(|i| (i[0], i[1], i[2], i[3])))
    }

    /// The camera driver's frame counter, or `None` (a replayed recording has none).
    #[getter]
    fn driver_sequence(&self) -> PyResult<Option<u64>> {
        Ok(self.h()?.driver_frame())
    }

    /// Frames the driver dropped since its stream started.
    #[getter]
    fn driver_dropped(&self) -> PyResult<u64> {
        Ok(self.h()?.driver_dropped)
    }

    /// Frames the daemon's pipeline dropped since it started.
    #[getter]
    fn pipeline_dropped(&self) -> PyResult<u64> {
        Ok(self.h()?.pipeline_dropped)
    }

    /// The recording's timestamp of this frame, ns, or `None`.
    #[getter]
    fn recorded_ns(&self) -> PyResult<Option<u64>> {
        Ok(self.h()?.recorded())
    }

    fn __repr__(&self) -> String {
        let h = &self.header;
        let state = if self.released() { " released" } else { "" };
        format!(
            "<pinhole.Frame {} #{} {}x{}{state}>",
            self.camera, h.sequence, h.width, h.height
        )
    }
}

/// The `base` of a frame's numpy arrays: it keeps the sample alive and describes its memory.
#[pyclass(module = "pinhole", frozen)]
struct FrameBuffer {
    frame: Held,
}

#[pymethods]
impl FrameBuffer {
    /// numpy's array interface (version 3): the payload, read-only, packed rows.
    #[getter]
    fn __array_interface__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let frame = lock(&self.frame);
        let h = frame.header();
        let pixels = frame.pixels();
        // The library checked on receipt that rows are packed: stride = width * bytes per pixel.
        let channels = (h.stride / h.width.max(1)) as usize;
        let d = PyDict::new(py);
        d.set_item(
            "shape",
            (h.height as usize, h.width as usize, channels.max(1)),
        )?;
        d.set_item("typestr", "|u1")?;
        d.set_item("data", (pixels.as_ptr() as usize, true))?;
        d.set_item("version", 3)?;
        Ok(d)
    }
}

/// Receives one camera's encoded (JPEG or PNG) stream, which the daemon publishes when its
/// config sets `output.encode`.
#[pyclass(module = "pinhole", frozen)]
struct EncodedSubscriber {
    camera: String,
    codec: Codec,
    /// `None` after `close()`.
    inner: Mutex<Option<share::EncodedSubscriber>>,
}

/// What the encoded stream delivers per frame (copied out of shared memory: small).
struct EncodedCopy {
    header: FrameHeader,
    gap: u64,
    data: Vec<u8>,
}

#[pymethods]
impl EncodedSubscriber {
    #[new]
    #[pyo3(signature = (camera, codec = "jpeg"))]
    fn new(py: Python<'_>, camera: String, codec: &str) -> PyResult<Self> {
        let codec = Codec::parse(codec).ok_or_else(|| {
            PyValueError::new_err(format!("codec {codec:?}: give \"jpeg\" or \"png\""))
        })?;
        let sub = py
            .detach(|| share::EncodedSubscriber::connect(&camera, codec))
            .map_err(to_py)?;
        Ok(Self {
            camera,
            codec,
            inner: Mutex::new(Some(sub)),
        })
    }

    #[getter]
    fn camera(&self) -> &str {
        &self.camera
    }

    /// Disconnects; frames taken before are copies and stay.
    fn close(&self, py: Python<'_>) {
        let sub = py.detach(|| lock(&self.inner).take());
        drop(sub);
    }

    fn __enter__(slf: Py<Self>) -> Py<Self> {
        slf
    }

    #[pyo3(signature = (*_exc))]
    fn __exit__(&self, py: Python<'_>, _exc: &Bound<'_, PyTuple>) -> bool {
        self.close(py);
        false
    }

    #[getter]
    fn codec(&self) -> &'static str {
        self.codec.name()
    }

    /// The next encoded frame, waiting up to `timeout` seconds (`None`: until one comes);
    /// `None` when the time is up. Raises `DaemonGone` when nobody publishes the stream.
    #[pyo3(signature = (timeout = None))]
    fn next(&self, py: Python<'_>, timeout: Option<f64>) -> PyResult<Option<EncodedFrame>> {
        let timeout = timeout_arg("timeout", timeout)?;
        let got = wait_sliced(py, &self.camera, timeout, |slice| {
            let mut guard = lock(&self.inner);
            let sub = guard.as_mut().ok_or(Failure::Closed)?;
            Ok(sub.next_frame(slice)?.map(|f| EncodedCopy {
                header: *f.header(),
                gap: f.gap(),
                data: f.bytes().to_vec(),
            }))
        })?;
        Ok(got.map(|c| EncodedFrame {
            camera: self.camera.clone(),
            codec: self.codec,
            header: c.header,
            gap: c.gap,
            data: PyBytes::new(py, &c.data).unbind(),
        }))
    }

    fn __iter__(slf: Py<Self>) -> Py<Self> {
        slf
    }

    fn __next__(&self, py: Python<'_>) -> PyResult<EncodedFrame> {
        match self.next(py, None)? {
            Some(f) => Ok(f),
            None => Err(PyStopIteration::new_err(())),
        }
    }

    fn __repr__(&self) -> String {
        format!(
            "pinhole.EncodedSubscriber({:?}, codec={:?})",
            self.camera,
            self.codec.name()
        )
    }
}

/// One encoded frame: the file bytes and the raw frame's header fields.
#[pyclass(module = "pinhole", frozen)]
struct EncodedFrame {
    camera: String,
    codec: Codec,
    header: FrameHeader,
    gap: u64,
    data: Py<PyBytes>,
}

#[pymethods]
impl EncodedFrame {
    /// The complete JPEG or PNG file.
    #[getter]
    fn data(&self, py: Python<'_>) -> Py<PyBytes> {
        self.data.clone_ref(py)
    }

    #[getter]
    fn camera(&self) -> &str {
        &self.camera
    }

    #[getter]
    fn codec(&self) -> &'static str {
        self.codec.name()
    }

    #[getter]
    fn sequence(&self) -> u64 {
        self.header.sequence
    }

    #[getter]
    fn timestamp_ns(&self) -> u64 {
        self.header.capture_monotonic_ns
    }

    #[getter]
    fn wall_time_ns(&self) -> u64 {
        self.header.capture_wall_ns
    }

    #[getter]
    fn width(&self) -> u32 {
        self.header.width
    }

    #[getter]
    fn height(&self) -> u32 {
        self.header.height
    }

    #[getter]
    fn calibration_id(&self) -> u64 {
        self.header.calibration_id
    }

    /// Encoded frames missed just before this one.
    #[getter]
    fn gap(&self) -> u64 {
        self.gap
    }

    fn __repr__(&self) -> String {
        format!(
            "<pinhole.EncodedFrame {} #{} {} {}x{}>",
            self.camera,
            self.header.sequence,
            self.codec.name(),
            self.header.width,
            self.header.height
        )
    }
}

/// The daemon's latest status of `camera` as a dict, or `None` if it publishes none.
#[pyfunction]
fn status<'py>(py: Python<'py>, camera: String) -> PyResult<Option<Bound<'py, PyDict>>> {
    let Some(s) = py.detach(|| share::read_status(&camera)).map_err(to_py)? else {
        return Ok(None);
    };
    let d = PyDict::new(py);
    d.set_item("state", s.state)?;
    d.set_item("reason", s.reason)?;
    d.set_item("fps", s.fps)?;
    d.set_item("subscribers", s.subscribers)?;
    d.set_item("frames_published", s.frames_published)?;
    d.set_item("frames_dropped", s.frames_dropped)?;
    d.set_item("driver_dropped", s.driver_dropped)?;
    d.set_item("frames_bad", s.frames_bad)?;
    d.set_item("reconnects", s.reconnects)?;
    d.set_item("restarts", s.restarts)?;
    d.set_item("age_s", s.age_s)?;
    Ok(Some(d))
}

/// The cameras published on this machine (as far as this user may see), sorted by name.
#[pyfunction]
fn list_cameras(py: Python<'_>) -> PyResult<Bound<'_, PyList>> {
    let cameras = py.detach(share::list_cameras).map_err(to_py)?;
    let out = PyList::empty(py);
    for c in cameras {
        let d = PyDict::new(py);
        d.set_item("camera", c.camera)?;
        d.set_item("layout_version", c.layout_version)?;
        d.set_item("publishers", c.publishers)?;
        d.set_item("subscribers", c.subscribers)?;
        out.append(d)?;
    }
    Ok(out)
}

/// The directory holding the daemon's shared memory for this process (`$PINHOLE_IPC_ROOT`,
/// else `/run/pinhole/iceoryx2`, else `/dev/shm/pinhole-<uid>`).
#[pyfunction]
fn ipc_root() -> PyResult<String> {
    let root = share::ipc::root("the IPC root").map_err(to_py)?;
    Ok(root.path.display().to_string())
}

#[pymodule(name = "pinhole")]
fn init(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("LAYOUT_VERSION", share::LAYOUT_VERSION)?;
    m.add("Error", py.get_type::<Error>())?;
    m.add("NoSuchCamera", py.get_type::<NoSuchCamera>())?;
    m.add("DaemonGone", py.get_type::<DaemonGone>())?;
    m.add("AccessDenied", py.get_type::<AccessDenied>())?;
    m.add("VersionMismatch", py.get_type::<VersionMismatch>())?;
    m.add("FramesHeld", py.get_type::<FramesHeld>())?;
    m.add("FrameReleased", py.get_type::<FrameReleased>())?;
    m.add_class::<Subscriber>()?;
    m.add_class::<Frame>()?;
    m.add_class::<FrameBuffer>()?;
    m.add_class::<EncodedSubscriber>()?;
    m.add_class::<EncodedFrame>()?;
    m.add_function(wrap_pyfunction!(status, m)?)?;
    m.add_function(wrap_pyfunction!(list_cameras, m)?)?;
    m.add_function(wrap_pyfunction!(ipc_root, m)?)?;
    Ok(())
}
