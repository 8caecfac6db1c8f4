//! Chessboard detection and camera calibration (Zhang initialisation, Levenberg-Marquardt), the
//! library behind `pinhole calibrate`.
//!
//! The pieces are separate so that other targets can reuse the solver: [`ChessboardDetector`]
//! turns an image into ordered corners, [`calibrate`] turns any set of target/image
//! correspondences (planar boards, or a non-planar rig with an initial guess) into a
//! [`CameraModel`](crate::geometry::CameraModel) with per-view errors and parameter
//! uncertainties, and [`detect_views`] ties them to image files.

mod chessboard;
mod solve;

pub use chessboard::{BoardSize, ChessboardDetector};
pub use solve::{
    calibrate, flag_outliers, homography, initial_pose, Calibration, CalibrationOptions, ModelKind,
    ParamStd, View,
};

use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Images larger than this are refused before decoding them fully.
const MAX_IMAGE_SIDE: u32 = 16384;

/// The outcome of looking for the board in one image.
#[derive(Clone, Debug)]
pub struct Detection {
    pub path: PathBuf,
    /// Ordered corners (row-major, `cols` per row), or None when the board was not found.
    pub corners: Option<Vec<[f64; 2]>>,
}

/// Loads an image file as 8-bit grey (PNG, JPEG, TIFF, or a RAW DNG developed through the
/// ISP); returns (pixels, width, height).
pub fn load_gray(path: &Path) -> Result<(Vec<u8>, u32, u32)> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    if ext == "dng" {
        return develop_gray(path);
    }
    let reader = image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    let (w, h) = reader
        .into_dimensions()
        .map_err(|e| Error::format(path, format!("cannot read the image header: {e}")))?;
    if w > MAX_IMAGE_SIDE || h > MAX_IMAGE_SIDE {
        return Err(Error::format(
            path,
            format!("{w}x{h} is larger than {MAX_IMAGE_SIDE} pixels on a side"),
        ));
    }
    let img = image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?
        .decode()
        .map_err(|e| Error::format(path, format!("cannot decode the image: {e}")))?;
    let g = img.into_luma8();
    let (w, h) = g.dimensions();
    Ok((g.into_raw(), w, h))
}

/// A RAW frame through the ISP as the daemon would develop it, but never undistorted: the
/// calibration is of the lens as the sensor sees it, and its size is the developed frame's
/// (the DNG's active area), which is the size the daemon's frames have.
fn develop_gray(path: &Path) -> Result<(Vec<u8>, u32, u32)> {
    let mut cfg = crate::config::Config::default();
    cfg.isp.undistort.enabled = false;
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let rgb = crate::app::develop_file(&cfg, path, threads)?;
    let (w, h) = (rgb.width as u32, rgb.height as u32);
    let img = image::RgbImage::from_raw(w, h, rgb.data)
        .ok_or_else(|| Error::format(path, "developed frame has the wrong size"))?;
    let g = image::DynamicImage::ImageRgb8(img).into_luma8();
    Ok((g.into_raw(), w, h))
}

/// Detects the board in each image. All images must have the same size, which is returned.
pub fn detect_views(paths: &[PathBuf], board: BoardSize) -> Result<(Vec<Detection>, (u32, u32))> {
    let mut detector = ChessboardDetector::new();
    let mut size = None;
    let mut out = Vec::with_capacity(paths.len());
    for path in paths {
        let (gray, w, h) = load_gray(path)?;
        match size {
            None => size = Some((w, h)),
            Some(s) if s != (w, h) => {
                return Err(Error::format(
                    path,
                    format!(
                    "{w}x{h}, but the first image is {}x{}; calibrate one camera mode at a time",
                    s.0, s.1
                ),
                ))
            }
            _ => {}
        }
        let corners = detector.detect(&gray, w as usize, h as usize, board)?;
        out.push(Detection {
            path: path.clone(),
            corners,
        });
    }
    let size = size.ok_or_else(|| Error::Invalid("no images given".into()))?;
    Ok((out, size))
}
