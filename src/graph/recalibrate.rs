//! Follows the calibration file of a running daemon. Cameras get recalibrated while the box
//! keeps running (a new `camera.yaml` from `pinhole calibrate`, or from ROS's calibrator); the
//! daemon must then rectify with it and republish camera_info, without a restart that would
//! drop subscribers.
//!
//! Why polling and not inotify: it is portable, needs no extra crate, and a calibration changes
//! a few times a year; one `stat` a second costs nothing. SIGHUP asks for a look at once.
//!
//! A file that does not parse, or that is for another image size, is reported and the current
//! calibration is kept: a half-written or wrong file never stops the frames.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

use crate::error::{Error, Result};
use crate::geometry::CameraInfo;
use crate::isp::plan::IspPlan;

use super::pipeline::RectificationSlot;

/// How often the file is looked at.
pub const POLL_INTERVAL: Duration = Duration::from_secs(1);
/// How often `stop` and the SIGHUP flag are looked at.
const TICK: Duration = Duration::from_millis(50);

/// What identifies one version of the file without reading it.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
struct Stamp {
    modified: Option<SystemTime>,
    len: u64,
}

fn stamp(path: &Path) -> Option<Stamp> {
    let m = std::fs::metadata(path).ok()?;
    Some(Stamp {
        modified: m.modified().ok(),
        len: m.len(),
    })
}

/// What happened when the file was looked at.
#[derive(Debug, PartialEq, Eq)]
pub enum Change {
    /// Same file as before.
    Unchanged,
    /// A new calibration was handed to the graph.
    Applied { from: u64, to: u64 },
    /// The file changed but cannot be used; the current calibration stays.
    Refused(String),
}

/// Watches one calibration file for one running plan.
pub struct CalibrationWatch {
    path: PathBuf,
    plan: Arc<IspPlan>,
    slot: Arc<RectificationSlot>,
    stamp: Option<Stamp>,
    current_id: u64,
}

impl CalibrationWatch {
    /// `plan` must rectify (its calibration came from `path`).
    pub fn new(path: &Path, plan: Arc<IspPlan>, slot: Arc<RectificationSlot>) -> Result<Self> {
        let current_id = plan
            .rectification
            .as_ref()
            .map(|r| r.calibration_id)
            .ok_or_else(|| {
                Error::Invalid(format!(
                    "{}: the plan does not undistort, so there is no calibration to follow",
                    path.display()
                ))
            })?;
        Ok(Self {
            path: path.to_owned(),
            stamp: stamp(path),
            plan,
            slot,
            current_id,
        })
    }

    /// The calibration id frames are (or are about to be) rectified with.
    pub fn current_id(&self) -> u64 {
        self.current_id
    }

    /// Looks at the file; if it changed to a usable calibration with another id, builds its
    /// rectification and offers it to the graph.
    pub fn check(&mut self) -> Change {
        let now = stamp(&self.path);
        if now == self.stamp {
            return Change::Unchanged;
        }
        self.stamp = now;
        if now.is_none() {
            return Change::Refused(format!(
                "{}: the calibration file is gone; keeping calibration {:016x}",
                self.path.display(),
                self.current_id
            ));
        }
        let refused =
            |e: Error, id: u64| Change::Refused(format!("{e}; keeping calibration {id:016x}"));
        let info = match CameraInfo::load(&self.path) {
            Ok(i) => i,
            Err(e) => return refused(e, self.current_id),
        };
        let id = info.calibration_id();
        if id == self.current_id {
            // Rewritten with the same model (touched, or reformatted).
            return Change::Unchanged;
        }
        match self.plan.rectification_for(info) {
            Ok(r) => {
                self.slot.offer(Arc::new(r));
                let from = std::mem::replace(&mut self.current_id, id);
                Change::Applied { from, to: id }
            }
            Err(e) => refused(
                Error::Invalid(format!("{}: {e}", self.path.display())),
                self.current_id,
            ),
        }
    }

    /// Runs `check` every `POLL_INTERVAL`, and at once when `hup` is set (it is cleared), until
    /// `stop` is set. `log` gets one line per change.
    pub fn spawn(
        mut self,
        stop: Arc<AtomicBool>,
        hup: Arc<AtomicBool>,
        log: impl Fn(String) + Send + 'static,
    ) -> std::io::Result<JoinHandle<()>> {
        std::thread::Builder::new()
            .name("pinhole-recalibrate".into())
            .spawn(move || {
                let mut next = Instant::now() + POLL_INTERVAL;
                while !stop.load(Ordering::Relaxed) {
                    let asked = hup.swap(false, Ordering::Relaxed);
                    if asked || Instant::now() >= next {
                        next = Instant::now() + POLL_INTERVAL;
                        match self.check() {
                            Change::Unchanged => {}
                            Change::Applied { from, to } => log(format!(
                                "{}: new calibration {to:016x} (was {from:016x}); camera_info \
                                 republished with the next frame",
                                self.path.display()
                            )),
                            Change::Refused(why) => log(why),
                        }
                    }
                    std::thread::sleep(TICK);
                }
            })
    }
}
