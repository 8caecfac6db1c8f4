//! The ISP: pure per-pixel kernels over rows or tiles, and the plan that runs them for a frame.
//! Which thread runs which rows is the stage graph's business, not the kernels'.

pub mod color;
pub mod demosaic;
pub mod denoise;
pub mod gamma;
pub mod undistort;
pub mod white_balance;
