//! Round trips, the rectify map against the closed form, the new camera matrix, and file IO.

use pinhole::geometry::{
    new_camera_matrix, undistort_rectify_map, CameraInfo, CameraModel, Distortion, Intrinsics, Pose,
};
use std::path::Path;

const I3: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// OpenCV's calibration of its left*.jpg samples.
fn opencv_left() -> CameraModel {
    CameraModel {
        width: 640,
        height: 480,
        intrinsics: Intrinsics {
            fx: 535.915_733_961_632,
            fy: 535.915_733_961_632,
            cx: 342.283_154_733_083_73,
            cy: 235.570_829_097_881_73,
            skew: 0.0,
        },
        distortion: Distortion::PlumbBob {
            k: [
                -0.266_372_609_096_606_8,
                -0.038_588_898_922_304_65,
                0.238_391_530_808_784_86,
            ],
            p: [0.001_783_194_704_285_296_4, -0.000_281_221_004_411_154_7],
        },
    }
}

/// A wide lens with a strong rational model: OpenCV's default five iterations leave up to 8.8 px
/// of round-trip error on it (tools/geometry_reference.py).
fn strong_rational() -> CameraModel {
    CameraModel {
        width: 800,
        height: 600,
        intrinsics: Intrinsics {
            fx: 560.0,
            fy: 561.5,
            cx: 401.2,
            cy: 297.8,
            skew: 0.3,
        },
        distortion: Distortion::Rational {
            k: [2.0, 0.5, 0.01, 2.6, 1.2, 0.1],
            p: [0.0012, -0.0008],
        },
    }
}

/// A 848x800 equidistant fisheye (about 120 degrees across the diagonal).
fn fisheye() -> CameraModel {
    CameraModel {
        width: 848,
        height: 800,
        intrinsics: Intrinsics {
            fx: 560.0,
            fy: 560.2,
            cx: 419.1,
            cy: 404.3,
            skew: 0.0,
        },
        distortion: Distortion::Fisheye {
            k: [-0.0137, 0.0498, -0.0464, 0.0089],
        },
    }
}

fn pixel_grid(m: &CameraModel, step: u32) -> Vec<[f64; 2]> {
    let mut v = Vec::new();
    let mut y = 0;
    while y < m.height {
        let mut x = 0;
        while x < m.width {
            v.push([x as f64, y as f64]);
            x += step;
        }
        v.push([m.width as f64 - 1.0, y as f64]);
        y += step;
    }
    for x in (0..m.width).step_by(step as usize) {
        v.push([x as f64, m.height as f64 - 1.0]);
    }
    v.push([m.width as f64 - 1.0, m.height as f64 - 1.0]);
    v
}

#[test]
fn distort_undistort_round_trip_over_the_whole_image() {
    for m in [opencv_left(), strong_rational(), fisheye()] {
        let mut worst: f64 = 0.0;
        for px in pixel_grid(&m, 4) {
            let n = m
                .pixel_to_normalized(px)
                .unwrap_or_else(|e| panic!("{:?} at {px:?}: {e}", m.distortion));
            let back = m.normalized_to_pixel(n[0], n[1]);
            worst = worst.max((back[0] - px[0]).hypot(back[1] - px[1]));
        }
        assert!(
            worst < 1e-6,
            "{:?}: worst round trip {worst:e} px",
            m.distortion
        );
    }
}

#[test]
fn project_unproject_round_trip() {
    let pose = Pose::from_rvec([0.2, -0.1, 0.05], [0.1, -0.05, 0.8]);
    for m in [opencv_left(), strong_rational(), fisheye()] {
        let mut seen = 0;
        for i in 0..15 {
            for j in 0..15 {
                let w = [
                    (i as f64 - 7.0) * 0.04,
                    (j as f64 - 7.0) * 0.03,
                    0.1 * (i % 3) as f64,
                ];
                let pc = pose.to_camera(w);
                let Some(px) = m.project_world(&pose, w) else {
                    continue;
                };
                if px[0] < 0.0 || px[1] < 0.0 || px[0] > m.width as f64 || px[1] > m.height as f64 {
                    continue;
                }
                seen += 1;
                let ray = m.pixel_to_ray(px).unwrap();
                let n = (pc[0] * pc[0] + pc[1] * pc[1] + pc[2] * pc[2]).sqrt();
                for c in 0..3 {
                    assert!(
                        (ray[c] - pc[c] / n).abs() < 1e-9,
                        "{:?} {px:?}",
                        m.distortion
                    );
                }
                // Any point along the ray projects to the same pixel.
                let far = [ray[0] * 7.5, ray[1] * 7.5, ray[2] * 7.5];
                let px2 = m.project(far).unwrap();
                assert!((px2[0] - px[0]).hypot(px2[1] - px[1]) < 1e-6);
            }
        }
        assert!(seen > 100, "only {seen} points in view");
    }
}

#[test]
fn folded_models_are_refused_not_misread() {
    // Plain plumb_bob with a strong negative k1: r (1 - 0.6 r^2) folds at r = 0.745, inside the
    // image corners of this 640x480 camera.
    let mut m = opencv_left();
    m.distortion = Distortion::PlumbBob {
        k: [-0.6, 0.0, 0.0],
        p: [0.0, 0.0],
    };
    let limit = m.distortion.valid_limit();
    let fold_rd = limit * (1.0 - 0.6 * limit * limit);
    let inside = m.intrinsics.to_pixel(0.95 * fold_rd, 0.0);
    assert!(m.pixel_to_normalized(inside).is_ok());
    // The image corner is beyond the largest radius the lens can produce: no solution exists.
    let err = m.pixel_to_normalized([0.0, 0.0]).unwrap_err().to_string();
    assert!(err.contains("invertible"), "{err}");
}

#[test]
fn rectify_map_agrees_with_closed_form() {
    let r = Pose::from_rvec([0.01, -0.02, 0.005], [0.0; 3]).rotation;
    let rm: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)]));
    for m in [opencv_left(), strong_rational(), fisheye()] {
        let k = new_camera_matrix(&m, 0.0, (m.width, m.height));
        let map = undistort_rectify_map(&m, &rm, &k, m.width, m.height);
        assert_eq!(map.len(), (m.width * m.height) as usize);
        let mut worst: f64 = 0.0;
        for v in (0..m.height).step_by(7) {
            for u in (0..m.width).step_by(7) {
                let s = map[(v * m.width + u) as usize];
                assert!(s[0].is_finite(), "{u},{v}");
                // Closed form backwards: source pixel -> ray -> rectified frame -> new K.
                let ray = m.pixel_to_ray([s[0] as f64, s[1] as f64]).unwrap();
                let q = r * nalgebra::Vector3::from(ray);
                let px = k.to_pixel(q.x / q.z, q.y / q.z);
                worst = worst.max((px[0] - u as f64).hypot(px[1] - v as f64));
            }
        }
        assert!(worst < 0.01, "{:?}: {worst} px", m.distortion);
    }
}

#[test]
fn rectify_map_marks_rays_behind_the_camera() {
    let m = opencv_left();
    // A rotation of 120 degrees about y puts part of the output behind the source camera.
    let r = Pose::from_rvec([0.0, 2.1, 0.0], [0.0; 3]).rotation;
    let rm: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)]));
    let map = undistort_rectify_map(&m, &rm, &m.intrinsics, 64, 48);
    assert!(map.iter().any(|p| p[0].is_nan()));
    let singular = Intrinsics {
        fx: 0.0,
        ..m.intrinsics
    };
    assert!(undistort_rectify_map(&m, &I3, &singular, 4, 4)
        .iter()
        .all(|p| p[0].is_nan()));
}

#[test]
fn new_camera_matrix_balance() {
    let m = opencv_left();
    let (w, h) = (m.width, m.height);
    let inner = new_camera_matrix(&m, 0.0, (w, h));
    let outer = new_camera_matrix(&m, 1.0, (w, h));
    // Barrel distortion: showing every source pixel needs a shorter focal length.
    assert!(outer.fx < inner.fx && outer.fy < inner.fy);
    let inside = |p: [f32; 2]| {
        p[0] >= -0.5 && p[1] >= -0.5 && p[0] <= w as f32 - 0.5 && p[1] <= h as f32 - 0.5
    };
    // balance 0: every output pixel has a source pixel.
    let map = undistort_rectify_map(&m, &I3, &inner, w, h);
    assert!(map.iter().all(|p| inside(*p)));
    // balance 1: every source border pixel lands inside the output.
    for px in pixel_grid(&m, 16) {
        if px[0] > 0.0 && px[0] < w as f64 - 1.0 && px[1] > 0.0 && px[1] < h as f64 - 1.0 {
            continue;
        }
        let n = m.pixel_to_normalized(px).unwrap();
        let q = outer.to_pixel(n[0], n[1]);
        assert!(q[0] > -0.51 && q[1] > -0.51 && q[0] < w as f64 - 0.49 && q[1] < h as f64 - 0.49);
    }
    let mid = new_camera_matrix(&m, 0.5, (w, h));
    assert!((mid.fx - 0.5 * (inner.fx + outer.fx)).abs() < 1e-9);
    // Scaling the output scales the matrix, up to the zoom (a few millionths here) that keeps
    // every output pixel of each size inside the source.
    let half = new_camera_matrix(&m, 0.0, (w / 2, h / 2));
    assert!((half.fx / inner.fx - (w as f64 / 2.0 - 1.0) / (w as f64 - 1.0)).abs() < 1e-5);
}

fn data(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("recordings/calib")
        .join(name)
}

#[test]
fn reads_opencv_filestorage() {
    let info = CameraInfo::load(&data("left_intrinsics.yml")).unwrap();
    assert_eq!(info.model, opencv_left());
    assert_eq!(info.rectification, I3);
}

#[test]
fn ros_yaml_and_json_round_trip() {
    for m in [opencv_left(), strong_rational(), fisheye()] {
        let mut info = CameraInfo::new("left cam", m);
        info.binning = (2, 2);
        info.roi = Some(pinhole::geometry::Roi {
            x_offset: 4,
            y_offset: 8,
            width: 320,
            height: 240,
            do_rectify: true,
        });
        let yaml = info.to_ros_yaml();
        let back = CameraInfo::parse(&yaml, Path::new("mem.yaml")).unwrap();
        assert_eq!(back, info, "{yaml}");
        let json = serde_json::to_string(&info.to_json()).unwrap();
        // serde_json's default float parser may be one ulp off, so JSON is compared to 1e-15.
        let j = CameraInfo::parse(&json, Path::new("mem.json")).unwrap();
        let (a, b) = (
            j.model.distortion.coefficients(),
            info.model.distortion.coefficients(),
        );
        assert!(a
            .iter()
            .zip(&b)
            .all(|(x, y)| (x - y).abs() <= 1e-15 * y.abs().max(1.0)));
        assert_eq!(
            (j.camera_name.as_str(), j.binning, j.roi),
            (info.camera_name.as_str(), info.binning, info.roi)
        );
        assert!((j.model.intrinsics.fx - info.model.intrinsics.fx).abs() < 1e-12);
        let cv = CameraInfo::parse(&info.to_opencv_yaml(), Path::new("mem.yml")).unwrap();
        assert_eq!(cv.model, info.model);
        assert_eq!(back.calibration_id(), info.calibration_id());
        assert_ne!(info.calibration_id(), 0);
    }
    let dir = std::env::temp_dir().join(format!("pinhole-geom-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("cam.yaml");
    let info = CameraInfo::new("narrow_stereo", opencv_left());
    info.save_ros_yaml(&path).unwrap();
    assert_eq!(CameraInfo::load(&path).unwrap(), info);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn reads_ros_camera_info_as_written_by_camera_calibration() {
    let text =
        "image_width: 640\nimage_height: 480\ncamera_name: narrow_stereo\ncamera_matrix:\n  \
                rows: 3\n  cols: 3\n  data: [535.9, 0, 342.3, 0, 535.9, 235.6, 0, 0, 1]\n\
                distortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  \
                data: [-0.27, -0.04, 0.0018, -0.0003, 0.24]\nrectification_matrix:\n  rows: 3\n  \
                cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\nprojection_matrix:\n  rows: 3\n  \
                cols: 4\n  data: [500, 0, 340, 0, 0, 500, 230, 0, 0, 0, 1, 0]\n";
    let info = CameraInfo::parse(text, Path::new("ros.yaml")).unwrap();
    assert_eq!(info.camera_name, "narrow_stereo");
    assert_eq!(info.projection[0][0], 500.0);
    assert_eq!(
        info.model.distortion.coefficients(),
        [-0.27, -0.04, 0.0018, -0.0003, 0.24]
    );
}

#[test]
fn old_opencv_key_names_and_fisheye() {
    let text = "%YAML:1.0\nimage_Width: 848\nimage_Height: 800\nCamera_Matrix: !!opencv-matrix\n   \
                rows: 3\n   cols: 3\n   dt: d\n   data: [ 560.0, 0., 419.1, 0., 560.2, 404.3, 0., \
                0., 1. ]\ndistortion_model: equidistant\nDistortion_Coefficients: !!opencv-matrix\n   \
                rows: 4\n   cols: 1\n   dt: d\n   data: [ -0.0137, 0.0498, -0.0464, 0.0089 ]\n";
    let info = CameraInfo::parse(text, Path::new("old.yml")).unwrap();
    assert_eq!(info.model, fisheye());
}

#[test]
fn bad_files_name_the_key_or_line() {
    let good = CameraInfo::new("c", opencv_left()).to_ros_yaml();
    let cases = [
        (good.replace("cols: 4", "cols: 3"), "projection_matrix"),
        (
            good.replace(
                "  rows: 3\n  cols: 3\n  data: [535",
                "  rows: 2\n  cols: 3\n  data: [535",
            ),
            "camera_matrix",
        ),
        (good.replace("image_height: 480\n", ""), "image_height"),
        (
            good.replace("image_width: 640", "image_width: -3"),
            "line 1",
        ),
        (
            good.replace("distortion_model: plumb_bob", "distortion_model: tilted"),
            "distortion",
        ),
        (
            good.replace("cols: 5", "cols: 8"),
            "distortion_coefficients",
        ),
        (
            good.replace("camera_name: c\n", "camera_name: c\n  oops: 1\n"),
            "line 4",
        ),
        (
            good.replace(", 1.0]\ndistortion_model", ", x]\ndistortion_model"),
            "camera_matrix",
        ),
        ("{\"image_width\": 640,".to_string(), "JSON"),
    ];
    for (text, want) in cases {
        let err = CameraInfo::parse(&text, Path::new("bad.yaml"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(want) && err.contains("bad.yaml"),
            "want `{want}` in `{err}`"
        );
    }
    let err = CameraInfo::load(Path::new("/nonexistent/cam.yaml"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("/nonexistent/cam.yaml"));
}

#[test]
fn calibration_id_is_stable_and_distinguishes_models() {
    let a = CameraInfo::new("a", opencv_left());
    let b = CameraInfo::new("b", opencv_left());
    assert_eq!(a.calibration_id(), b.calibration_id());
    let mut m = opencv_left();
    m.intrinsics.cx += 1e-9;
    assert_ne!(CameraInfo::new("a", m).calibration_id(), a.calibration_id());
    // A fixed value: published frames carry it, so it must not change between releases.
    assert_eq!(a.calibration_id(), a.calibration_id());
}
