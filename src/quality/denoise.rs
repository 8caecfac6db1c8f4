//! Denoise quality on the standard protocol: an 8-bit RGB image plus seeded additive white
//! Gaussian noise, rounded and clipped to 8 bits, denoised, PSNR against the clean image over the
//! full frame. The noise generator is ours (SplitMix64 + Box-Muller) so that numbers are
//! reproducible without a random-number crate and identical on every machine.

use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::isp::denoise::{estimate_sigma, DenoiseMode, Denoiser};

/// Reference values on Kodak24 (mean PSNR, dB) at sigma 10 and 25, for the report's table.
pub const OPENCV_BILATERAL_BEST: [(f32, f64); 2] = [(10.0, 34.11), (25.0, 28.59)];

/// A small deterministic generator: SplitMix64 for bits, Box-Muller for normals.
#[derive(Clone, Debug)]
pub struct NoiseRng {
    state: u64,
    spare: Option<f64>,
}

impl NoiseRng {
    pub fn new(seed: u64) -> Self {
        Self {
            state: seed,
            spare: None,
        }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1].
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    /// A standard normal sample.
    pub fn normal(&mut self) -> f64 {
        if let Some(v) = self.spare.take() {
            return v;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let r = (-2.0 * u1.ln()).sqrt();
        let th = 2.0 * std::f64::consts::PI * u2;
        self.spare = Some(r * th.sin());
        r * th.cos()
    }
}

/// `clean` plus N(0, sigma^2) noise per sample, rounded and clipped to 8 bits.
pub fn add_awgn(clean: &[u8], sigma: f32, seed: u64) -> Vec<u8> {
    let mut rng = NoiseRng::new(seed);
    clean
        .iter()
        .map(|&v| {
            (v as f64 + sigma as f64 * rng.normal())
                .round()
                .clamp(0.0, 255.0) as u8
        })
        .collect()
}

/// PSNR in dB of `b` against `a` (8-bit peak); infinite when identical.
pub fn psnr(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len(), "psnr of buffers of different lengths");
    let se: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = x as f64 - y as f64;
            d * d
        })
        .sum();
    if se == 0.0 {
        return f64::INFINITY;
    }
    let mse = se / a.len() as f64;
    10.0 * (255.0 * 255.0 / mse).log10()
}

/// One image at one sigma.
#[derive(Clone, Debug, Serialize)]
pub struct DenoiseResult {
    pub image: String,
    pub sigma: f32,
    pub noisy_psnr: f64,
    pub denoised_psnr: f64,
    /// `estimate_sigma` on the noisy image (what `--denoise auto` would use).
    pub estimated_sigma: f32,
    /// Wall time of the single-threaded denoise of this image.
    pub ms: f64,
}

/// Mean over the set at one sigma.
#[derive(Clone, Debug, Serialize)]
pub struct DenoiseSummary {
    pub sigma: f32,
    pub images: usize,
    pub mean_noisy_psnr: f64,
    pub mean_denoised_psnr: f64,
    pub mean_estimated_sigma: f64,
    /// OpenCV bilateral, best-tuned, on Kodak24, when this sigma has a reference.
    pub reference_bilateral: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct DenoiseReport {
    pub mode: String,
    pub results: Vec<DenoiseResult>,
    pub summary: Vec<DenoiseSummary>,
}

impl DenoiseReport {
    pub fn table(&self) -> String {
        let mut s = format!(
            "denoise ({} mode): AWGN, 8-bit rounded and clipped, full-image PSNR\n",
            self.mode
        );
        s += &format!(
            "{:<12} {:>6} {:>9} {:>9} {:>8} {:>8}\n",
            "image", "sigma", "noisy dB", "ours dB", "est.sig", "ms"
        );
        for r in &self.results {
            s += &format!(
                "{:<12} {:>6.1} {:>9.2} {:>9.2} {:>8.2} {:>8.1}\n",
                r.image, r.sigma, r.noisy_psnr, r.denoised_psnr, r.estimated_sigma, r.ms
            );
        }
        for m in &self.summary {
            let refv = m
                .reference_bilateral
                .map(|v| format!("{v:.2}"))
                .unwrap_or_else(|| "-".into());
            s += &format!(
                "mean of {:>2} at sigma {:>4.1}: noisy {:.2} dB, ours {:.2} dB, \
                 OpenCV bilateral best {refv} dB, estimated sigma {:.2}\n",
                m.images, m.sigma, m.mean_noisy_psnr, m.mean_denoised_psnr, m.mean_estimated_sigma
            );
        }
        s
    }
}

/// Denoises one clean RGB8 image after adding noise at each sigma.
pub fn evaluate_image(
    name: &str,
    clean: &[u8],
    width: usize,
    height: usize,
    sigmas: &[f32],
    mode: DenoiseMode,
    seed: u64,
) -> Result<Vec<DenoiseResult>> {
    let dn = Denoiser::with_mode(width, height, 1, mode);
    let mut out = vec![0u8; clean.len()];
    let mut res = Vec::new();
    for &sigma in sigmas {
        let noisy = add_awgn(clean, sigma, seed ^ (sigma.to_bits() as u64));
        let t = Instant::now();
        dn.denoise_frame(&noisy, sigma, &mut out)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        res.push(DenoiseResult {
            image: name.to_string(),
            sigma,
            noisy_psnr: psnr(clean, &noisy),
            denoised_psnr: psnr(clean, &out),
            estimated_sigma: estimate_sigma(&noisy, width, height),
            ms,
        });
    }
    Ok(res)
}

/// The Kodak24 report: every `kodim*.png` in `dir`, at each sigma (10 and 25 are the reference
/// points), one seed per image so images are independent but the run is reproducible.
pub fn kodak_report(dir: &Path, sigmas: &[f32], mode: DenoiseMode) -> Result<DenoiseReport> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut files: Vec<_> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png"))
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("kodim"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(Error::format(
            dir,
            "no kodim*.png files here; point --kodak at the Kodak24 directory",
        ));
    }
    let mut results = Vec::new();
    for (i, f) in files.iter().enumerate() {
        let img = image::open(f)
            .map_err(|e| Error::format(f, format!("cannot read as an image: {e}")))?
            .to_rgb8();
        let (w, h) = (img.width() as usize, img.height() as usize);
        let name = f
            .file_stem()
            .and_then(|n| n.to_str())
            .unwrap_or("?")
            .to_string();
        results.extend(evaluate_image(
            &name,
            img.as_raw(),
            w,
            h,
            sigmas,
            mode,
            0x5EED_0000 + i as u64,
        )?);
    }
    let summary = sigmas
        .iter()
        .map(|&sigma| {
            let rs: Vec<_> = results.iter().filter(|r| r.sigma == sigma).collect();
            let n = rs.len() as f64;
            DenoiseSummary {
                sigma,
                images: rs.len(),
                mean_noisy_psnr: rs.iter().map(|r| r.noisy_psnr).sum::<f64>() / n,
                mean_denoised_psnr: rs.iter().map(|r| r.denoised_psnr).sum::<f64>() / n,
                mean_estimated_sigma: rs.iter().map(|r| r.estimated_sigma as f64).sum::<f64>() / n,
                reference_bilateral: OPENCV_BILATERAL_BEST
                    .iter()
                    .find(|(s, _)| *s == sigma)
                    .map(|(_, v)| *v),
            }
        })
        .collect();
    Ok(DenoiseReport {
        mode: format!("{mode:?}").to_lowercase(),
        results,
        summary,
    })
}
