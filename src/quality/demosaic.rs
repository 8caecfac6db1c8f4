//! Demosaic quality: CPSNR on the Kodak protocol, on a synthetic saturated-colour set, and a
//! colour-error score on chessboard and colour-patch edges.
//!
//! The Kodak protocol (as in `../shared/README.md` and the published tables): mosaic the 8-bit
//! sRGB image to RGGB, values / 255, demosaic, x 255, round and clip to 8 bit, CPSNR over R, G,
//! B together with a 10 px border crop, mean over the images. The numbers only compare with
//! the tables when every step is the same, so the steps live here once and the tests, the CLI
//! and the benches all call them.
//!
//! The McMaster set (saturated colours with fine detail, where methods that lean on
//! inter-channel correlation lose) is not available here; [`saturated_set`] is a synthetic
//! stand-in with the same property: channels whose fine structure is uncorrelated.

use std::path::Path;

use serde::Serialize;

use crate::frame::BayerPattern;
use crate::isp::demosaic::{demosaic_rows, preferred_band_rows, Method, Scratch};
use crate::{Error, Result};

/// Border excluded from the score, as in the published tables.
pub const CROP: usize = 10;

/// An 8-bit RGB image, rows packed.
#[derive(Clone)]
pub struct Image {
    pub name: String,
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

#[derive(Clone, Debug, Serialize)]
pub struct ImageScore {
    pub image: String,
    pub cpsnr: f64,
    /// PSNR of R, G, B separately.
    pub psnr_rgb: [f64; 3],
}

#[derive(Clone, Debug, Serialize)]
pub struct MethodScores {
    pub method: String,
    pub mean_cpsnr: f64,
    pub mean_psnr_rgb: [f64; 3],
    pub images: Vec<ImageScore>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub set: String,
    pub protocol: String,
    pub methods: Vec<MethodScores>,
}

impl Report {
    /// Plain-text table: one row per image, one column per method, means last.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(s, "{} — {}", self.set, self.protocol);
        let _ = write!(s, "{:<16}", "image");
        for m in &self.methods {
            let _ = write!(s, " {:>10}", m.method);
        }
        s.push('\n');
        let n = self.methods.first().map_or(0, |m| m.images.len());
        for i in 0..n {
            let _ = write!(s, "{:<16}", self.methods[0].images[i].image);
            for m in &self.methods {
                let _ = write!(s, " {:>10.2}", m.images[i].cpsnr);
            }
            s.push('\n');
        }
        let _ = write!(s, "{:<16}", "mean CPSNR");
        for m in &self.methods {
            let _ = write!(s, " {:>10.2}", m.mean_cpsnr);
        }
        s.push('\n');
        for (c, label) in ["mean R", "mean G", "mean B"].iter().enumerate() {
            let _ = write!(s, "{label:<16}");
            for m in &self.methods {
                let _ = write!(s, " {:>10.2}", m.mean_psnr_rgb[c]);
            }
            s.push('\n');
        }
        s
    }

    pub fn print_table(&self) {
        print!("{}", self.table());
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }

    pub fn mean(&self, method: Method) -> Option<f64> {
        self.methods
            .iter()
            .find(|m| m.method == method.name())
            .map(|m| m.mean_cpsnr)
    }
}

/// Loads an 8-bit RGB PNG (or any format the `image` crate reads).
pub fn load_image(path: &Path) -> Result<Image> {
    let img = image::open(path)
        .map_err(|e| Error::format(path, format!("cannot read as an image: {e}")))?
        .to_rgb8();
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok(Image {
        name,
        width: img.width() as usize,
        height: img.height() as usize,
        rgb: img.into_raw(),
    })
}

/// CPSNR per method on `kodim*.png` in `dir` (the Kodak24 set: kodim01..24).
pub fn kodak_cpsnr(dir: &Path, methods: &[Method]) -> Result<Report> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut paths: Vec<_> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let n = p.file_name().map(|n| n.to_string_lossy().to_lowercase());
            n.is_some_and(|n| n.starts_with("kodim") && n.ends_with(".png"))
        })
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(Error::format(
            dir,
            "no kodim*.png files: point --kodak at the Kodak24 directory (kodim01.png .. kodim24.png)",
        ));
    }
    let images = paths
        .iter()
        .map(|p| load_image(p))
        .collect::<Result<Vec<_>>>()?;
    Ok(score_set("Kodak", &images, methods))
}

/// CPSNR per method on any set of images, with the Kodak protocol.
pub fn score_set(set: &str, images: &[Image], methods: &[Method]) -> Report {
    let methods = methods
        .iter()
        .map(|&m| {
            let scores: Vec<ImageScore> = images
                .iter()
                .map(|img| {
                    let (cpsnr, psnr_rgb) = protocol_psnr(img, m, BayerPattern::Rggb);
                    ImageScore {
                        image: img.name.clone(),
                        cpsnr,
                        psnr_rgb,
                    }
                })
                .collect();
            let n = scores.len().max(1) as f64;
            let mean_cpsnr = scores.iter().map(|s| s.cpsnr).sum::<f64>() / n;
            let mean_psnr_rgb =
                std::array::from_fn(|c| scores.iter().map(|s| s.psnr_rgb[c]).sum::<f64>() / n);
            MethodScores {
                method: m.name().to_string(),
                mean_cpsnr,
                mean_psnr_rgb,
                images: scores,
            }
        })
        .collect();
    Report {
        set: set.to_string(),
        protocol: format!(
            "mosaic 8-bit sRGB to RGGB, /255, demosaic, x255 round clip, CPSNR with {CROP} px crop"
        ),
        methods,
    }
}

/// The protocol for one image: (CPSNR, [PSNR R, G, B]).
pub fn protocol_psnr(img: &Image, method: Method, pattern: BayerPattern) -> (f64, [f64; 3]) {
    let cfa = mosaic_u8(&img.rgb, img.width, img.height, pattern);
    let out = demosaic_image(method, &cfa, img.width, img.height, pattern);
    let out8 = to_u8(&out);
    psnr_u8(&img.rgb, &out8, img.width, img.height, CROP)
}

/// The CFA plane of an 8-bit RGB image: each pixel's filter colour, / 255.
pub fn mosaic_u8(rgb: &[u8], width: usize, height: usize, pattern: BayerPattern) -> Vec<f32> {
    let mut cfa = Vec::with_capacity(width * height);
    for y in 0..height {
        for x in 0..width {
            cfa.push(rgb[(y * width + x) * 3 + pattern.color_at(x, y)] as f32 / 255.0);
        }
    }
    cfa
}

/// Demosaics a whole image the way the ISP does: band by band, one scratch.
pub fn demosaic_image(
    method: Method,
    cfa: &[f32],
    width: usize,
    height: usize,
    pattern: BayerPattern,
) -> Vec<f32> {
    let band = preferred_band_rows(method);
    let mut scratch = Scratch::new(method, width, band);
    let mut out = vec![0.0f32; width * height * 3];
    for (i, chunk) in out.chunks_mut(band * width * 3).enumerate() {
        let y0 = i * band;
        let y1 = (y0 + band).min(height);
        demosaic_rows(
            method,
            cfa,
            width,
            height,
            pattern,
            y0,
            y1,
            chunk,
            &mut scratch,
        );
    }
    out
}

/// x 255, round, clip: the protocol's return to 8 bit.
pub fn to_u8(v: &[f32]) -> Vec<u8> {
    v.iter()
        .map(|&x| (x * 255.0).round().clamp(0.0, 255.0) as u8)
        .collect()
}

/// (CPSNR, per-channel PSNR) between two RGB8 images, ignoring `crop` pixels at each border.
#[allow(clippy::needless_range_loop)]
pub fn psnr_u8(a: &[u8], b: &[u8], width: usize, height: usize, crop: usize) -> (f64, [f64; 3]) {
    let mut se = [0f64; 3];
    let mut n = 0usize;
    for y in crop..height.saturating_sub(crop) {
        for x in crop..width.saturating_sub(crop) {
            let i = (y * width + x) * 3;
            for c in 0..3 {
                let d = a[i + c] as f64 - b[i + c] as f64;
                se[c] += d * d;
            }
            n += 1;
        }
    }
    let psnr = |mse: f64| {
        if mse <= 0.0 {
            f64::INFINITY
        } else {
            10.0 * (255.0 * 255.0 / mse).log10()
        }
    };
    let n = n.max(1) as f64;
    let cp = psnr(se.iter().sum::<f64>() / (3.0 * n));
    (cp, se.map(|s| psnr(s / n)))
}

/// Deterministic xorshift generator, so the synthetic sets are the same everywhere.
struct Rng(u64);

impl Rng {
    fn next_f64(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The synthetic saturated-colour set (stand-in for McMaster): 256x256 images whose
/// channels carry fine structure that is not shared between channels.
///
/// - `sat-gratings`: each channel a sinusoid grating of its own orientation and period
///   (11..17 px), full swing, so colour differences are as busy as the channels themselves;
/// - `sat-patches`: random rectangles (4..34 px) of fully saturated primaries and secondaries;
/// - `sat-lines`: 2 px lines of saturated colours on a saturated background;
/// - `sat-rings`: a chroma zone plate (red against blue) with a slower green ripple.
///
/// Structure finer than this (periods near the 4 px red/blue Nyquist limit, uncorrelated
/// between channels) defeats every method here, bilinear least; that case is not a
/// stand-in for natural saturated images and is left out.
pub fn saturated_set() -> Vec<Image> {
    let (w, h) = (256usize, 256usize);
    let mut set = Vec::new();
    let to8 = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;

    let mut rgb = vec![0u8; w * h * 3];
    let params = [(0.3f64, 13.0f64), (1.4, 17.0), (2.4, 11.0)];
    for y in 0..h {
        for x in 0..w {
            for (c, &(ang, period)) in params.iter().enumerate() {
                let t =
                    (x as f64 * ang.cos() + y as f64 * ang.sin()) * std::f64::consts::TAU / period;
                rgb[(y * w + x) * 3 + c] = to8(0.5 + 0.5 * t.sin());
            }
        }
    }
    set.push(Image {
        name: "sat-gratings".into(),
        width: w,
        height: h,
        rgb,
    });

    let palette: [[u8; 3]; 6] = [
        [255, 0, 0],
        [0, 255, 0],
        [0, 0, 255],
        [255, 255, 0],
        [0, 255, 255],
        [255, 0, 255],
    ];
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut rgb = vec![0u8; w * h * 3];
    for _ in 0..160 {
        let x0 = (rng.next_f64() * w as f64) as usize;
        let y0 = (rng.next_f64() * h as f64) as usize;
        let rw = 4 + (rng.next_f64() * 30.0) as usize;
        let rh = 4 + (rng.next_f64() * 30.0) as usize;
        let col = palette[(rng.next_f64() * 6.0) as usize % 6];
        for y in y0..(y0 + rh).min(h) {
            for x in x0..(x0 + rw).min(w) {
                rgb[(y * w + x) * 3..][..3].copy_from_slice(&col);
            }
        }
    }
    set.push(Image {
        name: "sat-patches".into(),
        width: w,
        height: h,
        rgb,
    });

    let mut rgb = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let bg = if (x / 64 + y / 64) % 2 == 0 {
                [200u8, 0, 30]
            } else {
                [0, 40, 210]
            };
            let on_v = x % 9 < 2;
            let on_h = y % 10 < 2;
            let col = if on_v {
                [30, 230, 0]
            } else if on_h {
                [250, 220, 0]
            } else {
                bg
            };
            rgb[(y * w + x) * 3..][..3].copy_from_slice(&col);
        }
    }
    set.push(Image {
        name: "sat-lines".into(),
        width: w,
        height: h,
        rgb,
    });

    let mut rgb = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let dx = x as f64 - w as f64 / 2.0;
            let dy = y as f64 - h as f64 / 2.0;
            let ph = (dx * dx + dy * dy) / 600.0;
            let (s, c) = ph.sin_cos();
            let r = 0.5 + 0.45 * s;
            let b = 0.5 - 0.45 * s;
            let g = 0.5 + 0.2 * c;
            rgb[(y * w + x) * 3..][..3].copy_from_slice(&[to8(r), to8(g), to8(b)]);
        }
    }
    set.push(Image {
        name: "sat-rings".into(),
        width: w,
        height: h,
        rgb,
    });
    set
}

/// Colour error on edges, per method.
#[derive(Clone, Debug, Serialize)]
pub struct EdgeScore {
    pub method: String,
    /// Mean CIE76 Delta E (on the 8-bit sRGB output) over pixels within 2 px of an edge.
    pub mean_delta_e: f64,
    /// 99th percentile of the same, for isolated zipper or moire pixels.
    pub p99_delta_e: f64,
    /// Mean chroma error (Delta a*b*, ignoring lightness), where zipper and false colour live.
    pub mean_chroma_error: f64,
}

/// The edge test scene, 8-bit sRGB: a chessboard of 16 px squares on the left half and
/// saturated colour patches on the right, both with hard, pixel-aligned and slanted edges.
pub fn edge_scene() -> Image {
    let (w, h) = (256usize, 192usize);
    let patches: [[u8; 3]; 8] = [
        [220, 30, 30],
        [30, 190, 40],
        [30, 50, 210],
        [235, 220, 40],
        [200, 40, 190],
        [40, 200, 210],
        [245, 245, 245],
        [20, 20, 20],
    ];
    let mut rgb = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let col = if x < w / 2 {
                // Slanted a little so edges cross the CFA at every phase.
                let u = x as f64 + 0.12 * y as f64;
                let v = y as f64 - 0.12 * x as f64 + 40.0;
                if ((u / 16.0).floor() as i64 + (v / 16.0).floor() as i64) % 2 == 0 {
                    [235, 235, 235]
                } else {
                    [15, 15, 15]
                }
            } else {
                let px = (x - w / 2) / 32;
                let py = y / 48;
                patches[(px + 3 * py) % patches.len()]
            };
            rgb[(y * w + x) * 3..][..3].copy_from_slice(&col);
        }
    }
    Image {
        name: "edge-scene".into(),
        width: w,
        height: h,
        rgb,
    }
}

/// Mosaics `scene` (RGGB), demosaics with each method, and scores colour error within 2 px
/// of the scene's edges (pixels whose 5x5 neighbourhood is not uniform).
pub fn edge_artifact_score(scene: &Image, methods: &[Method]) -> Vec<EdgeScore> {
    let (w, h) = (scene.width, scene.height);
    let near_edge = edge_mask(&scene.rgb, w, h, 2);
    let cfa = mosaic_u8(&scene.rgb, w, h, BayerPattern::Rggb);
    methods
        .iter()
        .map(|&m| {
            let out = to_u8(&demosaic_image(m, &cfa, w, h, BayerPattern::Rggb));
            let mut de = Vec::new();
            let mut chroma = 0.0;
            for y in CROP..h - CROP {
                for x in CROP..w - CROP {
                    let i = y * w + x;
                    if !near_edge[i] {
                        continue;
                    }
                    let a = srgb8_to_lab(&scene.rgb[i * 3..][..3]);
                    let b = srgb8_to_lab(&out[i * 3..][..3]);
                    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
                    de.push((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt());
                    chroma += (d[1] * d[1] + d[2] * d[2]).sqrt();
                }
            }
            let n = de.len().max(1) as f64;
            let mean = de.iter().sum::<f64>() / n;
            de.sort_by(f64::total_cmp);
            let p99 = de.get(de.len() * 99 / 100).copied().unwrap_or(0.0);
            EdgeScore {
                method: m.name().to_string(),
                mean_delta_e: mean,
                p99_delta_e: p99,
                mean_chroma_error: chroma / n,
            }
        })
        .collect()
}

/// Pixels within `r` px of a colour change.
fn edge_mask(rgb: &[u8], w: usize, h: usize, r: usize) -> Vec<bool> {
    let mut m = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let p = &rgb[(y * w + x) * 3..][..3];
            let mut edge = false;
            for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                    edge |= &rgb[(yy * w + xx) * 3..][..3] != p;
                }
            }
            m[y * w + x] = edge;
        }
    }
    m
}

/// CIE L*a*b* (D65 white) of an 8-bit sRGB colour (the first three bytes of `c`).
pub fn srgb8_to_lab(c: &[u8]) -> [f64; 3] {
    crate::quality::colour::srgb8_to_lab([c[0], c[1], c[2]])
}
