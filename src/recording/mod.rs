//! Recordings: what replay reads. A recording is a directory of DNG frames with a
//! `recording.toml` index (camera name, frame files in order, capture timestamps in ns,
//! optional calibration file); replay also accepts a single DNG or a plain directory of DNGs,
//! whose timestamps then come from a frame rate.
//!
//! The index is validated when opened (missing files, non-monotonic timestamps, unknown keys,
//! empty recordings are refused) so that replay never discovers a broken recording half-way.
//!
//! `writer` makes recordings from a live camera ([`Recorder`]). What it adds to the index is
//! optional, so older indexes still open: per frame the driver's sequence number, exposure and
//! gain; at the top the source device, pixel format, nominal rate, drop count and whether the
//! recording finished (`status`). The index is always replaced whole ([`write_atomic`]), so a
//! reader sees the previous index or the new one, never a mix.

pub mod writer;

pub use writer::{FrameStamp, Pushed, RecordReport, Recorder, RecorderOptions};

use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Name of the index file inside a recording directory.
pub const INDEX_FILE: &str = "recording.toml";
/// Rate assumed for a plain directory or single DNG opened without one.
pub const DEFAULT_FPS: f64 = 30.0;

#[derive(Clone, Debug, PartialEq)]
pub struct FrameEntry {
    pub path: PathBuf,
    /// Capture time (a live recording keeps the driver's CLOCK_MONOTONIC stamp); replay paces
    /// by the differences.
    pub timestamp_ns: u64,
    /// The driver's frame sequence number; gaps are frames the driver or the recorder dropped.
    pub sequence: Option<u64>,
    pub exposure_s: Option<f32>,
    pub gain: Option<f32>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Recording {
    /// Directory the recording lives in (the file's parent for a single DNG).
    pub dir: PathBuf,
    pub camera: String,
    pub frames: Vec<FrameEntry>,
    /// Calibration file, resolved relative to the recording directory.
    pub calibration: Option<PathBuf>,
    /// Where the frames came from (e.g. `/dev/video0 (vivid, platform:vivid-000)`).
    pub source: Option<String>,
    /// The camera's pixel format (a V4L2 fourcc such as `RG10`).
    pub format: Option<String>,
    /// Frame rate the camera was asked for.
    pub fps: Option<f64>,
    /// Frames the recorder dropped because its queue was full.
    pub frames_dropped: Option<u64>,
    /// How the recording ended: [`STATUS_RECORDING`] (the recorder never finished: it was
    /// killed or the machine stopped; the frames listed are complete), [`STATUS_COMPLETE`], or
    /// `failed: <reason>`.
    pub status: Option<String>,
}

/// `status` of an index rewritten while recording.
pub const STATUS_RECORDING: &str = "recording";
/// `status` of a recording that finished without error.
pub const STATUS_COMPLETE: &str = "complete";

#[derive(Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub(crate) struct IndexFile {
    pub camera: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub format: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames_dropped: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub status: Option<String>,
    #[serde(default)]
    pub frames: Vec<IndexFrame>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct IndexFrame {
    pub file: String,
    pub timestamp_ns: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exposure_s: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain: Option<f32>,
}

fn is_dng(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("dng"))
}

impl Recording {
    /// Opens a recording directory, a directory of DNGs or one DNG ([`DEFAULT_FPS`] for the
    /// latter two).
    pub fn open(path: &Path) -> Result<Recording> {
        Self::open_with_rate(path, DEFAULT_FPS)
    }

    /// As [`Recording::open`]; `fps` sets the timestamps of a plain directory or single DNG
    /// (an index's own timestamps win).
    pub fn open_with_rate(path: &Path, fps: f64) -> Result<Recording> {
        if !(fps.is_finite() && fps > 0.0) {
            return Err(Error::Invalid(format!(
                "frame rate {fps} for {} must be a positive number",
                path.display()
            )));
        }
        let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
        if meta.is_file() {
            if path.file_name().is_some_and(|n| n == INDEX_FILE) {
                return Self::read_index(path);
            }
            let dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
            return Ok(Recording {
                frames: vec![FrameEntry::at(path.to_path_buf(), 0)],
                ..Recording::empty(dir)
            });
        }
        let index = path.join(INDEX_FILE);
        if index.is_file() {
            return Self::read_index(&index);
        }
        let mut files = Vec::new();
        for entry in std::fs::read_dir(path).map_err(|e| Error::io(path, e))? {
            let p = entry.map_err(|e| Error::io(path, e))?.path();
            if p.is_file() && is_dng(&p) {
                files.push(p);
            }
        }
        files.sort();
        if files.is_empty() {
            return Err(Error::format(
                path,
                format!("not a recording: no {INDEX_FILE} and no .dng files in this directory"),
            ));
        }
        let period = 1e9 / fps;
        let frames = files
            .into_iter()
            .enumerate()
            .map(|(i, p)| FrameEntry::at(p, (i as f64 * period).round() as u64))
            .collect();
        Ok(Recording {
            frames,
            ..Recording::empty(path.to_path_buf())
        })
    }

    fn read_index(index: &Path) -> Result<Recording> {
        let text = std::fs::read_to_string(index).map_err(|e| Error::io(index, e))?;
        let rec = Self::parse_index(&text, index)?;
        for (i, f) in rec.frames.iter().enumerate() {
            if !f.path.is_file() {
                return Err(Error::format(
                    index,
                    format!(
                        "frames[{i}].file names {}, which does not exist",
                        f.path.display()
                    ),
                ));
            }
        }
        if let Some(p) = &rec.calibration {
            if !p.is_file() {
                return Err(Error::format(
                    index,
                    format!("calibration names {}, which does not exist", p.display()),
                ));
            }
        }
        Ok(rec)
    }

    /// Parses and checks the text of the index at `index` (used in messages, and its
    /// directory to resolve file names) without looking at the files it names: whether they
    /// exist is `open`'s check. Separate so that the parser can be fuzzed without a disk.
    pub fn parse_index(text: &str, index: &Path) -> Result<Recording> {
        let parsed: IndexFile = toml::from_str(text)
            .map_err(|e| Error::format(index, format!("invalid recording index: {e}")))?;
        let dir = index.parent().unwrap_or(Path::new(".")).to_path_buf();
        if parsed.frames.is_empty() {
            return Err(Error::format(
                index,
                "recording has no frames (`frames` is empty or missing)",
            ));
        }
        let mut frames = Vec::with_capacity(parsed.frames.len());
        let mut last: Option<u64> = None;
        for (i, f) in parsed.frames.iter().enumerate() {
            if f.file.is_empty() {
                return Err(Error::format(index, format!("frames[{i}].file is empty")));
            }
            let p = dir.join(&f.file);
            if let Some(prev) = last {
                if f.timestamp_ns <= prev {
                    return Err(Error::format(
                        index,
                        format!(
                            "frames[{i}].timestamp_ns {} is not after the previous frame's {prev}; \
                             timestamps must increase",
                            f.timestamp_ns
                        ),
                    ));
                }
            }
            last = Some(f.timestamp_ns);
            if let Some(e) = f.exposure_s.filter(|e| !(e.is_finite() && *e > 0.0)) {
                return Err(Error::format(
                    index,
                    format!("frames[{i}].exposure_s {e} is not a positive number of seconds"),
                ));
            }
            if let Some(g) = f.gain.filter(|g| !(g.is_finite() && *g > 0.0)) {
                return Err(Error::format(
                    index,
                    format!("frames[{i}].gain {g} is not a positive number"),
                ));
            }
            frames.push(FrameEntry {
                path: p,
                timestamp_ns: f.timestamp_ns,
                sequence: f.sequence,
                exposure_s: f.exposure_s,
                gain: f.gain,
            });
        }
        let calibration = parsed.calibration.map(|c| dir.join(c));
        if let Some(fps) = parsed.fps.filter(|f| !(f.is_finite() && *f > 0.0)) {
            return Err(Error::format(
                index,
                format!("fps {fps} is not a positive frame rate"),
            ));
        }
        Ok(Recording {
            dir,
            camera: parsed.camera,
            frames,
            calibration,
            source: parsed.source,
            format: parsed.format,
            fps: parsed.fps,
            frames_dropped: parsed.frames_dropped,
            status: parsed.status,
        })
    }

    fn empty(dir: PathBuf) -> Recording {
        Recording {
            dir,
            camera: String::new(),
            frames: Vec::new(),
            calibration: None,
            source: None,
            format: None,
            fps: None,
            frames_dropped: None,
            status: None,
        }
    }

    /// Writes `dir/recording.toml`. `frames` are (file name relative to `dir`, timestamp);
    /// the same checks as [`Recording::open`] apply except that files need not exist yet.
    pub fn write_index(
        dir: &Path,
        camera: &str,
        frames: &[(String, u64)],
        calibration: Option<&str>,
    ) -> Result<PathBuf> {
        let path = dir.join(INDEX_FILE);
        if frames.is_empty() {
            return Err(Error::format(
                &path,
                "refusing to write a recording with no frames",
            ));
        }
        for w in frames.windows(2) {
            if w[1].1 <= w[0].1 {
                return Err(Error::format(
                    &path,
                    format!(
                        "timestamp {} of {} is not after {} of {}",
                        w[1].1, w[1].0, w[0].1, w[0].0
                    ),
                ));
            }
        }
        let index = IndexFile {
            camera: camera.to_string(),
            calibration: calibration.map(str::to_string),
            frames: frames
                .iter()
                .map(|(f, t)| IndexFrame {
                    file: f.clone(),
                    timestamp_ns: *t,
                    sequence: None,
                    exposure_s: None,
                    gain: None,
                })
                .collect(),
            ..IndexFile::default()
        };
        write_index_file(dir, &index, false)
    }
}

impl FrameEntry {
    /// A frame known only by its file and time.
    pub fn at(path: PathBuf, timestamp_ns: u64) -> FrameEntry {
        FrameEntry {
            path,
            timestamp_ns,
            sequence: None,
            exposure_s: None,
            gain: None,
        }
    }
}

/// Serialises `index` and replaces `dir/recording.toml` with it atomically; `sync` makes it
/// durable (file and directory flushed) before returning.
pub(crate) fn write_index_file(dir: &Path, index: &IndexFile, sync: bool) -> Result<PathBuf> {
    let path = dir.join(INDEX_FILE);
    let text = toml::to_string(index)
        .map_err(|e| Error::format(&path, format!("cannot serialise index: {e}")))?;
    let text = format!(
        "# pinhole recording index: frames in replay order, capture timestamps in ns.\n{text}"
    );
    write_atomic(&path, sync, |f| f.write_all(text.as_bytes()))?;
    Ok(path)
}

/// Suffix of the temporary file [`write_atomic`] writes next to its target.
pub const TEMP_SUFFIX: &str = ".tmp";

/// `path` plus [`TEMP_SUFFIX`]: where [`write_atomic`] writes before renaming.
pub fn temp_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(TEMP_SUFFIX);
    PathBuf::from(s)
}

/// Replaces `path` with what `write` puts into a new file, so that `path` is always either the
/// old file or the whole new one: `write` fills `path.tmp`, which is renamed over `path` only
/// when `write` succeeded (rename within a directory is atomic on POSIX file systems). When
/// `write` or the flush fails the temporary file is removed and `path` is untouched; if the
/// process dies midway, `path.tmp` is left behind but `path` is still the old file, and readers
/// never look at `.tmp` names.
///
/// With `sync` the file's data is flushed before the rename and the directory after it, so the
/// new file survives a power cut once this returns (without it a crash can still lose the
/// rename, never tear the file).
pub fn write_atomic(
    path: &Path,
    sync: bool,
    write: impl FnOnce(&mut std::fs::File) -> std::io::Result<()>,
) -> Result<()> {
    let tmp = temp_path(path);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        write(&mut f)?;
        if sync {
            f.sync_data()?;
        }
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(&tmp, e));
    }
    if let Err(e) = std::fs::rename(&tmp, path) {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    if sync {
        sync_dir(path.parent().unwrap_or(Path::new(".")))?;
    }
    Ok(())
}

/// Flushes a directory's entries (renames, new files) to disk.
pub(crate) fn sync_dir(dir: &Path) -> Result<()> {
    let d = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    std::fs::File::open(d)
        .and_then(|f| f.sync_all())
        .map_err(|e| Error::io(d, e))
}
