//! Calibration accuracy: OpenCV's real left*.jpg views, synthetic ground truth, and rendered
//! boards for the detector.

use pinhole::calib::{
    self, calibrate, BoardSize, CalibrationOptions, ChessboardDetector, ModelKind, View,
};
use pinhole::geometry::{CameraModel, Distortion, Intrinsics, Pose};
use std::path::{Path, PathBuf};

fn left_images() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/calib");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy();
            n.starts_with("left") && n.ends_with(".jpg")
        })
        .collect();
    v.sort();
    v
}

/// All 13 views are found and calibrate to OpenCV's result (left_intrinsics.yml, fixed aspect
/// ratio).
#[test]
fn opencv_left_images_match_opencv() {
    let board = BoardSize { cols: 9, rows: 6 };
    let paths = left_images();
    assert_eq!(paths.len(), 13);
    let (det, (w, h)) = calib::detect_views(&paths, board).unwrap();
    let object = board.object_points(0.025);
    let views: Vec<View> = det
        .iter()
        .map(|d| View {
            name: d.path.display().to_string(),
            object: object.clone(),
            image: d
                .corners
                .clone()
                .unwrap_or_else(|| panic!("board not found in {}", d.path.display())),
        })
        .collect();
    let options = CalibrationOptions {
        fix_aspect_ratio: true,
        ..CalibrationOptions::default()
    };
    let cal = calibrate(&views, w, h, &options).unwrap();
    let k = cal.model.intrinsics;
    eprintln!(
        "rms {} K {k:?} D {:?}",
        cal.rms,
        cal.model.distortion.coefficients()
    );
    assert_eq!(k.fx, k.fy);
    assert!((k.fx / 535.92 - 1.0).abs() < 0.005, "fx {}", k.fx);
    assert!(
        (k.cx - 342.28).hypot(k.cy - 235.57) < 2.0,
        "pp {} {}",
        k.cx,
        k.cy
    );
    assert!(cal.rms <= 0.40, "rms {}", cal.rms);
    // left02 has a visibly worse fit in OpenCV's own result (1.18 px against ~0.2 px): the
    // outer squares along that board's bottom edge are cut short, and OpenCV's corners next to
    // them are pulled toward the short squares, up to 6 px from ours (its 23x23 refinement
    // window reaches their far edges; widening ours does the same to them). Ours stay on the
    // X-junctions, so left02 is still the worst view but not an outlier, and every view fits at
    // least as well as in OpenCV's result.
    let worst = (0..views.len())
        .max_by(|&a, &b| cal.per_view_rms[a].total_cmp(&cal.per_view_rms[b]))
        .unwrap();
    assert!(views[worst].name.ends_with("left02.jpg"));
    // per_view_reprojection_errors in left_intrinsics.yml, left01 ..= left14.
    let opencv_per_view = [
        0.192965463,
        1.18204820,
        0.173180386,
        0.193417311,
        0.159574091,
        0.179683909,
        0.230989486,
        0.241952404,
        0.296267658,
        0.167184874,
        0.202002615,
        0.381039530,
        0.174401343,
    ];
    for (v, (ours, theirs)) in views
        .iter()
        .zip(cal.per_view_rms.iter().zip(opencv_per_view))
    {
        assert!(
            *ours <= theirs,
            "{}: {ours} px against OpenCV's {theirs}",
            v.name
        );
    }
    assert!(cal.outliers.iter().all(|o| !o), "{:?}", cal.outliers);
}

/// A small deterministic normal generator (xorshift + Box-Muller).
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

fn synthetic_views(truth: &CameraModel, board: BoardSize, sigma: f64, seed: u64) -> Vec<View> {
    let object = board.object_points(0.03);
    let mut noise = Noise(seed);
    let mut views = Vec::new();
    let centre = [
        0.03 * (board.cols - 1) as f64 / 2.0,
        0.03 * (board.rows - 1) as f64 / 2.0,
    ];
    for i in 0..15 {
        let a = i as f64;
        let rvec = [
            0.5 * (a * 0.9).sin(),
            0.5 * (a * 1.7).cos(),
            0.3 * (a * 0.5).sin(),
        ];
        let rot = Pose::from_rvec(rvec, [0.0; 3]);
        // Board centre placed on a ring around the optical axis at 0.5 .. 0.7 m.
        let target = [
            0.08 * (a * 2.1).cos(),
            0.06 * (a * 2.1).sin(),
            0.5 + 0.015 * a,
        ];
        let c = rot.to_camera([centre[0], centre[1], 0.0]);
        let t = [target[0] - c[0], target[1] - c[1], target[2] - c[2]];
        let pose = Pose::from_rvec(rvec, t);
        let image: Vec<[f64; 2]> = object
            .iter()
            .map(|p| {
                let q = truth.project_world(&pose, *p).unwrap();
                [q[0] + sigma * noise.normal(), q[1] + sigma * noise.normal()]
            })
            .collect();
        let inside = image.iter().all(|q| {
            q[0] >= 0.0 && q[1] >= 0.0 && q[0] < truth.width as f64 && q[1] < truth.height as f64
        });
        assert!(inside, "synthetic view {i} leaves the image");
        views.push(View {
            name: format!("synthetic{i}"),
            object: object.clone(),
            image,
        });
    }
    views
}

fn check_within_uncertainty(truth: &CameraModel, options: &CalibrationOptions, sigma: f64) {
    let board = BoardSize { cols: 10, rows: 7 };
    let views = synthetic_views(truth, board, sigma, 0x9e37_79b9_7f4a_7c15);
    let cal = calibrate(&views, truth.width, truth.height, options).unwrap();
    let (t, e, s) = (truth.intrinsics, cal.model.intrinsics, &cal.std_dev);
    eprintln!(
        "{:?}: rms {:.4} est {e:?} std {s:?}",
        options.model, cal.rms
    );
    // The residual matches the injected noise (2 coordinates per point).
    assert!(
        (cal.rms / (sigma * std::f64::consts::SQRT_2) - 1.0).abs() < 0.15,
        "rms {}",
        cal.rms
    );
    for (name, tv, ev, sd) in [
        ("fx", t.fx, e.fx, s.fx),
        ("fy", t.fy, e.fy, s.fy),
        ("cx", t.cx, e.cx, s.cx),
        ("cy", t.cy, e.cy, s.cy),
    ] {
        assert!(
            sd > 0.0 && (ev - tv).abs() < 4.0 * sd,
            "{name}: {ev} vs {tv} (std {sd})"
        );
    }
    let (td, ed) = (
        truth.distortion.coefficients(),
        cal.model.distortion.coefficients(),
    );
    for i in 0..td.len() {
        let sd = s.distortion[i];
        assert!(
            sd > 0.0 && (ed[i] - td[i]).abs() < 4.0 * sd,
            "d[{i}]: {} vs {} (std {sd})",
            ed[i],
            td[i]
        );
    }
}

#[test]
fn synthetic_plumb_bob_recovered_within_uncertainty() {
    let truth = CameraModel {
        width: 800,
        height: 600,
        intrinsics: Intrinsics {
            fx: 610.0,
            fy: 605.0,
            cx: 405.0,
            cy: 296.0,
            skew: 0.0,
        },
        distortion: Distortion::PlumbBob {
            k: [-0.25, 0.09, -0.01],
            p: [0.0012, -0.0007],
        },
    };
    check_within_uncertainty(&truth, &CalibrationOptions::default(), 0.2);
}

#[test]
fn synthetic_fisheye_recovered_within_uncertainty() {
    let truth = CameraModel {
        width: 800,
        height: 600,
        intrinsics: Intrinsics {
            fx: 330.0,
            fy: 331.0,
            cx: 398.0,
            cy: 303.0,
            skew: 0.0,
        },
        distortion: Distortion::Fisheye {
            k: [0.02, -0.01, 0.004, -0.001],
        },
    };
    let options = CalibrationOptions {
        model: ModelKind::Fisheye,
        ..CalibrationOptions::default()
    };
    check_within_uncertainty(&truth, &options, 0.2);
}

#[test]
fn options_fix_what_they_say() {
    let truth = CameraModel {
        width: 800,
        height: 600,
        intrinsics: Intrinsics {
            fx: 600.0,
            fy: 600.0,
            cx: 399.5,
            cy: 299.5,
            skew: 0.0,
        },
        distortion: Distortion::PlumbBob {
            k: [-0.2, 0.05, 0.0],
            p: [0.0, 0.0],
        },
    };
    let views = synthetic_views(&truth, BoardSize { cols: 10, rows: 7 }, 0.1, 7);
    let options = CalibrationOptions {
        fix_aspect_ratio: true,
        zero_tangential: true,
        fix_principal_point: true,
        radial_terms: Some(2),
        ..CalibrationOptions::default()
    };
    let cal = calibrate(&views, 800, 600, &options).unwrap();
    let k = cal.model.intrinsics;
    assert_eq!((k.cx, k.cy), (399.5, 299.5));
    assert_eq!(k.fx, k.fy);
    let d = cal.model.distortion.coefficients();
    assert_eq!((d[2], d[3], d[4]), (0.0, 0.0, 0.0));
    assert_eq!((cal.std_dev.cx, cal.std_dev.distortion[4]), (0.0, 0.0));
    assert!(
        (k.fx - 600.0).abs() < 1.0 && (d[0] + 0.2).abs() < 0.01,
        "{k:?} {d:?}"
    );
    assert!(cal.outliers.iter().all(|o| !o));
}

#[test]
fn non_planar_rig_with_initial_guess() {
    let truth = CameraModel {
        width: 640,
        height: 480,
        intrinsics: Intrinsics {
            fx: 520.0,
            fy: 522.0,
            cx: 330.0,
            cy: 242.0,
            skew: 0.0,
        },
        distortion: Distortion::PlumbBob {
            k: [-0.15, 0.03, 0.0],
            p: [0.0005, -0.0004],
        },
    };
    // Two orthogonal boards forming a corner.
    let mut rig = Vec::new();
    for j in 0..6 {
        for i in 0..6 {
            rig.push([0.04 * i as f64, 0.04 * j as f64, 0.0]);
            rig.push([0.0, 0.04 * j as f64, 0.04 * (i + 1) as f64]);
        }
    }
    let mut noise = Noise(99);
    let views: Vec<View> = (0..6)
        .map(|i| {
            let a = i as f64;
            let pose = Pose::from_rvec(
                [0.2 + 0.1 * a.sin(), -0.6 + 0.1 * a, 0.05 * a],
                [-0.05, -0.1, 0.7 + 0.03 * a],
            );
            View {
                name: format!("rig{i}"),
                object: rig.clone(),
                image: rig
                    .iter()
                    .map(|p| {
                        let q = truth.project_world(&pose, *p).unwrap();
                        [q[0] + 0.1 * noise.normal(), q[1] + 0.1 * noise.normal()]
                    })
                    .collect(),
            }
        })
        .collect();
    let mut guess = truth;
    guess.intrinsics = Intrinsics {
        fx: 480.0,
        fy: 480.0,
        cx: 320.0,
        cy: 240.0,
        skew: 0.0,
    };
    guess.distortion = Distortion::None;
    assert!(calibrate(&views, 640, 480, &CalibrationOptions::default()).is_err());
    let options = CalibrationOptions {
        initial: Some(guess),
        ..CalibrationOptions::default()
    };
    let cal = calibrate(&views, 640, 480, &options).unwrap();
    let k = cal.model.intrinsics;
    assert!(
        (k.fx - 520.0).abs() < 2.0 && (k.cy - 242.0).abs() < 2.0,
        "{k:?}"
    );
    assert!(cal.rms < 0.2, "{}", cal.rms);
}

/// Renders a board through a distorted camera (3x3 supersampling) and checks the detector's
/// corners against the true projections.
#[test]
fn detector_is_subpixel_on_a_rendered_distorted_board() {
    let cam = CameraModel {
        width: 480,
        height: 360,
        intrinsics: Intrinsics {
            fx: 400.0,
            fy: 400.0,
            cx: 242.0,
            cy: 178.0,
            skew: 0.0,
        },
        distortion: Distortion::PlumbBob {
            k: [-0.2, 0.05, 0.0],
            p: [0.0, 0.0],
        },
    };
    let board = BoardSize { cols: 8, rows: 5 };
    let sq = 0.03;
    let pose = Pose::from_rvec([0.35, -0.3, 0.1], [-0.11, -0.06, 0.42]);
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut img = vec![0u8; w * h];
    let limit = cam.distortion.valid_limit();
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0f64;
            for sy in 0..3 {
                for sx in 0..3 {
                    let px = [
                        x as f64 + (sx as f64 - 1.0) / 3.0,
                        y as f64 + (sy as f64 - 1.0) / 3.0,
                    ];
                    let [xd, yd] = cam.intrinsics.to_normalized(px[0], px[1]);
                    let [xn, yn] = cam.distortion.undistort_with_limit(xd, yd, limit).unwrap();
                    let ray = [xn, yn, 1.0];
                    // Intersect with the board plane z = 0 in board coordinates.
                    let o = pose.to_world([0.0; 3]);
                    let d = pose.to_world(ray);
                    let d = [d[0] - o[0], d[1] - o[1], d[2] - o[2]];
                    let s = -o[2] / d[2];
                    let (u, v) = ((o[0] + s * d[0]) / sq + 1.0, (o[1] + s * d[1]) / sq + 1.0);
                    let on = u >= 0.0
                        && v >= 0.0
                        && u < (board.cols + 1) as f64
                        && v < (board.rows + 1) as f64;
                    let dark = on && (u.floor() as i64 + v.floor() as i64) % 2 == 0;
                    acc += if dark { 40.0 } else { 210.0 };
                }
            }
            img[y * w + x] = (acc / 9.0).round() as u8;
        }
    }
    let pts = ChessboardDetector::new()
        .detect(&img, w, h, board)
        .unwrap()
        .expect("board found");
    let object = board.object_points(sq);
    let truth: Vec<[f64; 2]> = object
        .iter()
        .map(|p| cam.project_world(&pose, *p).unwrap())
        .collect();
    // The detector's labelling is one of the board's symmetries: match by the nearest corner.
    let mut worst: f64 = 0.0;
    for p in &pts {
        let d = truth
            .iter()
            .map(|t| (t[0] - p[0]).hypot(t[1] - p[1]))
            .fold(f64::MAX, f64::min);
        worst = worst.max(d);
    }
    assert!(worst < 0.2, "worst corner error {worst} px");
    // And the labelling is a rigid relabelling of the true grid (not scrambled): neighbours in the
    // output are neighbours in the truth.
    let nearest = |p: [f64; 2]| {
        (0..truth.len())
            .min_by(|&a, &b| {
                (truth[a][0] - p[0])
                    .hypot(truth[a][1] - p[1])
                    .total_cmp(&(truth[b][0] - p[0]).hypot(truth[b][1] - p[1]))
            })
            .unwrap()
    };
    for r in 0..board.rows {
        for c in 0..board.cols - 1 {
            let a = nearest(pts[r * board.cols + c]);
            let b = nearest(pts[r * board.cols + c + 1]);
            let (ac, ar, bc, br) = (
                a % board.cols,
                a / board.cols,
                b % board.cols,
                b / board.cols,
            );
            assert_eq!(
                (ac as isize - bc as isize).abs() + (ar as isize - br as isize).abs(),
                1
            );
        }
    }
}

/// RAW calibration frames go through the ISP (never undistorted): the corners found in a
/// synth DNG are those of its noise-free render, which has the same lens distortion, up to
/// the noise.
#[test]
fn dng_views_are_developed_and_detected() {
    let rec = Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/synth-720p-rggb12");
    let board = BoardSize { cols: 9, rows: 6 };
    let (det, size) = calib::detect_views(
        &[rec.join("frame_000.dng"), rec.join("ideal_000.png")],
        board,
    )
    .unwrap();
    assert_eq!(size, (1280, 720));
    let raw = det[0].corners.as_ref().expect("board found in the DNG");
    let ideal = det[1].corners.as_ref().expect("board found in the render");
    let d: Vec<f64> = raw
        .iter()
        .zip(ideal)
        .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
        .collect();
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let worst = d.iter().copied().fold(0.0, f64::max);
    let n = raw.len() as f64;
    let bias = raw.iter().zip(ideal).fold([0.0; 2], |b, (a, c)| {
        [b[0] + (a[0] - c[0]) / n, b[1] + (a[1] - c[1]) / n]
    });
    eprintln!("DNG vs render corners: mean {mean:.3} px, worst {worst:.3} px, bias {bias:?}");
    // The render is noise-free and the DNG has shot and read noise, so corners scatter
    // (0.15 px mean measured); what the ISP must not add is a shift.
    assert!(
        mean < 0.25 && worst < 0.6,
        "DNG corners {mean:.3} (worst {worst:.3}) px off"
    );
    assert!(
        bias[0].abs() < 0.05 && bias[1].abs() < 0.05,
        "developing shifts corners by {bias:?} px"
    );
}
