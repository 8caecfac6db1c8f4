//! `synth`: determinism, ground truth consistency (corners, patch colours), the sensor's noise
//! model, and the committed recordings' ground truth.

use pinhole::raw::decode_file;
use pinhole::synth::{color, render, write_recording, Chart, SceneKind, SynthParams};
use std::path::{Path, PathBuf};

fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("synth-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn small() -> SynthParams {
    let mut p = SynthParams::new(320, 240);
    p.frames = 2;
    p.supersample = 2;
    p.black_level = 64;
    p
}

fn load_truth(dir: &Path) -> toml::Table {
    toml::from_str(&std::fs::read_to_string(dir.join("truth.toml")).unwrap()).unwrap()
}

fn pairs(v: &toml::Value) -> Vec<[f64; 2]> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let a = p.as_array().unwrap();
            [a[0].as_float().unwrap(), a[1].as_float().unwrap()]
        })
        .collect()
}

#[test]
fn same_command_same_bytes() {
    let (a, b) = (scratch("det-a"), scratch("det-b"));
    let mut p = small();
    write_recording(&a, &p).unwrap();
    p.threads = 3; // thread count must not matter
    write_recording(&b, &p).unwrap();
    let mut names: Vec<_> = std::fs::read_dir(&a)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    names.sort();
    assert_eq!(names.len(), 7, "{names:?}");
    for n in names {
        let x = std::fs::read(a.join(&n)).unwrap();
        let y = std::fs::read(b.join(&n)).unwrap();
        assert!(x == y, "{n:?} differs between runs");
    }
    let r = pinhole::recording::Recording::open(&a).unwrap();
    assert_eq!(r.frames.len(), 2);
    assert_eq!(r.frames[1].timestamp_ns, 33_333_333);
    let f0 = decode_file(&r.frames[0].path).unwrap();
    let f1 = decode_file(&r.frames[1].path).unwrap();
    assert_ne!(f0.data, f1.data);
}

/// The ideal image at each projected patch centre has the patch's reference colour (scaled by
/// the exposure), and the chessboard alternates around each projected inner corner.
#[test]
fn truth_matches_the_ideal_images() {
    for (name, dir) in [
        ("tmp", None),
        ("720p", Some("synth-720p-rggb12")),
        ("pidng", Some("pidng-rggb10")),
    ] {
        let dir = match dir {
            Some(d) => Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("recordings")
                .join(d),
            None => {
                let d = scratch("truth");
                write_recording(&d, &small()).unwrap();
                d
            }
        };
        let t = load_truth(&dir);
        let exposure = t["sensor"]["exposure"].as_float().unwrap();
        let patches = t["patches"].as_array().unwrap();
        for fr in t["frames"].as_array().unwrap() {
            let img = image::open(dir.join(fr["ideal"].as_str().unwrap()))
                .unwrap()
                .to_rgb8();
            let at = |x: f64, y: f64| img.get_pixel(x.round() as u32, y.round() as u32).0;
            for (p, c) in patches.iter().zip(pairs(&fr["patch_centers_px"])) {
                let want: Vec<u8> = p["srgb"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| {
                        let lin = color::srgb_decode(v.as_integer().unwrap() as f64 / 255.0);
                        (color::srgb_encode(lin * exposure) * 255.0).round() as u8
                    })
                    .collect();
                let got = at(c[0], c[1]);
                for i in 0..3 {
                    assert!(
                        (got[i] as i32 - want[i] as i32).abs() <= 1,
                        "{name}: patch {} at {c:?}: {got:?} vs {want:?}",
                        p["name"]
                    );
                }
            }
            let corners = pairs(&fr["corners_px"]);
            assert_eq!(corners.len(), 54);
            for c in corners {
                // Diagonal neighbours 2.5 px away: same colour across, opposite along the
                // other diagonal (a saddle) — only true if the corner is where truth says.
                let d = 2.5;
                let l = |dx: f64, dy: f64| at(c[0] + dx, c[1] + dy)[1] as i32;
                let (a, b) = (l(-d, -d), l(d, d));
                let (e, f) = (l(d, -d), l(-d, d));
                assert!((a - b).abs() < 40 && (e - f).abs() < 40, "{name} {c:?}");
                assert!((a - e).abs() > 100, "{name} corner {c:?}: {a} {e}");
            }
        }
    }
}

#[test]
fn noise_follows_the_shot_and_read_model() {
    let mut p = SynthParams::new(256, 192);
    p.scene = SceneKind::Checker;
    p.gain = 2.0;
    p.read_noise = 3.0;
    p.black_level = 64;
    p.supersample = 1;
    let chart = Chart::new(p.scene).unwrap();
    let noisy = render(&p, &chart, 0).unwrap().raw;
    let mut q = p.clone();
    q.gain = 1e-6;
    q.read_noise = 0.0;
    let clean = render(&q, &chart, 0).unwrap().raw;
    // Residual variance against the noise-free mosaic, binned by signal level.
    let (mut lo, mut hi) = ((0.0, 0.0, 0usize), (0.0, 0.0, 0usize));
    for (&n, &c) in noisy.data.iter().zip(&clean.data) {
        let s = c as f64 - 64.0;
        let r = n as f64 - c as f64;
        let bin = if s < 300.0 {
            &mut lo
        } else if s > 1500.0 {
            &mut hi
        } else {
            continue;
        };
        bin.0 += s;
        bin.1 += r * r;
        bin.2 += 1;
    }
    for (s, v, n) in [lo, hi] {
        assert!(n > 1000);
        let (s, v) = (s / n as f64, v / n as f64);
        let model = p.gain * s + p.read_noise * p.read_noise;
        assert!(
            (v / model - 1.0).abs() < 0.15,
            "signal {s}: var {v} vs model {model}"
        );
    }
}

#[test]
fn illuminant_changes_the_neutral_and_bad_params_are_refused() {
    let mut p = small();
    p.illuminant = "a".into();
    let chart = Chart::new(SceneKind::Mixed).unwrap();
    let a = render(&p, &chart, 0).unwrap().raw.meta;
    p.illuminant = "d65".into();
    let d = render(&p, &chart, 0).unwrap().raw.meta;
    let (na, nd) = (a.as_shot_neutral.unwrap(), d.as_shot_neutral.unwrap());
    // Tungsten light: much less blue relative to red than daylight.
    assert!(na[2] / na[0] < 0.6 * (nd[2] / nd[0]), "{na:?} {nd:?}");
    assert_eq!(a.color_matrices[0].illuminant, 17);
    assert_eq!(d.color_matrices[0].illuminant, 21);
    for f in [
        |p: &mut SynthParams| p.illuminant = "sodium".into(),
        |p: &mut SynthParams| p.bits = 7,
        |p: &mut SynthParams| p.camera.width = 15,
        |p: &mut SynthParams| p.gain = -1.0,
        |p: &mut SynthParams| p.black_level = 4000,
    ] {
        let mut q = small();
        f(&mut q);
        assert!(q.validate().is_err());
    }
}
