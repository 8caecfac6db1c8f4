//! Speed of the geometry hot paths: undistorting every pixel centre (the same points
//! tools/geometry_reference.py gives OpenCV's undistortPoints), building the rectify map,
//! detecting a chessboard, and calibrating OpenCV's 13 left views; then the round-trip accuracy
//! of the undistorted points and, in the same run, OpenCV's numbers for the same points and
//! views (tools/geometry_reference.py, when python3 has OpenCV).

use criterion::{criterion_group, Criterion, Throughput};
use pinhole::calib::{self, BoardSize, CalibrationOptions, ChessboardDetector, View};
use pinhole::geometry::{
    new_camera_matrix, undistort_rectify_map, CameraModel, Distortion, Intrinsics,
};
use std::hint::black_box;
use std::path::{Path, PathBuf};

fn models() -> Vec<(&'static str, CameraModel)> {
    vec![
        (
            "opencv_left_plumb_bob",
            CameraModel {
                width: 640,
                height: 480,
                intrinsics: Intrinsics {
                    fx: 535.915733961632,
                    fy: 535.915733961632,
                    cx: 342.2831547330837,
                    cy: 235.5708290978817,
                    skew: 0.0,
                },
                distortion: Distortion::PlumbBob {
                    k: [
                        -0.2663726090966068,
                        -0.03858889892230465,
                        0.2383915308087849,
                    ],
                    p: [0.001783194704285296, -0.0002812210044111547],
                },
            },
        ),
        (
            "strong_rational",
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
            },
        ),
    ]
}

fn undistort(c: &mut Criterion) {
    let mut g = c.benchmark_group("undistort_pixels");
    for (name, m) in models() {
        let px: Vec<[f64; 2]> = (0..m.height)
            .flat_map(|y| (0..m.width).map(move |x| [x as f64, y as f64]))
            .collect();
        let mut out = vec![[0.0; 2]; px.len()];
        g.throughput(Throughput::Elements(px.len() as u64));
        g.bench_function(name, |b| {
            b.iter(|| black_box(m.undistort_pixels(black_box(&px), &mut out).unwrap()))
        });
    }
    g.finish();
}

fn rectify(c: &mut Criterion) {
    let (_, m) = models().remove(0);
    let k = new_camera_matrix(&m, 0.0, (m.width, m.height));
    let r = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    c.bench_function("undistort_rectify_map_640x480", |b| {
        b.iter(|| black_box(undistort_rectify_map(&m, &r, &k, 640, 480)))
    });
}

fn left_images() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/calib");
    let mut v: Vec<PathBuf> = (1..=14)
        .map(|i| dir.join(format!("left{i:02}.jpg")))
        .filter(|p| p.exists())
        .collect();
    v.sort();
    v
}

fn chessboard(c: &mut Criterion) {
    let board = BoardSize { cols: 9, rows: 6 };
    let images: Vec<_> = left_images()
        .iter()
        .map(|p| calib::load_gray(p).unwrap())
        .collect();
    let mut det = ChessboardDetector::new();
    c.bench_function("chessboard_detect_13_views_640x480", |b| {
        b.iter(|| {
            for (g, w, h) in &images {
                black_box(det.detect(g, *w as usize, *h as usize, board).unwrap());
            }
        })
    });
    let object = board.object_points(0.025);
    let views: Vec<View> = images
        .iter()
        .enumerate()
        .filter_map(|(i, (g, w, h))| {
            det.detect(g, *w as usize, *h as usize, board)
                .unwrap()
                .map(|image| View {
                    name: format!("left{i}"),
                    object: object.clone(),
                    image,
                })
        })
        .collect();
    let options = CalibrationOptions {
        fix_aspect_ratio: true,
        ..CalibrationOptions::default()
    };
    let mut g = c.benchmark_group("calibrate");
    g.sample_size(10);
    g.bench_function("calibrate_13_views_fix_aspect", |b| {
        b.iter(|| black_box(calib::calibrate(&views, 640, 480, &options).unwrap()))
    });
    g.finish();
}

/// Round trip of every pixel centre (undistort, then distort and project again), the
/// accuracy the same points get from OpenCV's undistortPoints in `tools/geometry_reference.py`.
fn accuracy() {
    println!("undistort every pixel centre, round trip through the forward model (pinhole):");
    for (name, m) in models() {
        let px: Vec<[f64; 2]> = (0..m.height)
            .flat_map(|y| (0..m.width).map(move |x| [x as f64, y as f64]))
            .collect();
        let mut out = vec![[0.0; 2]; px.len()];
        let refused = m.undistort_pixels(&px, &mut out).unwrap();
        let (mut max, mut sum) = (0.0f64, 0.0);
        for (p, n) in px.iter().zip(&out) {
            if n[0].is_nan() {
                continue; // beyond the model's invertible radius: reported, not guessed
            }
            let b = m.normalized_to_pixel(n[0], n[1]);
            let e = (b[0] - p[0]).hypot(b[1] - p[1]);
            max = max.max(e);
            sum += e;
        }
        println!(
            "  {name:24} max {max:.3e} px  mean {:.3e} px  ({refused} of {} points refused as \
             not invertible)",
            sum / (px.len() - refused) as f64,
            px.len()
        );
    }
}

/// The OpenCV side, in the same run when python3 with OpenCV is at hand.
fn peer() {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/geometry_reference.py");
    match std::process::Command::new("python3").arg(&script).output() {
        Ok(o) if o.status.success() => print!("{}", String::from_utf8_lossy(&o.stdout)),
        Ok(o) => println!(
            "peer (OpenCV) not run: {}",
            String::from_utf8_lossy(&o.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ),
        Err(e) => println!("peer (OpenCV) not run: {e}"),
    }
}

criterion_group!(benches, undistort, rectify, chessboard);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    accuracy();
    peer();
}
