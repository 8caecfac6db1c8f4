//! Replay: a recording as a frame source, paced at its recorded timestamps, at a fixed rate, or
//! as fast as the graph takes frames, optionally looping.
//!
//! Frames are decoded once and kept (as `Arc`s the graph shares, never copies) when the whole
//! recording fits the preload budget; replay is then free of allocation and disk I/O in steady
//! state and the same bytes come out every loop. Larger recordings are decoded frame by frame.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::config::Pacing;
use crate::frame::RawFrame;
use crate::recording::Recording;

use super::{Captured, FrameSource, SourceFrame};

/// Decoded frames kept in memory at most (bytes of samples).
pub const PRELOAD_BUDGET: usize = 1 << 30;

pub struct ReplaySource {
    recording: Recording,
    frames: Vec<Option<Arc<RawFrame>>>,
    preloaded: bool,
    pacing: Pacing,
    rate: f64,
    looping: bool,
    /// Stop after this many frames (for bench and tests); None = the recording's length, or
    /// forever when looping.
    limit: Option<u64>,
    index: usize,
    emitted: u64,
    start: Option<Instant>,
    /// Time offset of the loop in progress (recorded pacing keeps time across loops).
    loop_offset_ns: u64,
}

impl ReplaySource {
    pub fn new(recording: Recording, pacing: Pacing, rate: Option<f64>, looping: bool) -> Self {
        let n = recording.frames.len();
        Self {
            recording,
            frames: vec![None; n],
            preloaded: false,
            pacing,
            rate: rate.unwrap_or(30.0),
            looping,
            limit: None,
            index: 0,
            emitted: 0,
            start: None,
            loop_offset_ns: 0,
        }
    }

    pub fn with_limit(mut self, frames: Option<u64>) -> Self {
        self.limit = frames;
        self
    }

    pub fn recording(&self) -> &Recording {
        &self.recording
    }

    /// Decodes every frame now, if they fit the budget. Bad frames stay undecoded, so they are
    /// reported when their turn comes. Returns whether the recording is now in memory.
    pub fn preload(&mut self) -> bool {
        let mut total = 0usize;
        for (i, entry) in self.recording.frames.iter().enumerate() {
            if let Ok(f) = crate::raw::decode_file(&entry.path) {
                total = total.saturating_add(f.data.len() * 2);
                if total > PRELOAD_BUDGET {
                    self.frames.iter_mut().for_each(|f| *f = None);
                    return false;
                }
                self.frames[i] = Some(Arc::new(f));
            }
        }
        self.preloaded = true;
        true
    }

    /// The first frame that decodes (to size the ISP plan), and how many failed before it.
    pub fn first_frame(&mut self) -> Option<Arc<RawFrame>> {
        for i in 0..self.frames.len() {
            if let Some(f) = &self.frames[i] {
                return Some(Arc::clone(f));
            }
            if let Ok(f) = crate::raw::decode_file(&self.recording.frames[i].path) {
                let f = Arc::new(f);
                if self.preloaded {
                    self.frames[i] = Some(Arc::clone(&f));
                }
                return Some(f);
            }
        }
        None
    }

    fn due_ns(&self, i: usize) -> Option<u64> {
        match self.pacing {
            Pacing::Fast => None,
            Pacing::Fixed => Some((self.emitted as f64 * 1e9 / self.rate) as u64),
            Pacing::Recorded => {
                let t0 = self.recording.frames.first().map_or(0, |f| f.timestamp_ns);
                let t = self.recording.frames[i].timestamp_ns.saturating_sub(t0);
                Some(self.loop_offset_ns + t)
            }
        }
    }
}

impl FrameSource for ReplaySource {
    fn next_frame(&mut self, stop: &AtomicBool) -> Option<SourceFrame> {
        if self.limit.is_some_and(|l| self.emitted >= l) {
            return None;
        }
        if self.index >= self.frames.len() {
            if !self.looping && self.limit.is_none() || self.frames.is_empty() {
                return None;
            }
            // Next loop starts one mean frame interval after the last frame.
            let n = self.recording.frames.len() as u64;
            let first = self.recording.frames[0].timestamp_ns;
            let last = self.recording.frames[n as usize - 1].timestamp_ns;
            let interval = if n > 1 {
                (last - first) / (n - 1)
            } else {
                (1e9 / self.rate) as u64
            };
            self.loop_offset_ns += last - first + interval;
            self.index = 0;
        }
        let i = self.index;
        self.index += 1;
        let start = *self.start.get_or_insert_with(Instant::now);
        if let Some(due) = self.due_ns(i) {
            let due = Duration::from_nanos(due);
            loop {
                let now = start.elapsed();
                if now >= due || stop.load(Ordering::Relaxed) {
                    break;
                }
                std::thread::sleep((due - now).min(Duration::from_millis(50)));
            }
        }
        self.emitted += 1;
        let ts = Some(self.recording.frames[i].timestamp_ns + self.loop_offset_ns);
        if let Some(f) = &self.frames[i] {
            return Some(SourceFrame::Frame(Captured::decoded(Arc::clone(f), ts)));
        }
        Some(
            match crate::raw::decode_file(&self.recording.frames[i].path) {
                Ok(f) => SourceFrame::Frame(Captured::decoded(Arc::new(f), ts)),
                Err(e) => SourceFrame::Bad(e),
            },
        )
    }
}

/// The same frame over and over, as fast as the graph takes it: the benchmark's source.
pub struct RepeatSource {
    frame: Arc<RawFrame>,
    left: u64,
}

impl RepeatSource {
    pub fn new(frame: Arc<RawFrame>, frames: u64) -> Self {
        Self {
            frame,
            left: frames,
        }
    }
}

impl FrameSource for RepeatSource {
    fn next_frame(&mut self, _stop: &AtomicBool) -> Option<SourceFrame> {
        if self.left == 0 {
            return None;
        }
        self.left -= 1;
        Some(SourceFrame::Frame(Captured::decoded(
            Arc::clone(&self.frame),
            None,
        )))
    }
}
