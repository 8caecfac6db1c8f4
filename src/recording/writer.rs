//! The recorder: a live camera's frames into a recording directory that `replay` and
//! `develop` read (DNG frames plus `recording.toml`).
//!
//! Why this shape:
//! - **The camera never waits for the disk.** [`Recorder::push`] copies a frame out of the
//!   driver's buffer into a pooled buffer and queues it; a writer thread encodes and writes.
//!   The pool is made once (from the first frame's size or [`RecorderOptions::frame_size`]) and
//!   buffers go round between the two threads, so memory is bounded and steady-state pushes do
//!   not allocate. When the disk falls behind and every buffer is queued, the new frame is
//!   dropped and counted ([`Pushed::Dropped`]); the queued frames are already committed to the
//!   recording in order, so the incoming one is the one to go (the live-source rule of
//!   ARCHITECTURE.md, drop and count, applied at the recorder's own queue).
//! - **Nothing half-written ever carries a frame's name.** A frame is written to
//!   `frame_NNNNNN.dng.tmp`, flushed, and renamed; the index is replaced whole (temp + rename)
//!   every [`RecorderOptions::index_interval`] or [`RecorderOptions::index_every`] frames and at
//!   the end, and only ever lists renamed frames. A recorder killed at any point leaves a
//!   recording that opens (its last index) with every listed frame complete.
//! - **A full disk ends the recording, not the program.** On any write error (ENOSPC, EIO) the
//!   writer removes the partial temp file (which also gives the index room), rewrites the
//!   index of the finished frames with `status = "failed: ..."`, and stops; `push` then returns
//!   that error and [`Recorder::finish`] reports it. If even the index cannot be written, the
//!   previous one stays, listing a prefix of the finished frames.
//!
//! - **Every frame opens in any raw developer.** Besides the samples, each DNG says what a
//!   developer needs to show the frame as the camera saw it (`raw::writer` writes the tags):
//!   the sensor's black and white levels ([`RecorderOptions::black_level`], `white_level`, else
//!   the frame's), its colour matrix ([`RecorderOptions::color_matrix`] with its illuminant,
//!   else the frame's, else `raw::writer::FALLBACK_COLOR_MATRIX`, which says "the camera's RGB
//!   is linear sRGB", the assumption pinhole's ISP makes without a matrix), the white balance
//!   in force as AsShotNeutral (the frame's [`FrameStamp::wb_gains`], else
//!   [`RecorderOptions::wb_gains`], else the frame's own AsShotNeutral, else 1, 1, 1, which means
//!   "no white balance in force", what the ISP's default as-shot balance applies to a camera
//!   that reports none), exposure time and gain as applied to the frame, and its wall-clock
//!   capture time ([`FrameStamp::wall_ns`], else derived from the monotonic timestamp). Which
//!   fallbacks a recording took is in [`RecordReport::notes`], for `record` to say.
//!
//! Frames are stored as uncompressed DNGs with samples packed at the sensor's bit depth (a
//! 10-bit 1920x1080 frame is 2.6 MB; 30 fps is 78 MB/s). Measured with
//! `examples/record_throughput.rs` on a shared 2-core VM: about 75-85 frames/s (200 MB/s) to
//! tmpfs. Durability is batched: frames are flushed with one `syncfs` before each index that
//! lists them (not one fsync per frame), which took the work disk from 41 to 61 frames/s flat
//! out and from 40 drops in 300 frames at 30 fps to none, with both cores busy compiling.

use super::{
    sync_dir, write_index_file, IndexFile, IndexFrame, INDEX_FILE, STATUS_COMPLETE,
    STATUS_RECORDING, TEMP_SUFFIX,
};
use crate::frame::{ColorMatrix, RawFrame, RawImage, RawMeta, SampleLayout};
use crate::raw::{encode_dng_into, DngWriteOptions};
use crate::{Error, Result};
use crossbeam::channel::{bounded, Receiver, Sender, TryRecvError, TrySendError};
use std::fmt::Write as _;
use std::io::{self, Write as _};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How to record.
#[derive(Clone, Debug)]
pub struct RecorderOptions {
    /// Camera name for the index and the DNGs' UniqueCameraModel; empty takes the first
    /// frame's `meta.camera`.
    pub camera: String,
    /// The sensor's name (e.g. `imx219`), the DNGs' Model; None writes the camera name.
    pub sensor: Option<String>,
    /// The sensor's colour matrix, DNG's ColorMatrix1 convention: XYZ to camera-native RGB,
    /// 3x3 row-major, for the illuminant [`RecorderOptions::illuminant`]. None keeps the
    /// frame's matrices, and a frame without one gets `raw::writer::FALLBACK_COLOR_MATRIX`.
    pub color_matrix: Option<[f32; 9]>,
    /// CalibrationIlluminant1 of `color_matrix`, an EXIF LightSource code (21 = D65, 17 =
    /// standard light A, 23 = D50).
    pub illuminant: u16,
    /// The sensor's black level per 2x2 CFA position, row-major (`[b; 4]` for one level), at
    /// the frame's bit depth; None keeps the frame's.
    pub black_level: Option<[f32; 4]>,
    /// The sensor's white (saturation) level at the frame's bit depth; None keeps the frame's
    /// (`2^bits - 1` from a V4L2 source).
    pub white_level: Option<f32>,
    /// White-balance gains (R, G, B) in force for the whole recording (e.g. the config's manual
    /// gains), for frames whose [`FrameStamp::wb_gains`] is None.
    pub wb_gains: Option<[f32; 3]>,
    /// Where the frames come from, for the index (e.g. `/dev/video0 (vivid, platform:vivid-000)`).
    pub source: Option<String>,
    /// The camera's pixel format, for the index (e.g. `RG10`).
    pub format: Option<String>,
    /// The frame rate asked of the camera, for the index (replay paces by timestamps).
    pub fps: Option<f64>,
    /// A calibration file (camera_info YAML) to copy into the recording and name in its index.
    pub calibration: Option<PathBuf>,
    /// Frame buffers in the pool: how many frames may wait for the disk before new ones are
    /// dropped (at least 1). Each holds `width * height` u16 samples.
    pub buffers: usize,
    /// Allocate the pool in [`Recorder::create`] for frames of this width x height; the first
    /// frame must then have this size. Without it the pool is made at the first push.
    pub frame_size: Option<(usize, usize)>,
    /// Rewrite the index at least this often while recording (the rewrite interval also grows
    /// to 20 times the last rewrite's duration, so a long recording's index, which is
    /// rewritten whole, never costs more than 5% of the writer's time).
    pub index_interval: Duration,
    /// ... or after this many new frames, whichever comes first.
    pub index_every: u64,
    /// Flush each frame's data before renaming it into place, and the directory before each
    /// index that names new frames, so that after a power cut the index still only names
    /// complete frames. Off, a crash of the recorder alone is still safe (the kernel keeps
    /// what was written), a power cut may lose or tear recent frames.
    pub sync: bool,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self {
            camera: String::new(),
            sensor: None,
            color_matrix: None,
            illuminant: crate::raw::writer::ILLUMINANT_D65,
            black_level: None,
            white_level: None,
            wb_gains: None,
            source: None,
            format: None,
            fps: None,
            calibration: None,
            buffers: 8,
            frame_size: None,
            index_interval: Duration::from_secs(1),
            index_every: 30,
            sync: true,
        }
    }
}

/// What the driver says about a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameStamp {
    /// Capture time, the driver's CLOCK_MONOTONIC timestamp; must increase from frame to frame.
    pub timestamp_ns: u64,
    /// The driver's frame sequence number (gaps are frames it dropped).
    pub sequence: u64,
    /// Exposure time; None takes the image's `meta.exposure_s`.
    pub exposure_s: Option<f32>,
    /// Analogue gain (1.0 = unity); None takes the image's `meta.gain`.
    pub gain: Option<f32>,
    /// White-balance gains (R, G, B, as the ISP applies them to camera RGB) in force for this
    /// frame, e.g. an auto white balance's; AsShotNeutral is their inverse with green 1.
    /// None takes [`RecorderOptions::wb_gains`].
    pub wb_gains: Option<[f32; 3]>,
    /// Wall-clock capture time in ns since the Unix epoch, for the DNG's dates. None: the
    /// recorder dates the frame at push time less its age on CLOCK_MONOTONIC (so
    /// `timestamp_ns` should be a CLOCK_MONOTONIC stamp, as V4L2's are; one that is in the
    /// future or over a minute old is not, and its frame is dated at push time).
    pub wall_ns: Option<u64>,
}

/// What became of a pushed frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pushed {
    /// Copied and queued for writing.
    Queued,
    /// Every buffer was waiting for the disk; the frame was not recorded (counted).
    Dropped,
}

/// What a recording came to.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecordReport {
    pub dir: PathBuf,
    /// Frames written completely and listed in the final index.
    pub frames_written: u64,
    /// Frames refused by `push` because the queue was full.
    pub frames_dropped: u64,
    /// Frames queued but not written because writing had already failed.
    pub frames_lost: u64,
    /// Bytes of the frame files written.
    pub bytes_written: u64,
    /// Driver sequence numbers missing between written frames (the driver's drops, the
    /// recorder's, and frames lost to an error).
    pub sequence_gaps: u64,
    pub first_timestamp_ns: Option<u64>,
    pub last_timestamp_ns: Option<u64>,
    /// How many times the index was written.
    pub index_writes: u64,
    /// The index, when at least one frame was written (the directory is then a recording).
    pub index: Option<PathBuf>,
    /// Why writing stopped early, or why the final index could not be written.
    pub error: Option<String>,
    /// What the DNGs say in the absence of the recorder being told (the colour-matrix and
    /// white-balance fallbacks taken), one sentence each; empty when nothing fell back.
    pub notes: Vec<String>,
}

/// Records frames into a directory; see the module documentation.
pub struct Recorder {
    dir: PathBuf,
    opts: RecorderOptions,
    queue: Option<Sender<Msg>>,
    free: Receiver<Slot>,
    free_return: Sender<Slot>,
    thread: Option<JoinHandle<RecordReport>>,
    shared: Arc<Shared>,
    shape: Option<Shape>,
    pool_made: bool,
    next_number: u64,
    last_timestamp: Option<u64>,
    queued: u64,
    dropped: u64,
    notes: Vec<String>,
}

/// Failure state the writer thread publishes to `push`.
struct Shared {
    failed: AtomicBool,
    /// The failing file, the error kind and its message.
    error: Mutex<Option<(PathBuf, io::ErrorKind, String)>>,
    dropped: AtomicU64,
}

impl Shared {
    fn error(&self) -> Option<Error> {
        if !self.failed.load(Ordering::Acquire) {
            return None;
        }
        let guard = self.error.lock().unwrap_or_else(|p| p.into_inner());
        let (path, kind, msg) = guard.clone()?;
        Some(Error::io(path, io::Error::new(kind, msg)))
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Shape {
    width: usize,
    height: usize,
    layout: SampleLayout,
    bits: u8,
}

impl std::fmt::Display for Shape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let layout = match self.layout {
            SampleLayout::Cfa(p) => p.name(),
            SampleLayout::Mono => "mono",
            SampleLayout::LinearRgb => "linear RGB",
        };
        write!(
            f,
            "{}x{} {layout} {}-bit",
            self.width, self.height, self.bits
        )
    }
}

struct Slot {
    data: Vec<u16>,
    stamp: FrameStamp,
    number: u64,
}

struct Start {
    meta: RawMeta,
    shape: Shape,
    /// AsShotNeutral for frames without white-balance gains of their own.
    neutral: [f32; 3],
}

enum Msg {
    Start(Box<Start>),
    Frame(Slot),
}

impl Recorder {
    /// Creates `dir` (or takes an existing empty one), copies the calibration file into it and
    /// starts the writer thread. A directory that already holds anything is refused, so a
    /// recording never mixes with another.
    pub fn create(dir: &Path, opts: RecorderOptions) -> Result<Recorder> {
        if opts.buffers == 0 {
            return Err(Error::Invalid(
                "the recorder needs at least one frame buffer (buffers = 0)".into(),
            ));
        }
        if let Some(fps) = opts.fps.filter(|f| !(f.is_finite() && *f > 0.0)) {
            return Err(Error::Invalid(format!(
                "frame rate {fps} is not a positive number"
            )));
        }
        check_sensor_options(&opts)?;
        match std::fs::read_dir(dir) {
            Ok(mut entries) => {
                if entries.next().is_some() {
                    return Err(Error::format(
                        dir,
                        "already exists and is not empty; a recording goes into a new or empty \
                         directory (choose another output directory or move this one away)",
                    ));
                }
            }
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
            }
            Err(_) if dir.exists() && !dir.is_dir() => {
                return Err(Error::format(dir, "exists and is not a directory"));
            }
            Err(e) => return Err(Error::io(dir, e)),
        }
        let calibration = match &opts.calibration {
            Some(src) => {
                let name = src
                    .file_name()
                    .and_then(|n| n.to_str())
                    .filter(|n| *n != INDEX_FILE && !n.ends_with(TEMP_SUFFIX))
                    .unwrap_or("camera_info.yaml")
                    .to_string();
                let dst = dir.join(&name);
                std::fs::copy(src, &dst).map_err(|e| Error::io(src, e))?;
                Some(name)
            }
            None => None,
        };

        let n = opts.buffers;
        // One more than the pool: the Start message goes first.
        let (queue, frames) = bounded::<Msg>(n + 1);
        let (free_return, free) = bounded::<Slot>(n);
        let shared = Arc::new(Shared {
            failed: AtomicBool::new(false),
            error: Mutex::new(None),
            dropped: AtomicU64::new(0),
        });
        let mut pool_made = false;
        if let Some((w, h)) = opts.frame_size {
            if w == 0 || h == 0 || (w as u64 * h as u64) > crate::raw::dng::MAX_PIXELS {
                return Err(Error::Invalid(format!(
                    "frame size {w}x{h} is not recordable"
                )));
            }
            make_pool(&free_return, n, w * h);
            pool_made = true;
        }
        let writer = Writer {
            dir: dir.to_path_buf(),
            index: IndexFile {
                camera: String::new(),
                calibration,
                source: opts.source.clone(),
                format: opts.format.clone(),
                fps: opts.fps,
                ..IndexFile::default()
            },
            frame: None,
            dng: DngWriteOptions {
                software: "pinhole record".into(),
                model: opts.sensor.clone().unwrap_or_default(),
                ..DngWriteOptions::default()
            },
            neutral: [1.0; 3],
            out: Vec::new(),
            name: String::new(),
            path: dir.join("frame"),
            tmp: dir.join("frame.tmp"),
            entries: Vec::new(),
            report: RecordReport {
                dir: dir.to_path_buf(),
                ..RecordReport::default()
            },
            sync: opts.sync,
            index_interval: opts.index_interval,
            index_every: opts.index_every.max(1),
            since_index: 0,
            last_index: Instant::now(),
            last_index_cost: Duration::ZERO,
            shared: Arc::clone(&shared),
            free: free_return.clone(),
        };
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || writer.run(frames))
            .map_err(|e| Error::io(dir, e))?;
        Ok(Recorder {
            dir: dir.to_path_buf(),
            opts,
            queue: Some(queue),
            free,
            free_return,
            thread: Some(thread),
            shared,
            shape: None,
            pool_made,
            next_number: 0,
            last_timestamp: None,
            queued: 0,
            dropped: 0,
            notes: Vec::new(),
        })
    }

    /// The recording directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Frames queued so far.
    pub fn queued(&self) -> u64 {
        self.queued
    }

    /// Frames dropped so far because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Copies `image` into a free buffer and queues it; never waits for the disk.
    ///
    /// Errors: once writing has failed, every push returns that failure (an `Error::Io` whose
    /// kind is the original's, e.g. `StorageFull`) and nothing more is recorded. A frame whose
    /// size, layout or bit depth differs from the first, or whose timestamp is not after the
    /// last queued frame's, is refused with `Error::Invalid`; the recording goes on.
    pub fn push(&mut self, image: &RawImage<'_>, stamp: FrameStamp) -> Result<Pushed> {
        if let Some(e) = self.shared.error() {
            return Err(e);
        }
        image.check()?;
        let shape = Shape {
            width: image.width,
            height: image.height,
            layout: image.layout,
            bits: image.meta.bits_per_sample,
        };
        match self.shape {
            None => self.start(image, shape, &stamp)?,
            Some(s) if s != shape => {
                return Err(Error::Invalid(format!(
                    "the frame changed mid-recording from {s} to {shape}; a recording holds one \
                     frame size and format, start a new one"
                )))
            }
            Some(_) => {}
        }
        if let Some(last) = self.last_timestamp.filter(|&t| stamp.timestamp_ns <= t) {
            return Err(Error::Invalid(format!(
                "frame timestamp {} ns (sequence {}) is not after the previous frame's {last} ns; \
                 timestamps must increase, the frame was not recorded",
                stamp.timestamp_ns, stamp.sequence
            )));
        }
        let mut slot = match self.free.try_recv() {
            Ok(s) => s,
            Err(TryRecvError::Empty) => return Ok(self.drop_frame()),
            Err(TryRecvError::Disconnected) => return Err(self.writer_gone()),
        };
        let row = image.row_len();
        slot.data.resize(row * image.height, 0);
        for (y, out) in slot.data.chunks_exact_mut(row).enumerate() {
            image.row_into(y, out);
        }
        slot.stamp = stamp;
        if stamp.wall_ns.is_none() {
            slot.stamp.wall_ns = Some(wall_clock_of(stamp.timestamp_ns));
        }
        slot.number = self.next_number;
        let queue = self.queue.as_ref().ok_or_else(|| self.writer_gone())?;
        match queue.try_send(Msg::Frame(slot)) {
            Ok(()) => {}
            Err(TrySendError::Full(Msg::Frame(slot))) => {
                // Cannot happen (the queue holds every buffer); keep the buffer anyway.
                let _ = self.free_return.try_send(slot);
                return Ok(self.drop_frame());
            }
            Err(TrySendError::Full(_)) => return Ok(self.drop_frame()),
            Err(TrySendError::Disconnected(_)) => {
                return Err(self.shared.error().unwrap_or_else(|| self.writer_gone()))
            }
        }
        self.next_number += 1;
        self.queued += 1;
        self.last_timestamp = Some(stamp.timestamp_ns);
        Ok(Pushed::Queued)
    }

    /// Writes what is queued, the final index, and stops the writer thread. A write failure is
    /// in the report's `error` (the frames before it are a valid recording); `Err` means the
    /// writer thread itself died.
    pub fn finish(mut self) -> Result<RecordReport> {
        self.stop()
    }

    fn stop(&mut self) -> Result<RecordReport> {
        self.queue = None;
        let thread = self
            .thread
            .take()
            .ok_or_else(|| Error::Invalid("the recorder was already finished".into()))?;
        let mut report = thread.join().map_err(|_| {
            Error::Invalid(format!(
                "the recorder's writer thread for {} panicked; the frames of its last index \
                 are complete",
                self.dir.display()
            ))
        })?;
        report.frames_dropped = self.dropped;
        report.notes = std::mem::take(&mut self.notes);
        Ok(report)
    }

    /// What the DNGs say about the sensor and the white balance when the recorder was not told
    /// (see [`RecordReport::notes`]).
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    fn start(&mut self, image: &RawImage<'_>, shape: Shape, first: &FrameStamp) -> Result<()> {
        if matches!(shape.layout, SampleLayout::LinearRgb) {
            return Err(Error::Unsupported(
                "recording LinearRgb frames; the recorder writes Bayer (CFA) and mono frames"
                    .into(),
            ));
        }
        if !(8..=16).contains(&shape.bits) {
            return Err(Error::Invalid(format!(
                "bits_per_sample {} is outside 8..=16",
                shape.bits
            )));
        }
        if let Some((w, h)) = self.opts.frame_size {
            if (w, h) != (shape.width, shape.height) {
                return Err(Error::Invalid(format!(
                    "the recorder was made for {w}x{h} frames, the first frame is {}x{}",
                    shape.width, shape.height
                )));
            }
        }
        let mut meta = image.meta.clone();
        if !self.opts.camera.is_empty() {
            meta.camera = self.opts.camera.clone();
        } else if meta.camera.is_empty() {
            meta.camera = "unknown camera".into();
        }
        let max = ((1u32 << shape.bits) - 1) as f32;
        if let Some(b) = self.opts.black_level {
            meta.black_level = b;
        }
        if let Some(w) = self.opts.white_level {
            meta.white_level = [w; 4];
        }
        if meta.white_level.iter().any(|&w| w > max)
            || meta
                .white_level
                .iter()
                .zip(&meta.black_level)
                .any(|(w, b)| w <= b)
        {
            return Err(Error::Invalid(format!(
                "white level {:?} and black level {:?} do not fit {}-bit frames (black < white                  <= {max} wanted); check the sensor's levels",
                meta.white_level, meta.black_level, shape.bits
            )));
        }
        let mut notes = Vec::new();
        let colour = !matches!(shape.layout, SampleLayout::Mono);
        if let Some(m) = self.opts.color_matrix {
            meta.color_matrices = vec![ColorMatrix {
                illuminant: self.opts.illuminant,
                xyz_to_camera: [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]],
            }];
        } else if colour && meta.color_matrices.is_empty() {
            notes.push(
                "no colour matrix for this sensor: the DNGs carry the XYZ(D65)->linear sRGB \
                 fallback (ColorMatrix1, D65), so raw developers show the camera's RGB as sRGB, \
                 as pinhole's ISP does without a matrix"
                    .to_string(),
            );
        }
        let neutral = match (self.opts.wb_gains, meta.as_shot_neutral) {
            (Some(g), _) => neutral_of(g).unwrap_or([1.0; 3]),
            (None, Some(n)) => n,
            (None, None) => {
                if colour && first.wb_gains.is_none() {
                    notes.push(
                        "no white-balance gains given: AsShotNeutral is 1, 1, 1 (no white \
                         balance in force), as pinhole's as-shot balance does for this camera"
                            .to_string(),
                    );
                }
                [1.0; 3]
            }
        };
        if !colour {
            meta.as_shot_neutral = None;
            meta.color_matrices.clear();
        }
        let queue = self.queue.as_ref().ok_or_else(|| self.writer_gone())?;
        queue
            .try_send(Msg::Start(Box::new(Start {
                meta,
                shape,
                neutral,
            })))
            .map_err(|_| self.writer_gone())?;
        self.notes = notes;
        if !self.pool_made {
            make_pool(
                &self.free_return,
                self.opts.buffers,
                image.row_len() * shape.height,
            );
            self.pool_made = true;
        }
        self.shape = Some(shape);
        Ok(())
    }

    fn drop_frame(&mut self) -> Pushed {
        self.dropped += 1;
        self.shared.dropped.store(self.dropped, Ordering::Relaxed);
        Pushed::Dropped
    }

    fn writer_gone(&self) -> Error {
        Error::Invalid(format!(
            "the recorder's writer thread for {} stopped unexpectedly",
            self.dir.display()
        ))
    }
}

impl Drop for Recorder {
    /// A recorder dropped without `finish` still writes its queue and final index.
    fn drop(&mut self) {
        if self.thread.is_some() {
            let _ = self.stop();
        }
    }
}

/// Refuses sensor values no DNG could carry (the frame's bit depth is checked at the first push).
fn check_sensor_options(opts: &RecorderOptions) -> Result<()> {
    if let Some(m) = opts.color_matrix {
        let det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6])
            + m[2] * (m[3] * m[7] - m[4] * m[6]);
        if m.iter().any(|v| !v.is_finite()) || !det.is_normal() {
            return Err(Error::Invalid(format!(
                "colour matrix {m:?} is singular or not finite; a DNG colour matrix maps XYZ \
                 to camera RGB and must be invertible"
            )));
        }
    }
    if let Some(b) = opts
        .black_level
        .filter(|b| b.iter().any(|v| !(v.is_finite() && *v >= 0.0)))
    {
        return Err(Error::Invalid(format!(
            "black level {b:?} has a value that is not a non-negative number"
        )));
    }
    if let Some(w) = opts.white_level.filter(|w| !(w.is_finite() && *w > 0.0)) {
        return Err(Error::Invalid(format!(
            "white level {w} is not a positive number"
        )));
    }
    if let Some(g) = opts.wb_gains.filter(|g| neutral_of(*g).is_none()) {
        return Err(Error::Invalid(format!(
            "white-balance gains {g:?} must be three positive numbers"
        )));
    }
    Ok(())
}

/// AsShotNeutral of white-balance gains: their inverse, green 1; None unless all are positive.
fn neutral_of(g: [f32; 3]) -> Option<[f32; 3]> {
    g.iter()
        .all(|v| v.is_finite() && *v > 0.0)
        .then(|| [g[1] / g[0], 1.0, g[1] / g[2]])
}

/// Wall-clock time of a CLOCK_MONOTONIC stamp: now, less the frame's age on that clock. A
/// stamp in the future or over a minute old is not CLOCK_MONOTONIC (no driver holds a frame
/// that long), so the frame is dated now rather than at some unrelated instant.
fn wall_clock_of(monotonic_ns: u64) -> u64 {
    let (wall, mono) = (crate::clock::wall_ns(), crate::clock::monotonic_ns());
    let age = mono
        .checked_sub(monotonic_ns)
        .filter(|&a| a <= 60_000_000_000)
        .unwrap_or(0);
    wall.saturating_sub(age)
}

fn make_pool(free: &Sender<Slot>, n: usize, samples: usize) {
    for _ in 0..n {
        let slot = Slot {
            data: Vec::with_capacity(samples),
            stamp: FrameStamp::default(),
            number: 0,
        };
        // The channel holds exactly the pool.
        let _ = free.try_send(slot);
    }
}

/// One written frame, as the index will list it.
struct Entry {
    number: u64,
    stamp: FrameStamp,
}

/// The writer thread's state.
struct Writer {
    dir: PathBuf,
    /// Top-level index fields (its `frames` are filled from `entries` when written).
    index: IndexFile,
    /// The recording's frame: the pooled samples are swapped in while a frame is encoded.
    frame: Option<RawFrame>,
    dng: DngWriteOptions,
    /// AsShotNeutral of frames without white-balance gains of their own.
    neutral: [f32; 3],
    out: Vec<u8>,
    name: String,
    path: PathBuf,
    tmp: PathBuf,
    entries: Vec<Entry>,
    report: RecordReport,
    sync: bool,
    index_interval: Duration,
    index_every: u64,
    since_index: u64,
    last_index: Instant,
    last_index_cost: Duration,
    shared: Arc<Shared>,
    free: Sender<Slot>,
}

impl Writer {
    fn run(mut self, frames: Receiver<Msg>) -> RecordReport {
        for msg in frames {
            match msg {
                Msg::Start(s) => {
                    self.index.camera = s.meta.camera.clone();
                    self.neutral = s.neutral;
                    self.frame = Some(RawFrame {
                        width: s.shape.width,
                        height: s.shape.height,
                        layout: s.shape.layout,
                        data: Vec::new(),
                        meta: s.meta,
                    });
                }
                Msg::Frame(mut slot) => {
                    if self.report.error.is_some() {
                        self.report.frames_lost += 1;
                    } else if let Err((path, e)) = self.write_frame(&mut slot) {
                        self.fail(path, e);
                    } else if self.index_due() {
                        // On failure the previous index is intact; the next frame tries again.
                        let _ = self.write_index(STATUS_RECORDING);
                    }
                    let _ = self.free.try_send(slot);
                }
            }
        }
        self.close()
    }

    fn write_frame(&mut self, slot: &mut Slot) -> std::result::Result<(), (PathBuf, io::Error)> {
        let frame = self
            .frame
            .as_mut()
            .expect("the Start message precedes every frame");
        let (exposure, gain) = (frame.meta.exposure_s, frame.meta.gain);
        std::mem::swap(&mut frame.data, &mut slot.data);
        // A driver's 0 or NaN means "unknown"; the index refuses non-positive values.
        let known = |v: Option<f32>| v.filter(|v| v.is_finite() && *v > 0.0);
        frame.meta.exposure_s = known(slot.stamp.exposure_s.or(exposure));
        frame.meta.gain = known(slot.stamp.gain.or(gain));
        let (frame_exposure, frame_gain) = (frame.meta.exposure_s, frame.meta.gain);
        if !matches!(frame.layout, SampleLayout::Mono) {
            // The frame's own gains, else the recording's (an invalid one counts as none).
            frame.meta.as_shot_neutral = Some(
                slot.stamp
                    .wb_gains
                    .and_then(neutral_of)
                    .unwrap_or(self.neutral),
            );
        }
        self.dng.capture_unix_ns = slot.stamp.wall_ns;
        self.dng.monotonic_ns = Some(slot.stamp.timestamp_ns);
        self.dng.sequence = Some(slot.stamp.sequence);
        let encoded = encode_dng_into(frame, &self.dng, &mut self.out);
        std::mem::swap(&mut frame.data, &mut slot.data);
        frame.meta.exposure_s = exposure;
        frame.meta.gain = gain;

        self.name.clear();
        let _ = write!(self.name, "frame_{:06}.dng", slot.number);
        self.path.set_file_name(&self.name);
        self.name.push_str(TEMP_SUFFIX);
        self.tmp.set_file_name(&self.name);
        if let Err(e) = encoded {
            let msg = format!("frame {} cannot be stored as DNG: {e}", slot.number);
            return Err((
                self.path.clone(),
                io::Error::new(io::ErrorKind::InvalidData, msg),
            ));
        }
        // Not synced here: `write_index` flushes every frame it lists with one syncfs before
        // the index that names them, so the disk sees one flush per index, not per frame.
        let written = (|| {
            let mut f = std::fs::File::create(&self.tmp)?;
            f.write_all(&self.out)?;
            Ok(())
        })();
        if let Err(e) = written {
            let _ = std::fs::remove_file(&self.tmp);
            return Err((self.tmp.clone(), e));
        }
        if let Err(e) = std::fs::rename(&self.tmp, &self.path) {
            let _ = std::fs::remove_file(&self.tmp);
            return Err((self.path.clone(), e));
        }
        let stamp = FrameStamp {
            exposure_s: frame_exposure,
            gain: frame_gain,
            ..slot.stamp
        };
        if let Some(prev) = self.entries.last() {
            let gap = stamp.sequence.saturating_sub(prev.stamp.sequence);
            self.report.sequence_gaps += gap.saturating_sub(1);
        }
        self.entries.push(Entry {
            number: slot.number,
            stamp,
        });
        self.report.frames_written += 1;
        self.report.bytes_written += self.out.len() as u64;
        self.since_index += 1;
        Ok(())
    }

    /// Stops writing after an error: the temp file is already gone, the index of the finished
    /// frames is written (or the previous one stays).
    fn fail(&mut self, path: PathBuf, e: io::Error) {
        let msg = format!(
            "{e}; the recording stopped after {} complete frames",
            self.entries.len()
        );
        let full = Error::io(&path, io::Error::new(e.kind(), msg.clone())).to_string();
        {
            let mut g = self.shared.error.lock().unwrap_or_else(|p| p.into_inner());
            *g = Some((path, e.kind(), msg));
        }
        self.shared.failed.store(true, Ordering::Release);
        let status = format!("failed: {full}");
        self.report.error = Some(full);
        // Say so on disk now (a recorder killed before `finish` leaves this index); if it
        // cannot be written the previous one stays, and `close` tries again and reports.
        if !self.entries.is_empty() {
            let _ = self.write_index(&status);
        }
    }

    fn index_due(&self) -> bool {
        if self.report.index_writes == 0 {
            return true;
        }
        let elapsed = self.last_index.elapsed();
        (self.since_index >= self.index_every || elapsed >= self.index_interval)
            && elapsed >= self.last_index_cost * 20
    }

    fn write_index(&mut self, status: &str) -> Result<()> {
        let started = Instant::now();
        if self.sync {
            // The frames this index names, and their renames, reach the disk before it does.
            sync_filesystem(&self.dir)?;
            sync_dir(&self.dir)?;
        }
        let mut index = std::mem::take(&mut self.index);
        index.status = Some(status.to_string());
        index.frames_dropped = Some(self.shared.dropped.load(Ordering::Relaxed));
        index.frames = self
            .entries
            .iter()
            .map(|e| IndexFrame {
                file: format!("frame_{:06}.dng", e.number),
                timestamp_ns: e.stamp.timestamp_ns,
                sequence: Some(e.stamp.sequence),
                exposure_s: e.stamp.exposure_s,
                gain: e.stamp.gain,
            })
            .collect();
        let result = write_index_file(&self.dir, &index, self.sync);
        index.frames = Vec::new();
        self.index = index;
        let path = result?;
        self.report.index = Some(path);
        self.report.index_writes += 1;
        self.since_index = 0;
        self.last_index = Instant::now();
        self.last_index_cost = started.elapsed();
        Ok(())
    }

    fn close(mut self) -> RecordReport {
        self.report.first_timestamp_ns = self.entries.first().map(|e| e.stamp.timestamp_ns);
        self.report.last_timestamp_ns = self.entries.last().map(|e| e.stamp.timestamp_ns);
        if self.entries.is_empty() {
            return self.report;
        }
        let status = match &self.report.error {
            None => STATUS_COMPLETE.to_string(),
            Some(e) => format!("failed: {e}"),
        };
        if let Err(e) = self.write_index(&status) {
            let listed = if self.report.index_writes > 0 {
                "the previous index stays, listing a prefix of the written frames"
            } else {
                "no index was written, so the directory is not a recording"
            };
            let note = format!("the final index could not be written ({e}); {listed}");
            self.report.error = Some(match self.report.error.take() {
                Some(first) => format!("{first}; {note}"),
                None => note,
            });
        }
        self.report
    }
}

/// Flushes every written file of the filesystem `dir` is on (one syncfs for a batch of frames).
fn sync_filesystem(dir: &Path) -> Result<()> {
    use std::os::fd::AsRawFd;
    let d = std::fs::File::open(dir).map_err(|e| Error::io(dir, e))?;
    // SAFETY: a valid open file descriptor.
    if unsafe { libc::syncfs(d.as_raw_fd()) } != 0 {
        return Err(Error::io(dir, io::Error::last_os_error()));
    }
    Ok(())
}
