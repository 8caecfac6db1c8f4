//! The ISP: pure per-pixel kernels over rows or tiles, and the plan that runs them for a frame.
//! Which thread runs which rows is the stage graph's business, not the kernels'.
//!
//! Order of stages: `levels` (black/white level with the white-balance gains folded in),
//! `demosaic`, `color` (camera to linear sRGB), `gamma` (tone curve to 8 bit; `finish` runs
//! these two on the demosaic's planes), `denoise`
//! (8-bit sRGB), `undistort`. `plan` holds what is decided once per stream.

pub mod color;
pub mod demosaic;
pub mod denoise;
pub mod exposure;
pub mod finish;
pub mod gamma;
pub mod lanes;
pub mod levels;
/// MJPEG webcam frames to RGB8 with zune-jpeg, supplying the Annex K tables UVC may omit.
pub mod mjpeg;
pub mod noise;
mod opponent;
pub mod plan;
pub mod simd;
pub mod undistort;
pub mod wb_smoothing;
pub mod white_balance;
/// Webcam YUYV, UYVY, NV12 and RGB24 frames to RGB8, by bands of rows (integer fixed point).
pub mod yuv;
