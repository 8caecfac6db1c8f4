//! Replay of the committed recordings: golden frame hashes per config (determinism across runs
//! and thread counts), image quality of the developed frame against the synth ground truth, and
//! straight chessboard lines after undistortion.

use std::path::{Path, PathBuf};

use pinhole::calib::{BoardSize, ChessboardDetector};
use pinhole::config::{Config, Gamma, Pacing, WhiteBalance};
use pinhole::quality::denoise::psnr;

fn rec(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("recordings")
        .join(name)
}

fn fast(mut cfg: Config) -> Config {
    cfg.source.pacing = Pacing::Fast;
    cfg
}

fn hashes(cfg: &Config, name: &str) -> Vec<String> {
    let out = pinhole::app::replay(cfg, &rec(name), None).unwrap();
    assert_eq!(out.report.frames_bad, 0, "{:?}", out.report.warnings);
    assert_eq!(out.report.frames_out, out.report.frames_in);
    out.hashes
        .iter()
        .map(|(_, h)| format!("{h:016x}"))
        .collect()
}

/// Configs the goldens are kept for.
fn configs() -> Vec<(&'static str, Config)> {
    let default = fast(Config::default());
    let mut raw_like = default.clone();
    raw_like.isp.demosaic = "bilinear".into();
    raw_like.isp.white_balance = WhiteBalance::None;
    raw_like.isp.color_matrix = pinhole::config::ColorCorrection::None;
    raw_like.isp.gamma = Gamma::Linear;
    raw_like.isp.undistort.enabled = false;
    let mut quality = default.clone();
    quality.isp.demosaic = "quality".into();
    quality.isp.white_balance = WhiteBalance::GreyWorld;
    quality.isp.undistort.balance = 1.0;
    vec![
        ("default", default),
        ("raw-like", raw_like),
        ("quality", quality),
    ]
}

const RECORDINGS: [&str; 3] = ["synth-720p-rggb12", "synth-1080p-bggr10", "pidng-rggb10"];

/// Golden FNV-1a 64 hashes of each frame's RGB bytes, per (recording, config). A change here
/// means the pixels changed: say why in the commit.
const GOLDEN: &[(&str, &str, &[&str])] = &[
    (
        "synth-720p-rggb12",
        "default",
        &["2db0f8deaa3e6a3f", "9e8bb63dd0e8b4cd", "95725a93ca45482e"],
    ),
    (
        "synth-720p-rggb12",
        "raw-like",
        &["de0cf31134c41e94", "5c5af4f074fc09c8", "dcd872361cbb0027"],
    ),
    (
        "synth-720p-rggb12",
        "quality",
        &["6c9fc0d894d16732", "cdd04c7eb4d1344d", "4531f26e84f0e297"],
    ),
    (
        "synth-1080p-bggr10",
        "default",
        &["adf4dd756722e8ef", "d3f8d4fea3669e1a"],
    ),
    (
        "synth-1080p-bggr10",
        "raw-like",
        &["5abf598a6cac117d", "dcd57ac0c03fcb5e"],
    ),
    (
        "synth-1080p-bggr10",
        "quality",
        &["576159695167fb37", "44febdf3c6895522"],
    ),
    (
        "pidng-rggb10",
        "default",
        &["a6ce3a9f1628dd86", "36382e14202cc6c7"],
    ),
    (
        "pidng-rggb10",
        "raw-like",
        &["b2c9bc8a4871abee", "474366bd9ec7bc5d"],
    ),
    (
        "pidng-rggb10",
        "quality",
        &["616df18b3d34c546", "cfbe115253c51b75"],
    ),
];

#[test]
fn replay_matches_golden_hashes() {
    let mut got = Vec::new();
    for r in RECORDINGS {
        for (cname, cfg) in configs() {
            got.push((r, cname, hashes(&cfg, r)));
        }
    }
    let mut listing = String::new();
    for (r, c, h) in &got {
        listing.push_str(&format!("    (\"{r}\", \"{c}\", &{h:?}),\n"));
    }
    assert_eq!(GOLDEN.len(), got.len(), "golden table:\n{listing}");
    for ((r, c, h), (gr, gc, gh)) in got.iter().zip(GOLDEN) {
        assert_eq!((*r, *c), (*gr, *gc));
        assert_eq!(h, gh, "{r} with {c}: frame hashes changed; now:\n{listing}");
    }
}

#[test]
fn replay_is_deterministic_across_threads_and_runs() {
    let mut cfg = fast(Config::default());
    let a = hashes(&cfg, "synth-720p-rggb12");
    cfg.graph.threads = 1;
    let b = hashes(&cfg, "synth-720p-rggb12");
    cfg.graph.threads = 5;
    cfg.graph.queue_depth = 1;
    let c = hashes(&cfg, "synth-720p-rggb12");
    assert_eq!(a, b);
    assert_eq!(a, c);
    // Frames differ from each other (the chart moves), so equal hashes mean equal frames.
    assert_ne!(a[0], a[1]);
}

#[test]
fn developed_frame_is_close_to_ground_truth() {
    // The full ISP (as-shot WB, camera matrix, sRGB) without undistortion, against the
    // noise-free render with the same distortion.
    let mut cfg = Config::default();
    cfg.isp.undistort.enabled = false;
    for (name, demosaic, bound) in [
        // Measured: 30.16, 35.16, 28.02, 26.80 dB. The noise is the sensor model's shot and
        // read noise, which no demosaic removes; the bounds leave ~0.1-0.5 dB of margin.
        ("synth-720p-rggb12", "malvar", 30.0),
        ("synth-720p-rggb12", "quality", 34.5),
        ("synth-1080p-bggr10", "malvar", 27.5),
        ("pidng-rggb10", "malvar", 26.5),
    ] {
        cfg.isp.demosaic = demosaic.into();
        let dng = rec(name).join("frame_000.dng");
        let got = pinhole::app::develop_file(&cfg, &dng, 2).unwrap();
        let truth = image::open(rec(name).join("ideal_000.png"))
            .unwrap()
            .to_rgb8();
        let p = psnr(&got.data, truth.as_raw());
        eprintln!("{name} {demosaic}: PSNR {p:.2} dB against the noise-free render");
        assert!(p >= bound, "{name} {demosaic}: PSNR {p:.2} dB < {bound}");
    }
}

/// Largest distance of a corner from the total-least-squares line through its row or column.
fn worst_line_residual(corners: &[[f64; 2]], cols: usize, rows: usize) -> f64 {
    let mut worst = 0.0f64;
    let mut lines: Vec<Vec<[f64; 2]>> = Vec::new();
    for r in 0..rows {
        lines.push((0..cols).map(|c| corners[r * cols + c]).collect());
    }
    for c in 0..cols {
        lines.push((0..rows).map(|r| corners[r * cols + c]).collect());
    }
    for pts in lines {
        let n = pts.len() as f64;
        let (mx, my) = (
            pts.iter().map(|p| p[0]).sum::<f64>() / n,
            pts.iter().map(|p| p[1]).sum::<f64>() / n,
        );
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for p in &pts {
            let (dx, dy) = (p[0] - mx, p[1] - my);
            sxx += dx * dx;
            sxy += dx * dy;
            syy += dy * dy;
        }
        // The line's normal is the eigenvector of the smaller eigenvalue.
        let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
        let (nx, ny) = (-theta.sin(), theta.cos());
        for p in &pts {
            worst = worst.max(((p[0] - mx) * nx + (p[1] - my) * ny).abs());
        }
    }
    worst
}

fn board_residual(cfg: &Config, dng: &Path) -> f64 {
    let rgb = pinhole::app::develop_file(cfg, dng, 2).unwrap();
    let gray: Vec<u8> = rgb
        .data
        .chunks_exact(3)
        .map(|p| ((u32::from(p[0]) * 77 + u32::from(p[1]) * 150 + u32::from(p[2]) * 29) >> 8) as u8)
        .collect();
    let board = BoardSize { cols: 9, rows: 6 };
    let corners = ChessboardDetector::new()
        .detect(&gray, rgb.width, rgb.height, board)
        .unwrap()
        .expect("the synth chessboard is found");
    worst_line_residual(&corners, 9, 6)
}

#[test]
fn chessboard_lines_are_straight_after_undistortion() {
    for name in ["synth-720p-rggb12", "synth-1080p-bggr10"] {
        let dng = rec(name).join("frame_000.dng");
        let mut cfg = Config::default();
        cfg.isp.undistort.calibration = Some(rec(name).join("camera_info.yaml"));
        let straight = board_residual(&cfg, &dng);
        cfg.isp.undistort.enabled = false;
        let bent = board_residual(&cfg, &dng);
        eprintln!("{name}: worst corner-to-line distance {bent:.3} px distorted, {straight:.3} px undistorted");
        // Measured on the 720p recording: 0.520 px distorted, 0.242 px undistorted (what is left
        // is the corner detector's noise on a noisy RAW frame).
        assert!(
            bent > 0.4,
            "{name}: the test lens must bend lines visibly ({bent:.3} px)"
        );
        assert!(
            straight < 0.3,
            "{name}: lines not straight after undistortion ({straight:.3} px)"
        );
        assert!(
            straight < bent * 0.6,
            "{name}: undistortion must straighten the lines"
        );
    }
}

/// The kernels run through AVX2 copies where the CPU has them (`isp::simd`); the baseline
/// copies must give the same bytes, or replay would differ between machines.
#[test]
fn baseline_and_wide_vector_kernels_give_the_same_bytes() {
    let flag_sets: [&[&str]; 4] = [
        &[],
        &[
            "--demosaic",
            "bilinear",
            "--white-balance",
            "none",
            "--color-matrix",
            "none",
            "--gamma",
            "linear",
        ],
        &["--demosaic", "quality", "--white-balance", "grey-world"],
        // The denoiser's explicit-AVX2 lanes against their portable twin.
        &["--denoise", "12"],
    ];
    let run = |simd: &str, recording: &str, flags: &[&str]| -> Vec<String> {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_pinhole"))
            .env("PINHOLE_SIMD", simd)
            .arg("replay")
            .arg(rec(recording))
            .args(["--pacing", "fast", "--hashes"])
            .args(flags)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| l.split("fnv1a64 ").nth(1).map(str::to_owned))
            .collect()
    };
    for r in RECORDINGS {
        for (i, flags) in flag_sets.iter().enumerate() {
            let wide = run("auto", r, flags);
            let base = run("baseline", r, flags);
            assert!(!wide.is_empty());
            assert_eq!(wide, base, "{r} with flags {flags:?}: SIMD paths differ");
            if i == 0 {
                let golden = GOLDEN
                    .iter()
                    .find(|(gr, gc, _)| *gr == r && *gc == "default")
                    .unwrap()
                    .2;
                assert_eq!(wide, golden.to_vec(), "{r}: CLI replay differs from golden");
            }
        }
    }
}
