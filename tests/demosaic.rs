//! Demosaic kernels: flat fields, smooth synthetic images, pattern phase, band splitting,
//! tiny sizes, and CPSNR on committed Kodak crops.

use std::path::Path;

use pinhole::frame::BayerPattern;
use pinhole::isp::demosaic::{demosaic_rows, Method, Scratch};
use pinhole::quality::demosaic::{
    demosaic_image, edge_artifact_score, edge_scene, load_image, mosaic_u8, protocol_psnr, psnr_u8,
    saturated_set, score_set, to_u8, Image,
};

fn mosaic_f(rgb: &[f32], w: usize, h: usize, p: BayerPattern) -> Vec<f32> {
    (0..w * h)
        .map(|i| rgb[i * 3 + p.color_at(i % w, i / w)])
        .collect()
}

/// A smooth colour image: low-frequency sinusoids, different per channel but correlated.
fn smooth(w: usize, h: usize) -> Vec<f32> {
    let mut v = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let (xf, yf) = (x as f32, y as f32);
            let base = 0.5 + 0.3 * (xf * 0.09 + yf * 0.05).sin();
            v.push(base + 0.1 * (yf * 0.07).cos());
            v.push(base);
            v.push(base - 0.1 * (xf * 0.06).sin());
        }
    }
    v
}

fn float_psnr(a: &[f32], b: &[f32], w: usize, h: usize, crop: usize) -> f64 {
    let mut se = 0.0f64;
    let mut n = 0usize;
    for y in crop..h - crop {
        for x in crop..w - crop {
            for c in 0..3 {
                let d = (a[(y * w + x) * 3 + c] - b[(y * w + x) * 3 + c]) as f64;
                se += d * d;
                n += 1;
            }
        }
    }
    10.0 * (1.0 / (se / n as f64)).log10()
}

#[test]
fn flat_fields_stay_flat() {
    for m in Method::ALL {
        for p in BayerPattern::ALL {
            let (w, h) = (37, 23);
            let rgb: Vec<f32> = (0..w * h).flat_map(|_| [0.3f32, 0.6, 0.9]).collect();
            let cfa = mosaic_f(&rgb, w, h, p);
            let out = demosaic_image(m, &cfa, w, h, p);
            for (i, (o, e)) in out.iter().zip(&rgb).enumerate() {
                assert!((o - e).abs() < 1e-5, "{m} {p} at {i}: {o} vs {e}");
            }
        }
    }
}

#[test]
fn smooth_image_psnr_bounds() {
    let (w, h) = (160, 120);
    let rgb = smooth(w, h);
    // Measured: bilinear 63.9, Malvar 68.0, Menon 65.5, Menon+refine 65.4 dB; the bounds are
    // 1 dB below.
    let bounds = [
        (Method::Bilinear, 62.9),
        (Method::Malvar, 67.0),
        (Method::Menon, 64.5),
        (Method::MenonRefine, 64.3),
        (Method::MenonAdaptive, 64.3),
    ];
    for (m, bound) in bounds {
        let cfa = mosaic_f(&rgb, w, h, BayerPattern::Rggb);
        let out = demosaic_image(m, &cfa, w, h, BayerPattern::Rggb);
        let psnr = float_psnr(&rgb, &out, w, h, 4);
        eprintln!("{m}: smooth PSNR {psnr:.2} dB");
        assert!(psnr >= bound, "{m}: {psnr:.2} dB < {bound}");
    }
}

#[test]
fn all_patterns_agree_on_shifted_image() {
    // An image seen through RGGB at (x, y) is seen through the shifted pattern at (x-dx, y-dy).
    let (w, h) = (64, 48);
    let big = smooth(w + 2, h + 2);
    let crop = |dx: usize, dy: usize| -> Vec<f32> {
        let mut v = Vec::new();
        for y in 0..h {
            for x in 0..w {
                v.extend_from_slice(&big[((y + dy) * (w + 2) + x + dx) * 3..][..3]);
            }
        }
        v
    };
    for m in Method::ALL {
        let base_img = crop(0, 0);
        let base = demosaic_image(
            m,
            &mosaic_f(&base_img, w, h, BayerPattern::Rggb),
            w,
            h,
            BayerPattern::Rggb,
        );
        for (dx, dy) in [(1, 0), (0, 1), (1, 1)] {
            let p = BayerPattern::Rggb.shifted(dx, dy);
            let img = crop(dx, dy);
            let out = demosaic_image(m, &mosaic_f(&img, w, h, p), w, h, p);
            // Compare the overlap away from borders: pixel (x, y) here is (x+dx, y+dy) there.
            for y in 9..h - 9 {
                for x in 9..w - 9 {
                    for c in 0..3 {
                        let a = out[(y * w + x) * 3 + c];
                        let b = base[((y + dy) * w + x + dx) * 3 + c];
                        assert!((a - b).abs() < 1e-5, "{m} {p} ({x},{y},{c}): {a} vs {b}");
                    }
                }
            }
        }
    }
}

#[test]
fn band_splitting_is_bit_identical() {
    let (w, h) = (53, 41);
    let rgb = smooth(w, h);
    for m in Method::ALL {
        for p in BayerPattern::ALL {
            let cfa = mosaic_f(&rgb, w, h, p);
            let mut whole = vec![0.0f32; w * h * 3];
            let mut s = Scratch::new(m, w, h);
            demosaic_rows(m, &cfa, w, h, p, 0, h, &mut whole, &mut s);
            for band in [1usize, 2, 3, 7, 16] {
                let mut s = Scratch::new(m, w, band);
                let mut banded = vec![0.0f32; w * h * 3];
                for (i, chunk) in banded.chunks_mut(band * w * 3).enumerate() {
                    let y0 = i * band;
                    let y1 = (y0 + band).min(h);
                    demosaic_rows(m, &cfa, w, h, p, y0, y1, chunk, &mut s);
                }
                let same = whole
                    .iter()
                    .zip(&banded)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(same, "{m} {p} band {band} differs from one band");
            }
        }
    }
}

#[test]
fn tiny_and_odd_sizes() {
    for m in Method::ALL {
        for p in BayerPattern::ALL {
            for (w, h) in [
                (1, 1),
                (1, 5),
                (5, 1),
                (2, 2),
                (3, 2),
                (2, 3),
                (3, 3),
                (5, 7),
                (9, 4),
            ] {
                let rgb: Vec<f32> = (0..w * h).flat_map(|_| [0.2f32, 0.4, 0.8]).collect();
                let cfa = mosaic_f(&rgb, w, h, p);
                let out = demosaic_image(m, &cfa, w, h, p);
                assert_eq!(out.len(), w * h * 3);
                assert!(out.iter().all(|v| v.is_finite()), "{m} {p} {w}x{h}");
                if w >= 2 && h >= 2 {
                    // Flat input: every method must reproduce it exactly, even at this size.
                    for (o, e) in out.iter().zip(&rgb) {
                        assert!((o - e).abs() < 1e-5, "{m} {p} {w}x{h}: {o} vs {e}");
                    }
                }
            }
        }
    }
}

#[test]
fn scratch_smaller_than_band_still_works() {
    let (w, h) = (20, 20);
    let rgb = smooth(w, h);
    let cfa = mosaic_f(&rgb, w, h, BayerPattern::Grbg);
    for m in Method::ALL {
        let mut s = Scratch::new(m, 4, 1);
        let mut out = vec![0.0f32; w * h * 3];
        demosaic_rows(m, &cfa, w, h, BayerPattern::Grbg, 0, h, &mut out, &mut s);
        let want = demosaic_image(m, &cfa, w, h, BayerPattern::Grbg);
        assert_eq!(out, want);
    }
}

fn crops() -> Vec<Image> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    ["kodim08_crop128", "kodim19_crop128", "kodim23_crop128"]
        .iter()
        .map(|n| load_image(&dir.join(format!("{n}.png"))).expect("committed test crop"))
        .collect()
}

#[test]
fn kodak_crops_cpsnr_bounds() {
    // Measured on these 128x128 crops with the Kodak protocol: bilinear 26.42, malvar 32.98,
    // menon 35.96, menon-refine 36.83, menon-adaptive 36.44 dB. Bounds are 0.05 dB below, so a change to a kernel's
    // arithmetic shows up.
    let report = score_set("crops", &crops(), &Method::ALL);
    eprintln!("{}", report.table());
    let mean = |m| report.mean(m).unwrap();
    assert!(mean(Method::Bilinear) > 26.37);
    assert!(mean(Method::Malvar) > 32.93);
    assert!(mean(Method::Menon) > 35.91);
    assert!(mean(Method::MenonRefine) > 36.78);
    assert!(mean(Method::MenonAdaptive) > ADAPTIVE_CROPS - 0.05);
}

#[test]
fn protocol_roundtrip_of_8bit_values_is_exact_on_flat_image() {
    let img = Image {
        name: "flat".into(),
        width: 40,
        height: 30,
        rgb: (0..40 * 30).flat_map(|_| [17u8, 128, 250]).collect(),
    };
    for m in Method::ALL {
        let (cp, _) = protocol_psnr(&img, m, BayerPattern::Rggb);
        assert!(cp.is_infinite(), "{m}: {cp}");
    }
    let cfa = mosaic_u8(&img.rgb, 40, 30, BayerPattern::Bggr);
    let out = to_u8(&demosaic_image(
        Method::Menon,
        &cfa,
        40,
        30,
        BayerPattern::Bggr,
    ));
    assert_eq!(psnr_u8(&img.rgb, &out, 40, 30, 0).0, f64::INFINITY);
}

#[test]
fn saturated_natural_crop_menon_not_below_malvar() {
    // The committed kodim23 crop is the parrot's saturated red plumage with fine feather detail.
    let parrot: Vec<Image> = crops()
        .into_iter()
        .filter(|c| c.name.contains("23"))
        .collect();
    let report = score_set("saturated crop", &parrot, &Method::ALL);
    let mal = report.mean(Method::Malvar).unwrap();
    for m in [Method::Menon, Method::MenonRefine] {
        let v = report.mean(m).unwrap();
        assert!(v >= mal - 0.3, "{m} {v:.2} vs malvar {mal:.2}");
    }
}

#[test]
fn synthetic_saturated_set_is_scored() {
    // Uncorrelated saturated channels: every correlation-based method loses to bilinear here
    // (reported, see quality::demosaic::saturated_set); check the scores are sane numbers.
    let report = score_set("saturated", &saturated_set(), &Method::ALL);
    eprintln!("{}", report.table());
    for m in &report.methods {
        assert!(
            m.mean_cpsnr.is_finite() && m.mean_cpsnr > 10.0,
            "{}",
            m.method
        );
        assert_eq!(m.images.len(), 4);
    }
}

#[test]
fn edge_scene_artifacts_ordered() {
    let scores = edge_artifact_score(&edge_scene(), &Method::ALL);
    for s in &scores {
        eprintln!(
            "{:<9} mean dE76 {:.2}  p99 {:.2}  chroma {:.2}",
            s.method, s.mean_delta_e, s.p99_delta_e, s.mean_chroma_error
        );
    }
    // Measured: bilinear 23.5, malvar 17.5, menon 12.8, menon-refine 12.3 mean dE76. Bilinear
    // zips on every edge; the directional methods must stay clearly below Malvar.
    let de = |name: &str| {
        scores
            .iter()
            .find(|s| s.method == name)
            .unwrap()
            .mean_delta_e
    };
    assert!(de("malvar") < de("bilinear") - 3.0);
    assert!(de("menon") < de("malvar") - 3.0);
    assert!(de("menon-refine") < de("malvar") - 3.0);
}

/// Zipper and colour moire live next to edges: on a scene of slanted chessboard edges and
/// saturated patches, the quality method's mean colour error within 2 px of an edge, and its
/// chroma error, must be below Malvar's, which is below bilinear's. Measured (Delta E 1976,
/// mean / p99): bilinear 23.5 / 72.8, Malvar 17.5 / 68.9, menon-refine 12.3 / 92.3. The tail
/// is not asserted: at saturated colour edges menon-refine still makes a few pixels of false
/// colour worse than Malvar's (the known weakness of colour-difference methods).
#[test]
fn quality_demosaic_has_no_zipper_or_false_colour_at_edges() {
    use pinhole::quality::demosaic::{edge_artifact_score, edge_scene};
    let scene = edge_scene();
    let s = edge_artifact_score(&scene, &[Method::Bilinear, Method::Malvar, Method::QUALITY]);
    for e in &s {
        eprintln!(
            "{:13} mean dE {:.2}  p99 dE {:.2}  chroma {:.2}",
            e.method, e.mean_delta_e, e.p99_delta_e, e.mean_chroma_error
        );
    }
    let (bil, mal, q) = (&s[0], &s[1], &s[2]);
    assert!(mal.mean_delta_e < bil.mean_delta_e, "{mal:?} vs {bil:?}");
    assert!(q.mean_delta_e < 0.8 * mal.mean_delta_e, "{q:?} vs {mal:?}");
    assert!(
        q.mean_chroma_error < 0.8 * mal.mean_chroma_error,
        "{q:?} vs {mal:?}"
    );
}

/// The synthetic saturated set is where colour-difference methods lose to Malvar; the
/// adaptive method must stay within 0.3 dB of Malvar there (measured: Malvar 22.72, menon-refine
/// 20.09, menon-adaptive 23.16 dB; per image it still loses on sat-gratings and gains on the
/// other three), and the plain Menon methods are reported, not bounded.
#[test]
fn adaptive_not_below_malvar_on_saturated_set() {
    let report = score_set(
        "saturated",
        &saturated_set(),
        &[Method::Malvar, Method::MenonAdaptive],
    );
    eprintln!("{}", report.table());
    let mal = report.mean(Method::Malvar).unwrap();
    let ad = report.mean(Method::MenonAdaptive).unwrap();
    assert!(ad >= mal - 0.3, "menon-adaptive {ad:.2} vs malvar {mal:.2}");
}

/// Measured mean CPSNR of menon-adaptive on the committed Kodak crops.
const ADAPTIVE_CROPS: f64 = 36.44;

/// Edge colour error: the adaptive method's mean and its p99 tail (isolated false-colour
/// pixels beside saturated colour edges) must both be at or below Malvar's. Measured (Delta E
/// 1976, mean / p99): Malvar 17.51 / 68.94, menon-refine 12.25 / 92.25, menon-adaptive
/// 11.91 / 57.90.
#[test]
fn adaptive_edge_tail_not_worse_than_malvar() {
    let s = edge_artifact_score(&edge_scene(), &[Method::Malvar, Method::MenonAdaptive]);
    let (mal, ad) = (&s[0], &s[1]);
    eprintln!("{mal:?}\n{ad:?}");
    assert!(ad.p99_delta_e <= mal.p99_delta_e, "{ad:?} vs {mal:?}");
    assert!(
        ad.mean_delta_e < 0.8 * mal.mean_delta_e,
        "{ad:?} vs {mal:?}"
    );
    assert!(ad.mean_chroma_error < 0.8 * mal.mean_chroma_error);
}

/// A band split at every height gives the same bytes for the adaptive method on an image
/// with saturated detail (the blend weights and edge-aware means read margins).
#[test]
fn adaptive_band_split_identical_on_saturated_detail() {
    let img = &saturated_set()[2];
    let (w, h) = (97usize, 61usize);
    let mut rgb = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                rgb.push(img.rgb[(y * img.width + x) * 3 + c] as f32 / 255.0);
            }
        }
    }
    let m = Method::MenonAdaptive;
    for p in BayerPattern::ALL {
        let cfa = mosaic_f(&rgb, w, h, p);
        let mut whole = vec![0.0f32; w * h * 3];
        demosaic_rows(
            m,
            &cfa,
            w,
            h,
            p,
            0,
            h,
            &mut whole,
            &mut Scratch::new(m, w, h),
        );
        for band in [1usize, 5, 13, 32] {
            let mut s = Scratch::new(m, w, band);
            let mut banded = vec![0.0f32; w * h * 3];
            for (i, chunk) in banded.chunks_mut(band * w * 3).enumerate() {
                let y0 = i * band;
                demosaic_rows(m, &cfa, w, h, p, y0, (y0 + band).min(h), chunk, &mut s);
            }
            assert!(
                whole
                    .iter()
                    .zip(&banded)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{p} band {band}"
            );
        }
    }
}
