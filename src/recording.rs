//! Recordings: what replay reads. A recording is a directory of DNG frames with a
//! `recording.toml` index (camera name, frame files in order, capture timestamps in ns,
//! optional calibration file); replay also accepts a single DNG or a plain directory of DNGs,
//! whose timestamps then come from a frame rate.
//!
//! The index is validated when opened (missing files, non-monotonic timestamps, unknown keys,
//! empty recordings are refused) so that replay never discovers a broken recording half-way.

use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Name of the index file inside a recording directory.
pub const INDEX_FILE: &str = "recording.toml";
/// Rate assumed for a plain directory or single DNG opened without one.
pub const DEFAULT_FPS: f64 = 30.0;

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameEntry {
    pub path: PathBuf,
    pub timestamp_ns: u64,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Recording {
    /// Directory the recording lives in (the file's parent for a single DNG).
    pub dir: PathBuf,
    pub camera: String,
    pub frames: Vec<FrameEntry>,
    /// Calibration file, resolved relative to the recording directory.
    pub calibration: Option<PathBuf>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct IndexFile {
    camera: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    calibration: Option<String>,
    #[serde(default)]
    frames: Vec<IndexFrame>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct IndexFrame {
    file: String,
    timestamp_ns: u64,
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
                dir,
                camera: String::new(),
                frames: vec![FrameEntry {
                    path: path.to_path_buf(),
                    timestamp_ns: 0,
                }],
                calibration: None,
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
            .map(|(i, p)| FrameEntry {
                path: p,
                timestamp_ns: (i as f64 * period).round() as u64,
            })
            .collect();
        Ok(Recording {
            dir: path.to_path_buf(),
            camera: String::new(),
            frames,
            calibration: None,
        })
    }

    fn read_index(index: &Path) -> Result<Recording> {
        let text = std::fs::read_to_string(index).map_err(|e| Error::io(index, e))?;
        let parsed: IndexFile = toml::from_str(&text)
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
            if !p.is_file() {
                return Err(Error::format(
                    index,
                    format!(
                        "frames[{i}].file names {}, which does not exist",
                        p.display()
                    ),
                ));
            }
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
            frames.push(FrameEntry {
                path: p,
                timestamp_ns: f.timestamp_ns,
            });
        }
        let calibration = match parsed.calibration {
            Some(c) => {
                let p = dir.join(&c);
                if !p.is_file() {
                    return Err(Error::format(
                        index,
                        format!("calibration names {}, which does not exist", p.display()),
                    ));
                }
                Some(p)
            }
            None => None,
        };
        Ok(Recording {
            dir,
            camera: parsed.camera,
            frames,
            calibration,
        })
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
                })
                .collect(),
        };
        let text = toml::to_string(&index)
            .map_err(|e| Error::format(&path, format!("cannot serialise index: {e}")))?;
        let text = format!(
            "# pinhole recording index: frames in replay order, capture timestamps in ns.\n{text}"
        );
        std::fs::write(&path, text).map_err(|e| Error::io(&path, e))?;
        Ok(path)
    }
}
