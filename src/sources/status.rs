//! A live source's state as the daemon sees it, shared without locks: the source thread writes
//! atomics, the daemon (status line, metrics, `pinhole cameras`) reads them.

use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::Mutex;

/// What a source is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum SourceState {
    /// Opening and configuring the device.
    Starting = 0,
    /// Frames are arriving.
    Streaming = 1,
    /// The device is gone or failed; the source is looking for it again.
    Waiting = 2,
    /// Given up (a configuration the device refuses); the reason is in `SourceStatus::reason`.
    Failed = 3,
    /// The stream ended (stop requested, end of a recording).
    Stopped = 4,
}

impl SourceState {
    pub fn name(self) -> &'static str {
        match self {
            Self::Starting => "starting",
            Self::Streaming => "streaming",
            Self::Waiting => "waiting for the device",
            Self::Failed => "failed",
            Self::Stopped => "stopped",
        }
    }

    /// The state stored as `state as u8` (the atomics that share it).
    pub fn from_u8(v: u8) -> Self {
        match v {
            1 => Self::Streaming,
            2 => Self::Waiting,
            3 => Self::Failed,
            4 => Self::Stopped,
            _ => Self::Starting,
        }
    }
}

/// Counters and state of one source.
#[derive(Debug, Default)]
pub struct SourceStatus {
    state: AtomicU8,
    /// Frames the driver dropped (sequence jumps), over every stream since start.
    pub driver_dropped: AtomicU64,
    /// Frames received from the driver.
    pub frames: AtomicU64,
    /// Times the device was found again after it vanished or failed.
    pub reconnects: AtomicU64,
    /// Times the source restarted a stream that stopped delivering without an error (in place,
    /// or by reopening the camera; a reopen also counts as a reconnect).
    pub restarts: AtomicU64,
    /// Why the source is waiting or failed (set when the state changes, not per frame).
    reason: Mutex<String>,
}

impl SourceStatus {
    pub fn state(&self) -> SourceState {
        SourceState::from_u8(self.state.load(Ordering::Acquire))
    }

    /// Sets the state; returns whether it changed (so a caller says a thing once).
    pub fn set(&self, state: SourceState, reason: &str) -> bool {
        let old = self.state.swap(state as u8, Ordering::AcqRel);
        if old != state as u8 {
            if let Ok(mut r) = self.reason.lock() {
                r.clear();
                r.push_str(reason);
            }
            true
        } else {
            false
        }
    }

    /// Replaces the reason without changing the state.
    pub fn set_reason(&self, reason: &str) {
        if let Ok(mut r) = self.reason.lock() {
            r.clear();
            r.push_str(reason);
        }
    }

    pub fn reason(&self) -> String {
        self.reason.lock().map(|r| r.clone()).unwrap_or_default()
    }

    pub fn add_driver_dropped(&self, n: u64) {
        self.driver_dropped.fetch_add(n, Ordering::Relaxed);
    }
}
