//! Where developed frames go. The last stage of the graph asks the sink for the memory to write
//! the frame into (`loan`), writes it there, and hands it back with its description
//! (`commit`). A shared-memory sink lends loaned iceoryx2 samples, so the pixels are written
//! once, straight where subscribers read them.

use crate::error::Result;
use crate::isp::plan::Rectification;

/// Pixel layouts a sink can be handed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum PixelFormat {
    /// 8-bit R, G, B interleaved.
    Rgb8 = 1,
}

impl PixelFormat {
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Rgb8 => 3,
        }
    }
}

/// Everything known about one developed frame besides its pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameInfo {
    /// Counts frames from the source from 0; a gap means frames were dropped or skipped.
    pub sequence: u64,
    /// CLOCK_MONOTONIC when the frame was captured (for replay: when the source emitted it).
    pub capture_monotonic_ns: u64,
    /// Wall clock (ns since the Unix epoch) at the same instant.
    pub capture_wall_ns: u64,
    /// The timestamp the recording gives for this frame, for replay.
    pub recorded_ns: Option<u64>,
    /// The driver's frame counter (live cameras).
    pub driver_sequence: Option<u64>,
    /// Frames the driver dropped since the stream started (its sequence jumped).
    pub driver_dropped: u64,
    /// Frames the graph dropped since it started (a live source's queue was full).
    pub pipeline_dropped: u64,
    /// The first frame after a live camera came back (it vanished or failed).
    pub resumed: bool,
    pub width: u32,
    pub height: u32,
    /// Bytes from one row to the next.
    pub stride: u32,
    pub format: PixelFormat,
    pub exposure_s: Option<f32>,
    pub gain: Option<f32>,
    /// The white-balance gains applied (R, G, B).
    pub wb_gains: [f32; 3],
    /// Identifies the calibration the pixels were rectified with (0 when not rectified).
    pub calibration_id: u64,
    /// fx, fy, cx, cy that hold for these pixels (the rectified camera matrix when rectified).
    pub intrinsics: Option<[f64; 4]>,
}

/// A destination for developed frames. Called from one thread (the last stage's).
pub trait FrameSink {
    /// Lends `len` bytes for the next frame. Must be followed by `commit` or `discard`.
    fn loan(&mut self, len: usize) -> Result<&mut [u8]>;
    /// Delivers the frame written into the last loan.
    fn commit(&mut self, info: &FrameInfo) -> Result<()>;
    /// Gives the last loan back unsent (the frame failed).
    fn discard(&mut self);
    /// The frames from the next one on are rectified with `rect` (the calibration changed
    /// while running); a publisher republishes its camera model here.
    fn rectification_changed(&mut self, rect: &Rectification) -> Result<()> {
        let _ = rect;
        Ok(())
    }
    /// Called every few milliseconds while the last stage waits for a frame, so a sink can
    /// do its housekeeping (a publisher hands camera_info to subscribers that just joined)
    /// even when frames are slow to come.
    fn idle(&mut self) {}
}
