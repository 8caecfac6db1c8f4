//! Speed of the denoiser (1080p, 1 and 2 threads, each mode), its sigma estimator, and the
//! white-balance estimators on a 1080p CFA frame.

use criterion::{criterion_group, criterion_main, Criterion};
use pinhole::config::WhiteBalance;
use pinhole::isp::denoise::{estimate_sigma, DenoiseMode, Denoiser};
use pinhole::isp::white_balance::gains;
use pinhole::quality::colour::{mondrian, SynthSensor};
use pinhole::quality::denoise::add_awgn;

const W: usize = 1920;
const H: usize = 1080;

/// A 1080p frame tiled from the committed Kodak crop, plus sigma-10 noise.
fn frame() -> Vec<u8> {
    let path = format!(
        "{}/tests/data/kodim01_crop192x128.png",
        env!("CARGO_MANIFEST_DIR")
    );
    let img = image::open(path).expect("test crop").to_rgb8();
    let (cw, ch) = (img.width() as usize, img.height() as usize);
    let mut f = vec![0u8; W * H * 3];
    for y in 0..H {
        for x in 0..W {
            let p = img.get_pixel((x % cw) as u32, (y % ch) as u32).0;
            f[(y * W + x) * 3..(y * W + x) * 3 + 3].copy_from_slice(&p);
        }
    }
    add_awgn(&f, 10.0, 1)
}

fn run_bands(
    dn: &Denoiser,
    src: &[u8],
    out: &mut [u8],
    threads: usize,
    scratch: &mut [pinhole::isp::denoise::DenoiseScratch],
) {
    let rows = H.div_ceil(threads);
    let stride = 3 * W;
    // Each band writes its own rows; split the output so threads hold disjoint slices.
    std::thread::scope(|s| {
        let mut rest = out;
        let mut y0 = 0;
        for sc in scratch.iter_mut().take(threads) {
            let y1 = (y0 + rows).min(H);
            let (band, tail) = rest.split_at_mut((y1 - y0) * stride);
            rest = tail;
            s.spawn(move || dn.denoise_rows(src, W, H, 10.0, y0, y1, band, sc).unwrap());
            y0 = y1;
        }
    });
}

fn bench(c: &mut Criterion) {
    let src = frame();
    let mut out = vec![0u8; src.len()];
    let mut g = c.benchmark_group("denoise_1080p");
    g.sample_size(10);
    for mode in [DenoiseMode::Fast, DenoiseMode::Quality] {
        let dn = Denoiser::with_mode(W, H, 2, mode);
        let mut scratch = dn.scratches();
        for threads in [1, 2] {
            g.bench_function(format!("{mode:?}/{threads}t").to_lowercase(), |b| {
                b.iter(|| run_bands(&dn, &src, &mut out, threads, &mut scratch))
            });
        }
    }
    g.bench_function("estimate_sigma", |b| b.iter(|| estimate_sigma(&src, W, H)));
    g.finish();

    let sensor = SynthSensor::default();
    let raw = sensor.render(W, H, 4000.0, 0.8, 5, mondrian(5, W, H));
    let mut g = c.benchmark_group("white_balance_1080p");
    for (name, mode) in [
        ("grey-world", WhiteBalance::GreyWorld),
        ("shades-of-grey", WhiteBalance::ShadesOfGrey),
        ("grey-edge", WhiteBalance::GreyEdge),
    ] {
        g.bench_function(name, |b| b.iter(|| gains(&mode, &raw.image()).unwrap()));
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
