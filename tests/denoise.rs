//! Denoiser behaviour on committed Kodak crops (tests/data, 192x128) with seeded AWGN.

use pinhole::isp::denoise::{estimate_sigma, DenoiseMode, Denoiser};
use pinhole::quality::denoise::{add_awgn, psnr};

fn crop(name: &str) -> (Vec<u8>, usize, usize) {
    let path = format!("{}/tests/data/{name}", env!("CARGO_MANIFEST_DIR"));
    let img = image::open(&path).expect("test crop").to_rgb8();
    (
        img.as_raw().clone(),
        img.width() as usize,
        img.height() as usize,
    )
}

const CROPS: [&str; 2] = ["kodim01_crop192x128.png", "kodim23_crop192x128.png"];

#[test]
fn denoising_gains_a_stated_margin() {
    // Measured gains on these crops are about 6-9 dB at sigma 10 and 9-12 dB at sigma 25; the
    // bounds leave room for platform float differences but fail on any broken stage.
    for name in CROPS {
        let (clean, w, h) = crop(name);
        for (sigma, margin) in [(10.0, 4.0), (25.0, 6.0)] {
            for mode in [DenoiseMode::Fast, DenoiseMode::Quality] {
                let noisy = add_awgn(&clean, sigma, 7);
                let dn = Denoiser::with_mode(w, h, 1, mode);
                let mut out = vec![0; clean.len()];
                dn.denoise_frame(&noisy, sigma, &mut out).unwrap();
                let (p0, p1) = (psnr(&clean, &noisy), psnr(&clean, &out));
                assert!(
                    p1 > p0 + margin,
                    "{name} sigma {sigma} {mode:?}: noisy {p0:.2} dB, denoised {p1:.2} dB"
                );
            }
        }
    }
}

#[test]
fn quality_mode_is_not_worse_than_fast() {
    let (clean, w, h) = crop(CROPS[0]);
    let noisy = add_awgn(&clean, 25.0, 3);
    let mut p = Vec::new();
    for mode in [DenoiseMode::Fast, DenoiseMode::Quality] {
        let mut out = vec![0; clean.len()];
        Denoiser::with_mode(w, h, 1, mode)
            .denoise_frame(&noisy, 25.0, &mut out)
            .unwrap();
        p.push(psnr(&clean, &out));
    }
    assert!(p[1] >= p[0] - 0.05, "fast {:.2} quality {:.2}", p[0], p[1]);
}

#[test]
fn sigma_zero_is_a_copy() {
    let (clean, w, h) = crop(CROPS[1]);
    let noisy = add_awgn(&clean, 10.0, 1);
    let mut out = vec![0; clean.len()];
    Denoiser::new(w, h, 1)
        .denoise_frame(&noisy, 0.0, &mut out)
        .unwrap();
    assert_eq!(out, noisy);
}

#[test]
fn bands_match_one_band() {
    let (clean, w, h) = crop(CROPS[0]);
    let noisy = add_awgn(&clean, 15.0, 11);
    for mode in [DenoiseMode::Fast, DenoiseMode::Quality, DenoiseMode::Best] {
        let dn = Denoiser::with_mode(w, h, 3, mode);
        let mut whole = vec![0; clean.len()];
        dn.denoise_frame(&noisy, 15.0, &mut whole).unwrap();
        // Uneven bands, including ones thinner than a patch and ones crossing strip borders.
        let cuts = [0, 1, 5, 33, 64, 70, 127, 128];
        let mut banded = vec![0; clean.len()];
        let mut scratch = dn.scratches();
        for (i, pair) in cuts.windows(2).enumerate() {
            let s = &mut scratch[i % 3];
            dn.denoise_rows(&noisy, w, h, 15.0, pair[0], pair[1], &mut banded, s)
                .unwrap();
        }
        assert!(whole == banded, "{mode:?}: banded output differs");
        // The same with each band writing into its own slice (how threads hold them).
        let mut split = vec![0; clean.len()];
        let mut rest = split.as_mut_slice();
        for (i, pair) in cuts.windows(2).enumerate() {
            let (band, tail) = rest.split_at_mut((pair[1] - pair[0]) * w * 3);
            rest = tail;
            let s = &mut scratch[i % 3];
            dn.denoise_rows(&noisy, w, h, 15.0, pair[0], pair[1], band, s)
                .unwrap();
        }
        assert!(whole == split, "{mode:?}: band-local output differs");
    }
}

#[test]
fn tiny_and_odd_sizes() {
    for (w, h) in [(1, 1), (7, 7), (8, 8), (9, 13), (17, 8), (8, 31)] {
        let clean: Vec<u8> = (0..w * h * 3).map(|i| (i * 37 % 256) as u8).collect();
        let noisy = add_awgn(&clean, 10.0, 5);
        let dn = Denoiser::new(w, h, 1);
        let mut out = vec![0; clean.len()];
        dn.denoise_frame(&noisy, 10.0, &mut out).unwrap();
        if w < 8 || h < 8 {
            assert_eq!(out, noisy, "{w}x{h} is below one patch and passes through");
        }
        // A frame of one colour stays that colour.
        let flat = vec![120u8; w * h * 3];
        dn.denoise_frame(&flat, 10.0, &mut out).unwrap();
        assert_eq!(out, flat, "{w}x{h} flat");
    }
}

#[test]
fn bad_arguments_are_errors() {
    let dn = Denoiser::new(16, 16, 1);
    let src = vec![0u8; 16 * 16 * 3];
    let mut out = vec![0u8; 16 * 16 * 3];
    let mut s = dn.scratch();
    assert!(dn
        .denoise_rows(&src, 16, 16, 5.0, 0, 17, &mut out, &mut s)
        .is_err());
    assert!(dn
        .denoise_rows(&src, 16, 16, 5.0, 9, 3, &mut out, &mut s)
        .is_err());
    assert!(dn
        .denoise_rows(&src[1..], 16, 16, 5.0, 0, 16, &mut out, &mut s)
        .is_err());
    assert!(dn
        .denoise_rows(&src, 16, 16, f32::NAN, 0, 16, &mut out, &mut s)
        .is_err());
    assert!(dn
        .denoise_rows(&src, 16, 16, -1.0, 0, 16, &mut out, &mut s)
        .is_err());
    assert!(dn
        .denoise_rows(&src, 17, 16, 5.0, 0, 16, &mut out, &mut s)
        .is_err());
    let mut small = Denoiser::new(8, 8, 1).scratch();
    assert!(dn
        .denoise_rows(&src, 16, 16, 5.0, 0, 16, &mut out, &mut small)
        .is_err());
}

#[test]
fn sigma_estimate_within_tolerance() {
    // Stated tolerance: within 25% (plus 0.75 grey levels, the texture floor of a small crop)
    // at sigma 5, 10 and 25 on both crops, and within 10% on noise over a flat grey.
    for name in CROPS {
        let (clean, w, h) = crop(name);
        for sigma in [5.0f32, 10.0, 25.0] {
            let noisy = add_awgn(&clean, sigma, 99);
            let est = estimate_sigma(&noisy, w, h);
            assert!(
                (est - sigma).abs() <= 0.25 * sigma + 0.75,
                "{name}: sigma {sigma} estimated {est}"
            );
        }
    }
    let (w, h) = (256, 256);
    let grey = vec![128u8; w * h * 3];
    for sigma in [5.0f32, 10.0, 25.0] {
        let est = estimate_sigma(&add_awgn(&grey, sigma, 4), w, h);
        assert!((est - sigma).abs() <= 0.1 * sigma, "flat: {sigma} -> {est}");
    }
    assert_eq!(estimate_sigma(&grey, w, h), 0.0);
    assert_eq!(estimate_sigma(&grey[1..], w, h), 0.0);
}

#[test]
fn sigma_from_raw_sees_the_read_noise() {
    use pinhole::isp::noise::{sigma_from_raw, NoisePath, NoisePropagation};
    use pinhole::isp::plan::IDENTITY;
    use pinhole::quality::colour::{mondrian, SynthSensor};
    // Constant read noise of N DN on a 12-bit sensor with black 256 is a variance of
    // (N / 3839)^2 at every level and site; through white-balance gains g and nothing else it
    // is 255 N / 3839 sqrt(mean g^2) in 8-bit units. Stated tolerance 20%.
    let gains = [1.8f32, 1.0, 1.4];
    let rms_gain = ((gains.iter().map(|g| g * g).sum::<f32>()) / 3.0).sqrt();
    let id = NoisePropagation::identity();
    for dn in [12.0f32, 30.0] {
        let s = SynthSensor {
            read_noise_dn: dn,
            ..SynthSensor::default()
        };
        let f = s.render(512, 384, 5003.0, 0.8, 9, mondrian(9, 512, 384));
        let path = |srgb_gamma| NoisePath {
            wb_gains: gains,
            ccm: &IDENTITY,
            propagation: &id,
            srgb_gamma,
            demosaiced: false,
        };
        let want = 255.0 * dn / 3839.0 * rms_gain;
        let lin = sigma_from_raw(&f.image(), &path(false));
        assert!(
            (lin - want).abs() <= 0.2 * want,
            "{dn} DN: want {want:.2}, got {lin:.2}"
        );
        // The sRGB curve is steeper than 1 below 0.38 in linear, where most of this scene is
        // (measured ratio 1.24), and nowhere steeper than 12.92.
        let srgb = sigma_from_raw(&f.image(), &path(true));
        assert!(
            (1.1 * lin..3.0 * lin).contains(&srgb),
            "{dn} DN: sRGB {srgb:.2}, linear {lin:.2}"
        );
    }
}

#[test]
fn bilinear_noise_propagation_matches_its_closed_form() {
    use pinhole::frame::BayerPattern;
    use pinhole::isp::demosaic::Method;
    use pinhole::isp::noise::NoisePropagation;
    // Bilinear R at R sites is the sample, at the two kinds of neighbours the mean of 2 or 4
    // samples: variance (1 + 2 * 1/2 + 1/4) / 4 = 0.5625 of the input. Green: (1 + 1/4) / 2.
    let p = NoisePropagation::measure(Method::Bilinear, BayerPattern::Rggb);
    let (r, g, b) = (p.covariance(0), p.covariance(1), p.covariance(2));
    for (got, want) in [(r[0][0], 0.5625), (g[1][1], 0.625), (b[2][2], 0.5625)] {
        assert!((got - want).abs() < 0.08 * want, "{got} vs {want}");
    }
    // Bilinear keeps channels apart: noise on R sites never reaches G or B.
    assert!(r[1][1].abs() < 1e-6 && r[2][2].abs() < 1e-6);
}
