//! `pinhole calibrate`: chessboard images in, a ROS camera_info YAML out.

use anyhow::Context as _;
use pinhole::calib::{self, BoardSize, CalibrationOptions, ModelKind, View};
use pinhole::geometry::{self, CameraInfo};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Chessboard images (PNG, JPEG, TIFF), all from the same camera mode.
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    /// Inner corners per row and per column, COLSxROWS (e.g. 9x6).
    #[arg(long)]
    pub board: String,
    /// Side of one square, metres.
    #[arg(long)]
    pub square: f64,
    /// Keep fx = fy.
    #[arg(long)]
    pub fix_aspect: bool,
    /// Keep p1 = p2 = 0.
    #[arg(long)]
    pub zero_tangential: bool,
    /// Keep the principal point at the image centre.
    #[arg(long)]
    pub fix_principal_point: bool,
    /// Number of free radial terms (from k1); default all of the model's.
    #[arg(long)]
    pub radial_terms: Option<usize>,
    /// plumb_bob, rational_polynomial or equidistant (fisheye).
    #[arg(long, default_value = "plumb_bob")]
    pub model: String,
    /// Camera name written into the camera_info.
    #[arg(long, default_value = "camera")]
    pub camera_name: String,
    /// Balance of the projection matrix: 0 = only valid pixels, 1 = all source pixels.
    #[arg(long, default_value_t = 0.0)]
    pub balance: f64,
    /// Output ROS camera_info YAML.
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
    /// Print one JSON object with the results instead of a text summary.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let board = BoardSize::parse(&args.board)?;
    if !(args.square.is_finite() && args.square > 0.0) {
        anyhow::bail!(
            "--square {}: must be a positive length in metres",
            args.square
        );
    }
    let options = CalibrationOptions {
        model: ModelKind::parse(&args.model)?,
        fix_aspect_ratio: args.fix_aspect,
        zero_tangential: args.zero_tangential,
        fix_principal_point: args.fix_principal_point,
        radial_terms: args.radial_terms,
        ..CalibrationOptions::default()
    };
    let t0 = Instant::now();
    let (detections, (w, h)) = calib::detect_views(&args.images, board)?;
    let t_detect = t0.elapsed();
    let object = board.object_points(args.square);
    let mut views = Vec::new();
    let mut used_paths = Vec::new();
    for d in &detections {
        match &d.corners {
            Some(c) => {
                views.push(View {
                    name: d.path.display().to_string(),
                    object: object.clone(),
                    image: c.clone(),
                });
                used_paths.push(d.path.clone());
            }
            None if !args.json => eprintln!(
                "{}: chessboard {}x{} not found, skipped",
                d.path.display(),
                board.cols,
                board.rows
            ),
            None => {}
        }
    }
    if views.len() < 3 {
        anyhow::bail!(
            "the board was found in {} of {} images; at least 3 views are needed",
            views.len(),
            detections.len()
        );
    }
    let t1 = Instant::now();
    let cal = calib::calibrate(&views, w, h, &options).context("calibration failed")?;
    let t_solve = t1.elapsed();
    let mut info = CameraInfo::new(args.camera_name.clone(), cal.model);
    let new_k = geometry::new_camera_matrix(&cal.model, args.balance, (w, h));
    info.projection = [
        [new_k.fx, new_k.skew, new_k.cx, 0.0],
        [0.0, new_k.fy, new_k.cy, 0.0],
        [0.0, 0.0, 1.0, 0.0],
    ];
    info.save_ros_yaml(&args.output)?;

    let k = cal.model.intrinsics;
    if args.json {
        let per_view: Vec<_> = detections
            .iter()
            .map(|d| {
                let idx = used_paths.iter().position(|p| *p == d.path);
                serde_json::json!({
                    "image": d.path.display().to_string(),
                    "found": d.corners.is_some(),
                    "rms": idx.map(|i| cal.per_view_rms[i]),
                    "outlier": idx.map(|i| cal.outliers[i]),
                    "rvec": idx.map(|i| cal.poses[i].rvec()),
                    "tvec": idx.map(|i| <[f64; 3]>::from(cal.poses[i].translation)),
                })
            })
            .collect();
        let out = serde_json::json!({
            "rms": cal.rms,
            "views_used": views.len(),
            "views_total": detections.len(),
            "image_width": w,
            "image_height": h,
            "distortion_model": cal.model.distortion.ros_name(),
            "camera_matrix": k.matrix(),
            "distortion": cal.model.distortion.coefficients(),
            "uncertainties": {
                "fx": cal.std_dev.fx, "fy": cal.std_dev.fy,
                "cx": cal.std_dev.cx, "cy": cal.std_dev.cy,
                "distortion": cal.std_dev.distortion,
            },
            "per_view": per_view,
            "iterations": cal.iterations,
            "detect_seconds": t_detect.as_secs_f64(),
            "solve_seconds": t_solve.as_secs_f64(),
            "output": args.output.display().to_string(),
            "calibration_id": format!("{:016x}", info.calibration_id()),
        });
        println!("{out}");
    } else {
        println!(
            "views {}/{}  rms {:.4} px  ({} iterations; detect {:.2} s, solve {:.3} s)",
            views.len(),
            detections.len(),
            cal.rms,
            cal.iterations,
            t_detect.as_secs_f64(),
            t_solve.as_secs_f64()
        );
        let s = &cal.std_dev;
        println!("fx {:.3} ± {:.3}  fy {:.3} ± {:.3}", k.fx, s.fx, k.fy, s.fy);
        println!("cx {:.3} ± {:.3}  cy {:.3} ± {:.3}", k.cx, s.cx, k.cy, s.cy);
        let d = cal.model.distortion.coefficients();
        for (i, (v, e)) in d.iter().zip(&s.distortion).enumerate() {
            println!("d[{i}] {v:+.6} ± {e:.6}");
        }
        for (i, v) in views.iter().enumerate() {
            let flag = if cal.outliers[i] { "  OUTLIER" } else { "" };
            println!("  {:.4} px  {}{flag}", cal.per_view_rms[i], v.name);
        }
        println!("wrote {}", args.output.display());
    }
    Ok(())
}
