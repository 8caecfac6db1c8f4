//! White balance: gains from metadata, manual, or estimated from the image.
//!
//! Gains apply to black-subtracted, white-normalised camera-native samples and are normalised so
//! that green is 1 (DNG practice: AsShotNeutral has green 1 and a neutral surface comes out with
//! equal R, G and B). The estimators read the CFA data directly, 2x2 quad by 2x2 quad on a
//! subsampled grid of at most `MAX_QUADS` quads, so they cost the same at any resolution and
//! allocate nothing. Quads with a saturated site are skipped (a clipped channel lies about the
//! illuminant) and so are near-black ones (all noise and black-level error).
//!
//! Grey-world assumes the scene averages to grey. Shades of grey (Finlayson and Trezzi 2004,
//! Minkowski p = 6) leans towards the brightest surfaces, which are more often neutral
//! (highlights, white objects); grey-edge (van de Weijer et al. 2007, first order, p = 6) assumes
//! the average *edge* is grey, which survives scenes dominated by one coloured surface.

use crate::config::WhiteBalance;
use crate::error::{Error, Result};
use crate::frame::{RawImage, SampleLayout, BLUE, GREEN, RED};

/// Upper bound on the quads (or pixels, for LinearRgb) an estimator reads.
pub const MAX_QUADS: usize = 1 << 16;
/// Normalised level at or above which a site counts as saturated.
const SATURATED: f32 = 0.98;
/// Normalised level below which a quad is too dark to say anything about the illuminant.
const NEAR_BLACK: f32 = 0.01;
/// Minkowski norm for shades of grey and grey-edge (the value both papers find best on average).
const MINKOWSKI_P: i32 = 6;

/// R, G, B gains for `mode`, normalised so that G = 1.
///
/// `as-shot` without an AsShotNeutral tag returns [`Error::MissingMetadata`] so that the caller
/// can fall back (with a warning) to an estimator.
pub fn gains(mode: &WhiteBalance, frame: &RawImage) -> Result<[f32; 3]> {
    match mode {
        WhiteBalance::None => Ok([1.0; 3]),
        WhiteBalance::Manual(g) => {
            if g.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(Error::config(
                    "isp.white_balance",
                    format!("manual gains {g:?} must be three positive numbers"),
                ));
            }
            Ok(normalise(*g))
        }
        WhiteBalance::AsShot => {
            let n = frame
                .meta
                .as_shot_neutral
                .ok_or_else(|| Error::MissingMetadata {
                    tag: "AsShotNeutral",
                    what: format!(
                        "{}: as-shot white balance needs it; use grey-world or manual gains",
                        frame.meta.camera
                    ),
                })?;
            if n.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(Error::Invalid(format!(
                    "{}: AsShotNeutral {n:?} has a value that is not a positive number; \
                     use grey-world or manual gains",
                    frame.meta.camera
                )));
            }
            Ok(normalise([1.0 / n[0], 1.0 / n[1], 1.0 / n[2]]))
        }
        WhiteBalance::GreyWorld => estimate(frame, Estimator::GreyWorld),
        WhiteBalance::ShadesOfGrey => estimate(frame, Estimator::ShadesOfGrey),
        WhiteBalance::GreyEdge => estimate(frame, Estimator::GreyEdge),
    }
}

/// Which illuminant estimator [`estimate_illuminant`] runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Estimator {
    GreyWorld,
    ShadesOfGrey,
    GreyEdge,
}

fn normalise(g: [f32; 3]) -> [f32; 3] {
    [g[0] / g[1], 1.0, g[2] / g[1]]
}

fn estimate(frame: &RawImage, est: Estimator) -> Result<[f32; 3]> {
    let e = estimate_illuminant(frame, est)?;
    Ok(normalise([1.0 / e[0], 1.0 / e[1], 1.0 / e[2]]))
}

/// Per-sample normalisation: (v - black) / (white - black) for each of the 4 CFA positions (or
/// R, G, B for LinearRgb).
fn scales(frame: &RawImage) -> Result<([f32; 4], [f32; 4])> {
    let m = frame.meta;
    m.level_scales().map_err(|i| {
        Error::Invalid(format!(
            "{}: white level {} is not above black level {} (CFA position {i}); \
             the file's BlackLevel/WhiteLevel tags are inconsistent",
            m.camera, m.white_level[i], m.black_level[i]
        ))
    })
}

/// The illuminant's camera-native colour (R, G, B; G = 1) as the estimator sees it.
pub fn estimate_illuminant(frame: &RawImage, est: Estimator) -> Result<[f32; 3]> {
    if frame.check().is_err() || frame.width < 4 || frame.height < 4 {
        return Err(Error::Invalid(format!(
            "{}: a {}x{} frame {} cannot be white-balanced",
            frame.meta.camera,
            frame.width,
            frame.height,
            frame
                .check()
                .err()
                .map_or("this small".into(), |e| format!("({e})"))
        )));
    }
    let (black, inv) = scales(frame)?;
    let mut acc = Accum::new(est);
    match frame.layout {
        SampleLayout::Mono => return Ok([1.0; 3]),
        SampleLayout::Cfa(p) => {
            let tile = p.tile();
            let (qw, qh) = (frame.width / 2, frame.height / 2);
            let step = grid_step(qw, qh);
            // One quad: normalised samples and its R, G, B (G the mean of the two greens).
            let quad = |qx: usize, qy: usize| -> Option<[f32; 3]> {
                let (x, y) = (2 * qx, 2 * qy);
                let mut rgb = [0f32; 3];
                let mut peak = 0f32;
                for (i, &c) in tile.iter().enumerate() {
                    let v = frame.sample(x + i % 2, y + i / 2, 0) as f32;
                    let v = (v - black[i]) * inv[i];
                    if v >= SATURATED {
                        return None;
                    }
                    peak = peak.max(v);
                    rgb[c] += if c == GREEN { 0.5 * v } else { v };
                }
                (peak >= NEAR_BLACK).then_some(rgb.map(|v| v.max(0.0)))
            };
            scan(qw, qh, step, quad, &mut acc);
        }
        SampleLayout::LinearRgb => {
            let step = grid_step(frame.width, frame.height);
            let px = |x: usize, y: usize| -> Option<[f32; 3]> {
                let mut rgb = [0f32; 3];
                let mut peak = 0f32;
                for c in 0..3 {
                    let v = (frame.sample(x, y, c) as f32 - black[c]) * inv[c];
                    if v >= SATURATED {
                        return None;
                    }
                    peak = peak.max(v);
                    rgb[c] = v.max(0.0);
                }
                (peak >= NEAR_BLACK).then_some(rgb)
            };
            scan(frame.width, frame.height, step, px, &mut acc);
        }
    }
    acc.finish().ok_or_else(|| {
        Error::Invalid(format!(
            "{}: no usable pixels for automatic white balance (the frame is saturated or \
             black everywhere); use as-shot or manual gains",
            frame.meta.camera
        ))
    })
}

/// Grid step (in quads) that keeps the sample count at or below `MAX_QUADS`.
fn grid_step(w: usize, h: usize) -> usize {
    let n = (w * h) as f64 / MAX_QUADS as f64;
    (n.sqrt().ceil() as usize).max(1)
}

/// Visits the subsampled grid. For grey-edge each sample also reads its right and lower
/// neighbours (one quad away, not one grid step: the edge is a local derivative).
fn scan(
    w: usize,
    h: usize,
    step: usize,
    at: impl Fn(usize, usize) -> Option<[f32; 3]>,
    acc: &mut Accum,
) {
    for y in (0..h - 1).step_by(step) {
        for x in (0..w - 1).step_by(step) {
            let Some(c) = at(x, y) else { continue };
            if acc.est == Estimator::GreyEdge {
                let (Some(r), Some(d)) = (at(x + 1, y), at(x, y + 1)) else {
                    continue;
                };
                let g = [0, 1, 2].map(|i| {
                    let (dx, dy) = (r[i] - c[i], d[i] - c[i]);
                    (dx * dx + dy * dy).sqrt()
                });
                acc.add(g);
            } else {
                acc.add(c);
            }
        }
    }
}

struct Accum {
    est: Estimator,
    sum: [f64; 3],
    n: usize,
}

impl Accum {
    fn new(est: Estimator) -> Self {
        Self {
            est,
            sum: [0.0; 3],
            n: 0,
        }
    }

    #[inline]
    fn add(&mut self, v: [f32; 3]) {
        for (s, &x) in self.sum.iter_mut().zip(&v) {
            let x = x as f64;
            *s += match self.est {
                Estimator::GreyWorld => x,
                _ => x.powi(MINKOWSKI_P),
            };
        }
        self.n += 1;
    }

    fn finish(&self) -> Option<[f32; 3]> {
        if self.n == 0 {
            return None;
        }
        let e = self.sum.map(|s| match self.est {
            Estimator::GreyWorld => s / self.n as f64,
            _ => (s / self.n as f64).powf(1.0 / MINKOWSKI_P as f64),
        });
        if e.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return None;
        }
        Some([(e[RED] / e[GREEN]) as f32, 1.0, (e[BLUE] / e[GREEN]) as f32])
    }
}

/// Angle in degrees between two RGB vectors (the standard illuminant-estimation error).
pub fn angular_error_deg(a: [f32; 3], b: [f32; 3]) -> f32 {
    let dot: f64 = (0..3).map(|i| a[i] as f64 * b[i] as f64).sum();
    let na: f64 = a.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt();
    let nb: f64 = b.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt();
    if na == 0.0 || nb == 0.0 {
        return 180.0;
    }
    ((dot / (na * nb)).clamp(-1.0, 1.0).acos().to_degrees()) as f32
}
