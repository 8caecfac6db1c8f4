//! CIEDE2000 against Sharma, Wu and Dalal (2005)'s published test pairs, and the ColorChecker
//! through a synthetic sensor with as-shot white balance and the DNG colour matrices.

use pinhole::config::WhiteBalance;
use pinhole::frame::{ColorMatrix, RawMeta};
use pinhole::isp::color::{apply_row, camera_to_srgb, camera_to_srgb_with_source, MatrixSource};
use pinhole::quality::colour::{
    ciede2000, develop_checker, patch_report, srgb8_to_lab, srgb_decode, SynthSensor,
    COLORCHECKER_SRGB, REPORT_CCTS,
};

/// The 34 pairs of Sharma et al.'s supplementary data: L1 a1 b1, L2 a2 b2, dE00.
const SHARMA: [([f64; 3], [f64; 3], f64); 34] = [
    ([50.0, 2.6772, -79.7751], [50.0, 0.0, -82.7485], 2.0425),
    ([50.0, 3.1571, -77.2803], [50.0, 0.0, -82.7485], 2.8615),
    ([50.0, 2.8361, -74.0200], [50.0, 0.0, -82.7485], 3.4412),
    ([50.0, -1.3802, -84.2814], [50.0, 0.0, -82.7485], 1.0000),
    ([50.0, -1.1848, -84.8006], [50.0, 0.0, -82.7485], 1.0000),
    ([50.0, -0.9009, -85.5211], [50.0, 0.0, -82.7485], 1.0000),
    ([50.0, 0.0, 0.0], [50.0, -1.0, 2.0], 2.3669),
    ([50.0, -1.0, 2.0], [50.0, 0.0, 0.0], 2.3669),
    ([50.0, 2.4900, -0.0010], [50.0, -2.4900, 0.0009], 7.1792),
    ([50.0, 2.4900, -0.0010], [50.0, -2.4900, 0.0010], 7.1792),
    ([50.0, 2.4900, -0.0010], [50.0, -2.4900, 0.0011], 7.2195),
    ([50.0, 2.4900, -0.0010], [50.0, -2.4900, 0.0012], 7.2195),
    ([50.0, -0.0010, 2.4900], [50.0, 0.0009, -2.4900], 4.8045),
    ([50.0, -0.0010, 2.4900], [50.0, 0.0010, -2.4900], 4.8045),
    ([50.0, -0.0010, 2.4900], [50.0, 0.0011, -2.4900], 4.7461),
    ([50.0, 2.5, 0.0], [50.0, 0.0, -2.5], 4.3065),
    ([50.0, 2.5, 0.0], [73.0, 25.0, -18.0], 27.1492),
    ([50.0, 2.5, 0.0], [61.0, -5.0, 29.0], 22.8977),
    ([50.0, 2.5, 0.0], [56.0, -27.0, -3.0], 31.9030),
    ([50.0, 2.5, 0.0], [58.0, 24.0, 15.0], 19.4535),
    ([50.0, 2.5, 0.0], [50.0, 3.1736, 0.5854], 1.0000),
    ([50.0, 2.5, 0.0], [50.0, 3.2972, 0.0], 1.0000),
    ([50.0, 2.5, 0.0], [50.0, 1.8634, 0.5757], 1.0000),
    ([50.0, 2.5, 0.0], [50.0, 3.2592, 0.3350], 1.0000),
    (
        [60.2574, -34.0099, 36.2677],
        [60.4626, -34.1751, 39.4387],
        1.2644,
    ),
    (
        [63.0109, -31.0961, -5.8663],
        [62.8187, -29.7946, -4.0864],
        1.2630,
    ),
    (
        [61.2901, 3.7196, -5.3901],
        [61.4292, 2.2480, -4.9620],
        1.8731,
    ),
    (
        [35.0831, -44.1164, 3.7933],
        [35.0232, -40.0716, 1.5901],
        1.8645,
    ),
    (
        [22.7233, 20.0904, -46.6940],
        [23.0331, 14.9730, -42.5619],
        2.0373,
    ),
    (
        [36.4612, 47.8580, 18.3852],
        [36.2715, 50.5065, 21.2231],
        1.4146,
    ),
    (
        [90.8027, -2.0831, 1.4410],
        [91.1528, -1.6435, 0.0447],
        1.4441,
    ),
    (
        [90.9257, -0.5406, -0.9208],
        [88.6381, -0.8985, -0.7239],
        1.5381,
    ),
    (
        [6.7747, -0.2908, -2.4247],
        [5.8714, -0.0985, -2.2286],
        0.6377,
    ),
    (
        [2.0776, 0.0795, -1.1350],
        [0.9033, -0.0636, -0.5514],
        0.9082,
    ),
];

#[test]
fn ciede2000_matches_sharma_pairs() {
    for (i, (a, b, want)) in SHARMA.iter().enumerate() {
        let got = ciede2000(*a, *b);
        assert!((got - want).abs() < 5e-5, "pair {}: {got} vs {want}", i + 1);
        // Symmetric by construction of the formula.
        assert!(
            (ciede2000(*b, *a) - want).abs() < 5e-5,
            "pair {} swapped",
            i + 1
        );
    }
    assert_eq!(ciede2000([40.0, 10.0, -5.0], [40.0, 10.0, -5.0]), 0.0);
}

#[test]
fn lab_of_srgb_white_and_black() {
    let w = srgb8_to_lab([255, 255, 255]);
    assert!(
        (w[0] - 100.0).abs() < 0.05 && w[1].abs() < 0.05 && w[2].abs() < 0.05,
        "{w:?}"
    );
    let k = srgb8_to_lab([0, 0, 0]);
    assert!(k.iter().all(|v| v.abs() < 1e-9), "{k:?}");
}

#[test]
fn colorchecker_delta_e_below_two_under_every_illuminant() {
    let sensor = SynthSensor::default();
    let res = patch_report(&sensor, &REPORT_CCTS).unwrap();
    for r in &res {
        assert!(
            r.mean_delta_e < 2.0,
            "{} K: mean dE00 {:.3} ({:?})",
            r.cct,
            r.mean_delta_e,
            r.delta_e
        );
    }
}

#[test]
fn without_the_matrix_the_checker_is_visibly_wrong() {
    // The same render developed with the identity instead of camera_to_srgb must fail badly;
    // otherwise the patch test above would not be measuring the colour stage.
    let s = SynthSensor::default();
    let f = s.render(192, 128, 5003.0, 0.8, 1, |x, y| {
        let c = COLORCHECKER_SRGB[(y / 32).min(3) * 6 + (x / 32).min(5)].1;
        c.map(|v| srgb_decode(v as f64 / 255.0))
    });
    let with = develop_checker(&f, &WhiteBalance::AsShot, true).unwrap();
    let without = develop_checker(&f, &WhiteBalance::AsShot, false).unwrap();
    let mean = |p: &[[u8; 3]]| {
        p.iter()
            .zip(COLORCHECKER_SRGB.iter())
            .map(|(g, (_, r))| ciede2000(srgb8_to_lab(*g), srgb8_to_lab(*r)))
            .sum::<f64>()
            / 24.0
    };
    let (a, b) = (mean(&with), mean(&without));
    assert!(a < 2.0 && b > 5.0, "with matrix {a:.2}, without {b:.2}");
}

#[test]
fn white_maps_to_white_and_identity_without_matrices() {
    let mut meta = RawMeta::new("t", 12);
    let (m, src) = camera_to_srgb_with_source(&meta, [2.0, 1.0, 1.5]).unwrap();
    assert_eq!(src, MatrixSource::Identity);
    assert_eq!(m, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    meta.color_matrices = vec![
        ColorMatrix {
            illuminant: 17,
            xyz_to_camera: pinhole::quality::colour::SENSOR_CM_A,
        },
        ColorMatrix {
            illuminant: 21,
            xyz_to_camera: pinhole::quality::colour::SENSOR_CM_D65,
        },
    ];
    for gains in [[2.0, 1.0, 1.6], [1.3, 1.0, 2.4], [1.0, 1.0, 1.0]] {
        let m = camera_to_srgb(&meta, gains).unwrap();
        let mut px = [1.0f32, 1.0, 1.0, 0.5, 0.5, 0.5];
        apply_row(&m, &mut px);
        for (v, want) in px.iter().zip([1.0, 1.0, 1.0, 0.5, 0.5, 0.5]) {
            assert!((v - want).abs() < 1e-5, "{gains:?}: {px:?}");
        }
    }
    assert!(camera_to_srgb(&meta, [0.0, 1.0, 1.0]).is_err());
    meta.color_matrices[0].xyz_to_camera = [[0.0; 3]; 3];
    assert!(camera_to_srgb(&meta, [2.0, 1.0, 1.5]).is_err());
}
