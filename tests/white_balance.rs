//! White-balance gains: the modes, the estimators on synthetic scenes with a known illuminant,
//! and the errors.

use pinhole::config::WhiteBalance;
use pinhole::frame::{RawFrame, RawMeta, SampleLayout};
use pinhole::isp::white_balance::{angular_error_deg, estimate_illuminant, gains, Estimator};
use pinhole::quality::colour::{awb_report, mondrian, SynthSensor};
use pinhole::Error;

fn render(cct: f64, seed: u64) -> (RawFrame, [f32; 3]) {
    let s = SynthSensor::default();
    let f = s.render(256, 192, cct, 0.8, seed, mondrian(seed, 256, 192));
    (f, s.neutral(cct).map(|v| v as f32))
}

#[test]
fn modes() {
    let (f, truth) = render(3500.0, 3);
    assert_eq!(gains(&WhiteBalance::None, &f.image()).unwrap(), [1.0; 3]);
    let g = gains(&WhiteBalance::AsShot, &f.image()).unwrap();
    for c in 0..3 {
        assert!(
            (g[c] * truth[c] - 1.0).abs() < 1e-5,
            "{g:?} vs neutral {truth:?}"
        );
    }
    assert_eq!(
        gains(&WhiteBalance::Manual([4.0, 2.0, 3.0]), &f.image()).unwrap(),
        [2.0, 1.0, 1.5]
    );
    assert!(gains(&WhiteBalance::Manual([1.0, 0.0, 1.0]), &f.image()).is_err());
}

#[test]
fn as_shot_without_the_tag_is_a_distinct_error() {
    let (mut f, _) = render(5000.0, 1);
    f.meta.as_shot_neutral = None;
    match gains(&WhiteBalance::AsShot, &f.image()) {
        Err(Error::MissingMetadata { tag, .. }) => assert_eq!(tag, "AsShotNeutral"),
        other => panic!("expected MissingMetadata, got {other:?}"),
    }
    f.meta.as_shot_neutral = Some([0.5, 1.0, f32::NAN]);
    assert!(matches!(
        gains(&WhiteBalance::AsShot, &f.image()),
        Err(Error::Invalid(_))
    ));
}

#[test]
fn estimators_recover_a_known_illuminant() {
    // Stated bounds: on random Mondrians (which need not average to grey) every estimator's
    // mean angular error is under 10 degrees, and the better of shades-of-grey and grey-edge
    // beats grey-world on average.
    let (f, truth) = render(5003.0, 21);
    let e = estimate_illuminant(&f.image(), Estimator::ShadesOfGrey).unwrap();
    assert!(angular_error_deg(e, truth) < 15.0, "{e:?} vs {truth:?}");
    let r = awb_report(&SynthSensor::default(), &[2856.0, 5003.0, 7500.0], 12).unwrap();
    eprintln!("{r:?}");
    for a in &r {
        assert!(a.mean_deg < 10.0, "{r:?}");
    }
    let gw = r
        .iter()
        .find(|a| a.method == "grey-world")
        .unwrap()
        .mean_deg;
    let better = r
        .iter()
        .filter(|a| a.method != "grey-world")
        .map(|a| a.mean_deg)
        .fold(f64::INFINITY, f64::min);
    assert!(better < gw, "{r:?}");
}

#[test]
fn linear_rgb_and_grey_scene() {
    // A grey scene under a coloured light, as LinearRaw: every estimator finds the light.
    let light = [0.6f32, 1.0, 0.45];
    let (w, h) = (64, 48);
    let mut data = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let s = 0.2 + 0.6 * ((x + y) % 17) as f32 / 16.0;
            for l in light {
                data.push((s * l * 4000.0) as u16);
            }
        }
    }
    let f = RawFrame {
        width: w,
        height: h,
        layout: SampleLayout::LinearRgb,
        data,
        meta: RawMeta::new("linear", 12),
    };
    for est in [
        Estimator::GreyWorld,
        Estimator::ShadesOfGrey,
        Estimator::GreyEdge,
    ] {
        let e = estimate_illuminant(&f.image(), est).unwrap();
        assert!(angular_error_deg(e, light) < 0.5, "{est:?} {e:?}");
    }
}

#[test]
fn unusable_frames_are_errors_not_panics() {
    let (mut f, _) = render(5000.0, 2);
    let full = (1u16 << 12) - 1;
    f.data.iter_mut().for_each(|v| *v = full);
    assert!(estimate_illuminant(&f.image(), Estimator::GreyWorld).is_err());
    f.data.truncate(10);
    assert!(estimate_illuminant(&f.image(), Estimator::GreyEdge).is_err());
    let (mut f, _) = render(5000.0, 2);
    f.meta.white_level = [100.0; 4];
    f.meta.black_level = [200.0; 4];
    assert!(gains(&WhiteBalance::GreyWorld, &f.image()).is_err());
}
