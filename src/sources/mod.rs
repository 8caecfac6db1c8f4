//! Where frames come from: the one contract that replay and live cameras share, so the ISP,
//! the graph and the publisher cannot tell them apart.
//!
//! A source yields [`Captured`] frames. Replay hands out decoded frames it keeps (`Arc`s); a
//! live camera hands out the driver's own buffer ([`buffer::LoanedBuffer`]), which the develop
//! stage reads in place and which goes back to the driver when the graph drops it. Live sources
//! never block the graph: when a queue is full the oldest waiting frame is dropped and counted.
//! Each source keeps a [`SourceStatus`] that the daemon reads (streaming, waiting for the
//! device, failed; frames the driver dropped; reconnects).

pub mod auto_exposure;
pub mod buffer;
pub mod fourcc;
pub mod mc;
pub mod replay;
pub mod sensor;
pub mod status;
#[cfg(feature = "v4l2")]
pub mod v4l2;

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use crate::error::Error;
use crate::frame::RawFrame;

pub use buffer::LoanedBuffer;
pub use status::{SourceState, SourceStatus};

/// A frame's pixels, wherever they are.
pub enum Pixels {
    /// Decoded samples (replay, tests).
    Decoded(Arc<RawFrame>),
    /// A capture buffer still owned by the driver's queue; dropping it gives it back.
    Buffer(LoanedBuffer),
}

/// One frame from a source and what the source knows about its capture.
pub struct Captured {
    pub pixels: Pixels,
    /// CLOCK_MONOTONIC (ns) of the capture as the driver stamped it; `None`: stamped when it
    /// reaches the graph (replay).
    pub monotonic_ns: Option<u64>,
    /// The recording's timestamp for this frame (replay).
    pub recorded_ns: Option<u64>,
    /// The driver's frame counter; a jump of more than one is frames the driver dropped.
    pub driver_sequence: Option<u64>,
    /// Frames the driver has dropped since the stream started (sequence jumps), this one
    /// included.
    pub driver_dropped: u64,
    /// Exposure and analogue gain in force for this frame, when known.
    pub exposure_s: Option<f32>,
    pub gain: Option<f32>,
    /// Frames that should have come before this one and never will: the driver's sequence
    /// jumped, or the camera was away (its frame interval times the time it was gone). The
    /// graph skips its own sequence numbers by as many, so subscribers see the gap.
    pub missed: u64,
    /// The first frame after the camera came back.
    pub resumed: bool,
}

impl Captured {
    /// A frame in a lent buffer, stamped `monotonic_ns`, with nothing else known (a camera
    /// without a driver: tests, benchmarks).
    pub fn in_buffer(buffer: LoanedBuffer, monotonic_ns: u64) -> Self {
        Self {
            pixels: Pixels::Buffer(buffer),
            monotonic_ns: Some(monotonic_ns),
            recorded_ns: None,
            driver_sequence: None,
            driver_dropped: 0,
            exposure_s: None,
            gain: None,
            missed: 0,
            resumed: false,
        }
    }

    /// A decoded frame with only a recording's timestamp (what replay yields).
    pub fn decoded(frame: Arc<RawFrame>, recorded_ns: Option<u64>) -> Self {
        let (exposure_s, gain) = (frame.meta.exposure_s, frame.meta.gain);
        Self {
            pixels: Pixels::Decoded(frame),
            monotonic_ns: None,
            recorded_ns,
            driver_sequence: None,
            driver_dropped: 0,
            exposure_s,
            gain,
            missed: 0,
            resumed: false,
        }
    }
}

/// What the graph tells a live source about the frames it develops: the newest exposure
/// statistics (one slot, the newest replaces an unread one; never a lock on the frame path).
pub struct Feedback {
    exposure: crossbeam::queue::ArrayQueue<crate::isp::exposure::ExposureStats>,
}

impl Default for Feedback {
    fn default() -> Self {
        Self {
            exposure: crossbeam::queue::ArrayQueue::new(1),
        }
    }
}

impl Feedback {
    pub fn offer(&self, stats: crate::isp::exposure::ExposureStats) {
        self.exposure.force_push(stats);
    }

    pub fn take(&self) -> Option<crate::isp::exposure::ExposureStats> {
        self.exposure.pop()
    }
}

/// What a source yields.
pub enum SourceFrame {
    Frame(Captured),
    /// A frame that could not be read; the error says why.
    Bad(Error),
}

/// Where frames come from. `next_frame` blocks until a frame is due or has arrived (pacing is
/// the source's job) and returns `None` at the end of the stream or once `stop` is set.
pub trait FrameSource: Send {
    fn next_frame(&mut self, stop: &AtomicBool) -> Option<SourceFrame>;
    /// Live sources drop the oldest queued frame when the graph falls behind; replay waits.
    fn is_live(&self) -> bool {
        false
    }
    /// The state the daemon reports; `None` for sources that have none to report (replay).
    fn status(&self) -> Option<Arc<SourceStatus>> {
        None
    }
    /// Where the develop stage reports exposure statistics, for sources that run auto
    /// exposure.
    fn feedback(&self) -> Option<Arc<Feedback>> {
        None
    }
}
