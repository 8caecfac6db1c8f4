//! Calibrate from chessboard images and print the ROS camera_info:
//! `cargo run --example calibrate -- recordings/calib/left*.jpg` (9x6 board, 25 mm squares).

use pinhole::calib::{self, BoardSize, CalibrationOptions, View};
use pinhole::geometry::CameraInfo;
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let paths: Vec<PathBuf> = std::env::args().skip(1).map(PathBuf::from).collect();
    if paths.is_empty() {
        return Err("usage: calibrate IMAGE... (9x6 inner corners, 25 mm squares)".into());
    }
    let board = BoardSize { cols: 9, rows: 6 };
    let (detections, (w, h)) = calib::detect_views(&paths, board)?;
    let object = board.object_points(0.025);
    let views: Vec<View> = detections
        .iter()
        .filter_map(|d| {
            let found = d.corners.clone();
            if found.is_none() {
                eprintln!("{}: board not found, skipped", d.path.display());
            }
            found.map(|image| View {
                name: d.path.display().to_string(),
                object: object.clone(),
                image,
            })
        })
        .collect();
    let options = CalibrationOptions {
        fix_aspect_ratio: true,
        ..CalibrationOptions::default()
    };
    let cal = calib::calibrate(&views, w, h, &options)?;
    eprintln!("{} views, rms {:.4} px", views.len(), cal.rms);
    print!("{}", CameraInfo::new("camera", cal.model).to_ros_yaml());
    Ok(())
}
