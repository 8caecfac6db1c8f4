//! Kernel speed at 1080p, single-threaded: each demosaic method, the sRGB LUT, the undistort
//! remap. Also the demosaic quality report, since it shares the setup:
//!
//!   cargo bench --bench kernels                       # criterion timings
//!   cargo bench --bench kernels -- --quality ../shared/data/kodak24
//!
//! The quality mode prints the Kodak24 table, the saturated stand-in set and the edge scores.

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, Throughput};
use pinhole::frame::BayerPattern;
use pinhole::isp::demosaic::{demosaic_rows, preferred_band_rows, Method, Scratch};
use pinhole::isp::gamma::ToneLut;
use pinhole::isp::undistort::{remap_rows, UndistortMap};
use pinhole::quality::demosaic as q;

const W: usize = 1920;
const H: usize = 1080;

fn test_cfa() -> Vec<f32> {
    (0..W * H)
        .map(|i| {
            let (x, y) = ((i % W) as f32, (i / W) as f32);
            0.5 + 0.4 * (x * 0.031 + (y * 0.017).sin() * 3.0).sin()
        })
        .collect()
}

fn bench_demosaic(c: &mut Criterion) {
    let cfa = test_cfa();
    let mut g = c.benchmark_group("demosaic_1080p");
    g.throughput(Throughput::Elements((W * H) as u64));
    g.sample_size(20);
    for m in Method::ALL {
        let band = preferred_band_rows(m);
        let mut scratch = Scratch::new(m, W, band);
        let mut out = vec![0.0f32; W * H * 3];
        g.bench_function(m.name(), |b| {
            b.iter(|| {
                for (i, chunk) in out.chunks_mut(band * W * 3).enumerate() {
                    let y0 = i * band;
                    let y1 = (y0 + band).min(H);
                    demosaic_rows(
                        m,
                        black_box(&cfa),
                        W,
                        H,
                        BayerPattern::Rggb,
                        y0,
                        y1,
                        chunk,
                        &mut scratch,
                    );
                }
            })
        });
    }
    g.finish();
}

fn bench_gamma(c: &mut Criterion) {
    let lin: Vec<f32> = (0..W * H * 3).map(|i| (i % 1000) as f32 / 999.0).collect();
    let mut out = vec![0u8; W * H * 3];
    let mut g = c.benchmark_group("gamma_1080p");
    g.throughput(Throughput::Elements((W * H) as u64));
    for (name, lut) in [("srgb", ToneLut::srgb()), ("linear", ToneLut::linear())] {
        g.bench_function(name, |b| {
            b.iter(|| lut.apply_row(black_box(&lin), &mut out))
        });
    }
    g.finish();
}

fn bench_undistort(c: &mut Criterion) {
    // A barrel-distortion-like map (k1 = -0.25 on normalised radius), the usual case.
    let (cx, cy, f) = (W as f32 / 2.0, H as f32 / 2.0, W as f32 * 0.6);
    let coords: Vec<[f32; 2]> = (0..W * H)
        .map(|i| {
            let (x, y) = (((i % W) as f32 - cx) / f, ((i / W) as f32 - cy) / f);
            let s = 1.0 - 0.25 * (x * x + y * y);
            [cx + f * x * s, cy + f * y * s]
        })
        .collect();
    let map = UndistortMap::from_source_coords(&coords, W, H, W, H).expect("valid map");
    let src: Vec<u8> = (0..W * H * 3).map(|i| (i * 7 % 251) as u8).collect();
    let mut out = vec![0u8; W * H * 3];
    let mut g = c.benchmark_group("undistort_1080p");
    g.throughput(Throughput::Elements((W * H) as u64));
    g.bench_function("remap_rgb8", |b| {
        b.iter(|| remap_rows(&map, black_box(&src), 0, H, &mut out))
    });
    g.finish();
}

fn quality(dir: &Path) {
    match q::kodak_cpsnr(dir, &Method::ALL) {
        Ok(r) => r.print_table(),
        Err(e) => eprintln!("kodak: {e}"),
    }
    println!();
    q::score_set(
        "saturated stand-in (synthetic)",
        &q::saturated_set(),
        &Method::ALL,
    )
    .print_table();
    println!("\nedge scene (chessboard + colour patches), within 2 px of edges:");
    for s in q::edge_artifact_score(&q::edge_scene(), &Method::ALL) {
        println!(
            "{:<9} mean dE76 {:6.2}  p99 {:6.2}  mean chroma err {:6.2}",
            s.method, s.mean_delta_e, s.p99_delta_e, s.mean_chroma_error
        );
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--quality") {
        let dir = args
            .get(i + 1)
            .map(String::as_str)
            .unwrap_or("../shared/data/kodak24");
        quality(Path::new(dir));
        return;
    }
    let mut c = Criterion::default().configure_from_args();
    bench_demosaic(&mut c);
    bench_gamma(&mut c);
    bench_undistort(&mut c);
    c.final_summary();
}
