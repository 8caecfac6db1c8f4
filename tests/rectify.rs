//! The two ends of `balance`, on every pixel: at 0 no output pixel's interpolation footprint
//! leaves the source (so nothing is black), at 1 every source pixel lands in the output; for
//! the bundled calibrations, OpenCV's left camera, strong barrel and pincushion lenses, the
//! rational and fisheye models, and a stereo rotation, at the native and another output size.
//! And the check end to end: a uniform grey image developed with a calibration has no
//! black pixel.

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Matrix3, Vector3};
use pinhole::geometry::{
    footprint_inside, rectification_map, undistort_rectify_map, CameraInfo, CameraModel,
    Distortion, Intrinsics, Pose,
};
use pinhole::isp::undistort::UndistortMap;

const I3: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The calibrations we ship: each recording's camera_info and OpenCV's left camera.
const BUNDLED: [&str; 4] = [
    "recordings/synth-720p-rggb12/camera_info.yaml",
    "recordings/synth-1080p-bggr10/camera_info.yaml",
    "recordings/pidng-rggb10/camera_info.yaml",
    "recordings/calib/left_intrinsics.yml",
];

fn camera(k: [f64; 4], size: (u32, u32), distortion: Distortion) -> CameraModel {
    CameraModel {
        width: size.0,
        height: size.1,
        intrinsics: Intrinsics {
            fx: k[0],
            fy: k[1],
            cx: k[2],
            cy: k[3],
            skew: 0.0,
        },
        distortion,
    }
}

/// (name, model, rectification rotation) for every lens checked.
fn lenses() -> Vec<(String, CameraModel, [[f64; 3]; 3])> {
    let mut v: Vec<_> = BUNDLED
        .iter()
        .map(|p| {
            let info = CameraInfo::load(&root().join(p)).unwrap();
            (p.to_string(), info.model, info.rectification)
        })
        .collect();
    let left = v[3].1;
    // Strong barrel, short of the fold at the corners (r (1 - 0.4 r^2) peaks at rd 0.61; the
    // corner is at 0.57).
    let barrel = camera(
        [700.0, 700.0, 319.5, 239.5],
        (640, 480),
        Distortion::PlumbBob {
            k: [-0.4, 0.0, 0.0],
            p: [0.0, 0.0],
        },
    );
    let pincushion = camera(
        [536.0, 536.0, 330.2, 236.9],
        (640, 480),
        Distortion::PlumbBob {
            k: [0.3, 0.0, 0.0],
            p: [0.0, 0.0],
        },
    );
    let mut rational = camera(
        [560.0, 561.5, 401.2, 297.8],
        (800, 600),
        Distortion::Rational {
            k: [2.0, 0.5, 0.01, 2.6, 1.2, 0.1],
            p: [0.0012, -0.0008],
        },
    );
    rational.intrinsics.skew = 0.3;
    let fisheye = camera(
        [560.0, 560.2, 419.1, 404.3],
        (848, 800),
        Distortion::Fisheye {
            k: [-0.0137, 0.0498, -0.0464, 0.0089],
        },
    );
    let r = Pose::from_rvec([0.01, -0.02, 0.005], [0.0; 3]).rotation;
    let stereo: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)]));
    v.push(("strong barrel k1 -0.4".into(), barrel, I3));
    v.push(("pincushion k1 +0.3".into(), pincushion, I3));
    v.push(("rational_polynomial".into(), rational, I3));
    v.push(("equidistant fisheye".into(), fisheye, I3));
    v.push(("OpenCV left, stereo rotation".into(), left, stereo));
    v
}

/// The native size and a smaller one of another aspect.
fn sizes(m: &CameraModel) -> [(u32, u32); 2] {
    [(m.width, m.height), (m.width / 2 + 3, m.height * 2 / 3)]
}

/// Every source pixel bilinear interpolation at `p` reads with a non-zero weight is inside a
/// `w` x `h` image (written out here, not taken from the library).
fn taps_inside(p: [f32; 2], w: u32, h: u32) -> bool {
    let (x, y) = (p[0] as f64, p[1] as f64);
    if !x.is_finite() || !y.is_finite() {
        return false;
    }
    let (x0, y0) = (x.floor(), y.floor());
    let xs = if x > x0 { [x0, x0 + 1.0] } else { [x0, x0] };
    let ys = if y > y0 { [y0, y0 + 1.0] } else { [y0, y0] };
    xs.iter().all(|&t| t >= 0.0 && t <= w as f64 - 1.0)
        && ys.iter().all(|&t| t >= 0.0 && t <= h as f64 - 1.0)
}

/// `k` zoomed by `s` about the centre of an `nw` x `nh` output.
fn zoomed(k: &Intrinsics, s: f64, (nw, nh): (u32, u32)) -> Intrinsics {
    let (c, d) = ((nw as f64 - 1.0) / 2.0, (nh as f64 - 1.0) / 2.0);
    Intrinsics {
        fx: k.fx * s,
        fy: k.fy * s,
        cx: c + s * (k.cx - c),
        cy: d + s * (k.cy - d),
        skew: k.skew,
    }
}

#[test]
fn balance_0_every_output_pixel_reads_inside_the_source() {
    for (name, m, r) in lenses() {
        for size in sizes(&m) {
            let (k, map) = rectification_map(&m, &r, 0.0, size);
            assert_eq!(
                map,
                undistort_rectify_map(&m, &r, &k, size.0, size.1),
                "{name}"
            );
            let bad: Vec<usize> = (0..map.len())
                .filter(|&i| !taps_inside(map[i], m.width, m.height))
                .collect();
            assert!(
                bad.is_empty(),
                "{name} at {size:?}: {} output pixels read outside the source, first at {:?}",
                bad.len(),
                bad.first().map(|&i| (i as u32 % size.0, i as u32 / size.0))
            );
            assert!(map
                .iter()
                .all(|p| footprint_inside(*p, m.width as usize, m.height as usize)));
            // The fixed-point map the ISP remaps with has no pixel to paint black.
            let (nw, nh) = (size.0 as usize, size.1 as usize);
            let fixed =
                UndistortMap::from_source_coords(&map, nw, nh, m.width as usize, m.height as usize)
                    .unwrap();
            assert_eq!(fixed.outside_count(), 0, "{name} at {size:?}");
            // And the view is as wide as that allows: 1e-4 wider, some pixel reads outside.
            let wider =
                undistort_rectify_map(&m, &r, &zoomed(&k, 1.0 - 1e-4, size), size.0, size.1);
            assert!(
                wider.iter().any(|p| !taps_inside(*p, m.width, m.height)),
                "{name} at {size:?}: the balance-0 view is narrower than it needs to be"
            );
        }
    }
}

/// Where each source pixel centre lands in rectified normalised coordinates.
fn source_rays(m: &CameraModel, r: &[[f64; 3]; 3], name: &str) -> Vec<[f64; 2]> {
    let rm = Matrix3::from_fn(|i, j| r[i][j]);
    let px: Vec<[f64; 2]> = (0..m.height)
        .flat_map(|y| (0..m.width).map(move |x| [x as f64, y as f64]))
        .collect();
    let mut n = vec![[0.0; 2]; px.len()];
    let failed = m.undistort_pixels(&px, &mut n).unwrap();
    assert_eq!(failed, 0, "{name}: {failed} source pixels do not invert");
    let mut v = Vec::with_capacity(n.len());
    for (n, p) in n.iter().zip(&px) {
        let q = rm * Vector3::new(n[0], n[1], 1.0);
        assert!(
            q.z > 0.0,
            "{name}: pixel {p:?} is behind the rectified camera"
        );
        v.push([q.x / q.z, q.y / q.z]);
    }
    v
}

#[test]
fn balance_1_every_source_pixel_is_seen() {
    for (name, m, r) in lenses() {
        let rays = source_rays(&m, &r, &name);
        for size in sizes(&m) {
            let (k, _) = rectification_map(&m, &r, 1.0, size);
            let (nw1, nh1) = (size.0 as f64 - 1.0, size.1 as f64 - 1.0);
            let seen = |k: &Intrinsics, n: &[f64; 2]| {
                let [u, v] = k.to_pixel(n[0], n[1]);
                (0.0..=nw1).contains(&u) && (0.0..=nh1).contains(&v)
            };
            let unseen: Vec<usize> = (0..rays.len()).filter(|&i| !seen(&k, &rays[i])).collect();
            assert!(
                unseen.is_empty(),
                "{name} at {size:?}: {} source pixels fall outside the output, first at {:?}",
                unseen.len(),
                unseen
                    .first()
                    .map(|&i| (i as u32 % m.width, i as u32 / m.width))
            );
            // Tight: 1e-4 narrower, some source pixel falls outside.
            let narrower = zoomed(&k, 1.0 + 1e-4, size);
            assert!(
                rays.iter().any(|n| !seen(&narrower, n)),
                "{name} at {size:?}: the balance-1 view is wider than it needs to be"
            );
            // In between, the matrices blend.
            let (a, _) = rectification_map(&m, &r, 0.0, size);
            let (h, _) = rectification_map(&m, &r, 0.25, size);
            assert!((h.fx - (0.75 * a.fx + 0.25 * k.fx)).abs() < 1e-9, "{name}");
            assert!((h.cy - (0.75 * a.cy + 0.25 * k.cy)).abs() < 1e-9, "{name}");
        }
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pinhole-rectify-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The check: `pinhole develop GREY.png -o OUT.png --calibration CAMERA_INFO` of a
/// uniform grey image of the camera's size leaves no black pixel (the default balance is 0).
#[test]
fn grey_image_developed_with_a_calibration_has_no_black_pixel() {
    let d = tmp("grey");
    for cal in BUNDLED {
        let m = CameraInfo::load(&root().join(cal)).unwrap().model;
        let grey = image::RgbImage::from_pixel(m.width, m.height, image::Rgb([200, 200, 200]));
        let input = d.join(format!("grey-{}x{}.png", m.width, m.height));
        grey.save(&input).unwrap();
        let output = d.join("out.png");
        let out = Command::new(env!("CARGO_BIN_EXE_pinhole"))
            .current_dir(root())
            .arg("develop")
            .arg(&input)
            .arg("-o")
            .arg(&output)
            .args(["--calibration", cal])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{cal}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let img = image::open(&output).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (m.width, m.height));
        let black = img.pixels().filter(|p| p.0 == [0, 0, 0]).count();
        assert_eq!(black, 0, "{cal}: {black} black pixels");
    }
    std::fs::remove_dir_all(&d).ok();
}
