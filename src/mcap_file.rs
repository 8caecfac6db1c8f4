//! MCAP files of a camera's frames (`pinhole record --mcap`), with Foxglove's schemas:
//! `foxglove.RawImage` (rgb8), `foxglove.CompressedImage` (jpeg, png) or
//! `foxglove.CompressedVideo` (h264) on `/<camera>/image`, and `foxglove.CameraCalibration` on
//! `/<camera>/calibration` before the first frame and whenever the calibration changes. Log
//! time (and each message's timestamp) is the frame's: a converted recording's own timestamps,
//! else (a camera, a daemon's stream) the capture wall clock. Chunked, zstd, with message and chunk indexes
//! (the `foxglove` crate's MCAP writer, on a `Context` of our own so that no other sink of the
//! process sees these channels, nor we theirs).
//!
//! Write errors: the writer swallows a sink's errors (a log call returns nothing), so the file
//! underneath is a [`TrackedFile`] that keeps the first error; every write checks it and stops
//! with a message naming the file. A full disk or a killed recorder leaves every chunk written
//! before intact, which an MCAP reader's recovery mode (`mcap recover`) reads.

use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use foxglove::bytes::Bytes;
use foxglove::messages::{
    CameraCalibration, CompressedImage, CompressedVideo, RawImage, Timestamp,
};
use foxglove::{Channel, Context, McapCompression, McapWriteOptions, McapWriterHandle};

use crate::error::{Error, Result};
use crate::share::CameraInfoMsg;

/// What goes on a camera's image topic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageKind {
    Raw,
    Jpeg,
    Png,
    H264,
}

/// The first write error of the file, shared by the writer (which hides it) and us.
type ErrorSlot = Arc<Mutex<Option<(std::io::ErrorKind, String)>>>;

/// A file that remembers its first write error and counts the bytes written.
pub struct TrackedFile {
    file: File,
    error: ErrorSlot,
    written: Arc<AtomicU64>,
}

impl TrackedFile {
    fn keep<T>(&self, r: std::io::Result<T>) -> std::io::Result<T> {
        if let Err(e) = &r {
            let mut slot = self.error.lock().unwrap_or_else(|p| p.into_inner());
            if slot.is_none() {
                *slot = Some((e.kind(), e.to_string()));
            }
        }
        r
    }
}

impl Write for TrackedFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let r = self.file.write(buf);
        let r = self.keep(r)?;
        self.written.fetch_add(r as u64, Ordering::Relaxed);
        Ok(r)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        let r = self.file.flush();
        self.keep(r)
    }
}

impl Seek for TrackedFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        let r = self.file.seek(pos);
        self.keep(r)
    }
}

/// An MCAP file being written. Shared by the threads of several cameras (`Arc`): the channels
/// log through the writer's own lock.
pub struct McapFile {
    ctx: Arc<Context>,
    handle: Mutex<Option<McapWriterHandle<BufWriter<TrackedFile>>>>,
    error: ErrorSlot,
    written: Arc<AtomicU64>,
    path: PathBuf,
}

/// What a finished file holds.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct McapSummary {
    pub bytes: u64,
}

impl McapFile {
    /// Creates `path` (refusing an existing file) and writes the MCAP header.
    pub fn create(path: &Path) -> Result<Self> {
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        let error = ErrorSlot::default();
        let written = Arc::new(AtomicU64::new(0));
        let tracked = TrackedFile {
            file,
            error: Arc::clone(&error),
            written: Arc::clone(&written),
        };
        let ctx = Context::new();
        let options = McapWriteOptions::new()
            .compression(Some(McapCompression::Zstd))
            // zstd's fastest level: raw sensor-noisy RGB compresses little at any level, and
            // the default (3) held a 1080p camera below 30 fps on one core.
            .compression_level(1)
            // A raw 1080p frame is one chunk of its own; compressed frames share 4 MiB
            // chunks, which bounds what a killed recorder loses and the writer's memory.
            .chunk_size(Some(4 << 20))
            .use_chunks(true)
            .profile("");
        let handle = ctx
            .mcap_writer_with_options(options)
            .create(BufWriter::with_capacity(1 << 20, tracked))
            .map_err(|e| {
                Error::Invalid(format!("{}: starting the MCAP file: {e}", path.display()))
            })?;
        let me = Self {
            ctx,
            handle: Mutex::new(Some(handle)),
            error,
            written,
            path: path.to_owned(),
        };
        me.check()?;
        Ok(me)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Bytes on disk so far (what the writer has passed to the file).
    pub fn bytes_written(&self) -> u64 {
        self.written.load(Ordering::Relaxed)
    }

    /// The first write error so far, as an error naming the file.
    pub fn check(&self) -> Result<()> {
        let slot = self.error.lock().unwrap_or_else(|p| p.into_inner());
        match &*slot {
            None => Ok(()),
            Some((kind, msg)) => {
                let why = match kind {
                    std::io::ErrorKind::StorageFull => "the disk is full".to_string(),
                    std::io::ErrorKind::FileTooLarge => "the file is at its size limit".into(),
                    _ => msg.clone(),
                };
                Err(Error::Invalid(format!(
                    "{}: writing the MCAP file failed ({why}: {msg}); it holds the chunks \
                     written before, which `mcap recover` reads",
                    self.path.display()
                )))
            }
        }
    }

    /// Writes what the writer holds to the file (the current chunk is closed), so that a
    /// killed recorder loses at most what came after.
    pub fn flush(&self) -> Result<()> {
        if let Some(h) = self
            .handle
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .as_ref()
        {
            let r = h.flush();
            self.check()?;
            r.map_err(|e| Error::Invalid(format!("{}: {e}", self.path.display())))?;
        }
        Ok(())
    }

    /// Writes the summary and index and closes the file. After a write error the file is
    /// left as it is (its complete chunks readable by recovery) and the error returned.
    pub fn finish(&self) -> Result<McapSummary> {
        self.check()?;
        let handle = self.handle.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(h) = handle {
            let r = h.close();
            self.check()?;
            let mut w = r.map_err(|e| {
                Error::Invalid(format!(
                    "{}: finishing the MCAP file: {e}",
                    self.path.display()
                ))
            })?;
            w.flush().map_err(|e| Error::io(&self.path, e))?;
            self.check()?;
            let file = w
                .into_inner()
                .map_err(|e| Error::io(&self.path, e.into_error()))?;
            file.file.sync_all().map_err(|e| Error::io(&self.path, e))?;
        }
        Ok(McapSummary {
            bytes: self.bytes_written(),
        })
    }

    /// The channels of one camera.
    pub fn camera(&self, name: &str, kind: ImageKind) -> CameraChannels {
        let topic = format!("/{name}/image");
        let image = match kind {
            ImageKind::Raw => Image::Raw(self.ctx.channel_builder(topic).build()),
            ImageKind::Jpeg => Image::Compressed(self.ctx.channel_builder(topic).build(), "jpeg"),
            ImageKind::Png => Image::Compressed(self.ctx.channel_builder(topic).build(), "png"),
            ImageKind::H264 => Image::Video(self.ctx.channel_builder(topic).build()),
        };
        CameraChannels {
            image,
            calibration: self
                .ctx
                .channel_builder(format!("/{name}/calibration"))
                .build(),
            frame_id: name.to_owned(),
            last_calibration: None,
            frames: 0,
        }
    }
}

impl Drop for McapFile {
    fn drop(&mut self) {
        // A file nobody finished (an error on the way out) still gets its summary if the disk
        // takes it; the writer's own drop does the same, but quietly.
        let _ = self.finish();
    }
}

enum Image {
    Raw(Channel<RawImage>),
    Compressed(Channel<CompressedImage>, &'static str),
    Video(Channel<CompressedVideo>),
}

/// One camera's topics in a file.
pub struct CameraChannels {
    image: Image,
    calibration: Channel<CameraCalibration>,
    frame_id: String,
    last_calibration: Option<u64>,
    frames: u64,
}

/// The frame a message is for: its log time (ns) and size.
#[derive(Clone, Copy, Debug)]
pub struct ImageStamp {
    pub log_time_ns: u64,
    pub width: u32,
    pub height: u32,
    pub calibration_id: u64,
}

fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new_checked(
        (ns / 1_000_000_000).min(u32::MAX as u64) as u32,
        (ns % 1_000_000_000) as u32,
    )
    .unwrap_or(Timestamp::MAX)
}

impl CameraChannels {
    /// Frames written on the image topic.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Whether the calibration of a frame with this id has been written.
    pub fn has_calibration(&self, calibration_id: u64) -> bool {
        self.last_calibration == Some(calibration_id)
    }

    /// Writes `info` on the calibration topic, at the log time of the frame `f` it comes
    /// with; frames of `f`'s calibration id need no other.
    pub fn write_calibration(
        &mut self,
        file: &McapFile,
        info: &CameraInfoMsg,
        f: ImageStamp,
    ) -> Result<()> {
        let log_time_ns = f.log_time_ns;
        let msg = CameraCalibration {
            timestamp: Some(timestamp(log_time_ns)),
            frame_id: self.frame_id.clone(),
            width: info.width,
            height: info.height,
            distortion_model: info.distortion_model.clone(),
            d: info.d.clone(),
            k: info.k.to_vec(),
            r: info.r.to_vec(),
            p: info.p.to_vec(),
        };
        self.calibration.log_with_time(&msg, log_time_ns);
        self.last_calibration = Some(f.calibration_id);
        file.check()
    }

    /// Writes one packed RGB8 frame (`width * 3` bytes a row).
    pub fn write_raw(&mut self, file: &McapFile, f: ImageStamp, rgb: &[u8]) -> Result<()> {
        let Image::Raw(ch) = &self.image else {
            return Err(Error::Invalid(
                "a raw frame on a compressed image topic".into(),
            ));
        };
        let step = f
            .width
            .checked_mul(3)
            .filter(|s| *s as u64 * f.height as u64 == rgb.len() as u64);
        let Some(step) = step else {
            return Err(Error::Invalid(format!(
                "a {}x{} RGB8 frame of {} bytes",
                f.width,
                f.height,
                rgb.len()
            )));
        };
        let msg = RawImage {
            timestamp: Some(timestamp(f.log_time_ns)),
            frame_id: self.frame_id.clone(),
            width: f.width,
            height: f.height,
            encoding: "rgb8".into(),
            step,
            data: Bytes::copy_from_slice(rgb),
        };
        ch.log_with_time(&msg, f.log_time_ns);
        self.frames += 1;
        file.check()
    }

    /// Writes one encoded frame: a JPEG or PNG file, or an H.264 access unit (Annex B).
    pub fn write_encoded(&mut self, file: &McapFile, f: ImageStamp, bytes: &[u8]) -> Result<()> {
        let ts = Some(timestamp(f.log_time_ns));
        match &self.image {
            Image::Raw(_) => {
                return Err(Error::Invalid(
                    "an encoded frame on a raw image topic".into(),
                ))
            }
            Image::Compressed(ch, format) => ch.log_with_time(
                &CompressedImage {
                    timestamp: ts,
                    frame_id: self.frame_id.clone(),
                    data: Bytes::copy_from_slice(bytes),
                    format: (*format).into(),
                },
                f.log_time_ns,
            ),
            Image::Video(ch) => ch.log_with_time(
                &CompressedVideo {
                    timestamp: ts,
                    frame_id: self.frame_id.clone(),
                    data: Bytes::copy_from_slice(bytes),
                    format: "h264".into(),
                },
                f.log_time_ns,
            ),
        }
        self.frames += 1;
        file.check()
    }
}
