//! Undistort remap: against a float bilinear reference, known sub-pixel shifts, NaN and
//! outside handling, band splitting.

use pinhole::isp::undistort::{remap_rows, UndistortMap};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn f32(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn random_image(w: usize, h: usize, rng: &mut Rng) -> Vec<u8> {
    (0..w * h * 3).map(|_| (rng.next() >> 56) as u8).collect()
}

/// Exact bilinear sample in f64, black outside [0, w-1] x [0, h-1].
fn reference(src: &[u8], w: usize, h: usize, x: f32, y: f32) -> [f64; 3] {
    let (x, y) = (x as f64, y as f64);
    if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f64 && y <= (h - 1) as f64) {
        return [0.0; 3];
    }
    let x0 = (x.floor() as usize).min(w - 1);
    let y0 = (y.floor() as usize).min(h - 1);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let p = |xx: usize, yy: usize, c: usize| src[(yy * w + xx) * 3 + c] as f64;
    std::array::from_fn(|c| {
        let t = p(x0, y0, c) * (1.0 - fx) + p(x1, y0, c) * fx;
        let b = p(x0, y1, c) * (1.0 - fx) + p(x1, y1, c) * fx;
        t * (1.0 - fy) + b * fy
    })
}

fn remap_all(map: &UndistortMap, src: &[u8]) -> Vec<u8> {
    let (w, h) = map.out_size();
    let mut out = vec![0u8; w * h * 3];
    remap_rows(map, src, 0, h, &mut out);
    out
}

#[test]
#[allow(clippy::needless_range_loop)]
fn random_maps_within_one_lsb_of_float_bilinear() {
    let mut rng = Rng(0x1234_5678_9abc_def1);
    for &(sw, sh, ow, oh) in &[(37, 29, 41, 23), (64, 48, 64, 48), (2, 2, 9, 9)] {
        let src = random_image(sw, sh, &mut rng);
        let mut coords = Vec::new();
        for _ in 0..ow * oh {
            // Slightly beyond the image on all sides, so outside pixels are included, plus
            // exact edge coordinates now and then.
            let mut x = rng.f32() * (sw as f32 + 1.0) - 0.5;
            let mut y = rng.f32() * (sh as f32 + 1.0) - 0.5;
            match rng.next() % 16 {
                0 => x = (sw - 1) as f32,
                1 => y = (sh - 1) as f32,
                2 => x = 0.0,
                _ => {}
            }
            coords.push([x, y]);
        }
        let map = UndistortMap::from_source_coords(&coords, ow, oh, sw, sh).unwrap();
        let out = remap_all(&map, &src);
        let mut worst = 0.0f64;
        for (i, &[x, y]) in coords.iter().enumerate() {
            let want = reference(&src, sw, sh, x, y);
            for c in 0..3 {
                worst = worst.max((out[i * 3 + c] as f64 - want[c]).abs());
            }
        }
        assert!(worst <= 1.0, "{sw}x{sh}: worst error {worst:.3} LSB");
    }
}

#[test]
fn pure_subpixel_shift() {
    // A horizontal ramp 0, 10, 20, ...: shifting by s px samples value 10 * (x + s).
    let (w, h) = (24usize, 6usize);
    let src: Vec<u8> = (0..h)
        .flat_map(|_| (0..w).flat_map(|x| [(10 * x) as u8, (10 * x) as u8, 255 - (10 * x) as u8]))
        .collect();
    for s in [0.25f32, 0.5, 0.125, 1.0 / 256.0, 0.75] {
        let ow = w - 2;
        let coords: Vec<[f32; 2]> = (0..h)
            .flat_map(|y| (0..ow).map(move |x| [x as f32 + s, y as f32]))
            .collect();
        let map = UndistortMap::from_source_coords(&coords, ow, h, w, h).unwrap();
        let out = remap_all(&map, &src);
        for y in 0..h {
            for x in 0..ow {
                let v = 10.0 * (x as f32 + s);
                let i = (y * ow + x) * 3;
                assert_eq!(out[i], (v + 0.5).floor() as u8, "shift {s} at {x}");
                assert_eq!(
                    out[i + 2],
                    (255.0 - v + 0.5).floor() as u8,
                    "shift {s} at {x}"
                );
            }
        }
    }
    // Vertical shift by a quarter pixel on a vertical ramp.
    let src: Vec<u8> = (0..h)
        .flat_map(|y| (0..w).flat_map(move |_| [(40 * y) as u8; 3]))
        .collect();
    let coords: Vec<[f32; 2]> = (0..h - 1)
        .flat_map(|y| (0..w).map(move |x| [x as f32, y as f32 + 0.25]))
        .collect();
    let map = UndistortMap::from_source_coords(&coords, w, h - 1, w, h).unwrap();
    let out = remap_all(&map, &src);
    for y in 0..h - 1 {
        assert_eq!(out[y * w * 3], (40 * y + 10) as u8);
    }
}

#[test]
fn nan_and_outside_are_black() {
    let (w, h) = (8usize, 8usize);
    let src = vec![200u8; w * h * 3];
    let coords = vec![
        [f32::NAN, 1.0],
        [1.0, f32::NAN],
        [-0.01, 3.0],
        [3.0, 7.01],
        [7.0, 7.0],
        [0.0, 0.0],
        [f32::INFINITY, 0.0],
        [3.5, 3.5],
    ];
    let map = UndistortMap::from_source_coords(&coords, 8, 1, w, h).unwrap();
    assert_eq!(map.outside_count(), 5);
    let out = remap_all(&map, &src);
    let px: Vec<u8> = out.chunks(3).map(|p| p[0]).collect();
    assert_eq!(px, [0, 0, 0, 0, 200, 200, 0, 200]);
}

#[test]
fn bad_sizes_are_errors() {
    assert!(UndistortMap::from_source_coords(&[[0.0, 0.0]; 3], 2, 2, 4, 4).is_err());
    assert!(UndistortMap::from_source_coords(&[], 0, 0, 4, 4).is_err());
    assert!(UndistortMap::from_source_coords(&[[0.0, 0.0]], 1, 1, 0, 4).is_err());
    assert!(UndistortMap::from_source_coords(&[[0.0, 0.0]], 1, 1, 1 << 16, 1 << 16).is_err());
    // A 1x1 source is fine: every valid coordinate is the one pixel.
    let map = UndistortMap::from_source_coords(&[[0.0, 0.0]], 1, 1, 1, 1).unwrap();
    assert_eq!(remap_all(&map, &[9, 8, 7]), [9, 8, 7]);
}

#[test]
fn band_splitting_is_identical() {
    let mut rng = Rng(99);
    let (sw, sh, ow, oh) = (50usize, 40usize, 45usize, 33usize);
    let src = random_image(sw, sh, &mut rng);
    let coords: Vec<[f32; 2]> = (0..ow * oh)
        .map(|_| [rng.f32() * 52.0 - 1.0, rng.f32() * 42.0 - 1.0])
        .collect();
    let map = UndistortMap::from_source_coords(&coords, ow, oh, sw, sh).unwrap();
    let whole = remap_all(&map, &src);
    for band in [1usize, 4, 10] {
        let mut out = vec![1u8; ow * oh * 3];
        for (i, chunk) in out.chunks_mut(band * ow * 3).enumerate() {
            let y0 = i * band;
            remap_rows(&map, &src, y0, (y0 + band).min(oh), chunk);
        }
        assert_eq!(out, whole, "band {band}");
    }
}
